"""Search spaces for ``jaxtrack tune``: parsing and validation (host side, numpy).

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
    threshold: 0.1                      # optional: match distance of the scoring (m)
    settle: 1.0                         # optional: velocity errors count this long after a match (s)

Keys are ``Params`` field names (the flat YAML names), optionally with a slice ``name[i]`` /
``name[i:j]`` of a vector param. A scalar value fills the whole field (or slice); a list
value must match its shape. Every setting is validated by
:func:`jaxtrack.config.parse_config` (errors name the space file, the setting and the key).
"""

from __future__ import annotations

import dataclasses
import itertools
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np
import yaml

from .. import metrics
from ..config import ConfigError, params_to_dict, parse_config
from ..types import Params

__all__ = ["SPACE_MODES", "RANK_METRICS", "LABEL_FREE", "DEFAULT_RANK", "SearchSpace", "parse_space", "load_space",
           "stack_params", "perception_fields", "touches_perception", "with_base", "display_value"]

SPACE_MODES = ("grid", "random", "list")
#: metric -> True when higher is better. Ranking is lexicographic over the space's ``rank``
#: list (ties: see ``jaxtrack.tune.sweep.RANK_TOL``).
RANK_METRICS = {"idf1": True, "mota": True, "motp": False, "velocity_rmse": False, "num_switches": False,
                "num_false_positives": False, "num_misses": False, "num_fragmentations": False,
                # label-free (jaxtrack.tune.objectives): need no ground truth
                "nll": False, "nis_dev": False, "nis_in_band": True, "pred_err": False, "lead_err": False, "stability": False,
                "births_per_min": False, "deaths_per_min": False, "short_per_min": False, "matched_fraction": True}
#: the ranking metrics that need no ground truth.
LABEL_FREE = ("nll", "nis_dev", "nis_in_band", "pred_err", "lead_err", "stability", "births_per_min", "deaths_per_min",
              "short_per_min", "matched_fraction")
DEFAULT_RANK = ("idf1", "mota", "velocity_rmse")
_KEY_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(-?\d*)(?::(-?\d*))?\])?$")
_TOP_KEYS = ("mode", "params", "settings", "seed", "count", "rank", "perception_reuse", "name", "description",
             "threshold", "settle")
_SPEC_KEYS = {"low", "high", "num", "log", "int", "choices"}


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
        return tuple(dict.fromkeys(_field(k) for k in self.keys))

    def setting_params(self, i: int) -> Params:
        return jax.tree_util.tree_map(lambda a: a[i], self.params)


def _field(key: str) -> str:
    m = _KEY_RE.match(str(key))
    return m.group(1) if m else str(key)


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


def _check_range_spec(spec: dict, key: str, where: str) -> None:
    bad = sorted(set(spec) - _SPEC_KEYS)
    if bad:
        raise ConfigError(f"{where}params.{key}: unknown key(s) {bad}; expected some of {sorted(_SPEC_KEYS)}")
    if "choices" in spec:
        return
    for k in ("low", "high"):
        if not isinstance(spec.get(k), (int, float)) or isinstance(spec.get(k), bool):
            raise ConfigError(f"{where}params.{key}.{k}: expected a number, got {spec.get(k)!r}")
    if spec.get("log") and (float(spec["low"]) <= 0 or float(spec["high"]) <= 0):
        raise ConfigError(f"{where}params.{key}: log spacing needs low and high > 0")


def _grid_values(spec, key: str, where: str) -> list:
    """Grid values of one key: a list, {choices}, or {low, high, num[, log][, int]}
    (linspace / logspace); anything else is one value."""
    if isinstance(spec, list):
        if not spec:
            raise ConfigError(f"{where}params.{key}: empty list of values")
        return spec
    if not isinstance(spec, dict):
        return [spec]
    _check_range_spec(spec, key, where)
    if "choices" in spec:
        return list(spec["choices"])
    num = spec.get("num")
    if not isinstance(num, int) or isinstance(num, bool) or num < 1:
        raise ConfigError(f"{where}params.{key}.num: expected a positive integer, got {num!r}")
    lo, hi = float(spec["low"]), float(spec["high"])
    v = np.geomspace(lo, hi, num) if spec.get("log") else np.linspace(lo, hi, num)
    if spec.get("int"):
        v = np.unique(np.round(v).astype(int))
    return v.tolist()


def _sample(spec, rng):
    """One random draw of a key: a list or {choices} uniformly, {low, high[, log][, int]}
    uniformly (in log space with ``log``), anything else is the value itself."""
    if isinstance(spec, dict) and "choices" in spec:
        ch = spec["choices"]
        return ch[int(rng.integers(len(ch)))]
    if isinstance(spec, list):
        return spec[int(rng.integers(len(spec)))]
    if not isinstance(spec, dict):
        return spec
    lo, hi = float(spec["low"]), float(spec["high"])
    v = float(np.exp(rng.uniform(np.log(lo), np.log(hi)))) if spec.get("log") else float(rng.uniform(lo, hi))
    return int(round(v)) if spec.get("int") else v


def _apply(base: dict, name: str, idx, value, key: str, where: str) -> None:
    """Set ``base[name]`` (or its ``idx`` part) to ``value`` in the flat params dict."""
    cur = np.asarray(base[name], np.float64)
    try:
        val = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}params.{key}: expected a number or a list of numbers, got {value!r}") from None
    if idx is None and name == "robot_scale" and val.ndim == 1:
        base[name] = val.tolist()
        return
    target = cur if idx is None else cur[idx]
    if val.ndim and val.shape != np.shape(target):
        raise ConfigError(f"{where}params.{key}: expected a number or {np.shape(target)[0] if np.ndim(target) else 1} "
                          f"numbers, got {value!r}")
    if idx is None:
        new = np.broadcast_to(val, cur.shape).copy()
    else:
        new = cur.copy()
        new[idx] = val
    base[name] = new.item() if new.ndim == 0 else new.tolist()


def _raw_settings(data: dict, mode: str, where: str) -> list:
    """The settings of a space as listed, drawn or combined: a list of {key: value}."""
    if mode == "list":
        sets = data.get("settings")
        if not isinstance(sets, list) or not sets or not all(isinstance(s, dict) for s in sets):
            raise ConfigError(f"{where}settings: mode 'list' needs a non-empty list of mappings")
        return [dict(s) for s in sets]
    par = data.get("params")
    if not isinstance(par, dict) or not par:
        raise ConfigError(f"{where}params: mode {mode!r} needs a non-empty mapping of parameter -> values")
    if mode == "grid":
        grids = {k: _grid_values(v, k, where) for k, v in par.items()}
        return [dict(zip(grids, combo)) for combo in itertools.product(*grids.values())]
    seed, count = data.get("seed", 0), data.get("count")
    for k, v in (("seed", seed), ("count", count)):
        if not isinstance(v, int) or isinstance(v, bool) or v < (1 if k == "count" else 0):
            raise ConfigError(f"{where}{k}: mode 'random' needs an integer {k}, got {v!r}")
    for k, v in par.items():
        if isinstance(v, dict):
            _check_range_spec(v, k, where)
        elif isinstance(v, list) and not v:
            raise ConfigError(f"{where}params.{k}: empty list of values")
    rng = np.random.default_rng(seed)
    return [{k: _sample(v, rng) for k, v in par.items()} for _ in range(count)]


def _options(data: dict, where: str) -> dict:
    """The space's ranking and scoring options, validated."""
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
    return dict(rank=rank, perception_reuse=reuse, threshold=float(thr), settle=float(settle))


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
    raw = _raw_settings(data, mode, where)
    keys = tuple(dict.fromkeys(k for s in raw for k in s))
    parsed = {k: _parse_key(k, base, where) for k in keys}
    base_dict = params_to_dict(base)
    plist, settings = [], []
    for i, s in enumerate(raw):
        d = dict(base_dict)
        for k, v in s.items():
            _apply(d, *parsed[k], v, k, f"{where}setting {i}: ")
        plist.append(parse_config({"params": d}, where=f"{where}setting {i} {s}: ").params)
        settings.append({k: np.asarray(v) for k, v in s.items()})
    return SearchSpace(keys=keys, settings=settings, params=stack_params(plist), **_options(data, where),
                       source=where.rstrip(": ") or "<space>")


def load_space(path, base: Params) -> SearchSpace:
    """Read a search-space YAML (a path, or a name in ``configs/spaces/``)."""
    p = Path(path)
    if not p.exists():
        from ..config import CONFIG_DIR

        for cand in (CONFIG_DIR / "spaces" / p, CONFIG_DIR / "spaces" / f"{p}.yaml"):
            if cand.exists():
                p = cand
                break
        else:
            raise FileNotFoundError(f"search space {str(path)!r} not found (nor in {CONFIG_DIR / 'spaces'})")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML: {e}") from None
    return parse_space(data or {}, base, where=f"{p}: ")


def stack_params(plist: Sequence[Params]) -> Params:
    """List of S Params -> one Params with a leading S axis (numpy leaves)."""
    return jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]), *plist)


def perception_fields(keys_or_fields) -> list:
    """The swept fields that perception reads (``Params.group_of(name) == "perception"``)."""
    names = set(Params.field_names())
    return sorted({f for f in map(_field, keys_or_fields) if f in names and Params.group_of(f) == "perception"})


def touches_perception(keys_or_fields) -> bool:
    """True when any swept field is read by perception (the ``perception`` group of
    ``Params``), so perception cannot run once for every setting."""
    return bool(perception_fields(keys_or_fields))


def with_base(space: SearchSpace, base: Params) -> SearchSpace:
    """Prepend the base params as setting 0 (so the table compares against them)."""
    params = jax.tree_util.tree_map(lambda b, s: np.concatenate([np.asarray(b)[None], s]), base, space.params)
    base_d = params_to_dict(base)
    first = {}
    for k in space.keys:
        name, idx = _parse_key(k, base, "")
        v = np.asarray(base_d[name])
        first[k] = v if idx is None else v[idx]
    return dataclasses.replace(space, settings=[first] + list(space.settings), params=params)


def display_value(v) -> Any:
    """A setting's value for tables and plot axes: float32 values at 6 significant digits (so
    the base config's 0.1 and a grid's 0.1 are one value), a constant vector as its scalar."""
    v = np.asarray(v)
    if v.dtype.kind == "f":
        v = np.vectorize(lambda x: float(f"{x:.6g}"))(v.astype(np.float32)) if v.size else v
    if v.ndim == 0:
        return v.item()
    u = np.unique(v)
    return u.item() if u.size == 1 else v.tolist()
