"""The sweep driver of ``jaxtrack tune``: recordings, grouping, chunking to a memory
budget, gathering across processes, pooling and ranking (host side; the compiled code is in
:mod:`jaxtrack.tune.program`).

Program shape: recordings are padded to a common length ``T`` with a frame mask (padded
frames leave the tracker state unchanged and count for neither truth nor tracks) and to a
common object count ``O``; recordings whose sizes differ so much that padding would waste
more than ``PAD_WASTE`` run as separate groups (:func:`group_recordings`), one program each.

Memory: the settings axis is cut into chunks of equal size (the last one padded with copies
of the last setting), so one compilation serves every chunk. The chunk size is chosen to a
memory budget (``SweepOptions.memory_budget`` bytes; default :func:`default_memory_budget`):
a first guess from the bytes of one setting's per-frame scan outputs and scoring temporaries
(:func:`guess_bytes`, analytic), then the program is compiled and
``compiled.memory_analysis()`` (arguments + outputs + temporaries) is checked; if it exceeds
the budget the chunk shrinks in proportion and the program is compiled again.
``SweepResult.memory`` reports the budget, the chunk size and the measured bytes per setting.

Several processes: after :func:`init_distributed`, ``jax.devices()`` holds every device of
every process; the counts of each chunk are gathered to every process
(``multihost_utils.process_allgather``), so every process holds the same table.

Scores: the host turns each (setting, recording)'s counts into additive totals
(:func:`jaxtrack.metrics.mot_totals`) and scores (:func:`jaxtrack.metrics.mot_scores`).
Over several recordings the ranking uses, per ``SweepOptions.rank_by``:

* ``"mean"`` (default): each rate (MOTA, IDF1, MOTP, velocity RMSE) computed per recording
  and averaged over the recordings, so every recording weighs the same whatever its number
  of objects and frames; a recording where a rate is undefined for every setting (no
  objects, nothing matched by anyone) is left out of that rate's mean, and a setting whose
  rate is undefined on a recording that others score on has no mean (NaN, ranked last).
* ``"pooled"``: the totals summed over the recordings, then scored once (CLEAR MOT's
  pooling: the recording with most objects decides).

Counts (ID switches, false positives, misses, fragmentations) are summed in both modes.
The label-free objectives (:mod:`jaxtrack.tune.objectives`: ``nll``, ``nis_dev``,
``pred_err``, ``stability`` ...) are rates: averaged per recording under ``"mean"``, scored
from the summed totals under ``"pooled"``. Recordings without ground truth can be swept
when the ranking uses only label-free objectives (``SweepOptions.objective``); the MOT
scores are then reported over the recordings that have truth (NaN when none has).
Ranking is lexicographic over the space's ``rank`` list; MOTA and IDF1 closer than
``RANK_TOL`` tie (so e.g. IDF1 0.9991 vs 0.9993 is decided by the next metric); NaN ranks
last.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import jax
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from .. import metrics
from ..capacity import fit_config, pad_last, recording_name, stacked_frames
from ..dataset import Recording
from ..errors import UsageError
from ..types import Config, Params
from . import objectives as obj
from . import program as prog
from .space import LABEL_FREE, RANK_METRICS, SearchSpace, perception_fields, touches_perception

__all__ = ["RANK_BY", "RANK_TOL", "PAD_WASTE", "SweepOptions", "SweepResult", "sweep", "load_recordings",
           "group_recordings", "default_memory_budget", "init_distributed", "aggregate", "rank_order"]

#: how scores over several recordings are combined for ranking (see the module docstring).
RANK_BY = ("mean", "pooled")
#: MOTA / IDF1 values closer than this tie in the ranking.
RANK_TOL = 1e-3
#: recordings are vmapped together while padding them to a common length and object count
#: costs at most this factor over their own sizes; beyond it they run as separate programs.
PAD_WASTE = 1.3
#: rates averaged per recording under ``rank_by="mean"``; every other score is a count.
_RATES = ("mota", "idf1", "motp", "velocity_rmse")
#: compiled sweep programs of this process, keyed by kind, config, scoring options, devices
#: and the input shapes (a notebook or test that sweeps again at the same sizes reuses them).
_COMPILED: dict = {}


@dataclass(frozen=True)
class SweepOptions:
    """How :func:`sweep` runs.

    Attributes:
      memory_budget: bytes per chunk (None: :func:`default_memory_budget`).
      reuse: force perception reuse on/off (None: on unless a perception field is swept or
        the space says ``perception_reuse: false``).
      devices: devices to shard the settings axis over (None: ``jax.devices()``, i.e. all
        devices of all processes).
      min_visible: points an object must show to count (``jaxtrack.metrics.truth_mask``).
      rank_by: ``"mean"`` or ``"pooled"`` (see the module docstring).
      objective: a label-free objective (``"nll"``, ``"nis"``, ``"prediction"``,
        ``"lead"``, ``"stability"``; :data:`jaxtrack.tune.objectives.OBJECTIVES`) that replaces the
        space's ``rank``; None keeps it.
    """

    memory_budget: Optional[int] = None
    reuse: Optional[bool] = None
    devices: Optional[Sequence] = None
    min_visible: int = metrics.DEFAULT_MIN_VISIBLE
    rank_by: str = "mean"
    objective: Optional[str] = None


@dataclass
class SweepResult:
    """What :func:`sweep` returns.

    Attributes:
      space: the SearchSpace; names: recording names (R); config: the Config used.
      groups: list of (recording indices, MOTCounts as numpy with leading (S, Rg)), one per
        group of recordings vmapped together (:func:`group_recordings`); ``counts`` is the
        MOTCounts when there is a single group.
      per_recording: dict metric -> (S, R) array: ``metrics.mot_scores`` and the
        ``metrics.mot_totals`` of every (setting, recording).
      scores: dict metric -> (S,) the training recordings' scores the ranking uses
        (``rank_by``); pooled: the same, pooled (CLEAR MOT's pooling), whatever ``rank_by``.
      order: (S,) setting indices, best first.
      train: (R,) bool recordings the ranking uses (False = held out).
      heldout: the held-out recordings' scores (``rank_by``), empty without any.
      table: pandas DataFrame, ranked.
      timing: seconds (perception, sweep, compile, per chunk) and settings/s.
      memory: budget, chunk, devices, measured bytes per chunk and per setting.
      mode: "track" (perception reused) or "full"; rank_by: "mean" or "pooled".
      has_truth: (R,) bool, the recordings with ground truth (the MOT scores come from them).
      labelfree: list of (recording indices, LabelFreeCounts (S, Rg)) per group.
    """

    space: SearchSpace
    names: list
    config: Config
    groups: list
    per_recording: dict
    scores: dict
    pooled: dict
    order: np.ndarray
    train: np.ndarray
    table: Any
    timing: dict
    memory: dict
    mode: str
    rank_by: str = "mean"
    heldout: dict = field(default_factory=dict)
    has_truth: Optional[np.ndarray] = None
    labelfree: list = field(default_factory=list)

    @property
    def counts(self):
        """MOTCounts (S, R, ...) of the single group (several groups: see ``groups``)."""
        if len(self.groups) != 1:
            raise UsageError(f"recordings ran in {len(self.groups)} groups; use result.groups")
        return self.groups[0][1]

    @property
    def best(self) -> int:
        return int(self.order[0])

    @property
    def best_params(self) -> Params:
        return self.space.setting_params(self.best)

    def scores_on(self, sel) -> dict:
        """(S,) scores over the recordings selected by ``sel`` ((R,) bool), per ``rank_by``."""
        return aggregate(self.per_recording, np.asarray(sel, bool), self.rank_by, self.has_truth)


# --------------------------------------------------------------------------------------
# Scores and ranking
# --------------------------------------------------------------------------------------


def _mean_rate(v: np.ndarray) -> np.ndarray:
    """(S, R) per-recording rate -> (S,) mean over the recordings where some setting has a
    finite value (NaN for a setting without a value on one of them)."""
    keep = np.isfinite(v).any(axis=0)
    if not keep.any():
        return np.full(v.shape[0], np.nan)
    return v[:, keep].mean(axis=1)


def aggregate(per: dict, sel: np.ndarray, how: str = "mean", truth: Optional[np.ndarray] = None) -> dict:
    """Per-(setting, recording) totals and scores (``SweepResult.per_recording``) -> (S,)
    scores over the recordings ``sel`` ((R,) bool): ``how="pooled"`` scores the summed totals
    (``metrics.mot_scores``), ``"mean"`` replaces the rates by their per-recording means.
    ``truth`` ((R,) bool, default all): the recordings with ground truth, the only ones the
    MOT scores use."""
    if how not in RANK_BY:
        raise UsageError(f"rank_by must be one of {RANK_BY}, got {how!r}")
    sel = np.asarray(sel, bool)
    mot_sel = sel if truth is None else sel & np.asarray(truth, bool)
    pooled = metrics.mot_scores({k: np.asarray(per[k])[:, mot_sel].sum(axis=1) for k in metrics.MOT_TOTALS})
    if not mot_sel.any():
        pooled.update({k: np.full(len(pooled["mota"]), np.nan) for k in _RATES})
    labelfree = all(k in per for k in obj.LABELFREE_TOTALS)   # MOT-only tables (tests, old results) have none
    if labelfree:
        pooled.update(obj.labelfree_scores({k: np.asarray(per[k])[:, sel].sum(axis=1) for k in obj.LABELFREE_TOTALS}))
    if how == "mean":
        pooled.update({k: _mean_rate(np.asarray(per[k], np.float64)[:, mot_sel]) for k in _RATES})
        if labelfree:
            pooled.update({k: _mean_rate(np.asarray(per[k], np.float64)[:, sel]) for k in obj.LABELFREE_RATES})
    return pooled


def rank_order(scores: dict, rank: Sequence[str]) -> np.ndarray:
    """(S,) setting indices, best first: lexicographic over ``rank`` (see the module docstring)."""
    keys = []
    for r in reversed(rank):  # np.lexsort: last key is primary
        v = np.asarray(scores[r], np.float64)
        v = np.where(np.isfinite(v), v, -np.inf if RANK_METRICS[r] else np.inf)
        q = np.round(v / RANK_TOL) if r in ("idf1", "mota") else v
        keys.append(-q if RANK_METRICS[r] else q)
    return np.lexsort(keys)


# --------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------


def load_recordings(sources: Sequence, robot=None, seed: int = 0, progress: bool = False,
                    need_truth: bool = True) -> list:
    """Scenario names / YAML paths (simulated) or ``.mcap`` paths -> list of Recording.

    Recordings (``Recording`` objects) pass through. With ``need_truth`` every recording must
    carry ground truth (ranking by MOT scores); without, recordings without it are kept
    (label-free objectives).
    """
    out = []
    for src in sources:
        if isinstance(src, Recording):
            rec = src
        elif str(src).endswith(".mcap") or Path(str(src)).is_dir():
            from ..io import read_recording

            if not Path(str(src)).exists():
                raise FileNotFoundError(f"recording {src!r} not found")
            rec = read_recording(str(src), robot)
            rec.meta.setdefault("name", Path(str(src)).stem)
        else:
            from ..sim.simulate import simulate

            rec = simulate(src, robot=robot, seed=seed, progress=progress)
            rec.meta.setdefault("name", str(rec.meta.get("scenario", src)))
        if rec.truth is None and need_truth:
            raise UsageError(f"recording {recording_name(rec, src)!r} has no ground truth: tuning needs it "
                             "(simulate a scenario or record with jaxtrack.io.write_recording(truth=...))")
        out.append(rec)
    return out


def score_inputs(recs: Sequence[Recording], min_visible: int) -> prog.ScoreInputs:
    """Ground truth of the recordings padded to (R, T, O) as numpy."""
    t = max(len(r) for r in recs)
    o = max([1] + [len(r.truth.ids) for r in recs if r.truth is not None])  # no truth: one object that never counts
    R = len(recs)
    out = prog.ScoreInputs(np.zeros((R, t), bool), np.zeros((R, t), np.float32), np.zeros((R, t, o, 3), np.float32),
                           np.zeros((R, t, o), bool), np.zeros((R, t, o, 3), np.float32))
    for i, r in enumerate(recs):
        n = len(r)
        out.mask[i, :n] = True
        out.stamps[i] = pad_last(np.asarray(r.stamps, np.float32), t)
        if r.truth is None:
            continue
        k = len(r.truth.ids)
        pos, valid = metrics.truth_mask(r.truth, "visible_centroid", min_visible)
        out.gt_pos[i, :n, :k] = np.nan_to_num(pos)
        out.gt_valid[i, :n, :k] = valid
        out.gt_vel[i, :n, :k] = np.nan_to_num(np.asarray(r.truth.velocity, np.float32))
    return out


def group_recordings(recs: Sequence[Recording]) -> list:
    """Partition recording indices into groups vmapped together (padded to a common T and O).

    Cost of a recording ~ T x (O + 1); recordings sorted by cost join the current group
    while the padded cost ``n * max T * (max O + 1)`` stays within ``PAD_WASTE`` x the sum of
    their own costs. Groups come out in recording order."""
    cost = [(len(r), (len(r.truth.ids) if r.truth is not None else 1) + 1) for r in recs]
    order = sorted(range(len(recs)), key=lambda i: cost[i][0] * cost[i][1])
    groups, cur = [], []
    for i in order:
        cand = cur + [i]
        t, o = max(cost[j][0] for j in cand), max(cost[j][1] for j in cand)
        if cur and len(cand) * t * o > PAD_WASTE * sum(cost[j][0] * cost[j][1] for j in cand):
            groups.append(sorted(cur))
            cand = [i]
        cur = cand
    groups.append(sorted(cur))
    return sorted(groups)


# --------------------------------------------------------------------------------------
# Memory
# --------------------------------------------------------------------------------------


def default_memory_budget() -> int:
    """Bytes one chunk may use: $JAXTRACK_TUNE_MEMORY (e.g. ``2e9`` or ``2GB``), else half
    of an accelerator's memory limit, else 1/4 of the host RAM capped at 4 GB."""
    env = os.environ.get("JAXTRACK_TUNE_MEMORY")
    if env:
        m = re.match(r"^\s*([\d.eE+]+)\s*([kKmMgG]?)[bB]?\s*$", env)
        if not m:
            raise UsageError(f"JAXTRACK_TUNE_MEMORY={env!r}: expected bytes such as 2e9 or 2GB")
        return int(float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6, "g": 1e9}[m.group(2).lower()])
    dev = jax.local_devices()[0]
    if dev.platform != "cpu":
        try:
            return int(dev.memory_stats()["bytes_limit"] * 0.5)
        except Exception:  # pragma: no cover - backend without stats
            pass
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        ram = 8e9
    return int(min(ram / 4, 4e9))


def guess_bytes(config: Config, shape: tuple, track_only: bool) -> int:
    """First guess of one setting's bytes for ``shape = (R, T, O)``: its per-frame scan
    outputs (track table fields the score reads, M slots) and clear_mot_jax's per-frame
    co-occurrence (O x ID_CAPACITY), doubled for temporaries; the full step adds the
    per-point working set of perception."""
    R, T, O = shape
    per_frame = config.max_tracks * (3 + 3 + 1 + 1 + 1 + 1) * 4 + O * prog.ID_CAPACITY * 4 + O * 64
    b = 2 * R * T * per_frame
    if not track_only:
        b += R * config.total_points * 64
    return int(b)


def _round_chunk(c: int, S: int, ndev: int) -> int:
    """Chunk size: a multiple of the device count, no larger than needed for S settings."""
    need = math.ceil(S / ndev) * ndev
    c = min(int(c), need)
    return max(ndev, (c // ndev) * ndev)


# --------------------------------------------------------------------------------------
# One group of recordings
# --------------------------------------------------------------------------------------


@dataclass
class _Plan:
    """What every group of one sweep shares."""

    space: SearchSpace
    config: Config
    robot: Any
    kind: str
    mesh: Any
    budget: int
    min_visible: int
    timing: dict
    bar: Any = None


def _group_inputs(recs, plan: _Plan) -> tuple:
    """The program's per-recording inputs (numpy, stacked over the group's recordings)."""
    truth = score_inputs(recs, plan.min_visible)
    T = truth.mask.shape[1]
    if plan.kind == "track":
        t_p = time.perf_counter()
        base = plan.space.setting_params(0)
        tables = [(*prog.perceive_recording(base, r, config=plan.config, robot=plan.robot, t=T, cache=_COMPILED),
                   prog.camera_view(r, T, plan.config)) for r in recs]
        plan.timing["perception_s"] += time.perf_counter() - t_p
        return (jax.tree_util.tree_map(lambda *a: np.stack(a), *tables), truth)
    frames = [stacked_frames(r, T, plan.config.max_points) for r in recs]
    return (jax.tree_util.tree_map(lambda *a: np.stack(a), *frames), plan.robot, truth)


def _compile_to_budget(plan: _Plan, gdata, shape: tuple):
    """Compile the program for a chunk size that fits the memory budget -> (compiled, memory)."""
    space, mesh, S = plan.space, plan.mesh, len(plan.space)
    ndev = mesh.devices.size
    shard = NamedSharding(mesh, P("settings"))
    scoring = prog.Scoring(space.threshold, space.settle)
    fn = prog.program(plan.kind, plan.config, scoring, mesh)
    guess = guess_bytes(plan.config, shape, plan.kind == "track")
    chunk = _round_chunk(max(1, plan.budget // max(guess, 1)), S, ndev)
    for _ in range(4):
        tc = time.perf_counter()
        ptmp = prog.to_global(jax.tree_util.tree_map(lambda a, c=chunk: np.repeat(a[:1], c, 0), space.params), shard)
        key = (plan.kind, plan.config, scoring, tuple(d.id for d in mesh.devices.flat),
               jax.tree_util.tree_structure((ptmp, gdata)),
               tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves((ptmp, gdata))))
        compiled = _COMPILED.get(key)
        if compiled is None:
            compiled = _COMPILED[key] = fn.lower(ptmp, *gdata).compile()
        plan.timing["compile_s"] += time.perf_counter() - tc
        measured = prog.compiled_bytes(compiled)
        if measured <= plan.budget or chunk <= ndev:
            break
        chunk = _round_chunk(max(ndev, int(chunk * plan.budget / measured * 0.9)), S, ndev)
    memory = dict(budget_bytes=plan.budget, chunk=chunk, devices=ndev, processes=jax.process_count(),
                  compiled_bytes=measured, per_setting_bytes=(measured / chunk if measured else None),
                  guess_per_setting_bytes=guess)
    return compiled, memory


def _run_chunks(plan: _Plan, compiled, gdata, chunk: int):
    """Every settings chunk through the compiled program -> (MOTCounts, LabelFreeCounts)
    (S, Rg, ...) numpy."""
    from jax.experimental import multihost_utils

    S = len(plan.space)
    shard = NamedSharding(plan.mesh, P("settings"))
    parts = []
    t_s = time.perf_counter()
    for i0 in range(0, S, chunk):
        idx = np.minimum(np.arange(i0, i0 + chunk), S - 1)
        pc = prog.to_global(jax.tree_util.tree_map(lambda a, ix=idx: np.asarray(a)[ix], plan.space.params), shard)
        tc = time.perf_counter()
        out = compiled(pc, *gdata)
        if jax.process_count() > 1:
            out = multihost_utils.process_allgather(out, tiled=True)
        else:
            out = jax.device_get(out)
        plan.timing["chunks"].append(time.perf_counter() - tc)
        n = min(chunk, S - i0)
        parts.append(jax.tree_util.tree_map(lambda a, n=n: np.asarray(a)[:n], out))
        if plan.bar is not None:
            plan.bar.update(n)
    plan.timing["sweep_s"] += time.perf_counter() - t_s
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)


def _run_group(recs, plan: _Plan):
    """One group of recordings through every settings chunk -> ((MOTCounts, LabelFreeCounts)
    (S, Rg, ...), memory)."""
    data = _group_inputs(recs, plan)
    gdata = prog.to_global(data, NamedSharding(plan.mesh, P()))
    truth = data[-1]
    compiled, memory = _compile_to_budget(plan, gdata, (len(recs),) + truth.gt_valid.shape[1:])
    return _run_chunks(plan, compiled, gdata, memory["chunk"]), memory


# --------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------


def _use_track(space: SearchSpace, reuse: Optional[bool]) -> bool:
    """Whether perception runs once for all settings (see ``SweepOptions.reuse``)."""
    can_reuse = not touches_perception(space.keys)
    use = (space.perception_reuse and can_reuse) if reuse is None else bool(reuse)
    if use and not can_reuse:
        raise UsageError(f"perception reuse requested but the space sweeps perception fields "
                         f"{perception_fields(space.fields)}")
    return use


def _train_mask(names: list, holdout: Sequence[str]) -> np.ndarray:
    missing = [h for h in holdout if h not in names]
    if missing:
        raise UsageError(f"held-out recording(s) {missing} not among the recordings {names}")
    train = np.array([n not in holdout for n in names])
    if not train.any():
        raise UsageError("every recording is held out: nothing left to tune on")
    return train


def _per_recording(group_counts: list, labelfree: list, S: int, R: int, log_v: float) -> dict:
    """Per-group MOTCounts and LabelFreeCounts -> dict metric -> (S, R): totals and scores
    of every pair (MOT and label-free)."""
    totals = {k: np.zeros((S, R), np.asarray(v).dtype) for k, v in metrics.mot_totals(
        jax.tree_util.tree_map(lambda a: a[:1, :1], group_counts[0][1])).items()}
    totals.update({k: np.zeros((S, R)) for k in obj.LABELFREE_TOTALS})
    for (g, counts), (_, lf) in zip(group_counts, labelfree):
        for k, v in {**metrics.mot_totals(counts), **obj.labelfree_totals(lf, log_v)}.items():
            totals[k][:, g] = v
    return {**totals, **metrics.mot_scores(totals), **obj.labelfree_scores(totals)}


def _ranked_space(space: SearchSpace, objective: Optional[str], recs: Sequence[Recording], names: list,
                  train: np.ndarray) -> SearchSpace:
    """The space ranked by ``objective`` (or its own ``rank``), checked against the truth
    the training recordings have."""
    if objective is not None:
        if objective not in obj.OBJECTIVES:
            raise UsageError(f"objective must be one of {list(obj.OBJECTIVES)}, got {objective!r}")
        space = dataclasses.replace(space, rank=tuple(obj.OBJECTIVES[objective]))
    need = [r for r in space.rank if r not in LABEL_FREE]
    blind = [n for n, r, t in zip(names, recs, train) if t and r.truth is None]
    if need and blind:
        raise UsageError(f"recording(s) {blind} have no ground truth, so they cannot be ranked by {need}: "
                         f"rank by a label-free objective ({' | '.join(obj.OBJECTIVES)})")
    return space


def sweep(recordings: Sequence[Recording], space: SearchSpace, *, config: Config, robot=None,
          holdout: Sequence[str] = (), options: Optional[SweepOptions] = None, progress: bool = False) -> SweepResult:
    """Evaluate every setting of ``space`` on every recording; see the module docstring.

    Args:
      recordings: Recordings (see :func:`load_recordings`); with ``truth`` unless the
        ranking is label-free.
      space: the settings (their ``params`` carry the base params for unswept fields).
      config: static Config (its frame shape is fitted to the recordings).
      robot: Robot for the self-filter (None: none).
      holdout: recording names scored but not used for ranking.
      options: :class:`SweepOptions` (memory budget, perception reuse, devices, ranking).
      progress: tqdm bar (settings/s) on process 0.
    """
    from .report import ranked_table

    opts = options or SweepOptions()
    t0 = time.perf_counter()
    recs = list(recordings)
    if not recs:
        raise UsageError("sweep needs at least one recording")
    if opts.rank_by not in RANK_BY:
        raise UsageError(f"rank_by must be one of {RANK_BY}, got {opts.rank_by!r}")
    config = fit_config(config, recs)
    names = [recording_name(r, f"rec{i}") for i, r in enumerate(recs)]
    train = _train_mask(names, holdout)
    space = _ranked_space(space, opts.objective, recs, names, train)
    kind = "track" if _use_track(space, opts.reuse) else "full"
    timing: dict = {"perception_s": 0.0, "compile_s": 0.0, "sweep_s": 0.0, "chunks": []}
    plan = _Plan(space, config, robot, kind, prog.mesh_of(opts.devices),
                 default_memory_budget() if opts.memory_budget is None else int(opts.memory_budget),
                 opts.min_visible, timing)
    if kind == "track":  # compile perception first, so that perception_s is run time only
        t_c = time.perf_counter()
        fr0 = jax.tree_util.tree_map(lambda a: np.asarray(a)[np.zeros(prog.PERCEPTION_CHUNK, int)],
                                     stacked_frames(recs[0], len(recs[0]), config.max_points))
        prog.compiled_perception(space.setting_params(0), fr0, robot, config, _COMPILED)
        timing["perception_compile_s"] = time.perf_counter() - t_c
    groups = group_recordings(recs)
    if progress and jax.process_index() == 0:
        from tqdm.auto import tqdm

        # counts settings x recording groups (one group: plain settings/s)
        plan.bar = tqdm(total=len(space) * len(groups), desc="tune", unit="setting", file=sys.stderr)
    group_counts, labelfree, memory = [], [], None
    for g in groups:
        (counts, lf), mem = _run_group([recs[i] for i in g], plan)
        group_counts.append((list(g), counts))
        labelfree.append((list(g), lf))
        memory = mem if memory is None else dict(memory, chunk=min(memory["chunk"], mem["chunk"]),
                                                 compiled_bytes=max(memory["compiled_bytes"], mem["compiled_bytes"]))
    if plan.bar is not None:
        plan.bar.close()
    memory["groups"] = [[names[i] for i in g] for g in groups]
    per = _per_recording(group_counts, labelfree, len(space), len(recs), obj.log_volume(config))
    timing["total_s"] = time.perf_counter() - t0
    timing["settings_per_s"] = len(space) / max(timing["sweep_s"] + timing["perception_s"], 1e-9)
    has_truth = np.array([r.truth is not None for r in recs])
    if not has_truth.all():  # no truth: no MOT score (the rates; the counts are kept)
        for k in _RATES + ("idp", "idr"):
            per[k] = np.where(has_truth[None, :], per[k], np.nan)
    scores = aggregate(per, train, opts.rank_by, has_truth)
    order = rank_order(scores, space.rank)
    res = SweepResult(space=space, names=names, config=config, groups=group_counts, per_recording=per,
                      scores=scores, pooled=aggregate(per, train, "pooled", has_truth), order=order, train=train, table=None,
                      timing=timing, memory=memory, mode=kind, rank_by=opts.rank_by,
                      has_truth=has_truth, labelfree=labelfree)
    if (~train).any():
        ho = res.scores_on(~train)
        res.heldout = {k: ho[k] for k in ("mota", "idf1", "num_switches", "velocity_rmse", *obj.LABELFREE_SCORES)}
    res.table = ranked_table(res)
    return res


# --------------------------------------------------------------------------------------
# Multi-process
# --------------------------------------------------------------------------------------


def init_distributed() -> bool:
    """``jax.distributed.initialize`` from the environment, when asked for.

    Reads ``JAXTRACK_COORDINATOR`` (``host:port`` of process 0), ``JAXTRACK_NUM_PROCESSES``
    and ``JAXTRACK_PROCESS_ID``; without them, nothing happens (returns False) unless
    ``JAXTRACK_DISTRIBUTED=auto``, which calls ``jax.distributed.initialize()`` with no
    arguments (cluster auto-detection: SLURM, Open MPI, Kubernetes...). On CPU the
    collectives are gloo (``jax_cpu_collectives_implementation``). Must run before any other
    JAX call of the process.
    """
    coord = os.environ.get("JAXTRACK_COORDINATOR")
    if coord:
        n = int(os.environ["JAXTRACK_NUM_PROCESSES"])
        pid = int(os.environ["JAXTRACK_PROCESS_ID"])
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=coord, num_processes=n, process_id=pid)
        return True
    if os.environ.get("JAXTRACK_DISTRIBUTED") == "auto":
        jax.distributed.initialize()
        return True
    return False
