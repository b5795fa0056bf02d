"""Batched Kalman filter (constant velocity and constant acceleration) against filterpy, pykalman and robot.mat."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FilterpyKF
from pykalman import KalmanFilter as PykalmanKF
from pykalman.datasets import load_robot

from conftest import PAPER_PARAMS
from jaxtrack import kalman

# float32 single steps in a well-conditioned regime (covariance entries O(1..50)).
KF_TOL = 1e-5
# robot.mat recursion (500 steps, states up to ~220, covariances up to ~130) compared in
# float64: the file's reference is a double-precision MATLAB filter and float32 rounding
# accumulates to ~2e-4 absolute (~1e-6 relative to the values) over the run, which is
# float32's resolution, not a filter error. The float32 run is checked relative to scale.
ROBOT_TOL_X64 = 1e-5
ROBOT_REL_TOL_F32 = 2e-5

M = 16
PARAMS = PAPER_PARAMS.filter   # the paper's Q and R; the filter reads only its parameter group


def _random_batch(seed, m=M):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, 6)).astype(np.float32)
    A = rng.normal(size=(m, 6, 6)) / np.sqrt(6)
    P = (A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(6)).astype(np.float32)
    z = (x[:, :3] + rng.normal(size=(m, 3))).astype(np.float32)
    dt = rng.uniform(0.0, 0.1, size=m).astype(np.float32)
    return x, P, z, dt


def _cv_matrices(dt, params=PARAMS):
    F, Q = kalman.transition(jnp.float32(dt), params)
    return np.asarray(F, np.float64), np.asarray(Q, np.float64)


def _filterpy(x, P, params=PARAMS):
    kf = FilterpyKF(dim_x=6, dim_z=3)
    kf.x = np.asarray(x, np.float64).copy()
    kf.P = np.asarray(P, np.float64).copy()
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.diag(np.asarray(params.r_diag, np.float64))
    return kf


@pytest.fixture(scope="module")
def jit_predict():
    return jax.jit(kalman.predict, static_argnames="q_model")


@pytest.fixture(scope="module")
def jit_update():
    return jax.jit(kalman.update)


def test_transition_is_paper_model_at_nominal_rate():
    F, Q = kalman.transition(PARAMS.dt_nominal, PARAMS)
    T = float(PARAMS.dt_nominal)
    expect_F = np.block([[np.eye(3), T * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    np.testing.assert_allclose(np.asarray(F), expect_F, rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(np.asarray(Q), np.diag([0.1, 0.1, 0.1, 10, 10, 10]), rtol=KF_TOL)
    # A dropped frame (two periods) doubles the scaled Q; dt = 0 predicts nothing.
    _, Q2 = kalman.transition(2 * T, PARAMS)
    np.testing.assert_allclose(np.asarray(Q2), 2 * np.asarray(Q), rtol=KF_TOL)
    F0, Q0 = kalman.transition(0.0, PARAMS)
    np.testing.assert_array_equal(np.asarray(F0), np.eye(6))
    np.testing.assert_array_equal(np.asarray(Q0), np.zeros((6, 6)))
    with pytest.raises(ValueError, match="q_model"):
        kalman.transition(T, PARAMS, q_model="singer")


def test_predict_matches_filterpy(jit_predict):
    x, P, _, dt = _random_batch(0)
    xp, Pp = jit_predict(x, P, dt, PARAMS)
    for i in range(M):
        kf = _filterpy(x[i], P[i])
        kf.F, kf.Q = _cv_matrices(dt[i])
        kf.predict()
        np.testing.assert_allclose(np.asarray(xp[i]), kf.x, rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pp[i]), kf.P, rtol=KF_TOL, atol=KF_TOL)


def test_update_matches_filterpy_and_mask_keeps_prediction(jit_update):
    x, P, z, _ = _random_batch(1)
    mask = np.arange(M) % 3 != 0
    z = z.copy()
    z[~mask] = np.nan  # unmatched rows may carry garbage; it must not leak
    xu, Pu = jit_update(x, P, z, mask, PARAMS)
    for i in range(M):
        if not mask[i]:
            np.testing.assert_array_equal(np.asarray(xu[i]), x[i])
            np.testing.assert_array_equal(np.asarray(Pu[i]), P[i])
            continue
        kf = _filterpy(x[i], P[i])
        kf.update(z[i].astype(np.float64))
        np.testing.assert_allclose(np.asarray(xu[i]), kf.x, rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pu[i]), kf.P, rtol=KF_TOL, atol=KF_TOL)
    assert np.all(np.isfinite(np.asarray(xu))) and np.all(np.isfinite(np.asarray(Pu)))


def test_sequence_with_dropped_frames_matches_pykalman(jit_predict, jit_update):
    """A constant-velocity track at 45 Hz with jitter and dropped frames: predict + update
    per frame equal pykalman's filter_update with the same per-step Phi(dt), Q(dt)."""
    rng = np.random.default_rng(2)
    params = PARAMS.replace(r_diag=[0.01, 0.01, 0.01])  # a realistic centroid noise
    T = float(params.dt_nominal)
    steps = rng.choice([1, 1, 1, 2, 3], size=60) * T + rng.uniform(-2e-3, 2e-3, size=60)
    stamps = np.cumsum(steps)
    truth = np.array([0.5, -0.2, 1.0]) + np.outer(stamps, [1.2, -0.4, 0.1])
    zs = (truth + rng.normal(scale=0.05, size=truth.shape)).astype(np.float32)
    x0, P0 = kalman.init_state(jnp.asarray(zs[0]), params)
    x, P = np.asarray(x0)[None], np.asarray(P0)[None]
    H = np.hstack([np.eye(3), np.zeros((3, 3))])
    R = np.diag(np.asarray(params.r_diag, np.float64))
    pk = PykalmanKF(observation_matrices=H, observation_covariance=R)
    m, c = np.asarray(x0, np.float64), np.asarray(P0, np.float64)
    for t in range(1, len(stamps)):
        dt = np.float32(stamps[t] - stamps[t - 1])
        x, P = jit_predict(x, P, dt[None], params)
        x, P = jit_update(x, P, zs[t][None], np.ones(1, bool), params)
        F, Q = _cv_matrices(dt, params)
        m, c = pk.filter_update(m, c, zs[t].astype(np.float64), transition_matrix=F, transition_covariance=Q)
        np.testing.assert_allclose(np.asarray(x[0]), m, rtol=KF_TOL, atol=KF_TOL, err_msg=f"step {t}")
        np.testing.assert_allclose(np.asarray(P[0]), c, rtol=KF_TOL, atol=KF_TOL, err_msg=f"step {t}")


def _robot_filter(data, dtype):
    """Generic predict_one/update_one over pykalman's robot.mat (5-D state, 2-D
    observation, transition offsets b_t, observation offset d; step 0 unobserved)."""
    A, C = jnp.asarray(data.transition_matrix, dtype), jnp.asarray(data.observation_matrix, dtype)
    Q, R = jnp.asarray(data.transition_covariance, dtype), jnp.asarray(data.observation_covariance, dtype)
    b = jnp.asarray(np.vstack([np.zeros((1, 5)), data.transition_offsets]), dtype)
    z = jnp.asarray(np.ma.getdata(data.observations) - data.observation_offset, dtype)
    observed = jnp.asarray(~np.ma.getmaskarray(data.observations).any(axis=1))
    first = jnp.arange(data.n_timesteps) == 0

    def body(carry, inp):
        x, P = carry
        bt, zt, obs, is_first = inp
        xp, Pp = kalman.predict_one(x, P, A, Q)
        xp = jnp.where(is_first, x, xp + bt)
        Pp = jnp.where(is_first, P, Pp)
        xu, Pu = kalman.update_one(xp, Pp, zt, C, R)
        x, P = jnp.where(obs, xu, xp), jnp.where(obs, Pu, Pp)
        return (x, P), (x, P)

    init = (jnp.asarray(data.initial_state_mean, dtype), jnp.asarray(data.initial_state_covariance, dtype))
    _, (xs, Ps) = jax.lax.scan(body, init, (b, z, observed, first))
    return np.asarray(xs), np.asarray(Ps)


def test_generic_filter_reproduces_robot_mat_x64():
    data = load_robot()
    with jax.enable_x64(True):
        xs, Ps = _robot_filter(data, jnp.float64)
    np.testing.assert_allclose(xs, data.filtered_state_means, atol=ROBOT_TOL_X64, rtol=0)
    np.testing.assert_allclose(Ps, data.filtered_state_covariances, atol=ROBOT_TOL_X64, rtol=0)


def test_generic_filter_robot_mat_float32_relative():
    data = load_robot()
    xs, Ps = _robot_filter(data, jnp.float32)
    fm, fc = data.filtered_state_means, data.filtered_state_covariances
    assert np.max(np.abs(xs - fm)) / np.max(np.abs(fm)) < ROBOT_REL_TOL_F32
    assert np.max(np.abs(Ps - fc)) / np.max(np.abs(fc)) < ROBOT_REL_TOL_F32


def test_init_state():
    p = PARAMS.replace(p0_pos=0.5, p0_vel=7.0)
    z = jnp.asarray([[1.0, 2.0, 3.0], [-1.0, 0.0, 0.5]])
    x, P = kalman.init_state(z, p)
    np.testing.assert_array_equal(np.asarray(x), [[1, 2, 3, 0, 0, 0], [-1, 0, 0.5, 0, 0, 0]])
    np.testing.assert_array_equal(np.asarray(P), np.broadcast_to(np.diag([0.5] * 3 + [7.0] * 3), (2, 6, 6)))


def test_cwna_is_composable_and_scaled_is_not(jit_predict):
    """CWNA: predicting 2 dt once == predicting dt twice. The scaled (paper) Q differs by
    the cross terms, which is documented; this guards both statements."""
    x, P, _, _ = _random_batch(3, 4)
    dt = np.float32(2 * PARAMS.dt_nominal)
    for q_model, composable in (("cwna", True), ("scaled", False)):
        _, P2 = jit_predict(x, P, dt, PARAMS, q_model=q_model)
        _, P1 = jit_predict(x, P, dt / 2, PARAMS, q_model=q_model)
        _, P11 = jit_predict(x, P1, dt / 2, PARAMS, q_model=q_model)
        close = np.allclose(np.asarray(P2), np.asarray(P11), rtol=KF_TOL, atol=KF_TOL)
        assert close == composable, q_model


def test_joseph_update_stays_symmetric_positive_definite_float32(jit_predict, jit_update):
    """A hard float32 regime (R tiny against P): 300 predict/update cycles stay SPD."""
    params = PARAMS.replace(r_diag=[1e-6, 1e-6, 1e-6])
    x, P, z, _ = _random_batch(4)
    P = P * 1e3
    mask = np.ones(M, bool)
    for _ in range(300):
        x, P = jit_predict(x, P, np.float32(PARAMS.dt_nominal), params)
        x, P = jit_update(x, P, z, mask, params)
    P = np.asarray(P)
    np.testing.assert_array_equal(P, np.swapaxes(P, 1, 2))
    assert np.linalg.eigvalsh(P.astype(np.float64)).min() > 0


def test_jit_equals_eager_and_vmap_over_params(jit_predict, jit_update):
    x, P, z, dt = _random_batch(5)
    mask = np.arange(M) % 2 == 0
    xe, Pe = kalman.update(*kalman.predict(x, P, dt, PARAMS), z, mask, PARAMS)
    xj, Pj = jit_update(*jit_predict(x, P, dt, PARAMS), z, mask, PARAMS)
    np.testing.assert_allclose(np.asarray(xj), np.asarray(xe), rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(np.asarray(Pj), np.asarray(Pe), rtol=KF_TOL, atol=KF_TOL)

    scales = np.linspace(0.5, 4.0, 8)
    plist = [PARAMS.replace(r_diag=[s, s, s], q_diag=np.asarray(PARAMS.q_diag) * s) for s in scales]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *plist)

    def both(p):
        return kalman.update(*kalman.predict(x, P, dt, p), z, mask, p)

    xv, Pv = jax.jit(jax.vmap(both))(stacked)
    for i, p in enumerate(plist):
        xi, Pi = jit_update(*jit_predict(x, P, dt, p), z, mask, p)
        np.testing.assert_allclose(np.asarray(xv[i]), np.asarray(xi), rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pv[i]), np.asarray(Pi), rtol=KF_TOL, atol=KF_TOL)


def test_update_shape_errors_name_the_argument():
    x, P, z, _ = _random_batch(6, 4)
    with pytest.raises(ValueError, match=r"z must be \(M, 3\).*M=4.*z \(3, 3\)"):
        kalman.update(x, P, z[:3], np.ones(4, bool), PARAMS)
    with pytest.raises(ValueError, match=r"mask \(5,\)"):
        kalman.update(x, P, z, np.ones(5, bool), PARAMS)



def test_update_with_a_rank_one_noise_matches_filterpy(jit_update):
    """``r_cut`` u (M, 3): the textbook update with R = diag(r_diag) + u u^T (filterpy,
    float64) under jit, at the module's KF_TOL."""
    x, P, z, _ = _random_batch(3)
    rng = np.random.default_rng(4)
    u = (rng.normal(size=(M, 3)) * rng.uniform(0.0, 2.0, size=(M, 1))).astype(np.float32)
    mask = np.ones(M, bool)
    xu, Pu = jit_update(x, P, z, mask, PARAMS, noise=kalman.Noise(cut=u))
    for i in range(M):
        kf = _filterpy(x[i], P[i])
        kf.R = kf.R + np.outer(u[i], u[i]).astype(np.float64)
        kf.update(z[i].astype(np.float64))
        np.testing.assert_allclose(np.asarray(xu[i]), kf.x, rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pu[i]), kf.P, rtol=KF_TOL, atol=KF_TOL)


# a cut view's noise: millimetre P and R, a 0.5 m standard deviation along a diagonal: float32
# relative error of the position correction and of NIS / log det against float64
ILL_REL_TOL = 1e-3


def test_rank_one_noise_is_exact_where_a_closed_form_inverse_is_not():
    """R = 1e-6 I + u u^T with |u| = 0.5 m along (1,1,1)/sqrt(3) and P_pos = 2e-6 I: the
    float32 update and innovation statistics against numpy float64 (a closed-form 3x3
    inverse of S in float32 gets NIS wrong by a factor of 20 here)."""
    fp = PARAMS.replace(r_diag=jnp.full(3, 1e-6))
    P = np.diag([2e-6, 2e-6, 2e-6, 0.1, 0.1, 0.1])[None].astype(np.float32)
    P[0, 0, 3] = P[0, 3, 0] = 1e-5
    x = np.zeros((1, 6), np.float32)
    z = np.array([[1e-3, -5e-4, 2e-3]], np.float32)
    u = (0.5 * np.ones((1, 3)) / np.sqrt(3.0)).astype(np.float32)
    on = np.ones(1, bool)
    xu, _ = jax.jit(kalman.update)(x, P, z, on, fp, noise=kalman.Noise(cut=u))
    st = jax.jit(kalman.innovation_stats)(x, P, z, on, fp, kalman.Noise(cut=u))
    P64 = P[0].astype(np.float64)
    S = P64[:3, :3] + 1e-6 * np.eye(3) + np.outer(u[0], u[0]).astype(np.float64)
    K = P64[:, :3] @ np.linalg.inv(S)
    dx = K @ z[0].astype(np.float64)
    np.testing.assert_allclose(np.asarray(xu[0]), dx, rtol=ILL_REL_TOL, atol=1e-9)
    nis = float(z[0] @ np.linalg.solve(S, z[0].astype(np.float64)))
    np.testing.assert_allclose(float(st.nis[0]), nis, rtol=ILL_REL_TOL)
    logdet = np.linalg.slogdet(S)[1]
    np.testing.assert_allclose(2.0 * float(st.nll[0]) - float(st.nis[0]) - 3.0 * np.log(2 * np.pi), logdet,
                               rtol=ILL_REL_TOL)
    np.testing.assert_allclose(np.asarray(st.S[0]), S, rtol=1e-5, atol=1e-9)


def test_rank_one_noise_under_vmap(jit_update):
    """vmap over settings with ``r_cut`` equals the per-setting loop."""
    x, P, z, _ = _random_batch(5)
    u = np.broadcast_to(np.array([0.7, 0.0, 0.0], np.float32), (M, 3))
    mask = np.ones(M, bool)
    settings = (PARAMS, PARAMS.replace(r_diag=jnp.full(3, 0.3)))
    fps = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *settings)
    xs, Ps = jax.jit(jax.vmap(lambda fp: kalman.update(x, P, z, mask, fp, noise=kalman.Noise(cut=u))))(fps)
    for k, fp in enumerate(settings):
        xk, Pk = jit_update(x, P, z, mask, fp, noise=kalman.Noise(cut=u))
        np.testing.assert_allclose(np.asarray(xs[k]), np.asarray(xk), rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Ps[k]), np.asarray(Pk), rtol=KF_TOL, atol=KF_TOL)


# --------------------------------------------------------------------------------------
# Constant acceleration (motion: ca), against filterpy with the textbook 9-state matrices
# --------------------------------------------------------------------------------------

CA_PARAMS = PARAMS.replace(q_acc=[0.5, 1.0, 2.0], p0_acc=3.0)


def _ca_matrices(dt, params=CA_PARAMS):
    """Phi and Q of the constant-acceleration model written out in numpy (float64): the
    Wiener-process acceleration with jerk density q_acc / dt_nominal per axis, plus the
    paper's scaled diagonal Q on [p; v]."""
    dt = float(dt)
    i3 = np.eye(3)
    F = np.block([[i3, dt * i3, dt * dt / 2 * i3], [0 * i3, i3, dt * i3], [0 * i3, 0 * i3, i3]])
    qj = np.diag(np.asarray(params.q_acc, np.float64) / float(params.dt_nominal))
    Q = np.block([[qj * dt**5 / 20, qj * dt**4 / 8, qj * dt**3 / 6],
                  [qj * dt**4 / 8, qj * dt**3 / 3, qj * dt**2 / 2],
                  [qj * dt**3 / 6, qj * dt**2 / 2, qj * dt]])
    Q[:6, :6] += np.diag(np.asarray(params.q_diag, np.float64)) * dt / float(params.dt_nominal)
    return F, Q


def _random_batch9(seed, m=M):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, 9)).astype(np.float32)
    A = rng.normal(size=(m, 9, 9)) / 3.0
    P = (A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(9)).astype(np.float32)
    z = (x[:, :3] + rng.normal(size=(m, 3))).astype(np.float32)
    dt = rng.uniform(0.0, 0.1, size=m).astype(np.float32)
    return x, P, z, dt


def test_ca_transition_is_the_textbook_model():
    for dt in (0.0, 1 / 45, 0.1):
        F, Q = kalman.transition(dt, CA_PARAMS, motion="ca")
        Fn, Qn = _ca_matrices(np.float32(dt))
        np.testing.assert_allclose(np.asarray(F), Fn, rtol=KF_TOL, atol=1e-7)
        np.testing.assert_allclose(np.asarray(Q), Qn, rtol=KF_TOL, atol=1e-9)
    # with q_model cwna both noise terms are exact discretisations: 2 dt once == dt twice
    x, P, _, _ = _random_batch9(9, 4)
    predict = jax.jit(kalman.predict, static_argnames="q_model")
    _, P2 = predict(x, P, np.float32(2 / 45), CA_PARAMS, q_model="cwna")
    _, P11 = predict(*predict(x, P, np.float32(1 / 45), CA_PARAMS, q_model="cwna"), np.float32(1 / 45), CA_PARAMS,
                     q_model="cwna")
    np.testing.assert_allclose(np.asarray(P2), np.asarray(P11), rtol=KF_TOL, atol=KF_TOL)
    assert kalman.state_size("cv") == 6 and kalman.state_size("ca") == 9 and kalman.state_size("imm") == 9
    with pytest.raises(ValueError, match="motion"):
        kalman.state_size("singer")


def test_ca_predict_and_update_match_filterpy(jit_predict, jit_update):
    """Predict + masked update of 16 random 9-state slots equal filterpy's KalmanFilter
    (dim_x 9) with the numpy matrices above, under jit."""
    x, P, z, dt = _random_batch9(6)
    mask = np.arange(M) % 4 != 0
    xp, Pp = jit_predict(x, P, dt, CA_PARAMS)
    xu, Pu = jit_update(xp, Pp, z, mask, CA_PARAMS)
    for i in range(M):
        kf = FilterpyKF(dim_x=9, dim_z=3)
        kf.x, kf.P = x[i].astype(np.float64), P[i].astype(np.float64)
        kf.H = np.hstack([np.eye(3), np.zeros((3, 6))])
        kf.R = np.diag(np.asarray(CA_PARAMS.r_diag, np.float64))
        kf.F, kf.Q = _ca_matrices(dt[i])
        kf.predict()
        np.testing.assert_allclose(np.asarray(xp[i]), kf.x, rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pp[i]), kf.P, rtol=KF_TOL, atol=KF_TOL)
        if mask[i]:
            kf.update(z[i].astype(np.float64))
        np.testing.assert_allclose(np.asarray(xu[i]), kf.x, rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pu[i]), kf.P, rtol=KF_TOL, atol=KF_TOL)


def test_ca_without_acceleration_noise_is_the_cv_filter(jit_predict, jit_update):
    """q_acc = 0 and p0_acc = 0: the acceleration stays 0 with no variance, and the
    position/velocity part equals the constant-velocity filter step for step."""
    p = PARAMS.replace(q_acc=[0.0, 0.0, 0.0], p0_acc=0.0, r_diag=[0.01, 0.01, 0.01])
    rng = np.random.default_rng(7)
    zs = (np.cumsum(rng.normal(scale=0.05, size=(30, 4, 3)), axis=0)).astype(np.float32)
    x6, P6 = kalman.init_state(jnp.asarray(zs[0]), p)
    x9, P9 = kalman.init_state(jnp.asarray(zs[0]), p, "ca")
    assert x9.shape == (4, 9) and P9.shape == (4, 9, 9)
    mask = np.ones(4, bool)
    for t in range(1, 30):
        dt = np.float32(1 / 45 * (1 + t % 3))
        x6, P6 = jit_update(*jit_predict(x6, P6, dt, p), zs[t], mask, p)
        x9, P9 = jit_update(*jit_predict(x9, P9, dt, p), zs[t], mask, p)
    np.testing.assert_allclose(np.asarray(x9[:, :6]), np.asarray(x6), rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_allclose(np.asarray(P9[:, :6, :6]), np.asarray(P6), rtol=KF_TOL, atol=KF_TOL)
    np.testing.assert_array_equal(np.asarray(x9[:, 6:]), 0.0)
    np.testing.assert_array_equal(np.asarray(P9[:, 6:, :]), 0.0)


def test_ca_follows_a_constant_acceleration_without_lag_and_vmaps_over_params(jit_predict, jit_update):
    """A falling object (a = -9.81 m/s^2 on z, 2 mm noise, 45 Hz, 1 s), the same small
    velocity noise for both models: after 0.5 s the constant-acceleration filter's
    velocity error stays under 0.1 m/s (0.084 m/s at most with this seed) while the
    constant-velocity filter lags by more than 1 m/s throughout (its steady lag is the
    acceleration times its memory); the same step vmapped over three q_acc equals three
    steps."""
    p = PARAMS.replace(r_diag=[4e-6] * 3, q_diag=[1e-6] * 3 + [1e-4] * 3, q_acc=[0.1] * 3, p0_acc=100.0)
    T = 1 / 45
    t = np.arange(46) * T
    truth_v = np.stack([0.3 + 0 * t, 0 * t, -9.81 * t], -1)
    truth = np.stack([0.3 * t, 0 * t, 1.5 - 0.5 * 9.81 * t**2], -1)
    zs = (truth + np.random.default_rng(8).normal(scale=2e-3, size=truth.shape)).astype(np.float32)

    def run(params, motion):
        x, P = kalman.init_state(jnp.asarray(zs[:1]), params, motion)
        vs = []
        for k in range(1, len(t)):
            x, P = jit_update(*jit_predict(x, P, np.float32(T), params), zs[k:k + 1], np.ones(1, bool), params)
            vs.append(np.asarray(x[0, 3:6]))
        return np.array(vs)

    late = t[1:] >= 0.5
    err_ca = np.linalg.norm(run(p, "ca") - truth_v[1:], axis=1)[late].max()
    err_cv = np.linalg.norm(run(p, "cv") - truth_v[1:], axis=1)[late].min()
    assert err_ca < 0.1 and err_cv > 1.0, (err_ca, err_cv)

    qs = [0.05, 0.1, 1.0]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *[p.replace(q_acc=[q] * 3) for q in qs])
    x0, P0 = kalman.init_state(jnp.asarray(zs[:1]), p, "ca")

    @jax.jit
    @jax.vmap
    def one(fp):
        return kalman.update(*kalman.predict(x0, P0, np.float32(T), fp), zs[1:2], np.ones(1, bool), fp)

    xv, Pv = one(stacked)
    for i, q in enumerate(qs):
        pi = p.replace(q_acc=[q] * 3)
        xi, Pi = jit_update(*jit_predict(x0, P0, np.float32(T), pi), zs[1:2], np.ones(1, bool), pi)
        np.testing.assert_allclose(np.asarray(xv[i]), np.asarray(xi), rtol=KF_TOL, atol=KF_TOL)
        np.testing.assert_allclose(np.asarray(Pv[i]), np.asarray(Pi), rtol=KF_TOL, atol=KF_TOL)


# float32 products of O(1) matrices, against numpy's in float64
PROPAGATE_TOL = 1e-5


@pytest.mark.parametrize("motion", ["cv", "ca"])
def test_propagate_is_the_dense_product_under_jit_and_vmap(motion):
    """kalman.propagate (the transition written on its 3x3 blocks, F = kron(f, I3)) against the
    dense F x and F P F^T in float64, for a batch of per-slot dts, under jit and vmap."""
    rng = np.random.default_rng(7)
    n = kalman.state_size(motion)
    dts = rng.uniform(0.0, 0.2, size=5).astype(np.float32)
    F = np.stack([np.asarray(kalman.transition(jnp.float32(t), PARAMS, "scaled", motion)[0]) for t in dts])
    A = rng.normal(size=(5, n, n))
    P = (A @ np.swapaxes(A, 1, 2) / n).astype(np.float32)
    x = rng.normal(size=(5, n)).astype(np.float32)
    want_x = np.einsum("mij,mj->mi", F.astype(np.float64), x.astype(np.float64))
    want_P = F.astype(np.float64) @ P.astype(np.float64) @ np.swapaxes(F, 1, 2).astype(np.float64)
    xn, Pn = jax.jit(kalman.propagate)(F, x, P)
    np.testing.assert_allclose(xn, want_x, atol=PROPAGATE_TOL)
    np.testing.assert_allclose(Pn, want_P, atol=PROPAGATE_TOL)
    xv, Pv = jax.vmap(kalman.propagate)(F, x, P)   # one slot at a time: no batch axis inside
    np.testing.assert_allclose(xv, want_x, atol=PROPAGATE_TOL)
    np.testing.assert_allclose(Pv, want_P, atol=PROPAGATE_TOL)
