"""YAML <-> (Config, Params), validated with errors that name the offending key.

A tracker YAML file has up to three sections::

    config:        # static (Config): capacities, grid, modes
      assignment: greedy
    params:        # traced (Params): thresholds and coefficients
      d_th1: 0.075
    robot: robolink_rl_dp5   # optional: built-in name or URDF path (relative to the file)

Missing keys take the defaults of ``Config`` / ``Params``; ``base:`` names another file
(relative path or a name in ``configs/``) whose values this file overrides.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Union

import jax.numpy as jnp
import numpy as np
import yaml

from .types import Config, Params

__all__ = [
    "ConfigError",
    "TrackerSettings",
    "CONFIG_DIR",
    "config_path",
    "load_config",
    "parse_config",
    "params_to_dict",
    "config_to_dict",
    "dump_config",
    "default_params",
]


def _find_config_dir() -> Path:
    here = Path(__file__).resolve().parent
    for cand in (here / "configs", here.parent / "configs"):
        if (cand / "paper.yaml").exists():
            return cand
    return here.parent / "configs"


CONFIG_DIR = _find_config_dir()

_SECTIONS = ("config", "params", "robot", "base", "name", "description", "extrinsics")


class ConfigError(ValueError):
    """A configuration file or dict is malformed; the message names the key."""


@dataclasses.dataclass(frozen=True)
class TrackerSettings:
    """What a tracker YAML file describes."""

    config: Config
    params: Params
    robot: str | None = None
    source: str | None = None
    extrinsics: dict | None = None  # static camera poses for the reader (jaxtrack.io.tf.parse_extrinsics)


def config_path(name_or_path: Union[str, os.PathLike]) -> Path:
    """Resolve ``paper`` / ``paper.yaml`` / ``scenarios/paper`` in ``configs/``, or a path."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for cand in (CONFIG_DIR / p, CONFIG_DIR / f"{p}.yaml", CONFIG_DIR / "scenarios" / f"{p}.yaml"):
        if cand.exists():
            return cand
    raise ConfigError(f"config file {str(name_or_path)!r} not found (looked in the working directory and {CONFIG_DIR})")


def _read_yaml(path: Path) -> dict:
    try:
        with open(path) as fh:
            data = yaml.safe_load(fh)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping, got {type(data).__name__}")
    return data


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _coerce_static(name: str, value: Any, default: Any, where: str):
    key = f"{where}config.{name}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise ConfigError(f"{key}: expected a list of {len(default)} values, got {value!r}")
        return tuple(_coerce_static(f"{name}[{i}]", v, d, where) for i, (v, d) in enumerate(zip(value, default)))
    return value


def _coerce_param(name: str, value: Any, default: jnp.ndarray, where: str):
    key = f"{where}params.{name}"
    try:
        arr = np.asarray(value)
    except Exception:  # pragma: no cover - exotic YAML objects
        raise ConfigError(f"{key}: expected a number or a list of numbers, got {value!r}") from None
    if arr.dtype == object or arr.dtype.kind not in "biuf" or arr.dtype == bool:
        raise ConfigError(f"{key}: expected a number or a list of numbers, got {value!r}")
    if default.dtype == jnp.int32:
        if arr.dtype.kind == "f" and not np.all(arr == np.round(arr)):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        arr = arr.astype(np.int32)
    else:
        arr = arr.astype(np.float32)
    if name == "robot_scale":
        if arr.ndim > 1:
            raise ConfigError(f"{key}: expected a number or one number per link, got shape {arr.shape}")
    elif arr.shape != default.shape:
        want = "a single number" if default.ndim == 0 else f"a list of {default.shape[0]} numbers"
        raise ConfigError(f"{key}: expected {want}, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{key}: must be finite, got {value!r}")
    return jnp.asarray(arr)


_NONNEG = ("d_th1", "d_th2", "f_V", "f_n", "gate_chi2", "box_pad", "extent_memory", "q_diag", "p0_pos", "p0_vel",
           "view_gain", "range_min", "min_cluster_points", "max_coast", "max_coast_tentative", "min_hits",
           "background_fraction", "plane_distance")
_POS = ("dt_nominal", "r_diag", "range_max", "robot_scale")


def _check_params(p: Params, where: str) -> None:
    for n in _NONNEG:
        if np.any(np.asarray(p.get(n)) < 0):
            raise ConfigError(f"{where}params.{n}: must be >= 0, got {np.asarray(p.get(n)).tolist()}")
    for n in _POS:
        if np.any(np.asarray(p.get(n)) <= 0):
            raise ConfigError(f"{where}params.{n}: must be > 0, got {np.asarray(p.get(n)).tolist()}")
    pp = p.perception
    if np.any(np.asarray(pp.crop_min) >= np.asarray(pp.crop_max)):
        raise ConfigError(f"{where}params.crop_min must be below params.crop_max on every axis")
    if float(pp.range_min) >= float(pp.range_max):
        raise ConfigError(f"{where}params.range_min must be below params.range_max")
    if float(pp.background_fraction) > 1:
        raise ConfigError(f"{where}params.background_fraction: a fraction of the learning frames, must be <= 1, "
                          f"got {float(pp.background_fraction)}")


def _background_file(value, base_dir: Path | None, where: str):
    """``config.background``: a ``.npz`` path relative to the YAML file, loaded here."""
    from .background import load

    if not isinstance(value, str) or not value.endswith(".npz"):
        raise ConfigError(f"{where}config.background: expected the path of a .npz background file, got {value!r}")
    path = Path(value)
    if base_dir is not None and not path.is_absolute():
        path = base_dir / path
    try:
        return load(path)
    except (OSError, ValueError) as e:
        raise ConfigError(f"{where}config.background: {e}") from None


def parse_config(data: dict, where: str = "", base_dir: Path | None = None) -> TrackerSettings:
    """Build validated settings from a mapping (the parsed YAML)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}expected a mapping with 'config' and/or 'params', got {type(data).__name__}")
    if "base" in data and data["base"] is not None:
        base_file = Path(data["base"])
        if base_dir is not None and not base_file.is_absolute() and (base_dir / base_file).exists():
            base_file = base_dir / base_file
        bpath = config_path(base_file)
        data = _merge(_read_yaml(bpath), {k: v for k, v in data.items() if k != "base"})
        if "base" in data:
            return parse_config(data, where, bpath.parent)
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{where}unknown top-level key(s) {unknown}; expected some of {list(_SECTIONS)}")

    cfg_in = data.get("config") or {}
    if not isinstance(cfg_in, dict):
        raise ConfigError(f"{where}config: expected a mapping, got {cfg_in!r}")
    defaults = Config()
    fields = {f.name for f in dataclasses.fields(Config)}
    bad = sorted(set(cfg_in) - fields)
    if bad:
        raise ConfigError(f"{where}config: unknown key(s) {bad}; known keys: {sorted(fields)}")
    kw = {k: _coerce_static(k, v, getattr(defaults, k), where) for k, v in cfg_in.items()}
    if kw.get("background") is not None:
        kw["background"] = _background_file(kw["background"], base_dir, where)
    try:
        config = Config(**kw)
    except ValueError as e:
        raise ConfigError(f"{where}{e}") from None

    par_in = data.get("params") or {}
    if not isinstance(par_in, dict):
        raise ConfigError(f"{where}params: expected a mapping, got {par_in!r}")
    pdef = Params()
    pfields = set(Params.field_names())
    bad = sorted(set(par_in) - pfields)
    if bad:
        hint = " (max_missed is now max_coast, in seconds)" if "max_missed" in bad else ""
        raise ConfigError(f"{where}params: unknown key(s) {bad}{hint}; known keys: {sorted(pfields)}")
    pkw = {k: _coerce_param(k, v, pdef.get(k), where) for k, v in par_in.items()}
    params = pdef.replace(**pkw)
    _check_params(params, where)

    robot = data.get("robot")
    if robot is not None and not isinstance(robot, str):
        raise ConfigError(f"{where}robot: expected a built-in robot name or a URDF path, got {robot!r}")
    if robot is not None and base_dir is not None and robot.endswith(".urdf") and not Path(robot).is_absolute():
        robot = str((base_dir / robot).resolve())
    extrinsics = data.get("extrinsics")
    if extrinsics is not None:
        from .io.tf import parse_extrinsics

        parse_extrinsics(extrinsics, f"{where}extrinsics")  # validated here, converted by the reader
    return TrackerSettings(config=config, params=params, robot=robot, extrinsics=extrinsics)


def load_config(name_or_path: Union[str, os.PathLike, None] = None) -> TrackerSettings:
    """Load a tracker YAML (``None`` -> ``configs/default.yaml``)."""
    path = config_path(name_or_path if name_or_path is not None else "default")
    s = parse_config(_read_yaml(path), where=f"{path}: ", base_dir=path.parent)
    return dataclasses.replace(s, source=str(path))


def default_params() -> Params:
    return load_config("default").params


def params_to_dict(params: Params) -> dict:
    out = {}
    for name, value in params.flat().items():
        v = np.asarray(value)
        out[name] = v.item() if v.ndim == 0 else v.tolist()
    return out


def config_to_dict(config: Config) -> dict:
    out = {}
    for f in dataclasses.fields(Config):
        v = getattr(config, f.name)
        if f.name == "background":  # a model is written as the path of its file (None if never saved)
            v = None if v is None else v.source
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def dump_config(settings_or_params, path: Union[str, os.PathLike, None] = None, config: Config | None = None,
                robot: str | None = None, header: str | None = None) -> str:
    """Write (or return) a YAML tracker file for ``Params`` (+ optional ``Config``)."""
    if isinstance(settings_or_params, TrackerSettings):
        params, config, robot = settings_or_params.params, settings_or_params.config, settings_or_params.robot
    else:
        params = settings_or_params
    doc: dict = {}
    if robot:
        doc["robot"] = robot
    if config is not None:
        doc["config"] = config_to_dict(config)
    doc["params"] = params_to_dict(params)
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    if path is not None:
        Path(path).write_text(text)
    return text
