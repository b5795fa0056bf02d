"""The paper's pipeline in plain numpy / scipy / scikit-learn, as a user would write it.

This is the oracle of the fused JAX step in tests and the baseline of ``jaxtrack bench``.
It favours obviousness over speed: Python loops over tracks and clusters, one small Kalman
filter object per track, scikit-learn's ``AgglomerativeClustering`` for the clustering.

Per frame (``ReferenceTracker.step``), in this order, each cut counted on the survivors of
the previous one:

1. Deprojection of every valid camera with ``jaxtrack.cameras.deproject_numpy``, plus the
   frame's base-frame ``points`` where ``valid``.
2. ``invalid``: depth 0 / NaN / inf, masked cameras or points, non-finite points.
   ``out_of_range``: depth (along the optical axis) outside ``[range_min, range_max]``
   (depth pixels only). ``outside_crop``: outside ``crop_min <= p <= crop_max``.
   ``on_robot``: signed distance to the posed robot ``<= robot_margin + robot_sigmas *
   depth_noise * z`` (``z`` the pixel depth, 0 for cloud points; numpy SDF of the
   primitives of ``jaxtrack.robot.robot_shapes``; see :func:`shapes_signed_distance_numpy`).
   ``outside_grid``: outside the voxel grid of ``Config`` (the fused step's grid is finite;
   the reference mirrors it so the two see the same points).
3. Voxel downsampling on the grid's lattice (voxel ``i = floor((p - grid_origin) / voxel)``);
   each occupied voxel is represented by its centre.
4. Single-linkage agglomerative clustering of the voxel centres with
   ``distance_threshold = LINKAGE_FACTOR * voxel_size``. Relation to the grid's
   26-connectivity: two distinct voxel centres are ``voxel * sqrt(k)`` apart with ``k`` a
   sum of three squared integers; they are 26-neighbours iff every index differs by at
   most 1, i.e. iff their distance is ``<= sqrt(3) * voxel``; every other pair is at least
   ``2 * voxel`` apart. scikit-learn merges two clusters when their single-linkage
   distance is strictly below the threshold, so any threshold in ``(sqrt(3), 2] * voxel``
   gives exactly the 26-connected components of the occupied voxels. We use 1.8 (margin
   on both sides for round-off), so the two clustering definitions coincide on every grid.
5. Per cluster: ``p`` = mean of its (original, not downsampled) points, ``n`` = number of
   points, ``V`` = ``n_voxels * voxel**3`` (``volume_mode="voxels"``) or the axis-aligned
   bounding-box volume of its points (``"bbox"``); clusters with ``n < min_cluster_points``
   are noise; the rest are sorted largest first (``n`` descending, ties: the cluster whose
   first point comes first in the input order, as the fused step's ``lax.top_k`` over
   component roots numbered by first point), the first ``max_clusters`` kept, the rest counted as dropped.
6. Algorithm 1 with the corrected distance ``d = ||p(r) + v(r) * T - p(c)||``, ``p(r)`` the
   track's last matched centroid, ``v(r)`` its Kalman velocity and ``T`` the time since that
   match (``p(r)`` alone while the track has no velocity); gate ``d < d_th1`` once the track has a velocity, ``d < d_th2`` before, and
   ``|V(c) - V(r)| < f_V * V(r)``, ``|n(c) - n(r)| < f_n * n(r)`` (``V(r)``, ``n(r)`` of the
   last matched cluster). ``paper``: each track takes the first admissible cluster in
   slot order, a cluster may serve several tracks. ``greedy``: one-to-one, admissible pairs
   taken by increasing distance (ties: lower track slot, then lower cluster slot).
7. Kalman filter per track (:class:`KalmanCV`), constant velocity, ``dt`` = this frame's
   stamp minus the previous frame's (0 on the first frame, clamped at 0), ``Q = diag(q_diag) * dt / dt_nominal``,
   ``R = diag(r_diag)``, ``P0 = diag(p0_pos * I3, p0_vel * I3)``, state born at
   ``[p(c); 0]``. All alive tracks are predicted, matched ones updated with ``p(c)``.
8. Life cycle (:meth:`ReferenceTracker._life_cycle`): matched -> ``hits += 1``,
   ``missed = 0``; unmatched -> ``missed += 1``; every alive track ``age += 1``; a track
   whose time since its last match exceeds ``max_coast`` s (``max_coast_tentative`` while
   ``hits < max(min_hits, 2)``: a track seen once is a blip until seen again) dies; ``has_velocity`` once ``hits >= 2`` (the second
   observation); status tentative while ``hits < min_hits``, then confirmed when matched
   this frame and coasting when not. Clusters no
   track matched are born, in cluster order (largest first), into the lowest free track
   slots with increasing ids (never reused); births beyond ``max_tracks`` are counted as
   ``tracks_dropped``.
"""

from __future__ import annotations

import dataclasses
from typing import Iterable, Optional

import numpy as np

from .cameras import deproject_numpy
from .types import (
    TRACK_COASTING,
    TRACK_CONFIRMED,
    TRACK_EMPTY,
    TRACK_TENTATIVE,
    Config,
    Frame,
    Params,
    Shapes,
    TrackTable,
)

__all__ = [
    "LINKAGE_FACTOR",
    "KalmanCV",
    "ReferenceTracker",
    "shapes_to_numpy",
    "shapes_signed_distance_numpy",
    "sdf_sphere",
    "sdf_capsule",
    "sdf_cylinder",
    "sdf_box",
    "sdf_halfspaces",
    "hull_exact_distance",
    "HULL_EXACT_BAND",
    "voxel_index",
    "voxel_downsample",
    "single_linkage_labels",
    "cluster_features",
    "algorithm1",
    "stack_track_tables",
]

#: single-linkage distance threshold in voxel sizes: in (sqrt(3), 2], see the module docstring.
LINKAGE_FACTOR = 1.8


# --------------------------------------------------------------------------------------
# Signed distances (numpy, float64), negative inside
# --------------------------------------------------------------------------------------


def sdf_sphere(points, center, radius):
    """(N,3) points, (S,3) centres, (S,) radii -> (N,S) signed distances."""
    p = np.asarray(points, np.float64)[:, None, :]
    return np.linalg.norm(p - np.asarray(center, np.float64)[None], axis=-1) - np.asarray(radius, np.float64)[None]


def _segment_distance(points, a, b):
    """(N,3), (S,3), (S,3) -> (N,S) distance from each point to each segment a-b."""
    p = np.asarray(points, np.float64)[:, None, :]
    a = np.asarray(a, np.float64)[None]
    b = np.asarray(b, np.float64)[None]
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-30)
    s = np.clip(np.sum((p - a) * ab, axis=-1) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)


def sdf_capsule(points, a, b, radius):
    """Capsules (segment a-b swept by a ball of ``radius``): (N,3) -> (N,Cp)."""
    return _segment_distance(points, a, b) - np.asarray(radius, np.float64)[None]


def sdf_cylinder(points, a, b, radius):
    """Finite cylinders with flat caps centred at ``a`` and ``b``: (N,3) -> (N,Cy).

    In the cylinder's frame, axial offset ``y`` from the mid point and radial distance
    ``rho``: with ``q = (rho - r, |y| - h)``, ``sdf = |max(q, 0)| + min(max(q), 0)``.
    """
    p = np.asarray(points, np.float64)[:, None, :]
    a = np.asarray(a, np.float64)[None]
    b = np.asarray(b, np.float64)[None]
    mid = 0.5 * (a + b)
    axis = b - a
    length = np.linalg.norm(axis, axis=-1)
    u = axis / np.maximum(length, 1e-30)[..., None]
    rel = p - mid
    y = np.sum(rel * u, axis=-1)
    rho = np.linalg.norm(rel - y[..., None] * u, axis=-1)
    q0 = rho - np.asarray(radius, np.float64)[None]
    q1 = np.abs(y) - 0.5 * length
    outside = np.hypot(np.maximum(q0, 0.0), np.maximum(q1, 0.0))
    return outside + np.minimum(np.maximum(q0, q1), 0.0)


def sdf_box(points, center, rotation, half):
    """Oriented boxes: ``rotation`` (B,3,3) columns are the box axes. (N,3) -> (N,B)."""
    p = np.asarray(points, np.float64)[:, None, :] - np.asarray(center, np.float64)[None]
    local = np.einsum("nbi,bij->nbj", p, np.asarray(rotation, np.float64))  # R^T (p - c)
    q = np.abs(local) - np.asarray(half, np.float64)[None]
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(np.max(q, axis=-1), 0.0)


def sdf_halfspaces(points, normal, offset):
    """Convex polytopes ``{x : n_f . x <= o_f for all f}``: (N,3) -> (N,Hn).

    ``max_f (n_f . x - o_f)`` with unit normals: exact inside and wherever the nearest
    feature outside is a face; a lower bound of the true distance near edges and vertices
    outside (removal with ``sdf <= margin`` is then slightly conservative). Padded faces
    (normal 0, offset 1e9) never win the max.
    """
    p = np.asarray(points, np.float64)
    plane = np.einsum("ni,hfi->nhf", p, np.asarray(normal, np.float64)) - np.asarray(offset, np.float64)[None]
    return np.max(plane, axis=-1)


#: outside a hull, points whose face-plane lower bound is within this band (m) get the
#: exact polytope distance (closest point on the hull's surface); further ones keep the bound.
HULL_EXACT_BAND = 0.1


def hull_exact_distance(points, normal, offset) -> np.ndarray:
    """Exact unsigned distance (N,) from points (N,3) to one convex polytope given by its
    face planes ``normal (F,3) . x <= offset (F,)`` (padded faces with normal 0 ignored):
    the vertices are recovered with ``scipy.spatial.HalfspaceIntersection`` (interior point:
    the Chebyshev centre by ``linprog``) and the distance is to the closest point on the
    hull's triangles (``trimesh.proximity.closest_point``). Meant for points outside."""
    import trimesh
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    n = np.asarray(normal, np.float64)
    o = np.asarray(offset, np.float64)
    real = np.linalg.norm(n, axis=1) > 0.5
    n, o = n[real], o[real]
    res = linprog(np.r_[np.zeros(3), -1.0], A_ub=np.c_[n, np.ones(len(n))], b_ub=o,
                  bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    verts = HalfspaceIntersection(np.c_[n, -o], res.x[:3]).intersections
    mesh = trimesh.Trimesh(verts, ConvexHull(verts).simplices, process=False)
    closest, _, _ = trimesh.proximity.closest_point(mesh, np.asarray(points, np.float64))
    return np.linalg.norm(np.asarray(points, np.float64) - closest, axis=1)


def shapes_to_numpy(shapes: Shapes) -> Shapes:
    """A copy of ``shapes`` with every field a float64/int numpy array."""
    out = {}
    for f in dataclasses.fields(shapes):
        v = np.asarray(getattr(shapes, f.name))
        out[f.name] = v.astype(np.int64) if f.name.endswith("_id") else v.astype(np.float64)
    return Shapes(**out)


def shapes_signed_distance_numpy(shapes: Shapes, points, exact_hulls: bool = True) -> np.ndarray:
    """(N,3) points -> (N,) minimum signed distance over all solids (+inf if none).

    Hulls: :func:`sdf_halfspaces` inside; outside, with ``exact_hulls``, the exact polytope
    distance (:func:`hull_exact_distance`) for points within :data:`HULL_EXACT_BAND` of the
    plane bound (as the robot model's own SDF, which keeps edges and vertices), the bound
    beyond."""
    s = shapes_to_numpy(shapes)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    parts = [np.full((pts.shape[0], 1), np.inf)]
    if len(s.sphere_radius):
        parts.append(sdf_sphere(pts, s.sphere_center, s.sphere_radius))
    if len(s.capsule_radius):
        parts.append(sdf_capsule(pts, s.capsule_a, s.capsule_b, s.capsule_radius))
    if len(s.cylinder_radius):
        parts.append(sdf_cylinder(pts, s.cylinder_a, s.cylinder_b, s.cylinder_radius))
    if len(s.box_half):
        parts.append(sdf_box(pts, s.box_center, s.box_rotation, s.box_half))
    if len(s.hull_id):
        hull = sdf_halfspaces(pts, s.hull_normal, s.hull_offset)
        if exact_hulls:
            for h in range(hull.shape[1]):
                near = (hull[:, h] > 0) & (hull[:, h] <= HULL_EXACT_BAND)
                if near.any():
                    hull[near, h] = hull_exact_distance(pts[near], s.hull_normal[h], s.hull_offset[h])
        parts.append(hull)
    return np.min(np.concatenate(parts, axis=1), axis=1)


# --------------------------------------------------------------------------------------
# Clustering
# --------------------------------------------------------------------------------------


def voxel_index(points, voxel_size: float, origin) -> np.ndarray:
    """(N,3) points -> (N,3) int64 voxel indices ``floor((p - origin) / voxel)``.

    Evaluated in float32 as ``(p - origin) * float32(1 / voxel)``, the fused step's grid
    arithmetic, so that points lying exactly on a voxel face (a regular lattice of
    synthetic points) fall into the same voxel in both implementations.
    """
    p = np.asarray(points, np.float32)
    f = np.floor((p - np.asarray(origin, np.float32)) * np.float32(1.0 / voxel_size))
    return np.where(np.isfinite(f), f, -1).astype(np.int64)


def voxel_downsample(points, voxel_size: float, origin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N,3) -> (voxel indices (V,3) int, voxel centres (V,3), point->voxel (N,)).

    Voxels are sorted by their (x, y, z) index (lexicographic), so the order is stable.
    """
    origin = np.asarray(origin, np.float64)
    idx = voxel_index(points, voxel_size, origin)
    if idx.shape[0] == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3)), np.zeros((0,), np.int64)
    vox, inverse = np.unique(idx, axis=0, return_inverse=True)
    centres = origin + (vox + 0.5) * voxel_size
    return vox, centres, inverse.reshape(-1)


def single_linkage_labels(centres, voxel_size: float) -> np.ndarray:
    """scikit-learn single-linkage agglomerative clustering of voxel centres (V,3) with
    ``distance_threshold = LINKAGE_FACTOR * voxel_size`` -> labels (V,) in 0..C-1."""
    from sklearn.cluster import AgglomerativeClustering

    v = len(centres)
    if v < 2:  # scikit-learn needs two samples
        return np.zeros((v,), np.int64)
    model = AgglomerativeClustering(
        n_clusters=None, linkage="single", distance_threshold=LINKAGE_FACTOR * float(voxel_size)
    )
    return model.fit_predict(np.asarray(centres, np.float64)).astype(np.int64)


def cluster_features(points, voxel_of_point, voxel_labels, voxel_size, volume_mode: str, min_points: int,
                     max_clusters: int, robot_distance=None) -> dict:
    """Clusters from labelled voxels -> dict of numpy arrays (largest first, at most K):
    ``centroids (C,3), n (C,), n_voxels (C,), V (C,), bbox_min, bbox_max (C,3),
    robot_distance (C,)`` (min of the per-point ``robot_distance`` (N,), inf if None),
    ``point_cluster (N,)`` (output slot or -1) and counts ``noise, clusters, clusters_dropped``."""
    pts = np.asarray(points, np.float64)
    rd = np.full(len(pts), np.inf) if robot_distance is None else np.asarray(robot_distance, np.float64)
    point_label = voxel_labels[voxel_of_point] if len(pts) else np.zeros((0,), np.int64)
    num = int(voxel_labels.max()) + 1 if len(voxel_labels) else 0
    # per-label reductions (bincount / ufunc.at), then one row per cluster
    n = np.bincount(point_label, minlength=num)
    nv = np.bincount(voxel_labels, minlength=num)
    sums = np.stack([np.bincount(point_label, pts[:, a], minlength=num) for a in range(3)], axis=1)
    lo = np.full((num, 3), np.inf)
    hi = np.full((num, 3), -np.inf)
    np.minimum.at(lo, point_label, pts)
    np.maximum.at(hi, point_label, pts)
    first = np.full(num, len(pts), np.int64)
    np.minimum.at(first, point_label, np.arange(len(pts)))
    rmin = np.full(num, np.inf)
    np.minimum.at(rmin, point_label, rd)
    if volume_mode == "voxels":
        vol = nv * voxel_size ** 3
    elif volume_mode == "bbox":
        vol = np.prod(hi - lo, axis=1)
    else:  # "moments": the uniform box with the cluster's covariance, sqrt(12)^3 sqrt(det C)
        vol = np.zeros(num)
        for c in range(num):
            sel = pts[point_label == c]
            cov = np.cov(sel.T, bias=True) if len(sel) > 1 else np.zeros((3, 3))
            vol[c] = np.sqrt(12.0) ** 3 * np.sqrt(max(np.linalg.det(cov), 0.0))
    rows = [dict(label=c, n=int(n[c]), n_voxels=int(nv[c]), centroid=sums[c] / n[c], V=float(vol[c]),
                 bbox_min=lo[c], bbox_max=hi[c], key=int(first[c]), robot_distance=float(rmin[c]))
            for c in range(num)]
    noise = sum(r["n"] for r in rows if r["n"] < min_points)
    rows = sorted((r for r in rows if r["n"] >= min_points), key=lambda r: (-r["n"], r["key"]))
    dropped = max(0, len(rows) - max_clusters)
    rows = rows[:max_clusters]
    slot_of_label = np.full((num + 1,), -1, np.int64)
    for k, r in enumerate(rows):
        slot_of_label[r["label"]] = k
    return dict(
        centroids=np.array([r["centroid"] for r in rows]).reshape(-1, 3),
        n=np.array([r["n"] for r in rows], np.int64),
        n_voxels=np.array([r["n_voxels"] for r in rows], np.int64),
        V=np.array([r["V"] for r in rows], np.float64),
        bbox_min=np.array([r["bbox_min"] for r in rows]).reshape(-1, 3),
        bbox_max=np.array([r["bbox_max"] for r in rows]).reshape(-1, 3),
        robot_distance=np.array([r["robot_distance"] for r in rows], np.float64),
        point_cluster=slot_of_label[point_label] if len(pts) else np.zeros((0,), np.int64),
        noise=int(noise), clusters=len(rows) + dropped, clusters_dropped=int(dropped),
    )


# --------------------------------------------------------------------------------------
# Kalman filter and Algorithm 1
# --------------------------------------------------------------------------------------


class KalmanCV:
    """One constant-velocity Kalman filter, state ``[p; v]`` (6,), measurement ``p`` (3,)."""

    def __init__(self, z, q_diag, r_diag, dt_nominal: float, p0_pos: float, p0_vel: float):
        self.x = np.concatenate([np.asarray(z, np.float64), np.zeros(3)])
        self.P = np.diag([p0_pos] * 3 + [p0_vel] * 3).astype(np.float64)
        self.q = np.asarray(q_diag, np.float64)
        self.R = np.diag(np.asarray(r_diag, np.float64))
        self.dt_nominal = float(dt_nominal)

    def predict(self, dt: float) -> None:
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        Q = np.diag(self.q) * (dt / self.dt_nominal)
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q

    def update(self, z) -> None:
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        S = H @ self.P @ H.T + self.R
        K = np.linalg.solve(S, H @ self.P).T  # P H^T S^-1 (S, P symmetric)
        self.x = self.x + K @ (np.asarray(z, np.float64) - H @ self.x)
        I_KH = np.eye(6) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ self.R @ K.T  # Joseph form


@dataclasses.dataclass
class _Track:
    id: int
    slot: int
    kf: KalmanCV
    z_last: np.ndarray
    last_match_stamp: float
    volume: float
    n_points: int
    age: int = 0
    hits: int = 1
    missed: int = 0
    cluster: int = -1


def algorithm1(tracks: list, has_velocity: list, clusters: dict, stamp: float, p: dict, mode: str) -> list:
    """The association of Algorithm 1, as loops. Returns the matched cluster slot (or -1)
    for each track in ``tracks`` (a list of objects with ``z_last``, ``kf.x``,
    ``last_match_stamp``, ``volume``, ``n_points``)."""
    K = len(clusters["n"])
    cand = []  # (distance, track index, cluster slot) of admissible pairs
    for i, tr in enumerate(tracks):
        T = stamp - tr.last_match_stamp
        pred = tr.z_last + tr.kf.x[3:] * T if has_velocity[i] else tr.z_last
        gate = p["d_th1"] if has_velocity[i] else p["d_th2"]
        for k in range(K):
            d = float(np.linalg.norm(pred - clusters["centroids"][k]))
            ok = (d < gate
                  and abs(clusters["V"][k] - tr.volume) < p["f_V"] * tr.volume
                  and abs(clusters["n"][k] - tr.n_points) < p["f_n"] * tr.n_points)
            if ok:
                cand.append((d, i, k))
    match = [-1] * len(tracks)
    if mode == "paper":
        for _d, i, k in cand:  # cand is in (track, cluster slot) order: first admissible wins
            if match[i] < 0:
                match[i] = k
    elif mode == "greedy":
        used = set()
        for _d, i, k in sorted(cand):
            if match[i] < 0 and k not in used:
                match[i] = k
                used.add(k)
    else:
        raise ValueError(f"assignment mode must be 'paper' or 'greedy', got {mode!r}")
    return match


def _params_numpy(params: Params) -> dict:
    return {name: np.asarray(v).astype(np.float64) for name, v in params.flat().items()}


class ReferenceTracker:
    """The paper's pipeline in numpy / scipy / scikit-learn (see the module docstring).

    Args:
      config: ``Config`` (grid, capacities, assignment and volume modes).
      params: ``Params`` (thresholds; converted to float64 numpy once).
      robot: a ``jaxtrack.robot.Robot`` or None (no robot removal).
      shapes_fn: optional ``joints (J,) -> Shapes`` replacing the robot's posed primitives
        (tests, or a scene with static obstacles); overrides ``robot``.
    """

    def __init__(self, config: Config, params: Params, robot=None, shapes_fn=None):
        self.config = config
        self.params = params
        self.p = _params_numpy(params)
        self.robot = robot
        self.shapes_fn = shapes_fn
        self._posed = None
        self.reset()

    def reset(self) -> None:
        self.tracks: list[_Track] = []
        self.next_id = 0
        self.last_stamp: Optional[float] = None
        self.frame_index = 0

    # ---------------------------------------------------------------- perception
    def robot_shapes(self, joints) -> Optional[Shapes]:
        """World-frame solids of the posed robot (numpy), or None without a robot."""
        if self.shapes_fn is not None:
            return shapes_to_numpy(self.shapes_fn(joints))
        if self.robot is None:
            return None
        if self._posed is None:  # FK + posing, jitted once (eager JAX dispatch would dominate)
            import jax

            from .robot import forward_kinematics, robot_shapes

            robot, scale = self.robot, np.float32(self.p["robot_scale"])
            self._posed = jax.jit(lambda q: robot_shapes(robot, forward_kinematics(robot, q), margin=0.0, scale=scale))
        return shapes_to_numpy(self._posed(np.asarray(joints, np.float32)))

    def filter_points(self, frame: Frame) -> tuple[np.ndarray, np.ndarray, dict]:
        """Frame -> (kept base-frame points (N',3) float64, their signed distance to the
        robot (N',) (inf without a robot), counts of every cut)."""
        p = self.p
        pts_list, ok_list, zr_list, zd_list = [], [], [], []
        if frame.depth is not None:
            depth = np.asarray(frame.depth, np.float64)
            cam_ok = np.ones(depth.shape[0], bool) if frame.camera_valid is None else np.asarray(frame.camera_valid, bool)
            for c in range(depth.shape[0]):
                pc = deproject_numpy(depth[c], np.asarray(frame.intrinsics)[c], np.asarray(frame.extrinsics)[c])
                z = depth[c].reshape(-1)
                pts_list.append(pc)
                ok_list.append(np.isfinite(pc).all(axis=1) & cam_ok[c])
                zr_list.append((z >= p["range_min"]) & (z <= p["range_max"]))
                zd_list.append(np.where(np.isfinite(z), z, 0.0))
        if frame.points is not None:
            pc = np.asarray(frame.points, np.float64).reshape(-1, 3)
            v = np.ones(len(pc), bool) if frame.valid is None else np.asarray(frame.valid, bool)
            pts_list.append(pc)
            ok_list.append(v & np.isfinite(pc).all(axis=1))
            zr_list.append(np.ones(len(pc), bool))
            zd_list.append(np.zeros(len(pc)))
        pts = np.concatenate(pts_list) if pts_list else np.zeros((0, 3))
        ok = np.concatenate(ok_list) if ok_list else np.zeros((0,), bool)
        in_range = np.concatenate(zr_list) if zr_list else np.zeros((0,), bool)
        counts = dict(points_in=int(len(pts)), invalid=int((~ok).sum()))
        keep = ok
        counts["out_of_range"] = int((keep & ~in_range).sum())
        keep = keep & in_range
        safe = np.where(keep[:, None], pts, 0.0)
        in_crop = np.all((safe >= p["crop_min"]) & (safe <= p["crop_max"]), axis=1)
        counts["outside_crop"] = int((keep & ~in_crop).sum())
        keep = keep & in_crop
        shapes = self.robot_shapes(frame.joints)
        sdf = np.full(len(pts), np.inf)
        if shapes is not None and keep.any():
            sdf[keep] = shapes_signed_distance_numpy(shapes, pts[keep])
        # the margin grows with the pixel's depth noise (pipeline.robot_margins)
        depth_z = np.concatenate(zd_list) if zd_list else np.zeros((0,))
        margin = p["robot_margin"] + p["robot_sigmas"] * p["depth_noise"] * depth_z
        on_robot = keep & (sdf <= margin)
        counts["on_robot"] = int(on_robot.sum())
        keep = keep & ~on_robot
        cfg = self.config
        origin = np.asarray(cfg.grid_origin, np.float64)
        idx = voxel_index(safe, cfg.voxel_size, origin)
        in_grid = np.all((idx >= 0) & (idx < np.asarray(cfg.grid_shape)), axis=1)
        counts["outside_grid"] = int((keep & ~in_grid).sum())
        keep = keep & in_grid
        return pts[keep], sdf[keep], counts

    def cluster(self, points, robot_distance=None) -> dict:
        """Kept points (N,3) -> cluster dict (see :func:`cluster_features`)."""
        cfg = self.config
        _, centres, inv = voxel_downsample(points, cfg.voxel_size, cfg.grid_origin)
        labels = single_linkage_labels(centres, cfg.voxel_size)
        return cluster_features(points, inv, labels, cfg.voxel_size, cfg.volume_mode,
                                int(self.p["min_cluster_points"]), cfg.max_clusters, robot_distance)

    # ---------------------------------------------------------------- tracking
    def _life_cycle(self, matches: list, clusters: dict, stamp: float) -> dict:
        p = self.p
        died = 0
        survivors = []
        for tr, k in zip(self.tracks, matches):
            tr.age += 1
            tr.cluster = k
            if k >= 0:
                tr.kf.update(clusters["centroids"][k])
                tr.z_last = clusters["centroids"][k].copy()
                tr.last_match_stamp = stamp
                tr.volume = float(clusters["V"][k])
                tr.n_points = int(clusters["n"][k])
                tr.hits += 1
                tr.missed = 0
            else:
                tr.missed += 1
            limit = p["max_coast"] if tr.hits >= max(int(p["min_hits"]), 2) else p["max_coast_tentative"]
            if np.float32(stamp) - np.float32(tr.last_match_stamp) > np.float32(limit):
                died += 1
            else:
                survivors.append(tr)
        self.tracks = survivors
        used = {k for k in matches if k >= 0}
        born = dropped = 0
        for k in range(len(clusters["n"])):
            if k in used:
                continue
            taken = {t.slot for t in self.tracks}
            free = [s for s in range(self.config.max_tracks) if s not in taken]
            if not free:
                dropped += 1
                continue
            kf = KalmanCV(clusters["centroids"][k], p["q_diag"], p["r_diag"], p["dt_nominal"], p["p0_pos"], p["p0_vel"])
            self.tracks.append(_Track(id=self.next_id, slot=free[0], kf=kf, z_last=clusters["centroids"][k].copy(),
                                      last_match_stamp=stamp, volume=float(clusters["V"][k]),
                                      n_points=int(clusters["n"][k]), cluster=k))
            self.next_id += 1
            born += 1
        self.tracks.sort(key=lambda t: t.slot)
        return dict(tracks_alive=len(self.tracks), tracks_born=born, tracks_died=died, tracks_dropped=dropped,
                    matched=int(sum(k >= 0 for k in matches)))

    def step(self, frame: Frame) -> dict:
        """One frame -> dict with ``tracks`` (ids, slots, positions, velocities,
        has_velocity, n, V, status, age, hits, missed, cluster), ``clusters`` (centroids, n,
        n_voxels, V, bbox_min, bbox_max), ``counts`` and ``stamp``. Track arrays are in slot
        order (one row per alive track)."""
        stamp = float(np.asarray(frame.stamp))
        points, sdf, counts = self.filter_points(frame)
        clusters = self.cluster(points, sdf)
        counts.update(clustered=int((clusters["point_cluster"] >= 0).sum()), noise=clusters["noise"],
                      voxels_dropped=0, clusters=clusters["clusters"], clusters_dropped=clusters["clusters_dropped"])
        has_vel = [t.hits >= 2 for t in self.tracks]
        matches = algorithm1(self.tracks, has_vel, clusters, stamp, self.p, self.config.assignment)
        dt = 0.0 if self.last_stamp is None else max(stamp - self.last_stamp, 0.0)
        for tr in self.tracks:
            tr.kf.predict(dt)
        counts.update(self._life_cycle(matches, clusters, stamp))
        self.last_stamp = stamp
        self.frame_index += 1
        min_hits = int(self.p["min_hits"])
        trs = self.tracks
        tracks = dict(
            ids=np.array([t.id for t in trs], np.int64),
            slots=np.array([t.slot for t in trs], np.int64),
            positions=np.array([t.kf.x[:3] for t in trs]).reshape(-1, 3),
            velocities=np.array([t.kf.x[3:] for t in trs]).reshape(-1, 3),
            position_std=np.array([np.sqrt(np.diag(t.kf.P)[:3]) for t in trs]).reshape(-1, 3),
            velocity_std=np.array([np.sqrt(np.diag(t.kf.P)[3:]) for t in trs]).reshape(-1, 3),
            has_velocity=np.array([t.hits >= 2 for t in trs], bool),
            n=np.array([t.n_points for t in trs], np.int64),
            V=np.array([t.volume for t in trs], np.float64),
            status=np.array([TRACK_TENTATIVE if t.hits < min_hits else TRACK_CONFIRMED if t.missed == 0
                             else TRACK_COASTING for t in trs], np.int64),
            age=np.array([t.age for t in trs], np.int64),
            hits=np.array([t.hits for t in trs], np.int64),
            missed=np.array([t.missed for t in trs], np.int64),
            time_since_update=np.array([stamp - t.last_match_stamp for t in trs], np.float64),
            cluster=np.array([t.cluster for t in trs], np.int64),
            robot_distance=np.array([clusters["robot_distance"][t.cluster] if t.cluster >= 0 else np.inf
                                     for t in trs], np.float64),
        )
        cl = {k: clusters[k] for k in ("centroids", "n", "n_voxels", "V", "bbox_min", "bbox_max", "robot_distance")}
        return dict(stamp=stamp, tracks=tracks, clusters=cl, counts=counts)

    def run(self, frames: Iterable[Frame]) -> list[dict]:
        """Step through ``frames`` (an iterable of Frame, or a ``Recording``) -> list of
        per-frame dicts (see :meth:`step`)."""
        if hasattr(frames, "frames") and callable(frames.frames):
            frames = frames.frames()
        return [self.step(f) for f in frames]

    def track_table(self, result: dict) -> TrackTable:
        """One step's result as a numpy ``TrackTable`` of ``config.max_tracks`` slots."""
        return stack_track_tables([result], self.config.max_tracks, squeeze=True)


def stack_track_tables(results: list, max_tracks: int, squeeze: bool = False) -> TrackTable:
    """Per-frame reference results -> numpy ``TrackTable`` with a leading T axis (T, M)
    laid out by slot, as the fused step reports it (``metrics.evaluate`` takes this)."""
    T, M = len(results), int(max_tracks)
    out = dict(
        id=np.full((T, M), -1, np.int32), status=np.full((T, M), TRACK_EMPTY, np.int32),
        position=np.zeros((T, M, 3), np.float32), velocity=np.zeros((T, M, 3), np.float32),
        velocity_valid=np.zeros((T, M), bool), position_std=np.zeros((T, M, 3), np.float32),
        velocity_std=np.zeros((T, M, 3), np.float32), n_points=np.zeros((T, M), np.int32),
        volume=np.zeros((T, M), np.float32), age=np.zeros((T, M), np.int32), hits=np.zeros((T, M), np.int32),
        missed=np.zeros((T, M), np.int32), time_since_update=np.zeros((T, M), np.float32),
        cluster=np.full((T, M), -1, np.int32), robot_distance=np.full((T, M), np.inf, np.float32),
    )
    src = dict(id="ids", status="status", position="positions", velocity="velocities",
               velocity_valid="has_velocity", position_std="position_std", velocity_std="velocity_std",
               n_points="n", volume="V", age="age", hits="hits", missed="missed",
               time_since_update="time_since_update", cluster="cluster",
               robot_distance="robot_distance")
    for t, r in enumerate(results):
        s = r["tracks"]["slots"]
        for dst, key in src.items():
            out[dst][t, s] = r["tracks"][key]
    if squeeze:
        out = {k: v[0] for k, v in out.items()}
    return TrackTable(**out)
