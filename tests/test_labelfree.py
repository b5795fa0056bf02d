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
    st = jax.jit(kalman.innovation_stats)(x, P, z, mask, FP, r_extra)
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
    st = jax.jit(jax.vmap(lambda fp: kalman.innovation_stats(x, P, z, mask, fp, r_extra)))(fps)
    for k in range(2):
        fp_k = jax.tree_util.tree_map(lambda a, k=k: a[k], fps)
        ref = _oracle(x, P, z, fp_k.r_diag, r_extra)
        got = np.asarray(st.nll[k])[mask]
        np.testing.assert_allclose(got, [ref[i][3] for i in np.flatnonzero(mask)], rtol=STATS_RTOL, atol=STATS_ATOL)
    # the update and the statistics read the same noise: S of the stats gives update's gain
    xu, _ = kalman.update(x, P, z, mask, FP, r_extra=r_extra)
    st1 = kalman.innovation_stats(x, P, z, mask, FP, r_extra)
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
