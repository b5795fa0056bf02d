"""Replay a recording through the tracker frame by frame, as a real-time loop would.

``track_recording`` streams frames from an MCAP (``iter_frames``), runs the jitted
``Tracker.step`` on each (blocking on its result, so each frame's time is its latency),
writes ``/jaxtrack/tracks`` + a Foxglove scene (``TrackWriter``) and a CSV of tracks, and
returns a summary: frames, tracks seen, per-frame step time (median, p99), dropped counts.
SIGTERM and Ctrl-C stop the loop cleanly: the outputs hold the frames done, the same frames
in each. Outputs are refused when one is an input or the other (``check_outputs``) and are
written atomically (``jaxtrack.io.files``): an existing file is replaced only by a complete
one, and on a write error (read-only or full disk) nothing is left behind.
"""

from __future__ import annotations

import contextlib
import csv as _csv
import os
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..errors import UsageError
from ..interrupts import deferred_interrupts
from .assemble import iter_frames
from .files import AtomicFile, check_outputs
from .markers import step_records
from .writer import TrackWriter, sigterm_as_interrupt

__all__ = ["track_recording", "ReplayOptions", "CSV_COLUMNS", "add_arguments", "read_options_from_args", "format_sources"]

CSV_COLUMNS = ["frame", "stamp_ns", "t", "id", "status", "x", "y", "z", "vx", "vy", "vz", "velocity_valid",
               "n_points", "volume", "age", "min_robot_distance",
               "status_name", "x_std", "y_std", "z_std", "vx_std", "vy_std", "vz_std", "time_since_update",
               "nearest_link", "object_x", "object_y", "object_z", "robot_x", "robot_y", "robot_z",
               "predict_s", "predict_x", "predict_y", "predict_z", "predict_x_std", "predict_y_std", "predict_z_std"]

_DROP_COUNTS = ("voxels_dropped", "clusters_dropped", "tracks_dropped", "outside_grid")
_SCENERY_COUNTS = ("on_background", "on_plane")  # points static scenery removal took (jaxtrack.background)


def _make_tracker(settings, robot, it_shape, max_points):
    """A Tracker whose input capacities fit the recording (``it_shape`` (C, H, W), ``max_points``)."""
    from ..capacity import fit_config_to_shape
    from ..config import load_config
    from ..pipeline import Tracker
    from ..types import Config

    if isinstance(settings, Tracker):
        return settings
    if isinstance(settings, tuple):  # (Config, Params)
        config, params = settings
    elif isinstance(settings, Config):
        config, params = settings, None
    else:
        loaded = load_config(settings)
        config, params = loaded.config, loaded.params
        robot = loaded.robot if robot is None else robot
    return Tracker(fit_config_to_shape(config, it_shape, max_points), params, robot)


def _f6(v) -> str:
    return "" if v is None else f"{float(v):.6f}"


def csv_row(index: int, stamp_ns: int, t_rel: float, r: dict) -> list:
    """One CSV row (``CSV_COLUMNS``) of a track record (``markers.track_records``); empty
    cells where a value is unknown (no robot, no prediction)."""
    pred = r.get("prediction")
    none3 = (None, None, None)
    return [index, stamp_ns, f"{t_rel:.6f}", r["id"], r["status_code"], *map(_f6, r["position"]),
            *map(_f6, r["velocity"]), int(r["velocity_valid"]), r["n_points"], f"{r['volume']:.9g}", r["age"],
            _f6(r["min_robot_distance"]), r["status"], *map(_f6, r["position_std"]), *map(_f6, r["velocity_std"]),
            _f6(r["time_since_update"]), r.get("nearest_link") or "",
            *map(_f6, r.get("closest_point_object") or none3), *map(_f6, r.get("closest_point_robot") or none3),
            _f6(pred["horizon"] if pred else None), *map(_f6, pred["position"] if pred else none3),
            *map(_f6, pred["position_std"] if pred else none3)]


@dataclass(frozen=True)
class ReplayOptions:
    """What runs alongside :func:`track_recording`'s tracking.

    Attributes:
      out_format: the ``TrackWriter`` format of ``out`` (``"ros2"`` CDR TrackArray +
        MarkerArray, ``"json"`` JSON + Foxglove SceneUpdate, ``"both"``).
      predict: seconds; adds each track's predicted position and its std at t + predict
        to every output.
      live: a ``jaxtrack.live.LiveView`` fed every frame (or None).
      pace: replay pacing (``--rate``), 1.0 = real time by the recording's stamps, 0 = as
        fast as possible.
      on_frame: ``f(info, output, records, link_names)`` called after every frame with the
        host ``Output`` and its ``markers.track_records`` (the ROS 2 node publishes from it).
    """

    out_format: str = "json"
    predict: Optional[float] = None
    live: object = None
    pace: float = 0.0
    on_frame: Optional[Callable] = None


class _ReplayStats:
    """What the replay loop measures and counts, frame by frame."""

    def __init__(self):
        self.times, self.stamps, self.seen = [], [], set()
        self.host_times, self.live_times = [], []
        self.max_alive = 0
        self.dropped = {k: 0 for k in _DROP_COUNTS}
        self.scenery = {k: 0 for k in _SCENERY_COUNTS}
        self.first_step = None
        self.interrupted = False

    def step(self, dt: float, stamp_ns: int) -> None:
        """One tracker step of ``dt`` s (the first, compiling one is kept apart)."""
        if self.first_step is None:
            self.first_step = dt
        else:
            self.times.append(dt)
        self.stamps.append(stamp_ns)

    def output(self, host) -> None:
        """The alive tracks and the dropped / scenery counts of one host ``Output``."""
        tr = host.tracks
        alive = (tr.id >= 0) & (tr.status != 0)
        self.seen.update(int(i) for i in tr.id[alive])
        self.max_alive = max(self.max_alive, int(alive.sum()))
        for k in _DROP_COUNTS:
            self.dropped[k] += int(getattr(host.counts, k))
        for k in _SCENERY_COUNTS:
            self.scenery[k] += int(getattr(host.counts, k))


def track_recording(input, settings=None, robot=None, out=None, csv=None, progress: bool = True, *,
                    options: ReplayOptions = ReplayOptions(), **read_kw) -> dict:
    """Track a recording frame by frame.

    Args:
      input: ``.mcap`` file or ROS 2 bag directory.
      settings: a ``Tracker``, a ``Config`` or ``(Config, Params)``, or a config name/path for
        ``Tracker.from_config`` (None = ``default``). Camera/point capacities are taken from
        the recording (a given ``Tracker`` must already match it).
      robot: a ``Robot`` (or name/URDF path) for the self-filter and the joint mapping;
        None = the config's ``robot:`` entry.
      out: output ``.mcap`` for ``TrackWriter``, or None (its format: ``options.out_format``).
      csv: output CSV of alive tracks per frame (columns ``CSV_COLUMNS``), or None.
      input may also be an open ``McapSource`` (e.g. ``jaxtrack.ros.LiveSource``).
      progress: tqdm bar while reading.
      options: :class:`ReplayOptions` (``out_format``, ``predict``, ``live``, ``pace``,
        ``on_frame``), e.g. ``track_recording(src, cfg, options=ReplayOptions(on_frame=f))``.
      ``read_kw``: passed to ``iter_frames`` (topics, tolerance, extrinsics, ...).

    Returns:
      dict: frames, tracks_seen, max_alive, step_ms_median, step_ms_p99, step_ms_max,
      first_step_s (includes compilation), wall_s, frames_over_period (frames whose step
      took longer than the recording's median frame period), dropped (tracker counts summed
      over frames: voxels/clusters/tracks dropped, points outside the grid), read (reader
      stats: late/duplicate messages, masked cameras, points/pixels over capacity),
      interrupted (True if stopped by Ctrl-C / SIGTERM), out, csv, host_ms_median (per
      frame: records, writers, CSV), live_ms_median (per frame: handing the frame to the
      live view) and live (its counters) with ``live``.
    """
    from ..config import config_files

    t_wall = time.perf_counter()
    check_outputs({"INPUT": input if isinstance(input, (str, os.PathLike)) else None, "--config": config_files(settings) if isinstance(settings, (str, os.PathLike)) else None,
                   "--urdf": robot if isinstance(robot, (str, os.PathLike)) and str(robot).endswith(".urdf") else None},
                  {"--out": out, "--csv": csv})
    it, tracker = _open_replay(input, settings, robot, progress, read_kw)
    link_names = tuple(tracker.robot.link_names) if tracker.robot is not None else ()
    ahead = None
    if options.predict:
        from ..clearance import predictor

        ahead = predictor(tracker, float(options.predict))
    state = tracker.init()
    stats = _ReplayStats()
    with contextlib.ExitStack() as stack:
        stack.enter_context(sigterm_as_interrupt())
        stack.callback(it.close)
        # both outputs exist from the start, so an interrupt at any frame leaves the same
        # frames in each; a frame's rows and messages are written with Ctrl-C held back
        tw = None if out is None else stack.enter_context(TrackWriter(
            out, it.base_frame, start_ns=it.start_ns or 0, metadata={"source": str(input)},
            format=options.out_format, link_names=link_names))
        writer = None if csv is None else _csv_writer(stack, csv)
        try:
            _replay_loop(it, tracker, state, (tw, writer, ahead, link_names), options, stats)
        except KeyboardInterrupt:
            stats.interrupted = True
    return _replay_summary(input, stats, tracker, it, (out, tw, csv), options.live, t_wall)


def _open_replay(input, settings, robot, progress: bool, read_kw: dict):
    """The frame iterator of ``input`` and a tracker sized to it."""
    from ..pipeline import Tracker

    given = settings if isinstance(settings, Tracker) else None
    robot_obj = given.robot if given is not None else robot
    if isinstance(robot_obj, str):
        from ..robot import load_robot

        robot_obj = load_robot(robot_obj)
    it = iter_frames(input, robot_obj if robot_obj is not None and hasattr(robot_obj, "joint_names") else None,
                     config=given.config if given is not None else None, progress=progress, **read_kw)
    return it, _make_tracker(settings, robot_obj, it.shape, it.max_points)


def _csv_writer(stack: contextlib.ExitStack, csv):
    """A CSV writer on ``csv`` (atomic, kept when interrupted) with the header written."""
    fh = stack.enter_context(AtomicFile(csv, "w", partial_ok=True, newline=""))
    writer = _csv.writer(fh)
    writer.writerow(CSV_COLUMNS)
    return writer


def _replay_loop(it, tracker, state, sinks, options: ReplayOptions, stats: _ReplayStats) -> None:
    """Step the tracker from ``state`` over every frame of ``it`` and hand each output to the ``sinks``
    (track writer, CSV writer, predictor, link names), ``on_frame`` and the live view."""
    import jax

    tw, writer, ahead, link_names = sinks
    live = options.live
    wall0 = first_ns = None
    for frame, info in it:
        if options.pace > 0:
            from ..live import pace as pace_to

            if wall0 is None:
                wall0, first_ns = time.perf_counter(), info.stamp_ns
            pace_to(first_ns, info.stamp_ns, wall0, options.pace)
        t0 = time.perf_counter()
        state, output = tracker.step(state, frame)
        output = jax.block_until_ready(output)
        stats.step(time.perf_counter() - t0, info.stamp_ns)
        t1 = time.perf_counter()
        host, host_state = jax.device_get((output, state))
        records = step_records(host, host_state, link_names, None if ahead is None else ahead(state))
        stats.output(host)
        with deferred_interrupts():
            if tw is not None:
                tw.write(host, stamp_ns=info.stamp_ns, records=records)
            if writer is not None:
                t_rel = (info.stamp_ns - it.start_ns) * 1e-9
                for r in records:
                    writer.writerow(csv_row(info.index, info.stamp_ns, t_rel, r))
        if options.on_frame is not None:
            options.on_frame(info, host, records, link_names)
        t2 = time.perf_counter()
        if live is not None:
            live.publish(info.stamp_ns, frame, host, records)
            stats.live_times.append(time.perf_counter() - t2)
        stats.host_times.append(t2 - t1)


def _replay_summary(input, stats: _ReplayStats, tracker, it, outputs, live, t_wall: float) -> dict:
    """The dict :func:`track_recording` returns (``outputs``: out path, its writer, csv path)."""
    out, tw, csv = outputs
    ms = np.asarray(stats.times) * 1e3
    stamps = stats.stamps
    period = float(np.median(np.diff(stamps))) * 1e-9 if len(stamps) > 1 else float("nan")
    return {
        "input": str(input),
        "frames": len(stamps),
        "tracks_seen": len(stats.seen),
        "max_alive": stats.max_alive,
        "step_ms_median": float(np.median(ms)) if ms.size else None,
        "step_ms_p99": float(np.percentile(ms, 99)) if ms.size else None,
        "step_ms_max": float(ms.max()) if ms.size else None,
        "first_step_s": stats.first_step,
        "frame_period_ms": period * 1e3,
        "frames_over_period": int((ms > period * 1e3).sum()) if ms.size and np.isfinite(period) else 0,
        "wall_s": time.perf_counter() - t_wall,
        "dropped": stats.dropped,
        "scenery_removed": {"background": repr(tracker.config.background), **stats.scenery},
        "read": it.stats.as_dict(),
        "interrupted": stats.interrupted,
        "out": None if out is None else str(out),
        "out_files": [] if tw is None else [str(p) for p in tw.paths],
        "csv": None if csv is None else str(csv),
        "host_ms_median": float(np.median(stats.host_times) * 1e3) if stats.host_times else None,
        "live_ms_median": float(np.median(stats.live_times) * 1e3) if stats.live_times else None,
        "live": live.stats() if live is not None else None,
    }


def _print_summary(s: dict) -> None:
    print(f"tracked {s['frames']} frames of {s['input']}")
    if s.get("step_ms_median") is not None:
        print(f"  step time     median {s['step_ms_median']:.2f} ms   p99 {s['step_ms_p99']:.2f} ms   "
              f"max {s['step_ms_max']:.2f} ms   (frame period {s['frame_period_ms']:.1f} ms, "
              f"{s['frames_over_period']} frames over it)")
    if s.get("first_step_s") is not None:
        print(f"  first step    {s['first_step_s']:.1f} s (includes compilation)")
    print(f"  tracks        {s['tracks_seen']} seen, at most {s['max_alive']} alive at once")
    sc = s.get("scenery_removed") or {}
    if sc.get("background") not in (None, "None") and s["frames"]:
        print(f"  scenery       {sc['on_background'] / s['frames']:.0f} background + {sc['on_plane'] / s['frames']:.0f} "
              f"plane points removed per frame ({sc['background']})")
    drops = {k: v for k, v in (s.get("dropped") or {}).items() if v}
    print("  dropped       " + (", ".join(f"{k} {v}" for k, v in drops.items()) if drops else "nothing"))
    for path in (s.get("out_files") or []) + ([s["csv"]] if s.get("csv") else []):
        print(f"  wrote         {path}")
    if s.get("live"):
        lv = s["live"]
        print(f"  live view     {lv['published']} frames sent, {lv['skipped']} not handed over (no client / rate cap), "
              f"{lv['dropped']} replaced")
    for line in format_sources(s.get("read") or {}):
        print(line)
    if s.get("interrupted"):
        print("  interrupted: the outputs hold the frames done")


def add_arguments(t) -> None:
    """The reading flags of ``jaxtrack track`` (each maps to a ``ReadOptions`` field)."""
    t.add_argument("--base-frame", default=None, help="TF frame of the robot base (default: robot base link / TF root)")
    t.add_argument("--topics", nargs="+", default=None, metavar="TOPIC",
                   help="topics to read: depth Image, PointCloud2 and JointState topics (sorted by type)")
    t.add_argument("--extrinsics", default=None, metavar="FILE",
                   help="YAML of static camera poses: extrinsics: {FRAME: {translation: [..], rotation: [qx,qy,qz,qw]}}")
    t.add_argument("--static-tf", nargs=9, action="append", default=None,
                   metavar=("PARENT", "CHILD", "X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                   help="a static transform parent-from-child (repeatable)")
    t.add_argument("--start", type=float, default=None, help="seconds after the first frame to start at")
    t.add_argument("--duration", type=float, default=None, help="seconds to track")
    t.add_argument("--master", default=None, help="camera topic (or index) whose stamps are the frame ticks "
                   "(default: the fastest camera)")
    t.add_argument("--master-rate", type=float, default=None, metavar="HZ",
                   help="a fixed frame rate (Hz) instead of a master camera")
    t.add_argument("--max-age", type=float, default=None, help="seconds a camera's newest image may be old at a "
                   "tick before it is masked (default: one master period + 5 ms)")
    t.add_argument("--camera-joints", action="store_true",
                   help="pose the robot at each camera's own capture time for the self-filter")


def read_options_from_args(args, src_path, settings=None) -> dict:
    """``ReadOptions`` keywords from parsed ``jaxtrack track`` flags (and the config's
    ``extrinsics:``); topics given with ``--topics`` are sorted by their type."""
    from . import ros2
    from .errors import TopicError
    from .reader import open_source
    from .tf import load_extrinsics, parse_extrinsics, static_tf_edge

    kw = {}
    extr = {}
    cfg_extr = getattr(settings, "extrinsics", None)
    if cfg_extr:
        extr.update(parse_extrinsics(cfg_extr, "config extrinsics"))
    base = None
    if args.extrinsics:
        e, base = load_extrinsics(args.extrinsics)
        extr.update(e)
    if extr:
        kw["extrinsics"] = extr
    if args.base_frame or base:
        kw["base_frame"] = args.base_frame or base
    if args.static_tf:
        kw["static_tf"] = tuple(static_tf_edge(v) for v in args.static_tf)
    if args.topics:
        src = open_source(src_path)
        cams, clouds, joints = [], [], []
        for t in args.topics:
            info = src.topics.get(t)
            if info is None:
                raise TopicError(f"--topics: {src.path} has no topic {t!r} (run `jaxtrack info {src.path}`)")
            {ros2.IMAGE: cams, ros2.POINT_CLOUD2: clouds, ros2.JOINT_STATE: joints}.get(
                info.type, [None]).append(t)
            if info.type not in (ros2.IMAGE, ros2.POINT_CLOUD2, ros2.JOINT_STATE):
                raise TopicError(f"--topics: {t!r} has type {info.type!r}; give depth Image, PointCloud2 or "
                                 "JointState topics")
        if len(joints) > 1:
            raise TopicError(f"--topics: give at most one JointState topic, got {joints}")
        src.close()
        kw.update(camera_topics=tuple(cams), cloud_topics=tuple(clouds))
        if joints:
            kw["joint_topic"] = joints[0]
    for k in ("start", "duration", "max_age"):
        if getattr(args, k, None) is not None:
            kw[k] = getattr(args, k)
    if getattr(args, "master_rate", None) is not None:
        kw["rate"] = args.master_rate
    if args.master is not None:
        kw["master"] = int(args.master) if str(args.master).isdigit() else args.master
    if args.camera_joints:
        kw["camera_joints"] = True
    return kw


def format_sources(read: dict) -> list:
    """Per-camera reading statistics as printable lines."""
    lines = []
    m = read.get("master") or {}
    if m:
        lines.append(f"  frame ticks   {m['master']} every {m['period_ms']:.1f} ms; cameras older than "
                     f"{m['max_age_ms']:.1f} ms masked")

    def num(v, fmt):
        return format(v, fmt) if v is not None else "?"

    for s in read.get("sources", []):
        lines.append(f"  {s['topic']:<28} {num(s['rate_hz'], '6.2f')} Hz  phase {num(s['phase_ms'], '+6.1f')} ms  "
                     f"used {s['used']}  reused {s['reused']}  masked {s['masked']}  skipped {s['superseded']}  "
                     f"longest gap {s['longest_gap_s']:.2f} s")
    for t in read.get("silent", []):
        lines.append(f"  warning: {t} was silent for more than 1 s (masked while stale)")
    return lines


def main(args) -> int:
    """``jaxtrack track INPUT [--config FILE] [--robot NAME | --urdf PATH] [--no-robot] [--out OUT.mcap]
    [--format ros2|json|both] [--csv TRACKS.csv] [--predict SECONDS] [--live [--port N]] [--rate R] [--json]``
    plus the reading flags of ``add_arguments`` and the static-scenery flags of
    ``jaxtrack.background.add_arguments``."""
    import json

    from ..background import from_args as background_from_args
    from ..config import config_files, load_config
    from ..robot import load_robot

    settings = load_config(args.config)
    source = None if getattr(args, "no_robot", False) else (args.urdf or args.robot or settings.robot)
    check_outputs({"INPUT": args.input, "--config": config_files(args.config),
                   "--urdf": source if source and str(source).endswith(".urdf") else None},
                  {"--out": args.out, "--csv": args.csv})
    robot = load_robot(source) if source else None
    if getattr(args, "rate", 0.0) < 0:
        raise UsageError(f"--rate must be >= 0 (1.0 = real time, 0 = as fast as possible), got {args.rate}")
    live = None
    if getattr(args, "live", False):
        from ..live import LiveView

        p = settings.params
        live = LiveView(robot, port=args.port, base_frame=robot.base_link if robot is not None else "base_link",
                        margin=float(p.get("robot_margin")), scale=np.asarray(p.get("robot_scale")))
        if not args.json:
            print(f"live view: connect Foxglove to ws://localhost:{live.port}")
    kw = read_options_from_args(args, args.input, settings) if hasattr(args, "topics") else {}
    if robot is None:
        kw.setdefault("joint_topic", False)
    config = settings.config
    bg = background_from_args(args, args.input, (config, settings.params), robot, progress=not args.json, **kw)
    if bg is not None:
        config = config.replace(background=bg)
    try:
        options = ReplayOptions(out_format=getattr(args, "format", "ros2"), predict=getattr(args, "predict", None),
                                live=live, pace=getattr(args, "rate", 0.0))
        summary = track_recording(args.input, (config, settings.params), robot, out=args.out, csv=args.csv,
                                  progress=not args.json, options=options, **kw)
    finally:
        if live is not None:
            live.close()
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        _print_summary(summary)
    return 130 if summary.get("interrupted") else 0
