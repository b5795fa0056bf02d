"""Track-assisted re-segmentation (jaxtrack.resegment): the claims and the cut against a
plain-Python transcription of the rule on hypothesis-generated tables, under jax.jit, then
end to end through the clustering stage and the track life cycle."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxtrack import ClusterTable, associate, resegment
from jaxtrack.types import TRACK_CONFIRMED, VoxelTable

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TOL = 1e-4                       # float32 sums of O(1) numbers vs float64 loops
GRID = dict(grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 40), voxel_size=0.05)
M, K, V, S = 5, 6, 96, 2         # fixed shapes: one compilation for every example


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_claims_match_rule(seed):
    rng = np.random.default_rng(seed)
    cost = rng.uniform(0, 1, (M, K)).astype(np.float32)
    gate = rng.random((M, K)) < 0.4
    tc = np.where(rng.random(M) < 0.5, rng.integers(0, K, M), -1).astype(np.int32)
    est = rng.random(M) < 0.7
    elig = est & (rng.random(M) < 0.7)
    got = np.asarray(jax.jit(resegment.claims)(cost, gate, tc, est, elig))
    claim = [int(tc[j]) if tc[j] >= 0 else (int(np.argmin(np.where(gate[j], cost[j], np.inf))) if gate[j].any() else -1)
             for j in range(M)]
    claim = [c if (est[j] or elig[j]) else -1 for j, c in enumerate(claim)]
    for j in range(M):
        want = claim[j] if elig[j] and claim[j] >= 0 and claim.count(claim[j]) == 1 else -1
        assert int(got[j]) == want, (j, claim)


def _scene(rng):
    """K cluster slots (the first few valid), each a blob of voxels; tracks claiming them
    with boxes about the blobs' centres (some cuts happen, some do not)."""
    gx = GRID["grid_shape"][0]
    n_valid = int(rng.integers(1, K))
    cells, clus = [], []
    for k in range(n_valid):
        c0 = rng.integers(8, 32, 3)
        for _ in range(V // n_valid):
            ijk = c0 + rng.integers(-3, 4, 3)
            cell = int(ijk[0] + gx * (ijk[1] + gx * ijk[2]))
            if cell not in cells:
                cells.append(cell)
                clus.append(k)
    cells = (cells + [0] * V)[:V]
    clus = (clus + [-1] * V)[:V]
    count = np.where(np.asarray(clus) >= 0, rng.integers(1, 12, V), 0).astype(np.int32)
    cells, clus = np.asarray(cells, np.int32), np.asarray(clus, np.int32)
    centres = np.asarray(associate.voxel_centres(jnp.asarray(cells), **GRID), np.float64)
    n = np.array([count[clus == k].sum() for k in range(K)], np.int32)
    nv = np.array([(clus == k).sum() for k in range(K)], np.int32)
    cen = np.array([(count[clus == k, None] * centres[clus == k]).sum(0) / max(n[k], 1) for k in range(K)])
    bmin = np.array([centres[clus == k].min(0) - 0.02 if nv[k] else np.zeros(3) for k in range(K)])
    bmax = np.array([centres[clus == k].max(0) + 0.02 if nv[k] else np.zeros(3) for k in range(K)])
    cam0 = np.round(n * rng.uniform(0.3, 1.0, K)).astype(np.int32)
    table = ClusterTable(
        centroid=jnp.asarray(cen, jnp.float32), n_points=jnp.asarray(n), n_voxels=jnp.asarray(nv),
        volume=jnp.asarray(nv * 0.05 ** 3, jnp.float32), bbox_min=jnp.asarray(bmin, jnp.float32),
        bbox_max=jnp.asarray(bmax, jnp.float32), robot_distance=jnp.asarray(rng.uniform(0.1, 1, K), jnp.float32),
        camera_points=jnp.asarray(np.stack([cam0, n - cam0], -1)), valid=jnp.asarray(np.arange(K) < n_valid),
        edge_points=jnp.asarray(rng.integers(0, 5, K), jnp.int32), edge_centroid=jnp.asarray(cen, jnp.float32),
        robot_reach=jnp.asarray(rng.uniform(1, 2, K), jnp.float32), margin=jnp.full((K,), 0.05, jnp.float32),
        group=jnp.arange(K, dtype=jnp.int32), covariance=jnp.tile(jnp.eye(3) * 1e-3, (K, 1, 1)))
    vox = VoxelTable(cell=jnp.asarray(cells), count=jnp.asarray(count), cluster=jnp.asarray(clus))
    claim = np.full(M, -1, np.int32)
    pick = rng.choice(M, min(M, n_valid), replace=False)
    claim[pick] = rng.permutation(n_valid)[: len(pick)]
    pred = np.array([cen[max(c, 0)] for c in claim]) + rng.normal(0, 0.03, (M, 3))
    lo, hi = -rng.uniform(0.02, 0.2, (M, 3)), rng.uniform(0.02, 0.2, (M, 3))
    n_last = np.round(n[np.clip(claim, 0, None)] * rng.uniform(0.2, 1.0, M)).astype(np.int32)
    view = np.where(rng.random(M)[:, None] < 0.8, (np.stack([cam0, n - cam0], -1) / np.maximum(n, 1)[:, None])[
        np.clip(claim, 0, None)], rng.dirichlet([1, 1], M))
    return table, vox, centres, claim, pred, lo, hi, n_last, view


def _oracle(table, vox, centres, c, min_points):
    """Plain loops over the rule of jaxtrack.resegment: [(track, cluster, inside voxels, outside voxels, slot)]."""
    vs = GRID["voxel_size"]
    count, clus = np.asarray(vox.count), np.asarray(vox.cluster)
    claim, pred, lo, hi, n_last, view = (np.asarray(x, np.float64) if x.dtype == jnp.float32 else np.asarray(x)
                                         for x in (c.cluster, c.pred, c.box_lo, c.box_hi, c.n_last, c.view))
    n = np.asarray(table.n_points)
    cam = np.asarray(table.camera_points, np.float64)
    free = [k for k in range(K) if not bool(table.valid[k])]
    cuts = []
    for j in [j for j in range(M) if claim[j] >= 0][: resegment.MAX_RESEGMENT]:
        k = int(claim[j])
        box_lo, box_hi = pred[j] + lo[j] - vs / 2, pred[j] + hi[j] + vs / 2
        mine = [i for i in range(V) if clus[i] == k and count[i] > 0]
        inside = [i for i in mine if np.all(centres[i] >= box_lo) and np.all(centres[i] <= box_hi)]
        outside = [i for i in mine if i not in inside]
        n_in, n_out = sum(int(count[i]) for i in inside), sum(int(count[i]) for i in outside)
        tv = 0.5 * np.abs(cam[k] / max(n[k], 1) - view[j]).sum()
        grown = int(n[k]) - n_last[j] >= max(min_points, resegment.NEWCOMER * n_last[j])
        if (n_in >= resegment.KEEP * n_last[j] and n_out >= max(min_points, resegment.NEWCOMER * n_in)
                and grown and tv <= resegment.SAME_VIEW and free):
            cuts.append((j, k, inside, outside, free.pop(0)))
    return cuts


_JIT = {}


def _jit_cut(volume_mode):
    if volume_mode not in _JIT:
        _JIT[volume_mode] = jax.jit(lambda *a: resegment.cut(*a, **GRID, volume_mode=volume_mode))
    return _JIT[volume_mode]


def _claim(claim, pred, lo, hi, n_last, view):
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return resegment.Claim(jnp.asarray(claim, jnp.int32), f(pred), f(lo), f(hi), jnp.asarray(n_last, jnp.int32), f(view))


@SETTINGS
@given(seed=st.integers(0, 10_000), min_points=st.sampled_from([1, 10, 30]),
       volume_mode=st.sampled_from(["voxels", "bbox", "moments"]))
def test_cut_matches_rule(seed, min_points, volume_mode):
    rng = np.random.default_rng(seed)
    table, vox, centres, claim, pred, lo, hi, n_last, view = _scene(rng)
    c = _claim(claim, pred, lo, hi, n_last, view)
    out, vx, parent, n_cut = _jit_cut(volume_mode)(table, vox, c, min_points)
    count, clus = np.asarray(vox.count), np.asarray(vox.cluster)
    p32 = [np.asarray(a, np.float64) for a in (c.pred, c.box_lo, c.box_hi)]
    cuts = _oracle(table, vox, centres, c, min_points)
    assert int(n_cut) == len(cuts)
    want_cluster, want_parent = clus.copy(), np.arange(K)
    untouched = set(range(K))
    vs = GRID["voxel_size"]
    for j, k, inside, outside, slot in cuts:
        want_parent[slot] = k
        want_cluster[outside] = slot
        untouched -= {k, slot}
        for row, part in ((k, inside), (slot, outside)):
            w = count[part].astype(np.float64)
            assert int(out.n_points[row]) == int(w.sum()) and int(out.n_voxels[row]) == len(part)
            np.testing.assert_allclose(out.centroid[row], (w[:, None] * centres[part]).sum(0) / w.sum(), atol=TOL)
            lo_b = np.maximum(centres[part].min(0) - vs / 2, np.asarray(table.bbox_min[k]))
            hi_b = np.minimum(centres[part].max(0) + vs / 2, np.asarray(table.bbox_max[k]))
            if row == k:                                   # the track's part stays inside its box
                lo_b, hi_b = np.clip(lo_b, p32[0][j] + p32[1][j], p32[0][j] + p32[2][j]), \
                    np.clip(hi_b, p32[0][j] + p32[1][j], p32[0][j] + p32[2][j])
            np.testing.assert_allclose(out.bbox_min[row], lo_b, atol=TOL)
            np.testing.assert_allclose(out.bbox_max[row], hi_b, atol=TOL)
            want_v = {"voxels": len(part) * vs ** 3, "bbox": float(np.prod(hi_b - lo_b)),
                      "moments": float(table.volume[k]) * len(part) / int(table.n_voxels[k])}[volume_mode]
            np.testing.assert_allclose(float(out.volume[row]), want_v, rtol=1e-5, atol=1e-9)
            assert float(out.margin[row]) == float(table.margin[k])
            assert bool(out.valid[row]) and int(out.edge_points[row]) == 0
            assert float(np.trace(np.asarray(out.covariance[row]))) == 0.0
            assert float(out.robot_distance[row]) == float(table.robot_distance[k])   # conservative bound
            assert float(out.robot_reach[row]) == float(table.robot_reach[k])
            share = w.sum() / float(table.n_points[k])
            # a nearest integer of the exact share: at a tie (x.5 exactly) float32 may round either way
            exact = np.asarray(table.camera_points[k], np.float64) * share
            assert np.all(np.abs(np.asarray(out.camera_points[row]) - exact) <= 0.5 + TOL * np.maximum(exact, 1.0))
        assert int(out.group[slot]) == slot and int(out.group[k]) == int(table.group[k])
    np.testing.assert_array_equal(vx.cluster, want_cluster)
    np.testing.assert_array_equal(parent, want_parent)
    for r in untouched:                                    # every other row as it was
        for name in ("n_points", "n_voxels", "volume", "centroid", "bbox_min", "bbox_max", "valid", "edge_points",
                     "edge_centroid", "camera_points", "group", "covariance"):
            np.testing.assert_array_equal(getattr(out, name)[r], getattr(table, name)[r])


def test_cut_vmaps_over_tracks_boxes():
    """vmap over a batch of box sizes equals separate calls (the sweep's batching)."""
    rng = np.random.default_rng(3)
    table, vox, _, claim, pred, lo, hi, n_last, view = _scene(rng)
    scales = jnp.asarray([0.3, 1.0, 3.0], jnp.float32)
    f = lambda s: resegment.cut(table, vox, _claim(claim, pred, lo * s, hi * s, n_last, view), 10, **GRID)  # noqa: E731
    batched = jax.jit(jax.vmap(f))(scales)
    assert int(np.max(batched[3])) > 0                     # the example really cuts
    for i, s in enumerate(scales):
        one = jax.jit(f)(s)
        for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched)):
            np.testing.assert_array_equal(np.asarray(b)[i], np.asarray(a))


# ------------------------------------------------------------------ end to end


def test_a_growing_view_is_not_cut():
    """A box that grows by 1 cm a frame along x (an object turning its long side to the
    camera) keeps one track and is never cut: the box follows a growth the object makes
    itself."""
    from test_robust_tracking import ROBUST, ROBUST_PARAMS, T_S, _box_points, _run, _scene_config
    rng = np.random.default_rng(2)
    frames = [(i * T_S, [_box_points([0.0, 0.0, 0.5], [0.1 + 0.01 * i, 0.1, 0.1], rng, 150 + 15 * i)])
              for i in range(30)]
    out, _ = _run(_scene_config(**ROBUST), ROBUST_PARAMS, frames)
    ids = {int(j) for tab, _, _ in out for j in tab.id if j >= 0}
    assert ids == {0}
    assert sum(int(c.split) for _, c, _ in out) == 0
    assert all(int(tab.status[0]) == TRACK_CONFIRMED for tab, _, _ in out[3:])


def test_a_smaller_newcomer_is_not_folded_back_as_a_fragment():
    """As the robust-tracking test of a larger newcomer, with one of fewer points (a 10 cm
    box seen with 80 points against the tracked box's 150): its part, cut off the merged
    cluster, lies inside the track's gate and is smaller than the track's part -- what
    fragment_owners would fold in -- but is another object, never a fragment. It is born
    at entry, both are tracked once apart, the old one under its id."""
    from test_robust_tracking import assert_both_tracked, newcomer_scene
    out = newcomer_scene(7, gap=0.1, size=0.1, n=80)
    assert out[12][2] == 1 and out[30][2] == 2
    assert int(out[12][1].tracks_born) == 1 and int(out[12][1].fragments) == 0
    assert_both_tracked(out, gap=0.1)
