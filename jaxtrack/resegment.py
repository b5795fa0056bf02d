"""Track-assisted re-segmentation: a tracked object and a newcomer that touches it.

Connected components cannot tell two touching objects apart; a track can, once it knows
its object. An object that enters the view touching a tracked one is one voxel component
with it, and the track that takes that cluster would be measured on both: its centroid
jumps towards the newcomer, its remembered box grows over both, and when the two part the
track may follow the newcomer while the object it tracked folds into it as a fragment.

The tracks' own prediction is the cue that segmentation lacks (the temporal cue of
track-assisted lidar segmentation). An *established* track whose last measurement was a
*whole* view (no point on an edge of its view, ``TrackerState.whole``: its remembered box is
its object's extent, not the part of it that was visible) predicts where its object is and
how large it is. When the one cluster it claims (its assigned cluster, else its lowest-cost
admissible one; claimed by no other established track -- two tracks in one cluster are the
shared-cluster split of :func:`jaxtrack.associate.split_voxels`) holds

* inside the track's predicted box (``pred + box_lo .. pred + box_hi``, widened by half a
  voxel because a voxel's centre may lie that far beyond the points it holds) at least
  ``KEEP`` of the points the track saw last (the object is there, whole), and
* outside it at least ``max(min_cluster_points, NEWCOMER * inside)`` points (more than a
  stray layer: a newcomer at least a quarter of the tracked object's size), and
* in all at least ``max(min_cluster_points, NEWCOMER * last count)`` points more than the
  track saw last (a newcomer adds points; a manoeuvre the prediction missed moves the
  object partly out of its predicted box but adds none), and
* from the same cameras as the track's last view (total-variation distance of the
  per-camera fractions at most ``SAME_VIEW``: a camera that starts to see the object's far
  side adds points beyond the box of the near side without anything entering),

the cluster holds another object. Its voxels outside the box become a cluster of their
own in a free cluster slot, and the original slot keeps the voxels inside, its box clipped
to the track's box (so the box cannot creep over the newcomer one voxel layer per frame).
Both parts are measured by their voxel centres, like the parts of a shared cluster: no
edge points and no spread of their own (covariance 0), the volume per
``Config.volume_mode`` (``moments``: the whole cluster's in proportion to the part's
voxels), per-camera counts in proportion to their points, the robot distance and reach
and the self-filter margin of the whole cluster (the part's true minimum distance is no
smaller: the bound stays conservative). The association then runs again on the new table,
so a tentative track born from last frame's outside part takes this frame's, and an
untracked newcomer is born from it at once; the outside part is never folded back into a
track as a fragment (it is another object by construction). A part carries no edge
information, so a track measured on one keeps its ``whole`` flag and a track born on one
is not whole until it is seen on a cluster of its own. The point input marks no edge
points: there every view counts as whole.

The cut is at voxel resolution: the voxel layer where the two touch goes to the track
(its voxel centres lie within the widened box), so a newcomer must be more than about one
voxel across beyond that layer to keep a quarter of the track's points outside it (at
5 cm voxels a 10 cm box beside a 10 cm box is cut; an 8 cm one is not, and folds into the
track as before).

A growth the object makes itself, from the same cameras, is gradual -- the box follows it
frame by frame and a layer beyond it is far smaller than a quarter of the object -- and a
view that was cut off (the arm in front, the image border) does not claim an extent at
all. At most ``MAX_RESEGMENT`` clusters are cut per frame (the lowest track slots; static
work size). The cut runs only under ``Config.split_merges`` and when the step has the
frame's voxels; it is counted with the shared-cluster splits (``TrackCounts.split``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .associate import MAX_SHARING, lowest_slots, voxel_centres, voxel_parts
from .types import ClusterTable, VoxelTable, pytree_dataclass

__all__ = ["KEEP", "NEWCOMER", "SAME_VIEW", "MAX_RESEGMENT", "Claim", "claims", "grown", "cut"]

KEEP = 0.75        # the part inside the box holds at least this share of the track's last count
NEWCOMER = 0.25    # the part outside holds at least this share of the part inside
SAME_VIEW = 0.25   # largest total-variation distance between the track's and the cluster's cameras
MAX_RESEGMENT = MAX_SHARING


@pytree_dataclass
class Claim:
    """What each track (M slots) brings to a cut: ``cluster`` (M,) int32 the cluster it
    claims (-1 none, :func:`claims`), ``pred`` (M,3) its predicted position, ``box_lo`` /
    ``box_hi`` (M,3) its remembered box about it, ``n_last`` (M,) int32 the points of its last
    measurement and ``view`` (M,S) that measurement's per-camera fractions."""

    cluster: Int[Array, "M"]
    pred: Float[Array, "M 3"]
    box_lo: Float[Array, "M 3"]
    box_hi: Float[Array, "M 3"]
    n_last: Int[Array, "M"]
    view: Float[Array, "M S"]


def claims(cost: Float[Array, "M K"], gate: Bool[Array, "M K"], track_cluster: Int[Array, "M"],
           established: Bool[Array, "M"], eligible: Bool[Array, "M"]) -> Int[Array, "M"]:
    """(M,) int32: the cluster each eligible track may cut (-1 none).

    A track claims its assigned cluster, else its lowest-cost admissible one. An eligible
    track's claim stands when no other established track claims the same cluster."""
    m, k = gate.shape
    best = jnp.argmin(jnp.where(gate, cost, jnp.inf), axis=1).astype(jnp.int32)
    claim = jnp.where(track_cluster >= 0, track_cluster, jnp.where(jnp.any(gate, axis=1), best, -1))
    claim = jnp.where(established | eligible, claim, -1)
    n_claim = jnp.zeros((k + 1,), jnp.int32).at[jnp.where(claim >= 0, claim, k)].add(1)
    return jnp.where(eligible & (claim >= 0) & (n_claim[jnp.clip(claim, 0)] == 1), claim, -1).astype(jnp.int32)


def grown(n_cluster, n_last, min_points) -> Array:
    """The cluster holds at least ``max(min_points, NEWCOMER * n_last)`` points more than the
    track saw last (a newcomer adds points; a manoeuvre the prediction missed adds none).
    Cheap, on the cluster table alone: :func:`jaxtrack.tracks.step` runs the cut only where it
    holds."""
    last = jnp.asarray(n_last).astype(jnp.float32)
    return jnp.asarray(n_cluster).astype(jnp.float32) - last >= jnp.maximum(jnp.asarray(min_points, jnp.float32),
                                                                           NEWCOMER * last)


def _part_volume(clusters: ClusterTable, src, nv, bmin, bmax, volume_mode: str, voxel_size):
    """The volume V of a part per ``Config.volume_mode``: its box (``bbox``), its voxels
    (``voxels``); ``moments`` needs the part's point spread, which voxel centres do not
    give: the whole cluster's V in proportion to the part's voxels."""
    if volume_mode == "bbox":
        return jnp.prod(bmax - bmin, axis=-1)
    if volume_mode == "voxels":
        return nv.astype(jnp.float32) * jnp.float32(voxel_size) ** 3
    return clusters.volume[src] * nv.astype(jnp.float32) / jnp.maximum(clusters.n_voxels[src], 1).astype(jnp.float32)


def _part_rows(clusters: ClusterTable, src, n, nv, cen, box, valid, volume):
    """Cluster rows for parts of the clusters ``src`` (E,): ``n`` points in ``nv`` voxels."""
    n_src = jnp.maximum(clusters.n_points[src], 1).astype(jnp.float32)
    share = n.astype(jnp.float32) / n_src
    return dict(
        centroid=cen, n_points=n, n_voxels=nv, volume=volume,
        bbox_min=box[0], bbox_max=box[1], robot_distance=clusters.robot_distance[src],
        camera_points=jnp.round(clusters.camera_points[src] * share[:, None]).astype(jnp.int32),
        valid=valid, edge_points=jnp.zeros_like(n), edge_centroid=jnp.zeros_like(cen),
        robot_reach=None if clusters.robot_reach is None else clusters.robot_reach[src],
        margin=None if clusters.margin is None else clusters.margin[src],
        covariance=jnp.zeros(cen.shape + (3,), cen.dtype), shape_cov=jnp.zeros(cen.shape + (3,), cen.dtype),
        shape_m3=jnp.zeros_like(cen), shape_m4=jnp.zeros(n.shape, cen.dtype))


def _write(clusters: ClusterTable, rows, vals: dict) -> ClusterTable:
    """``clusters`` with ``vals`` written at ``rows`` (E,; out-of-range rows dropped); the
    table's absent (None) fields stay absent."""
    new = {name: getattr(clusters, name).at[rows].set(v.astype(getattr(clusters, name).dtype), mode="drop")
           for name, v in vals.items() if v is not None and getattr(clusters, name) is not None}
    return dataclasses.replace(clusters, **new)


def cut(clusters: ClusterTable, voxels: VoxelTable, claim: Claim, min_points, *, grid_origin, grid_shape,
        voxel_size, volume_mode: str = "voxels") -> tuple[ClusterTable, VoxelTable, Int[Array, "K"], Int[Array, ""]]:
    """Cut the claimed clusters that hold a newcomer (module docstring). Each cluster is
    claimed at most once (:func:`claims` makes it so); ``volume_mode`` is
    ``Config.volume_mode``, how the parts' V is measured.

    Returns (clusters, voxels relabelled, parent (K,) int32 -- the original slot each slot's
    points came from, itself for every slot but the new ones -- and the number of cuts)."""
    with jax.named_scope("resegment_cut"):
        m, k = claim.cluster.shape[0], clusters.valid.shape[0]
        ns = min(MAX_RESEGMENT, m)
        sel, cl = lowest_slots(claim.cluster, ns)                                      # (ns,)
        c = voxel_centres(voxels.cell, grid_origin, grid_shape, voxel_size)            # (V,3)
        half = 0.5 * jnp.float32(voxel_size)
        lo, hi = claim.pred[sel] + claim.box_lo[sel], claim.pred[sel] + claim.box_hi[sel]  # (ns,3)
        inside_box = jnp.all((c[None] >= lo[:, None] - half) & (c[None] <= hi[:, None] + half), axis=-1)
        member = (cl[:, None] >= 0) & (voxels.cluster[None, :] == cl[:, None]) & (voxels.count[None, :] > 0)
        parts = jnp.stack([member & inside_box, member & ~inside_box])                 # (2,ns,V)
        n, cen, bmin, bmax = voxel_parts(parts, voxels, c, voxel_size)                 # (2,ns), (2,ns,3) ...
        nv = jnp.sum(parts.astype(jnp.int32), axis=-1)
        src = jnp.clip(cl, 0)
        bmin = jnp.maximum(bmin, clusters.bbox_min[src][None])
        bmax = jnp.minimum(bmax, clusters.bbox_max[src][None])
        bmin = bmin.at[0].set(jnp.clip(bmin[0], lo, hi))     # the track's part stays in its box
        bmax = bmax.at[0].set(jnp.clip(bmax[0], lo, hi))
        n_c = jnp.maximum(clusters.n_points[src], 1).astype(jnp.float32)
        tv = 0.5 * jnp.sum(jnp.abs(clusters.camera_points[src].astype(jnp.float32) / n_c[:, None] - claim.view[sel]), -1)
        last = claim.n_last[sel].astype(jnp.float32)
        ok = ((cl >= 0) & (n[0] >= KEEP * last) & (n[1] >= jnp.maximum(jnp.asarray(min_points, jnp.float32),
                                                                         NEWCOMER * n[0]))
              & grown(clusters.n_points[src], claim.n_last[sel], min_points) & (tv <= SAME_VIEW))
        # the e-th cut takes the e-th free cluster slot (none left: no cut)
        free = ~clusters.valid
        free_slot = jnp.full((k,), k, jnp.int32).at[jnp.where(free, jnp.cumsum(free.astype(jnp.int32)) - 1, k)].set(
            jnp.arange(k, dtype=jnp.int32), mode="drop")
        rank = jnp.cumsum(ok.astype(jnp.int32)) - 1
        new = jnp.where(ok, free_slot[jnp.clip(rank, 0, k - 1)], k)
        ok = ok & (new < k)
        old_rows, new_rows = jnp.where(ok, cl, k), jnp.where(ok, new, k)
        inner, outer = (_part_rows(clusters, src, n[i].astype(jnp.int32), nv[i], cen[i], (bmin[i], bmax[i]), ok,
                                   _part_volume(clusters, src, nv[i], bmin[i], bmax[i], volume_mode, voxel_size))
                        for i in (0, 1))
        inner.pop("valid")
        outer["group"] = new_rows                              # a part is a group of its own
        out = _write(_write(clusters, old_rows, inner), new_rows, outer)
        moved = jnp.any(parts[1] & ok[:, None], axis=0)                                # (V,)
        to = jnp.max(jnp.where(parts[1] & ok[:, None], new_rows[:, None], -1), axis=0)
        vox = VoxelTable(cell=voxels.cell, count=voxels.count, cluster=jnp.where(moved, to, voxels.cluster))
        parent = jnp.arange(k, dtype=jnp.int32).at[new_rows].set(cl, mode="drop")
        return out, vox, parent, jnp.sum(ok.astype(jnp.int32))
