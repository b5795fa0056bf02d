"""`jaxtrack bench --soak`: the report's structure on a short run (not a timing test: the
figures themselves come from `jaxtrack bench --soak 60` on an idle machine)."""

import os

import numpy as np

from jaxtrack.bench import SOAK_STEP_DRIFT_MAX, _minute_row, _print_soak, _soak_report, run_soak
from jaxtrack.cli import main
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
    assert np.isfinite(r["compile_s"])
    _print_soak(r)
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
    _print_soak(none)
    assert "n/a (no case in both the first and the last minute)" in capsys.readouterr().out
