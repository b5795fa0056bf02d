"""Interacting multiple models (motion: imm) against filterpy's IMMEstimator, the Markov
chain's composition, the constant-velocity step it reduces to, and what it is for."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import IMMEstimator
from filterpy.kalman import KalmanFilter as FilterpyKF

from conftest import PAPER_PARAMS
from jaxtrack import imm, kalman

# float32 against filterpy's float64 over 25 cycles (covariance entries O(1e-4 .. 10)):
# float32 rounding of the mixing sums, measured on each entry's own scale: a state entry
# against its standard deviation, a covariance entry against sqrt(P_ii P_jj)
IMM_REL = 1e-3
PROB_TOL = 1e-4
# jax.grad of a float32 likelihood sum (70 frames) against central differences in the
# log-parameters
GRAD_RTOL = 3e-2
GRAD_ATOL = 2e-4
FD_EPS = 1e-2
T = 1.0 / 45.0
PARAMS = PAPER_PARAMS.filter.replace(r_diag=[1e-3, 2e-3, 5e-4], q_diag=[1e-5] * 3 + [0.05] * 3,
                                     q_acc=[0.2, 0.5, 1.0], p0_acc=2.0, imm_switch=3.0)


@pytest.fixture(scope="module")
def jitted():
    return (jax.jit(imm.predict, static_argnames="q_model"), jax.jit(imm.update))


def _model_matrices(dt, params):
    """Phi and Q of both models written out in numpy (float64), in the shared state
    [p; v; a]: constant velocity (the paper's scaled diagonal Q on [p; v], nothing on a,
    which the transition zeroes) and constant acceleration (that Q plus the Wiener-process
    acceleration of jerk density q_acc / dt_nominal)."""
    dt = float(dt)
    i3, o3 = np.eye(3), np.zeros((3, 3))
    qcv = np.zeros((9, 9))
    qcv[:6, :6] = np.diag(np.asarray(params.q_diag, np.float64)) * dt / float(params.dt_nominal)
    f_cv = np.block([[i3, dt * i3, o3], [o3, i3, o3], [o3, o3, o3]])
    f_ca = np.block([[i3, dt * i3, dt * dt / 2 * i3], [o3, i3, dt * i3], [o3, o3, i3]])
    qj = np.diag(np.asarray(params.q_acc, np.float64) / float(params.dt_nominal))
    q_ca = qcv + np.block([[qj * dt**5 / 20, qj * dt**4 / 8, qj * dt**3 / 6],
                           [qj * dt**4 / 8, qj * dt**3 / 3, qj * dt**2 / 2],
                           [qj * dt**3 / 6, qj * dt**2 / 2, qj * dt]])
    return np.stack([f_cv, f_ca]), np.stack([qcv, q_ca])


def _close(x, P, x_ref, P_ref, what=""):
    """x, P equal the float64 oracle's on each entry's own scale (IMM_REL)."""
    x, P = np.asarray(x, np.float64), np.asarray(P, np.float64)
    sd = np.sqrt(np.diag(P_ref))
    assert np.all(np.abs(x - x_ref) <= IMM_REL * (np.abs(x_ref) + sd)), (what, x - x_ref, sd)
    assert np.all(np.abs(P - P_ref) <= IMM_REL * np.outer(sd, sd) + 1e-12), (what, np.abs(P - P_ref).max())


def _match(prob, x, P):
    """The moment-matched Gaussian of per-model (x, P) under prob, in numpy."""
    mean = sum(p * xi for p, xi in zip(prob, x))
    return mean, sum(p * (Pi + np.outer(xi - mean, xi - mean)) for p, xi, Pi in zip(prob, x, P))


def _filterpy_imm(x0, P0, mu, params, dt):
    """filterpy's IMMEstimator over two 9-state KalmanFilters with the numpy matrices above
    and the chain's switch matrix."""
    F, Q = _model_matrices(np.float32(dt), params)
    filters = []
    for j in range(imm.N_MODES):
        kf = FilterpyKF(dim_x=9, dim_z=3)
        kf.x, kf.P = x0[j].astype(np.float64).copy(), P0[j].astype(np.float64).copy()
        kf.F, kf.Q = F[j], Q[j]
        kf.H = np.hstack([np.eye(3), np.zeros((3, 6))])
        kf.R = np.diag(np.asarray(params.r_diag, np.float64))
        filters.append(kf)
    pi = np.asarray(imm.switch_matrix(np.float32(dt), params.imm_switch), np.float64)
    return IMMEstimator(filters, np.asarray(mu, np.float64), pi)


def test_imm_cycle_matches_filterpy_imm_estimator(jitted):
    """Two tracks through 25 cycles of mixing, prediction and update (an object that
    accelerates from the tenth frame on, 2 cm noise): the per-model predictions, the
    posterior per-model states and covariances, the model probabilities and the combined
    estimate equal filterpy's IMMEstimator step for step, and the gates' combined
    prediction the numpy moment match under the predicted probabilities (IMM_REL,
    PROB_TOL), under jit.
    The models' probabilities move (the oracle is not trivially satisfied by a fixed mix)."""
    predict, update = jitted
    rng = np.random.default_rng(3)
    m = 2
    x0 = np.zeros((m, 2, 9), np.float32)
    x0[:, :, :3] = rng.normal(size=(m, 1, 3))
    A = rng.normal(size=(m, 2, 9, 9)) / 6.0
    P0 = (A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(9)).astype(np.float32)
    mu0 = np.array([[0.3, 0.7], [0.8, 0.2]], np.float32)
    oracle = [_filterpy_imm(x0[i], P0[i], mu0[i], PARAMS, T) for i in range(m)]
    modes = imm.Modes(prob=jnp.asarray(mu0), x=jnp.asarray(x0), P=jnp.asarray(P0))
    t = np.arange(1, 26) * T
    acc = np.where(t > 10 * T, 3.0, 0.0)
    truth = x0[:, 0, None, :3] + (0.5 * t + 0.5 * acc * (t - 10 * T) ** 2)[None, :, None] * np.array([1.0, -0.5, 0.2])
    zs = (truth + rng.normal(scale=0.02, size=truth.shape)).astype(np.float32)
    probs = []
    for k in range(len(t)):
        pred, xp, Pp = predict(modes, np.float32(T), PARAMS)
        for i, f in enumerate(oracle):
            f.predict()
            for j in range(2):
                _close(pred.x[i, j], pred.P[i, j], f.filters[j].x, f.filters[j].P, f"prior {k} {i} {j}")
            np.testing.assert_allclose(np.asarray(pred.prob[i]), f.cbar, atol=PROB_TOL)
            # what the gates read: the prediction combined under the predicted probabilities
            # (filterpy's own prior combines under the previous posterior instead)
            _close(xp[i], Pp[i], *_match(f.cbar, [g.x for g in f.filters], [g.P for g in f.filters]), f"gate {k}")
        modes, x, P = update(pred, jnp.asarray(zs[:, k]), jnp.ones(m, bool), PARAMS)
        for i, f in enumerate(oracle):
            f.update(zs[i, k].astype(np.float64))
            np.testing.assert_allclose(np.asarray(modes.prob[i]), f.mu, atol=PROB_TOL)
            for j in range(2):
                _close(modes.x[i, j], modes.P[i, j], f.filters[j].x, f.filters[j].P, f"posterior {k} {i} {j}")
            _close(x[i], P[i], f.x, f.P, f"combined {k} {i}")
        probs.append(np.asarray(modes.prob))
    probs = np.array(probs)
    assert probs[..., 1].max() - probs[..., 1].min() > 0.3


def test_transitions_are_the_two_textbook_models():
    """imm.transitions equals the numpy matrices above (cv padded with zeros, ca) at three
    steps, and a model whose probability underflows keeps its own state in the mixing."""
    for dt in (0.0, T, 0.1):
        F, Q = imm.transitions(np.float32(dt), PARAMS)
        Fn, Qn = _model_matrices(np.float32(dt), PARAMS)
        np.testing.assert_allclose(np.asarray(F), Fn, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.asarray(Q), Qn, rtol=1e-5, atol=1e-9)
    x = np.stack([np.full(9, 1.0), np.full(9, 2.0)])[None].astype(np.float32)
    P = np.tile(np.eye(9, dtype=np.float32), (1, 2, 1, 1))
    x0, P0, c = imm.mix(imm.Modes(jnp.asarray([[1.0, 0.0]]), jnp.asarray(x), jnp.asarray(P)), jnp.eye(2)[None])
    np.testing.assert_array_equal(np.asarray(c), [[1.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(x0), x)
    np.testing.assert_array_equal(np.asarray(P0), P)


def test_switch_matrix_is_a_markov_chain_in_seconds():
    """Rows sum to 1, dt 0 is the identity, long gaps forget the model (1/2 each), and
    ``pi(a) pi(b) = pi(a + b)`` (the chain is in continuous time: the same behaviour at 30
    and 45 fps, whatever frames are dropped)."""
    for rate in (0.0, 0.5, 3.0):
        for a, b in ((T, T), (0.013, 0.07), (0.0, 0.2)):
            pa, pb, pab = (np.asarray(imm.switch_matrix(np.float32(d), rate), np.float64) for d in (a, b, a + b))
            np.testing.assert_allclose(pa.sum(-1), 1.0, atol=1e-6)
            np.testing.assert_allclose(pa @ pb, pab, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(imm.switch_matrix(np.float32(0.0), rate)), np.eye(2))
    np.testing.assert_allclose(np.asarray(imm.switch_matrix(np.float32(100.0), 1.0)), 0.5, atol=1e-6)


def test_unmeasured_track_keeps_predicted_models_and_probabilities(jitted):
    """A slot outside the mask keeps the predicted per-model states and ``prob = c``
    (``pi^T mu``) bit for bit, and its combination is the combination of the prediction."""
    predict, update = jitted
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 2, 9)).astype(np.float32)
    A = rng.normal(size=(3, 2, 9, 9)) / 6.0
    P = (A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(9)).astype(np.float32)
    mu = np.array([[0.5, 0.5], [0.9, 0.1], [0.05, 0.95]], np.float32)
    pred, xp, Pp = predict(imm.Modes(jnp.asarray(mu), jnp.asarray(x), jnp.asarray(P)), np.float32(2 * T), PARAMS)
    pi = np.asarray(imm.switch_matrix(np.float32(2 * T), PARAMS.imm_switch))
    np.testing.assert_allclose(np.asarray(pred.prob), mu @ pi, atol=1e-6)
    z = np.full((3, 3), np.nan, np.float32)
    z[1] = np.asarray(xp[1, :3]) + 0.01
    post, xu, Pu = update(pred, jnp.asarray(z), jnp.asarray([False, True, False]), PARAMS)
    for i in (0, 2):
        np.testing.assert_array_equal(np.asarray(post.x[i]), np.asarray(pred.x[i]))
        np.testing.assert_array_equal(np.asarray(post.P[i]), np.asarray(pred.P[i]))
        np.testing.assert_array_equal(np.asarray(post.prob[i]), np.asarray(pred.prob[i]))
        np.testing.assert_allclose(np.asarray(xu[i]), np.asarray(xp[i]), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(np.asarray(Pu[i]), np.asarray(Pp[i]), rtol=1e-6, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(xu))) and not np.allclose(np.asarray(post.prob[1]), np.asarray(pred.prob[1]))


def _run(params, motion, zs, dt=T):
    """Filter one track's centroids ``zs`` (N, 3) with ``motion``; its velocities (N-1, 3)."""
    x, P = kalman.init_state(jnp.asarray(zs[:1]), params, "cv" if motion == "cv" else "ca")
    modes = imm.born(imm.empty(1), jnp.ones(1, bool), x, P) if motion == "imm" else None
    return np.asarray(_scan(params, (x, P, modes), jnp.asarray(zs[1:]), np.float32(dt), motion))


@functools.partial(jax.jit, static_argnames="motion")
def _scan(params, carry, zs, dt, motion):
    one = jnp.ones(1, bool)

    def body(c, z):
        x, P, modes = c
        if modes is None:
            x, P = kalman.update(*kalman.predict(x, P, dt, params), z[None], one, params)
        else:
            modes, x, P = imm.update(imm.predict(modes, dt, params)[0], z[None], one, params)
        return (x, P, modes), x[0, 3:6]

    return jax.lax.scan(body, carry, zs)[1]


def test_imm_follows_accelerations_and_stays_quiet_on_steady_motion():
    """What the mixture is for, on two one-object tracks at 45 Hz with 3 mm noise: on a
    swing (0.5 Hz, 0.3 m) the IMM's velocity error is below the constant-velocity
    filter's; on steady motion (0.5 m/s) its velocity noise is below the
    constant-acceleration filter's. The same parameters throughout."""
    p = PARAMS.replace(r_diag=[1e-5] * 3, q_diag=[1e-6] * 3 + [1e-3] * 3, q_acc=[0.1] * 3, imm_switch=1.0)
    t = np.arange(181) * T
    rng = np.random.default_rng(11)
    w = 2 * np.pi * 0.5
    swing = np.stack([0.3 * np.sin(w * t), 0 * t, 0 * t], -1)
    swing_v = np.stack([0.3 * w * np.cos(w * t), 0 * t, 0 * t], -1)
    steady = np.stack([0.5 * t, 0.2 * t, 0 * t], -1)
    steady_v = np.broadcast_to([0.5, 0.2, 0.0], steady.shape)
    late = t[1:] >= 1.0

    def rmse(truth, truth_v):   # the three filters on the same noisy centroids
        zs = (truth + rng.normal(scale=3e-3, size=truth.shape)).astype(np.float32)
        out = {}
        for motion in ("cv", "ca", "imm"):
            e = _run(p, motion, zs) - truth_v[1:]
            out[motion] = float(np.sqrt(np.mean(np.sum(e[late] ** 2, -1))))
        return out

    swing_err, steady_err = rmse(swing, swing_v), rmse(steady, steady_v)
    assert swing_err["imm"] < swing_err["cv"], swing_err
    assert steady_err["imm"] < steady_err["ca"], steady_err


def test_innovation_likelihood_gradient_through_the_mixture_matches_central_differences():
    """The negative log-likelihood of a swing's one-step predictions under the IMM (the
    quantity ``jaxtrack fit`` minimises), differentiated in the log of ``r_diag``, ``q_acc``
    and ``imm_switch`` through the mixing, the model probabilities and the updates, under
    jit and vmapped over two tracks: jax.grad equals central differences (GRAD_RTOL,
    GRAD_ATOL; every gradient checked is far from 0)."""
    base = PARAMS.replace(r_diag=[1e-5] * 3, q_diag=[1e-6] * 3 + [1e-3] * 3, q_acc=[0.05] * 3, imm_switch=2.0)
    t = np.arange(90) * T
    rng = np.random.default_rng(2)
    w = 2 * np.pi * np.array([0.5, 0.8])[:, None]
    truth = np.stack([0.3 * np.sin(w * t), 0.1 * np.cos(w * t), 0 * w * t], -1)
    zs = jnp.asarray(truth + rng.normal(scale=3e-3, size=truth.shape), jnp.float32)   # (2 tracks, 90, 3)

    def nll(theta):
        fp = base.replace(r_diag=jnp.exp(theta[0]) * jnp.ones(3), q_acc=jnp.exp(theta[1]) * jnp.ones(3),
                          imm_switch=jnp.exp(theta[2]))
        x, P = kalman.init_state(zs[:, 0], fp, "ca")
        modes = imm.born(imm.empty(2), jnp.ones(2, bool), x, P)

        def body(md, z):
            pred, xp, Pp = imm.predict(md, np.float32(T), fp)
            st = kalman.innovation_stats(xp, Pp, z, jnp.ones(2, bool), fp)
            return imm.update(pred, z, jnp.ones(2, bool), fp)[0], jnp.sum(st.nll)

        _, per = jax.lax.scan(body, modes, jnp.swapaxes(zs[:, 1:], 0, 1))
        return jnp.sum(per[20:]) / 70.0

    theta = jnp.log(jnp.asarray([1e-5, 0.05, 2.0], jnp.float32))
    vg = jax.jit(jax.value_and_grad(nll))
    _, g = vg(theta)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(FD_EPS)
        fd = (float(vg(theta + e)[0]) - float(vg(theta - e)[0])) / (2 * FD_EPS)
        np.testing.assert_allclose(float(g[i]), fd, rtol=GRAD_RTOL, atol=GRAD_ATOL, err_msg=f"theta[{i}]")
        assert abs(fd) > 10 * GRAD_ATOL, (i, fd)


#: two compilations of the same float32 prediction (with the scale per track or for all)
QUIET_RTOL = 1e-6


def test_the_quiet_model_is_quiet_only_for_the_tracks_named():
    """``imm.predict(..., quiet=mask)``: the tracks in the mask predict as with ``imm_quiet``,
    the others as with ``imm_quiet`` 1 (oracle: the same prediction with the scale set for
    every track), under jit; None quiets every track."""
    rng = np.random.default_rng(3)
    m = 4
    A = rng.normal(size=(m, 2, 9, 9)) / 3.0
    modes = imm.Modes(prob=jnp.asarray(rng.dirichlet([1, 1], size=m), jnp.float32),
                      x=jnp.asarray(rng.normal(size=(m, 2, 9)), jnp.float32),
                      P=jnp.asarray(A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(9), jnp.float32))
    fp = PARAMS.replace(imm_quiet=1e-3)
    mask = jnp.asarray([True, False, True, False])
    run = jax.jit(imm.predict, static_argnames="q_model")
    got = run(modes, np.float32(T), fp, quiet=mask)
    quiet, loud = run(modes, np.float32(T), fp), run(modes, np.float32(T), fp.replace(imm_quiet=1.0))
    for g, q, lo in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(quiet), jax.tree_util.tree_leaves(loud)):
        sel = np.asarray(mask).reshape((-1,) + (1,) * (g.ndim - 1))
        np.testing.assert_allclose(np.asarray(g), np.where(sel, np.asarray(q), np.asarray(lo)), rtol=QUIET_RTOL, atol=0)
    assert not np.allclose(np.asarray(quiet[0].P[1]), np.asarray(loud[0].P[1]))   # the scale matters
