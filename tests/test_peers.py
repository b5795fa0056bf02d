"""The bench's peers compute what jaxtrack computes on the same input.

Oracle: jaxtrack's ``cluster_points`` (itself tested against ``scipy.ndimage.label`` in
test_cluster) on a small frame. The grid peers (scipy, cc3d, scikit-learn DBSCAN on the voxel
centres) must find the same clusters: equal point counts and centroids within CENTROID_TOL,
with ``min_cluster_points`` applied to point counts in all of them. ``PlainTracker`` (the
numpy/scipy baseline tracker) must follow constant-velocity blobs: its alpha-beta velocity
within VEL_TOL of the truth after 40 frames."""

import jax
import numpy as np
import pytest

from jaxtrack import Config, Frame, Params, peers
from jaxtrack.cluster import cluster_points

CENTROID_TOL = 1e-5  # m: float32 (jaxtrack) vs float64 (peers) means of the same points
VEL_TOL = 1e-3  # m/s: alpha-beta error after 40 noise-free frames (error factor ~0.71 per frame)
N = 4096
CFG = Config(num_cameras=0, max_points=N, max_clusters=16, max_tracks=8, max_voxels=2048,
             grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 40), volume_mode="voxels")
MIN_POINTS = 12


def _scene(seed=0):
    """Blobs of several sizes (some under MIN_POINTS: noise), a thin bar, points outside the
    grid, padding."""
    rng = np.random.default_rng(seed)
    parts = [rng.normal(c, s, (n, 3)) for c, s, n in [
        ((0.3, 0.2, 0.8), 0.05, 700), ((-0.4, -0.5, 1.2), 0.08, 900), ((0.6, -0.6, 0.3), 0.02, 150),
        ((-0.7, 0.6, 1.5), 0.01, 8), ((0.0, 0.0, 1.8), 0.01, 5), ((0.8, 0.8, 0.2), 0.015, 40)]]
    parts.append(np.c_[np.linspace(-0.9, 0.9, 400), np.full(400, 0.7), np.full(400, 0.5)])  # a bar
    parts.append(rng.uniform(1.2, 1.8, (50, 3)))  # outside the grid
    pts = np.concatenate(parts).astype(np.float32)
    rng.shuffle(pts)
    valid = np.zeros(N, bool)
    valid[: len(pts)] = True
    return np.concatenate([pts, np.zeros((N - len(pts), 3), np.float32)]), valid


def _sorted(n, c):
    order = np.lexsort((c[:, 2], c[:, 1], c[:, 0], -np.asarray(n)))
    return np.asarray(n)[order], np.asarray(c)[order]


@pytest.fixture(scope="module")
def jaxtrack_clusters():
    pts, valid = _scene()
    fn = jax.jit(lambda p, v, m: cluster_points(p, v, m, CFG))
    r = fn(pts, valid, np.int32(MIN_POINTS))
    ok = np.asarray(r.table.valid)
    assert int(r.clusters) < CFG.max_clusters  # every cluster has a slot: nothing dropped by top-K
    return peers.kept_points(pts, valid), np.asarray(r.table.n_points)[ok], np.asarray(r.table.centroid)[ok]


@pytest.mark.parametrize("name", ["scipy_ndimage_label", "cc3d", "sklearn_dbscan"])
def test_grid_peers_find_jaxtracks_clusters(jaxtrack_clusters, name):
    fn, why = peers.cluster_peers()[name]
    if fn is None:
        pytest.skip(why)
    kept, n_ref, c_ref = jaxtrack_clusters
    out = fn(kept, CFG, MIN_POINTS)
    assert len(n_ref) >= 5 and len(out["n"]) == len(n_ref)
    n_ref, c_ref = _sorted(n_ref, c_ref)
    n, c = _sorted(out["n"], out["centroids"])
    np.testing.assert_array_equal(n, n_ref)
    np.testing.assert_allclose(c, c_ref, atol=CENTROID_TOL, rtol=0)
    assert np.all(np.diff(out["n"]) <= 0)  # largest first, as jaxtrack's table


def test_open3d_peer_is_skipped_with_a_reason_or_runs():
    fn, why = peers.cluster_peers()["open3d_dbscan"]
    if fn is None:
        assert "open3d" in why
        return
    pts, valid = _scene()
    out = fn(peers.kept_points(pts, valid), CFG, 1)
    assert len(out["n"]) >= 5


def test_plain_tracker_follows_constant_velocity_blobs():
    cfg = CFG.replace(num_cameras=0)
    params = Params().replace(crop_min=[-1.0, -1.0, 0.0], crop_max=[1.0, 1.0, 2.0], min_cluster_points=MIN_POINTS)
    tr = peers.PlainTracker(cfg, params, robot=None)
    rng = np.random.default_rng(1)
    offs = [rng.normal(0, 0.03, (300, 3)) for _ in range(2)]
    offs = [o - o.mean(0) for o in offs]  # each blob's centroid exactly on its path
    c0, v = np.asarray([[-0.5, 0.0, 1.0], [0.5, 0.3, 0.6]]), np.asarray([[0.6, 0.0, 0.0], [0.0, -0.4, 0.2]])
    for i in range(40):
        t = i / 45
        pts = np.concatenate([c0[k] + v[k] * t + offs[k] for k in range(2)]).astype(np.float64)
        out = tr.step(Frame(stamp=np.float64(t), joints=np.zeros(0, np.float32), points=pts,
                            valid=np.ones(len(pts), bool)))
    assert sorted(out["ids"].tolist()) == [0, 1]  # two tracks, never lost or re-born
    order = np.argsort(out["positions"][:, 0])
    np.testing.assert_allclose(out["velocities"][order], v, atol=VEL_TOL)
    np.testing.assert_allclose(out["positions"][order], c0 + v * 39 / 45, atol=VEL_TOL)


def test_time_peers_report():
    """The bench's peer table on a toy recording: every peer timed or skipped with a
    reason, ratio = peer median / jaxtrack median, the fastest peer named (structure only:
    the figures come from ``jaxtrack bench``)."""
    from jaxtrack.sim.toy import toy_recording

    rec = toy_recording(frames=12)
    params = Params().replace(crop_min=[-1.0, -1.0, 0.0], crop_max=[1.0, 1.0, 2.0], min_cluster_points=MIN_POINTS)
    cfg = CFG.replace(max_points=rec.points.shape[1])
    kept = [peers.kept_points(rec.points[i], rec.valid[i]) for i in range(4)]
    ours = {"cluster": {"median_ms": 2.0, "p99_ms": 3.0}, "step": {"median_ms": 4.0, "p99_ms": 5.0}, "reference": None}
    r = peers.time_peers(kept, cfg, params, None, rec, ours, pipeline_frames=4)
    assert r["frames"] == {"cluster": 4, "pipeline": 3}
    for name, v in r["cluster"].items():
        if name == "jaxtrack":
            assert v == ours["cluster"]
        elif "skipped" in v:
            assert name == "open3d_dbscan" and v["skipped"]
        else:
            assert v["ratio"] == pytest.approx(v["median_ms"] / 2.0) and v["clusters_median"] == 3
    assert set(r["pipeline"]) == {"jaxtrack", "plain_numpy"}
    assert r["pipeline"]["plain_numpy"]["ratio"] == pytest.approx(r["pipeline"]["plain_numpy"]["median_ms"] / 4.0)
    best = min((v["median_ms"], k) for k, v in r["cluster"].items() if "ratio" in v)[1]
    assert r["fastest"]["cluster"]["peer"] == best and r["fastest"]["pipeline"]["peer"] == "plain_numpy"
