"""Whole recordings into host memory: ``read_recording`` stacks the frames of
``iter_frames`` into a ``jaxtrack.Recording`` (numpy), with ground truth when present."""

from __future__ import annotations

import json
from typing import Optional, Sequence

import numpy as np

from ..dataset import GroundTruth, Recording
from .assemble import ReadOptions, iter_frames
from .errors import MessageDecodeError, TopicError

__all__ = ["read_recording"]


def _truth_from_json(obj: dict) -> dict:
    def arr(v, dt=np.float64):
        return np.array([[np.nan if x is None else x for x in row] if isinstance(row, list) else
                         (np.nan if row is None else row) for row in v], dt)

    return {
        "ids": np.asarray(obj["ids"], np.int64), "names": tuple(obj["names"]),
        "center": arr(obj["center"]).reshape(-1, 3),
        "visible_centroid": arr(obj["visible_centroid"]).reshape(-1, 3),
        "velocity": arr(obj["velocity"]).reshape(-1, 3),
        "n_visible": np.asarray(obj["n_visible"], np.int64),
        "present": np.asarray(obj["present"], bool),
    }


class _Grow:
    """Append rows into a preallocated array that doubles when full."""

    def __init__(self, shape, dtype, cap):
        self.a = np.zeros((max(cap, 1),) + tuple(shape), dtype)
        self.n = 0

    def add(self, row):
        if self.n == len(self.a):
            self.a = np.concatenate([self.a, np.zeros_like(self.a)])
        self.a[self.n] = row
        self.n += 1

    def get(self):
        return self.a[:self.n]


def read_recording(path, robot=None, options: Optional[ReadOptions] = None, **kw) -> Recording:
    """Read a whole recording into a host-side ``Recording`` (numpy arrays), e.g. for
    ``Tracker.run`` via ``Recording.stacked()`` or for ``vmap`` over recordings.

    Accepts the arguments of ``iter_frames``. Per-camera capture stamps (seconds since
    ``start_ns``, NaN where a camera was masked) are in ``meta["camera_stamps"]`` (T, C). Ground truth written by ``write_recording``
    comes back in ``Recording.truth``. Extrinsics are the first frame's; if they change
    over the recording, ``meta["extrinsics_per_frame"]`` holds (T, C, 4, 4).

    Raises:
      JaxtrackIOError (subclasses): see ``iter_frames``; TopicError when no frame results.
    """
    it = iter_frames(path, robot, options, **kw)
    est = max([it.source.topics[t].count for t in it.camera_topics + it.cloud_topics] + [1])
    c, h, w = it.shape
    depth = _Grow((c, h, w), np.float32, est) if c else None
    cam_valid = _Grow((c,), bool, est) if c else None
    extr = _Grow((c, 4, 4), np.float32, est) if c else None
    joints = _Grow((len(it.joint_names),), np.float32, est)
    pts = _Grow((it.max_points, 3), np.float32, est) if it.cloud_topics else None
    val = _Grow((it.max_points,), bool, est) if it.cloud_topics else None
    stamps_ns, truths, cam_stamps = [], [], []
    intr = None
    for frame, info in it:
        stamps_ns.append(info.stamp_ns)
        cam_stamps.append(np.where(info.camera_valid, info.camera_stamps_ns, -1))
        joints.add(frame.joints)
        if c:
            depth.add(frame.depth)
            cam_valid.add(frame.camera_valid)
            extr.add(frame.extrinsics)
            if intr is None:
                intr = frame.intrinsics.copy()
                have = frame.camera_valid.copy()
            else:
                new = frame.camera_valid & ~have
                intr[new] = frame.intrinsics[new]
                have |= frame.camera_valid
        if pts is not None:
            pts.add(frame.points)
            val.add(frame.valid)
        truths.append(info.truth)
    if not stamps_ns:
        raise TopicError(f"{it.source.path}: no frame could be assembled from topics "
                         f"{it.camera_topics + it.cloud_topics}")
    start = stamps_ns[0]
    meta = {}
    if it.recording_meta.get("meta"):
        try:
            meta.update(json.loads(it.recording_meta["meta"]))
        except ValueError:
            pass
    meta.update(source=str(it.source.path), read_stats=it.stats.as_dict(),
                camera_topics=list(it.camera_topics), cloud_topics=list(it.cloud_topics))
    if c:
        cs = np.asarray(cam_stamps, np.int64)
        meta["camera_stamps"] = np.where(cs >= 0, (cs - start) * 1e-9, np.nan)
    ex = extr.get() if c else None
    if c and len(ex) > 1 and not np.allclose(ex, ex[:1], atol=1e-6):
        meta["extrinsics_per_frame"] = ex.copy()
    truth = None
    if any(t is not None for t in truths):
        truth = _stack_truth(truths)
    return Recording(
        stamps=(np.asarray(stamps_ns, np.int64) - start) * 1e-9,
        joint_names=tuple(it.joint_names),
        joints=joints.get(),
        depth=depth.get() if c else None,
        intrinsics=intr if c else None,
        extrinsics=ex[0].copy() if c else None,
        camera_frames=tuple(it.camera_frames),
        camera_valid=cam_valid.get() if c else None,
        points=pts.get() if pts is not None else None,
        valid=val.get() if val is not None else None,
        base_frame=it.base_frame,
        start_ns=int(start),
        truth=truth,
        meta=meta,
    )


def _stack_truth(truths: Sequence[Optional[dict]]) -> GroundTruth:
    first = _truth_from_json(next(t for t in truths if t is not None))
    o = len(first["ids"])
    t_len = len(truths)
    out = {
        "center": np.full((t_len, o, 3), np.nan), "visible_centroid": np.full((t_len, o, 3), np.nan),
        "velocity": np.full((t_len, o, 3), np.nan), "n_visible": np.zeros((t_len, o), np.int64),
        "present": np.zeros((t_len, o), bool),
    }
    for i, t in enumerate(truths):
        if t is None:
            continue
        d = _truth_from_json(t)
        if len(d["ids"]) != o or not np.array_equal(d["ids"], first["ids"]):
            raise MessageDecodeError(f"ground truth object ids change at frame {i}: {d['ids']} vs {first['ids']}")
        for k in out:
            out[k][i] = d[k]
    return GroundTruth(ids=first["ids"], names=first["names"], **out)
