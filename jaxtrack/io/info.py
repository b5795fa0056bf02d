"""``jaxtrack info INPUT``: what a recording holds and what jaxtrack would read from it.

Like ``ros2 bag info`` (storage, duration, topics with types, counts and rates) plus what
tracking needs: the TF tree, the topics jaxtrack would take as depth cameras, point clouds
and joint states, each camera's nominal rate and the master clock, and what is missing
(a sensor frame TF cannot connect to the base, no joint states for the robot, no
CameraInfo, an ambiguous base frame) with the ``jaxtrack track`` flag that fixes it.
"""

from __future__ import annotations

from typing import Optional

from . import ros2
from .errors import JaxtrackIOError, MessageDecodeError
from .policy import nominal_period_ns
from .reader import natural_key, open_source
from .tf import TFBuffer

__all__ = ["recording_info", "format_info", "main"]

_DEPTH = ("16UC1", "mono16", "32FC1")
_SENSOR_TYPES = (ros2.IMAGE, ros2.POINT_CLOUD2, ros2.CAMERA_INFO, ros2.JOINT_STATE)


def _first(src, topic, n=32):
    out = []
    for info, _, data in src.first_messages(topic, n):
        try:
            out.append(ros2.decode(info.type, data, info.schema_data, info.encoding))
        except MessageDecodeError:
            continue
    return out


def _tf_tree(src) -> TFBuffer:
    tf = TFBuffer()
    for topic, static in (("/tf_static", True), ("/tf", False)):
        if topic not in src.topics or src.topics[topic].type != ros2.TF_MESSAGE:
            continue
        msgs = src.iter_messages([topic], progress=False) if static else src.first_messages(topic, 50)
        for info, _, data in msgs:
            try:
                for t in ros2.decode(info.type, data, info.schema_data, info.encoding):
                    tf.add(t, static=static)
            except MessageDecodeError:
                continue
    return tf


def _tree_lines(tf: TFBuffer) -> list:
    children: dict = {}
    for c, p in tf._parents.items():
        children.setdefault(p, []).append(c)
    roots = sorted({p for p in children if p not in tf._parents}, key=natural_key)
    lines = []

    def walk(f, depth):
        kind = "" if f not in tf._parents else (" (static)" if (tf._parents[f], f) in tf.static else " (dynamic)")
        lines.append("  " * depth + f + kind)
        for c in sorted(children.get(f, []), key=natural_key):
            walk(c, depth + 1)

    for r in roots:
        walk(r, 0)
    return lines


def _sensor(src, topic, kind) -> dict:
    msgs = _first(src, topic)
    period = nominal_period_ns([m.stamp_ns for m in msgs])
    d = {"topic": topic, "kind": kind, "frame_id": msgs[0].frame_id if msgs else None,
         "nominal_rate_hz": None if not period else 1e9 / period}
    if msgs and kind == "camera":
        d.update(height=msgs[0].height, width=msgs[0].width, encoding=msgs[0].encoding)
    elif msgs:
        d.update(points=msgs[0].height * msgs[0].width)
    return d


def assembly_stats(path, cameras, clouds, progress: bool = False) -> dict:
    """Read statistics of a full pass of the frame assembly over the topics ``cameras`` and
    ``clouds`` (no tracking; sensor poses do not change them, so all are the identity)."""
    import numpy as np

    from .assemble import iter_frames

    eye = {t: np.eye(4) for t in list(cameras) + list(clouds)}
    it = iter_frames(path, None, joint_topic=False, base_frame="base", extrinsics=eye, tf_topics=(),
                     camera_topics=tuple(cameras), cloud_topics=tuple(clouds), progress=progress)
    for _ in it:
        pass
    it.close()
    return it.stats.as_dict()


def recording_info(path, base_frame: Optional[str] = None) -> dict:
    """A dict describing ``path`` (see the module docstring); ``format_info`` prints it."""
    src = open_source(path)
    span = ((src.end_ns or 0) - (src.start_ns or 0)) * 1e-9
    topics = []
    for t in sorted(src.topics.values(), key=lambda t: natural_key(t.topic)):
        rate = (t.count - 1) / span if span > 0 and t.count > 1 else None
        topics.append({"topic": t.topic, "type": t.type, "encoding": t.encoding, "count": t.count, "rate_hz": rate})
    cams, clouds = [], []
    for t in src.topics_of_type(ros2.IMAGE):
        first = _first(src, t, 1)
        if src.topics[t].count and first and first[0].encoding in _DEPTH:
            cams.append(_sensor(src, t, "camera"))
    for t in src.topics_of_type(ros2.POINT_CLOUD2):
        if src.topics[t].count:
            clouds.append(_sensor(src, t, "cloud"))
    js = [t for t in src.topics_of_type(ros2.JOINT_STATE) if src.topics[t].count]
    joint_topic = ([t for t in js if t.endswith("joint_states")] or js or [None])[0]
    joints = list(_first(src, joint_topic, 1)[0].names) if joint_topic and _first(src, joint_topic, 1) else []
    tf = _tf_tree(src)
    missing = _missing(src, tf, cams, clouds, joint_topic, base_frame)
    sensors = cams + clouds
    rated = [s for s in sensors if s["nominal_rate_hz"]]
    master = max(rated, key=lambda s: s["nominal_rate_hz"]) if rated else (sensors[0] if sensors else None)
    src.close()
    return {
        "input": str(path), "storage": "sqlite3" if type(src).__name__ == "Db3Source" else "mcap",
        "duration_s": span, "messages": sum(max(t.count, 0) for t in src.topics.values()),
        "topics": topics, "tf_tree": _tree_lines(tf), "base_frame": missing.pop("_base"),
        "cameras": cams, "clouds": clouds, "joint_topic": joint_topic, "joint_names": joints,
        "master": None if master is None else {"topic": master["topic"], "rate_hz": master["nominal_rate_hz"]},
        "missing": missing["items"],
    }


def _missing(src, tf, cams, clouds, joint_topic, base_frame) -> dict:
    items = []
    roots = sorted({f for f in tf.frames() if f not in tf._parents})
    base = base_frame or (roots[0] if len(roots) == 1 else None)
    if base is None:
        items.append({"what": f"no single TF root to use as the base frame (roots: {roots or 'none'})",
                      "fix": "--base-frame FRAME"})
    infos = {m.frame_id for t in src.topics_of_type(ros2.CAMERA_INFO) for m in _first(src, t, 1)}
    for s in cams + clouds:
        f = s["frame_id"]
        if base is None and f is not None and f not in tf.frames():
            items.append({"what": f"no TF for {s['topic']!r} (frame {f!r})",
                          "fix": f"--extrinsics FILE or --static-tf BASE {f} x y z qx qy qz qw"})
        if base is not None and f is not None:
            try:
                tf.lookup(base, f, 0)
            except JaxtrackIOError:
                items.append({"what": f"no TF from {s['topic']!r} (frame {f!r}) to base frame {base!r}",
                              "fix": f"--extrinsics FILE or --static-tf {base} {f} x y z qx qy qz qw"})
        if s["kind"] == "camera" and f not in infos:
            items.append({"what": f"no sensor_msgs/msg/CameraInfo for depth topic {s['topic']!r} (frame {f!r})",
                          "fix": "record the camera_info topic with the images"})
    if joint_topic is None:
        items.append({"what": "no sensor_msgs/msg/JointState topic: the robot cannot be posed for the self-filter",
                      "fix": "--no-robot"})
    if not cams and not clouds:
        items.append({"what": "no depth image (16UC1/32FC1) or PointCloud2 topic", "fix": "--topics TOPIC ..."})
    return {"items": items, "_base": base}


def format_info(d: dict) -> str:
    out = [f"{d['input']}  ({d['storage']}, {d['duration_s']:.2f} s, {d['messages']} messages)", "", "topics:"]
    w = max([len(t["topic"]) for t in d["topics"]] + [5])
    for t in d["topics"]:
        rate = "" if t["rate_hz"] is None else f"{t['rate_hz']:8.2f} Hz"
        out.append(f"  {t['topic']:<{w}}  {t['type']:<32} {t['count']:>7} msgs {rate}")
    out += ["", "TF tree:"] + (["  " + ln for ln in d["tf_tree"]] or ["  (no /tf or /tf_static)"])
    out += ["", f"jaxtrack would read (base frame {d['base_frame'] or '?'}):"]
    for s in d["cameras"]:
        out.append(f"  camera  {s['topic']}  {s.get('height')}x{s.get('width')} {s.get('encoding')}  frame "
                   f"{s['frame_id']}  {_hz(s['nominal_rate_hz'])}")
    for s in d["clouds"]:
        out.append(f"  cloud   {s['topic']}  {s.get('points')} points  frame {s['frame_id']}  {_hz(s['nominal_rate_hz'])}")
    out.append(f"  joints  {d['joint_topic'] or '(none)'}  {d['joint_names']}")
    if d["master"]:
        out.append(f"  master clock: {d['master']['topic']} ({_hz(d['master']['rate_hz'])})")
    if d.get("read"):
        from .replay import format_sources

        out += ["", f"frame assembly ({d['read']['frames']} frames):"] + format_sources(d["read"])
    out += ["", "missing:" if d["missing"] else "missing: nothing"]
    out += [f"  {m['what']}  ->  {m['fix']}" for m in d["missing"]]
    return "\n".join(out)


def _hz(r) -> str:
    return "rate ?" if not r else f"{r:.2f} Hz"


def main(args) -> int:
    """``jaxtrack info INPUT [--base-frame FRAME] [--json]``: the recording's description and
    the per-camera statistics of one pass of the frame assembly."""
    import json

    d = recording_info(args.input, getattr(args, "base_frame", None))
    if d["cameras"] or d["clouds"]:
        d["read"] = assembly_stats(args.input, [c["topic"] for c in d["cameras"]], [c["topic"] for c in d["clouds"]],
                                   progress=not args.json)
    print(json.dumps(d, indent=2) if args.json else format_info(d))
    return 0
