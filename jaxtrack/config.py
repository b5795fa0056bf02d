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
import math
import os
import re
from pathlib import Path
from typing import Any, Union

import jax.numpy as jnp
import numpy as np
import yaml

from .errors import ConfigError, SizeLimitError
from .types import Config, Params

__all__ = [
    "ConfigError",
    "ConfigSizeError",
    "check_memory",
    "config_files",
    "read_yaml",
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


class ConfigSizeError(ConfigError, SizeLimitError):
    """A configuration whose step would need more memory than the limit."""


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


def read_yaml(path: Union[str, os.PathLike], error: type = ConfigError) -> dict:
    """A YAML file whose top level is a mapping (empty file -> ``{}``).

    Raises ``error`` (a ``JaxtrackError`` class) with one line naming the file: for a file
    that is not UTF-8 text (a binary file given by mistake), a YAML syntax error (with its
    line and column), or a top level that is not a mapping.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not a YAML text file (byte {e.start} is not UTF-8 text); give a YAML file") from None
    if "\x00" in text:
        raise error(f"{path}: not a YAML text file (it contains NUL bytes); give a YAML file")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark is not None else str(path)
        problem = getattr(e, "problem", None) or getattr(e, "context", None)
        if problem is None and getattr(e, "reason", None):  # a character YAML does not allow
            problem = f"{e.reason}: #x{int(e.character):04x} at character {e.position}"
        raise error(f"{where}: not valid YAML ({problem}); fix the syntax at that line") from None
    except RecursionError:
        raise error(f"{path}: YAML nested too deeply; flatten the file") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise error(f"{path}: the top level must be a mapping (key: value lines), got {type(data).__name__}")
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
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be a finite number, got {value!r}")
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
           "q_acc", "p0_acc", "imm_switch", "imm_quiet",
           "view_gain", "face_gain", "cut_gain", "round_fit", "robot_shell", "depth_noise", "robot_sigmas", "range_min", "min_cluster_points", "max_coast", "max_coast_tentative", "max_hidden", "min_hits",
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
    if not 0 < float(pp.flying_angle) <= 90:
        raise ConfigError(f"{where}params.flying_angle: degrees off face-on, must be in (0, 90] (90 turns the "
                          f"mixed-pixel filter off), got {float(pp.flying_angle)}")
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


#: the largest grid the clustering can index (cells are int32 linear indices)
MAX_GRID_CELLS = 2**31 - 1
#: the share of the memory limit one step may take; the rest is for the JAX runtime, the
#: recording being read and the outputs
STEP_MEMORY_SHARE = 0.75


def parse_bytes(text: str, name: str) -> int:
    """``"8GB"`` / ``"512M"`` / ``"2e9"`` -> bytes (decimal units); ``name`` is the
    setting the text came from, for the error."""
    m = re.match(r"^\s*([\d.]+(?:[eE][+-]?\d+)?)\s*([kKmMgGtT]?)[bB]?\s*$", str(text))
    if not m:
        raise ConfigError(f"{name}={text!r}: expected bytes such as 2e9, 512MB or 8GB")
    return int(float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}[m.group(2).lower()])


def memory_limit() -> tuple[int, str]:
    """(bytes, where it comes from) that one tracker may use: ``$JAXTRACK_MEMORY_LIMIT``
    (e.g. ``8GB``) if set, else the smallest of the host RAM, the cgroup's ``memory.max``
    and the address-space rlimit."""
    env = os.environ.get("JAXTRACK_MEMORY_LIMIT")
    if env:
        return parse_bytes(env, "JAXTRACK_MEMORY_LIMIT"), "JAXTRACK_MEMORY_LIMIT"
    limits = []
    try:
        limits.append((os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "host RAM"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - exotic platforms
        pass
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            limits.append((int(text), "cgroup memory.max"))
    except OSError:
        pass
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_AS)[0]
        if soft != resource.RLIM_INFINITY and soft > 0:
            limits.append((int(soft), "ulimit -v"))
    except (ImportError, OSError, ValueError):  # pragma: no cover
        pass
    return min(limits) if limits else (8 * 10**9, "assumed 8 GB")


def estimate_step_bytes(config: Config) -> int:
    """A rough upper estimate of the memory one compiled step needs for ``config``.

    The dense cell grid of the clustering dominates at large grids (one int32 per cell:
    XLA allocated 6.9 GB for 1200^3 cells); the rest scales with the point capacity
    (C*H*W + max_points points, ~64 bytes each through deprojection, cuts and the
    self-filter), the voxel capacity (a 26-neighbour int32 table and per-voxel sums) and
    the tracks x clusters gate matrices."""
    cells = math.prod(int(s) for s in config.grid_shape)
    n = int(config.num_cameras) * int(config.image_height) * int(config.image_width) + int(config.max_points)
    v, k, m = int(config.max_voxels), int(config.max_clusters), int(config.max_tracks)
    return 4 * cells + 64 * n + (26 * 4 + 64) * v + 8 * 4 * k * m + 200 * (k + m) + 4 * 6 * 6 * m


def _gb(b: float) -> str:
    return f"{b / 1e9:.3g} GB" if b >= 1e8 else f"{b / 1e6:.3g} MB"


def check_memory(config: Config, where: str = "") -> int:
    """Refuse a ``Config`` whose step would not fit (before anything is allocated or
    compiled): a grid beyond int32 indexing, or an estimate (``estimate_step_bytes``)
    above ``STEP_MEMORY_SHARE`` of ``memory_limit()``. Raises ``SizeLimitError`` (a ``ConfigError``) naming the
    estimate, the limit and the keys to change; returns the estimate."""
    cells = math.prod(int(s) for s in config.grid_shape)
    shape = "x".join(str(int(s)) for s in config.grid_shape)
    if cells > MAX_GRID_CELLS:
        raise ConfigSizeError(f"{where}config.grid_shape {shape}: {cells:.3g} cells, over the {MAX_GRID_CELLS:.3g} "
                              "the clustering can index; raise voxel_size or cut grid_shape")
    need = estimate_step_bytes(config)
    limit, source = memory_limit()
    if need > STEP_MEMORY_SHARE * limit:
        raise ConfigSizeError(f"{where}config.grid_shape {shape}: a step needs ~{_gb(need)}, over {STEP_MEMORY_SHARE:.0%} "
                              f"of the {_gb(limit)} limit ({source}); raise voxel_size or cut grid_shape/max_*")
    return need


def _base_path(value: Any, base_dir: Path | None, where: str) -> Path:
    """The file a ``base:`` entry names (relative to the file that names it, else a path or
    a name in ``configs/``)."""
    if not isinstance(value, (str, os.PathLike)) or not str(value).strip():
        raise ConfigError(f"{where}base: expected one file name or path (e.g. base: default), got {value!r}")
    base_file = Path(value)
    if base_dir is not None and not base_file.is_absolute() and (base_dir / base_file).exists():
        base_file = base_dir / base_file
    return config_path(base_file)


def _resolve_base(data: dict, where: str, base_dir: Path | None, chain: tuple = ()) -> tuple[dict, Path | None]:
    """Merge the ``base:`` chain under ``data``; refuse cycles (a -> b -> a, a file basing on
    itself) and entries that are not one file name. Returns (merged data, last base dir)."""
    seen = list(chain)
    while data.get("base") is not None:
        bpath = _base_path(data["base"], base_dir, where)
        key = bpath.resolve()
        if key in seen:
            loop = " -> ".join(p.name for p in seen[seen.index(key):] + [key])
            raise ConfigError(f"{where}base: chain loops ({loop}); remove one of these base: entries")
        seen.append(key)
        data = _merge(read_yaml(bpath), {k: v for k, v in data.items() if k != "base"})
        base_dir = bpath.parent
    return data, base_dir


def config_files(name_or_path: Union[str, os.PathLike, None] = None) -> list[Path]:
    """The files a tracker config reads: itself, then its ``base:`` chain (resolved paths).
    Commands use this to refuse outputs that would overwrite one of them."""
    path = config_path(name_or_path if name_or_path is not None else "default")
    files = [path.resolve()]
    data = read_yaml(path)
    while data.get("base") is not None:
        bpath = _base_path(data["base"], path.parent, f"{path}: ").resolve()
        if bpath in files:
            break
        files.append(bpath)
        data, path = read_yaml(bpath), bpath
    return files


def parse_config(data: dict, where: str = "", base_dir: Path | None = None, _chain: tuple = ()) -> TrackerSettings:
    """Build validated settings from a mapping (the parsed YAML)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}expected a mapping with 'config' and/or 'params', got {type(data).__name__}")
    own_dir = base_dir  # a background file is relative to the file that names it
    data, base_dir = _resolve_base(data, where, base_dir, _chain)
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
        kw["background"] = _background_file(kw["background"], own_dir if own_dir is not None else base_dir, where)
    try:
        config = Config(**kw)
    except ValueError as e:
        raise ConfigError(f"{where}{e}") from None
    check_memory(config, where)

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
    s = parse_config(read_yaml(path), where=f"{path}: ", base_dir=path.parent, _chain=(path.resolve(),))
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
        from .io.files import write_text

        write_text(path, text)
    return text
