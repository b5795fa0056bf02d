"""Scenario -> :class:`~jaxtrack.dataset.Recording`: robot motion, objects, ray-cast depth,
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
  n_visible_camera (T,O,C): n_visible split by camera.
All of them refer to the master tick's stamp except the pixel statistics, which count the
images delivered in that tick, each rendered at its camera's own capture time
(``Recording.camera_stamps``, see :mod:`jaxtrack.sim.timing`; for a synchronised rig every
capture time is the tick's stamp).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..cameras import deproject
from ..dataset import GroundTruth, Recording
from ..types import Shapes, pytree_dataclass
from .noise import NoiseParams, apply_noise
from .render import OBJECT_ID_BASE, PLANE_ID_BASE, Scene, concat_shapes, hull_bounding_sphere, render
from .robot_motion import _joint_matrix, _robot_api, object_clearance, resolve_objects, resolve_robot, robot_clearance  # noqa: F401
from .scenarios import Scenario, ScenarioError, load_scenario
from .scene import SimObject, object_shapes

__all__ = ["simulate", "resolve_robot", "robot_clearance", "object_clearance", "frame_chunk", "MAX_OBJECTS",
           "RenderConst", "FrameBatch"]

# RngBitGenerator-based keys: same statistics, ~3x faster to compile than threefry on XLA:CPU
NOISE_PRNG = "rbg"
MAX_OBJECTS = PLANE_ID_BASE - OBJECT_ID_BASE  # object ids OBJECT_ID_BASE + 0 .. MAX_OBJECTS-1


@pytree_dataclass
class RenderConst:
    """What stays fixed over a recording: the drawn robot (None: no robot), the room's planes
    (P,), the robot hulls' bounding spheres in their link frames (Hn,) with their links, the
    cameras' intrinsics (C,4) and extrinsics (C,4,4), and the sensor noise parameters."""

    robot: Any
    plane_normal: jax.Array
    plane_offset: jax.Array
    plane_id: jax.Array
    hull_center: jax.Array
    hull_radius: jax.Array
    hull_link: jax.Array
    intrinsics: jax.Array
    extrinsics: jax.Array
    noise: NoiseParams


@pytree_dataclass
class FrameBatch:
    """B frames, each camera at its own capture time: joints (B,C,J) of the drawn robot,
    objects (Shapes with leading (B,C) axes), noise keys (B,), delivered (B,C) bool (False:
    the camera delivers no image in that tick; its depth is 0 and it counts no pixel)."""

    joints: jax.Array
    objects: Shapes
    keys: jax.Array
    delivered: jax.Array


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



# --------------------------------------------------------------------------------------
# The jitted chunk
# --------------------------------------------------------------------------------------


def _camera_scene(const: RenderConst, q, obj: Shapes, fk, shapes_fn) -> Scene:
    """The scene one camera sees: the robot posed at ``q`` (J,) and the objects ``obj``."""
    nobj = obj.hull_id.shape[0]
    if const.robot is None:
        hc = jnp.zeros((nobj, 3), jnp.float32)
        return Scene(obj, const.plane_normal, const.plane_offset, const.plane_id, hc, jnp.full((nobj,), 1e30, jnp.float32))
    T = fk(const.robot, q)
    shapes = concat_shapes(shapes_fn(const.robot, T), obj)
    link = const.hull_link
    hc = jnp.einsum("hij,hj->hi", T[link, :3, :3], const.hull_center) + T[link, :3, 3]
    hc = jnp.concatenate([hc, jnp.zeros((nobj, 3), hc.dtype)])
    hr = jnp.concatenate([const.hull_radius, jnp.full((nobj,), 1e30, jnp.float32)])
    return Scene(shapes, const.plane_normal, const.plane_offset, const.plane_id, hc, hr)


def _slot_truth(depth, ids, clean, obj: Shapes, const: RenderConst):
    """Per camera and object slot: clean visible pixel count (C,S) int32 and the sum of their
    noise-free points (C,S,3); a one-hot matrix product per camera instead of a scatter."""
    c = depth.shape[0]
    pts, _, _ = deproject(depth, const.intrinsics, const.extrinsics)
    slot_ids = jnp.concatenate([obj.sphere_id, obj.capsule_id, obj.cylinder_id, obj.box_id], axis=1)  # (C,S)
    onehot = ((ids.reshape(c, -1, 1) == slot_ids[:, None, :]) & (slot_ids >= 0)[:, None, :]
              & clean.reshape(c, -1, 1)).astype(jnp.float32)  # (C,N,S)
    ext = jnp.concatenate([pts, jnp.ones((pts.shape[0], 1), pts.dtype)], axis=1).reshape(c, -1, 4)
    acc = jnp.einsum("cnk,cns->cks", ext, onehot)  # (C,4,S): sum x, y, z and count
    return jnp.round(acc[:, 3]).astype(jnp.int32), jnp.swapaxes(acc[:, :3], 1, 2)


@partial(jax.jit, static_argnames=("fk", "shapes_fn", "height", "width"))
def _chunk(const: RenderConst, batch: FrameBatch, *, fk, shapes_fn, height, width):
    """Render ``B`` frames. Returns noisy depth (B,C,H,W) and, per camera and object slot
    (the objects' sphere, capsule, cylinder, box slots in that order, S of them), the clean
    visible pixel count (B,C,S) int32 and the sum of their noise-free points (B,C,S,3)."""

    def frame(x: FrameBatch):
        def camera(_, y):
            q, obj, k, e = y
            d, i = render(_camera_scene(const, q, obj, fk, shapes_fn), k[None], e[None], height, width)
            return None, (d[0], i[0])

        depth, ids = jax.lax.scan(camera, None, (x.joints, x.objects, const.intrinsics, const.extrinsics))[1]
        noisy, clean = apply_noise(x.keys, depth, const.noise)
        on = x.delivered[:, None, None]
        with jax.named_scope("ground_truth"):
            cnt, tot = _slot_truth(depth, ids, clean & on, x.objects, const)
        return jnp.where(on, noisy, 0.0), cnt, tot

    return jax.lax.map(frame, batch)


def frame_chunk(const: RenderConst, batch: FrameBatch, **static):
    """The jitted chunk renderer (exposed for tests that count compilations)."""
    return _chunk(const, batch, **static)


# --------------------------------------------------------------------------------------
# Host side
# --------------------------------------------------------------------------------------


@dataclass
class _Plan:
    """Everything the render loop needs, prepared on the host."""

    sc: Scenario
    first: int  # index of the first tick (noise keys use absolute tick indices)
    robot: Any  # the tracker's model (joints, clearances)
    drawn: Any  # the model the cameras see (None: no robot)
    drawn_info: dict | None
    t: np.ndarray  # (T,) master stamps
    camera_stamps: np.ndarray | None  # (T,C) or None (synchronised)
    delivered: np.ndarray  # (T,C) bool
    joints: np.ndarray  # (T,J) tracker order, at the master stamps
    camera_joints: np.ndarray  # (T,C,Jd) drawn robot's order, at the capture times
    objects: list
    samples: list  # MotionSample per object at the master stamps
    shapes: Shapes  # leading (T,C) axes, at the capture times


def _drawn_robot(sc: Scenario, robot):
    if sc.render_robot is None or robot is None:
        return robot, None
    from pathlib import Path

    from .visual import load_render_robot

    base = Path(sc.source).parent if sc.source else None
    return load_render_robot(sc.render_robot, robot, base)


def _to_drawn(robot, drawn, q: np.ndarray) -> np.ndarray:
    """Joint values (...,J) in the tracker robot's order -> the drawn robot's order."""
    if drawn is robot:
        return q
    out = np.zeros(q.shape[:-1] + (drawn.num_joints,), np.float32)
    for j, name in enumerate(drawn.joint_names):
        if name in robot.joint_names:
            out[..., j] = q[..., robot.joint_names.index(name)]
    return out


def _shapes_at(sc, objects, times) -> Shapes:
    try:
        return object_shapes(objects, [o.motion.sample(times) for o in objects], sc.capacity, times)
    except ValueError as e:
        raise ScenarioError(f"{sc.source or sc.name}: {e}") from None


def _plan(sc: Scenario, robot, first: int, frames) -> _Plan:
    t = sc.stamps[first:] if frames is None else sc.stamps[first:first + int(frames)]
    n, c = len(t), len(sc.cameras.names)
    _, joints = _joint_matrix(sc, robot, t)
    objects = resolve_objects(sc, robot, t, joints)
    if len(objects) > MAX_OBJECTS:
        raise ScenarioError(f"{sc.source or sc.name}: {len(objects)} objects, more than MAX_OBJECTS = {MAX_OBJECTS}")
    samples = [o.motion.sample(t) for o in objects]
    drawn, info = _drawn_robot(sc, robot)
    stamps = sc.cameras.capture_stamps(first + n)
    stamps = None if stamps is None else stamps[first:]
    if stamps is None:  # synchronised: one sample per tick, shared by every camera (views, no copies)
        delivered = np.ones((n, c), bool)
        try:
            shp = object_shapes(objects, samples, sc.capacity, t)
        except ValueError as e:
            raise ScenarioError(f"{sc.source or sc.name}: {e}") from None
        shapes = jax.tree_util.tree_map(lambda a: np.broadcast_to(a[:, None], (n, c) + a.shape[1:]), shp)
        cam_q = np.broadcast_to(joints[:, None], (n, c, joints.shape[1]))
    else:
        delivered = np.isfinite(stamps)
        cam_t = np.where(delivered, stamps, t[:, None])
        per = [_shapes_at(sc, objects, cam_t[:, k]) for k in range(c)]
        shapes = jax.tree_util.tree_map(lambda *a: np.stack(a, axis=1), *per)
        cam_q = np.stack([_joint_matrix(sc, robot, cam_t[:, k])[1] for k in range(c)], axis=1)
    if drawn is not None:
        cam_q = _to_drawn(robot, drawn, cam_q)
    return _Plan(sc, first, robot, drawn, info, t, stamps, delivered, joints, cam_q, objects, samples, shapes)


def _render_const(plan: _Plan):
    """(RenderConst, static keyword arguments of _chunk)."""
    sc, drawn = plan.sc, plan.drawn
    if drawn is not None:
        api = _robot_api()
        fk, shapes_fn = api[1], api[2]
        q0 = plan.camera_joints[0, 0] if len(plan.t) else np.zeros(drawn.num_joints)
        hull_c, hull_r, hull_link = _local_hull_bounds(drawn, fk, shapes_fn, q0)
    else:
        fk = shapes_fn = None
        hull_c, hull_r, hull_link = np.zeros((0, 3), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32)
    cams = sc.cameras
    const = RenderConst(drawn, jnp.asarray(sc.plane_normal), jnp.asarray(sc.plane_offset), jnp.asarray(sc.plane_ids),
                        jnp.asarray(hull_c), jnp.asarray(hull_r), jnp.asarray(hull_link),
                        jnp.asarray(cams.intrinsics), jnp.asarray(cams.extrinsics), sc.noise)
    return const, dict(fk=fk, shapes_fn=shapes_fn, height=cams.height, width=cams.width)


def _render_all(plan: _Plan, seed: int, chunk: int, progress: bool):
    """Depth (T,C,H,W), per-camera visible counts (T,O,C) and point sums (T,O,3); the next
    chunk is dispatched before the current one is copied back."""
    const, static = _render_const(plan)
    cams, n, no = plan.sc.cameras, len(plan.t), len(plan.objects)
    depth = np.zeros((n, len(cams.names), cams.height, cams.width), np.float32)
    n_vis = np.zeros((n, no, len(cams.names)), np.int64)
    sums = np.zeros((n, no, 3), np.float64)
    base_key = jax.random.key(seed, impl=NOISE_PRNG)
    sh = plan.shapes
    slot_ids = np.concatenate([sh.sphere_id, sh.capsule_id, sh.cylinder_id, sh.box_id], axis=2)  # (T,C,S)

    def launch(i0):
        idx = np.minimum(np.arange(i0, i0 + chunk), n - 1)
        keys = jax.vmap(lambda i: jax.random.fold_in(base_key, i))(jnp.asarray(plan.first + np.arange(i0, i0 + chunk)))
        batch = FrameBatch(jnp.asarray(plan.camera_joints[idx]), jax.tree_util.tree_map(lambda a: jnp.asarray(a[idx]), sh),
                           keys, jnp.asarray(plan.delivered[idx]))
        return i0, min(i0 + chunk, n), _chunk(const, batch, **static)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"simulate {plan.sc.name}", unit="frame")
    pending, i, first = (launch(0) if n else None), chunk, None
    t0 = time.perf_counter()
    while pending is not None:
        nxt = launch(i) if i < n else None  # the device renders while the host copies
        i0, i1, (d, cnt, tot) = pending
        k = i1 - i0
        depth[i0:i1] = np.asarray(d)[:k]
        cnt, tot, sid = np.asarray(cnt)[:k], np.asarray(tot)[:k], slot_ids[i0:i1]
        rows, cams_, cols = np.nonzero(sid >= 0)
        obj = sid[rows, cams_, cols] - OBJECT_ID_BASE
        n_vis[i0 + rows, obj, cams_] = cnt[rows, cams_, cols]
        np.add.at(sums, (i0 + rows, obj), tot[rows, cams_, cols])
        first = time.perf_counter() - t0 if first is None else first
        if bar is not None:
            bar.update(k)
        pending, i = nxt, i + chunk
    if bar is not None:
        bar.close()
    return depth, n_vis, sums, first


def _truth(plan: _Plan, n_vis_cam, sums) -> GroundTruth:
    sc, objects, samples = plan.sc, plan.objects, plan.samples
    n, no = len(plan.t), len(objects)
    center = np.stack([s.center for s in samples], 1) if objects else np.zeros((n, 0, 3))
    vel = np.stack([s.velocity for s in samples], 1) if objects else np.zeros((n, 0, 3))
    active = np.stack([s.active for s in samples], 1) if objects else np.zeros((n, 0), bool)
    inside = np.all((center >= sc.workspace_min) & (center <= sc.workspace_max), axis=-1)
    n_vis = n_vis_cam.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        vis_c = np.where(n_vis[..., None] > 0, sums / np.maximum(n_vis, 1)[..., None], np.nan)
    return GroundTruth(
        ids=OBJECT_ID_BASE + np.arange(no), names=tuple(o.name for o in objects), center=center.astype(np.float64),
        visible_centroid=vis_c, velocity=vel.astype(np.float64), n_visible=n_vis, present=active & inside,
        n_visible_camera=n_vis_cam,
    )


def _meta(plan: _Plan, truth: GroundTruth, seed: int, timing: dict) -> dict:
    sc, objects = plan.sc, plan.objects
    rel_dn = []
    for k in range(len(objects)):
        nv = truth.n_visible[truth.present[:, k], k].astype(np.float64)
        rel_dn.append(float(np.max(np.abs(np.diff(nv)) / np.maximum(nv[:-1], 1))) if len(nv) > 1 else 0.0)
    drawn = plan.drawn
    return {
        "scenario": sc.name, "description": sc.description, "source": sc.source, "seed": int(seed), "fps": sc.fps,
        "robot": None if plan.robot is None else plan.robot.name, "planes": dict(zip(sc.plane_names, sc.plane_offset.tolist())),
        # the model the cameras saw (render_robot), when it differs from the tracker's
        "render_robot": None if plan.drawn_info is None else dict(plan.drawn_info, name=drawn.name),
        "cameras": {"synchronised": plan.camera_stamps is None,
                    "timing": [{"name": nm, "rate": tm.rate or sc.fps, "phase": tm.phase, "dropouts": list(tm.dropouts)}
                               for nm, tm in zip(sc.cameras.names, sc.cameras.timing)]},
        "noise": {f: float(np.asarray(getattr(sc.noise, f))) for f in vars(sc.noise)},
        # per object: its metadata (speed sweep: entry_speed / jump), and the largest relative
        # frame-to-frame change of its visible pixel count while present (camera overlaps make
        # it jump; the paper's f_n gate compares point counts)
        "objects": [dict(o.meta, name=o.name, id=int(OBJECT_ID_BASE + k), shape=o.shape.kind, size=_shape_desc(o),
                         n_visible_max_rel_change=rel_dn[k]) for k, o in enumerate(objects)],
        "timing": timing,
    }


def simulate(scenario, robot=None, seed: int = 0, progress: bool = True, chunk: int = 30,
             frames: int | None = None, first: int = 0) -> Recording:
    """Simulate a scenario (name, YAML path or :class:`Scenario`) into a Recording.

    Args:
      robot: a ``jaxtrack.robot.Robot`` (the tracker's model: joints, clearances, and what
        the cameras see unless the scenario has ``render_robot``); default: load the
        scenario's ``robot``.
      seed: seeds the sensor noise (frame i uses ``fold_in(key(seed), i)``).
      progress: show a tqdm bar.
      chunk: frames per jitted call (a static shape; the last call is padded).
      frames: simulate only ``frames`` frames (tests), starting at tick ``first`` (the
        recording's stamps then start at ``first / fps``; noise is that of the full run).
    Returns:
      Recording with depth (T,C,H,W) float32, intrinsics, extrinsics, camera_frames,
      joints (T,J), joint_names, stamps, camera_valid and camera_stamps (T,C) (None for a
      synchronised rig), truth (GroundTruth), meta (scenario name, seed, objects' metadata
      such as the speed sweep's entry speeds / jumps, the drawn robot model, camera timing,
      timings).
    """
    t_start = time.perf_counter()
    sc = load_scenario(scenario)
    robot = resolve_robot(sc, robot)
    if first < 0 or first >= sc.num_frames:
        raise ValueError(f"simulate: first must be in [0, {sc.num_frames}), got {first}")
    plan = _plan(sc, robot, int(first), frames)
    t_host = time.perf_counter() - t_start
    t_render0 = time.perf_counter()
    depth, n_vis_cam, sums, first = _render_all(plan, seed, chunk, progress)
    timing = {"host_s": t_host, "render_s": time.perf_counter() - t_render0, "first_chunk_s": first, "total_s": None}
    truth = _truth(plan, n_vis_cam, sums)
    meta = _meta(plan, truth, seed, timing)
    cams = sc.cameras
    rec = Recording(
        stamps=plan.t.astype(np.float64), joint_names=tuple(robot.joint_names) if robot is not None else (),
        joints=plan.joints, depth=depth, intrinsics=np.asarray(cams.intrinsics, np.float32),
        extrinsics=np.asarray(cams.extrinsics, np.float32), camera_frames=tuple(cams.names),
        camera_valid=None if plan.camera_stamps is None else plan.delivered,
        base_frame=(robot.base_link if robot is not None else "base_link"), truth=truth, meta=meta,
        camera_stamps=plan.camera_stamps,
    )
    timing["total_s"] = time.perf_counter() - t_start
    return rec


def _shape_desc(o: SimObject) -> dict:
    s = o.shape
    if s.kind == "sphere":
        return {"radius": s.radius}
    if s.kind == "box":
        return {"size": list(s.size)}
    return {"radius": s.radius, "length": s.length}
