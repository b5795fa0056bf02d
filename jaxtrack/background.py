"""Static scenery removal: a frozen background occupancy model and support planes.

A stage of the fused step between the self-filter and the clustering. Two parts, each
optional, held in one ``Background`` (``Config.background``) and saved as one ``.npz``:

* **Occupancy model.** Over a learning window (the first seconds of a recording, or a
  separate recording of the empty scene) every voxel of a grid counts the frames in which
  at least one point fell in it. Learning sees the points *after* the cuts and the
  self-filter, so the robot's own points are never learned, wherever it moves. In the step
  a point is background when its voxel was occupied in at least ``params.background_fraction``
  of the learning frames (and in at least one): ``count > 0 and count >= fraction * frames``
  in float32. The counts are learned once and then **frozen**: the step never updates them,
  so a person who walks in and stands still for minutes is never absorbed into the
  background; only learning again (a new ``Background``) changes it.
* **Support planes.** Up to P planes (a table, the floor, a wall) fitted once by RANSAC and
  refined by least squares on points of the learning window. A point is on plane p when
  ``|n_p . x + d_p| <= params.plane_distance`` and its projection lies inside the plane's
  fitted extent (the inliers' rectangle in the plane, padded by ``EXTENT_PAD`` m), so a plane
  does not slice through people or objects beyond the table's edge.

Shapes are fixed (the grid is a constant of the compiled step, the planes a (P, 4) table), the
thresholds ``background_fraction`` and ``plane_distance`` are traced ``Params`` fields (``jit``
and ``vmap`` over them). A ``Background`` is static configuration: a different model
recompiles the step, the same model (equal content) does not.

Host-side entry points: ``learn`` (frames -> Background), ``learn_from_recording`` (a
recording file), ``fit_planes`` (jittable RANSAC + least squares), ``save`` / ``load``, and
the ``jaxtrack track`` flags (``add_arguments`` / ``from_args``).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from .errors import UsageError

__all__ = ["Background", "LearnOptions", "remove", "frame_occupancy", "fit_planes", "learn", "learn_from_recording", "save", "load",
           "add_arguments", "from_args", "EXTENT_PAD", "FORMAT_VERSION"]

#: padding (m) of a plane's fitted extent on every side (the fit sees a subsample of points).
EXTENT_PAD = 0.05
FORMAT_VERSION = 1
_MAX_COUNT = np.iinfo(np.uint16).max


# --------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Background:
    """A learned, frozen model of the static scene (host-side numpy; hashable by content).

    Attributes:
      origin (3,), voxel_size, shape (3,): the occupancy grid (base frame, metres); voxel
        ``(i, j, k)`` is cell ``i + X*j + X*Y*k``.
      counts: (X*Y*Z,) uint16 frames in which each voxel was occupied, or None (no
        occupancy model, planes only).
      frames: number of learning frames the counts are out of.
      planes: (P, 4) float32 ``[nx, ny, nz, d]`` with unit normal (``n . x + d = 0``),
        oriented so that most off-plane points lie on the positive side (up, for a support).
      plane_axes: (P, 2, 3) orthonormal in-plane axes u, v; plane_extent: (P, 2, 2)
        ``[[u_min, u_max], [v_min, v_max]]`` of the inliers, padded by ``EXTENT_PAD``.
      plane_inliers: (P,) number of sampled learning points within the threshold of each plane.
      source: the file it was loaded from or saved to (not part of its identity).
      meta: free-form facts about the learning (recording, window, robot); not hashed.
    """

    origin: tuple
    voxel_size: float
    shape: tuple
    counts: Optional[np.ndarray] = None
    frames: int = 0
    planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    plane_axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3), np.float32))
    plane_extent: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2), np.float32))
    plane_inliers: np.ndarray = field(default_factory=lambda: np.zeros((0,), np.int64))
    source: Optional[str] = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "origin", tuple(float(v) for v in self.origin))
        set_(self, "shape", tuple(int(v) for v in self.shape))
        set_(self, "voxel_size", float(self.voxel_size))
        if len(self.origin) != 3 or len(self.shape) != 3 or min(self.shape) < 1 or not self.voxel_size > 0:
            raise UsageError(f"background grid: need 3 origin values, 3 sizes >= 1 and voxel_size > 0, "
                             f"got {self.origin}, {self.shape}, {self.voxel_size}")
        if int(np.prod(self.shape)) >= 2 ** 24:
            raise UsageError(f"background grid {self.shape}: at most 2**24 voxels (use a coarser voxel_size)")
        if self.counts is not None:
            c = np.ascontiguousarray(np.asarray(self.counts).reshape(-1), np.uint16)
            if c.size != int(np.prod(self.shape)):
                raise UsageError(f"background counts: {c.size} voxels, the grid {self.shape} has {int(np.prod(self.shape))}")
            set_(self, "counts", c)
        set_(self, "frames", int(self.frames))
        p = np.asarray(self.planes, np.float32).reshape(-1, 4)
        set_(self, "planes", p)
        set_(self, "plane_axes", np.asarray(self.plane_axes, np.float32).reshape(len(p), 2, 3))
        set_(self, "plane_extent", np.asarray(self.plane_extent, np.float32).reshape(len(p), 2, 2))
        set_(self, "plane_inliers", np.asarray(self.plane_inliers, np.int64).reshape(len(p)))
        h = hashlib.sha1()
        h.update(repr((self.origin, self.voxel_size, self.shape, self.frames)).encode())
        for a in (self.counts, self.planes, self.plane_axes, self.plane_extent):
            h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
        set_(self, "_digest", h.hexdigest())

    # identity by content, so that a Config holding it is hashable and compares by value
    def __hash__(self):
        return hash(self._digest)

    def __eq__(self, other):
        return isinstance(other, Background) and other._digest == self._digest

    def __repr__(self):
        occ = "none" if self.counts is None else f"{self.shape} x {self.voxel_size:g} m over {self.frames} frames"
        src = f", source={self.source!r}" if self.source else ""
        return f"Background(occupancy={occ}, planes={len(self.planes)}{src})"

    @property
    def num_planes(self) -> int:
        return int(len(self.planes))

    def background_voxels(self, fraction: float = 0.5) -> np.ndarray:
        """(X*Y*Z,) bool: the occupancy rule on the host (numpy), for plots and checks."""
        if self.counts is None:
            return np.zeros(int(np.prod(self.shape)), bool)
        return (self.counts > 0) & (self.counts.astype(np.float32) >= np.float32(fraction) * np.float32(self.frames))

    def support_pose(self, plane: int = 0) -> np.ndarray:
        """(4, 4) transform from the points' frame to a frame with plane ``plane`` at z = 0,
        z along its (up) normal, x along its first in-plane axis, origin at the foot of the
        old origin. Use it as camera-to-base extrinsics (composed with the old ones) when a
        recording has no TF, or to plot a table-top scene from above."""
        if not 0 <= plane < self.num_planes:
            raise UsageError(f"background has {self.num_planes} plane(s), asked for plane {plane}")
        n, d = self.planes[plane, :3].astype(np.float64), float(self.planes[plane, 3])
        u = self.plane_axes[plane, 0].astype(np.float64)
        v = np.cross(n, u)
        R = np.stack([u, v, n])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = -R @ (-d * n)
        return T.astype(np.float32)


def _geometry(config) -> tuple:
    return tuple(config.grid_origin), float(config.voxel_size), tuple(config.grid_shape)


# --------------------------------------------------------------------------------------
# In the step (jittable)
# --------------------------------------------------------------------------------------


def _cells(points, origin, voxel_size, shape):
    """Linear voxel index (N,) int32, ``X*Y*Z`` (one past the last voxel) outside the grid.

    Column by column, the index summed in float32 (exact: grids have < 2**24 voxels) and
    converted once; cheaper on XLA:CPU than three clamped integer indices, and the one-past
    index lets the lookup read a padded table instead of masking (measured 0.26 -> 0.20 ms
    min over 153k points, loaded 2-core CPU)."""
    inside, lin = None, None
    stride = 1.0
    for a in range(3):
        f = jnp.floor((points[:, a] - origin[a]) * jnp.float32(1.0 / voxel_size))
        t = (f >= 0) & (f < shape[a])
        inside = t if inside is None else inside & t
        lin = f if lin is None else lin + f * jnp.float32(stride)
        stride *= shape[a]
    return jnp.where(inside, lin, jnp.float32(stride)).astype(jnp.int32)


def frame_occupancy(points, keep, origin, voxel_size, shape):
    """(X*Y*Z,) bool: voxels holding at least one kept point this frame (jittable)."""
    size = int(np.prod(shape))
    lin = _cells(points, origin, voxel_size, shape)
    return jnp.zeros((size,), bool).at[jnp.where(keep, lin, size)].set(True, mode="drop")


def remove(background: Background, params, points, keep):
    """The stage: drop background and plane points from ``keep``.

    Args:
      background: the frozen model (static); params: ``Params.perception`` (or ``Params``):
        reads the traced ``background_fraction`` and ``plane_distance``; points (N, 3) base
        frame; keep (N,) bool, the points the self-filter kept.
    Returns:
      ``(keep (N,), on_background () int32, on_plane () int32)``: the points left for
      clustering, and how many kept points the occupancy model and the planes removed (a
      point in both counts as background).
    """
    bg = background
    params = getattr(params, "perception", params)
    n = points.shape[0]
    on_bg = jnp.zeros((n,), bool)
    if bg.counts is not None:
        table = jnp.asarray(np.append(bg.counts, np.uint16(0)))  # + a never-occupied cell for points outside
        c = table[_cells(points, bg.origin, bg.voxel_size, bg.shape)].astype(jnp.float32)
        thr = jnp.asarray(params.background_fraction, jnp.float32) * jnp.float32(bg.frames)
        on_bg = keep & (c > 0) & (c >= thr)
    rest = keep & ~on_bg
    on_pl = jnp.zeros((n,), bool)
    if bg.num_planes:
        tol = jnp.asarray(params.plane_distance, jnp.float32)
        for p in range(bg.num_planes):  # P is small and static: one fused pass per plane
            nx, ny, nz, d = (float(v) for v in bg.planes[p])
            dist = points[:, 0] * nx + points[:, 1] * ny + points[:, 2] * nz + d
            hit = jnp.abs(dist) <= tol
            for a in range(2):
                ax = bg.plane_axes[p, a]
                lo, hi = (float(v) for v in bg.plane_extent[p, a])
                s = points[:, 0] * float(ax[0]) + points[:, 1] * float(ax[1]) + points[:, 2] * float(ax[2])
                hit = hit & (s >= lo) & (s <= hi)
            on_pl = on_pl | hit
        on_pl = rest & on_pl
    return rest & ~on_pl, jnp.sum(on_bg, dtype=jnp.int32), jnp.sum(on_pl, dtype=jnp.int32)


# --------------------------------------------------------------------------------------
# Plane fitting (jittable)
# --------------------------------------------------------------------------------------


def _in_plane_axes(n):
    """Two unit vectors completing the unit normal ``n`` to a right-handed basis."""
    e = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    u = jnp.cross(n, e)
    u = u / jnp.linalg.norm(u)
    return u, jnp.cross(n, u)


def _lsq_plane(points, w):
    """Least-squares plane (unit normal, d) of the points weighted by ``w`` (total least squares:
    the normal is the covariance's eigenvector of the smallest eigenvalue)."""
    wsum = jnp.maximum(jnp.sum(w), 1.0)
    c = jnp.sum(points * w[:, None], axis=0) / wsum
    r = (points - c) * jnp.sqrt(w)[:, None]
    _, vec = jnp.linalg.eigh(r.T @ r)
    n = vec[:, 0]
    return n, -n @ c


def fit_planes(points, valid, threshold, key, *, num_planes: int = 1, hypotheses: int = 512, refine: int = 3,
               min_fraction: float = 0.05):
    """Sequential RANSAC: up to ``num_planes`` planes, largest first, each refined by least
    squares on its inliers. Jittable (fixed shapes; ``threshold`` traced).

    Each round draws ``hypotheses`` triples of valid points not yet explained by an earlier
    plane, keeps the plane through the triple with the most points within ``threshold``,
    then ``refine`` times refits it by least squares to its inliers. A plane with fewer
    inliers than ``min_fraction`` of the valid points is not accepted.

    Args:
      points (S, 3), valid (S,) bool: a sample of points (e.g. ``learn``'s pooled sample).
    Returns:
      ``(planes (P, 4), axes (P, 2, 3), extent (P, 2, 2), inliers (P,) int32, accepted (P,) bool)``;
      see ``Background`` for the conventions.
    """
    points = jnp.asarray(points, jnp.float32)
    valid = jnp.asarray(valid, bool)
    thr = jnp.asarray(threshold, jnp.float32)
    s = points.shape[0]
    n_valid = jnp.sum(valid)
    free = valid
    out = []
    for k in jax.random.split(key, num_planes):
        p = free / jnp.maximum(jnp.sum(free), 1)
        idx = jax.random.choice(k, s, (hypotheses, 3), p=jnp.where(jnp.sum(free) > 0, p, 1.0 / s))
        a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
        nrm = jnp.cross(b - a, c - a)
        ln = jnp.linalg.norm(nrm, axis=-1)
        nrm = nrm / jnp.maximum(ln, 1e-12)[:, None]
        d = -jnp.sum(nrm * a, axis=-1)
        score = jnp.sum((jnp.abs(points @ nrm.T + d) <= thr) & free[:, None], axis=0)
        score = jnp.where(ln > 1e-9, score, -1)
        best = jnp.argmax(score)
        n, d0 = nrm[best], d[best]
        for _ in range(refine):
            inl = (jnp.abs(points @ n + d0) <= thr) & free
            n, d0 = _lsq_plane(points, inl.astype(jnp.float32))
        dist = points @ n + d0
        inl = (jnp.abs(dist) <= thr) & free
        # up: the side holding more of the other valid points
        above = jnp.sum(valid & (dist > thr))
        below = jnp.sum(valid & (dist < -thr))
        sign = jnp.where(below > above, -1.0, 1.0)
        n, d0 = n * sign, d0 * sign
        u, v = _in_plane_axes(n)
        ext = []
        for ax in (u, v):
            t = points @ ax
            ext.append(jnp.stack([jnp.min(jnp.where(inl, t, jnp.inf)) - EXTENT_PAD,
                                  jnp.max(jnp.where(inl, t, -jnp.inf)) + EXTENT_PAD]))
        count = jnp.sum(inl, dtype=jnp.int32)
        ok = count >= jnp.maximum(3, min_fraction * n_valid)
        free = free & ~(inl & ok)
        out.append((jnp.concatenate([n, d0[None]]), jnp.stack([u, v]), jnp.stack(ext), count, ok))
    return tuple(jnp.stack(x) for x in zip(*out))


# --------------------------------------------------------------------------------------
# Learning (host loop over jitted frames)
# --------------------------------------------------------------------------------------


def _learn_fn(config, robot_given: bool, geometry, opt):
    from .pipeline import perceive

    origin, voxel, shape = geometry
    sample = opt.sample
    band = voxel if opt.robot_band is None else float(opt.robot_band)
    cfg = config.replace(background=None, point_labels=True)  # Perception.keep: the points after the self-filter

    def f(params, frame, robot, key):
        per = perceive(params, frame, config=cfg, robot=robot if robot_given else None)
        points, keep = per.points, per.keep
        if robot_given and band > 0:  # nor the halo just outside the self-filter's margin
            from .pipeline import candidate_codes
            from .robot import forward_kinematics, self_filter

            pp = params.perception
            # the step's own margin of each point
            margin = candidate_codes(pp, frame, jnp.arange(cfg.total_points, dtype=jnp.int32), cfg, full=True)[1]
            keep, _ = self_filter(robot, forward_kinematics(robot, frame.joints), points, keep,
                                  margin + band, pp.robot_scale)
        occ = frame_occupancy(points, keep, origin, voxel, shape)
        n = jnp.sum(keep)
        p = jnp.where(n > 0, keep / jnp.maximum(n, 1), 1.0 / keep.shape[0])
        idx = jax.random.choice(key, keep.shape[0], (sample,), p=p)
        return occ, points[idx], keep[idx]

    return jax.jit(f)


@dataclass(frozen=True)
class LearnOptions:
    """What ``learn`` learns and from which frames.

    Attributes:
      seconds: learn from the frames with ``stamp < first stamp + seconds`` (None = all).
      occupancy: learn the voxel counts; planes: how many support planes to fit (0 = none).
      geometry: ``(origin, voxel_size, shape)`` of the occupancy grid (None = the clustering
        grid of the config).
      sample, max_samples: kept points drawn per frame, and in all, for the plane fit.
      seed: of the point sampling and of RANSAC.
      robot_band: with a robot, points within ``robot_margin + robot_band`` of it are not
        learned either (None = one voxel), so the self-filter's halo around a robot parked
        during learning does not become background where the robot later moves away.
    """

    seconds: Optional[float] = None
    occupancy: bool = True
    planes: int = 0
    geometry: Optional[tuple] = None
    sample: int = 4096
    max_samples: int = 65536
    seed: int = 0
    robot_band: Optional[float] = None


def learn(frames: Iterable, *, config, params, robot=None, progress: bool = False, meta: Optional[dict] = None,
          **options) -> Background:
    """Learn a ``Background`` from frames of the static scene.

    Every frame goes through the step's own perception (``pipeline.perceive`` with
    ``config``, ``params`` and ``robot``, without a background); what is learned are the
    points that reach its clustering stage, after the cuts and the self-filter, so points on
    the robot are never learned (nor those within ``LearnOptions.robot_band`` of its margin).

    Args:
      frames: ``Frame``s (or ``(Frame, info)`` pairs, as ``io.iter_frames`` yields) in time
        order (stamps in seconds or int64 nanoseconds).
      options: the fields of ``LearnOptions`` (``seconds=2.0, planes=1``, ...).
      meta: facts to keep in ``Background.meta`` (e.g. the recording's name).
    Returns:
      the frozen ``Background``; raises ValueError when no frame falls in the window or no
      plane can be fitted.
    """
    opt = LearnOptions(**options)
    if not opt.occupancy and opt.planes <= 0:
        raise UsageError("learn: nothing to learn (occupancy=False and planes=0)")
    g = _geometry(config) if opt.geometry is None else opt.geometry
    geometry = (tuple(g[0]), float(g[1]), tuple(g[2]))
    counts, pool, n = _accumulate(frames, _learn_fn(config, robot is not None, geometry, opt),
                                  params, robot, opt, progress)
    kw = _fit(pool, params, opt) if opt.planes else {}
    info = {"frames": n, "seconds": opt.seconds, "robot": robot is not None, "planes_asked": opt.planes}
    info.update(meta or {})
    return Background(origin=geometry[0], voxel_size=geometry[1], shape=geometry[2],
                      counts=np.minimum(np.asarray(counts), _MAX_COUNT).astype(np.uint16) if opt.occupancy else None,
                      frames=n if opt.occupancy else 0, meta=info, **kw)


def _accumulate(frames, fn, params, robot, opt: LearnOptions, progress: bool):
    """The host loop of ``learn``: per-voxel frame counts, the pooled plane sample, frames used."""
    counts = 0
    pool = []
    key = jax.random.PRNGKey(opt.seed)
    n, t0 = 0, None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc="learning background", unit="frame")
    try:
        for fr in frames:
            fr = fr[0] if isinstance(fr, tuple) else fr
            t = np.asarray(fr.stamp)
            t = int(t) * 1e-9 if t.dtype.kind in "iu" else float(t)  # int64 ns or seconds
            t0 = t if t0 is None else t0
            if (opt.seconds is not None and t >= t0 + opt.seconds) or n >= _MAX_COUNT:
                break
            key, k = jax.random.split(key)
            occ, sp, sv = fn(params, jax.tree_util.tree_map(jnp.asarray, fr), robot, k)
            if opt.occupancy:
                counts = counts + occ.astype(jnp.int32)
            if opt.planes and len(pool) * opt.sample < opt.max_samples:
                pool.append((sp, sv))
            n += 1
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
    if n == 0:
        raise UsageError("learn: no frame in the learning window (empty recording, or --learn-background too short)")
    return counts, pool, n


def _fit(pool, params, opt: LearnOptions) -> dict:
    """Planes of the pooled sample, as ``Background`` keywords (the accepted ones only)."""
    pts = jnp.concatenate([p for p, _ in pool])
    valid = jnp.concatenate([v for _, v in pool])
    fit = jax.jit(lambda p, v, th, k: fit_planes(p, v, th, k, num_planes=opt.planes))
    pl, ax, ext, cnt, ok = jax.device_get(fit(pts, valid, params.get("plane_distance"), jax.random.PRNGKey(opt.seed + 1)))
    ok = np.asarray(ok)
    if not ok[0]:
        raise UsageError("learn: no plane found in the learning window (no flat surface holds 5 % of the points); "
                         "drop --remove-plane or raise params.plane_distance")
    return dict(planes=pl[ok], plane_axes=ax[ok], plane_extent=ext[ok], plane_inliers=cnt[ok])


def learn_from_recording(path, settings=None, robot=None, *, options: Optional[dict] = None, progress: bool = False,
                         **read_kw) -> Background:
    """``learn`` over a recording file (``.mcap`` or bag directory), read as ``jaxtrack track``
    reads it (``read_kw`` go to ``io.iter_frames``); ``settings`` as for ``track_recording``;
    ``options``: the fields of ``LearnOptions``."""
    options = options or {}
    from .io.assemble import iter_frames
    from .io.replay import _make_tracker

    it = iter_frames(path, robot if robot is not None and hasattr(robot, "joint_names") else None,
                     progress=False, **read_kw)
    try:
        tracker = _make_tracker(settings, robot, it.shape, it.max_points)
        return learn(it, config=tracker.config, params=tracker.params, robot=tracker.robot, progress=progress,
                     meta={"recording": str(path)}, **options)
    finally:
        it.close()


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------


def save(background: Background, path) -> Background:
    """Write ``background`` to ``path`` (``.npz``) atomically (temp file + rename); returns it
    with ``source`` set to the path. An existing file at ``path`` is replaced only whole."""
    path = Path(path)
    if path.suffix != ".npz":
        raise UsageError(f"background file {str(path)!r}: the name must end in .npz")
    bg = background
    arrays = dict(version=np.int32(FORMAT_VERSION), origin=np.asarray(bg.origin, np.float64),
                  voxel_size=np.float64(bg.voxel_size), shape=np.asarray(bg.shape, np.int64),
                  frames=np.int64(bg.frames), planes=bg.planes, plane_axes=bg.plane_axes,
                  plane_extent=bg.plane_extent, plane_inliers=bg.plane_inliers,
                  meta=np.asarray(json.dumps(bg.meta, default=str)))
    if bg.counts is not None:
        arrays["counts"] = bg.counts.reshape(bg.shape[::-1])  # (Z, Y, X): cell i + X*j + X*Y*k
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    object.__setattr__(bg, "source", str(path))
    return bg


def load(path) -> Background:
    """Read a ``.npz`` written by ``save``; errors name the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"background file {str(path)!r} not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:
        raise UsageError(f"background file {str(path)!r}: not a readable .npz ({type(e).__name__}: {e})") from None
    missing = [k for k in ("version", "origin", "voxel_size", "shape", "frames", "planes") if k not in data]
    if missing:
        raise UsageError(f"background file {str(path)!r}: not a jaxtrack background (missing {missing}); "
                         f"write one with `jaxtrack track ... --save-background FILE.npz`")
    if int(data["version"]) > FORMAT_VERSION:
        raise UsageError(f"background file {str(path)!r}: format version {int(data['version'])} is newer than "
                         f"this jaxtrack reads ({FORMAT_VERSION}); upgrade jaxtrack")
    p = len(data["planes"])
    try:
        bg = Background(origin=data["origin"], voxel_size=float(data["voxel_size"]), shape=data["shape"],
                        counts=data["counts"].reshape(-1) if "counts" in data else None, frames=int(data["frames"]),
                        planes=data["planes"], plane_axes=data.get("plane_axes", np.zeros((p, 2, 3))),
                        plane_extent=data.get("plane_extent", np.zeros((p, 2, 2))),
                        plane_inliers=data.get("plane_inliers", np.zeros((p,))),
                        source=str(path), meta=json.loads(str(data["meta"])) if "meta" in data else {})
    except ValueError as e:
        raise UsageError(f"background file {str(path)!r}: {e}") from None
    return bg


# --------------------------------------------------------------------------------------
# Command line (``jaxtrack track``)
# --------------------------------------------------------------------------------------


def add_arguments(parser) -> None:
    """The static-scenery flags of ``jaxtrack track``."""
    g = parser.add_argument_group("static scenery removal")
    g.add_argument("--background", default=None, metavar="FILE.npz|RECORDING",
                   help="a background saved by --save-background, or a recording of the empty scene to learn it from")
    g.add_argument("--learn-background", type=float, default=None, metavar="SECONDS",
                   help="learn the background from the first SECONDS of the input (or of --background RECORDING); "
                        "learned once, then frozen")
    g.add_argument("--remove-plane", type=int, nargs="?", const=1, default=0, metavar="N",
                   help="also remove the N largest planes (table, floor, wall) fitted on the learning window "
                        "(default N=1; the first second of the input when no window is given)")
    g.add_argument("--save-background", default=None, metavar="FILE.npz",
                   help="write the learned background (occupancy + planes) to FILE.npz, e.g. next to the config")


def from_args(args, input, settings, robot=None, progress: bool = False, **read_kw) -> Optional[Background]:
    """The ``Background`` the flags ask for (or None): load ``--background FILE.npz``, or learn
    from ``--background RECORDING`` / the input's first ``--learn-background`` seconds, with
    ``--remove-plane N`` planes; write it to ``--save-background`` when given."""
    src = getattr(args, "background", None)
    seconds = getattr(args, "learn_background", None)
    planes = int(getattr(args, "remove_plane", 0) or 0)
    out = getattr(args, "save_background", None)
    if seconds is not None and not seconds > 0:
        raise UsageError(f"--learn-background: expected seconds > 0, got {seconds}")
    if planes < 0:
        raise UsageError(f"--remove-plane: expected a number of planes >= 1, got {planes}")
    if out is not None and not str(out).endswith(".npz"):
        raise UsageError(f"--save-background {out!r}: the name must end in .npz")
    if out is not None and Path(out).resolve() in {Path(x).resolve() for x in (input, src) if x}:
        raise UsageError(f"--save-background {out!r} names an input; choose another file")
    if src is not None and str(src).endswith(".npz"):
        if seconds is not None or planes:
            raise UsageError("--background FILE.npz is a learned model: drop --learn-background/--remove-plane, "
                             "or pass a recording to learn from")
        return load(src)
    if src is None and seconds is None and not planes:
        if out is not None:
            raise UsageError("--save-background needs something to learn: --learn-background SECONDS, "
                             "--background RECORDING or --remove-plane")
        return None
    learn_from = input if src is None else src
    occupancy = src is not None or seconds is not None
    window = seconds if seconds is not None else (None if src is not None else 1.0)
    bg = learn_from_recording(learn_from, settings, robot, progress=progress,
                              options=dict(seconds=window, occupancy=occupancy, planes=planes), **read_kw)
    if out is not None:
        save(bg, out)
    return bg
