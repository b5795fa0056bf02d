"""Frame assembly: ROS 2 messages -> one fixed-shape ``jaxtrack.Frame`` per master-clock tick.

Streaming, in constant memory: messages arrive in log-time order; each depth image or point
cloud is decoded once and held per camera; at every tick of the master clock each camera
contributes its most recent message no older than ``max_age`` (``jaxtrack.io.policy`` has
the policy and its trade-off). A tick is emitted, in stamp order, once every sensor has
moved past it (or ``max_delay`` passed), its CameraInfo arrived, and a joint state at or
after its newest capture stamp arrived (so joints are interpolated, not extrapolated).

Topics are given by option or found by type (depth ``sensor_msgs/msg/Image`` with a depth
encoding; ``PointCloud2``; ``JointState``; ``/tf_static`` + ``/tf``). CameraInfo is paired with
its image by ``frame_id`` and stamp (exact stamp if present, else the nearest one of that
frame). Extrinsics come from TF chained to the base frame at each camera's capture stamp,
from ``static_tf`` edges, or from ``extrinsics`` per camera frame or topic (overriding TF).

Shapes: C cameras padded to H x W (smaller images padded with 0 = invalid; larger ones
cropped and the lost pixels counted); P cloud points (finite points of all clouds, in the
base frame, padded; overflow counted); J robot joints.

Bad data inside a recording is masked and counted, never fatal: an undecodable, empty
(0 x 0) or oversized camera message masks its camera for the ticks that would take it
(``corrupt``), a JointState with non-finite positions is dropped (``joints_invalid``; the
valid states around it are interpolated), a frame before any valid joint state is skipped
(``frames_skipped``), a capture stamp that jumps more than a day from its topic's stream is
rejected (``stamps_rejected``).
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from dataclasses import dataclass, field
from typing import Any, Iterator, Mapping, Optional

import numpy as np

from ..types import Frame
from . import ros2
from .errors import JaxtrackIOError, JointMappingError, MessageDecodeError, TopicError
from .policy import SourceStats, nominal_period_ns
from .reader import Source, open_source
from .tf import TFBuffer

__all__ = ["ReadOptions", "FrameInfo", "ReadStats", "FrameIterator", "iter_frames", "read_recording",
           "TRUTH_TOPIC", "TRUTH_SCHEMA_NAME", "RECORDING_METADATA"]

TRUTH_TOPIC = "/jaxtrack/ground_truth"
TRUTH_SCHEMA_NAME = "jaxtrack.GroundTruth"
RECORDING_METADATA = "jaxtrack.recording"
_DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
_DEFAULT_INTRINSICS = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
_PRESCAN = 32  # first messages per sensor topic read to estimate its nominal period
_MAX_JUMP_NS = 86_400 * 10**9  # a capture stamp this far from its topic's stream is rejected
_SILENT_S = 1.0  # a camera silent this long is named in a warning


@dataclass(frozen=True)
class ReadOptions:
    """Everything the reader can be told (``iter_frames(path, robot, **options)``).

    Topics and frames:
      camera_topics, cloud_topics: topic names; None = found by type.
      joint_topic: a JointState topic; None = found by type; False = no joints.
      tf_topics: TF topics read (``/tf_static`` static, others dynamic).
      base_frame: TF frame of the robot base (default robot.base_link, else the TF root).
      extrinsics: {camera frame_id or topic: (4, 4) camera-to-base} overriding TF.
      static_tf: ((parent, child, (4, 4) parent-from-child), ...) edges added to TF.
    Assembly policy (``jaxtrack.io.policy``):
      master: camera index or topic whose stamps are the ticks; None = the fastest camera.
      rate: a fixed master rate in Hz instead (from the first sensor stamp).
      max_age: seconds a camera's newest message may be old at a tick; None = one master
        period plus ``tolerance`` (a half-rate camera is then reused, not masked by jitter).
      tolerance: seconds after a tick that a message still belongs to it (0.005).
      max_delay: seconds a tick waits for late sensors before it is emitted (0.1).
      camera_joints: also interpolate the joints at each camera's capture stamp
        (``Frame.camera_joints``; the step then poses the robot per camera).
    Capacities and limits:
      config: a ``jaxtrack.Config`` (or ``load_config`` result) whose num_cameras,
        image_height/width and max_points set the capacities; None = from the data.
      image_shape: (H, W) capacity; max_points: cloud capacity P; depth_scale: metres per
        unit of 16UC1 depth (0.001); max_pixels: pixels per frame (C*H*W) and per image above
        which the reader refuses to allocate (a corrupt header claims a huge image).
      start, duration: seconds after the first tick to start at / to read.
      progress: tqdm bar over log time; truth_topic: ground-truth JSON topic.
    """

    config: Any = None
    camera_topics: Optional[tuple] = None
    cloud_topics: Optional[tuple] = None
    joint_topic: Any = None
    tf_topics: tuple = ("/tf_static", "/tf")
    base_frame: Optional[str] = None
    extrinsics: Optional[Mapping] = None
    static_tf: tuple = ()
    master: Any = None
    rate: Optional[float] = None
    max_age: Optional[float] = None
    tolerance: float = 0.005
    max_delay: float = 0.1
    camera_joints: bool = False
    depth_scale: float = 0.001
    image_shape: Optional[tuple] = None
    max_points: Optional[int] = None
    max_pixels: int = 50_000_000
    start: Optional[float] = None
    duration: Optional[float] = None
    progress: bool = False
    truth_topic: str = TRUTH_TOPIC

    def replace(self, **kw) -> "ReadOptions":
        return dataclasses.replace(self, **kw)


@dataclass
class FrameInfo:
    """Host-side facts about one emitted frame.

    Attributes:
      index: frame number; stamp_ns: absolute stamp (ns) of the tick (``Frame.stamp`` is
        ``(stamp_ns - first stamp_ns) * 1e-9`` as float32).
      camera_stamps_ns (C,) int64: the capture stamp of each camera's data, -1 where masked.
      camera_valid (C,) bool; camera_reused (C,) bool: the data was already used by an
        earlier tick; cloud_stamps_ns (S,) int64 per cloud topic, -1 where masked.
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
    camera_reused: Optional[np.ndarray] = None


@dataclass
class ReadStats:
    """Running totals over a read (``FrameIterator.stats``); ``sources`` holds one
    ``SourceStats`` per camera then per cloud topic, ``master`` the master clock."""

    frames: int = 0
    messages: int = 0
    camera_missing: list = field(default_factory=list)  # per depth camera: ticks masked
    non_monotonic: dict = field(default_factory=dict)  # topic -> stamps going backwards
    late: int = 0  # sensor messages that arrived after a tick they belonged to was emitted (still used if fresh)
    duplicates: int = 0  # second message of a source with the same stamp
    pixels_dropped: int = 0
    points_dropped: int = 0
    joints_held: int = 0
    joints_invalid: int = 0  # JointState messages with non-finite positions, dropped
    frames_skipped: int = 0  # ticks before any valid joint state (not emitted)
    stamps_rejected: int = 0  # sensor messages whose capture stamp jumps by more than a day
    corrupt: int = 0  # sensor messages that could not be decoded (their camera masked)
    silent: list = field(default_factory=list)  # topics silent for more than 1 s
    master: dict = field(default_factory=dict)  # {"topic" or "rate_hz", "period_ms", "max_age_ms"}
    sources: list = field(default_factory=list)

    def as_dict(self) -> dict:
        out = {}
        for k, v in self.__dict__.items():
            if k == "sources":
                out[k] = [s.as_dict() for s in v]
            else:
                out[k] = list(v) if isinstance(v, list) else dict(v) if isinstance(v, dict) else v
        return out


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
    """A ``Config`` from a Config, a ``load_config`` result (``TrackerSettings``) or None."""
    if config is None:
        return None
    inner = getattr(config, "config", None)
    if inner is not None and hasattr(inner, "num_cameras"):
        return inner
    if isinstance(config, tuple):  # (Config, Params)
        return config[0]
    return config


def _warn(warned: set, key, text: str) -> None:
    if key not in warned:
        warned.add(key)
        warnings.warn(text, RuntimeWarning, stacklevel=5)


class FrameIterator:
    """Iterator of ``(Frame, FrameInfo)`` over a recording; see ``iter_frames``.

    Attributes (set on construction, before iterating):
      source: the reader (``McapSource`` or ``Db3Source``); options: ReadOptions;
      camera_topics, cloud_topics, joint_topic; camera_frames, cloud_frames; joint_names:
      the J names in Frame.joints order; base_frame; shape (C, H, W); max_points: P;
      master_slot (None for a fixed rate), period_ns, max_age_ns; start_ns: absolute stamp
      of frame 0 (after the first frame); stats: ReadStats, updated while iterating.
    """

    def __init__(self, path, robot=None, options: Optional[ReadOptions] = None, **kw):
        opts = (options or ReadOptions()).replace(**kw) if kw else (options or ReadOptions())
        self.options = opts
        self.source: Source = open_source(path, progress=opts.progress)
        self.stats = ReadStats()
        self.start_ns: Optional[int] = None
        meta = self.source.metadata.get(RECORDING_METADATA, {})
        self.recording_meta = meta
        cfg = _capacities(opts.config)
        self._select_sensor_topics(meta)
        self._select_joints(robot)
        prescan = self._prescan()
        self._shapes(cfg, prescan)
        self.base_frame = opts.base_frame or getattr(robot, "base_link", None) or meta.get("base_frame")
        self._transforms()
        self._clock(prescan)
        self.stats.camera_missing = [0] * self.num_cameras
        self.stats.sources = [SourceStats(t) for t in self.camera_topics + self.cloud_topics]
        self._gen = None

    # -- set-up ---------------------------------------------------------------------------

    def _select_sensor_topics(self, meta: dict) -> None:
        src, o = self.source, self.options
        camera_topics = o.camera_topics
        if camera_topics is None:
            if meta.get("camera_topics"):
                camera_topics = json.loads(meta["camera_topics"])
            else:
                camera_topics = []
                for t in src.topics_of_type(ros2.IMAGE):
                    if src.topics[t].count == 0:
                        continue
                    try:
                        msg = self._decode(*src.first_message(t)[::2])
                    except MessageDecodeError:
                        continue
                    if msg.encoding in _DEPTH_ENCODINGS:
                        camera_topics.append(t)
        self.camera_topics = [str(t) for t in camera_topics]
        for t in self.camera_topics:
            src.require(t, ros2.IMAGE)
        cloud_topics = o.cloud_topics
        if cloud_topics is None:
            cloud_topics = [t for t in src.topics_of_type(ros2.POINT_CLOUD2) if src.topics[t].count]
        self.cloud_topics = [str(t) for t in cloud_topics]
        for t in self.cloud_topics:
            src.require(t, ros2.POINT_CLOUD2)
        if not self.camera_topics and not self.cloud_topics:
            raise TopicError(f"{src.path}: no depth image (sensor_msgs/msg/Image 16UC1/32FC1) or PointCloud2 "
                             f"topic found; name them with --topics (run `jaxtrack info {src.path}`)")
        self.info_topics = src.topics_of_type(ros2.CAMERA_INFO) if self.camera_topics else []
        self.tf_topics = [t for t in o.tf_topics if t in src.topics]
        for t in self.tf_topics:
            if src.topics[t].type != ros2.TF_MESSAGE:
                raise TopicError(f"{src.path}: topic {t!r} has type {src.topics[t].type!r}, expected {ros2.TF_MESSAGE!r}")
        tt = o.truth_topic
        self.truth_topic = tt if tt in src.topics and src.topics[tt].count else None

    def _select_joints(self, robot) -> None:
        src, joint_topic = self.source, self.options.joint_topic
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
                    f"{ros2.JOINT_STATE} topic; pass --no-robot to track without the self-filter")
            self.joint_names = () if needed is None else needed
        else:
            first = self._decode(*src.first_message(self.joint_topic)[::2])
            self.joint_names = tuple(first.names) if needed is None else needed
            self._joint_index(first.names)  # fail early, listing both

    def _prescan(self) -> list:
        """The first messages of every sensor topic, decoded (shapes, frames, periods)."""
        out = []
        for t in self.camera_topics + self.cloud_topics:
            msgs, err = [], None
            for info, _, data in self.source.first_messages(t, _PRESCAN):
                try:
                    msgs.append(self._decode(info, data))
                except MessageDecodeError as exc:
                    err = exc
            if not msgs:
                raise MessageDecodeError(f"none of the first messages of topic {t!r} can be decoded: {err}")
            out.append(msgs)
        return out

    def _shapes(self, cfg, prescan) -> None:
        src, o = self.source, self.options
        self.num_cameras = c = len(self.camera_topics)
        cams, clouds = prescan[:c], prescan[c:]
        self.camera_frames = [m[0].frame_id for m in cams]
        self.cloud_frames = [m[0].frame_id for m in clouds]
        if cfg is not None and cfg.num_cameras and c != cfg.num_cameras:
            raise TopicError(f"{src.path}: config has num_cameras={cfg.num_cameras} but {c} depth topic(s) "
                             f"were selected: {self.camera_topics}; choose them with --topics")
        if o.image_shape is not None:
            h, w = o.image_shape
        elif cfg is not None and cfg.num_cameras:
            h, w = cfg.image_height, cfg.image_width
        else:
            firsts = [next((m for m in ms if m.height * m.width), ms[0]) for ms in cams]
            h = max((m.height for m in firsts), default=0)
            w = max((m.width for m in firsts), default=0)
        h, w = int(h), int(w)
        if c and h * w == 0:
            raise JaxtrackIOError(f"{src.path}: the depth images of {self.camera_topics} are {h}x{w} (empty); "
                                  "pass image_shape= or choose other topics with --topics")
        if c * h * w > o.max_pixels:
            raise JaxtrackIOError(f"{src.path}: {c} camera(s) of {h}x{w} pixels exceed the limit of {o.max_pixels} "
                                  "pixels per frame (max_pixels=)")
        self.shape = (c, h, w)
        max_points = o.max_points
        if max_points is None:
            max_points = cfg.max_points if cfg is not None and cfg.max_points else \
                sum(next((m for m in ms if m.height * m.width), ms[0]).height *
                    next((m for m in ms if m.height * m.width), ms[0]).width for ms in clouds)
        self.max_points = int(max_points) if self.cloud_topics else 0
        if self.max_points > o.max_pixels:
            raise JaxtrackIOError(f"{src.path}: a point capacity of {self.max_points} exceeds the limit "
                                  f"(max_pixels={o.max_pixels})")

    def _transforms(self) -> None:
        src, o = self.source, self.options
        self.tf = TFBuffer()
        if "/tf_static" in self.tf_topics:
            for info, _, data in src.iter_messages(["/tf_static"], progress=False):
                for t in self._decode(info, data):
                    self.tf.add(t, static=True)
        for parent, child, m in o.static_tf:
            self.tf.set_static(str(parent), str(child), np.asarray(m, np.float64))
        self._override = {}
        for key, m in (o.extrinsics or {}).items():
            m = np.asarray(m, np.float64)
            if m.shape != (4, 4):
                raise JaxtrackIOError(f"extrinsics[{key!r}] must be a 4x4 camera-to-base matrix, got shape {m.shape}")
            frame = key
            if key in self.camera_topics:
                frame = self.camera_frames[self.camera_topics.index(key)]
            elif key in self.cloud_topics:
                frame = self.cloud_frames[self.cloud_topics.index(key)]
            self._override[frame] = m
        sensors = self.camera_frames + self.cloud_frames
        if self.base_frame is None:
            roots = sorted({f for f in self.tf.frames() if f not in self.tf._parents})
            if len(roots) == 1:
                self.base_frame = roots[0]
            elif not self.tf.frames() and self._override:
                self.base_frame = "base_link"
            else:
                raise JaxtrackIOError(f"{src.path}: cannot tell the base frame (TF roots: {roots or 'none'}); "
                                      "pass --base-frame (base_frame=) or a robot with .base_link")
        # fail early on a sensor that cannot be connected (static TF only; /tf may come later)
        if "/tf" not in self.tf_topics:
            for f in sensors:
                if f not in self._override:
                    try:
                        self.tf.lookup(self.base_frame, f, 0)
                    except JaxtrackIOError as exc:
                        raise type(exc)(f"{src.path}: {exc}; give the pose with --extrinsics FILE or "
                                        "--static-tf PARENT CHILD x y z qx qy qz qw") from exc

    def _clock(self, prescan) -> None:
        o = self.options
        n = len(prescan)
        periods = [nominal_period_ns([m.stamp_ns for m in ms]) for ms in prescan]
        if o.rate is not None:
            if not o.rate > 0:
                raise JaxtrackIOError(f"rate={o.rate!r}: the master rate must be > 0 Hz")
            self.master_slot, self.period_ns = None, int(round(1e9 / o.rate))
        else:
            names = self.camera_topics + self.cloud_topics
            if o.master is None:
                known = [p for p in periods if p is not None]
                # the fastest camera; cameras within 1 % of it are ties, the first one wins
                m = next(i for i, p in enumerate(periods) if p is not None and p <= min(known) * 1.01) if known else 0
            elif isinstance(o.master, (int, np.integer)) and not isinstance(o.master, bool):
                m = int(o.master)
                if not 0 <= m < n:
                    raise JaxtrackIOError(f"master={m} but there are {n} camera/cloud topics: {names}")
            elif o.master in names:
                m = names.index(o.master)
            else:
                raise JaxtrackIOError(f"master={o.master!r} is not one of the sensor topics {names}")
            self.master_slot, self.period_ns = m, periods[m] or 10**9
        lead = int(round(o.tolerance * 1e9))
        age = self.period_ns + lead if o.max_age is None else int(round(o.max_age * 1e9))
        if age < 0:
            raise JaxtrackIOError(f"max_age={o.max_age!r} must be >= 0 seconds")
        self.max_age_ns = age
        self.lead_ns = int(round(o.tolerance * 1e9))
        self.max_delay_ns = int(round(o.max_delay * 1e9))
        self.stats.master = {
            "master": "fixed rate" if self.master_slot is None else (self.camera_topics + self.cloud_topics)[self.master_slot],
            "period_ms": self.period_ns * 1e-6, "max_age_ms": age * 1e-6}

    # -- helpers ----------------------------------------------------------------------------

    def _decode(self, info, data):
        if info.type == TRUTH_SCHEMA_NAME or info.topic == getattr(self, "truth_topic", None):
            if info.encoding == "cdr":  # jaxtrack_msgs/msg/GroundTruth (recordings written since CDR-only)
                from .markers import decode_ground_truth

                try:
                    return decode_ground_truth(data)
                except MessageDecodeError as exc:
                    raise MessageDecodeError(f"{self.source.path}: topic {info.topic!r}: {exc}") from exc
            if info.encoding != "json":
                raise MessageDecodeError(f"{self.source.path}: topic {info.topic!r} has message encoding "
                                         f"{info.encoding!r}, expected 'cdr' or 'json'")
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
                f"{self.source.path}: joint state topic {self.joint_topic!r} lacks joint(s) {missing} of the "
                f"robot; it has {list(names)}; the robot needs {list(self.joint_names)}")
        return np.array([pos[n] for n in self.joint_names], np.int64)

    def extrinsic(self, frame_id: str, stamp: int) -> np.ndarray:
        """(4, 4) float32 camera-to-base of ``frame_id`` at ``stamp`` (ns)."""
        m = self._override.get(frame_id)
        if m is None:
            m = self.tf.lookup(self.base_frame, frame_id, stamp)
        return m.astype(np.float32)

    # -- iteration ------------------------------------------------------------------------

    def __iter__(self) -> Iterator[tuple[Frame, FrameInfo]]:
        if self._gen is None:
            self._gen = self._run()
        return self._gen

    def __next__(self):
        return next(iter(self))

    def close(self) -> None:
        if self._gen is not None:
            self._gen.close()
        self.source.close()

    def _run(self):
        from .ticks import TickAssembler

        asm = TickAssembler(self)
        roles = asm.roles()
        try:
            for info, _log, data in self.source.iter_messages(list(roles), desc=f"reading {self.source.path.name}"):
                self.stats.messages += 1
                yield from asm.feed(info, roles[info.topic], data)
                if asm.done:
                    return
            yield from asm.finish()
        finally:
            asm.finish_stats()


def iter_frames(path, robot=None, options: Optional[ReadOptions] = None, **kw) -> FrameIterator:
    """Stream ``(Frame, FrameInfo)`` from an MCAP file, a rosbag2 directory or a ``.db3``.

    Args:
      path: ``.mcap``, ``.db3`` or bag directory (mcap or sqlite3 storage).
      robot: a ``jaxtrack.robot.Robot`` (anything with ``.joint_names``, and optionally
        ``.base_link``) or a list of joint names; None = all joints of the first JointState.
      options: a ``ReadOptions``; keyword arguments (the same names) override its fields.

    Frames hold numpy arrays: depth (C, H, W) float32 m, intrinsics (C, 4), extrinsics
    (C, 4, 4), camera_valid (C,), camera_stamp (C,) seconds, joints (J,) (camera_joints
    (C, J) with ``camera_joints=True``), points (P, 3) / valid (P,) when clouds are read;
    stamp float32 seconds since the first frame (``FrameInfo.stamp_ns`` is absolute).

    Raises:
      JaxtrackIOError (subclasses) naming the file, topic, frame or joint, and the option
      or command-line flag that fixes it.
    """
    bad = sorted(set(kw) - {f.name for f in dataclasses.fields(ReadOptions)})
    if bad:
        raise TypeError(f"iter_frames() got unknown option(s) {bad}; see jaxtrack.io.ReadOptions")
    return FrameIterator(path, robot, options, **kw)


def read_recording(path, robot=None, options: Optional[ReadOptions] = None, **kw):
    """Read a whole recording into a host ``Recording``; see ``jaxtrack.io.recording``."""
    from .recording import read_recording as _read

    return _read(path, robot, options, **kw)
