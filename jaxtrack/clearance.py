"""What collision avoidance needs per track, computed inside the jitted step.

:func:`add_clearance` (applied by ``pipeline.step`` after the track life cycle) measures
the box ``position + [box_lo, box_hi]`` of every alive track -- its estimated position and
the extent of its last measurement, kept in the ``TrackerState`` -- against every robot link
(``robot.filter.box_link_distances``): per-link signed distance, the nearest link, the closest
points on the object and on the robot. A coasting track (no cluster this frame) keeps its
last extent around its *predicted* position, and its ``robot_distance`` becomes its box's
distance, so an alive track never reports ``inf`` while a robot is present. It also copies
the state covariance into ``TrackTable.covariance``. :func:`predict_ahead` is the
``--predict`` horizon: the Kalman prediction of every track some seconds ahead.

Pure and fixed-shape (M track slots, L links): jit, vmap and ``lax.scan`` apply.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
from jax import lax

from .types import TrackerState, TrackTable

__all__ = ["add_clearance", "predict_ahead", "predictor"]


def add_clearance(robot, joints, state: TrackerState, table: TrackTable, scale=1.0) -> TrackTable:
    """The table with ``covariance`` and, with a robot, ``link_distance``,
    ``nearest_link``, ``point_object``, ``point_robot`` filled and the ``robot_distance`` of
    tracks without a cluster this frame from their box.

    joints: (J,) this frame's joint positions; scale: the self-filter's link scale (the
    same robot surface ``robot_distance`` is measured to)."""
    alive = table.id >= 0
    table = dataclasses.replace(table, covariance=jnp.where(alive[:, None, None], state.P[:, :6, :6], 0.0))
    if robot is None:
        return table
    from .robot import forward_kinematics

    lo = table.position + state.box_lo
    hi = table.position + state.box_hi
    d, p_obj, p_rob = _alive_box_distances(robot, forward_kinematics(robot, joints), lo, hi, alive, scale)
    d = jnp.where(alive[:, None], d, jnp.inf)
    nearest = jnp.argmin(d, axis=1)
    dmin = jnp.take_along_axis(d, nearest[:, None], axis=1)[:, 0]
    found = jnp.isfinite(dmin)
    pick = nearest[:, None, None]
    p_obj = jnp.take_along_axis(p_obj, pick, axis=1)[:, 0]
    p_rob = jnp.take_along_axis(p_rob, pick, axis=1)[:, 0]
    unmeasured = alive & (table.cluster < 0)
    dt = table.position.dtype
    return dataclasses.replace(
        table,
        link_distance=d.astype(dt),
        nearest_link=jnp.where(found, nearest, -1).astype(jnp.int32),
        point_object=jnp.where(found[:, None], p_obj, 0.0).astype(dt),
        point_robot=jnp.where(found[:, None], p_rob, 0.0).astype(dt),
        robot_distance=jnp.where(unmeasured & found, dmin, table.robot_distance).astype(table.robot_distance.dtype),
    )


#: Track slots measured against the robot when no more are alive (all M slots otherwise):
#: a cell tracks a few objects, and the box-to-link search costs per slot, not per track.
ALIVE_BUCKET = 8


def _alive_box_distances(robot, transforms, lo, hi, alive, scale):
    """``box_link_distances`` of the alive slots only: when at most ``ALIVE_BUCKET`` are
    alive they are gathered (alive first, in slot order) and measured, and the results
    scattered back (+inf and zero points for the rest, which the caller masks anyway);
    otherwise every slot is measured (``lax.switch``: static shapes, no recompilation)."""
    from .robot.filter import box_link_distances

    m = alive.shape[0]
    if m <= ALIVE_BUCKET:
        return box_link_distances(robot, transforms, lo, hi, scale)
    order = jnp.argsort(~alive, stable=True)[:ALIVE_BUCKET]

    def few(lo, hi, order):
        d, po, pr = box_link_distances(robot, transforms, lo[order], hi[order], scale)
        nl = d.shape[1]
        return (jnp.full((m, nl), jnp.inf, d.dtype).at[order].set(d, unique_indices=True),
                jnp.zeros((m, nl, 3), po.dtype).at[order].set(po, unique_indices=True),
                jnp.zeros((m, nl, 3), pr.dtype).at[order].set(pr, unique_indices=True))

    def every(lo, hi, order):
        return box_link_distances(robot, transforms, lo, hi, scale)

    many = jnp.sum(alive.astype(jnp.int32)) > ALIVE_BUCKET
    return lax.switch(many.astype(jnp.int32), [few, every], lo, hi, order)


def predict_ahead(params, state: TrackerState, horizon, q_model: str = "scaled"):
    """Every slot's position and its standard deviation ``horizon`` seconds after the
    state's stamp: the Kalman prediction (``kalman.predict``, process noise included) of
    the state's mean and full covariance. Returns ((M,3) position, (M,3) std). With
    ``motion: imm`` the state is the models' combination, whose acceleration is the
    constant-acceleration model's weighted by its probability; it is predicted with that
    model (the mixture's mean if no switch happens within the horizon)."""
    from . import kalman

    x, P = kalman.predict(state.x, state.P, jnp.asarray(horizon, state.x.dtype), params.filter, q_model)
    std = jnp.sqrt(jnp.maximum(jnp.diagonal(P, axis1=-2, axis2=-1)[:, :3], 0.0))
    return x[:, :3], std


def predictor(tracker, horizon: float):
    """Host-side ``state -> (horizon, position (M,3), std (M,3))`` (numpy) for a
    ``Tracker``, compiled once; for ``--predict SECONDS``."""
    import jax

    if not horizon > 0:
        raise ValueError(f"--predict must be > 0 seconds, got {horizon}")
    fn = jax.jit(lambda p, s: predict_ahead(p, s, horizon, tracker.config.q_model))

    def run(state):
        pos, std = jax.device_get(fn(tracker.params, state))
        return float(horizon), pos, std

    return run
