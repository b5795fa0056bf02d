"""jaxtrack: depth-only object cluster tracking and velocity estimation around a robot arm.

The pipeline, one module per stage (see README "Architecture"):
``cameras`` (deprojection) -> ``robot`` (FK, signed distance, self-filter) ->
``cluster`` (voxel grid connected components) -> ``associate`` (gates, assignment) ->
``kalman`` (batched constant-velocity filter) -> ``measure`` (each track's measurement,
views cut off at an edge) -> ``tracks`` (track table life cycle), composed into one jitted
step by ``pipeline``.

The names below are imported on first use (``jaxtrack.Tracker``, ``from jaxtrack import
Config``), so that ``import jaxtrack.cli`` does not load JAX before the command line has
installed its Ctrl-C handling (``jaxtrack.interrupts``).
"""

import importlib

__version__ = "0.1.0"

_LAZY = {
    **{name: "types" for name in ("ClusterTable", "Config", "Counts", "Frame", "Output", "Params", "Shapes",
                                  "TrackerState", "TrackTable")},
    "GroundTruth": "dataset", "Recording": "dataset",
    "ConfigError": "config", "dump_config": "config", "load_config": "config",
    "JaxtrackError": "errors",
    "Tracker": "pipeline",
}
_SUBMODULES = ("robot",)

__all__ = sorted(_LAZY) + list(_SUBMODULES)


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
