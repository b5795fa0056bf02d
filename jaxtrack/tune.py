"""Parameter tuning at scale: every setting of a search space scored against ground truth in
one compiled program, ``vmap`` over settings and recordings, ``lax.scan`` over frames.

::

    result = sweep(recordings, space, config=cfg, robot=robot)
    result.table          # pandas DataFrame, ranked, one row per setting
    result.best_params    # Params of the best setting

Program shape (DESIGN.md §2): recordings are padded to a common length ``T`` with a frame
mask (padded frames leave the tracker state unchanged and count for neither truth nor
tracks) and to a common object count ``O``; recordings whose sizes differ so much that
padding would waste more than ``PAD_WASTE`` run as separate groups
(:func:`group_recordings`), one program each. For a chunk of ``S`` settings the program
computes, for every (setting, recording), ``lax.scan`` of the tracker over the frames and
then :func:`jaxtrack.metrics.clear_mot_jax` on the track tables, returning only the
:class:`~jaxtrack.metrics.MOTCounts` (the track tables never leave the device). The host
turns the counts into MOTA, IDF1, ID switches and velocity RMSE
(:func:`jaxtrack.metrics.mot_summary`), pooled over the recordings.

Perception reuse: when no swept key is in the ``perception`` group of ``Params``
(the params only perception reads), perception (deprojection, cuts, self-filter, clustering)
runs once per frame — a jitted ``lax.map`` of :func:`jaxtrack.pipeline.perceive` in
fixed-size frame chunks, giving stacked ``ClusterTable`` s — and the swept program
``vmap`` s only :func:`jaxtrack.pipeline.track`. Otherwise every setting runs the full
fused step (:func:`jaxtrack.pipeline.run`), settings and recordings of a device's slice one
after the other (``lax.map``: batching the clustering would run all its size buckets).

Memory: the settings axis is cut into chunks of equal size (the last one padded with
copies of the last setting), so one compilation serves every chunk. The chunk size is
chosen to a memory budget (``memory_budget`` bytes; default :func:`default_memory_budget`):
a first guess from the bytes of one setting's per-frame scan outputs and scoring
temporaries (:func:`_guess_bytes`, analytic), then the program is compiled and ``compiled.memory_analysis()`` (arguments + outputs + temporaries)
is checked; if it exceeds the budget the chunk shrinks in proportion and the program is
compiled again. ``SweepResult.memory`` reports the budget, the chunk size and the measured
bytes per setting.

Scale-out: the settings axis is sharded over ``jax.devices()`` — every device of every
process once ``jax.distributed.initialize`` has run — with ``jax.shard_map`` over a 1-D
``Mesh`` named ``"settings"``: each device runs its slice of a chunk independently (no
collectives inside the loop), recordings and perception tables are replicated. The counts
are gathered to every process (``multihost_utils.process_allgather``), so every process
holds the same table; only process 0 writes files and prints. See :func:`init_distributed`.

Search space YAML (``configs/spaces/*.yaml``)::

    mode: grid                 # grid | random | list
    params:                    # grid: every combination
      d_th1: [0.05, 0.075, 0.1]
      r_diag: {low: 1.0e-4, high: 1.0, num: 5, log: true}   # logspace; a scalar fills (3,)
      "q_diag[3:]": [1.0, 10.0]                         # a slice of a vector param
    # random:  seed: 0, count: 64, params: {key: {low, high[, log][, int]} or {choices: [...]}}
    # list:    settings: [{d_th1: 0.075, r_diag: 1.0}, {...}]
    rank: [idf1, mota, velocity_rmse]   # optional ranking (see RANK_METRICS)
    perception_reuse: true              # optional; false forces the full step per setting

Keys are ``Params`` field names, optionally with a slice ``name[i]`` / ``name[i:j]`` of a
vector param. A scalar value fills the whole field (or slice); a list value must match its
shape. Every setting is validated by :func:`jaxtrack.config.parse_config` (errors name the
space file, the setting and the key).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import metrics, pipeline
from .config import (ConfigError, TrackerSettings, config_files, dump_config, load_config, params_to_dict,
                     parse_bytes, parse_config, read_yaml)
from .errors import UsageError
from .io.files import AtomicFile, check_outputs, write_text
from .types import TRACK_EMPTY, Config, GroundTruth, Params, Recording, TrackerState

__all__ = [
    "SPACE_MODES",
    "RANK_METRICS",
    "SearchSpace",
    "SweepResult",
    "load_space",
    "parse_space",
    "load_recordings",
    "touches_perception",
    "sweep",
    "single_run",
    "default_memory_budget",
    "init_distributed",
    "group_recordings",
    "toy_recording",
    "toy_config",
    "plot_heatmap",
    "main",
]

SPACE_MODES = ("grid", "random", "list")
#: metric -> True when higher is better. Ranking is lexicographic over the space's ``rank``
#: list; values closer than RANK_TOL count as ties (so e.g. IDF1 0.9991 vs 0.9993 is decided by
#: the next metric, velocity RMSE).
RANK_METRICS = {"idf1": True, "mota": True, "motp": False, "velocity_rmse": False, "num_switches": False,
                "num_false_positives": False, "num_misses": False, "num_fragmentations": False}
DEFAULT_RANK = ("idf1", "mota", "velocity_rmse")
RANK_TOL = 1e-3
#: frames per perception call (a static shape: one compilation for any recording length).
PERCEPTION_CHUNK = 64
#: co-occurrence width of clear_mot_jax (track ids are taken modulo it; overflow counted).
ID_CAPACITY = 512
_KEY_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(-?\d*)(?::(-?\d*))?\])?$")
_TOP_KEYS = ("mode", "params", "settings", "seed", "count", "rank", "perception_reuse", "name", "description",
             "threshold", "settle")


# --------------------------------------------------------------------------------------
# Search space
# --------------------------------------------------------------------------------------


@dataclass
class SearchSpace:
    """Settings to evaluate.

    Attributes:
      keys: swept keys as written in the file (``"d_th1"``, ``"q_diag[3:]"``).
      settings: one dict per setting, key -> value (numpy; scalar or the slice's shape).
      params: ``Params`` with a leading settings axis S on every leaf (the base params
        broadcast, swept keys set).
      rank: ranking metrics (see :data:`RANK_METRICS`).
      perception_reuse: allow running perception once per frame (auto-disabled when a
        swept key is a perception field).
      threshold, settle: scoring options of :mod:`jaxtrack.metrics` (match distance m,
        velocity settling time s).
      source: the file it came from (for messages).
    """

    keys: tuple
    settings: list
    params: Params
    rank: tuple = DEFAULT_RANK
    perception_reuse: bool = True
    threshold: float = metrics.DEFAULT_THRESHOLD
    settle: float = 1.0
    source: str = "<space>"

    def __len__(self) -> int:
        return len(self.settings)

    @property
    def fields(self) -> tuple:
        """The Params fields the swept keys touch."""
        return tuple(dict.fromkeys(_KEY_RE.match(k).group(1) for k in self.keys))

    def setting_params(self, i: int) -> Params:
        return jax.tree_util.tree_map(lambda a: a[i], self.params)


def _parse_key(key: str, base: Params, where: str):
    """``"q_diag[3:]"`` -> (field name, index or slice or None)."""
    names = list(Params.field_names())
    m = _KEY_RE.match(str(key))
    if not m or m.group(1) not in names:
        raise ConfigError(f"{where}params.{key}: unknown parameter; known Params fields: {names}")
    name, a, b = m.groups()
    if a is None:
        return name, None
    shape = np.shape(base.get(name))
    if len(shape) != 1:
        raise ConfigError(f"{where}params.{key}: {name} is a scalar; it cannot be indexed")
    if ":" in key:
        idx = slice(int(a) if a else None, int(b) if b else None)
        if len(range(*idx.indices(shape[0]))) == 0:
            raise ConfigError(f"{where}params.{key}: the slice selects nothing of {name} (length {shape[0]})")
    else:
        if not a or not -shape[0] <= int(a) < shape[0]:
            raise ConfigError(f"{where}params.{key}: index out of range for {name} (length {shape[0]})")
        idx = int(a)
    return name, idx


def _values(spec, key: str, where: str, rng=None) -> list:
    """Grid values of one key: a list, or {low, high, num[, log]} (linspace / logspace)."""
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}params.{key}: empty list of values")
        return spec
    if isinstance(spec, dict):
        allowed = {"low", "high", "num", "log", "int", "choices"}
        bad = sorted(set(spec) - allowed)
        if bad:
            raise ConfigError(f"{where}params.{key}: unknown key(s) {bad}; expected some of {sorted(allowed)}")
        if "choices" in spec:
            return list(spec["choices"])
        for k in ("low", "high"):
            if not isinstance(spec.get(k), (int, float)) or isinstance(spec.get(k), bool):
                raise ConfigError(f"{where}params.{key}.{k}: expected a number, got {spec.get(k)!r}")
        lo, hi, log = float(spec["low"]), float(spec["high"]), bool(spec.get("log", False))
        if log and (lo <= 0 or hi <= 0):
            raise ConfigError(f"{where}params.{key}: log spacing needs low and high > 0")
        if rng is None:
            num = spec.get("num")
            if not isinstance(num, int) or isinstance(num, bool) or num < 1:
                raise ConfigError(f"{where}params.{key}.num: expected a positive integer, got {num!r}")
            v = np.geomspace(lo, hi, num) if log else np.linspace(lo, hi, num)
        else:
            return [spec]  # sampled later
        if spec.get("int"):
            v = np.unique(np.round(v).astype(int))
        return v.tolist()
    return [spec]


def _sample(spec, rng, key, where):
    if isinstance(spec, dict) and "choices" in spec:
        ch = spec["choices"]
        return ch[int(rng.integers(len(ch)))]
    if isinstance(spec, list):
        return spec[int(rng.integers(len(spec)))]
    if not isinstance(spec, dict):
        return spec
    lo, hi = float(spec["low"]), float(spec["high"])
    if spec.get("log"):
        v = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    else:
        v = float(rng.uniform(lo, hi))
    return int(round(v)) if spec.get("int") else v


def _apply(base: dict, name: str, idx, value, key: str, where: str) -> None:
    cur = np.asarray(base[name], np.float64)
    try:
        val = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}params.{key}: expected a number or a list of numbers, got {value!r}") from None
    if idx is None:
        if name == "robot_scale" and val.ndim == 1:
            base[name] = val.tolist()
            return
        target = cur
    else:
        target = cur[idx]
    if val.ndim and val.shape != np.shape(target):
        raise ConfigError(f"{where}params.{key}: expected a number or {np.shape(target)[0] if np.ndim(target) else 1} "
                          f"numbers, got {value!r}")
    if idx is None:
        new = np.broadcast_to(val, cur.shape).copy()
    else:
        new = cur.copy()
        new[idx] = val
    base[name] = new.item() if new.ndim == 0 else new.tolist()


def parse_space(data: dict, base: Params, where: str = "") -> SearchSpace:
    """Build a :class:`SearchSpace` from a parsed YAML mapping over ``base`` params."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}the search space must be a mapping, got {type(data).__name__}")
    bad = sorted(set(data) - set(_TOP_KEYS))
    if bad:
        raise ConfigError(f"{where}unknown top-level key(s) {bad}; expected some of {list(_TOP_KEYS)}")
    mode = data.get("mode", "grid")
    if mode not in SPACE_MODES:
        raise ConfigError(f"{where}mode: must be one of {SPACE_MODES}, got {mode!r}")
    raw: list[dict] = []
    if mode == "list":
        sets = data.get("settings")
        if not isinstance(sets, list) or not sets or not all(isinstance(s, dict) for s in sets):
            raise ConfigError(f"{where}settings: mode 'list' needs a non-empty list of mappings")
        raw = [dict(s) for s in sets]
    else:
        par = data.get("params")
        if not isinstance(par, dict) or not par:
            raise ConfigError(f"{where}params: mode {mode!r} needs a non-empty mapping of parameter -> values")
        if mode == "grid":
            grids = {k: _values(v, k, where) for k, v in par.items()}
            import itertools

            raw = [dict(zip(grids, combo)) for combo in itertools.product(*grids.values())]
        else:
            seed, count = data.get("seed", 0), data.get("count")
            for k, v in (("seed", seed), ("count", count)):
                if not isinstance(v, int) or isinstance(v, bool) or v < (1 if k == "count" else 0):
                    raise ConfigError(f"{where}{k}: mode 'random' needs an integer {k}, got {v!r}")
            for k, v in par.items():
                _values(v, k, where, rng=True)  # validate the spec
            rng = np.random.default_rng(seed)
            raw = [{k: _sample(v, rng, k, where) for k, v in par.items()} for _ in range(count)]
    keys = tuple(dict.fromkeys(k for s in raw for k in s))
    parsed = {k: _parse_key(k, base, where) for k in keys}
    base_dict = params_to_dict(base)
    plist, settings = [], []
    for i, s in enumerate(raw):
        d = dict(base_dict)
        for k, v in s.items():
            _apply(d, *parsed[k], v, k, f"{where}setting {i}: ")
        try:
            p = parse_config({"params": d}, where=f"{where}setting {i} {s}: ").params
        except ConfigError as e:
            raise ConfigError(str(e)) from None
        plist.append(p)
        settings.append({k: np.asarray(v) for k, v in s.items()})
    rank = tuple(data.get("rank", DEFAULT_RANK))
    unknown = [r for r in rank if r not in RANK_METRICS]
    if unknown or not rank:
        raise ConfigError(f"{where}rank: unknown metric(s) {unknown}; choose from {list(RANK_METRICS)}")
    reuse = data.get("perception_reuse", True)
    if not isinstance(reuse, bool):
        raise ConfigError(f"{where}perception_reuse: expected true/false, got {reuse!r}")
    thr, settle = data.get("threshold", metrics.DEFAULT_THRESHOLD), data.get("settle", 1.0)
    for k, v in (("threshold", thr), ("settle", settle)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise ConfigError(f"{where}{k}: expected a number >= 0, got {v!r}")
    return SearchSpace(keys=keys, settings=settings, params=stack_params(plist), rank=rank, perception_reuse=reuse,
                       threshold=float(thr), settle=float(settle), source=where.rstrip(": ") or "<space>")


def load_space(path, base: Params) -> SearchSpace:
    """Read a search-space YAML (a path, or a name in ``configs/spaces/``)."""
    p = Path(path)
    if not p.exists():
        from .config import CONFIG_DIR

        for cand in (CONFIG_DIR / "spaces" / p, CONFIG_DIR / "spaces" / f"{p}.yaml"):
            if cand.exists():
                p = cand
                break
        else:
            raise FileNotFoundError(f"search space {str(path)!r} not found (nor in {CONFIG_DIR / 'spaces'})")
    return parse_space(read_yaml(p), base, where=f"{p}: ")


def stack_params(plist: Sequence[Params]) -> Params:
    """List of S Params -> one Params with a leading S axis (numpy leaves)."""
    return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]), *plist)


def perception_fields(keys_or_fields) -> list:
    """The swept fields that perception reads (``Params.group_of(name) == "perception"``)."""
    f = {_KEY_RE.match(k).group(1) if _KEY_RE.match(k) else k for k in keys_or_fields}
    return sorted(n for n in f if n in Params.field_names() and Params.group_of(n) == "perception")


def touches_perception(keys_or_fields) -> bool:
    """True when any swept field is read by perception (the ``perception`` group of Params)."""
    return bool(perception_fields(keys_or_fields))


# --------------------------------------------------------------------------------------
# Recordings
# --------------------------------------------------------------------------------------


def load_recordings(sources: Sequence, robot=None, seed: int = 0, progress: bool = False) -> list:
    """Scenario names / YAML paths (simulated) or ``.mcap`` paths -> list of Recording.

    Recordings (``Recording`` objects) pass through. Every recording must carry ground truth.
    """
    out = []
    for src in sources:
        if isinstance(src, Recording):
            rec = src
        elif str(src).endswith(".mcap") or Path(str(src)).is_dir():
            from .io import read_recording

            if not Path(str(src)).exists():
                raise FileNotFoundError(f"recording {src!r} not found")
            rec = read_recording(str(src), robot)
            rec.meta.setdefault("name", Path(str(src)).stem)
        else:
            from .sim.simulate import simulate

            rec = simulate(src, robot=robot, seed=seed, progress=progress)
            rec.meta.setdefault("name", str(rec.meta.get("scenario", src)))
        if rec.truth is None:
            raise UsageError(f"recording {_rec_name(rec, src)!r} has no ground truth: tuning needs it "
                             "(simulate a scenario or record with jaxtrack.io.write_recording(truth=...))")
        out.append(rec)
    return out


def _rec_name(rec: Recording, fallback="recording") -> str:
    return str(rec.meta.get("name") or rec.meta.get("scenario") or fallback)


def _adapt_config(config: Config, recs: Sequence[Recording]) -> Config:
    """The frame shape comes from the data: cameras and point capacity set from the recordings."""
    depth = {None if r.depth is None else tuple(r.depth.shape[1:]) for r in recs}
    if len(depth) > 1:
        raise UsageError("recordings differ in depth image shape (C, H, W): "
                         + ", ".join(f"{_rec_name(r)}: {None if r.depth is None else r.depth.shape[1:]}" for r in recs))
    d = depth.pop()
    npts = max((r.points.shape[1] for r in recs if r.points is not None), default=0)
    if any((r.points is None) != (npts == 0) for r in recs) and npts:
        raise UsageError("some recordings carry point clouds and some do not: " + ", ".join(_rec_name(r) for r in recs))
    kw = dict(num_cameras=0, max_points=npts) if d is None else dict(
        num_cameras=d[0], image_height=d[1], image_width=d[2], max_points=npts)
    return config.replace(**kw)


@dataclass
class _Batch:
    """Recordings padded to (R, T[, O]) as numpy."""

    names: list
    mask: np.ndarray  # (R,T) bool
    stamps: np.ndarray  # (R,T) float32
    gt_pos: np.ndarray  # (R,T,O,3)
    gt_valid: np.ndarray  # (R,T,O)
    gt_vel: np.ndarray  # (R,T,O,3)
    lengths: list


def _pad_time(a: np.ndarray, t: int) -> np.ndarray:
    a = np.asarray(a)
    if a.shape[0] == t:
        return a
    return np.concatenate([a, np.repeat(a[-1:], t - a.shape[0], axis=0)])


def _pad_points(rec: Recording, n: int):
    if rec.points is None or rec.points.shape[1] == n:
        return rec.points, rec.valid
    k = n - rec.points.shape[1]
    return (np.concatenate([rec.points, np.zeros((len(rec), k, 3), np.float32)], 1),
            np.concatenate([rec.valid, np.zeros((len(rec), k), bool)], 1))


def _batch(recs: Sequence[Recording], min_visible: int) -> _Batch:
    t = max(len(r) for r in recs)
    o = max(len(r.truth.ids) for r in recs)
    R = len(recs)
    out = _Batch([_rec_name(r, f"rec{i}") for i, r in enumerate(recs)], np.zeros((R, t), bool),
                 np.zeros((R, t), np.float32), np.zeros((R, t, o, 3), np.float32), np.zeros((R, t, o), bool),
                 np.zeros((R, t, o, 3), np.float32), [len(r) for r in recs])
    for i, r in enumerate(recs):
        n, k = len(r), len(r.truth.ids)
        pos, valid = metrics.truth_mask(r.truth, "visible_centroid", min_visible)
        out.mask[i, :n] = True
        out.stamps[i] = _pad_time(np.asarray(r.stamps, np.float32), t)
        out.gt_pos[i, :n, :k] = np.nan_to_num(pos)
        out.gt_valid[i, :n, :k] = valid
        out.gt_vel[i, :n, :k] = np.nan_to_num(np.asarray(r.truth.velocity, np.float32))
    return out


def _frames(rec: Recording, t: int, npts: int):
    fr = rec.stacked()
    pts, val = _pad_points(rec, npts)
    fr = dataclasses.replace(fr, points=pts, valid=val)
    return jax.tree_util.tree_map(lambda a: _pad_time(a, t), fr)


def toy_config(**kw) -> Config:
    """A small point-cloud Config matching :func:`toy_recording` (no cameras, 2 x 2 x 1.5 m grid)."""
    base = dict(num_cameras=0, max_points=512, grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 30),
                max_voxels=1024, max_clusters=16, max_tracks=8)
    base.update(kw)
    return Config(**base)


def toy_recording(frames: int = 90, seed: int = 0, fps: float = 45.0, points_per_object: int = 120,
                  noise: float = 0.003, name: str = "toy") -> Recording:
    """A point-cloud recording with ground truth, for tests, docs and quick sweeps.

    Three spheres (radius 0.08 m) in a 2 x 2 x 1.5 m workspace: one circling at 0.5 m/s,
    one crossing at 1 m/s, one swinging (x = 0.3 sin(pi t)); ``points_per_object`` noisy
    (``noise`` m) surface points each, on the half facing -z (as a camera below would see
    it); padding slots invalid. Truth: ``center`` = sphere centre, ``visible_centroid`` =
    the mean of the noise-free sampled points, velocity analytic. Deterministic in ``seed``.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    c = np.stack([
        np.stack([0.4 * np.cos(1.25 * t), 0.4 * np.sin(1.25 * t), np.full_like(t, 0.8)], -1),
        np.stack([-0.8 + 1.0 * t, np.full_like(t, -0.45), np.full_like(t, 0.6)], -1),
        np.stack([0.3 * np.sin(np.pi * t), np.full_like(t, 0.55), np.full_like(t, 1.0)], -1),
    ], 1)  # (T,3,3)
    v = np.stack([
        np.stack([-0.5 * np.sin(1.25 * t), 0.5 * np.cos(1.25 * t), 0 * t], -1),
        np.stack([np.full_like(t, 1.0), 0 * t, 0 * t], -1),
        np.stack([0.3 * np.pi * np.cos(np.pi * t), 0 * t, 0 * t], -1),
    ], 1)
    o, k = c.shape[1], points_per_object
    dirs = rng.normal(size=(frames, o, k, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    dirs[..., 2] = -np.abs(dirs[..., 2])
    clean = c[:, :, None, :] + 0.08 * dirs
    pts = clean + rng.normal(scale=noise, size=clean.shape)
    inside = np.all(np.abs(c[..., :2]) < 0.9, axis=-1)  # the crossing sphere leaves at x = 0.9
    seen = np.repeat(inside[:, :, None], k, axis=2)
    n = 512
    points = np.zeros((frames, n, 3), np.float32)
    valid = np.zeros((frames, n), bool)
    points[:, : o * k] = pts.reshape(frames, o * k, 3)
    valid[:, : o * k] = seen.reshape(frames, o * k)
    vis = np.where(inside[..., None], clean.mean(axis=2), np.nan)
    truth = GroundTruth(ids=np.arange(o), names=("circle", "crossing", "swing"), center=c, visible_centroid=vis,
                        velocity=v, n_visible=np.where(inside, k, 0), present=inside)
    return Recording(stamps=t, joint_names=(), joints=np.zeros((frames, 0), np.float32), points=points, valid=valid,
                     truth=truth, meta={"name": name, "seed": seed})


# --------------------------------------------------------------------------------------
# The compiled programs
# --------------------------------------------------------------------------------------


def _hypotheses(tracks, frame_ok):
    """The metrics module's counting rule (``hypothesis_mask`` defaults) in jnp, masked by frame."""
    return metrics.hypothesis_mask(tracks, xp=jnp) & frame_ok[:, None]


def _score(tracks, mask, stamps, gt_pos, gt_valid, gt_vel, threshold, settle):
    """Track tables (T,M) of one (setting, recording) -> MOTCounts."""
    return metrics.clear_mot_jax(
        gt_pos, gt_valid & mask[:, None], tracks.position, tracks.id, _hypotheses(tracks, mask), threshold,
        id_capacity=ID_CAPACITY, stamps=stamps, gt_vel=gt_vel, trk_vel=tracks.velocity,
        trk_vel_valid=tracks.velocity_valid, settle=settle)


def _one_tracking(params, clusters, mask, stamps, gt_pos, gt_valid, gt_vel, *, config, threshold, settle):
    """One setting, one recording, perception given: scan of ``pipeline.track``."""

    def body(s, xs):
        (cl, vx), st, m = xs
        s2, table, _ = pipeline.track(params, s, cl, st, config=config, voxels=vx)
        s2 = jax.tree_util.tree_map(lambda a, b: jnp.where(m, a, b), s2, s)
        return s2, table

    init = TrackerState.init(config.max_tracks, config.num_sources)
    _, tracks = jax.lax.scan(body, init, (clusters, stamps, mask))
    return _score(tracks, mask, stamps, gt_pos, gt_valid, gt_vel, threshold, settle)


def _one_full(params, frames, robot, mask, stamps, gt_pos, gt_valid, gt_vel, *, config, threshold, settle):
    """One setting, one recording: the fused step (``pipeline.run``)."""
    init = TrackerState.init(config.max_tracks, config.num_sources)
    _, out = pipeline.run(params, init, frames, config=config, robot=robot, mask=mask)
    return _score(out.tracks, mask, stamps, gt_pos, gt_valid, gt_vel, threshold, settle)


def _perceive_chunk(params, frames, robot, *, config):
    def one(fr):
        per = pipeline.perceive(params, fr, config=config, robot=robot)
        return per.clusters, per.voxels   # voxels: None unless config.split_merges

    return jax.lax.map(one, frames)


def perceive_recording(params: Params, rec: Recording, *, config: Config, robot=None, t: Optional[int] = None,
                       chunk: int = PERCEPTION_CHUNK, _cache: dict | None = None):
    """Perception of every frame of ``rec`` (padded to ``t`` frames) -> stacked
    ``(ClusterTable (T, K, ...), VoxelTable (T, V) or None)`` as numpy. Jitted ``lax.map`` in chunks of ``chunk`` frames (one compilation)."""
    t = len(rec) if t is None else t
    cache = {} if _cache is None else _cache
    n = len(rec)
    full = rec.stacked()
    pts, val = _pad_points(rec, config.max_points)
    full = dataclasses.replace(full, points=pts, valid=val)
    take = lambda idx: jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], full)  # noqa: E731
    fn = _perceive_compiled(params, take(np.zeros(chunk, int)), robot, config, cache)
    parts = []
    for i0 in range(0, n, chunk):
        parts.append(fn(params, take(np.minimum(np.arange(i0, i0 + chunk), n - 1)), robot))
    parts = [jax.device_get(p) for p in parts]
    cl = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *parts)
    return jax.tree_util.tree_map(lambda a: _pad_time(a, t), cl)


def _perceive_compiled(params, frames, robot, config: Config, cache: dict):
    """The compiled perception chunk for these shapes (cached)."""
    key = ("perceive", config, jax.tree_util.tree_structure((params, frames, robot)),
           tuple((np.shape(a), str(np.asarray(a).dtype)) for a in jax.tree_util.tree_leaves((params, frames, robot))))
    fn = cache.get(key)
    if fn is None:
        fn = cache[key] = jax.jit(lambda p, f, r: _perceive_chunk(p, f, r, config=config)).lower(
            params, frames, robot).compile()
    return fn


def _mesh(devices=None):
    from jax.sharding import Mesh

    devs = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devs), ("settings",))


def _program(kind: str, config: Config, threshold: float, settle: float, mesh):
    """jit(shard_map(vmap settings (vmap recordings (scan frames + clear_mot))))."""
    from jax.sharding import PartitionSpec as P

    if kind == "track":
        one = lambda p, cl, m, st, gp, gv, vel: _one_tracking(  # noqa: E731
            p, cl, m, st, gp, gv, vel, config=config, threshold=threshold, settle=settle)
        per_rec = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, 0))
        local = jax.vmap(per_rec, in_axes=(0, None, None, None, None, None, None))
        n_data = 6
    else:
        one = lambda p, fr, rb, m, st, gp, gv, vel: _one_full(  # noqa: E731
            p, fr, rb, m, st, gp, gv, vel, config=config, threshold=threshold, settle=settle)
        # settings and recordings one after the other (lax.map), not vmap: under vmap the
        # clustering's lax.switch over size buckets becomes a select that runs every bucket
        # (measured on paper: 24-27 s per setting batched vs 3.9 s for one plain run)
        per_rec = lambda p, fr, rb, *d: jax.lax.map(lambda x: one(p, x[0], rb, *x[1:]), (fr,) + d)  # noqa: E731
        local = lambda ps, *d: jax.lax.map(lambda p: per_rec(p, *d), ps)  # noqa: E731
        n_data = 7
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P("settings"),) + (P(),) * n_data,
                            out_specs=P("settings"), check_vma=False)
    return jax.jit(sharded)


#: compiled sweep programs of this process, keyed by kind, config, scoring options, devices
#: and the input shapes (a notebook or test that sweeps again at the same sizes reuses them).
_COMPILED: dict = {}


def _global(x, sharding):
    """Host numpy pytree -> global jax.Arrays with ``sharding`` (works across processes)."""

    def one(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree_util.tree_map(one, x)


def default_memory_budget() -> int:
    """Bytes one chunk may use: $JAXTRACK_TUNE_MEMORY (e.g. ``2e9`` or ``2GB``), else half
    of an accelerator's memory limit, else 1/4 of the host RAM capped at 4 GB."""
    env = os.environ.get("JAXTRACK_TUNE_MEMORY")
    if env:
        return parse_bytes(env, "JAXTRACK_TUNE_MEMORY")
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


def _compiled_bytes(compiled) -> int:
    m = compiled.memory_analysis()
    if m is None:  # pragma: no cover - backend without analysis
        return 0
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


# --------------------------------------------------------------------------------------
# Sweep
# --------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`sweep` returns.

    Attributes:
      space: the SearchSpace; names: recording names (R); config: the Config used.
      groups: list of (recording indices, MOTCounts as numpy with leading (S, Rg)), one per
        group of recordings vmapped together (:func:`group_recordings`); ``counts`` is the
        MOTCounts when there is a single group.
      per_recording: dict metric -> (S, R) array (mot_summary per recording).
      pooled: dict metric -> (S,) array pooled over ``train`` recordings.
      order: (S,) setting indices, best first (ranked on ``train`` recordings).
      train: (R,) bool recordings the ranking uses (False = held out).
      table: pandas DataFrame, ranked.
      timing: seconds (perception, sweep, compile, per chunk) and settings/s.
      memory: budget, chunk, devices, measured bytes per chunk and per setting.
      mode: "track" (perception reused) or "full".
    """

    space: SearchSpace
    names: list
    config: Config
    groups: list
    per_recording: dict
    pooled: dict
    order: np.ndarray
    train: np.ndarray
    table: Any
    timing: dict
    memory: dict
    mode: str
    heldout: dict = field(default_factory=dict)

    @property
    def counts(self):
        """MOTCounts (S, R, ...) of the single group (several groups: see ``groups``)."""
        if len(self.groups) != 1:
            raise ValueError(f"recordings ran in {len(self.groups)} groups; use result.groups")
        return self.groups[0][1]

    @property
    def best(self) -> int:
        return int(self.order[0])

    @property
    def best_params(self) -> Params:
        return self.space.setting_params(self.best)


def _pool(per: dict, sel: np.ndarray) -> dict:
    """Pool per-(S,R) counts over the selected recordings -> (S,) scores."""
    s = lambda k: np.sum(np.asarray(per[k], np.float64)[:, sel], axis=1)  # noqa: E731
    n_obj, n_pred = s("num_objects"), s("num_predictions")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = dict(
            mota=1.0 - (s("num_misses") + s("num_switches") + s("num_false_positives")) / n_obj,
            idf1=2 * s("idtp") / (n_obj + n_pred),
            motp=s("dist_sum") / np.maximum(s("num_matches") + s("num_switches"), 1),
            velocity_rmse=np.where(s("vel_count") > 0, np.sqrt(s("vel_sq") / np.maximum(s("vel_count"), 1)), np.nan),
        )
    for k in ("num_switches", "num_false_positives", "num_misses", "num_fragmentations", "num_objects",
              "num_predictions", "id_overflow"):
        out[k] = s(k).astype(np.int64)
    return out


def _rank(pooled: dict, rank: Sequence[str]) -> np.ndarray:
    keys = []
    for r in reversed(rank):  # np.lexsort: last key is primary
        v = np.asarray(pooled[r], np.float64)
        v = np.where(np.isfinite(v), v, -np.inf if RANK_METRICS[r] else np.inf)
        q = np.round(v / RANK_TOL) if r in ("idf1", "mota") else v
        keys.append(-q if RANK_METRICS[r] else q)
    return np.lexsort(keys)


def _fmt(v) -> Any:
    """A setting's value for tables and plot axes: float32 values at 6 significant digits (so
    the base config's 0.1 and a grid's 0.1 are one value), a constant vector as its scalar."""
    v = np.asarray(v)
    if v.dtype.kind == "f":
        v = np.vectorize(lambda x: float(f"{x:.6g}"))(v.astype(np.float32)) if v.size else v
    if v.ndim == 0:
        return v.item()
    u = np.unique(v)
    return u.item() if u.size == 1 else v.tolist()


def _table(space: SearchSpace, names, per, pooled, order, train):
    import pandas as pd

    rows = []
    for rank, i in enumerate(order):
        row = {"rank": rank + 1, "setting": int(i)}
        for k in space.keys:
            row[k] = _fmt(space.settings[i][k]) if k in space.settings[i] else None
        for k in ("mota", "idf1", "num_switches", "velocity_rmse", "motp", "num_false_positives", "num_misses",
                  "num_fragmentations", "id_overflow"):
            row[k] = pooled[k][i]
        for r, n in enumerate(names):
            tag = n if train[r] else f"{n}(held out)"
            for k in ("mota", "idf1", "num_switches", "velocity_rmse"):
                row[f"{k}@{tag}"] = per[k][i, r]
        rows.append(row)
    return pd.DataFrame(rows)


def sweep(recordings: Sequence[Recording], space: SearchSpace, *, config: Config, robot=None,
          holdout: Sequence[str] = (), memory_budget: Optional[int] = None, reuse: Optional[bool] = None,
          devices=None, progress: bool = False, min_visible: int = metrics.DEFAULT_MIN_VISIBLE) -> SweepResult:
    """Evaluate every setting of ``space`` on every recording; see the module docstring.

    Args:
      recordings: Recordings with ``truth`` (see :func:`load_recordings`).
      space: the settings (their ``params`` carry the base params for unswept fields).
      config: static Config (its frame shape is adapted to the recordings).
      robot: Robot for the self-filter (None: none).
      holdout: recording names scored but not used for ranking.
      memory_budget: bytes per chunk (default :func:`default_memory_budget`).
      reuse: force perception reuse on/off (default: on unless a perception field is swept
        or the space says ``perception_reuse: false``).
      devices: devices to shard the settings axis over (default ``jax.devices()``, i.e. all
        devices of all processes).
      progress: tqdm bar (settings/s) on process 0.
    """
    from jax.sharding import NamedSharding, PartitionSpec as P

    t0 = time.perf_counter()
    recs = list(recordings)
    if not recs:
        raise ValueError("sweep needs at least one recording")
    config = _adapt_config(config, recs)
    names = [_rec_name(r, f"rec{i}") for i, r in enumerate(recs)]
    missing = [h for h in holdout if h not in names]
    if missing:
        raise UsageError(f"held-out recording(s) {missing} not among the recordings {names}")
    train = np.array([n not in holdout for n in names])
    if not train.any():
        raise UsageError("every recording is held out: nothing left to tune on")
    can_reuse = not touches_perception(space.keys)
    use_track = (space.perception_reuse and can_reuse) if reuse is None else bool(reuse)
    if use_track and not can_reuse:
        raise ValueError(f"perception reuse requested but the space sweeps perception fields "
                         f"{perception_fields(space.fields)}")
    timing: dict = {"perception_s": 0.0, "compile_s": 0.0, "sweep_s": 0.0, "chunks": []}
    mesh = _mesh(devices)
    S = len(space)
    budget = default_memory_budget() if memory_budget is None else int(memory_budget)
    base = space.setting_params(0)
    if use_track:  # compile perception first, so that perception_s is run time only
        t_c = time.perf_counter()
        fr0 = jax.tree_util.tree_map(lambda a: np.asarray(a)[np.zeros(PERCEPTION_CHUNK, int)], _frames(
            recs[0], len(recs[0]), config.max_points))
        _perceive_compiled(base, fr0, robot, config, _COMPILED)
        timing["perception_compile_s"] = time.perf_counter() - t_c
    groups = group_recordings(recs)
    bar = None
    if progress and jax.process_index() == 0:
        from tqdm.auto import tqdm

        # counts settings x recording groups (one group: plain settings/s)
        bar = tqdm(total=S * len(groups), desc="tune", unit="setting", file=sys.stderr)
    per_parts, group_counts, memory = [], [], None
    for g in groups:
        counts, mem = _run_group([recs[i] for i in g], space, config, robot, use_track, mesh, budget, timing, bar,
                                 min_visible)
        group_counts.append((list(g), counts))
        memory = mem if memory is None else dict(memory, chunk=min(memory["chunk"], mem["chunk"]),
                                                 compiled_bytes=max(memory["compiled_bytes"], mem["compiled_bytes"]))
        summ = metrics.mot_summary(counts)
        per_g = {k: v for k, v in summ.items() if np.ndim(v) == 2}
        per_g["dist_sum"] = np.asarray(counts.dist_sum)
        per_g["vel_sq"] = np.asarray(counts.vel_sq_sum, np.float64).sum(-1)
        per_g["vel_count"] = np.asarray(counts.vel_count).sum(-1)
        per_parts.append((g, per_g))
    if bar is not None:
        bar.close()
    memory["groups"] = [[names[i] for i in g] for g in groups]
    per = {}
    for k in per_parts[0][1]:
        arr = np.zeros((S, len(recs)), np.asarray(per_parts[0][1][k]).dtype)
        for g, pg in per_parts:
            arr[:, list(g)] = pg[k]
        per[k] = arr
    timing["total_s"] = time.perf_counter() - t0
    timing["settings_per_s"] = S / max(timing["sweep_s"] + timing["perception_s"], 1e-9)
    pooled = _pool(per, train)
    order = _rank(pooled, space.rank)
    table = _table(space, names, per, pooled, order, train)
    res = SweepResult(space=space, names=names, config=config, groups=group_counts, per_recording=per,
                      pooled=pooled, order=order, train=train, table=table, timing=timing, memory=memory,
                      mode="track" if use_track else "full")
    if (~train).any():
        ho = _pool(per, ~train)
        res.heldout = {k: ho[k] for k in ("mota", "idf1", "num_switches", "velocity_rmse")}
    return res


#: recordings are vmapped together while padding them to a common length and object count
#: costs at most this factor over their own sizes; beyond it they run as separate programs.
PAD_WASTE = 1.3


def group_recordings(recs: Sequence[Recording]) -> list:
    """Partition recording indices into groups vmapped together (padded to a common T and O).

    Cost of a recording ~ T x (O + 1); recordings sorted by cost join the current group
    while the padded cost ``n * max T * (max O + 1)`` stays within ``PAD_WASTE`` x the sum of
    their own costs. Groups come out in recording order."""
    cost = [(len(r), len(r.truth.ids) + 1) for r in recs]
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


def _run_group(recs, space, config, robot, use_track, mesh, budget, timing, bar, min_visible):
    """One group of recordings through every settings chunk -> (MOTCounts (S, Rg, ...), memory)."""
    from jax.experimental import multihost_utils
    from jax.sharding import NamedSharding, PartitionSpec as P

    ndev = mesh.devices.size
    rep, shard = NamedSharding(mesh, P()), NamedSharding(mesh, P("settings"))
    batch = _batch(recs, min_visible)
    T = batch.mask.shape[1]
    base = space.setting_params(0)

    # ---- per-recording data (replicated) ----
    t_p = time.perf_counter()
    if use_track:
        tables = [perceive_recording(base, r, config=config, robot=robot, t=T, _cache=_COMPILED) for r in recs]
        data = (jax.tree_util.tree_map(lambda *a: np.stack(a), *tables),)
        timing["perception_s"] += time.perf_counter() - t_p
    else:
        frames = [_frames(r, T, config.max_points) for r in recs]
        data = (jax.tree_util.tree_map(lambda *a: np.stack(a), *frames), robot)
    data = data + (batch.mask, batch.stamps, batch.gt_pos, batch.gt_valid, batch.gt_vel)
    gdata = _global(data, rep)

    # ---- chunk size to the memory budget ----
    S = len(space)
    kind = "track" if use_track else "full"
    prog = _program(kind, config, space.threshold, space.settle, mesh)
    per_setting_guess = _guess_bytes(config, len(recs), T, batch.gt_pos.shape[2], use_track)
    chunk = _round_chunk(max(1, budget // max(per_setting_guess, 1)), S, ndev)
    compiled, measured = None, None
    for _ in range(4):
        tc = time.perf_counter()
        ptmp = _global(jax.tree_util.tree_map(lambda a: np.repeat(a[:1], chunk, 0), space.params), shard)
        key = (kind, config, space.threshold, space.settle, tuple(d.id for d in mesh.devices.flat),
               jax.tree_util.tree_structure((ptmp, gdata)),
               tuple((a.shape, str(a.dtype)) for a in jax.tree_util.tree_leaves((ptmp, gdata))))
        compiled = _COMPILED.get(key)
        if compiled is None:
            compiled = _COMPILED[key] = prog.lower(ptmp, *gdata).compile()
        timing["compile_s"] += time.perf_counter() - tc
        measured = _compiled_bytes(compiled)
        if measured <= budget or chunk <= ndev:
            break
        chunk = _round_chunk(max(ndev, int(chunk * budget / measured * 0.9)), S, ndev)
    memory = dict(budget_bytes=budget, chunk=chunk, devices=ndev, processes=jax.process_count(),
                  compiled_bytes=measured, per_setting_bytes=(measured / chunk if measured else None),
                  guess_per_setting_bytes=per_setting_guess)

    # ---- run the chunks ----
    parts = []
    t_s = time.perf_counter()
    for i0 in range(0, S, chunk):
        idx = np.minimum(np.arange(i0, i0 + chunk), S - 1)
        pc = _global(jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], space.params), shard)
        tc = time.perf_counter()
        out = compiled(pc, *gdata)
        if jax.process_count() > 1:
            out = multihost_utils.process_allgather(out, tiled=True)
        else:
            out = jax.device_get(out)
        timing["chunks"].append(time.perf_counter() - tc)
        parts.append(jax.tree_util.tree_map(lambda a, n=min(chunk, S - i0): np.asarray(a)[:n], out))
        if bar is not None:
            bar.update(min(chunk, S - i0))
    timing["sweep_s"] += time.perf_counter() - t_s
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts), memory


def _guess_bytes(config: Config, R: int, T: int, O: int, track_only: bool) -> int:
    """First guess of one setting's bytes: its per-frame scan outputs (track table fields
    the score reads, M slots) and clear_mot_jax's per-frame co-occurrence (O x ID_CAPACITY),
    doubled for temporaries; the full step adds the per-point working set of perception."""
    M = config.max_tracks
    per_frame = M * (3 + 3 + 1 + 1 + 1 + 1) * 4 + O * ID_CAPACITY * 4 + O * 64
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
# One ordinary run (the baseline the sweep is compared with)
# --------------------------------------------------------------------------------------


def single_run(rec: Recording, params: Params, *, config: Config, robot=None, repeats: int = 1) -> dict:
    """One ordinary tracker run (the fused step, ``pipeline.run``) over ``rec``: compile
    time and the run time (min over ``repeats``), for comparing a sweep's cost with."""
    config = _adapt_config(config, [rec])
    frames = jax.tree_util.tree_map(jnp.asarray, _frames(rec, len(rec), config.max_points))
    st = TrackerState.init(config.max_tracks, config.num_sources)
    f = jax.jit(lambda p, s, fr, rb: pipeline.run(p, s, fr, config=config, robot=rb))
    t = time.perf_counter()
    c = f.lower(params, st, frames, robot).compile()
    comp = time.perf_counter() - t
    times = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        jax.block_until_ready(c(params, st, frames, robot))
        times.append(time.perf_counter() - t)
    return {"compile_s": comp, "run_s": min(times), "frames": len(rec)}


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


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------


def _heat_keys(space: SearchSpace) -> list:
    """The first two swept keys with more than one distinct value."""
    out = []
    for k in space.keys:
        vals = {json.dumps(_fmt(s[k])) for s in space.settings if k in s}
        if len(vals) > 1:
            out.append(k)
    return out[:2]


def _label(v) -> str:
    v = _fmt(v)
    if isinstance(v, list):
        return "[" + ",".join(f"{x:.3g}" for x in v) + "]"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def plot_heatmap(result: SweepResult, metric: str, path, keys: Optional[Sequence[str]] = None) -> Optional[str]:
    """Heatmap of ``metric`` (pooled over the training recordings) over two swept keys.

    Each cell shows the best value (max for MOTA/IDF1, min for errors) over the settings of
    the other swept keys. A random space with many distinct values is binned into deciles.
    Returns the path, or None when fewer than one key varies.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    space = result.space
    keys = list(keys) if keys else _heat_keys(space)
    if not keys:
        return None
    vals = np.asarray(result.pooled[metric], np.float64)
    higher = RANK_METRICS.get(metric, True)
    axes = []
    for k in keys:
        raw = [_fmt(s.get(k)) for s in space.settings]
        uniq = sorted({json.dumps(v) for v in raw}, key=lambda j: np.mean(json.loads(j)))
        if len(uniq) > 12:  # continuous (random search): bin by deciles of the scalar value
            x = np.array([np.mean(v) for v in raw])
            edges = np.unique(np.quantile(x, np.linspace(0, 1, 11)))
            idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
            labels = [f"{edges[i]:.3g}-{edges[i + 1]:.3g}" for i in range(len(edges) - 1)]
        else:
            pos = {u: i for i, u in enumerate(uniq)}
            idx = np.array([pos[json.dumps(v)] for v in raw])
            labels = [_label(json.loads(u)) for u in uniq]
        axes.append((k, idx, labels))
    if len(axes) == 1:
        axes.append(("", np.zeros(len(vals), int), [""]))
    (kx, ix, lx), (ky, iy, ly) = axes
    grid = np.full((len(ly), len(lx)), np.nan)
    for a, b, v in zip(iy, ix, vals):
        if not np.isfinite(v):
            continue
        cur = grid[a, b]
        if np.isnan(cur) or (v > cur if higher else v < cur):
            grid[a, b] = v
    fig, ax = plt.subplots(figsize=(1.2 + 0.8 * len(lx), 1.2 + 0.6 * len(ly)))
    cmap = "viridis" if higher else "viridis_r"
    im = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto")
    for a in range(grid.shape[0]):
        for b in range(grid.shape[1]):
            if np.isfinite(grid[a, b]):
                ax.text(b, a, f"{grid[a, b]:.3f}", ha="center", va="center", fontsize=7,
                        color="w" if (grid[a, b] < np.nanmean(grid)) == higher else "k")
    ax.set_xticks(range(len(lx)), lx, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(ly)), ly, fontsize=8)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    train = [n for n, t in zip(result.names, result.train) if t]
    others = [k for k in space.keys if k not in keys]
    title = f"{metric} over {', '.join(train)}"
    if others:
        title += f"\n({'best' if higher else 'lowest'} over {', '.join(others)})"
    ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=ax, label=metric)
    fig.tight_layout()
    from .io.files import save_figure

    try:
        return save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, float)):
        return None if not np.isfinite(v) else float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _score_dict(res: SweepResult, i: int, sel) -> dict:
    p = _pool(res.per_recording, sel)
    return {k: p[k][i] for k in ("mota", "idf1", "num_switches", "velocity_rmse", "num_false_positives", "num_misses")}


def main(args) -> int:
    """``jaxtrack tune RECORDINGS... --space FILE [--config FILE] [--out DIR] [--holdout NAME] [--json]``.

    Writes ``DIR/results.csv`` (ranked), ``DIR/best.yaml`` (the best setting as a tracker
    config), ``DIR/mota_heatmap.png``, ``DIR/velocity_rmse.png`` and ``DIR/results.json``.
    Setting 0 of the report is the base config (prepended to the space) so the table says
    how much the sweep gains. The timing compares the sweep with one ordinary run of the
    first recording (``single_run``; disable with JAXTRACK_TUNE_BASELINE=0).
    """
    distributed = init_distributed()
    lead = jax.process_index() == 0
    quiet = bool(getattr(args, "json", False))
    outputs = [Path(args.out) / n for n in ("results.csv", "best.yaml", "results.json", "mota_heatmap.png", "velocity_rmse.png")]
    check_outputs({"RECORDINGS": [r for r in [*args.recordings, getattr(args, "holdout", None)] if r and Path(r).exists()],
                   "--space": args.space if Path(args.space).exists() else None, "--config": config_files(args.config)},
                  {"--out": outputs})
    settings = load_config(args.config)
    space = _with_base(load_space(args.space, settings.params), settings.params)
    robot = None
    if settings.robot:
        from .robot import load_robot

        robot = load_robot(settings.robot)
    sources = list(args.recordings)
    holdout = [args.holdout] if getattr(args, "holdout", None) else []
    if holdout and holdout[0] not in sources:
        sources.append(holdout[0])
    recs = load_recordings(sources, robot=robot, progress=lead and not quiet)
    for r, s in zip(recs, sources):
        r.meta["name"] = Path(str(s)).stem if str(s).endswith(".mcap") else str(s)
    if holdout:
        holdout = [Path(holdout[0]).stem if holdout[0].endswith(".mcap") else holdout[0]]
    res = sweep(recs, space, config=settings.config, robot=robot, holdout=holdout, progress=lead)
    timing = dict(res.timing)
    if os.environ.get("JAXTRACK_TUNE_BASELINE", "1") != "0":
        base = single_run(recs[0], settings.params, config=settings.config, robot=robot)
        timing["single_run_s"] = base["run_s"]
        timing["single_run_compile_s"] = base["compile_s"]
        timing["single_run_recording"] = res.names[0]
        timing["sweep_over_single_run"] = (timing["perception_s"] + timing["sweep_s"]) / base["run_s"]
    best = res.best
    train = res.train
    report = {
        "recordings": res.names, "held_out": holdout, "settings": len(space), "swept": list(space.keys),
        "mode": res.mode, "rank": list(space.rank), "timing": timing, "memory": res.memory,
        "devices": res.memory["devices"], "processes": jax.process_count(), "distributed": distributed,
        "best": {"setting": best, "values": {k: _fmt(v) for k, v in space.settings[best].items()},
                 "train": _score_dict(res, best, train)},
        "base": {"setting": 0, "train": _score_dict(res, 0, train)},
        "table": res.table.head(20).to_dict(orient="records"),
    }
    if holdout:
        report["best"]["held_out"] = _score_dict(res, best, ~train)
        report["base"]["held_out"] = _score_dict(res, 0, ~train)
    report = _jsonable(report)
    if not lead:
        return 0
    out = Path(args.out)
    with AtomicFile(out / "results.csv", "w", newline="") as fh:
        res.table.to_csv(fh, index=False)
    header = (f"jaxtrack tune: best of {len(space)} settings of {space.source}\n"
              f"recordings: {', '.join(res.names)}" + (f" (held out: {', '.join(holdout)})" if holdout else "")
              + "\n" + ", ".join(f"{k}={v}" for k, v in report["best"]["train"].items()))
    best_settings = TrackerSettings(config=settings.config, params=res.best_params, robot=settings.robot)
    dump_config(best_settings, out / "best.yaml", header=header)
    plots = [plot_heatmap(res, "mota", out / "mota_heatmap.png"), plot_heatmap(res, "velocity_rmse", out / "velocity_rmse.png")]
    report["files"] = [str(out / "results.csv"), str(out / "best.yaml")] + [p for p in plots if p]
    write_text(out / "results.json", json.dumps(report, indent=2))
    if quiet:
        print(json.dumps(report, indent=2))
        return 0
    cols = ["rank", "setting", *space.keys, "mota", "idf1", "num_switches", "velocity_rmse"]
    print(res.table[cols].head(15).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\n{len(space)} settings x {len(res.names)} recordings in {timing['perception_s'] + timing['sweep_s']:.1f} s "
          f"({timing['settings_per_s']:.1f} settings/s, mode {res.mode}, chunk {res.memory['chunk']} on "
          f"{res.memory['devices']} device(s)); compile {timing['compile_s']:.1f} s")
    if "single_run_s" in timing:
        print(f"one ordinary run of {timing['single_run_recording']}: {timing['single_run_s']:.2f} s -> the sweep "
              f"costs {timing['sweep_over_single_run']:.2f} runs")
    for part in ("train", "held_out"):
        if part in report["best"]:
            b, a = report["best"][part], report["base"][part]
            print(f"{part}: best idf1 {b['idf1']:.4f} vel {b['velocity_rmse']} | base idf1 {a['idf1']:.4f} "
                  f"vel {a['velocity_rmse']}")
    print(f"wrote {', '.join(report['files'])}")
    return 0


def _with_base(space: SearchSpace, base: Params) -> SearchSpace:
    """Prepend the base params as setting 0 (so the table compares against them)."""
    params = jax.tree_util.tree_map(lambda b, s: np.concatenate([np.asarray(b)[None], s]), base, space.params)
    base_d = params_to_dict(base)
    first = {}
    for k in space.keys:
        name, idx = _KEY_RE.match(k).group(1), _parse_key(k, base, "")[1]
        v = np.asarray(base_d[name])
        first[k] = v if idx is None else v[idx]
    return dataclasses.replace(space, settings=[first] + list(space.settings), params=params)
