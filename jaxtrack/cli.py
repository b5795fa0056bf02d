"""``jaxtrack`` command line: demo, track, info, bench, tune, agreement, fit.

Each subcommand lives in the module named after it; this file only parses arguments and
turns the library's errors into one readable line and an exit code (see ``main``).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from .errors import MAX_LINE, JaxtrackError, one_line
from .interrupts import deferred_interrupts, sigint_handler

__all__ = ["build_parser", "main", "entry"]


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")


def _add_sweep_inputs(p: argparse.ArgumentParser, out: str) -> None:
    """The recordings, ``--space``, ``--config`` and ``--out`` of ``tune`` and ``agreement``."""
    p.add_argument("recordings", nargs="+", help="scenario names (simulated) or .mcap recordings")
    p.add_argument("--space", required=True, help="search-space YAML (a path or a name in configs/spaces)")
    p.add_argument("--config", default=None, help="base tracker YAML (default: configs/default.yaml)")
    p.add_argument("--out", default=out, help=f"output directory (default {out})")


def _add_tuning(sub) -> None:
    """The ``tune``, ``agreement`` and ``fit`` subcommands."""
    u = sub.add_parser("tune", help="sweep tracking parameters over recordings (MOT scores with ground truth, "
                                    "label-free objectives without)")
    _add_sweep_inputs(u, "tune_out")
    u.add_argument("--holdout", default=None, help="a recording to hold out and score the best setting on")
    u.add_argument("--rank-by", choices=("mean", "pooled"), default="mean",
                   help="rank on each recording's scores averaged (default) or on scores pooled over the recordings")
    u.add_argument("--objective", choices=("nll", "nis", "prediction", "lead", "stability"), default=None,
                   help="rank by a label-free objective (no ground truth needed) instead of the space's rank")
    u.add_argument("--agreement", action="store_true",
                   help="also compare each label-free objective's pick with the truth-best per recording "
                        "(needs ground truth; writes agreement.csv / .json / .png)")
    _add_common(u)

    a = sub.add_parser("agreement", help="each label-free objective's pick against the truth-best, per recording "
                                         "(recordings with ground truth; each swept on its own)")
    _add_sweep_inputs(a, "agreement_out")
    _add_common(a)

    f = sub.add_parser("fit", help="gradient fit of the Kalman filter's noise on the innovation likelihood "
                                   "(no ground truth needed)")
    f.add_argument("recordings", nargs="+", help="scenario names (simulated) or .mcap recordings")
    f.add_argument("--config", default=None, help="starting tracker YAML (default: configs/default.yaml)")
    f.add_argument("--params", default="r_diag,q_diag",
                   help="comma-separated filter fields to fit, optionally sliced (default r_diag,q_diag)")
    f.add_argument("--steps", type=int, default=100, help="at most this many optimiser steps (default 100)")
    f.add_argument("--lr", type=float, default=0.3, help="Adam learning rate on the log-parameters (default 0.3)")
    f.add_argument("--tol", type=float, default=1e-4,
                   help="stop when the objective's relative change stays below this for 5 steps (default 1e-4)")
    f.add_argument("--out", default="fit_best.yaml", help="output tracker YAML (default fit_best.yaml)")
    _add_common(f)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="jaxtrack", description="Depth-only object tracking around a robot arm (JAX).")
    ap.add_argument("--version", action="store_true", help="print the version and exit")
    sub = ap.add_subparsers(dest="command")

    d = sub.add_parser("demo", help="simulate a scenario, track it, score it against ground truth, plot")
    d.add_argument("--out", default="demo_out", help="output directory (default: demo_out)")
    d.add_argument("--scenario", default="paper", help="scenario name in configs/scenarios or a YAML path (default: paper)")
    d.add_argument("--config", default=None, help="tracker YAML (default: configs/paper.yaml for the paper scenario, else default)")
    d.add_argument("--seed", type=int, default=0, help="simulation seed")
    d.add_argument("--no-recording", action="store_true", help="do not write recording.mcap (saves time and disk)")
    d.add_argument("--no-plots", action="store_true", help="skip the figures")
    _add_common(d)

    t = sub.add_parser("track", help="track a recorded MCAP / ROS 2 bag")
    t.add_argument("input", help=".mcap file or ROS 2 bag directory")
    t.add_argument("--config", default=None, help="tracker YAML (default: configs/default.yaml)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--robot", default=None, help="built-in robot name (default: the config's robot)")
    g.add_argument("--urdf", default=None, help="URDF path of the robot")
    t.add_argument("--no-robot", action="store_true", help="no self-filter (no robot in view)")
    t.add_argument("--out", default=None, help="output MCAP: tracks and markers (see --format)")
    t.add_argument("--format", choices=("ros2", "json", "both"), default="ros2",
                   help="--out encoding: ros2 (CDR TrackArray + MarkerArray, default; ros2 bag play / RViz), "
                        "json (JSON tracks + Foxglove SceneUpdate), both (OUT and OUT.json.mcap)")
    t.add_argument("--csv", default=None, help="tracks as CSV")
    from .io.replay import add_arguments as _reading_flags

    _reading_flags(t)
    t.add_argument("--predict", type=float, default=None, metavar="SECONDS",
                   help="add each track's predicted position and its std at t + SECONDS")
    t.add_argument("--live", action="store_true", help="serve a live view (Foxglove WebSocket) while tracking")
    t.add_argument("--port", type=int, default=8765, help="--live port (default 8765)")
    t.add_argument("--rate", type=float, default=0.0,
                   help="replay pacing: 1.0 = real time, 0 = as fast as possible (default)")
    from .background import add_arguments as add_background_arguments

    add_background_arguments(t)
    _add_common(t)

    i = sub.add_parser("info", help="what a recording holds and what jaxtrack would read from it")
    i.add_argument("input", help=".mcap / .db3 file or ROS 2 bag directory")
    i.add_argument("--base-frame", default=None, help="base frame to check the sensors' TF against")
    _add_common(i)

    b = sub.add_parser("bench", help="benchmark the fused step against the reference pipeline")
    b.add_argument("--frames", type=int, default=200, help="timed frames per case (default 200)")
    b.add_argument("--quick", action="store_true", help="fewer frames and a smaller scaling table")
    b.add_argument("--no-scaling", action="store_true", help="skip the scaling table")
    b.add_argument("--no-reference", action="store_true", help="skip the reference pipeline")
    b.add_argument("--no-peers", action="store_true",
                   help="skip the peers (scipy / cc3d / scikit-learn / Open3D clustering, a plain numpy tracker)")
    b.add_argument("--no-workcell", action="store_true", help="skip the workcell case (walls, a person, real meshes)")
    b.add_argument("--live", action="store_true", help="also time the --live view's per-frame cost (loopback viewer)")
    b.add_argument("--config", default=None,
                   help="tracker YAML whose step is timed (a path or a name in configs/; default: the shipped default)")
    b.add_argument("--soak", type=float, default=None, metavar="MINUTES",
                   help="instead: run the step over MINUTES of varying simulated frames (45 Hz stamps; wall time is "
                        "what it takes); report RSS and step-time drift")
    _add_common(b)

    _add_tuning(sub)
    return ap


def _error_line(command: str, e: BaseException) -> str:
    prefix = f"jaxtrack {command}: error: "
    return prefix + one_line(e, MAX_LINE - len(prefix))


def main(argv=None) -> int:
    """Run a subcommand; return its exit code.

    0: done. 2: bad input (a ``JaxtrackError`` or ``OSError``; one line on stderr naming
    the file and the fix; ``JAXTRACK_DEBUG=1`` shows the traceback). 130: stopped by Ctrl-C
    or SIGTERM, with every output written so far complete. 1: a bug in jaxtrack (any other
    exception; its traceback is printed).
    """
    with sigint_handler(), sigint_handler(signal.SIGTERM):
        try:
            return _main(argv)
        except KeyboardInterrupt:
            print("jaxtrack: interrupted", file=sys.stderr)
            return 130


def _main(argv) -> int:
    # Ctrl-C waits for every import that loads JAX (the parser's flags come from modules
    # that import it, the subcommand's module more): a KeyboardInterrupt inside JAX's
    # native import leaves a half-initialised library that crashes the interpreter (SIGSEGV)
    with deferred_interrupts():
        ap = build_parser()
    args = ap.parse_args(argv)
    if args.version:
        from . import __version__

        print(__version__)
        return 0
    if not args.command:
        ap.print_help()
        return 2
    try:
        with deferred_interrupts():  # the subcommand's imports: see above
            import jax  # noqa: F401

            if args.command != "bench":  # bench times compilation: never from the cache
                from .compile_cache import enable

                enable()
            if args.command == "demo":
                from .demo import main as run
            elif args.command == "track":
                from .io.replay import main as run
            elif args.command == "info":
                from .io.info import main as run
            elif args.command == "bench":
                from .bench import main as run
            elif args.command == "agreement":
                from .tune.agreement import main as run
            elif args.command == "fit":
                from .tune.fit import main as run
            else:
                from .tune.cli import main as run
        return int(run(args) or 0)
    except (JaxtrackError, OSError) as e:
        if os.environ.get("JAXTRACK_DEBUG"):
            raise
        print(_error_line(args.command, e), file=sys.stderr)
        return 2


def entry() -> None:
    """The ``jaxtrack`` command (and ``python -m jaxtrack.cli``): the process first restarts
    itself with the allocator settings of the real-time loop
    (:func:`jaxtrack.allocator.restart_with_tunables`; ``JAXTRACK_MALLOC=system`` skips it),
    then runs :func:`main`. ``main(argv)`` called from Python never restarts anything."""
    from .allocator import restart_with_tunables

    restart_with_tunables()
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    entry()
