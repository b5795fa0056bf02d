"""jaxtrack: depth-only object cluster tracking and velocity estimation around a robot arm.

The pipeline, one module per stage (see README "Architecture"):
``cameras`` (deprojection) -> ``robot`` (FK, signed distance, self-filter) ->
``cluster`` (voxel grid connected components) -> ``associate`` (gates, assignment) ->
``kalman`` (batched constant-velocity filter) -> ``tracks`` (track table life cycle),
composed into one jitted step by ``pipeline``.
"""

from . import robot  # noqa: F401
from .config import ConfigError, dump_config, load_config  # noqa: F401
from .pipeline import Tracker  # noqa: F401
from .types import (  # noqa: F401
    ClusterTable,
    Config,
    Counts,
    Frame,
    GroundTruth,
    Output,
    Params,
    Recording,
    Shapes,
    TrackerState,
    TrackTable,
)

__version__ = "0.1.0"
