"""``jaxtrack tune RECORDINGS... --space FILE [--config FILE] [--out DIR] [--holdout NAME]
[--rank-by mean|pooled] [--objective nll|nis|prediction|lead|stability] [--agreement] [--json]``.

Writes ``DIR/results.csv`` (ranked), ``DIR/best.yaml`` (the best setting as a tracker
config), ``DIR/mota_heatmap.png``, ``DIR/velocity_rmse.png`` (with ground truth),
``DIR/OBJECTIVE_heatmap.png`` (a label-free ranking) and ``DIR/results.json``. With
``--objective`` the recordings need no ground truth; where they have it, the MOT scores are
reported beside the objective (never used for the ranking). ``--agreement`` (recordings with
ground truth) adds, per recording, each label-free objective's pick against the truth-best
(:mod:`jaxtrack.tune.agreement`): printed as a table, in ``results.json`` under
``agreement``, and as ``DIR/agreement.csv``, ``DIR/agreement.json``, ``DIR/agreement.png``.
Setting 0 of the report is the base config (prepended to the space) so the table says how
much the sweep gains. The timing compares the sweep with one ordinary run of the first
recording (``single_run``; disable with JAXTRACK_TUNE_BASELINE=0). With several processes
(:func:`~jaxtrack.tune.sweep.init_distributed`) every process computes the same table and
only process 0 writes and prints.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import numpy as np

from .. import jsonsafe
from ..config import load_config
from ..errors import UsageError
from .agreement import AGREEMENT_FILES, agreement_of, format_agreement, write_agreement
from .objectives import OBJECTIVES
from .program import single_run
from .report import LABEL_FREE_TABLE, heatmap_metrics, score_dict, write_outputs
from .space import display_value, load_space, with_base
from .sweep import RANK_BY, SweepOptions, init_distributed, load_recordings, sweep

__all__ = ["main"]


def source_name(source) -> str:
    """A recording's name in the tables: an ``.mcap``'s stem, else the source as given."""
    s = str(source)
    return Path(s).stem if s.endswith(".mcap") else s


def base_inputs(config, space) -> tuple:
    """``--config`` and ``--space`` -> (settings, space with the base as setting 0, robot)."""
    settings = load_config(config)
    space = with_base(load_space(space, settings.params), settings.params)
    robot = None
    if settings.robot:
        from ..robot import load_robot

        robot = load_robot(settings.robot)
    return settings, space, robot


def _inputs(args, progress: bool):
    """(settings, space with the base as setting 0, robot, recordings, held-out names)."""
    settings, space, robot = base_inputs(args.config, args.space)
    sources = list(args.recordings)
    holdout = getattr(args, "holdout", None)
    if holdout and holdout not in sources:
        sources.append(holdout)
    recs = load_recordings(sources, robot=robot, progress=progress, need_truth=False)
    for r, s in zip(recs, sources):
        r.meta["name"] = source_name(s)
    return settings, space, robot, recs, [source_name(holdout)] if holdout else []


def _timing(res, recs, settings, robot) -> dict:
    timing = dict(res.timing)
    if os.environ.get("JAXTRACK_TUNE_BASELINE", "1") != "0":
        base = single_run(recs[0], settings.params, config=settings.config, robot=robot)
        timing["single_run_s"] = base["run_s"]
        timing["single_run_compile_s"] = base["compile_s"]
        timing["single_run_recording"] = res.names[0]
        timing["sweep_over_single_run"] = (timing["perception_s"] + timing["sweep_s"]) / base["run_s"]
    return timing


def _report(res, holdout: list, timing: dict, distributed: bool) -> dict:
    space, best, train = res.space, res.best, res.train
    report = {
        "recordings": res.names, "held_out": holdout, "settings": len(space), "swept": list(space.keys),
        "mode": res.mode, "rank": list(space.rank),
        "ground_truth": [n for n, t in zip(res.names, res.has_truth) if t], "rank_by": res.rank_by, "timing": timing, "memory": res.memory,
        "devices": res.memory["devices"], "processes": jax.process_count(), "distributed": distributed,
        "best": {"setting": best, "values": {k: display_value(v) for k, v in space.settings[best].items()},
                 "train": score_dict(res, best, train)},
        "base": {"setting": 0, "train": score_dict(res, 0, train)},
        "table": res.table.head(20).to_dict(orient="records"),
    }
    if holdout:
        report["best"]["held_out"] = score_dict(res, best, ~train)
        report["base"]["held_out"] = score_dict(res, 0, ~train)
    return jsonsafe.tree(report)


def _agreement(res, report: dict):
    """The objectives' picks against the truth-best (``--agreement``), into ``report``."""
    if not res.has_truth.any():
        raise UsageError("--agreement compares with the ground truth, and no recording has any")
    ag = agreement_of(res)
    report["agreement"] = ag.to_json()
    return ag


def _fmt(v) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4g}"


def _has_truth(res) -> bool:
    return bool(np.any(res.has_truth & res.train))


def _print_summary(res, report: dict) -> None:
    space, timing = res.space, report["timing"]
    mot = ["mota", "idf1", "num_switches", "velocity_rmse"] if _has_truth(res) else []
    lf = [k for k in space.rank if k in LABEL_FREE_TABLE]
    shown = ("nll", "matched_fraction", "nis_dev", "nis_in_band", "pred_err", "lead_err", "stability")
    lf += [k for k in shown if k not in lf] if lf else []
    cols = ["rank", "setting", *space.keys, *mot, *lf]
    print(res.table[cols].head(15).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\n{len(space)} settings x {len(res.names)} recordings in {timing['perception_s'] + timing['sweep_s']:.1f} s "
          f"({timing['settings_per_s']:.1f} settings/s, mode {res.mode}, chunk {res.memory['chunk']} on "
          f"{res.memory['devices']} device(s)); compile {timing['compile_s']:.1f} s; ranked by {res.rank_by}")
    if "single_run_s" in timing:
        print(f"one ordinary run of {timing['single_run_recording']}: {timing['single_run_s']:.2f} s -> the sweep "
              f"costs {timing['sweep_over_single_run']:.2f} runs")
    if not mot:
        print(f"no ground truth in the training recordings: ranked by the label-free {', '.join(space.rank)} only "
              "(MOT scores not available)")
    for part in ("train", "held_out"):
        if part in report["best"]:
            b, a = report["best"][part], report["base"][part]
            keys = [k for k in ("idf1", "velocity_rmse") if mot] + [k for k in space.rank if k in lf]
            print(f"{part}: best " + " ".join(f"{k} {_fmt(b[k])}" for k in keys) + " | base "
                  + " ".join(f"{k} {_fmt(a[k])}" for k in keys))
    print(f"wrote {', '.join(report['files'])}")


def main(args) -> int:
    """Run ``jaxtrack tune`` for parsed ``args`` (see the module docstring); returns 0."""
    distributed = init_distributed()
    lead = jax.process_index() == 0
    quiet = bool(getattr(args, "json", False))
    rank_by = getattr(args, "rank_by", None) or "mean"
    if rank_by not in RANK_BY:
        raise UsageError(f"--rank-by: must be one of {list(RANK_BY)}, got {rank_by!r}")
    from ..config import config_files
    from ..io.files import check_outputs

    objective = getattr(args, "objective", None)
    rank = OBJECTIVES[objective] if objective else ()
    agree = bool(getattr(args, "agreement", False))
    outputs = [Path(args.out) / n for n in ("results.csv", "best.yaml", "results.json",
                                            *(f for _, f in heatmap_metrics(rank, True)),
                                            *(AGREEMENT_FILES if agree else ()))] if args.out else []
    check_outputs({"RECORDINGS": [r for r in [*args.recordings, getattr(args, "holdout", None)] if r and Path(r).exists()],
                   "--space": args.space if Path(args.space).exists() else None, "--config": config_files(args.config)},
                  {"--out": outputs})
    settings, space, robot, recs, holdout = _inputs(args, progress=lead and not quiet)
    res = sweep(recs, space, config=settings.config, robot=robot, holdout=holdout,
                options=SweepOptions(rank_by=rank_by, objective=objective), progress=lead)
    report = _report(res, holdout, _timing(res, recs, settings, robot), distributed)
    ag = _agreement(res, report) if agree else None
    if not lead:
        return 0
    header = (f"jaxtrack tune: best of {len(space)} settings of {space.source}\n"
              f"recordings: {', '.join(res.names)}" + (f" (held out: {', '.join(holdout)})" if holdout else "")
              + f"; ranked by {', '.join(res.space.rank)} ({res.rank_by})\n" + ", ".join(f"{k}={v}" for k, v in report["best"]["train"].items()))
    if ag is not None:
        report["agreement"]["files"] = write_agreement(ag, args.out)
    write_outputs(res, report, settings, args.out, header)
    if quiet:
        print(json.dumps(report, indent=2))
    else:
        _print_summary(res, report)
        if ag is not None:
            print("\nagreement of the label-free objectives with the ground truth, per recording:")
            print(format_agreement(ag))
    return 0
