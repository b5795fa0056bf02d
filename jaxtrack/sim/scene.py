"""Simulated objects: shapes and motions, sampled on the host (numpy) at the frame times.

A motion answers ``sample(t (T,)) -> MotionSample`` (centre (T,3), velocity (T,3),
rotation (T,3,3) body-to-base, active (T,) bool). An object is active (rendered) only
while its motion says so; the renderer gets the active objects packed into fixed-capacity
per-kind slots (:func:`object_shapes`), so every frame has the same array shapes.

Motions:
* :class:`Pendulum` - a true spherical pendulum: ``r'' = g - lambda r`` with the
  constraint force ``lambda = (|r'|^2 + g . r) / |r|^2`` that keeps ``|r| = L``,
  integrated with classical RK4 at a fine step (``dt``, default 0.5 ms) and sampled at the
  frame times (every frame time is a grid point).
* :class:`SplinePath` - a C2 cubic spline through timed waypoints (with yaw/pitch/roll).
* :class:`Linear` - constant velocity between ``start`` and ``stop``, optionally with an
  instantaneous velocity jump at ``jump_time``.
* :class:`Approach` - comes in along a direction to a target point and leaves again,
  ``c(t) = target + n * (s + travel * (1 - exp(-((t - t_closest) / tau)^2)))``.
* :class:`Ballistic` - free flight under gravity (thrown objects).
* :class:`LinkPath` - a spline in a robot link's frame, carried by the moving link (an object
  touching or sliding along the arm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from ..types import Shapes
from .render import OBJECT_ID_BASE

__all__ = [
    "GRAVITY",
    "MotionSample",
    "Pendulum",
    "SplinePath",
    "Linear",
    "Approach",
    "Ballistic",
    "LinkPath",
    "Static",
    "ObjectShape",
    "SimObject",
    "object_shapes",
    "surface_points",
]

GRAVITY = 9.81


@dataclass
class MotionSample:
    center: np.ndarray  # (T,3)
    velocity: np.ndarray  # (T,3)
    rotation: np.ndarray  # (T,3,3)
    active: np.ndarray  # (T,) bool


def _identity_rot(n):
    return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()


def _window(t, start, stop):
    return (t >= start - 1e-9) & (t <= stop + 1e-9)


@dataclass
class Static:
    position: np.ndarray
    start: float = 0.0
    stop: float = np.inf

    def sample(self, t):
        n = len(t)
        return MotionSample(np.tile(self.position, (n, 1)), np.zeros((n, 3)), _identity_rot(n), _window(t, self.start, self.stop))


@dataclass
class Pendulum:
    """Spherical pendulum hanging from ``pivot`` with length ``length`` (pivot to the bob's
    centre). Initial state: small angles ``angle0 = (ax, ay)`` (rad) of the string from the
    vertical towards +x and +y, and their rates ``rate0`` (rad/s)."""

    pivot: np.ndarray
    length: float = 1.0
    angle0: tuple = (0.15, 0.0)
    rate0: tuple = (0.0, 0.1)
    dt: float = 5e-4
    gravity: float = GRAVITY
    start: float = 0.0
    stop: float = np.inf

    def initial_state(self):
        ax, ay = self.angle0
        wx, wy = self.rate0
        x, y = self.length * np.sin(ax), self.length * np.sin(ay)
        vx, vy = self.length * np.cos(ax) * wx, self.length * np.cos(ay) * wy
        z = -np.sqrt(self.length**2 - x * x - y * y)
        vz = -(x * vx + y * vy) / z  # tangent to the sphere
        return np.array([x, y, z, vx, vy, vz])

    def _rhs(self, s):
        """d/dt (r, v) for plain-float state tuples (fast in a Python loop)."""
        x, y, z, vx, vy, vz = s
        g = self.gravity
        lam = (vx * vx + vy * vy + vz * vz - g * z) / (x * x + y * y + z * z)
        return (vx, vy, vz, -lam * x, -lam * y, -g - lam * z)

    def integrate(self, t_end: float, stride_dt: float):
        """States (K,6) at times k * stride_dt, k = 0..K-1, integrating with classical RK4 at
        a step that divides stride_dt (<= self.dt)."""
        sub = max(1, int(np.ceil(stride_dt / self.dt - 1e-9)))
        h = stride_dt / sub
        k_total = int(np.floor(t_end / stride_dt + 1e-9)) + 1
        out = np.empty((k_total, 6))
        s = tuple(float(v) for v in self.initial_state())
        out[0] = s
        f = self._rhs
        for k in range(1, k_total):
            for _ in range(sub):
                k1 = f(s)
                k2 = f(tuple(a + 0.5 * h * b for a, b in zip(s, k1)))
                k3 = f(tuple(a + 0.5 * h * b for a, b in zip(s, k2)))
                k4 = f(tuple(a + h * b for a, b in zip(s, k3)))
                s = tuple(a + (h / 6.0) * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            out[k] = s
        return out

    def sample(self, t):
        """States at ``t``. Uniformly spaced times starting on a multiple of the spacing are
        RK4 grid points; any other times are interpolated between the fine RK4 grid (step
        ``dt``) with quintic Hermite polynomials (position, velocity and acceleration at both
        ends; error ~ dt^6, far below a nanometre at the default 0.5 ms)."""
        t = np.asarray(t, np.float64)
        n = len(t)
        if n == 0:
            return MotionSample(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, bool))
        stride = float(np.median(np.diff(t))) if n > 1 else self.dt
        t0 = float(t[0])
        k0 = int(round(t0 / stride)) if stride > 0 else 0
        uniform = (stride > 0 and (n == 1 or np.allclose(np.diff(t), stride, rtol=1e-6, atol=1e-9))
                   and abs(k0 * stride - t0) <= 1e-9 and t0 >= 0)
        if uniform:
            states = self.integrate(t0 + stride * (n - 1) + 1e-12, stride)
            s = states[k0:k0 + n]
        else:
            s = self._interpolate(t)
        return MotionSample(self.pivot[None] + s[:, :3], s[:, 3:], _identity_rot(n), _window(t, self.start, self.stop))

    def _interpolate(self, t):
        if np.any(t < 0):
            raise ValueError("Pendulum.sample: times must be >= 0")
        h = self.dt
        grid = self.integrate(float(np.max(t)) + 2 * h, h)  # (K,6) at k * h
        acc = np.array([self._rhs(tuple(g))[3:] for g in grid])  # (K,3)
        k = np.minimum(np.floor(t / h).astype(np.int64), len(grid) - 2)
        u = (t - k * h) / h
        p0, p1, v0, v1, a0, a1 = grid[k, :3], grid[k + 1, :3], grid[k, 3:] * h, grid[k + 1, 3:] * h, acc[k] * h * h, \
            acc[k + 1] * h * h
        u = u[:, None]
        u2, u3, u4, u5 = u * u, u ** 3, u ** 4, u ** 5
        # quintic Hermite basis on [0, 1] and its derivative
        h0, h1, h2 = 1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5, 0.5 * (u2 - 3 * u3 + 3 * u4 - u5)
        h3, h4, h5 = 0.5 * (u3 - 2 * u4 + u5), -4 * u3 + 7 * u4 - 3 * u5, 10 * u3 - 15 * u4 + 6 * u5
        d0, d1, d2 = -30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4, 0.5 * (2 * u - 9 * u2 + 12 * u3 - 5 * u4)
        d3, d4, d5 = 0.5 * (3 * u2 - 8 * u3 + 5 * u4), -12 * u2 + 28 * u3 - 15 * u4, 30 * u2 - 60 * u3 + 30 * u4
        pos = h0 * p0 + h1 * v0 + h2 * a0 + h3 * a1 + h4 * v1 + h5 * p1
        vel = (d0 * p0 + d1 * v0 + d2 * a0 + d3 * a1 + d4 * v1 + d5 * p1) / h
        return np.concatenate([pos, vel], axis=1)

    @property
    def small_angle_frequency(self) -> float:
        return float(np.sqrt(self.gravity / self.length) / (2 * np.pi))


def _rotations(ypr_deg):
    """(T,3) yaw, pitch, roll in degrees -> (T,3,3) = Rz(yaw) Ry(pitch) Rx(roll)."""
    return Rotation.from_euler("ZYX", ypr_deg, degrees=True).as_matrix()


@dataclass
class SplinePath:
    """C2 cubic spline through ``points (K,3)`` at ``times (K,)``; orientation from
    ``ypr_deg (K,3)`` (yaw, pitch, roll, splined too). Natural boundary conditions: the
    object keeps moving at the ends (it enters and leaves, it is not placed)."""

    times: np.ndarray
    points: np.ndarray
    ypr_deg: np.ndarray | None = None

    def __post_init__(self):
        self._pos = CubicSpline(self.times, self.points, bc_type="natural")
        self._ang = None if self.ypr_deg is None else CubicSpline(self.times, self.ypr_deg, bc_type="natural")

    def sample(self, t):
        t = np.asarray(t, np.float64)
        active = _window(t, self.times[0], self.times[-1])
        tc = np.clip(t, self.times[0], self.times[-1])
        rot = _identity_rot(len(t)) if self._ang is None else _rotations(self._ang(tc))
        return MotionSample(self._pos(tc), self._pos(tc, 1), rot, active)


@dataclass
class Linear:
    """Constant velocity from ``start`` (at ``position``) to ``stop``; at ``jump_time`` the
    velocity changes instantly by ``jump`` (3,) (position stays continuous)."""

    position: np.ndarray
    velocity: np.ndarray
    start: float
    stop: float
    jump_time: float | None = None
    jump: np.ndarray | None = None

    def sample(self, t):
        t = np.asarray(t, np.float64)
        dt = (t - self.start)[:, None]
        c = self.position[None] + dt * self.velocity[None]
        v = np.tile(self.velocity, (len(t), 1)).astype(np.float64)
        if self.jump_time is not None:
            after = (t >= self.jump_time)[:, None]
            c = c + np.where(after, (t - self.jump_time)[:, None] * self.jump[None], 0.0)
            v = v + np.where(after, self.jump[None], 0.0)
        return MotionSample(c, v, _identity_rot(len(t)), _window(t, self.start, self.stop))


@dataclass
class Ballistic:
    """Free flight under gravity (-z, ``gravity`` m/s^2) from ``position`` with ``velocity``
    at ``start`` until ``stop`` (a thrown ball)."""

    position: np.ndarray
    velocity: np.ndarray
    start: float
    stop: float
    gravity: float = GRAVITY

    def sample(self, t):
        t = np.asarray(t, np.float64)
        dt = (t - self.start)[:, None]
        g = np.array([0.0, 0.0, -self.gravity])
        c = self.position[None] + dt * self.velocity[None] + 0.5 * dt * dt * g[None]
        v = self.velocity[None] + dt * g[None]
        return MotionSample(c, v, _identity_rot(len(t)), _window(t, self.start, self.stop))


@dataclass
class LinkPath:
    """A path given in a robot link's frame (a :class:`SplinePath` of the object's centre and
    orientation relative to the link), carried along as the link moves: the object rides,
    touches or slides along the arm. ``pose(t) -> (T (n,4,4), dT/dt (n,4,4))`` is the link's
    base-frame pose and its time derivative (forward kinematics of the scenario's joint
    trajectory and its jvp)."""

    local: SplinePath
    pose: object
    link: str = ""

    def sample(self, t):
        t = np.asarray(t, np.float64)
        loc = self.local.sample(t)
        T, dT = self.pose(t)
        R, o, dR, do = T[:, :3, :3], T[:, :3, 3], dT[:, :3, :3], dT[:, :3, 3]
        c = np.einsum("tij,tj->ti", R, loc.center) + o
        v = np.einsum("tij,tj->ti", dR, loc.center) + np.einsum("tij,tj->ti", R, loc.velocity) + do
        return MotionSample(c, v, R @ loc.rotation, loc.active)


@dataclass
class Approach:
    """Moves along unit ``direction`` to ``target + direction * standoff`` at ``t_closest``
    and back out; ``travel`` extra metres away at the far ends, time scale ``tau``."""

    target: np.ndarray
    direction: np.ndarray
    standoff: float
    t_closest: float
    travel: float = 0.6
    tau: float = 1.0
    start: float = 0.0
    stop: float = np.inf

    def sample(self, t):
        t = np.asarray(t, np.float64)
        x = (t - self.t_closest) / self.tau
        w = 1.0 - np.exp(-x * x)
        dw = 2.0 * x / self.tau * np.exp(-x * x)
        n = self.direction / np.linalg.norm(self.direction)
        c = self.target[None] + n[None] * (self.standoff + self.travel * w)[:, None]
        v = n[None] * (self.travel * dw)[:, None]
        return MotionSample(c, v, _identity_rot(len(t)), _window(t, self.start, self.stop))


# --------------------------------------------------------------------------------------
# Shapes of objects
# --------------------------------------------------------------------------------------

KINDS = ("sphere", "box", "capsule", "cylinder")


@dataclass
class ObjectShape:
    """``kind`` sphere (radius), box (size = full edge lengths (3,) along the body axes),
    capsule / cylinder (radius, length along the body z axis)."""

    kind: str
    radius: float = 0.0
    size: tuple = (0.0, 0.0, 0.0)
    length: float = 0.0

    @property
    def bounding_radius(self) -> float:
        if self.kind == "sphere":
            return self.radius
        if self.kind == "box":
            return 0.5 * float(np.linalg.norm(self.size))
        if self.kind == "capsule":
            return 0.5 * self.length + self.radius
        return float(np.hypot(0.5 * self.length, self.radius))


@dataclass
class SimObject:
    name: str
    shape: ObjectShape
    motion: object
    meta: dict = field(default_factory=dict)


def surface_points(shape: ObjectShape, center: np.ndarray, rotation: np.ndarray, n: int = 12) -> np.ndarray:
    """Points on the object's surface (T, P, 3) for clearance checks (a grid per face /
    latitude-longitude rings; dense enough for a gap of a few millimetres at these sizes)."""
    if shape.kind == "sphere":
        th, ph = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False))
        local = shape.radius * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    elif shape.kind == "box":
        h = 0.5 * np.asarray(shape.size)
        g = np.linspace(-1, 1, n)
        pts = []
        for ax in range(3):
            a, b = [k for k in range(3) if k != ax]
            u, v = np.meshgrid(g, g)
            for sgn in (-1, 1):
                p = np.zeros((u.size, 3))
                p[:, ax] = sgn
                p[:, a], p[:, b] = u.ravel(), v.ravel()
                pts.append(p * h)
        local = np.concatenate(pts)
    else:
        ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
        zs = np.linspace(-0.5 * shape.length, 0.5 * shape.length, n)
        ring = np.stack([shape.radius * np.cos(ph), shape.radius * np.sin(ph)], -1)
        side = np.concatenate([np.column_stack([ring, np.full(len(ph), z)]) for z in zs])
        if shape.kind == "capsule":
            th, ph2 = np.meshgrid(np.linspace(0, np.pi / 2, n // 2 + 1), ph)
            cap = shape.radius * np.stack([np.sin(th) * np.cos(ph2), np.sin(th) * np.sin(ph2), np.cos(th)], -1).reshape(-1, 3)
            ends = [cap + [0, 0, 0.5 * shape.length], cap * [1, 1, -1] - [0, 0, 0.5 * shape.length]]
        else:
            rr = np.linspace(0, shape.radius, n // 2 + 1)
            disc = np.concatenate([np.column_stack([r * np.cos(ph), r * np.sin(ph)]) for r in rr])
            ends = [np.column_stack([disc, np.full(len(disc), z)]) for z in (-0.5 * shape.length, 0.5 * shape.length)]
        local = np.concatenate([side] + ends)
    return np.einsum("tij,pj->tpi", rotation, local) + center[:, None, :]


def object_shapes(objects: list, samples: list, capacity: dict, times: np.ndarray | None = None) -> Shapes:
    """Pack the active objects of every frame into fixed per-kind slots: a Shapes whose
    arrays have a leading T axis (sphere (T,S,3) ...), ids ``OBJECT_ID_BASE + index``,
    empty slots id -1. Hull slots: 0 (objects have no hulls). Raises naming the kind and
    the time when more objects of a kind are active than its capacity."""
    t_len = len(samples[0].active) if samples else 0
    cap = {k: int(capacity.get(k, 0)) for k in KINDS}
    arr = {
        "sphere_center": np.zeros((t_len, cap["sphere"], 3)), "sphere_radius": np.zeros((t_len, cap["sphere"])),
        "box_center": np.zeros((t_len, cap["box"], 3)), "box_rotation": np.tile(np.eye(3), (t_len, cap["box"], 1, 1)),
        "box_half": np.zeros((t_len, cap["box"], 3)),
    }
    for k in ("capsule", "cylinder"):
        arr[f"{k}_a"] = np.zeros((t_len, cap[k], 3))
        arr[f"{k}_b"] = np.zeros((t_len, cap[k], 3))
        arr[f"{k}_radius"] = np.zeros((t_len, cap[k]))
    ids = {k: np.full((t_len, cap[k]), -1, np.int32) for k in KINDS}
    used = {k: np.zeros(t_len, np.int64) for k in KINDS}
    for i, (obj, smp) in enumerate(zip(objects, samples)):
        k = obj.shape.kind
        act = smp.active
        slot = used[k].copy()
        over = act & (slot >= cap[k])
        if np.any(over):
            when = f" (t = {times[np.argmax(over)]:.3f} s)" if times is not None else ""
            raise ValueError(f"more than capacity.{k} = {cap[k]} {k} objects are active at once{when}; raise capacity.{k}")
        rows = np.nonzero(act)[0]
        cols = slot[rows]
        used[k] += act
        ids[k][rows, cols] = OBJECT_ID_BASE + i
        c, r = smp.center[rows], smp.rotation[rows]
        if k == "sphere":
            arr["sphere_center"][rows, cols] = c
            arr["sphere_radius"][rows, cols] = obj.shape.radius
        elif k == "box":
            arr["box_center"][rows, cols] = c
            arr["box_rotation"][rows, cols] = r
            arr["box_half"][rows, cols] = 0.5 * np.asarray(obj.shape.size)
        else:
            half = 0.5 * obj.shape.length * r[:, :, 2]
            arr[f"{k}_a"][rows, cols] = c - half
            arr[f"{k}_b"][rows, cols] = c + half
            arr[f"{k}_radius"][rows, cols] = obj.shape.radius
    f32 = {k: v.astype(np.float32) for k, v in arr.items()}
    return Shapes(
        f32["sphere_center"], f32["sphere_radius"], ids["sphere"],
        f32["capsule_a"], f32["capsule_b"], f32["capsule_radius"], ids["capsule"],
        f32["cylinder_a"], f32["cylinder_b"], f32["cylinder_radius"], ids["cylinder"],
        f32["box_center"], f32["box_rotation"], f32["box_half"], ids["box"],
        np.zeros((t_len, 0, 1, 3), np.float32), np.zeros((t_len, 0, 1), np.float32), np.zeros((t_len, 0), np.int32),
    )
