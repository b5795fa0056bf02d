"""Grid-based Euclidean clustering: 26-connected components of occupied voxels, cluster table.

Definition (what a cluster is)
------------------------------
Points are binned into cubic voxels of edge ``config.voxel_size`` on the static grid
``config.grid_origin`` / ``config.grid_shape`` (default 80 x 80 x 60 voxels of 5 cm: a
4 m x 4 m x 3 m workspace). Two points belong to the same cluster when a chain of occupied,
26-connected voxels (faces, edges or corners touching) joins their voxels. This is the
grid form of the paper's single-linkage (agglomerative, Euclidean) clustering with a
distance threshold ``t``: with ``voxel_size = t`` every pair of points closer than ``t``
lies in the same or in 26-adjacent voxels (so single-linkage clusters at ``t`` are never
split), and points that link directly are never further apart than ``2*sqrt(3)*t``
(two adjacent voxels' far corners), so the grid can merge clusters that single linkage at
``t`` keeps apart by up to that gap. The two definitions coincide when clusters are
separated by more than ``2*sqrt(3)*voxel_size``.

Pipeline (one jitted function, static shapes, each stage in a ``jax.named_scope``)
---------------------------------------------------------------------------------
XLA:CPU cost is set by how many passes touch ``N``-sized (or grid-sized) arrays, and most
of the ``N`` input points are invalid. So the work is sized to the data with ``lax.switch``
over static *buckets* (no recompilation, no dynamic shapes):

1. ``cluster/compact`` (N): the blocks of the input holding any valid point are gathered
   into the smallest point bucket ``P`` that holds them all (:mod:`jaxtrack.compact`;
   ``POINT_BUCKETS``, the last bucket is ``N`` itself: nothing is ever lost). The fused step
   compacts once, right after the cheap cuts, and runs the self-filter, the background
   model and :func:`cluster_candidates` on the bucket (``pipeline.perceive``).
2. ``cluster/voxelize`` (P): each point scatter-mins its index into a dense int32
   cell grid; the point that wins is its voxel's representative. A prefix sum over the
   representatives numbers the occupied voxels ``0..n_voxels-1`` (in order of their first
   point); the slot number is written back into the grid at the representatives' cells.
   Voxels beyond ``config.max_voxels`` are dropped (their points counted in
   ``voxels_dropped``): the kept voxels are those whose first point comes first in the
   input order.
3. ``cluster/components`` (V, switched over ``VOXEL_BUCKETS`` on the number of occupied
   voxels): the 26 neighbours of each voxel slot are looked up in the grid (one gather),
   then min-label connected components: hooking + shortcutting (FastSV-style) in a
   ``lax.while_loop`` until the labels are stable (a few iterations; ~log of the diameter).
   Component sizes, then ``lax.top_k`` for the K largest (ties: lower root slot first).
4. ``cluster/table`` (P): per-point cluster slot, then per-cluster sums / minima / maxima
   by two small scatters into K rows; ``labels`` are scattered back to the N inputs.

Under ``vmap`` a ``lax.switch`` with a batched index runs every branch (still correct,
slower); sweep over parameters with small batches or accept the cost.

Robot bridges (:func:`robot_bridges`)
-------------------------------------
An object lying on the arm or pressed against it is cut into pieces: the arm hides its
middle from the cameras and the self-filter removes the strips within its margin, so the
pieces are separate components. Two clusters that both reach the self-filter's margin
(within one voxel) and whose gap -- the centroid-to-centroid segment between their
boxes -- lies everywhere within ``max(their robot_distance) + voxel_size`` of the robot
are bridged: nothing but the robot and its filter band lies between them, where any
other surface would have been seen and joined them. Bridged clusters share a ``group``
in the table (transitively); the tracker starts one track from a group and folds a
group's pieces into the track that measures one of them. The test runs on the
``BRIDGE_CANDIDATES`` largest clusters that reach the margin, ``BRIDGE_SAMPLES`` robot
distances per pair. Two separate objects touching the arm on opposite sides are bridged
too -- for collision avoidance the union box is the conservative answer.

Public: ``cluster_points`` (-> ``ClusterResult``), ``robot_bridges``, ``label_voxels`` (the
labelling core on a list of occupied cells, for tests), ``voxel_indices``,
``neighbour_offsets``, ``POINT_BUCKETS``, ``VOXEL_BUCKETS``. ``jaxtrack bench`` times the
clustering stage.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from . import compact
from .compact import POINT_BUCKETS
from .pytree import pytree_dataclass
from .types import ClusterTable, Config, VoxelTable

__all__ = [
    "ClusterResult",
    "PointViews",
    "cluster_points",
    "robot_bridges",
    "label_voxels",
    "voxel_indices",
    "neighbour_offsets",
    "POINT_BUCKETS",
    "VOXEL_BUCKETS",
    "WorkBuckets",
]

# Static work sizes tried in order; the first that holds the data is used (lax.switch).
# The point input size N and config.max_voxels are always appended as the last bucket.
#: Clusters (the largest that reach the self-filter's margin) tested pairwise for bridges.
BRIDGE_CANDIDATES = 8
#: Robot distances sampled along each candidate pair's gap.
BRIDGE_SAMPLES = 8
VOXEL_BUCKETS: tuple[int, ...] = (512, 2048)


@dataclass(frozen=True)
class WorkBuckets:
    """Static work sizes of :func:`cluster_points` (see the module docstring; hashable).

    Attributes:
      points: point buckets tried in order (the input size N is always appended).
      voxels: voxel buckets tried in order (``config.max_voxels`` is always appended).
    """

    points: tuple[int, ...] = POINT_BUCKETS
    voxels: tuple[int, ...] = VOXEL_BUCKETS

    def __post_init__(self):
        object.__setattr__(self, "points", tuple(int(b) for b in self.points))
        object.__setattr__(self, "voxels", tuple(int(b) for b in self.voxels))

_BIG = np.int32(np.iinfo(np.int32).max)


def neighbour_offsets() -> np.ndarray:
    """(26, 3) int32 voxel offsets (dx, dy, dz) of the 26-neighbourhood."""
    r = (-1, 0, 1)
    offs = [(dx, dy, dz) for dz in r for dy in r for dx in r if (dx, dy, dz) != (0, 0, 0)]
    return np.asarray(offs, np.int32)


@partial(jax.tree_util.register_dataclass,
         data_fields=["table", "voxels", "labels", "outside_grid", "clustered", "noise",
                      "voxels_dropped", "clusters", "clusters_dropped"],
         meta_fields=[])
@dataclass
class ClusterResult:
    """Output of ``cluster_points``.

    Attributes:
      table: ClusterTable with K = ``config.max_clusters`` slots, largest (most points) first.
      voxels: VoxelTable (``config.max_voxels`` slots): the occupied voxels, their point
        counts and cluster slots (what the tracker splits when two tracks share a cluster).
      labels: (N,) int32 cluster slot of each point (0..K-1), -1 for invalid points, points
        outside the grid, noise, dropped voxels and clusters beyond K.
      outside_grid: () int32 valid points outside the grid (or not finite).
      clustered: () int32 points in a valid cluster slot.
      noise: () int32 points in components with fewer than ``min_points`` points.
      voxels_dropped: () int32 points whose voxel did not fit ``config.max_voxels``.
      clusters: () int32 components with at least ``min_points`` points.
      clusters_dropped: () int32 such components beyond K (the smallest ones).
    """

    table: ClusterTable
    voxels: VoxelTable
    labels: Int[Array, "N"]
    outside_grid: Int[Array, ""]
    clustered: Int[Array, ""]
    noise: Int[Array, ""]
    voxels_dropped: Int[Array, ""]
    clusters: Int[Array, ""]
    clusters_dropped: Int[Array, ""]


# --------------------------------------------------------------------------------------
# Small building blocks
# --------------------------------------------------------------------------------------


def _grid_strides(shape) -> tuple[int, int, int]:
    gx, gy, _ = (int(s) for s in shape)
    return 1, gx, gx * gy


def _inside(points: Float[Array, "N 3"], config: Config) -> Bool[Array, "N"]:
    """Points inside the grid (False for non-finite ones); per column, no (N,3) reduce."""
    inside = None
    for a in range(3):
        f = jnp.floor((points[:, a] - config.grid_origin[a]) * jnp.float32(1.0 / config.voxel_size))
        t = (f >= 0) & (f < config.grid_shape[a])
        inside = t if inside is None else inside & t
    return inside


def voxel_indices(points: Float[Array, "N 3"], config: Config):
    """Voxel coordinates of points.

    Returns ``(ijk (N,3) int32, inside (N,) bool)``; ``ijk`` is clamped into the grid,
    ``inside`` is False for points outside it or not finite.
    """
    origin = jnp.asarray(config.grid_origin, jnp.float32)
    shape = jnp.asarray(config.grid_shape, jnp.float32)
    f = jnp.floor((points - origin) * jnp.float32(1.0 / config.voxel_size))
    inside = jnp.all((f >= 0) & (f < shape), axis=-1)
    ijk = jnp.clip(jnp.where(jnp.isfinite(f), f, 0), 0, shape - 1).astype(jnp.int32)
    return ijk, inside


# --------------------------------------------------------------------------------------
# Connected components on a voxel-slot neighbour table
# --------------------------------------------------------------------------------------


def _neighbour_table(ijk: Int[Array, "V 3"], occupied: Bool[Array, "V"],
                     slot_grid: Int[Array, "G"], grid_shape) -> Int[Array, "V 26"]:
    """Slot of each of the 26 neighbours (own slot where the neighbour is empty)."""
    v = ijk.shape[0]
    offs = jnp.asarray(neighbour_offsets())
    nijk = ijk[:, None, :] + offs[None]                                   # (V,26,3)
    shape = jnp.asarray(grid_shape, jnp.int32)
    inb = jnp.all((nijk >= 0) & (nijk < shape), axis=-1) & occupied[:, None]
    sx, sy, sz = _grid_strides(grid_shape)
    lin = nijk[..., 0] * sx + nijk[..., 1] * sy + nijk[..., 2] * sz
    g = slot_grid.shape[0]
    nb = slot_grid.at[jnp.where(inb, lin, g)].get(mode="fill", fill_value=-1)
    own = jnp.arange(v, dtype=jnp.int32)[:, None]
    return jnp.where((nb >= 0) & (nb < v), nb, own)


def _components(nbr: Int[Array, "V D"]):
    """Min-slot label of each slot's connected component (FastSV-style hooking).

    ``nbr`` must be symmetric (u lists v iff v lists u). Returns ``(root (V,), iterations)``.
    """
    f = jnp.minimum(jnp.arange(nbr.shape[0], dtype=jnp.int32), nbr.min(axis=1))
    gp = f[f]

    def cond(s):
        return s[2]

    def body(s):
        f, gp, _, it = s
        m = jnp.minimum(gp, gp[nbr].min(axis=1))
        f = f.at[f].min(m)
        f = jnp.minimum(jnp.minimum(f, m), gp)
        ngp = f[f]
        return f, ngp, jnp.any(ngp != gp), it + 1

    f, gp, _, it = lax.while_loop(cond, body, (f, gp, jnp.asarray(True), jnp.int32(1)))

    def jcond(s):
        return jnp.any(s[s] != s)

    root = lax.while_loop(jcond, lambda s: s[s], gp)
    return root, it


def label_voxels(cells: Int[Array, "V"], occupied: Bool[Array, "V"], grid_shape):
    """26-connected component labels of a list of occupied cells (the labelling core).

    Args:
      cells: (V,) int32 linear cell indices ``i + gx*(j + gy*k)`` of distinct occupied voxels.
      occupied: (V,) bool, False for padding entries.
      grid_shape: static (gx, gy, gz).
    Returns:
      ``(labels (V,) int32, iterations () int32)``: the smallest slot index of each entry's
      component (-1 for padding) and the number of hooking iterations used.
    """
    gx, gy, gz = (int(s) for s in grid_shape)
    v = cells.shape[0]
    g = gx * gy * gz
    slots = jnp.arange(v, dtype=jnp.int32)
    slot_grid = jnp.full((g,), -1, jnp.int32).at[jnp.where(occupied, cells, g)].set(slots, mode="drop")
    ijk = jnp.stack([cells % gx, (cells // gx) % gy, cells // (gx * gy)], axis=-1).astype(jnp.int32)
    nbr = _neighbour_table(ijk, occupied, slot_grid, grid_shape)
    root, it = _components(nbr)
    return jnp.where(occupied, root, -1), it


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------


def _voxel_stage(vcell, vcount, n_vox, slot_grid, min_points, config: Config, vsize: int):
    """Components and ranking on the first ``vsize`` voxel slots.

    Returns ``voxel_cluster (V,)``, ``n_points (K,)``, ``n_voxels (K,)``, ``noise``,
    ``clusters`` (V = len(vcell)).
    """
    vmax = vcell.shape[0]
    k = int(config.max_clusters)
    gx, gy, _ = config.grid_shape
    cell = vcell[:vsize]
    count = vcount[:vsize]
    slots = jnp.arange(vsize, dtype=jnp.int32)
    occupied = slots < n_vox
    with jax.named_scope("neighbours"):
        ijk = jnp.stack([cell % gx, (cell // gx) % gy, cell // (gx * gy)], axis=-1)
        nbr = _neighbour_table(ijk, occupied, slot_grid, config.grid_shape)
    with jax.named_scope("propagate"):
        root, _ = _components(nbr)
    with jax.named_scope("rank"):
        comp = jnp.zeros((vsize, 2), jnp.int32).at[root].add(
            jnp.stack([count, occupied.astype(jnp.int32)], axis=-1))
        is_root = occupied & (root == slots)
        big = is_root & (comp[:, 0] >= min_points)
        small = is_root & ~big
        # float32 keys: XLA:CPU's top_k is ~10x faster on f32 than on int32 (sort).
        key = jnp.where(big, comp[:, 0].astype(jnp.float32), -1.0)
        if vsize < k:
            key = jnp.pad(key, (0, k - vsize), constant_values=-1.0)
        top, idx = lax.top_k(key, k)
        ok = top >= 0
        top = top.astype(jnp.int32)
        idx_c = jnp.minimum(idx, vsize - 1)
        cl_of_root = jnp.full((vsize,), -1, jnp.int32).at[jnp.where(ok, idx_c, vsize)].set(
            jnp.arange(k, dtype=jnp.int32), mode="drop")
        voxel_cluster = jnp.where(occupied, cl_of_root[root], -1)
        voxel_cluster = jnp.pad(voxel_cluster, (0, vmax - vsize), constant_values=-1)
        n_points = jnp.where(ok, top, 0)
        n_voxels = jnp.where(ok, comp[idx_c, 1], 0)
        noise = jnp.sum(jnp.where(small, comp[:, 0], 0))
        clusters = jnp.sum(big.astype(jnp.int32))
    return voxel_cluster, n_points, n_voxels, noise, clusters


MOMENTS_BOX = float(np.sqrt(12.0) ** 3)  # a uniform box of side a has variance a^2 / 12 per axis


def _covariance(rel, lab_i, mean_rel, n_f, k: int, ray_noise=None):
    """Each cluster's central moments of its points (population form, divided by n), ``d``
    a point less its cluster's centroid: the covariance ``E[d d^T]`` (K, 3, 3), and the
    moments a sphere fit reads (:mod:`jaxtrack.sphere`) with the depth noise's expected share
    removed: ``(C, E[d |d|^2], E[|d|^4])`` (K,3,3), (K,3), (K,).

    Two passes (the centroid first), so float32 keeps its digits where a one-pass ``E[x
    x^T] - E[x] E[x]^T`` would cancel them. ``ray_noise`` (P, 3) is each point's depth noise as a
    vector ``w`` (one sigma along its ray; 0 where unknown): a point seen as ``d + e w``, ``e
    ~ N(0, 1)``, has on average ``w w^T`` more in ``E[d d^T]``, ``d |w|^2 + 2 w (w . d)``
    more in ``E[d |d|^2]`` and ``4 (w . d)^2 + 2 |d|^2 |w|^2 - 3 |w|^4`` more in
    ``E[|d|^4]`` (Gaussian ``e``, the terms written in the seen ``d``), which the second
    result subtracts: the errors-in-variables correction that makes a sphere fitted to the
    moments unbiased. Uncorrected, a round object seen through 1 % depth noise at 1.2 m
    fits a sphere 8 % too small, its centre displaced towards the camera and towards the
    visible side of a cut view."""
    d = rel - mean_rel.at[lab_i].get(mode="fill", fill_value=0.0)
    r2 = jnp.sum(d * d, axis=-1)
    cols = [d[:, 0] * d[:, 0], d[:, 1] * d[:, 1], d[:, 2] * d[:, 2], d[:, 0] * d[:, 1], d[:, 0] * d[:, 2], d[:, 1] * d[:, 2],
            d[:, 0] * r2, d[:, 1] * r2, d[:, 2] * r2, r2 * r2]
    if ray_noise is not None:
        w = jnp.asarray(ray_noise, jnp.float32)
        s = jnp.sum(w * w, axis=-1)
        q = jnp.sum(w * d, axis=-1)
        cols += [w[:, 0] * w[:, 0], w[:, 1] * w[:, 1], w[:, 2] * w[:, 2], w[:, 0] * w[:, 1], w[:, 0] * w[:, 2],
                 w[:, 1] * w[:, 2]]
        cols += [d[:, i] * s + 2.0 * w[:, i] * q for i in range(3)] + [4.0 * q * q + 2.0 * r2 * s - 3.0 * s * s]
    m = jnp.zeros((k, len(cols)), jnp.float32).at[lab_i].add(jnp.stack(cols, axis=-1), mode="drop") / n_f
    cov = _sym(m[:, 0:6])
    if ray_noise is None:
        return cov, (cov, m[:, 6:9], m[:, 9])
    return cov, (cov - _sym(m[:, 10:16]), m[:, 6:9] - m[:, 16:19], m[:, 9] - m[:, 19])


def _sym(m):
    """(K, 3, 3) symmetric matrices from their entries ``xx, yy, zz, xy, xz, yz`` (K, 6)."""
    xx, yy, zz, xy, xz, yz = (m[:, i] for i in range(6))
    return jnp.stack([jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)], -2)


def _moments_volume(cov: Float[Array, "K 3 3"]) -> Float[Array, "K"]:
    """``volume_mode="moments"``: the volume of the uniform box with the cluster's second
    moments, ``sqrt(12)^3 * sqrt(det(cov))`` (exact for a solid box). Every point
    contributes, so it changes smoothly from frame to frame where the occupied-voxel count
    jumps by whole voxels (a 16 cm sphere's visible cap covers ~33 voxels of 5 cm: +-1 voxel
    is 3 %, and the paper's f_V = 0.2 gate sees jumps of 30 %)."""
    xx, yy, zz, xy, xz, yz = (cov[:, i, j] for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)))
    det = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)
    return jnp.float32(MOMENTS_BOX) * jnp.sqrt(jnp.maximum(det, 0.0))


def _volume(config: Config, bmin, bmax, cov, n_voxels) -> Float[Array, "K"]:
    """Each cluster's volume V per ``config.volume_mode`` (``bbox``, ``moments``, ``voxels``)."""
    if config.volume_mode == "bbox":
        return jnp.prod(bmax - bmin, axis=-1)
    if config.volume_mode == "moments":
        return _moments_volume(cov)
    return n_voxels.astype(jnp.float32) * jnp.float32(config.voxel_size) ** 3


def _cluster_compact(pts, ok, rd, src, min_points, config: Config, voxel_buckets, ray_noise=None):
    """Clustering of P points (``ok`` marks the valid in-grid ones, ``src`` each point's
    source camera, ``ray_noise`` (P, 3) or None its depth noise along its ray, see
    :func:`_covariance`). Returns ``(table, voxels, labels (P,), clustered, noise,
    voxels_dropped, clusters)``."""
    p = pts.shape[0]
    k = int(config.max_clusters)
    vmax = int(min(config.max_voxels, p))
    gx, gy, gz = config.grid_shape
    g = gx * gy * gz
    sx, sy, sz = _grid_strides(config.grid_shape)
    with jax.named_scope("voxelize"):
        ijk, _ = voxel_indices(pts, config)
        cell = jnp.where(ok, ijk[:, 0] * sx + ijk[:, 1] * sy + ijk[:, 2] * sz, g)
        pid = jnp.arange(p, dtype=jnp.int32)
        grid = jnp.full((g,), _BIG, jnp.int32).at[cell].min(pid, mode="drop")
        rep = grid.at[cell].get(mode="fill", fill_value=-1)
        is_rep = ok & (rep == pid)
        slot, n_vox = compact.exclusive_count(is_rep)
        kept = is_rep & (slot < vmax)
        grid = grid.at[jnp.where(is_rep, cell, g)].set(jnp.where(kept, slot, -1), mode="drop")
        pslot = jnp.where(ok, grid.at[cell].get(mode="fill", fill_value=-1), -1)
        pslot_i = jnp.where(pslot >= 0, pslot, vmax)
        vox = jnp.zeros((vmax, 2), jnp.int32).at[pslot_i].add(
            jnp.stack([jnp.ones_like(cell), jnp.where(kept, cell, 0)], axis=-1), mode="drop")
        vcount, vcell = vox[:, 0], vox[:, 1]
        n_kept = jnp.minimum(n_vox, vmax)
        voxels_dropped = jnp.sum((ok & (pslot < 0)).astype(jnp.int32))
    with jax.named_scope("components"):
        sizes = compact.bucket_sizes(voxel_buckets, vmax, minimum=min(k, vmax))
        branches = [partial(_voxel_stage, config=config, vsize=s) for s in sizes]
        voxel_cluster, n_points, n_voxels, noise, clusters = lax.switch(
            compact.bucket_index(n_kept, sizes), branches, vcell, vcount, n_kept, grid, min_points)
    with jax.named_scope("table"):
        lab = jnp.where(pslot >= 0, voxel_cluster[jnp.maximum(pslot, 0)], -1)
        lab_i = jnp.where(lab >= 0, lab, k)
        centre = jnp.asarray(config.grid_origin, jnp.float32) + 0.5 * config.voxel_size * jnp.asarray(
            config.grid_shape, jnp.float32)
        rel = pts - centre
        n_src = config.num_sources
        is_edge = (src >= n_src).astype(jnp.float32)
        sums7 = jnp.zeros((k, 7), jnp.float32).at[lab_i].add(
            jnp.concatenate([rel, rel * is_edge[:, None], is_edge[:, None]], axis=-1), mode="drop")
        sums, edge_n = sums7[:, :3], sums7[:, 6]
        ext = jnp.concatenate([rel, -rel, -rd[:, None], rd[:, None]], axis=-1)
        mx = jnp.full((k, 8), -jnp.inf, jnp.float32).at[lab_i].max(ext, mode="drop")
        valid = n_points > 0
        n_f = jnp.maximum(n_points, 1).astype(jnp.float32)[:, None]
        v3 = valid[:, None]
        bmin = jnp.where(v3, centre - mx[:, 3:6], 0.0)
        bmax = jnp.where(v3, centre + mx[:, 0:3], 0.0)
        mean_rel = sums / n_f
        # sums over no points: every moment of an empty slot is 0
        cov, (shape_cov, m3, m4) = _covariance(rel, lab_i, mean_rel, n_f, k, ray_noise)
        volume = _volume(config, bmin, bmax, cov, n_voxels)
        cam = jnp.zeros((k, n_src), jnp.int32).at[lab_i, jnp.clip(src % n_src, 0, n_src - 1)].add(1, mode="drop")
        table = ClusterTable(
            centroid=jnp.where(v3, centre + mean_rel, 0.0),
            n_points=n_points.astype(jnp.int32),
            n_voxels=n_voxels.astype(jnp.int32),
            volume=jnp.where(valid, volume, 0.0),
            bbox_min=bmin,
            bbox_max=bmax,
            robot_distance=jnp.where(valid, -mx[:, 6], jnp.inf),
            robot_reach=jnp.where(valid, mx[:, 7], jnp.inf),
            camera_points=cam,
            valid=valid,
            edge_points=jnp.round(edge_n).astype(jnp.int32),
            edge_centroid=jnp.where((edge_n > 0)[:, None], centre + sums7[:, 3:6] / jnp.maximum(edge_n, 1.0)[:, None], 0.0),
            covariance=cov, shape_cov=shape_cov, shape_m3=m3, shape_m4=m4,
        )
        clustered = jnp.sum(n_points)
        pad = int(config.max_voxels) - vmax
        voxels = VoxelTable(
            cell=jnp.pad(vcell, (0, pad)),
            count=jnp.pad(jnp.where(voxel_cluster >= 0, vcount, 0), (0, pad)),
            cluster=jnp.pad(voxel_cluster, (0, pad), constant_values=-1),
        )
    return table, voxels, lab, clustered, noise, voxels_dropped, clusters


def cluster_candidates(pts, valid, rd, code, min_points, config: Config, voxel_buckets=VOXEL_BUCKETS,
                       ray_noise=None) -> "ClusterResult":
    """Clustering of P compacted points (:mod:`jaxtrack.compact`): the grid test, then
    :func:`_cluster_compact` on the valid in-grid ones. ``code`` is each point's source plus
    ``num_sources`` times its edge flag. Returns a ``ClusterResult`` whose ``labels`` are
    those of the P points."""
    inside = _inside(pts, config)
    okc = valid & inside
    outside = jnp.sum((valid & ~inside).astype(jnp.int32))
    table, voxels, lab, clustered, noise, dropped, clusters = _cluster_compact(
        pts, okc, rd, code, min_points, config, voxel_buckets, ray_noise)
    return ClusterResult(
        table=table,
        voxels=voxels,
        labels=lab,
        outside_grid=outside,
        clustered=clustered,
        noise=noise,
        voxels_dropped=dropped,
        clusters=clusters,
        clusters_dropped=jnp.maximum(clusters - int(config.max_clusters), 0).astype(jnp.int32),
    )


def source_codes(source, edge, config: Config):
    """(N,) int32 the source of each point plus ``num_sources`` where it is on an edge of its
    view: the one integer the cluster table reads both from."""
    if edge is None:
        return source
    return source + int(config.num_sources) * jnp.asarray(edge, bool).astype(jnp.int32)


@pytree_dataclass
class PointViews:
    """What each point's camera tells about it (:func:`cluster_points`; every field optional).

    Attributes:
      edge: (N,) bool, points on an edge of their view (:func:`jaxtrack.pipeline.view_edges`);
        the table counts them per cluster and averages them (``edge_points``,
        ``edge_centroid``; zero when None).
      ray_noise: (N,3) float32 each point's depth noise as a vector along its ray
        (:func:`jaxtrack.pipeline.ray_noise`), removed from the shape moments (``shape_cov``,
        ``shape_m3``, ``shape_m4``; None: none removed).
    """

    edge: Optional[Bool[Array, "N"]] = None
    ray_noise: Optional[Float[Array, "N 3"]] = None


def cluster_points(points: Float[Array, "N 3"], valid: Bool[Array, "N"], min_points,
                   config: Config, robot_distance: Optional[Float[Array, "N"]] = None,
                   source: Optional[Int[Array, "N"]] = None, *, views: Optional["PointViews"] = None,
                   buckets: WorkBuckets = WorkBuckets()) -> ClusterResult:
    """Cluster a padded point cloud into K cluster slots (jittable; ``config`` static).

    Args:
      points: (N,3) float32 base-frame points.
      valid: (N,) bool mask.
      min_points: () int32 (traced) minimum points of a cluster; smaller ones are noise.
      config: static ``Config`` (grid, voxel size, max_voxels, max_clusters, volume_mode).
      robot_distance: optional (N,) float32 signed distance of each point to the robot;
        the table holds each cluster's minimum (inf when None).
      source: optional (N,) int32 source (camera) index of each point, ``0 ..
        config.num_sources - 1``; the table counts each cluster's points per source
        (``camera_points``; all in source 0 when None).
      views: optional :class:`PointViews`, what each point's camera tells about it: the
        points on an edge of their view and each point's depth noise along its ray.
      buckets: static work sizes (:class:`WorkBuckets`: point and voxel buckets; see the
        module docstring).
    Returns:
      ``ClusterResult`` (table of K = config.max_clusters slots, largest first; labels (N,);
      counts).
    """
    points = jnp.asarray(points, jnp.float32)
    n = points.shape[0]
    valid = jnp.asarray(valid, bool)
    min_points = jnp.asarray(min_points, jnp.int32)
    has_rd = robot_distance is not None
    rd = jnp.asarray(robot_distance, jnp.float32) if has_rd else jnp.zeros((n,), jnp.float32)
    source = jnp.zeros((n,), jnp.int32) if source is None else jnp.asarray(source, jnp.int32)
    views = PointViews() if views is None else views
    code = source_codes(source, views.edge, config)  # carried through compaction in one integer
    ray = views.ray_noise
    xs = (points, valid, rd, code) + (() if ray is None else (jnp.asarray(ray, jnp.float32),))

    def body(xs, full):
        pts, vc, rdc, cc = xs[:4]
        res = cluster_candidates(pts, vc, rdc, cc, min_points, config, buckets.voxels,
                                 ray_noise=xs[4] if len(xs) > 4 else None)
        return dataclasses.replace(res, labels=None), (res.labels,)

    with jax.named_scope("cluster"):
        # the grid test happens after compaction (valid points outside the grid are rare: the
        # step crops to a box inside the grid), so the N-sized work is one pass over the mask
        res, (labels,) = compact.bucketed(valid, xs, body, points=buckets.points, fills=(-1,))
        table = res.table
        if not has_rd:
            table = dataclasses.replace(table, robot_distance=jnp.full_like(table.robot_distance, jnp.inf),
                                        robot_reach=jnp.full_like(table.robot_distance, jnp.inf))
    return dataclasses.replace(res, table=table, labels=labels)


def _exit_fraction(a, d, lo, hi):
    """Fraction t in [0, 1] where the segment ``a + t d`` leaves the box [lo, hi] (``a``
    inside it; broadcasting over leading axes)."""
    moves = jnp.abs(d) > 1e-9
    inv = 1.0 / jnp.where(moves, d, 1.0)
    t = jnp.where(moves & (d > 0), (hi - a) * inv, jnp.where(moves & (d < 0), (lo - a) * inv, jnp.inf))
    return jnp.clip(jnp.min(t, axis=-1), 0.0, 1.0)


def robot_bridges(table: ClusterTable, robot_sdf, voxel_size: float,
                  candidates: int = BRIDGE_CANDIDATES, samples: int = BRIDGE_SAMPLES) -> Int[Array, "K"]:
    """(K,) int32 group of each cluster slot: the lowest slot among the clusters bridged to it
    through the robot (see the module docstring), its own slot when none.

    Args:
      table: the frame's ``ClusterTable`` with ``robot_distance`` and ``margin`` (K,).
      robot_sdf: ``points (P,3) -> (P,)`` signed distance to the posed robot.
      voxel_size: the clustering's voxel (m): the join distance of the components.
    """
    k = table.valid.shape[0]
    j = int(min(candidates, k))
    slots = jnp.arange(k, dtype=jnp.int32)
    vs = jnp.float32(voxel_size)
    margin = table.margin if table.margin is not None else jnp.zeros((k,), jnp.float32)
    reaches = table.valid & (table.robot_distance <= margin + vs)
    # the j largest (lowest slots) that reach the margin; k marks an unused entry
    cand = jnp.sort(jnp.where(reaches, slots, k))[:j]
    ok = cand < k
    c = jnp.clip(cand, 0, k - 1)
    cen, lo, hi, rd = table.centroid[c], table.bbox_min[c], table.bbox_max[c], table.robot_distance[c]
    a, b = cen[:, None, :], cen[None, :, :]                        # (j,1,3), (1,j,3)
    d = b - a
    t0 = _exit_fraction(a, d, lo[:, None, :], hi[:, None, :])      # leaves box i
    t1 = 1.0 - _exit_fraction(b, -d, lo[None, :, :], hi[None, :, :])  # enters box j
    t1 = jnp.maximum(t1, t0)
    f = (jnp.arange(samples, dtype=jnp.float32) + 0.5) / samples
    ts = t0[..., None] + (t1 - t0)[..., None] * f                  # (j,j,S)
    pts = a[:, :, None, :] + ts[..., None] * d[:, :, None, :]
    sd = robot_sdf(pts.reshape(-1, 3)).reshape(j, j, samples)
    band = jnp.maximum(rd[:, None], rd[None, :]) + vs
    eye = jnp.eye(j, dtype=bool)
    link = ok[:, None] & ok[None, :] & ~eye & jnp.all(sd <= band[..., None], axis=-1)
    link = link & link.T
    reach = link | eye
    for _ in range(max(1, int(np.ceil(np.log2(max(j, 2)))))):  # transitive closure by squaring
        reach = (reach.astype(jnp.int32) @ reach.astype(jnp.int32)) > 0
    low = jnp.min(jnp.where(reach, cand[None, :], k), axis=1)      # lowest slot bridged to each
    return slots.at[jnp.where(ok, cand, k)].set(low.astype(jnp.int32), mode="drop")
