"""Label-free tuning: innovation statistics against a numpy / scipy oracle, their frame sums
in TrackCounts, the label-free objectives of the sweep, and the gradient fit of the filter's
noise (gradients against central finite differences)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2, multivariate_normal

from conftest import PAPER_PARAMS
from jaxtrack import kalman

#: float32 innovation statistics vs the float64 numpy / scipy oracle (NIS values O(1..30),
#: log-determinants O(10)): relative to float32 resolution after a 3x3 inverse.
STATS_RTOL = 1e-4
STATS_ATOL = 1e-4

M = 12
FP = dataclasses.replace(PAPER_PARAMS.filter, r_diag=jnp.asarray([0.3, 0.5, 0.2], jnp.float32))


def _batch(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(M, 6)).astype(np.float32)
    A = rng.normal(size=(M, 6, 6)) / np.sqrt(6)
    P = (A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(6)).astype(np.float32)
    z = (x[:, :3] + rng.normal(size=(M, 3))).astype(np.float32)
    r_extra = rng.uniform(-0.1, 0.4, size=(M, 3)).astype(np.float32)   # negatives are clipped to 0
    mask = rng.uniform(size=M) < 0.7
    z[~mask] = np.nan                                                 # unused rows may be NaN
    return x, P, z, mask, r_extra


def _oracle(x, P, z, r_diag, r_extra):
    """Per slot (y, S, NIS, NLL, |y|, in band) in float64 numpy / scipy."""
    out = []
    for i in range(len(x)):
        S = P[i, :3, :3].astype(np.float64) + np.diag(np.asarray(r_diag, np.float64) + np.maximum(r_extra[i], 0))
        y = z[i].astype(np.float64) - x[i, :3]
        nis = float(y @ np.linalg.solve(S, y))
        nll = -multivariate_normal(mean=np.zeros(3), cov=S).logpdf(y)
        lo, hi = chi2.ppf([0.025, 0.975], 3)
        out.append((y, S, nis, nll, np.linalg.norm(y), lo <= nis <= hi))
    return out


def test_nis_band_is_the_chi2_quantiles():
    np.testing.assert_allclose(kalman.NIS_BAND, chi2.ppf([0.025, 0.975], 3), rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_innovation_stats_match_numpy_oracle_under_jit(seed):
    x, P, z, mask, r_extra = _batch(seed)
    st = jax.jit(kalman.innovation_stats)(x, P, z, mask, FP, kalman.Noise(extra=r_extra))
    ref = _oracle(x, P, z, FP.r_diag, r_extra)
    for i in range(M):
        if not mask[i]:
            for f in ("nis", "nll", "error"):
                assert float(getattr(st, f)[i]) == 0.0
            assert not bool(st.in_band[i]) and np.all(np.asarray(st.y[i]) == 0)
            continue
        y, S, nis, nll, err, band = ref[i]
        np.testing.assert_allclose(np.asarray(st.y[i]), y, rtol=STATS_RTOL, atol=STATS_ATOL)
        np.testing.assert_allclose(np.asarray(st.S[i]), S, rtol=STATS_RTOL, atol=STATS_ATOL)
        np.testing.assert_allclose(float(st.nis[i]), nis, rtol=STATS_RTOL, atol=STATS_ATOL)
        np.testing.assert_allclose(float(st.nll[i]), nll, rtol=STATS_RTOL, atol=STATS_ATOL)
        np.testing.assert_allclose(float(st.error[i]), err, rtol=STATS_RTOL, atol=STATS_ATOL)
        assert bool(st.in_band[i]) == band
    assert np.all(np.isfinite(np.asarray(st.nll)))


def test_innovation_stats_vmap_over_params_and_shared_noise_with_update():
    x, P, z, mask, r_extra = _batch(2)
    fps = jax.tree_util.tree_map(lambda a: jnp.stack([a, a * 2.0]), FP)
    st = jax.jit(jax.vmap(lambda fp: kalman.innovation_stats(x, P, z, mask, fp, kalman.Noise(extra=r_extra))))(fps)
    for k in range(2):
        fp_k = jax.tree_util.tree_map(lambda a, k=k: a[k], fps)
        ref = _oracle(x, P, z, fp_k.r_diag, r_extra)
        got = np.asarray(st.nll[k])[mask]
        np.testing.assert_allclose(got, [ref[i][3] for i in np.flatnonzero(mask)], rtol=STATS_RTOL, atol=STATS_ATOL)
    # the update and the statistics read the same noise: S of the stats gives update's gain
    xu, _ = kalman.update(x, P, z, mask, FP, noise=kalman.Noise(extra=r_extra))
    st1 = kalman.innovation_stats(x, P, z, mask, FP, kalman.Noise(extra=r_extra))
    for i in np.flatnonzero(mask):
        K = P[i, :, :3] @ np.linalg.inv(np.asarray(st1.S[i], np.float64))
        np.testing.assert_allclose(np.asarray(xu[i]), x[i] + K @ np.asarray(st1.y[i]), rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------- the step's frame sums

@pytest.fixture(scope="module")
def toy_tables():
    from jaxtrack import tune
    from jaxtrack.capacity import fit_config
    from jaxtrack.sim.toy import toy_config, toy_recording

    rec = toy_recording(30, seed=3, name="t")
    cfg = fit_config(toy_config(split_merges=False), [rec])   # measurement = the matched cluster's centroid
    clusters, _ = tune.perceive_recording(PAPER_PARAMS, rec, config=cfg)
    return rec, cfg, clusters


def test_step_innovation_sums_match_oracle_under_jit_and_vmap(toy_tables):
    """Every frame's innovation sums equal the oracle evaluated on the confirmed-before,
    measured-now tracks, with the prediction of the state before the step and the centroid
    of the cluster that measured each track (view_gain 0: no extra noise, no re-anchoring)."""
    from jaxtrack import pipeline
    from jaxtrack.types import TrackerState

    rec, cfg, clusters = toy_tables
    params = PAPER_PARAMS.replace(view_gain=0.0, r_diag=np.full(3, 1e-4, np.float32))
    params2 = params.replace(r_diag=np.full(3, 1e-3, np.float32))
    pstack = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), params, params2)
    step = jax.jit(jax.vmap(lambda p, s, cl, t: pipeline.track(p, s, cl, t, config=cfg), in_axes=(0, 0, None, None)))
    st = jax.tree_util.tree_map(lambda a: jnp.stack([a, a]), TrackerState.init(cfg.max_tracks, cfg.num_sources))
    checked = 0
    for t in range(len(rec)):
        cl = jax.tree_util.tree_map(lambda a, t=t: a[t], clusters)
        new, table, counts = step(pstack, st, cl, rec.stamps[t])
        for k, p in enumerate((params, params2)):
            s0 = jax.tree_util.tree_map(lambda a, k=k: np.asarray(a[k]), st)
            dt = 0.0 if t == 0 else rec.stamps[t] - rec.stamps[t - 1]
            xp, Pp = kalman.predict(s0.x, s0.P, dt, p.filter, cfg.q_model)
            xp, Pp = np.asarray(xp, np.float64), np.asarray(Pp, np.float64)
            cluster = np.asarray(table.cluster[k])
            ids = np.asarray(table.id[k])
            sel = [i for i in range(cfg.max_tracks) if s0.alive[i] and s0.hits[i] >= p.life.min_hits
                   and cluster[i] >= 0 and ids[i] == s0.id[i]]
            z = np.asarray(cl.centroid)[cluster[sel]] if sel else np.zeros((0, 3))
            ref = _oracle(xp[sel], Pp[sel], z, p.filter.r_diag, np.zeros((len(sel), 3)))
            c = jax.tree_util.tree_map(lambda a, k=k: np.asarray(a[k]), counts)
            assert int(c.innov_n) == len(sel)
            np.testing.assert_allclose(float(c.nll_sum), sum(r[3] for r in ref), rtol=STATS_RTOL, atol=len(sel) * 1e-3)
            np.testing.assert_allclose(float(c.nis_sum), sum(r[2] for r in ref), rtol=1e-3, atol=1e-3)
            np.testing.assert_allclose(float(c.pred_err_sum), sum(r[4] for r in ref), rtol=STATS_RTOL, atol=1e-6)
            assert int(c.nis_in_band) == sum(r[5] for r in ref)
            checked += len(sel)
        st = new
    assert checked > 20


# ---------------------------------------------------------------------------- extrapolation error

def _lead_oracle(tab, centroids, stamps, n, horizon):
    """Plain loop: (sum, count) of ``lead_err``'s extrapolation errors as the docs define
    them: from the last frame whose stamp is <= t - horizon (in float32, the stamps' type), no
    more than twice the horizon back; a cluster that measured another track too is left out."""
    st = np.asarray(stamps, np.float32)
    h = np.float32(horizon)
    total, count = 0.0, 0
    for t in range(n):
        early = [s for s in range(n) if st[s] <= np.float32(st[t] - h)]
        if not early:
            continue
        s = max(early)
        span = np.float32(st[t] - st[s])
        if span > np.float32(2 * h):
            continue
        for m in range(tab.id.shape[1]):
            others = [j for j in range(tab.id.shape[1]) if j != m and tab.id[t, j] >= 0 and tab.cluster[t, j] == tab.cluster[t, m]]
            if (tab.status[t, m] == 2 and tab.cluster[t, m] >= 0 and tab.id[t, m] >= 0 and tab.id[s, m] == tab.id[t, m]
                    and not others and tab.status[s, m] in (2, 3) and tab.velocity_valid[s, m]):
                pred = tab.position[s, m].astype(np.float64) + tab.velocity[s, m] * float(span)
                total += float(np.linalg.norm(centroids[t, tab.cluster[t, m]] - pred))
                count += 1
    return total, count


def test_lead_errors_count_every_frame_a_horizon_back_and_leave_merges_out():
    """Hand-made tables (oracle: the definition): two tracks in uniform motion at 45 Hz,
    float32 stamps k/45, centroids on their paths. Every frame from the 9th on (0.2 s = 9
    periods: the ulp case) extrapolates exactly, with zero error; frames where both tracks
    are measured by one cluster (a merge) are left out, as is everything after a gap of more
    than twice the horizon."""
    from types import SimpleNamespace

    from jaxtrack.tune.objectives import LEAD_HORIZON, lead_errors
    from jaxtrack.types import TRACK_CONFIRMED

    T, fps = 60, 45.0
    stamps = (np.arange(T) / fps).astype(np.float32)
    stamps[40:] += np.float32(1.0)   # a gap of 1 s before frame 40
    vel = np.array([[0.5, 0.0, 0.0], [0.0, -0.3, 0.1]], np.float32)
    pos = np.array([[0.0, 0.0, 1.0], [0.5, 0.5, 1.0]], np.float32)[None] + stamps[:, None, None] * vel[None]
    cluster = np.tile(np.array([0, 1], np.int32), (T, 1))
    merged = np.arange(20, 24)
    cluster[merged, 1] = 0   # both tracks measured by cluster 0
    centroids = np.zeros((T, 3, 3), np.float32)
    centroids[:, :2] = pos
    tab = SimpleNamespace(id=np.tile(np.array([0, 1], np.int32), (T, 1)),
                          status=np.full((T, 2), TRACK_CONFIRMED, np.int32), cluster=cluster,
                          position=pos, velocity=np.broadcast_to(vel, (T, 2, 3)).copy(),
                          velocity_valid=np.ones((T, 2), bool))
    mask = np.ones(T, bool)
    fields = ("id", "status", "cluster", "position", "velocity", "velocity_valid")
    jitted = jax.jit(lambda arrays, c, st, m: lead_errors(SimpleNamespace(**dict(zip(fields, arrays))), c, st, m))
    err, counted = jitted(tuple(getattr(tab, f) for f in fields), centroids, stamps, mask)
    err, counted = np.asarray(err), np.asarray(counted)
    want = np.zeros((T, 2), bool)
    want[9:40] = True          # 9 periods back exist from frame 9 on
    want[49:] = True           # after the gap: 9 frames into the new stretch
    want[merged] = False       # a merged cluster is neither object's
    np.testing.assert_array_equal(counted, want)
    np.testing.assert_allclose(err[counted], 0.0, atol=1e-5)   # uniform motion extrapolates exactly
    # a track whose velocity is off by 0.1 m/s at every frame misses by 0.1 m/s x the span
    tab.velocity = tab.velocity + np.array([0.1, 0.0, 0.0], np.float32)
    err2, _ = lead_errors(tab, centroids, stamps, mask, LEAD_HORIZON)
    ref = [max(j for j in range(T) if stamps[j] <= np.float32(stamps[t] - np.float32(LEAD_HORIZON))) for t in range(9, 40)]
    span = stamps[9:40] - stamps[ref]   # 9 periods back, or 10 where float32 puts t - 0.2 s just before the 9th
    assert set(np.round(span * fps).astype(int)) <= {9, 10}
    np.testing.assert_allclose(np.asarray(err2)[9:40, 0][want[9:40, 0]], 0.1 * span[want[9:40, 0]], rtol=1e-3)


def test_lead_errors_match_a_loop_oracle_under_jit_and_vmap():
    """``lead_err``'s extrapolations on two settings' runs of a toy recording (vmapped over the
    settings, jitted), against the loop oracle; the smooth filter and the jumpy one differ."""
    from jaxtrack import pipeline
    from jaxtrack.capacity import fit_config, stacked_frames
    from jaxtrack.sim.toy import toy_config, toy_recording
    from jaxtrack.tune.objectives import LEAD_HORIZON, lead_errors
    from jaxtrack.types import TrackerState

    rec = toy_recording(60, seed=4, name="l")
    cfg = fit_config(toy_config(), [rec])
    frames = jax.tree_util.tree_map(jnp.asarray, stacked_frames(rec, len(rec), cfg.max_points))
    ps = [PAPER_PARAMS.replace(r_diag=np.full(3, 1e-4, np.float32)),
          PAPER_PARAMS.replace(r_diag=np.full(3, 1e-6, np.float32), q_diag=np.full(6, 10.0, np.float32))]
    pstack = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *ps)
    init = TrackerState.init(cfg.max_tracks, cfg.num_sources)
    _, out = jax.jit(jax.vmap(lambda p: pipeline.run(p, init, frames, config=cfg)))(pstack)
    stamps = jnp.asarray(rec.stamps, jnp.float32)
    mask = jnp.ones(len(rec), bool)
    err, counted = jax.jit(jax.vmap(lambda tr, c: lead_errors(tr, c, stamps, mask)))(out.tracks, out.clusters.centroid)
    means = []
    for k in range(len(ps)):
        tab = jax.tree_util.tree_map(lambda a, k=k: np.asarray(a[k]), out.tracks)
        total, count = _lead_oracle(tab, np.asarray(out.clusters.centroid[k], np.float64), rec.stamps, len(rec),
                                    LEAD_HORIZON)
        assert int(np.sum(counted[k])) == count and count > 50
        np.testing.assert_allclose(float(np.sum(err[k])), total, rtol=SUM_RTOL * 10)
        means.append(total / count)
    assert means[1] > means[0] * 1.2   # velocities that follow every centroid jump extrapolate worse


# ---------------------------------------------------------------------------- the gradient fit

#: jax.grad of the fit's objective vs central finite differences (float32 sums over ~60
#: updates, step FD_EPS in the log-parameters; the association does not change within ±eps).
GRAD_RTOL = 3e-2
GRAD_ATOL = 2e-3
FD_EPS = 1e-2


@pytest.mark.parametrize("motion, spec", [("cv", "r_diag,q_diag[3:]"), ("imm", "r_diag,q_diag[3:],q_acc,imm_switch,imm_quiet")])
def test_fit_objective_gradient_matches_central_differences_under_jit_and_vmap(motion, spec):
    """Also through the IMM's mixing and model probabilities (``motion: imm``), its switch
    rate and its quiet model's noise scale fitted with the noise (on these steady toy objects
    q_acc's and imm_switch's gradients are below GRAD_ATOL; test_imm checks them where they
    are large)."""
    import importlib

    from jaxtrack.capacity import fit_config
    from jaxtrack.sim.toy import toy_config, toy_recording

    fit_mod = importlib.import_module("jaxtrack.tune.fit")
    from jaxtrack.types import Params

    recs = [toy_recording(24, seed=5, name="g0"), toy_recording(20, seed=6, name="g1")]   # vmapped
    cfg = fit_config(toy_config(motion=motion), recs)
    base = Params().replace(r_diag=np.array([2e-5, 1e-5, 5e-6], np.float32))
    keys = fit_mod.fit_keys(spec, base)
    theta = fit_mod._initial_theta(base, keys)
    data = jax.tree_util.tree_map(jnp.asarray, fit_mod._inputs(recs, base, cfg, None))
    f = fit_mod.nll_objective(base, keys, cfg)
    vg = jax.jit(jax.value_and_grad(lambda th: f(th, *data)[0]))

    def fj(th):   # the same compiled program's value (one compilation)
        return vg(th)[0]

    val, grads = vg(theta)
    assert np.isfinite(float(val))
    checked = 0
    for a, (th, g) in enumerate(zip(theta, grads)):
        g = jnp.ravel(g)   # a scalar field (imm_switch) has one entry
        for i in range(g.shape[0]):
            e = jnp.zeros(g.shape, th.dtype).at[i].set(FD_EPS).reshape(th.shape)
            hi = list(theta)
            lo = list(theta)
            hi[a], lo[a] = th + e, th - e
            fd = (float(fj(tuple(hi))) - float(fj(tuple(lo)))) / (2 * FD_EPS)
            np.testing.assert_allclose(float(g[i]), fd, rtol=GRAD_RTOL, atol=GRAD_ATOL, err_msg=f"{keys[a][0]}[{i}]")
            checked += abs(fd) > 10 * GRAD_ATOL
    assert checked >= 3   # the check is not all zeros


# ---------------------------------------------------------------------------- the sweep's objectives

#: float32 on-device frame sums vs the float64 host sums of the same per-frame values.
SUM_RTOL = 1e-5


def _short_lived_oracle(ids, hits, mask, stamps, min_hits):
    """Plain loop over track ids: (deaths, short-lived) of the run's track tables."""
    first, last, last_hits = {}, {}, {}
    T = int(mask.sum())
    for t in range(T):
        for i, h in zip(ids[t], hits[t]):
            if i >= 0:
                first.setdefault(i, t)
                last[i], last_hits[i] = t, h
    deaths = short = 0
    for i, t in last.items():
        if t < T - 1:   # not alive at the end: it died in frame t + 1
            deaths += 1
            short += (last_hits[i] < max(min_hits, 2)) or (stamps[t + 1] - stamps[first[i]] < SHORT_LIFE)
    return deaths, short


SHORT_LIFE = 0.5
LEAD_HORIZON = 0.2


@pytest.fixture(scope="module")
def blind():
    from jaxtrack.sim.toy import toy_recording

    b = toy_recording(35, seed=1, name="b")
    valid = b.valid.copy()
    valid[2::3, 240:360] = False   # the swinging sphere blinks: unseen every third frame
    recs = [toy_recording(50, seed=0, name="a"), dataclasses.replace(b, valid=valid)]
    return recs, [dataclasses.replace(r, truth=None) for r in recs]


@pytest.fixture(scope="module")
def lf_space():
    from jaxtrack import tune
    from jaxtrack.types import Params

    # the last setting lets a track die at its first missed frame: the blinking sphere's
    # tracks die young
    return tune.parse_space({"mode": "list", "settings": [{"r_diag": 1e-4}, {"r_diag": 1.0},
                                                            {"r_diag": 1e-4, "max_coast": 0.0,
                                                             "max_coast_tentative": 0.0}]}, Params())


def test_labelfree_totals_equal_ordinary_runs_and_need_no_truth(blind, lf_space):
    from jaxtrack import pipeline, tune
    from jaxtrack.capacity import fit_config, stacked_frames
    from jaxtrack.sim.toy import toy_config
    from jaxtrack.types import TrackerState

    recs, hidden = blind
    res = tune.sweep(hidden, lf_space, config=toy_config(), options=tune.SweepOptions(objective="nll"))
    assert res.space.rank == ("nll",) and not res.has_truth.any()
    assert np.all(np.isnan(res.scores["idf1"])) and np.all(np.isnan(res.scores["velocity_rmse"]))
    cfg = fit_config(toy_config(), recs)
    log_v = np.log(np.prod(cfg.grid_shape) * cfg.voxel_size ** 3)
    run = jax.jit(lambda p, s, f: pipeline.run(p, s, f, config=cfg))
    per = res.per_recording
    for r, rec in enumerate(recs):
        frames = jax.tree_util.tree_map(jnp.asarray, stacked_frames(rec, len(rec), cfg.max_points))
        for i in range(len(lf_space)):
            p = lf_space.setting_params(i)
            _, o = run(p, TrackerState.init(cfg.max_tracks, cfg.num_sources), frames)
            c = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64).sum(), o.counts.tracks)
            assert per["updates"][i, r] == c.innov_n and per["births"][i, r] == c.tracks_born
            np.testing.assert_allclose(per["nll_sum"][i, r], c.nll_sum, rtol=SUM_RTOL)
            np.testing.assert_allclose(per["nis_sum"][i, r], c.nis_sum, rtol=SUM_RTOL)
            np.testing.assert_allclose(per["pred_err_sum"][i, r], c.pred_err_sum, rtol=SUM_RTOL)
            lead, n_lead = _lead_oracle(jax.tree_util.tree_map(np.asarray, o.tracks),
                                        np.asarray(o.clusters.centroid, np.float64), rec.stamps, len(rec), LEAD_HORIZON)
            assert per["lead_n"][i, r] == n_lead
            np.testing.assert_allclose(per["lead_err_sum"][i, r], lead, rtol=SUM_RTOL * 10)
            np.testing.assert_allclose(per["lead_err"][i, r], lead / n_lead, rtol=SUM_RTOL * 10)
            d, s = _short_lived_oracle(np.asarray(o.tracks.id), np.asarray(o.tracks.hits), np.ones(len(rec), bool),
                                       np.asarray(rec.stamps), int(p.life.min_hits))
            assert (per["deaths"][i, r], per["short_lived"][i, r]) == (d, s)
            u = c.tracks_born + c.tracks_dropped
            np.testing.assert_allclose(per["nll"][i, r], (c.nll_sum + log_v * u) / (c.innov_n + u), rtol=SUM_RTOL)
            minutes = (rec.stamps[-1] - rec.stamps[0]) / 60
            np.testing.assert_allclose(per["stability"][i, r], (c.tracks_born + s) / minutes, rtol=SUM_RTOL)
    assert per["short_lived"][2, 1] > 5 and per["short_lived"][:2].sum() == 0   # only the blinking, impatient one
    # the same recordings with truth: the same label-free scores, the MOT scores beside them
    seen = tune.sweep(recs, lf_space, config=toy_config(), options=tune.SweepOptions(objective="nll"))
    for k in ("nll", "nis_dev", "pred_err", "lead_err", "stability", "matched_fraction"):
        np.testing.assert_array_equal(seen.scores[k], res.scores[k], err_msg=k)
    assert np.all(np.isfinite(seen.scores["idf1"]))
    assert res.best == 0 and list(res.order[-1:]) == [1]   # R = 1 m^2 explains the clusters worst
    with pytest.raises(ValueError, match="no ground truth"):
        tune.sweep(hidden, lf_space, config=toy_config())   # the space ranks by idf1


# ---------------------------------------------------------------------------- command line

def _toy_yaml(tmp_path):
    import yaml

    from jaxtrack.sim.toy import toy_config

    c = toy_config()
    p = tmp_path / "toy.yaml"
    p.write_text(yaml.safe_dump({"config": {"num_cameras": 0, "max_points": c.max_points,
                                            "grid_origin": list(c.grid_origin), "grid_shape": list(c.grid_shape),
                                            "max_voxels": c.max_voxels, "max_clusters": c.max_clusters,
                                            "max_tracks": c.max_tracks}}))
    return p


@pytest.mark.slow
def test_cli_tune_objective_on_a_recording_without_truth_and_fit(tmp_path, blind, capsys, monkeypatch):
    """``jaxtrack tune --objective nll`` and ``jaxtrack fit`` on an MCAP without ground truth:
    the ranking, the files, the refusal to rank by IDF1 without truth, and ``fit`` writing a
    loadable config without touching its input."""
    import json

    import yaml

    from jaxtrack.cli import main
    from jaxtrack.config import load_config
    from jaxtrack.io import write_recording

    monkeypatch.setenv("JAXTRACK_TUNE_BASELINE", "0")
    rec = blind[1][0]
    mcap = tmp_path / "a.mcap"
    write_recording(mcap, dataclasses.replace(rec, stamps=rec.stamps[:20], points=rec.points[:20],
                                              valid=rec.valid[:20], joints=rec.joints[:20]))
    cfg = _toy_yaml(tmp_path)
    sp = tmp_path / "space.yaml"
    sp.write_text(yaml.safe_dump({"mode": "grid", "params": {"r_diag": [1e-5, 1e-4, 1.0]}}))
    out = tmp_path / "out"
    assert main(["tune", str(mcap), "--space", str(sp), "--config", str(cfg), "--out", str(out),
                 "--objective", "nll", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["rank"] == ["nll"] and rep["ground_truth"] == []
    assert rep["table"][0]["nll"] <= rep["table"][-1]["nll"] and np.all(np.asarray(rep["table"][-1]["r_diag"]) == 1.0)
    assert (out / "nll_heatmap.png").stat().st_size > 5000 and not (out / "mota_heatmap.png").exists()
    assert load_config(out / "best.yaml").params.get("r_diag")[0] < 1.0
    assert main(["tune", str(mcap), "--space", str(sp), "--config", str(cfg), "--out", str(out)]) == 2
    assert "no ground truth" in capsys.readouterr().err
    before = mcap.read_bytes()
    assert main(["fit", str(mcap), "--config", str(cfg), "--out", str(mcap)]) == 2   # never over an input
    assert "yaml" in capsys.readouterr().err
    fitted = tmp_path / "fit.yaml"
    assert main(["fit", str(mcap), "--config", str(cfg), "--params", "r_diag", "--steps", "3", "--out",
                 str(fitted), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["steps"] == 3 and rep["objective"]["best"] <= rep["objective"]["start"]
    assert rep["compare"]["fitted"]["nll"] <= rep["compare"]["start"]["nll"] + 1e-6
    got = load_config(fitted).params.get("r_diag")
    np.testing.assert_allclose(got, rep["fitted"]["r_diag"], rtol=1e-6)
    assert mcap.read_bytes() == before and not list(tmp_path.glob("*.tmp"))
    assert main(["fit", str(mcap), "--config", str(cfg), "--params", "d_th1", "--out", str(fitted)]) == 2
    assert "not a filter noise field" in capsys.readouterr().err


def test_cli_objective_choices_are_the_objectives():
    """The command line lists its ``--objective`` choices without importing JAX; they must be
    :data:`jaxtrack.tune.objectives.OBJECTIVES`'s names."""
    import argparse

    from jaxtrack.cli import build_parser
    from jaxtrack.tune.objectives import OBJECTIVES

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("tune", "agreement"):
        acts = [a for a in sub.choices[name]._actions if "--objective" in a.option_strings]
        for a in acts:
            assert tuple(a.choices) == tuple(OBJECTIVES)
    assert any("--objective" in a.option_strings for a in sub.choices["tune"]._actions)
