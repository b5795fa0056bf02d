"""Association: gates and assignment against plain-Python transcriptions (hypothesis)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from conftest import PAPER_PARAMS
from jaxtrack import ClusterTable, associate

M, K = 6, 7  # fixed padded shapes: one compilation for every hypothesis example
# Cases where a float32 gate quantity lies this close (relative) to its threshold are
# ambiguous between the float32 implementation and the float64 transcription: skipped.
BOUNDARY_MARGIN = 1e-4
DIST_TOL = 1e-6
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def clusters_of(centroid, n_points, volume, valid, robot_distance=None):
    centroid = np.asarray(centroid, np.float32)
    k = centroid.shape[0]
    return ClusterTable(
        centroid=jnp.asarray(centroid),
        n_points=jnp.asarray(n_points, jnp.int32),
        n_voxels=jnp.asarray(n_points, jnp.int32),
        volume=jnp.asarray(volume, jnp.float32),
        bbox_min=jnp.asarray(centroid - 0.05),
        bbox_max=jnp.asarray(centroid + 0.05),
        robot_distance=jnp.full((k,), jnp.inf) if robot_distance is None else jnp.asarray(robot_distance, jnp.float32),
        camera_points=jnp.asarray(n_points, jnp.int32)[:, None],
        valid=jnp.asarray(valid, bool),
    )


# --------------------------------------------------------------------------------------
# Plain-Python transcriptions (the oracles)
# --------------------------------------------------------------------------------------


def algorithm1(tracks, clusters, p):
    """The paper's Algorithm 1 with the corrected sign, as loops.

    tracks: list of dicts (alive, p, v, has_v, T, V, n); clusters: list of dicts
    (valid, p, V, n); p: dict of d_th1, d_th2, f_V, f_n. Returns (assoc, used, margin)
    with margin the smallest relative distance of any gate quantity to its threshold.
    """
    assoc = [-1] * len(tracks)
    used = [False] * len(clusters)
    margin = math.inf
    for r, tr in enumerate(tracks):
        if not tr["alive"]:
            continue
        for c, cl in enumerate(clusters):
            if not cl["valid"]:
                continue
            if tr["has_v"]:
                pred = [tr["p"][i] + tr["v"][i] * tr["T"] for i in range(3)]
                d_th = p["d_th1"]
            else:
                pred = list(tr["p"])
                d_th = p["d_th2"]
            d = math.sqrt(sum((pred[i] - cl["p"][i]) ** 2 for i in range(3)))
            dV = abs(cl["V"] - tr["V"])
            dn = abs(cl["n"] - tr["n"])
            for q, th in ((d, d_th), (dV, p["f_V"] * tr["V"]), (dn, p["f_n"] * tr["n"])):
                margin = min(margin, abs(q - th) / max(th, 1e-12))
            if d < d_th and dV < p["f_V"] * tr["V"] and dn < p["f_n"] * tr["n"]:
                if assoc[r] == -1:  # "the first element is chosen"
                    assoc[r] = c
                    used[c] = True
    return assoc, used, margin


def greedy_oracle(dist, gate):
    """One-to-one greedy: sort admissible pairs by (distance, track, cluster), take when free."""
    pairs = sorted((float(dist[r][c]), r, c) for r in range(len(gate)) for c in range(len(gate[0])) if gate[r][c])
    assoc = [-1] * len(gate)
    used = [False] * len(gate[0])
    for _, r, c in pairs:
        if assoc[r] == -1 and not used[c]:
            assoc[r] = c
            used[c] = True
    return assoc, used


# --------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------

def f32(lo, hi):
    """float32 values in [lo, hi] (bounds rounded inwards to float32)."""
    return st.floats(float(np.nextafter(np.float32(lo), np.float32(hi))),
                     float(np.nextafter(np.float32(hi), np.float32(lo))), width=32)


coord = f32(-0.15, 0.15)
vec3 = st.tuples(coord, coord, coord)
vel3 = st.tuples(*[f32(-1.5, 1.5)] * 3)
volume = f32(1e-3, 1.3e-3)
count = st.integers(25, 35)

track_st = st.fixed_dictionaries(dict(
    alive=st.booleans(), p=vec3, v=vel3, has_v=st.booleans(), T=f32(0.0, 0.1), V=volume, n=count))
cluster_st = st.fixed_dictionaries(dict(valid=st.booleans(), p=vec3, V=volume, n=count))
params_st = st.fixed_dictionaries(dict(
    d_th1=f32(0.03, 0.3), d_th2=f32(0.05, 0.4),
    f_V=f32(0.05, 0.6), f_n=f32(0.05, 0.6)))


def _arrays(tracks, clusters):
    tr = {k: np.array([t[k] for t in tracks]) for k in tracks[0]}
    cl = {k: np.array([c[k] for c in clusters]) for k in clusters[0]}
    table = clusters_of(cl["p"], cl["n"], cl["V"], cl["valid"])
    return tr, table


@pytest.fixture(scope="module")
def jit_associate():
    def f(tr, table, params, mode):
        pred = associate.gating_position(tr["p"], tr["v"], tr["has_v"], tr["T"])
        dist, gate = associate.gate_matrices(pred, tr["has_v"], tr["V"], tr["n"], tr["alive"], table, params.association)
        tc, used = associate.assign(dist, gate, mode)
        return dist, gate, tc, used

    return jax.jit(f, static_argnames="mode")


@pytest.fixture(scope="module")
def jit_assign():
    return jax.jit(associate.assign, static_argnames="mode")


# --------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------


def random_cases(test):
    """Hypothesis over M tracks, K clusters and gate parameters (one compiled shape)."""
    return SETTINGS(given(tracks=st.lists(track_st, min_size=M, max_size=M),
                          clusters=st.lists(cluster_st, min_size=K, max_size=K), p=params_st)(test))


def _run_case(jit_associate, tracks, clusters, p, mode):
    """Skip boundary-ambiguous cases; returns (oracle assoc, used, dist, gate, tc, cu) as numpy/lists."""
    assoc, used, margin = algorithm1(tracks, clusters, p)
    assume(margin > BOUNDARY_MARGIN)
    tr, table = _arrays(tracks, clusters)
    out = jit_associate(tr, table, PAPER_PARAMS.replace(**p), mode)
    dist, gate, tc, cu = (np.asarray(a) for a in out)
    return assoc, used, dist, gate, list(tc), list(cu)


@random_cases
def test_paper_mode_equals_algorithm1(jit_associate, tracks, clusters, p):
    assoc, used, _, _, tc, cu = _run_case(jit_associate, tracks, clusters, p, "paper")
    assert tc == assoc
    assert cu == used


@random_cases
def test_gates_and_greedy_equal_python(jit_associate, tracks, clusters, p):
    _, _, dist, gate, tc, cu = _run_case(jit_associate, tracks, clusters, p, "greedy")
    for r, t in enumerate(tracks):
        pred = np.asarray(t["p"], np.float64) + (np.asarray(t["v"], np.float64) * t["T"] if t["has_v"] else 0.0)
        for c, cl in enumerate(clusters):
            assert dist[r, c] == pytest.approx(np.linalg.norm(pred - np.asarray(cl["p"])), abs=DIST_TOL)
    # the gate is exactly Algorithm 1's admissibility relation, pair by pair
    pair_gate = [[algorithm1([t], [cl], p)[0][0] == 0 for cl in clusters] for t in tracks]
    np.testing.assert_array_equal(gate, np.array(pair_gate))
    assoc, used = greedy_oracle(dist, gate)
    assert tc == assoc
    assert cu == used


small_dist = st.lists(st.lists(st.integers(0, 4), min_size=K, max_size=K), min_size=M, max_size=M)
bool_mat = st.lists(st.lists(st.booleans(), min_size=K, max_size=K), min_size=M, max_size=M)


@SETTINGS
@given(dist=small_dist, gate=bool_mat)
def test_assign_with_ties(jit_assign, dist, gate):
    """Integer distances: many exact ties, broken by slot order in both modes."""
    d = np.asarray(dist, np.float32)
    g = np.asarray(gate, bool)
    tc, cu = jit_assign(d, g, "greedy")
    assoc, used = greedy_oracle(d, g)
    assert list(np.asarray(tc)) == assoc and list(np.asarray(cu)) == used
    # one-to-one and maximal: no admissible pair is left with both ends free
    tc = np.asarray(tc)
    taken = tc[tc >= 0]
    assert len(set(taken.tolist())) == len(taken)
    assert not any(g[r, c] and tc[r] < 0 and not np.asarray(cu)[c] for r in range(M) for c in range(K))
    tp, cp = jit_assign(d, g, "paper")
    first = [int(np.argmax(row)) if row.any() else -1 for row in g]
    assert list(np.asarray(tp)) == first
    assert list(np.asarray(cp)) == [any(f == c for f in first) for c in range(K)]


def _one_track(p_r, v_r, T, has_v=True):
    """A single alive track with V = 1e-3, n = 30 padded to M slots (others dead)."""
    z = np.zeros((M, 3), np.float32)
    v = np.zeros((M, 3), np.float32)
    z[0], v[0] = p_r, v_r
    hv = np.zeros(M, bool)
    hv[0] = has_v
    alive = np.zeros(M, bool)
    alive[0] = True
    return dict(p=z, v=v, has_v=hv, T=np.full(M, T, np.float32), V=np.full(M, 1e-3, np.float32),
                n=np.full(M, 30, np.int32), alive=alive)


def test_gate_uses_forward_prediction(jit_associate):
    """A track at x=0 moving at +2 m/s, last matched 3 frames ago (T = 3/45 s): predicted at
    x = +0.133. The cluster there matches (d_th1 = 0.075); a cluster at the sign-flipped
    prediction p(r) - v(r)T = -0.133, or at the unpredicted p(r), does not."""
    T = 3.0 / 45.0
    tr = _one_track([0.0, 0.0, 1.0], [2.0, 0.0, 0.0], T)
    params = PAPER_PARAMS
    for x_c, expect in ((2.0 * T, 0), (-2.0 * T, -1), (0.0, -1)):
        cent = np.tile(np.float32([x_c, 0.0, 1.0]), (K, 1))
        valid = np.zeros(K, bool)
        valid[0] = True
        table = clusters_of(cent, np.full(K, 30), np.full(K, 1e-3), valid)
        _, _, tc, _ = jit_associate(tr, table, params, "greedy")
        assert int(tc[0]) == expect, x_c


def test_gate_thresholds_and_relative_gates(jit_associate):
    """d_th2 without a velocity; strict volume and count gates relative to the track."""
    params = PAPER_PARAMS  # d_th1 0.075, d_th2 0.2, f_V = f_n = 0.2
    tr = _one_track([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 0.0, has_v=False)
    cent = np.zeros((K, 3), np.float32)
    cent[:, 2] = 1.0
    cent[:4, 0] = [0.15, 0.15, 0.25, 0.15]   # within d_th2, within, outside, within
    n = np.array([30, 30, 30, 36, 30, 30, 30])  # |36-30| = 6 >= 0.2*30
    V = np.array([1e-3, 1.25e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3], np.float32)  # 0.25e-3 >= 0.2e-3
    valid = np.array([1, 1, 1, 1, 0, 0, 0], bool)
    _, gate, tc, _ = jit_associate(tr, clusters_of(cent, n, V, valid), params, "paper")
    np.testing.assert_array_equal(np.asarray(gate)[0], [True, False, False, False, False, False, False])
    assert not np.asarray(gate)[1:].any()  # dead slots admit nothing
    tr["has_v"][0] = True  # same geometry with a (zero) velocity: d_th1 = 0.075 now rejects 0.15
    _, gate, _, _ = jit_associate(tr, clusters_of(cent, n, V, valid), params, "paper")
    assert not np.asarray(gate).any()


def test_paper_mode_shares_a_cluster_greedy_does_not(jit_associate):
    """The two defects of Algorithm 1 the greedy default fixes (module docstring)."""
    z = np.zeros((M, 3), np.float32)
    z[:, 2] = 1.0
    z[1, 0] = 0.05
    tr = dict(p=z, v=np.zeros((M, 3), np.float32), has_v=np.zeros(M, bool), T=np.zeros(M, np.float32),
              V=np.full(M, 1e-3, np.float32), n=np.full(M, 30, np.int32), alive=np.arange(M) < 2)
    cent = np.zeros((K, 3), np.float32)
    cent[:, 2] = 1.0
    cent[0, 0], cent[1, 0] = 0.12, 0.06   # slot 0 (bigger) is farther from both tracks
    valid = np.arange(K) < 2
    table = clusters_of(cent, np.full(K, 30), np.full(K, 1e-3), valid)
    _, _, tp, up = jit_associate(tr, table, PAPER_PARAMS, "paper")
    _, _, tg, ug = jit_associate(tr, table, PAPER_PARAMS, "greedy")
    # paper: track 0 takes slot 0 although slot 1 is closer, and slot 0 also feeds track 1
    assert list(np.asarray(tp)[:2]) == [0, 0]
    # greedy: track 1 (x=0.05) takes the nearest cluster (0.06) first, track 0 gets the other
    assert list(np.asarray(tg)[:2]) == [0, 1] and np.asarray(ug)[:2].all()
    assert list(np.asarray(up)[:2]) == [True, False]


def test_assign_rejects_unknown_mode():
    with pytest.raises(ValueError, match="assignment mode"):
        associate.assign(jnp.zeros((2, 2)), jnp.ones((2, 2), bool), "hungarian")


def test_vmap_over_params_equals_separate_runs(jit_associate):
    rng = np.random.default_rng(0)
    tr = dict(p=rng.uniform(-0.2, 0.2, (M, 3)).astype(np.float32), v=rng.uniform(-1, 1, (M, 3)).astype(np.float32),
              has_v=rng.random(M) < 0.5, T=np.full(M, 1 / 45, np.float32), V=np.full(M, 1e-3, np.float32),
              n=np.full(M, 30, np.int32), alive=np.ones(M, bool))
    table = clusters_of(rng.uniform(-0.2, 0.2, (K, 3)), np.full(K, 31), np.full(K, 1.05e-3), np.ones(K, bool))
    plist = [PAPER_PARAMS.replace(d_th1=t, d_th2=2 * t) for t in np.linspace(0.02, 0.3, 8)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *plist)
    for mode in ("paper", "greedy"):
        out = jax.vmap(lambda p, mode=mode: jit_associate(tr, table, p, mode))(stacked)
        for i, p in enumerate(plist):
            one = jit_associate(tr, table, p, mode)
            for a, b in zip(out, one):
                np.testing.assert_array_equal(np.asarray(a[i]), np.asarray(b))
        assert len({tuple(np.asarray(out[2][i])) for i in range(8)}) > 1  # the sweep changes the result


def test_greedy_at_full_size_equals_python(jit_assign):
    """M = 32, K = 64 (the shipped capacities), dense gates with quantised distances."""
    rng = np.random.default_rng(11)
    for _ in range(5):
        d = (rng.integers(0, 50, (32, 64)) / 50).astype(np.float32)
        g = rng.random((32, 64)) < 0.5
        tc, cu = jit_assign(d, g, "greedy")
        assoc, used = greedy_oracle(d, g)
        assert list(np.asarray(tc)) == assoc and list(np.asarray(cu)) == used


def test_gate_matrices_shape_errors_name_the_argument():
    tr = _one_track([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 0.0)
    table = clusters_of(np.zeros((K, 3)), np.full(K, 30), np.full(K, 1e-3), np.ones(K, bool))
    args = [tr["p"], tr["has_v"], tr["V"], tr["n"], tr["alive"]]
    with pytest.raises(ValueError, match=r"track_volume must have shape \(6,\)"):
        associate.gate_matrices(*args[:2], tr["V"][:3], *args[3:], table, PAPER_PARAMS.association)
    with pytest.raises(ValueError, match=r"pred_pos must have shape \(6, 3\)"):
        associate.gate_matrices(tr["p"][:, :2], *args[1:], table, PAPER_PARAMS.association)
