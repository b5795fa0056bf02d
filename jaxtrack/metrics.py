"""Tracking quality against ground truth: CLEAR MOT (MOTA, MOTP), IDF1, ID switches,
fragmentations, velocity RMSE, and the dominant frequency of a track.

Two paths compute the same CLEAR MOT / IDF1 counts:

* :func:`evaluate` — the reference, through py-motmetrics (``motmetrics.MOTAccumulator``,
  Hungarian matching per frame), with per-object summaries. Host side, a Python loop over
  frames: for reports (``jaxtrack demo``).
* :func:`clear_mot_jax` — jittable and vmappable over parameter settings (``jaxtrack
  tune``: hundreds of settings x ~900 frames), a ``lax.scan`` over frames; the host turns
  its counts into scores with :func:`mot_summary`.

Matching rule (both paths): a ground-truth object and a track hypothesis may be paired in a
frame when the Euclidean distance between the object's position and the track's position is
``<= threshold`` (default :data:`DEFAULT_THRESHOLD` = 0.1 m: well above the centroid noise of
a depth camera, well below the spacing of distinct objects). Per frame, as CLEAR MOT and
motmetrics do: (1) an object keeps the hypothesis it was last matched to (in any earlier
frame) when that hypothesis is present and within the threshold; (2) the remaining objects
and hypotheses are paired — motmetrics minimises the total distance (Hungarian),
``clear_mot_jax`` takes the nearest remaining pair first (greedy). The two agree whenever
the remaining pairs are unambiguous (objects further than ~2 thresholds apart, the normal
case); otherwise the number of matches can differ and the MOTA with it (tests bound the
difference). A match to a different hypothesis than the object's previous one is an ID
switch; unpaired objects are misses (FN), unpaired hypotheses false positives (FP).
``MOTA = 1 - (FN + IDSW + FP) / num_objects``, ``MOTP`` = mean distance (m) of the matches.
A fragmentation is a run of missed frames between two matched frames of an object.
IDF1 (motmetrics' definition): ``IDTP`` = the largest total, over one-to-one pairings of
object ids to track ids, of the frames in which the pair is within the threshold;
``IDF1 = 2 IDTP / (num_objects + num_predictions)``.

Who counts: a ground-truth object counts in a frame while it is ``present``, at least
``min_visible`` of its points are seen (``n_visible``; default 10, the default
``min_cluster_points`` — an object the tracker cannot see as a cluster is not a miss) and its
position is finite. A track counts as a hypothesis, by the field's convention (as MOT
benchmarks score online trackers), in the frames where it is confirmed and updated by a
measurement (``status == TRACK_CONFIRMED``). :class:`Counting` sets these rules:
``include_tentative=True`` also counts tentative
tracks (fewer than ``min_hits`` matches; the paper reports every registered cluster from its
first frame); ``include_coasting=True`` also counts confirmed tracks predicted without a
measurement this frame (``TRACK_COASTING``) at their predicted position.

Velocity RMSE (:func:`velocity_rmse`): over the frames where an object is matched, the
matched track has a valid velocity, and at least ``settle`` seconds have passed since the
object's first match: ``sqrt(mean ||v_track - v_true||^2)`` (3-D error norm), per object and
over all samples.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .dataset import GroundTruth
from .types import TRACK_COASTING, TRACK_CONFIRMED, TRACK_TENTATIVE, TrackTable

__all__ = [
    "DEFAULT_THRESHOLD",
    "DEFAULT_MIN_VISIBLE",
    "MOTCounts",
    "Counting",
    "VelocityInputs",
    "truth_mask",
    "hypothesis_mask",
    "velocity_error_sums",
    "velocity_rmse",
    "evaluate",
    "clear_mot_inputs",
    "clear_mot_jax",
    "MOT_TOTALS",
    "mot_totals",
    "mot_scores",
    "mot_summary",
    "dominant_frequency",
]

#: default Euclidean match threshold (m) between a ground-truth position and a track.
DEFAULT_THRESHOLD = 0.1
#: slack (s) on the settling-time comparison, so that float stamps k/45 s count as intended.
SETTLE_EPS = 1e-6
#: default minimum number of visible points for a ground-truth object to count.
DEFAULT_MIN_VISIBLE = 10


# --------------------------------------------------------------------------------------
# Who counts
# --------------------------------------------------------------------------------------


def truth_mask(truth: GroundTruth, use: str = "visible_centroid", min_visible: int = DEFAULT_MIN_VISIBLE):
    """-> (positions (T,O,3) float64, valid (T,O) bool) of the ground truth to score against.

    ``use``: ``"visible_centroid"`` (centroid of the seen surface: what a depth tracker
    measures) or ``"center"`` (the true centre).
    """
    if use not in ("visible_centroid", "center"):
        raise ValueError(f"use must be 'visible_centroid' or 'center', got {use!r}")
    pos = np.asarray(getattr(truth, use), np.float64)
    valid = (np.asarray(truth.present, bool) & (np.asarray(truth.n_visible) >= min_visible)
             & np.all(np.isfinite(pos), axis=-1))
    return pos, valid


@dataclasses.dataclass(frozen=True)
class Counting:
    """What counts as ground truth and as a hypothesis (see the module docstring).

    Attributes:
      use: ``"visible_centroid"`` or ``"center"`` (:func:`truth_mask`).
      include_tentative, include_coasting: tentative / coasting tracks are hypotheses too
        (:func:`hypothesis_mask`).
      min_visible: points an object must show to count (:func:`truth_mask`).
    """

    use: str = "visible_centroid"
    include_tentative: bool = False
    include_coasting: bool = False
    min_visible: int = DEFAULT_MIN_VISIBLE


def hypothesis_mask(tracks: TrackTable, include_tentative: bool = False, include_coasting: bool = False,
                    xp=np):
    """(T,M) or (M,) bool: which track slots count as hypotheses (see the module docstring).

    ``xp``: ``numpy`` (default) or ``jax.numpy`` (inside jitted scoring)."""
    status = xp.asarray(tracks.status)
    ok = (xp.asarray(tracks.id) >= 0) & (status == TRACK_CONFIRMED)
    if include_tentative:
        ok = ok | (status == TRACK_TENTATIVE)
    if include_coasting:
        ok = ok | (status == TRACK_COASTING)
    return ok & (xp.asarray(tracks.id) >= 0)


# --------------------------------------------------------------------------------------
# Velocity RMSE (both paths)
# --------------------------------------------------------------------------------------


def velocity_error_sums(
    stamps: Float[Array, "T"],
    matched: Bool[Array, "T O"],
    est_velocity: Float[Array, "T O 3"],
    est_valid: Bool[Array, "T O"],
    true_velocity: Float[Array, "T O 3"],
    settle: float = 1.0,
) -> tuple[Float[Array, "O"], Int[Array, "O"]]:
    """Per object: sum of ``||v_est - v_true||^2`` and number of samples, over frames where
    the object is matched, the estimate valid, the truth finite, and ``stamp - stamp of the
    object's first match >= settle``. jnp ops only: jittable, vmappable, also fine on numpy.
    """
    stamps = jnp.asarray(stamps)
    matched = jnp.asarray(matched, bool)
    first = jnp.argmax(matched, axis=0)  # (O,) first matched frame (0 if never: masked below)
    t_first = stamps[first]
    settled = (stamps[:, None] - t_first[None, :]) >= settle - SETTLE_EPS
    tv = jnp.asarray(true_velocity)
    ev = jnp.asarray(est_velocity)
    ok = matched & jnp.asarray(est_valid, bool) & settled & jnp.all(jnp.isfinite(tv), axis=-1) & jnp.all(
        jnp.isfinite(ev), axis=-1)
    err = jnp.sum(jnp.square(jnp.where(ok[..., None], ev - tv, 0.0)), axis=-1)
    return jnp.sum(err, axis=0), jnp.sum(ok, axis=0).astype(jnp.int32)


def velocity_rmse(sq_sum, count) -> dict:
    """From :func:`velocity_error_sums`' (…,O) outputs -> ``{"per_object" (…,O), "overall" (…),
    "samples" (…,O)}`` as numpy (NaN where there is no sample)."""
    sq = np.asarray(sq_sum, np.float64)
    n = np.asarray(count, np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        per = np.where(n > 0, np.sqrt(sq / np.maximum(n, 1)), np.nan)
        tot_n = n.sum(axis=-1)
        overall = np.where(tot_n > 0, np.sqrt(sq.sum(axis=-1) / np.maximum(tot_n, 1)), np.nan)
    return {"per_object": per, "overall": overall, "samples": n}


# --------------------------------------------------------------------------------------
# py-motmetrics path
# --------------------------------------------------------------------------------------


def _distances(gt, hyp, threshold):
    d = np.linalg.norm(np.asarray(gt, np.float64)[:, None, :] - np.asarray(hyp, np.float64)[None, :, :], axis=-1)
    return np.where(d <= threshold, d, np.nan)


def evaluate(truth: GroundTruth, tracks: TrackTable, stamps, threshold: float = DEFAULT_THRESHOLD,
             settle: float = 1.0, counting: Counting = Counting()) -> dict:
    """Score a tracked recording with py-motmetrics.

    Args:
      truth: ``GroundTruth`` with O objects over T frames.
      tracks: ``TrackTable`` stacked per frame (numpy or jax, leading T axis: id (T,M), ...).
      stamps: (T,) seconds.
      threshold: match distance (m); settle: seconds after an object's first match before
        its velocity error counts.
      counting: :class:`Counting` (``use``, ``include_tentative``, ``include_coasting``,
        ``min_visible``): what counts as ground truth and as a hypothesis, e.g.
        ``evaluate(truth, tracks, stamps, counting=Counting(include_tentative=True))``.

    Returns:
      dict with ``mota, motp, idf1, idp, idr, num_switches, num_fragmentations,
      num_false_positives, num_misses, num_matches, num_objects, num_predictions,
      mostly_tracked, mostly_lost, velocity_rmse`` (overall, m/s), and ``objects``: one dict
      per ground-truth object (``id, name, frames, matched, coverage, switches,
      fragmentations, motp, velocity_rmse, velocity_samples, first_match_time, track_ids``).
    """
    stamps = np.asarray(stamps, np.float64)
    gt_pos, gt_valid = truth_mask(truth, counting.use, counting.min_visible)
    hyp_ok = hypothesis_mask(tracks, counting.include_tentative, counting.include_coasting)
    tid = np.asarray(tracks.id)
    T = gt_valid.shape[0]
    if tid.shape[0] != T or stamps.shape[0] != T:
        raise ValueError(f"truth has {T} frames, tracks {tid.shape[0]}, stamps {stamps.shape[0]}: they must agree")
    oids = np.asarray(truth.ids)
    acc = _accumulate(oids, gt_pos, gt_valid, tid, np.asarray(tracks.position, np.float64), hyp_ok, threshold)
    out = _mm_summary(acc)
    ev = acc.mot_events.reset_index()
    matched, slot, dist = _matched_pairs(ev, oids, tid, hyp_ok)
    est_v = np.take_along_axis(np.asarray(tracks.velocity, np.float64), slot[..., None], axis=1)
    est_ok = np.take_along_axis(np.asarray(tracks.velocity_valid, bool), slot, axis=1)
    sq, n = velocity_error_sums(stamps, matched, est_v, est_ok, np.asarray(truth.velocity, np.float64), settle)
    vel = velocity_rmse(sq, n)
    out["velocity_rmse"] = float(vel["overall"])
    out["objects"] = [_object_report(truth, i, ev, gt_valid, matched, dist, vel, stamps) for i in range(len(oids))]
    out["threshold"] = float(threshold)
    out["settle"] = float(settle)
    return out


def _accumulate(oids, gt_pos, gt_valid, tid, tpos, hyp_ok, threshold):
    """A py-motmetrics accumulator fed frame by frame with the counted objects and hypotheses."""
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    for t in range(gt_valid.shape[0]):
        o_sel = np.flatnonzero(gt_valid[t])
        h_sel = np.flatnonzero(hyp_ok[t])
        acc.update(oids[o_sel], tid[t, h_sel], _distances(gt_pos[t, o_sel], tpos[t, h_sel], threshold))
    return acc


def _mm_summary(acc) -> dict:
    """py-motmetrics' overall scores of ``acc`` (counts as ints)."""
    import motmetrics as mm

    names = ["mota", "motp", "idf1", "idp", "idr", "num_switches", "num_fragmentations", "num_false_positives",
             "num_misses", "num_matches", "num_objects", "num_predictions", "mostly_tracked", "mostly_lost"]
    summary = mm.metrics.create().compute(acc, metrics=names, name="all")
    out = {k: float(summary[k].iloc[0]) for k in names}
    for k in names[5:]:
        out[k] = int(out[k])
    return out


def _matched_pairs(ev, oids, tid, hyp_ok):
    """Matched (object, hypothesis) per frame from the MATCH / SWITCH events ``ev``:
    (matched (T,O) bool, slot (T,O) the matched track slot, dist (T,O) its distance)."""
    T, O = tid.shape[0], len(oids)
    pairs = ev[ev.Type.isin(["MATCH", "SWITCH"])]
    row_of = {o: i for i, o in enumerate(oids.tolist())}
    matched = np.zeros((T, O), bool)
    slot = np.zeros((T, O), np.int64)
    dist = np.zeros((T, O))
    for f, o, h, d in zip(pairs.FrameId.to_numpy(), pairs.OId.to_numpy(), pairs.HId.to_numpy(), pairs.D.to_numpy()):
        i = row_of[o]
        matched[f, i] = True
        slot[f, i] = int(np.flatnonzero((tid[f] == h) & hyp_ok[f])[0])
        dist[f, i] = d
    return matched, slot, dist


def _fragmentations(counted, matched) -> int:
    """Runs of misses between two matches over the frames where the object counts."""
    states = [matched[t] for t in range(len(counted)) if counted[t]]
    frag, seen = 0, False
    for j, s in enumerate(states):
        if s and seen and not states[j - 1]:
            frag += 1
        seen |= s
    return frag


def _object_report(truth, i, ev, gt_valid, matched, dist, vel, stamps) -> dict:
    """The per-object dict of :func:`evaluate` for the object of row ``i``: its events
    ``ev``, the (T,O) counted / matched / distance arrays and the velocity errors ``vel``."""
    o = np.asarray(truth.ids).tolist()[i]
    counted, matched, dist = gt_valid[:, i], matched[:, i], dist[:, i]
    e = ev[ev.OId == o]
    frames = int(counted.sum())
    m = int(matched.sum())
    first = np.flatnonzero(matched)
    return dict(
        id=int(o), name=str(truth.names[i]) if len(truth.names) > i else str(o), frames=frames, matched=m,
        coverage=m / frames if frames else float("nan"), switches=int((e.Type == "SWITCH").sum()),
        fragmentations=_fragmentations(counted, matched), motp=float(dist.sum() / m) if m else float("nan"),
        velocity_rmse=float(vel["per_object"][i]), velocity_samples=int(vel["samples"][i]),
        first_match_time=float(stamps[first[0]]) if len(first) else float("nan"),
        track_ids=sorted({int(h) for h in e[e.Type.isin(["MATCH", "SWITCH"])].HId.to_numpy()}),
    )


# --------------------------------------------------------------------------------------
# Fast jittable path
# --------------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class MOTCounts:
    """CLEAR MOT / IDF1 counts of one run (add leading axes under vmap).

    Totals (int32 scalars): num_objects (ground-truth detections), num_predictions
    (hypotheses), num_matches (matched pairs that are not switches), num_switches,
    num_misses, num_false_positives, num_fragmentations, id_overflow (hypotheses whose id
    is >= id_capacity: the co-occurrence then merges ids, IDF1 is an upper bound);
    dist_sum (float32, m). Per object (O,): obj_frames, obj_matched, obj_switches,
    obj_fragmentations, obj_dist_sum, vel_sq_sum, vel_count. cooc (O, id_capacity): frames
    in which object o and the track with id % id_capacity == h were within the threshold.
    matched_slot (T, O): the matched track slot per frame, -1 if none.
    """

    num_objects: Array
    num_predictions: Array
    num_matches: Array
    num_switches: Array
    num_misses: Array
    num_false_positives: Array
    num_fragmentations: Array
    id_overflow: Array
    dist_sum: Array
    obj_frames: Array
    obj_matched: Array
    obj_switches: Array
    obj_fragmentations: Array
    obj_dist_sum: Array
    vel_sq_sum: Array
    vel_count: Array
    cooc: Array
    matched_slot: Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class VelocityInputs:
    """The velocity inputs of :func:`clear_mot_jax` (a pytree; every field may be traced).

    stamps (T,) seconds; gt_vel (T,O,3) true velocities; trk_vel (T,M,3) track velocities,
    trk_vel_valid (T,M) where they are estimated; settle: seconds after an object's first
    match before its velocity error counts."""

    stamps: Array
    gt_vel: Array
    trk_vel: Array
    trk_vel_valid: Array
    settle: Array | float = 1.0


def clear_mot_inputs(truth: GroundTruth, tracks: TrackTable, counting: Counting = Counting(),
                     stamps=None, settle: float = 1.0) -> dict:
    """The arguments :func:`clear_mot_jax` takes, with the same counting rules as
    :func:`evaluate` (float32 / int32 / bool numpy; ``tracks`` may carry extra leading batch
    axes before T): ``gt_pos, gt_valid, trk_pos, trk_id, trk_valid`` and ``velocity``
    (:class:`VelocityInputs` when ``stamps`` is given, else None: no velocity sums)."""
    gt_pos, gt_valid = truth_mask(truth, counting.use, counting.min_visible)
    velocity = None
    if stamps is not None:
        velocity = VelocityInputs(stamps=np.asarray(stamps), gt_vel=np.asarray(truth.velocity, np.float32),
                                  trk_vel=np.asarray(tracks.velocity, np.float32),
                                  trk_vel_valid=np.asarray(tracks.velocity_valid, bool), settle=settle)
    return dict(
        gt_pos=np.nan_to_num(gt_pos).astype(np.float32), gt_valid=gt_valid,
        trk_pos=np.asarray(tracks.position, np.float32), trk_id=np.asarray(tracks.id, np.int32),
        trk_valid=hypothesis_mask(tracks, counting.include_tentative, counting.include_coasting),
        velocity=velocity,
    )


def _greedy_pairs(dist, avail):
    """Nearest remaining pair first: (O,M) distances and availability -> (O,) slot or -1."""
    O, M = dist.shape

    def body(_, carry):
        avail, slot = carry
        d = jnp.where(avail, dist, jnp.inf)
        flat = jnp.argmin(d)
        o, m = flat // M, flat % M
        ok = jnp.isfinite(d[o, m])
        slot = jnp.where(ok, slot.at[o].set(m.astype(jnp.int32)), slot)
        avail = jnp.where(ok, avail & (jnp.arange(O)[:, None] != o) & (jnp.arange(M)[None, :] != m), avail)
        return avail, slot

    _, slot = jax.lax.fori_loop(0, min(O, M), body, (avail, jnp.full((O,), -1, jnp.int32)))
    return slot


@jax.named_scope("clear_mot")
def clear_mot_jax(
    gt_pos: Float[Array, "T O 3"],
    gt_valid: Bool[Array, "T O"],
    trk_pos: Float[Array, "T M 3"],
    trk_id: Int[Array, "T M"],
    trk_valid: Bool[Array, "T M"],
    threshold=DEFAULT_THRESHOLD,
    *,
    id_capacity: int = 256,
    velocity: Optional[VelocityInputs] = None,
) -> MOTCounts:
    """CLEAR MOT and IDF1 counts in one ``lax.scan`` over frames (jit/vmap friendly).

    ``id_capacity`` is static (the co-occurrence matrix's width: set it above the largest
    track id of the run; ids are taken modulo it and ``id_overflow`` counts the excess).
    ``threshold`` and ``velocity`` (:class:`VelocityInputs`, settle included) may be traced.
    The velocity sums are filled when ``velocity`` is given (zeros otherwise).
    Returns :class:`MOTCounts`; :func:`mot_summary` turns it into scores.
    """
    gt_pos = jnp.asarray(gt_pos, jnp.float32)
    xs = (gt_pos, jnp.asarray(gt_valid, bool), jnp.asarray(trk_pos, jnp.float32), jnp.asarray(trk_id, jnp.int32),
          jnp.asarray(trk_valid, bool))
    O = gt_pos.shape[1]
    step = functools.partial(_frame_counts, jnp.asarray(threshold, jnp.float32), int(id_capacity))
    init = (jnp.full((O,), -1, jnp.int32), jnp.zeros((O,), bool), jnp.zeros((O,), bool))
    _, per = jax.lax.scan(step, init, xs)
    vsq, vn = _velocity_sums(per["slot"], velocity, O)
    return _totals(per, vsq, vn)


def _frame_counts(thr, H: int, carry, xs):
    """One frame of :func:`clear_mot_jax`: match objects to hypotheses (an object keeps the
    hypothesis it was last matched to, then nearest remaining pairs) and count.
    carry: (last matched id (O,), ever matched (O,), missed since a match (O,))."""
    last_hyp, ever, pending = carry
    gp, gv, tp, tid, tv = xs
    rows = jnp.arange(gp.shape[0])
    dist = jnp.linalg.norm(gp[:, None, :] - tp[None, :, :], axis=-1)  # (O,M)
    ok = gv[:, None] & tv[None, :] & (dist <= thr)
    # 1. objects keep the hypothesis they were last matched to (first claimer wins)
    claim = ok & (last_hyp[:, None] >= 0) & (tid[None, :] == last_hyp[:, None])
    claim &= jnp.argmax(claim, axis=0)[None, :] == rows[:, None]
    keep_slot = jnp.where(claim.any(axis=1), jnp.argmax(claim, axis=1), -1).astype(jnp.int32)
    row_taken = keep_slot >= 0
    col_taken = claim.any(axis=0)
    # 2. nearest remaining pairs
    new_slot = _greedy_pairs(dist, ok & ~row_taken[:, None] & ~col_taken[None, :])
    slot = jnp.where(row_taken, keep_slot, new_slot)
    matched = slot >= 0
    sid = tid[jnp.maximum(slot, 0)]
    switch = matched & ~row_taken & (last_hyp >= 0) & (last_hyp != sid)
    d_m = jnp.where(matched, dist[rows, jnp.maximum(slot, 0)], 0.0)
    frag = matched & pending
    pending = jnp.where(gv, ~matched & (ever | matched), pending)
    ever = ever | matched
    last_hyp = jnp.where(matched, sid, last_hyp)
    cooc = jnp.zeros((gp.shape[0], H), jnp.int32).at[:, jnp.mod(tid, H)].add(ok.astype(jnp.int32))
    n_match = matched.sum()
    out = dict(
        objects=gv.sum(), predictions=tv.sum(), matched=n_match, switches=switch.sum(),
        misses=gv.sum() - n_match, fps=tv.sum() - n_match, frag=frag.sum(),
        overflow=(tv & (tid >= H)).sum(), dist=d_m.sum(), obj_frames=gv, obj_matched=matched,
        obj_switch=switch, obj_frag=frag, obj_dist=d_m, cooc=cooc, slot=slot,
    )
    return (last_hyp, ever, pending), out


def _velocity_sums(slot, velocity: Optional[VelocityInputs], O: int):
    """Per-object squared velocity errors and sample counts (O,) of the matched slots
    (T,O); zeros without ``velocity``."""
    if velocity is None:
        return jnp.zeros((O,), jnp.float32), jnp.zeros((O,), jnp.int32)
    s = jnp.maximum(slot, 0)
    ev = jnp.take_along_axis(jnp.asarray(velocity.trk_vel, jnp.float32), s[..., None], axis=1)
    eok = jnp.take_along_axis(jnp.asarray(velocity.trk_vel_valid, bool), s, axis=1)
    return velocity_error_sums(velocity.stamps, slot >= 0, ev, eok, jnp.asarray(velocity.gt_vel, jnp.float32),
                               velocity.settle)


def _totals(per: dict, vsq, vn) -> MOTCounts:
    """The per-frame counts ``per`` of the scan summed over frames into :class:`MOTCounts`."""
    i32 = lambda a: jnp.sum(a, axis=0).astype(jnp.int32)  # noqa: E731
    sw = i32(per["switches"])
    return MOTCounts(
        num_objects=i32(per["objects"]), num_predictions=i32(per["predictions"]),
        num_matches=i32(per["matched"]) - sw, num_switches=sw, num_misses=i32(per["misses"]),
        num_false_positives=i32(per["fps"]), num_fragmentations=i32(per["frag"]),
        id_overflow=i32(per["overflow"]), dist_sum=jnp.sum(per["dist"]),
        obj_frames=i32(per["obj_frames"]), obj_matched=i32(per["obj_matched"]),
        obj_switches=i32(per["obj_switch"]), obj_fragmentations=i32(per["obj_frag"]),
        obj_dist_sum=jnp.sum(per["obj_dist"], axis=0), vel_sq_sum=vsq, vel_count=vn,
        cooc=i32(per["cooc"]), matched_slot=per["slot"],
    )


def _idtp(cooc: np.ndarray) -> float:
    from scipy.optimize import linear_sum_assignment

    if cooc.size == 0:
        return 0.0
    r, c = linear_sum_assignment(cooc, maximize=True)
    return float(cooc[r, c].sum())


#: the additive totals of :class:`MOTCounts` that every score is computed from. Totals of
#: several recordings add up (each recording's identities are its own, so IDTP adds too):
#: sum them over a recordings axis and :func:`mot_scores` gives the pooled scores.
MOT_TOTALS = ("num_objects", "num_predictions", "num_matches", "num_switches", "num_misses", "num_false_positives",
              "num_fragmentations", "id_overflow", "dist_sum", "idtp", "vel_sq_sum", "vel_count")


def mot_totals(counts: MOTCounts) -> dict:
    """Host side: :class:`MOTCounts` (leading batch shape ``B...``) -> dict of numpy arrays
    ``B...``, one per :data:`MOT_TOTALS`: the counts, ``dist_sum``, ``idtp`` (the best
    one-to-one pairing of the co-occurrence, Hungarian) and the velocity error sums over
    objects (``vel_sq_sum`` float64, ``vel_count``)."""
    c = jax.tree_util.tree_map(np.asarray, counts)
    batch = c.num_objects.shape
    cooc = c.cooc.reshape((-1,) + c.cooc.shape[-2:]).astype(np.float64)
    out = {k: getattr(c, k) for k in MOT_TOTALS[:8]}
    out["dist_sum"] = np.asarray(c.dist_sum, np.float64)
    out["idtp"] = np.array([_idtp(m) for m in cooc]).reshape(batch)
    out["vel_sq_sum"] = np.asarray(c.vel_sq_sum, np.float64).sum(axis=-1)
    out["vel_count"] = np.asarray(c.vel_count, np.int64).sum(axis=-1)
    return out


def mot_scores(totals: dict) -> dict:
    """:func:`mot_totals` (or their sums over recordings) -> dict of numpy arrays: mota,
    motp (NaN without a match), idf1, idp, idr, idtp, velocity_rmse (NaN without a sample)
    and the integer counts."""
    n_obj = np.asarray(totals["num_objects"], np.float64)
    n_pred = np.asarray(totals["num_predictions"], np.float64)
    det = np.asarray(totals["num_matches"], np.float64) + totals["num_switches"]
    idtp = np.asarray(totals["idtp"], np.float64)
    n_vel = np.asarray(totals["vel_count"])
    with np.errstate(invalid="ignore", divide="ignore"):
        out = dict(
            mota=1.0 - (totals["num_misses"] + totals["num_switches"] + totals["num_false_positives"]) / n_obj,
            motp=np.where(det > 0, totals["dist_sum"] / np.maximum(det, 1), np.nan),
            idf1=2 * idtp / (n_obj + n_pred), idp=idtp / n_pred, idr=idtp / n_obj, idtp=idtp,
            velocity_rmse=np.where(n_vel > 0, np.sqrt(totals["vel_sq_sum"] / np.maximum(n_vel, 1)), np.nan))
    for k in ("num_switches", "num_fragmentations", "num_false_positives", "num_misses", "num_matches",
              "num_objects", "num_predictions", "id_overflow"):
        out[k] = totals[k]
    return out


def mot_summary(counts: MOTCounts) -> dict:
    """Host side: :class:`MOTCounts` (any leading batch shape ``B...``) -> dict of numpy
    arrays of shape ``B...``: mota, motp, idf1, idp, idr, num_switches,
    num_fragmentations, num_false_positives, num_misses, num_matches, num_objects,
    num_predictions, id_overflow, velocity_rmse (overall), and per object (``B..., O``)
    velocity_rmse_per_object. ``mot_scores(mot_totals(counts))`` plus the per-object
    velocity errors."""
    out = mot_scores(mot_totals(counts))
    out["velocity_rmse_per_object"] = velocity_rmse(counts.vel_sq_sum, counts.vel_count)["per_object"]
    return out


# --------------------------------------------------------------------------------------
# Dominant frequency
# --------------------------------------------------------------------------------------


def _sinusoid_residual(f, t, x):
    A = np.stack([np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t), np.ones_like(t), t - t.mean()], axis=1)
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    r = x - A @ coef
    return float(r @ r)


def dominant_frequency(t, x, fmin: Optional[float] = None, fmax: Optional[float] = None) -> float:
    """Dominant frequency (Hz) of a signal ``x`` (T,) or (T,D) sampled at times ``t`` (T,).

    Non-finite samples are dropped; a (T,D) signal is projected onto its first principal
    axis (a pendulum's main swing direction). Coarse peak: the Hann-windowed, 16x
    zero-padded FFT of the signal resampled uniformly at the median sample spacing (DC and
    frequencies below ``fmin``, default one cycle per duration, are ignored), refined by
    parabolic interpolation of the log magnitude; then the least-squares sinusoid fit
    ``a cos 2πft + b sin 2πft + c + d t`` is minimised over ``f`` within one plain FFT bin
    (``1 / duration``) of the coarse peak. Accuracy on a clean 20 s sinusoid: ~1e-5
    relative, where the plain FFT's bin is 0.05 Hz (10 % of 0.5 Hz).
    """
    from scipy.optimize import minimize_scalar

    t = np.asarray(t, np.float64).reshape(-1)
    x = np.asarray(x, np.float64)
    if x.ndim == 0 or x.shape[0] != t.shape[0]:
        raise ValueError(f"t has {t.shape[0]} samples, x has {x.shape[0] if x.ndim else 0}")
    x = x.reshape(len(t), -1)
    ok = np.isfinite(t) & np.all(np.isfinite(x), axis=1)
    t, x = t[ok], x[ok]
    if len(t) < 8:
        raise ValueError(f"dominant_frequency needs at least 8 finite samples, got {len(t)}")
    order = np.argsort(t)
    t, x = t[order], x[order]
    x = x - x.mean(axis=0)
    if x.shape[1] > 1:
        _, _, vt = np.linalg.svd(x, full_matrices=False)
        x = x @ vt[0]
    else:
        x = x[:, 0]
    duration = t[-1] - t[0]
    dt = float(np.median(np.diff(t)))
    if not duration > 0 or not dt > 0:
        raise ValueError("dominant_frequency needs increasing time stamps")
    n = int(round(duration / dt)) + 1
    tu = t[0] + dt * np.arange(n)
    xu = np.interp(tu, t, x)
    xu = (xu - xu.mean()) * np.hanning(n)
    nfft = 16 * int(2 ** np.ceil(np.log2(n)))
    spec = np.abs(np.fft.rfft(xu, nfft))
    freqs = np.fft.rfftfreq(nfft, dt)
    lo = 1.0 / duration if fmin is None else fmin
    hi = freqs[-1] if fmax is None else fmax
    band = (freqs >= lo) & (freqs <= hi)
    if not band.any():
        raise ValueError(f"no FFT bin between fmin={lo} and fmax={hi} Hz")
    k = int(np.flatnonzero(band)[np.argmax(spec[band])])
    f0 = freqs[k]
    if 0 < k < len(spec) - 1:
        a, b, c = np.log(spec[k - 1:k + 2] + 1e-300)
        denom = a - 2 * b + c
        if denom < 0:
            f0 = freqs[k] + 0.5 * (a - c) / denom * (freqs[1] - freqs[0])
    width = 1.0 / duration
    res = minimize_scalar(_sinusoid_residual, bounds=(max(f0 - width, 1e-9), f0 + width), args=(t, x),
                          method="bounded", options={"xatol": 1e-9 * max(f0, 1.0)})
    return float(res.x)
