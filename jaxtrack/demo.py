"""``jaxtrack demo``: simulate a scenario -> track it -> score it against ground truth -> plot.

:func:`run_demo` is the Python entry point (the CLI's ``main`` wraps it). It writes, in
``out``: ``recording.mcap`` (the simulated ROS 2 recording, replayable by ``jaxtrack track``),
``tracks.csv`` (alive tracks per frame), ``report.json`` (the dict it returns) and the
figures (``fig6_pendulum.png``, ``fig5_scene.png``, ``distance.png`` (each object's distance to the robot
over time, with the self-filter margin), ``speed_sweep.png`` for the speed sweep).

Definitions used in the report (all distances in m, speeds in m/s):

* Tracking scores: :func:`jaxtrack.metrics.evaluate` (py-motmetrics, match threshold
  ``metrics.DEFAULT_THRESHOLD`` = 0.1 m against the centroid of the visible surface; an object
  counts in a frame when at least ``metrics.DEFAULT_MIN_VISIBLE`` of its pixels are seen).
  Per-frame object <-> track pairs (needed for the analyses below and the figures) come from
  :func:`jaxtrack.metrics.clear_mot_jax` with the same threshold and counting rules.
* ``pendulum``: dominant frequency (:func:`jaxtrack.metrics.dominant_frequency`) of the
  position of the track(s) matched to the object named ``pendulum``, against the small-angle
  theory ``(1/2 pi) sqrt(g/L)`` and against the same estimator on the true centre.
* ``phantoms``: a *phantom track on the robot* is a confirmed track that, in some frame, is
  matched to a cluster whose closest point is within :data:`PHANTOM_ROBOT_DISTANCE` of the
  robot surface (``ClusterTable.robot_distance``) while no ground-truth object is within the
  match threshold of the track's position (object centre or visible centroid). Reported:
  the number of such track ids and of such (track, frame) pairs.
* ``near_robot``: per object, the frames where its surface is within
  :data:`NEAR_ROBOT_GAP` of the robot (signed distance of the object's surface points to the
  posed robot model). The object is *lost* in such a frame when it counts as ground truth
  but is not matched, or is matched to a different track id than in the last frame before
  the near window.
* ``speed_sweep`` (objects with ``meta['sweep']``): an *entry* object is **tracked from its
  second frame** when (a) in its first counted frame f0 it is matched to a track, (b) in
  frame f0 + 1 it is matched to the same track id, and (c) it stays matched to that id in
  every later frame in which it counts. ``linked_second_frame`` reports (a) and (b) alone.
  A *jump* object is tracked through its jump when the track id it is matched to in its
  last counted frame before the jump is the id it is matched to in every counted frame
  after the jump. Matching here counts tentative tracks too (linking the second frame to the
  first happens before a track is confirmed when ``min_hits`` > 1; the MOT scores count
  confirmed tracks only).
  Limits marked: ``d_th2 / T_s`` and ``d_th1 / T_s``.
* ``volume_stability``: per object, the frame-to-frame relative change ``|dV|/V`` and
  ``|dn|/n`` of the cluster matched to it (consecutive matched frames), the quantities the
  paper's gates ``f_V`` and ``f_n`` bound.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np

from .capacity import fit_config, pad_frames
from .jsonsafe import number as _finite
from .timing import peak_rss_mb

__all__ = ["run_demo", "DemoOptions", "main", "report_table", "PHANTOM_ROBOT_DISTANCE", "NEAR_ROBOT_GAP", "TARGETS"]

#: a confirmed track whose cluster comes this close (m) to the robot surface and that matches
#: no object is a phantom on the robot.
PHANTOM_ROBOT_DISTANCE = 0.05
#: an object is "near the robot" while its surface is within this gap (m) of the robot.
NEAR_ROBOT_GAP = 0.03
#: seconds after an object's first match before its velocity error counts.
SETTLE_S = 1.0
#: frames per jitted tracker call (the last call is padded and masked).
TRACK_CHUNK = 150
#: what ``report['targets']`` checks. Identity (every scenario but the speed sweep, which
#: exists to find the speed limits, and the benchmark scene): MOTA and IDF1 at least
#: ``mota_min`` / ``idf1_min`` and no identity switch. Pendulum scenes: the dominant
#: frequency of the tracked x(t) within ``frequency_rel_err_max`` of the true motion's
#: (``frequency_rel_err_max_handover`` where the pendulum crosses camera views), and the
#: velocity RMSE after ``SETTLE_S`` at most ``velocity_rmse_max`` m/s. Paper's speed limits
#: (fixed gates): objects entering below ``speed_low_factor * d_th2 / T_s`` are kept from their
#: second frame (fraction >= ``entry_fraction_below_min``) and above ``speed_high_factor``
#: times it they are not. Whole demo within ``wall_s_max`` s and ``peak_rss_mb_max`` MB.
TARGETS = {
    "mota_min": 0.98, "idf1_min": 0.98, "switches_max": 0, "frequency_rel_err_max": 0.001,
    "frequency_rel_err_max_handover": 0.005, "velocity_rmse_max": 0.05, "entry_fraction_below_min": 0.95,
    "speed_low_factor": 0.95, "speed_high_factor": 1.05, "wall_s_max": 90.0, "peak_rss_mb_max": 3072.0,
}
#: scenarios whose identity is not judged (the speed sweep finds limits; heavy is a benchmark)
NO_IDENTITY_TARGET = ("speed_sweep", "heavy")


def _now():
    return time.perf_counter(), time.process_time()


# --------------------------------------------------------------------------------------
# Tracking
# --------------------------------------------------------------------------------------


def track_recording_stacked(tracker, rec, chunk: int = TRACK_CHUNK, progress: bool = True):
    """Run ``tracker`` over a host ``Recording`` in fixed-size chunks of ``Tracker.run``
    (one compilation; the last chunk is padded and masked). Returns the host ``Output``
    stacked over the T frames (numpy)."""
    import jax

    n = len(rec)
    chunk = max(1, min(int(chunk), n))
    state = tracker.init()
    outs = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc="track", unit="frame", file=sys.stderr)
    for i0 in range(0, n, chunk):
        i1 = min(i0 + chunk, n)
        frames = rec.stacked(i0, i1)
        k = i1 - i0
        mask = None
        if k < chunk:
            frames, mask = pad_frames(frames, chunk)
        state, out = tracker.run(state, frames, mask=mask)
        out = jax.device_get(out)
        outs.append(jax.tree_util.tree_map(lambda a, k=k: np.asarray(a)[:k], out))
        if bar is not None:
            bar.update(k)
    if bar is not None:
        bar.close()
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *outs)


def _matched_ids(truth, tracks, include_tentative: bool = False):
    """Per-frame pairs: (slot (T,O) matched track slot or -1, ids (T,O) its track id or -1,
    counted (T,O) the object counts as ground truth). ``include_tentative``: tentative
    tracks are hypotheses too (the speed sweep asks whether the tracker links an object's
    second frame to its first, which with ``min_hits`` > 1 happens before a track is confirmed)."""
    from . import metrics

    inp = metrics.clear_mot_inputs(truth, tracks, metrics.Counting(include_tentative=include_tentative))
    ids_max = int(np.max(tracks.id)) + 1 if tracks.id.size else 1
    c = metrics.clear_mot_jax(inp["gt_pos"], inp["gt_valid"], inp["trk_pos"], inp["trk_id"], inp["trk_valid"],
                              id_capacity=max(ids_max, 1))
    slot = np.asarray(c.matched_slot)
    tt = np.arange(slot.shape[0])[:, None]
    ids = np.where(slot >= 0, np.asarray(tracks.id)[tt, np.maximum(slot, 0)], -1)
    return slot, ids, np.asarray(inp["gt_valid"], bool)


# --------------------------------------------------------------------------------------
# Analyses
# --------------------------------------------------------------------------------------


def _stats(x) -> dict:
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"n": 0, "median": None, "p95": None, "max": None}
    return {"n": int(x.size), "median": _finite(np.median(x)), "p95": _finite(np.quantile(x, 0.95)),
            "max": _finite(x.max())}


def volume_stability(truth, clusters, f_V: float, f_n: float) -> list:
    """Frame-to-frame |dV|/V and |dn|/n of each object's cluster: in every frame, the valid
    cluster whose centroid is nearest to the object's visible centroid (within the match
    threshold), over consecutive frames. Independent of the tracker's decisions."""
    from .metrics import DEFAULT_THRESHOLD, truth_mask

    pos, counted = truth_mask(truth)
    d = np.linalg.norm(clusters.centroid[:, None, :, :] - np.nan_to_num(pos, nan=1e9)[:, :, None, :], axis=-1)
    d = np.where(clusters.valid[:, None, :], d, np.inf)  # (T,O,K)
    k_near = np.argmin(d, axis=-1)
    ok = counted & (np.min(d, axis=-1) <= DEFAULT_THRESHOLD)
    res = []
    for o in range(pos.shape[1]):
        t_idx = np.flatnonzero(ok[:, o])
        k = k_near[t_idx, o]
        vol = clusters.volume[t_idx, k].astype(np.float64)
        npt = clusters.n_points[t_idx, k].astype(np.float64)
        cons = np.diff(t_idx) == 1
        with np.errstate(invalid="ignore", divide="ignore"):
            dv = (np.abs(np.diff(vol)) / vol[:-1])[cons]
            dn = (np.abs(np.diff(npt)) / npt[:-1])[cons]
        res.append({
            "name": str(truth.names[o]),
            "dV_rel": dict(_stats(dv), over_f_V=int(np.sum(dv >= f_V))),
            "dn_rel": dict(_stats(dn), over_f_n=int(np.sum(dn >= f_n))),
            "n_voxels": _stats(clusters.n_voxels[t_idx, k]),
        })
    return res


def pendulum_report(rec, scenario, out, slot, ev) -> Optional[dict]:
    """Dominant frequency of the pendulum's track vs theory and vs the true centre."""
    from .metrics import dominant_frequency

    names = list(rec.truth.names)
    if "pendulum" not in names:
        return None
    o = names.index("pendulum")
    obj = next(ob for ob in scenario.objects if ob.name == "pendulum")
    theory = getattr(obj.motion, "small_angle_frequency", None)
    t_idx = np.flatnonzero(slot[:, o] >= 0)
    res = {"theory_hz": _finite(theory), "length_m": _finite(getattr(obj.motion, "length", np.nan))}
    pos = out.tracks.position[t_idx, slot[t_idx, o]]
    try:
        f = dominant_frequency(rec.stamps[t_idx], pos)
    except ValueError:
        f = float("nan")
    try:
        f_true = dominant_frequency(rec.stamps, rec.truth.center[:, o])
    except ValueError:
        f_true = float("nan")
    o_ev = ev["objects"][o]
    res.update(
        frequency_hz=_finite(f), truth_frequency_hz=_finite(f_true),
        rel_error_vs_theory=_finite(abs(f - theory) / theory) if theory else None,
        rel_error_vs_truth=_finite(abs(f - f_true) / f_true) if np.isfinite(f_true) else None,
        velocity_rmse=_finite(o_ev["velocity_rmse"]), velocity_samples=o_ev["velocity_samples"],
        switches=o_ev["switches"], coverage=_finite(o_ev["coverage"]), track_ids=o_ev["track_ids"],
    )
    return res


def phantom_report(rec, out, slot) -> dict:
    """Confirmed tracks on a cluster near the robot that match no object (see module doc)."""
    from . import metrics
    from .types import TRACK_CONFIRMED

    tr = out.tracks
    T, M = tr.id.shape
    matched = np.zeros((T, M), bool)
    tt, oo = np.nonzero(slot >= 0)
    matched[tt, slot[tt, oo]] = True
    # also spare tracks within the threshold of any present object (centre or visible centroid)
    truth = rec.truth
    near_obj = np.zeros((T, M), bool)
    for pos in (truth.center, truth.visible_centroid):
        p = np.nan_to_num(np.asarray(pos, np.float64), nan=1e9)
        d = np.linalg.norm(tr.position[:, :, None, :] - p[:, None, :, :], axis=-1)  # (T,M,O)
        near_obj |= np.any((d <= metrics.DEFAULT_THRESHOLD) & np.asarray(truth.present)[:, None, :], axis=-1)
    conf = (tr.status == TRACK_CONFIRMED) & (tr.id >= 0) & (tr.cluster >= 0)
    on_robot = conf & (tr.robot_distance <= PHANTOM_ROBOT_DISTANCE)
    phantom = on_robot & ~matched & ~near_obj
    ids = sorted({int(i) for i in tr.id[phantom]})
    unmatched_conf = conf & ~matched & ~near_obj
    return {
        "robot_distance_m": PHANTOM_ROBOT_DISTANCE,
        "phantom_tracks": len(ids), "phantom_track_frames": int(phantom.sum()), "phantom_ids": ids[:50],
        "confirmed_false_tracks": len({int(i) for i in tr.id[unmatched_conf]}),
        "clusters_near_robot_frames": int(np.sum(out.clusters.valid & (out.clusters.robot_distance <= PHANTOM_ROBOT_DISTANCE))),
    }


def _object_gaps(rec, scenario, robot) -> np.ndarray:
    """(T,O) gap (m) between each object's surface and the robot (inf when inactive/no robot)."""
    from .sim.scene import surface_points
    from .sim.simulate import robot_clearance

    T, O = rec.truth.present.shape
    gaps = np.full((T, O), np.inf)
    if robot is None or O == 0:
        return gaps
    objs = {ob.name: ob for ob in scenario.objects}
    for o, name in enumerate(rec.truth.names):
        ob = objs.get(name)
        if ob is None:
            continue
        center = rec.truth.center[:, o]
        act = np.flatnonzero(np.all(np.isfinite(center), axis=-1) & rec.truth.present[:, o])
        if len(act) == 0:
            continue
        # all T frames in one call (one compiled shape for every object); inactive frames far away
        far = np.where(np.isin(np.arange(T), act)[:, None], np.nan_to_num(center, nan=10.0), [0.0, 0.0, 10.0])
        dc = robot_clearance(robot, rec.joints, far[:, None, :].astype(np.float32))[act, 0]
        if ob.shape.kind == "sphere":  # exact: the closest surface point lies towards the robot
            gaps[act, o] = dc - ob.shape.radius
            continue
        gaps[act, o] = dc - ob.shape.bounding_radius  # lower bound, refined below where it matters
        near = act[dc < ob.shape.bounding_radius + 0.1]
        if len(near) and not isinstance(ob.motion, dict):
            rot = ob.motion.sample(rec.stamps).rotation[near]
            pts = surface_points(ob.shape, center[near], rot)
            gaps[near, o] = np.min(robot_clearance(robot, rec.joints[near], pts.astype(np.float32)), axis=1)
    return gaps


def near_robot_report(rec, scenario, robot, ids, counted, gaps=None) -> dict:
    """Is each object ever lost while within ``NEAR_ROBOT_GAP`` of the robot?"""
    gaps = _object_gaps(rec, scenario, robot) if gaps is None else gaps
    objs = []
    for o, name in enumerate(rec.truth.names):
        g = gaps[:, o]
        near = (g <= NEAR_ROBOT_GAP) & counted[:, o]
        lost = 0
        first = np.flatnonzero(near)
        if len(first):
            before = ids[: first[0], o]
            before = before[before >= 0]
            ref = int(before[-1]) if len(before) else int(ids[first[0], o])
            lost = int(np.sum(near & ((ids[:, o] < 0) | (ids[:, o] != ref))))
        objs.append({"name": str(name), "min_gap_m": _finite(np.min(g)) if np.isfinite(g).any() else None,
                     "near_frames": int(near.sum()), "lost_frames_near": lost,
                     "never_lost_near": bool(lost == 0)})
    return {"gap_m": NEAR_ROBOT_GAP, "objects": objs,
            "never_lost_near": all(o["never_lost_near"] for o in objs if o["near_frames"])}


def _limit_speeds(params) -> tuple[float, float]:
    dt = float(np.asarray(params.filter.dt_nominal))
    return float(np.asarray(params.association.d_th2)) / dt, float(np.asarray(params.association.d_th1)) / dt


def _kept_up_to(rows, val: str, key: str) -> Optional[float]:
    """The largest swept value up to which every object at that value or below passed."""
    best = None
    for v in sorted({r[val] for r in rows}):
        if not all(r[key] for r in rows if r[val] == v):
            break
        best = v
    return best


def speed_sweep_report(rec, ids, counted, params, gating: str = "fixed") -> Optional[dict]:
    """Fraction of correctly tracked sweep objects against entry speed / velocity jump, and
    the speeds up to which every object was kept (``entry_kept_up_to``, ``jump_kept_up_to``);
    ``d_th2_over_Ts`` / ``d_th1_over_Ts`` are the paper's fixed-gate limits."""
    meta = {m["name"]: m for m in rec.meta.get("objects", [])}
    names = list(rec.truth.names)
    entry, jump = [], []
    for o, name in enumerate(names):
        m = meta.get(name, {})
        t_c = np.flatnonzero(counted[:, o])
        if m.get("sweep") == "entry":
            row = {"name": name, "speed": float(m["entry_speed"]), "counted_frames": int(len(t_c)),
                   "linked_second_frame": False, "tracked_from_second_frame": False}
            if len(t_c) >= 2:
                f0 = t_c[0]
                i0, i1 = ids[f0, o], ids[f0 + 1, o] if counted[f0 + 1, o] else -1
                row["linked_second_frame"] = bool(i0 >= 0 and i0 == i1)
                row["tracked_from_second_frame"] = bool(row["linked_second_frame"] and np.all(ids[t_c[1:], o] == i0))
            entry.append(row)
        elif m.get("sweep") == "jump":
            jt = float(m["jump_time"])
            pre = t_c[rec.stamps[t_c] < jt - 1e-9]
            post = t_c[rec.stamps[t_c] >= jt - 1e-9]
            ref = ids[pre[-1], o] if len(pre) else -1
            row = {"name": name, "jump": float(m["jump"]), "tracked_before": bool(ref >= 0),
                   "tracked_through_jump": bool(ref >= 0 and len(post) > 0 and np.all(ids[post, o] == ref))}
            jump.append(row)
    if not entry and not jump:
        return None
    v2, v1 = _limit_speeds(params)

    def frac(rows, key, val):
        out = {}
        for v in sorted({r[val] for r in rows}):
            sel = [r[key] for r in rows if r[val] == v]
            out[f"{v:g}"] = {"fraction": float(np.mean(sel)), "n": len(sel)}
        return out

    res = {"gating": gating, "d_th2_over_Ts": v2, "d_th1_over_Ts": v1, "entry": entry, "jump": jump,
           "entry_kept_up_to": _kept_up_to(entry, "speed", "tracked_from_second_frame"),
           "jump_kept_up_to": _kept_up_to(jump, "jump", "tracked_through_jump"),
           "entry_fraction_by_speed": frac(entry, "tracked_from_second_frame", "speed") if entry else {},
           "entry_linked_fraction_by_speed": frac(entry, "linked_second_frame", "speed") if entry else {},
           "jump_fraction_by_jump": frac(jump, "tracked_through_jump", "jump") if jump else {}}
    lo = [r["tracked_from_second_frame"] for r in entry if r["speed"] <= TARGETS["speed_low_factor"] * v2]
    hi = [r["tracked_from_second_frame"] for r in entry if r["speed"] >= TARGETS["speed_high_factor"] * v2]
    res["entry_fraction_at_or_below_0.95_limit"] = _finite(np.mean(lo)) if lo else None
    res["entry_fraction_at_or_above_1.05_limit"] = _finite(np.mean(hi)) if hi else None
    jlo = [r["tracked_through_jump"] for r in jump if r["jump"] <= TARGETS["speed_low_factor"] * v1]
    jhi = [r["tracked_through_jump"] for r in jump if r["jump"] >= TARGETS["speed_high_factor"] * v1]
    res["jump_fraction_at_or_below_0.95_limit"] = _finite(np.mean(jlo)) if jlo else None
    res["jump_fraction_at_or_above_1.05_limit"] = _finite(np.mean(jhi)) if jhi else None
    return res


# --------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------


def _frame_output(out, f):
    """Frame ``f`` of a stacked host ``Output``."""
    import jax

    return jax.tree_util.tree_map(lambda a: a[f], out)


def write_tracks_csv(path, rec, out, ids_by_object=None, link_names=()) -> int:
    """Alive tracks per frame as CSV (the columns of ``jaxtrack track --csv`` plus
    ``object``: the ground-truth object the track is matched to this frame, or empty)."""
    from .io.files import AtomicFile
    from .io.markers import track_records
    from .io.replay import CSV_COLUMNS, csv_row

    tr = out.tracks
    names = list(rec.truth.names) if rec.truth is not None else []
    rows = 0
    with AtomicFile(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS + ["object"])
        for f in range(tr.id.shape[0]):
            t = float(rec.stamps[f])
            stamp_ns = int(rec.start_ns + round(t * 1e9))
            obj_of = {}
            if ids_by_object is not None:
                for o in np.flatnonzero(ids_by_object[f] >= 0):
                    obj_of[int(ids_by_object[f, o])] = names[o]
            for r in track_records(_frame_output(out, f), link_names):
                w.writerow(csv_row(f, stamp_ns, t, r) + [obj_of.get(r["id"], "")])
                rows += 1
    return rows


def _target(value, target: str, ok: bool) -> dict:
    return {"value": value, "target": target, "pass": bool(ok)}


def clearance_report(out, slot, names) -> dict:
    """Distances collision avoidance reads: every alive track's ``robot_distance`` must be
    finite (coasting ones from their predicted box); the smallest tracked distance per
    object."""
    from .types import TRACK_COASTING

    tr = out.tracks
    alive = (tr.id >= 0) & (tr.status > 0)
    unmeasured = alive & (tr.cluster < 0)  # coasting, or tentative without a cluster
    bad = alive & ~np.isfinite(tr.robot_distance)
    t = np.arange(tr.id.shape[0])
    objs = []
    for o, name in enumerate(names):
        s = slot[:, o]
        ok = s >= 0
        d = tr.robot_distance[t[ok], s[ok]]
        objs.append({"name": str(name), "min_tracked_distance_m": _finite(np.min(d)) if len(d) else None})
    return {"alive_rows": int(alive.sum()), "coasting_rows": int(np.sum(alive & (tr.status == TRACK_COASTING))),
            "unmeasured_rows": int(unmeasured.sum()), "non_finite_distance_rows": int(bad.sum()),
            "non_finite_unmeasured_rows": int((bad & unmeasured).sum()), "objects": objs}


def _targets(report: dict, scenario: str) -> dict:
    t = {}
    m = report["metrics"]
    if scenario not in NO_IDENTITY_TARGET:
        t["mota"] = _target(m["mota"], f">= {TARGETS['mota_min']}", m["mota"] is not None and m["mota"] >= TARGETS["mota_min"])
        t["idf1"] = _target(m["idf1"], f">= {TARGETS['idf1_min']}", m["idf1"] is not None and m["idf1"] >= TARGETS["idf1_min"])
        t["id_switches"] = _target(m["num_switches"], "== 0", m["num_switches"] == 0)
    p = report.get("pendulum") or {}
    if p.get("frequency_hz") is not None:
        tol = TARGETS["frequency_rel_err_max_handover" if scenario == "handover" else "frequency_rel_err_max"]
        err = p.get("rel_error_vs_truth")
        t["pendulum_frequency"] = _target(p.get("frequency_hz"), f"within {100 * tol:g} % of the true motion",
                                          err is not None and err <= tol)
        # the 0.05 m/s target needs a Q and R fitted to the centroid noise; with the paper's
        # Q and R (R = I_3 m^2) the figure is reported, not judged
        if not str(report.get("config", "")).endswith("paper.yaml"):
            v = p.get("velocity_rmse")
            t["pendulum_velocity_rmse"] = _target(v, f"<= {TARGETS['velocity_rmse_max']} m/s",
                                                  v is not None and v <= TARGETS["velocity_rmse_max"])
    s = report.get("speed_sweep")
    if s and s.get("gating") == "fixed":
        lo = s.get("entry_fraction_at_or_below_0.95_limit")
        t["entry_below_limit"] = _target(lo, ">= 0.95", lo is not None and lo >= TARGETS["entry_fraction_below_min"])
        hi = s.get("entry_fraction_at_or_above_1.05_limit")
        t["entry_above_limit_fails"] = _target(hi, "paper gate fails (fraction ~ 0)", hi is not None and hi <= 0.05)
    nr = report.get("near_robot") or {}
    if any(o["near_frames"] for o in nr.get("objects", [])):
        t["near_robot_never_lost"] = _target(nr["never_lost_near"], "true", nr["never_lost_near"])
    ph = report["phantoms"]["phantom_tracks"]
    t["phantom_tracks"] = _target(ph, "== 0", ph == 0)
    tm = report["timing"]
    t["wall_time"] = _target(tm["wall_s"], f"<= {TARGETS['wall_s_max']} s", tm["wall_s"] <= TARGETS["wall_s_max"])
    t["peak_memory"] = _target(tm["peak_rss_mb"], f"<= {TARGETS['peak_rss_mb_max']} MB",
                               tm["peak_rss_mb"] <= TARGETS["peak_rss_mb_max"])
    return t


def default_config_for(scenario_name: str) -> str:
    """The tracker configuration a scenario runs with unless ``--config`` says otherwise: the
    shipped default for every scenario (``--config paper`` reproduces the paper's method)."""
    return "default"


# --------------------------------------------------------------------------------------
# Entry points
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DemoOptions:
    """How much of a demo runs and what it writes: ``frames`` (simulate only the first
    ``frames``; None: all), ``chunk`` (frames per jitted tracker call), ``recording`` /
    ``plots`` (write ``recording.mcap`` / the PNGs)."""

    frames: Optional[int] = None
    chunk: int = TRACK_CHUNK
    recording: bool = True
    plots: bool = True


@contextlib.contextmanager
def _timed(timing: dict, name: str, cpu: bool = False):
    """``timing[name + "_s"]`` (and ``name + "_cpu_s"``) of the block."""
    w, c = _now()
    yield
    timing[f"{name}_s"] = _now()[0] - w
    if cpu:
        timing[f"{name}_cpu_s"] = _now()[1] - c


def run_demo(out="demo_out", scenario: str = "paper", config: Optional[str] = None, seed: int = 0, *,
             progress: bool = True, robot=None, options: DemoOptions = DemoOptions()) -> dict:
    """Simulate ``scenario``, track it with ``config``, score, write files; return the report.

    Args:
      out: output directory (created). scenario: name in ``configs/scenarios`` or a YAML path.
      config: tracker YAML name/path (None: ``paper`` for the paper scenario, else ``default``).
      seed: simulation noise seed. progress: tqdm bars on stderr. robot: a ``Robot`` to use
        (default: load the config's, else the scenario's robot).
      options: :class:`DemoOptions` (``frames``, ``chunk``, ``recording``, ``plots``), e.g.
        ``run_demo(out, options=DemoOptions(chunk=20, plots=False))``.

    Returns:
      the report dict (also written to ``out/report.json``); keys: ``scenario, config, seed,
      frames, duration_s, metrics, objects, pendulum, phantoms, near_robot, speed_sweep,
      volume_stability, timing, files, targets``.
    """
    from .io.files import AtomicFile
    from .pipeline import Tracker

    w0, c0 = _now()
    timing = {}
    sc, settings, outdir, robot = _prepare_demo(out, scenario, config, options, robot)
    with _timed(timing, "simulate", cpu=True):
        rec = _simulate_demo(sc, robot, seed, progress, options.frames)
    with _timed(timing, "track", cpu=True):
        tracker = Tracker(fit_config(settings.config, [rec]), settings.params, robot)
        out_h = track_recording_stacked(tracker, rec, chunk=options.chunk, progress=progress)
    timing["track_ms_per_frame_incl_compile"] = 1e3 * timing["track_s"] / len(rec)
    with _timed(timing, "score"):
        report, slot, ids, gaps = _score_demo(sc, settings, rec, tracker, out_h, seed)
    with _timed(timing, "write"):
        files = {"tracks_csv": str(outdir / "tracks.csv")}
        write_tracks_csv(files["tracks_csv"], rec, out_h, ids, robot.link_names if robot is not None else ())
        if options.recording:
            from .io.writer import write_recording

            files["recording"] = str(outdir / "recording.mcap")
            write_recording(files["recording"], rec, progress=False)
    if options.plots:
        with _timed(timing, "plots"):
            files.update(_demo_plots(outdir, sc, rec, out_h, (slot, gaps, report), robot, settings.params))
    files["report"] = str(outdir / "report.json")
    wall, cpu = _now()
    timing["wall_s"], timing["cpu_s"] = wall - w0, cpu - c0
    timing["peak_rss_mb"] = peak_rss_mb()
    report.update(timing=timing, files=files)
    report["targets"] = _targets(report, sc.name)
    with AtomicFile(outdir / "report.json", "w") as fh:
        json.dump(report, fh, indent=1, allow_nan=False)
    return report


def _prepare_demo(out, scenario: str, config: Optional[str], options: DemoOptions, robot):
    """Load the scenario, the tracker settings and (unless given) the config's, else the
    scenario's robot; refuse to overwrite an input; create the output directory."""
    from .config import config_files, load_config
    from .io.files import check_outputs
    from .plots import DEMO_FIGURES
    from .sim.scenarios import load_scenario

    outdir = Path(out)
    sc = load_scenario(scenario)
    cfg_name = config if config is not None else default_config_for(sc.name)
    settings = load_config(cfg_name)
    names = (["tracks.csv", "report.json"] + (["recording.mcap"] if options.recording else [])
             + (list(DEMO_FIGURES.values()) if options.plots else []))
    check_outputs({"--scenario": sc.source, "--config": config_files(cfg_name),
                   "robot": settings.robot if settings.robot and settings.robot.endswith(".urdf") else None},
                  {"--out": [outdir / n for n in names]})
    outdir.mkdir(parents=True, exist_ok=True)
    if robot is None and (settings.robot or sc.robot) is not None:
        from .robot import load_robot

        robot = load_robot(settings.robot or sc.robot)
    return sc, settings, outdir, robot


def _simulate_demo(sc, robot, seed: int, progress: bool, frames: Optional[int]):
    """The simulated recording (at least 2 frames), stamped from a realistic date."""
    from .sim.simulate import simulate

    rec = simulate(sc, robot=robot, seed=seed, progress=progress, frames=frames)
    if rec.start_ns == 0:  # simulated: stamps from a realistic date, not 1 January 1970
        from .io.writer import SIM_EPOCH_NS

        rec = dataclasses.replace(rec, start_ns=SIM_EPOCH_NS)
    if len(rec) < 2:
        from .errors import ScenarioError

        raise ScenarioError(f"scenario {sc.name!r} ({sc.source}): needs at least 2 frames, got {len(rec)}; "
                            "lengthen its duration")
    return rec


def _score_demo(sc, settings, rec, tracker, out_h, seed: int):
    """The report's scores and analyses: (report, slot (T,O), ids (T,O), true gaps)."""
    from . import metrics

    tcfg, p = tracker.config, settings.params
    ev = metrics.evaluate(rec.truth, out_h.tracks, rec.stamps, settle=SETTLE_S)
    slot, ids, counted = _matched_ids(rec.truth, out_h.tracks)
    gaps = _object_gaps(rec, sc, tracker.robot)
    report = {
        "scenario": sc.name, "scenario_source": sc.source, "config": settings.source, "seed": int(seed),
        "frames": len(rec), "duration_s": float(rec.stamps[-1] - rec.stamps[0]) if len(rec) else 0.0,
        "assignment": tcfg.assignment, "gating": tcfg.gating, "split_merges": tcfg.split_merges,
        "volume_mode": tcfg.volume_mode,
        "metrics": {k: (_finite(v) if isinstance(v, float) else v) for k, v in ev.items() if k != "objects"},
        "objects": [{k: (_finite(v) if isinstance(v, float) else v) for k, v in o.items()} for o in ev["objects"]],
        "pendulum": pendulum_report(rec, sc, out_h, slot, ev),
        "phantoms": phantom_report(rec, out_h, slot),
        "near_robot": near_robot_report(rec, sc, tracker.robot, ids, counted, gaps=gaps),
        "clearance": clearance_report(out_h, slot, rec.truth.names),
        "speed_sweep": speed_sweep_report(rec, *_matched_ids(rec.truth, out_h.tracks, include_tentative=True)[1:],
                                          p, tcfg.gating),
        "volume_stability": volume_stability(rec.truth, out_h.clusters, float(np.asarray(p.association.f_V)),
                                             float(np.asarray(p.association.f_n))),
        "dropped": {k: int(np.sum(getattr(out_h.counts, k))) for k in
                    ("voxels_dropped", "clusters_dropped", "tracks_dropped", "outside_grid")},
    }
    return report, slot, ids, gaps


def _demo_plots(outdir: Path, sc, rec, out_h, scored, robot, p) -> dict:
    """The demo's figures and the distance-over-time plot (``scored``: slot, gaps, report)."""
    from . import plots as P

    slot, gaps, report = scored
    files = P.demo_figures(outdir, rec, out_h, slot, report, robot=robot, params=p)
    files["distance"] = P.distance_over_time(outdir / "distance.png", rec.stamps, out_h.tracks, slot,
                                             rec.truth.names, margin=float(np.asarray(p.perception.robot_margin)),
                                             true_gap=gaps, title=f"Distance to the robot (scenario {sc.name})")
    return files


def report_table(report: dict) -> str:
    """A short human-readable summary of a report."""
    m = report["metrics"]
    f = lambda v, d=3: "n/a" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = [f"jaxtrack demo: scenario {report['scenario']}, {report['frames']} frames, config {Path(report['config']).name}",
             f"  MOTA {f(m['mota'])}  MOTP {f(m['motp'], 4)} m  IDF1 {f(m['idf1'])}  ID switches {m['num_switches']}  "
             f"fragmentations {m['num_fragmentations']}  FP {m['num_false_positives']}  misses {m['num_misses']}",
             f"  {'object':<22}{'frames':>7}{'coverage':>10}{'switches':>9}{'vel RMSE m/s':>14}"]
    for o in report["objects"][:12]:
        lines.append(f"  {o['name'][:21]:<22}{o['frames']:>7}{f(o['coverage']):>10}{o['switches']:>9}{f(o['velocity_rmse']):>14}")
    if len(report["objects"]) > 12:
        lines.append(f"  ... {len(report['objects']) - 12} more objects in report.json")
    p = report.get("pendulum")
    if p:
        lines.append(f"  pendulum: {f(p['frequency_hz'], 4)} Hz (theory {f(p['theory_hz'], 4)} Hz, error "
                     f"{f(100 * p['rel_error_vs_theory'] if p['rel_error_vs_theory'] is not None else None, 2)} %), "
                     f"velocity RMSE after {SETTLE_S:g} s {f(p['velocity_rmse'])} m/s")
    s = report.get("speed_sweep")
    if s:
        lines.append(f"  entry tracked from 2nd frame: <= 0.95 x {s['d_th2_over_Ts']:.1f} m/s: "
                     f"{f(s['entry_fraction_at_or_below_0.95_limit'], 2)}, >= 1.05 x: {f(s['entry_fraction_at_or_above_1.05_limit'], 2)}; "
                     f"jump kept: <= 0.95 x {s['d_th1_over_Ts']:.1f} m/s: {f(s['jump_fraction_at_or_below_0.95_limit'], 2)}, "
                     f">= 1.05 x: {f(s['jump_fraction_at_or_above_1.05_limit'], 2)}")
    ph = report["phantoms"]
    lines.append(f"  phantom tracks on the robot: {ph['phantom_tracks']}; near robot never lost: "
                 f"{report['near_robot']['never_lost_near']}")
    t = report["timing"]
    lines.append(f"  time: wall {t['wall_s']:.1f} s, CPU {t['cpu_s']:.1f} s (simulate {t['simulate_s']:.1f} s, "
                 f"track {t['track_s']:.1f} s), peak RSS {t['peak_rss_mb']:.0f} MB")
    failed = [k for k, v in report["targets"].items() if not v["pass"]]
    lines.append("  targets: " + ("all met" if not failed else "missed: " + ", ".join(failed)))
    lines.append(f"  files in {Path(report['files']['report']).parent}/")
    return "\n".join(lines)


def main(args) -> int:
    """``jaxtrack demo`` (arguments parsed by ``jaxtrack.cli``)."""
    report = run_demo(out=args.out, scenario=args.scenario, config=args.config, seed=args.seed, progress=True,
                      options=DemoOptions(recording=not args.no_recording, plots=not args.no_plots))
    table = report_table(report)
    if args.json:
        print(table, file=sys.stderr)
        sys.stdout.write(json.dumps(report, indent=1) + "\n")
    else:
        print(table)
    return 0
