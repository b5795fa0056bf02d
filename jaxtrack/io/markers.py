"""ROS-native tracker output: CDR payloads with ros2msg schemas that ``ros2 bag play``,
RViz and Foxglove read.

Messages (definitions as rosbag2 stores them in MCAP: the main type, then every nested
type after a line of ``=``, so a reader without the package can decode them):

* ``visualization_msgs/msg/MarkerArray`` (``marker_array``): per alive track a sphere of
  its volume-equivalent diameter (ns ``track``), its box -- the last cluster's extent
  around the estimated position (``box``), a velocity arrow as long as the distance covered
  in ``arrow_seconds`` (``velocity``), a text label with id, speed and distance to the robot
  (``label``) and a line from the object's closest point to the robot's (``clearance``).
  Coasting tracks (status ``TRACK_COASTING``: predicted without a measurement) are grey and
  translucent with a ``coasting`` label. Markers of tracks that ended, or of parts a track no longer has, get ``DELETE``.
  The layout is the Humble-and-later ``Marker`` (with ``texture``/``mesh_file``), which
  every current ROS 2 distribution uses.
* ``jaxtrack_msgs/msg/TrackArray`` (``track_array``): the typed tracks. No message of the
  common ROS 2 packages carries an id, a pose and a velocity with covariance plus the
  clearance to a robot, so the tracks use this small message built from standard ones
  (``geometry_msgs`` ``PoseWithCovariance`` / ``TwistWithCovariance`` / ``Point``); its
  definition travels in the MCAP schema (``TRACK_ARRAY_DEFINITION``).
* ``jaxtrack_msgs/msg/GroundTruth`` (``encode_ground_truth`` / ``decode_ground_truth``):
  simulator truth in CDR, so a recording holds one message encoding only.

Covariances: ``pose.covariance`` holds the position block of the state covariance
(row-major 6x6 over x, y, z, rot x, rot y, rot z); the orientation is not estimated (identity
quaternion) and its variances are ``UNKNOWN_VARIANCE``. ``twist.covariance`` likewise holds
the velocity block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..types import STATUS_NAMES, TRACK_COASTING
from .ros2 import _Reader, _Writer

__all__ = ["MARKER_ARRAY", "TRACK_ARRAY", "GROUND_TRUTH", "DEFINITIONS", "TRACK_COASTING", "STATUS_NAMES",
           "MarkerState", "marker_array", "track_array", "track_records", "step_records", "encode_ground_truth",
           "decode_ground_truth", "UNKNOWN_VARIANCE", "status_name"]

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
TRACK_ARRAY = "jaxtrack_msgs/msg/TrackArray"
GROUND_TRUTH = "jaxtrack_msgs/msg/GroundTruth"

#: Variance written for the orientation entries of ``pose.covariance`` (not estimated).
UNKNOWN_VARIANCE = 1e6

_SEP = "=" * 80 + "\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_DURATION = "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
_POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
_COLOR = "MSG: std_msgs/ColorRGBA\nfloat32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"
_TWIST = "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"


def _definition(main: str, *deps: str) -> str:
    return main + "".join(_SEP + d for d in deps)


_MARKER = (
    "MSG: visualization_msgs/Marker\n"
    "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\n"
    "int32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\n"
    "int32 TRIANGLE_LIST=11\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\n"
    "geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\n"
    "bool frame_locked\ngeometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\n"
    "sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n"
    "MeshFile mesh_file\nbool mesh_use_embedded_materials\n")

_TRACK = (
    "MSG: jaxtrack_msgs/Track\n"
    "uint8 STATUS_TENTATIVE=1\nuint8 STATUS_CONFIRMED=2\nuint8 STATUS_COASTING=3\n"
    "uint32 id\n"
    "uint8 status\n"
    "geometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n"
    "bool velocity_valid\n"
    "geometry_msgs/Vector3 position_std\n"
    "geometry_msgs/Vector3 velocity_std\n"
    "geometry_msgs/Vector3 extent_min\n"
    "geometry_msgs/Vector3 extent_max\n"
    "float64 time_since_update\n"
    "uint32 n_points\n"
    "float64 volume\n"
    "uint32 age\n"
    "float64 min_robot_distance\n"
    "string nearest_link\n"
    "geometry_msgs/Point closest_point_object\n"
    "geometry_msgs/Point closest_point_robot\n"
    "float64[] link_distances\n"
    "float64 prediction_horizon\n"
    "geometry_msgs/Point predicted_position\n"
    "geometry_msgs/Vector3 predicted_position_std\n")

#: ``jaxtrack_msgs/msg/TrackArray``: tracks in ``header.frame_id`` (m, m/s, m^3, s).
#: ``link_names`` gives the order of every track's ``link_distances``; a ``prediction_horizon``
#: of 0 means no prediction was asked for (the predicted fields then repeat the estimate).
TRACK_ARRAY_DEFINITION = _definition(
    "std_msgs/Header header\nstring[] link_names\njaxtrack_msgs/Track[] tracks\n",
    _HEADER, _TIME, _TRACK,
    "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n",
    _POSE, _POINT, _QUAT,
    "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n",
    _TWIST, _VECTOR3)

DEFINITIONS = {
    MARKER_ARRAY: _definition(
        "visualization_msgs/Marker[] markers\n", _MARKER, _HEADER, _TIME, _POSE, _POINT, _QUAT, _VECTOR3,
        _COLOR, _DURATION,
        "MSG: sensor_msgs/CompressedImage\nstd_msgs/Header header\nstring format\nuint8[] data\n",
        "MSG: visualization_msgs/UVCoordinate\nfloat32 u\nfloat32 v\n",
        "MSG: visualization_msgs/MeshFile\nstring filename\nuint8[] data\n"),
    TRACK_ARRAY: TRACK_ARRAY_DEFINITION,
    GROUND_TRUTH: _definition(
        "# Simulator ground truth of one frame: O objects (NaN where unknown).\n"
        "std_msgs/Header header\nint64[] ids\nstring[] names\ngeometry_msgs/Point[] center\n"
        "geometry_msgs/Point[] visible_centroid\ngeometry_msgs/Vector3[] velocity\nuint32[] n_visible\n"
        "bool[] present\n", _HEADER, _TIME, _POINT, _VECTOR3),
}

ARROW, CUBE, SPHERE, LINE_LIST, TEXT = 0, 1, 2, 5, 9
ADD, DELETE = 0, 2

PALETTE = np.array([[0.12, 0.47, 0.71], [1.0, 0.5, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16],
                    [0.58, 0.4, 0.74], [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.74, 0.74, 0.13],
                    [0.09, 0.75, 0.81]])
COASTING_RGB = (0.6, 0.6, 0.6)


def status_name(code: int) -> str:
    code = int(code)
    return STATUS_NAMES[code] if 0 <= code < len(STATUS_NAMES) else "unknown"


# --------------------------------------------------------------------------------------
# Host-side track records: one dict per alive track, shared by every output format
# --------------------------------------------------------------------------------------


def _finite(v, default=None):
    v = float(v)
    return v if math.isfinite(v) else default


def track_records(output, link_names: Sequence[str] = (), prediction=None, extent=None) -> list:
    """Alive tracks of one host-side ``Output`` as plain dicts (the fields of the JSON
    message, the CSV row and ``TrackArray``); ``status`` is ``STATUS_NAMES[status]``.

    prediction: optional ``(horizon_s, position (M,3), position_std (M,3))``; extent:
    optional (M, 2, 3) offsets [min, max] from the position (``TrackerState.box_lo`` /
    ``box_hi``).
    """
    tr = output.tracks
    ids = np.asarray(tr.id)
    status = np.asarray(tr.status)
    alive = np.flatnonzero((ids >= 0) & (status != 0))
    tsu = getattr(tr, "time_since_update", None)
    cov = getattr(tr, "covariance", None)
    out = []
    for m in alive:
        cl = int(tr.cluster[m])
        st = int(status[m])
        p = np.asarray(tr.position[m], np.float64)
        rec = {
            "id": int(ids[m]), "status": status_name(st), "status_code": st,
            "position": p.tolist(), "velocity": np.asarray(tr.velocity[m], np.float64).tolist(),
            "velocity_valid": bool(tr.velocity_valid[m]),
            "position_std": np.asarray(tr.position_std[m], np.float64).tolist(),
            "velocity_std": np.asarray(tr.velocity_std[m], np.float64).tolist(),
            "n_points": int(tr.n_points[m]), "volume": max(float(tr.volume[m]), 0.0), "age": int(tr.age[m]),
            "cluster": cl,
            "time_since_update": None if tsu is None else float(np.asarray(tsu)[m]),
            "min_robot_distance": _finite(tr.robot_distance[m]),
        }
        if cov is not None:
            rec["covariance"] = np.asarray(cov[m], np.float64)
        if extent is not None:
            e = np.asarray(extent[m], np.float64)
            rec["extent"] = [e[0].tolist(), e[1].tolist()]
        ld = getattr(tr, "link_distance", None)
        if ld is not None:
            d = np.asarray(ld[m], np.float64)
            rec["link_distances"] = {str(n): _finite(v) for n, v in zip(link_names, d)} if link_names else None
            rec["link_distance_values"] = d
            k = int(tr.nearest_link[m])
            rec["nearest_link"] = (str(link_names[k]) if 0 <= k < len(link_names) else str(k)) if k >= 0 else None
            rec["closest_point_object"] = np.asarray(tr.point_object[m], np.float64).tolist() if k >= 0 else None
            rec["closest_point_robot"] = np.asarray(tr.point_robot[m], np.float64).tolist() if k >= 0 else None
        if prediction is not None:
            h, pp, ps = prediction
            rec["prediction"] = {"horizon": float(h), "position": np.asarray(pp[m], np.float64).tolist(),
                                 "position_std": np.asarray(ps[m], np.float64).tolist()}
        out.append(rec)
    return out


def step_records(output, state, link_names: Sequence[str] = (), prediction=None) -> list:
    """``track_records`` of one step's host-side ``(state, Output)``: the extent comes from
    the state (same slots)."""
    extent = np.stack([np.asarray(state.box_lo), np.asarray(state.box_hi)], axis=1)
    return track_records(output, link_names, prediction=prediction, extent=extent)


# --------------------------------------------------------------------------------------
# CDR encoding
# --------------------------------------------------------------------------------------


def _vec(w: _Writer, v):
    w.f64s(np.asarray(v, np.float64).reshape(3), False)


def _pose(w: _Writer, p, q=(0.0, 0.0, 0.0, 1.0)):
    w.f64s(np.concatenate([np.asarray(p, np.float64).reshape(3), np.asarray(q, np.float64)]), False)


def _color(w: _Writer, rgba):
    w.pack("4f", 4, *[float(c) for c in rgba])


def _strings(w: _Writer, items):
    w.pack("I", 4, len(items))
    for s in items:
        w.string(str(s))


def _quat_x_to(d) -> np.ndarray:
    """Quaternion (x, y, z, w) rotating +x onto direction ``d``."""
    d = np.asarray(d, np.float64)
    n = np.linalg.norm(d)
    if n < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    d = d / n
    if d[0] < -0.999999:
        return np.array([0.0, 0.0, 1.0, 0.0])
    axis = np.cross([1.0, 0.0, 0.0], d)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + d[0]])
    return q / np.linalg.norm(q)


@dataclass(frozen=True)
class MarkerLook:
    """A ``visualization_msgs/Marker``'s geometry and look (the fields after ``action``).

    Attributes:
      pos, quat: the pose (position; orientation quaternion x, y, z, w); scale: the
        ``scale`` vector (its meaning depends on the marker type); rgba: the colour (0..1);
      points: the ``points`` of an ARROW / LINE_LIST (each (3,)); text: a TEXT marker's text.
    """

    pos: Sequence[float] = (0, 0, 0)
    quat: Sequence[float] = (0, 0, 0, 1)
    scale: Sequence[float] = (1, 1, 1)
    rgba: Sequence[float] = (1, 1, 1, 1)
    points: Sequence = ()
    text: str = ""


def _marker(w: _Writer, stamp_ns, frame_id, ns, mid, mtype, action, look: MarkerLook = MarkerLook()):
    """One CDR ``visualization_msgs/Marker`` into ``w``: header, ``ns``, id ``mid``, type
    ``mtype``, ``action``, and ``look`` (:class:`MarkerLook`: pose, scale, colour, points, text)."""
    w.header(stamp_ns, frame_id)
    w.string(ns)
    w.pack("iii", 4, int(mid), int(mtype), int(action))
    _pose(w, look.pos, look.quat)
    _vec(w, look.scale)
    _color(w, look.rgba)
    w.pack("iI", 4, 0, 0)          # lifetime 0 = forever (until DELETE)
    w.pack("B", 1, 0)              # frame_locked
    w.pack("I", 4, len(look.points))
    for p in look.points:
        _vec(w, p)
    w.pack("I", 4, 0)              # colors
    w.string("")                   # texture_resource
    w.header(0, "")                # texture.header
    w.string("")                   # texture.format
    w.pack("I", 4, 0)              # texture.data
    w.pack("I", 4, 0)              # uv_coordinates
    w.string(look.text)
    w.string("")                   # mesh_resource
    w.string("")                   # mesh_file.filename
    w.pack("I", 4, 0)              # mesh_file.data
    w.pack("B", 1, 0)              # mesh_use_embedded_materials


class MarkerState:
    """What the previous MarkerArray showed, so the next one deletes what disappeared."""

    def __init__(self):
        self.shown: set = set()


def marker_array(records: list, stamp_ns: int, frame_id: str = "base_link", state: Optional[MarkerState] = None,
                 arrow_seconds: float = 0.5) -> bytes:
    """CDR ``visualization_msgs/msg/MarkerArray`` for one frame's ``track_records``.

    Marker ids are track ids, namespaces name the part (see the module docstring); with a
    ``state`` carried frame to frame, markers shown before and absent now are ``DELETE``d.
    """
    items = []
    for r in records:
        tid = r["id"]
        coasting = r["status"] == "coasting"
        rgb = COASTING_RGB if coasting else PALETTE[tid % len(PALETTE)]
        alpha = 0.35 if coasting else 0.8
        p = np.asarray(r["position"], np.float64)
        diam = max((6.0 * r["volume"] / math.pi) ** (1 / 3), 0.03)
        items.append(("track", tid, SPHERE, MarkerLook(pos=p, scale=(diam,) * 3, rgba=(*rgb, alpha))))
        if r.get("extent") is not None:
            lo, hi = p + r["extent"][0], p + r["extent"][1]
            items.append(("box", tid, CUBE, MarkerLook(pos=(lo + hi) / 2, scale=np.maximum(hi - lo, 1e-3),
                                                       rgba=(*rgb, 0.2 if not coasting else 0.1))))
        v = np.asarray(r["velocity"], np.float64)
        speed = float(np.linalg.norm(v))
        if r["velocity_valid"] and speed > 1e-6:
            items.append(("velocity", tid, ARROW, MarkerLook(points=(p, p + v * arrow_seconds),
                                                              scale=(0.015, 0.03, 0.04), rgba=(*rgb, 1.0))))
        dist = r.get("min_robot_distance")
        label = f"{tid}  {speed:.2f} m/s" + ("" if dist is None else f"  {dist:.2f} m") + ("  coasting" if coasting else "")
        items.append(("label", tid, TEXT, MarkerLook(pos=p + [0.0, 0.0, diam / 2 + 0.06], scale=(0.0, 0.0, 0.06),
                                                      rgba=(1.0, 1.0, 1.0, 1.0), text=label)))
        if r.get("closest_point_object") is not None and r.get("closest_point_robot") is not None:
            items.append(("clearance", tid, LINE_LIST,
                          MarkerLook(points=(r["closest_point_object"], r["closest_point_robot"]),
                                     scale=(0.005, 0.0, 0.0), rgba=(1.0, 0.2, 0.2, 0.9))))
    now = {(ns, tid) for ns, tid, _, _ in items}
    gone = sorted(state.shown - now) if state is not None else []
    w = _Writer()
    w.pack("I", 4, len(items) + len(gone))
    for ns, tid in gone:
        _marker(w, stamp_ns, frame_id, ns, tid, SPHERE, DELETE)
    for ns, tid, mtype, look in items:
        _marker(w, stamp_ns, frame_id, ns, tid, mtype, ADD, look)
    if state is not None:
        state.shown = now
    return w.done()


def _cov36(block) -> np.ndarray:
    c = np.zeros((6, 6))
    c[:3, :3] = block
    c[3, 3] = c[4, 4] = c[5, 5] = UNKNOWN_VARIANCE
    return c


def track_array(records: list, stamp_ns: int, frame_id: str = "base_link", link_names: Sequence[str] = ()) -> bytes:
    """CDR ``jaxtrack_msgs/msg/TrackArray`` for one frame's ``track_records``. Unknown
    values are NaN (distance without a robot) or 0 (time since update when not tracked)."""
    w = _Writer()
    w.header(stamp_ns, frame_id)
    _strings(w, link_names)
    w.pack("I", 4, len(records))
    nan3 = (math.nan,) * 3
    for r in records:
        cov = r.get("covariance")
        if cov is None:
            cov = np.diag(np.square(np.concatenate([r["position_std"], r["velocity_std"]])))
        w.pack("IB", 4, r["id"], r["status_code"])
        _pose(w, r["position"])
        w.f64s(_cov36(cov[:3, :3]), False)
        w.f64s(np.concatenate([r["velocity"], np.zeros(3)]), False)
        w.f64s(_cov36(cov[3:, 3:]), False)
        w.pack("B", 1, int(r["velocity_valid"]))
        _vec(w, r["position_std"])
        _vec(w, r["velocity_std"])
        ext = r.get("extent") or ((0.0,) * 3, (0.0,) * 3)
        _vec(w, ext[0])
        _vec(w, ext[1])
        w.pack("d", 8, r["time_since_update"] if r["time_since_update"] is not None else 0.0)
        w.pack("I", 4, r["n_points"])
        w.pack("d", 8, r["volume"])
        w.pack("I", 4, r["age"])
        w.pack("d", 8, r["min_robot_distance"] if r["min_robot_distance"] is not None else math.nan)
        w.string(r.get("nearest_link") or "")
        _vec(w, r.get("closest_point_object") or nan3)
        _vec(w, r.get("closest_point_robot") or nan3)
        ld = r.get("link_distance_values")
        w.f64s(np.zeros(0) if ld is None else np.where(np.isfinite(ld), ld, math.nan), True)
        pred = r.get("prediction")
        w.pack("d", 8, pred["horizon"] if pred else 0.0)
        _vec(w, pred["position"] if pred else r["position"])
        _vec(w, pred["position_std"] if pred else r["position_std"])
    return w.done()


# --------------------------------------------------------------------------------------
# Ground truth (CDR)
# --------------------------------------------------------------------------------------


def encode_ground_truth(stamp_ns: int, truth: dict, frame_id: str = "base_link") -> bytes:
    """One frame of truth (dict with ids, names, center (O,3), visible_centroid, velocity,
    n_visible, present) -> CDR ``jaxtrack_msgs/msg/GroundTruth``."""
    w = _Writer()
    w.header(stamp_ns, frame_id)
    ids = [int(i) for i in truth["ids"]]
    w.pack("I", 4, len(ids))
    if ids:
        w.pack(f"{len(ids)}q", 8, *ids)
    _strings(w, truth["names"])
    for key in ("center", "visible_centroid", "velocity"):
        a = np.asarray(truth[key], np.float64).reshape(-1, 3)
        w.pack("I", 4, len(a))
        if len(a):
            w.f64s(a, False)
    nv = [int(v) for v in truth["n_visible"]]
    w.pack(f"I{len(nv)}I", 4, len(nv), *nv)
    pr = [int(bool(v)) for v in truth["present"]]
    w.pack(f"I{len(pr)}B", 4, len(pr), *pr)
    return w.done()


def decode_ground_truth(data) -> dict:
    """CDR ``jaxtrack_msgs/msg/GroundTruth`` -> the truth dict (``stamp_ns`` included) that
    ``read_recording`` stacks into ``GroundTruth``."""
    r = _Reader(data)
    stamp, _ = r.header()
    n = r.u32()
    ids = np.array(r.unpack(f"{n}q", 8 * n, 8), np.int64) if n else np.zeros(0, np.int64)
    names = tuple(r.string() for _ in range(r.u32()))
    arrs = {}
    for key in ("center", "visible_centroid", "velocity"):
        k = r.u32()
        arrs[key] = r.f64_array(3 * k).reshape(k, 3)
    k = r.u32()
    n_visible = np.array(r.unpack(f"{k}I", 4 * k, 4), np.int64) if k else np.zeros(0, np.int64)
    k = r.u32()
    present = np.array(r.unpack(f"{k}B", k, 1), bool) if k else np.zeros(0, bool)
    return {"stamp_ns": stamp, "ids": ids, "names": names, **arrs, "n_visible": n_visible, "present": present}
