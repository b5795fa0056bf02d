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

import numpy as np

from ..interrupts import deferred_interrupts
from .assemble import iter_frames
from .files import AtomicFile, check_outputs
from .writer import TrackWriter, sigterm_as_interrupt

__all__ = ["track_recording", "CSV_COLUMNS"]

CSV_COLUMNS = ["frame", "stamp_ns", "t", "id", "status", "x", "y", "z", "vx", "vy", "vz", "velocity_valid",
               "n_points", "volume", "age", "min_robot_distance"]

_DROP_COUNTS = ("voxels_dropped", "clusters_dropped", "tracks_dropped", "outside_grid")


def _make_tracker(settings, robot, it_shape, max_points):
    from ..pipeline import Tracker
    from ..types import Config

    if isinstance(settings, Tracker):
        return settings
    c, h, w = it_shape
    caps = dict(num_cameras=c, image_height=h if c else 1, image_width=w if c else 1, max_points=max_points)
    if isinstance(settings, tuple):  # (Config, Params)
        return Tracker(settings[0].replace(**caps), settings[1], robot)
    if isinstance(settings, Config):
        return Tracker(settings.replace(**caps), None, robot)
    return Tracker.from_config(settings, robot="from-config" if robot is None else robot, **caps)


def track_recording(input, settings=None, robot=None, out=None, csv=None, progress: bool = True,
                    **read_kw) -> dict:
    """Track a recording frame by frame.

    Args:
      input: ``.mcap`` file or ROS 2 bag directory.
      settings: a ``Tracker``, a ``Config`` or ``(Config, Params)``, or a config name/path for
        ``Tracker.from_config`` (None = ``default``). Camera/point capacities are taken from
        the recording (a given ``Tracker`` must already match it).
      robot: a ``Robot`` (or name/URDF path) for the self-filter and the joint mapping;
        None = the config's ``robot:`` entry.
      out: output ``.mcap`` for ``TrackWriter`` (tracks JSON + Foxglove SceneUpdate), or None.
      csv: output CSV of alive tracks per frame (columns ``CSV_COLUMNS``), or None.
      progress: tqdm bar while reading. ``read_kw``: passed to ``iter_frames`` (topics,
        tolerance, extrinsics, ...).

    Returns:
      dict: frames, tracks_seen, max_alive, step_ms_median, step_ms_p99, step_ms_max,
      first_step_s (includes compilation), wall_s, frames_over_period (frames whose step
      took longer than the recording's median frame period), dropped (tracker counts summed
      over frames: voxels/clusters/tracks dropped, points outside the grid), read (reader
      stats: late/duplicate messages, masked cameras, points/pixels over capacity),
      interrupted (True if stopped by Ctrl-C / SIGTERM), out, csv.
    """
    import jax

    from ..pipeline import Tracker

    t_wall = time.perf_counter()
    from ..config import config_files

    check_outputs({"INPUT": input, "--config": config_files(settings) if isinstance(settings, (str, os.PathLike)) else None,
                   "--urdf": robot if isinstance(robot, (str, os.PathLike)) and str(robot).endswith(".urdf") else None},
                  {"--out": out, "--csv": csv})
    given = settings if isinstance(settings, Tracker) else None
    robot_obj = given.robot if given is not None else robot
    if isinstance(robot_obj, str):
        from ..robot import load_robot

        robot_obj = load_robot(robot_obj)
    it = iter_frames(input, robot_obj if robot_obj is not None and hasattr(robot_obj, "joint_names") else None,
                     config=given.config if given is not None else None, progress=progress, **read_kw)
    tracker = _make_tracker(settings, robot_obj, it.shape, it.max_points)
    state = tracker.init()
    times, stamps, seen = [], [], set()
    max_alive = 0
    dropped = {k: 0 for k in _DROP_COUNTS}
    first_step = None
    interrupted = False
    with contextlib.ExitStack() as stack:
        stack.enter_context(sigterm_as_interrupt())
        stack.callback(it.close)
        tw = writer = None
        # both outputs exist from the start, so an interrupt at any frame leaves the same
        # frames in each; a frame's rows and messages are written with Ctrl-C held back
        if out is not None:
            tw = stack.enter_context(TrackWriter(out, it.base_frame, start_ns=it.start_ns or 0,
                                                 metadata={"source": str(input)}))
        if csv is not None:
            fh = stack.enter_context(AtomicFile(csv, "w", partial_ok=True, newline=""))
            writer = _csv.writer(fh)
            writer.writerow(CSV_COLUMNS)
        try:
            for frame, info in it:
                t0 = time.perf_counter()
                state, output = tracker.step(state, frame)
                output = jax.block_until_ready(output)
                dt = time.perf_counter() - t0
                if first_step is None:
                    first_step = dt
                else:
                    times.append(dt)
                stamps.append(info.stamp_ns)
                host = jax.device_get(output)
                tr = host.tracks
                alive = (tr.id >= 0) & (tr.status != 0)
                seen.update(int(i) for i in tr.id[alive])
                max_alive = max(max_alive, int(alive.sum()))
                for k in _DROP_COUNTS:
                    dropped[k] += int(getattr(host.counts, k))
                with deferred_interrupts():
                    if tw is not None:
                        tw.write(host, stamp_ns=info.stamp_ns)
                    if writer is not None:
                        t_rel = (info.stamp_ns - it.start_ns) * 1e-9
                        for m in np.flatnonzero(alive):
                            writer.writerow([info.index, info.stamp_ns, f"{t_rel:.6f}", int(tr.id[m]), int(tr.status[m]),
                                             *(f"{v:.6f}" for v in tr.position[m]), *(f"{v:.6f}" for v in tr.velocity[m]),
                                             int(bool(tr.velocity_valid[m])), int(tr.n_points[m]), f"{float(tr.volume[m]):.9g}",
                                             int(tr.age[m]), f"{float(tr.robot_distance[m]):.6f}"])
        except KeyboardInterrupt:
            interrupted = True
    ms = np.asarray(times) * 1e3
    period = float(np.median(np.diff(stamps))) * 1e-9 if len(stamps) > 1 else float("nan")
    return {
        "input": str(input),
        "frames": len(stamps),
        "tracks_seen": len(seen),
        "max_alive": max_alive,
        "step_ms_median": float(np.median(ms)) if ms.size else None,
        "step_ms_p99": float(np.percentile(ms, 99)) if ms.size else None,
        "step_ms_max": float(ms.max()) if ms.size else None,
        "first_step_s": first_step,
        "frame_period_ms": period * 1e3,
        "frames_over_period": int((ms > period * 1e3).sum()) if ms.size and np.isfinite(period) else 0,
        "wall_s": time.perf_counter() - t_wall,
        "dropped": dropped,
        "read": it.stats.as_dict(),
        "interrupted": interrupted,
        "out": None if out is None else str(out),
        "csv": None if csv is None else str(csv),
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
    drops = {k: v for k, v in (s.get("dropped") or {}).items() if v}
    print("  dropped       " + (", ".join(f"{k} {v}" for k, v in drops.items()) if drops else "nothing"))
    for key in ("out", "csv"):
        if s.get(key):
            print(f"  wrote         {s[key]}")
    if s.get("interrupted"):
        print("  interrupted: the outputs hold the frames done")


def main(args) -> int:
    """``jaxtrack track INPUT [--config FILE] [--robot NAME | --urdf PATH] [--no-robot] [--out OUT.mcap]
    [--csv TRACKS.csv] [--json]``."""
    import json

    from ..config import config_files, load_config
    from ..robot import load_robot

    settings = load_config(args.config)
    source = None if getattr(args, "no_robot", False) else (args.urdf or args.robot or settings.robot)
    check_outputs({"INPUT": args.input, "--config": config_files(args.config),
                   "--urdf": source if source and str(source).endswith(".urdf") else None},
                  {"--out": args.out, "--csv": args.csv})
    robot = load_robot(source) if source else None
    summary = track_recording(args.input, (settings.config, settings.params), robot, out=args.out, csv=args.csv,
                              progress=not args.json)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        _print_summary(summary)
    return 130 if summary.get("interrupted") else 0
