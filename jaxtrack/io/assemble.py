"""Frame assembly: ROS 2 messages -> one fixed-shape ``jaxtrack.Frame`` per tick.

Streaming, in constant memory: messages arrive in log-time order; each depth image or
point cloud is decoded straight into the pending tick whose anchor stamp is within
``tolerance`` of its header stamp (a new tick opens otherwise). A tick is emitted, in stamp
order, when every source has filled it or when the sensors have moved ``max_delay`` past
it (a camera that did not deliver is masked in ``camera_valid``), and once a joint state at
or after its stamp has arrived (or ``max_delay`` passed) so joints can be interpolated.

Topics are given by argument or found by type (depth ``sensor_msgs/msg/Image`` with a depth
encoding; ``PointCloud2``; ``JointState``; ``/tf_static`` + ``/tf``). CameraInfo is paired with
its image by ``frame_id`` and stamp (exact stamp if present, else the nearest one of that
frame). Extrinsics come from TF chained to the base frame, or from ``extrinsics=`` given
per camera frame or topic (overriding TF).

Shapes: C cameras padded to H x W (images smaller than the capacity are padded with 0 =
invalid; larger ones are cropped and the lost pixels counted); P cloud points (finite points
of all clouds, in the base frame, padded; overflow counted); J robot joints.
"""

from __future__ import annotations

import bisect
import json
import warnings
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Iterator, Optional, Sequence

import numpy as np

from . import ros2
from .errors import JaxtrackIOError, JointMappingError, MessageDecodeError, TopicError
from .reader import McapSource, natural_key, open_source
from .tf import TFBuffer
from ..types import Frame, GroundTruth, Recording

__all__ = ["FrameInfo", "ReadStats", "FrameIterator", "iter_frames", "read_recording",
           "TRUTH_TOPIC", "TRUTH_SCHEMA_NAME", "RECORDING_METADATA"]

TRUTH_TOPIC = "/jaxtrack/ground_truth"
TRUTH_SCHEMA_NAME = "jaxtrack.GroundTruth"
RECORDING_METADATA = "jaxtrack.recording"
_DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_DEFAULT_INTRINSICS = np.array([1.0, 1.0, 0.0, 0.0], np.float32)


@dataclass
class FrameInfo:
    """Host-side facts about one emitted frame.

    Attributes:
      index: frame number; stamp_ns: absolute stamp (ns) of the tick (``Frame.stamp`` is
        ``(stamp_ns - first stamp_ns) * 1e-9`` as float32).
      camera_stamps_ns (C,) int64: each camera's image stamp, -1 where missing.
      camera_valid (C,) bool; cloud_stamps_ns (S,) int64 per cloud topic, -1 where missing.
      pixels_dropped: pixels cropped off images larger than the capacity.
      points_dropped: finite cloud points beyond the point capacity.
      joints_held: joints were held (not interpolated): the frame is outside the joint stream.
      truth: the ground-truth record of this stamp (dict) or None.
    """

    index: int
    stamp_ns: int
    camera_stamps_ns: np.ndarray
    camera_valid: np.ndarray
    cloud_stamps_ns: np.ndarray
    pixels_dropped: int = 0
    points_dropped: int = 0
    joints_held: bool = False
    truth: Optional[dict] = None


@dataclass
class ReadStats:
    """Running totals over a read (``FrameIterator.stats``)."""

    frames: int = 0
    messages: int = 0
    camera_missing: list = field(default_factory=list)  # per camera: frames masked
    non_monotonic: dict = field(default_factory=dict)  # topic -> stamps going backwards
    late_dropped: int = 0  # sensor messages older than an already emitted frame
    duplicates: int = 0  # second message of a source for the same stamp
    unmatched_ticks: int = 0  # ticks without the reference camera (dropped)
    pixels_dropped: int = 0
    points_dropped: int = 0
    joints_held: int = 0

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, list) else dict(v) if isinstance(v, dict) else v)
                for k, v in self.__dict__.items()}


class _Tick:
    __slots__ = ("anchor", "depth", "stamps", "frames", "clouds", "pixels_dropped")

    def __init__(self, anchor, n_cam, n_cloud, h, w):
        self.anchor = anchor
        self.depth = np.zeros((n_cam, h, w), np.float32) if n_cam else None
        self.stamps = np.full(n_cam + n_cloud, -1, np.int64)
        self.frames = [None] * (n_cam + n_cloud)
        self.clouds = [None] * n_cloud
        self.pixels_dropped = 0


def _joint_names(robot) -> Optional[tuple]:
    if robot is None:
        return None
    if isinstance(robot, (list, tuple)):
        return tuple(str(n) for n in robot)
    names = getattr(robot, "joint_names", None)
    if names is None:
        raise TypeError(f"robot must have .joint_names or be a list of joint names, got {type(robot).__name__}")
    return tuple(names)


def _capacities(config):
    if config is None:
        return None
    if isinstance(config, tuple):  # (Config, Params) from load_config
        config = config[0]
    return config


class FrameIterator:
    """Iterator of ``(Frame, FrameInfo)`` over a recording; see ``iter_frames``.

    Attributes (set on construction, before iterating):
      source: the McapSource; camera_topics, cloud_topics, joint_topic; camera_frames;
      joint_names: the J names in Frame.joints order; base_frame; shape (C, H, W);
      max_points: P; start_ns: absolute stamp of frame 0 (after the first frame);
      stats: ReadStats, updated while iterating.
    """

    def __init__(self, path, robot=None, *, config=None, camera_topics=None, cloud_topics=None,
                 joint_topic=None, tf_topics=("/tf_static", "/tf"), base_frame=None,
                 extrinsics=None, tolerance=0.005, max_delay=0.1, reference_camera=None,
                 depth_scale=0.001, image_shape=None, max_points=None, progress=False,
                 truth_topic=TRUTH_TOPIC):
        self.source: McapSource = open_source(path, progress=progress)
        src = self.source
        self.tolerance_ns = int(round(tolerance * 1e9))
        self.max_delay_ns = int(round(max_delay * 1e9))
        self.depth_scale = float(depth_scale)
        self.stats = ReadStats()
        self.start_ns: Optional[int] = None
        meta = src.metadata.get(RECORDING_METADATA, {})
        self.recording_meta = meta
        cfg = _capacities(config)

        # ---- topics -------------------------------------------------------------------
        if camera_topics is None:
            if meta.get("camera_topics"):
                camera_topics = json.loads(meta["camera_topics"])
            else:
                camera_topics = []
                for t in src.topics_of_type(ros2.IMAGE):
                    if src.topics[t].count == 0:
                        continue
                    msg = self._decode(*src.first_message(t)[::2])
                    if msg.encoding in _DEPTH_ENCODINGS:
                        camera_topics.append(t)
        self.camera_topics = [str(t) for t in camera_topics]
        for t in self.camera_topics:
            src.require(t, ros2.IMAGE)
        if cloud_topics is None:
            cloud_topics = [t for t in src.topics_of_type(ros2.POINT_CLOUD2) if src.topics[t].count]
        self.cloud_topics = [str(t) for t in cloud_topics]
        for t in self.cloud_topics:
            src.require(t, ros2.POINT_CLOUD2)
        if not self.camera_topics and not self.cloud_topics:
            raise TopicError(f"{src.path}: no depth Image (16UC1/32FC1) or PointCloud2 topic; {src.info_hint()}",
                             details=src.describe())
        self.info_topics = src.topics_of_type(ros2.CAMERA_INFO) if self.camera_topics else []
        self.tf_topics = [t for t in tf_topics if t in src.topics]
        for t in self.tf_topics:
            if src.topics[t].type != ros2.TF_MESSAGE:
                raise TopicError(f"{src.path}: topic {t!r} has type {src.topics[t].type!r}, expected {ros2.TF_MESSAGE!r}")
        self.truth_topic = truth_topic if truth_topic in src.topics and src.topics[truth_topic].count else None

        needed = _joint_names(robot)
        if joint_topic is None:
            js = [t for t in src.topics_of_type(ros2.JOINT_STATE) if src.topics[t].count]
            if len(js) > 1:
                js = [t for t in js if t.endswith("joint_states")] or js
            joint_topic = js[0] if js else None
        elif joint_topic is not False:
            src.require(joint_topic, ros2.JOINT_STATE)
        self.joint_topic = joint_topic or None
        if self.joint_topic is None:
            if needed:
                raise JointMappingError(
                    f"{src.path}: the robot needs joints {list(needed)} but the recording has no "
                    f"{ros2.JOINT_STATE} topic (or pass --no-robot); {src.info_hint()}", details=src.describe())
            self.joint_names = () if needed is None else needed
        else:
            first = self._decode(*src.first_message(self.joint_topic)[::2])
            self.joint_names = tuple(first.names) if needed is None else needed
            self._joint_index(first.names)  # fail early, listing both
        self.base_frame = base_frame or getattr(robot, "base_link", None) or meta.get("base_frame")

        # ---- shapes -------------------------------------------------------------------
        self.num_cameras = len(self.camera_topics)
        firsts = [self._decode(*src.first_message(t)[::2]) for t in self.camera_topics]
        self.camera_frames = [m.frame_id for m in firsts]
        if cfg is not None and cfg.num_cameras and self.num_cameras != cfg.num_cameras:
            raise TopicError(f"{src.path}: config has num_cameras={cfg.num_cameras} but "
                             f"{self.num_cameras} depth topic(s) were selected: {self.camera_topics}")
        if image_shape is not None:
            h, w = image_shape
        elif cfg is not None and cfg.num_cameras:
            h, w = cfg.image_height, cfg.image_width
        else:
            h = max((m.height for m in firsts), default=0)
            w = max((m.width for m in firsts), default=0)
        self.shape = (self.num_cameras, int(h), int(w))
        cloud_firsts = [self._decode(*src.first_message(t)[::2]) for t in self.cloud_topics]
        self.cloud_frames = [m.frame_id for m in cloud_firsts]
        if max_points is None:
            max_points = cfg.max_points if cfg is not None and cfg.max_points else \
                sum(m.height * m.width for m in cloud_firsts)
        self.max_points = int(max_points) if self.cloud_topics else 0
        self.stats.camera_missing = [0] * self.num_cameras

        # ---- transforms ---------------------------------------------------------------
        self.tf = TFBuffer()
        if "/tf_static" in self.tf_topics:
            for info, _, data in src.iter_messages(["/tf_static"], progress=False):
                for t in self._decode(info, data):
                    self.tf.add(t, static=True)
        self._override = {}
        for key, m in (extrinsics or {}).items():
            m = np.asarray(m, np.float64)
            if m.shape != (4, 4):
                raise JaxtrackIOError(f"extrinsics[{key!r}] must be a 4x4 camera-to-base matrix, got shape {m.shape}")
            frame = key
            if key in self.camera_topics:
                frame = self.camera_frames[self.camera_topics.index(key)]
            elif key in self.cloud_topics:
                frame = self.cloud_frames[self.cloud_topics.index(key)]
            self._override[frame] = m
        if self.base_frame is None:
            roots = sorted({f for f in self.tf.frames() if f not in self.tf._parents})
            if len(roots) == 1:
                self.base_frame = roots[0]
            elif not self.tf.frames() and self._override:
                self.base_frame = "base_link"
            else:
                raise JaxtrackIOError(
                    f"{src.path}: cannot tell the base frame (TF roots: {roots or 'none'}); pass "
                    "base_frame= or a robot with .base_link")
        # fail early on a camera that cannot be connected (static TF only; /tf may come later)
        if "/tf" not in self.tf_topics:
            for f in self.camera_frames + self.cloud_frames:
                if f not in self._override:
                    self.tf.lookup(self.base_frame, f, 0)

        self.reference_camera = reference_camera
        if reference_camera is not None and not 0 <= int(reference_camera) < self.num_cameras:
            raise JaxtrackIOError(f"reference_camera={reference_camera} but there are {self.num_cameras} cameras")
        self._iterated = False
        self._gen = None

    # ------------------------------------------------------------------------------------

    def _decode(self, info, data):
        if info.type == TRUTH_SCHEMA_NAME or info.topic == getattr(self, "truth_topic", None):
            if info.encoding != "json":
                raise MessageDecodeError(f"{self.source.path}: topic {info.topic!r} has message encoding "
                                         f"{info.encoding!r}, expected 'json'")
            try:
                return json.loads(bytes(data))
            except ValueError as exc:
                raise MessageDecodeError(f"{self.source.path}: topic {info.topic!r}: invalid JSON ({exc})") from exc
        try:
            return ros2.decode(info.type, data, info.schema_data, info.encoding)
        except MessageDecodeError as exc:
            raise MessageDecodeError(f"{self.source.path}: topic {info.topic!r}: {exc}") from exc

    def _joint_index(self, names) -> np.ndarray:
        pos = {n: i for i, n in enumerate(names)}
        missing = [n for n in self.joint_names if n not in pos]
        if missing:
            raise JointMappingError(
                f"{self.source.path}: topic {self.joint_topic!r} lacks joint(s) {missing}; the robot needs "
                f"{list(self.joint_names)}; the recording has {list(names)}")
        return np.array([pos[n] for n in self.joint_names], np.int64)

    def __iter__(self):
        if self._gen is None:
            if self._iterated:
                raise RuntimeError("a FrameIterator can be iterated once; call iter_frames again")
            self._iterated = True
            self._gen = self._run()
        return self._gen

    def __next__(self):
        return next(iter(self))

    def close(self):
        if self._gen is not None:
            self._gen.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------------------------

    def _run(self) -> Iterator[tuple[Frame, FrameInfo]]:
        src, st = self.source, self.stats
        n_cam, n_cloud = self.num_cameras, len(self.cloud_topics)
        _, h, w = self.shape
        role = {}
        for i, t in enumerate(self.camera_topics):
            role[t] = ("image", i)
        for i, t in enumerate(self.cloud_topics):
            role[t] = ("cloud", n_cam + i)
        for t in self.info_topics:
            role[t] = ("info", None)
        if self.joint_topic:
            role[self.joint_topic] = ("joint", None)
        if "/tf" in self.tf_topics:
            role["/tf"] = ("tf", None)
        if self.truth_topic:
            role[self.truth_topic] = ("truth", None)

        pending: list[_Tick] = []
        last_stamp: dict[str, int] = {}
        infos: dict[str, OrderedDict] = {}
        last_intr = {f: None for f in self.camera_frames}
        joints: deque = deque()  # (stamp_ns, (J,) float64)
        joint_map = {}
        truth: dict[int, dict] = {}
        watermark = [None]  # max sensor stamp seen
        latest_joint = [None]
        latest_truth = [None]
        emitted = [None]  # stamp of the last emitted tick
        warned = set()
        ref = self.reference_camera

        def warn_once(key, text):
            if key not in warned:
                warned.add(key)
                warnings.warn(text, RuntimeWarning, stacklevel=4)

        def place(slot, stamp, frame_id):
            """The tick for (slot, stamp), or None to drop the message."""
            best, bd = None, None
            for tk in pending:
                d = abs(tk.anchor - stamp)
                if d <= self.tolerance_ns:
                    if tk.stamps[slot] == stamp:
                        st.duplicates += 1
                        return None
                    if tk.stamps[slot] < 0 and (bd is None or d < bd):
                        best, bd = tk, d
            if best is None:
                if emitted[0] is not None and stamp <= emitted[0]:
                    st.late_dropped += 1
                    warn_once("late", f"{src.path}: sensor message(s) older than an already emitted frame "
                                      f"dropped (first at stamp {stamp} ns); raise max_delay if this is frequent")
                    return None
                best = _Tick(stamp, n_cam, n_cloud, h, w)
                bisect.insort(pending, best, key=lambda t: t.anchor)
            best.stamps[slot] = stamp
            best.frames[slot] = frame_id
            return best

        def ready(tk, final):
            if final:
                return True
            wm = watermark[0]
            late = wm is not None and wm > tk.anchor + self.tolerance_ns + self.max_delay_ns
            if not (late or (tk.stamps >= 0).all()):
                return False
            if not late:  # wait for each image's CameraInfo (same stamp, or the info stream has passed it)
                for c in range(n_cam):
                    s_c = int(tk.stamps[c])
                    d = infos.get(tk.frames[c])
                    if d is None or (s_c not in d and next(reversed(d)) < s_c):
                        return False
            for lt in ((latest_joint[0],) if self.joint_topic else ()) + \
                    ((latest_truth[0],) if self.truth_topic else ()):
                if (lt is None or lt < tk.anchor) and not late:
                    return False
            return True

        def interp_joints(stamp):
            if not joints:
                return np.zeros(len(self.joint_names), np.float32), bool(self.joint_names)
            stamps = [j[0] for j in joints]
            i = bisect.bisect_left(stamps, stamp)
            if i < len(stamps) and stamps[i] == stamp:
                return joints[i][1].astype(np.float32), False
            if i == 0 or i == len(stamps):
                return joints[min(i, len(stamps) - 1)][1].astype(np.float32), True
            (s0, q0), (s1, q1) = joints[i - 1], joints[i]
            a = (stamp - s0) / (s1 - s0)
            return (q0 + a * (q1 - q0)).astype(np.float32), False

        def intrinsics_for(frame, stamp):
            d = infos.get(frame)
            if d is not None:
                k = d.get(stamp)
                if k is None:
                    k = min(d.items(), key=lambda kv: abs(kv[0] - stamp))[1]
                return k
            return None

        def emit(tk):
            stamp = int(tk.anchor if ref is None else tk.stamps[ref])
            if self.start_ns is None:
                self.start_ns = stamp
            idx = st.frames
            cam_valid = tk.stamps[:n_cam] >= 0
            intr = np.tile(_DEFAULT_INTRINSICS, (n_cam, 1))
            extr = np.tile(np.eye(4, dtype=np.float32), (n_cam, 1, 1))
            for c in range(n_cam):
                frame_id = tk.frames[c] or self.camera_frames[c]
                if cam_valid[c]:
                    k = intrinsics_for(frame_id, int(tk.stamps[c]))
                    if k is None:
                        raise TopicError(
                            f"{src.path}: no sensor_msgs/msg/CameraInfo with frame_id {frame_id!r} for depth "
                            f"topic {self.camera_topics[c]!r}; CameraInfo topics: {self.info_topics or 'none'}")
                    last_intr[frame_id] = k
                else:
                    st.camera_missing[c] += 1
                    k = last_intr.get(frame_id)
                if k is not None:
                    intr[c] = k
                extr[c] = self._extrinsic(frame_id, stamp)
            q, held = interp_joints(stamp)
            st.joints_held += int(held and bool(self.joint_names))
            points = valid = None
            pts_dropped = 0
            if n_cloud:
                points = np.zeros((self.max_points, 3), np.float32)
                valid = np.zeros(self.max_points, bool)
                k = 0
                for s in range(n_cloud):
                    cl = tk.clouds[s]
                    if cl is None:
                        continue
                    xyz, frame_id = cl
                    m = self._extrinsic(frame_id, stamp)
                    xyz = xyz @ m[:3, :3].T.astype(np.float32) + m[:3, 3].astype(np.float32)
                    take = min(len(xyz), self.max_points - k)
                    points[k:k + take] = xyz[:take]
                    valid[k:k + take] = True
                    pts_dropped += len(xyz) - take
                    k += take
                if pts_dropped:
                    warn_once("points", f"{src.path}: cloud points beyond the capacity max_points="
                                        f"{self.max_points} dropped ({pts_dropped} in frame {idx}); counted in "
                                        "FrameInfo.points_dropped / stats.points_dropped")
            st.points_dropped += pts_dropped
            st.pixels_dropped += tk.pixels_dropped
            frame = Frame(
                stamp=np.float32((stamp - self.start_ns) * 1e-9),
                joints=q,
                depth=tk.depth,
                intrinsics=intr if n_cam else None,
                extrinsics=extr if n_cam else None,
                camera_valid=cam_valid if n_cam else None,
                points=points, valid=valid,
            )
            info = FrameInfo(idx, stamp, tk.stamps[:n_cam].copy(), cam_valid.copy(), tk.stamps[n_cam:].copy(),
                             tk.pixels_dropped, pts_dropped, held and bool(self.joint_names),
                             truth.pop(stamp, None))
            st.frames += 1
            emitted[0] = max(tk.anchor, int(tk.stamps.max()))
            # prune host buffers (constant memory)
            while len(joints) > 2 and joints[1][0] <= stamp:
                joints.popleft()
            for old in [s for s in truth if s < stamp]:
                del truth[old]
            return frame, info

        def drain(final=False):
            while pending and ready(pending[0], final):
                tk = pending.pop(0)
                if ref is not None and tk.stamps[ref] < 0:
                    st.unmatched_ticks += 1
                    emitted[0] = max(emitted[0] or tk.anchor, tk.anchor)
                    continue
                yield emit(tk)

        for info, _log, data in src.iter_messages(list(role), desc=f"reading {src.path.name}"):
            st.messages += 1
            kind, slot = role[info.topic]
            msg = self._decode(info, data)
            if kind == "tf":
                for t in msg:
                    self.tf.add(t, static=False)
                continue
            if kind == "truth":
                ts = int(msg["stamp_ns"])
                if emitted[0] is None or ts > emitted[0]:
                    truth[ts] = msg
                latest_truth[0] = ts if latest_truth[0] is None else max(latest_truth[0], ts)
                continue
            stamp = msg.stamp_ns
            prev = last_stamp.get(info.topic)
            if prev is not None and stamp < prev:
                st.non_monotonic[info.topic] = st.non_monotonic.get(info.topic, 0) + 1
                warn_once(("nm", info.topic), f"{src.path}: topic {info.topic!r}: header stamps go backwards "
                                              f"({stamp} after {prev} ns); counted in stats.non_monotonic")
            last_stamp[info.topic] = stamp if prev is None else max(prev, stamp)
            if kind == "image":
                tk = place(slot, stamp, msg.frame_id)
                if tk is not None:
                    if msg.height > h or msg.width > w:
                        lost = msg.height * msg.width - min(msg.height, h) * min(msg.width, w)
                        tk.pixels_dropped += lost
                        warn_once("crop", f"{src.path}: topic {info.topic!r}: {msg.height}x{msg.width} image is "
                                          f"larger than the capacity {h}x{w}; cropped, counted in pixels_dropped")
                        full = ros2.depth_image(msg, self.depth_scale)
                        tk.depth[slot, :min(msg.height, h), :min(msg.width, w)] = full[:h, :w]
                    else:
                        try:
                            ros2.depth_image(msg, self.depth_scale, out=tk.depth[slot])
                        except MessageDecodeError as exc:
                            raise MessageDecodeError(f"{src.path}: topic {info.topic!r}: {exc}") from exc
                watermark[0] = stamp if watermark[0] is None else max(watermark[0], stamp)
            elif kind == "cloud":
                tk = place(slot, stamp, msg.frame_id)
                if tk is not None:
                    xyz, fin = ros2.cloud_xyz(msg)
                    tk.clouds[slot - n_cam] = (xyz[fin], msg.frame_id)
                watermark[0] = stamp if watermark[0] is None else max(watermark[0], stamp)
            elif kind == "info":
                d = infos.setdefault(msg.frame_id, OrderedDict())
                d[stamp] = msg.intrinsics.astype(np.float32)
                while len(d) > 64:
                    d.popitem(last=False)
            elif kind == "joint":
                key = msg.names
                idx = joint_map.get(key)
                if idx is None:
                    idx = joint_map[key] = self._joint_index(msg.names)
                q = msg.position[idx]
                if joints and stamp <= joints[-1][0]:
                    if stamp == joints[-1][0]:
                        joints[-1] = (stamp, q)
                    else:
                        pos = bisect.bisect([j[0] for j in joints], stamp)
                        joints.insert(pos, (stamp, q))
                else:
                    joints.append((stamp, q))
                latest_joint[0] = stamp if latest_joint[0] is None else max(latest_joint[0], stamp)
            yield from drain()
        yield from drain(final=True)

    def _extrinsic(self, frame_id, stamp):
        m = self._override.get(frame_id)
        if m is None:
            m = self.tf.lookup(self.base_frame, frame_id, stamp)
        return m.astype(np.float32)


def iter_frames(path, robot=None, **kw) -> FrameIterator:
    """Stream ``(Frame, FrameInfo)`` from an MCAP file or ROS 2 bag directory.

    Args:
      path: ``.mcap`` file or bag directory.
      robot: a ``jaxtrack.robot.Robot`` (anything with ``.joint_names``, and optionally
        ``.base_link``) or a list of joint names; None = all joints of the first JointState.
      config: a ``jaxtrack.Config`` (or ``load_config`` result) whose num_cameras,
        image_height/width and max_points set the capacities; None = taken from the data.
      camera_topics, cloud_topics, joint_topic: topic names; None = found by type
        (``joint_topic=False``: no joints).
      base_frame: TF frame of the robot base (default robot.base_link, else the TF root).
      extrinsics: {camera frame_id or topic: (4, 4) camera-to-base} overriding TF.
      tolerance: seconds within which images of different cameras form one tick (0.005).
      max_delay: seconds a tick waits for late sources before it is emitted (0.1).
      reference_camera: index of the camera whose stamps define the ticks (None = any).
      depth_scale: metres per unit of 16UC1 depth (0.001).
      image_shape: (H, W) capacity; max_points: cloud capacity P.
      progress: show a tqdm progress bar over log time.

    Frames hold numpy arrays: depth (C, H, W) float32 m, intrinsics (C, 4), extrinsics
    (C, 4, 4), camera_valid (C,), joints (J,), points (P, 3) / valid (P,) when clouds
    are read; stamp float32 seconds since the first frame.
    """
    return FrameIterator(path, robot, **kw)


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


def read_recording(path, robot=None, **kw) -> Recording:
    """Read a whole recording into a host-side ``Recording`` (numpy arrays), e.g. for
    ``Tracker.run`` via ``Recording.stacked()`` or for ``vmap`` over recordings.

    Accepts the arguments of ``iter_frames``. Ground truth written by ``write_recording``
    comes back in ``Recording.truth``. Extrinsics are the first frame's; if they change
    over the recording, ``meta["extrinsics_per_frame"]`` holds (T, C, 4, 4).

    Raises:
      JaxtrackIOError (subclasses): see ``iter_frames``; TopicError when no frame results.
    """
    it = iter_frames(path, robot, **kw)
    est = max([it.source.topics[t].count for t in it.camera_topics + it.cloud_topics] + [1])
    c, h, w = it.shape
    depth = _Grow((c, h, w), np.float32, est) if c else None
    cam_valid = _Grow((c,), bool, est) if c else None
    extr = _Grow((c, 4, 4), np.float32, est) if c else None
    joints = _Grow((len(it.joint_names),), np.float32, est)
    pts = _Grow((it.max_points, 3), np.float32, est) if it.cloud_topics else None
    val = _Grow((it.max_points,), bool, est) if it.cloud_topics else None
    stamps_ns, truths = [], []
    intr = None
    for frame, info in it:
        stamps_ns.append(info.stamp_ns)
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
