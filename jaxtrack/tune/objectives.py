"""Label-free objectives: how well a setting tracks a recording WITHOUT ground truth.

Computed on device inside the sweep program beside the MOT counts
(:func:`labelfree_counts_jax` on the scanned track tables and
:class:`~jaxtrack.types.TrackCounts`), totalled per (setting, recording) and scored on the
host (:func:`labelfree_scores`). Per recording; ``nll``, ``nis_dev`` and ``pred_err`` from the
updates of tracks that were confirmed before the frame and measured in it
(:func:`jaxtrack.kalman.innovation_stats`), ``lead_err`` from the track tables and the
cluster centroids, ``stability`` from the track ids over time:

* ``nll`` (lower is better): mean negative log-likelihood (nats) per observed cluster. A
  confirmed track's update contributes its Gaussian innovation NLL; a cluster that no track
  explained — it started a new track or found no free slot — contributes ``ln V``, the NLL
  of a uniform density over the tracking volume ``V`` (the clustering grid). Without that
  term the unconditional innovation NLL rewards settings that match nothing hard (tight
  gates keep only easy updates); with it, losing an object and re-birthing it costs, and a
  setting that tracks nothing scores ``ln V`` per cluster. ``matched_fraction`` (updates /
  (updates + unexplained clusters)) is reported beside it; clusters taken by tentative
  tracks, folded into a track as fragments or split between tracks count in neither.
* ``nis_dev`` (lower is better): ``|mean NIS - 3|`` — a consistent filter's normalised
  innovation squared has the chi-square(3) mean 3; ``nis_in_band`` (higher is better,
  reported): the fraction of updates inside the 95 % two-sided chi-square(3) band
  (0.95 for a consistent filter).
* ``pred_err`` (lower is better): mean one-step prediction error ``|z - H x_pred|`` (m).
  Like the plain NLL it does not see clusters that were never matched: read it with
  ``matched_fraction``.
* ``lead_err`` (lower is better): mean error (m) of the tracker's linear extrapolation over
  :data:`LEAD_HORIZON` s. For every confirmed track measured at frame ``t`` whose slot held
  the same confirmed track, with a valid velocity, at the last frame ``s`` whose stamp is at
  most ``t_t - horizon`` (and at most twice the horizon back: no gap): ``|c_t - (p_s + v_s
  (t_t - t_s))|``, ``c_t`` the raw centroid of the cluster that measured it at ``t`` (the
  largest fragment when fragments were folded in; a cluster that measured several tracks,
  a merge, is left out: its centroid is neither object's), ``p_s, v_s`` the track's reported
  position and velocity at ``s`` — the extrapolation collision avoidance makes from the
  tracker's output. The raw centroid, not the tracker's own measurement, so the tracker's
  fragment and split decisions are not graded by themselves. The one-step ``pred_err`` is dominated by the
  measurement noise (over one period a velocity error of 0.1 m/s moves the prediction by
  2 mm, less than the centroid's own noise), so it favours filters that follow every
  jump of the centroid; over the horizon a velocity error moves the extrapolation by
  ``horizon x error`` and a filter is rewarded for velocities that hold. Only matched
  tracks count: read it with ``matched_fraction``.
* ``stability`` (lower is better): ``births_per_min + short_per_min`` — track births and
  short-lived tracks per minute of recording. A track is *short-lived* when it dies before
  it is seen ``max(min_hits, 2)`` times (``tracks.established``) or less than
  :data:`SHORT_LIFE` s after its birth (``deaths_per_min`` is
  reported too). It rewards settings that never let go of a track, so it says nothing of
  the filter's noise alone; use it with ``nll``.

:data:`OBJECTIVES` maps the ``--objective`` names to ranking keys.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..tracks import established
from ..types import TRACK_COASTING, TRACK_CONFIRMED, pytree_dataclass

__all__ = ["SHORT_LIFE", "LEAD_HORIZON", "OBJECTIVES", "LABELFREE_TOTALS", "LABELFREE_SCORES", "LABELFREE_RATES", "LabelFreeCounts",
           "lead_errors", "labelfree_counts_jax", "labelfree_totals", "labelfree_scores", "log_volume"]

#: a track that dies less than this many seconds after its birth is short-lived.
SHORT_LIFE = 0.5
#: the extrapolation horizon (s) of ``lead_err``: a fifth of a second, about what an arm
#: moving at 1 m/s needs to stop, and 9 frames at the paper's 45 Hz.
LEAD_HORIZON = 0.2
#: ``--objective`` name -> ranking keys (lexicographic, see ``jaxtrack.tune.space.RANK_METRICS``).
OBJECTIVES = {"nll": ("nll",), "nis": ("nis_dev",), "prediction": ("pred_err",), "lead": ("lead_err",),
              "stability": ("stability",)}
#: additive per-(setting, recording) totals.
LABELFREE_TOTALS = ("updates", "nis_sum", "nll_sum", "pred_err_sum", "nis_in_band_n", "lead_n", "lead_err_sum",
                    "births", "dropped", "deaths", "short_lived", "seconds", "unexplained_nll")
#: the scores (higher is better for nis_in_band and matched_fraction, lower for the rest).
LABELFREE_SCORES = ("nll", "nis_mean", "nis_dev", "nis_in_band", "pred_err", "lead_err", "matched_fraction",
                    "births_per_min",
                    "deaths_per_min", "short_per_min", "stability")
#: scores that are rates (averaged per recording under ``rank_by="mean"``).
LABELFREE_RATES = LABELFREE_SCORES


@pytree_dataclass
class LabelFreeCounts:
    """Per (setting, recording) sums over the real frames (see the module docstring):
    updates (confirmed-track updates), nis_sum, nll_sum (nats), pred_err_sum (m),
    nis_in_band_n, lead_n / lead_err_sum (m) (the extrapolations of ``lead_err``), births,
    dropped (unmatched clusters without a free slot), deaths, short_lived, seconds
    (recording time)."""

    updates: jnp.ndarray
    nis_sum: jnp.ndarray
    nll_sum: jnp.ndarray
    pred_err_sum: jnp.ndarray
    nis_in_band_n: jnp.ndarray
    lead_n: jnp.ndarray
    lead_err_sum: jnp.ndarray
    births: jnp.ndarray
    dropped: jnp.ndarray
    deaths: jnp.ndarray
    short_lived: jnp.ndarray
    seconds: jnp.ndarray


def lead_errors(tracks, centroids, stamps, mask, horizon: float = LEAD_HORIZON):
    """``(errors (T, M), counted (T, M) bool)``: the extrapolation errors of ``lead_err`` (see
    the module docstring) from track tables (T, M), the cluster centroids (T, K, 3), stamps
    (T,) non-decreasing (padding repeats the last) and the real-frame mask (T,); 0 where not
    counted (jittable)."""
    st = jnp.asarray(stamps)
    m = jnp.asarray(mask, bool)
    # (T,) the frame to extrapolate from: the last whose stamp is <= t - horizon. The search
    # alone decides it (a second test of the span against the horizon would disagree with it by
    # one float32 ulp whenever the horizon is a whole number of frame periods)
    idx = jnp.searchsorted(st, st - horizon, side="right") - 1
    s = jnp.clip(idx, 0)
    span = st - st[s]
    ok_t = m & m[s] & (idx >= 0) & (span <= 2.0 * horizon)
    ids, status, cluster = jnp.asarray(tracks.id), jnp.asarray(tracks.status), jnp.asarray(tracks.cluster)
    confirmed = (status == TRACK_CONFIRMED) | (status == TRACK_COASTING)
    # a cluster that measured several tracks (a merge) has a centroid that is neither object's
    alone = jnp.sum((cluster[:, :, None] == cluster[:, None, :]) & (ids[:, None, :] >= 0), axis=-1) == 1
    counted = (ok_t[:, None] & (status == TRACK_CONFIRMED) & (cluster >= 0) & (ids >= 0) & (ids == ids[s]) & alone
               & confirmed[s] & jnp.asarray(tracks.velocity_valid)[s])
    c = jnp.take_along_axis(jnp.asarray(centroids), jnp.clip(cluster, 0)[:, :, None], axis=1)   # (T, M, 3)
    pred = jnp.asarray(tracks.position)[s] + jnp.asarray(tracks.velocity)[s] * span[:, None, None]
    d = jnp.where(counted[:, :, None], c - pred, 0.0)
    err = jnp.sqrt(jnp.where(counted, jnp.sum(d * d, axis=-1), 1.0))
    return jnp.where(counted, err, 0.0), counted


def labelfree_counts_jax(tracks, counts, stamps, mask, min_hits, centroids) -> LabelFreeCounts:
    """Track tables (T, M), TrackCounts (T,), stamps (T,), the real-frame mask (T,) and the
    cluster centroids (T, K, 3) of one run -> LabelFreeCounts (jittable). A slot's track died
    at frame t when it held an id at t-1 and holds another (or none) at t (ids are never
    reused); its life is the stamp difference back to its birth (``age`` frames earlier)."""
    m = jnp.asarray(mask)
    ids = jnp.asarray(tracks.id)
    prev = ids[:-1]
    gone = (prev >= 0) & (ids[1:] != prev) & m[1:, None]
    age = jnp.asarray(tracks.age)[:-1]
    t_idx = jnp.arange(ids.shape[0] - 1)[:, None]
    born_at = stamps[jnp.clip(t_idx - age, 0)]
    life = stamps[1:, None] - born_at
    short = gone & (~established(jnp.asarray(tracks.hits)[:-1], min_hits) | (life < SHORT_LIFE))

    def total(a, dtype):
        return jnp.sum(jnp.where(m, jnp.asarray(a), 0)).astype(dtype)

    dt = jnp.where(m[1:] & m[:-1], stamps[1:] - stamps[:-1], 0.0)
    i32, f32 = jnp.int32, jnp.float32
    lead, counted = lead_errors(tracks, centroids, stamps, m)
    return LabelFreeCounts(
        updates=total(counts.innov_n, i32), nis_sum=total(counts.nis_sum, f32), nll_sum=total(counts.nll_sum, f32),
        pred_err_sum=total(counts.pred_err_sum, f32), nis_in_band_n=total(counts.nis_in_band, i32),
        lead_n=jnp.sum(counted).astype(i32), lead_err_sum=jnp.sum(lead).astype(f32),
        births=total(counts.tracks_born, i32), dropped=total(counts.tracks_dropped, i32),
        deaths=jnp.sum(gone).astype(i32), short_lived=jnp.sum(short).astype(i32),
        seconds=jnp.sum(dt).astype(f32))


def log_volume(config) -> float:
    """``ln V`` (V in m^3) of the clustering grid: the NLL of an unexplained cluster."""
    return math.log(float(np.prod(config.grid_shape)) * float(config.voxel_size) ** 3)


def labelfree_totals(counts: LabelFreeCounts, log_v: float) -> dict:
    """Host side: LabelFreeCounts (leading batch shape) -> dict of numpy totals
    (:data:`LABELFREE_TOTALS`; ``unexplained_nll`` = ``ln V`` x (births + dropped))."""
    out = {k: np.asarray(getattr(counts, k), np.float64) for k in LABELFREE_TOTALS if k != "unexplained_nll"}
    out["unexplained_nll"] = log_v * (out["births"] + out["dropped"])
    return out


def _div(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.divide(a, b, out=np.full(np.broadcast(a, b).shape, np.nan), where=b > 0)


def labelfree_scores(t: dict) -> dict:
    """Totals (:func:`labelfree_totals`, any batch shape) -> the scores of the module
    docstring (NaN where undefined: no update, no recording time)."""
    unexplained = t["births"] + t["dropped"]
    minutes = np.asarray(t["seconds"], np.float64) / 60.0
    nis_mean = _div(t["nis_sum"], t["updates"])
    births, short = _div(t["births"], minutes), _div(t["short_lived"], minutes)
    return {
        "nll": _div(t["nll_sum"] + t["unexplained_nll"], t["updates"] + unexplained),
        "nis_mean": nis_mean, "nis_dev": np.abs(nis_mean - 3.0),
        "nis_in_band": _div(t["nis_in_band_n"], t["updates"]),
        "pred_err": _div(t["pred_err_sum"], t["updates"]),
        "lead_err": _div(t["lead_err_sum"], t["lead_n"]),
        "matched_fraction": _div(t["updates"], t["updates"] + unexplained),
        "births_per_min": births, "deaths_per_min": _div(t["deaths"], minutes), "short_per_min": short,
        "stability": births + short,
    }
