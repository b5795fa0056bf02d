"""Track-table life cycle: birth, matching, velocity, confirmation, death, overflow, ids."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import PAPER_CONFIG, PAPER_PARAMS
from jaxtrack import ClusterTable, Config, Params, TrackerState, kalman, tracks
from jaxtrack.types import TRACK_COASTING, TRACK_CONFIRMED, TRACK_EMPTY, TRACK_TENTATIVE

M, K = 4, 8
T_S = 1.0 / 45.0
# jit vs eager, vmap vs separate runs: the same float32 maths, but batched and fused XLA
# kernels sum in another order (seen: 2e-6 relative after 16 frames); ints must be equal.
TOL = 1e-5
KF_TOL = 1e-5  # the step's filter vs the kalman module called by hand
# A filter that believes its centroids (small R, small position noise): velocities are
# accurate after two frames, so prediction-dependent gating can be tested sharply.
SHARP = PAPER_PARAMS.replace(r_diag=[1e-4] * 3, p0_pos=1e-4, q_diag=[1e-6] * 3 + [1e-2] * 3)


def cfg(mode="greedy", **kw):
    """The static config of these tests: M tracks, K clusters, one point source."""
    return Config(num_cameras=0, max_points=1, max_tracks=M, max_clusters=K, assignment=mode, **{**PAPER_CONFIG, **kw})


def coast(frames):
    """max_coast / max_coast_tentative that let a track survive ``frames`` missed frames."""
    return dict(max_coast=(frames + 0.5) * T_S, max_coast_tentative=(frames + 0.5) * T_S)


def table(objects, k=K):
    """ClusterTable from a list of (centroid, n_points[, robot_distance]); sorted by size like
    the clustering stage (largest first); remaining slots invalid."""
    objects = sorted(objects, key=lambda o: -o[1])
    cent = np.zeros((k, 3), np.float32)
    n = np.zeros(k, np.int32)
    rd = np.full(k, np.inf, np.float32)
    valid = np.zeros(k, bool)
    for i, o in enumerate(objects):
        cent[i], n[i], valid[i] = o[0], o[1], True
        if len(o) > 2:
            rd[i] = o[2]
    return ClusterTable(
        centroid=jnp.asarray(cent), n_points=jnp.asarray(n), n_voxels=jnp.asarray(n),
        volume=jnp.asarray(n * 1e-4, jnp.float32), bbox_min=jnp.asarray(cent - 0.05),
        bbox_max=jnp.asarray(cent + 0.05), robot_distance=jnp.asarray(rd), camera_points=jnp.asarray(n[:, None]),
        valid=jnp.asarray(valid))


@pytest.fixture(scope="module")
def jstep():
    return jax.jit(tracks.step, static_argnames=("config",))


def run(jstep, frames, params=PAPER_PARAMS, mode="greedy", m=M):
    """frames: list of (stamp, objects). Returns the list of (state, table, counts)."""
    params = Params() if params is None else params
    s = TrackerState.init(m)
    out = []
    for stamp, objs in frames:
        s, tab, cnt = jstep(params, s, table(objs), np.float32(stamp), cfg(mode))
        out.append((s, tab, cnt))
    return out


def counts(c):
    keys = ("tracks_alive", "tracks_born", "tracks_died", "tracks_dropped", "matched")
    return {k: int(getattr(c, k)) for k in keys}


def test_birth_on_first_frame(jstep):
    objs = [([0.0, 0.0, 1.0], 50, 0.3), ([1.0, 0.0, 1.0], 80, 0.1), ([0.0, 1.0, 1.0], 30)]
    (s, tab, cnt), = run(jstep, [(0.0, objs)])
    p = PAPER_PARAMS
    assert counts(cnt) == dict(tracks_alive=3, tracks_born=3, tracks_died=0, tracks_dropped=0, matched=0)
    np.testing.assert_array_equal(tab.id, [0, 1, 2, -1])  # cluster-slot order: largest first
    np.testing.assert_array_equal(tab.cluster, [0, 1, 2, -1])
    np.testing.assert_array_equal(tab.status, [TRACK_TENTATIVE] * 3 + [TRACK_EMPTY])
    np.testing.assert_allclose(tab.position[:3], [[1, 0, 1], [0, 0, 1], [0, 1, 1]])
    np.testing.assert_array_equal(tab.velocity, np.zeros((M, 3)))
    np.testing.assert_array_equal(tab.velocity_valid, [False] * 4)
    np.testing.assert_allclose(tab.position_std[:3], np.sqrt(p.get("p0_pos")) * np.ones((3, 3)), rtol=KF_TOL)
    np.testing.assert_allclose(tab.velocity_std[:3], np.sqrt(p.get("p0_vel")) * np.ones((3, 3)), rtol=KF_TOL)
    np.testing.assert_array_equal(tab.n_points, [80, 50, 30, 0])
    np.testing.assert_allclose(tab.robot_distance, [0.1, 0.3, np.inf, np.inf], rtol=KF_TOL)
    np.testing.assert_array_equal(tab.hits, [1, 1, 1, 0])
    np.testing.assert_array_equal(tab.age, [0, 0, 0, 0])
    assert int(s.next_id) == 3 and int(s.frame_index) == 1


def test_velocity_after_second_observation_confirmation_and_filter(jstep):
    v = np.array([0.5, -0.25, 0.0])
    frames = [(i * T_S, [(np.array([0.2, 0.1, 1.0]) + v * i * T_S, 40)]) for i in range(5)]
    out = run(jstep, frames, SHARP)
    tabs = [o[1] for o in out]
    assert [bool(t.velocity_valid[0]) for t in tabs] == [False, True, True, True, True]
    assert [int(t.status[0]) for t in tabs] == [TRACK_TENTATIVE] * 2 + [TRACK_CONFIRMED] * 3
    assert [int(t.hits[0]) for t in tabs] == [1, 2, 3, 4, 5]
    assert [int(t.age[0]) for t in tabs] == [0, 1, 2, 3, 4]
    assert all(int(t.id[0]) == 0 and int(t.cluster[0]) == 0 for t in tabs)
    # The step's filter is the kalman module's: init, then predict/update each frame.
    x, P = kalman.init_state(jnp.asarray(frames[0][1][0][0], jnp.float32)[None], SHARP.filter)
    for _stamp, objs in frames[1:]:
        x, P = kalman.predict(x, P, T_S, SHARP.filter)
        x, P = kalman.update(x, P, jnp.asarray(objs[0][0], jnp.float32)[None], jnp.ones(1, bool), SHARP.filter)
    np.testing.assert_allclose(out[-1][0].x[0], x[0], rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(out[-1][0].P[0], P[0], rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(tabs[-1].velocity[0], v, atol=0.02)
    np.testing.assert_allclose(tabs[-1].velocity_std[0], np.sqrt(np.diag(P[0]))[3:], rtol=KF_TOL)


def test_death_after_max_coast_and_ids_never_reused(jstep):
    p = PAPER_PARAMS.replace(**coast(2))
    obj = [([0.0, 0.0, 1.0], 40)]
    frames = [(0.0, obj), (T_S, []), (2 * T_S, []), (3 * T_S, []), (4 * T_S, obj), (5 * T_S, obj)]
    out = run(jstep, frames, p)
    ids = [int(o[1].id[0]) for o in out]
    missed = [int(o[1].missed[0]) for o in out]
    died = [int(o[2].tracks_died) for o in out]
    assert ids == [0, 0, 0, -1, 1, 1]           # dies when unseen > max_coast s; the new object gets id 1
    assert missed == [0, 1, 2, 0, 0, 0]
    assert died == [0, 0, 0, 1, 0, 0]
    assert [int(o[2].tracks_alive) for o in out] == [1, 1, 1, 0, 1, 1]
    assert [int(o[2].tracks_born) for o in out] == [1, 0, 0, 0, 1, 0]
    assert int(out[3][1].status[0]) == TRACK_EMPTY
    assert not bool(out[3][0].alive.any())
    # predicted-only frames widen the position uncertainty
    stds = [float(o[1].position_std[0, 0]) for o in out[:3]]
    assert stds[0] < stds[1] < stds[2]


def test_first_sight_confirmation_keeps_a_blip_short(jstep):
    """min_hits 1: a track is confirmed (reported) in the frame it is born in, but until it
    is seen a second time it dies after max_coast_tentative like a tentative one: a
    one-frame false cluster is reported for one frame and coasts no longer than that."""
    p = PAPER_PARAMS.replace(min_hits=1, max_coast=5.5 * T_S, max_coast_tentative=1.5 * T_S)
    a, b = ([0.0, 0.0, 1.0], 60), ([1.0, 0.0, 1.0], 40)
    frames = [(0.0, [a, b]), (T_S, [a])] + [(i * T_S, []) for i in range(2, 8)]
    out = run(jstep, frames, p)
    status = [[int(x) for x in o[1].status[:2]] for o in out]
    assert status[0] == [TRACK_CONFIRMED, TRACK_CONFIRMED]          # reported at first sight
    assert status[1] == [TRACK_CONFIRMED, TRACK_COASTING]           # the blip coasts one frame
    assert all(st[1] == TRACK_EMPTY for st in status[2:])           # ... and dies at its 2nd miss
    assert [st[0] for st in status[2:]] == [TRACK_COASTING] * 5 + [TRACK_EMPTY]  # seen twice: max_coast
    assert [int(o[2].tracks_died) for o in out] == [0, 0, 1, 0, 0, 0, 0, 1]


def test_ids_unique_over_a_long_run_with_churn(jstep):
    """Objects appear and vanish at random for 60 frames: every id is born once, ids are
    never reused, and at each frame the alive ids are distinct."""
    rng = np.random.default_rng(7)
    frames = []
    for i in range(60):
        objs = [([float(x), 0.0, 1.0], 40) for x in np.arange(5) * 0.5 if rng.random() < 0.5]
        frames.append((i * T_S, objs))
    out = run(jstep, frames, PAPER_PARAMS.replace(**coast(1)))
    seen, born_total = set(), 0
    for _s, tab, cnt in out:
        ids = [int(i) for i in tab.id if i >= 0]
        assert len(ids) == len(set(ids))
        born_total += int(cnt.tracks_born)
        seen.update(ids)
    assert born_total == len(seen) == int(out[-1][0].next_id) > 5


def test_overflow_counted_existing_tracks_never_evicted(jstep):
    objs = [([float(i), 0.0, 1.0], 100 - 5 * i) for i in range(6)]
    bigger = [([float(i), 2.0, 1.0], 200 + i) for i in range(2)]
    out = run(jstep, [(0.0, objs), (T_S, objs[:4] + bigger)])
    (s0, t0, c0), (s1, t1, c1) = out
    assert counts(c0) == dict(tracks_alive=4, tracks_born=4, tracks_died=0, tracks_dropped=2, matched=0)
    np.testing.assert_array_equal(t0.id, [0, 1, 2, 3])
    np.testing.assert_array_equal(t0.n_points, [100, 95, 90, 85])  # the largest clusters got the slots
    # frame 1: the two new (larger) clusters find no slot; the old tracks keep theirs
    assert counts(c1) == dict(tracks_alive=4, tracks_born=0, tracks_died=0, tracks_dropped=2, matched=4)
    np.testing.assert_array_equal(t1.id, [0, 1, 2, 3])
    np.testing.assert_array_equal(t1.cluster, [2, 3, 4, 5])


def test_dropped_frames_predict_over_the_real_dt(jstep):
    """Stamps jump by 4 periods: one predict over the real gap, not one period."""
    v = np.array([1.0, 0.0, 0.0])
    stamps = [0.0, T_S, 2 * T_S, 6 * T_S]
    frames = [(t, [(np.array([0.0, 0.0, 1.0]) + v * t, 40)]) for t in stamps]
    out = run(jstep, frames, SHARP)
    assert [int(o[1].id[0]) for o in out] == [0, 0, 0, 0]
    assert int(out[-1][2].matched) == 1 and int(out[-1][2].tracks_born) == 0
    s2 = out[2][0]
    x, P = kalman.predict(s2.x[:1], s2.P[:1], 4 * T_S, SHARP.filter)
    x, P = kalman.update(x, P, jnp.asarray(frames[-1][1][0][0], jnp.float32)[None], jnp.ones(1, bool), SHARP.filter)
    np.testing.assert_allclose(out[-1][0].x[0], x[0], rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(out[-1][0].P[0], P[0], rtol=KF_TOL, atol=KF_TOL)


def test_missed_frames_gate_forward_from_last_match(jstep):
    """An object at 2 m/s unseen for 3 frames reappears 4 periods after its last match.
    Only the corrected gate p(r) + v(r)*(stamp - last_match_stamp) keeps its id: the
    paper's printed sign (p(r) - v T), T = one period, or no prediction all miss by more
    than d_th1 and would give a new id."""
    v = np.array([2.0, 0.0, 0.0])
    p0 = np.array([-0.3, 0.0, 1.0])
    seen = [0, 1, 2, 6]
    frames = [(i * T_S, [(p0 + v * i * T_S, 40)] if i in seen else []) for i in range(7)]
    out = run(jstep, frames, SHARP)
    last = out[-1]
    assert int(last[1].id[0]) == 0 and int(last[1].cluster[0]) == 0
    assert int(last[2].tracks_born) == 0 and int(last[2].matched) == 1
    # the alternatives are really excluded by d_th1 (this test discriminates)
    s = out[-2][0]
    z_last, vel, T = np.asarray(s.z_last[0]), np.asarray(s.x[0, 3:]), T_S + float(s.since_update[0])
    target = p0 + v * 6 * T_S
    d_th1 = float(SHARP.get("d_th1"))
    assert np.linalg.norm(z_last + vel * T - target) < d_th1
    for wrong in (z_last - vel * T, z_last + vel * T_S, z_last):
        assert np.linalg.norm(wrong - target) > d_th1


def test_paper_mode_double_counts_greedy_does_not(jstep):
    two = [([0.0, 0.0, 1.0], 40), ([0.1, 0.0, 1.0], 38)]
    merged = [([0.05, 0.0, 1.0], 39)]
    for mode, matched, alive_after in (("paper", 2, 2), ("greedy", 1, 2)):
        out = run(jstep, [(0.0, two), (T_S, merged), (2 * T_S, merged)], mode=mode)
        assert int(out[1][2].matched) == matched, mode
        assert int(out[2][2].tracks_alive) == alive_after, mode
    # paper: both tracks take the same measurement and converge on it
    out = run(jstep, [(0.0, two)] + [((i + 1) * T_S, merged) for i in range(8)], mode="paper")
    pos = np.asarray(out[-1][1].position[:2])
    assert np.linalg.norm(pos[0] - pos[1]) < 0.02
    np.testing.assert_array_equal(out[-1][1].cluster[:2], [0, 0])


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="assignment"):
        cfg("hungarian")
    with pytest.raises(ValueError, match="q_model"):
        cfg(q_model="singer")
    with pytest.raises(ValueError, match="gating"):
        cfg(gating="chi")


# --------------------------------------------------------------------------------------
# jit == eager, vmap over params == separate runs, one compilation
# --------------------------------------------------------------------------------------


def random_scenario(seed, n_frames=16):
    """Three objects on straight lines with dropouts, jittered stamps, one dropped frame,
    and a small noise cluster now and then; stacked ClusterTables (T, K) and stamps (T,)."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-0.5, 0.5, (3, 3)) + [0, 0, 1]
    vel = rng.uniform(-1.5, 1.5, (3, 3))
    sizes = [120, 80, 50]
    stamps = np.cumsum(np.where(np.arange(n_frames) == 5, 3, 1) * T_S + rng.uniform(-1e-3, 1e-3, n_frames))
    stamps -= stamps[0]
    tabs = []
    for t in stamps:
        objs = [(start[j] + vel[j] * t, sizes[j] + int(rng.integers(-3, 4))) for j in range(3) if rng.random() > 0.15]
        if rng.random() < 0.3:
            objs.append((rng.uniform(-1, 1, 3), 12))
        tabs.append(table(objs))
    return jax.tree.map(lambda *a: jnp.stack(a), *tabs), jnp.asarray(stamps, jnp.float32)


def scan_run(params, clusters, stamps, mode):
    def body(s, inp):
        c, t = inp
        s, tab, cnt = tracks.step(params, s, c, t, cfg(mode))
        return s, (tab, cnt)

    return jax.lax.scan(body, TrackerState.init(M), (clusters, stamps))


def assert_trees_close(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=TOL, atol=TOL)
        else:
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("mode", ["greedy", "paper"])
def test_jit_equals_eager(jstep, mode):
    clusters, stamps = random_scenario(1, n_frames=7)
    se = sj = TrackerState.init(M)
    for i in range(len(stamps)):
        c = jax.tree.map(lambda a, i=i: a[i], clusters)
        se, te, ce = tracks.step(PAPER_PARAMS, se, c, stamps[i], cfg(mode))
        sj, tj, cj = jstep(PAPER_PARAMS, sj, c, stamps[i], cfg(mode))
        assert_trees_close((se, te, ce), (sj, tj, cj))
    assert int(sj.next_id) >= 3


def test_vmap_over_params_equals_separate_runs_and_compiles_once():
    clusters, stamps = random_scenario(2)
    grid = list(zip(np.linspace(0.03, 0.12, 8), np.linspace(0.1, 0.3, 8), [0, 1, 2, 3, 4, 5, 1, 2],
                    [1, 2, 3, 2, 3, 4, 5, 2], np.geomspace(1e-4, 1.0, 8)))
    plist = [PAPER_PARAMS.replace(d_th1=a, d_th2=b, **coast(mm), min_hits=mh, r_diag=[r] * 3, p0_pos=r)
             for a, b, mm, mh, r in grid]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *plist)
    one = jax.jit(lambda p, c, t, mode: scan_run(p, c, t, mode), static_argnames="mode")
    sv, (tv, cv) = jax.jit(jax.vmap(scan_run, in_axes=(0, None, None, None)), static_argnames="mode")(
        stacked, clusters, stamps, "greedy")
    results = []
    for i, p in enumerate(plist):
        s, (t, c) = one(p, clusters, stamps, "greedy")
        assert_trees_close(jax.tree.map(lambda a, i=i: a[i], (sv, tv, cv)), (s, t, c))
        results.append(np.asarray(t.id))
    assert one._cache_size() == 1  # 8 parameter sets, one compilation
    assert len({r.tobytes() for r in results}) > 1  # the sweep changes the tracks
    # one frame-step compilation over many frames of changing content and parameters
    # (a wrapper of its own: jit objects of one function share the compilation cache)
    f = jax.jit(lambda p, s, c, t: tracks.step(p, s, c, t, cfg()))
    s = TrackerState.init(M)
    for i in range(len(stamps)):
        s, _, _ = f(plist[i % 8], s, jax.tree.map(lambda a, i=i: a[i], clusters), stamps[i])
    assert f._cache_size() == 1


def _scan_with(config):
    """A jitted scan of ``tracks.step`` over stacked cluster tables under ``config``."""
    def go(params, clusters, stamps):
        def body(s, inp):
            c, t = inp
            s, tab, cnt = tracks.step(params, s, c, t, config)
            return s, (tab, cnt)

        return jax.lax.scan(body, tracks.empty_state(config), (clusters, stamps))

    return jax.jit(go)


@pytest.mark.parametrize("motion", ["ca", "imm"])
def test_constant_acceleration_step_without_acceleration_noise_is_the_cv_step_and_vmaps_over_q_acc(motion):
    """``motion: ca`` with ``q_acc = 0`` and ``p0_acc = 0`` (the acceleration starts and stays 0
    with no variance) gives the constant-velocity step's tables and counts over a scenario of
    births, dropouts, a dropped frame and noise clusters (oracle: the cv step, TOL); its state
    is 9 long and its velocities are its entries 3:6. So does ``motion: imm`` (its two models
    are then the same filter, whatever their probabilities). Vmapped over four q_acc it
    equals four runs, compiles once, and q_acc changes the velocities."""
    clusters, stamps = random_scenario(3)
    zero = PAPER_PARAMS.replace(q_acc=[0.0] * 3, p0_acc=0.0)
    s_cv, out_cv = _scan_with(cfg())(zero, clusters, stamps)
    ca = _scan_with(cfg(motion=motion))
    s_ca, out_ca = ca(zero, clusters, stamps)
    assert s_cv.x.shape == (M, 6) and s_ca.x.shape == (M, 9) and s_ca.P.shape == (M, 9, 9)
    assert_trees_close(out_ca, out_cv)
    np.testing.assert_allclose(np.asarray(s_ca.x[:, :6]), np.asarray(s_cv.x), rtol=TOL, atol=TOL)
    np.testing.assert_array_equal(np.asarray(s_ca.x[:, 6:]), 0.0)
    np.testing.assert_allclose(np.asarray(out_ca[0].velocity[-1]), np.asarray(s_ca.x[:, 3:6]) * np.asarray(
        s_ca.alive)[:, None], rtol=TOL, atol=TOL)

    plist = [PAPER_PARAMS.replace(q_acc=[q] * 3, p0_acc=4.0) for q in (0.01, 0.1, 1.0, 10.0)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *plist)
    go = _scan_with(cfg(motion=motion))
    sv, ov = jax.jit(jax.vmap(lambda p: go(p, clusters, stamps)))(stacked)
    vels = []
    for i, p in enumerate(plist):
        s, o = go(p, clusters, stamps)
        assert_trees_close(jax.tree.map(lambda a, i=i: a[i], (sv, ov)), (s, o))
        vels.append(np.asarray(o[0].velocity))
    assert go._cache_size() == 1
    assert not np.allclose(vels[0], vels[-1])
    with pytest.raises(ValueError, match="motion"):
        Config(motion="singer")


def test_a_state_of_another_motion_model_is_refused():
    """``motion: imm`` needs the state's per-model estimates (tracks.empty_state makes
    them) and the other models must not get them: a clear ValueError, not a silent
    constant-acceleration filter."""
    clusters, stamps = random_scenario(2, n_frames=2)
    one = jax.tree.map(lambda a: a[0], clusters)
    with pytest.raises(ValueError, match="empty_state"):
        tracks.step(PAPER_PARAMS, TrackerState.init(M, 1, 9), one, stamps[0], cfg(motion="imm"))
    with pytest.raises(ValueError, match="empty_state"):
        tracks.step(PAPER_PARAMS, tracks.empty_state(cfg(motion="imm")), one, stamps[0], cfg(motion="ca"))


def test_imm_state_is_the_combination_of_its_models_through_births_deaths_and_bad_stamps():
    """With two models that differ (q_acc 1), after births, dropouts, a dropped frame and
    noise clusters plus a backwards stamp, every slot's ``x``/``P`` is the moment-matched
    combination of its models under their probabilities (TOL), the probabilities sum to 1,
    and the models did not stay equal (the IMM is exercised)."""
    from jaxtrack import imm

    clusters, stamps = random_scenario(4)
    stamps = np.asarray(stamps).copy()
    stamps[7] = stamps[5]   # a stamp that goes backwards: dt 0, counted, state kept
    p = PAPER_PARAMS.replace(q_acc=[1.0] * 3)
    s, _ = _scan_with(cfg(motion="imm"))(p, clusters, jnp.asarray(stamps))
    x, P = imm.combine(s.modes.prob, s.modes.x, s.modes.P)
    alive = np.asarray(s.alive)
    assert alive.any()
    np.testing.assert_allclose(np.asarray(s.x)[alive], np.asarray(x)[alive], rtol=TOL, atol=TOL)
    np.testing.assert_allclose(np.asarray(s.P)[alive], np.asarray(P)[alive], rtol=TOL, atol=TOL)
    np.testing.assert_allclose(np.asarray(s.modes.prob).sum(-1), 1.0, atol=1e-6)
    assert not np.allclose(np.asarray(s.modes.x)[alive, 0], np.asarray(s.modes.x)[alive, 1])
