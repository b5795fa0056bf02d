"""Interacting multiple models (``motion: imm``): the constant-velocity and the
constant-acceleration filters of :mod:`jaxtrack.kalman` run side by side for every track
and are mixed by their probabilities each frame.

Why: a constant-velocity filter trails an accelerating object (a swing, a fall, a hand that
brakes) by about its acceleration times the filter's memory; a constant-acceleration filter
follows it but is noisier on steady motion, where it reads the centroid's noise as
acceleration. The interacting-multiple-model estimator, the tracking field's standard for
targets that manoeuvre now and then, keeps both and weighs them by how well each predicted
the measurements, so it is about as quiet as the first on steady motion and follows
accelerations like the second.

One cycle per frame (two models, ``j`` = 0 constant velocity, 1 constant acceleration, both
in the 9-long state ``[p; v; a]``; the constant-velocity model's transition sets ``a`` to 0):

1. **Mixing.** With the model switch probabilities ``pi_ij(dt)`` (:func:`switch_matrix`, a
   symmetric two-state Markov chain in continuous time, ``FilterParams.imm_switch`` switches
   per second, so the behaviour is the same at 30 and 45 fps), the predicted model
   probabilities are ``c_j = sum_i pi_ij mu_i`` and every model starts from the mixture
   ``x0_j = sum_i mu_i|j x_i``, ``P0_j = sum_i mu_i|j (P_i + (x_i - x0_j)(x_i - x0_j)^T)`` with
   ``mu_i|j = pi_ij mu_i / c_j``.
2. **Prediction** of every model over ``dt`` (:func:`jaxtrack.kalman.transition`). The
   tracker gates and associates on their moment-matched combination under ``c``
   (:func:`combine`), one Gaussian per track, so the association stage does not know there
   are two models; the innovation statistics (``TrackCounts``' NIS and likelihood sums, the
   label-free objectives, ``jaxtrack fit``) are that Gaussian's too, not the two-component
   mixture's.
3. **Update** of every model with the same measurement and noise (the partial-view,
   cut and re-anchoring terms of the tracker, :func:`jaxtrack.kalman.update`), the
   probabilities by the models' innovation likelihoods, ``mu_j ~ c_j N(y_j; 0, S_j)``
   (in log space; ``y_j`` the residual after re-anchoring, what the update reads as
   motion), and the combined estimate, which is what ``TrackerState.x``/``P`` hold and
   every output reads. A track not measured keeps ``mu = c``.

A newborn track starts both models at :func:`jaxtrack.kalman.init_state`'s ``[z; 0; 0]``
with probability 1/2 each. Both models take their position noise from ``q_diag``; the
constant-acceleration model's velocity noise is ``imm_quiet`` times ``q_diag``'s (1: the
same) and it adds ``q_acc``'s jerk (:func:`jaxtrack.kalman.transition`). With ``imm_quiet``
well below 1 the constant-acceleration model is the quiet one, which follows smooth
accelerations, and the constant-velocity model the manoeuvring one, which takes over at a
jump of the velocity (the classic quiet / manoeuvring pair of the field). The tracker makes
the pair quiet only for tracks whose measurement is precise (a round object's centre, or
a track whose last view of a cluster of its own was whole: ``predict(..., quiet=...)``): the models are weighed by how well
each predicted the measurement, and the centroid of a cut or partial view moves with the
view by centimetres, which hides the quiet model's lag, so there it would only add lag. The mixing pulls the
constant-acceleration model's acceleration towards the other model's 0 by ``mu_cv|ca`` each
frame: both limit how differently the two can behave. Pure, jittable, vmappable and differentiable in the filter's
parameters (``jaxtrack fit`` fits ``imm_switch`` like any noise field); tested against
filterpy's ``IMMEstimator``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from . import kalman
from .types import FilterParams, pytree_dataclass

__all__ = ["N_MODES", "Modes", "empty", "born", "switch_matrix", "transitions", "mix", "combine", "predict", "update"]

#: the models, in their order along the mode axis: constant velocity, constant acceleration
N_MODES = 2
_N = 9  # the state [p; v; a] both models share


@pytree_dataclass
class Modes:
    """Every track's per-model estimates: ``prob`` (M, 2) the model probabilities (constant
    velocity, constant acceleration), ``x`` (M, 2, 9) and ``P`` (M, 2, 9, 9) the states and
    covariances conditioned on each model."""

    prob: Float[Array, "M 2"]
    x: Float[Array, "M 2 9"]
    P: Float[Array, "M 2 9 9"]


def empty(m: int) -> Modes:
    """M empty slots (probability 1/2 each, zero states, identity covariances)."""
    return Modes(prob=jnp.full((m, N_MODES), 1.0 / N_MODES, jnp.float32),
                 x=jnp.zeros((m, N_MODES, _N), jnp.float32),
                 P=jnp.tile(jnp.eye(_N, dtype=jnp.float32), (m, N_MODES, 1, 1)))


def born(modes: Modes, mask: Bool[Array, "M"], x: Float[Array, "M 9"], P: Float[Array, "M 9 9"]) -> Modes:
    """``modes`` with the slots in ``mask`` started afresh: both models at ``x``/``P``,
    probability 1/2 each."""
    m2 = mask[:, None]
    half = jnp.full_like(modes.prob, 1.0 / N_MODES)
    return Modes(prob=jnp.where(m2, half, modes.prob),
                 x=jnp.where(m2[..., None], x[:, None, :], modes.x),
                 P=jnp.where(m2[..., None, None], P[:, None], modes.P))


def switch_matrix(dt: Float[Array, "..."], rate) -> Float[Array, "... 2 2"]:
    """``pi[i, j]``: the probability that a track in model ``i`` is in model ``j`` after
    ``dt`` s, for a symmetric two-state Markov chain switching ``rate`` times per second:
    ``P(switch) = (1 - exp(-2 rate dt)) / 2`` (0 at dt 0, 1/2 after long gaps)."""
    dt = jnp.asarray(dt)
    p = 0.5 * (1.0 - jnp.exp(-2.0 * jnp.maximum(jnp.asarray(rate, dt.dtype), 0.0) * jnp.maximum(dt, 0.0)))
    stay = 1.0 - p
    return jnp.stack([jnp.stack([stay, p], -1), jnp.stack([p, stay], -1)], -2)


def transitions(dt: Float[Array, ""], fp: FilterParams, q_model: str = "scaled", quiet_scale=None
                ) -> tuple[Float[Array, "2 9 9"], Float[Array, "2 9 9"]]:
    """Transition and process noise of both models over ``dt`` in the shared 9-long state:
    the constant-velocity model's ``Phi``/``Q`` of :func:`jaxtrack.kalman.transition` padded
    with zeros (its acceleration is 0 after every prediction, with no variance), and the
    constant-acceleration model's, whose velocity noise is ``imm_quiet`` times ``q_diag``'s
    (``FilterParams.imm_quiet``; its position noise is ``q_diag``'s, except with ``q_model:
    cwna``, where the position noise comes from the velocity noise and is scaled with it).
    ``quiet_scale``, optional: that scale instead of ``imm_quiet``."""
    F6, Q6 = kalman.transition(dt, fp, q_model, "cv")
    q = jnp.asarray(fp.q_diag)
    scale = jnp.asarray(fp.imm_quiet if quiet_scale is None else quiet_scale, q.dtype)
    quiet = jnp.concatenate([jnp.ones((3,), q.dtype), jnp.broadcast_to(scale, (3,))])
    F9, Q9 = kalman.transition(dt, dataclasses.replace(fp, q_diag=q * quiet), q_model, "ca")
    pad = ((0, 3), (0, 3))
    return jnp.stack([jnp.pad(F6, pad), F9]), jnp.stack([jnp.pad(Q6, pad), Q9])


def _moments(w: Float[Array, "M J"], x: Float[Array, "M J n"], P: Float[Array, "M J n n"]):
    """Weighted mean and covariance (spread of the means included) over axis 1."""
    mean = sum(w[:, j, None] * x[:, j] for j in range(x.shape[1]))
    d = x - mean[:, None, :]
    cov = sum(w[:, j, None, None] * (P[:, j] + d[:, j, :, None] * d[:, j, None, :]) for j in range(x.shape[1]))
    return mean, 0.5 * (cov + jnp.swapaxes(cov, -1, -2))


def combine(prob: Float[Array, "M 2"], x: Float[Array, "M 2 9"], P: Float[Array, "M 2 9 9"]
            ) -> tuple[Float[Array, "M 9"], Float[Array, "M 9 9"]]:
    """The moment-matched single Gaussian of the models under ``prob``."""
    return _moments(prob, x, P)


def mix(modes: Modes, pi: Float[Array, "M 2 2"]) -> tuple[Float[Array, "M 2 9"], Float[Array, "M 2 9 9"], Float[Array, "M 2"]]:
    """Step 1 of the cycle: (x0 (M,2,9), P0 (M,2,9,9), c (M,2)) from the posterior
    probabilities and the switch matrices ``pi`` (M, 2, 2)."""
    joint = modes.prob[:, :, None] * pi                       # (M, i, j): mu_i pi_ij
    c = jnp.sum(joint, axis=1)                                # (M, j)
    tiny = jnp.finfo(joint.dtype).tiny
    w = joint / jnp.maximum(c[:, None, :], tiny)              # mu_i|j
    x0, P0 = jax.vmap(lambda wj: _moments(wj, modes.x, modes.P), in_axes=2, out_axes=1)(w)
    # a model whose probability underflowed (imm_switch 0 lets one die out) keeps its own
    # state rather than an all-zero mixture
    gone = c <= tiny
    return (jnp.where(gone[..., None], modes.x, x0), jnp.where(gone[..., None, None], modes.P, P0), c)


def predict(modes: Modes, dt, fp: FilterParams, q_model: str = "scaled", quiet=None
            ) -> tuple[Modes, Float[Array, "M 9"], Float[Array, "M 9 9"]]:
    """Steps 1 and 2: mix, predict both models over ``dt`` (scalar or (M,)), and combine.
    ``quiet`` (M,) bool, optional: the tracks whose constant-acceleration model is the quiet
    one (velocity noise ``imm_quiet`` times ``q_diag``'s); the others' keeps ``q_diag``'s
    (None: every track is quiet). Returns (the predicted ``Modes`` with ``prob = c``,
    combined x (M,9), combined P)."""
    with jax.named_scope("imm_predict"):
        m = modes.prob.shape[0]
        dtype = modes.x.dtype
        dt = jnp.broadcast_to(jnp.asarray(dt, dtype), (m,))
        rate = jnp.asarray(fp.imm_switch, dtype)
        x0, P0, c = mix(modes, switch_matrix(dt, rate))
        scale = jnp.broadcast_to(jnp.asarray(fp.imm_quiet, dtype), (m,))
        if quiet is not None:
            scale = jnp.where(quiet, scale, 1.0)
        F, Q = jax.vmap(lambda t, a: transitions(t, fp, q_model, a))(dt, scale)   # (M, 2, 9, 9)
        xp, Pp = kalman.propagate(F, x0, P0)
        Pp = Pp + Q
        Pp = 0.5 * (Pp + jnp.swapaxes(Pp, -1, -2))
        pred = Modes(prob=c, x=xp, P=Pp)
        return (pred, *combine(c, xp, Pp))


def _twice(a):
    return None if a is None else jnp.repeat(jnp.asarray(a), N_MODES, axis=0)


def update(pred: Modes, z: Float[Array, "M 3"], mask: Bool[Array, "M"], fp: FilterParams,
           anchor=None, noise: kalman.Noise | None = None) -> tuple[Modes, Float[Array, "M 9"], Float[Array, "M 9 9"]]:
    """Step 3: update both models where ``mask`` is true (same ``z``, noise and anchor as
    :func:`jaxtrack.kalman.update`), reweigh them by their innovation likelihoods and
    combine. Returns (posterior ``Modes``, combined x (M,9), combined P (M,9,9)); slots not
    in ``mask`` keep their predicted models and probabilities."""
    with jax.named_scope("imm_update"):
        m = pred.prob.shape[0]
        xs, Ps = pred.x.reshape(m * N_MODES, _N), pred.P.reshape(m * N_MODES, _N, _N)
        z2, mask2, anchor2 = (_twice(a) for a in (z, mask, anchor))
        noise2 = None if noise is None else jax.tree_util.tree_map(_twice, noise)
        xu, Pu = kalman.update(xs, Ps, z2, mask2, fp, anchor=anchor2, noise=noise2)
        # the models are weighed on the residual the update reads as motion: the share of a
        # view change that re-anchoring moves (``anchor``) is neither model's error
        stats = kalman.innovation_stats(kalman.anchored(xs, z2, mask2, anchor2), Ps, z2, mask2, fp,
                                        noise=noise2)
        log_c = jnp.log(jnp.maximum(pred.prob, jnp.finfo(pred.prob.dtype).tiny))
        log_w = log_c - stats.nll.reshape(m, N_MODES)
        prob = jnp.where(mask[:, None], jax.nn.softmax(log_w, axis=-1), pred.prob)
        post = Modes(prob=prob, x=xu.reshape(m, N_MODES, _N), P=Pu.reshape(m, N_MODES, _N, _N))
        return (post, *combine(prob, post.x, post.P))
