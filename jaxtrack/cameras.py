"""Cameras: pinhole deprojection of depth images into the robot's base frame.

Conventions: optical frame (x right, y down, z forward, as ROS ``*_optical_frame``);
intrinsics ``[fx, fy, cx, cy]`` in pixels, pixel centres at integer coordinates (u = column,
v = row), as in ``sensor_msgs/CameraInfo``'s K matrix; depth is the z coordinate in metres
(not the ray length). Extrinsics are camera-to-base 4x4 transforms.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

__all__ = ["deproject", "deproject_planes", "deproject_numpy", "in_view", "look_at", "pixel_rays"]


def pixel_rays(intrinsics: Float[Array, "4"], height: int, width: int) -> Float[Array, "H W 3"]:
    """Camera-frame direction of every pixel, scaled so that z = 1."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    u = jnp.arange(width, dtype=jnp.float32)
    v = jnp.arange(height, dtype=jnp.float32)
    x = (u[None, :] - cx) / fx
    y = (v[:, None] - cy) / fy
    x, y = jnp.broadcast_arrays(x, y)
    return jnp.stack([x, y, jnp.ones_like(x)], axis=-1)


def deproject_planes(depth: Float[Array, "C H W"], intrinsics: Float[Array, "C 4"],
                     extrinsics: Float[Array, "C 4 4"]):
    """Depth images -> base-frame coordinate planes, each still (C, H, W).

    Returns ``((x, y, z), finite, depth_z)``: the base-frame coordinates of every pixel
    (garbage where invalid, never NaN), True where the depth is finite and > 0, and the depth
    along the optical axis (0 where invalid). Elementwise work on XLA:CPU is several times
    cheaper on these (C, H, W) planes than on flattened or (N, 3) arrays (flattened first,
    every element pays for index arithmetic; interleaved (N, 3) coordinates are written
    once and sliced apart again by every consumer), so the step cuts on the planes and
    flattens only what it gathers (:mod:`jaxtrack.compact`).
    """
    finite = jnp.isfinite(depth) & (depth > 0)
    z = jnp.where(finite, depth, 0.0)
    # Transform the few, not the many: the pixel ray is separable, x depends on the column
    # and y on the row, so every base-frame coordinate is plain elementwise (C,H,W)
    # arithmetic, p_i = t_i + z * (x R_i0 + y R_i1 + R_i2); no per-pixel 3x3 contraction.
    _, h, w = depth.shape
    u = jnp.arange(w, dtype=jnp.float32)
    v = jnp.arange(h, dtype=jnp.float32)
    x = (u[None, None, :] - intrinsics[:, 2, None, None]) / intrinsics[:, 0, None, None]  # (C,1,W)
    y = (v[None, :, None] - intrinsics[:, 3, None, None]) / intrinsics[:, 1, None, None]  # (C,H,1)
    rot = extrinsics[:, :3, :3]
    trans = extrinsics[:, :3, 3]
    coords = tuple(
        trans[:, i, None, None] + z * (x * rot[:, i, 0, None, None] + y * rot[:, i, 1, None, None]
                                       + rot[:, i, 2, None, None])
        for i in range(3)
    )
    return coords, finite, z


def deproject(
    depth: Float[Array, "C H W"],
    intrinsics: Float[Array, "C 4"],
    extrinsics: Float[Array, "C 4 4"],
) -> tuple[Float[Array, "N 3"], Bool[Array, "N"], Float[Array, "N"]]:
    """Depth images -> base-frame points.

    Returns:
      points: (C*H*W, 3) base-frame points (garbage where invalid, never NaN).
      finite: (C*H*W,) True where the depth is finite and > 0.
      z: (C*H*W,) the depth along the optical axis (0 where invalid), for range cuts.
    """
    c, h, w = depth.shape
    coords, finite, z = deproject_planes(depth, intrinsics, extrinsics)
    # Stack while still (C,H,W) and flatten after: the same maths flattened first runs as
    # scalar loops on XLA:CPU (2.0 ms vs 0.48 ms for 4 x 171 x 224 px, measured).
    return jnp.stack(coords, axis=-1).reshape(c * h * w, 3), finite.reshape(-1), z.reshape(-1)


def in_view(points: Float[Array, "M 3"], intrinsics: Float[Array, "C 4"], extrinsics: Float[Array, "C 4 4"],
            height: int, width: int, range_min, range_max) -> Bool[Array, "M C"]:
    """(M,C): base-frame point m projects inside camera c's image (pixel centres 0 .. W-1,
    0 .. H-1) at a depth within ``[range_min, range_max]``."""
    rot, trans = extrinsics[:, :3, :3], extrinsics[:, :3, 3]
    pc = jnp.einsum("cji,mcj->mci", rot, points[:, None, :] - trans[None])      # R^T (p - t)
    z = pc[..., 2]
    zs = jnp.where(z > 1e-6, z, 1.0)
    u = intrinsics[None, :, 0] * pc[..., 0] / zs + intrinsics[None, :, 2]
    v = intrinsics[None, :, 1] * pc[..., 1] / zs + intrinsics[None, :, 3]
    return ((z >= range_min) & (z <= range_max) & (z > 1e-6) & (u >= 0) & (u <= width - 1)
            & (v >= 0) & (v <= height - 1))


def deproject_numpy(depth: np.ndarray, intrinsics, extrinsics=None) -> np.ndarray:
    """Plain numpy deprojection of one (H, W) depth image (NaN where invalid); an oracle
    for tests and a helper for host-side code."""
    depth = np.asarray(depth, np.float64)
    fx, fy, cx, cy = [float(v) for v in intrinsics]
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)
    pts = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1).reshape(-1, 3)
    if extrinsics is not None:
        t = np.asarray(extrinsics, np.float64)
        pts = pts @ t[:3, :3].T + t[:3, 3]
    return pts


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-base transform of an optical-frame camera at ``eye`` looking at ``target``
    (z forward, x right, y down in the image)."""
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, np.float64)
    if abs(np.dot(z, up / np.linalg.norm(up))) > 0.999:
        up = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t.astype(np.float32)
