"""A ROS 2 node: ``python -m jaxtrack.ros`` (in a sourced ROS 2 workspace).

It subscribes to the topics ``jaxtrack track`` reads from a recording -- depth
``sensor_msgs/msg/Image`` + ``CameraInfo``, ``PointCloud2``, ``JointState``, ``/tf`` and
``/tf_static`` -- as raw CDR, runs the jitted step on every assembled frame and publishes

* ``/jaxtrack/markers``: ``visualization_msgs/msg/MarkerArray`` (RViz), and
* ``/jaxtrack/tracks``: ``jaxtrack_msgs/msg/TrackArray`` when a ``jaxtrack_msgs`` package
  with that message is built in the workspace (its definition is
  ``jaxtrack.io.markers.TRACK_ARRAY_DEFINITION``), else ``/jaxtrack/tracks_json``: a
  ``std_msgs/msg/String`` holding the JSON tracks message of ``jaxtrack track --format json``.

Frames are assembled by the same code as the MCAP reader: :class:`LiveSource` presents the
subscriptions as an ``McapSource`` whose messages arrive while it is read, and the node runs
``jaxtrack.io.replay.track_recording`` on it in a worker thread. Everything below rclpy
(this source, assembly, the step, the payloads) runs and is tested without ROS; only
:func:`main` imports rclpy, which comes from the user's ROS 2 installation.

Usage::

    source /opt/ros/jazzy/setup.bash
    python -m jaxtrack.ros --config default --robot robolink_rl_dp5 \\
        [--depth-topics /cam0/depth/image_raw ...] [--cloud-topics /points] [--joint-topic /joint_states] \\
        [--base-frame base_link] [--predict 0.5]

Without topic arguments it subscribes to every topic of the reader's types that is
advertised within ``--discover`` seconds.
"""

from __future__ import annotations

if __name__ == "__main__":  # pragma: no cover - the allocator's restart before any import (jaxtrack.allocator)
    from jaxtrack.allocator import restart_with_tunables

    restart_with_tunables()

import argparse
import json
import queue
import sys
import threading
import time
from pathlib import Path
from typing import Optional

from .io import ros2
from .io.errors import TopicError
from .io.markers import MARKER_ARRAY, TRACK_ARRAY, MarkerState, marker_array, track_array
from .io.reader import McapSource, TopicInfo

__all__ = ["LiveSource", "Publisher", "READ_TYPES", "main"]

READ_TYPES = (ros2.IMAGE, ros2.CAMERA_INFO, ros2.POINT_CLOUD2, ros2.JOINT_STATE, ros2.TF_MESSAGE)
STRING = "std_msgs/msg/String"
STATIC_TOPICS = ("/tf_static",)


class LiveSource(McapSource):
    """Subscriptions presented as an ``McapSource`` for ``iter_frames``.

    ``put(topic, data)`` (from the subscription callbacks) queues raw CDR; ``iter_messages``
    yields the queued messages in arrival order and blocks for more until ``close()``;
    ``first_messages(topic, n)`` waits up to ``first_timeout`` s for a topic's first ``n``
    messages (kept aside as they arrive, so the assembly's pre-scan of shapes and periods
    consumes nothing from the queue); the latched ``/tf_static`` is read as everything
    received so far. When the queue holds
    ``max_queue`` messages (the tracker fell behind), the oldest are dropped and counted.

    Args:
      topics: {topic: ROS 2 type name}.
    """

    KEEP_FIRST = 64  # first messages kept per topic for first_messages

    def __init__(self, topics: dict, *, first_timeout: float = 30.0, max_queue: int = 4096):
        self.path = Path("ros2-live")
        self.files = []
        self.metadata = {}
        self.progress = False
        self.topics = {t: TopicInfo(t, ty, "cdr", -1, ros2.MESSAGE_DEFINITIONS.get(ty, "").encode())
                       for t, ty in topics.items()}
        self.first_timeout = float(first_timeout)
        self._q: queue.Queue = queue.Queue(maxsize=int(max_queue))
        self._first: dict = {}  # topic -> its first KEEP_FIRST messages
        self._static: list = []
        self._cv = threading.Condition()
        self.closed = False
        self.received = 0
        self.dropped = 0

    def put(self, topic: str, data: bytes, log_time_ns: Optional[int] = None) -> None:
        info = self.topics.get(topic)
        if info is None or self.closed:
            return
        item = (info, time.time_ns() if log_time_ns is None else int(log_time_ns), memoryview(bytes(data)))
        with self._cv:
            self.received += 1
            firsts = self._first.setdefault(topic, [])
            if len(firsts) < self.KEEP_FIRST:
                firsts.append(item)
            if topic in STATIC_TOPICS:
                self._static.append(item)
            self._cv.notify_all()
        if topic in STATIC_TOPICS:
            return
        while True:
            try:
                self._q.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def close(self) -> None:
        """No more messages: ``iter_messages`` ends once the queue is empty."""
        with self._cv:
            self.closed = True
            self._cv.notify_all()

    def first_messages(self, topic: str, n: int = 1) -> list:
        """The first ``n`` messages of ``topic``, waiting up to ``first_timeout`` s for them;
        fewer if the stream closes or the wait ends after at least one arrived."""
        n = min(int(n), self.KEEP_FIRST)
        end = time.monotonic() + self.first_timeout
        with self._cv:
            while len(self._first.get(topic, ())) < n:
                left = end - time.monotonic()
                if left <= 0 or self.closed:
                    break
                self._cv.wait(left)
            got = list(self._first.get(topic, ()))[:n]
        if not got:
            raise TopicError(f"{self.path}: no message on {topic!r} within {self.first_timeout:g} s "
                             f"(is its publisher running?)")
        return got

    def iter_messages(self, topics=None, progress=None, desc: str = "reading"):
        want = None if topics is None else set(topics)
        if want is not None and want <= set(STATIC_TOPICS):
            with self._cv:
                items = list(self._static)
            yield from (i for i in items if i[0].topic in want)
            return
        while True:
            try:
                item = self._q.get(timeout=0.05)
            except queue.Empty:
                if self.closed and self._q.empty():
                    return
                continue
            if want is None or item[0].topic in want:
                yield item


class Publisher:
    """The node's outgoing payloads for one frame (no rclpy): ``__call__`` is
    ``track_recording``'s ``on_frame``; ``send(topic, type, cdr)`` does the publishing."""

    def __init__(self, send, base_frame: str, typed_tracks: bool = True):
        self.send, self.base_frame, self.typed = send, base_frame, typed_tracks
        self.markers = MarkerState()
        self.frames = 0

    def __call__(self, info, output, records, link_names):
        stamp = info.stamp_ns
        self.send("/jaxtrack/markers", MARKER_ARRAY, marker_array(records, stamp, self.base_frame, self.markers))
        if self.typed:
            self.send("/jaxtrack/tracks", TRACK_ARRAY, track_array(records, stamp, self.base_frame, link_names))
        else:
            from .io.writer import _json, tracks_message

            text = _json(tracks_message(output, stamp, self.base_frame, records)).decode()
            self.send("/jaxtrack/tracks_json", STRING, string_message(text))
        self.frames += 1


def string_message(text: str) -> bytes:
    """CDR ``std_msgs/msg/String``."""
    w = ros2._Writer()
    w.string(text)
    return w.done()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m jaxtrack.ros", description="jaxtrack as a ROS 2 node")
    ap.add_argument("--config", default=None, help="tracker YAML (default: configs/default.yaml)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--robot", default=None, help="built-in robot name (default: the config's robot)")
    g.add_argument("--urdf", default=None, help="URDF path of the robot")
    ap.add_argument("--no-robot", action="store_true", help="no self-filter")
    ap.add_argument("--depth-topics", nargs="*", default=None, help="depth Image topics (default: discover)")
    ap.add_argument("--cloud-topics", nargs="*", default=None, help="PointCloud2 topics (default: discover)")
    ap.add_argument("--joint-topic", default=None, help="JointState topic (default: discover)")
    ap.add_argument("--base-frame", default=None, help="base frame (default: the robot's base link)")
    ap.add_argument("--predict", type=float, default=None, metavar="SECONDS", help="predicted positions ahead")
    ap.add_argument("--discover", type=float, default=3.0, help="seconds to wait for topics (default 3)")
    return ap


def main(argv=None) -> int:  # pragma: no cover - needs a ROS 2 installation
    args = build_parser().parse_args(argv)
    try:
        import rclpy
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        print("python -m jaxtrack.ros: error: rclpy not found; source your ROS 2 installation first "
              "(e.g. `source /opt/ros/jazzy/setup.bash`)", file=sys.stderr)
        return 2
    from .config import load_config
    from .robot import load_robot

    settings = load_config(args.config)
    source_name = None if args.no_robot else (args.urdf or args.robot or settings.robot)
    robot = load_robot(source_name) if source_name else None
    rclpy.init()
    node = rclpy.create_node("jaxtrack")
    log = node.get_logger()
    time.sleep(args.discover)
    topics = _chosen_topics(node, args)
    if topics is None:
        return 2
    src = LiveSource(topics)
    subs = _subscribe(node, topics, src, get_message)  # noqa: F841 - held while spinning
    typed = _tracks_typed(log, get_message)
    base = args.base_frame or (robot.base_link if robot is not None else "base_link")
    pub = Publisher(_sender(node, get_message), base, typed)
    result = {}
    th = threading.Thread(target=_track_live, args=(rclpy, log, src, settings, robot, pub, args, result), daemon=True)
    th.start()
    log.info(f"jaxtrack: tracking {sorted(topics)}; publishing /jaxtrack/markers and "
             f"{'/jaxtrack/tracks' if typed else '/jaxtrack/tracks_json'}")
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, Exception):  # noqa: BLE001 - shutdown from the worker ends spin
        pass
    finally:
        src.close()
        th.join(timeout=10)
    print(json.dumps({k: result.get(k) for k in ("frames", "tracks_seen", "step_ms_median")}, default=str))
    return 0


def _chosen_topics(node, args) -> Optional[dict]:  # pragma: no cover - needs a ROS 2 installation
    """{topic: type} of the advertised topics to read, narrowed by the arguments; None (after
    logging an error) when a topic the arguments name is not advertised."""
    advertised = dict((n, t[0]) for n, t in node.get_topic_names_and_types() if t and t[0] in READ_TYPES)
    topics = {t: ty for t, ty in advertised.items()
              if not ((ty == ros2.IMAGE and args.depth_topics is not None and t not in args.depth_topics)
                      or (ty == ros2.POINT_CLOUD2 and args.cloud_topics is not None and t not in args.cloud_topics)
                      or (ty == ros2.JOINT_STATE and args.joint_topic is not None and t != args.joint_topic))}
    for t in (args.depth_topics or []) + (args.cloud_topics or []):
        if t not in topics:
            node.get_logger().error(f"topic {t} is not advertised; advertised: {sorted(advertised)}")
            return None
    return topics


def _subscribe(node, topics: dict, src: LiveSource, get_message) -> list:  # pragma: no cover - needs ROS 2
    """Raw subscriptions feeding ``src``: latched for static TF, sensor QoS for images and clouds."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
    subs = []
    for t, ty in topics.items():
        qos = latched if t in STATIC_TOPICS else (qos_profile_sensor_data if ty in (ros2.IMAGE, ros2.POINT_CLOUD2) else 10)
        subs.append(node.create_subscription(get_message(ty), t, lambda data, t=t: src.put(t, data), qos, raw=True))
    return subs


def _tracks_typed(log, get_message) -> bool:  # pragma: no cover - needs a ROS 2 installation
    """Whether jaxtrack_msgs is built (TrackArray), else tracks go out as JSON strings."""
    try:
        get_message(TRACK_ARRAY)
        return True
    except (AttributeError, ModuleNotFoundError, ValueError):
        log.warning("jaxtrack_msgs is not built in this workspace: tracks go to /jaxtrack/tracks_json (std_msgs/String)")
        return False


def _sender(node, get_message):  # pragma: no cover - needs a ROS 2 installation
    """``send(topic, type_name, cdr)``: publish serialized bytes, a publisher per topic on first use."""
    pubs = {}

    def send(topic, type_name, cdr):
        if topic not in pubs:
            pubs[topic] = node.create_publisher(get_message(type_name), topic, 10)
        pubs[topic].publish(cdr)  # rclpy publishes bytes as an already serialized message

    return send


def _track_live(rclpy, log, src, settings, robot, pub, args, result: dict) -> None:  # pragma: no cover
    """The worker thread: track ``src`` until it ends, then shut rclpy down (ends the spin)."""
    from .io.replay import ReplayOptions, track_recording

    try:
        kw = dict(camera_topics=args.depth_topics, cloud_topics=args.cloud_topics,
                  joint_topic=args.joint_topic, base_frame=args.base_frame)
        result.update(track_recording(src, (settings.config, settings.params), robot, progress=False,
                                      options=ReplayOptions(predict=args.predict, on_frame=pub),
                                      **{k: v for k, v in kw.items() if v is not None}))
    except Exception as exc:  # noqa: BLE001 - report and stop the node
        log.error(f"tracking stopped: {type(exc).__name__}: {exc}")
    finally:
        rclpy.shutdown()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
