"""The compiled programs of ``jaxtrack tune`` — the only jitted / sharded code of the
package.

For a chunk of ``S`` settings the program computes, for every (setting, recording), a
``lax.scan`` of the tracker over the frames and then
:func:`jaxtrack.metrics.clear_mot_jax` on the track tables and
:func:`jaxtrack.tune.objectives.labelfree_counts_jax` on the tables and the tracker's
counts, returning only the :class:`~jaxtrack.metrics.MOTCounts` and the
:class:`~jaxtrack.tune.objectives.LabelFreeCounts` (the track tables never leave the
device). A recording without ground truth has one object that never counts. Padded
frames (``ScoreInputs.mask`` False) leave the tracker state unchanged and count for neither
truth nor tracks.

Two kinds:

* ``"track"`` (perception reused): perception — deprojection, cuts, self-filter,
  clustering — runs once per frame with the base params (:func:`perceive_recording`, a
  jitted ``lax.map`` of :func:`jaxtrack.pipeline.perceive` in fixed-size frame chunks, giving
  stacked ``ClusterTable`` s and, with ``split_merges``, voxel tables), and the program
  ``vmap`` s the tracker's step over settings and recordings (:func:`track_scan_body`:
  :func:`jaxtrack.pipeline.track` with the fused step's camera drop-out test, from each
  recording's :func:`camera_view`).
* ``"full"``: every setting runs the fused step (:func:`jaxtrack.pipeline.run`), settings
  and recordings of a device's slice one after the other (``lax.map``: under ``vmap`` the
  clustering's ``lax.switch`` over size buckets would become a select that runs every bucket;
  measured on the paper recording: 24-27 s per setting batched vs 3.9 s for one plain run).

Scale-out: the settings axis is sharded over the given devices with ``jax.shard_map`` over a
1-D ``Mesh`` named ``"settings"``; each device runs its slice of a chunk independently (no
collectives inside the program); recordings and perception tables are replicated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from .. import metrics, pipeline
from .. import tracks as _tracks
from ..capacity import fit_config, pad_last, stacked_frames
from ..dataset import Recording
from ..types import Config, Params, pytree_dataclass
from .objectives import labelfree_counts_jax

__all__ = ["ID_CAPACITY", "PERCEPTION_CHUNK", "ScoreInputs", "Scoring", "program", "perceive_recording", "camera_view",
           "track_scan_body",
           "compiled_perception", "mesh_of", "to_global", "compiled_bytes", "single_run"]

#: frames per perception call (a static shape: one compilation for any recording length).
PERCEPTION_CHUNK = 64
#: co-occurrence width of clear_mot_jax (track ids are taken modulo it; overflow counted).
ID_CAPACITY = 512


@pytree_dataclass
class ScoreInputs:
    """Ground truth of one recording padded to T frames and O objects (add a leading R axis
    for a batch): ``mask`` (T,) real frames, ``stamps`` (T,) s, ``gt_pos`` (T,O,3) m,
    ``gt_valid`` (T,O) the object counts in that frame, ``gt_vel`` (T,O,3) m/s."""

    mask: jax.Array
    stamps: jax.Array
    gt_pos: jax.Array
    gt_valid: jax.Array
    gt_vel: jax.Array


@dataclass(frozen=True)
class Scoring:
    """Static scoring options: match ``threshold`` (m) and velocity ``settle`` time (s)."""

    threshold: float = metrics.DEFAULT_THRESHOLD
    settle: float = 1.0


def _score(params: Params, tracks, counts, centroids, truth: ScoreInputs, scoring: Scoring):
    """Track tables (T,M), TrackCounts (T,) and cluster centroids (T,K,3) of one (setting,
    recording) -> (MOTCounts, LabelFreeCounts)."""
    hyp = metrics.hypothesis_mask(tracks, xp=jnp) & truth.mask[:, None]
    mot = metrics.clear_mot_jax(
        truth.gt_pos, truth.gt_valid & truth.mask[:, None], tracks.position, tracks.id, hyp, scoring.threshold,
        id_capacity=ID_CAPACITY, velocity=metrics.VelocityInputs(truth.stamps, truth.gt_vel, tracks.velocity,
                                                                 tracks.velocity_valid, scoring.settle))
    return mot, labelfree_counts_jax(tracks, counts, truth.stamps, truth.mask, params.life.min_hits, centroids)


def camera_view(rec: Recording, t: int, config: Config):
    """What :func:`jaxtrack.pipeline.dropout_hidden` reads of ``rec``'s frames, for a
    tracking-only scan: ``(camera_valid (t, C) bool, intrinsics (C, 3, 3), extrinsics (C, 4,
    4))``, padded to ``t`` frames like the cluster tables, every camera valid for a
    synchronised rig (as ``Recording.frame`` gives it to the Tracker); None without depth
    cameras."""
    if not config.num_cameras or rec.depth is None:
        return None
    valid = np.asarray(rec.stacked().camera_valid, bool)   # views of the depth, no copy
    return pad_last(valid, t), np.asarray(rec.intrinsics, np.float32), np.asarray(rec.extrinsics, np.float32)


def track_scan_body(params: Params, view, *, config: Config):
    """The scan body of a tracking-only run over perceived frames: ``(state, ((clusters,
    voxels), camera_valid, stamp, mask)) -> (state, (TrackTable, TrackCounts))``, the
    tracker's own step on them (``pipeline.track`` with the drop-out test of
    ``pipeline.step``, from ``view`` = :func:`camera_view` without its time axis, or None);
    frames where ``mask`` is False leave the state unchanged."""

    def body(s, xs):
        (cl, vx), valid, st, m = xs
        hidden = None
        if view is not None:
            seen = SimpleNamespace(camera_valid=valid, intrinsics=view[1], extrinsics=view[2])
            hidden = pipeline.dropout_hidden(params.perception, seen, config)
        s2, table, tc = pipeline.track(params, s, cl, st, config=config, voxels=vx, hidden_fn=hidden)
        s2 = jax.tree_util.tree_map(lambda a, b: jnp.where(m, a, b), s2, s)
        return s2, (table, tc)

    return body


def _one_tracking(params: Params, clusters, truth: ScoreInputs, *, config: Config, scoring: Scoring):
    """One setting, one recording, perception given (``clusters``: ``(cluster tables,
    voxels, camera view)``): scan of the tracker's step (:func:`track_scan_body`)."""
    cl, vx, view = clusters
    body = track_scan_body(params, view, config=config)
    valid = None if view is None else view[0]
    init = _tracks.empty_state(config)
    _, (tracks, counts) = jax.lax.scan(body, init, ((cl, vx), valid, truth.stamps, truth.mask))
    return _score(params, tracks, counts, cl.centroid, truth, scoring)


def _one_full(params: Params, frames, robot, truth: ScoreInputs, *, config: Config, scoring: Scoring):
    """One setting, one recording: the fused step (``pipeline.run``)."""
    _, out = pipeline.run(params, _tracks.empty_state(config), frames, config=config,
                          robot=robot, mask=truth.mask)
    return _score(params, out.tracks, out.counts.tracks, out.clusters.centroid, truth, scoring)


def program(kind: str, config: Config, scoring: Scoring, mesh: Mesh):
    """``jit(shard_map(settings x recordings))`` of one kind.

    ``"track"``: ``f(params (S,...), clusters (R,T,K,...), truth (R,...))``;
    ``"full"``: ``f(params (S,...), frames (R,T,...), robot, truth (R,...))``; both return
    (MOTCounts, LabelFreeCounts) with leading (S, R) axes, S sharded over the mesh."""
    if kind == "track":
        def one(p, cl, tr):
            return _one_tracking(p, cl, tr, config=config, scoring=scoring)

        local = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)), in_axes=(0, None, None))
        n_data = 2
    else:
        def per_rec(p, fr, rb, tr):
            return jax.lax.map(lambda x: _one_full(p, x[0], rb, x[1], config=config, scoring=scoring), (fr, tr))

        def local(ps, fr, rb, tr):
            return jax.lax.map(lambda p: per_rec(p, fr, rb, tr), ps)

        n_data = 3
    sharded = jax.shard_map(local, mesh=mesh, in_specs=(P("settings"),) + (P(),) * n_data,
                            out_specs=P("settings"), check_vma=False)
    return jax.jit(sharded)


def _perceive_chunk(params, frames, robot, *, config):
    def one(fr):
        per = pipeline.perceive(params, fr, config=config, robot=robot)
        return per.clusters, per.voxels  # voxels: None unless config.split_merges

    return jax.lax.map(one, frames)


def _shape_key(tree) -> tuple:
    return (jax.tree_util.tree_structure(tree),
            tuple((np.shape(a), str(np.asarray(a).dtype)) for a in jax.tree_util.tree_leaves(tree)))


def compiled_perception(params: Params, frames, robot, config: Config, cache: dict):
    """The compiled perception of a chunk of frames of these shapes (cached in ``cache``)."""
    key = ("perceive", config, _shape_key((params, frames, robot)))
    fn = cache.get(key)
    if fn is None:
        fn = cache[key] = jax.jit(lambda p, f, r: _perceive_chunk(p, f, r, config=config)).lower(
            params, frames, robot).compile()
    return fn


def perceive_recording(params: Params, rec: Recording, *, config: Config, robot=None, t: Optional[int] = None,
                       chunk: int = PERCEPTION_CHUNK, cache: dict | None = None):
    """Perception of every frame of ``rec`` (padded to ``t`` frames) -> stacked
    ``(ClusterTable (T, K, ...), VoxelTable (T, V) or None)`` as numpy. Jitted ``lax.map`` in
    chunks of ``chunk`` frames (one compilation)."""
    t = len(rec) if t is None else t
    cache = {} if cache is None else cache
    n = len(rec)
    full = stacked_frames(rec, n, config.max_points)

    def take(idx):
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], full)

    fn = compiled_perception(params, take(np.zeros(chunk, int)), robot, config, cache)
    parts = [jax.device_get(fn(params, take(np.minimum(np.arange(i0, i0 + chunk), n - 1)), robot))
             for i0 in range(0, n, chunk)]
    cl = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *parts)
    return jax.tree_util.tree_map(lambda a: pad_last(a, t), cl)


def mesh_of(devices=None) -> Mesh:
    """A 1-D mesh ``("settings",)`` over ``devices`` (default: ``jax.devices()``, every device
    of every process)."""
    devs = list(jax.devices() if devices is None else devices)
    return Mesh(np.array(devs), ("settings",))


def to_global(x, sharding):
    """Host numpy pytree -> global jax.Arrays with ``sharding`` (works across processes)."""

    def one(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda idx: a[idx])

    return jax.tree_util.tree_map(one, x)


def compiled_bytes(compiled) -> int:
    """Arguments + outputs + temporaries of a compiled program (XLA's memory analysis)."""
    m = compiled.memory_analysis()
    if m is None:  # pragma: no cover - backend without analysis
        return 0
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)


def single_run(rec: Recording, params: Params, *, config: Config, robot=None, repeats: int = 1) -> dict:
    """One ordinary tracker run (the fused step, ``pipeline.run``) over ``rec``: compile
    time and the run time (min over ``repeats``), for comparing a sweep's cost with."""
    config = fit_config(config, [rec])
    frames = jax.tree_util.tree_map(jnp.asarray, stacked_frames(rec, len(rec), config.max_points))
    st = _tracks.empty_state(config)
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
