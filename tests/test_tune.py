"""jaxtrack.tune: search spaces, the vmapped sweep against per-setting runs scored by
py-motmetrics, perception reuse against the full step, chunking, and the command line."""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from jaxtrack import metrics, pipeline, tune
from jaxtrack.config import ConfigError, load_config
from jaxtrack.types import Params, TrackerState

#: velocity RMSE: the sweep (float32 sums on device) vs motmetrics' float64 path.
VEL_RTOL = 1e-4
#: pooled float scores recomputed from per-recording counts.
SCORE_ATOL = 1e-9

SPACE = {"mode": "grid", "params": {"d_th1": [0.03, 0.075, 0.15], "r_diag": [1e-4, 1.0], "f_V": [0.2, 1.0]}}


@pytest.fixture(scope="module")
def recs():
    # different lengths: the shorter one is padded with masked frames
    return [tune.toy_recording(80, seed=0, name="a"), tune.toy_recording(55, seed=1, name="b")]


@pytest.fixture(scope="module")
def space():
    return tune.parse_space(SPACE, Params())


@pytest.fixture(scope="module")
def result(recs, space):
    return tune.sweep(recs, space, config=tune.toy_config(), holdout=["b"])


# ---------------------------------------------------------------------------- spaces


def test_grid_random_list_spaces():
    base = Params()
    g = tune.parse_space({"params": {"d_th1": [0.05, 0.1], "q_diag[3:]": {"low": 1, "high": 100, "num": 3, "log": True}}},
                         base)
    assert len(g) == 6 and g.keys == ("d_th1", "q_diag[3:]")
    np.testing.assert_allclose(g.params.get("q_diag")[:, 3:].min(axis=1), g.params.get("q_diag")[:, 3:].max(axis=1))  # slice filled
    np.testing.assert_allclose(sorted(set(g.params.get("q_diag")[:, 4].round(6))), [1.0, 10.0, 100.0], rtol=1e-6)
    np.testing.assert_array_equal(g.params.get("q_diag")[:, :3], np.broadcast_to(np.asarray(base.get("q_diag")[:3]), (6, 3)))
    np.testing.assert_array_equal(g.params.get("d_th2"), np.full(6, float(base.get("d_th2")), np.float32))

    spec = {"mode": "random", "seed": 3, "count": 20,
            "params": {"r_diag": {"low": 1e-4, "high": 1.0, "log": True}, "min_hits": {"low": 1, "high": 9, "int": True},
                       "f_n": {"choices": [0.2, 0.5]}}}
    r1, r2 = tune.parse_space(spec, base), tune.parse_space(spec, base)
    assert len(r1) == 20
    np.testing.assert_array_equal(r1.params.get("r_diag"), r2.params.get("r_diag"))  # seeded
    assert r1.params.get("min_hits").dtype == np.int32 and set(r1.params.get("min_hits")) <= set(range(1, 10))
    assert r1.params.get("r_diag").min() >= 1e-4 and r1.params.get("r_diag").max() <= 1.0
    assert set(np.round(r1.params.get("f_n").astype(np.float64), 6)) <= {0.2, 0.5}

    lst = tune.parse_space({"mode": "list", "settings": [{"d_th1": 0.1}, {"r_diag": [1.0, 2.0, 3.0]}]}, base)
    assert len(lst) == 2
    np.testing.assert_allclose(lst.params.get("r_diag")[1], [1, 2, 3])
    np.testing.assert_allclose(lst.params.get("d_th1"), [0.1, float(base.get("d_th1"))], rtol=1e-6)


@pytest.mark.parametrize("spec, needle", [
    ({"params": {"d_th9": [1.0]}}, "params.d_th9: unknown parameter"),
    ({"params": {"d_th1[0]": [1.0]}}, "d_th1 is a scalar"),
    ({"params": {"q_diag[7]": [1.0]}}, "index out of range"),
    ({"params": {"r_diag": [[1.0, 2.0]]}}, "params.r_diag"),
    ({"params": {"d_th1": [-0.1]}}, "params.d_th1: must be >= 0"),
    ({"params": {"min_hits": [1.5]}}, "params.min_hits: expected an integer"),
    ({"mode": "sobol", "params": {"d_th1": [0.1]}}, "mode: must be one of"),
    ({"mode": "random", "params": {"d_th1": {"low": 0.1, "high": 0.2}}}, "count"),
    ({"params": {"d_th1": {"low": 0.1, "high": 0.2}}}, "params.d_th1.num"),
    ({"params": {"d_th1": [0.1]}, "rank": ["speed"]}, "rank: unknown metric"),
    ({"params": {"d_th1": [0.1]}, "colour": 1}, "unknown top-level key"),
])
def test_space_errors_name_file_and_key(tmp_path, spec, needle):
    p = tmp_path / "bad_space.yaml"
    p.write_text(yaml.safe_dump(spec))
    with pytest.raises(ConfigError) as e:
        tune.load_space(p, Params())
    assert needle in str(e.value) and "bad_space.yaml" in str(e.value)


def test_shipped_spaces_load():
    base = load_config("paper").params
    for name in ("gates", "kalman", "tracking"):
        s = tune.load_space(name, base)
        assert len(s) > 1 and not tune.touches_perception(s.keys), name
    assert tune.touches_perception(tune.load_space("perception", base).keys)


# ---------------------------------------------------------------------------- the sweep


def test_sweep_equals_runs_scored_by_motmetrics(recs, space, result):
    """Every (setting, recording) of the vmapped sweep equals an ordinary Tracker run of that
    setting scored by py-motmetrics (metrics.evaluate)."""
    cfg = tune._adapt_config(tune.toy_config(), recs)
    run = jax.jit(lambda p, s, f, m: pipeline.run(p, s, f, config=cfg, mask=m))
    t = max(len(r) for r in recs)
    assert result.mode == "track"
    for r, rec in enumerate(recs):
        n = len(rec)
        frames = jax.tree_util.tree_map(jnp.asarray, tune._frames(rec, t, cfg.max_points))  # one compilation
        for i in range(len(space)):
            _, out = run(space.setting_params(i), TrackerState.init(cfg.max_tracks), frames, np.arange(t) < n)
            tracks = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], out.tracks)
            ev = metrics.evaluate(rec.truth, tracks, rec.stamps)
            got = {k: result.per_recording[k][i, r] for k in ("mota", "idf1", "num_switches", "num_false_positives",
                                                                "num_misses", "num_objects", "velocity_rmse")}
            for k in ("mota", "idf1"):
                assert got[k] == pytest.approx(ev[k], abs=1e-12), (i, r, k)
            for k in ("num_switches", "num_false_positives", "num_misses", "num_objects"):
                assert int(got[k]) == ev[k], (i, r, k)
            assert got["velocity_rmse"] == pytest.approx(ev["velocity_rmse"], rel=VEL_RTOL), (i, r)
    # the sweep is not degenerate: the settings score differently
    assert len(set(np.round(result.per_recording["velocity_rmse"][:, 0], 6))) > 1


def test_ranking_pooling_and_holdout(result, space):
    t = result.table
    assert list(t["rank"]) == list(range(1, len(space) + 1))
    assert sorted(t["setting"]) == list(range(len(space)))
    assert list(result.train) == [True, False]
    # pooled over the training recording only = that recording's own scores
    np.testing.assert_allclose(result.pooled["idf1"], result.per_recording["idf1"][:, 0], atol=SCORE_ATOL)
    np.testing.assert_allclose(result.heldout["idf1"], result.per_recording["idf1"][:, 1], atol=SCORE_ATOL)
    # ranked lexicographically by idf1 (ties within RANK_TOL), then mota, then velocity RMSE
    key = [(-round(a / tune.RANK_TOL), -round(b / tune.RANK_TOL), c) for a, b, c in
           zip(t["idf1"], t["mota"], t["velocity_rmse"])]
    assert key == sorted(key)
    assert result.best == int(t["setting"].iloc[0])
    np.testing.assert_array_equal(np.asarray(result.best_params.get("d_th1")), result.space.params.get("d_th1")[result.best])
    assert "idf1@b(held out)" in t.columns
    # the swept values appear as columns
    assert set(space.keys) <= set(t.columns)


def test_pooling_two_recordings(recs, space, result):
    both = tune._pool(result.per_recording, np.array([True, True]))
    per = result.per_recording
    n_obj = per["num_objects"].sum(1)
    exp_mota = 1 - (per["num_misses"] + per["num_switches"] + per["num_false_positives"]).sum(1) / n_obj
    np.testing.assert_allclose(both["mota"], exp_mota, atol=SCORE_ATOL)
    np.testing.assert_allclose(both["idf1"], 2 * per["idtp"].sum(1) / (n_obj + per["num_predictions"].sum(1)),
                               atol=SCORE_ATOL)


def test_full_step_equals_perception_reuse(recs, space, result):
    """A space that sweeps a perception field runs the full step per setting; its settings
    that keep perception at the base values reproduce the perception-reuse sweep exactly."""
    settings = [{k: v.tolist() for k, v in s.items()} for s in space.settings]
    full_space = tune.parse_space({"mode": "list", "settings": settings + [{"min_cluster_points": 400}]}, Params())
    assert tune.touches_perception(full_space.keys)
    with pytest.raises(ValueError, match="min_cluster_points"):
        tune.sweep(recs, full_space, config=tune.toy_config(), reuse=True)
    full = tune.sweep(recs, full_space, config=tune.toy_config(), holdout=["b"])
    assert full.mode == "full"
    n = len(space)
    for f in ("num_objects", "num_predictions", "num_matches", "num_switches", "num_false_positives", "cooc"):
        np.testing.assert_array_equal(getattr(full.counts, f)[:n], getattr(result.counts, f), err_msg=f)
    np.testing.assert_allclose(full.counts.vel_sq_sum[:n], result.counts.vel_sq_sum, rtol=1e-5)
    # min_cluster_points 400 > the 120 points of every toy object: nothing is tracked
    assert np.all(full.per_recording["num_predictions"][n] == 0) and np.all(full.per_recording["num_predictions"][0] > 0)


def test_chunking_to_a_memory_budget(recs, space, result):
    """A budget of a few settings' bytes cuts the settings axis into equal chunks (the last
    padded); the table does not change."""
    budget = int(result.memory["guess_per_setting_bytes"] * 5)
    small = tune.sweep(recs, space, config=tune.toy_config(), holdout=["b"], memory_budget=budget)
    chunk = small.memory["chunk"]
    assert 1 <= chunk <= 5 and chunk < len(space)
    assert small.memory["compiled_bytes"] <= budget
    assert small.memory["per_setting_bytes"] == pytest.approx(small.memory["compiled_bytes"] / chunk)
    assert len(small.timing["chunks"]) == -(-len(space) // chunk)
    for f in ("num_objects", "num_matches", "num_switches", "num_false_positives", "cooc", "vel_count"):
        np.testing.assert_array_equal(getattr(small.counts, f), getattr(result.counts, f), err_msg=f)


def test_recordings_of_very_different_sizes_run_in_groups(recs, result):
    long = tune.toy_recording(240, seed=2, name="long")
    assert tune.group_recordings([recs[0], long]) == [[0], [1]]
    sp = tune.parse_space({"mode": "list", "settings": [dict(s) for s in
                                                         [{k: v.tolist() for k, v in st.items()} for st in result.space.settings[:2]]]},
                          Params())
    res = tune.sweep([recs[0], long], sp, config=tune.toy_config())
    assert res.memory["groups"] == [["a"], ["long"]] and len(res.groups) == 2
    with pytest.raises(ValueError, match="groups"):
        res.counts
    for k in ("mota", "idf1", "num_switches", "num_objects"):
        np.testing.assert_array_equal(res.per_recording[k][:, 0], result.per_recording[k][:2, 0], err_msg=k)
    assert np.all(res.per_recording["num_objects"][:, 1] > res.per_recording["num_objects"][:, 0])


def test_recordings_need_truth_and_known_holdout(recs, space):
    import dataclasses

    with pytest.raises(ValueError, match="no ground truth"):
        tune.load_recordings([dataclasses.replace(recs[0], truth=None)])
    with pytest.raises(ValueError, match="held-out recording"):
        tune.sweep(recs, space, config=tune.toy_config(), holdout=["zzz"])


# ---------------------------------------------------------------------------- command line


def test_main_writes_table_config_plots_and_json(tmp_path, recs, capsys):
    from jaxtrack.io import write_recording

    paths = []
    for r in recs:
        p = tmp_path / f"{r.meta['name']}.mcap"
        write_recording(p, r)
        paths.append(str(p))
    cfg = tmp_path / "toy.yaml"
    c = tune.toy_config()
    cfg.write_text(yaml.safe_dump({"config": {"num_cameras": 0, "max_points": c.max_points, "grid_origin": list(c.grid_origin),
                                              "grid_shape": list(c.grid_shape), "max_voxels": c.max_voxels,
                                              "max_clusters": c.max_clusters, "max_tracks": c.max_tracks}}))
    sp = tmp_path / "space.yaml"
    sp.write_text(yaml.safe_dump({"mode": "grid", "params": {"f_V": [0.2, 1.0], "r_diag": [1e-4, 1e-2, 1.0]}}))
    out = tmp_path / "out"
    args = types.SimpleNamespace(recordings=paths[:1], space=str(sp), config=str(cfg), out=str(out), holdout=paths[1],
                                 json=True)
    assert tune.main(args) == 0
    report = json.loads(capsys.readouterr().out)  # --json: stdout is JSON only
    assert report["settings"] == 7 and report["held_out"] == ["b"] and report["recordings"] == ["a", "b"]
    assert report["timing"]["single_run_s"] > 0 and report["timing"]["sweep_over_single_run"] > 0
    import pandas as pd

    table = pd.read_csv(out / "results.csv")
    assert len(table) == 7 and table["rank"].tolist() == list(range(1, 8))
    best = load_config(out / "best.yaml")
    row = table.iloc[0]
    assert float(best.params.get("f_V")) == pytest.approx(row["f_V"], rel=1e-6)
    assert best.config.max_points == c.max_points and best.config.num_cameras == 0
    assert report["best"]["train"]["idf1"] >= report["base"]["train"]["idf1"] - tune.RANK_TOL
    for png in ("mota_heatmap.png", "velocity_rmse.png"):
        assert (out / png).stat().st_size > 5000
    assert json.loads((out / "results.json").read_text())["best"] == report["best"]


def test_cli_parses_and_reports_bad_space(tmp_path, capsys):
    from jaxtrack.cli import main as cli

    sp = tmp_path / "s.yaml"
    sp.write_text("params: {nonsense: [1]}\n")
    assert cli(["tune", "toy", "--space", str(sp)]) == 2
    err = capsys.readouterr().err
    assert "s.yaml" in err and "nonsense" in err
