"""The robot's side of a scenario on the host: its joint trajectory, the clearance of points
to the moving robot (signed distance), and the object motions that need the robot
(``approach`` solved to a gap, ``link_path`` carried by a link).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .scenarios import Scenario, ScenarioError, load_scenario
from .scene import Approach, LinkPath, SimObject, surface_points

__all__ = ["resolve_robot", "joint_state", "robot_clearance", "resolve_objects", "object_clearance"]


def _robot_api():
    try:
        from .. import robot as R

        return (R.load_robot, R.forward_kinematics, R.robot_shapes, R.robot_signed_distance)
    except (ImportError, AttributeError):  # the package __init__ may not re-export yet
        from ..robot.filter import robot_shapes, robot_signed_distance
        from ..robot.kinematics import forward_kinematics
        from ..robot.urdf import load_robot

        return load_robot, forward_kinematics, robot_shapes, robot_signed_distance


def resolve_robot(scenario: Scenario, robot=None):
    """The robot to draw: ``robot`` if given, else the scenario's (``None`` = no robot)."""
    if robot is not None or scenario.robot is None:
        return robot
    return _robot_api()[0](scenario.robot)


def _joint_matrix(scenario: Scenario, robot, t: np.ndarray, dtype=np.float32) -> tuple[tuple, np.ndarray]:
    """(joint names, joints (T,J)) in the robot's q order; unlisted joints stay at 0 (or at
    the middle of their limits if 0 is outside them). Raises naming the joint."""
    tr = scenario.trajectory
    where = f"{scenario.source}: " if scenario.source else ""
    if robot is None:
        if tr.names:
            raise ScenarioError(f"{where}trajectory.joints: the scenario has no robot")
        return (), np.zeros((len(t), 0), dtype)
    names = tuple(robot.joint_names)
    bad = [n for n in tr.names if n not in names]
    if bad:
        raise ScenarioError(f"{where}trajectory.joints.{bad[0]}: robot {robot.name!r} has no joint {bad[0]!r}; "
                            f"joints: {list(names)}")
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    q = np.zeros((len(t), len(names)))
    for j in range(len(names)):
        q[:, j] = 0.0 if lo[j] <= 0 <= hi[j] else 0.5 * (lo[j] + hi[j])
    if tr.names:
        qt = tr.positions(t)
        for k, n in enumerate(tr.names):
            j = names.index(n)
            c, a = tr.center[k], tr.amplitude[k]
            if c - a < lo[j] - 1e-9 or c + a > hi[j] + 1e-9:
                raise ScenarioError(f"{where}trajectory.joints.{n}: center +- amplitude = [{c - a:.4f}, {c + a:.4f}] rad "
                                    f"leaves the joint limits [{lo[j]:.4f}, {hi[j]:.4f}]")
            q[:, j] = qt[:, k]
    return names, q.astype(dtype)


def joint_state(scenario: Scenario, robot, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions and velocities (T,J) float64 in the robot's q order at any times."""
    _, q = _joint_matrix(scenario, robot, t, dtype=np.float64)
    qd = np.zeros_like(q)
    tr = scenario.trajectory
    if tr.names:
        v = tr.velocities(t)
        for k, n in enumerate(tr.names):
            qd[:, robot.joint_names.index(n)] = v[:, k]
    return q, qd




CLEARANCE_FRAMES, CLEARANCE_POINTS = 64, 1024  # fixed block shape: one compilation for every call


def robot_clearance(robot, joints: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (T,P) of points (T,P,3) to the robot posed at joints (T,J).
    Evaluated in fixed (CLEARANCE_FRAMES, CLEARANCE_POINTS) blocks (padded), so any T, P
    reuses one compiled function."""
    t_len, p_len = points.shape[:2]
    if robot is None:
        return np.full((t_len, p_len), np.inf)
    _, fk, _, sdf = _robot_api()
    f = _clearance_fn(fk, sdf)
    out = np.empty((t_len, p_len))
    bt, bp = CLEARANCE_FRAMES, CLEARANCE_POINTS
    for i in range(0, t_len, bt):
        rows = np.minimum(np.arange(i, i + bt), t_len - 1)
        for j in range(0, p_len, bp):
            cols = np.minimum(np.arange(j, j + bp), p_len - 1)
            d = np.asarray(f(robot, jnp.asarray(joints[rows], jnp.float32),
                             jnp.asarray(points[rows][:, cols], jnp.float32)))
            k, m = min(bt, t_len - i), min(bp, p_len - j)
            out[i:i + k, j:j + m] = d[:k, :m]
    return out


@partial(jax.jit, static_argnums=(0, 1))
def _clearance_impl(fk, sdf, robot, joints, points):
    return jax.lax.map(lambda x: sdf(robot, fk(robot, x[0]), x[1]), (joints, points))


def _clearance_fn(fk, sdf):
    return partial(_clearance_impl, fk, sdf)


def _motion_link(obj: SimObject, spec: dict, robot, scenario) -> int:
    """Index of the link a robot-relative motion refers to; errors name the object and key."""
    where = f"{scenario.source}: " if scenario.source else ""
    if robot is None:
        raise ScenarioError(f"{where}objects.{obj.name}.motion: a {spec['type']} motion needs the robot")
    try:
        return robot.link_names.index(spec["link"])
    except ValueError:
        raise ScenarioError(f"{where}objects.{obj.name}.motion.link: robot has no link {spec['link']!r}; "
                            f"links: {list(robot.link_names)}") from None


def _resolve_approach(obj: SimObject, spec: dict, robot, t, joints, scenario) -> SimObject:
    """Turn an ``approach`` spec into an :class:`Approach` whose closest gap to the moving
    robot (signed distance of the sphere's centre minus its radius, minimum over all frames)
    equals ``spec['gap']``, found by bisection on the stand-off."""
    link = _motion_link(obj, spec, robot, scenario)
    if obj.shape.kind != "sphere":
        where = f"{scenario.source}: " if scenario.source else ""
        raise ScenarioError(f"{where}objects.{obj.name}.shape: an approach motion needs a sphere")
    _, fk, _, _ = _robot_api()
    tc = spec["t_closest"]
    k = int(np.argmin(np.abs(t - tc)))
    T = np.asarray(fk(robot, jnp.asarray(joints[k])))[link]
    target = T[:3, :3] @ spec["point"] + T[:3, 3]
    window = (t >= spec["start"]) & (t <= spec["stop"])

    def motion(standoff):
        return Approach(target, spec["direction"], standoff, tc, spec["travel"], spec["tau"], spec["start"], spec["stop"])

    def gaps(standoffs):
        """min over frames of the gap, for each stand-off (one batched SDF call)."""
        c = np.stack([motion(s).sample(t[window]).center for s in standoffs], axis=1)  # (T,G,3)
        return np.min(robot_clearance(robot, joints[window], c), axis=0) - obj.shape.radius

    lo, hi = 0.0, 1.0
    for _ in range(4):  # grid refinement: 4 x 32 stand-offs, bracket shrinks 31x per pass
        grid = np.linspace(lo, hi, 32)
        g = gaps(grid)
        ok = np.nonzero(g >= spec["gap"])[0]
        if len(ok) == 0:
            raise ScenarioError(f"{where}objects.{obj.name}.motion: still within {spec['gap']} m of the robot 1 m out "
                                "along the direction; choose another direction or time")
        k = int(ok[0])
        lo, hi = (grid[k - 1], grid[k]) if k > 0 else (grid[0], grid[0])
    m = motion(hi)
    g = float(gaps([hi])[0])
    meta = dict(obj.meta, approach_link=spec["link"], target_gap=spec["gap"], min_gap=g, t_closest=tc)
    return SimObject(obj.name, obj.shape, m, meta)


@partial(jax.jit, static_argnums=(0,))
def _pose_and_rate(fk, robot, link, q, qd):
    """Link pose (T,4,4) and its time derivative from joint positions and velocities (T,J)."""
    def one(qi, qdi):
        return jax.jvp(lambda x: fk(robot, x)[link], (qi,), (qdi,))

    return jax.vmap(one)(q, qd)


def _resolve_link_path(obj: SimObject, spec: dict, robot, scenario) -> SimObject:
    """A ``link_path`` spec -> :class:`LinkPath` carried by the named link of the moving robot."""
    link = _motion_link(obj, spec, robot, scenario)
    fk = _robot_api()[1]

    def pose(t):
        q, qd = joint_state(scenario, robot, np.asarray(t, np.float64))
        T, dT = _pose_and_rate(fk, robot, jnp.int32(link), jnp.asarray(q, jnp.float32), jnp.asarray(qd, jnp.float32))
        return np.asarray(T, np.float64), np.asarray(dT, np.float64)

    return SimObject(obj.name, obj.shape, LinkPath(spec["path"], pose, spec["link"]), dict(obj.meta, link=spec["link"]))


def resolve_objects(scenario: Scenario, robot, t: np.ndarray, joints: np.ndarray) -> list:
    """The scenario's objects with robot-dependent motions resolved (``approach`` solved over
    the frame times ``t`` with joints (T,J); ``link_path`` bound to the robot's FK)."""
    out = []
    for o in scenario.objects:
        if isinstance(o.motion, dict) and o.motion["type"] == "approach":
            o = _resolve_approach(o, o.motion, robot, t, joints, scenario)
        elif isinstance(o.motion, dict):
            o = _resolve_link_path(o, o.motion, robot, scenario)
        out.append(o)
    return out


def object_clearance(scenario, robot=None, frames: int | None = None) -> np.ndarray:
    """Smallest gap (m) between each object's surface and the moving robot over the frames
    where the object is active: (O,) (inf without a robot); no rendering. Uses the object's
    surface points where its centre is within its bounding radius + 0.15 m of the robot,
    else the (lower-bound) centre distance minus the bounding radius."""
    sc = load_scenario(scenario)
    robot = resolve_robot(sc, robot)
    t = sc.stamps if frames is None else sc.stamps[: int(frames)]
    _, joints = _joint_matrix(sc, robot, t)
    objects = resolve_objects(sc, robot, t, joints)
    out = np.full(len(objects), np.inf)
    if robot is None:
        return out
    for k, o in enumerate(objects):
        smp = o.motion.sample(t)
        act = np.nonzero(smp.active)[0]
        if len(act) == 0:
            continue
        dc = robot_clearance(robot, joints[act], smp.center[act][:, None, :])[:, 0]
        is_near = dc < o.shape.bounding_radius + 0.15
        gaps = [np.min(dc[~is_near]) - o.shape.bounding_radius] if np.any(~is_near) else []
        near = act[is_near]
        if len(near):
            pts = surface_points(o.shape, smp.center[near], smp.rotation[near])
            gaps.append(np.min(robot_clearance(robot, joints[near], pts)))
        out[k] = float(min(gaps))
    return out
