"""Parameter tuning at scale: every setting of a search space scored against ground truth in
one compiled program, ``vmap`` over settings and recordings, ``lax.scan`` over frames.

::

    from jaxtrack import tune
    space = tune.load_space("tracking", base_params)          # configs/spaces/tracking.yaml
    result = tune.sweep(recordings, space, config=cfg, robot=robot)
    result.table          # pandas DataFrame, ranked, one row per setting
    result.best_params    # Params of the best setting

Modules:

* :mod:`jaxtrack.tune.space` — search-space YAML: parsing, validation, the stacked params.
* :mod:`jaxtrack.tune.program` — the compiled programs (the only jitted / sharded code):
  ``shard_map`` over devices of ``vmap`` over settings and recordings of a ``lax.scan`` of
  the tracker, scored on device by :func:`jaxtrack.metrics.clear_mot_jax`.
* :mod:`jaxtrack.tune.sweep` — the driver: recordings, grouping, chunking to a memory
  budget, gathering across processes, per-recording-averaged or pooled ranking.
* :mod:`jaxtrack.tune.report` — the ranked table, heatmaps and output files.
* :mod:`jaxtrack.tune.objectives` — the label-free objectives (innovation NLL, NIS,
  prediction error, 0.2 s lead error, stability) for recordings without ground truth.
* :mod:`jaxtrack.tune.agreement` — each label-free objective's pick against the
  truth-best on recordings with ground truth (``jaxtrack tune --agreement``).
* :mod:`jaxtrack.tune.fit` — ``jaxtrack fit``: a gradient fit of the filter's noise on the
  innovation likelihood (``tune.fit``).
* :mod:`jaxtrack.tune.cli` — ``jaxtrack tune``.

Perception reuse: when no swept key is a perception parameter (deprojection, cuts,
self-filter, clustering), perception runs once per frame and only the tracker is vmapped
over the settings; otherwise every setting runs the full fused step.

The name ``jaxtrack.tune.sweep`` is the function; its module is
``importlib.import_module("jaxtrack.tune.sweep")`` (``from jaxtrack.tune.sweep import ...``
works too); likewise ``jaxtrack.tune.agreement``. The toy data of the examples is
:mod:`jaxtrack.sim.toy`.
"""

from ..sim.toy import toy_config, toy_recording
from .agreement import Agreement, Target, agreement, agreement_of, plot_agreement
from .cli import main
from .fit import FitOptions, FitResult, fit
from .objectives import OBJECTIVES, SHORT_LIFE, labelfree_scores
from .program import ID_CAPACITY, PERCEPTION_CHUNK, perceive_recording, single_run
from .report import plot_heatmap, ranked_table
from .space import (
    DEFAULT_RANK,
    RANK_METRICS,
    SPACE_MODES,
    SearchSpace,
    load_space,
    parse_space,
    stack_params,
    touches_perception,
    with_base,
)
from .sweep import (
    PAD_WASTE,
    RANK_BY,
    RANK_TOL,
    SweepOptions,
    SweepResult,
    aggregate,
    default_memory_budget,
    group_recordings,
    init_distributed,
    load_recordings,
    rank_order,
    sweep,
)

__all__ = [
    "SPACE_MODES", "RANK_METRICS", "DEFAULT_RANK", "RANK_BY", "RANK_TOL", "PAD_WASTE", "ID_CAPACITY",
    "PERCEPTION_CHUNK", "SearchSpace", "SweepOptions", "SweepResult", "load_space", "parse_space", "stack_params",
    "with_base", "load_recordings", "touches_perception", "sweep", "aggregate", "rank_order", "single_run",
    "perceive_recording", "default_memory_budget", "init_distributed", "group_recordings", "ranked_table",
    "plot_heatmap", "toy_recording", "toy_config", "main", "fit", "FitOptions", "FitResult", "OBJECTIVES", "SHORT_LIFE",
    "labelfree_scores", "agreement", "agreement_of", "Agreement", "Target", "plot_agreement",
]
