"""Batched Kalman filter over M track slots: constant velocity (the paper's) or constant
acceleration.

State of one track (``Config.motion``): ``"cv"`` ``x = [p; v]`` (6,) with position p and
velocity v in the base frame, covariance ``P`` (6, 6); ``"ca"`` ``x = [p; v; a]`` (9,) with
the acceleration a too, ``P`` (9, 9) (see "Constant acceleration" below). Model (the
paper's, with the real time step):

* transition ``Phi(dt) = [[I, dt I], [0, I]]`` where ``dt`` is the REAL time since the
  previous frame (stamp difference), so dropped frames and jitter are predicted correctly;
* measurement ``z = H x + noise`` with ``H = [I 0]`` (the cluster centroid), ``R = diag(r_diag)``;
* process noise, two models (static ``q_model`` argument):

  - ``"scaled"`` (default, the paper's): ``Q(dt) = diag(q_diag) * dt / dt_nominal``. The paper
    gives ``Q = diag(0.1, 0.1, 0.1, 10, 10, 10)`` per camera period ``T_s`` (``dt_nominal``);
    at the nominal rate this is exactly the paper's Q. Scaling linearly in dt keeps the
    *variance growth rate* of the paper's noise when frames are dropped (two missed
    frames add the noise of three periods, as independent random-walk increments would)
    and gives ``Q(0) = 0`` (a repeated stamp predicts nothing). It is not exactly
    composable: predicting ``2 dt`` once differs from predicting ``dt`` twice by the
    ``dt * q_vel`` cross terms that the second transition would carry into position.
  - ``"cwna"``: continuous white-noise acceleration with spectral density
    ``q_c = q_diag[3:] / dt_nominal`` per axis, ``Q = q_c [[dt^3/3, dt^2/2], [dt^2/2, dt]]``
    (``q_diag[:3]`` unused). Exactly composable over any split of dt (the discretisation
    of one continuous model), and it has the same velocity variance per period as
    ``"scaled"``. It has far less position noise than the paper's Q at 45 Hz
    (``q_c dt^3/3 ~ 1.7e-3`` vs 0.1 m^2), i.e. it trusts the constant-velocity prediction
    more. Offered for users who want a physically derived Q; the paper's stays the default:
    on a pendulum-like centroid (0.5 Hz, 0.3 m swing, 45 Hz, 10 % dropped frames, 5-20 mm
    noise) the two models with the same ``q_diag[3:]`` gave velocity RMSEs within 4 % of
    each other; the choice of ``q_diag[3:]`` and R mattered far more (paper values
    0.31 m/s, q_vel = 0.01 with R = noise^2: 0.15 m/s).

Constant acceleration (``motion: ca``): ``Phi(dt) = [[I, dt I, dt^2/2 I], [0, I, dt I],
[0, 0, I]]`` and the process noise of the constant-velocity model above (same ``q_diag``
and ``q_model``, on p and v) plus the Wiener-process acceleration (continuous white jerk)
with spectral density ``q_j = q_acc / dt_nominal`` per axis: ``Q_a = q_j [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2],
[dt^3/6, dt^2/2, dt]]`` (``q_acc``: the acceleration variance gained per nominal period,
(m/s^2)^2). A constant-velocity filter's velocity lags an accelerating object by about
its acceleration times the filter's memory (a swinging, falling or braking object, a
hand); this model estimates the acceleration and follows it. With ``q_acc = 0`` and
``p0_acc = 0`` it is the constant-velocity filter exactly (the acceleration stays 0 with
no variance; tested). The jerk term is the exact discretisation of its continuous model,
so with ``q_model: cwna`` the whole prediction composes over any split of dt (tested).

Numerics (float32): the update uses ``S = H P H^T + R`` solved by Cholesky (no explicit
inverse) and the Joseph form ``P+ = (I-KH) P (I-KH)^T + K R K^T``, then symmetrises; the
result stays symmetric positive definite in float32 where the simple ``(I-KH) P`` drifts.

Single-item maths (``predict_one``, ``update_one``: any state/measurement size, any F, H,
Q, R) is written once and batched with ``vmap`` (dynamax style); ``predict``/``update``/
``init_state`` are the M-slot wrappers the tracker uses (either motion model). All functions
are pure, jittable and vmappable over the filter parameters (``Params.filter``, a ``FilterParams``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, Bool, Float

from .types import MOTION_MODELS, Q_MODELS, FilterParams, pytree_dataclass

__all__ = [
    "Q_MODELS",
    "MOTION_MODELS",
    "state_size",
    "motion_of",
    "predict_one",
    "update_one",
    "transition",
    "propagate",
    "predict",
    "update",
    "innovation_inverse",
    "measurement_noise",
    "Noise",
    "innovation_stats",
    "InnovationStats",
    "anchored",
    "NIS_BAND",
    "init_state",
]

#: the two-sided 95 % band of a chi-square variable with 3 degrees of freedom (the NIS of a
#: consistent filter's 3-D innovation): its 2.5 % and 97.5 % quantiles.
NIS_BAND = (0.2157952826238981, 9.348403604496148)
_LOG_2PI = 1.8378770664093453


# --------------------------------------------------------------------------------------
# Single-item maths (any dimension)
# --------------------------------------------------------------------------------------


def _symmetrize(P):
    return 0.5 * (P + P.T)


def _mm(a: Float[Array, "... i k"], b: Float[Array, "... k j"]) -> Float[Array, "... i j"]:
    """Batched ``a @ b`` for small matrices as a sum of broadcast products over ``k``: XLA:CPU
    fuses it with its neighbours into vector loops, where a batched dot of tiny blocks runs
    as a separate library call (several times slower at the tracker's sizes)."""
    return sum(a[..., :, k, None] * b[..., None, k, :] for k in range(a.shape[-1]))


def _mv(a: Float[Array, "... i k"], v: Float[Array, "... k"]) -> Float[Array, "... i"]:
    """Batched ``a @ v`` (as :func:`_mm`)."""
    return sum(a[..., :, k] * v[..., None, k] for k in range(a.shape[-1]))


def propagate(F: Float[Array, "... n n"], x: Float[Array, "... n"], P: Float[Array, "... n n"]
              ) -> tuple[Float[Array, "... n"], Float[Array, "... n n"]]:
    """``(F x, F P F^T)`` for a transition that moves the three axes alike, ``F = kron(f, I3)``
    (every :func:`transition` here: position, velocity and acceleration blocks of ``3 x 3``
    identities times ``f``'s entries), batched over the leading axes. Written on the 3x3
    blocks with ``f = F[::3, ::3]``: ``b`` = 2 or 3 terms per entry instead of ``n``, which
    XLA:CPU fuses into two short vector loops (a batched ``einsum`` of (9, 9) blocks runs as a
    library call per product)."""
    n = F.shape[-1]
    b = n // 3
    f = F[..., ::3, ::3]                                            # (..., b, b)
    xb = x.reshape(x.shape[:-1] + (b, 3))
    xn = sum(f[..., :, k, None] * xb[..., None, k, :] for k in range(b)).reshape(x.shape)
    B = P.reshape(P.shape[:-2] + (b, 3, b, 3))                      # (..., block i, axis, block j, axis)
    T = sum(f[..., :, k, None, None, None] * B[..., None, k, :, :, :] for k in range(b))
    U = sum(f[..., None, None, :, k, None] * T[..., :, :, k, None, :] for k in range(b))
    return xn, U.reshape(P.shape)


def predict_one(x: Float[Array, " n"], P: Float[Array, "n n"], F: Float[Array, "n n"],
                Q: Float[Array, "n n"]) -> tuple[Float[Array, " n"], Float[Array, "n n"]]:
    """One prediction: ``x- = F x``, ``P- = F P F^T + Q`` (symmetrised)."""
    return F @ x, _symmetrize(F @ P @ F.T + Q)


def update_one(x: Float[Array, " n"], P: Float[Array, "n n"], z: Float[Array, " m"],
               H: Float[Array, "m n"], R: Float[Array, "m m"]) -> tuple[Float[Array, " n"], Float[Array, "n n"]]:
    """One measurement update, Joseph form.

    ``S = H P H^T + R``, ``K = P H^T S^-1`` (Cholesky solve), ``x+ = x + K (z - H x)``,
    ``P+ = (I-KH) P (I-KH)^T + K R K^T`` (symmetrised).
    """
    S = _symmetrize(H @ P @ H.T + R)
    PHt = P @ H.T
    c = jsl.cho_factor(S, lower=True)
    K = jsl.cho_solve(c, PHt.T).T  # (n, m): solves K S = P H^T
    x_new = x + K @ (z - H @ x)
    A = jnp.eye(x.shape[0], dtype=P.dtype) - K @ H
    P_new = A @ P @ A.T + K @ R @ K.T
    return x_new, _symmetrize(P_new)


# --------------------------------------------------------------------------------------
# The motion models (constant velocity, constant acceleration) over M slots
# --------------------------------------------------------------------------------------

#: the length of one track's state per motion model: [p; v] and [p; v; a]
_STATE_SIZES = dict(zip(MOTION_MODELS, (6, 9, 9)))


def state_size(motion: str = "cv") -> int:
    """The length of one track's state for ``motion`` (``"cv"``: 6, ``"ca"`` and ``"imm"``
    (:mod:`jaxtrack.imm`, the combination of its models): 9)."""
    if motion not in _STATE_SIZES:
        raise ValueError(f"motion must be one of {MOTION_MODELS}, got {motion!r}")
    return _STATE_SIZES[motion]


def motion_of(x: Float[Array, "... n"]) -> str:
    """The motion model of a state by its length: ``"cv"`` (6) or ``"ca"`` (9; an ``imm``
    state's combination is predicted and born like one)."""
    n = jnp.shape(x)[-1]
    for motion, size in _STATE_SIZES.items():
        if size == n:
            return motion
    raise ValueError(f"a Kalman state has {sorted(_STATE_SIZES.values())} entries (motion {MOTION_MODELS}), got {n}")


def transition(dt: Float[Array, ""], fp: FilterParams, q_model: str = "scaled",
               motion: str = "cv") -> tuple[Float[Array, "n n"], Float[Array, "n n"]]:
    """Transition ``Phi(dt)`` and process noise ``Q(dt)`` ((6, 6), or (9, 9) for
    ``motion="ca"``) for one step of ``dt`` s.

    ``q_model``: ``"scaled"`` (paper's diagonal Q per ``dt_nominal``, scaled by
    ``dt/dt_nominal``) or ``"cwna"`` (continuous white-noise acceleration); ``motion``:
    ``"cv"`` or ``"ca"`` (plus the Wiener-process acceleration of ``q_acc``); see the
    module docstring.
    """
    if q_model not in Q_MODELS:
        raise ValueError(f"q_model must be one of {Q_MODELS}, got {q_model!r}")
    n = state_size(motion)
    q = jnp.asarray(fp.q_diag)
    dtype = q.dtype
    dt = jnp.asarray(dt, dtype)
    dtn = jnp.asarray(fp.dt_nominal, dtype)
    eye = jnp.eye(3, dtype=dtype)
    zero = jnp.zeros((3, 3), dtype)
    if q_model == "scaled":
        Qcv = jnp.diag(q) * (dt / dtn)
    else:
        qc = jnp.diag(q[3:] / dtn)
        Qcv = jnp.block([[qc * dt**3 / 3.0, qc * dt**2 / 2.0], [qc * dt**2 / 2.0, qc * dt]])
    if n == 6:
        return jnp.block([[eye, dt * eye], [zero, eye]]), Qcv
    F = jnp.block([[eye, dt * eye, 0.5 * dt * dt * eye], [zero, eye, dt * eye], [zero, zero, eye]])
    qj = jnp.diag(jnp.broadcast_to(jnp.asarray(fp.q_acc, dtype), (3,)) / dtn)
    Qa = jnp.block([[qj * dt**5 / 20.0, qj * dt**4 / 8.0, qj * dt**3 / 6.0],
                    [qj * dt**4 / 8.0, qj * dt**3 / 3.0, qj * dt**2 / 2.0],
                    [qj * dt**3 / 6.0, qj * dt**2 / 2.0, qj * dt]])
    return F, Qa + jnp.pad(Qcv, ((0, 3), (0, 3)))


def predict(x: Float[Array, "M n"], P: Float[Array, "M n n"], dt, fp: FilterParams,
            q_model: str = "scaled") -> tuple[Float[Array, "M n"], Float[Array, "M n n"]]:
    """Predict all M slots over ``dt`` seconds (scalar, or (M,) per slot); the motion model
    follows the state's length (6: constant velocity, 9: constant acceleration).

    Same maths as :func:`predict_one` with :func:`transition`. The constant-velocity case is
    written on the 3x3 blocks of P (F = [[I, dt I], [0, I]] is known): ``P_pp + dt (P_pv +
    P_vp) + dt^2 P_vv`` etc.
    """
    with jax.named_scope("kalman_predict"):
        dt = jnp.broadcast_to(jnp.asarray(dt, x.dtype), x.shape[:1])
        if x.shape[-1] == 9:
            F, Q = jax.vmap(lambda t: transition(t, fp, q_model, "ca"))(dt)
            xn, Pn = propagate(F, x, P)
            Pn = Pn + Q
            return xn, 0.5 * (Pn + jnp.swapaxes(Pn, -1, -2))
        d = dt[:, None, None]
        xn = jnp.concatenate([x[:, :3] + dt[:, None] * x[:, 3:], x[:, 3:]], axis=-1)
        Ppp, Ppv, Pvp, Pvv = P[:, :3, :3], P[:, :3, 3:], P[:, 3:, :3], P[:, 3:, 3:]
        nPpp = Ppp + d * (Ppv + Pvp) + d * d * Pvv
        nPpv = Ppv + d * Pvv
        nPvp = Pvp + d * Pvv
        Pn = jnp.concatenate([jnp.concatenate([nPpp, nPpv], -1), jnp.concatenate([nPvp, Pvv], -1)], -2)
        Q = jax.vmap(lambda t: transition(t, fp, q_model)[1])(dt)
        Pn = Pn + Q
        return xn, 0.5 * (Pn + jnp.swapaxes(Pn, -1, -2))


def _inv3(s):
    """Closed-form inverse of 3x3 matrices given as nested lists of (M,) arrays.

    Returns ``(inverse as nested lists, determinant (M,))``."""
    co = [[s[1][1] * s[2][2] - s[1][2] * s[2][1], s[0][2] * s[2][1] - s[0][1] * s[2][2], s[0][1] * s[1][2] - s[0][2] * s[1][1]],
          [s[1][2] * s[2][0] - s[1][0] * s[2][2], s[0][0] * s[2][2] - s[0][2] * s[2][0], s[0][2] * s[1][0] - s[0][0] * s[1][2]],
          [s[1][0] * s[2][1] - s[1][1] * s[2][0], s[0][1] * s[2][0] - s[0][0] * s[2][1], s[0][0] * s[1][1] - s[0][1] * s[1][0]]]
    det = s[0][0] * co[0][0] + s[0][1] * co[1][0] + s[0][2] * co[2][0]
    inv_det = 1.0 / det
    return [[co[i][j] * inv_det for j in range(3)] for i in range(3)], det


def _innovation_entries(P, r, r_full=None):
    """``S = P_pos + diag(r) (+ r_full)`` as nested lists of (M,) arrays (symmetrised)."""
    e = [[P[:, i, j] for j in range(3)] for i in range(3)]
    full = (lambda i, j: 0.0) if r_full is None else (lambda i, j: 0.5 * (r_full[:, i, j] + r_full[:, j, i]))
    return [[0.5 * (e[i][j] + e[j][i]) + (r[i] if i == j else 0.0) + full(i, j) for j in range(3)] for i in range(3)]


def _with_rank_one(S, g, det, u):
    """``S + u u^T``, its inverse and determinant from ``S``'s inverse ``g`` and determinant
    (Sherman-Morrison and the matrix determinant lemma; nested lists of (M,) arrays, ``u``
    (M, 3)). A large noise along one direction (the cut of a partial view) then never goes
    through the closed-form 3x3 inverse, which in float32 loses most of its digits when
    one eigenvalue dwarfs the others along a direction that is not an axis."""
    ul = [u[:, i] for i in range(3)]
    gu = [g[i][0] * ul[0] + g[i][1] * ul[1] + g[i][2] * ul[2] for i in range(3)]
    c = 1.0 + ul[0] * gu[0] + ul[1] * gu[1] + ul[2] * gu[2]
    S1 = [[S[i][j] + ul[i] * ul[j] for j in range(3)] for i in range(3)]
    g1 = [[g[i][j] - gu[i] * gu[j] / c for j in range(3)] for i in range(3)]
    return S1, g1, det * c


def _noise_inverse(P, r, r_cut, r_full=None):
    """(S entries, S^-1 entries, det S) of ``S = P_pos + diag(r) + r_cut r_cut^T (+ r_full)``."""
    S = _innovation_entries(P, r, r_full)
    g, det = _inv3(S)
    if r_cut is None:
        return S, g, det
    return _with_rank_one(S, g, det, jnp.asarray(r_cut, P.dtype))


def innovation_inverse(P: Float[Array, "M n n"], fp: FilterParams
                       ) -> tuple[Float[Array, "M 3 3"], Float[Array, "M"]]:
    """Inverse and log-determinant of the innovation covariance ``S = H P H^T + R`` of every
    slot (H = [I 0]): what the Mahalanobis gate and its assignment cost use."""
    r = jnp.asarray(fp.r_diag, P.dtype)
    g, det = _inv3(_innovation_entries(P, r))
    Sinv = jnp.stack([jnp.stack(row, axis=-1) for row in g], axis=-2)
    return Sinv, jnp.log(jnp.maximum(det, jnp.finfo(P.dtype).tiny))


def measurement_noise(fp: FilterParams, m: int, dtype=jnp.float32,
                      r_extra: Float[Array, "M 3"] | None = None) -> Float[Array, "M 3"]:
    """The measurement variance of every slot and axis: ``r_diag`` plus ``r_extra`` (M, 3)
    clipped at 0 (what :func:`update` and :func:`innovation_stats` use)."""
    r = jnp.broadcast_to(jnp.asarray(fp.r_diag, dtype), (m, 3))
    if r_extra is not None:
        r = r + jnp.maximum(jnp.asarray(r_extra, dtype), 0.0)
    return r


@pytree_dataclass
class Noise:
    """What a frame adds to ``R = diag(r_diag)`` per slot (every field optional, None: none).

    Attributes:
      extra: (M, 3) variance added to ``r_diag`` per axis, clipped at 0 (a measurement known
        to be biased, e.g. the centroid of a partial view, is trusted less).
      cut: (M, 3) a vector ``u`` whose rank-one ``u u^T`` is added (noise along one
        direction: the centroid of a view cut off on one side is biased along the cut;
        :func:`jaxtrack.measure.cut_noise`), inverted exactly by Sherman-Morrison.
      own, own_cov: (M,) bool and (M, 3, 3): measurements that bring their own covariance
        (a fitted sphere's centre, :func:`jaxtrack.sphere.noise`); where ``own``, ``R =
        own_cov`` replaces all of the above.
    """

    extra: Float[Array, "M 3"] | None = None
    cut: Float[Array, "M 3"] | None = None
    own: Bool[Array, "M"] | None = None
    own_cov: Float[Array, "M 3 3"] | None = None


def _noise_terms(fp: FilterParams, mask, dtype, noise: Noise | None):
    """``(r as a list of 3 (M,) arrays, cut or None, full or None)`` of every slot: the
    diagonal, rank-one and full parts of R (``noise.own``'s rows: the full part alone)."""
    noise = Noise() if noise is None else noise
    m = mask.shape[0]
    r = measurement_noise(fp, m, dtype, noise.extra)
    cut = None if noise.cut is None else jnp.where(mask[:, None], jnp.asarray(noise.cut, dtype), 0.0)
    if noise.own is None:
        return [r[:, i] for i in range(3)], cut, None
    own = jnp.asarray(noise.own, bool) & mask
    r = jnp.where(own[:, None], 0.0, r)
    cut = None if cut is None else jnp.where(own[:, None], 0.0, cut)
    return [r[:, i] for i in range(3)], cut, jnp.where(own[:, None, None], jnp.asarray(noise.own_cov, dtype), 0.0)


@pytree_dataclass
class InnovationStats:
    """Innovation statistics of the measured slots (zero where not measured).

    Attributes:
      mask: (M,) the slots the statistics are for.
      y: (M, 3) innovation ``z - H x_pred`` (m).
      S: (M, 3, 3) its covariance ``H P_pred H^T + R`` (R with the frame's :class:`Noise`).
      nis: (M,) normalised innovation squared ``y^T S^-1 y`` (chi-square(3) for a
        consistent filter).
      nll: (M,) Gaussian negative log-likelihood ``0.5 (nis + ln det S + 3 ln 2 pi)``.
      error: (M,) ``|y|``, the one-step prediction error (m).
      in_band: (M,) NIS inside the 95 % two-sided chi-square(3) band (:data:`NIS_BAND`).
    """

    mask: Bool[Array, "M"]
    y: Float[Array, "M 3"]
    S: Float[Array, "M 3 3"]
    nis: Float[Array, "M"]
    nll: Float[Array, "M"]
    error: Float[Array, "M"]
    in_band: Bool[Array, "M"]


def innovation_stats(x: Float[Array, "M n"], P: Float[Array, "M n n"], z: Float[Array, "M 3"],
                     mask: Bool[Array, "M"], fp: FilterParams,
                     noise: Noise | None = None) -> InnovationStats:
    """Innovation statistics of the predicted slots ``x``/``P`` against measurements ``z``
    where ``mask`` is true (see :class:`InnovationStats`); pure, jittable, vmappable and
    differentiable in ``fp`` (unmeasured slots, even with NaN ``z``, give zeros and zero
    gradients). ``noise`` as in :func:`update` (the innovation is taken
    before any re-anchoring: ``z - H x_pred``)."""
    dtype = x.dtype
    eye = jnp.eye(x.shape[-1], dtype=dtype)
    P_safe = jnp.where(mask[:, None, None], P, eye)  # keep unmeasured slots' maths finite
    r, cut, full = _noise_terms(fp, mask, dtype, noise)
    Sl, g, det = _noise_inverse(P_safe, r, cut, full)
    y = jnp.where(mask[:, None], z - x[:, :3], 0.0)
    yl = [y[:, i] for i in range(3)]
    nis = sum(yl[i] * g[i][j] * yl[j] for i in range(3) for j in range(3))
    logdet = jnp.log(jnp.maximum(det, jnp.finfo(dtype).tiny))
    nll = 0.5 * (nis + logdet + 3.0 * _LOG_2PI)
    err = jnp.sqrt(jnp.where(mask, jnp.sum(y * y, axis=-1), 1.0))
    S = jnp.stack([jnp.stack(row, axis=-1) for row in Sl], axis=-2)
    zero = jnp.zeros((), dtype)
    return InnovationStats(
        mask=mask, y=y, S=jnp.where(mask[:, None, None], S, zero),
        nis=jnp.where(mask, nis, zero), nll=jnp.where(mask, nll, zero), error=jnp.where(mask, err, zero),
        in_band=mask & (nis >= NIS_BAND[0]) & (nis <= NIS_BAND[1]))


def anchored(x: Float[Array, "M n"], z: Float[Array, "M 3"], mask: Bool[Array, "M"],
             anchor: Float[Array, "M"] | None) -> Float[Array, "M n"]:
    """``x`` with the share ``anchor`` (clipped to [0, 1]) of the innovation ``z - p`` moved
    into the position of the slots in ``mask`` (re-anchoring, see :func:`update`); ``x``
    itself where ``anchor`` is None. Unused rows' ``z`` (even NaN) never enters."""
    if anchor is None:
        return x
    z_safe = jnp.where(mask[:, None], z, x[:, :3])
    w = jnp.where(mask, jnp.clip(jnp.asarray(anchor, x.dtype), 0.0, 1.0), 0.0)[:, None]
    return x.at[:, :3].add(w * (z_safe - x[:, :3]))


def update(x: Float[Array, "M n"], P: Float[Array, "M n n"], z: Float[Array, "M 3"],
           mask: Bool[Array, "M"], fp: FilterParams,
           anchor: Float[Array, "M"] | None = None, noise: Noise | None = None
           ) -> tuple[Float[Array, "M n"], Float[Array, "M n n"]]:
    """Update the slots where ``mask`` is true with their centroid measurement ``z`` (M, 3).

    ``anchor`` (M,) in [0, 1], optional: that fraction of the innovation ``z - p`` moves the
    position before the update without entering the gain (re-anchoring: a jump of the
    visible-surface centroid that comes from a change of view, not from motion, must not
    reach the velocity). ``anchor = 0`` is the plain Kalman update. ``noise``
    (:class:`Noise`), optional: what this frame adds to ``diag(r_diag)`` per slot.

    Slots where ``mask`` is false keep ``x``/``P`` bit for bit (their ``z`` is ignored, even
    if NaN). Shapes never change.
    """
    m = jnp.shape(x)[0]
    if tuple(jnp.shape(z)) != (m, 3) or tuple(jnp.shape(mask)) != (m,):
        raise ValueError(f"kalman.update: z must be (M, 3) and mask (M,) for M={m} slots, "
                         f"got z {tuple(jnp.shape(z))} and mask {tuple(jnp.shape(mask))}")
    with jax.named_scope("kalman_update"):
        # :func:`update_one` with H = [I 0]: S = P_pp + R (3x3, closed-form inverse), K = P H^T
        # S^-1 (n x 3), P+ = P - K (P H^T)^T, which equals the Joseph form for the optimal
        # gain. The 3-long contractions are written as sums of broadcast products, which
        # XLA:CPU fuses into a few vector loops: tiny batched dots run as one library call
        # each, and an entry-by-entry form (one (M,) array per entry of P) became one
        # fusion per entry at n = 9 (jaxtrack bench's track stage, README "Benchmark").
        r, cut, full = _noise_terms(fp, mask, x.dtype, noise)
        z_safe = jnp.where(mask[:, None], z, x[:, :3])  # keep NaNs of unused rows out of the maths
        x_in = anchored(x, z, mask, anchor)
        _, g, _ = _noise_inverse(P, r, cut, full)
        G = jnp.stack([jnp.stack(row, axis=-1) for row in g], axis=-2)       # (M, 3, 3): S^-1
        PH = P[:, :, :3]                                                       # (M, n, 3): P H^T
        K = _mm(PH, G)                                                         # (M, n, 3)
        xu = x_in + _mv(K, z_safe - x_in[:, :3])
        KP = _mm(K, jnp.swapaxes(PH, -1, -2))                                  # K (P H^T)^T
        Pu = 0.5 * ((P - KP) + jnp.swapaxes(P - KP, -1, -2))
        return (jnp.where(mask[:, None], xu, x), jnp.where(mask[:, None, None], Pu, P))


def init_state(z: Float[Array, "... 3"], fp: FilterParams, motion: str = "cv"
               ) -> tuple[Float[Array, "... n"], Float[Array, "... n n"]]:
    """Birth state from a centroid: ``x = [z; 0]`` (``[z; 0; 0]`` for ``motion="ca"``),
    ``P = diag(p0_pos x3, p0_vel x3[, p0_acc x3])``.

    Works on any leading shape of ``z`` (e.g. (3,) or (M, 3)).
    """
    z = jnp.asarray(z)
    var = [fp.p0_pos, fp.p0_vel] + ([fp.p0_acc] if state_size(motion) == 9 else [])
    x = jnp.concatenate([z] + [jnp.zeros_like(z)] * (len(var) - 1), axis=-1)
    d = jnp.concatenate([jnp.broadcast_to(jnp.asarray(v, z.dtype), (3,)) for v in var])
    n = d.shape[0]
    P = jnp.broadcast_to(jnp.diag(d), z.shape[:-1] + (n, n))
    return x, P
