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
from jaxtrack.capacity import fit_config, stacked_frames
from jaxtrack.config import ConfigError, load_config
from jaxtrack.sim.toy import toy_config, toy_recording
from jaxtrack.types import Config, Params, TrackerState

#: m: the tracking step compiled into two programs (a scan over perceived frames and the
#: fused step): the same float32 operations, fused differently
EXACT_TOL = 1e-5

#: velocity RMSE: the sweep (float32 sums on device) vs motmetrics' float64 path.
VEL_RTOL = 1e-4
#: pooled float scores recomputed from per-recording counts.
SCORE_ATOL = 1e-9

SPACE = {"mode": "grid", "params": {"d_th1": [0.03, 0.075, 0.15], "r_diag": [1e-4, 1.0], "f_V": [0.2, 1.0]}}


@pytest.fixture(scope="module")
def recs():
    # different lengths: the shorter one is padded with masked frames
    return [toy_recording(80, seed=0, name="a"), toy_recording(55, seed=1, name="b")]


@pytest.fixture(scope="module")
def space():
    return tune.parse_space(SPACE, Params())


@pytest.fixture(scope="module")
def result(recs, space):
    return tune.sweep(recs, space, config=toy_config(), holdout=["b"])


@pytest.fixture(scope="module")
def full_space(space):
    """The grid's settings as a list, plus one that tracks nothing (min_cluster_points 400 >
    the 120 points of every toy object): a perception field, so the full step runs."""
    settings = [{k: v.tolist() for k, v in s.items()} for s in space.settings]
    return tune.parse_space({"mode": "list", "settings": settings + [{"min_cluster_points": 400}]}, Params())


@pytest.fixture(scope="module")
def full(recs, full_space):
    return tune.sweep(recs, full_space, config=toy_config(), holdout=["b"])


@pytest.fixture(scope="module")
def motmetrics_scores(recs, full_space):
    """py-motmetrics (metrics.evaluate) of an ordinary Tracker run of every setting of
    ``full_space`` on every recording: dict metric -> (S, R)."""
    cfg = fit_config(toy_config(), recs)
    run = jax.jit(lambda p, s, f, m: pipeline.run(p, s, f, config=cfg, mask=m))
    t = max(len(r) for r in recs)
    keys = ("mota", "motp", "idf1", "num_switches", "num_false_positives", "num_misses", "num_matches",
            "num_objects", "num_predictions", "velocity_rmse")
    out = {k: np.zeros((len(full_space), len(recs))) for k in keys}
    for r, rec in enumerate(recs):
        frames = jax.tree_util.tree_map(jnp.asarray, stacked_frames(rec, t, cfg.max_points))  # one compilation
        n = len(rec)
        for i in range(len(full_space)):
            init = TrackerState.init(cfg.max_tracks, cfg.num_sources)
            _, o = run(full_space.setting_params(i), init, frames, np.arange(t) < n)
            ev = metrics.evaluate(rec.truth, jax.tree_util.tree_map(lambda a, n=n: np.asarray(a)[:n], o.tracks),
                                  rec.stamps)
            for k in keys:
                out[k][i, r] = ev[k]
    return out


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
    default = load_config("default").params
    for name, n in (("imm", 60), ("quiet", 24)):   # the default's motion pair: tracking fields only
        s = tune.load_space(name, default)
        assert len(s) == n and not tune.touches_perception(s.keys), name


# ---------------------------------------------------------------------------- the sweep


def test_sweep_equals_runs_scored_by_motmetrics(recs, space, result, motmetrics_scores):
    """Every (setting, recording) of the vmapped sweep equals an ordinary Tracker run of that
    setting scored by py-motmetrics (metrics.evaluate)."""
    assert result.mode == "track"
    mm, n = motmetrics_scores, len(space)
    got = result.per_recording
    for k in ("mota", "idf1"):
        np.testing.assert_allclose(got[k], mm[k][:n], atol=1e-12, err_msg=k)
    for k in ("num_switches", "num_false_positives", "num_misses", "num_objects"):
        np.testing.assert_array_equal(got[k], mm[k][:n].astype(int), err_msg=k)
    np.testing.assert_allclose(got["velocity_rmse"], mm["velocity_rmse"][:n], rtol=VEL_RTOL)
    # the sweep is not degenerate: the settings score differently
    assert len(set(np.round(got["velocity_rmse"][:, 0], 6))) > 1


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
    both = tune.aggregate(result.per_recording, np.array([True, True]), "pooled")
    per = result.per_recording
    n_obj = per["num_objects"].sum(1)
    exp_mota = 1 - (per["num_misses"] + per["num_switches"] + per["num_false_positives"]).sum(1) / n_obj
    np.testing.assert_allclose(both["mota"], exp_mota, atol=SCORE_ATOL)
    np.testing.assert_allclose(both["idf1"], 2 * per["idtp"].sum(1) / (n_obj + per["num_predictions"].sum(1)),
                               atol=SCORE_ATOL)


#: float32 rounding of the velocity sums between the full and the perception-reuse programs
VEL_SUM_RTOL = 1e-4


def test_full_step_equals_perception_reuse(recs, space, result, full_space, full):
    """A space that sweeps a perception field runs the full step per setting; its settings
    that keep perception at the base values reproduce the perception-reuse sweep exactly."""
    assert tune.touches_perception(full_space.keys)
    with pytest.raises(ValueError, match="min_cluster_points"):
        tune.sweep(recs, full_space, config=toy_config(), options=tune.SweepOptions(reuse=True))
    assert full.mode == "full"
    n = len(space)
    for f in ("num_objects", "num_predictions", "num_matches", "num_switches", "num_false_positives", "cooc"):
        np.testing.assert_array_equal(getattr(full.counts, f)[:n], getattr(result.counts, f), err_msg=f)
    # two differently fused programs: the toy's balls are measured by their fitted centres,
    # whose 3x3 solves (condition up to ~1e3) amplify float32 rounding to ~1e-5 (2e-5 seen)
    np.testing.assert_allclose(full.counts.vel_sq_sum[:n], result.counts.vel_sq_sum, rtol=VEL_SUM_RTOL)
    # min_cluster_points 400 > the 120 points of every toy object: nothing is tracked
    assert np.all(full.per_recording["num_predictions"][n] == 0) and np.all(full.per_recording["num_predictions"][0] > 0)


def _motmetrics_aggregate(mm: dict, how: str) -> dict:
    """The oracle's (S,) scores over both recordings: per-recording means, or pooled from
    motmetrics' own per-recording figures (IDTP = IDF1 (objects + predictions) / 2,
    distance sum = MOTP x (matches + switches))."""
    tot = {k: mm[k].sum(1) for k in ("num_switches", "num_false_positives", "num_misses", "num_objects",
                                     "num_predictions", "num_fragmentations") if k in mm}
    if how == "mean":
        out = {k: mm[k].mean(1) for k in ("mota", "idf1", "motp", "velocity_rmse")}
    else:
        det = mm["num_matches"] + mm["num_switches"]
        idtp = mm["idf1"] * (mm["num_objects"] + mm["num_predictions"]) / 2
        with np.errstate(invalid="ignore", divide="ignore"):
            out = {"mota": 1 - (tot["num_misses"] + tot["num_switches"] + tot["num_false_positives"]) / tot["num_objects"],
                   "idf1": 2 * idtp.sum(1) / (tot["num_objects"] + tot["num_predictions"]),
                   "motp": np.where(det.sum(1) > 0, np.nansum(mm["motp"] * det, 1) / np.maximum(det.sum(1), 1), np.nan)}
        out["velocity_rmse"] = None  # pooled velocity RMSE needs the sample counts: compared per recording above
    return {**tot, **out}


@pytest.mark.parametrize("rank", [("motp",), tune.DEFAULT_RANK, ("mota", "motp")])
def test_ranking_equals_motmetrics_with_a_setting_that_matches_nothing(full, motmetrics_scores, rank):
    """tune's ranking (metrics.mot_summary / mot_scores) = the ranking of py-motmetrics'
    scores, on the training recording and over both recordings (mean and pooled). The
    setting that tracks nothing has MOTP NaN in both and never ranks first."""
    mm, nothing = motmetrics_scores, len(full.space) - 1
    per = full.per_recording
    assert np.isnan(mm["motp"][nothing]).all() and np.isnan(per["motp"][nothing]).all()
    np.testing.assert_allclose(per["motp"], mm["motp"], rtol=1e-5, equal_nan=True)  # float32 sums on device
    for how in ("mean", "pooled"):
        mine = tune.aggregate(per, np.array([True, True]), how)
        oracle = _motmetrics_aggregate(mm, how)
        for k in ("mota", "idf1"):
            np.testing.assert_allclose(mine[k], oracle[k], atol=SCORE_ATOL, err_msg=f"{how} {k}")
        np.testing.assert_allclose(mine["motp"], oracle["motp"], rtol=1e-5, equal_nan=True, err_msg=how)
        if "velocity_rmse" in rank and how == "pooled":
            continue
        order = tune.rank_order(mine, rank)
        assert list(order) == list(tune.rank_order(oracle, rank)), (how, rank)
        assert order[0] != nothing
    # the sweep's own ranking (training recording "a" only) = motmetrics' on "a"
    train_mm = {k: v[:, 0] for k, v in mm.items()}
    assert list(tune.rank_order(full.scores, rank)) == list(tune.rank_order(train_mm, rank))


def test_mean_ranking_does_not_let_the_largest_recording_decide():
    """Two settings, a recording with 1000 object-frames and one with 100: setting 0 makes
    fewer errors in all (pooled MOTA: it wins), setting 1 is far better on the small
    recording and a little worse on the large one (per-recording mean: it wins). Oracle:
    hand-computed MOTA = 1 - misses / objects."""
    n_obj = np.array([[1000, 100], [1000, 100]])
    misses = np.array([[10, 30], [40, 5]])  # MOTA: s0 (0.99, 0.70), s1 (0.96, 0.95)
    z = np.zeros((2, 2), np.int64)
    per = dict(num_objects=n_obj, num_predictions=n_obj - misses, num_matches=n_obj - misses, num_switches=z,
               num_misses=misses, num_false_positives=z, num_fragmentations=z, id_overflow=z,
               dist_sum=np.ones((2, 2)), idtp=(n_obj - misses).astype(float), vel_sq_sum=np.ones((2, 2)),
               vel_count=np.ones((2, 2), np.int64))
    per.update({k: v for k, v in metrics.mot_scores(per).items() if k not in per})
    both = np.array([True, True])
    pooled, mean = tune.aggregate(per, both, "pooled"), tune.aggregate(per, both, "mean")
    np.testing.assert_allclose(pooled["mota"], [1 - 40 / 1100, 1 - 45 / 1100], atol=SCORE_ATOL)
    np.testing.assert_allclose(mean["mota"], [(0.99 + 0.70) / 2, (0.96 + 0.95) / 2], atol=SCORE_ATOL)
    np.testing.assert_array_equal(pooled["num_misses"], [40, 45])  # counts are summed in both modes
    np.testing.assert_array_equal(mean["num_misses"], [40, 45])
    assert tune.rank_order(pooled, ("mota",))[0] == 0 and tune.rank_order(mean, ("mota",))[0] == 1
    with pytest.raises(ValueError, match="rank_by"):
        tune.aggregate(per, both, "median")


def test_chunking_to_a_memory_budget(recs, space, result):
    """A budget of a few settings' bytes cuts the settings axis into equal chunks (the last
    padded); the table does not change."""
    budget = int(result.memory["guess_per_setting_bytes"] * 5)
    small = tune.sweep(recs, space, config=toy_config(), holdout=["b"],
                       options=tune.SweepOptions(memory_budget=budget))
    chunk = small.memory["chunk"]
    assert 1 <= chunk <= 5 and chunk < len(space)
    assert small.memory["compiled_bytes"] <= budget
    assert small.memory["per_setting_bytes"] == pytest.approx(small.memory["compiled_bytes"] / chunk)
    assert len(small.timing["chunks"]) == -(-len(space) // chunk)
    for f in ("num_objects", "num_matches", "num_switches", "num_false_positives", "cooc", "vel_count"):
        np.testing.assert_array_equal(getattr(small.counts, f), getattr(result.counts, f), err_msg=f)


def test_recordings_of_very_different_sizes_run_in_groups(recs, result):
    long = toy_recording(240, seed=2, name="long")
    assert tune.group_recordings([recs[0], long]) == [[0], [1]]
    sp = tune.parse_space({"mode": "list", "settings": [dict(s) for s in
                                                         [{k: v.tolist() for k, v in st.items()} for st in result.space.settings[:2]]]},
                          Params())
    res = tune.sweep([recs[0], long], sp, config=toy_config())
    assert res.memory["groups"] == [["a"], ["long"]] and len(res.groups) == 2
    with pytest.raises(ValueError, match="groups"):
        _ = res.counts
    for k in ("mota", "idf1", "num_switches", "num_objects"):
        np.testing.assert_array_equal(res.per_recording[k][:, 0], result.per_recording[k][:2, 0], err_msg=k)
    assert np.all(res.per_recording["num_objects"][:, 1] > res.per_recording["num_objects"][:, 0])


def test_recordings_need_truth_and_known_holdout(recs, space):
    import dataclasses

    with pytest.raises(ValueError, match="no ground truth"):
        tune.load_recordings([dataclasses.replace(recs[0], truth=None)])
    with pytest.raises(ValueError, match="held-out recording"):
        tune.sweep(recs, space, config=toy_config(), holdout=["zzz"])


# ---------------------------------------------------------------------------- command line


def test_main_writes_table_config_plots_and_json(tmp_path, recs, capsys):
    from jaxtrack.io import write_recording

    paths = []
    for r in recs:
        p = tmp_path / f"{r.meta['name']}.mcap"
        write_recording(p, r)
        paths.append(str(p))
    cfg = tmp_path / "toy.yaml"
    c = toy_config()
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
    assert report["rank_by"] == "mean"


def test_cli_rank_by_mean_and_pooled(tmp_path, recs, capsys, monkeypatch):
    """``jaxtrack tune A B --rank-by mean|pooled``: the table's scores are the per-recording
    means (oracle: the mean of the table's own per-recording columns) or the pooled scores
    (counts: the sum of the per-recording columns)."""
    from jaxtrack.cli import main as cli
    from jaxtrack.io import write_recording

    monkeypatch.setenv("JAXTRACK_TUNE_BASELINE", "0")
    paths = []
    for r in recs:
        paths.append(str(tmp_path / f"{r.meta['name']}.mcap"))
        write_recording(paths[-1], r)
    c = toy_config()
    cfg = tmp_path / "toy.yaml"
    cfg.write_text(yaml.safe_dump({"config": {"num_cameras": 0, "max_points": c.max_points,
                                              "grid_origin": list(c.grid_origin), "grid_shape": list(c.grid_shape),
                                              "max_voxels": c.max_voxels, "max_clusters": c.max_clusters,
                                              "max_tracks": c.max_tracks}}))
    sp = tmp_path / "space.yaml"
    sp.write_text(yaml.safe_dump({"mode": "grid", "params": {"d_th1": [0.01, 0.075], "r_diag": [1e-4, 1.0]}}))
    import pandas as pd

    tables = {}
    for how in ("mean", "pooled"):
        out = tmp_path / how
        assert cli(["tune", *paths, "--space", str(sp), "--config", str(cfg), "--out", str(out), "--json",
                    "--rank-by", how]) == 0
        report = json.loads(capsys.readouterr().out)
        assert report["rank_by"] == how and report["recordings"] == ["a", "b"]
        tables[how] = t = pd.read_csv(out / "results.csv")
        np.testing.assert_array_equal(t["num_switches"], t["num_switches@a"] + t["num_switches@b"])
    t = tables["mean"]
    np.testing.assert_allclose(t["mota"], (t["mota@a"] + t["mota@b"]) / 2, atol=SCORE_ATOL)
    np.testing.assert_allclose(t["idf1"], (t["idf1@a"] + t["idf1@b"]) / 2, atol=SCORE_ATOL)
    with pytest.raises(SystemExit) as e:  # argparse: usage and exit code 2
        cli(["tune", *paths, "--space", str(sp), "--rank-by", "median"])
    assert e.value.code == 2 and "--rank-by" in capsys.readouterr().err


def test_cli_parses_and_reports_bad_space(tmp_path, capsys):
    from jaxtrack.cli import main as cli

    sp = tmp_path / "s.yaml"
    sp.write_text("params: {nonsense: [1]}\n")
    assert cli(["tune", "toy", "--space", str(sp)]) == 2
    err = capsys.readouterr().err
    assert "s.yaml" in err and "nonsense" in err


def test_tracking_only_scan_is_the_trackers_step_through_a_camera_drop_out():
    """The tracking-only scan that ``tune`` (``kind: track``) and ``fit`` run over perceived
    frames is the Tracker's own step, the drop-out test of ``pipeline.step`` included: one
    camera over a moving box goes silent for 1 s (longer than ``max_coast``). Oracle:
    ``Tracker.run`` on the same frames, ids equal and positions to EXACT_TOL. The same scan
    without the camera view lets the track die, so the recording exercises the test."""
    import dataclasses

    from conftest import box_recording
    from jaxtrack.tune import program as prog

    rec = box_recording(t=100, speed=0.15)
    silent = np.ones((len(rec), 1), bool)
    silent[15:60, 0] = False                               # 45 frames: 1.0 s at 45 Hz
    rec = dataclasses.replace(rec, camera_valid=silent)
    cfg = fit_config(Config(voxel_size=0.1, grid_origin=(-1.0, -1.0, -0.2), grid_shape=(20, 20, 8), max_voxels=512,
                            max_clusters=8, max_tracks=4), [rec])   # 10 cm voxels: the box's 8 cm pixels connect
    params = Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3, max_coast=0.6, max_hidden=2.0)
    tracker = pipeline.Tracker(cfg, params, None)
    _, out = tracker.run(tracker.init(), rec.stacked())
    want = jax.device_get(out.tracks)

    cl, vx = prog.perceive_recording(params, rec, config=cfg)
    stamps, mask = np.asarray(rec.stamps, np.float32), np.ones(len(rec), bool)

    def scan(view):
        body = prog.track_scan_body(params, view, config=cfg)
        xs = ((cl, vx), None if view is None else view[0], stamps, mask)
        return jax.device_get(jax.jit(lambda xs: jax.lax.scan(body, tracker.init(), xs)[1][0])(xs))

    got = scan(prog.camera_view(rec, len(rec), cfg))
    np.testing.assert_array_equal(got.id, want.id)
    np.testing.assert_allclose(got.position, want.position, atol=EXACT_TOL)
    assert set(np.unique(want.id[want.id >= 0]).tolist()) == {0}     # one id across the silence
    blind = scan(None)
    assert not np.array_equal(blind.id, want.id)                        # without the view: a new id
