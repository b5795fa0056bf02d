"""The track table's life cycle for one frame: predict, gate, assign, measure, update,
birth, death.

:func:`step` is pure, jittable (``config`` static), vmappable over ``params`` and keeps every
shape fixed (M track slots, K cluster slots). Per frame, in order:

1. ``dt = stamp - state.last_stamp`` (0 on the first frame; a stamp that is not finite or
   goes backwards predicts over 0 and is counted in ``dt_invalid``); the Kalman filter
   predicts every alive slot over dt (``motion: imm``: its two models, mixed first,
   :mod:`jaxtrack.imm`) and each track's ``since_update`` grows by dt.
2. Gates and cost (:mod:`jaxtrack.associate`): ``gating: fixed`` — the paper's gates on
   ``z_last + v * since_update`` (corrected Algorithm 1); ``gating: mahalanobis`` — the
   innovation-covariance gate or box overlap on the Kalman prediction. Then the assignment
   (``assignment``: ``greedy`` one-to-one lowest cost first, or ``paper``). With
   ``split_merges`` and the frame's voxels, a cluster that holds an established track's
   object (whole in its last view) and a newcomer touching it is cut along the track's
   predicted box, the newcomer's voxels becoming a cluster of their own, and the
   association runs again on that table (:mod:`jaxtrack.resegment`).
3. With ``split_merges``: a confirmed track that lost its best cluster to another confirmed
   track whose extent it lies in may be a duplicate of it: the one with fewer hits is deleted,
   unless the two were measured in the same frames (two objects: the track without the
   cluster only coasts; :func:`jaxtrack.associate.duplicate_tracks`); clusters shared by two or more confirmed
   tracks are split by voxel between them; left-over clusters that only one measured track admits are folded
   into its measurement (fragments), so neither starts a new track; so is a left-over
   piece of a robot-bridge group (``ClusterTable.group``, :func:`jaxtrack.cluster.robot_bridges`)
   another piece of which one track measures (:func:`bridge_owners`).
4. Each measured track: Kalman update with its centroid. When the view of the object
   changes sharply — other cameras see it, or its visible point count jumps —
   ``view_gain * view_change`` of the innovation re-anchors the position without reaching
   the velocity (:func:`view_change`). ``z_last``, ``volume``, ``n_points``, the box and
   the per-camera view are taken from the measurement; ``since_update = 0``, ``hits += 1``,
   ``missed = 0``; the velocity is valid from the second observation (birth counts as the
   first). Tracks without a measurement are predicted only ("coasting"): ``missed += 1``.
5. Death: a track matched at least ``max(min_hits, 2)`` times dies once
   ``since_update > max_coast`` seconds, any other (tentative, or confirmed at first sight
   with ``min_hits`` 1 but not seen again) once ``since_update > max_coast_tentative`` (the
   same behaviour at any frame rate); up
   to ``max_hidden`` seconds spent where only cameras without data could see it (a
   drop-out, ``hidden_fn``) do not count.
6. Birth: valid clusters that no track took, shared or folded, in cluster-slot order
   (largest first), fill the free slots in slot order. Existing tracks are never evicted;
   clusters that find no free slot are counted in ``tracks_dropped``. Ids count up from
   ``state.next_id`` and are never reused within a run. The pieces of one robot-bridge
   group start one track (its lowest slot; the others fold into its first measurement,
   :func:`bridge_leaders`); a part of the robot (:func:`robot_part`) starts none. A newborn has
   ``x = [centroid; 0]``, ``P = diag(p0)``, ``age = 0``, ``hits = 1``.
7. Status: ``TRACK_TENTATIVE`` until ``hits >= min_hits``; then ``TRACK_CONFIRMED`` in
   frames with a measurement and ``TRACK_COASTING`` in frames without one.

``clusters.valid`` is trusted as "a real cluster" (the clustering stage applies
``min_cluster_points``).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import associate, imm, kalman, resegment
from .measure import (
    Measurement,
    box_offsets,
    cut_anchored,
    cut_noise,
    direct,
    sphere_view,
    spread_known,
    with_fragments,
    with_split,
)
from .types import (
    TRACK_COASTING,
    TRACK_CONFIRMED,
    TRACK_EMPTY,
    TRACK_TENTATIVE,
    ClusterTable,
    Config,
    Params,
    TrackCounts,
    TrackerState,
    TrackTable,
    VoxelTable,
    pytree_dataclass,
)

__all__ = ["TrackCounts", "Measurement", "empty_state", "step", "track_table", "view_change"]


def _births(free, candidates):
    """Which cluster is born in which free slot.

    Args:
      free: (M,) bool free track slots; candidates: (K,) bool clusters to register.
    Returns:
      born_cluster (M,) int32 cluster slot born in each track slot (-1 none), birth_rank
      (M,) int32 order of that birth (0, 1, ...), n_born, n_dropped () int32.
    """
    k = candidates.shape[0]
    cand_rank = jnp.cumsum(candidates.astype(jnp.int32)) - 1
    n_cand = jnp.sum(candidates.astype(jnp.int32))
    # cand_list[j] = slot of the j-th candidate (largest clusters first).
    cand_list = jnp.full((k,), -1, jnp.int32).at[jnp.where(candidates, cand_rank, k)].set(
        jnp.arange(k, dtype=jnp.int32), mode="drop")
    free_rank = jnp.cumsum(free.astype(jnp.int32)) - 1
    n_free = jnp.sum(free.astype(jnp.int32))
    takes = free & (free_rank < n_cand)
    born_cluster = jnp.where(takes, cand_list[jnp.clip(free_rank, 0, k - 1)], -1)
    n_born = jnp.minimum(n_cand, n_free)
    return born_cluster, jnp.where(takes, free_rank, 0), n_born, n_cand - n_born


def _remembered_box(state: TrackerState, meas: Measurement, dt, memory):
    """The track's box about its position: per side and axis the measured one or the
    remembered one decayed over the time since the last measurement, whichever is larger."""
    since = (state.since_update + dt)[:, None]
    decay = jnp.exp(-since / jnp.maximum(jnp.asarray(memory, state.x.dtype), 1e-6))
    lo, hi = box_offsets(meas)
    return jnp.minimum(lo, decay * state.box_lo), jnp.maximum(hi, decay * state.box_hi)


def robot_part(clusters: ClusterTable, pp) -> Bool[Array, "K"]:
    """(K,) clusters whose points all lie within ``margin + robot_shell`` of the robot
    (``PerceptionParams.robot_shell``; the margin is the table's per-cluster ``margin``,
    else ``robot_margin``): parts of the real robot its model leaves out, not objects.
    False where the table has no ``robot_reach`` or the shell is 0."""
    if clusters.robot_reach is None:
        return jnp.zeros(clusters.valid.shape, bool)
    shell = jnp.asarray(pp.robot_shell, jnp.float32)
    margin = jnp.max(jnp.asarray(pp.robot_margin, jnp.float32)) if clusters.margin is None else clusters.margin
    return clusters.valid & (shell > 0) & (clusters.robot_reach <= margin + shell)


def bridge_leaders(clusters: ClusterTable, members: Bool[Array, "K"]) -> Int[Array, "K"]:
    """(K,) int32: for each cluster in ``members``, the lowest member slot of its robot-bridge
    group (``ClusterTable.group``) -- itself when it leads or stands alone; -1 elsewhere."""
    k = members.shape[0]
    slots = jnp.arange(k, dtype=jnp.int32)
    if clusters.group is None:
        return jnp.where(members, slots, -1)
    g = jnp.clip(clusters.group, 0, k - 1)
    low = jax.ops.segment_min(jnp.where(members, slots, k), g, num_segments=k)
    return jnp.where(members, low[g], -1).astype(jnp.int32)


def bridge_owners(clusters: ClusterTable, left: Bool[Array, "K"], track_cluster: Int[Array, "M"]) -> Int[Array, "K"]:
    """(K,) int32: the track that owns a left-over cluster through its robot-bridge group --
    the one track measuring a cluster of the same group (``track_cluster`` (M,): each
    track's cluster slot, -1 none; several tracks may share one); -1 where none or several do."""
    k, m = left.shape[0], track_cluster.shape[0]
    if clusters.group is None:
        return jnp.full((k,), -1, jnp.int32)
    g = jnp.clip(clusters.group, 0, k - 1)
    has = track_cluster >= 0
    tg = jnp.where(has, g[jnp.clip(track_cluster, 0, k - 1)], k)           # each track's group, k: none
    slots = jnp.arange(m, dtype=jnp.int32)
    lo = jax.ops.segment_min(jnp.where(has, slots, m), tg, num_segments=k + 1)[g]
    hi = jax.ops.segment_max(jnp.where(has, slots, -1), tg, num_segments=k + 1)[g]
    return jnp.where(left & clusters.valid & (hi >= 0) & (lo == hi), hi, -1).astype(jnp.int32)


def established(hits, min_hits) -> Array:
    """Tracks seen often enough to be taken for an object, not a blip: matched at least
    ``max(min_hits, 2)`` times. ``min_hits`` decides when a track is reported (confirmed);
    this decides when it persists (``max_coast``), may take part in a merge or be another
    track's duplicate, may be measured by a part of the robot, and counts in the innovation
    statistics (its velocity is measured). With ``min_hits`` >= 2 the two coincide."""
    return jnp.asarray(hits) >= jnp.maximum(min_hits, 2)


def view_change(view: Float[Array, "M S"], n_track: Int[Array, "M"], camera_points: Int[Array, "M S"],
                n_meas: Int[Array, "M"]) -> Float[Array, "M"]:
    """How sharply the view of each track's object changed, in [0, 1].

    The larger of the total-variation distance between the track's last per-camera
    fractions and the measurement's (1 for a full camera handover) and the relative change
    of the visible point count ``1 - min(n) / max(n)`` (0.95 for 10 -> 200 points). Both
    move the visible-surface centroid without the object moving.
    """
    n = jnp.maximum(n_meas, 1).astype(jnp.float32)
    frac = camera_points.astype(jnp.float32) / n[:, None]
    tv = 0.5 * jnp.sum(jnp.abs(frac - view), axis=-1)
    a, b = n_track.astype(jnp.float32), n_meas.astype(jnp.float32)
    ratio = 1.0 - jnp.minimum(a, b) / jnp.maximum(jnp.maximum(a, b), 1.0)
    return jnp.clip(jnp.maximum(tv, ratio), 0.0, 1.0)


def track_table(state: TrackerState, cluster: Int[Array, "M"], measured: Bool[Array, "M"],
                clusters: ClusterTable, params: Params) -> TrackTable:
    """The output table of ``state`` (M slots); empty slots are zeroed with id -1.

    ``cluster`` (M,) is the cluster slot that measured each track this frame (-1 none); it
    selects ``robot_distance`` from ``clusters`` (inf where none). ``measured`` (M,) tells
    confirmed from coasting.
    """
    alive = state.alive
    a3 = alive[:, None]
    var = jnp.diagonal(state.P, axis1=-2, axis2=-1)
    std = jnp.sqrt(jnp.maximum(var, 0.0))
    confirmed = state.hits >= params.life.min_hits
    status = jnp.where(alive, jnp.where(confirmed, jnp.where(measured, TRACK_CONFIRMED, TRACK_COASTING),
                                        TRACK_TENTATIVE), TRACK_EMPTY).astype(jnp.int32)
    cluster = jnp.where(alive, cluster, -1).astype(jnp.int32)
    rd = jnp.where(cluster >= 0, clusters.robot_distance[jnp.clip(cluster, 0)], jnp.inf)
    zero = lambda a: jnp.where(a3 if a.ndim == 2 else alive, a, 0)  # noqa: E731
    return TrackTable(
        id=jnp.where(alive, state.id, -1),
        status=status,
        position=zero(state.x[:, :3]),
        velocity=zero(state.x[:, 3:6]),
        velocity_valid=alive & state.has_velocity,
        position_std=zero(std[:, :3]),
        velocity_std=zero(std[:, 3:6]),
        n_points=zero(state.n_points),
        volume=zero(state.volume),
        age=zero(state.age),
        hits=zero(state.hits),
        missed=zero(state.missed),
        time_since_update=zero(state.since_update),
        cluster=cluster,
        robot_distance=rd.astype(state.x.dtype),
    )


@pytree_dataclass
class Association:
    """One frame's association: ``pred`` (M,3) the positions gated against, ``cost`` and
    ``gate`` (M,K), ``track_cluster`` (M,) each track's assigned cluster (-1 none) and
    ``cluster_used`` (K,)."""

    pred: Float[Array, "M 3"]
    cost: Float[Array, "M K"]
    gate: Bool[Array, "M K"]
    track_cluster: Int[Array, "M"]
    cluster_used: Bool[Array, "K"]


def _associate(params: Params, state: TrackerState, xp, Pp, since, clusters: ClusterTable, config: Config):
    """Gates, cost and the one-to-one (or paper) assignment (an :class:`Association`)."""
    ap = params.association
    # a round object's position is its centre, a cluster's its visible centroid: the gates
    # compare the centroid they predict (the centre less the remembered offset); the box
    # about the centre stays where it is
    shift = jnp.where(state.sphered[:, None], state.offset, 0.0)
    if config.gating == "fixed":
        pred = associate.gating_position(state.z_last, xp[:, 3:6], state.has_velocity, since)
        cost, gate = associate.gate_matrices(pred - shift, state.has_velocity, state.volume, state.n_points,
                                             state.alive, clusters, ap)
    else:
        pred = xp[:, :3]
        S_inv, logdet = kalman.innovation_inverse(Pp, params.filter)
        cost, gate = associate.mahalanobis_gates(pred - shift, S_inv, logdet, state.box_lo + shift,
                                                 state.box_hi + shift, state.alive, clusters, ap)
    # the assignment is piecewise constant in the params: no gradient through it (a fit of
    # the filter's noise holds the association fixed per iteration, jaxtrack.tune.fit)
    cost = jax.lax.stop_gradient(cost)
    track_cluster, cluster_used = associate.assign(cost, gate, config.assignment)
    return Association(pred, cost, gate, track_cluster, cluster_used)


def _resegment(params: Params, state: TrackerState, pr: "Prediction", a: Association, clusters: ClusterTable,
               voxels: VoxelTable, config: Config):
    """Cut the clusters that hold a tracked object and a newcomer touching it
    (:mod:`jaxtrack.resegment`) and associate again on the new table. Returns (clusters,
    voxels, parent (K,) the original slot of each slot, Association, number of cuts)."""
    k = clusters.valid.shape[0]
    est = state.alive & established(state.hits, params.life.min_hits)
    eligible = est & state.whole & state.has_velocity
    claim = resegment.claims(a.cost, a.gate, a.track_cluster, est, eligible)
    # cheap necessary conditions, on the cluster table: the claimed cluster has grown, and
    # some of its points lie beyond the box (most frames skip the voxel work)
    c = jnp.clip(claim, 0)
    beyond = jnp.any((clusters.bbox_min[c] < a.pred + state.box_lo) | (clusters.bbox_max[c] > a.pred + state.box_hi), -1)
    claim = jnp.where(beyond & resegment.grown(clusters.n_points[c], state.n_points,
                                               params.perception.min_cluster_points), claim, -1)
    unchanged = (clusters, voxels, jnp.arange(k, dtype=jnp.int32), a, jnp.asarray(0, jnp.int32))

    def do(_):
        cl, vx, parent, n = resegment.cut(
            clusters, voxels, resegment.Claim(claim, a.pred, state.box_lo, state.box_hi, state.n_points, state.view),
            params.perception.min_cluster_points, grid_origin=config.grid_origin, grid_shape=config.grid_shape,
            voxel_size=config.voxel_size, volume_mode=config.volume_mode)
        return jax.lax.cond(n > 0, lambda _: (cl, vx, parent, _associate(params, state, pr.x, pr.P, pr.since,
                                                                          cl, config), n),
                            lambda _: unchanged, None)

    return jax.lax.cond(jnp.any(claim >= 0), do, lambda _: unchanged, None)


def _measure(params: Params, state: TrackerState, a: Association, clusters: ClusterTable,
             voxels: VoxelTable | None, config: Config, parent: Int[Array, "K"]):
    """Per-track measurements after duplicates, merges and fragments. Returns
    (Measurement, used (K,), duplicate (M,), n_shared, n_fragments)."""
    dtype = state.x.dtype
    zero = jnp.asarray(0, jnp.int32)
    pred, cost, gate, track_cluster, cluster_used = a.pred, a.cost, a.gate, a.track_cluster, a.cluster_used
    if not config.split_merges:
        return direct(track_cluster, clusters, dtype), cluster_used, jnp.zeros_like(state.alive), zero, zero
    confirmed = state.alive & established(state.hits, params.life.min_hits)
    history = associate.TrackHistory(confirmed, state.hits, state.age, state.missed)
    track_cluster, duplicate, holds = associate.duplicate_tracks(
        cost, gate, track_cluster, pred, jnp.maximum(-state.box_lo, state.box_hi), history)
    gate = gate & ~(duplicate | holds)[:, None]
    meas = direct(track_cluster, clusters, dtype)
    share, shared = associate.shared_clusters(cost, gate, track_cluster, confirmed & ~duplicate)
    if voxels is not None:
        def do_split(_):
            sp = associate.split_voxels(voxels, share, pred, state.box_lo, state.box_hi,
                                        grid_origin=config.grid_origin, grid_shape=config.grid_shape,
                                        voxel_size=config.voxel_size)
            return with_split(meas, share, sp, clusters, state)

        meas = jax.lax.cond(jnp.any(share >= 0), do_split, lambda _: meas, None)
    used = cluster_used | shared
    owner = associate.fragment_owners(gate & clusters.valid[None, :], used, meas.has,
                                      (clusters.n_points, meas.n_points))
    # a left-over piece of an object the robot cuts apart joins the track measuring another
    # piece -- also a small one that looks like a part of the robot (a sliver of the object
    # left beside the arm): the group touches the arm already, so its box gains no clearance
    # the newcomer's part of a cut cluster is another object by construction, never a fragment
    owner = jnp.where(parent == jnp.arange(parent.shape[0], dtype=jnp.int32), owner, -1)
    left = ~used & (owner < 0)
    owner = jnp.where(owner >= 0, owner, bridge_owners(clusters, left, jnp.where(meas.has, meas.cluster, -1)))
    meas = with_fragments(meas, owner, clusters)
    used = used | (owner >= 0)
    return (meas, used, duplicate, jnp.sum(shared.astype(jnp.int32)), jnp.sum((owner >= 0).astype(jnp.int32)))


def _update(params: Params, state: TrackerState, pr: "Prediction", meas: Measurement, measured):
    """The Kalman update and the per-track bookkeeping of measured and coasting tracks
    (before deaths and births): view-change re-anchoring, a cut view measured beyond its
    cut (:func:`cut_anchored`), partial-view noise (per axis, and along the cut:
    :func:`cut_noise`), a round object measured by its centre (:func:`sphere_view`),
    remembered extent, spread and point count, hits, misses, age. Returns (TrackerState, the
    ``kalman.InnovationStats`` of the tracks confirmed before this frame and measured in it,
    from the same measurement and noise as the update)."""
    dtype = state.x.dtype
    fp, alive = params.filter, state.alive
    xp, Pp, dt, since = pr.x, pr.P, pr.dt, pr.since
    memory = jnp.maximum(params.association.extent_memory, 1e-6)
    gain = jnp.asarray(fp.view_gain, dtype)
    anchor = gain * view_change(state.view, state.n_points, meas.camera_points, meas.n_points)
    box_lo, box_hi = _remembered_box(state, meas, dt, params.association.extent_memory)
    half = jnp.maximum(-box_lo, box_hi)
    n_ref = jnp.maximum(meas.n_points.astype(dtype), jnp.exp(-(state.since_update + dt) / memory) * state.n_ref)
    partial = jnp.clip(1.0 - meas.n_points.astype(dtype) / jnp.maximum(n_ref, 1.0), 0.0, 1.0)
    z, reach = cut_anchored(meas, state.spread, fp.face_gain, half)
    sv = sphere_view(meas, state, xp[:, :3], z, measured, fp.round_fit, n_ref)
    z = sv.z
    # a round object's box is about its centre; the switch between centre and centroid
    # moves the position, not the object: re-anchored in full, never read as velocity
    box_lo, box_hi = _remembered_box(state, dataclasses.replace(meas, centroid=jnp.where(sv.centre[:, None], z, meas.centroid)),
                                     dt, params.association.extent_memory)
    anchor = jnp.where(sv.centre != state.sphered, 1.0, jnp.where(sv.centre, 0.0, anchor))
    r_axes = (gain * partial[:, None] * half) ** 2 + sv.extra
    r_cut = cut_noise(meas, reach, fp.cut_gain)
    # a sphere's centre brings its fit's covariance
    noise = kalman.Noise(extra=r_axes, cut=r_cut, own=sv.use, own_cov=sv.cov)
    modes = pr.modes
    if modes is None:
        xu, Pu = kalman.update(xp, Pp, z, measured, fp, anchor=anchor, noise=noise)
    else:
        modes, xu, Pu = imm.update(modes, z, measured, fp, anchor=anchor, noise=noise)
        xu, Pu = jnp.where(measured[:, None], xu, xp), jnp.where(measured[:, None, None], Pu, Pp)
    # a switch between centroid and centre is a change of representation, not an innovation
    stats = kalman.innovation_stats(xp, Pp, z, measured & established(state.hits, params.life.min_hits)
                                    & (sv.centre == state.sphered), fp, noise=noise)
    m3 = measured[:, None]
    n_m = jnp.maximum(meas.n_points, 1).astype(dtype)[:, None]
    # a whole view (no cut points, a spread of its own) renews the remembered spread
    uncut = measured & (meas.edge_points <= 0) & spread_known(meas.covariance)
    return dataclasses.replace(
        state, x=xu, P=Pu, modes=modes,
        z_last=jnp.where(m3, z, state.z_last),
        since_update=jnp.where(measured, 0.0, since),
        volume=jnp.where(measured, meas.volume, state.volume),
        n_points=jnp.where(measured, meas.n_points, state.n_points),
        n_ref=jnp.where(measured, n_ref, state.n_ref),
        box_lo=jnp.where(m3, box_lo, state.box_lo),
        box_hi=jnp.where(m3, box_hi, state.box_hi),
        view=jnp.where(m3, meas.camera_points.astype(dtype) / n_m, state.view),
        # a part of a split or cut cluster (spread unknown) carries no edge information
        whole=jnp.where(measured & spread_known(meas.covariance), meas.edge_points <= 0, state.whole),
        spread=jnp.where(uncut[:, None, None], meas.covariance, state.spread),
        round_views=sv.round_views, radius=sv.radius, sphered=sv.centre, offset=sv.offset,
        has_velocity=state.has_velocity | (measured & (state.hits >= 1)),
        hits=state.hits + measured.astype(jnp.int32),
        missed=jnp.where(measured, 0, state.missed + alive.astype(jnp.int32)),
        age=state.age + alive.astype(jnp.int32),
    ), stats


@pytree_dataclass
class Prediction:
    """One frame's prediction: ``x``/``P`` the predicted states of every slot (dead ones
    unchanged), ``dt`` () the step (0 on the first frame or for a bad stamp), ``bad`` () the
    stamp was non-finite or went backwards, ``stamp`` () the stamp kept, ``since`` (M,)
    seconds since each track's last measurement, ``modes`` the predicted models of
    ``motion: imm`` (``jaxtrack.imm.Modes``, their combination is ``x``/``P``; else None)."""

    x: Float[Array, "M n"]
    P: Float[Array, "M n n"]
    dt: Float[Array, ""]
    bad: Bool[Array, ""]
    stamp: Float[Array, ""]
    since: Float[Array, "M"]
    modes: Optional[imm.Modes] = None


def empty_state(config: Config) -> TrackerState:
    """Empty track slots for ``config``: its ``max_tracks``, sources and motion model
    (the state's length, :func:`jaxtrack.kalman.state_size`)."""
    modes = imm.empty(config.max_tracks) if config.motion == "imm" else None
    return TrackerState.init(config.max_tracks, config.num_sources, kalman.state_size(config.motion), modes)


def _predict(params: Params, state: TrackerState, stamp, config: Config) -> Prediction:
    """The Kalman prediction to ``stamp``; a non-finite or backward stamp never
    reaches the state (dt 0, the last stamp kept, counted as ``dt_invalid``)."""
    dtype = state.x.dtype
    stamp = jnp.asarray(stamp, dtype)
    alive = state.alive
    raw = stamp - state.last_stamp
    bad = (state.frame_index > 0) & ~(jnp.isfinite(raw) & (raw >= 0))
    dt = jnp.where((state.frame_index > 0) & ~bad, raw, 0.0)
    stamp = jnp.where(jnp.isfinite(stamp), stamp, state.last_stamp)
    modes = state.modes
    if modes is None:
        xp, Pp = kalman.predict(state.x, state.P, dt, params.filter, config.q_model)
    else:
        # the quiet model only for tracks whose measurement is precise: a round object's
        # centre, or a whole view (the last of a cluster of its own); a cut or partial view's centroid moves with
        # the view by centimetres, which hides the quiet model's lag, so there it would only
        # add lag (README "Motion model")
        pm, xp, Pp = imm.predict(modes, dt, params.filter, config.q_model, quiet=state.sphered | state.whole)
        modes = jax.tree.map(lambda new, old: jnp.where(alive.reshape((-1,) + (1,) * (new.ndim - 1)), new, old),
                             pm, modes)
    xp = jnp.where(alive[:, None], xp, state.x)
    Pp = jnp.where(alive[:, None, None], Pp, state.P)
    return Prediction(xp, Pp, dt, bad, stamp, state.since_update + dt, modes)


def _deaths(life, state: TrackerState, u: TrackerState, measured, duplicate, hid, dt):
    """(died (M,), hidden (M,)): a track dies when its coast, less up to ``max_hidden`` of
    it spent where only silent cameras could see it (``hid``), passes its limit, or when it
    duplicates another track."""
    alive = state.alive
    # a track seen once is a blip until seen again, whatever min_hits reports it at
    limit = jnp.where(established(u.hits, life.min_hits), life.max_coast, life.max_coast_tentative)
    hidden_u = jnp.where(measured, 0.0, state.hidden + jnp.where(alive & hid, dt, 0.0))
    counted = u.since_update - jnp.minimum(hidden_u, jnp.maximum(life.max_hidden, 0.0))
    died = alive & ((counted > limit) | duplicate)
    return died, hidden_u


@pytree_dataclass
class Births:
    """This frame's births: ``born`` (M,) slots born, ``cluster`` (M,) each born slot's
    cluster (-1 none), ``n_born`` (), ``n_dropped`` () candidates without a free slot."""

    born: Bool[Array, "M"]
    cluster: Int[Array, "M"]
    n_born: Int[Array, ""]
    n_dropped: Int[Array, ""]


def _births_into(params: Params, state: TrackerState, u: TrackerState, clusters: ClusterTable, candidates,
                 alive_after, hidden_u, stamp) -> tuple[TrackerState, Births]:
    """New tracks in the free slots from the ``candidates`` clusters -- one per robot-bridge
    group: its lowest candidate is born, the others fold into it -- and the next state."""
    dtype = state.x.dtype
    lead = bridge_leaders(clusters, candidates)
    k = candidates.shape[0]
    follower = candidates & (lead != jnp.arange(k, dtype=jnp.int32))
    born_cluster, birth_rank, n_born, n_dropped = _births(~alive_after, candidates & ~follower)
    born = born_cluster >= 0
    # what every slot gets whether or not a track is born this frame
    kept = dataclasses.replace(
        u, hidden=jnp.where(~alive_after, 0.0, hidden_u), id=jnp.where(alive_after, state.id, -1).astype(jnp.int32),
        alive=alive_after, has_velocity=u.has_velocity & alive_after,
        next_id=(state.next_id + n_born).astype(jnp.int32), frame_index=state.frame_index + 1, last_stamp=stamp)

    def fill(u: TrackerState) -> TrackerState:
        b3 = born[:, None]
        bm = direct(born_cluster, clusters, dtype)
        if clusters.group is not None:
            slot_of = jnp.full((k,), -1, jnp.int32).at[jnp.where(born, born_cluster, k)].set(
                jnp.arange(born.shape[0], dtype=jnp.int32), mode="drop")
            bm = with_fragments(bm, jnp.where(follower, slot_of[jnp.clip(lead, 0)], -1), clusters)
        xb, Pb = kalman.init_state(bm.centroid, params.filter, kalman.motion_of(u.x))
        nb = jnp.maximum(bm.n_points, 1).astype(dtype)[:, None]
        lo, hi = box_offsets(bm)
        return dataclasses.replace(
            u,
            x=jnp.where(b3, xb, u.x),
            P=jnp.where(born[:, None, None], Pb, u.P),
            z_last=jnp.where(b3, bm.centroid, u.z_last),
            since_update=jnp.where(born, 0.0, u.since_update),
            hidden=jnp.where(born, 0.0, u.hidden),
            volume=jnp.where(born, bm.volume, u.volume),
            n_points=jnp.where(born, bm.n_points, u.n_points),
            n_ref=jnp.where(born, bm.n_points.astype(dtype), u.n_ref),
            box_lo=jnp.where(b3, lo, u.box_lo),
            box_hi=jnp.where(b3, hi, u.box_hi),
            view=jnp.where(b3, bm.camera_points.astype(dtype) / nb, u.view),
            whole=jnp.where(born, (bm.edge_points <= 0) & spread_known(bm.covariance), u.whole),
            # born on a whole view: its spread; born cut off (entering a view): none yet
            spread=jnp.where(born[:, None, None], jnp.where((bm.edge_points <= 0)[:, None, None], bm.covariance, 0.0),
                             u.spread),
            round_views=jnp.where(born, 0, u.round_views).astype(jnp.int32),
            radius=jnp.where(born, 0.0, u.radius),
            sphered=jnp.where(born, False, u.sphered),
            offset=jnp.where(b3, 0.0, u.offset),
            id=jnp.where(born, state.next_id + birth_rank, u.id).astype(jnp.int32),
            age=jnp.where(born, 0, u.age).astype(jnp.int32),
            hits=jnp.where(born, 1, u.hits).astype(jnp.int32),
            missed=jnp.where(born, 0, u.missed).astype(jnp.int32),
            alive=u.alive | born,
            has_velocity=u.has_velocity & ~born,
            modes=None if u.modes is None else imm.born(u.modes, born, xb, Pb),
        )

    # most frames bear no track: they skip the birth measurement and the ~25 selects (under
    # vmap over settings the condition is batched and both branches run, with the same result)
    new_state = jax.lax.cond(jnp.any(born), fill, lambda u: u, kept)
    return new_state, Births(born, born_cluster, n_born, n_dropped)


def step(params: Params, state: TrackerState, clusters: ClusterTable, stamp, config: Config,
         voxels: VoxelTable | None = None, hidden_fn=None) -> tuple[TrackerState, TrackTable, TrackCounts]:
    """Advance the track table by one frame.

    Args:
      params: traced ``Params`` (reads ``association``, ``filter`` and ``life``).
      state: TrackerState with M slots.
      clusters: this frame's ClusterTable (K slots, largest first).
      stamp: () float seconds of this frame.
      config: static ``Config`` (``assignment``, ``gating``, ``split_merges``, ``q_model``;
        the motion model follows the state's length, set by ``Config.motion``).
      voxels: this frame's VoxelTable (needed to split merged clusters; without it shared
        clusters are not split and the tracks that lost them coast).
      hidden_fn: optional ``positions (M,3) -> (M,) bool``: the predicted positions that
        only cameras without data this frame could see (``pipeline.step`` passes one for
        depth cameras). A coasting track's time there is kept in ``state.hidden`` and up
        to ``max_hidden`` of it does not count towards its death.

    Returns:
      (new state, TrackTable of the new state, TrackCounts).
    """
    if (config.motion == "imm") != (state.modes is not None):
        raise ValueError(f"tracks.step: config.motion is {config.motion!r} but the state "
                         f"{'has no' if state.modes is None else 'has'} per-model estimates (TrackerState.modes); "
                         "make the state with tracks.empty_state(config)")
    life = params.life
    with jax.named_scope("tracks_predict"):
        pr = _predict(params, state, stamp, config)
    with jax.named_scope("tracks_associate"):
        a = _associate(params, state, pr.x, pr.P, pr.since, clusters, config)
        parent, n_cut = jnp.arange(clusters.valid.shape[0], dtype=jnp.int32), jnp.asarray(0, jnp.int32)
        if config.split_merges and voxels is not None:
            clusters, voxels, parent, a, n_cut = _resegment(params, state, pr, a, clusters, voxels, config)
        meas, used, duplicate, n_shared, n_frag = _measure(params, state, a, clusters, voxels, config, parent)
        # a part of the robot neither starts a track nor establishes one (it may measure an
        # established track: an object that reached the arm)
        part = robot_part(clusters, params.perception)
        on_part = (meas.cluster >= 0) & part[jnp.clip(meas.cluster, 0)]
        measured = meas.has & state.alive & ~(on_part & ~established(state.hits, life.min_hits))
    with jax.named_scope("tracks_update"):
        u, innov = _update(params, state, pr, meas, measured)
    with jax.named_scope("tracks_death"):
        hid = jnp.zeros_like(state.alive) if hidden_fn is None else jnp.asarray(hidden_fn(pr.x[:, :3]), bool)
        died, hidden_u = _deaths(life, state, u, measured, duplicate, hid, pr.dt)
        alive_after = state.alive & ~died
    with jax.named_scope("tracks_birth"):
        new_state, b = _births_into(params, state, u, clusters, clusters.valid & ~used & ~part, alive_after,
                                    hidden_u, pr.stamp)
    with jax.named_scope("tracks_output"):
        measured_out = b.born | (measured & alive_after)
        cluster_out = jnp.where(b.born, b.cluster, jnp.where(alive_after, meas.cluster, -1))
        cluster_out = jnp.where(cluster_out >= 0, parent[jnp.clip(cluster_out, 0)], -1)   # a cut part: its cluster
        table = track_table(new_state, cluster_out, measured_out, clusters, params)
        confirmed_out = new_state.alive & (new_state.hits >= life.min_hits)
        counts = TrackCounts(
            tracks_alive=jnp.sum(new_state.alive.astype(jnp.int32)),
            tracks_born=b.n_born.astype(jnp.int32),
            tracks_died=jnp.sum(died.astype(jnp.int32)),
            tracks_dropped=b.n_dropped.astype(jnp.int32),
            matched=jnp.sum(measured.astype(jnp.int32)),
            coasting=jnp.sum((confirmed_out & ~measured_out).astype(jnp.int32)),
            split=(n_shared + n_cut).astype(jnp.int32),
            fragments=n_frag.astype(jnp.int32),
            dt_invalid=pr.bad.astype(jnp.int32),
            duplicates=jnp.sum(duplicate.astype(jnp.int32)),
            innov_n=jnp.sum(innov.mask.astype(jnp.int32)),
            nis_sum=jnp.sum(innov.nis),
            nll_sum=jnp.sum(innov.nll),
            pred_err_sum=jnp.sum(innov.error),
            nis_in_band=jnp.sum(innov.in_band.astype(jnp.int32)),
        )
    return new_state, table, counts
