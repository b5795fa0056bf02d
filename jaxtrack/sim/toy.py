"""A small synthetic point-cloud recording with ground truth, for tests, docs, notebooks and
quick tuning sweeps: three spheres moving in a 2 x 2 x 1.5 m workspace seen as noisy surface
points, and the small :class:`~jaxtrack.types.Config` that fits it. No cameras and no robot,
so a sweep over it compiles and runs in seconds on a CPU."""

from __future__ import annotations

import numpy as np

from ..dataset import GroundTruth, Recording
from ..types import Config

__all__ = ["toy_config", "toy_recording"]


def toy_config(**kw) -> Config:
    """A small point-cloud Config matching :func:`toy_recording` (no cameras, 2 x 2 x 1.5 m grid)."""
    base = dict(num_cameras=0, max_points=512, grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 30),
                max_voxels=1024, max_clusters=16, max_tracks=8)
    base.update(kw)
    return Config(**base)


def toy_recording(frames: int = 90, seed: int = 0, fps: float = 45.0, points_per_object: int = 120,
                  noise: float = 0.003, name: str = "toy") -> Recording:
    """A point-cloud recording with ground truth, for tests, docs and quick sweeps.

    Three spheres (radius 0.08 m) in a 2 x 2 x 1.5 m workspace: one circling at 0.5 m/s,
    one crossing at 1 m/s, one swinging (x = 0.3 sin(pi t)); ``points_per_object`` noisy
    (``noise`` m) surface points each, on the half facing -z (as a camera below would see
    it); padding slots invalid. Truth: ``center`` = sphere centre, ``visible_centroid`` =
    the mean of the noise-free sampled points, velocity analytic. Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    c = np.stack([
        np.stack([0.4 * np.cos(1.25 * t), 0.4 * np.sin(1.25 * t), np.full_like(t, 0.8)], -1),
        np.stack([-0.8 + 1.0 * t, np.full_like(t, -0.45), np.full_like(t, 0.6)], -1),
        np.stack([0.3 * np.sin(np.pi * t), np.full_like(t, 0.55), np.full_like(t, 1.0)], -1),
    ], 1)  # (T,3,3)
    v = np.stack([
        np.stack([-0.5 * np.sin(1.25 * t), 0.5 * np.cos(1.25 * t), 0 * t], -1),
        np.stack([np.full_like(t, 1.0), 0 * t, 0 * t], -1),
        np.stack([0.3 * np.pi * np.cos(np.pi * t), 0 * t, 0 * t], -1),
    ], 1)
    o, k = c.shape[1], points_per_object
    dirs = rng.normal(size=(frames, o, k, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    dirs[..., 2] = -np.abs(dirs[..., 2])
    clean = c[:, :, None, :] + 0.08 * dirs
    pts = clean + rng.normal(scale=noise, size=clean.shape)
    inside = np.all(np.abs(c[..., :2]) < 0.9, axis=-1)  # the crossing sphere leaves at x = 0.9
    seen = np.repeat(inside[:, :, None], k, axis=2)
    n = 512
    points = np.zeros((frames, n, 3), np.float32)
    valid = np.zeros((frames, n), bool)
    points[:, : o * k] = pts.reshape(frames, o * k, 3)
    valid[:, : o * k] = seen.reshape(frames, o * k)
    vis = np.where(inside[..., None], clean.mean(axis=2), np.nan)
    truth = GroundTruth(ids=np.arange(o), names=("circle", "crossing", "swing"), center=c, visible_centroid=vis,
                        velocity=v, n_visible=np.where(inside, k, 0), present=inside)
    return Recording(stamps=t, joint_names=(), joints=np.zeros((frames, 0), np.float32), points=points, valid=valid,
                     truth=truth, meta={"name": name, "seed": seed})
