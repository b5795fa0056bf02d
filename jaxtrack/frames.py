"""Building ``Frame``s from a user's own data (``Frame.from_points`` / ``Frame.from_depth``),
and checking that a frame fits a ``Config`` before it reaches the compiled step.

A tracker compiled for a config takes exactly one input shape: depth ``(C, H, W)`` with
``C = num_cameras`` (0 = no depth input) and/or a cloud ``(max_points, 3)`` (0 = no cloud
input). These helpers pad (clouds to the capacity, smaller images with 0 = no return) and
mask, and refuse what cannot fit with an error naming the config key to change.

Stamps are kept as given (float seconds, or int nanoseconds such as ROS epoch stamps):
``Tracker.step`` turns them into float32 seconds relative to its host-side anchor.
"""

from __future__ import annotations

import numpy as np

from .errors import UsageError

__all__ = ["frame_from_points", "frame_from_depth", "check_frame", "host_stamp"]


def host_stamp(stamp):
    """A stamp as a numpy scalar: int nanoseconds stay int64, anything else float64 seconds."""
    a = np.asarray(stamp)
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    return a.astype(np.float64)


def _joints(joints) -> np.ndarray:
    return np.asarray(joints, np.float32).reshape(-1)


def frame_from_points(points, capacity, stamp=0.0, joints=(), valid=None):
    from .types import Config, Frame

    if isinstance(capacity, Config):
        cfg = capacity
        if not cfg.max_points:
            raise UsageError("Frame.from_points: the config takes no point cloud (config.max_points = 0); set "
                             "config.max_points (and num_cameras: 0 for clouds only)")
        capacity = cfg.max_points
    capacity = int(capacity)
    pts = np.asarray(points, np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise UsageError(f"Frame.from_points: points must be (N, 3), got shape {pts.shape}")
    n = pts.shape[0]
    if n > capacity:
        raise UsageError(f"Frame.from_points: {n} points do not fit the capacity {capacity}; raise "
                         "config.max_points (or pass capacity=)")
    ok = np.all(np.isfinite(pts), axis=1)
    if valid is not None:
        v = np.asarray(valid, bool).reshape(-1)
        if v.shape != (n,):
            raise UsageError(f"Frame.from_points: valid must be ({n},), got shape {v.shape}")
        ok &= v
    out = np.zeros((capacity, 3), np.float32)
    out[:n] = np.where(ok[:, None], pts, 0.0)
    mask = np.zeros(capacity, bool)
    mask[:n] = ok
    return Frame(stamp=host_stamp(stamp), joints=_joints(joints), points=out, valid=mask)


def frame_from_depth(depth, intrinsics, extrinsics, stamp=0.0, joints=(), config=None, camera_valid=None):
    from .types import Frame

    d = np.asarray(depth, np.float32)
    if d.ndim == 2:
        d = d[None]
    if d.ndim != 3:
        raise UsageError(f"Frame.from_depth: depth must be (C, H, W) or (H, W), got shape {np.shape(depth)}")
    c, h, w = d.shape
    k = np.asarray(intrinsics, np.float32).reshape(-1, 4)
    e = np.asarray(extrinsics, np.float32).reshape(-1, 4, 4)
    if k.shape[0] != c or e.shape[0] != c:
        raise UsageError(f"Frame.from_depth: {c} image(s) but {k.shape[0]} intrinsics and {e.shape[0]} extrinsics")
    if config is not None:
        if not config.num_cameras:
            raise UsageError("Frame.from_depth: the config takes no depth images (config.num_cameras = 0); set "
                             "num_cameras, image_height, image_width")
        if c != config.num_cameras:
            raise UsageError(f"Frame.from_depth: {c} camera(s) but config.num_cameras = {config.num_cameras}")
        H, W = config.image_height, config.image_width
        if h > H or w > W:
            raise UsageError(f"Frame.from_depth: {h}x{w} images do not fit config.image_height x image_width = "
                             f"{H}x{W}; raise them")
        if (h, w) != (H, W):
            pad = np.zeros((c, H, W), np.float32)
            pad[:, :h, :w] = d
            d = pad
    cv = np.ones(c, bool) if camera_valid is None else np.asarray(camera_valid, bool).reshape(c)
    return Frame(stamp=host_stamp(stamp), joints=_joints(joints), depth=d, intrinsics=k, extrinsics=e,
                 camera_valid=cv)


def check_frame(frame, config) -> None:
    """Raise a ``ValueError`` naming the config key when ``frame`` does not fit ``config``."""
    if config.num_cameras:
        if frame.depth is None:
            raise UsageError(f"the config expects depth images (num_cameras = {config.num_cameras}) but the frame "
                             "has none; for clouds use num_cameras: 0 and max_points, and Frame.from_points")
        want = (config.num_cameras, config.image_height, config.image_width)
        if tuple(np.shape(frame.depth)[-3:]) != want:
            raise UsageError(f"frame.depth has shape {tuple(np.shape(frame.depth))}, the config expects {want} "
                             "(num_cameras, image_height, image_width); Frame.from_depth(..., config=) pads")
    elif frame.depth is not None:
        raise UsageError("the frame has depth images but the config takes none (num_cameras = 0)")
    if config.max_points:
        if frame.points is None:
            raise UsageError(f"the config expects a point cloud (max_points = {config.max_points}) but the frame "
                             "has none")
        if tuple(np.shape(frame.points)[-2:]) != (config.max_points, 3):
            raise UsageError(f"frame.points has shape {tuple(np.shape(frame.points))}, the config expects "
                             f"({config.max_points}, 3) (max_points); Frame.from_points(points, capacity=config) pads")
    elif frame.points is not None:
        raise UsageError("the frame has a point cloud but the config takes none (max_points = 0); set max_points")
