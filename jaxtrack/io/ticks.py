"""The streaming tick assembler behind ``FrameIterator``: one method per message kind, the
master clock and the per-camera selection of ``jaxtrack.io.policy``, and the Frame builder.

State kept between messages (bounded: a few messages per camera, a window of joint states,
CameraInfo per frame id): the held messages of every camera / cloud topic, the pending tick
stamps, the watermark (newest sensor capture stamp seen), joint states, intrinsics, truth.
"""

from __future__ import annotations

import bisect
from collections import OrderedDict, deque
from typing import Optional

import numpy as np

from ..types import Frame
from . import ros2
from .assemble import _DEFAULT_INTRINSICS, _MAX_JUMP_NS, _SILENT_S, FrameInfo, _warn
from .errors import MessageDecodeError, TopicError
from .policy import Held, MasterClock, select

__all__ = ["TickAssembler"]

_MAX_HELD = 64  # messages held per camera while they wait for a tick


def _intrinsics_for(infos: dict, frame: str, stamp: int):
    d = infos.get(frame)
    if d is None:
        return None
    k = d.get(stamp)
    if k is None:
        k = min(d.items(), key=lambda kv: abs(kv[0] - stamp))[1]
    return k


class TickAssembler:
    """Feeds on decoded messages (``feed``) and yields ``(Frame, FrameInfo)`` per tick."""

    def __init__(self, it):
        self.it, o = it, it.options
        self.src = it.source
        self.st = it.stats
        self.n_cam = it.num_cameras
        self.n_src = it.num_cameras + len(it.cloud_topics)
        _, self.h, self.w = it.shape
        self.age, self.lead, self.delay = it.max_age_ns, it.lead_ns, it.max_delay_ns
        self.held = [deque() for _ in range(self.n_src)]
        self.free = [[] for _ in range(self.n_src)]  # image buffers of pruned messages, reused
        self.seen = [None] * self.n_src  # newest accepted capture stamp per source
        self.last_stamp: dict = {}
        self.infos: dict = {}
        self.last_intr: dict = {}
        self.joints: deque = deque()  # (stamp_ns, (J,) float64), sorted
        self.joint_map: dict = {}
        self.truth: dict = {}
        self.watermark = self.latest_joint = self.latest_truth = self.last_emitted = None
        self.pending: list = []
        self.clock = MasterClock(it.period_ns, it.master_slot, self.delay)
        self.warned: set = set()
        self.done = False
        self.start_at = self.stop_at = None
        self.opts = o

    def roles(self) -> dict:
        it = self.it
        role = {t: ("image", i) for i, t in enumerate(it.camera_topics)}
        role.update({t: ("cloud", it.num_cameras + i) for i, t in enumerate(it.cloud_topics)})
        role.update({t: ("info", None) for t in it.info_topics})
        if it.joint_topic:
            role[it.joint_topic] = ("joint", None)
        if "/tf" in it.tf_topics:
            role["/tf"] = ("tf", None)
        if it.truth_topic:
            role[it.truth_topic] = ("truth", None)
        return role

    # -- messages ---------------------------------------------------------------------------

    def feed(self, info, role, data):
        kind, slot = role
        try:
            msg = self.it._decode(info, data)
        except MessageDecodeError as exc:
            if kind not in ("image", "cloud", "joint", "info"):
                raise
            self._corrupt(slot, info.topic, exc)
            return ()
        getattr(self, "on_" + kind)(slot, msg, info.topic)
        return self.drain()

    def _corrupt(self, slot, topic, exc) -> None:
        self.st.corrupt += 1
        if slot is not None:
            self.st.sources[slot].corrupt += 1
        _warn(self.warned, ("corrupt", topic), f"{self.src.path}: topic {topic!r}: a message could not be used "
                                               f"({exc}); its camera is masked for that tick, counted in stats.corrupt")

    def _accept(self, slot: int, stamp: int, topic: str) -> bool:
        """Stamp checks of a sensor message; books it in the source's stats."""
        ref = self.seen[slot] if self.seen[slot] is not None else self.watermark
        if stamp < 0 or (ref is not None and abs(stamp - ref) > _MAX_JUMP_NS):
            self.st.stamps_rejected += 1
            _warn(self.warned, ("stamp", topic), f"{self.src.path}: topic {topic!r}: capture stamp {stamp} ns is "
                                                 "not plausible (negative or a jump of more than a day); message dropped, "
                                                 "counted in stats.stamps_rejected")
            return False
        if any(h.stamp == stamp for h in self.held[slot]):
            self.st.duplicates += 1
            return False
        prev = self.last_stamp.get(topic)
        if prev is not None and stamp < prev:
            self.st.non_monotonic[topic] = self.st.non_monotonic.get(topic, 0) + 1
            _warn(self.warned, ("nm", topic), f"{self.src.path}: topic {topic!r}: header stamps go backwards "
                                              f"({stamp} after {prev} ns); counted in stats.non_monotonic")
        self.last_stamp[topic] = stamp if prev is None else max(prev, stamp)
        if self.last_emitted is not None and stamp <= self.last_emitted + self.lead:
            self.st.late += 1
        gap = self.st.sources[slot].received(stamp)
        if gap > _SILENT_S:
            self._silent(topic, gap, stamp - int(gap * 1e9))
        self.seen[slot] = stamp if self.seen[slot] is None else max(self.seen[slot], stamp)
        self.watermark = stamp if self.watermark is None else max(self.watermark, stamp)
        return True

    def _silent(self, topic, gap_s, since_ns) -> None:
        if topic not in self.st.silent:
            self.st.silent.append(topic)
        t0 = self.it.start_ns if self.it.start_ns is not None else since_ns
        _warn(self.warned, ("silent", topic), f"{self.src.path}: camera topic {topic!r} was silent for {gap_s:.2f} s "
                                              f"(from t = {(since_ns - t0) * 1e-9:.2f} s); masked while stale")

    def _hold(self, slot: int, item: Held) -> None:
        buf = self.held[slot]
        if not buf or item.stamp >= buf[-1].stamp:
            buf.append(item)
        else:
            buf.insert(bisect.bisect([h.stamp for h in buf], item.stamp), item)
        while len(buf) > _MAX_HELD:  # no tick yet (the master has not started): bounded memory
            self.st.sources[slot].superseded += int(not buf.popleft().used)
        self._ticks(self.clock.on_message(slot, item.stamp) + self.clock.advance(self.watermark))

    def _too_big(self, h: int, w: int) -> Optional[str]:
        if h * w == 0:
            return f"{h}x{w} (empty)"
        if h * w > self.opts.max_pixels:
            return f"{h}x{w} exceeds max_pixels={self.opts.max_pixels}"
        return None

    def on_image(self, slot, msg, topic) -> None:
        if not self._accept(slot, msg.stamp_ns, topic):
            return
        data = None
        bad = self._too_big(msg.height, msg.width)
        try:
            if bad:
                raise MessageDecodeError(f"image {bad}")
            free = self.free[slot]
            out = free.pop() if free else np.empty((self.h, self.w), np.float32)
            if msg.height < self.h or msg.width < self.w:
                out.fill(0.0)
            lost = 0
            if msg.height > self.h or msg.width > self.w:
                lost = msg.height * msg.width - min(msg.height, self.h) * min(msg.width, self.w)
                _warn(self.warned, ("crop", topic), f"{self.src.path}: topic {topic!r}: {msg.height}x{msg.width} image "
                                                    f"is larger than the capacity {self.h}x{self.w}; cropped, counted "
                                                    "in pixels_dropped")
                full = ros2.depth_image(msg, self.opts.depth_scale)
                hh, ww = min(msg.height, self.h), min(msg.width, self.w)
                out[:hh, :ww] = full[:hh, :ww]
            else:
                ros2.depth_image(msg, self.opts.depth_scale, out=out)
            data = (out, lost)
        except MessageDecodeError as exc:
            self._corrupt(slot, topic, exc)
        self._hold(slot, Held(msg.stamp_ns, msg.frame_id, data))

    def on_cloud(self, slot, msg, topic) -> None:
        if not self._accept(slot, msg.stamp_ns, topic):
            return
        data = None
        try:
            if msg.height * msg.width > self.opts.max_pixels:
                raise MessageDecodeError(f"cloud of {msg.height}x{msg.width} points exceeds max_pixels")
            xyz, fin = ros2.cloud_xyz(msg)
            data = xyz[fin]
        except MessageDecodeError as exc:
            self._corrupt(slot, topic, exc)
        self._hold(slot, Held(msg.stamp_ns, msg.frame_id, data))

    def on_info(self, slot, msg, topic) -> None:
        k = msg.intrinsics.astype(np.float32)
        if not np.all(np.isfinite(k)):
            self._corrupt(None, topic, MessageDecodeError("non-finite intrinsics"))
            return
        d = self.infos.setdefault(msg.frame_id, OrderedDict())
        d[msg.stamp_ns] = k
        while len(d) > 64:
            d.popitem(last=False)

    def on_joint(self, slot, msg, topic) -> None:
        idx = self.joint_map.get(msg.names)
        if idx is None:
            idx = self.joint_map[msg.names] = self.it._joint_index(msg.names)
        stamp = msg.stamp_ns
        if len(msg.position) != len(msg.names) or not np.all(np.isfinite(msg.position[idx])) or stamp < 0:
            self.st.joints_invalid += 1
            _warn(self.warned, "joints", f"{self.src.path}: topic {topic!r}: joint state with non-finite, missing "
                                         "positions or a bad stamp dropped (the valid states around it are used); "
                                         "counted in stats.joints_invalid")
            return
        q = msg.position[idx]
        js = self.joints
        if js and stamp <= js[-1][0]:
            if stamp == js[-1][0]:
                js[-1] = (stamp, q)
            else:
                js.insert(bisect.bisect([j[0] for j in js], stamp), (stamp, q))
        else:
            js.append((stamp, q))
        self.latest_joint = stamp if self.latest_joint is None else max(self.latest_joint, stamp)

    def on_tf(self, slot, msg, topic) -> None:
        for t in msg:
            self.it.tf.add(t, static=False)

    def on_truth(self, slot, msg, topic) -> None:
        ts = int(msg["stamp_ns"])
        if self.last_emitted is None or ts > self.last_emitted:
            self.truth[ts] = msg
        self.latest_truth = ts if self.latest_truth is None else max(self.latest_truth, ts)

    # -- ticks ----------------------------------------------------------------------------------

    def _ticks(self, new: list) -> None:
        o = self.opts
        for t in new:
            if self.start_at is None:
                self.start_at = t + int(round((o.start or 0.0) * 1e9))
                if o.duration is not None:
                    self.stop_at = self.start_at + int(round(o.duration * 1e9))
            self.pending.append(t)

    def _ready(self, t: int, picks) -> bool:
        wm = self.watermark
        if wm is not None and wm > t + self.lead + self.delay:
            return True
        if any(s is None or s <= t + self.lead for s in self.seen):
            return False
        newest = t
        for c in range(self.n_src):
            p = picks[c]
            if p is None:
                continue
            item = self.held[c][p]
            newest = max(newest, item.stamp)
            if c < self.n_cam and item.data is not None:
                d = self.infos.get(item.frame_id)
                if d is None or (item.stamp not in d and next(reversed(d)) < item.stamp):
                    return False
        if self.it.joint_topic and (self.latest_joint is None or self.latest_joint < newest):
            return False
        return not (self.it.truth_topic and (self.latest_truth is None or self.latest_truth < t))

    def _picks(self, t: int) -> list:
        return [select(self.held[s], t, self.age, self.lead) for s in range(self.n_src)]

    def drain(self, final: bool = False):
        while self.pending and not self.done:
            t = self.pending[0]
            picks = self._picks(t)
            if not (final or self._ready(t, picks)):
                return
            self.pending.pop(0)
            out = self._emit(t, picks)
            if out is not None:
                yield out

    def finish(self):
        self._ticks(self.clock.finish(self.watermark))
        yield from self.drain(final=True)

    def finish_stats(self) -> None:
        for s, ss in enumerate(self.st.sources):
            for h in self.held[s]:
                ss.superseded += int(not h.used)
            self.held[s].clear()
            ss.finish(self.it.period_ns, self.watermark)
            if self.watermark is not None and ss.last_ns is not None and (self.watermark - ss.last_ns) * 1e-9 > _SILENT_S:
                self._silent(ss.topic, (self.watermark - ss.last_ns) * 1e-9, ss.last_ns)

    def _take(self, t: int, picks, count: bool) -> list:
        """The chosen Held per source (None = masked), booked and pruned."""
        chosen = []
        for s in range(self.n_src):
            buf, p, ss = self.held[s], picks[s], self.st.sources[s]
            item = None if p is None else buf[p]
            if count:
                if item is None or item.data is None:
                    ss.masked += 1
                    if s < self.n_cam:
                        self.st.camera_missing[s] += 1
                elif item.used:
                    ss.reused += 1
                else:
                    ss.used += 1
                    ss.phase_sample(item.stamp - t, self.it.period_ns)
            reused = item is not None and item.used
            if item is not None:
                item.used = True
            keep_from = p if p is not None else bisect.bisect_left([h.stamp for h in buf], t - self.age)
            for _ in range(keep_from):
                gone = buf.popleft()
                ss.superseded += int(not gone.used)
                if s < self.n_cam and gone.data is not None and len(self.free[s]) < 4:
                    self.free[s].append(gone.data[0])  # its buffer takes a later image
            chosen.append(None if item is None or item.data is None else (item, reused))
        return chosen

    def _truth_at(self, t: int):
        """The ground-truth record stamped nearest to ``t`` within ``tolerance`` (None)."""
        near = [s for s in self.truth if abs(s - t) <= self.lead]
        return self.truth.pop(min(near, key=lambda s: abs(s - t))) if near else None

    def _interp(self, stamp: int):
        """Joints at ``stamp`` (float32) and whether they were held; (None, True) without any."""
        js = self.joints
        if not js:
            return None, True
        stamps = [j[0] for j in js]
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            return js[i][1].astype(np.float32), False
        if i == 0 or i == len(stamps):
            return js[min(i, len(stamps) - 1)][1].astype(np.float32), True
        (s0, q0), (s1, q1) = js[i - 1], js[i]
        return (q0 + (stamp - s0) / (s1 - s0) * (q1 - q0)).astype(np.float32), False

    def _emit(self, t: int, picks):
        if self.stop_at is not None and t >= self.stop_at:
            self.done = True
            return None
        counted = t >= self.start_at
        chosen = self._take(t, picks, counted)
        self.last_emitted = t if self.last_emitted is None else max(self.last_emitted, t)
        for old in [s for s in self.truth if s < t - self.lead]:
            del self.truth[old]
        if not counted:
            return None
        need_joints = bool(self.it.joint_names) and self.it.joint_topic is not None
        q, held = self._interp(t) if need_joints else (np.zeros(len(self.it.joint_names), np.float32), False)
        if q is None:
            self.st.frames_skipped += 1
            _warn(self.warned, "nojoints", f"{self.src.path}: frame(s) before the first valid joint state skipped; "
                                           "counted in stats.frames_skipped")
            return None
        frame, info = self._build(t, chosen, q, held and need_joints)
        while len(self.joints) > 2 and self.joints[1][0] <= t - self.age - self.lead:
            self.joints.popleft()
        return frame, info

    def _cameras(self, t: int, chosen):
        it, c = self.it, self.n_cam
        depth = np.empty((c, self.h, self.w), np.float32)
        valid, reused = np.zeros(c, bool), np.zeros(c, bool)
        cam_ns = np.full(c, -1, np.int64)
        intr = np.tile(_DEFAULT_INTRINSICS, (c, 1))
        extr = np.tile(np.eye(4, dtype=np.float32), (c, 1, 1))
        dropped = 0
        for i in range(c):
            ch = chosen[i]
            frame_id = ch[0].frame_id if ch else it.camera_frames[i]
            if ch is not None:
                item, reused[i] = ch
                depth[i], lost = item.data
                dropped += 0 if reused[i] else lost
                valid[i], cam_ns[i] = True, item.stamp
                k = _intrinsics_for(self.infos, frame_id, item.stamp)
                if k is None:
                    raise TopicError(f"{self.src.path}: no sensor_msgs/msg/CameraInfo with frame_id {frame_id!r} for "
                                     f"depth topic {it.camera_topics[i]!r}; CameraInfo topics: {it.info_topics or 'none'}")
                self.last_intr[frame_id] = k
            else:
                depth[i] = 0.0
                k = self.last_intr.get(frame_id)
            if k is not None:
                intr[i] = k
            extr[i] = it.extrinsic(frame_id, item.stamp if ch is not None else t)
        return depth, valid, reused, cam_ns, intr, extr, dropped

    def _clouds(self, t: int, chosen, index: int):
        it, cap = self.it, self.it.max_points
        points, valid = np.zeros((cap, 3), np.float32), np.zeros(cap, bool)
        cloud_ns = np.full(len(it.cloud_topics), -1, np.int64)
        k = dropped = 0
        for s, ch in enumerate(chosen[self.n_cam:]):
            if ch is None:
                continue
            item = ch[0]
            cloud_ns[s] = item.stamp
            m = it.extrinsic(item.frame_id, item.stamp)
            xyz = item.data @ m[:3, :3].T + m[:3, 3]
            take = min(len(xyz), cap - k)
            points[k:k + take], valid[k:k + take] = xyz[:take], True
            dropped += len(xyz) - take
            k += take
        if dropped:
            _warn(self.warned, "points", f"{self.src.path}: cloud points beyond the capacity max_points={cap} dropped "
                                         f"({dropped} in frame {index}); counted in FrameInfo.points_dropped / "
                                         "stats.points_dropped")
        return points, valid, cloud_ns, dropped

    def _build(self, t: int, chosen, q, held: bool):
        it, st = self.it, self.st
        if it.start_ns is None:
            it.start_ns = t
        rel = lambda ns: np.float32((np.asarray(ns, np.int64) - it.start_ns) * 1e-9)  # noqa: E731
        idx = st.frames
        c = self.n_cam
        cams = self._cameras(t, chosen) if c else None
        clouds = self._clouds(t, chosen, idx) if it.cloud_topics else None
        cam_t = np.where(cams[1], cams[3], t) if c else None
        cam_q = None
        if c and self.opts.camera_joints:
            cam_q = np.stack([self._interp(int(s))[0] if len(self.joints) else q for s in cam_t]).astype(np.float32)
        frame = Frame(
            stamp=rel(t), joints=q,
            depth=cams[0] if c else None, intrinsics=cams[4] if c else None, extrinsics=cams[5] if c else None,
            camera_valid=cams[1] if c else None,
            points=clouds[0] if clouds else None, valid=clouds[1] if clouds else None,
            camera_stamp=rel(cam_t).astype(np.float32) if c else None, camera_joints=cam_q,
        )
        pix = cams[6] if c else 0
        pts = clouds[3] if clouds else 0
        info = FrameInfo(idx, t, cams[3] if c else np.zeros(0, np.int64), cams[1].copy() if c else np.zeros(0, bool),
                         clouds[2] if clouds else np.zeros(0, np.int64), pix, pts, held, self._truth_at(t),
                         cams[2] if c else np.zeros(0, bool))
        st.frames += 1
        st.joints_held += int(held)
        st.points_dropped += pts
        st.pixels_dropped += pix
        return frame, info
