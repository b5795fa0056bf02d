"""``jaxtrack bench``: the fused step at the paper's size, its stages, the reference
pipeline on the same frames, a scaling table, reading throughput and peak memory
(``--soak``: :mod:`jaxtrack.soak`).

Timing rules (:mod:`jaxtrack.timing`): compile is timed separately (``lower().compile()``);
every timed call ends in ``jax.block_until_ready``; we report medians and p99 over many
frames of changing content, and compare ratios measured side by side in one run.

JSON keys (``jaxtrack bench --json``) are documented in the README ("Benchmark").
"""

from __future__ import annotations

import json
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import allocator as _allocator
from . import pipeline
from . import tracks as _tracks
from .config import load_config
from .dataset import Recording
from .timing import minor_faults, peak_rss_mb, program_size, stats_ms, time_calls
from .types import Config, Frame, Params

__all__ = ["main", "time_calls", "bench_cases", "bench_read", "stage_functions"]


def _device_frames(rec: Recording, n: int) -> list[Frame]:
    idx = np.arange(n) % len(rec)
    return [jax.device_put(jax.tree_util.tree_map(jnp.asarray, rec.frame(int(i)))) for i in idx]


def stage_functions(config: Config, robot):
    """Each pipeline stage jitted alone, with the same code the fused step runs: the N-sized
    front end (``pipeline.candidates``) with the compaction into a bucket of ``points``
    (static; :func:`_buckets_used` gives the fused step's), then the self-filter and the
    clustering on that bucket (``jaxtrack.compact``), and the tracker."""
    from . import cluster as _cluster
    from . import tracks as _tracks

    def cuts(params, frame, points: int):
        from . import compact

        c = pipeline.candidates(params.perception, frame, config=config)
        x, y, z, cand, index = compact.gather(c.candidate, (c.x, c.y, c.z, c.candidate, c.index), points,
                                                 pipeline._by_points(config))
        code, margin, flying = pipeline.point_codes(params.perception, frame, index, config)
        return jnp.stack([x, y, z], axis=-1), cand & ~flying, margin, code

    def self_filter(params, frame, points, cand, margin, code, robot):
        from .robot import forward_kinematics

        t = forward_kinematics(robot, frame.joints)
        # the whole-frame bucket keeps frame order (per-camera poses by camera block there)
        return pipeline._filter_candidates(params.perception, frame, config, robot, t, (points, cand, margin, code),
                                           full=points.shape[0] >= config.total_points)

    def cluster(params, frame, points, keep, sdf, code):
        return _cluster.cluster_candidates(points, keep, sdf, code, params.perception.min_cluster_points, config,
                                           ray_noise=pipeline.ray_noise(params.perception, frame, points, code, config))

    def track(params, state, table, stamp, voxels):
        return _tracks.step(params, state, table, stamp, config, voxels=voxels)

    return {
        "deproject_and_cuts": jax.jit(cuts, static_argnums=2),
        "self_filter": jax.jit(self_filter),
        "cluster": jax.jit(cluster),
        "track": jax.jit(track),
    }


def _buckets_used(config: Config, params: Params, frames: list, robot) -> list[int]:
    """The bucket (points) the fused step compacts each frame's candidates into."""
    from . import compact

    fn = jax.jit(lambda p, f: pipeline.candidates(p.perception, f, config=config).candidate)
    out = []
    for fr in frames:
        per_camera = robot is not None and fr.camera_joints is not None and bool(config.num_cameras)
        need = compact.blocks_needed(fn(params, fr), pipeline._by_points(config))
        out.append(compact.bucket_points(need, config.total_points, pipeline._bucket_sizes(config, per_camera)))
    return out


def _time_stage(fn, args_list: list) -> dict:
    """``time_calls`` after one untimed call per distinct input shape (each bucket is its own
    compiled program: a frame in another bucket must not time its compilation)."""
    first = {}
    for a in args_list:
        key = tuple((np.shape(x), getattr(x, "dtype", None)) if hasattr(x, "shape") else x
                    for x in jax.tree_util.tree_leaves(a))
        first.setdefault(key, a)
    for a in first.values():
        jax.block_until_ready(fn(*a))
    return time_calls(fn, args_list, warmup=0)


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


def _stages(config: Config, params: Params, robot, tracker, sub: list) -> tuple[dict, list]:
    """Each stage alone, fed with the fused step's own intermediates on the frames ``sub``.
    Returns the stage statistics and the points the clustering stage received per frame
    (host arrays: the input of the clustering peers)."""
    from .peers import kept_points

    st = stage_functions(config, robot)
    cut_args = [(params, fr, p) for fr, p in zip(sub, _buckets_used(config, params, sub, robot))]
    stages = {"deproject_and_cuts": _time_stage(st["deproject_and_cuts"], cut_args)}
    bucket = [st["deproject_and_cuts"](*a) for a in cut_args]
    if robot is not None:
        sf_args = [(params, fr, p, k, m, code, robot) for fr, (p, k, m, code) in zip(sub, bucket)]
        stages["self_filter"] = _time_stage(st["self_filter"], sf_args)
        sf_out = [st["self_filter"](*a) for a in sf_args]
    else:
        sf_out = [(k, jnp.full(k.shape, jnp.inf)) for _, k, _, _ in bucket]
    cl_args = [(params, fr, p, k, sdf, code) for fr, (p, _, _, code), (k, sdf) in zip(sub, bucket, sf_out)]
    stages["cluster"] = _time_stage(st["cluster"], cl_args)
    stages["background"] = _time_stage(_background_stage(config, params, robot, sub),
                                       [(params, p, k) for (p, _, _, _), (k, _) in zip(bucket, sf_out)])
    res = [st["cluster"](*a) for a in cl_args]
    tr_args, s = [], tracker.init()
    for fr, r in zip(sub, res):
        vx = r.voxels if config.split_merges else None
        tr_args.append((params, s, r.table, fr.stamp, vx))
        s = st["track"](params, s, r.table, fr.stamp, vx)[0]
    stages["track"] = time_calls(st["track"], tr_args)
    stages["track"]["program"] = program_size(st["track"].lower(*tr_args[0]).compile())
    return stages, [kept_points(p, k) for (p, _, _, _), (k, _) in zip(bucket, sf_out)]


def _bench_case(name: str, rec: Recording, config: Config, params: Params, robot, n_frames: int,
                reference: bool, reference_frames: int) -> tuple[dict, list]:
    """One case: the compiled step in the real-time loop, its stages, the reference.
    Returns the case's report and the points its clustering stage received per frame."""
    tracker = pipeline.Tracker(config, params, robot)
    robot = None if robot is None else jax.device_put(robot)  # as Tracker.step: no upload per call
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
    faults = 0
    for i, fr in enumerate(frames):
        f0 = minor_faults()
        a = time.perf_counter()
        s, out = compiled(params, s, fr, robot)
        jax.block_until_ready(s)
        dt = time.perf_counter() - a
        if i >= 5:
            faults += minor_faults() - f0
            ts.append(dt)
            counts.append(out.counts)
    c = jax.tree_util.tree_map(lambda *x: np.asarray(x), *counts)
    result = {
        "frames": len(ts),
        "points_per_frame": int(config.total_points),
        "compile_s": {"lower": t1 - t0, "compile": t2 - t1, "total": t2 - t0},
        "program": program_size(compiled),
        "step": dict(stats_ms(ts), page_faults_per_call=faults / max(len(ts), 1)),
        "memory": mem,
        "content": {
            "points_reaching_clustering_median": float(np.median(c.points_in - c.invalid - c.out_of_range - c.outside_crop
                                                                    - c.flying - c.on_robot
                                                                    - c.on_background - c.on_plane)),
            "points_on_robot_median": float(np.median(c.on_robot)),
            "clusters_median": float(np.median(c.clusters)),
            "tracks_alive_median": float(np.median(c.tracks_alive)),
        },
    }

    result["stages"], kept = _stages(config, params, robot, tracker, frames[: min(len(frames), max(50, n_frames // 2))])

    if reference:
        from .reference import ReferenceTracker

        ref = ReferenceTracker(config, params, tracker.robot)
        rts = []
        for i in range(min(reference_frames, len(rec))):
            fr = rec.frame(i)
            a = time.perf_counter()
            ref.step(fr)
            rts.append(time.perf_counter() - a)
        result["reference"] = stats_ms(rts)
        result["speedup_vs_reference"] = result["reference"]["median_ms"] / result["step"]["median_ms"]
    return result, kept


def _scaling(config: Config, params: Params, robot, rec: Recording, quick: bool) -> dict:
    """Step time vs number of input points (point-cloud input) and vs track slots."""
    rng = np.random.default_rng(0)
    out = {"points": [], "tracks": []}
    dev_robot = None if robot is None else jax.device_put(robot)  # as Tracker.step: no upload per call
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
        s = _tracks.empty_state(cfg)
        fn = jax.jit(lambda p, s, f, r, cfg=cfg: pipeline.step(p, s, f, config=cfg, robot=r))
        st = time_calls(fn, [(params, s, f, dev_robot) for f in frames])
        out["points"].append({"points": n, **st})
    ms = [8, 32, 128] if quick else [8, 32, 64, 128, 256]
    frames = _device_frames(rec, 20 if quick else 40)
    for m in ms:
        cfg = config.replace(max_tracks=m, max_clusters=max(config.max_clusters, m))
        s = _tracks.empty_state(cfg)
        fn = jax.jit(lambda p, s, f, r, cfg=cfg: pipeline.step(p, s, f, config=cfg, robot=r))
        st = time_calls(fn, [(params, s, f, dev_robot) for f in frames])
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


#: the real RL-DP5's URDF with its collision meshes in the project's shared data
WORKCELL_FILTER_URDF = "shared:robots/igus_robolink_rl_dp_5/igus_robolink_rl_dp_5.urdf"


def workcell_case(n_frames: int, config: Config, seed: int = 0):
    """The ``workcell`` scenario (walls and a ceiling in view, a walking person near the wall
    cameras, two thrown balls, the arm moving fast; 3 cameras of 212 x 160 at 30 fps) as a
    bench case. Returns ``(recording, config for its cameras, filter robot, robot info)``:
    the tracker filters with the real RL-DP5 collision meshes when the shared data are
    present (``$JAXTRACK_SHARED`` or ``../shared``), else with the built-in model."""
    from . import sim
    from .robot import load_robot
    from .sim.visual import resolve_candidate

    builtin = load_robot("robolink_rl_dp5")
    scenario = sim.load_scenario("workcell")
    rec = sim.simulate(scenario, robot=builtin, seed=seed, progress=False, frames=min(n_frames + 10, scenario.num_frames))
    path = resolve_candidate(WORKCELL_FILTER_URDF, None)
    meshes = path.is_file()
    robot = load_robot(str(path)) if meshes else builtin
    info = {"filter_robot": "real RL-DP5 collision meshes" if meshes else "built-in robolink_rl_dp5 (primitives)",
            "filter_urdf": str(path) if meshes else "robolink_rl_dp5",
            "real_meshes": meshes,
            "why": None if meshes else f"{path} is absent (set JAXTRACK_SHARED to the shared data)",
            "render_robot": (rec.meta or {}).get("render_robot", {}).get("kind")}
    c, h, w = rec.depth.shape[1:]
    return rec, config.replace(num_cameras=c, image_height=h, image_width=w), robot, info


def _where(config: Config) -> dict:
    dev = jax.devices()[0]
    return {
        "backend": jax.default_backend(),
        "device_kind": dev.device_kind,
        "devices": [str(d) for d in jax.devices()],
        "jax_version": jax.__version__,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": _cpus()},
        "config": {"cameras": config.num_cameras, "height": config.image_height, "width": config.image_width,
                   "max_clusters": config.max_clusters, "max_tracks": config.max_tracks,
                   "grid_shape": list(config.grid_shape), "voxel_size": config.voxel_size,
                   "assignment": config.assignment, "motion": config.motion, "gating": config.gating},
        "camera_period_ms": 1000.0 / 45.0,
        "allocator": _allocator.describe(),
        "cases": {},
    }


#: the parts of ``jaxtrack bench`` its ``--no-...`` options skip
BENCH_PARTS = ("scaling", "reference", "peers", "workcell")


def run_bench(n_frames: int = 200, quick: bool = False, skip=(), progress: bool = True, live: bool = False,
              config_name: str | None = None) -> dict:
    """``jaxtrack bench``: the step of ``config_name`` (a tracker YAML, a path or a name in
    configs/; None: the shipped default) on the bench's cases (its rig replaces the YAML's
    cameras and sizes as the cases need); ``skip``: names from :data:`BENCH_PARTS` left out."""
    unknown = set(skip) - set(BENCH_PARTS)
    if unknown:
        raise ValueError(f"run_bench: skip names {sorted(unknown)}; choose from {BENCH_PARTS}")
    scaling, reference, peers, workcell = (part not in skip for part in BENCH_PARTS)
    if quick:
        n_frames = min(n_frames, 60)
    s = load_config(config_name)
    config, params = s.config, s.params
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if progress else (lambda m: None)
    log("bench: simulating frames ...")
    robot, cases = bench_cases(n_frames)
    runs = {name: (rec, config, robot) for name, rec in cases.items()}
    report = _where(config)
    report["config"]["source"] = s.source
    if workcell:
        log("bench: simulating the workcell case ...")
        rec, wc_config, wc_robot, info = workcell_case(n_frames, config)
        runs["workcell"] = (rec, wc_config, wc_robot)
    if peers:
        report["peers"] = {}
    for name, (rec, cfg, rb) in runs.items():
        log(f"bench: case {name} ...")
        # the reference takes ~0.3 s per paper frame and ~7 s per heavy frame (sklearn single
        # linkage); it mirrors the primitive robot only, so it does not run on the mesh-filtered workcell
        ref_frames = {"paper": 5 if quick else 20, "heavy": 2 if quick else 5}.get(name, 0)
        case, kept = _bench_case(name, rec, cfg, params, rb, n_frames, reference and ref_frames > 0,
                                 reference_frames=ref_frames)
        if name == "workcell":
            case.update(robot=info, camera_period_ms=1000.0 / float(rec.meta.get("fps", 30.0)))
        report["cases"][name] = case
        if peers and name in ("paper", "heavy"):
            from .peers import time_peers

            log(f"bench: peers on {name} ...")
            ours = {"cluster": case["stages"]["cluster"], "step": case["step"], "reference": case.get("reference")}
            report["peers"][name] = time_peers(kept, cfg, params, rb, rec, ours, pipeline_frames=10 if quick else 30)
    if scaling:
        log("bench: scaling table ...")
        report["scaling"] = _scaling(config, params, robot, cases["paper"], quick)
    log("bench: reading a recording ...")
    report["read"] = bench_read(config.num_cameras, config.image_height, config.image_width,
                                seconds=2.0 if quick else 4.0)
    if live:
        from .live import bench_live

        log("bench: live view overhead ...")
        report["live"] = bench_live(cases["paper"], config, params, robot, n_frames)
    report["peak_rss_mb"] = peak_rss_mb()
    return report


def bench_read(cameras: int, height: int, width: int, seconds: float = 4.0, repeats: int = 2) -> dict:
    """Reading throughput of ``iter_frames`` (what ``jaxtrack track`` reads with): a synthetic
    zstd MCAP of ``seconds`` at 45 Hz from ``cameras`` depth cameras of ``height`` x ``width``
    (16UC1 depth, jittered camera stamps, joints, TF), read ``repeats`` times; the fastest
    read's figures."""
    import os
    import tempfile

    from .io.synthetic import SyntheticRig, measure_read, write_synthetic

    with tempfile.TemporaryDirectory(prefix="jaxtrack-bench-") as d:
        path = os.path.join(d, "read.mcap")
        write_synthetic(path, seconds, rig=SyntheticRig(cameras=cameras, height=height, width=width))
        r = max((measure_read(path) for _ in range(repeats)), key=lambda m: m["frames_per_s"])
    keys = ("frames", "frames_per_s", "cpu_ms_per_frame", "main_thread_ms_per_frame")
    return {k: r[k] for k in keys} | {"repeats": repeats}


def _cpus() -> int:
    import os

    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        return os.cpu_count() or 0


def _print_table(r: dict) -> None:
    print(f"backend {r['backend']} ({', '.join(r['devices'])}), jax {r['jax_version']}, camera period {r['camera_period_ms']:.1f} ms")
    line = _allocator.summary(r.get("allocator", {}))
    if line:
        print(line)
    for name, c in r["cases"].items():
        st = c["step"]
        print(f"\n[{name}] {c['points_per_frame']} px/frame, ~{c['content']['points_reaching_clustering_median']:.0f} points reach clustering")
        if "robot" in c:
            print(f"  filter robot: {c['robot']['filter_robot']}; camera period {c['camera_period_ms']:.1f} ms")
        print(f"  fused step   median {st['median_ms']:7.2f} ms   p99 {st['p99_ms']:7.2f} ms   max {st['max_ms']:7.2f} ms"
              f"   ({c['frames']} frames, {st['page_faults_per_call']:.0f} page faults per step)")
        print(f"  compile      {c['compile_s']['total']:7.2f} s")
        for k, v in c["stages"].items():
            print(f"  {k:<18} median {v['median_ms']:7.2f} ms   p99 {v['p99_ms']:7.2f} ms   max {v['max_ms']:7.2f} ms")
        if "reference" in c:
            print(f"  reference    median {c['reference']['median_ms']:7.1f} ms  -> fused step is {c['speedup_vs_reference']:.0f}x faster")
    for name, pr in r.get("peers", {}).items():
        _print_peers(name, pr)
    if "scaling" in r:
        print("\nscaling: points -> median ms (page faults per step)")
        for row in r["scaling"]["points"]:
            print(f"  {row['points']:>8}  {row['median_ms']:7.2f}  ({row['page_faults_per_call']:.0f})")
        print("scaling: track slots -> median ms")
        for row in r["scaling"]["tracks"]:
            print(f"  {row['tracks']:>8}  {row['median_ms']:7.2f}")
    if "live" in r:
        lv = r["live"]
        print(f"\nlive view (paper, {lv['frames']} frames, loop = step + host copy + records [+ publish]):")
        print(f"  plain {lv['plain_ms']:.2f} ms   no client {lv['no_client_ms']:.2f} ms ({lv['overhead_no_client_ms']:+.2f})"
              f"   client {lv['client_ms']:.2f} ms vs {lv['client_idle_ms']:.2f} idle ({lv['overhead_client_ms']:+.2f},"
              f" blocks of {lv['block']})   worker {lv['worker_send_ms'] or 0:.2f} ms/sent frame")
    if "read" in r:
        rd = r["read"]
        print(f"\nreading (iter_frames, {rd['frames']} synthetic frames): {rd['frames_per_s']:.0f} frames/s, "
              f"{rd['cpu_ms_per_frame']:.2f} ms CPU/frame ({rd['main_thread_ms_per_frame']:.2f} ms main thread)")
    print(f"\npeak RSS {r['peak_rss_mb']:.0f} MB")


def _print_peers(name: str, pr: dict) -> None:
    print(f"\npeers [{name}], ratio = peer median / jaxtrack median "
          f"(clustering: {pr['frames']['cluster']} frames of ~{pr['input_points_median']:.0f} kept points each)")
    for stage in ("cluster", "pipeline"):
        for peer, v in pr[stage].items():
            if "skipped" in v:
                print(f"  {stage:<8} {peer:<20} skipped: {v['skipped']}")
            else:
                ratio = f"   ratio {v['ratio']:6.2f}" if "ratio" in v else ""
                print(f"  {stage:<8} {peer:<20} median {v['median_ms']:8.2f} ms   p99 {v['p99_ms']:8.2f} ms{ratio}")


def main(args) -> int:
    if getattr(args, "soak", None) is not None:
        if not (args.soak > 0 and np.isfinite(args.soak)):
            from .errors import UsageError

            raise UsageError(f"--soak {args.soak}: give the soak's length in minutes of frames (finite, > 0), e.g. --soak 60")
        from .soak import print_soak, run_soak

        r = run_soak(args.soak, progress=not args.json)
        if args.json:
            print(json.dumps(r, indent=2))
        else:
            print_soak(r)
        return 0
    skip = [part for part in BENCH_PARTS if getattr(args, f"no_{part}", False)]
    r = run_bench(n_frames=args.frames, quick=args.quick, skip=skip, progress=not args.json,
                  live=getattr(args, "live", False), config_name=getattr(args, "config", None))
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        _print_table(r)
    return 0
