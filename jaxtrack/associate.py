"""Association of tracks (M slots) with this frame's clusters (K slots): gates and assignment.

Gates (the paper's Algorithm 1, all three must hold for track r and cluster c):

* distance ``d = ||p_hat(r) - p(c)|| < d_th`` with ``d_th = d_th1`` (0.075 m) when the track
  has a valid velocity and ``d_th2`` (0.2 m) when it does not;
* volume ``|V(c) - V(r)| < f_V * V(r)``;
* point count ``|n(c) - n(r)| < f_n * n(r)``.

The gating position is ``p_hat(r) = p(r) + v(r) * T`` (:func:`gating_position`): ``p(r)``
the centroid of the track's last matched cluster, ``v(r)`` its filtered velocity and ``T``
the real time since that match, so a track that missed frames is predicted further. This
is Algorithm 1 of the paper with its prediction made explicit: the velocity moves the track *forward*
(``p(r) + v T``, never ``p(r) - v T``) over the real time since the last match, not over one
nominal period. (The form printed in the paper, ``||p(r) - p(c) + v(r) T_s||``, is
algebraically the same vector as ``p(r) + v(r) T_s - p(c)``; the tests pin down the forward
sign and the elapsed T.) Tracks without a valid velocity gate on ``p(r)`` itself with ``d_th2``.

Assignment (:func:`assign`, static ``mode``):

* ``"paper"`` — Algorithm 1 as written: for every track in slot order, the FIRST admissible
  cluster in cluster-slot order ("the first element is chosen"); a cluster may serve
  several tracks. Clusters nobody took are registered as new tracks by the caller.
* ``"greedy"`` (the default) — one-to-one: repeatedly take the globally smallest gated
  distance, remove its track and its cluster, until no admissible pair is left. Ties are
  broken by slot order (lowest track slot, then lowest cluster slot).

Why greedy is the default: in ``paper`` mode one cluster may feed two tracks (e.g. an
object first seen split in two clusters, born as two tracks, that then merges into one
cluster; or two objects that touch). Both tracks
then receive the same measurement every frame, converge onto the same state and never
separate: the object is counted twice for as long as it is seen. And "first in slot order"
ignores a closer candidate: cluster slots are ordered by size, so a big cluster that just
passes the gate wins over a smaller one right at the prediction, swapping identities when
two objects pass near each other. Greedy nearest-first fixes both at the cost of a short
loop of (M, K) argmins (mutual-best rounds, usually a handful; see ``_assign_greedy``).

Uncertainty-aware gating (``Config.gating = "mahalanobis"``, :func:`mahalanobis_gates`):
the track's Kalman prediction ``p`` and the innovation covariance ``S = P_pos + R`` give
the squared Mahalanobis distance ``d2 = (z - p)^T S^-1 (z - p)`` of a cluster centroid
``z``; the pair is admissible when ``d2 < gate_chi2`` (a chi-square quantile with 3
degrees of freedom), so the gate of a coasting or newborn track grows with its
uncertainty and shrinks as it settles. A cluster whose bounding box overlaps the track's
predicted box (the track's last box moved with the prediction, grown by ``box_pad``) is
admissible as well: a depth camera measures the centroid of the *visible* surface, which
jumps by up to half the object's size when the view changes (a camera handover, the arm
hiding half of it), while the points stay inside the object's extent. There are no size
gates in this mode (an object's visible point count changes 20-fold in a handover). The
assignment cost is the Gaussian negative log-likelihood ``d2 + ln det S``.

Merges and fragments (``Config.split_merges``): after the one-to-one assignment,

* :func:`duplicate_tracks` — a confirmed track left without a cluster, inside the extent of
  the confirmed track that took its best cluster, is either a second track of that object
  (deleted, or it takes the cluster over from a duplicate born after it lost sight of the
  object) or, when that owner was tracked while it was still measured elsewhere, another
  object that only coasts this frame;
* :func:`shared_clusters` — a confirmed track left without a cluster whose best admissible
  cluster went to another confirmed track shares that cluster (two objects merged into one
  voxel component); :func:`split_voxels` then gives each voxel of a shared cluster to the
  sharing track whose predicted box is nearest (ties: nearest predicted centroid) and
  measures each track on its own voxels, so both keep their ids through the merge and
  after the split;
* :func:`fragment_owners` — a cluster nobody took that exactly one track admits is a
  fragment of that track's object (partly hidden, cut by the robot filter): its points are
  folded into that track's measurement instead of starting a new track.

Everything is pure, jittable, vmappable over the parameters, with fixed shapes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .types import ASSIGNMENT_MODES, AssociationParams, ClusterTable, VoxelTable, pytree_dataclass

__all__ = ["gating_position", "gate_matrices", "mahalanobis_gates", "assign", "shared_clusters", "duplicate_tracks",
           "TrackHistory",
           "fragment_owners", "split_voxels", "SplitMeasurement", "lowest_slots", "voxel_centres", "voxel_parts"]


def gating_position(z_last: Float[Array, "M 3"], velocity: Float[Array, "M 3"],
                    has_velocity: Bool[Array, "M"], elapsed: Float[Array, "M"]) -> Float[Array, "M 3"]:
    """Predicted gating position ``p(r) + v(r) * T`` (M, 3); ``p(r)`` where there is no velocity.

    Args:
      z_last: (M, 3) centroid of each track's last matched cluster, the paper's p(r).
      velocity: (M, 3) filtered velocity v(r).
      has_velocity: (M,) whether v(r) is valid (after the second observation).
      elapsed: (M,) or () seconds since the last match, T.
    """
    elapsed = jnp.broadcast_to(jnp.asarray(elapsed, z_last.dtype), z_last.shape[:1])
    return jnp.where(has_velocity[:, None], z_last + velocity * elapsed[:, None], z_last)


def gate_matrices(pred_pos: Float[Array, "M 3"], has_velocity: Bool[Array, "M"],
                  track_volume: Float[Array, "M"], track_n: Int[Array, "M"],
                  track_alive: Bool[Array, "M"], clusters: ClusterTable,
                  ap: AssociationParams) -> tuple[Float[Array, "M K"], Bool[Array, "M K"]]:
    """All-pairs distances and the admissibility mask.

    Args:
      pred_pos: (M, 3) gating position of each track (see :func:`gating_position`).
      has_velocity: (M,) bool, selects ``d_th1`` (true) or ``d_th2`` (false).
      track_volume: (M,) V(r), volume of the track's last matched cluster.
      track_n: (M,) n(r), its point count.
      track_alive: (M,) bool; empty slots admit nothing.
      clusters: ClusterTable with K slots; invalid slots admit nothing.
      ap: ``AssociationParams`` (uses ``d_th1, d_th2, f_V, f_n``).

    Returns:
      dist: (M, K) ``||pred_pos[r] - centroid[c]||`` for every pair (not masked).
      gate: (M, K) bool, true where all three gates hold and both slots are in use.
    """
    m = jnp.shape(pred_pos)[0]
    expect = dict(pred_pos=(m, 3), has_velocity=(m,), track_volume=(m,), track_n=(m,), track_alive=(m,))
    got = dict(pred_pos=pred_pos, has_velocity=has_velocity, track_volume=track_volume, track_n=track_n,
               track_alive=track_alive)
    for name, shape in expect.items():
        if tuple(jnp.shape(got[name])) != shape:
            raise ValueError(f"gate_matrices: {name} must have shape {shape} (M={m} tracks), got {tuple(jnp.shape(got[name]))}")
    if jnp.ndim(clusters.centroid) != 2 or jnp.shape(clusters.centroid)[1] != 3:
        raise ValueError(f"gate_matrices: clusters.centroid must have shape (K, 3), got {tuple(jnp.shape(clusters.centroid))}")
    with jax.named_scope("associate_gates"):
        dtype = pred_pos.dtype
        diff = pred_pos[:, None, :] - clusters.centroid[None, :, :].astype(dtype)
        dist = jnp.sqrt(jnp.sum(diff * diff, axis=-1))
        d_th = jnp.where(has_velocity, jnp.asarray(ap.d_th1, dtype), jnp.asarray(ap.d_th2, dtype))
        v_r = track_volume.astype(dtype)[:, None]
        n_r = track_n.astype(dtype)[:, None]
        dV = jnp.abs(clusters.volume.astype(dtype)[None, :] - v_r)
        dn = jnp.abs(clusters.n_points.astype(dtype)[None, :] - n_r)
        gate = (
            (dist < d_th[:, None])
            & (dV < jnp.asarray(ap.f_V, dtype) * v_r)
            & (dn < jnp.asarray(ap.f_n, dtype) * n_r)
            & track_alive[:, None]
            & clusters.valid[None, :]
        )
        return dist, gate


def _assign_paper(gate):
    has = jnp.any(gate, axis=1)
    first = jnp.argmax(gate, axis=1).astype(jnp.int32)  # first True in slot order
    track_cluster = jnp.where(has, first, -1).astype(jnp.int32)
    k = gate.shape[1]
    cluster_used = jnp.any(track_cluster[:, None] == jnp.arange(k, dtype=jnp.int32)[None, :], axis=0)
    return track_cluster, cluster_used


@jax.jit  # inlined under an outer jit; in eager use it keeps the while_loop compiled once
def _assign_greedy(dist, gate):
    """Greedy nearest-first matching, computed in parallel rounds.

    Order the admissible pairs totally by (distance, track slot, cluster slot). The
    sequential greedy (take the smallest pair, remove its row and column, repeat) takes a
    pair exactly when it is the best of its row and of its column among the pairs still
    free: nothing smaller can claim either end before it. So every round matches all
    mutual-best pairs at once and removes their rows and columns; the global minimum is
    always mutual-best, so each round makes progress and the loop stops when no admissible
    pair is left. The result is identical to the sequential greedy and typically takes a
    few rounds instead of min(M, K) steps.
    """
    m, k = gate.shape
    rows = jnp.arange(m, dtype=jnp.int32)
    cols = jnp.arange(k, dtype=jnp.int32)

    def body(carry):
        cost, track_cluster, cluster_used, _ = carry
        best_c = jnp.argmin(cost, axis=1).astype(jnp.int32)  # lowest cluster slot on ties
        best_r = jnp.argmin(cost, axis=0).astype(jnp.int32)  # lowest track slot on ties
        ok = jnp.isfinite(jnp.take_along_axis(cost, best_c[:, None], axis=1)[:, 0])
        mutual = ok & (best_r[best_c] == rows)
        track_cluster = jnp.where(mutual, best_c, track_cluster)
        taken = jnp.any(mutual[:, None] & (best_c[:, None] == cols[None, :]), axis=0)
        cluster_used = cluster_used | taken
        cost = jnp.where(mutual[:, None] | taken[None, :], jnp.inf, cost)
        return cost, track_cluster, cluster_used, jnp.any(mutual)

    init = (jnp.where(gate, dist, jnp.inf), jnp.full((m,), -1, jnp.int32), jnp.zeros((k,), bool),
            jnp.asarray(True))
    _, track_cluster, cluster_used, _ = jax.lax.while_loop(lambda c: c[3], body, init)
    return track_cluster, cluster_used


def assign(dist: Float[Array, "M K"], gate: Bool[Array, "M K"], mode: str = "greedy"
           ) -> tuple[Int[Array, "M"], Bool[Array, "K"]]:
    """Assign clusters to tracks.

    Args:
      dist: (M, K) distances (only compared where ``gate``; NaN/inf elsewhere is fine).
      gate: (M, K) admissible pairs.
      mode: static, ``"greedy"`` (one-to-one, nearest first) or ``"paper"`` (first
        admissible cluster per track, clusters may be shared). See the module docstring.

    Returns:
      track_cluster: (M,) int32 cluster slot matched to each track, -1 for none.
      cluster_used: (K,) bool, true for clusters matched to at least one track.
    """
    if mode not in ASSIGNMENT_MODES:
        raise ValueError(f"assignment mode must be one of {ASSIGNMENT_MODES}, got {mode!r}")
    with jax.named_scope(f"associate_assign_{mode}"):
        if mode == "paper":
            return _assign_paper(gate)
        return _assign_greedy(dist, gate)


def _box_overlap(pred, box_lo, box_hi, pad, clusters: ClusterTable):
    """(M, K) bool: the track's predicted box ``[pred + box_lo - pad, pred + box_hi + pad]``
    overlaps the cluster's bounding box."""
    lo = (pred + box_lo - pad)[:, None, :]
    hi = (pred + box_hi + pad)[:, None, :]
    return jnp.all((lo <= clusters.bbox_max[None]) & (clusters.bbox_min[None] <= hi), axis=-1)


def mahalanobis_gates(pred_pos: Float[Array, "M 3"], S_inv: Float[Array, "M 3 3"], logdet: Float[Array, "M"],
                      box_lo: Float[Array, "M 3"], box_hi: Float[Array, "M 3"], track_alive: Bool[Array, "M"],
                      clusters: ClusterTable, ap: AssociationParams
                      ) -> tuple[Float[Array, "M K"], Bool[Array, "M K"]]:
    """Innovation-covariance gate and assignment cost for every (track, cluster) pair.

    Args:
      pred_pos: (M, 3) Kalman-predicted positions.
      S_inv, logdet: (M, 3, 3) inverse and (M,) log-determinant of the innovation
        covariance (:func:`jaxtrack.kalman.innovation_inverse`).
      box_lo, box_hi: (M, 3) the track's extent relative to its centroid.
      track_alive: (M,) bool; clusters: K slots; ap: uses ``gate_chi2`` and ``box_pad``.

    Returns:
      cost: (M, K) ``d2 + ln det S`` (not masked); gate: (M, K) bool, ``d2 < gate_chi2`` or
      the predicted box overlaps the cluster's box, both slots in use.
    """
    with jax.named_scope("associate_mahalanobis"):
        dtype = pred_pos.dtype
        y = [clusters.centroid[None, :, i].astype(dtype) - pred_pos[:, None, i] for i in range(3)]
        d2 = sum(S_inv[:, i, j][:, None] * y[i] * y[j] for i in range(3) for j in range(3))
        overlap = _box_overlap(pred_pos, box_lo, box_hi, jnp.asarray(ap.box_pad, dtype), clusters)
        gate = (((d2 < jnp.asarray(ap.gate_chi2, dtype)) | overlap)
                & track_alive[:, None] & clusters.valid[None, :])
        return d2 + logdet[:, None], gate


def shared_clusters(cost: Float[Array, "M K"], gate: Bool[Array, "M K"], track_cluster: Int[Array, "M"],
                    confirmed: Bool[Array, "M"]) -> tuple[Int[Array, "M"], Bool[Array, "K"]]:
    """Clusters that two or more confirmed tracks claim after the one-to-one assignment.

    A confirmed track without a cluster whose best admissible cluster (lowest cost) was
    assigned to another confirmed track shares it; so does that cluster's owner.

    Returns:
      share: (M,) int32 the cluster each track shares (-1 none); shared: (K,) bool.
    """
    m, k = gate.shape
    best = jnp.argmin(jnp.where(gate, cost, jnp.inf), axis=1).astype(jnp.int32)
    has = jnp.any(gate, axis=1)
    owner = jnp.full((k,), -1, jnp.int32).at[jnp.where(track_cluster >= 0, track_cluster, k)].set(
        jnp.arange(m, dtype=jnp.int32), mode="drop")
    owner_ok = (owner >= 0) & confirmed[jnp.clip(owner, 0)]
    joins = confirmed & (track_cluster < 0) & has & owner_ok[best]
    shared = jnp.zeros((k,), bool).at[jnp.where(joins, best, k)].set(True, mode="drop")
    share = jnp.where(joins, best, jnp.where((track_cluster >= 0) & shared[jnp.clip(track_cluster, 0)],
                                             track_cluster, -1))
    return share.astype(jnp.int32), shared


@pytree_dataclass
class TrackHistory:
    """What :func:`duplicate_tracks` reads of each track's past (M,): ``confirmed`` before
    this frame, ``hits`` (matched frames), ``age`` (frames since birth) and ``missed``
    (frames since its last measurement)."""

    confirmed: Bool[Array, "M"]
    hits: Int[Array, "M"]
    age: Int[Array, "M"]
    missed: Int[Array, "M"]


def duplicate_tracks(cost: Float[Array, "M K"], gate: Bool[Array, "M K"], track_cluster: Int[Array, "M"],
                     pred_pos: Float[Array, "M 3"], half: Float[Array, "M 3"], history: TrackHistory
                     ) -> tuple[Int[Array, "M"], Bool[Array, "M"], Bool[Array, "M"]]:
    """Two confirmed tracks in one extent: one object tracked twice (delete one) or two
    objects (the one without the cluster coasts).

    A confirmed track ``r`` left without a cluster whose best admissible cluster went to
    another confirmed track ``o``, and whose predicted position lies within that track's
    extent (per axis ``|p_r - p_o| < max(half_r, half_o)``), may be a second track of one
    object (a view change birthed ``o`` while ``r`` lost sight of it) rather than a second
    object merged with it:

    * ``hits_o >= hits_r``: ``r`` is the duplicate and is deleted -- unless the two tracks
      were measured in the same frames at least twice, which their counts alone prove:
      the younger (by age) was measured ``hits_y`` times and the elder missed only
      ``age_e + 1 - hits_e`` frames in its whole life, so at least ``hits_y - (age_e + 1 -
      hits_e)`` of the younger's measured frames measured the elder too (by another
      cluster). Two or more: two objects (a small object merging into a large one's
      cluster), and ``r`` only coasts (``holds``). One shared frame is allowed: a view
      change can birth the second track in the frame the first is last measured;
    * ``hits_o < hits_r`` and ``o`` was born no earlier than the frame of ``r``'s last
      measurement (``age_o <= missed_r``, both in frames): ``o`` is the duplicate; ``r``
      takes its cluster (the lowest slot, when several could) and ``o`` is deleted;
    * ``hits_o < hits_r`` and ``o`` was tracked while ``r`` was still measured elsewhere
      (``age_o > missed_r``): two objects, not one seen twice. ``o`` keeps its cluster and
      ``r`` only coasts this frame (``holds``: it shares no cluster and takes no fragment),
      e.g. another object's track coasting through ``o``'s extent after its object left,
      or a small object passing inside a large one's extent. Handing ``o``'s cluster to
      ``r`` there would switch ``o``'s identity, and splitting it would feed ``r`` from
      ``o``'s points.

    Returns:
      track_cluster: (M,) the assignment with duplicates' clusters handed over;
      duplicate: (M,) bool tracks to delete; holds: (M,) bool tracks that only coast.
    """
    m, k = gate.shape
    confirmed, hits, age, missed = history.confirmed, history.hits, history.age, history.missed
    slots = jnp.arange(m, dtype=jnp.int32)
    best = jnp.argmin(jnp.where(gate, cost, jnp.inf), axis=1).astype(jnp.int32)
    owner = jnp.full((k,), -1, jnp.int32).at[jnp.where(track_cluster >= 0, track_cluster, k)].set(slots, mode="drop")
    o = owner[best]
    oc = jnp.clip(o, 0)
    joins = confirmed & (track_cluster < 0) & jnp.any(gate, axis=1) & (o >= 0) & confirmed[oc]
    close = jnp.all(jnp.abs(pred_pos - pred_pos[oc]) < jnp.maximum(half, half[oc]), axis=-1)
    dup = joins & close
    younger = dup & (hits[oc] < hits)
    owner_loses = younger & (age[oc] <= missed)
    # frames both were measured in, at least: the younger's hits less the elder's misses
    r_young = age <= age[oc]
    hits_y = jnp.where(r_young, hits, hits[oc])
    hits_e = jnp.where(r_young, hits[oc], hits)
    age_e = jnp.where(r_young, age[oc], age)
    together = hits_y - (age_e + 1 - hits_e) >= 2
    holds = (younger & ~owner_loses) | (dup & ~younger & together)
    # one take-over per cluster: the lowest joining slot
    first = jnp.full((k,), m, jnp.int32).at[jnp.where(owner_loses, best, k)].min(slots, mode="drop")
    takes = owner_loses & (first[best] == slots)
    duplicate = (dup & ~younger & ~together) | jnp.zeros((m,), bool).at[jnp.where(takes, oc, m)].set(True, mode="drop")
    tc = jnp.where(takes, best, track_cluster)
    tc = jnp.where(duplicate, -1, tc)
    return tc.astype(jnp.int32), duplicate, holds      # disjoint: a holding track owns no cluster


def fragment_owners(gate: Bool[Array, "M K"], cluster_used: Bool[Array, "K"], measured: Bool[Array, "M"],
                    sizes: tuple[Int[Array, "K"], Int[Array, "M"]] | None = None) -> Int[Array, "K"]:
    """(K,) int32: the track a left-over cluster is a fragment of, -1 for none.

    A valid cluster nobody took (``~cluster_used``) that exactly one track admits, a track
    measured this frame, belongs to that track's object -- unless it is larger than the
    piece measuring that track (``sizes``: the clusters' point counts (K,) and the tracks'
    measured point counts (M,)). The prediction of an object broken into pieces is its
    whole centroid, nearest its largest piece, so the track takes that piece and the
    smaller ones are its fragments; a left-over larger than the piece the track took is
    another object beside it (one that entered merged with it, say), not a fragment."""
    n_adm = jnp.sum(gate.astype(jnp.int32), axis=0)
    only = jnp.argmax(gate, axis=0).astype(jnp.int32)
    ok = (~cluster_used) & (n_adm == 1) & measured[only]
    if sizes is not None:
        n_cluster, n_track = sizes
        ok = ok & (n_cluster <= n_track[only])
    return jnp.where(ok, only, -1)


@pytree_dataclass
class SplitMeasurement:
    """What :func:`split_voxels` measures for each track (M slots).

    Attributes:
      n_points (M,) int32 points of the track's voxels (0: none); centroid (M,3) their
      count-weighted mean of voxel centres; bbox_min, bbox_max (M,3) the voxels' extent.
    """

    n_points: Int[Array, "M"]
    centroid: Float[Array, "M 3"]
    bbox_min: Float[Array, "M 3"]
    bbox_max: Float[Array, "M 3"]


def voxel_centres(cells: Int[Array, "V"], grid_origin, grid_shape, voxel_size) -> Float[Array, "V 3"]:
    """Base-frame centres of linear grid cells ``i + gx*(j + gy*k)``."""
    gx, gy, _ = grid_shape
    ijk = jnp.stack([cells % gx, (cells // gx) % gy, cells // (gx * gy)], axis=-1).astype(jnp.float32)
    return jnp.asarray(grid_origin, jnp.float32) + (ijk + 0.5) * jnp.float32(voxel_size)


MAX_SHARING = 4  # tracks that can split clusters in one frame (static work size; further ones coast, uncounted)


def lowest_slots(claim: Int[Array, "M"], ns: int) -> tuple[Int[Array, " S"], Int[Array, " S"]]:
    """The ``ns`` lowest slots with ``claim >= 0`` (static work size) and their claims (-1
    where fewer slots claim): what :func:`split_voxels` and :func:`jaxtrack.resegment.cut`
    work on."""
    m = claim.shape[0]
    key = jnp.where(claim >= 0, -jnp.arange(m, dtype=jnp.float32), -jnp.inf)
    _, sel = jax.lax.top_k(key, ns)
    return sel, jnp.where(jnp.isfinite(key[sel]), claim[sel], -1)


def voxel_parts(mine: Bool[Array, "... V"], voxels: VoxelTable, centres: Float[Array, "V 3"], voxel_size):
    """Point count (float), count-weighted centroid and box of each voxel part ``mine``
    (..., V): the box reaches half a voxel beyond the voxel centres ``centres``; an empty
    part has centroid 0 and an empty (inverted, infinite) box."""
    w = jnp.where(mine, voxels.count, 0).astype(jnp.float32)
    n = jnp.sum(w, axis=-1)
    cen = jnp.einsum("...v,vi->...i", w, centres) / jnp.maximum(n, 1.0)[..., None]
    half = 0.5 * jnp.float32(voxel_size)
    bmin = jnp.min(jnp.where(mine[..., None], centres, jnp.inf), axis=-2) - half
    bmax = jnp.max(jnp.where(mine[..., None], centres, -jnp.inf), axis=-2) + half
    return n, cen, bmin, bmax


def split_voxels(voxels: VoxelTable, share: Int[Array, "M"], pred_pos: Float[Array, "M 3"],
                 box_lo: Float[Array, "M 3"], box_hi: Float[Array, "M 3"], *, grid_origin, grid_shape,
                 voxel_size) -> SplitMeasurement:
    """Split the voxels of shared clusters between the tracks that share them.

    Each voxel of a cluster in ``share`` goes to the sharing track whose predicted box
    (``pred + box_lo .. pred + box_hi``) is nearest to the voxel centre (0 inside), ties to
    the nearest predicted centroid, then the lowest track slot. Voxels are weighted by their
    point counts; boxes extend half a voxel beyond the voxel centres. At most
    ``MAX_SHARING`` tracks (the lowest slots) are measured this way in one frame; the others
    get no measurement (they coast).
    """
    with jax.named_scope("associate_split"):
        m = share.shape[0]
        ns = min(MAX_SHARING, m)
        sel, sel_share = lowest_slots(share, ns)                                       # (ns,) lowest slots first
        p, lo, hi = pred_pos[sel], pred_pos[sel] + box_lo[sel], pred_pos[sel] + box_hi[sel]
        c = voxel_centres(voxels.cell, grid_origin, grid_shape, voxel_size)          # (V,3)
        out = [jnp.maximum(jnp.maximum(lo[:, None, i] - c[None, :, i], c[None, :, i] - hi[:, None, i]), 0.0)
               for i in range(3)]
        cen_d2 = sum((c[None, :, i] - p[:, None, i]) ** 2 for i in range(3))
        score = out[0] ** 2 + out[1] ** 2 + out[2] ** 2 + 1e-3 * cen_d2              # (ns,V)
        cand = (sel_share[:, None] >= 0) & (sel_share[:, None] == voxels.cluster[None, :]) & (voxels.count[None, :] > 0)
        score = jnp.where(cand, score, jnp.inf)
        owner = jnp.argmin(score, axis=0)                                              # (V,)
        mine = cand & (jnp.arange(ns)[:, None] == owner[None, :])                      # (ns,V)
        n, cen, bmin, bmax = voxel_parts(mine, voxels, c, voxel_size)
        has = (n > 0)[:, None]
        rows = jnp.where(sel_share >= 0, sel, m)

        def scatter(v, fill):
            return jnp.full((m,) + v.shape[1:], fill, v.dtype).at[rows].set(v, mode="drop")

        return SplitMeasurement(n_points=scatter(n.astype(jnp.int32), 0),
                                centroid=scatter(jnp.where(has, cen, 0.0), 0.0),
                                bbox_min=scatter(jnp.where(has, bmin, 0.0), 0.0),
                                bbox_max=scatter(jnp.where(has, bmax, 0.0), 0.0))
