"""Fixed shapes from the data (host side): a ``Config``'s input capacities fitted to
recordings, and stacks of frames padded to a fixed length with a frame mask.

The jitted step compiles for one input shape. Whatever runs a recording through it —
``jaxtrack demo``, ``jaxtrack track``, ``jaxtrack tune`` — takes the depth shape
``(C, H, W)`` and the point capacity ``N`` from the data (:func:`fit_config`), and runs a
recording in fixed-length pieces: the last piece, or a shorter recording batched with longer
ones, is padded by repeating its last frame, and a mask marks the real frames (masked frames
leave the tracker state unchanged, see ``pipeline.run``).
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import jax
import numpy as np

from .dataset import Recording
from .errors import UsageError
from .types import Config, Frame

__all__ = ["recording_name", "fit_config", "fit_config_to_shape", "pad_last", "pad_frames", "pad_points", "stacked_frames"]


def recording_name(rec: Recording, fallback: str = "recording") -> str:
    """A recording's name for messages and tables: ``meta["name"]``, else its scenario."""
    return str(rec.meta.get("name") or rec.meta.get("scenario") or fallback)


def fit_config_to_shape(config: Config, depth_shape: Optional[tuple], max_points: int) -> Config:
    """``config`` with ``num_cameras, image_height, image_width`` set to ``depth_shape``
    ``(C, H, W)`` (None or ``C = 0``: no cameras, image 1 x 1) and ``max_points`` set."""
    c, h, w = (0, 1, 1) if depth_shape is None or not depth_shape[0] else (int(x) for x in depth_shape)
    return config.replace(num_cameras=c, image_height=h, image_width=w, max_points=int(max_points))


def fit_config(config: Config, recordings: Sequence[Recording]) -> Config:
    """``config`` with its input capacities taken from ``recordings``: their common depth
    image shape ``(C, H, W)`` and the largest point-cloud capacity ``N``.

    Raises UsageError (a ValueError; the CLI prints it as one line and exits 2), naming the
    recordings, when they differ in depth shape or when some carry point clouds and others
    do not: one sweep runs one compiled program, so its recordings share one rig shape
    (``jaxtrack agreement`` runs one sweep per recording)."""
    recs = list(recordings)
    depth = {None if r.depth is None else tuple(r.depth.shape[1:]) for r in recs}
    if len(depth) > 1:
        raise UsageError("recordings differ in depth image shape (C, H, W): " + ", ".join(
            f"{recording_name(r, f'recording {i}')}: {None if r.depth is None else r.depth.shape[1:]}" for i, r in enumerate(recs)))
    npts = max((r.points.shape[1] for r in recs if r.points is not None), default=0)
    if npts and any(r.points is None for r in recs):
        raise UsageError("some recordings carry point clouds and some do not: "
                         + ", ".join(recording_name(r, f"recording {i}") for i, r in enumerate(recs)))
    return fit_config_to_shape(config, depth.pop() if depth else None, npts)


def pad_last(a, t: int) -> np.ndarray:
    """``a`` (n, ...) -> (t, ...), t >= n, by repeating its last entry."""
    a = np.asarray(a)
    if a.shape[0] == t:
        return a
    return np.concatenate([a, np.repeat(a[-1:], t - a.shape[0], axis=0)])


def pad_frames(frames: Frame, t: int) -> tuple[Frame, np.ndarray]:
    """Frames stacked over n <= t steps -> (frames over t steps, mask (t,) bool): the last
    frame repeated, the mask True on the n real frames."""
    n = int(np.shape(frames.stamp)[0])
    return jax.tree_util.tree_map(lambda a: pad_last(a, t), frames), np.arange(t) < n


def pad_points(rec: Recording, n: int):
    """``rec``'s (points, valid) widened to ``n`` point slots (new slots invalid), or
    ``(None, None)`` when it has no point cloud."""
    if rec.points is None or rec.points.shape[1] == n:
        return rec.points, rec.valid
    k = n - rec.points.shape[1]
    return (np.concatenate([rec.points, np.zeros((len(rec), k, 3), np.float32)], 1),
            np.concatenate([rec.valid, np.zeros((len(rec), k), bool)], 1))


def stacked_frames(rec: Recording, t: int, max_points: int) -> Frame:
    """The whole recording as stacked frames with ``max_points`` point slots, padded to ``t``
    frames with its last frame (the mask is ``np.arange(t) < len(rec)``)."""
    pts, val = pad_points(rec, max_points)
    frames = dataclasses.replace(rec.stacked(), points=pts, valid=val)
    return pad_frames(frames, t)[0]
