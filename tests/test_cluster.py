"""Grid clustering: labelling vs scipy.ndimage.label, cluster table vs numpy, counts,
jit / eager / vmap agreement, no recompilation."""

import dataclasses

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import ndimage

from jaxtrack import Config
from jaxtrack.cluster import ClusterResult, WorkBuckets, cluster_points, label_voxels

STRUCT = np.ones((3, 3, 3), bool)
POS_TOL = 1e-4      # m: centroid / bbox / distance agreement with float64 numpy
VOL_TOL = 1e-6      # m^3
MOMENTS_RTOL = 2e-3  # relative: float32 determinant of second moments vs float64 numpy

# --- the labelling core on a (12, 10, 8) grid, V = 1024 slots (>= 960 cells) ------------
SHAPE = (12, 10, 8)
V = 1024


@pytest.fixture(scope="module")
def labeller():
    return jax.jit(lambda cells, occ: label_voxels(cells, occ, SHAPE))


def occ_to_cells(occ):
    """(X,Y,Z) bool grid -> padded linear cell list (x fastest) and mask."""
    ii, jj, kk = np.nonzero(occ)
    cells = ii + SHAPE[0] * (jj + SHAPE[1] * kk)
    pad = V - len(cells)
    return (np.concatenate([cells, np.zeros(pad)]).astype(np.int32),
            np.concatenate([np.ones(len(cells), bool), np.zeros(pad, bool)]), (ii, jj, kk))


def assert_same_partition(a, b):
    """Two labelings of the same items describe the same partition."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    pairs = set(zip(a.tolist(), b.tolist()))
    assert len(pairs) == len(set(a.tolist())) == len(set(b.tolist())), "partitions differ"


def check_grid(labeller, occ):
    cells, mask, (ii, jj, kk) = occ_to_cells(occ)
    lab, _ = labeller(cells, mask)
    lab = np.asarray(lab)
    assert np.all(lab[~mask] == -1)
    ref, nref = ndimage.label(occ, structure=STRUCT)
    assert len(set(lab[mask].tolist())) == nref
    assert_same_partition(lab[mask], ref[ii, jj, kk])
    # each label is the smallest slot of its component
    for lbl in set(lab[mask].tolist()):
        assert lbl == np.flatnonzero(lab == lbl).min()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), density=st.floats(0.02, 0.9))
def test_random_grids_match_scipy(labeller, seed, density):
    occ = np.random.default_rng(seed).random(SHAPE) < density
    check_grid(labeller, occ)


def snake():
    occ = np.zeros(SHAPE, bool)
    for z in range(0, SHAPE[2], 2):       # serpentine layers joined at alternate ends
        for y in range(0, SHAPE[1], 2):
            occ[:, y, z] = True
            if y + 2 < SHAPE[1]:
                occ[-1 if (y // 2) % 2 == 0 else 0, y + 1, z] = True
        if z + 2 < SHAPE[2]:
            occ[0 if (SHAPE[1] // 2) % 2 == 0 else -1, SHAPE[1] - 2, z + 1] = True
    return occ


def spiral():
    occ = np.zeros(SHAPE, bool)
    x0, y0, x1, y1 = 0, 0, SHAPE[0] - 1, SHAPE[1] - 1
    while x0 <= x1 and y0 <= y1:
        occ[x0:x1 + 1, y0, 3] = True
        occ[x1, y0:y1 + 1, 3] = True
        occ[x0:x1 + 1, y1, 3] = True
        occ[x0, y0 + 2:y1 + 1, 3] = True
        x0, y0, x1, y1 = x0 + 2, y0 + 2, x1 - 2, y1 - 2
    return occ


def diagonal_chain():
    occ = np.zeros(SHAPE, bool)
    for t in range(min(SHAPE)):          # corner-touching voxels only: one component in 26-conn.
        occ[t, t, t] = True
    occ[SHAPE[0] - 1, 0, SHAPE[2] - 1] = True   # isolated
    return occ


def touching_blobs():
    occ = np.zeros(SHAPE, bool)
    occ[0:4, 0:4, 0:4] = True
    occ[4:8, 4:8, 4:8] = True            # touches the first at one corner
    occ[9:12, 0:3, 0:3] = True           # separate
    occ[9:12, 4:7, 0:3] = True           # one gap voxel away: separate
    return occ


def single():
    occ = np.zeros(SHAPE, bool)
    occ[5, 4, 3] = True
    return occ


def checkerboard():
    i, j, k = np.indices(SHAPE)
    return (i + j + k) % 2 == 0          # every voxel touches others only diagonally


@pytest.mark.parametrize("make", [snake, spiral, diagonal_chain, touching_blobs, single, checkerboard,
                                  lambda: np.zeros(SHAPE, bool), lambda: np.ones(SHAPE, bool)],
                         ids=["snake", "spiral", "diagonal", "touching", "single", "checker", "empty", "full"])
def test_adversarial_grids_match_scipy(labeller, make):
    check_grid(labeller, make())


def test_snake_is_one_long_component(labeller):
    occ = snake()
    assert ndimage.label(occ, structure=STRUCT)[1] == 1
    check_grid(labeller, occ)


# --- cluster_points end to end on a small grid -----------------------------------------

CFG = Config(voxel_size=0.1, grid_origin=(-0.8, -0.8, 0.0), grid_shape=(16, 16, 12),
             max_voxels=1024, max_clusters=8)
N = 2048
# Work-size buckets: one compacting point bucket plus the full one, one voxel size (small
# programs compile fast); test_buckets_agree runs the library defaults against these.
BUCKETS = ((1024,), ())


def run(cfg, pts, valid, min_points, rd=None, buckets=BUCKETS):
    return cluster_points(pts, valid, min_points, cfg, rd, buckets=WorkBuckets(*buckets))


_JITTED = {}


def jitted_for(cfg, buckets=BUCKETS):
    key = (cfg, buckets)
    if key not in _JITTED:
        _JITTED[key] = jax.jit(lambda p, v, m, r: run(cfg, p, v, m, r, buckets))
    return _JITTED[key]


@pytest.fixture(scope="module")
def jitted():
    return jitted_for


def blobs(seed, n_valid, n_blobs=6, spread=0.08, n=N, outside=0):
    """Gaussian blobs inside the test grid, scattered through an N-slot input in runs."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform([-0.6, -0.6, 0.2], [0.6, 0.6, 1.0], size=(n_blobs, 3))
    which = rng.integers(0, n_blobs, n_valid)
    p = centres[which] + rng.normal(scale=spread, size=(n_valid, 3)) * rng.uniform(0.2, 1.5, (n_blobs, 1))[which]
    p = np.clip(p, [-0.79, -0.79, 0.01], [0.79, 0.79, 1.19])
    pts = rng.uniform(-3, 3, size=(n, 3))
    valid = np.zeros(n, bool)
    idx = np.sort(rng.choice(n, n_valid + outside, replace=False))
    pts[idx[:n_valid]] = p
    pts[idx[n_valid:]] = rng.uniform(5, 6, size=(outside, 3))     # valid but outside the grid
    valid[idx] = True
    rd = rng.uniform(-0.1, 2.0, n)
    return pts.astype(np.float32), valid, rd.astype(np.float32)


def oracle(cfg, pts, valid, min_points, rd):
    """Plain numpy/scipy: voxelize, ndimage.label, per-component stats, largest first
    (ties: the component whose first point comes first), max_voxels rule: voxels kept in
    order of their first point."""
    pts64 = pts.astype(np.float64)
    f = np.floor((pts.astype(np.float32) - np.float32(cfg.grid_origin)) * np.float32(1 / cfg.voxel_size))
    shape = np.asarray(cfg.grid_shape)
    inside = valid & np.all(np.isfinite(f) & (f >= 0) & (f < shape), axis=1)
    idx = np.flatnonzero(inside)
    ijk = f[idx].astype(int)
    cells = ijk[:, 0] + shape[0] * (ijk[:, 1] + shape[1] * ijk[:, 2])
    _, first, inv = np.unique(cells, return_index=True, return_inverse=True)
    order = np.argsort(first)                    # voxels in order of their first point
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    kept_vox = rank < cfg.max_voxels
    pt_kept = kept_vox[inv]
    occ = np.zeros(cfg.grid_shape, bool)
    uijk = ijk[first]
    occ[tuple(uijk[kept_vox].T)] = True
    lab_grid, ncomp = ndimage.label(occ, structure=STRUCT)
    comp = np.where(pt_kept, lab_grid[tuple(ijk.T)], 0)     # 0 = dropped
    comps = []
    noise = 0
    for c in range(1, ncomp + 1):
        m = comp == c
        cnt = int(m.sum())
        if cnt < min_points:
            noise += cnt
            continue
        comps.append((-cnt, int(idx[m].min()), c))
    comps.sort()
    k = cfg.max_clusters
    labels = np.full(len(pts), -1)
    rows = []
    for slot, (_, _, c) in enumerate(comps[:k]):
        m = comp == c
        labels[idx[m]] = slot
        p = pts64[idx[m]]
        nvox = int(len(np.unique(cells[m])))
        lo, hi = p.min(0), p.max(0)
        rows.append(dict(n=int(m.sum()), nvox=nvox, centroid=p.mean(0), lo=lo, hi=hi,
                         vol_voxels=nvox * cfg.voxel_size ** 3, vol_bbox=float(np.prod(hi - lo)),
                         vol_moments=float(np.sqrt(12.0) ** 3 * np.sqrt(max(np.linalg.det(np.cov(p.T, bias=True)), 0.0)))
                         if len(p) > 1 else 0.0,
                         rd=float(rd[idx[m]].min()) if rd is not None else np.inf))
    counts = dict(outside_grid=int((valid & ~inside).sum()), clustered=int((labels >= 0).sum()),
                  noise=noise, voxels_dropped=int((~pt_kept).sum()), clusters=len(comps),
                  clusters_dropped=max(len(comps) - k, 0))
    return rows, labels, counts


def check_against_oracle(cfg, res: ClusterResult, pts, valid, min_points, rd):
    rows, labels, counts = oracle(cfg, pts, valid, min_points, rd)
    t = jax.tree_util.tree_map(np.asarray, res.table)
    for name, val in counts.items():
        assert int(getattr(res, name)) == val, name
    np.testing.assert_array_equal(np.asarray(res.labels), labels)
    nv = len(rows)
    assert t.valid.tolist() == [True] * nv + [False] * (cfg.max_clusters - nv)
    for i, r in enumerate(rows):
        assert t.n_points[i] == r["n"] and t.n_voxels[i] == r["nvox"]
        np.testing.assert_allclose(t.centroid[i], r["centroid"], atol=POS_TOL)
        np.testing.assert_allclose(t.bbox_min[i], r["lo"], atol=POS_TOL)
        np.testing.assert_allclose(t.bbox_max[i], r["hi"], atol=POS_TOL)
        vol = r["vol_" + cfg.volume_mode]
        # moments: a float32 3x3 determinant of second moments (~1e-3 m^2) vs float64
        np.testing.assert_allclose(t.volume[i], vol, atol=VOL_TOL, rtol=MOMENTS_RTOL if cfg.volume_mode == "moments" else 1e-4)
        np.testing.assert_allclose(t.robot_distance[i], r["rd"], atol=POS_TOL)
    assert np.all(np.diff(t.n_points[:nv]) <= 0), "largest first"
    assert np.all(t.n_points[nv:] == 0) and np.all(np.isinf(t.robot_distance[nv:]))


@pytest.mark.parametrize("n_valid", [0, 1, 40, 200, 900, 1900])
@pytest.mark.parametrize("mode", ["voxels", "bbox", "moments"])
def test_table_matches_numpy(jitted, n_valid, mode):
    cfg = dataclasses.replace(CFG, volume_mode=mode)
    pts, valid, rd = blobs(n_valid, n_valid, outside=5 if n_valid > 100 else 0)
    res = jitted(cfg)(pts, valid, np.int32(5), rd)
    check_against_oracle(cfg, res, pts, valid, 5, rd)


def test_without_robot_distance_is_inf():
    pts, valid, _ = blobs(3, 300, n=2045)          # N not a multiple of the block size: padded
    res = jax.jit(lambda p, v: run(CFG, p, v, 3, buckets=((), ())))(pts, valid)
    check_against_oracle(CFG, res, pts, valid, 3, None)
    assert np.all(np.isinf(np.asarray(res.table.robot_distance)))


def test_min_points_noise_and_nonfinite(jitted):
    pts, valid, rd = blobs(7, 600, n_blobs=10, spread=0.03)
    pts[5] = np.nan
    valid[5] = True
    pts[6] = [np.inf, 0, 0]
    valid[6] = True
    for mp in (1, 20, 80, 10_000):
        res = jitted(CFG)(pts, valid, np.int32(mp), rd)
        check_against_oracle(CFG, res, pts, valid, mp, rd)
    assert int(res.noise) == 600 and int(res.clusters) == 0 and int(res.outside_grid) == 2


def test_more_clusters_than_slots_are_counted(jitted):
    # 5 x 5 isolated single-voxel clumps of different sizes > K = 8 slots
    rng = np.random.default_rng(11)
    pts, valid = [], []
    for a in range(5):
        for b in range(5):
            c = np.array([-0.75 + 0.3 * a, -0.75 + 0.3 * b, 0.55])
            m = 1 + (a * 5 + b) % 9
            pts.append(c + rng.uniform(0, 0.09, (m, 3)))
    pts = np.concatenate(pts)
    n_valid = len(pts)
    pts = np.concatenate([pts, np.zeros((N - n_valid, 3))]).astype(np.float32)
    valid = np.arange(N) < n_valid
    rd = rng.uniform(0, 1, N).astype(np.float32)
    res = jitted(CFG)(pts, valid, np.int32(1), rd)
    check_against_oracle(CFG, res, pts, valid, 1, rd)
    assert int(res.clusters) == 25 and int(res.clusters_dropped) == 25 - CFG.max_clusters
    assert int(res.clustered) < n_valid


def test_voxel_overflow_is_counted(jitted):
    cfg = dataclasses.replace(CFG, max_voxels=300)
    rng = np.random.default_rng(5)
    pts = rng.uniform([-0.8, -0.8, 0], [0.8, 0.8, 1.2], (N, 3)).astype(np.float32)
    valid = rng.random(N) < 0.7
    rd = rng.uniform(0, 1, N).astype(np.float32)
    res = jitted(cfg)(pts, valid, np.int32(1), rd)
    assert int(res.voxels_dropped) > 0
    check_against_oracle(cfg, res, pts, valid, 1, rd)


def test_full_grid_fits_when_sized():
    cfg = Config(voxel_size=0.1, grid_origin=(0.0, 0.0, 0.0), grid_shape=(6, 5, 4), max_voxels=120,
                 max_clusters=4)
    i, j, k = np.indices(cfg.grid_shape).reshape(3, -1)
    pts = ((np.stack([i, j, k], 1) + 0.5) * 0.1).astype(np.float32)
    res = jax.jit(lambda p, v: cluster_points(p, v, 1, cfg))(pts, np.ones(len(pts), bool))
    assert int(res.clusters) == 1 and int(res.table.n_voxels[0]) == 120 and int(res.voxels_dropped) == 0
    small = dataclasses.replace(cfg, max_voxels=100)
    res = jax.jit(lambda p, v: cluster_points(p, v, 1, small))(pts, np.ones(len(pts), bool))
    assert int(res.voxels_dropped) == 20 and int(res.table.n_voxels[0]) == 100


def test_buckets_agree(jitted):
    """Library default buckets (several point and voxel sizes), the test buckets and the
    full-size branch alone give the same results, on inputs that land in each bucket: every
    label, count and flag identical; sums over points equal to float32 rounding (rtol 1e-6,
    a few ulps: the branches reduce over different padded sizes, and XLA fixes no order for
    a float reduction, so the last bit may differ with how it fuses them)."""
    from jaxtrack.cluster import POINT_BUCKETS, VOXEL_BUCKETS
    small = ((64, 512), (64, 256))
    for n_valid in (30, 300, 1500):
        pts, valid, rd = blobs(21 + n_valid, n_valid, spread=0.2)
        ref = jitted(CFG)(pts, valid, np.int32(4), rd)
        for b in (small, ((), ()), (POINT_BUCKETS, VOXEL_BUCKETS)):
            got = jitted(CFG, b)(pts, valid, np.int32(4), rd)
            jax.tree_util.tree_map(_same_up_to_rounding, ref, got)


def _same_up_to_rounding(a, b):
    a, b = np.asarray(a), np.asarray(b)
    if np.issubdtype(a.dtype, np.floating):
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-9)
    else:
        np.testing.assert_array_equal(b, a)


def test_jit_equals_eager(jitted):
    pts, valid, rd = blobs(4, 500)
    a = jitted(CFG, ((), ()))(pts, valid, np.int32(4), rd)
    b = run(CFG, pts, valid, np.int32(4), rd, ((), ()))
    jax.tree_util.tree_map(lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6), a, b)


def test_vmap_over_clouds_and_min_points(jitted):
    clouds = [blobs(s, n) for s, n in ((30, 100), (31, 900), (32, 1500))]
    mps = np.array([3, 20, 60], np.int32)
    P, Vm, R = (np.stack(x) for x in zip(*clouds))
    f = jax.jit(jax.vmap(lambda p, v, m, r: run(CFG, p, v, m, r), in_axes=(0, 0, 0, None)))
    batched = f(P, Vm, mps, R[0])
    for i in range(3):
        single = jitted(CFG)(P[i], Vm[i], mps[i], R[0])
        jax.tree_util.tree_map(lambda x, y, i=i: np.testing.assert_allclose(x[i], y, rtol=1e-6, atol=1e-6),
                               batched, single)
    g = jax.jit(jax.vmap(lambda p, v, m, r: run(CFG, p, v, m, r), in_axes=(None, None, 0, None)))
    g = g(P[1], Vm[1], mps, R[0])                                         # min_points only
    for i in range(3):
        single = jitted(CFG)(P[1], Vm[1], mps[i], R[0])
        np.testing.assert_array_equal(np.asarray(g.labels[i]), np.asarray(single.labels))


def test_no_recompilation_when_content_changes(jitted):
    g = jitted(CFG)
    for s, n in enumerate((0, 10, 300, 1200, 2000, 50)):
        pts, valid, rd = blobs(100 + s, n)
        jax.block_until_ready(g(pts, valid, np.int32(1 + s), rd))
    assert g._cache_size() == 1
