"""`jaxtrack bench --soak`: the report's structure on a short run (not a timing test: the
figures themselves come from `jaxtrack bench --soak 60` on an idle machine)."""

import os

import numpy as np

from jaxtrack.cli import main
from jaxtrack.soak import (
    SOAK_STEP_DRIFT_MAX,
    SOAK_TWIN_WARMUP,
    _fresh_twin,
    _minute_row,
    _soak_report,
    print_soak,
    run_soak,
)
from jaxtrack.types import Config, Params


def test_soak_reports_per_minute_rows_and_drift(capsys):
    from conftest import box_recording

    cfg = Config(voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2), grid_shape=(40, 40, 16), max_voxels=512,
                 max_clusters=8, max_tracks=4)
    r = run_soak(0.03, cases={"a": box_recording(t=30), "b": box_recording(t=20)}, config=cfg,
                 params=Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3), segment=25,
                 progress=False)
    assert r["frames"] > 1 and len(r["minutes"]) == 1 and r["first"] == r["last"]
    row = r["minutes"][0]
    assert row["frames"] == r["frames"] - 1 and row["median_ms"] > 0 and row["p99_ms"] >= row["median_ms"]
    assert row["rss_mb"] > 0 and r["step_drift"] == 0.0 and r["rss_growth"] == 0.0
    # a step's CPU time is positive and at most its wall time on every core (per step, so
    # for the medians too); one minute, so no drift
    assert 0 < row["cpu_ms"] <= row["median_ms"] * os.cpu_count() and r["cpu_drift"] == 0.0
    assert set(row["case_median_ms"]) == {"a", "b"} and r["case_drift"] == {"a": 0.0, "b": 0.0}
    assert r["targets"]["step_drift"]["pass"] is None  # under two minutes: not judged
    # every frame after the twin's warm-up is paired (one ratio per frame), and one minute has no drift
    assert row.get("paired_frames", 0) == max(0, row["frames"] - SOAK_TWIN_WARMUP)
    if "paired_ratio" in row:
        assert row["paired_ratio"] > 0 and r["paired_drift"] == 0.0
    assert r["targets"]["paired_drift"]["pass"] is None
    assert np.isfinite(r["compile_s"])
    print_soak(r)
    text = capsys.readouterr().out
    assert "minute" in text and "CPU ms" in text and "cpu_drift" in text


def test_soak_needs_a_positive_length(capsys):
    assert main(["bench", "--soak", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--soak" in err[0]


def test_soak_drift_compares_each_case_with_itself(capsys):
    """Two cases of different cost in (almost) equal numbers of frames: the median over all a
    minute's frames jumps from one case's mode to the other's when a minute holds one frame
    more of the slow case, a change of content; the drift rule compares each case's first
    minute with its last, so that is no drift, while a 12 % slowdown of one case fails."""
    def minute(i, n_a, n_b, b_ms=9.0):
        times = [3e-3] * n_a + [b_ms * 1e-3] * n_b
        return _minute_row(i, times, [t / 2 for t in times], ["paper"] * n_a + ["heavy"] * n_b)

    first, mixed = minute(1, 50, 49), minute(2, 49, 50)
    assert np.isclose(first["median_ms"], 3.0) and np.isclose(mixed["median_ms"], 9.0)  # the pooled median jumps
    r = _soak_report([first, mixed], 2.0, 198, 1.0, ["paper", "heavy"], 300)
    assert np.allclose(list(r["case_drift"].values()), 0.0) and abs(r["step_drift"]) < 1e-12 and abs(r["cpu_drift"]) < 1e-12
    assert r["targets"]["step_drift"]["pass"] is True
    slow = _soak_report([first, mixed, minute(3, 50, 49, b_ms=9.0 * 1.12)], 3.0, 297, 1.0, ["paper", "heavy"], 300)
    assert np.isclose(slow["case_drift"]["heavy"], 0.12) and abs(slow["case_drift"]["paper"]) < 1e-12
    assert np.isclose(slow["step_drift"], 0.12) and 0.12 > SOAK_STEP_DRIFT_MAX
    assert slow["targets"]["step_drift"]["pass"] is False
    fast = _soak_report([first, minute(2, 49, 50, b_ms=9.0 / 1.12)], 2.0, 198, 1.0, ["paper", "heavy"], 300)
    assert fast["step_drift"] < -SOAK_STEP_DRIFT_MAX and fast["targets"]["step_drift"]["pass"] is False  # faster too
    # no case in both minutes: not judged (None, not NaN: the JSON stays valid)
    only_b = _minute_row(2, [9e-3] * 10, [4.5e-3] * 10, ["heavy"] * 10)
    only_a = _minute_row(1, [3e-3] * 10, [1.5e-3] * 10, ["paper"] * 10)
    none = _soak_report([only_a, only_b], 2.0, 20, 1.0, ["paper", "heavy"], 300)
    assert none["case_drift"] == {} and none["step_drift"] is None and none["targets"]["step_drift"]["pass"] is None
    print_soak(none)
    assert "n/a (no case in both the first and the last minute)" in capsys.readouterr().out


def test_soak_twin_shares_the_program_not_the_time_base():
    """The fresh twin runs the soak tracker's compiled step (no second compilation) with a
    time base of its own, so re-initialising it never re-anchors the soak state's stamps."""
    from conftest import box_recording
    from jaxtrack.pipeline import Tracker

    cfg = Config(num_cameras=1, image_height=24, image_width=32, voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2),
                 grid_shape=(40, 40, 16), max_voxels=512, max_clusters=8, max_tracks=4)
    tracker = Tracker(cfg, Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3))
    twin = _fresh_twin(tracker)
    assert twin._step is tracker._step and twin.timebase is not tracker.timebase
    rec = box_recording(t=3)
    state = tracker.init()
    state, _ = tracker.step(state, rec.frame(0))
    anchor = tracker.timebase.anchor_ns
    fresh = twin.init()
    fresh, _ = twin.step(fresh, rec.frame(1))
    assert tracker.timebase.anchor_ns == anchor
    assert tracker._step._cache_size() == 1


def test_soak_paired_drift_cancels_the_machines_load():
    """A busier machine slows every step of a minute, the soak state's and the fresh twin's
    alike: the first-to-last rule fails while the paired ratio holds; a slowdown of the
    soak state alone moves the paired drift."""
    def minute(i, scale, ratio):
        times = [3e-3 * scale] * 100
        return _minute_row(i, times, [t / 2 for t in times], ["paper"] * 100, [ratio] * 55)

    busy = _soak_report([minute(1, 1.0, 1.0), minute(2, 1.3, 1.0)], 2.0, 200, 1.0, ["paper"], 300)
    assert np.isclose(busy["step_drift"], 0.3) and busy["targets"]["step_drift"]["pass"] is False
    assert busy["paired_drift"] == 0.0 and busy["targets"]["paired_drift"]["pass"] is True
    aged = _soak_report([minute(1, 1.0, 1.0), minute(2, 1.0, 1.15)], 2.0, 200, 1.0, ["paper"], 300)
    assert np.isclose(aged["paired_drift"], 0.15) and aged["targets"]["paired_drift"]["pass"] is False
    # a minute without pairs (shorter than the twin's warm-up): not judged
    short = _minute_row(2, [3e-3] * 10, [1.5e-3] * 10, ["paper"] * 10, [])
    none = _soak_report([minute(1, 1.0, 1.0), short], 2.0, 110, 1.0, ["paper"], 300)
    assert none["paired_drift"] is None and none["targets"]["paired_drift"]["pass"] is None
