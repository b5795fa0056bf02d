"""How well the label-free objectives pick settings: on recordings WITH ground truth, the
setting each objective ranks first (the truth hidden from it) against the settings the
truth ranks first.

::

    from jaxtrack import tune
    res = tune.sweep(recordings, space, config=cfg, robot=robot)   # truth and objectives side by side
    ag = tune.agreement_of(res)          # or tune.agreement(recordings, space, config=cfg, robot=robot)
    ag.table                             # one row per (recording, objective)
    ag.summary                           # per objective: how many recordings meet the target

The sweep already scores every setting on every recording with both the MOT metrics
(:func:`jaxtrack.metrics.mot_scores`) and the label-free objectives
(:mod:`jaxtrack.tune.objectives`), so this module only reads ``SweepResult.per_recording``.
Per recording and objective:

* the *pick*: the setting the objective ranks first on that recording alone
  (:func:`jaxtrack.tune.sweep.rank_order` over the objective's ranking keys,
  :data:`jaxtrack.tune.objectives.OBJECTIVES`);
* the *truth-best*: the lowest velocity RMSE and the highest IDF1 any setting reaches on
  the recording (each its own best; the settings may differ, so the bar is at least as
  strict as any one truth-ranked setting);
* the pick passes (:class:`Target`) when its velocity RMSE is at most ``1 + velocity`` times
  the truth-best's and its IDF1 at most ``idf1`` below the truth-best's.

The row ``truth`` (:data:`TRUTH_RANK`: IDF1, then velocity RMSE) is the truth's own single
pick, scored the same way: it shows how far one setting can meet both bests at once.
A recording without ground truth has no row.

Command line: ``jaxtrack tune RECORDINGS... --space FILE --agreement`` (one sweep, so one
camera rig) prints the table beside the sweep's and writes ``agreement.csv``,
``agreement.json`` and ``agreement.png`` (atomically) with its outputs;
``jaxtrack agreement RECORDINGS... --space FILE [--config FILE] [--out DIR] [--json]``
sweeps each recording on its own (simulating a scenario only when its turn
comes, so rigs may differ) and writes the same three files. Both prepend the base config as
setting 0, like ``jaxtrack tune``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .. import jsonsafe
from .objectives import OBJECTIVES
from .report import write_atomic
from .space import display_value

__all__ = ["TRUTH_RANK", "AGREEMENT_FILES", "Target", "Agreement", "agreement_rows", "agreement_of", "agreement",
           "plot_agreement", "write_agreement", "format_agreement"]

#: the truth's own ranking (the ``truth`` row): IDF1, then velocity RMSE.
TRUTH_RANK = ("idf1", "velocity_rmse")
#: what ``write_agreement`` writes under its folder.
AGREEMENT_FILES = ("agreement.csv", "agreement.json", "agreement.png")


@dataclass(frozen=True)
class Target:
    """A pick passes when ``velocity_rmse <= (1 + velocity) * best`` and
    ``idf1 >= best - idf1``."""

    velocity: float = 0.15
    idf1: float = 0.01


def _best(v: np.ndarray, higher: bool) -> tuple:
    """(setting, value) of the best finite entry of (S,) ``v`` ((-1, NaN) when none is)."""
    v = np.asarray(v, np.float64)
    if not np.isfinite(v).any():
        return -1, float("nan")
    i = int(np.nanargmax(v) if higher else np.nanargmin(v))
    return i, float(v[i])


def _row(per: dict, r: int, pick: int, target: Target) -> dict:
    """The scores of setting ``pick`` on recording ``r`` against the truth-best's."""
    vi, vbest = _best(per["velocity_rmse"][:, r], higher=False)
    ii, ibest = _best(per["idf1"][:, r], higher=True)
    v, idf1 = float(per["velocity_rmse"][pick, r]), float(per["idf1"][pick, r])
    ratio = v / vbest if vbest > 0 else float("nan")
    gap = ibest - idf1
    v_ok = bool(np.isfinite(ratio) and ratio <= 1.0 + target.velocity)
    i_ok = bool(np.isfinite(gap) and gap <= target.idf1)
    return {"pick": int(pick), "velocity_rmse": v, "idf1": idf1, "best_velocity_rmse": vbest,
            "best_velocity_setting": vi, "best_idf1": ibest, "best_idf1_setting": ii, "velocity_ratio": ratio,
            "idf1_gap": gap, "velocity_ok": v_ok, "idf1_ok": i_ok, "passed": v_ok and i_ok}


def agreement_rows(per: dict, names: Sequence[str], objectives: Optional[Sequence[str]] = None,
                   target: Target = Target(), truth: Optional[np.ndarray] = None) -> list:
    """Per-(setting, recording) scores (``SweepResult.per_recording``: at least ``idf1``,
    ``velocity_rmse`` and the objectives' keys, each (S, R)) -> one dict per (recording with
    truth, objective), objectives in the order given and then ``truth``; see the module
    docstring. ``truth``: (R,) bool, the recordings with ground truth (default all)."""
    from .sweep import rank_order

    objectives = list(OBJECTIVES) if objectives is None else list(objectives)
    unknown = [o for o in objectives if o not in OBJECTIVES]
    if unknown:
        raise ValueError(f"unknown objective(s) {unknown}; choose from {list(OBJECTIVES)}")
    ranks = [(o, OBJECTIVES[o]) for o in objectives] + [("truth", TRUTH_RANK)]
    truth = np.ones(len(names), bool) if truth is None else np.asarray(truth, bool)
    rows = []
    for r, name in enumerate(names):
        if not truth[r]:
            continue
        for o, keys in ranks:
            pick = int(rank_order({k: np.asarray(per[k])[:, r] for k in keys}, keys)[0])
            rows.append({"recording": str(name), "objective": o, **_row(per, r, pick, target)})
    return rows


def _worst(v: list) -> float:
    """The largest finite value (NaN when none is: a NaN row fails and is named in ``failed``)."""
    v = np.asarray(v, np.float64)
    return float(v[np.isfinite(v)].max()) if np.isfinite(v).any() else float("nan")


@dataclass
class Agreement:
    """What :func:`agreement_of` returns.

    Attributes:
      rows: one dict per (recording, objective) (:func:`agreement_rows`), each with the
        pick's swept values under ``values``.
      objectives: the label-free objectives compared (the ``truth`` row comes on top).
      target: the :class:`Target`; sweeps: the SweepResults it was read from (empty if
        built from rows).
    """

    rows: list
    objectives: tuple
    target: Target = Target()
    sweeps: list = field(default_factory=list, repr=False)

    @property
    def table(self):
        """pandas DataFrame of the rows (without ``values``)."""
        import pandas as pd

        return pd.DataFrame([{k: v for k, v in row.items() if k != "values"} for row in self.rows])

    @property
    def summary(self) -> dict:
        """objective -> passed (recordings), of (recordings), the worst velocity ratio, the
        worst IDF1 gap and the recordings that fail."""
        out = {}
        for o in (*self.objectives, "truth"):
            rows = [r for r in self.rows if r["objective"] == o]
            out[o] = {"passed": sum(r["passed"] for r in rows), "of": len(rows),
                      "worst_velocity_ratio": _worst([r["velocity_ratio"] for r in rows]),
                      "worst_idf1_gap": _worst([r["idf1_gap"] for r in rows]),
                      "failed": [r["recording"] for r in rows if not r["passed"]]}
        return out

    @property
    def best_objective(self) -> Optional[str]:
        """The label-free objective that meets the target on most recordings (ties: the
        smaller median velocity ratio); None without rows."""
        s = self.summary
        cands = [o for o in self.objectives if s[o]["of"]]
        if not cands:
            return None

        def key(o):
            ratios = [r["velocity_ratio"] for r in self.rows if r["objective"] == o]
            med = float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else float("inf")
            return (-s[o]["passed"], med)

        return min(cands, key=key)

    def to_json(self) -> dict:
        return jsonsafe.tree({"target": {"velocity": self.target.velocity, "idf1": self.target.idf1},
                              "objectives": list(self.objectives), "best_objective": self.best_objective,
                              "summary": self.summary, "rows": self.rows})


def agreement_of(results, objectives: Optional[Sequence[str]] = None, target: Target = Target()) -> Agreement:
    """A :class:`~jaxtrack.tune.sweep.SweepResult` (with ground truth on some recordings), or
    a list of them (e.g. one per camera rig: a sweep needs one frame shape), ->
    :class:`Agreement` (see the module docstring)."""
    results = list(results) if isinstance(results, (list, tuple)) else [results]
    objectives = tuple(OBJECTIVES) if objectives is None else tuple(objectives)
    rows = []
    for res in results:
        part = agreement_rows(res.per_recording, res.names, objectives, target, res.has_truth)
        for row in part:
            row["values"] = {k: display_value(v) for k, v in res.space.settings[row["pick"]].items()}
        rows += part
    return Agreement(rows=rows, objectives=objectives, target=target, sweeps=results)


def agreement(recordings: Sequence, space, *, config, robot=None, objectives: Optional[Sequence[str]] = None,
              target: Target = Target(), options=None, progress: bool = False) -> Agreement:
    """Sweep ``space`` over each recording of ``recordings`` (with ground truth; one
    ``tune.sweep`` each, so recordings of different camera rigs mix; a recording may also be
    a zero-argument callable returning one, loaded only when its turn comes) and compare each
    objective's pick with the truth-best (:func:`agreement_of`)."""
    from .sweep import sweep

    results = []
    for rec in recordings:
        rec = rec() if callable(rec) else rec
        results.append(sweep([rec], space, config=config, robot=robot, options=options, progress=progress))
        del rec
    return agreement_of(results, objectives, target)


# --------------------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------------------


def _f(v, spec: str) -> str:
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def format_agreement(ag: Agreement) -> str:
    """The table as text: per recording and objective the pick's and the truth-best's
    velocity RMSE and IDF1, their ratio / gap and pass or fail; then a line per objective."""
    t = ag.target
    head = (f"{'recording':<12}{'objective':<12}{'pick':>5}{'vel_rmse':>10}{'best':>9}{'ratio':>8}"
            f"{'idf1':>8}{'best':>8}{'gap':>8}  result")
    lines = [head]
    for r in ag.rows:
        verdict = "pass" if r["passed"] else "FAIL (" + ", ".join(
            n for n, ok in (("velocity", r["velocity_ok"]), ("idf1", r["idf1_ok"])) if not ok) + ")"
        lines.append(f"{r['recording']:<12}{r['objective']:<12}{r['pick']:>5}{_f(r['velocity_rmse'], '.4f'):>10}"
                     f"{_f(r['best_velocity_rmse'], '.4f'):>9}{_f(r['velocity_ratio'], '.3f'):>8}"
                     f"{_f(r['idf1'], '.4f'):>8}{_f(r['best_idf1'], '.4f'):>8}{_f(r['idf1_gap'], '.4f'):>8}  {verdict}")
    lines.append(f"\ntarget: velocity RMSE <= {1 + t.velocity:.2f} x the truth-best's, IDF1 >= the truth-best's "
                 f"- {t.idf1:g} (each truth-best the best any setting reaches on the recording)")
    for o, s in ag.summary.items():
        lines.append(f"{o:<12} passes on {s['passed']}/{s['of']}; worst velocity ratio "
                     f"{_f(s['worst_velocity_ratio'], '.3f')}, worst IDF1 gap {_f(s['worst_idf1_gap'], '.4f')}"
                     + (f"; fails on {', '.join(s['failed'])}" if s["failed"] else ""))
    lines.append(f"best label-free objective: {ag.best_objective}")
    return "\n".join(lines)


def plot_agreement(ag: Agreement, path) -> str:
    """Two panels, one group of bars per recording and a bar per objective: the pick's
    velocity RMSE over the truth-best's (the target's line at ``1 + velocity``) and the
    pick's IDF1 gap to the truth-best's (line at ``idf1``). Written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["recording"] for r in ag.rows))
    objs = [*ag.objectives, "truth"]
    cell = {(r["recording"], r["objective"]): r for r in ag.rows}
    x = np.arange(len(names))
    w = 0.8 / len(objs)
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.1 * len(names) + 2), 6), sharex=True)
    for panel, (ax, key, line, label) in enumerate(zip(
            axes, ("velocity_ratio", "idf1_gap"), (1 + ag.target.velocity, ag.target.idf1),
            ("velocity RMSE: pick / truth-best", "IDF1: truth-best - pick"))):
        for j, o in enumerate(objs):
            v = [cell[(n, o)][key] if (n, o) in cell else np.nan for n in names]
            ax.bar(x + (j - (len(objs) - 1) / 2) * w, v, w, label=o, hatch="//" if o == "truth" else None)
        ax.axhline(line, color="k", ls="--", lw=1)
        ax.set_ylabel(label, fontsize=9)
        if panel == 0:
            ax.set_yscale("log")
            ax.legend(fontsize=8, ncol=len(objs), loc="upper left")
    axes[-1].set_xticks(x, names, rotation=30, ha="right")
    axes[0].set_title("each objective's pick vs the truth-best (dashed: the target"
                      + (f"; {len(ag.sweeps[0].space)} settings)" if ag.sweeps else ")"), fontsize=10)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return str(path)


def write_agreement(ag: Agreement, out) -> list:
    """``agreement.csv``, ``agreement.json`` and ``agreement.png`` under ``out`` (created),
    each written atomically; returns the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv, js, png = (out / n for n in AGREEMENT_FILES)
    write_atomic(csv, lambda tmp: ag.table.to_csv(tmp, index=False))
    body = json.dumps(ag.to_json(), indent=2, allow_nan=False)
    write_atomic(js, lambda tmp: tmp.write_text(body))
    plot_agreement(ag, png)
    return [str(csv), str(js), str(png)]


# --------------------------------------------------------------------------------------
# Command line: jaxtrack agreement
# --------------------------------------------------------------------------------------


def _run(args, space, settings, robot) -> Agreement:
    """The study of ``jaxtrack agreement``: each recording loaded (simulated) when its turn comes."""
    from .cli import source_name
    from .sweep import load_recordings

    def loader(src):
        def load():
            rec = load_recordings([src], robot=robot, progress=not args.json)[0]
            rec.meta["name"] = source_name(src)
            return rec
        return load

    return agreement([loader(s) for s in args.recordings], space, config=settings.config, robot=robot,
                     progress=not args.json)


def main(args) -> int:
    """Run ``jaxtrack agreement`` for parsed ``args`` (see the module docstring); returns 0."""
    from ..config import config_files
    from ..io.files import check_outputs
    from .cli import base_inputs

    check_outputs({"RECORDINGS": [r for r in args.recordings if Path(r).exists()],
                   "--space": args.space if Path(args.space).exists() else None,
                   "--config": config_files(args.config)},
                  {"--out": [Path(args.out) / n for n in AGREEMENT_FILES]})
    t0 = time.perf_counter()
    settings, space, robot = base_inputs(args.config, args.space)
    ag = _run(args, space, settings, robot)
    wall = time.perf_counter() - t0
    files = write_agreement(ag, args.out)
    if args.json:
        print(json.dumps(jsonsafe.tree({**ag.to_json(), "settings": len(space), "wall_s": wall, "files": files}),
                         indent=2, allow_nan=False))
        return 0
    print(format_agreement(ag))
    sweep_s = sum(r.timing["perception_s"] + r.timing["sweep_s"] for r in ag.sweeps)
    print(f"\n{len(space)} settings x {len(ag.sweeps)} recordings in {wall:.0f} s (loading / simulating included; "
          f"perception + sweep {sweep_s:.0f} s, compile {sum(r.timing['compile_s'] for r in ag.sweeps):.0f} s)")
    print(f"wrote {', '.join(files)}")
    return 0
