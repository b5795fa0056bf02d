"""Reports of ``jaxtrack tune`` (host side): the ranked table, the heatmaps, and the output
files — ``results.csv`` (ranked), ``best.yaml`` (the best setting as a tracker config),
``mota_heatmap.png``, ``velocity_rmse.png`` and ``results.json``, each written atomically
(``PATH.tmp`` renamed to ``PATH``; the temporary file removed on failure)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from .. import jsonsafe
from ..config import TrackerSettings, dump_config
from .space import RANK_METRICS, SearchSpace, display_value

#: the label-free scores of the ranked table (:mod:`jaxtrack.tune.objectives`).
LABEL_FREE_TABLE = ("nll", "matched_fraction", "nis_mean", "nis_dev", "nis_in_band", "pred_err", "lead_err", "stability",
                    "births_per_min", "deaths_per_min", "short_per_min")
#: per-recording columns ``metric@name`` of the ranked table.
PER_RECORDING = ("mota", "idf1", "num_switches", "velocity_rmse", "nll", "nis_dev", "pred_err", "lead_err", "stability")

__all__ = ["TABLE_SCORES", "LABEL_FREE_TABLE", "heatmap_metrics", "ranked_table", "plot_heatmap", "score_dict", "write_atomic", "write_outputs"]

#: the score columns of the ranked table (after the rank, the setting and its swept values).
TABLE_SCORES = ("mota", "idf1", "num_switches", "velocity_rmse", "motp", "num_false_positives", "num_misses",
                "num_fragmentations", "id_overflow", *LABEL_FREE_TABLE)
#: the scores of a setting in ``results.json``.
REPORT_SCORES = ("mota", "idf1", "num_switches", "velocity_rmse", "num_false_positives", "num_misses",
                 *LABEL_FREE_TABLE)


def ranked_table(result):
    """pandas DataFrame, one row per setting, best first: rank, setting, the swept values,
    the training scores (``result.scores``) and per recording ``metric@name`` (held-out
    recordings tagged ``name(held out)``)."""
    import pandas as pd

    space, per, names = result.space, result.per_recording, result.names
    rows = []
    for rank, i in enumerate(result.order):
        row = {"rank": rank + 1, "setting": int(i)}
        for k in space.keys:
            row[k] = display_value(space.settings[i][k]) if k in space.settings[i] else None
        for k in TABLE_SCORES:
            row[k] = result.scores[k][i]
        for r, n in enumerate(names):
            tag = n if result.train[r] else f"{n}(held out)"
            for k in PER_RECORDING:
                row[f"{k}@{tag}"] = per[k][i, r]
        rows.append(row)
    return pd.DataFrame(rows)


def score_dict(result, i: int, sel) -> dict:
    """Setting ``i``'s scores over the recordings ``sel`` (per ``result.rank_by``)."""
    s = result.scores_on(sel)
    return {k: s[k][i] for k in REPORT_SCORES}


# --------------------------------------------------------------------------------------
# Heatmaps
# --------------------------------------------------------------------------------------


def _heat_keys(space: SearchSpace) -> list:
    """The first two swept keys with more than one distinct value."""
    out = []
    for k in space.keys:
        vals = {json.dumps(display_value(s[k])) for s in space.settings if k in s}
        if len(vals) > 1:
            out.append(k)
    return out[:2]


def _label(v) -> str:
    v = display_value(v)
    if isinstance(v, list):
        return "[" + ",".join(f"{x:.3g}" for x in v) + "]"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _axis(space: SearchSpace, key: str) -> tuple:
    """(cell index per setting, tick labels) of one heatmap axis; a random space with many
    distinct values is binned into deciles."""
    raw = [display_value(s.get(key)) for s in space.settings]
    uniq = sorted({json.dumps(v) for v in raw}, key=lambda j: np.mean(json.loads(j)))
    if len(uniq) > 12:  # continuous (random search): bin by deciles of the scalar value
        x = np.array([np.mean(v) for v in raw])
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 11)))
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        return idx, [f"{edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(len(edges) - 1)]
    pos = {u: i for i, u in enumerate(uniq)}
    return np.array([pos[json.dumps(v)] for v in raw]), [_label(json.loads(u)) for u in uniq]


def _best_grid(vals, iy, ix, shape, higher: bool) -> np.ndarray:
    """Per cell the best value (max when higher is better, else min) of its settings."""
    grid = np.full(shape, np.nan)
    for a, b, v in zip(iy, ix, vals):
        if np.isfinite(v) and (np.isnan(grid[a, b]) or (v > grid[a, b] if higher else v < grid[a, b])):
            grid[a, b] = v
    return grid


def plot_heatmap(result, metric: str, path, keys: Optional[Sequence[str]] = None) -> Optional[str]:
    """Heatmap of ``metric`` (the training scores the ranking uses) over two swept keys.

    Each cell shows the best value (max for MOTA/IDF1, min for errors) over the settings of
    the other swept keys. A random space with many distinct values is binned into deciles.
    Returns the path, or None when no key varies. Written atomically.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    space = result.space
    keys = list(keys) if keys else _heat_keys(space)
    if not keys:
        return None
    vals = np.asarray(result.scores[metric], np.float64)
    higher = RANK_METRICS.get(metric, True)
    axes = [(k, *_axis(space, k)) for k in keys]
    if len(axes) == 1:
        axes.append(("", np.zeros(len(vals), int), [""]))
    (kx, ix, lx), (ky, iy, ly) = axes
    grid = _best_grid(vals, iy, ix, (len(ly), len(lx)), higher)
    fig, ax = plt.subplots(figsize=(1.2 + 0.8 * len(lx), 1.2 + 0.6 * len(ly)))
    im = ax.imshow(grid, origin="lower", cmap="viridis" if higher else "viridis_r", aspect="auto")
    for a, b in zip(*np.nonzero(np.isfinite(grid))):
        ax.text(b, a, f"{grid[a, b]:.3f}", ha="center", va="center", fontsize=7,
                color="w" if (grid[a, b] < np.nanmean(grid)) == higher else "k")
    ax.set_xticks(range(len(lx)), lx, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(ly)), ly, fontsize=8)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    train = [n for n, t in zip(result.names, result.train) if t]
    title = f"{metric} over {', '.join(train)}" + (" (mean)" if len(train) > 1 and result.rank_by == "mean" else "")
    others = [k for k in space.keys if k not in keys]
    if others:
        title += f"\n({'best' if higher else 'lowest'} over {', '.join(others)})"
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label=metric)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return str(path)


# --------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------


def write_atomic(path, write: Callable) -> None:
    """``write(tmp_path)`` then rename ``PATH.tmp`` -> ``PATH``; the temporary file is removed
    when ``write`` fails, and ``PATH`` is then left as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def heatmap_metrics(rank: Sequence[str], has_truth: bool) -> list:
    """(metric, file name) of the heatmaps: ``mota_heatmap.png`` and ``velocity_rmse.png``
    with ground truth, and ``METRIC_heatmap.png`` of a label-free first ranking metric."""
    out = [("mota", "mota_heatmap.png"), ("velocity_rmse", "velocity_rmse.png")] if has_truth else []
    if rank and rank[0] in LABEL_FREE_TABLE:
        out.append((rank[0], f"{rank[0]}_heatmap.png"))
    return out


def write_outputs(result, report: dict, settings: TrackerSettings, out, header: str) -> list:
    """Write ``results.csv``, ``best.yaml`` (``settings`` with the best params, ``header`` as
    its comment), the heatmaps (:func:`heatmap_metrics`) and ``results.json`` (``report``
    plus ``files``) under ``out`` (created); returns the paths written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "results.csv", lambda tmp: result.table.to_csv(tmp, index=False))
    best = TrackerSettings(config=settings.config, params=result.best_params, robot=settings.robot)
    text = dump_config(best, header=header)
    write_atomic(out / "best.yaml", lambda tmp: tmp.write_text(text))
    truth = result.has_truth is None or bool(np.any(result.has_truth & result.train))
    plots = [plot_heatmap(result, m, out / f) for m, f in heatmap_metrics(result.space.rank, truth)]
    files = [str(out / "results.csv"), str(out / "best.yaml")] + [p for p in plots if p]
    report["files"] = files
    body = json.dumps(jsonsafe.tree(report), indent=2, allow_nan=False)
    write_atomic(out / "results.json", lambda tmp: tmp.write_text(body))
    return files
