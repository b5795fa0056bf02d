"""``jaxtrack fit``: a gradient fit of the Kalman filter's noise parameters on the
innovation likelihood of recordings, without ground truth.

::

    from jaxtrack import tune
    res = tune.fit(recordings, params, config=cfg)       # r_diag and q_diag by default
    res.params, res.history, res.converged

Objective: the label-free ``nll`` of :mod:`jaxtrack.tune.objectives` (mean negative
log-likelihood per observed cluster: the Gaussian innovation NLL of every confirmed track's
update, ``ln V`` for every cluster no track explained), averaged over the recordings. The
fitted fields are log-parameterised (``value = exp(theta)``, so they stay positive) and
optimised with Adam (optax) on ``theta``.

Association held fixed per iteration: the tracker runs forward with the current values
(perception once, with the starting params; the tracker — gates, assignment, Kalman filter —
per iteration, ``vmap`` over the recordings of a ``lax.scan`` over the frames) and the
gradient flows through the Kalman filter only: the assignment is piecewise constant in the
params, and :mod:`jaxtrack.tracks` stops the gradient at its cost matrix. Which clusters
update which track may change from one iteration to the next (the objective then jumps; the
best iterate is kept). A smoothed (soft) gate was not built.

Stopping: after ``steps`` iterations, or once the objective's relative change stayed below
``tol`` for ``patience`` iterations in a row. Outputs: the best iterate's params (lowest
objective seen) as a tracker YAML, written atomically; an input is never overwritten.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import tracks as _tracks
from ..capacity import fit_config, pad_last
from ..config import ConfigError
from ..dataset import Recording
from ..errors import UsageError
from ..types import Config, Params
from . import program as prog
from .objectives import log_volume
from .space import _parse_key

__all__ = ["FIT_FIELDS", "DEFAULT_FIT", "FitOptions", "FitResult", "fit", "fit_keys", "nll_objective", "main"]

#: the filter fields a fit may change (all positive: variances, the IMM's switch rate and
#: the scale of its quiet model's velocity noise).
FIT_FIELDS = ("r_diag", "q_diag", "q_acc", "p0_pos", "p0_vel", "p0_acc", "imm_switch", "imm_quiet")
#: what ``jaxtrack fit`` fits by default.
DEFAULT_FIT = ("r_diag", "q_diag")


@dataclass(frozen=True)
class FitOptions:
    """How :func:`fit` optimises.

    Attributes:
      steps: the most iterations (at least 1).
      lr: Adam's step on the log-values (0.3 = about 30 % per step).
      tol, patience: stop once the objective's relative change stayed below ``tol`` for
        ``patience`` iterations in a row.
    """

    steps: int = 100
    lr: float = 0.3
    tol: float = 1e-4
    patience: int = 5


@dataclass
class FitResult:
    """What :func:`fit` returns.

    Attributes:
      params: the best iterate's Params (lowest objective); start: the starting Params.
      keys: the fitted keys (``"r_diag"``, ``"q_diag[3:]"``); values: key -> fitted value.
      history: the objective (nats per observed cluster) at every iteration's params.
      steps: iterations run; converged: stopped on the relative-change test.
      per_recording: the best iterate's objective per recording; wall_s: seconds.
    """

    params: Params
    start: Params
    keys: tuple
    values: dict
    history: list = field(default_factory=list)
    steps: int = 0
    converged: bool = False
    per_recording: Optional[np.ndarray] = None
    wall_s: float = 0.0

    @property
    def objective(self) -> float:
        return float(np.min(self.history)) if self.history else float("nan")


def fit_keys(spec: Sequence[str] | str, base: Params) -> tuple:
    """``"r_diag,q_diag[3:]"`` (or a list) -> ((key, field, index or slice or None), ...),
    checked: only :data:`FIT_FIELDS`, each field at most once."""
    keys = [k.strip() for k in (spec.split(",") if isinstance(spec, str) else spec) if k.strip()]
    if not keys:
        raise UsageError(f"--params: name at least one of {list(FIT_FIELDS)}")
    out, seen = [], set()
    for k in keys:
        try:
            name, idx = _parse_key(k, base, "--params: ")
        except ConfigError as e:
            raise UsageError(str(e)) from None
        if name not in FIT_FIELDS:
            raise UsageError(f"--params: {k!r} is not a filter noise field; choose from {list(FIT_FIELDS)}")
        if name in seen:
            raise UsageError(f"--params: {name} named twice; give it once (a slice such as q_diag[3:] or whole)")
        seen.add(name)
        out.append((k, name, idx))
    return tuple(out)


def _initial_theta(base: Params, keys) -> tuple:
    theta = []
    for k, name, idx in keys:
        v = np.asarray(base.get(name), np.float64)
        v = v if idx is None else v[idx]
        if np.any(v <= 0):
            raise UsageError(f"--params: {k} starts at {v.tolist()}; a log-parameterised fit needs positive values "
                             "(set it in the --config)")
        theta.append(jnp.asarray(np.log(v), jnp.float32))
    return tuple(theta)


def _with_theta(base: Params, keys, theta) -> Params:
    p = base
    for (_, name, idx), th in zip(keys, theta):
        v = jnp.exp(th) if idx is None else jnp.asarray(p.get(name)).at[idx].set(jnp.exp(th))
        p = p.replace(**{name: v})
    return p


def nll_objective(base: Params, keys, config: Config):
    """``f(theta, clusters (R,T,..), voxels, view, stamps (R,T), mask (R,T)) -> (mean nll, per
    recording (R,))``: the fit's objective (module docstring), pure and differentiable in
    ``theta`` (a tuple of log-values, one per key); ``view``: the recordings' stacked
    ``program.camera_view`` (or None), so the scan is the tracker's own step."""
    log_v = log_volume(config)

    def one(theta, clusters, voxels, view, stamps, mask):
        params = _with_theta(base, keys, theta)
        step = prog.track_scan_body(params, view, config=config)

        def body(s, xs):
            s2, (_, tc) = step(s, xs)
            m = xs[3]
            u = (tc.tracks_born + tc.tracks_dropped).astype(jnp.float32)
            return s2, (jnp.where(m, tc.nll_sum, 0.0), jnp.where(m, tc.innov_n, 0).astype(jnp.float32),
                        jnp.where(m, u, 0.0))

        init = _tracks.empty_state(config)
        valid = None if view is None else view[0]
        _, (nll, n, u) = jax.lax.scan(body, init, ((clusters, voxels), valid, stamps, mask))
        n_all = jax.lax.stop_gradient(jnp.sum(n) + jnp.sum(u))
        return (jnp.sum(nll) + log_v * jnp.sum(u)) / jnp.maximum(n_all, 1.0)

    def f(theta, clusters, voxels, view, stamps, mask):
        per = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0))(theta, clusters, voxels, view, stamps, mask)
        return jnp.mean(per), per

    return f


def _inputs(recs: Sequence[Recording], params: Params, config: Config, robot):
    """Perception of every recording (once, with the starting params), padded to a common
    length: (clusters, voxels, camera views, stamps, mask) stacked over the recordings."""
    t = max(len(r) for r in recs)
    tables = [(*prog.perceive_recording(params, r, config=config, robot=robot, t=t), prog.camera_view(r, t, config))
              for r in recs]
    cl, vx, view = jax.tree_util.tree_map(lambda *a: np.stack(a), *tables)
    stamps = np.stack([pad_last(np.asarray(r.stamps, np.float32), t) for r in recs])
    mask = np.stack([np.arange(t) < len(r) for r in recs])
    return cl, vx, view, stamps, mask


def fit(recordings: Sequence[Recording], params: Params, *, config: Config, robot=None,
        fields: Sequence[str] | str = DEFAULT_FIT, options: FitOptions = FitOptions(),
        progress: bool = False) -> FitResult:
    """Fit the filter fields ``fields`` of ``params`` to ``recordings`` (no ground truth
    needed); see the module docstring. ``options`` (:class:`FitOptions`): the step limit,
    Adam's learning rate and the relative-change stop (``tol``/``patience``)."""
    if options.steps < 1:
        raise UsageError(f"--steps must be at least 1, got {options.steps}")
    recs = list(recordings)
    if not recs:
        raise UsageError("fit needs at least one recording")
    t0 = time.perf_counter()
    config = fit_config(config, recs)
    keys = fit_keys(fields, params)
    data = jax.tree_util.tree_map(jnp.asarray, _inputs(recs, params, config, robot))
    history, best, best_per, converged = _descend(nll_objective(params, keys, config), _initial_theta(params, keys),
                                                  data, options, progress)
    fitted = jax.tree_util.tree_map(np.asarray, _with_theta(params, keys, best))
    values = {k: np.asarray(fitted.get(name))[idx if idx is not None else slice(None)].tolist()
              for k, name, idx in keys}
    return FitResult(params=fitted, start=params, keys=tuple(k for k, _, _ in keys), values=values, history=history,
                     steps=len(history), converged=converged, per_recording=best_per,
                     wall_s=time.perf_counter() - t0)


def _descend(f, theta, data, options: FitOptions, progress: bool):
    """Adam on ``f(theta, *data) -> (value, per recording)`` until the step limit or the
    relative-change stop: (history, best theta, its per-recording values, converged)."""
    import optax

    vg = jax.jit(jax.value_and_grad(f, has_aux=True))
    opt = optax.adam(options.lr)
    state = opt.init(theta)

    @jax.jit
    def apply(theta, grads, state):
        upd, state = opt.update(grads, state, theta)
        return optax.apply_updates(theta, upd), state

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=options.steps, desc="fit", unit="step", file=sys.stderr)
    history, best, best_per, calm, converged = [], None, None, 0, False
    for _ in range(options.steps):
        (val, per), grads = vg(theta, *data)
        val = float(val)
        if not np.isfinite(val):
            raise UsageError(f"fit: the objective became {val} (no confirmed track was measured?); "
                             "try a smaller --lr or check that the recordings show moving objects")
        if best is None or val < history[int(np.argmin(history))]:
            best, best_per = theta, np.asarray(per)
        if history:
            calm = calm + 1 if abs(val - history[-1]) <= options.tol * max(abs(history[-1]), 1e-12) else 0
        history.append(val)
        if bar is not None:
            bar.set_postfix(nll=f"{val:.4f}")
            bar.update(1)
        if calm >= options.patience:
            converged = True
            break
        theta, state = apply(theta, grads, state)
    if bar is not None:
        bar.close()
    return history, best, best_per, converged


# --------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------


def _compare(recs, res: FitResult, settings, robot) -> dict:
    """The starting and the fitted params side by side (label-free scores and, on the
    recordings with ground truth, MOT scores — never used by the fit)."""
    from .space import parse_space
    from .sweep import SweepOptions, sweep

    settings_list = [{name: np.asarray(p.get(name)).tolist() for _, name, _ in fit_keys(res.keys, res.start)}
                     for p in (res.start, res.params)]
    space = parse_space({"mode": "list", "settings": settings_list}, res.start)
    sw = sweep(recs, space, config=settings.config, robot=robot, options=SweepOptions(objective="nll"))
    keys = ("nll", "matched_fraction", "nis_mean", "nis_in_band", "pred_err")
    truth = bool(np.any(sw.has_truth))
    if truth:
        keys += ("idf1", "mota", "velocity_rmse")
    return {"start": {k: float(sw.scores[k][0]) for k in keys}, "fitted": {k: float(sw.scores[k][1]) for k in keys},
            "ground_truth": [n for n, t in zip(sw.names, sw.has_truth) if t]}


def main(args) -> int:
    """Run ``jaxtrack fit`` for parsed ``args`` (see the module docstring); returns 0."""
    import json

    from .. import jsonsafe
    from ..config import TrackerSettings, config_files, dump_config, load_config
    from ..io.files import check_outputs, write_text
    from .sweep import load_recordings

    out = Path(args.out)
    if out.suffix not in (".yaml", ".yml"):
        raise UsageError(f"--out {out}: the fitted config is a YAML file; give a path ending in .yaml")
    check_outputs({"RECORDINGS": [r for r in args.recordings if Path(r).exists()],
                   "--config": config_files(args.config)}, {"--out": out})
    quiet = bool(getattr(args, "json", False))
    settings = load_config(args.config)
    robot = None
    if settings.robot:
        from ..robot import load_robot

        robot = load_robot(settings.robot)
    recs = load_recordings(list(args.recordings), robot=robot, progress=not quiet, need_truth=False)
    res = fit(recs, settings.params, config=settings.config, robot=robot, fields=args.params,
              options=FitOptions(steps=args.steps, lr=args.lr, tol=args.tol), progress=not quiet)
    cmp = _compare(recs, res, settings, robot)
    names = [str(r.meta.get("name", i)) for i, r in enumerate(recs)]
    header = (f"jaxtrack fit: {', '.join(res.keys)} on {', '.join(names)}; label-free nll "
              f"{res.history[0]:.4f} -> {res.objective:.4f} nats per cluster in {res.steps} steps"
              + (" (converged)" if res.converged else " (step limit)"))
    write_text(out, dump_config(TrackerSettings(config=settings.config, params=res.params, robot=settings.robot),
                                header=header))
    report = jsonsafe.tree({"recordings": names, "fitted": res.values, "steps": res.steps,
                            "converged": res.converged, "objective": {"start": res.history[0], "best": res.objective},
                            "wall_s": res.wall_s, "compare": cmp, "out": str(out)})
    if quiet:
        print(json.dumps(report, indent=2))
        return 0
    print(header)
    for k, name, idx in fit_keys(res.keys, res.start):
        start = np.asarray(res.start.get(name))[idx if idx is not None else slice(None)].tolist()
        print(f"  {k}: {start} -> {res.values[k]}")
    cols = list(cmp["start"])
    w = [max(len(c), 10) + 2 for c in cols]
    print(f"{'':8s}" + "".join(f"{c:>{n}s}" for c, n in zip(cols, w)))
    for part in ("start", "fitted"):
        print(f"{part:8s}" + "".join(f"{cmp[part][c]:{n}.5g}" for c, n in zip(cols, w)))
    if cmp["ground_truth"]:
        print(f"(idf1, mota, velocity_rmse from the ground truth of {', '.join(cmp['ground_truth'])}: "
              "reported only, never seen by the fit)")
    print(f"fit took {res.wall_s:.1f} s; wrote {out}")
    return 0
