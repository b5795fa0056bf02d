"""``jaxtrack bench``: the fused step at the paper's size, its stages, the reference
pipeline on the same frames, a scaling table and peak memory.

Timing rules (:mod:`jaxtrack.timing`): compile is timed separately (``lower().compile()``);
every timed call ends in ``jax.block_until_ready``; we report medians and p99 over many
frames of changing content, and compare ratios measured side by side in one run.

JSON keys (``jaxtrack bench --json``) are documented in the README ("Benchmark").
"""

from __future__ import annotations

import json
import platform
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import pipeline
from .config import load_config
from .timing import stats_ms, time_calls
from .types import Config, Frame, Params, Recording, TrackerState

__all__ = ["main", "time_calls", "bench_cases", "stage_functions"]


def _device_frames(rec: Recording, n: int) -> list[Frame]:
    idx = np.arange(n) % len(rec)
    return [jax.device_put(jax.tree_util.tree_map(jnp.asarray, rec.frame(int(i)))) for i in idx]


def stage_functions(config: Config, robot):
    """Each pipeline stage jitted alone, with the same code the fused step runs."""
    from . import cluster as _cluster
    from . import tracks as _tracks

    def cuts(params, frame):
        points, _, in_range, in_crop = pipeline.cut_points(params.perception, frame, config=config)
        return points, in_range & in_crop

    def self_filter(params, frame, points, cand, robot):
        from .robot import forward_kinematics
        from .robot import self_filter as sf

        t = forward_kinematics(robot, frame.joints)
        return sf(robot, t, points, cand, params.perception.robot_margin, params.perception.robot_scale)

    def cluster(params, points, keep, sdf):
        return _cluster.cluster_points(points, keep, params.perception.min_cluster_points, config, robot_distance=sdf,
                                       source=_cluster.point_sources(config))

    def track(params, state, table, stamp, voxels):
        return _tracks.step(params, state, table, stamp, config, voxels=voxels)

    return {
        "deproject_and_cuts": jax.jit(cuts),
        "self_filter": jax.jit(self_filter),
        "cluster": jax.jit(cluster),
        "track": jax.jit(track),
    }


def _background_stage(config: Config, params: Params, robot, frames):
    """Static scenery removal (``jaxtrack.background.remove``) jitted alone, with an occupancy
    grid on the clustering grid learned over the first 45 frames and one floor plane (z = 0,
    over the grid's extent): the cost of the stage as ``Config.background`` would run it."""
    import dataclasses

    from . import background as _background

    bg = _background.learn(frames[:45], config=config, params=params, robot=robot)
    lo, hi = np.asarray(config.grid_origin), np.asarray(config.grid_max)
    bg = dataclasses.replace(bg, planes=[[0.0, 0.0, 1.0, 0.0]], plane_axes=[[[1.0, 0, 0], [0, 1.0, 0]]],
                             plane_extent=[[[lo[0], hi[0]], [lo[1], hi[1]]]], plane_inliers=[0])
    return jax.jit(lambda p, x, k: _background.remove(bg, p, x, k))


def _bench_case(name: str, rec: Recording, config: Config, params: Params, robot, n_frames: int,
                reference: bool, reference_frames: int) -> dict:
    tracker = pipeline.Tracker(config, params, robot)
    frames = _device_frames(rec, n_frames + 5)
    state = tracker.init()
    t0 = time.perf_counter()
    lowered = tracker.lower(state, frames[0])
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    mem = {}
    try:
        ma = compiled.memory_analysis()
        mem = {"temp_bytes": int(ma.temp_size_in_bytes), "argument_bytes": int(ma.argument_size_in_bytes),
               "output_bytes": int(ma.output_size_in_bytes)}
    except Exception:  # memory_analysis is backend-dependent
        pass

    # the real-time loop: state carried frame to frame
    ts, counts = [], []
    s = state
    for i, fr in enumerate(frames):
        a = time.perf_counter()
        s, out = compiled(params, s, fr, robot)
        jax.block_until_ready(s)
        dt = time.perf_counter() - a
        if i >= 5:
            ts.append(dt)
            counts.append(out.counts)
    c = jax.tree_util.tree_map(lambda *x: np.asarray(x), *counts)
    result = {
        "frames": len(ts),
        "points_per_frame": int(config.total_points),
        "compile_s": {"lower": t1 - t0, "compile": t2 - t1, "total": t2 - t0},
        "step": stats_ms(ts),
        "memory": mem,
        "content": {
            "points_reaching_clustering_median": float(np.median(c.points_in - c.invalid - c.out_of_range - c.outside_crop - c.on_robot
                                                                    - c.on_background - c.on_plane)),
            "points_on_robot_median": float(np.median(c.on_robot)),
            "clusters_median": float(np.median(c.clusters)),
            "tracks_alive_median": float(np.median(c.tracks_alive)),
        },
    }

    # stages alone, fed with the fused step's own intermediates
    st = stage_functions(config, robot)
    sub = frames[: min(len(frames), max(50, n_frames // 2))]
    cut_out = [st["deproject_and_cuts"](params, fr) for fr in sub]
    stages = {"deproject_and_cuts": time_calls(st["deproject_and_cuts"], [(params, fr) for fr in sub])}
    if robot is not None:
        sf_args = [(params, fr, p, k, robot) for fr, (p, k) in zip(sub, cut_out)]
        stages["self_filter"] = time_calls(st["self_filter"], sf_args)
        sf_out = [st["self_filter"](*a) for a in sf_args]
    else:
        sf_out = [(k, jnp.full(k.shape, jnp.inf)) for _, k in cut_out]
    cl_args = [(params, p, k, sdf) for (p, _), (k, sdf) in zip(cut_out, sf_out)]
    stages["cluster"] = time_calls(st["cluster"], cl_args)
    stages["background"] = time_calls(_background_stage(config, params, robot, sub),
                                      [(params, p, k) for (p, _), (k, _) in zip(cut_out, sf_out)])
    res = [st["cluster"](*a) for a in cl_args]
    tr_args, s = [], tracker.init()
    for fr, r in zip(sub, res):
        vx = r.voxels if config.split_merges else None
        tr_args.append((params, s, r.table, fr.stamp, vx))
        s = st["track"](params, s, r.table, fr.stamp, vx)[0]
    stages["track"] = time_calls(st["track"], tr_args)
    result["stages"] = stages

    if reference:
        from .reference import ReferenceTracker

        ref = ReferenceTracker(config, params, robot)
        rts = []
        for i in range(min(reference_frames, len(rec))):
            fr = rec.frame(i)
            a = time.perf_counter()
            ref.step(fr)
            rts.append(time.perf_counter() - a)
        result["reference"] = stats_ms(rts)
        result["speedup_vs_reference"] = result["reference"]["median_ms"] / result["step"]["median_ms"]
    return result


def _scaling(config: Config, params: Params, robot, rec: Recording, quick: bool) -> dict:
    """Step time vs number of input points (point-cloud input) and vs track slots."""
    rng = np.random.default_rng(0)
    out = {"points": [], "tracks": []}
    base_pts = None
    if rec.depth is not None:
        fr = rec.frame(min(10, len(rec) - 1))
        from .cameras import deproject_numpy

        clouds = [deproject_numpy(fr.depth[c], fr.intrinsics[c], fr.extrinsics[c]) for c in range(fr.depth.shape[0])]
        base_pts = np.concatenate(clouds).astype(np.float32)
        base_pts = base_pts[np.all(np.isfinite(base_pts), axis=1)]
    sizes = [10_000, 50_000, 150_000] if quick else [10_000, 50_000, 150_000, 300_000, 600_000]
    for n in sizes:
        cfg = config.replace(num_cameras=0, max_points=n)
        if base_pts is not None and len(base_pts):
            idx = rng.integers(0, len(base_pts), n)
            pts = base_pts[idx] + rng.normal(0, 0.002, (n, 3)).astype(np.float32)
        else:
            pts = rng.uniform(-1.5, 1.5, (n, 3)).astype(np.float32)
        frames = [Frame(stamp=jnp.float32(i / 45), joints=jnp.asarray(rec.joints[i % len(rec)], jnp.float32),
                        points=jnp.asarray(pts), valid=jnp.ones((n,), bool)) for i in range(20 if quick else 40)]
        s = TrackerState.init(cfg.max_tracks, cfg.num_sources)
        fn = jax.jit(lambda p, s, f, r, cfg=cfg: pipeline.step(p, s, f, config=cfg, robot=r))
        st = time_calls(fn, [(params, s, f, robot) for f in frames])
        out["points"].append({"points": n, **st})
    ms = [8, 32, 128] if quick else [8, 32, 64, 128, 256]
    frames = _device_frames(rec, 20 if quick else 40)
    for m in ms:
        cfg = config.replace(max_tracks=m, max_clusters=max(config.max_clusters, m))
        s = TrackerState.init(cfg.max_tracks, cfg.num_sources)
        fn = jax.jit(lambda p, s, f, r, cfg=cfg: pipeline.step(p, s, f, config=cfg, robot=r))
        st = time_calls(fn, [(params, s, f, robot) for f in frames])
        out["tracks"].append({"tracks": m, "clusters": cfg.max_clusters, **st})
    return out


def bench_cases(n_frames: int, seed: int = 0):
    """The benchmark's recordings: the simulated ``paper`` scenario and a ``heavy`` one."""
    from . import sim

    robot_name = "robolink_rl_dp5"
    from .robot import load_robot

    robot = load_robot(robot_name)
    frames = n_frames + 10
    # the paper's plank enters at t = 8 s: time the frames after it, with both objects in view
    skip = int(8.5 * 45)
    paper = sim.simulate(sim.load_scenario("paper"), robot=robot, seed=seed, progress=False, frames=skip + frames)
    heavy = sim.simulate(sim.load_scenario("heavy"), robot=robot, seed=seed, progress=False, frames=frames)
    return robot, {"paper": _tail(paper, skip), "heavy": heavy}


def _tail(rec: Recording, start: int) -> Recording:
    import dataclasses

    sl = slice(start, None)
    return dataclasses.replace(
        rec, stamps=rec.stamps[sl], joints=rec.joints[sl], depth=rec.depth[sl],
        camera_valid=None if rec.camera_valid is None else rec.camera_valid[sl], truth=None)


def run_bench(n_frames: int = 200, quick: bool = False, scaling: bool = True, reference: bool = True,
              progress: bool = True, live: bool = False) -> dict:
    if quick:
        n_frames = min(n_frames, 60)
    s = load_config("default")
    config, params = s.config, s.params
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    log("bench: simulating frames ...")
    robot, cases = bench_cases(n_frames)
    report = {
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax_version": jax.__version__,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": _cpus()},
        "config": {"cameras": config.num_cameras, "height": config.image_height, "width": config.image_width,
                   "max_clusters": config.max_clusters, "max_tracks": config.max_tracks,
                   "grid_shape": list(config.grid_shape), "voxel_size": config.voxel_size,
                   "assignment": config.assignment},
        "camera_period_ms": 1000.0 / 45.0,
        "cases": {},
    }
    for name, rec in cases.items():
        log(f"bench: case {name} ...")
        # the reference takes ~0.3 s per paper frame and ~7 s per heavy frame (sklearn single linkage)
        ref_frames = {"paper": 5 if quick else 20, "heavy": 2 if quick else 5}[name]
        report["cases"][name] = _bench_case(name, rec, config, params, robot, n_frames, reference,
                                            reference_frames=ref_frames)
    if scaling:
        log("bench: scaling table ...")
        report["scaling"] = _scaling(config, params, robot, cases["paper"], quick)
    if live:
        from .live import bench_live

        log("bench: live view overhead ...")
        report["live"] = bench_live(cases["paper"], config, params, robot, n_frames)
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return report


def _cpus() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 0


def _print_table(r: dict) -> None:
    print(f"backend {r['backend']} ({', '.join(r['devices'])}), jax {r['jax_version']}, camera period {r['camera_period_ms']:.1f} ms")
    for name, c in r["cases"].items():
        st = c["step"]
        print(f"\n[{name}] {c['points_per_frame']} px/frame, ~{c['content']['points_reaching_clustering_median']:.0f} points reach clustering")
        print(f"  fused step   median {st['median_ms']:7.2f} ms   p99 {st['p99_ms']:7.2f} ms   ({c['frames']} frames)")
        print(f"  compile      {c['compile_s']['total']:7.2f} s")
        for k, v in c["stages"].items():
            print(f"  {k:<18} median {v['median_ms']:7.2f} ms   p99 {v['p99_ms']:7.2f} ms")
        if "reference" in c:
            print(f"  reference    median {c['reference']['median_ms']:7.1f} ms  -> fused step is {c['speedup_vs_reference']:.0f}x faster")
    if "scaling" in r:
        print("\nscaling: points -> median ms")
        for row in r["scaling"]["points"]:
            print(f"  {row['points']:>8}  {row['median_ms']:7.2f}")
        print("scaling: track slots -> median ms")
        for row in r["scaling"]["tracks"]:
            print(f"  {row['tracks']:>8}  {row['median_ms']:7.2f}")
    if "live" in r:
        lv = r["live"]
        print(f"\nlive view (paper, {lv['frames']} frames, loop = step + host copy + records [+ publish]):")
        print(f"  plain {lv['plain_ms']:.2f} ms   no client {lv['no_client_ms']:.2f} ms (+{lv['overhead_no_client_ms']:.2f})"
              f"   client {lv['client_ms']:.2f} ms (+{lv['overhead_client_ms']:.2f})   worker {lv['worker_send_ms'] or 0:.2f} ms/sent frame")
    print(f"\npeak RSS {r['peak_rss_mb']:.0f} MB")


def main(args) -> int:
    r = run_bench(n_frames=args.frames, quick=args.quick, scaling=not args.no_scaling,
                  reference=not args.no_reference, progress=not args.json, live=getattr(args, "live", False))
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        _print_table(r)
    return 0
