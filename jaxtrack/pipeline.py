"""The fused step: perception (deproject -> cut -> self-filter -> cluster) then tracking
(associate -> Kalman -> life cycle), one pure function compiled once.

::

    step(params, state, frame, *, config, robot) -> (state, Output)

``config`` (static) and ``robot`` (a pytree whose topology is static) are bound with
``functools.partial`` / ``Tracker``; ``params``, ``state`` and ``frame`` are traced, so
``jax.vmap`` over ``params`` sweeps parameters and ``lax.scan`` over frames runs a recording.
The two halves are public too: ``perceive`` (per frame; reads only ``params.perception``)
and ``track`` (per frame and setting; reads the other groups), so that a sweep that leaves
``params.perception`` alone runs perception once per frame (``jaxtrack.tune``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import background as _background
from . import cluster as _cluster
from . import compact as _compact
from . import tracks as _tracks
from .cameras import deproject_planes
from .clearance import add_clearance
from .types import (
    ClusterTable,
    Config,
    Counts,
    Frame,
    Output,
    Params,
    PerceptionCounts,
    PerceptionParams,
    TrackCounts,
    TrackerState,
    TrackTable,
    VoxelTable,
    pytree_dataclass,
)

__all__ = ["Perception", "Candidates", "Tracker", "candidates", "point_codes", "candidate_codes", "flying_pixels", "perceive", "track", "step", "run", "robot_margins",
           "cluster_margins", "dropout_hidden"]


@pytree_dataclass
class Perception:
    """What perception hands to tracking for one frame.

    Attributes:
      clusters: ClusterTable (K slots).
      counts: PerceptionCounts.
      voxels: VoxelTable of the frame (only with ``Config.split_merges``, which splits
        merged clusters voxel by voxel; else None).
      labels: (N_total,) per-point cluster slot or -1 (only with ``Config.point_labels``).
      points: (N_total, 3) base-frame points and keep (N_total,) the points that reached the
        clustering stage (only with ``Config.point_labels``; for plots and writers).
    """

    clusters: ClusterTable
    counts: PerceptionCounts
    voxels: Optional[VoxelTable] = None
    labels: Optional[jax.Array] = None
    points: Optional[jax.Array] = None
    keep: Optional[jax.Array] = None


def view_edges(z, finite, config: Config) -> jax.Array:
    """(N_total,) bool: depth pixels on an edge of their camera's view, where the surface
    seen may continue unseen: on the image border, or next to (4-neighbourhood) a pixel
    nearer to the camera by more than two voxels -- farther than the clustering's
    26-neighbourhood reaches, so the nearer surface is not this object's own (a steep rim
    of the object itself jumps less) but something in front of it: the arm, another
    object. A silhouette against a farther background is not an edge: there the object
    really ends. Point-cloud input has no image structure and no edges.
    """
    c, h, w = config.num_cameras, config.image_height, config.image_width
    out = []
    if c:
        d = jnp.where(finite[: c * h * w], z[: c * h * w], jnp.inf).reshape(c, h, w)
        out.append(_edge_planes(d, config.voxel_size).reshape(-1))
    if config.max_points:
        out.append(jnp.zeros((config.max_points,), bool))
    return jnp.concatenate(out)


def _edge_planes(d, voxel_size: float) -> jax.Array:
    """(C, H, W) :func:`view_edges` of depth planes ``d`` (inf where invalid): each 4-neighbour
    shifted in by one pixel with inf padding (cheaper on XLA:CPU than one padded copy
    sliced four ways), and the image border."""
    _, h, w = d.shape
    up, down, left, right = _neighbour_planes(d, mode="constant", constant_values=jnp.inf)
    nearest = jnp.minimum(jnp.minimum(up, down), jnp.minimum(left, right))
    rows, cols = jnp.arange(h), jnp.arange(w)
    border = (rows[:, None] == 0) | (rows[:, None] == h - 1) | (cols[None, :] == 0) | (cols[None, :] == w - 1)
    return (nearest < d - jnp.float32(2.0 * voxel_size)) | border[None]


def _neighbour_planes(d, **pad):
    """``(up, down, left, right)``: each 4-neighbour of the (C, H, W) planes ``d`` shifted in
    by one pixel, the image border filled as ``jnp.pad(**pad)`` says."""
    return (jnp.pad(d[:, :-1], ((0, 0), (1, 0), (0, 0)), **pad), jnp.pad(d[:, 1:], ((0, 0), (0, 1), (0, 0)), **pad),
            jnp.pad(d[:, :, :-1], ((0, 0), (0, 0), (1, 0)), **pad), jnp.pad(d[:, :, 1:], ((0, 0), (0, 0), (0, 1)), **pad))


def flying_pixels(pp: PerceptionParams, d, rows: tuple, cols: tuple, focal: tuple) -> jax.Array:
    """The mixed-pixel rule (``PerceptionParams.flying_angle``): True where depth ``d``
    differs from both neighbours along its image row (``rows = (left, right)``) or both
    along its column (``cols = (up, down)``) by more than ``d * (tan(flying_angle) / f +
    3 sqrt(2) depth_noise)``, ``f`` the focal length in pixels along that axis (``focal =
    (fx, fy)``). A neighbour without a return is ``inf`` (it differs); one off the image is
    ``d`` itself (no evidence). Shapes broadcast; ``d`` inf gives False. Angles between 89
    and 90 act as 89 (tan is finite there); 90 or more turns the rule off."""
    angle = pp.flying_angle
    ratio = jnp.where(angle >= 90.0, jnp.inf, jnp.tan(jnp.deg2rad(jnp.minimum(angle, 89.0))))
    noise = jnp.float32(3.0 * np.sqrt(2.0)) * pp.depth_noise

    def unsupported(pair, f):
        t = d * (ratio / f + noise)
        return (jnp.abs(pair[0] - d) > t) & (jnp.abs(pair[1] - d) > t)

    return unsupported(rows, focal[0]) | unsupported(cols, focal[1])


def _flying_planes(pp: PerceptionParams, d, intrinsics) -> jax.Array:
    """(C, H, W) :func:`flying_pixels` of depth planes ``d`` (inf where invalid): each
    neighbour shifted in by one pixel, the image border padded with the pixel itself."""
    up, down, left, right = _neighbour_planes(d, mode="edge")
    k = jnp.asarray(intrinsics, jnp.float32)
    return flying_pixels(pp, d, (left, right), (up, down), (k[:, 0, None, None], k[:, 1, None, None]))


def robot_margins(pp: PerceptionParams, z) -> jax.Array:
    """(N,) the self-filter's margin per point: ``robot_margin + robot_sigmas * depth_noise
    * z``. Depth noise moves a pixel along its ray by ``depth_noise * z`` (one sigma), so a
    robot pixel far from its camera lands farther off the robot's surface than a fixed
    margin reaches; point-cloud input (``z`` NaN) gets the fixed margin."""
    zz = jnp.where(jnp.isfinite(z), z, 0.0)
    return pp.robot_margin + pp.robot_sigmas * pp.depth_noise * zz


def ray_noise(pp: PerceptionParams, frame: Frame, pts, code, config: Config):
    """(P, 3) each point's depth noise as a vector along its ray, ``depth_noise * (p - o)``
    (``o`` its camera's position: a pinhole pixel at depth ``z`` moves by ``dz / z`` of ``p -
    o``, and ``dz`` has the standard deviation ``depth_noise * z``); 0 for point-cloud sources,
    whose noise is unknown. None without depth cameras. What the cluster table's shape
    moments remove (:func:`jaxtrack.cluster._covariance`)."""
    c = config.num_cameras
    if not c or frame.extrinsics is None:
        return None
    pos = jnp.asarray(frame.extrinsics, jnp.float32)[:, :3, 3]
    src = jnp.asarray(code) % int(config.num_sources)
    w = pp.depth_noise * (pts - pos[jnp.clip(src, 0, c - 1)])
    return jnp.where((src < c)[:, None], w, 0.0)


def cluster_margins(pp: PerceptionParams, clusters: ClusterTable, frame: Frame, config: Config) -> jax.Array:
    """(K,) the self-filter's margin where each cluster is: :func:`robot_margins` at the
    cluster centroid's distance from the farthest camera that sees it (the range of its
    points' middle, not less than their depth along the axis there; point-cloud sources
    count 0)."""
    far = jnp.zeros(clusters.valid.shape, jnp.float32)
    c = config.num_cameras
    if c:
        pos = jnp.asarray(frame.extrinsics, jnp.float32)[:, :3, 3]                     # (C,3)
        dist = jnp.linalg.norm(clusters.centroid[:, None, :] - pos[None], axis=-1)     # (K,C)
        far = jnp.max(jnp.where(clusters.camera_points[:, :c] > 0, dist, 0.0), axis=-1)
    return robot_margins(pp, far)


def _count(mask) -> jax.Array:
    return jnp.sum(mask, dtype=jnp.int32)


@pytree_dataclass
class Candidates:
    """The N-sized front end of a frame: flat (N,) arrays, depth pixels first (camera by
    camera, row-major), then ``Frame.points``; what :mod:`jaxtrack.compact` gathers from.

    Attributes:
      x, y, z: base-frame coordinates (garbage, never NaN, where not finite: the camera's
        position for an invalid pixel, 0 for an invalid cloud point).
      candidate: in range along the optical axis and inside the workspace box.
      index: int32 each entry's own position ``0 .. N-1``; what follows compaction derives
        each point's source, view edge and margin from it (:func:`point_codes`), so those
        are computed for the candidates only, not for every pixel.
      invalid, out_of_range, outside_crop: () int32 counts of the cuts.
    """

    x: jax.Array
    y: jax.Array
    z: jax.Array
    candidate: jax.Array
    index: jax.Array
    invalid: jax.Array
    out_of_range: jax.Array
    outside_crop: jax.Array


def _check_inputs(frame: Frame, config: Config) -> None:
    if config.num_cameras:
        if frame.depth is None:
            raise ValueError(f"config.num_cameras={config.num_cameras} but the frame has no depth images")
        want = (config.num_cameras, config.image_height, config.image_width)
        if tuple(frame.depth.shape) != want:
            raise ValueError(f"frame.depth has shape {tuple(frame.depth.shape)}, config expects {want} (C, H, W)")
    if config.max_points:
        if frame.points is None:
            raise ValueError(f"config.max_points={config.max_points} but the frame has no points")
        if tuple(frame.points.shape) != (config.max_points, 3):
            raise ValueError(f"frame.points has shape {tuple(frame.points.shape)}, config expects ({config.max_points}, 3)")


def _camera_planes(frame: Frame):
    """:func:`jaxtrack.cameras.deproject_planes` of the frame's depth images with a masked
    camera's pixels not finite (``Frame.camera_valid``)."""
    coords, finite, depth = deproject_planes(frame.depth, frame.intrinsics, frame.extrinsics)
    if frame.camera_valid is not None:
        finite = finite & jnp.asarray(frame.camera_valid, bool)[:, None, None]
    return coords, finite, depth


def candidates(pp: PerceptionParams, frame: Frame, *, config: Config) -> Candidates:
    """Deprojection and the cheap cuts: every N-sized pass of the step (depth pixels on their
    (C, H, W) planes, :func:`jaxtrack.cameras.deproject_planes`). The view edges and margins
    are computed after compaction, for the candidates only (:func:`point_codes`)."""
    _check_inputs(frame, config)
    lo, hi = pp.crop_min, pp.crop_max
    parts, counts = [], []
    if config.num_cameras:
        with jax.named_scope("deproject"):
            (x, y, z), finite, depth = _camera_planes(frame)
        with jax.named_scope("cuts"):
            z_ok = (depth >= pp.range_min) & (depth <= pp.range_max)
            in_range = finite & z_ok
            in_crop = ((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2]))
            parts.append((x, y, z, in_range & in_crop))
            counts.append((_count(~finite), _count(finite & ~z_ok), _count(in_range & ~in_crop)))
    if config.max_points:
        p = jnp.asarray(frame.points, jnp.float32)
        f = jnp.all(jnp.isfinite(p), axis=-1)
        if frame.valid is not None:
            f = f & frame.valid
        p = jnp.where(f[:, None], p, 0.0)
        in_crop = jnp.all((p >= lo) & (p <= hi), axis=-1)
        parts.append((p[:, 0], p[:, 1], p[:, 2], f & in_crop))   # no range cut
        counts.append((_count(~f), jnp.int32(0), _count(f & ~in_crop)))
    flat = [jnp.concatenate([a.reshape(-1) for a in col]) if len(parts) > 1 else col[0].reshape(-1)
            for col in zip(*parts)]
    total = [sum(col[1:], col[0]) for col in zip(*counts)]
    return Candidates(*flat, jnp.arange(config.total_points, dtype=jnp.int32), *total)


def point_codes(pp: PerceptionParams, frame: Frame, index, config: Config):
    """``(code, margin, flying)`` of the points at flat positions ``index`` (any shape,
    int32) of the frame's inputs (depth pixels camera by camera, row-major, then
    ``Frame.points``): ``code`` their source (camera; the point input is ``num_cameras``)
    plus ``num_sources`` where the point is on an edge of its view (:func:`view_edges`,
    read at the pixel's four neighbours in ``Frame.depth``), ``margin`` the self-filter's
    margin (:func:`robot_margins` of the pixel's depth; the fixed margin for cloud points),
    ``flying`` the mixed-pixel rule (:func:`flying_pixels`, the same four neighbours;
    False for cloud points).

    The fused step calls it on the compacted candidates only: an edge test, a mixed-pixel
    test and a margin for the few thousand points that can reach clustering instead of for
    every pixel."""
    c, h, w = config.num_cameras, config.image_height, config.image_width
    index = jnp.asarray(index, jnp.int32)
    if not c:
        return (jnp.zeros(index.shape, jnp.int32), robot_margins(pp, jnp.zeros(index.shape, jnp.float32)),
                jnp.zeros(index.shape, bool))
    hw = h * w
    nd = c * hw
    is_px = index < nd
    i = jnp.clip(index, 0, nd - 1)
    cam, rc = i // hw, i % hw
    row, col = rc // w, rc % w
    depth = jnp.asarray(frame.depth, jnp.float32).reshape(-1)
    cam_ok = True if frame.camera_valid is None else jnp.asarray(frame.camera_valid, bool)[cam]

    def seen(j, inside):  # depth along the optical axis at pixel j, inf where not seen
        d = depth[jnp.clip(j, 0, nd - 1)]
        return jnp.where(inside & jnp.isfinite(d) & (d > 0) & cam_ok, d, jnp.inf)

    d = seen(i, True)
    inside = (row > 0, row < h - 1, col > 0, col < w - 1)
    up, down, left, right = (seen(j, k) for j, k in zip((i - w, i + w, i - 1, i + 1), inside))
    nearest = jnp.minimum(jnp.minimum(up, down), jnp.minimum(left, right))
    border = ~(inside[0] & inside[1] & inside[2] & inside[3])
    edge = is_px & ((nearest < d - jnp.float32(2.0 * config.voxel_size)) | border)
    code = jnp.where(is_px, cam, c) + int(config.num_sources) * edge.astype(jnp.int32)
    own = [jnp.where(k, v, d) for v, k in zip((up, down, left, right), inside)]   # off the image: no evidence
    k = jnp.asarray(frame.intrinsics, jnp.float32)[cam]
    flying = is_px & flying_pixels(pp, d, (own[2], own[3]), (own[0], own[1]), (k[..., 0], k[..., 1]))
    return code, robot_margins(pp, jnp.where(is_px & jnp.isfinite(d), d, 0.0)), flying


def _plane_codes(pp: PerceptionParams, frame: Frame, config: Config):
    """:func:`point_codes` of every input in order, (N,) each, from whole (C, H, W) planes
    (:func:`view_edges`): for the last bucket, which holds the frame unreordered and where a
    stencil over the planes costs less than four gathers per pixel."""
    c, h, w, m = config.num_cameras, config.image_height, config.image_width, config.max_points
    source = np.concatenate([np.repeat(np.arange(c, dtype=np.int32), h * w), np.full(m, c, np.int32)])
    z, finite, flying = jnp.zeros((m,), jnp.float32), jnp.zeros((m,), bool), jnp.zeros((m,), bool)
    if c:
        _, fin, depth = _camera_planes(frame)
        fly = _flying_planes(pp, jnp.where(fin, depth, jnp.inf), frame.intrinsics)
        z, finite = jnp.concatenate([depth.reshape(-1), z]), jnp.concatenate([fin.reshape(-1), finite])
        flying = jnp.concatenate([fly.reshape(-1), flying])
    code = jnp.asarray(source) + int(config.num_sources) * view_edges(z, finite, config).astype(jnp.int32)
    return code, robot_margins(pp, z), flying


def candidate_codes(pp: PerceptionParams, frame: Frame, index, config: Config, full: bool):
    """``(code, margin, flying)`` of the compacted candidates at ``index`` (P,):
    :func:`point_codes`, or with ``full`` (the last bucket: ``index`` is ``0 .. N-1`` padded
    to whole blocks) the same values from :func:`_plane_codes`."""
    if not full:
        return point_codes(pp, frame, index, config)
    pad = index.shape[0] - config.total_points
    return tuple(jnp.pad(a, (0, pad)) for a in _plane_codes(pp, frame, config))


def _by_points(config: Config) -> bool:
    """Whether the candidates are compacted one by one (a point cloud alone: no scan order to
    rely on) rather than by blocks of neighbouring pixels (:mod:`jaxtrack.compact`)."""
    return not config.num_cameras


def _bucket_sizes(config: Config, per_camera: bool) -> tuple[int, ...]:
    """Point buckets of the step: with the robot posed per camera the compacted points are
    filtered against every camera's pose (:func:`jaxtrack.robot.filter.self_filter_by_source`),
    so only buckets where that costs less than one pass over the frame are kept."""
    if not per_camera:
        return _compact.POINT_BUCKETS
    n = config.total_points
    return tuple(b for b in _compact.POINT_BUCKETS if b * (config.num_cameras + 1) <= n)


def _materialize(tree, like):
    """``tree``, computed once into buffers: the values pass through a one-trip while loop
    whose bound XLA cannot fold (it reads ``like``) and whose body rewrites them, so no
    consumer can fuse their producer into itself and recompute it there (XLA:CPU drops
    ``lax.optimization_barrier`` before fusion, and forwards loop-invariant values)."""
    one = jnp.minimum(jnp.asarray(like).reshape(-1)[:1].astype(jnp.int32).sum(), 0) + 1

    def body(c):
        i, t = c
        return i + 1, jax.tree_util.tree_map(lambda x: jnp.where(i < 0, jnp.zeros_like(x), x), t)

    return lax.while_loop(lambda c: c[0] < one, body, (jnp.int32(0), tree))[1]


def _filter_candidates(pp: PerceptionParams, frame: Frame, config: Config, robot, transforms, points: tuple,
                       full: bool):
    """The self-filter on compacted candidates ``points = (pts (P,3), candidate, margin,
    code)``: ``(keep, sdf)``."""
    pts, cand, margin, code = points
    from .robot import self_filter
    from .robot.filter import self_filter_by_source, self_filter_per_camera

    with jax.named_scope("self_filter"):
        if frame.camera_joints is None or not config.num_cameras:
            return self_filter(robot, transforms, pts, cand, margin, pp.robot_scale)
        if full:  # frame order: camera c's pixels are the c-th block of H*W
            return self_filter_per_camera(robot, frame.camera_joints, frame.joints, pts, cand, margin, pp.robot_scale,
                                          num_depth_points=config.num_depth_points)
        return self_filter_by_source(robot, frame.camera_joints, frame.joints, pts, cand,
                                     code % int(config.num_sources), margin, pp.robot_scale)


def perceive(params: Params, frame: Frame, *, config: Config, robot=None) -> Perception:
    """Frame -> cluster table. Reads only ``params.perception``.

    The N-sized front end (:func:`candidates`) runs on every pixel; the candidates are then
    compacted (:mod:`jaxtrack.compact`) and the self-filter, the background model and the
    clustering run on the smallest bucket that holds them."""
    pp = params.perception
    cand = candidates(pp, frame, config=config)
    transforms = None
    if robot is not None:
        from .robot import forward_kinematics

        transforms = forward_kinematics(robot, frame.joints)  # the frame's pose: filter (one-pose) and bridges
    per_camera = robot is not None and frame.camera_joints is not None and bool(config.num_cameras)

    def body(xs, full):
        x, y, z, c, index = xs
        # computed once (see below): XLA would otherwise redo the gathers in every consumer
        code, margin, flying = _materialize(candidate_codes(pp, frame, index, config, full), c)
        flying = c & flying
        c = c & ~flying   # mixed pixels float between two surfaces: on neither (flying_pixels)
        pts = jnp.stack([x, y, z], axis=-1)
        if robot is not None:
            keep, sdf = _filter_candidates(pp, frame, config, robot, transforms, (pts, c, margin, code), full)
            # computed once: left to itself XLA fuses the whole signed distance into each of its
            # consumers (the keep mask, the cluster table's concatenated extremes, in scalar
            # code) and evaluates the robot several times over
            keep, sdf = _materialize((keep, sdf), c)
        else:
            keep, sdf = c, jnp.full(c.shape, jnp.inf, jnp.float32)
        on_robot = _count(c & ~keep)
        on_background, on_plane = jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32)
        if config.background is not None:  # static scenery removal (jaxtrack.background)
            with jax.named_scope("background"):
                keep, on_background, on_plane = _background.remove(config.background, pp, pts, keep)
        with jax.named_scope("cluster"):
            res = _cluster.cluster_candidates(pts, keep, sdf, code, pp.min_cluster_points, config,
                                              ray_noise=ray_noise(pp, frame, pts, code, config))
        per = (res.labels, keep) if config.point_labels else ()
        return (dataclasses.replace(res, labels=None), _count(flying), on_robot, on_background, on_plane), per

    (res, flying, on_robot, on_background, on_plane), per = _compact.bucketed(
        cand.candidate, (cand.x, cand.y, cand.z, cand.candidate, cand.index), body,
        points=_bucket_sizes(config, per_camera), fills=(-1, False) if config.point_labels else (),
        by_points=_by_points(config))
    counts = PerceptionCounts(
        points_in=jnp.asarray(config.total_points, jnp.int32),
        invalid=cand.invalid,
        out_of_range=cand.out_of_range,
        outside_crop=cand.outside_crop,
        flying=flying,
        on_robot=on_robot,
        on_background=on_background,
        on_plane=on_plane,
        outside_grid=res.outside_grid,
        clustered=res.clustered,
        noise=res.noise,
        voxels_dropped=res.voxels_dropped,
        clusters=res.clusters,
        clusters_dropped=res.clusters_dropped,
    )
    table = res.table
    if robot is not None:
        table = dataclasses.replace(table, margin=cluster_margins(pp, table, frame, config))
    if robot is not None and config.split_merges:  # robot bridges: the robust mode only (paper: off)
        from .robot import robot_signed_distance

        with jax.named_scope("robot_bridges"):
            # exact up to the widest band the bridge test reads (a meshed robot's distance is
            # only a lower bound farther than margin + EXACT_BAND)
            reach = jnp.max(jnp.where(table.valid, table.margin, 0.0)) + 2.0 * jnp.float32(config.voxel_size)
            table = dataclasses.replace(table, group=_cluster.robot_bridges(
                table, lambda q: robot_signed_distance(robot, transforms, q, reach, pp.robot_scale) + reach,
                config.voxel_size))
    voxels = res.voxels if config.split_merges else None
    if config.point_labels:
        labels, keep = per
        return Perception(table, counts, voxels, labels, jnp.stack([cand.x, cand.y, cand.z], axis=-1), keep)
    return Perception(table, counts, voxels)


def track(params: Params, state: TrackerState, clusters: ClusterTable, stamp, *, config: Config,
          voxels: VoxelTable | None = None, hidden_fn=None) -> tuple[TrackerState, TrackTable, TrackCounts]:
    """Cluster table -> (new state, TrackTable, TrackCounts). Reads ``params.association``,
    ``params.filter`` and ``params.life``; ``voxels`` (the frame's VoxelTable) lets merged
    clusters be split between tracks (``Config.split_merges``); ``hidden_fn`` see
    :func:`dropout_hidden`."""
    with jax.named_scope("track"):
        return _tracks.step(params, state, clusters, stamp, config, voxels=voxels, hidden_fn=hidden_fn)


def dropout_hidden(pp: PerceptionParams, frame: Frame, config: Config):
    """``positions (M,3) -> (M,) bool``: inside the view of a camera that delivered no data
    this frame (``camera_valid`` False) and of no camera that did -- where a camera drop-out
    hides an object, not where it left every camera's view. None without depth cameras."""
    if not config.num_cameras or frame.camera_valid is None:
        return None
    from .cameras import in_view

    live = jnp.asarray(frame.camera_valid, bool)[None, :]

    def fn(pos):
        vis = in_view(pos, jnp.asarray(frame.intrinsics, jnp.float32), jnp.asarray(frame.extrinsics, jnp.float32),
                      config.image_height, config.image_width, pp.range_min, pp.range_max)
        return jnp.any(vis & ~live, axis=1) & ~jnp.any(vis & live, axis=1)

    return fn


def step(params: Params, state: TrackerState, frame: Frame, *, config: Config, robot=None):
    """One fused tracker step: ``(params, state, frame) -> (state, Output)``. Pure."""
    per = perceive(params, frame, config=config, robot=robot)
    state, table, tc = track(params, state, per.clusters, frame.stamp, config=config, voxels=per.voxels,
                             hidden_fn=dropout_hidden(params.perception, frame, config))
    table = add_clearance(robot, frame.joints, state, table, params.perception.robot_scale)
    out = Output(stamp=jnp.asarray(frame.stamp, jnp.float32), tracks=table, clusters=per.clusters,
                 counts=Counts(per.counts, tc), labels=per.labels)
    return state, out


def run(params: Params, state: TrackerState, frames: Frame, *, config: Config, robot=None, mask=None):
    """``lax.scan`` of ``step`` over frames stacked on a leading time axis.

    ``mask`` (T,) bool: frames where it is False leave the state unchanged (padding when
    recordings of different lengths are stacked for ``vmap``).
    """

    def body(s, xs):
        fr, m = xs
        s2, out = step(params, s, fr, config=config, robot=robot)
        s2 = jax.tree_util.tree_map(lambda a, b: jnp.where(m, a, b), s2, s)
        return s2, out

    t = jax.tree_util.tree_leaves(frames)[0].shape[0]
    m = jnp.ones((t,), bool) if mask is None else jnp.asarray(mask, bool)
    return jax.lax.scan(body, state, (frames, m))


def _as_jnp_frame(frame: Frame, stacked: bool = False) -> Frame:
    """The frame in the compiled signature: every leaf a float32/bool array (Python or
    numpy scalars, lists, int or float64 arrays are converted), the stamp of shape ``()``
    (``(T,)`` when ``stacked``), one frame's joints of shape ``(J,)``, and a missing mask
    (``camera_valid`` with depth, ``valid`` with points) filled with True, so that frames
    that mean the same thing never compile the step again.

    Leaves already on a device stay there (a dtype change runs on the device); host leaves
    go over in one explicit ``jax.device_put``, so the step runs under
    ``jax.transfer_guard("disallow")`` (no implicit transfer anywhere in ``Tracker.step``)."""

    def arr(x, dtype):
        if x is None:
            return None
        return jnp.asarray(x, dtype) if isinstance(x, jax.Array) else np.asarray(x, dtype)

    def mask(m, like, trailing):
        if m is None and like is not None:
            return np.ones(np.shape(like)[: np.ndim(like) - trailing], np.bool_)
        return None if m is None else arr(m, np.bool_)

    f32 = np.float32
    depth, points = arr(frame.depth, f32), arr(frame.points, f32)
    stamp, joints = arr(frame.stamp, f32), arr(frame.joints, f32)
    if stacked:
        stamp = stamp.reshape(-1)
    else:
        stamp = stamp.reshape(()) if stamp.size == 1 else stamp
        joints = joints.reshape(-1) if joints.ndim > 1 and joints.shape[0] == 1 else joints
    # camera_joints rides along when given: the self-filter poses the robot at each camera's
    # capture time (camera_stamp is host bookkeeping the step does not read: left out)
    out = Frame(stamp=stamp, joints=joints, depth=depth,
                intrinsics=arr(frame.intrinsics, f32), extrinsics=arr(frame.extrinsics, f32),
                camera_valid=mask(frame.camera_valid, depth, 2), points=points, valid=mask(frame.valid, points, 1),
                camera_joints=arr(frame.camera_joints, f32))
    leaves, tree = jax.tree_util.tree_flatten(out)
    host = [i for i, x in enumerate(leaves) if not isinstance(x, jax.Array)]
    for i, x in zip(host, jax.device_put([leaves[i] for i in host])):
        leaves[i] = x
    return jax.tree_util.tree_unflatten(tree, leaves)


def _like(tree, ref):
    """``tree``'s leaves as arrays of ``ref``'s dtypes (same structure), else as arrays."""
    try:
        return jax.tree_util.tree_map(lambda x, r: jnp.asarray(x, jnp.asarray(r).dtype), tree, ref)
    except (ValueError, TypeError):
        return jax.tree_util.tree_map(jnp.asarray, tree)


class Tracker:
    """The tracker as users hold it: configuration, parameters, robot and compiled steps.

    Example::

        tracker = jaxtrack.Tracker.from_config("default")
        state = tracker.init()
        for frame in frames:
            state, out = tracker.step(state, frame)   # compiled once

    ``step`` and ``run`` are ``jax.jit``-compiled on first use with the tracker's params;
    pass ``params=`` to use others of the same structure without recompiling.
    """

    def __init__(self, config: Config, params: Params | None = None, robot: Any = None):
        if not isinstance(config, Config):
            raise TypeError(f"config must be a jaxtrack.Config, got {type(config).__name__}")
        self.config = config
        params = Params() if params is None else params
        self.params = _like(params, params)  # strongly typed arrays (a Python float would be weak-typed)
        if isinstance(robot, str):
            from .robot import load_robot

            robot = load_robot(robot)
        self.robot = robot
        from .timebase import TimeBase

        self.timebase = TimeBase()  # host int64-ns anchor: the step sees small float32 seconds
        self._state0 = self.init()  # dtype reference for the state passed to step/run
        cfg = config
        self._step = jax.jit(lambda p, s, f, r: step(p, s, f, config=cfg, robot=r))
        self._run = jax.jit(lambda p, s, f, r, m: run(p, s, f, config=cfg, robot=r, mask=m))

    @classmethod
    def from_config(cls, name_or_path=None, robot: Any = "from-config", **config_overrides) -> "Tracker":
        """Build from a YAML file or a name in ``configs/`` (default ``default``).

        ``robot`` defaults to the file's ``robot:`` entry; pass a Robot, a name/URDF path,
        or None (no self-filter).
        """
        from .config import load_config

        s = load_config(name_or_path)
        config = s.config.replace(**config_overrides) if config_overrides else s.config
        if isinstance(robot, str) and robot == "from-config":
            robot = s.robot
        return cls(config, s.params, robot)

    def init(self) -> TrackerState:
        """An empty tracker state (and a new time base: the next frame's stamp is its anchor)."""
        self.timebase.reset()
        return _tracks.empty_state(self.config)

    def step(self, state: TrackerState, frame: Frame, params: Params | None = None):
        """One frame: ``(state, frame) -> (state, Output)``.

        ``frame.stamp`` may be absolute (ROS epoch float64 seconds or int64 nanoseconds) or
        relative seconds: the host's ``timebase`` turns it into float32 seconds since its
        anchor (``Output.stamp`` is on that base; ``timebase.anchor_ns`` is absolute). A
        stamp that is not a time (NaN, inf) leaves the state unchanged (the output is the
        frame perceived at the last good stamp) and is counted in ``timebase.rejected``."""
        from .frames import check_frame
        from .timebase import shift_state

        p = self.params if params is None else _like(params, self.params)
        state = _like(state, self._state0)
        check_frame(frame, self.config)
        frame, shift = self.timebase.frame(frame)
        if shift is None:  # a stamp that is not a time: perceived for the output, the state is kept
            return state, self._step(p, state, _as_jnp_frame(frame), self._robot_device)[1]
        return self._step(p, shift_state(state, shift), _as_jnp_frame(frame), self._robot_device)

    def run(self, state: TrackerState, frames: Frame, params: Params | None = None, mask=None):
        """A stacked recording (leading time axis) through ``lax.scan``; stamps as in
        ``step``. Where the time base re-anchors, the scan is split there and the pieces
        padded to one length (one compilation)."""
        from .frames import check_frame
        from .timebase import restamp_stacked, shift_state

        p = self.params if params is None else _like(params, self.params)
        state = _like(state, self._state0)
        check_frame(frames, self.config)
        t = np.shape(frames.stamp)[0]
        m = np.ones((t,), bool) if mask is None else np.asarray(mask, bool)
        rel, segs = self.timebase.plan(frames.stamp)
        frames = restamp_stacked(frames, rel)
        if len(segs) == 1:
            return self._run(p, shift_state(state, segs[0][2]), _as_jnp_frame(frames, stacked=True), self._robot_device,
                             jax.device_put(m))
        n = max(b - a for a, b, _ in segs)
        outs = []
        for a, b, shift in segs:
            idx = np.minimum(np.arange(a, a + n), b - 1)
            piece = jax.tree_util.tree_map(lambda x, idx=idx: np.asarray(x)[idx], frames)
            state, out = self._run(p, shift_state(state, shift), _as_jnp_frame(piece, stacked=True),
                                   self._robot_device, jax.device_put(np.where(np.arange(a, a + n) < b, m[idx], False)))
            outs.append(jax.tree_util.tree_map(lambda x, n_=b - a: x[:n_], out))
        return state, jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *outs)

    def functional_step(self):
        """``step(params, state, frame)`` with config and robot bound, for ``vmap``."""
        return functools.partial(step, config=self.config, robot=self.robot)

    def lower(self, state: TrackerState, frame: Frame, params: Params | None = None):
        """``jax.jit(...).lower`` of the step (for compile timing and cost analysis)."""
        p = self.params if params is None else params
        frame = dataclasses.replace(frame, stamp=np.float32(np.asarray(frame.stamp, np.float64)))
        return self._step.lower(p, state, _as_jnp_frame(frame), self._robot_device)

    @property
    def robot(self):
        """The robot the self-filter removes (None: no self-filter). Its arrays are kept on
        the default device too (``jax.device_put`` once, when set), so that a step uploads
        only the frame, not the robot model."""
        return self._robot

    @robot.setter
    def robot(self, robot) -> None:
        self._robot = robot
        self._robot_device = None if robot is None else jax.device_put(robot)
