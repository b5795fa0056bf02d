"""Scenario -> :class:`~jaxtrack.types.Recording`: robot motion, objects, ray-cast depth,
sensor noise and ground truth.

One jitted chunk function renders ``chunk`` frames at a time (``lax.map`` over frames, a
``lax.scan`` over cameras inside :func:`render`); the robot is posed by FK inside it and
the active objects arrive as fixed-capacity per-kind slots, so every scenario with the same
capacities, camera resolution and robot reuses the same compiled code. Ground truth is
reduced inside the same function (counts and sums of the object's clean points per object
slot), so no per-pixel id image leaves the device.

Ground-truth definitions (``Recording.truth``):
  center, velocity: the object's true centre and its velocity (analytic / ODE state).
  n_visible: pixels of all cameras whose final (noisy) depth is valid, whose ray hit the
    object, and that are not flying pixels.
  visible_centroid: mean of those pixels' noise-free surface points (deprojected with
    :func:`jaxtrack.cameras.deproject`), NaN where n_visible == 0.
  present: the object is active (rendered) and its centre is inside the scenario's
    workspace box.
"""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..cameras import deproject
from ..types import GroundTruth, Recording
from .noise import NoiseParams, apply_noise
from .render import OBJECT_ID_BASE, PLANE_ID_BASE, Scene, concat_shapes, hull_bounding_sphere, render
from .scenarios import Scenario, ScenarioError, load_scenario
from .scene import Approach, SimObject, object_shapes, surface_points

__all__ = ["simulate", "resolve_robot", "robot_clearance", "frame_chunk", "MAX_OBJECTS"]

# RngBitGenerator-based keys: same statistics, ~3x faster to compile than threefry on XLA:CPU
NOISE_PRNG = "rbg"
MAX_OBJECTS = PLANE_ID_BASE - OBJECT_ID_BASE  # object ids OBJECT_ID_BASE + 0 .. MAX_OBJECTS-1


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


def _joint_matrix(scenario: Scenario, robot, t: np.ndarray) -> tuple[tuple, np.ndarray]:
    """(joint names, joints (T,J)) in the robot's q order; unlisted joints stay at 0 (or at
    the middle of their limits if 0 is outside them). Raises naming the joint."""
    tr = scenario.trajectory
    where = f"{scenario.source}: " if scenario.source else ""
    if robot is None:
        if tr.names:
            raise ScenarioError(f"{where}trajectory.joints: the scenario has no robot")
        return (), np.zeros((len(t), 0), np.float32)
    names = tuple(robot.joint_names)
    bad = [n for n in tr.names if n not in names]
    if bad:
        raise ScenarioError(f"{where}trajectory.joints.{bad[0]}: robot {robot.name!r} has no joint {bad[0]!r}; "
                            f"joints: {list(names)}")
    lo, hi = np.asarray(robot.lower, np.float64), np.asarray(robot.upper, np.float64)
    q = np.zeros((len(t), len(names)))
    for j, _n in enumerate(names):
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
    return names, q.astype(np.float32)


# --------------------------------------------------------------------------------------
# Robot geometry helpers
# --------------------------------------------------------------------------------------


def _local_hull_bounds(robot, fk, shapes_fn, q0):
    """Bounding spheres of the robot's hulls in their link frames (computed once on the
    host at pose ``q0``): centres (Hn,3), radii (Hn,), link index per hull (Hn,)."""
    T, s = jax.jit(lambda r, q: (fk(r, q), shapes_fn(r, fk(r, q))))(robot, jnp.asarray(q0, jnp.float32))
    T, s = np.asarray(T, np.float64), jax.tree_util.tree_map(np.asarray, s)
    cs, rs = [], []
    for k, link in enumerate(s.hull_id):
        c, r = hull_bounding_sphere(s.hull_normal[k], s.hull_offset[k])
        inv = np.linalg.inv(T[link])
        cs.append(inv[:3, :3] @ c + inv[:3, 3])
        rs.append(r * 1.0001 + 1e-5)
    nh = len(s.hull_id)
    return (np.asarray(cs, np.float32).reshape(nh, 3), np.asarray(rs, np.float32).reshape(nh),
            np.asarray(s.hull_id, np.int32))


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


def _resolve_approach(obj: SimObject, spec: dict, robot, t, joints, scenario) -> SimObject:
    """Turn an ``approach`` spec into an :class:`Approach` whose closest gap to the moving
    robot (signed distance of the sphere's centre minus its radius, minimum over all frames)
    equals ``spec['gap']``, found by bisection on the stand-off."""
    where = f"{scenario.source}: " if scenario.source else ""
    if robot is None:
        raise ScenarioError(f"{where}objects.{obj.name}.motion: an approach motion needs the robot")
    if obj.shape.kind != "sphere":
        raise ScenarioError(f"{where}objects.{obj.name}.shape: an approach motion needs a sphere")
    try:
        link = robot.link_names.index(spec["link"])
    except ValueError:
        raise ScenarioError(f"{where}objects.{obj.name}.motion.link: robot has no link {spec['link']!r}; "
                            f"links: {list(robot.link_names)}") from None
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


# --------------------------------------------------------------------------------------
# The jitted chunk
# --------------------------------------------------------------------------------------


@partial(jax.jit, static_argnames=("fk", "shapes_fn", "height", "width"))
def _chunk(robot, joints, obj_shapes, plane_normal, plane_offset, plane_id, hull_local_c, hull_local_r, hull_link,  # noqa: PLR0913
           intrinsics, extrinsics, keys, noise: NoiseParams, *, fk, shapes_fn, height, width):
    """Render ``B`` frames. Returns noisy depth (B,C,H,W), and per object slot (the
    objects' sphere, capsule, cylinder, box slots in that order, S_obj of them) n_visible
    (B,S_obj) int32 and the sum of the clean visible points (B,S_obj,3)."""

    def frame(x):
        q, obj, key = x
        if robot is not None:
            T = fk(robot, q)
            shapes = concat_shapes(shapes_fn(robot, T), obj)
            hc = jnp.einsum("hij,hj->hi", T[hull_link, :3, :3], hull_local_c) + T[hull_link, :3, 3]
            nobj = obj.hull_id.shape[0]
            hc = jnp.concatenate([hc, jnp.zeros((nobj, 3), hc.dtype)])
            hr = jnp.concatenate([hull_local_r, jnp.full((nobj,), 1e30, jnp.float32)])
        else:
            shapes = obj
            hc = jnp.zeros((obj.hull_id.shape[0], 3), jnp.float32)
            hr = jnp.full((obj.hull_id.shape[0],), 1e30, jnp.float32)
        scene = Scene(shapes, plane_normal, plane_offset, plane_id, hc, hr)
        depth, ids = render(scene, intrinsics, extrinsics, height, width)
        noisy, clean = apply_noise(key, depth, noise)
        with jax.named_scope("ground_truth"):
            # per object *slot* (few), by a one-hot matrix product instead of a scatter
            pts, _, _ = deproject(depth, intrinsics, extrinsics)
            slot_ids = jnp.concatenate([obj.sphere_id, obj.capsule_id, obj.cylinder_id, obj.box_id])  # (S_obj,)
            onehot = ((ids.reshape(-1)[:, None] == slot_ids[None, :]) & (slot_ids >= 0)[None, :]
                      & clean.reshape(-1)[:, None]).astype(jnp.float32)  # (N,S_obj)
            ext = jnp.concatenate([pts, jnp.ones((pts.shape[0], 1), pts.dtype)], axis=1)  # (N,4)
            acc = ext.T @ onehot  # (4,S_obj): sum x, y, z and count per slot
            cnt = jnp.round(acc[3]).astype(jnp.int32)
            tot = acc[:3].T
        return noisy, cnt, tot

    return jax.lax.map(frame, (joints, obj_shapes, keys))


def frame_chunk(*args, **kw):
    """The jitted chunk renderer (exposed for tests that count compilations)."""
    return _chunk(*args, **kw)


# --------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------


def simulate(scenario, robot=None, seed: int = 0, progress: bool = True, chunk: int = 30,  # noqa: PLR0915
             frames: int | None = None) -> Recording:
    """Simulate a scenario (name, YAML path or :class:`Scenario`) into a Recording.

    Args:
      robot: a ``jaxtrack.robot.Robot``; default: load the scenario's ``robot``.
      seed: seeds the sensor noise (frame i uses ``fold_in(key(seed), i)``).
      progress: show a tqdm bar.
      chunk: frames per jitted call (a static shape; the last call is padded).
      frames: simulate only the first ``frames`` frames (tests).
    Returns:
      Recording with depth (T,C,H,W) float32, intrinsics, extrinsics, camera_frames,
      joints (T,J), joint_names, stamps, truth (GroundTruth), meta (scenario name, seed,
      objects' metadata such as the speed sweep's entry speeds / jumps, min robot gaps,
      timings).
    """
    t_start = time.perf_counter()
    sc = load_scenario(scenario)
    robot = resolve_robot(sc, robot)
    t = sc.stamps if frames is None else sc.stamps[: int(frames)]
    n = len(t)
    joint_names, joints = _joint_matrix(sc, robot, t)
    objects = [(_resolve_approach(o, o.motion, robot, t, joints, sc) if isinstance(o.motion, dict) else o)
               for o in sc.objects]
    if len(objects) > MAX_OBJECTS:
        raise ScenarioError(f"{sc.source or sc.name}: {len(objects)} objects, more than MAX_OBJECTS = {MAX_OBJECTS}")
    samples = [o.motion.sample(t) for o in objects]
    try:
        obj_shapes = object_shapes(objects, samples, sc.capacity, t)
    except ValueError as e:
        raise ScenarioError(f"{sc.source or sc.name}: {e}") from None
    t_host = time.perf_counter() - t_start

    if robot is not None:
        api = _robot_api()
        fk, shapes_fn = api[1], api[2]
        hull_c, hull_r, hull_link = _local_hull_bounds(robot, fk, shapes_fn, joints[0] if n else np.zeros(robot.num_joints))
    else:
        fk = shapes_fn = None
        hull_c, hull_r, hull_link = np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32)
    cams = sc.cameras
    c, h, w = len(cams.names), cams.height, cams.width
    depth = np.zeros((n, c, h, w), np.float32)
    n_vis = np.zeros((n, len(objects)), np.int64)
    sums = np.zeros((n, len(objects), 3), np.float64)
    base_key = jax.random.key(seed, impl=NOISE_PRNG)
    static = dict(fk=fk, shapes_fn=shapes_fn, height=h, width=w)
    slot_ids = np.concatenate([obj_shapes.sphere_id, obj_shapes.capsule_id, obj_shapes.cylinder_id, obj_shapes.box_id],
                              axis=1)  # (T,S_obj) object id per slot and frame
    planes = (jnp.asarray(sc.plane_normal), jnp.asarray(sc.plane_offset), jnp.asarray(sc.plane_ids))
    const = (jnp.asarray(hull_c), jnp.asarray(hull_r), jnp.asarray(hull_link), jnp.asarray(cams.intrinsics),
             jnp.asarray(cams.extrinsics))
    no = len(objects)

    def launch(i0):
        i1 = min(i0 + chunk, n)
        idx = np.minimum(np.arange(i0, i0 + chunk), n - 1)
        sl = jax.tree_util.tree_map(lambda a: jnp.asarray(a[idx]), obj_shapes)
        keys = jax.vmap(lambda i: jax.random.fold_in(base_key, i))(jnp.asarray(np.arange(i0, i0 + chunk)))
        out = _chunk(robot, jnp.asarray(joints[idx]), sl, *planes, *const, keys, sc.noise, **static)
        return i0, i1, out

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"simulate {sc.name}", unit="frame")
    t_render0 = time.perf_counter()
    pending = launch(0) if n else None
    first_done = None
    i = chunk
    while pending is not None:
        nxt = launch(i) if i < n else None  # dispatch ahead: the device renders while the host copies
        i0, i1, (d, cnt, tot) = pending
        k = i1 - i0
        depth[i0:i1] = np.asarray(d)[:k]
        cnt, tot, sid = np.asarray(cnt)[:k], np.asarray(tot)[:k], slot_ids[i0:i1]
        rows, cols = np.nonzero(sid >= 0)
        obj = sid[rows, cols] - OBJECT_ID_BASE
        n_vis[i0 + rows, obj] = cnt[rows, cols]
        sums[i0 + rows, obj] = tot[rows, cols]
        if first_done is None:
            first_done = time.perf_counter() - t_render0
        if bar is not None:
            bar.update(k)
        pending, i = nxt, i + chunk
    if bar is not None:
        bar.close()
    t_render = time.perf_counter() - t_render0

    center = np.stack([s.center for s in samples], 1) if objects else np.zeros((n, 0, 3))
    vel = np.stack([s.velocity for s in samples], 1) if objects else np.zeros((n, 0, 3))
    active = np.stack([s.active for s in samples], 1) if objects else np.zeros((n, 0), bool)
    inside = np.all((center >= sc.workspace_min) & (center <= sc.workspace_max), axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        vis_c = np.where(n_vis[..., None] > 0, sums / np.maximum(n_vis, 1)[..., None], np.nan)
    truth = GroundTruth(
        ids=OBJECT_ID_BASE + np.arange(no), names=tuple(o.name for o in objects), center=center.astype(np.float64),
        visible_centroid=vis_c, velocity=vel.astype(np.float64), n_visible=n_vis, present=active & inside,
    )
    rel_dn = []
    for k in range(no):
        nv = n_vis[truth.present[:, k], k].astype(np.float64)
        rel_dn.append(float(np.max(np.abs(np.diff(nv)) / np.maximum(nv[:-1], 1))) if len(nv) > 1 else 0.0)
    meta = {
        "scenario": sc.name, "description": sc.description, "source": sc.source, "seed": int(seed), "fps": sc.fps,
        "robot": None if robot is None else robot.name, "planes": dict(zip(sc.plane_names, sc.plane_offset.tolist())),
        "noise": {f: float(np.asarray(getattr(sc.noise, f))) for f in vars(sc.noise)},
        # per object: its metadata (speed sweep: entry_speed / jump), and the largest relative
        # frame-to-frame change of its visible pixel count while present (camera overlaps make
        # it jump; the paper's f_n gate compares point counts)
        "objects": [dict(o.meta, name=o.name, id=int(OBJECT_ID_BASE + k), shape=o.shape.kind, size=_shape_desc(o),
                         n_visible_max_rel_change=rel_dn[k]) for k, o in enumerate(objects)],
        "timing": {"host_s": t_host, "render_s": t_render, "first_chunk_s": first_done, "total_s": None},
    }
    rec = Recording(
        stamps=t.astype(np.float64), joint_names=joint_names, joints=joints, depth=depth,
        intrinsics=np.asarray(cams.intrinsics, np.float32), extrinsics=np.asarray(cams.extrinsics, np.float32),
        camera_frames=tuple(cams.names), base_frame=(robot.base_link if robot is not None else "base_link"),
        truth=truth, meta=meta,
    )
    meta["timing"]["total_s"] = time.perf_counter() - t_start
    return rec


def _shape_desc(o: SimObject) -> dict:
    s = o.shape
    if s.kind == "sphere":
        return {"radius": s.radius}
    if s.kind == "box":
        return {"size": list(s.size)}
    return {"radius": s.radius, "length": s.length}


def object_clearance(scenario, robot=None, frames: int | None = None) -> np.ndarray:
    """Smallest gap (m) between each object's surface and the moving robot over the frames
    where the object is active: (O,) (inf without a robot); no rendering. Uses the object's
    surface points where its centre is within its bounding radius + 0.15 m of the robot,
    else the (lower-bound) centre distance minus the bounding radius."""
    sc = load_scenario(scenario)
    robot = resolve_robot(sc, robot)
    t = sc.stamps if frames is None else sc.stamps[: int(frames)]
    _, joints = _joint_matrix(sc, robot, t)
    objects = [(_resolve_approach(o, o.motion, robot, t, joints, sc) if isinstance(o.motion, dict) else o)
               for o in sc.objects]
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


__all__.append("object_clearance")
