"""The soak (``jaxtrack bench --soak MINUTES``): the compiled step in the real-time loop for
minutes to hours of frames of varying content, reporting resident memory and step-time
drift from the first minute to the last.

Drift is read three ways, because on a shared machine the step's speed moves with other
work: case by case (each case's first minute against its last), by CPU time, and paired
against a fresh twin state stepped on the same frames (see :func:`run_soak`).
"""

from __future__ import annotations

import resource
import time

import jax
import numpy as np

from . import allocator as _allocator
from . import pipeline
from .config import load_config
from .dataset import Recording
from .timing import peak_rss_mb
from .types import Config, Frame, Params

__all__ = ["run_soak", "print_soak", "SOAK_RSS_GROWTH_MAX", "SOAK_STEP_DRIFT_MAX", "SOAK_TWIN_SETTLE_S"]


#: targets of the soak: RSS growth and step-median drift from the first to the last minute
SOAK_RSS_GROWTH_MAX = 0.05
SOAK_STEP_DRIFT_MAX = 0.10


def _rss_mb() -> float:
    """The process's current resident memory (not the peak), MB."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * resource.getpagesize() / 1e6
    except OSError:  # pragma: no cover - no /proc: fall back to the peak (MiB -> MB)
        return peak_rss_mb() * 2**20 / 1e6


def _soak_frame(rec: Recording, i: int, stamp: float, rng: np.random.Generator) -> Frame:
    """Frame ``i`` of ``rec`` with varied content: multiplicative depth noise (0.2 %, one
    factor per image column), each camera dropped for the frame with probability 2 %, and
    the given stamp."""
    f = rec.frame(i)
    depth = f.depth
    if depth is not None:
        depth = depth * (1.0 + rng.normal(0.0, 0.002, size=depth.shape[-1]).astype(np.float32))
    cams = None if f.camera_valid is None else np.asarray(f.camera_valid, bool) & (rng.random(len(f.camera_valid)) > 0.02)
    return Frame(stamp=np.float64(stamp), joints=f.joints, depth=depth, intrinsics=f.intrinsics,
                 extrinsics=f.extrinsics, camera_valid=cams, points=f.points, valid=f.valid)


def run_soak(minutes: float, cases: dict | None = None, robot=None, config: Config | None = None,
             params: Params | None = None, seed: int = 0, segment: int = 300, progress: bool = True) -> dict:
    """The compiled step over ``minutes`` of simulated frames (minutes on the frames' stamps
    at 45 Hz: ``run_soak(60)`` steps an hour of frames, however long that takes on the
    machine), in the real-time loop (state carried, each step blocked until ready).

    A ``minutes`` that is not whole ends with a shorter row, which is still the "last minute"
    of the rules below.

    Content varies all the time: the frames cycle through the cases (``paper``: pendulum
    and plank; ``heavy``: a person-sized object near the cameras) in segments of
    ``segment`` frames, each frame with fresh depth noise and a random camera dropout, and
    one frame in 50 skipped (a longer dt); stamps run on continuously, so tracks are born
    and die across segments for the whole run.

    Returns a dict: ``minutes`` (per minute of frames: frames, wall seconds it took
    ``wall_s``, step median/p99 ms, the
    median CPU time of a step ``cpu_ms`` (the process's, all threads), RSS MB at its end,
    and ``case_median_ms`` / ``case_cpu_ms``: the same medians over each case's frames
    alone), ``first``/``last`` (the first and last minutes), ``case_drift`` (per case: the
    last minute's median over that case's frames / the first's - 1), ``step_drift`` (the
    case drift largest in size), ``cpu_drift`` (the same from the CPU medians: a slowdown
    of the program itself moves it, time spent waiting for a core that other processes
    hold does not; their contention for caches and memory still can), ``rss_growth`` (RSS
    at the end of the last minute / at the end of the first - 1), ``frames`` (the compiling
    warm-up frame included: the rows hold ``frames - 1``), ``wall_s`` (the rows' wall seconds
    summed: the loop's, compilation excluded),
    ``compile_s``, ``paired_drift`` (the last minute's ``paired_ratio`` over the second
    minute's, minus 1; judged from three minutes on: see below), ``targets`` (pass/fail of
    ``step_drift`` and ``paired_drift`` against ``SOAK_STEP_DRIFT_MAX`` and of
    ``rss_growth`` against ``SOAK_RSS_GROWTH_MAX``; the first and the last judged only
    when at least two minutes ran). Each minute also has ``paired_ratio`` and
    ``paired_frames`` (:func:`_soak_loop`).

    Why per case: the cases differ in cost (``heavy`` takes about three times ``paper``'s
    step) and alternate in equal numbers of frames, so a minute's median over all its
    frames lies between the two modes and moves far when a minute holds one segment more
    of either -- a drift of the content, not of the program. The rule compares each case's
    first minute with its last.

    Why paired: on a machine shared with other work, the step's speed moves by tens of
    per cent from minute to minute with the others' load, which the first-to-last rule
    cannot tell from a slower program. The fresh twin runs the same program on the same
    frame a millisecond away, so the load cancels in the ratio. What the ratio keeps is a
    slowdown that needs more than a minute of state history to appear (the twin is never
    older than a minute). It does not see what slows the twin too: a state effect that
    builds up within a minute, or a slowdown of the whole process (dispatch, the allocator,
    the runtime); resident memory and the first-to-last rule look for those. The baseline
    is the second minute, not the first: in the first the soak state is as young as the
    twin, in every later one it is older, so a constant old-versus-young difference would
    otherwise read as drift.
    """
    if cases is None:
        from .bench import bench_cases

        robot, cases = bench_cases(segment)
    tracker = _soak_tracker(cases, robot, config, params)
    rng = np.random.default_rng(seed)
    pool = list(cases.items())
    t0 = time.perf_counter()
    state, _ = tracker.step(tracker.init(), _soak_frame(pool[0][1], 0, 0.0, rng))
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    per_minute, k = _soak_loop(tracker, state, pool, minutes, segment, rng, progress)
    return _soak_report(per_minute, minutes, k, compile_s, list(cases), segment)


def _soak_tracker(cases: dict, robot, config: Config | None, params: Params | None):
    """The tracker of the soak: the default config/params unless given, sized to the
    cases' depth images."""
    if config is None or params is None:
        s = load_config("default")
        config, params = config or s.config, params or s.params
    first = next(iter(cases.values()))
    if first.depth is not None:
        c, h, w = first.depth.shape[1:]
        config = config.replace(num_cameras=c, image_height=h, image_width=w)
    return pipeline.Tracker(config, params, robot)


def _minute_row(number: int, times: list, cpu: list, names: list, ratios: tuple = ((), ())) -> dict:
    """One minute of the soak: overall and per-case medians of the step's wall and CPU times,
    and the paired ratio when ``ratios`` = (soak step / twin step on the frames where the soak
    stepped first, the same where it stepped second) holds both: the geometric mean of the
    two orders' medians (:func:`_paired_ratio`)."""
    ms, cms, nm = np.asarray(times) * 1e3, np.asarray(cpu) * 1e3, np.asarray(names)
    row = {"minute": number, "frames": int(ms.size), "median_ms": float(np.median(ms)),
           "p99_ms": float(np.percentile(ms, 99)), "cpu_ms": float(np.median(cms)), "rss_mb": _rss_mb(),
           "case_median_ms": {str(c): float(np.median(ms[nm == c])) for c in dict.fromkeys(names)},
           "case_cpu_ms": {str(c): float(np.median(cms[nm == c])) for c in dict.fromkeys(names)}}
    if len(ratios[0]) and len(ratios[1]):
        row["paired_ratio"] = _paired_ratio(*ratios)
        row["paired_frames"] = len(ratios[0]) + len(ratios[1])
    return row


def _paired_ratio(first: list, second: list) -> float:
    """sqrt(median(first) * median(second)): each step order's median, then their geometric
    mean. If going first or second changes a step's time, one median over both orders
    would sit between the two groups and jump with one frame more of either; each order's
    median is stable, and the geometric mean cancels an order effect that scales both
    steps alike."""
    return float(np.sqrt(np.median(first) * np.median(second)))


def _fresh_twin(tracker):
    """A second tracker on ``tracker``'s compiled step (the same program: no compilation)
    with its own time base, for the soak's fresh control state. It shares every other
    attribute: the config, params, robot (and its device copy), the state's dtype reference
    and the compiled functions, none of which a step changes (``tests/test_soak.py`` lists
    them, so that a new attribute of ``Tracker`` is looked at here)."""
    import copy

    from .timebase import TimeBase

    twin = copy.copy(tracker)
    twin.timebase = TimeBase()
    return twin


#: seconds after the fresh twin's re-initialisation in which its tracks are born and
#: confirmed; the twin's settling time is this plus the longest a track of the soak state
#: can live unmeasured (``max_coast + max_hidden``): after it, the two states hold tracks of
#: the same objects, and only then are the frames paired
SOAK_TWIN_SETTLE_S = 1.0


def _settle_frames(tracker, period: float) -> int:
    """Frames after each twin re-initialisation left out of the paired ratios."""
    life = tracker.params.life
    span = SOAK_TWIN_SETTLE_S + float(np.asarray(life.max_coast)) + float(np.asarray(life.max_hidden))
    return int(np.ceil(round(span / period, 3)))   # float32 params: 3.6 s at 45 Hz is 162 frames, not 163


def _soak_loop(tracker, state, pool: list, minutes: float, segment: int, rng, progress: bool,
               minute_s: float = 60.0):
    """Step the tracker as fast as it goes for ``minutes`` of frames over ``pool`` ([(case
    name, recording)]): (per-minute stats, frames). A "minute" is a minute of frames on the
    stamps' clock (45 Hz, one frame in 50 skipped), not of wall time, so a run covers the
    same frames whatever the machine's load; each row says how long it took (``wall_s``).

    Every frame is stepped twice: by the soak's state, carried from the start, and by a fresh
    twin's state (:func:`_fresh_twin`), re-initialised at the start of each minute, in
    alternating order (neither always runs with the other's caches warm; the two orders'
    ratios are kept apart, :func:`_paired_ratio`). Both run the same program on the same
    frame within a millisecond or two, so whatever load the machine carries then slows both
    alike. The frames of the twin's settling time (:func:`_settle_frames`) are not paired.
    The CPU time of a soak step (``cpu_ms``) may include the other step's worker threads
    winding down. ``minute_s``: the length of a reported "minute" in seconds of frames
    (tests shorten it)."""
    period = 1.0 / 45.0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(minutes * 60), desc="soak (seconds of frames)", unit="s", leave=False)
    twin = _fresh_twin(tracker)
    fresh = twin.init()
    settle = _settle_frames(tracker, period)
    per_minute, times, cpu, names, ratios, k, stamp, in_minute = [], [], [], [], ([], []), 0, period, 0
    wall = time.perf_counter()
    minute_end = stamp + minute_s
    end = stamp + minutes * 60.0
    shown = 0
    while True:
        name, rec = pool[(k // segment) % len(pool)]
        frame = _soak_frame(rec, k % len(rec), stamp, rng)
        if k % 2:
            fresh, dt_fresh, _ = _timed_step(twin, fresh, frame)
        state, dt, dcpu = _timed_step(tracker, state, frame)
        if not k % 2:
            fresh, dt_fresh, _ = _timed_step(twin, fresh, frame)
        times.append(dt)
        cpu.append(dcpu)
        names.append(name)
        if in_minute >= settle and dt_fresh > 0:
            ratios[k % 2].append(dt / dt_fresh)   # [0]: the soak stepped first, [1]: second
        k += 1
        in_minute += 1
        stamp += period * (2 if rng.random() < 0.02 else 1)
        if stamp >= minute_end or stamp >= end:
            now = time.perf_counter()
            row = _minute_row(len(per_minute) + 1, times, cpu, names, ratios)
            row["wall_s"] = now - wall
            per_minute.append(row)
            times, cpu, names, ratios, in_minute, wall = [], [], [], ([], []), 0, now
            fresh = twin.init()
            minute_end += minute_s
        done = min(int(stamp - period), int(minutes * 60))   # whole seconds of frames stepped
        if bar is not None and done > shown:
            bar.update(done - shown)
            shown = done
        if stamp >= end:
            break
    if bar is not None:
        bar.close()
    return per_minute, k


def _timed_step(tracker, state, frame):
    """``(state, wall seconds, CPU seconds)``: one step, blocked until its output is ready
    (the CPU time is the process's, all threads)."""
    a, ca = time.perf_counter(), time.process_time()
    state, out = tracker.step(state, frame)
    jax.block_until_ready(out)
    return state, time.perf_counter() - a, time.process_time() - ca


def _soak_report(per_minute: list, minutes: float, k: int, compile_s: float, cases: list, segment: int) -> dict:
    """The soak's report: first/last minute, drift, RSS growth and the targets."""
    first_m, last_m = per_minute[0], per_minute[-1]
    case_drift = _case_drift(first_m["case_median_ms"], last_m["case_median_ms"])
    cpu_case = _case_drift(first_m["case_cpu_ms"], last_m["case_cpu_ms"])
    # None (JSON null, "not judged") when no case ran in both the first and the last minute
    drift = max(case_drift.values(), key=abs, default=None)
    cpu_drift = max(cpu_case.values(), key=abs, default=None)
    growth = last_m["rss_mb"] / first_m["rss_mb"] - 1.0
    judged = len(per_minute) >= 2
    # the baseline is the second minute: in the first the soak state is as young as the twin
    base_m = per_minute[1] if len(per_minute) >= 3 else None
    paired = (last_m["paired_ratio"] / base_m["paired_ratio"] - 1.0
              if base_m is not None and "paired_ratio" in base_m and "paired_ratio" in last_m else None)
    return {
        "backend": jax.default_backend(), "allocator": _allocator.describe(), "seconds": float(minutes * 60.0),
        "frames": k + 1,
        "wall_s": float(sum(m.get("wall_s", 0.0) for m in per_minute)), "compile_s": compile_s,
        "cases": cases, "segment_frames": segment, "minutes": per_minute, "first": first_m, "last": last_m,
        "case_drift": case_drift, "step_drift": drift, "cpu_drift": cpu_drift, "rss_growth": growth,
        "paired_drift": paired,
        "targets": {
            "step_drift": {"value": drift, "target": f"within {SOAK_STEP_DRIFT_MAX:.0%}",
                           "pass": bool(abs(drift) <= SOAK_STEP_DRIFT_MAX) if judged and drift is not None else None},
            "paired_drift": {"value": paired, "target": f"within {SOAK_STEP_DRIFT_MAX:.0%}",
                             "pass": bool(abs(paired) <= SOAK_STEP_DRIFT_MAX) if paired is not None else None},
            "rss_growth": {"value": growth, "target": f"<= {SOAK_RSS_GROWTH_MAX:.0%}",
                           "pass": bool(growth <= SOAK_RSS_GROWTH_MAX) if judged else None},
        },
    }


def _case_drift(first: dict, last: dict) -> dict:
    """{case: last / first - 1} over the cases both minutes ran with a positive median."""
    return {c: last[c] / first[c] - 1.0 for c in first if c in last and first[c] > 0}


def print_soak(r: dict) -> None:
    print(f"soak: {r['seconds'] / 60:.1f} min of frames in {r.get('wall_s', 0.0) / 60:.1f} min, {r['frames']} frames ({', '.join(r['cases'])}, segments of "
          f"{r['segment_frames']}), backend {r['backend']}, compile {r['compile_s']:.1f} s")
    line = _allocator.summary(r.get("allocator", {}))
    if line:
        print("  " + line)
    cases = list(r["cases"])
    print(f"  {'minute':>6} {'frames':>7} {'wall s':>7} {'median ms':>10} {'p99 ms':>8} {'CPU ms':>7} {'RSS MB':>8}"
          + "".join(f" {c + ' ms':>12}" for c in cases) + f" {'aged/fresh':>10}")
    for m in r["minutes"]:
        print(f"  {m['minute']:>6} {m['frames']:>7} {m.get('wall_s', float('nan')):>7.1f} {m['median_ms']:>10.2f} {m['p99_ms']:>8.2f} {m['cpu_ms']:>7.2f} "
              f"{m['rss_mb']:>8.0f}" + "".join(f" {m['case_median_ms'].get(c, float('nan')):>12.2f}" for c in cases)
              + f" {m.get('paired_ratio', float('nan')):>10.3f}")
    print("  case drift  " + ", ".join(f"{c} {100 * d:+.1f} %" for c, d in r["case_drift"].items())
          + " (last minute's median over the case's frames / the first's; step_drift: the largest)")
    pct = lambda v: "n/a" if v is None else f"{100 * v:+.1f} %"  # noqa: E731
    whys = {"step_drift": "under 2 minutes" if len(r["minutes"]) < 2 else "no case in both the first and the last minute",
            "paired_drift": "under 3 minutes" if len(r["minutes"]) < 3 else "no paired frames in the second or the last minute",
            "rss_growth": "under 2 minutes"}
    for key in ("step_drift", "paired_drift", "rss_growth"):
        t = r["targets"][key]
        why = whys[key]
        verdict = f"n/a ({why})" if t["pass"] is None else ("pass" if t["pass"] else "FAIL")
        print(f"  {key:<11} {pct(t['value'])}  (target {t['target']}): {verdict}")
    print("  paired_drift: the ratio soak state's step / fresh twin's step on the same frame, last minute over "
          "the second, minus 1 (the machine's load slows both alike)")
    print(f"  cpu_drift   {pct(r['cpu_drift'])}  (the step's CPU time, all threads; time waiting for a core "
          "is not in it; not a target)")
