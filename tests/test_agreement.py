"""jaxtrack.tune.agreement: each label-free objective's pick against the truth-best, on a
hand-made per-recording table (oracle by hand) and end to end on a short toy sweep (the
sweep's own per-setting scores, and the command line)."""

import importlib
import json
import types

import numpy as np
import pytest
import yaml

from jaxtrack import jsonsafe, tune
from jaxtrack.sim.toy import toy_config, toy_recording
from jaxtrack.tune.agreement import Target, agreement_rows, format_agreement, write_agreement
from jaxtrack.types import Params

NAN = np.nan
#: the end-to-end tests' space: 4 settings of the filter noise.
SPACE_YAML = "mode: grid\nparams:\n  r_diag: [1.0e-5, 1.0]\n  'q_diag[3:]': [1.0e-2, 10.0]\n"

#: 4 settings x 2 recordings. Recording "a": truth-best velocity RMSE 0.10 (setting 1), IDF1 0.95
#: (setting 2). Recording "b" has no velocity score for setting 3 and a NaN objective there.
PER = {
    "velocity_rmse": np.array([[0.20, 0.50], [0.10, 0.40], [0.114, 0.30], [0.30, NAN]]),
    "idf1": np.array([[0.90, 0.80], [0.93, 0.85], [0.95, 0.85], [0.70, 0.99]]),
    "nll": np.array([[-5.0, -3.0], [-4.0, -2.0], [-6.0, -1.0], [-1.0, NAN]]),      # a: 2, b: 0
    "nis_dev": np.array([[0.5, 0.1], [0.2, 0.3], [0.9, 0.2], [0.1, 0.4]]),        # a: 3, b: 0
    "pred_err": np.array([[0.01, 0.02], [0.005, 0.03], [0.02, 0.01], [0.03, 0.05]]),  # a: 1, b: 2
    "lead_err": np.array([[0.04, 0.06], [0.05, 0.07], [0.03, 0.02], [0.02, 0.08]]),   # a: 3, b: 2
    "stability": np.array([[3.0, 1.0], [3.0, 1.0], [3.0, 2.0], [4.0, 0.5]]),       # a: 0 (tie), b: 3
}

# hand oracle: (recording, objective) -> (pick, velocity ratio, IDF1 gap, passed)
ORACLE = {
    ("a", "nll"): (2, 0.114 / 0.10, 0.0, True),
    ("a", "nis"): (3, 3.0, 0.25, False),
    ("a", "prediction"): (1, 1.0, 0.02, False),
    ("a", "lead"): (3, 3.0, 0.25, False),
    ("a", "stability"): (0, 2.0, 0.05, False),
    ("a", "truth"): (2, 0.114 / 0.10, 0.0, True),     # IDF1 first
    ("b", "nll"): (0, 0.50 / 0.30, 0.19, False),
    ("b", "nis"): (0, 0.50 / 0.30, 0.19, False),
    ("b", "prediction"): (2, 1.0, 0.14, False),
    ("b", "lead"): (2, 1.0, 0.14, False),
    ("b", "stability"): (3, NAN, 0.0, False),          # no velocity score: cannot pass
    ("b", "truth"): (3, NAN, 0.0, False),
}


def test_agreement_rows_match_a_hand_oracle():
    rows = agreement_rows(PER, ["a", "b"])
    assert [(r["recording"], r["objective"]) for r in rows] == list(ORACLE)
    for r in rows:
        pick, ratio, gap, passed = ORACLE[(r["recording"], r["objective"])]
        assert r["pick"] == pick, (r["recording"], r["objective"])
        np.testing.assert_allclose(r["velocity_ratio"], ratio, rtol=1e-12)
        np.testing.assert_allclose(r["idf1_gap"], gap, atol=1e-12)
        assert r["passed"] is passed, (r["recording"], r["objective"])
    a = rows[0]
    assert (a["best_velocity_setting"], a["best_idf1_setting"]) == (1, 2)
    assert (a["best_velocity_rmse"], a["best_idf1"]) == (0.10, 0.95)
    assert a["velocity_ok"] and a["idf1_ok"]


def test_agreement_target_recording_mask_and_summary():
    # a looser velocity bar lets recording a's nll pick pass by less; a tighter one fails it
    tight = agreement_rows(PER, ["a", "b"], ["nll"], Target(velocity=0.10, idf1=0.01))
    assert not tight[0]["passed"] and not tight[0]["velocity_ok"] and tight[0]["idf1_ok"]
    loose = agreement_rows(PER, ["a", "b"], ["prediction"], Target(velocity=0.15, idf1=0.03))
    assert loose[0]["passed"]
    only_b = agreement_rows(PER, ["a", "b"], ["nll"], truth=np.array([False, True]))
    assert {r["recording"] for r in only_b} == {"b"}
    with pytest.raises(ValueError, match="unknown objective"):
        agreement_rows(PER, ["a", "b"], ["idf1"])
    ag = tune.Agreement(rows=agreement_rows(PER, ["a", "b"]), objectives=tuple(tune.OBJECTIVES))
    s = ag.summary
    assert s["nll"]["passed"] == 1 and s["nll"]["of"] == 2 and s["nll"]["failed"] == ["b"]
    assert s["nis"]["passed"] == 0 and s["nis"]["worst_velocity_ratio"] == pytest.approx(3.0)
    assert s["stability"]["worst_idf1_gap"] == pytest.approx(0.05)
    assert ag.best_objective == "nll"
    text = format_agreement(ag)
    assert "best label-free objective: nll" in text and "FAIL (velocity, idf1)" in text
    json.dumps(ag.to_json(), allow_nan=False)


TOYS = {"a": dict(seed=0), "b": dict(seed=1)}


def _toy(name):
    return toy_recording(50, seed=TOYS[name]["seed"], name=name)


@pytest.fixture(scope="module")
def toy_agreement():
    # the command line's space below (the base prepended); one recording a sweep, the second
    # loaded only when its turn comes: one compilation serves every test of this file
    space = tune.with_base(tune.parse_space(yaml.safe_load(SPACE_YAML), Params()), Params())
    return tune.agreement([_toy("a"), lambda: _toy("b")], space, config=toy_config())


def test_agreement_reads_each_sweeps_per_setting_scores(toy_agreement, tmp_path):
    ag = toy_agreement
    assert len(ag.rows) == 2 * (len(tune.OBJECTIVES) + 1) and [s.names for s in ag.sweeps] == [["a"], ["b"]]
    for row in ag.rows:
        res = ag.sweeps[["a", "b"].index(row["recording"])]
        per = {k: v[:, 0] for k, v in res.per_recording.items()}
        keys = {"truth": ("idf1", "velocity_rmse"), **tune.OBJECTIVES}[row["objective"]]
        if row["objective"] != "truth":   # the objective's own best (lower is better for every objective)
            assert per[keys[0]][row["pick"]] == np.nanmin(per[keys[0]])
        assert row["velocity_rmse"] == per["velocity_rmse"][row["pick"]]
        assert row["idf1"] == per["idf1"][row["pick"]]
        assert row["best_velocity_rmse"] == np.nanmin(per["velocity_rmse"])
        assert row["best_idf1"] == np.nanmax(per["idf1"])
        assert row["values"] == {k: tune.space.display_value(x) for k, x in res.space.settings[row["pick"]].items()}
    files = write_agreement(ag, tmp_path)
    assert [p.split("/")[-1] for p in files] == ["agreement.csv", "agreement.json", "agreement.png"]
    assert json.loads((tmp_path / "agreement.json").read_text())["rows"][0]["recording"] == "a"
    assert not list(tmp_path.glob("*.tmp"))


@pytest.fixture
def toy_cli(tmp_path, monkeypatch):
    """The command lines on the toy recordings (the simulation replaced by the toy's; the
    sweeps and the files are the real ones)."""
    from jaxtrack.tune import cli

    sweep = importlib.import_module("jaxtrack.tune.sweep")   # jaxtrack.tune.sweep is the function
    load = lambda sources, **kw: [_toy(s) for s in sources]  # noqa: E731
    monkeypatch.setattr(cli, "load_recordings", load)
    monkeypatch.setattr(sweep, "load_recordings", load)
    monkeypatch.setattr(cli, "load_config", lambda path: types.SimpleNamespace(
        config=toy_config(), params=Params(), robot=None))
    monkeypatch.setenv("JAXTRACK_TUNE_BASELINE", "0")
    space = tmp_path / "s.yaml"
    space.write_text(SPACE_YAML)
    return space


def test_cli_tune_agreement(toy_cli, tmp_path, capsys, toy_agreement):
    from jaxtrack.tune import cli

    out = tmp_path / "out"
    args = types.SimpleNamespace(recordings=["a"], space=str(toy_cli), config=None, out=str(out), holdout=None,
                                 rank_by="mean", objective=None, agreement=True, json=False)
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    assert "agreement of the label-free objectives" in text and "best label-free objective:" in text
    report = json.loads((out / "results.json").read_text())
    rows = [r for r in toy_agreement.rows if r["recording"] == "a"]
    assert [(r["objective"], r["pick"], r["passed"]) for r in report["agreement"]["rows"]] == \
        [(r["objective"], r["pick"], r["passed"]) for r in rows]
    assert (out / "agreement.png").exists() and (out / "agreement.csv").exists()


def test_cli_jaxtrack_agreement(toy_cli, tmp_path, capsys, toy_agreement):
    from jaxtrack.cli import main

    out = tmp_path / "ag"
    assert main(["agreement", "a", "b", "--space", str(toy_cli), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["settings"] == 5 and report["summary"] == jsonsafe.tree(toy_agreement.summary)
    assert sorted(p.name for p in out.iterdir()) == ["agreement.csv", "agreement.json", "agreement.png"]
    # an output over an input is refused (exit 2, one line)
    assert main(["agreement", "a", "--space", str(out / "agreement.json"), "--out", str(out)]) == 2
