"""Uncertainty-aware gating, merges, fragments, view changes and time guards.

Each association rule is checked against a plain-Python transcription of the same rule on
hypothesis-generated tables (as test_associate.py does for Algorithm 1), then the rules are
exercised end to end through the clustering stage and the track life cycle.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxtrack import ClusterTable, Config, Params, TrackerState, associate, cluster, kalman, measure, tracks
from jaxtrack.types import TRACK_COASTING, TRACK_CONFIRMED, TRACK_TENTATIVE, VoxelTable

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
TOL = 1e-4           # float32 sums of squares of O(1) numbers vs float64 loops
T_S = 1.0 / 45.0


def _spd(rng, m):
    a = rng.normal(0, 0.05, (m, 3, 3))
    return np.einsum("mij,mkj->mik", a, a) + 1e-3 * np.eye(3)


def _clusters(rng, k, n_valid):
    c = rng.uniform(-0.5, 0.5, (k, 3)).astype(np.float32)
    half = rng.uniform(0.01, 0.1, (k, 3)).astype(np.float32)
    n = rng.integers(10, 300, k).astype(np.int32)
    valid = np.arange(k) < n_valid
    return ClusterTable(centroid=jnp.asarray(c), n_points=jnp.asarray(n), n_voxels=jnp.asarray(n),
                        volume=jnp.asarray(np.prod(2 * half, axis=1)), bbox_min=jnp.asarray(c - half),
                        bbox_max=jnp.asarray(c + half), robot_distance=jnp.full((k,), jnp.inf),
                        camera_points=jnp.asarray(n[:, None]), valid=jnp.asarray(valid))


# ------------------------------------------------------------------ gates vs plain Python


@SETTINGS
@given(seed=st.integers(0, 10_000), chi2=st.floats(1.0, 30.0), pad=st.floats(0.0, 0.1))
def test_mahalanobis_gates_match_loops(seed, chi2, pad):
    rng = np.random.default_rng(seed)
    m, k = 6, 8                     # fixed shapes (one compilation); masks vary the content
    pred = rng.uniform(-0.5, 0.5, (m, 3)).astype(np.float32)
    S = _spd(rng, m)
    lo = -rng.uniform(0.0, 0.1, (m, 3)).astype(np.float32)
    hi = rng.uniform(0.0, 0.1, (m, 3)).astype(np.float32)
    alive = rng.random(m) < 0.8
    cl = _clusters(rng, k, int(rng.integers(0, k + 1)))
    ap = Params().replace(gate_chi2=chi2, box_pad=pad).association
    Sinv = np.linalg.inv(S).astype(np.float32)
    logdet = np.log(np.linalg.det(S)).astype(np.float32)
    cost, gate = jax.jit(associate.mahalanobis_gates)(pred, Sinv, logdet, lo, hi, alive, cl, ap)
    cen, bmin, bmax, valid = (np.asarray(a, np.float64) for a in (cl.centroid, cl.bbox_min, cl.bbox_max, cl.valid))
    for r in range(m):
        for c in range(k):
            y = cen[c] - pred[r]
            d2 = float(y @ np.linalg.solve(S[r], y))
            overlap = all(pred[r, i] + lo[r, i] - pad <= bmax[c, i] and bmin[c, i] <= pred[r, i] + hi[r, i] + pad
                          for i in range(3))
            assert abs(float(cost[r, c]) - (d2 + logdet[r])) < TOL * max(1.0, d2)
            if abs(d2 - chi2) > 1e-3 * chi2:   # not at the float32 edge of the gate
                assert bool(gate[r, c]) == ((d2 < chi2 or overlap) and alive[r] and valid[c])


def _joiners(cost, gate, tc, confirmed):
    """(r, best, o): each confirmed track r without a cluster, its lowest-cost admissible
    cluster and that cluster's confirmed owner o."""
    m, k = gate.shape
    owner = {int(c): r for r, c in enumerate(tc) if c >= 0}
    for r in range(m):
        if not (confirmed[r] and tc[r] < 0 and gate[r].any()):
            continue
        best = min((c for c in range(k) if gate[r, c]), key=lambda c: (cost[r, c], c))
        o = owner.get(best)
        if o is not None and confirmed[o]:
            yield r, best, o


def _shared_oracle(cost, gate, tc, confirmed):
    m, k = gate.shape
    share = [-1] * m
    shared = [False] * k
    for r, best, _ in _joiners(cost, gate, tc, confirmed):
        share[r] = best
        shared[best] = True
    for r in range(m):
        if tc[r] >= 0 and shared[tc[r]]:
            share[r] = int(tc[r])
    return share, shared


@SETTINGS
@given(seed=st.integers(0, 10_000), density=st.floats(0.1, 0.9))
def test_shared_clusters_match_rule(seed, density):
    rng = np.random.default_rng(seed)
    m, k = 6, 6
    cost = rng.uniform(0, 10, (m, k)).astype(np.float32)
    gate = rng.random((m, k)) < density
    tc, _ = associate.assign(jnp.asarray(cost), jnp.asarray(gate), "greedy")
    tc = np.asarray(tc)
    confirmed = rng.random(m) < 0.7
    share, shared = jax.jit(associate.shared_clusters)(cost, gate, tc, confirmed)
    want_share, want_shared = _shared_oracle(cost, gate, tc, confirmed)
    assert list(np.asarray(share)) == want_share
    assert list(np.asarray(shared)) == want_shared


def _duplicate_oracle(cost, gate, tc, pred, half, history):
    """The duplicate rule as loops (associate.duplicate_tracks' docstring)."""
    confirmed, hits, age, missed = (np.asarray(a) for a in (history.confirmed, history.hits, history.age,
                                                             history.missed))
    m = gate.shape[0]
    owner = {int(c): r for r, c in enumerate(tc) if c >= 0}
    dup, takers, holds = set(), {}, set()
    for r, best, o in _joiners(cost, gate, tc, confirmed):
        if not all(abs(pred[r, i] - pred[o, i]) < max(half[r, i], half[o, i]) for i in range(3)):
            continue
        if hits[o] >= hits[r]:
            y, e = (r, o) if age[r] <= age[o] else (o, r)
            if hits[y] - (age[e] + 1 - hits[e]) >= 2:     # measured together twice or more
                holds.add(r)
            else:
                dup.add(r)
        elif age[o] <= missed[r]:
            takers.setdefault(best, r)            # the lowest joining slot takes the cluster
        else:
            holds.add(r)
    out = [int(c) for c in tc]
    for c, r in takers.items():
        out[r] = c
        dup.add(owner[c])
    for r in dup:
        out[r] = -1
    return out, [r in dup for r in range(m)], [r in holds for r in range(m)]


@SETTINGS
@given(seed=st.integers(0, 10_000), density=st.floats(0.1, 0.9), spread=st.floats(0.05, 0.6))
def test_duplicate_tracks_match_rule(seed, density, spread):
    rng = np.random.default_rng(seed)
    m, k = 8, 6
    cost = rng.uniform(0, 10, (m, k)).astype(np.float32)
    gate = rng.random((m, k)) < density
    tc = np.asarray(associate.assign(jnp.asarray(cost), jnp.asarray(gate), "greedy")[0])
    confirmed = rng.random(m) < 0.8
    hits = rng.integers(2, 12, m).astype(np.int32)
    age = hits + rng.integers(0, 6, m).astype(np.int32)
    missed = rng.integers(0, 8, m).astype(np.int32)
    pred = rng.uniform(-spread, spread, (m, 3)).astype(np.float32)
    half = rng.uniform(0.02, 0.3, (m, 3)).astype(np.float32)
    history = associate.TrackHistory(confirmed, hits, age, missed)
    got = jax.jit(associate.duplicate_tracks)(cost, gate, tc, pred, half, history)
    want = _duplicate_oracle(cost, gate, tc, pred, half, history)
    assert [list(np.asarray(g)) for g in got] == [list(w) for w in want]


def test_duplicate_tracks_under_vmap():
    """The rule batched over two tables equals it applied to each."""
    rng = np.random.default_rng(1)
    m, k = 6, 5
    args = [(rng.uniform(0, 10, (m, k)).astype(np.float32), rng.random((m, k)) < 0.6) for _ in range(2)]
    rows = []
    for cost, gate in args:
        tc = np.asarray(associate.assign(jnp.asarray(cost), jnp.asarray(gate), "greedy")[0])
        history = associate.TrackHistory(np.ones(m, bool), rng.integers(2, 9, m).astype(np.int32),
                                         rng.integers(2, 12, m).astype(np.int32), rng.integers(0, 8, m).astype(np.int32))
        rows.append((cost, gate, tc, rng.uniform(-0.1, 0.1, (m, 3)).astype(np.float32), np.full((m, 3), 0.2, np.float32),
                     history))
    batched = [jax.tree_util.tree_map(lambda *a: np.stack(a), *col) for col in zip(*rows)]
    got = jax.vmap(associate.duplicate_tracks)(*batched)
    for i, row in enumerate(rows):
        for g, w in zip(got, associate.duplicate_tracks(*row)):
            assert list(np.asarray(g[i])) == list(np.asarray(w))


@SETTINGS
@given(seed=st.integers(0, 10_000), density=st.floats(0.05, 0.6))
def test_fragment_owners_match_rule(seed, density):
    """A left-over cluster that exactly one measured track admits is its fragment -- with
    sizes, only if it is no larger than the piece measuring that track (oracle: the rule
    in plain Python, under jit)."""
    rng = np.random.default_rng(seed)
    m, k = 6, 8
    gate = rng.random((m, k)) < density
    used = rng.random(k) < 0.4
    measured = rng.random(m) < 0.7
    n_cluster = rng.integers(1, 400, k).astype(np.int32)
    n_track = np.where(measured, rng.integers(1, 400, m), 0).astype(np.int32)
    got = np.asarray(jax.jit(associate.fragment_owners)(gate, used, measured))
    sized = np.asarray(jax.jit(associate.fragment_owners)(gate, used, measured, (n_cluster, n_track)))
    for c in range(k):
        adm = [r for r in range(m) if gate[r, c]]
        want = adm[0] if (not used[c] and len(adm) == 1 and measured[adm[0]]) else -1
        assert got[c] == want
        assert sized[c] == (want if want >= 0 and n_cluster[c] <= n_track[want] else -1)


@SETTINGS
@given(seed=st.integers(0, 10_000), n_share=st.integers(0, 3))
def test_split_voxels_match_rule(seed, n_share):
    rng = np.random.default_rng(seed)
    m, v = 5, 64
    grid_origin, grid_shape, vs = (-1.0, -1.0, 0.0), (40, 40, 40), 0.05
    cells = rng.choice(40 * 40 * 40, v, replace=False).astype(np.int32)
    count = rng.integers(0, 20, v).astype(np.int32)
    clus = rng.integers(-1, 3, v).astype(np.int32)
    vox = VoxelTable(cell=jnp.asarray(cells), count=jnp.asarray(count), cluster=jnp.asarray(clus))
    share = np.full(m, -1, np.int32)
    slots = rng.choice(m, n_share, replace=False)
    share[slots] = rng.integers(0, 3, n_share)
    pred = rng.uniform(-1, 1, (m, 3)).astype(np.float32) + [0, 0, 1]
    lo = -rng.uniform(0, 0.3, (m, 3)).astype(np.float32)
    hi = rng.uniform(0, 0.3, (m, 3)).astype(np.float32)
    f = jax.jit(lambda *a: associate.split_voxels(*a, grid_origin=grid_origin, grid_shape=grid_shape, voxel_size=vs))
    got = f(vox, share, pred, lo, hi)
    centres = np.asarray(associate.voxel_centres(jnp.asarray(cells), grid_origin, grid_shape, vs), np.float64)
    acc = {r: [] for r in range(m)}
    for i in range(v):
        cand = [r for r in range(m) if share[r] >= 0 and share[r] == clus[i] and count[i] > 0]
        if not cand:
            continue

        def score(r, i=i):
            out = np.maximum(np.maximum(pred[r] + lo[r] - centres[i], centres[i] - pred[r] - hi[r]), 0.0)
            return (float(out @ out) + 1e-3 * float(np.sum((centres[i] - pred[r]) ** 2)), r)

        acc[min(cand, key=score)].append(i)
    for r in range(m):
        n = sum(int(count[i]) for i in acc[r])
        assert int(got.n_points[r]) == n
        if n:
            w = np.array([count[i] for i in acc[r]], np.float64)
            np.testing.assert_allclose(got.centroid[r], (w[:, None] * centres[acc[r]]).sum(0) / w.sum(), atol=TOL)
            np.testing.assert_allclose(got.bbox_min[r], centres[acc[r]].min(0) - vs / 2, atol=TOL)


# ------------------------------------------------------------------ filter pieces


def test_view_change_and_anchored_update():
    view = jnp.asarray([[1.0, 0.0], [1.0, 0.0], [0.5, 0.5]])
    cam = jnp.asarray([[0, 17], [180, 0], [50, 50]], jnp.int32)
    vc = tracks.view_change(view, jnp.asarray([214, 200, 100]), cam, jnp.asarray([17, 180, 100]))
    # full handover (TV distance 1), 10 % fewer points, no change
    np.testing.assert_allclose(vc, [1.0, 0.1, 0.0], atol=1e-6)
    fp = Params().replace(r_diag=[1e-4] * 3, q_diag=[1e-6] * 3 + [0.1] * 3).filter
    x = jnp.asarray([[0.0, 0.0, 1.0, 0.5, 0.0, 0.0]])
    P = jnp.diag(jnp.asarray([1e-4] * 3 + [0.1] * 3))[None]
    x, P = kalman.predict(x, P, 2 * T_S, fp)                          # position-velocity correlation
    z = jnp.asarray([[0.15, 0.0, 1.0]])
    xa, Pa = kalman.update(x, P, z, jnp.ones(1, bool), fp, anchor=jnp.ones(1))
    np.testing.assert_allclose(xa[0, :3], z[0], atol=1e-5)          # re-anchored onto the new view
    np.testing.assert_allclose(xa[0, 3:], x[0, 3:], atol=1e-6)      # the jump never reached the velocity
    xp, _ = kalman.update(x, P, z, jnp.ones(1, bool), fp, anchor=jnp.zeros(1))
    x0, _ = kalman.update(x, P, z, jnp.ones(1, bool), fp)
    np.testing.assert_allclose(xp, x0, atol=1e-7)
    assert float(xp[0, 3]) > 1.0                                     # plain update: a velocity spike


def test_non_finite_and_backward_stamps_never_reach_the_state():
    cfg = Config(num_cameras=0, max_points=1, max_tracks=4, max_clusters=4)
    cl = _clusters(np.random.default_rng(0), 4, 2)
    step = jax.jit(tracks.step, static_argnames="config")
    s = TrackerState.init(4)
    s, _, c0 = step(Params(), s, cl, 0.0, cfg)
    for bad in (np.nan, np.inf, -1.0):
        s, tab, c = step(Params(), s, cl, np.float32(bad), cfg)
        assert int(c.dt_invalid) == 1
        for leaf in jax.tree_util.tree_leaves(s):
            assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
        assert list(np.asarray(tab.id[:2])) == [0, 1]       # same ids: nothing re-born
    s, _, c = step(Params(), s, cl, np.float32(T_S), cfg)
    assert int(c.dt_invalid) == 0


# ------------------------------------------------------------------ end to end


ROBUST = dict(gating="mahalanobis", split_merges=True)


def _scene_config(**kw):
    return Config(num_cameras=0, max_points=4096, voxel_size=0.05, grid_origin=(-1.0, -1.0, 0.0),
                  grid_shape=(40, 40, 40), max_voxels=1024, max_clusters=8, max_tracks=8, **kw)


def _box_points(center, size, rng, n=300):
    return (np.asarray(center) + (rng.random((n, 3)) - 0.5) * np.asarray(size)).astype(np.float32)


def _frame_points(parts, cap=4096):
    pts = np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)
    out = np.zeros((cap, 3), np.float32)
    out[: len(pts)] = pts
    valid = np.arange(cap) < len(pts)
    return jnp.asarray(out), jnp.asarray(valid)


#: the clustering + track step of these scenes, one jitted function per (config, variant), the
#: parameters traced (as in the tracker): tests that differ only in parameters share a program
_SCENE_STEPS: dict = {}


def _scene_step(cfg, near_robot: bool = False, hidden: bool = False):
    """jit((params, state, points, valid, stamp) -> ((state, table, counts), n_clusters)).
    ``near_robot``: the robot is the plane x = 0 (robot distance = x); ``hidden``: every
    predicted position counts as seen only by a silent camera (``hidden_fn``)."""
    key = (cfg, near_robot, hidden)
    if key not in _SCENE_STEPS:
        fn = (lambda pos: jnp.ones(pos.shape[:1], bool)) if hidden else None

        def one(params, s, pts, valid, t):
            rd = pts[:, 0] if near_robot else None
            res = cluster.cluster_points(pts, valid, params.perception.min_cluster_points, cfg, robot_distance=rd)
            return tracks.step(params, s, res.table, t, cfg, voxels=res.voxels, hidden_fn=fn), res.clusters

        _SCENE_STEPS[key] = jax.jit(one)
    return _SCENE_STEPS[key]


def _run(cfg, params, frames, **variant):
    """frames: [(stamp, [points (n,3)])] -> [(TrackTable, TrackCounts, n_clusters)]."""
    one = _scene_step(cfg, **variant)
    s = TrackerState.init(cfg.max_tracks, cfg.num_sources)
    out = []
    for t, parts in frames:
        (s, tab, c), n_clusters = one(params, s, *_frame_points(parts), jnp.float32(t))
        out.append((tab, c, int(n_clusters)))
    return out, s


ROBUST_PARAMS = Params().replace(r_diag=[1e-4] * 3, p0_pos=1e-4, p0_vel=4.0, q_diag=[1e-6] * 3 + [0.1] * 3,
                                 max_coast=0.5, max_coast_tentative=0.05)


@pytest.mark.parametrize("robust", [True])
def test_merge_and_split_keep_both_ids(robust):
    """Two 12 cm boxes approach along x, touch (one voxel component for several frames) and
    part. With split_merges both tracks keep their ids and are measured on their own halves
    in every merged frame; without, the merged cluster updates one track (pulled to the
    middle) and the other only coasts."""
    rng = np.random.default_rng(3)
    frames = []
    for i in range(40):
        gap = abs(20 - i) * 0.012                                      # 0.24 m apart -> touching -> apart
        x = 0.06 + gap / 2
        frames.append((i * T_S, [_box_points([-x, 0.0, 0.5], [0.12] * 3, rng),
                                 _box_points([x, 0.0, 0.5], [0.12] * 3, rng)]))
    cfg = _scene_config(**ROBUST) if robust else _scene_config(gating="mahalanobis")
    out, _ = _run(cfg, ROBUST_PARAMS, frames)
    merged = [i for i, (_, _, n) in enumerate(out) if n == 1]
    assert len(merged) >= 5                                             # the scene really merges
    ids = [sorted(int(j) for j in tab.id if j >= 0) for tab, _, _ in out]
    if robust:
        assert all(x == [0, 1] for x in ids[2:]), ids
        assert sum(int(c.split) for _, c, _ in out) >= len(merged)
        # each track is measured on its own half during the merge
        tab, _, _ = out[merged[len(merged) // 2]]
        xs = sorted(float(p[0]) for p, j in zip(tab.position, tab.id) if j >= 0)
        assert xs[0] < -0.03 and xs[1] > 0.03
        assert all(int(st_) == TRACK_CONFIRMED for k in merged for st_ in out[k][0].status[:2])
    else:
        assert any(TRACK_COASTING in [int(x) for x in out[k][0].status[:2]] for k in merged)


def test_a_track_coasting_through_another_objects_extent_takes_nothing_from_it():
    """A large box moving at 1.5 m/s vanishes (it left the cameras); its track coasts on
    through a small static box that was born later and has fewer hits. The small box's
    track was measured while the large one was still measured elsewhere, so it is not a
    second track of the same object: it keeps its cluster and its id; the coasting track
    only coasts, then dies."""
    rng = np.random.default_rng(5)
    frames = []
    for i in range(50):
        parts = []
        if i < 20:
            parts.append(_box_points([-1.0 + 1.5 * i * T_S, 0.0, 0.5], [0.3] * 3, rng))
        if i >= 12:
            parts.append(_box_points([0.0, 0.0, 0.5], [0.1] * 3, rng, n=150))
        frames.append((i * T_S, parts))
    out, _ = _run(_scene_config(**ROBUST), ROBUST_PARAMS, frames)
    small = []
    for tab, _, _ in out[14:]:
        near = [int(j) for j, p, st_ in zip(tab.id, tab.position, tab.status)
                if j >= 0 and int(st_) == TRACK_CONFIRMED and abs(float(p[0])) < 0.03]
        small.append(near)
    assert all(len(x) == 1 for x in small), small
    assert len({x[0] for x in small}) == 1, small             # one id for the small box throughout
    # after the large box vanished, no other track is measured (the coasting one took nothing)
    assert all(sum(int(st_) in (TRACK_CONFIRMED, TRACK_TENTATIVE) for st_ in tab.status) <= 1 for tab, _, _ in out[21:])


def test_fragments_fold_into_one_track():
    """A 30 cm bar whose middle vanishes (cut by the robot filter) for 10 frames: the two
    pieces keep updating the one track; no new id is born."""
    rng = np.random.default_rng(4)
    frames = []
    for i in range(30):
        x = 0.2 * i * T_S
        if 10 <= i < 20:
            parts = [_box_points([x - 0.11, 0, 0.5], [0.08, 0.1, 0.1], rng, 150),
                     _box_points([x + 0.11, 0, 0.5], [0.08, 0.1, 0.1], rng, 150)]
        else:
            parts = [_box_points([x, 0, 0.5], [0.3, 0.1, 0.1], rng, 400)]
        frames.append((i * T_S, parts))
    out, _ = _run(_scene_config(**ROBUST), ROBUST_PARAMS, frames)
    assert out[12][2] == 2                                              # really two pieces
    ids = {int(j) for tab, _, _ in out for j in tab.id if j >= 0}
    assert ids == {0}
    assert sum(int(c.fragments) for _, c, _ in out) >= 9
    st_ = [int(tab.status[0]) for tab, _, _ in out]
    assert all(s == TRACK_CONFIRMED for s in st_[3:])


def _newcomer_x(i, gap):
    """x of the tracked 10 cm box b (+0.5 m/s) and of the newcomer a (from frame 12, ``gap``
    m behind b's centre, leaving at -1 m/s) in frame ``i``."""
    xb = -0.3 + 0.5 * i * T_S
    return xb, xb - gap - 1.0 * (i - 12) * T_S


def newcomer_scene(seed, gap, size, n):
    """36 frames: box b (150 points) tracked, then a newcomer a of ``size`` m and ``n`` points
    entering touching it; the tracker's outputs (jaxtrack.resegment's scenes)."""
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(36):
        xb, xa = _newcomer_x(i, gap)
        parts = [_box_points([xb, 0.0, 0.5], [0.1] * 3, rng, 150)]
        if i >= 12:
            parts.append(_box_points([xa, 0.0, 0.5], [size] * 3, rng, n))
        frames.append((i * T_S, parts))
    return _run(_scene_config(**ROBUST), ROBUST_PARAMS, frames)[0]


def assert_both_tracked(out, gap):
    """From frame 13 on, b under id 0 and a under one other id, both confirmed within 5 cm."""
    for i, (tab, _, _) in enumerate(out[13:], start=13):
        on = [[int(j) for j, p, st_ in zip(tab.id, tab.position, tab.status)
               if j >= 0 and int(st_) == TRACK_CONFIRMED and abs(float(p[0]) - x) < 0.05]
              for x in _newcomer_x(i, gap)]
        assert on[0] == [0] and len(on[1]) == 1 and on[1][0] != 0, (i, on)


def test_an_object_entering_merged_with_a_tracked_one_gets_its_own_track():
    """A 10 cm box b moves at +0.5 m/s along x, tracked; a larger box a (12 cm, twice the
    points) appears touching it (one voxel component for three frames), then leaves at
    -1 m/s. b's track cuts the merged cluster along its predicted box (jaxtrack.resegment):
    a is born from the part outside in its first frame, b stays on b under its old id.
    Without the cut the merged centroid (two thirds of the way to a) moved b's track onto
    a, and b's own cluster, the smaller left-over inside the track's grown box, folded into
    it as a fragment: b was never tracked again."""
    out = newcomer_scene(6, gap=0.11, size=0.12, n=300)
    assert out[12][2] == 1 and out[30][2] == 2                          # merged at entry, apart later
    merged = [i for i, (_, _, n) in enumerate(out) if n == 1 and i >= 12]
    assert all(int(out[i][1].split) == 1 for i in merged)              # each merged frame is cut
    assert int(out[12][1].tracks_born) == 1                             # a is born at entry
    assert_both_tracked(out, gap=0.11)


def test_coasting_status_and_life_in_seconds():
    """An object hidden for 0.3 s coasts (status COASTING, time_since_update grows) and is
    re-acquired with its id; the same scene at 30 fps gives the same life cycle."""
    rng = np.random.default_rng(5)
    for fps in (45.0, 30.0):
        dt = 1.0 / fps
        frames = []
        for i in range(int(1.2 * fps)):
            t = i * dt
            hidden = 0.4 <= t < 0.7
            frames.append((t, [] if hidden else [_box_points([0.5 * t - 0.3, 0, 0.5], [0.1] * 3, rng)]))
        out, _ = _run(_scene_config(**ROBUST), ROBUST_PARAMS, frames)
        ids = {int(j) for tab, _, _ in out for j in tab.id if j >= 0}
        assert ids == {0}, fps
        hid = [k for k, (t, p) in enumerate(frames) if not p]
        assert all(int(out[k][0].status[0]) == TRACK_COASTING for k in hid)
        tsu = [float(out[k][0].time_since_update[0]) for k in hid]
        assert tsu == sorted(tsu) and abs(tsu[-1] - len(hid) * dt) < 1e-4
        assert int(out[hid[-1] + 1][0].status[0]) == TRACK_CONFIRMED


# ------------------------------------------------------------------ views cut off at an edge


def _edges_oracle(depth, finite, voxel):
    """Plain loops: image border, or a 4-neighbour nearer than this pixel by > 2 voxels."""
    c, h, w = depth.shape
    out = np.zeros((c, h, w), bool)
    for k in range(c):
        for i in range(h):
            for j in range(w):
                if i in (0, h - 1) or j in (0, w - 1):
                    out[k, i, j] = True
                    continue
                d = depth[k, i, j] if finite[k, i, j] else np.inf
                for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
                    if finite[k, a, b] and depth[k, a, b] < d - 2 * voxel:
                        out[k, i, j] = True
    return out.reshape(-1)


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_view_edges_match_loops(seed):
    from jaxtrack.pipeline import view_edges

    rng = np.random.default_rng(seed)
    cfg = Config(num_cameras=2, image_height=7, image_width=9, voxel_size=0.05)
    depth = rng.choice([0.8, 0.93, 1.0, 1.06, 1.5], size=(2, 7, 9)).astype(np.float32)
    finite = rng.random((2, 7, 9)) > 0.15
    got = jax.jit(lambda z, f: view_edges(z, f, cfg))(jnp.asarray(depth.reshape(-1)), jnp.asarray(finite.reshape(-1)))
    np.testing.assert_array_equal(np.asarray(got), _edges_oracle(depth, finite, 0.05))


def _flying_oracle(depth, finite, focal, angle, noise):
    """Plain loops of the mixed-pixel rule: a seen pixel whose depth differs from both
    neighbours along its row, or both along its column, by more than
    ``z * (tan(angle) / f + 3 sqrt(2) noise)``; a neighbour without a return differs, one off
    the image does not; angle 90 never fires."""
    c, h, w = depth.shape
    out = np.zeros((c, h, w), bool)
    if angle >= 90:
        return out.reshape(-1)
    for k in range(c):
        for i in range(h):
            for j in range(w):
                if not finite[k, i, j]:
                    continue
                d = float(depth[k, i, j])
                for pair, f in ((((i, j - 1), (i, j + 1)), focal[0]), (((i - 1, j), (i + 1, j)), focal[1])):
                    t = d * (math.tan(math.radians(angle)) / f + 3 * math.sqrt(2) * noise)
                    jumps = []
                    for a, b in pair:
                        if not (0 <= a < h and 0 <= b < w):
                            jumps.append(False)
                        else:
                            jumps.append(not finite[k, a, b] or abs(float(depth[k, a, b]) - d) > t)
                    out[k, i, j] |= all(jumps)
    return out.reshape(-1)


_POINT_CODES_CFG = Config(num_cameras=3, image_height=7, image_width=9, max_points=11, voxel_size=0.05)
_POINT_CODES_FN = {}


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_point_codes_at_any_index_match_loops(seed):
    """``pipeline.point_codes`` (what the step computes for its compacted candidates: source,
    view edge, margin and the mixed-pixel flag, read at each point's flat index) against the
    loop oracles of the view edges (``_edges_oracle``) and of the mixed-pixel rule
    (``_flying_oracle``, fx != fy, the filter's angle drawn, 90 = off) and the margin formula
    in numpy, at every index in a shuffled order with repeats; NaN and 0 depths, a masked
    camera and a point-cloud part included. The whole-plane path (``candidate_codes(full=True)``,
    the last bucket) gives the same."""
    from jaxtrack import Frame, pipeline

    cfg = _POINT_CODES_CFG
    c, h, w, m = 3, 7, 9, 11
    rng = np.random.default_rng(seed)
    depth = rng.choice([0.8, 0.93, 1.0, 1.06, 1.5, 0.0, np.nan], size=(c, h, w),
                       p=[0.18, 0.18, 0.18, 0.18, 0.18, 0.05, 0.05]).astype(np.float32)
    cam_ok = rng.random(c) > 0.3
    frame = Frame(stamp=jnp.float32(0.0), joints=jnp.zeros(0, jnp.float32), depth=jnp.asarray(depth),
                  intrinsics=jnp.tile(jnp.asarray([[5.0, 7.0, 4.0, 3.0]]), (c, 1)),
                  extrinsics=jnp.tile(jnp.eye(4)[None], (c, 1, 1)), camera_valid=jnp.asarray(cam_ok),
                  points=jnp.zeros((m, 3), jnp.float32), valid=jnp.ones(m, bool))
    angle = float(rng.choice([5.0, 20.0, 45.0, 90.0]))   # thresholds of 4-9 cm .. 1.1 m at 1 m, and off
    pp = dataclasses.replace(Params().perception, robot_margin=jnp.float32(0.02), robot_sigmas=jnp.float32(2.0),
                             depth_noise=jnp.float32(0.01), flying_angle=jnp.float32(angle))
    finite = np.isfinite(depth) & (depth > 0) & cam_ok[:, None, None]
    want_edge = np.concatenate([_edges_oracle(depth, finite, 0.05), np.zeros(m, bool)])
    want_src = np.concatenate([np.repeat(np.arange(c), h * w), np.full(m, c)])
    want_code = want_src + cfg.num_sources * want_edge
    z = np.concatenate([np.where(finite, depth, 0.0).reshape(-1), np.zeros(m)])
    want_margin = 0.02 + 2.0 * 0.01 * z
    want_flying = np.concatenate([_flying_oracle(depth, finite, (5.0, 7.0), angle, 0.01), np.zeros(m, bool)])
    n = cfg.total_points
    idx = np.concatenate([rng.permutation(n), rng.integers(0, n, 17)]).astype(np.int32)
    if "fn" not in _POINT_CODES_FN:  # one compilation for every example
        _POINT_CODES_FN["fn"] = jax.jit(lambda p, f, i: pipeline.point_codes(p, f, i, cfg))
        _POINT_CODES_FN["full"] = jax.jit(lambda p, f: pipeline.candidate_codes(
            p, f, jnp.arange(n + 5, dtype=jnp.int32), cfg, full=True))
    code, margin, flying = _POINT_CODES_FN["fn"](pp, frame, jnp.asarray(idx))
    cand = finite.reshape(-1)[np.minimum(idx, c * h * w - 1)] | (idx >= c * h * w)  # what can reach the body
    np.testing.assert_array_equal(np.asarray(code)[cand], want_code[idx][cand])
    np.testing.assert_allclose(np.asarray(margin)[cand], want_margin[idx][cand], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(flying)[cand], want_flying[idx][cand])
    full_code, full_margin, full_flying = _POINT_CODES_FN["full"](pp, frame)
    ok = np.concatenate([finite.reshape(-1), np.ones(m, bool)])
    np.testing.assert_array_equal(np.asarray(full_code)[:n][ok], want_code[ok])
    np.testing.assert_allclose(np.asarray(full_margin)[:n][ok], want_margin[ok], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(full_flying)[:n][ok], want_flying[ok])


def test_cluster_table_counts_and_averages_edge_points():
    """Oracle: numpy mean of the flagged points of each cluster, matched by centroid."""
    rng = np.random.default_rng(3)
    cfg = Config(num_cameras=0, max_points=512, grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 40),
                 voxel_size=0.05, max_clusters=8)
    a = rng.uniform(-0.05, 0.05, (200, 3)) + [-0.4, 0.0, 0.5]
    b = rng.uniform(-0.05, 0.05, (150, 3)) + [0.4, 0.2, 0.8]
    pts = np.zeros((512, 3), np.float32)
    pts[:350] = np.concatenate([a, b])
    valid = np.arange(512) < 350
    edge = valid & (pts[:, 0] > np.where(np.arange(512) < 200, -0.42, 0.43))
    res = jax.jit(lambda p, v, e: cluster.cluster_points(p, v, 5, cfg, views=cluster.PointViews(edge=e)))(
        pts, valid, edge)
    t = res.table
    for blob in (slice(0, 200), slice(200, 350)):
        k = int(np.argmin(np.linalg.norm(np.asarray(t.centroid) - pts[blob].mean(0), axis=1)))
        e = edge[blob]
        assert int(t.edge_points[k]) == int(e.sum())
        np.testing.assert_allclose(np.asarray(t.edge_centroid[k]), pts[blob][e].mean(0), atol=1e-5)  # float32 sums


def _meas(c, lo, hi, edge_c, n_edge, cov=None):
    m = c.shape[0]
    cov = np.zeros((m, 3, 3)) if cov is None else cov
    return measure.Measurement(has=jnp.ones(m, bool), centroid=jnp.asarray(c, jnp.float32), n_points=jnp.full(m, 50),
                              volume=jnp.zeros(m), bbox_min=jnp.asarray(lo, jnp.float32),
                              bbox_max=jnp.asarray(hi, jnp.float32), camera_points=jnp.full((m, 1), 50),
                              cluster=jnp.zeros(m, jnp.int32), edge_points=jnp.asarray(n_edge, jnp.float32),
                              edge_centroid=jnp.asarray(edge_c, jnp.float32), covariance=jnp.asarray(cov, jnp.float32),
                              shape_cov=jnp.zeros((m, 3, 3)), shape_m3=jnp.zeros((m, 3)), shape_m4=jnp.zeros(m))


def test_cluster_table_covariance_matches_numpy():
    """``ClusterTable.covariance`` against numpy's population covariance of each cluster's
    points (``np.cov(..., bias=True)``), under jit; 1e-6 m^2 (float32 two-pass sums)."""
    rng = np.random.default_rng(11)
    cfg = _scene_config()
    a = _box_points([-0.4, 0.0, 0.5], [0.1, 0.2, 0.05], rng, 200)
    b = _box_points([0.4, 0.2, 0.8], [0.15, 0.1, 0.1], rng, 150)
    pts = np.zeros((512, 3), np.float32)
    pts[:350] = np.concatenate([a, b])
    valid = np.arange(512) < 350
    t = jax.jit(lambda p, v: cluster.cluster_points(p, v, 5, cfg))(pts, valid).table
    for blob in (slice(0, 200), slice(200, 350)):
        k = int(np.argmin(np.linalg.norm(np.asarray(t.centroid) - pts[blob].mean(0), axis=1)))
        np.testing.assert_allclose(np.asarray(t.covariance[k]), np.cov(pts[blob].T.astype(np.float64), bias=True),
                                   atol=1e-6)
    assert not np.any(np.asarray(t.covariance)[~np.asarray(t.valid)])


def _cut_rule(c, ec, ne, spread, cov, gain):
    """float64 transcription of ``measure.cut_anchored``: (z (3,), h) for one measurement."""
    d = ec - c
    if ne <= 0 or np.linalg.norm(d) <= 1e-6:
        return c.copy(), 0.0
    n = d / np.linalg.norm(d)
    view = max(n @ cov @ n, 0.0)
    h = math.sqrt(3.0 * max(n @ spread @ n, view))
    b = max(min(h - n @ d, h - math.sqrt(3.0 * view)), 0.0)
    return c + min(max(gain, 0.0), 1.0) * b * n, h


@SETTINGS
@given(seed=st.integers(0, 10_000), gain=st.floats(0.0, 1.5))
def test_cut_anchored_matches_rule(seed, gain):
    """``measure.cut_anchored`` against the float64 rule (:func:`_cut_rule`) under jit.
    Tolerance 1e-5 m plus the float32 rounding of the direction (see the cut-noise test)."""
    rng = np.random.default_rng(seed)
    m = 6
    c = rng.uniform(-1, 1, (m, 3))
    ec = c + rng.normal(0, 0.05, (m, 3))
    ec[0] = c[0]                                     # cut points on the centroid: no direction
    ne = rng.integers(0, 3, m)
    spread, cov = _spd(rng, m) * 0.1, _spd(rng, m) * 0.05
    z, h = jax.jit(measure.cut_anchored)(_meas(c, c - 0.1, c + 0.1, ec, ne, cov), jnp.asarray(spread, jnp.float32), gain)
    for i in range(m):
        zw, hw = _cut_rule(c[i], ec[i], ne[i], spread[i], cov[i], gain)
        rel = 8 * np.finfo(np.float32).eps * (np.linalg.norm(c[i]) + np.linalg.norm(ec[i])) / max(
            np.linalg.norm(ec[i] - c[i]), 1e-6)
        assert abs(float(h[i]) - hw) < 1e-5 + rel * hw
        np.testing.assert_allclose(np.asarray(z[i]), zw, atol=1e-5 + rel * hw)


def _slab_view(true_c, half, cut_x, rng, n=4000):
    """Points of a uniform 2*half box centred at ``true_c``, seen up to the plane x = cut_x
    (the view's border: the points within 2 mm of it, a pixel's width, are its cut points),
    sampled symmetrically about the box's y and z axes, as a camera's pixel grid sees it:
    the cut points' mean lies on the axis, so the direction to them is exactly +x."""
    q = rng.uniform(-half, half, (n // 4, 3))
    q = np.concatenate([q * s for s in ([1, 1, 1], [1, -1, 1], [1, 1, -1], [1, -1, -1])])
    p = true_c + q
    p = p[p[:, 0] <= cut_x]
    edge = p[:, 0] > cut_x - 0.002
    return p, edge


@pytest.mark.parametrize("seen", [0.03, 0.08, 0.13])
def test_a_cut_view_is_measured_beyond_its_cut(seen):
    """A 0.16 m box leaving the view along +x, ``seen`` metres of it visible (a sliver, half,
    most), cut off at x = 0; the track remembers the whole box's covariance. Oracle: the true
    centre. The centroid is up to 6.5 cm off along the cut, the measurement within 5 mm of
    the centre along x, and y, z are the centroid's (not cut). The tolerance: the
    measurement is ``2 centroid - cut + h`` along x, so twice the centroid's sampling error
    (3 sigma of the half-seen view's ``0.023 m / sqrt(n)``: 1.5 mm at n = 2,000), the cut points' 1 mm inside
    the cut (a 2 mm band) and the remembered reach's error (4,000 points: under 1 mm)."""
    rng = np.random.default_rng(3)
    half = 0.08
    true_c = np.array([half - seen, 0.2, 1.0])
    whole = true_c + rng.uniform(-half, half, (4000, 3))
    p, edge = _slab_view(true_c, half, 0.0, rng)
    cen = p.mean(0)
    meas = _meas(cen[None], p.min(0)[None], p.max(0)[None], p[edge].mean(0)[None], [int(edge.sum())],
                 np.cov(p.T, bias=True)[None])
    z, h = jax.jit(measure.cut_anchored)(meas, jnp.asarray(np.cov(whole.T, bias=True)[None], jnp.float32), 1.0)
    assert abs(cen[0] - true_c[0]) > 0.5 * (half - seen / 2) - 0.005
    assert abs(float(z[0, 0]) - true_c[0]) < 0.005
    np.testing.assert_allclose(np.asarray(z[0, 1:]), cen[1:], atol=1e-5)   # across the cut: the centroid's
    assert abs(float(h[0]) - half) < 0.002                                 # the box's half-extent along x


def test_a_view_that_lacks_nothing_is_not_moved():
    """The centroid is the measurement (1e-7 m) for a view whose cut points lie as far from
    its centroid as the object reaches (the cut just touches it), one without cut points,
    and one whose cut points sit in the middle of a view as wide as the remembered object
    (one camera's border across an object another camera sees whole): its spread along the
    cut shows nothing is missing. A narrower view with the same cut points is moved."""
    whole = np.diag([0.08**2 / 3] * 3)
    narrow = np.diag([0.04**2 / 3, 0.08**2 / 3, 0.08**2 / 3])
    c = np.zeros((4, 3))
    ec = np.array([[0.08 * 1.01, 0.0, 0.0], [0.03, 0.0, 0.0], [0.01, 0.0, 0.0], [0.01, 0.0, 0.0]])
    cov = np.stack([whole, whole, whole, narrow])
    z, _ = measure.cut_anchored(_meas(c, c - 0.08, c + 0.08, ec, [10, 0, 10, 10], cov),
                               jnp.asarray(np.stack([whole] * 4), jnp.float32), 1.0)
    np.testing.assert_allclose(np.asarray(z[:3]), c[:3], atol=1e-7)
    assert abs(float(z[3, 0]) - 0.04) < 1e-6     # min(0.08 - 0.01, 0.08 - 0.04): its narrowing


def _table_of(parts, k=8, edge=None):
    """A ClusterTable of the point sets ``parts`` (numpy centroids, boxes, covariances);
    ``edge``: per part (number of cut points, their mean) or None."""
    c = np.zeros((k, 3), np.float32)
    cov = np.zeros((k, 3, 3), np.float32)
    lo, hi, ec = np.zeros((k, 3), np.float32), np.zeros((k, 3), np.float32), np.zeros((k, 3), np.float32)
    n, en = np.zeros(k, np.int32), np.zeros(k, np.int32)
    for i, p in enumerate(parts):
        c[i], cov[i], lo[i], hi[i], n[i] = p.mean(0), np.cov(p.T, bias=True), p.min(0), p.max(0), len(p)
        if edge is not None and edge[i] is not None:
            en[i], ec[i] = edge[i]
    return ClusterTable(centroid=jnp.asarray(c), n_points=jnp.asarray(n), n_voxels=jnp.asarray(n),
                        volume=jnp.zeros(k), bbox_min=jnp.asarray(lo), bbox_max=jnp.asarray(hi),
                        robot_distance=jnp.full((k,), jnp.inf), camera_points=jnp.asarray(n[:, None]),
                        valid=jnp.asarray(n > 0), edge_points=jnp.asarray(en), edge_centroid=jnp.asarray(ec),
                        covariance=jnp.asarray(cov))


def test_folded_fragments_have_the_covariance_of_their_union():
    """A track measured on one cluster with two fragments folded in: the measurement's
    covariance is numpy's population covariance of the union of the three point sets
    (parallel-axis sums; 1e-6 m^2), and a track without fragments keeps its own."""
    rng = np.random.default_rng(5)
    parts = [_box_points([0.0, 0.0, 0.5], [0.1, 0.1, 0.1], rng, 200), _box_points([0.15, 0.0, 0.5], [0.08] * 3, rng, 80),
             _box_points([0.3, 0.05, 0.55], [0.05] * 3, rng, 40), _box_points([-0.5, 0.0, 0.5], [0.1] * 3, rng, 100)]
    table = _table_of(parts)
    meas = measure.direct(jnp.array([0, 3, -1], jnp.int32), table, jnp.float32)
    owner = jnp.array([-1, 0, 0, -1, -1, -1, -1, -1], jnp.int32)
    got = jax.jit(measure.with_fragments)(meas, owner, table)
    union = np.concatenate(parts[:3]).astype(np.float64)
    np.testing.assert_allclose(np.asarray(got.covariance[0]), np.cov(union.T, bias=True), atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.centroid[0]), union.mean(0), atol=1e-6)
    np.testing.assert_allclose(np.asarray(got.covariance[1]), np.cov(parts[3].T.astype(np.float64), bias=True), atol=1e-6)
    # a measurement whose own spread is unknown (the part of a split cluster) stays unknown
    # with fragments folded in, and so does one from a table without covariances
    part = dataclasses.replace(meas, covariance=meas.covariance.at[0].set(0.0))
    assert not np.any(np.asarray(measure.with_fragments(part, owner, table).covariance[0]))
    bare = dataclasses.replace(table, covariance=None)
    assert not np.any(np.asarray(measure.with_fragments(measure.direct(jnp.array([0, 3, -1], jnp.int32), bare, jnp.float32),
                                                        owner, bare).covariance))


def test_the_remembered_spread_is_renewed_by_whole_views_only():
    """Born on a whole view, the track remembers its covariance; a cut view (cut points)
    leaves the memory as it was; the next whole view renews it (exactly: the table's own)."""
    rng = np.random.default_rng(8)
    cfg = _scene_config()
    step = jax.jit(lambda p, s, tab, t: tracks.step(p, s, tab, t, cfg))
    s = TrackerState.init(cfg.max_tracks, cfg.num_sources)
    whole = _box_points([0.0, 0.0, 0.5], [0.16] * 3, rng, 400)
    cut = whole[whole[:, 0] < 0.0]
    again = _box_points([0.01, 0.0, 0.5], [0.2, 0.16, 0.16], rng, 400)
    views = [_table_of([whole]), _table_of([cut], edge=[(30, cut[cut[:, 0] > -0.01].mean(0))]), _table_of([again])]
    remembered = []
    for i, tab in enumerate(views):
        s, _, _ = step(ROBUST_PARAMS, s, tab, jnp.float32(i * T_S))
        remembered.append(np.asarray(s.spread[int(np.argmax(np.asarray(s.alive)))]))
    np.testing.assert_array_equal(remembered[0], np.asarray(views[0].covariance[0]))
    np.testing.assert_array_equal(remembered[1], remembered[0])
    np.testing.assert_array_equal(remembered[2], np.asarray(views[2].covariance[0]))
    # born on a cut view (entering a camera's view): nothing remembered yet
    s, _, _ = step(ROBUST_PARAMS, TrackerState.init(cfg.max_tracks, cfg.num_sources), views[1], jnp.float32(0.0))
    assert bool(np.any(np.asarray(s.alive))) and not np.any(np.asarray(s.spread))


def test_a_table_without_covariances_keeps_the_noise_along_the_cut():
    """Hand-built perception without ``covariance``: a cut view is not moved (no spread to
    measure it by) and its noise along the cut falls back to the remembered box's
    half-extent there. Oracle: the innovation statistics of the same frame with and without
    cut points differ (the cut noise enters S), and the positions equal the centroid rule's."""
    rng = np.random.default_rng(9)
    cfg = _scene_config()
    step = jax.jit(lambda p, s, tab, t: tracks.step(p, s, tab, t, cfg))
    whole = _box_points([0.0, 0.0, 0.5], [0.16] * 3, rng, 400)
    cut = whole[whole[:, 0] < 0.0] + [0.01, 0.0, 0.0]
    first = dataclasses.replace(_table_of([whole]), covariance=None)
    with_cut = dataclasses.replace(_table_of([cut], edge=[(30, cut[cut[:, 0] > -0.001].mean(0))]), covariance=None)
    no_cut = dataclasses.replace(with_cut, edge_points=jnp.zeros_like(with_cut.edge_points))
    s0, _, _ = step(ROBUST_PARAMS, TrackerState.init(cfg.max_tracks, cfg.num_sources), first, jnp.float32(0.0))
    a, _, _ = step(ROBUST_PARAMS, s0, with_cut, jnp.float32(T_S))
    b, _, _ = step(ROBUST_PARAMS, s0, no_cut, jnp.float32(T_S))
    i = int(np.argmax(np.asarray(a.alive)))
    np.testing.assert_array_equal(np.asarray(a.z_last[i]), np.asarray(b.z_last[i]))   # the centroid, both
    assert float(a.P[i, 0, 0]) > float(b.P[i, 0, 0]) * 1.05                          # noisier along x, the cut


@SETTINGS
@given(seed=st.integers(0, 10_000), gain=st.floats(0.0, 2.0))
def test_cut_noise_matches_rule(seed, gain):
    """``measure.cut_noise`` against a float64 loop of its rule: ``u = gain h n`` with n the
    unit direction to the cut points and h the remembered half-extent along it; 0 without cut points.
    Tolerance 1e-6 m plus the float32 rounding of the direction: n comes from the
    difference of two float32 centroids of size |c|, so its relative error is up to a few
    eps32 * |c| / |ec - c| (8x that here)."""
    rng = np.random.default_rng(seed)
    m = 6
    c = rng.uniform(-1, 1, (m, 3))
    ec = c + rng.normal(0, 0.05, (m, 3))
    ec[0] = c[0]                                     # cut points on the centroid: no direction
    ne = rng.integers(0, 3, m)
    b = rng.uniform(0.0, 0.1, m)
    u = jax.jit(measure.cut_noise)(_meas(c, c - 0.1, c + 0.1, ec, ne), jnp.asarray(b, jnp.float32), gain)
    for i in range(m):
        d = ec[i] - c[i]
        want = np.zeros(3)
        if ne[i] > 0 and np.linalg.norm(d) > 1e-6:
            want = gain * b[i] * d / np.linalg.norm(d)
        rel = 8 * np.finfo(np.float32).eps * (np.linalg.norm(c[i]) + np.linalg.norm(ec[i])) / max(np.linalg.norm(d), 1e-6)
        np.testing.assert_allclose(np.asarray(u[i]), want, atol=1e-6 + rel * np.linalg.norm(want))


def test_cut_measurement_has_finite_gradients_at_a_degenerate_cut():
    """Cut points on the centroid (no direction) and a zero spread: no correction and no
    noise, and finite gradients of both through the edge centroid and the spread."""
    meas = _meas(np.zeros((1, 3)), -np.full((1, 3), 0.05), np.full((1, 3), 0.05), np.zeros((1, 3)), [5])

    def f(ec, spread):
        m = dataclasses.replace(meas, edge_centroid=ec)
        z, b = measure.cut_anchored(m, spread, 1.0)
        return jnp.sum(z**2) + jnp.sum(measure.cut_noise(m, b, 1.0) ** 2)

    for spread in (jnp.zeros((1, 3, 3)), jnp.eye(3)[None] * 1e-3):
        g = jax.grad(f, argnums=(0, 1))(meas.edge_centroid, spread)
        assert all(np.all(np.isfinite(np.asarray(x))) for x in g)


def test_cut_noise_keeps_the_motion_across_the_cut():
    """A track measured 3 cm off along the cut (x, the view cut off at the +x side) and 3 cm
    off across it (y). With the cut noise the update moves the position less than 1 mm
    along x and as far along y as the plain update does (oracle: the update without it,
    1e-6 m); the paper's plain update (no cut noise) moves both."""
    fp = Params().filter.replace(r_diag=jnp.full(3, 1e-4))
    x = jnp.zeros((1, 6))
    P = jnp.diag(jnp.array([1e-4, 1e-4, 1e-4, 0.1, 0.1, 0.1]))[None]
    z = jnp.array([[0.03, 0.03, 0.0]])
    meas = _meas(np.zeros((1, 3)), -np.full((1, 3), 0.05), np.full((1, 3), 0.05), np.array([[0.05, 0.0, 0.0]]), [20])
    u = measure.cut_noise(meas, jnp.full((1,), 0.08), 1.0)
    on = jnp.ones(1, bool)
    xu, _ = jax.jit(kalman.update)(x, P, z, on, fp, noise=kalman.Noise(cut=u))
    xp, _ = jax.jit(kalman.update)(x, P, z, on, fp)
    assert abs(float(xu[0, 0])) < 1e-3 < abs(float(xp[0, 0]))
    np.testing.assert_allclose(float(xu[0, 1]), float(xp[0, 1]), atol=1e-6)


# ------------------------------------------------------------------ parts of the robot


def test_cluster_table_reports_robot_reach():
    """Oracle: numpy min / max of the points' robot distances per cluster."""
    rng = np.random.default_rng(6)
    cfg = _scene_config()
    a, b = _box_points([-0.4, 0.0, 0.5], [0.1] * 3, rng, 200), _box_points([0.4, 0.2, 0.8], [0.1] * 3, rng, 150)
    pts, valid = _frame_points([a, b])
    rd = jnp.asarray(rng.uniform(0.0, 0.3, 4096), jnp.float32)
    t = jax.jit(lambda p, v, r: cluster.cluster_points(p, v, 5, cfg, robot_distance=r).table)(pts, valid, rd)
    rd = np.asarray(rd)
    for blob in (slice(0, 200), slice(200, 350)):
        k = int(np.argmin(np.linalg.norm(np.asarray(t.centroid) - np.asarray(pts)[blob].mean(0), axis=1)))
        assert float(t.robot_reach[k]) == pytest.approx(rd[blob].max())      # exact: a max of float32s
        assert float(t.robot_distance[k]) == pytest.approx(rd[blob].min())


@SETTINGS
@given(seed=st.integers(0, 10_000), shell=st.floats(0.0, 0.125, width=32, allow_subnormal=False), margin=st.floats(0.0, 0.0625, width=32, allow_subnormal=False))
def test_robot_part_matches_rule(seed, shell, margin):
    rng = np.random.default_rng(seed)
    cl = _clusters(rng, 8, int(rng.integers(0, 9)))
    reach = rng.uniform(0.0, 0.2, 8).astype(np.float32)
    cl = ClusterTable(**{**{f: getattr(cl, f) for f in cl.__dataclass_fields__}, "robot_reach": jnp.asarray(reach)})
    pp = Params().replace(robot_shell=shell, robot_margin=margin).perception
    got = np.asarray(jax.jit(tracks.robot_part)(cl, pp))
    for k in range(8):
        if abs(reach[k] - (margin + shell)) > 1e-6:   # not at the float32 edge
            assert got[k] == bool(cl.valid[k] and shell > 0 and reach[k] <= margin + shell)


def _run_near_robot(params, frames):
    """Clusters whose robot distance is the points' x (the robot is the plane x = 0)."""
    return [tab for tab, _, _ in _run(_scene_config(**ROBUST), params, frames, near_robot=True)[0]]


@pytest.mark.parametrize("shell", [0.05, 0.0])
def test_parts_of_the_robot_start_no_track_but_objects_reaching_the_arm_stay_tracked(shell):
    """A 3 cm slab 2.5-5.5 cm from the robot (reach inside margin 2 cm + shell 5 cm: a part
    of the real robot its model misses) is there in every frame; a 10 cm box comes from
    x = 0.5 m to x = 0.07 m, where its whole extent lies inside the shell too. With the
    shell the slab never becomes a track and the box's track stays confirmed to the end;
    without it (shell 0, the paper) the slab is tracked like any object."""
    rng = np.random.default_rng(7)
    frames = []
    for i in range(60):
        x = max(0.5 - 0.5 * i * T_S, 0.07)
        frames.append((i * T_S, [_box_points([0.04, 0.5, 0.5], [0.03, 0.2, 0.2], rng, 200),
                                 _box_points([x, -0.4, 0.5], [0.1, 0.1, 0.1], rng, 300)]))
    out = _run_near_robot(ROBUST_PARAMS.replace(robot_shell=shell, robot_margin=0.02), frames)
    slab = [[int(st_) for st_, p, j in zip(tab.status, tab.position, tab.id) if j >= 0 and p[1] > 0.2] for tab in out]
    box = [[(int(j), int(st_)) for st_, p, j in zip(tab.status, tab.position, tab.id) if j >= 0 and p[1] < -0.2]
           for tab in out]
    if shell > 0:
        assert all(not s_ for s_ in slab)
        assert all(len(b_) == 1 and b_[0][1] == TRACK_CONFIRMED for b_ in box[3:]), box
        assert len({b_[0][0] for b_ in box}) == 1
    else:
        assert all(s_ == [TRACK_CONFIRMED] for s_ in slab[3:])


def test_a_part_of_the_robot_does_not_keep_a_track_seen_once():
    """A thin slab is seen once 8-11 cm from the robot (not a part: its far side lies beyond
    margin 2 cm + shell 5 cm), then 3.5-6.5 cm from it in every frame (a part). The track its
    first sighting started is reported at first sight (min_hits 1) but the part may not
    measure it: it was seen once, so it dies after max_coast_tentative, and the part starts
    no track (a robot part keeping a one-frame track alive would follow the arm)."""
    rng = np.random.default_rng(8)
    frames = [(i * T_S, [_box_points([0.095 if i == 0 else 0.05, 0.5, 0.5], [0.03, 0.2, 0.2], rng, 200)])
              for i in range(12)]
    out = _run_near_robot(ROBUST_PARAMS.replace(robot_shell=0.05, robot_margin=0.02, min_hits=1), frames)
    alive = [[int(st_) for st_, j in zip(tab.status, tab.id) if j >= 0] for tab in out]
    assert alive[0] == [TRACK_CONFIRMED]                  # reported at first sight
    assert alive[1] == [TRACK_COASTING]                   # the part does not measure it
    assert all(a == [] for a in alive[3:]), alive         # dead after max_coast_tentative, none born


# ------------------------------------------------------------------ objects the robot cuts apart


def _slab_sdf(p):
    """The robot of these tests: the box |y| <= 0.05, z <= 0.49 (an arm along x)."""
    p = jnp.asarray(p)
    q = jnp.stack([jnp.zeros_like(p[..., 0]), jnp.abs(p[..., 1]) - 0.05, p[..., 2] - 0.49], axis=-1)
    out = jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1)
    return out + jnp.minimum(jnp.max(q, axis=-1), 0.0)


def _slab_sdf_np(p):
    q = np.stack([np.zeros_like(p[..., 0]), np.abs(p[..., 1]) - 0.05, p[..., 2] - 0.49], axis=-1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)


def _bridges_loops(c, box, rd, margin, valid, vs, j, s):
    """Plain-Python transcription of cluster.robot_bridges (float64); box = (lo, hi)."""
    lo, hi = box
    k = len(valid)
    cand = [i for i in range(k) if valid[i] and rd[i] <= margin[i] + vs][:j]
    parent = {i: i for i in cand}

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    def exit_t(a, d, lo_, hi_):
        ts = []
        for ax in range(3):
            if d[ax] > 1e-9:
                ts.append((hi_[ax] - a[ax]) / d[ax])
            elif d[ax] < -1e-9:
                ts.append((lo_[ax] - a[ax]) / d[ax])
        return min(max(min(ts), 0.0), 1.0) if ts else 1.0

    closest = np.inf                                                   # nearest decision to its edge
    for x in cand:
        for y in cand:
            if x >= y:
                continue
            d = c[y] - c[x]
            t0 = exit_t(c[x], d, lo[x], hi[x])
            t1 = max(1.0 - exit_t(c[y], -d, lo[y], hi[y]), t0)
            ts = t0 + (t1 - t0) * (np.arange(s) + 0.5) / s
            sd = _slab_sdf_np(c[x] + ts[:, None] * d)
            band = max(rd[x], rd[y]) + vs
            closest = min(closest, float(np.min(np.abs(sd - band))))
            if np.all(sd <= band):
                parent[find(y)] = find(x)
    groups = list(range(k))
    for i in cand:
        groups[i] = min(m for m in cand if find(m) == find(i))
    return groups, closest


@SETTINGS
@given(seed=st.integers(0, 10_000), n_valid=st.integers(0, 10))
def test_robot_bridges_match_loops(seed, n_valid):
    """Clusters scattered around the slab robot, some on it; groups equal the loops' union-find
    (cases with a sample within 1e-4 m of the band are skipped: float32 vs float64)."""
    from hypothesis import assume

    rng = np.random.default_rng(seed)
    k, vs = 10, 0.05
    c = np.c_[rng.uniform(-0.3, 0.3, k), rng.choice([-1, 1], k) * rng.uniform(0.06, 0.25, k),
              rng.uniform(0.45, 0.6, k)]
    half = rng.uniform(0.01, 0.06, (k, 3))
    lo, hi = c - half, c + half
    rd = np.maximum(_slab_sdf_np(c) - rng.uniform(0.0, 0.05, k), 0.0)
    margin = rng.uniform(0.0, 0.04, k)
    valid = np.arange(k) < n_valid
    want, closest = _bridges_loops(c, (lo, hi), rd, margin, valid, vs, cluster.BRIDGE_CANDIDATES, cluster.BRIDGE_SAMPLES)
    assume(closest > 1e-4)
    f = jnp.float32
    table = ClusterTable(centroid=jnp.asarray(c, f), n_points=jnp.full((k,), 50, jnp.int32),
                         n_voxels=jnp.full((k,), 5, jnp.int32), volume=jnp.zeros((k,), f),
                         bbox_min=jnp.asarray(lo, f), bbox_max=jnp.asarray(hi, f), robot_distance=jnp.asarray(rd, f),
                         camera_points=jnp.full((k, 1), 50, jnp.int32), valid=jnp.asarray(valid),
                         margin=jnp.asarray(margin, f))
    got = jax.jit(lambda t: cluster.robot_bridges(t, _slab_sdf, vs))(table)
    assert list(np.asarray(got)) == want


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_bridge_leaders_and_owners_match_rule(seed):
    rng = np.random.default_rng(seed)
    k = 8
    group = np.arange(k)
    for i in range(k):                              # each cluster joins a lower one's group or stays alone
        if i and rng.random() < 0.5:
            group[i] = group[rng.integers(0, i)]
    cl = _clusters(rng, k, int(rng.integers(0, k + 1)))
    cl = ClusterTable(**{**{f: getattr(cl, f) for f in cl.__dataclass_fields__}, "group": jnp.asarray(group, jnp.int32)})
    members = rng.random(k) < 0.6
    lead = np.asarray(jax.jit(tracks.bridge_leaders)(cl, members))
    for i in range(k):
        assert lead[i] == (min(m for m in range(k) if members[m] and group[m] == group[i]) if members[i] else -1)
    m = 5                                           # tracks; several may measure one (split) cluster
    track_cluster = np.where(rng.random(m) < 0.7, rng.integers(0, k, m), -1)
    measured = {int(c) for c in track_cluster if c >= 0}
    left = np.array([i not in measured for i in range(k)]) & (rng.random(k) < 0.8)
    own = np.asarray(jax.jit(tracks.bridge_owners)(cl, left, track_cluster))
    for i in range(k):
        ts = {r for r in range(m) if track_cluster[r] >= 0 and group[track_cluster[r]] == group[i]}
        assert own[i] == (ts.pop() if left[i] and bool(cl.valid[i]) and len(ts) == 1 else -1)


@pytest.mark.parametrize("bridges", [True, False])
def test_a_board_the_arm_cuts_in_two_is_one_track_from_birth(bridges):
    """A 40 cm board lies 5 mm above the slab robot and slides along it; the self-filter
    (margin 2 cm) removes its middle, so the cameras' points fall into two pieces 14 cm
    apart from the first frame. With robot bridges one track is born from both pieces and
    keeps its id, centred on the board; without them (the table's group left out) each
    piece gets its own track."""
    rng = np.random.default_rng(11)
    cfg = _scene_config(**ROBUST)
    params = ROBUST_PARAMS

    @jax.jit
    def one(s, pts, valid, t):
        sd = _slab_sdf(pts)
        res = cluster.cluster_points(pts, valid & (sd > 0.02), params.perception.min_cluster_points, cfg,
                                     robot_distance=sd)
        table = dataclasses.replace(res.table, margin=jnp.full(res.table.valid.shape, 0.02))
        if bridges:
            table = dataclasses.replace(table, group=cluster.robot_bridges(table, _slab_sdf, cfg.voxel_size))
        return tracks.step(params, s, table, t, cfg, voxels=res.voxels), res.clusters

    s = TrackerState.init(cfg.max_tracks, cfg.num_sources)
    ids, xs, pieces = set(), [], []
    for i in range(40):
        x = -0.2 + 0.3 * i * T_S
        (s, tab, _), n = one(s, *_frame_points([_box_points([x, 0.0, 0.5], [0.12, 0.4, 0.01], rng, 1500)]),
                             jnp.float32(i * T_S))
        pieces.append(int(n))
        ids |= {int(j) for j in tab.id if j >= 0}
        alive = np.asarray(tab.id) >= 0
        xs.append(np.asarray(tab.position)[alive])
    assert min(pieces) == 2                                   # the scene really is cut in two
    if bridges:
        assert ids == {0}
        assert all(len(p) == 1 and abs(float(p[0, 1])) < 0.02 for p in xs[3:])   # a piece alone sits 13.5 cm off
    else:
        assert len(ids) == 2


# ------------------------------------------------------------------ camera drop-outs


@SETTINGS
@given(seed=st.integers(0, 10_000))
def test_in_view_matches_pinhole_loops(seed):
    """Oracle: each point moved into each camera's frame by the inverse extrinsic and
    projected with the pinhole model in float64 loops."""
    from jaxtrack.cameras import in_view, look_at

    rng = np.random.default_rng(seed)
    c, m, h, w = 3, 20, 60, 80
    ext = np.stack([look_at(rng.uniform(-1, 1, 3) + [0, 0, 1.5], rng.uniform(-0.3, 0.3, 3)) for _ in range(c)])
    intr = np.tile([70.0, 70.0, 39.5, 29.5], (c, 1))
    pts = rng.uniform(-1.5, 1.5, (m, 3))
    got = np.asarray(jax.jit(lambda p: in_view(p, jnp.asarray(intr, jnp.float32), jnp.asarray(ext, jnp.float32),
                                               h, w, 0.1, 4.0))(jnp.asarray(pts, jnp.float32)))
    for i in range(m):
        for j in range(c):
            q = np.linalg.inv(ext[j]) @ np.r_[pts[i], 1.0]
            z = q[2]
            if z <= 1e-6:
                assert not got[i, j]
                continue
            u, v = intr[j, 0] * q[0] / z + intr[j, 2], intr[j, 1] * q[1] / z + intr[j, 3]
            margins = [abs(u), abs(u - (w - 1)), abs(v), abs(v - (h - 1)), abs(z - 0.1), abs(z - 4.0)]
            if min(margins) > 1e-3:                                   # not at a float32 edge
                assert got[i, j] == (0 <= u <= w - 1 and 0 <= v <= h - 1 and 0.1 <= z <= 4.0)


@pytest.mark.parametrize("hidden", [True, False])
def test_a_camera_drop_out_does_not_kill_the_track_it_hides(hidden):
    """A box is seen for 10 frames, then not at all for 1.2 s (its camera is silent). With
    its position reported hidden (only a camera without data covers it) the confirmed track
    coasts through max_coast 0.5 s + the hidden time (max_hidden 2 s) and takes the box back
    under its id; without, it dies after 0.5 s and the box comes back with a new id."""
    rng = np.random.default_rng(12)
    params = ROBUST_PARAMS.replace(max_hidden=2.0)
    n = 10 + int(1.2 / T_S) + 10
    frames = [(i * T_S, [_box_points([0.1 * i * T_S, 0.0, 0.5], [0.1] * 3, rng)] if i < 10 or i >= n - 10 else [])
              for i in range(n)]
    out, s = _run(_scene_config(**ROBUST), params, frames, hidden=hidden)
    ids = [sorted(int(j) for j in tab.id if j >= 0) for tab, _, _ in out]
    deaths = [int(c.tracks_died) for _, c, _ in out]
    if hidden:
        assert all(x == [0] for x in ids) and sum(deaths) == 0
        assert float(np.max(np.asarray(s.hidden))) == 0.0                # measured again: reset
    else:
        assert sum(deaths) == 1 and ids[-1] == [1]


def test_dropout_hidden_only_where_a_silent_camera_alone_looks():
    """Two cameras looking at disjoint halves of the scene, camera 1 silent: a point only it
    sees is hidden; a point the live camera sees, or that no camera sees, is not."""
    from jaxtrack import Frame, pipeline
    from jaxtrack.cameras import look_at

    ext = np.stack([look_at([-1.0, 0.0, 2.0], [-1.0, 0.01, 0.0]), look_at([1.0, 0.0, 2.0], [1.0, 0.01, 0.0])])
    cfg = Config(num_cameras=2, image_height=40, image_width=40, max_points=0)
    frame = Frame(stamp=np.float32(0), joints=np.zeros(0, np.float32), depth=np.zeros((2, 40, 40), np.float32),
                  intrinsics=np.tile([20.0, 20.0, 19.5, 19.5], (2, 1)).astype(np.float32),
                  extrinsics=ext.astype(np.float32), camera_valid=np.array([True, False]))
    pts = jnp.asarray([[-1.0, 0.0, 0.5], [1.0, 0.0, 0.5], [5.0, 5.0, 0.5]], jnp.float32)
    fn = pipeline.dropout_hidden(Params().perception, frame, cfg)
    assert list(np.asarray(jax.jit(fn)(pts))) == [False, True, False]
    assert pipeline.dropout_hidden(Params().perception, frame, Config(num_cameras=0, max_points=8)) is None


def test_the_paper_config_draws_no_robot_bridges_and_the_tracker_keeps_camera_joints():
    """configs/paper.yaml (no split_merges) keeps the paper's births: no groups in the table.
    Tracker.step hands camera_joints to the step (the self-filter poses the robot per camera)."""
    from jaxtrack import Frame, pipeline
    from jaxtrack.robot import load_robot

    robot = load_robot("robolink_rl_dp5")
    frame = Frame(stamp=np.float32(0), joints=np.zeros(robot.num_joints, np.float32),
                  points=np.zeros((16, 3), np.float32), valid=np.zeros(16, bool))
    for split, want in ((False, None), (True, "array")):
        cfg = Config(num_cameras=0, max_points=16, max_clusters=4, split_merges=split)
        per = pipeline.perceive(Params(), jax.tree_util.tree_map(jnp.asarray, frame), config=cfg, robot=robot)
        assert (per.clusters.group is None) == (want is None)
    cj = dataclasses.replace(frame, camera_joints=np.zeros((1, robot.num_joints), np.float32))
    assert pipeline._as_jnp_frame(cj).camera_joints is not None
    assert pipeline._as_jnp_frame(frame).camera_joints is None
