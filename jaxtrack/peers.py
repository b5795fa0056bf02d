"""What a user would run instead of jaxtrack: the peers ``jaxtrack bench`` times side by side.

Every peer gets exactly the input of the jaxtrack stage it is compared with:

* **Clustering peers** receive the points jaxtrack's clustering stage receives (the points
  the step keeps after the range and crop cuts and the robot self-filter; ``kept_points``)
  and return per-cluster point counts and centroids, largest first.

  - ``scipy_clusters``: the points binned on jaxtrack's voxel grid (``Config.grid_origin``,
    ``grid_shape``, ``voxel_size``; the same float32 voxel arithmetic), a dense boolean
    occupancy grid, ``scipy.ndimage.label`` with the 3x3x3 structure (26-connectivity),
    each point's label read back from its voxel, counts and centroids by ``np.bincount``.
  - ``cc3d_clusters``: the same with ``cc3d.connected_components(connectivity=26)``
    (package ``connected-components-3d``).
  - ``dbscan_clusters``: scikit-learn ``DBSCAN`` on the occupied voxels' centres with
    ``eps = 1.8 * voxel_size`` and ``min_samples = 1``: two voxel centres are 26-neighbours
    iff they are at most ``sqrt(3) * voxel`` apart, every other pair at least ``2 * voxel``,
    so this is the same 26-connected components (as ``jaxtrack.reference`` argues for
    single linkage).
  - ``open3d_clusters`` (only where ``open3d`` imports; not a dependency): Open3D's
    ``voxel_down_sample`` (its own voxel lattice, anchored at the cloud's minimum corner)
    and ``cluster_dbscan(eps = 1.8 * voxel_size, min_points = 1)``. Open3D keeps one mean
    point per voxel and no per-voxel count, so its counts and centroids are over voxels,
    not points: a timing peer, not compared for agreement.

  ``min_cluster_points`` is applied the same way everywhere: after labelling, a component
  with fewer points than it is noise (Open3D: fewer voxels). The grid peers (scipy, cc3d,
  DBSCAN on the voxel centres) find exactly jaxtrack's components on the same points, so
  their counts equal ``cluster_points``' and their centroids agree within float32 round-off
  (``tests/test_peers.py``). jaxtrack computes more per cluster (boxes, volume, per-camera
  counts, robot distance, the voxel table) and keeps the K largest; the peers compute
  counts and centroids only.

* **Pipeline peer** ``PlainTracker``: the baseline tracker a user would write with numpy and
  scipy. Perception is ``jaxtrack.reference``'s numpy front end (deprojection, cuts, the
  numpy signed distance to the posed robot), then ``scipy_clusters``; tracking is greedy
  nearest neighbour between the clusters and the tracks' constant-velocity predictions,
  inside a fixed gate, with an alpha-beta filter for position and velocity. (The other
  pipeline peer, ``jaxtrack.reference.ReferenceTracker``, is the paper's method in numpy
  and scikit-learn.)
"""

from __future__ import annotations

import time

import numpy as np

from .reference import LINKAGE_FACTOR, voxel_index
from .types import Config

__all__ = ["kept_points", "scipy_clusters", "cc3d_clusters", "dbscan_clusters", "open3d_clusters",
           "cluster_peers", "PlainTracker", "PLAIN_ALPHA", "PLAIN_BETA", "time_peers"]

#: alpha-beta filter gains of ``PlainTracker`` (position, velocity)
PLAIN_ALPHA, PLAIN_BETA = 0.5, 0.2


def kept_points(points, keep) -> np.ndarray:
    """Host (N', 3) float32 copy of the points the clustering stage receives."""
    return np.asarray(points, np.float32)[np.asarray(keep, bool)]


def _grid_cells(points: np.ndarray, config: Config):
    """Voxel indices (N',3) of the in-grid points and those points (jaxtrack's grid)."""
    idx = voxel_index(points, config.voxel_size, config.grid_origin)
    inside = np.all((idx >= 0) & (idx < np.asarray(config.grid_shape)), axis=1)
    return idx[inside], points[inside]


def _table(points: np.ndarray, label: np.ndarray, num: int, min_points: int) -> dict:
    """Per-label counts and centroids (labels 0..num-1; negative = none), components with
    at least ``min_points`` points, largest first -> ``{"n": (C,), "centroids": (C,3)}``."""
    ok = label >= 0
    lab, pts = label[ok], np.asarray(points, np.float64)[ok]
    n = np.bincount(lab, minlength=num)
    sums = np.stack([np.bincount(lab, pts[:, a], minlength=num) for a in range(3)], axis=1)
    big = np.flatnonzero(n >= min_points)
    order = big[np.argsort(-n[big], kind="stable")]
    return {"n": n[order], "centroids": sums[order] / n[order, None]}


def _occupancy(idx: np.ndarray, config: Config) -> np.ndarray:
    grid = np.zeros(tuple(int(s) for s in config.grid_shape), np.uint8)
    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = 1
    return grid


def scipy_clusters(points, config: Config, min_points: int) -> dict:
    """26-connected components with ``scipy.ndimage.label`` on jaxtrack's voxel grid."""
    from scipy import ndimage

    idx, pts = _grid_cells(points, config)
    lab, num = ndimage.label(_occupancy(idx, config), structure=np.ones((3, 3, 3), bool))
    return _table(pts, lab[idx[:, 0], idx[:, 1], idx[:, 2]].astype(np.int64) - 1, num, min_points)


def cc3d_clusters(points, config: Config, min_points: int) -> dict:
    """26-connected components with ``cc3d.connected_components`` on jaxtrack's voxel grid."""
    import cc3d

    idx, pts = _grid_cells(points, config)
    lab = cc3d.connected_components(_occupancy(idx, config), connectivity=26)
    return _table(pts, lab[idx[:, 0], idx[:, 1], idx[:, 2]].astype(np.int64) - 1, int(lab.max()), min_points)


def dbscan_clusters(points, config: Config, min_points: int) -> dict:
    """scikit-learn DBSCAN (``min_samples = 1``) on the occupied voxels' centres."""
    from sklearn.cluster import DBSCAN

    idx, pts = _grid_cells(points, config)
    if not len(idx):
        return _table(pts, np.zeros(0, np.int64), 0, min_points)
    vox, inv = np.unique(idx, axis=0, return_inverse=True)
    centres = np.asarray(config.grid_origin) + (vox + 0.5) * config.voxel_size
    lab = DBSCAN(eps=LINKAGE_FACTOR * config.voxel_size, min_samples=1).fit_predict(centres)
    return _table(pts, lab[inv.reshape(-1)], int(lab.max()) + 1, min_points)


def open3d_clusters(points, config: Config, min_points: int) -> dict:
    """Open3D voxel downsampling and DBSCAN (counts and centroids over voxels)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    down = pcd.voxel_down_sample(config.voxel_size)
    lab = np.asarray(down.cluster_dbscan(eps=LINKAGE_FACTOR * config.voxel_size, min_points=1))
    return _table(np.asarray(down.points), lab, int(lab.max()) + 1 if len(lab) else 0, min_points)


def _importable(module: str) -> str | None:
    """None when ``module`` imports, else the reason it does not."""
    import importlib

    try:
        importlib.import_module(module)
    except Exception as e:  # ImportError, or a broken binary wheel
        return f"{module} does not import here ({type(e).__name__}: {str(e)[:80]})"
    return None


def cluster_peers() -> dict:
    """``{name: (function, None) or (None, reason skipped)}`` of the clustering peers."""
    peers = {"scipy_ndimage_label": (scipy_clusters, None), "sklearn_dbscan": (dbscan_clusters, None)}
    why = _importable("cc3d")
    peers["cc3d"] = (None, why + " (pip install connected-components-3d)") if why else (cc3d_clusters, None)
    why = _importable("open3d")
    peers["open3d_dbscan"] = (None, why + " (optional: pip install open3d)") if why else (open3d_clusters, None)
    return peers


class PlainTracker:
    """The baseline a user would write in numpy / scipy (see the module docstring).

    Per frame: ``ReferenceTracker.filter_points`` (deprojection, cuts, numpy self-filter),
    ``scipy_clusters`` (26-connected voxel components, ``min_cluster_points``), then every
    track is predicted at constant velocity (``p + v * dt``); track-cluster pairs closer than
    ``gate`` (default ``params.association.d_th2``) are matched greedily by increasing
    distance, one to one; a matched track is corrected by the alpha-beta filter
    (``p = pred + alpha * r``, ``v = v + beta * r / dt``, ``r`` the residual), an unmatched
    one coasts and dies after ``params.life.max_coast`` seconds, an unmatched cluster starts
    a track at rest. ``step`` returns ``{"ids", "positions", "velocities"}`` of the tracks.
    """

    def __init__(self, config: Config, params, robot=None, gate: float | None = None,
                 alpha: float = PLAIN_ALPHA, beta: float = PLAIN_BETA):
        from .reference import ReferenceTracker

        self.front = ReferenceTracker(config, params, robot)
        self.config = config
        self.min_points = int(np.asarray(params.perception.min_cluster_points))
        self.gate = float(np.asarray(params.association.d_th2)) if gate is None else float(gate)
        self.max_coast = float(np.asarray(params.life.max_coast))
        self.alpha, self.beta = float(alpha), float(beta)
        self.reset()

    def reset(self) -> None:
        self.p = np.zeros((0, 3))
        self.v = np.zeros((0, 3))
        self.ids = np.zeros(0, np.int64)
        self.last = np.zeros(0)
        self.next_id, self.stamp = 0, None

    def step(self, frame) -> dict:
        stamp = float(np.asarray(frame.stamp))
        dt = 0.0 if self.stamp is None else max(stamp - self.stamp, 0.0)
        self.stamp = stamp
        points, _, _ = self.front.filter_points(frame)
        z = scipy_clusters(points, self.config, self.min_points)["centroids"]
        pred = self.p + self.v * dt
        d = np.linalg.norm(pred[:, None, :] - z[None, :, :], axis=-1)
        t_of, c_of = [], []
        used_t, used_c = np.zeros(len(pred), bool), np.zeros(len(z), bool)
        for flat in np.argsort(d, axis=None, kind="stable"):
            t, c = divmod(int(flat), len(z))
            if d[t, c] >= self.gate:
                break
            if not (used_t[t] or used_c[c]):
                used_t[t] = used_c[c] = True
                t_of.append(t)
                c_of.append(c)
        self.p = pred
        if t_of:
            r = z[c_of] - pred[t_of]
            self.p[t_of] = pred[t_of] + self.alpha * r
            if dt > 0:
                self.v[t_of] = self.v[t_of] + self.beta * r / dt
            self.last[t_of] = stamp
        alive = stamp - self.last <= self.max_coast
        new = z[~used_c]
        self.p = np.concatenate([self.p[alive], new])
        self.v = np.concatenate([self.v[alive], np.zeros_like(new)])
        self.ids = np.concatenate([self.ids[alive], self.next_id + np.arange(len(new))])
        self.last = np.concatenate([self.last[alive], np.full(len(new), stamp)])
        self.next_id += len(new)
        return {"ids": self.ids.copy(), "positions": self.p.copy(), "velocities": self.v.copy()}


# --------------------------------------------------------------------------------------
# Timing (``jaxtrack bench``)
# --------------------------------------------------------------------------------------


def _with_ratio(stats: dict, ours: dict) -> dict:
    return {**stats, "ratio": stats["median_ms"] / ours["median_ms"]}


def _fastest(table: dict) -> dict | None:
    timed = {k: v for k, v in table.items() if k != "jaxtrack" and "ratio" in v}
    if not timed:
        return None
    name = min(timed, key=lambda k: timed[k]["median_ms"])
    return {"peer": name, "ratio": timed[name]["ratio"]}


def time_peers(kept: list, config: Config, params, robot, rec, ours: dict, pipeline_frames: int,
               first: int = 5) -> dict:
    """The peers on one bench case, side by side with jaxtrack's figures from the same run.

    Args:
      kept: per frame, the (N', 3) points jaxtrack's clustering stage received
        (``kept_points``); the clustering peers run on every one of them.
      ours: jaxtrack's figures from the same run on the same recording: ``cluster`` (the
        clustering stage's statistics), ``step`` (the fused step's), ``reference`` (the
        reference pipeline's, ``jaxtrack.reference``; None when not run).
      pipeline_frames: frames of ``rec`` (from ``first``, inside the step's timed frames)
        that ``PlainTracker`` runs over, state carried.
    Returns ``{"frames", "input_points_median", "cluster": {name: stats + ratio | skipped},
    "pipeline": {...}, "fastest": {"cluster", "pipeline"}}``; ratio = peer median / jaxtrack
    median (above 1: jaxtrack is faster).
    """
    from .timing import stats_ms, time_calls

    cluster_stage, step, reference = ours["cluster"], ours["step"], ours.get("reference")
    min_points = int(np.asarray(params.perception.min_cluster_points))
    cluster = {"jaxtrack": dict(cluster_stage)}
    for name, (fn, why) in cluster_peers().items():
        if fn is None:
            cluster[name] = {"skipped": why}
            continue
        st = time_calls(fn, [(p, config, min_points) for p in kept], warmup=2)
        found = [len(fn(p, config, min_points)["n"]) for p in kept[:5]]
        cluster[name] = {**_with_ratio(st, cluster_stage), "clusters_median": float(np.median(found))}
    pipe = {"jaxtrack": dict(step)}
    if reference is not None:
        pipe["reference"] = _with_ratio(reference, step)
    plain = PlainTracker(config, params, robot)
    frames = [rec.frame(i % len(rec)) for i in range(first, first + pipeline_frames)]
    plain.step(frames[0])  # warm-up (the front end's posing is jitted once)
    ts = []
    for fr in frames[1:]:
        a = time.perf_counter()
        plain.step(fr)
        ts.append(time.perf_counter() - a)
    pipe["plain_numpy"] = _with_ratio(stats_ms(ts), step)
    return {"frames": {"cluster": len(kept), "pipeline": len(ts)},
            "input_points_median": float(np.median([len(p) for p in kept])),
            "cluster": cluster, "pipeline": pipe,
            "fastest": {"cluster": _fastest(cluster), "pipeline": _fastest(pipe)}}
