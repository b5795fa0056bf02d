"""``jaxtrack demo`` end to end on a tiny scenario (2 small cameras, 1.2 s), and the CLI."""

import csv
import json
import math

import numpy as np
import pytest
import yaml

from jaxtrack import demo
from jaxtrack.cli import main as cli_main

FPS = 45.0
DURATION = 1.2
#: the pendulum in the tiny scene is tracked this well at least (a sanity bound, not a target;
#: only confirmed tracks updated in a frame count, so the first min_hits - 1 frames and any
#: coasting frames of the paper's configuration are misses)
MIN_COVERAGE = 0.8
#: ... and its track lies within this distance (m) of the visible centroid on average
MAX_MOTP = 0.02
REPORT_KEYS = {"scenario", "config", "seed", "frames", "duration_s", "metrics", "objects", "pendulum", "phantoms",
               "near_robot", "speed_sweep", "volume_stability", "timing", "files", "targets", "dropped"}
METRIC_KEYS = {"mota", "motp", "idf1", "num_switches", "num_fragmentations", "num_false_positives", "num_misses",
               "velocity_rmse", "threshold", "settle"}


TINY = {
    "name": "tiny", "description": "test scene: a pendulum over the moving robot, two small cameras",
    "duration": DURATION, "fps": FPS, "robot": "robolink_rl_dp5",
    "cameras": {"width": 96, "height": 72, "hfov_deg": 62.0, "vfov_deg": 45.0, "rig": [
        {"name": "tof_0", "position": [0.247, 0.247, 0.03], "azimuth_deg": 45, "tilt_deg": 20, "roll_deg": 90},
        {"name": "tof_1", "position": [-0.247, 0.247, 0.03], "azimuth_deg": 135, "tilt_deg": 20, "roll_deg": 90}]},
    "noise": {"sigma_rel": 0.01, "dropout": 0.005},
    "room": {"ceiling": 2.4},
    "trajectory": {"joints": {"joint1": {"center": 1.5708, "amplitude": 0.3, "period": 4.0, "phase": 0.0}}},
    "objects": [{"name": "pendulum", "shape": {"type": "sphere", "radius": 0.08},
                 "motion": {"type": "pendulum", "pivot": [0.55, 0.35, 2.4], "length": 1.0,
                            "angle0": [0.12, 0.0], "rate0": [0.0, 0.094]}}],
}


@pytest.fixture(scope="module")
def tiny_scenario(tmp_path_factory):
    p = tmp_path_factory.mktemp("scen") / "tiny.yaml"
    p.write_text(yaml.safe_dump(TINY))
    return p


@pytest.fixture(scope="module")
def demo_run(tiny_scenario, tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rep = demo.run_demo(out, scenario=str(tiny_scenario), config="paper", seed=3, progress=False,
                        options=demo.DemoOptions(chunk=20))
    return out, rep


def test_demo_writes_every_file(demo_run):
    out, rep = demo_run
    for name in ("recording.mcap", "tracks.csv", "report.json", "fig6_pendulum.png", "fig5_scene.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert set(rep["files"]) >= {"recording", "tracks_csv", "report", "fig6", "fig5"}


def test_report_json_keys_and_values(demo_run):
    out, rep = demo_run
    on_disk = json.loads((out / "report.json").read_text())
    assert set(on_disk) >= REPORT_KEYS
    assert set(on_disk["metrics"]) >= METRIC_KEYS
    assert on_disk["frames"] == int(round(DURATION * FPS)) + 1 or on_disk["frames"] == int(round(DURATION * FPS))
    m = on_disk["metrics"]
    assert -1e9 < m["mota"] <= 1.0 and 0.0 <= m["idf1"] <= 1.0
    (obj,) = on_disk["objects"]
    assert obj["name"] == "pendulum" and obj["coverage"] >= MIN_COVERAGE
    assert m["motp"] <= MAX_MOTP
    p = on_disk["pendulum"]
    assert math.isclose(p["theory_hz"], 0.4984, rel_tol=2e-3)
    assert on_disk["phantoms"]["phantom_tracks"] >= 0
    t = on_disk["timing"]
    assert t["wall_s"] > 0 and t["cpu_s"] > 0 and t["peak_rss_mb"] > 100
    for k, v in on_disk["targets"].items():
        assert isinstance(v["pass"], bool), k
    vs = on_disk["volume_stability"][0]
    assert vs["dV_rel"]["n"] > 0 and vs["dn_rel"]["median"] < 0.5


def test_tracks_csv_parses(demo_run):
    out, rep = demo_run
    with open(out / "tracks.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows, "no track rows"
    for r in rows[:50]:
        assert int(r["id"]) >= 0 and int(r["status"]) in (1, 2, 3)
        xyz = np.array([float(r[c]) for c in "xyz"])
        assert np.all(np.isfinite(xyz)) and np.all(np.abs(xyz) < 5)
    frames = {int(r["frame"]) for r in rows}
    assert max(frames) < rep["frames"]
    assert any(r["object"] == "pendulum" for r in rows)


def test_pngs_are_images(demo_run):
    import matplotlib.image as mpimg

    out, _ = demo_run
    for name in ("fig6_pendulum.png", "fig5_scene.png"):
        img = mpimg.imread(out / name)
        assert img.ndim == 3 and min(img.shape[:2]) > 300
        assert np.std(img[..., :3]) > 0.02, f"{name} looks blank"


def test_cli_json_prints_only_json(tmp_path, capsys):
    """The tiny scene cut to 20 frames: the command line then tracks in one chunk of the
    ``demo_run`` fixture's 20 frames, the program that fixture compiled (one compilation
    for both; only the output is checked here)."""
    scen = tmp_path / "tiny20.yaml"
    scen.write_text(yaml.safe_dump(dict(TINY, duration=20 / FPS)))
    rc = cli_main(["demo", "--scenario", str(scen), "--config", "paper", "--out", str(tmp_path / "out"),
                   "--no-recording", "--no-plots", "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    rep = json.loads(cap.out)  # the whole of stdout is one JSON document
    assert rep["scenario"] == "tiny" and rep["frames"] == 20
    assert "recording" not in rep["files"] and "fig6" not in rep["files"]
    assert not (tmp_path / "out" / "recording.mcap").exists()
    assert "MOTA" in cap.err  # the table goes to stderr with --json


@pytest.mark.parametrize("argv, needle", [
    (["demo", "--scenario", "no_such_scenario"], "no_such_scenario"),
    (["demo", "--config", "no_such_config.yaml"], "no_such_config.yaml"),
])
def test_cli_bad_input_one_line_exit_2(argv, needle, tmp_path, capsys):
    rc = cli_main(argv + ["--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert rc == 2
    lines = [ln for ln in cap.err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], cap.err
    assert cap.out == ""


def test_default_config_for_scenarios():
    assert demo.default_config_for("paper") == "default"   # every scenario runs the shipped default
    assert demo.default_config_for("crossing") == "default"
