"""MCAP writers: recordings as ROS 2 messages; tracker output as ROS 2 messages (CDR) or as
JSON + Foxglove scenes.

Every writer writes ``PATH.tmp`` and renames it to ``PATH`` when it is closed, so ``PATH``
is either absent or a complete, indexed MCAP. "Interrupted" covers:

* an exception or ``KeyboardInterrupt`` (Ctrl-C) inside the ``with`` block: the writer
  finishes the file with the frames done and re-raises;
* the interpreter exiting with the writer still open: an ``atexit`` hook finishes it;
* SIGTERM: ``sigterm_as_interrupt()`` (used by ``replay``) turns it into
  ``KeyboardInterrupt``, which the case above handles;
* SIGKILL / power loss: nothing can run, ``PATH.tmp`` stays, holding every chunk written so
  far (the file is flushed to the OS after each frame; small chunks bound the loss).
  ``jaxtrack.io.recover_mcap("PATH.tmp")`` turns it into a finished ``PATH``. (When
  ``PATH.tmp`` already exists, say from an earlier killed run, the writer leaves it alone
  and uses ``PATH.1.tmp``, ``PATH.2.tmp``, ...)
* an ``OSError`` of the writes themselves (read-only file system, disk full): the temporary
  file is removed, ``PATH`` is untouched, the error is raised.

Depth is written as ``16UC1`` millimetres by default: half the bytes of ``32FC1``
(and it compresses better), exact to 0.5 mm, the encoding real depth cameras publish;
depths beyond 65.535 m or non-finite become 0 (= no return, ROS convention) and are
counted. ``depth_encoding="32FC1"`` writes metres losslessly.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import math
import signal
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from ..interrupts import deferred_interrupts, sigint_handler
from ..types import STATUS_NAMES, Counts
from . import markers, ros2
from .assemble import RECORDING_METADATA, TRUTH_TOPIC
from .errors import JaxtrackIOError
from .files import AtomicFile

__all__ = ["McapOut", "CameraCalibration", "RecordingEncoding", "RecordingWriter", "write_recording",
           "TrackFileOptions", "TrackWriter", "tracks_message",
           "scene_update", "TRACKS_SCHEMA", "SCENE_UPDATE_SCHEMA", "SIM_EPOCH_NS", "qos_profile",
           "TRACKS_TOPIC", "SCENE_TOPIC", "CLOUD_TOPIC", "MARKERS_TOPIC", "FORMATS", "json_sibling",
           "sigterm_as_interrupt"]

TRACKS_TOPIC = "/jaxtrack/tracks"
SCENE_TOPIC = "/jaxtrack/scene"
CLOUD_TOPIC = "/jaxtrack/points"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                None: CompressionType.NONE}

_OPEN: "weakref.WeakSet[McapOut]" = weakref.WeakSet()


@atexit.register
def _finish_open_writers():
    for w in list(_OPEN):
        with contextlib.suppress(Exception):
            w.close()


def sigterm_as_interrupt():
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` (main thread only), so
    writers finish their files when a job scheduler or ``kill`` stops the process."""
    return sigint_handler(signal.SIGTERM)


def qos_profile(latched: bool = False) -> str:
    """rosbag2's ``offered_qos_profiles`` channel metadata (YAML, numeric rmw enums as
    rosbag2 writes them): reliable, keep-last; ``latched`` = transient-local durability,
    depth 1 (a late subscriber still gets the message), else volatile, depth 10."""
    inf = "\n    sec: 2147483647\n    nsec: 4294967295"
    return (f"- history: 1\n  depth: {1 if latched else 10}\n  reliability: 1\n  durability: {1 if latched else 2}\n"
            f"  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n"
            "  avoid_ros_namespace_conventions: false\n")


#: Absolute stamp (ns) of t = 0 for simulated recordings: 2026-01-01T00:00:00Z, so viewers
#: show a plausible date instead of 1 January 1970.
SIM_EPOCH_NS = 1_767_225_600 * 1_000_000_000


def _json(obj) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class McapOut:
    """An MCAP file written atomically (``PATH.tmp`` -> ``PATH`` on ``close``, see
    ``jaxtrack.io.files.AtomicFile``).

    Use as a context manager. On an exception other than ``OSError`` (Ctrl-C included) it
    still finishes the file with the messages written, then re-raises; on an ``OSError`` of
    its own writes (disk full, ...) it removes the temporary file and ``PATH`` is untouched.
    Each message is added with Ctrl-C held back, so none is cut in half.
    """

    def __init__(self, path, compression: Optional[str] = "zstd", chunk_size: int = 1 << 20,
                 profile: str = "ros2"):
        self.path = Path(path)
        if compression not in _COMPRESSION:
            raise JaxtrackIOError(f"compression must be one of {sorted(k for k in _COMPRESSION if k)}, got {compression!r}")
        self._file = AtomicFile(self.path, "wb", partial_ok=True)
        self.tmp = self._file.tmp
        self._f = self._file.file
        self.closed = False
        self.messages = 0
        with self._guard():
            self._w = Writer(self._f, chunk_size=chunk_size, compression=_COMPRESSION[compression])
            self._w.start(profile=profile, library="jaxtrack")
        self._schemas: dict = {}
        self._channels: dict = {}
        _OPEN.add(self)

    @contextlib.contextmanager
    def _guard(self):
        """Ctrl-C held back; an OSError of our own writes discards the file."""
        try:
            with deferred_interrupts():
                yield
        except OSError:
            self.abort()
            raise

    def abort(self):
        """Stop and remove the temporary file (``PATH`` untouched)."""
        self.closed = True
        _OPEN.discard(self)
        self._file.abort()

    def channel(self, topic: str, schema_name: str, schema_data: str | bytes,
                schema_encoding: str = "ros2msg", message_encoding: str = "cdr",
                metadata: Optional[dict] = None) -> int:
        key = (topic, schema_name)
        cid = self._channels.get(key)
        if cid is None:
            data = schema_data.encode() if isinstance(schema_data, str) else schema_data
            with self._guard():
                sid = self._schemas.get((schema_name, data))
                if sid is None:
                    sid = self._schemas[(schema_name, data)] = self._w.register_schema(schema_name, schema_encoding, data)
                cid = self._channels[key] = self._w.register_channel(topic, message_encoding, sid, metadata or {})
        return cid

    def ros(self, topic: str, type_name: str, latched: bool = False) -> int:
        """A CDR channel of a ROS 2 type (jaxtrack's readers' types or ``markers.DEFINITIONS``)
        with the QoS rosbag2 replays it with (``offered_qos_profiles``): reliable, and
        transient-local (latched, like ``/tf_static``) when ``latched``."""
        definition = ros2.MESSAGE_DEFINITIONS.get(type_name) or markers.DEFINITIONS[type_name]
        return self.channel(topic, type_name, definition, metadata={"offered_qos_profiles": qos_profile(latched)})

    def json_channel(self, topic: str, schema_name: str, schema: dict) -> int:
        return self.channel(topic, schema_name, json.dumps(schema), "jsonschema", "json")

    def add(self, channel_id: int, stamp_ns: int, data: bytes):
        if self.closed:
            raise JaxtrackIOError(f"{self.path}: writer is closed")
        with self._guard():
            self._w.add_message(channel_id, int(stamp_ns), data, int(stamp_ns))
            self.messages += 1

    def metadata(self, name: str, data: dict):
        with self._guard():
            self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def flush_os(self):
        """Push what the MCAP writer has emitted (complete chunks) to the OS."""
        with self._guard():
            self._f.flush()

    def close(self):
        """Finish the MCAP (summary, indexes), fsync, and rename ``PATH.tmp`` -> ``PATH``."""
        if self.closed:
            return
        self.closed = True
        _OPEN.discard(self)
        try:
            with deferred_interrupts():
                self._w.finish()
        except OSError:
            self._file.abort()
            raise
        self._file.commit()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if isinstance(exc, OSError):
            self.abort()
        else:
            self.close()
        return False


# --------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraCalibration:
    """The depth camera rig of a recording.

    Attributes:
      intrinsics: (C, 4) fx, fy, cx, cy per camera, or None (no cameras);
      extrinsics: (C, 4, 4) camera-to-base transforms (written once on ``/tf_static``);
      frames: C camera frame ids (default ``camera{i}_depth_optical_frame``).
    """

    intrinsics: Optional[np.ndarray] = None
    extrinsics: Optional[np.ndarray] = None
    frames: Sequence[str] = ()


@dataclass(frozen=True)
class RecordingEncoding:
    """How a recording is encoded.

    Attributes:
      depth: ``"16UC1"`` (millimetres by default, see the module docstring) or ``"32FC1"``
        (metres, lossless); depth_scale: metres per ``16UC1`` unit; compression: MCAP chunk
        compression, ``"zstd"``, ``"lz4"`` or ``"none"``.
    """

    depth: str = "16UC1"
    depth_scale: float = 0.001
    compression: Optional[str] = "zstd"


class RecordingWriter:
    """Stream a recording frame by frame into a ROS 2 MCAP (constant memory).

    Topics: ``/camera{i}/depth/image_raw`` (Image) and ``/camera{i}/depth/camera_info`` per
    camera, ``/joint_states``, ``/tf_static`` (base -> camera frames, written once),
    ``/points`` (PointCloud2 in the base frame, if points are given) and
    ``/jaxtrack/ground_truth`` (CDR ``jaxtrack_msgs/msg/GroundTruth``, definition in the
    schema) if truth is given: every channel is CDR, so rosbag2 accepts the file, and every
    channel carries rosbag2's ``offered_qos_profiles`` (``/tf_static`` transient-local).

    Args:
      path: output ``.mcap``; cameras: the rig (:class:`CameraCalibration`: intrinsics,
        extrinsics, frame ids; default none, joint states only); joint_names: J names;
      base_frame; start_ns: absolute ns of t = 0; encoding: depth encoding and compression
        (:class:`RecordingEncoding`, default ``16UC1`` mm, zstd); meta: JSON-able dict.
    """

    def __init__(self, path, cameras: Optional[CameraCalibration] = None, *, joint_names: Sequence[str] = (),
                 base_frame: str = "base_link", start_ns: int = 0,
                 encoding: RecordingEncoding = RecordingEncoding(), meta: Optional[dict] = None):
        cameras = cameras or CameraCalibration()
        depth_encoding = encoding.depth
        if depth_encoding not in ("16UC1", "32FC1"):
            raise JaxtrackIOError(f"depth_encoding must be '16UC1' or '32FC1', got {depth_encoding!r}")
        self.out = McapOut(path, encoding.compression)
        self.depth_encoding, self.depth_scale = depth_encoding, float(encoding.depth_scale)
        self.intrinsics = None if cameras.intrinsics is None else np.asarray(cameras.intrinsics, np.float64)
        c = 0 if self.intrinsics is None else len(self.intrinsics)
        self.camera_frames = tuple(cameras.frames) or tuple(f"camera{i}_depth_optical_frame" for i in range(c))
        self.joint_names = tuple(joint_names)
        self.base_frame = base_frame
        self.start_ns = int(start_ns)
        self.depth_clipped = 0
        self.frames = 0
        self.image_topics = [f"/camera{i}/depth/image_raw" for i in range(c)]
        self._img = [self.out.ros(t, ros2.IMAGE) for t in self.image_topics]
        self._info = [self.out.ros(f"/camera{i}/depth/camera_info", ros2.CAMERA_INFO) for i in range(c)]
        self._joint = self.out.ros("/joint_states", ros2.JOINT_STATE)
        self._points = None
        self._truth = None
        self.out.metadata(RECORDING_METADATA, {
            "format": "jaxtrack.recording/1", "base_frame": base_frame,
            "joint_names": json.dumps(list(self.joint_names)),
            "camera_topics": json.dumps(self.image_topics),
            "depth_encoding": depth_encoding, "meta": json.dumps(meta or {}, default=str),
        })
        if c:
            ex = np.asarray(cameras.extrinsics, np.float64)
            tfs = []
            for i in range(c):
                t, q = ex[i, :3, 3], ros2.matrix_to_quat(ex[i, :3, :3])
                tfs.append(ros2.TransformMsg(self.start_ns, base_frame, self.camera_frames[i], t, q))
            self.out.add(self.out.ros("/tf_static", ros2.TF_MESSAGE, latched=True), self.start_ns, ros2.encode_tf(tfs))

    @deferred_interrupts()  # Ctrl-C waits for the frame's messages on every topic
    def write_frame(self, stamp_s: float, joints, depth=None, camera_valid=None, points=None, valid=None,
                    truth: Optional[dict] = None, camera_stamps=None):
        """One frame. depth (C, H, W) m; joints (J,); camera_valid (C,) (False: the camera's
        messages are not written); points (N, 3) base frame + valid (N,); truth: dict with
        the GroundTruth fields of this frame (ids, names, center (O,3), ...); camera_stamps:
        (C,) seconds, each camera's own stamp (default ``stamp_s``)."""
        ns = self.start_ns + int(round(float(stamp_s) * 1e9))
        if truth is not None:
            if self._truth is None:
                self._truth = self.out.ros(TRUTH_TOPIC, markers.GROUND_TRUTH)
            self.out.add(self._truth, ns, markers.encode_ground_truth(ns, truth, self.base_frame))
        self.out.add(self._joint, ns, ros2.encode_joint_state(ns, self.joint_names, np.asarray(joints, np.float64)))
        if depth is not None:
            for i in range(len(self._img)):
                if camera_valid is not None and not camera_valid[i]:
                    continue
                d = depth[i]
                if self.depth_encoding == "16UC1":
                    pix, clipped = ros2.depth_to_16uc1(d, self.depth_scale)
                    self.depth_clipped += clipped
                else:
                    pix = np.asarray(d, np.float32)
                f = self.camera_frames[i]
                cns = ns if camera_stamps is None else self.start_ns + int(round(float(camera_stamps[i]) * 1e9))
                self.out.add(self._info[i], cns, ros2.encode_camera_info(cns, f, pix.shape[0], pix.shape[1],
                                                                          self.intrinsics[i]))
                self.out.add(self._img[i], cns, ros2.encode_image(cns, f, pix, self.depth_encoding))
        if points is not None:
            if self._points is None:
                self._points = self.out.ros("/points", ros2.POINT_CLOUD2)
            p = np.asarray(points, np.float32)
            if valid is not None:
                p = p[np.asarray(valid, bool)]
            self.out.add(self._points, ns, ros2.encode_pointcloud2(ns, self.base_frame, p))
        self.frames += 1
        self.out.flush_os()

    def close(self) -> dict:
        self.out.close()
        return {"path": str(self.out.path), "frames": self.frames, "messages": self.out.messages,
                "bytes": self.out.path.stat().st_size, "depth_clipped": self.depth_clipped}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _truth_frame(truth, i) -> dict:
    return {"ids": truth.ids, "names": truth.names, "center": truth.center[i],
            "visible_centroid": truth.visible_centroid[i], "velocity": truth.velocity[i],
            "n_visible": truth.n_visible[i], "present": truth.present[i]}


def write_recording(path, recording, *, depth_encoding: str = "16UC1", compression: str = "zstd",
                    progress: bool = False, start_ns: Optional[int] = None) -> dict:
    """Write a host-side ``Recording`` (e.g. from ``jaxtrack.sim``) as a ROS 2 MCAP that
    ``read_recording`` reads back (ground truth included). ``start_ns``: absolute stamp of
    t = 0 (default ``recording.start_ns``; ``SIM_EPOCH_NS`` suits simulated recordings,
    whose ``start_ns`` is 0). Returns a summary dict (path, frames, messages, bytes,
    depth_clipped). See ``RecordingWriter`` for topics. With ``recording.camera_stamps`` (an
    unsynchronised rig) each camera's image and camera info are written at that camera's
    capture stamp and only in the ticks where it delivered one; joint states and ground
    truth stay at the tick stamps."""
    rec = recording
    it = range(len(rec))
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"writing {Path(path).name}", unit="frame", leave=False)
    cameras = CameraCalibration(rec.intrinsics if rec.depth is not None else None, rec.extrinsics, rec.camera_frames)
    with RecordingWriter(path, cameras, joint_names=rec.joint_names, base_frame=rec.base_frame,
                         start_ns=rec.start_ns if start_ns is None else start_ns,
                         encoding=RecordingEncoding(depth_encoding, compression=compression), meta=rec.meta) as w:
        cam_stamps = getattr(rec, "camera_stamps", None)
        for i in it:
            cam_ok = None if rec.camera_valid is None else rec.camera_valid[i]
            if cam_stamps is not None:  # unsynchronised rig: each image at its own capture stamp, none when NaN
                delivered = np.isfinite(cam_stamps[i])
                cam_ok = delivered if cam_ok is None else (cam_ok & delivered)
            w.write_frame(
                rec.stamps[i], rec.joints[i],
                depth=None if rec.depth is None else rec.depth[i],
                camera_valid=cam_ok,
                points=None if rec.points is None else rec.points[i],
                valid=None if rec.valid is None else rec.valid[i],
                truth=None if rec.truth is None else _truth_frame(rec.truth, i),
                camera_stamps=None if cam_stamps is None else np.where(np.isfinite(cam_stamps[i]), cam_stamps[i],
                                                                       rec.stamps[i]))
    return w.close()


# --------------------------------------------------------------------------------------
# Tracker output
# --------------------------------------------------------------------------------------

_COUNT_FIELDS = list(Counts.field_names())
_V3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
_V3_OR_NULL = {"type": ["array", "null"], "items": {"type": "number"}, "minItems": 3, "maxItems": 3}

TRACKS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "jaxtrack.Tracks",
    "description": "Alive tracks of one frame, in the base frame (m, m/s, m^3).",
    "type": "object",
    "required": ["stamp_ns", "frame_id", "tracks", "counts"],
    "additionalProperties": False,
    "properties": {
        "stamp_ns": {"type": "integer", "description": "absolute stamp, ns"},
        "frame_id": {"type": "string"},
        "tracks": {"type": "array", "items": {
            "type": "object", "additionalProperties": False,
            "required": ["id", "position", "velocity", "velocity_valid", "n_points", "volume", "age",
                         "status", "min_robot_distance", "position_std", "velocity_std"],
            "properties": {
                "id": {"type": "integer", "minimum": 0},
                "position": _V3,
                "velocity": _V3,
                "velocity_valid": {"type": "boolean"},
                "position_std": _V3,
                "velocity_std": _V3,
                "n_points": {"type": "integer", "minimum": 0},
                "volume": {"type": "number", "minimum": 0},
                "age": {"type": "integer", "minimum": 0},
                "status": {"enum": list(STATUS_NAMES[1:]),
                           "description": "coasting: no cluster this frame, position predicted"},
                "time_since_update": {"type": ["number", "null"], "description": "s since the last matched cluster"},
                "min_robot_distance": {"type": ["number", "null"],
                                       "description": "m; a coasting track's from its predicted box; null = no robot"},
                "nearest_link": {"type": ["string", "null"]},
                "link_distances": {"type": ["object", "null"], "additionalProperties": {"type": ["number", "null"]},
                                   "description": "link name -> signed distance (m) of the track's box"},
                "closest_point_object": _V3_OR_NULL,
                "closest_point_robot": _V3_OR_NULL,
                "extent": {"type": "array", "items": _V3, "minItems": 2, "maxItems": 2,
                           "description": "box [min, max] offsets from position (m)"},
                "prediction": {"type": "object", "required": ["horizon", "position", "position_std"],
                               "properties": {"horizon": {"type": "number"}, "position": _V3,
                                              "position_std": _V3}},
            }}},
        "counts": {"type": "object", "required": _COUNT_FIELDS, "additionalProperties": {"type": "number"},
                   "description": "Counts fields: integers, the innovation sums (nis_sum, nll_sum, pred_err_sum) floats"},
    },
}

# foxglove.SceneUpdate in JSON (field names from the Foxglove schema reference)
_TIME = {"type": "object", "required": ["sec", "nsec"], "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_XYZ = {"type": "object", "required": ["x", "y", "z"],
        "properties": {c: {"type": "number"} for c in "xyz"}}
_QUAT = {"type": "object", "required": ["x", "y", "z", "w"],
         "properties": {c: {"type": "number"} for c in "xyzw"}}
_POSE = {"type": "object", "required": ["position", "orientation"],
         "properties": {"position": _XYZ, "orientation": _QUAT}}
_COLOR = {"type": "object", "required": ["r", "g", "b", "a"],
          "properties": {c: {"type": "number", "minimum": 0, "maximum": 1} for c in "rgba"}}


def _prim(**props):
    return {"type": "array", "items": {"type": "object", "required": list(props), "properties": props}}


SCENE_UPDATE_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "required": ["deletions", "entities"],
    "properties": {
        "deletions": {"type": "array", "items": {
            "type": "object", "required": ["timestamp", "type", "id"],
            "properties": {"timestamp": _TIME, "type": {"enum": [0, 1]}, "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": {
            "type": "object",
            "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows",
                         "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"],
            "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": _TIME, "frame_locked": {"type": "boolean"},
                "metadata": _prim(key={"type": "string"}, value={"type": "string"}),
                "arrows": _prim(pose=_POSE, shaft_length={"type": "number"}, shaft_diameter={"type": "number"},
                                head_length={"type": "number"}, head_diameter={"type": "number"}, color=_COLOR),
                "cubes": _prim(pose=_POSE, size=_XYZ, color=_COLOR),
                "spheres": _prim(pose=_POSE, size=_XYZ, color=_COLOR),
                "cylinders": {"type": "array"}, "lines": {"type": "array"},
                "triangles": {"type": "array"}, "models": {"type": "array"},
                "texts": _prim(pose=_POSE, billboard={"type": "boolean"}, font_size={"type": "number"},
                               scale_invariant={"type": "boolean"}, color=_COLOR, text={"type": "string"}),
            }}},
    },
}

def _host(output):
    import jax

    return jax.device_get(output)


def _alive(tracks) -> np.ndarray:
    return np.flatnonzero((np.asarray(tracks.id) >= 0) & (np.asarray(tracks.status) != 0))


_JSON_TRACK_KEYS = ("id", "position", "velocity", "velocity_valid", "position_std", "velocity_std", "n_points",
                    "volume", "age", "status", "time_since_update", "min_robot_distance", "nearest_link",
                    "link_distances", "closest_point_object", "closest_point_robot", "extent", "prediction")


def tracks_message(output, stamp_ns: int, frame_id: str = "base_link", records=None, link_names=()) -> dict:
    """The ``/jaxtrack/tracks`` JSON object of one ``Output`` (alive tracks only);
    ``records`` from ``markers.track_records`` (computed here when None)."""
    if records is None:
        records = markers.track_records(output, link_names)
    items = [{k: r[k] for k in _JSON_TRACK_KEYS if r.get(k) is not None or k in ("min_robot_distance",)}
             for r in records]
    return {"stamp_ns": int(stamp_ns), "frame_id": frame_id, "tracks": items,
            "counts": Counts.as_dict(output.counts)}


def _xyz(v):
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat_x_to(d) -> dict:
    """Quaternion rotating +x onto direction ``d``, as a Foxglove JSON object."""
    return dict(zip("xyzw", (float(v) for v in markers._quat_x_to(d))))


def scene_update(output, stamp_ns: int, frame_id: str = "base_link", arrow_seconds: float = 0.5) -> dict:
    """A ``foxglove.SceneUpdate`` (JSON) for one ``Output``: per alive track a sphere of its
    volume-equivalent diameter, the matched cluster's bounding box as a translucent cube,
    a velocity arrow as long as the distance covered in ``arrow_seconds``, and an id label.
    All earlier entities are deleted first, so dead tracks disappear."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    ts = {"sec": sec, "nsec": nsec}
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    tr, cl = output.tracks, output.clusters
    entities = []
    for m in _alive(tr):
        tid = int(tr.id[m])
        rgb = markers.PALETTE[tid % len(markers.PALETTE)]
        col = {"r": float(rgb[0]), "g": float(rgb[1]), "b": float(rgb[2]), "a": 0.8}
        p = np.asarray(tr.position[m], np.float64)
        diam = max((6.0 * max(float(tr.volume[m]), 0.0) / math.pi) ** (1 / 3), 0.03)
        ent = {"timestamp": ts, "frame_id": frame_id, "id": f"track/{tid}", "lifetime": {"sec": 0, "nsec": 0},
               "frame_locked": False,
               "metadata": [{"key": "id", "value": str(tid)},
                            {"key": "status", "value": markers.status_name(int(tr.status[m]))}],
               "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
               "texts": [], "models": []}
        ent["spheres"].append({"pose": {"position": _xyz(p), "orientation": ident},
                               "size": _xyz([diam] * 3), "color": col})
        k = int(tr.cluster[m])
        if 0 <= k < len(cl.valid) and bool(cl.valid[k]):
            lo, hi = np.asarray(cl.bbox_min[k], np.float64), np.asarray(cl.bbox_max[k], np.float64)
            ent["cubes"].append({"pose": {"position": _xyz((lo + hi) / 2), "orientation": ident},
                                 "size": _xyz(np.maximum(hi - lo, 1e-3)), "color": dict(col, a=0.25)})
        v = np.asarray(tr.velocity[m], np.float64)
        speed = float(np.linalg.norm(v))
        if bool(tr.velocity_valid[m]) and speed > 1e-6:
            ent["arrows"].append({"pose": {"position": _xyz(p), "orientation": _quat_x_to(v)},
                                  "shaft_length": speed * arrow_seconds, "shaft_diameter": 0.01,
                                  "head_length": 0.04, "head_diameter": 0.03, "color": dict(col, a=1.0)})
        ent["texts"].append({"pose": {"position": _xyz(p + [0, 0, diam / 2 + 0.05]), "orientation": ident},
                             "billboard": True, "font_size": 14.0, "scale_invariant": True,
                             "color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                             "text": f"{tid}  {speed:.2f} m/s"})
        entities.append(ent)
    return {"deletions": [{"timestamp": ts, "type": 1, "id": ""}], "entities": entities}


FORMATS = ("ros2", "json", "both")
MARKERS_TOPIC = "/jaxtrack/markers"


def json_sibling(path) -> Path:
    """Where ``format="both"`` puts the JSON file: ``tracks.mcap`` -> ``tracks.json.mcap``."""
    p = Path(path)
    return p.with_name((p.stem if p.suffix == ".mcap" else p.name) + ".json.mcap")


@dataclass(frozen=True)
class TrackFileOptions:
    """The output options of a track file.

    Attributes:
      scene: write the ``/jaxtrack/scene`` topic (JSON file); cloud: write the points
        passed to ``TrackWriter.write`` to ``/jaxtrack/points``; compression: MCAP chunk
        compression (``"zstd"``, ``"lz4"``, ``"none"``); chunk_size: MCAP chunk bytes (small =
        less lost on SIGKILL).
    """

    scene: bool = True
    cloud: bool = False
    compression: Optional[str] = "zstd"
    chunk_size: int = 64 * 1024


class TrackWriter:
    """Write tracker output, one frame at a time, to MCAP (atomically, see the module
    docstring), in one message encoding per file so that rosbag2 accepts it.

    ``format="ros2"`` (what ``jaxtrack track --out`` writes): CDR with ros2msg schemas --
    ``/jaxtrack/tracks`` (``jaxtrack_msgs/msg/TrackArray``) and ``/jaxtrack/markers``
    (``visualization_msgs/msg/MarkerArray``), see ``jaxtrack.io.markers``; ``ros2 bag play``
    and RViz read them. ``format="json"``: ``/jaxtrack/tracks`` (JSON, schema
    ``TRACKS_SCHEMA``) and ``/jaxtrack/scene`` (``foxglove.SceneUpdate`` JSON) for Foxglove.
    ``format="both"``: the ROS 2 file at ``path`` and the JSON one at ``json_sibling(path)``.
    With ``options.cloud`` the points passed to ``write`` go to ``/jaxtrack/points``
    (``sensor_msgs/msg/PointCloud2``, base frame) in the CDR file (in the JSON file if
    that is the only one).

    Args:
      path: output ``.mcap``. base_frame: frame_id of everything written. start_ns: absolute
        ns of stamp 0. format: ``FORMATS``. link_names: the robot's link names
        (``robot.link_names``) for the per-link distances. metadata: a ``jaxtrack.tracks``
        MCAP metadata record (str -> str). options: :class:`TrackFileOptions` (scene topic,
        cloud topic, compression, chunk size).
    """

    def __init__(self, path, base_frame: str = "base_link", *, start_ns: int = 0, format: str = "json",
                 link_names: Sequence[str] = (), metadata: Optional[dict] = None,
                 options: TrackFileOptions = TrackFileOptions()):
        scene, cloud, compression, chunk_size = options.scene, options.cloud, options.compression, options.chunk_size
        if format not in FORMATS:
            raise JaxtrackIOError(f"track output format must be one of {FORMATS}, got {format!r}")
        self.base_frame, self.start_ns = base_frame, int(start_ns)
        self.format = format
        self.link_names = tuple(str(n) for n in link_names)
        self.frames = 0
        self.ros_out = self.json_out = None
        self._marker_state = markers.MarkerState()
        if format in ("ros2", "both"):
            self.ros_out = McapOut(path, compression, chunk_size=chunk_size, profile="ros2")
            self._tracks_cdr = self.ros_out.ros(TRACKS_TOPIC, markers.TRACK_ARRAY)
            self._markers = self.ros_out.ros(MARKERS_TOPIC, markers.MARKER_ARRAY)
        if format in ("json", "both"):
            try:
                self.json_out = McapOut(path if format == "json" else json_sibling(path), compression,
                                        chunk_size=chunk_size, profile="")
            except BaseException:
                if self.ros_out is not None:
                    self.ros_out.close()
                raise
            self._tracks = self.json_out.json_channel(TRACKS_TOPIC, "jaxtrack.Tracks", TRACKS_SCHEMA)
            self._scene = (self.json_out.json_channel(SCENE_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA)
                           if scene else None)
        self.out = self.ros_out or self.json_out
        self._cloud = self.out.ros(CLOUD_TOPIC, ros2.POINT_CLOUD2) if cloud else None
        if metadata:
            for o in (self.ros_out, self.json_out):
                if o is not None:
                    o.metadata("jaxtrack.tracks", metadata)

    @property
    def paths(self) -> list:
        return [o.path for o in (self.ros_out, self.json_out) if o is not None]

    @deferred_interrupts()  # Ctrl-C waits for the frame's messages on every topic
    def write(self, output, stamp_ns: Optional[int] = None, points=None, valid=None, *, prediction=None,
              extent=None, records=None) -> list:
        """Write one frame's ``Output`` (numpy or jax arrays). ``stamp_ns`` defaults to
        ``start_ns + output.stamp * 1e9``. ``points`` (N, 3) base frame + ``valid`` (N,):
        the cloud to show (with ``options.cloud``). ``prediction``, ``extent``: see
        ``markers.track_records`` (or pass ``records``). Returns the track records."""
        output = _host(output)
        if stamp_ns is None:
            stamp_ns = self.start_ns + int(round(float(output.stamp) * 1e9))
        if records is None:
            records = markers.track_records(output, self.link_names, prediction=prediction, extent=extent)
        if self.ros_out is not None:
            self.ros_out.add(self._tracks_cdr, stamp_ns,
                             markers.track_array(records, stamp_ns, self.base_frame, self.link_names))
            self.ros_out.add(self._markers, stamp_ns,
                             markers.marker_array(records, stamp_ns, self.base_frame, self._marker_state))
        if self.json_out is not None:
            msg = tracks_message(output, stamp_ns, self.base_frame, records)
            self.json_out.add(self._tracks, stamp_ns, _json(msg))
            if self._scene is not None:
                self.json_out.add(self._scene, stamp_ns, _json(scene_update(output, stamp_ns, self.base_frame)))
        if self._cloud is not None and points is not None:
            p = np.asarray(points, np.float32).reshape(-1, 3)
            if valid is not None:
                p = p[np.asarray(valid, bool).reshape(-1)]
            self.out.add(self._cloud, stamp_ns, ros2.encode_pointcloud2(stamp_ns, self.base_frame, p))
        self.frames += 1
        for o in (self.ros_out, self.json_out):
            if o is not None:
                o.flush_os()
        return records

    def close(self):
        for o in (self.ros_out, self.json_out):
            if o is not None:
                o.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
