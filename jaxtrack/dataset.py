"""Recordings held in host memory (numpy): what the simulator and the MCAP reader produce
and what ``Tracker.run``, ``jaxtrack tune`` and the metrics read. ``Recording.frame`` and
``Recording.stacked`` give the device-side ``types.Frame`` the step takes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .types import Frame


@dataclass
class GroundTruth:
    """Per-frame truth of O simulated objects (numpy, host side).

    Attributes:
      ids (O,) int: object ids; names: tuple of O names.
      center (T,O,3): true centre (e.g. the sphere's centre).
      visible_centroid (T,O,3): centroid of the object's points the cameras see (NaN
        where none are seen) — what a depth tracker can measure at best.
      velocity (T,O,3): true velocity of the centre.
      n_visible (T,O) int: number of pixels that see the object.
      present (T,O) bool: the object is in the scene (inside the workspace).
      n_visible_camera (T,O,C) int or None: n_visible split by camera (simulator only).
    """

    ids: np.ndarray
    names: tuple
    center: np.ndarray
    visible_centroid: np.ndarray
    velocity: np.ndarray
    n_visible: np.ndarray
    present: np.ndarray
    n_visible_camera: Optional[np.ndarray] = None


@dataclass
class Recording:
    """A recording held in host memory (numpy), simulated or read from MCAP.

    Attributes:
      stamps (T,) float64 seconds since ``start_ns``; start_ns: int absolute ns of t=0.
      joint_names: tuple of J names; joints (T,J) float32.
      depth (T,C,H,W) float32 metres or None; intrinsics (C,4); extrinsics (C,4,4)
        camera-to-base; camera_frames: tuple of C frame ids; camera_valid (T,C) bool or None.
      points (T,N,3) float32 base frame and valid (T,N) bool, or None.
      base_frame: name of the robot base frame.
      truth: GroundTruth or None.
      meta: free-form dict (scenario name, seed, source file, ...).
      camera_stamps (T,C) float64 seconds since ``start_ns`` or None: each camera's capture
        time of the image it delivered in tick ``i`` (NaN: no new image in that tick; its
        ``camera_valid`` is False). None for a synchronised rig (every camera at ``stamps``).
    """

    stamps: np.ndarray
    joint_names: tuple
    joints: np.ndarray
    depth: Optional[np.ndarray] = None
    intrinsics: Optional[np.ndarray] = None
    extrinsics: Optional[np.ndarray] = None
    camera_frames: tuple = ()
    camera_valid: Optional[np.ndarray] = None
    points: Optional[np.ndarray] = None
    valid: Optional[np.ndarray] = None
    base_frame: str = "base_link"
    start_ns: int = 0
    truth: Optional[GroundTruth] = None
    meta: dict = field(default_factory=dict)
    camera_stamps: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(len(self.stamps))

    def frame(self, i: int) -> Frame:
        """Frame ``i`` as numpy arrays (jax converts them on the way into the step)."""
        return Frame(
            stamp=np.float32(self.stamps[i]),
            joints=np.asarray(self.joints[i], np.float32),
            depth=None if self.depth is None else self.depth[i],
            intrinsics=None if self.depth is None else np.asarray(self.intrinsics, np.float32),
            extrinsics=None if self.depth is None else np.asarray(self.extrinsics, np.float32),
            camera_valid=None if self.depth is None else (
                np.ones(self.depth.shape[1], bool) if self.camera_valid is None else self.camera_valid[i]),
            points=None if self.points is None else self.points[i],
            valid=None if self.points is None else self.valid[i],
        )

    def frames(self):
        for i in range(len(self)):
            yield self.frame(i)

    def stacked(self, start: int = 0, stop: Optional[int] = None) -> Frame:
        """Frames ``start:stop`` stacked on a leading time axis, for ``Tracker.run``."""
        sl = slice(start, stop)
        t = len(self.stamps[sl])
        has_depth = self.depth is not None
        return Frame(
            stamp=np.asarray(self.stamps[sl], np.float32),
            joints=np.asarray(self.joints[sl], np.float32),
            depth=self.depth[sl] if has_depth else None,
            intrinsics=np.broadcast_to(np.asarray(self.intrinsics, np.float32), (t,) + np.shape(self.intrinsics)) if has_depth else None,
            extrinsics=np.broadcast_to(np.asarray(self.extrinsics, np.float32), (t,) + np.shape(self.extrinsics)) if has_depth else None,
            camera_valid=(np.ones((t, self.depth.shape[1]), bool) if self.camera_valid is None else self.camera_valid[sl]) if has_depth else None,
            points=None if self.points is None else self.points[sl],
            valid=None if self.points is None else self.valid[sl],
        )
