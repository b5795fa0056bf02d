"""jaxtrack.metrics: the jittable CLEAR MOT / IDF1 against py-motmetrics, evaluate() on
scripted tracks, velocity RMSE, dominant frequency."""

import jax
import jax.numpy as jnp
import motmetrics as mm
import numpy as np
import pytest

from jaxtrack.dataset import GroundTruth
from jaxtrack.metrics import (
    DEFAULT_THRESHOLD,
    Counting,
    _distances,
    clear_mot_inputs,
    clear_mot_jax,
    dominant_frequency,
    evaluate,
    mot_summary,
    velocity_error_sums,
    velocity_rmse,
)
from jaxtrack.types import TRACK_CONFIRMED, TRACK_TENTATIVE, TrackTable

COUNT_KEYS = ("num_switches", "num_fragmentations", "num_false_positives", "num_misses", "num_matches",
              "num_objects", "num_predictions")
SCORE_TOL = 1e-6        # MOTA / IDF1 / MOTP agreement where greedy == Hungarian (float32 distances)
GREEDY_MOTA_TOL = 0.05  # MOTA gap allowed on the scripted ambiguous sequence (greedy vs Hungarian)
FREQ_REL_TOL = 1e-3     # dominant_frequency: 0.1 % (the paper's target is 1 %)
VEL_TOL = 1e-6

CLEAR = jax.jit(clear_mot_jax, static_argnames="id_capacity")


def motmetrics_counts(gt, gv, tp, tid, tv, thr=DEFAULT_THRESHOLD):
    """The oracle: py-motmetrics on the same per-frame sets."""
    acc = mm.MOTAccumulator(auto_id=True)
    for t in range(gt.shape[0]):
        o = np.flatnonzero(gv[t])
        h = np.flatnonzero(tv[t])
        acc.update(o, tid[t, h], _distances(gt[t, o], tp[t, h], thr))
    names = ["mota", "motp", "idf1"] + list(COUNT_KEYS)
    s = mm.metrics.create().compute(acc, metrics=names)
    return {k: float(s[k].iloc[0]) for k in names}


def assert_same(ours, ref, keys=COUNT_KEYS, tol=SCORE_TOL):
    for k in keys:
        assert int(ours[k]) == int(ref[k]), (k, int(ours[k]), int(ref[k]))
    for k in ("mota", "motp", "idf1"):
        assert abs(float(ours[k]) - ref[k]) <= tol, (k, float(ours[k]), ref[k])


def separated_case(seed, T=120, O=4, M=7):
    """Objects on a 0.5 m lattice moving together (never within 2 thresholds of each other),
    tracks within 0.09 m (uniform) or clutter far away: each hypothesis is near at most one
    object, so greedy and Hungarian pair identically. Random drops, id changes, gaps."""
    rng = np.random.default_rng(seed)
    base = np.stack([np.array([0.5 * i, 0.5 * (i % 2), 1.0]) for i in range(O)])
    drift = np.cumsum(rng.normal(0, 0.01, (T, 1, 3)), axis=0)
    gt = base[None] + drift
    gv = rng.random((T, O)) < 0.9
    tp = np.zeros((T, M, 3))
    tid = np.full((T, M), -1)
    tv = np.zeros((T, M), bool)
    ids, nid = list(range(O)), O
    for t in range(T):
        for o in range(O):
            if rng.random() < 0.03:
                ids[o], nid = nid, nid + 1
            if rng.random() < 0.85:
                noise = rng.uniform(-1, 1, 3) * (0.095 if rng.random() < 0.9 else 0.3) / np.sqrt(3)
                tp[t, o], tid[t, o], tv[t, o] = gt[t, o] + noise, ids[o], True
        for j in range(O, M):
            if rng.random() < 0.25:
                tp[t, j] = gt[t, 0] + np.array([0.25, -3.0, 0.0]) + rng.normal(0, 0.01, 3)
                tid[t, j], tv[t, j] = 500 + j + 10 * (t // 40), True
    return gt.astype(np.float32), gv, tp.astype(np.float32), tid.astype(np.int32), tv


@pytest.mark.parametrize("seed", range(4))
def test_clear_mot_matches_motmetrics_random(seed):
    case = separated_case(seed)
    ref = motmetrics_counts(*case)
    ours = mot_summary(CLEAR(*case, id_capacity=1024))
    assert_same(ours, ref)
    assert ours["id_overflow"] == 0


def _one_object(T=100):
    gt = np.zeros((T, 1, 3), np.float32)
    gt[:, 0, 0] = np.linspace(0, 1, T)
    return gt, np.ones((T, 1), bool)


def _tracks_following(gt, ids, M=3, offset=0.02):
    T = gt.shape[0]
    tp = np.zeros((T, M, 3), np.float32)
    tid = np.full((T, M), -1, np.int32)
    tv = np.zeros((T, M), bool)
    for t in range(T):
        if ids[t] >= 0:
            tp[t, 0] = gt[t, 0] + offset
            tid[t, 0], tv[t, 0] = ids[t], True
    return tp, tid, tv


def test_scripted_id_switch_fragmentation_false_track():
    gt, gv = _one_object(100)
    ids = np.zeros(100, int)
    ids[50:] = 7                 # one ID switch at frame 50
    ids[20:30] = -1              # a 10-frame gap: 10 misses, 1 fragmentation
    tp, tid, tv = _tracks_following(gt, ids)
    tp[60:80, 1] = gt[60:80, 0] + np.array([0.0, 1.0, 0.0])   # a false track, 20 frames
    tid[60:80, 1], tv[60:80, 1] = 3, True
    case = (gt, gv, tp, tid, tv)
    ref = motmetrics_counts(*case)
    ours = mot_summary(CLEAR(*case, id_capacity=16))
    assert_same(ours, ref)
    assert (int(ours["num_switches"]), int(ours["num_fragmentations"])) == (1, 1)
    assert (int(ours["num_misses"]), int(ours["num_false_positives"])) == (10, 20)
    assert abs(float(ours["mota"]) - (1 - (10 + 1 + 20) / 100)) < SCORE_TOL
    assert abs(float(ours["motp"]) - 0.02 * np.sqrt(3)) < 1e-5


def test_scripted_crossing_objects_swap():
    """Two objects cross; the tracker swaps their ids at the crossing: 2 switches."""
    T = 60
    s = np.linspace(-1, 1, T)
    gt = np.zeros((T, 2, 3), np.float32)
    gt[:, 0, 0], gt[:, 1, 0] = s, -s
    gt[:, 1, 1] = 0.3                       # 0.3 m apart in y: unambiguous
    gv = np.ones((T, 2), bool)
    tp = gt + np.float32(0.01)
    tid = np.tile(np.array([[0, 1]], np.int32), (T, 1))
    tid[T // 2:] = [1, 0]                   # at the crossing the ids swap between the objects
    tv = np.ones((T, 2), bool)
    case = (gt, gv, tp, tid, tv)
    ref = motmetrics_counts(*case)
    ours = mot_summary(CLEAR(*case, id_capacity=8))
    assert_same(ours, ref)
    assert int(ours["num_switches"]) == 2
    # IDF1: each object keeps one id for half the run
    assert abs(float(ours["idf1"]) - 0.5) < SCORE_TOL


def test_ambiguous_frames_greedy_vs_hungarian_within_tolerance():
    """Objects 0.15 m apart, hypotheses placed so nearest-first pairs one and Hungarian two."""
    T = 40
    gt = np.zeros((T, 2, 3), np.float32)
    gt[:, 1, 0] = 0.15
    gv = np.ones((T, 2), bool)
    tp = np.zeros((T, 2, 3), np.float32)
    tid = np.tile(np.array([[0, 1]], np.int32), (T, 1))
    tv = np.ones((T, 2), bool)
    tp[:, 0] = gt[:, 0] + [0.01, 0, 0]
    tp[:, 1] = gt[:, 1] + [0.01, 0, 0]
    amb = [5, 17, 30]  # frames with new track ids in the ambiguous layout
    for t in amb:
        tid[t] = [100 + t, 200 + t]
        tp[t, 0] = [0.08, 0, 0]   # A-h0 0.08, B-h0 0.07 (nearest), B-h1 0.08, A-h1 0.23
        tp[t, 1] = [0.23, 0, 0]
    case = (gt, gv, tp, tid, tv)
    ref = motmetrics_counts(*case)
    ours = mot_summary(CLEAR(*case, id_capacity=512))
    assert int(ours["num_objects"]) == int(ref["num_objects"])
    assert int(ours["num_matches"] + ours["num_switches"]) < int(ref["num_matches"] + ref["num_switches"])
    assert abs(float(ours["mota"]) - ref["mota"]) <= GREEDY_MOTA_TOL


def test_vmap_over_batch_equals_separate_runs():
    cases = [separated_case(10 + i, T=60) for i in range(3)]
    stacked = [np.stack(x) for x in zip(*cases)]
    batched = jax.jit(jax.vmap(lambda *a: clear_mot_jax(*a, id_capacity=512)))(*stacked)
    summ = mot_summary(batched)
    assert summ["mota"].shape == (3,)
    for i, c in enumerate(cases):
        one = mot_summary(CLEAR(*c, id_capacity=512))
        for k in ("mota", "idf1", "motp") + COUNT_KEYS:
            np.testing.assert_allclose(summ[k][i], one[k], rtol=1e-6)
    # traced threshold: vmap over thresholds too
    thr = jnp.array([0.05, 0.1, 0.2])
    c = cases[0]
    by_thr = mot_summary(jax.jit(jax.vmap(lambda th: clear_mot_jax(*c, th, id_capacity=512)))(thr))
    for i, th in enumerate(np.asarray(thr)):
        ref = motmetrics_counts(*c, thr=float(th))
        assert int(by_thr["num_misses"][i]) == int(ref["num_misses"])


def test_id_overflow_counted():
    case = separated_case(3, T=40)
    c = CLEAR(*case, id_capacity=4)
    assert int(c.id_overflow) > 0


# ------------------------------------------------------------------ evaluate()

def _scripted_recording(T=90, dt=1 / 45):
    """Two objects at constant velocity; track 0 follows object 0 throughout with a 0.1 m/s
    velocity error once its velocity is valid; object 1 is tracked from frame 30 by a
    tentative-then-confirmed track; a ghost tentative track for 5 frames."""
    stamps = np.arange(T) * dt
    v = np.array([[0.5, 0.0, 0.0], [0.0, -0.4, 0.0]])
    p0 = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 1.0]])
    center = p0[None] + stamps[:, None, None] * v[None]
    truth = GroundTruth(
        ids=np.array([3, 8]), names=("pendulum", "plank"), center=center, visible_centroid=center + 0.01,
        velocity=np.broadcast_to(v, (T, 2, 3)).copy(), n_visible=np.full((T, 2), 500), present=np.ones((T, 2), bool))
    M = 4
    tt = dict(id=np.full((T, M), -1, np.int32), status=np.zeros((T, M), np.int32),
              position=np.zeros((T, M, 3), np.float32), velocity=np.zeros((T, M, 3), np.float32),
              velocity_valid=np.zeros((T, M), bool), missed=np.zeros((T, M), np.int32))
    tt["id"][:, 0] = 0
    tt["status"][:, 0] = np.where(np.arange(T) < 2, TRACK_TENTATIVE, TRACK_CONFIRMED)
    tt["position"][:, 0] = center[:, 0] + 0.01
    tt["velocity"][:, 0] = v[0] + [0.0, 0.1, 0.0]
    tt["velocity_valid"][1:, 0] = True
    tt["id"][30:, 1] = 1
    tt["status"][30:, 1] = np.where(np.arange(30, T) < 32, TRACK_TENTATIVE, TRACK_CONFIRMED)
    tt["position"][30:, 1] = center[30:, 1]
    tt["velocity"][30:, 1] = v[1]
    tt["velocity_valid"][31:, 1] = True
    tt["id"][50:55, 2] = 2
    tt["status"][50:55, 2] = TRACK_TENTATIVE
    tt["position"][50:55, 2] = [-1.0, -1.0, 1.0]
    z = lambda shape, dtype=np.float32: np.zeros(shape, dtype)  # noqa: E731
    tracks = TrackTable(**tt, position_std=z((T, M, 3)), velocity_std=z((T, M, 3)), n_points=z((T, M), np.int32),
                        volume=z((T, M)), age=z((T, M), np.int32), hits=z((T, M), np.int32),
                        time_since_update=z((T, M)), cluster=np.full((T, M), -1, np.int32), robot_distance=np.full((T, M), np.inf, np.float32))
    return truth, tracks, stamps


def test_evaluate_scripted_recording_and_agrees_with_jax_path():
    truth, tracks, stamps = _scripted_recording()
    T = len(stamps)
    r = evaluate(truth, tracks, stamps, settle=1.0, counting=Counting(include_tentative=True))
    assert r["num_objects"] == 2 * T
    assert r["num_misses"] == 30          # object 1 before its track exists
    assert r["num_false_positives"] == 5  # the tentative ghost
    assert r["num_switches"] == 0
    assert abs(r["mota"] - (1 - 35 / (2 * T))) < SCORE_TOL
    o0, o1 = r["objects"]
    assert (o0["name"], o0["track_ids"], o1["track_ids"]) == ("pendulum", [0], [1])
    # object 0: 0.1 m/s error from frame 45 (1 s after its first match at t=0); object 1: exact
    assert abs(o0["velocity_rmse"] - 0.1) < VEL_TOL and o0["velocity_samples"] == T - 45
    assert o1["velocity_rmse"] < VEL_TOL and o1["velocity_samples"] == T - 30 - 45
    assert abs(o1["first_match_time"] - stamps[30]) < 1e-9
    n0, n1 = o0["velocity_samples"], o1["velocity_samples"]
    assert abs(r["velocity_rmse"] - np.sqrt(0.01 * n0 / (n0 + n1))) < VEL_TOL
    # confirmed-only scoring drops the ghost and the first tentative frames
    rc = evaluate(truth, tracks, stamps, counting=Counting(include_tentative=False))
    assert rc["num_false_positives"] == 0 and rc["num_misses"] == 30 + 2 + 2
    # the jittable path on the same inputs
    j = mot_summary(CLEAR(**clear_mot_inputs(truth, tracks, Counting(include_tentative=True), stamps=stamps,
                                             settle=1.0), id_capacity=8))
    for k in COUNT_KEYS + ("mota", "idf1"):
        assert abs(float(j[k]) - r[k]) < SCORE_TOL, k
    assert abs(float(j["velocity_rmse"]) - r["velocity_rmse"]) < 1e-5
    # ground truth that is not visible enough does not count
    truth.n_visible[:10, 0] = 3
    assert evaluate(truth, tracks, stamps)["num_objects"] == 2 * T - 10


def test_velocity_error_sums_jit_matches_numpy():
    rng = np.random.default_rng(0)
    T, O = 50, 3
    stamps = np.arange(T) * 0.1
    matched = rng.random((T, O)) < 0.7
    ev, tv = rng.normal(size=(T, O, 3)), rng.normal(size=(T, O, 3))
    ok = rng.random((T, O)) < 0.8
    sq, n = jax.jit(velocity_error_sums)(stamps, matched, ev, ok, tv, 1.0)
    exp_sq, exp_n = np.zeros(O), np.zeros(O, int)
    for o in range(O):
        first = np.flatnonzero(matched[:, o])[0]
        for t in range(T):
            if matched[t, o] and ok[t, o] and stamps[t] - stamps[first] >= 1.0:
                exp_sq[o] += np.sum((ev[t, o] - tv[t, o]) ** 2)
                exp_n[o] += 1
    np.testing.assert_allclose(np.asarray(sq), exp_sq, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(n), exp_n)
    out = velocity_rmse(sq, n)
    np.testing.assert_allclose(out["per_object"], np.sqrt(exp_sq / exp_n), rtol=1e-5)


# ------------------------------------------------------------------ dominant frequency

@pytest.mark.parametrize("f0", [0.498, 0.731, 2.3])
def test_dominant_frequency_refined_to_a_tenth_of_a_percent(f0):
    rng = np.random.default_rng(int(f0 * 1000))
    t = np.arange(0, 20, 1 / 45) + rng.normal(0, 1e-4, 900)   # stamp jitter
    x = (0.3 * np.exp(-t / 60) * np.cos(2 * np.pi * f0 * t + 0.7) + 0.02 * np.cos(4 * np.pi * f0 * t)
         + 0.5 + rng.normal(0, 0.005, t.shape))
    x[200:260] = np.nan                                        # a tracking gap
    f = dominant_frequency(t, x)
    assert abs(f - f0) / f0 < FREQ_REL_TOL, f
    # plain FFT resolution would be 0.05 Hz
    assert abs(f - f0) < 0.05 / 10


def test_dominant_frequency_of_3d_track_uses_main_axis():
    t = np.arange(0, 20, 1 / 45)
    xyz = np.stack([0.3 * np.sin(2 * np.pi * 0.498 * t), 0.1 * np.sin(2 * np.pi * 0.498 * t + 1.0),
                    1.0 + 0.01 * np.cos(4 * np.pi * 0.498 * t)], axis=1)
    assert abs(dominant_frequency(t, xyz) - 0.498) / 0.498 < FREQ_REL_TOL


def test_dominant_frequency_errors():
    with pytest.raises(ValueError, match="8 finite samples"):
        dominant_frequency(np.arange(5.0), np.ones(5))
    with pytest.raises(ValueError, match="t has 10 samples"):
        dominant_frequency(np.arange(10.0), np.ones(11))
