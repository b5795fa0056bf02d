"""The command line as a user meets it: `jaxtrack track` on a simulator recording gives the
tracks of the library's Tracker step loop on the same frames; bad input is one line on stderr and exit code 2."""

import csv
import json
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from jaxtrack.cli import main

POS_TOL = 1e-6  # m: the CSV prints 6 decimals (rounding <= 5e-7) of the same program's float32 positions


def test_version_and_help(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip()
    assert main([]) == 2


@pytest.mark.parametrize("argv, needle", [
    (["track", "/nonexistent/bag.mcap"], "no such file"),
    (["track", "{garbage}"], "not an mcap"),
    (["track", "{empty}"], "empty"),
    (["track", "{garbage}", "--config", "/nonexistent.yaml"], "not found"),
    (["bench", "--quick", "--config", "/nonexistent.yaml"], "not found"),   # before any simulation
])
def test_track_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    (tmp_path / "g.mcap").write_bytes(b"\x00garbage bytes, not an mcap file" * 10)
    (tmp_path / "e.mcap").write_bytes(b"")
    argv = [a.replace("{garbage}", str(tmp_path / "g.mcap")).replace("{empty}", str(tmp_path / "e.mcap")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxtrack {argv[0]}: error:"), err
    assert needle in err[0].lower()


@pytest.mark.slow
def test_track_simulated_recording_equals_tracker_run(tmp_path, capsys):
    from jaxtrack import io as jio
    from jaxtrack import sim
    from jaxtrack.pipeline import Tracker
    from jaxtrack.robot import load_robot

    robot = load_robot("robolink_rl_dp5")
    # 96 x 72 images (the short scenario runs' size), so the step compiles for fewer point buckets
    rec = sim.simulate(sim.load_scenario("crossing", image_size=(96, 72)), robot=robot, seed=3, progress=False,
                       frames=40)
    src = tmp_path / "sim.mcap"
    jio.write_recording(src, rec)
    out, table = tmp_path / "tracks.mcap", tmp_path / "tracks.csv"
    assert main(["track", str(src), "--out", str(out), "--csv", str(table), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == len(rec)

    back = jio.read_recording(src, robot)
    c, h, w = rec.depth.shape[1:]
    tracker = Tracker.from_config("default", robot=robot, num_cameras=c, image_height=h, image_width=w)
    # the library's step loop (the program `track` compiled, so no second compilation;
    # test_pipeline::test_run_equals_step_loop holds it equal to Tracker.run)
    state, outs = tracker.init(), []
    for k in range(len(back)):
        state, o = tracker.step(state, back.frame(k))
        outs.append(jax.device_get(o.tracks))
    scan = SimpleNamespace(tracks=jax.tree.map(lambda *a: np.stack(a), *outs))
    ids = np.asarray(scan.tracks.id)
    alive = (ids >= 0) & (np.asarray(scan.tracks.status) != 0)
    rows = list(csv.DictReader(open(table)))
    assert len(rows) == int(alive.sum()) > 0
    k_rows = {}
    for r in rows:
        k_rows.setdefault(int(r["frame"]), []).append(r)
    for k in range(len(rec)):
        got = k_rows.get(k, [])
        assert [int(r["id"]) for r in got] == ids[k][alive[k]].tolist()
        pos = np.array([[float(r[c]) for c in ("x", "y", "z")] for r in got]).reshape(-1, 3)
        np.testing.assert_allclose(pos, np.asarray(scan.tracks.position)[k][alive[k]], atol=POS_TOL)
