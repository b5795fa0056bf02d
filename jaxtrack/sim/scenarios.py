"""Scenario YAML files (``configs/scenarios/*.yaml``) -> validated :class:`Scenario`.

Schema (every key optional unless marked; errors name the file and the key path; a file may
start with ``base: NAME`` to inherit another scenario, see :func:`load_scenario`)::

    name: paper
    description: ...
    duration: 20.0            # s
    fps: 45.0
    robot: robolink_rl_dp5    # built-in name, URDF path, or null (no robot): the tracker's model
    render_robot:             # optional: draw the robot from another model (jaxtrack.sim.visual)
      urdf: [shared:robots/.../x.urdf, builtin:robolink_rl_dp5_visual]   # first that exists
      geometry: visual        # or collision
    cameras:
      width: 224              # pico flexx: 224 x 171 px, 62 x 45 deg, 45 fps, 0.1-4 m
      height: 171
      hfov_deg: 62.0
      vfov_deg: 45.0
      rig:                    # required: one entry per camera
        - name: tof_front_left
          position: [x, y, z]          # base frame, m
          azimuth_deg: 45              # optical axis tilted outward towards this azimuth ...
          tilt_deg: 20                 # ... by this angle from straight up
          roll_deg: 0                  # image x axis: 0 = tangential, 90 = radial
        # or: {name, position, look_at: [x, y, z]}
        # per-camera timing (optional; jaxtrack.sim.timing): rate (Hz, <= fps; default fps),
        # phase (s, time of the first capture; default 0), dropouts: [[t0, t1], ...] (silent)
      synchronised: false     # true: ignore every rig entry's rate/phase/dropouts
    noise: {sigma_rel: 0.01, sigma_abs: 0.0, dropout: 0.005, flying_prob: 0.0, flying_edge: 0.05,
            range_min: 0.1, range_max: 4.0}
    room:
      ceiling: 2.4            # height (m) of the ceiling plane, or null
      floor: null             # height of a floor plane, or null
      walls: []               # [{normal: [nx, ny, nz], offset: d}]  (normal . x = d)
    workspace: {min: [-2, -2, 0.02], max: [2, 2, 2]}   # "present" = centre inside
    capacity: {sphere: 4, box: 4, capsule: 2, cylinder: 2}   # object slots per kind
    trajectory:               # robot joints: q_j(t) = center + amplitude * sin(2 pi t / period + phase)
      joints: {joint1: {center: 1.57, amplitude: 0.5, period: 8.0, phase: 0.0}, ...}
    objects:
      - name: ball
        shape: {type: sphere, radius: 0.08}            # or box {size: [l, w, h]},
                                                        # capsule/cylinder {radius, length}
        motion: {type: pendulum, pivot: [x, y, z], length: 1.0, angle0: [ax, ay], rate0: [wx, wy]}
          # {type: spline, times: [...], points: [[x, y, z], ...], ypr_deg: [[yaw, pitch, roll], ...]}
          # {type: linear, position, velocity, start, stop, jump_time, jump}
          # {type: static, position, start, stop}
          # {type: approach, link: link_6, point: [0, 0, 0], direction: [0, 1, 0], gap: 0.02,
          #  t_closest: 5.0, travel: 0.6, tau: 1.0, start, stop}     (needs the robot)
          # {type: ballistic, position, velocity, start, stop, gravity: 9.81}   (thrown)
          # {type: link_path, link: link_5, times, points, ypr_deg}   (a spline in the link's
          #  frame, carried by the moving link; needs the robot)
    sweep:                    # generated objects (speed_sweep), see ``_expand_sweep``
      entry: {speeds: [...], repeats: 3, ...}
      jump: {jumps: [...], repeats: 3, ...}
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np

from .noise import NoiseParams, noise_from_dict
from .render import PLANE_ID_BASE, intrinsics_from_fov
from .scene import GRAVITY, KINDS, Ballistic, Linear, ObjectShape, Pendulum, SimObject, SplinePath, Static
from .schema import Node, ScenarioError
from .timing import CameraTiming, capture_stamps, is_synchronised

__all__ = [
    "ScenarioError",
    "Scenario",
    "CameraRig",
    "JointTrajectory",
    "SCENARIO_DIR",
    "scenario_path",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
    "camera_pose",
]


def _find_dir() -> Path:
    here = Path(__file__).resolve().parent.parent
    for cand in (here / "configs" / "scenarios", here.parent / "configs" / "scenarios"):
        if cand.is_dir():
            return cand
    return here.parent / "configs" / "scenarios"


SCENARIO_DIR = _find_dir()


# --------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------


@dataclass
class CameraRig:
    names: tuple
    width: int
    height: int
    fps: float
    intrinsics: np.ndarray  # (C,4)
    extrinsics: np.ndarray  # (C,4,4) camera-to-base
    timing: tuple = ()  # one CameraTiming per camera (empty: all synchronised with the master clock)

    @property
    def synchronised(self) -> bool:
        return is_synchronised(self.timing, self.fps)

    def capture_stamps(self, num_ticks: int):
        """(T,C) capture stamps (s, NaN: no new image in that tick), None when synchronised."""
        return None if self.synchronised else capture_stamps(self.timing, self.fps, num_ticks)


@dataclass
class JointTrajectory:
    """q_j(t) = center_j + amplitude_j * sin(2 pi t / period_j + phase_j), by joint name."""

    names: tuple
    center: np.ndarray
    amplitude: np.ndarray
    period: np.ndarray
    phase: np.ndarray

    def positions(self, t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi / self.period
        return self.center[None] + self.amplitude[None] * np.sin(w[None] * np.asarray(t)[:, None] + self.phase[None])

    def velocities(self, t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi / self.period
        return self.amplitude[None] * w[None] * np.cos(w[None] * np.asarray(t)[:, None] + self.phase[None])


@dataclass
class Scenario:
    name: str
    description: str
    duration: float
    fps: float
    robot: str | None
    cameras: CameraRig
    noise: NoiseParams
    plane_normal: np.ndarray  # (P,3)
    plane_offset: np.ndarray  # (P,)
    plane_names: tuple
    workspace_min: np.ndarray
    workspace_max: np.ndarray
    capacity: dict
    trajectory: JointTrajectory
    objects: list
    source: str | None = None
    meta: dict = field(default_factory=dict)
    render_robot: dict | None = None  # draw the robot from another model (see _render_robot)

    @property
    def num_frames(self) -> int:
        return int(round(self.duration * self.fps))

    @property
    def stamps(self) -> np.ndarray:
        return np.arange(self.num_frames, dtype=np.float64) / self.fps

    @property
    def plane_ids(self) -> np.ndarray:
        return PLANE_ID_BASE + np.arange(len(self.plane_offset), dtype=np.int32)


# --------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------


def camera_pose(position, azimuth_deg: float, tilt_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-to-base transform (optical frame) of a camera at ``position`` whose optical
    axis points up, tilted by ``tilt_deg`` towards ``azimuth_deg``; ``roll_deg = 0`` puts
    the image x axis (the wide field of view) tangential, 90 radial."""
    az, tl, rl = np.deg2rad([azimuth_deg, tilt_deg, roll_deg])
    radial = np.array([np.cos(az), np.sin(az), 0.0])
    tangential = np.array([-np.sin(az), np.cos(az), 0.0])
    z = np.cos(tl) * np.array([0.0, 0.0, 1.0]) + np.sin(tl) * radial
    x0 = tangential
    y0 = np.cross(z, x0)
    x = np.cos(rl) * x0 + np.sin(rl) * y0
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, np.asarray(position, np.float64)
    return t


def _timing(cam: Node, fps: float) -> CameraTiming:
    """A rig entry's ``rate`` (Hz, <= fps), ``phase`` (s, >= 0) and ``dropouts`` ([[t0, t1], ...])."""
    rate = cam.number("rate", None, positive=True)
    if rate is not None and rate > fps * (1 + 1e-9):
        raise cam.err(f"must be <= the scenario's fps ({fps:g} Hz, the master clock), got {rate:g}", "rate")
    phase = cam.number("phase", 0.0, lo=0)
    drops = []
    if cam.data.get("dropouts") is not None:
        a = cam.matrix("dropouts", 2)
        if np.any(a[:, 1] <= a[:, 0]):
            raise cam.err(f"each interval [t0, t1] needs t1 > t0, got {cam.data['dropouts']!r}", "dropouts")
        drops = [tuple(float(v) for v in row) for row in a]
    return CameraTiming(rate, phase, tuple(drops))


def _cameras(node: Node, fps: float) -> CameraRig:
    node.mapping(("width", "height", "hfov_deg", "vfov_deg", "rig", "synchronised"))
    w = node.number("width", 224, positive=True)
    h = node.number("height", 171, positive=True)
    if w != int(w) or h != int(h):
        raise node.err("width and height must be integers")
    hf = node.number("hfov_deg", 62.0, positive=True, hi=179)
    vf = node.number("vfov_deg", 45.0, positive=True, hi=179)
    sync = node.data.get("synchronised", False) if isinstance(node.data, dict) else False
    if not isinstance(sync, bool):
        raise node.err(f"expected true or false, got {sync!r}", "synchronised")
    rig = node.child("rig")
    if not isinstance(rig.data, list) or not rig.data:
        raise rig.err("required: a non-empty list of cameras")
    names, ext, timing = [], [], []
    for i in range(len(rig.data)):
        cam = rig.item(i)
        cam.mapping(("name", "position", "azimuth_deg", "tilt_deg", "roll_deg", "look_at", "rate", "phase", "dropouts"))
        names.append(cam.string("name", f"camera_{i}"))
        timing.append(CameraTiming() if sync else _timing(cam, fps))
        pos = cam.vector("position", required=True)
        if "look_at" in cam.data:
            target = cam.vector("look_at")
            if np.linalg.norm(target - pos) < 1e-6:
                raise cam.err("must differ from position", "look_at")
            from ..cameras import look_at

            ext.append(np.asarray(look_at(pos, target), np.float64))
        else:
            ext.append(camera_pose(pos, cam.number("azimuth_deg", 0.0), cam.number("tilt_deg", 0.0, lo=0, hi=90),
                                   cam.number("roll_deg", 0.0)))
    if len(set(names)) != len(names):
        raise rig.err(f"camera names must be unique, got {names}")
    k = intrinsics_from_fov(int(w), int(h), hf, vf)
    return CameraRig(tuple(names), int(w), int(h), fps, np.tile(k, (len(names), 1)), np.stack(ext).astype(np.float32),
                     tuple(timing))


def _room(node: Node):
    node.mapping(("ceiling", "floor", "walls"))
    normals, offsets, names = [], [], []
    c = node.number("ceiling", 2.4)
    if c is not None:
        normals.append([0, 0, 1.0]), offsets.append(c), names.append("ceiling")
    f = node.number("floor", None)
    if f is not None:
        normals.append([0, 0, 1.0]), offsets.append(f), names.append("floor")
    walls = node.child("walls", [])
    if not isinstance(walls.data, list):
        raise walls.err("expected a list of {normal, offset}")
    for i in range(len(walls.data)):
        wn = walls.item(i)
        wn.mapping(("normal", "offset", "name"))
        n = wn.vector("normal", required=True)
        if np.linalg.norm(n) < 1e-9:
            raise wn.err("must be non-zero", "normal")
        normals.append(n / np.linalg.norm(n)), offsets.append(wn.number("offset", required=True))
        names.append(wn.string("name", f"wall_{i}"))
    return np.asarray(normals, np.float32).reshape(-1, 3), np.asarray(offsets, np.float32), tuple(names)


def _trajectory(node: Node) -> JointTrajectory:
    node.mapping(("joints",))
    joints = node.child("joints", {})
    jd = joints.mapping(tuple(joints.data or {}))
    names, rows = [], []
    for name in jd:
        j = joints.child(name)
        j.mapping(("center", "amplitude", "period", "phase"))
        rows.append((j.number("center", 0.0), j.number("amplitude", 0.0, lo=0), j.number("period", 10.0, positive=True),
                     j.number("phase", 0.0)))
        names.append(str(name))
    a = np.asarray(rows, np.float64).reshape(-1, 4)
    return JointTrajectory(tuple(names), a[:, 0], a[:, 1], a[:, 2], a[:, 3])


def _shape(node: Node) -> ObjectShape:
    d = node.mapping(("type", "radius", "size", "length"))
    kind = node.string("type", required=True, choices=KINDS)
    if kind == "sphere":
        return ObjectShape("sphere", radius=node.number("radius", required=True, positive=True))
    if kind == "box":
        size = node.vector("size", required=True)
        if np.any(size <= 0):
            raise node.err(f"box edges must be > 0, got {d['size']!r}", "size")
        return ObjectShape("box", size=tuple(float(v) for v in size))
    return ObjectShape(kind, radius=node.number("radius", required=True, positive=True),
                       length=node.number("length", required=True, positive=True))


_MOTION_KEYS = {
    "pendulum": ("type", "pivot", "length", "angle0", "rate0", "dt", "start", "stop"),
    "spline": ("type", "times", "points", "ypr_deg"),
    "linear": ("type", "position", "velocity", "start", "stop", "jump_time", "jump"),
    "static": ("type", "position", "start", "stop"),
    "approach": ("type", "link", "point", "direction", "gap", "t_closest", "travel", "tau", "start", "stop"),
    "ballistic": ("type", "position", "velocity", "start", "stop", "gravity"),
    "link_path": ("type", "link", "times", "points", "ypr_deg"),
}


def _spline(node: Node) -> SplinePath:
    times = node.matrix("times", None)
    pts = node.matrix("points", 3)
    ypr = node.matrix("ypr_deg", 3, required=False)
    if len(times) < 2 or np.any(np.diff(times) <= 0):
        raise node.err("needs >= 2 strictly increasing times", "times")
    if len(pts) != len(times):
        raise node.err(f"needs one point per time ({len(times)}), got {len(pts)}", "points")
    if ypr is not None and len(ypr) != len(times):
        raise node.err(f"needs one row per time ({len(times)}), got {len(ypr)}", "ypr_deg")
    return SplinePath(times, pts, ypr)


def _motion(node: Node, duration: float):
    kind = node.string("type", required=True, choices=tuple(_MOTION_KEYS))
    node.mapping(_MOTION_KEYS[kind])
    start, stop = node.number("start", 0.0), node.number("stop", np.inf)
    if kind == "pendulum":
        m = Pendulum(pivot=node.vector("pivot", required=True), length=node.number("length", 1.0, positive=True),
                     angle0=tuple(node.vector("angle0", 2, default=(0.15, 0.0))),
                     rate0=tuple(node.vector("rate0", 2, default=(0.0, 0.1))), dt=node.number("dt", 5e-4, positive=True),
                     start=start, stop=stop)
        if any(abs(a) >= np.pi / 2 for a in m.angle0):
            raise node.err(f"angles must be within +-90 deg, got {m.angle0}", "angle0")
        return m
    if kind == "spline":
        return _spline(node)
    if kind == "linear":
        jt = node.number("jump_time", None)
        jump = node.vector("jump", default=None)
        if (jt is None) != (jump is None):
            raise node.err("jump_time and jump go together", "jump")
        return Linear(node.vector("position", required=True), node.vector("velocity", required=True),
                      node.number("start", 0.0), node.number("stop", duration), jt, jump)
    if kind == "static":
        return Static(node.vector("position", required=True), start, stop)
    if kind == "ballistic":
        return Ballistic(node.vector("position", required=True), node.vector("velocity", required=True),
                         node.number("start", 0.0), node.number("stop", duration), node.number("gravity", GRAVITY, lo=0))
    if kind == "link_path":
        path = _spline(node)
        return {"type": "link_path", "link": node.string("link", required=True), "path": path, "where": node.err("")}
    d = node.vector("direction", default=(0, 1, 0))
    if np.linalg.norm(d) < 1e-9:
        raise node.err("must be non-zero", "direction")
    return {"type": "approach", "link": node.string("link", required=True), "point": node.vector("point", default=(0, 0, 0)),
            "direction": d / np.linalg.norm(d), "gap": node.number("gap", 0.02, positive=True),
            "t_closest": node.number("t_closest", required=True), "travel": node.number("travel", 0.6, positive=True),
            "tau": node.number("tau", 1.0, positive=True), "start": start, "stop": stop, "where": node.err("")}


def _objects(node: Node, duration: float) -> list:
    if node.data is None:
        return []
    if not isinstance(node.data, list):
        raise node.err("expected a list of objects")
    out = []
    for i in range(len(node.data)):
        o = node.item(i)
        o.mapping(("name", "shape", "motion", "meta"))
        name = o.string("name", f"object_{i}")
        meta = o.data.get("meta") or {}
        if not isinstance(meta, dict):
            raise o.err("expected a mapping", "meta")
        out.append(SimObject(name, _shape(o.child("shape")), _motion(o.child("motion"), duration), dict(meta)))
    names = [ob.name for ob in out]
    if len(set(names)) != len(names):
        raise node.err(f"object names must be unique, got {names}")
    return out


def _expand_sweep(node: Node) -> list:
    """Generated objects for the speed sweep.

    ``entry``: for every speed v (m/s) and repeat, a sphere of ``radius`` appears (its entry
    frame) at height ``height`` and crosses a chord of length ``chord`` centred on ``center``
    (x, y) at constant velocity v, then disappears; the chord direction turns from
    ``heading_deg - spread_deg`` to ``heading_deg + spread_deg`` (from +x) over the repeats. ``jump``: a sphere moves at ``base_speed`` for ``settle`` s (so
    the tracker knows its velocity), then its velocity jumps by ``dv`` along the motion and
    keeps going for ``after`` s; the motion runs along ``heading_deg`` (from +x), reversed
    on every other repeat. Objects run one after another (``gap`` s apart), entry
    objects in one half of the workspace, jump objects in the other, so they never interfere.
    Each object's ``meta`` records ``entry_speed`` or ``jump`` (m/s) and its window.
    """
    node.mapping(("entry", "jump"))
    objs = []
    e = node.child("entry")
    if e.data is not None:
        e.mapping(("speeds", "repeats", "radius", "height", "chord", "center", "gap", "start", "spread_deg",
                   "heading_deg"))
        speeds = e.matrix("speeds", None)
        if np.any(speeds <= 0):
            raise e.err("speeds must be > 0", "speeds")
        reps = int(e.number("repeats", 3, lo=1))
        r = e.number("radius", 0.06, positive=True)
        h = e.number("height", 1.35)
        chord = e.number("chord", 1.2, positive=True)
        center = e.vector("center", 2, default=(0.0, 0.55))
        gap, t = e.number("gap", 0.3, lo=0), e.number("start", 0.3, lo=0)
        spread = e.number("spread_deg", 30.0, lo=0, hi=90)
        heading = e.number("heading_deg", 0.0)
        for rep in range(reps):
            for v in speeds:
                ang = np.deg2rad(heading + (spread * (2.0 * rep / (reps - 1) - 1.0) if reps > 1 else 0.0))
                u = np.array([np.cos(ang), np.sin(ang), 0.0])
                p0 = np.array([center[0], center[1], h]) - 0.5 * chord * u
                dur = chord / v
                name = f"entry_{v:g}ms_{rep}"
                objs.append(SimObject(name, ObjectShape("sphere", radius=r), Linear(p0, v * u, t, t + dur),
                                      {"sweep": "entry", "entry_speed": float(v), "window": [t, t + dur]}))
                t += dur + gap
    j = node.child("jump")
    if j.data is not None:
        j.mapping(("jumps", "repeats", "radius", "height", "base_speed", "settle", "after", "center", "gap", "start",
                   "heading_deg"))
        jumps = j.matrix("jumps", None)
        if np.any(jumps <= 0):
            raise j.err("jumps must be > 0", "jumps")
        reps = int(j.number("repeats", 3, lo=1))
        r = j.number("radius", 0.06, positive=True)
        h = j.number("height", 1.35)
        vb = j.number("base_speed", 0.5, positive=True)
        settle, after = j.number("settle", 1.0, positive=True), j.number("after", 0.3, positive=True)
        center = j.vector("center", 2, default=(0.0, -0.55))
        gap, t = j.number("gap", 0.3, lo=0), j.number("start", 0.3, lo=0)
        hj = np.deg2rad(j.number("heading_deg", 0.0))
        for rep in range(reps):
            for dv in jumps:
                sgn = 1.0 if rep % 2 == 0 else -1.0
                u = sgn * np.array([np.cos(hj), np.sin(hj), 0.0])
                # start so that the object is centred at the jump + half the post-jump path
                tot = vb * settle + (vb + dv) * after
                p0 = np.array([center[0], center[1], h]) - 0.5 * tot * u
                name = f"jump_{dv:g}ms_{rep}"
                objs.append(SimObject(name, ObjectShape("sphere", radius=r),
                                      Linear(p0, vb * u, t, t + settle + after, t + settle, dv * u),
                                      {"sweep": "jump", "jump": float(dv), "base_speed": vb, "jump_time": t + settle,
                                       "window": [t, t + settle + after]}))
                t += settle + after + gap
    return objs


# --------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------

_TOP = ("name", "description", "duration", "fps", "robot", "render_robot", "cameras", "noise", "room", "workspace",
        "capacity", "trajectory", "objects", "sweep")
RENDER_GEOMETRY = ("visual", "collision")


def _render_robot(node: Node) -> dict | None:
    """``render_robot: {urdf: PATH or [PATH, ...], geometry: visual}`` -> a spec resolved by
    :func:`jaxtrack.sim.visual.load_render_robot` (the first existing URDF is drawn)."""
    if node.data is None:
        return None
    node.mapping(("urdf", "geometry"))
    urdf = node.data.get("urdf")
    cands = [urdf] if isinstance(urdf, str) else urdf
    if not isinstance(cands, list) or not cands or not all(isinstance(c, str) for c in cands):
        raise node.err(f"expected a URDF path or a list of them, got {urdf!r}", "urdf")
    return {"urdf": tuple(cands), "geometry": node.string("geometry", "visual", choices=RENDER_GEOMETRY),
            "where": node.err("").args[0]}
DEFAULT_CAPACITY = {"sphere": 4, "box": 4, "capsule": 2, "cylinder": 2}


def parse_scenario(data: dict, where: str = "", name: str | None = None) -> Scenario:
    """Validate a scenario mapping (the parsed YAML); errors start with ``where`` and name
    the key path. ``approach`` motions stay unresolved until :func:`jaxtrack.sim.simulate`
    (they need the robot)."""
    root = Node(data, "", where)
    root.mapping(_TOP)
    duration = root.number("duration", 20.0, positive=True)
    fps = root.number("fps", 45.0, positive=True)
    robot = data.get("robot", "robolink_rl_dp5") if isinstance(data, dict) else None
    if robot is not None and not isinstance(robot, str):
        raise root.err(f"expected a robot name, a URDF path or null, got {robot!r}", "robot")
    cams = _cameras(root.child("cameras"), fps)
    render_robot = _render_robot(root.child("render_robot"))
    if render_robot is not None and robot is None:
        raise root.err("needs a robot (the tracker's model) to pose the drawn one", "render_robot")
    try:
        noise = noise_from_dict(data.get("noise"), "noise")
    except ValueError as e:
        raise ScenarioError(f"{where}{e}") from None
    pn, po, pnames = _room(root.child("room"))
    ws = root.child("workspace")
    ws.mapping(("min", "max"))
    wmin, wmax = ws.vector("min", default=(-2, -2, 0.02)), ws.vector("max", default=(2, 2, 2))
    if np.any(wmin >= wmax):
        raise ws.err("min must be below max on every axis", "min")
    capn = root.child("capacity")
    capn.mapping(KINDS)
    capacity = {k: int(capn.number(k, DEFAULT_CAPACITY[k], lo=0)) for k in KINDS}
    traj = _trajectory(root.child("trajectory"))
    objects = _objects(root.child("objects"), duration)
    objects += _expand_sweep(root.child("sweep")) if root.data.get("sweep") is not None else []
    return Scenario(
        name=root.string("name", name or "scenario"), description=root.string("description", ""), duration=duration,
        fps=fps, robot=robot, cameras=cams, noise=noise, plane_normal=pn, plane_offset=po, plane_names=pnames,
        workspace_min=wmin, workspace_max=wmax, capacity=capacity, trajectory=traj, objects=objects,
        render_robot=render_robot,
    )


def scenario_path(name_or_path: Union[str, os.PathLike]) -> Path:
    """``paper`` -> ``configs/scenarios/paper.yaml``; or an existing path."""
    p = Path(name_or_path)
    for cand in (SCENARIO_DIR / f"{p}.yaml", SCENARIO_DIR / p):
        if cand.is_file():
            return cand
    if p.is_file():
        return p
    raise ScenarioError(f"scenario {str(name_or_path)!r} not found (known: {list_scenarios()}; or give a YAML path)")


def list_scenarios() -> list:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def _merge(base: dict, over: dict) -> dict:
    """``over`` on top of ``base``: mappings merge key by key, everything else is replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_yaml(path: Path, chain: tuple = ()) -> dict:
    """The file's mapping with its ``base:`` chain applied (``base: NAME`` is a scenario name
    or a path relative to the file); the base's ``name`` is not inherited."""
    if path.resolve() in chain:
        raise ScenarioError(f"{path}: base: cycle {' -> '.join(str(p) for p in chain + (path.resolve(),))}")
    from ..config import read_yaml

    data = read_yaml(path, ScenarioError)
    if not isinstance(data, dict):
        raise ScenarioError(f"{path}: the top level must be a mapping")
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str):
        raise ScenarioError(f"{path}: base: expected a scenario name or a YAML path, got {base!r}")
    rel = path.parent / base
    try:
        bpath = rel if rel.is_file() else scenario_path(base)
    except ScenarioError as e:
        raise ScenarioError(f"{path}: base: {e}") from None
    parent = _read_yaml(bpath, chain + (path.resolve(),))
    parent.pop("name", None)
    return _merge(parent, data)


def _image_size(size, path) -> tuple[int, int]:
    """``(width, height)`` as two positive ints, else a ScenarioError naming ``path``."""
    try:
        vals = () if isinstance(size, (str, bytes)) else tuple(size)
        ok = (len(vals) == 2 and not any(isinstance(v, (bool, np.bool_)) for v in vals)
              and all(float(v) == int(v) > 0 for v in vals))
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        shown = " ".join(repr(size).split())[:80]
        raise ScenarioError(f"{path}: image_size must be (width, height), two positive integers, got {shown}")
    return int(vals[0]), int(vals[1])


def load_scenario(name_or_path: Union[str, os.PathLike, Scenario], image_size: tuple | None = None) -> Scenario:
    """Load and validate a scenario by name (see :func:`list_scenarios`) or YAML path.

    A file may start from another with ``base: NAME`` (a scenario name or a path relative to
    the file): its keys go on top of the base's, mappings merging key by key (lists replace).

    ``image_size=(width, height)`` renders the rig's cameras at that size instead of the
    file's, their fields of view kept (a quick look at a quarter of the pixels, say); size
    the tracker to the recording (``Tracker.from_config(..., image_width=, image_height=)``).
    """
    if isinstance(name_or_path, Scenario):
        if image_size is not None:
            raise ScenarioError("load_scenario: image_size applies to a scenario name or file, not to a parsed Scenario")
        return name_or_path
    path = scenario_path(name_or_path)
    data = _read_yaml(path)
    if image_size is not None:
        w, h = _image_size(image_size, path)
        if isinstance(data.get("cameras"), dict):   # anything else: parse_scenario says what is wrong
            data["cameras"] = dict(data["cameras"], width=w, height=h)
    sc = parse_scenario(data, where=f"{path}: ", name=path.stem)
    sc.source = str(path)
    return sc
