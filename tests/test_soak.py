"""`jaxtrack bench --soak`: the report's structure on a short run (not a timing test: the
figures themselves come from `jaxtrack bench --soak 60` on an idle machine)."""

import os

import numpy as np
import pytest

from jaxtrack.cli import main
from jaxtrack.soak import (
    SOAK_STEP_DRIFT_MAX,
    _fresh_twin,
    _minute_row,
    _settle_frames,
    _soak_loop,
    _soak_report,
    _soak_tracker,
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
    # 0.03 minutes of frames on the stamps' clock: 1.8 s at 45 Hz, one frame in 50 skipped
    assert np.isclose(r["seconds"], 1.8) and 1.8 * 45 / 1.1 <= r["frames"] <= 1.8 * 45 + 2
    assert r["wall_s"] > 0 and np.isclose(r["wall_s"], r["minutes"][0]["wall_s"])
    from jaxtrack.allocator import describe

    assert r["allocator"] == describe()   # which allocator the RSS figures come from
    row = r["minutes"][0]
    assert row["frames"] == r["frames"] - 1 and row["median_ms"] > 0 and row["p99_ms"] >= row["median_ms"]
    assert row["rss_mb"] > 0 and r["step_drift"] == 0.0 and r["rss_growth"] == 0.0
    # a step's CPU time is positive and at most its wall time on every core (per step, so
    # for the medians too); one minute, so no drift
    assert 0 < row["cpu_ms"] <= row["median_ms"] * os.cpu_count() and r["cpu_drift"] == 0.0
    assert set(row["case_median_ms"]) == {"a", "b"} and r["case_drift"] == {"a": 0.0, "b": 0.0}
    assert r["targets"]["step_drift"]["pass"] is None  # under two minutes: not judged
    # every frame after the twin's settling time is paired (one ratio per frame); under three
    # minutes the paired drift is not judged
    settle = _settle_frames(_soak_tracker({"a": box_recording(t=2)}, None, cfg, Params()), 1 / 45)
    assert settle == 162   # 1 s + max_coast 0.6 s + max_hidden 2 s at 45 Hz
    assert row.get("paired_frames", 0) == max(0, row["frames"] - settle)
    assert r["paired_drift"] is None and r["targets"]["paired_drift"]["pass"] is None
    assert np.isfinite(r["compile_s"])
    print_soak(r)
    text = capsys.readouterr().out
    assert "minute" in text and "CPU ms" in text and "cpu_drift" in text
    assert "wall s" in text and "min of frames in" in text
    assert "paired_drift" in text and "n/a (under 3 minutes)" in text


@pytest.mark.parametrize("length", ["0", "-1", "inf", "nan"])
def test_soak_needs_a_positive_finite_length(capsys, length):
    assert main(["bench", "--soak", length]) == 2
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




SMALL_CFG = dict(num_cameras=1, image_height=24, image_width=32, voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2),
                 grid_shape=(40, 40, 16), max_voxels=512, max_clusters=8, max_tracks=4)


def test_soak_twin_shares_the_program_not_the_time_base():
    """The fresh twin runs the soak tracker's compiled step (no second compilation) with a
    time base of its own: the twin's init and steps at other stamps never move the soak
    state's anchor, and the soak's next frame needs no re-anchoring."""
    import dataclasses

    from conftest import box_recording
    from jaxtrack.pipeline import Tracker

    tracker = Tracker(Config(**SMALL_CFG), Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3))
    twin = _fresh_twin(tracker)
    assert twin._step is tracker._step and twin.timebase is not tracker.timebase
    # everything but the time base is shared, and none of it changes in a step: a new
    # attribute of Tracker must be looked at in _fresh_twin
    assert set(vars(tracker)) == {"config", "params", "_robot", "_robot_device", "timebase", "_state0", "_step", "_run"}
    rec = box_recording(t=3)
    state = tracker.init()
    state, _ = tracker.step(state, dataclasses.replace(rec.frame(0), stamp=np.float64(1000.0)))
    anchor, last = tracker.timebase.anchor_ns, tracker.timebase.last_rel
    fresh = twin.init()
    fresh, _ = twin.step(fresh, dataclasses.replace(rec.frame(1), stamp=np.float64(5.0)))
    assert twin.timebase.anchor_ns == 0 and anchor == 992 * 10**9   # 1000 s rounded down to 32 s
    assert tracker.timebase.anchor_ns == anchor and tracker.timebase.last_rel == last
    _, shift = tracker.timebase.frame(dataclasses.replace(rec.frame(2), stamp=np.float64(1000.0 + 1 / 45)))
    assert shift == 0


def test_soak_loop_pairs_each_minute_and_sees_a_slower_soak_state():
    """The loop itself, with "minutes" of two seconds of frames (about 88 frames at 45 Hz
    with one in 50 skipped, against the twin's 45 frames of settling): a minute is a span of
    the frames' stamps, whatever the wall time; the twin is re-initialised at every minute's
    end, each minute's first ``settle`` frames are not paired, and a soak step that gets
    4 ms slower from the third minute of frames on (the twin's unchanged) fails the paired
    rule while the first two minutes' ratios stay near 1."""
    import time

    from conftest import box_recording
    from jaxtrack.pipeline import Tracker

    inits, held = [], []   # held: [the soak's tracker], once built

    class Probe(Tracker):
        def init(self):
            if held:
                inits.append(self is not held[0])
            return super().init()

        def step(self, state, frame, params=None):
            if held and self is held[0] and float(frame.stamp) > 4.0 + 1 / 45:   # from minute 3 of frames
                time.sleep(0.004)
            return super().step(state, frame, params)

    params = Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3, max_coast=0.0, max_hidden=0.0)
    soak = Probe(Config(**SMALL_CFG), params)
    held.append(soak)
    rec = box_recording(t=30)
    state, _ = soak.step(soak.init(), rec.frame(0))   # compiled here, outside the timed loop
    rng = np.random.default_rng(0)
    rows, k = _soak_loop(soak, state, [("a", rec)], 8.0 / 60.0, 25, rng, progress=False, minute_s=2.0)
    settle = _settle_frames(soak, 1 / 45)
    assert settle == 45 and len(rows) == 4
    # the rows cover the stamps' 8 s whatever the wall time took: 2 s of frames each
    assert k == sum(row["frames"] for row in rows) and 4 * 86 <= k <= 8 * 45 + 1
    assert all(80 <= row["frames"] <= 91 and row["wall_s"] > 0 for row in rows)
    assert inits.count(True) == len(rows) + 1    # the twin: once at the start, then at every minute's end
    for row in rows:
        assert row.get("paired_frames", 0) == max(0, row["frames"] - settle)
    assert 0.5 < rows[0]["paired_ratio"] < 2.0 and 0.5 < rows[1]["paired_ratio"] < 2.0
    r = _soak_report(rows, 8.0 / 60.0, k, 0.0, ["a"], 25)
    assert np.isclose(r["wall_s"], sum(row["wall_s"] for row in rows)) and r["seconds"] == 8.0
    assert r["paired_drift"] > SOAK_STEP_DRIFT_MAX and r["targets"]["paired_drift"]["pass"] is False


def test_soak_paired_drift_cancels_the_machines_load():
    """A busier machine slows every step of a minute, the soak state's and the fresh twin's
    alike: the first-to-last rule fails while the paired ratio holds; a slowdown of the
    soak state alone moves the paired drift. The baseline is the second minute (in the
    first the soak state is as young as the twin), and each step order is its own median."""
    def minute(i, scale, first, second=None):
        times = [3e-3 * scale] * 100
        second = first if second is None else second
        return _minute_row(i, times, [t / 2 for t in times], ["paper"] * 100, (first, second))

    busy = _soak_report([minute(1, 1.0, [1.0] * 30), minute(2, 1.0, [1.0] * 30), minute(3, 1.3, [1.0] * 30)],
                        3.0, 300, 1.0, ["paper"], 300)
    assert np.isclose(busy["step_drift"], 0.3) and busy["targets"]["step_drift"]["pass"] is False
    assert busy["paired_drift"] == 0.0 and busy["targets"]["paired_drift"]["pass"] is True
    # the first minute's ratio is not the baseline: an old-versus-young difference that
    # appears from the second minute on and stays is no drift
    young = _soak_report([minute(1, 1.0, [1.0] * 30), minute(2, 1.0, [1.2] * 30), minute(3, 1.0, [1.2] * 30),
                          minute(4, 1.0, [1.26] * 30)], 4.0, 400, 1.0, ["paper"], 300)
    assert np.isclose(young["paired_drift"], 0.05) and young["targets"]["paired_drift"]["pass"] is True
    aged = _soak_report([minute(1, 1.0, [1.0] * 30), minute(2, 1.0, [1.0] * 30), minute(3, 1.0, [1.1, 1.15, 1.3])],
                        3.0, 300, 1.0, ["paper"], 300)
    assert np.isclose(aged["paired_drift"], 0.15) and aged["targets"]["paired_drift"]["pass"] is False   # the median
    # an order effect: 20 % slower when stepped second; with 16 frames of one order and 15 of
    # the other the pooled median sits on either group, the orders' geometric mean does not move
    one = minute(2, 1.0, [1.0] * 16, [1.2] * 15)
    other = minute(3, 1.0, [1.0] * 15, [1.2] * 16)
    assert np.isclose(one["paired_ratio"], np.sqrt(1.2)) and np.isclose(other["paired_ratio"], np.sqrt(1.2))
    assert np.median([1.0] * 16 + [1.2] * 15) != np.median([1.0] * 15 + [1.2] * 16)
    # under three minutes, or a minute without pairs of both orders: not judged
    two = _soak_report([minute(1, 1.0, [1.0] * 30), minute(2, 1.0, [1.5] * 30)], 2.0, 200, 1.0, ["paper"], 300)
    assert two["paired_drift"] is None and two["targets"]["paired_drift"]["pass"] is None
    short = _minute_row(3, [3e-3] * 10, [1.5e-3] * 10, ["paper"] * 10, ([1.0], []))
    assert "paired_ratio" not in short
    none = _soak_report([minute(1, 1.0, [1.0] * 30), minute(2, 1.0, [1.0] * 30), short], 3.0, 210, 1.0, ["paper"], 300)
    assert none["paired_drift"] is None and none["targets"]["paired_drift"]["pass"] is None
