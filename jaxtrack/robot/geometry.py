"""Signed distance of solids: analytic primitives, convex polytopes, SDF grids.

Sign convention: positive outside, negative inside, zero on the surface (trimesh uses the
opposite sign in ``proximity.signed_distance``).

Layout ("transform the few, not the many"): the few shape parameters are
moved to the world frame once; points stay as three flat ``(N,)`` coordinate arrays and
every solid is plain elementwise arithmetic on them, unrolled in Python over the (static)
list of solids. Broadcast ``(N, K)`` layouts measured 20-50x slower on XLA:CPU.

Cheap combination: boxes and convex hulls contribute an *outside squared distance* and an
*inside (negative) distance*; the union of such solids has signed distance
``sqrt(min_k o2_k) + min_k in_k`` — one square root per point for all of them.

Convex polytopes (``hull``): inside, ``max_f (n_f . p - b_f)`` is exact. Outside it is only
a lower bound (it underestimates near edges and vertices), so the exact exterior distance
adds the supporting half-spaces of the edges and vertices, all expressed through the plane
values ``s_f``: for an edge between faces i, j with ``c = n_i . n_j`` the distance to its
line is ``sqrt((s_i^2 - 2 c s_i s_j + s_j^2) / (1 - c^2))``, valid where the point lies in
the edge's normal wedge (``s_i >= c s_j`` and ``s_j >= c s_i``); for a vertex whose normal
cone is split into simplicial cones (a, b, c) the distance is ``sqrt(lam . s)`` with
``lam = G^-1 s_abc >= 0``. The maximum of all these lower bounds is the exact distance
(the nearest feature's own half-space attains it).

Non-convex meshes: an SDF grid sampled at load time (exact point-triangle distance, sign
from the winding number), cached on disk, looked up with trilinear interpolation.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from ..types import Shapes

__all__ = [
    "HullData",
    "HullFeatures",
    "GridData",
    "hull_data",
    "build_sdf_grid",
    "cache_dir",
    "shapes_signed_distance",
    "sphere_sdf",
    "capsule_sdf",
    "cylinder_sdf",
    "box_terms",
    "hull_terms",
    "grid_sdf",
    "Accumulator",
]

#: Planes whose normals differ by less than this (1 - cos) are merged into one face.
COPLANAR_COS_TOL = 1e-9
#: Edges with a dihedral turning angle below this are skipped: in their (thin) wedge the
#: face planes alone are within d * (1 - cos(angle / 2)) < 1.2e-4 d of the true distance.
EDGE_MIN_ANGLE = np.deg2rad(2.5)
#: Hulls with more planes than this are too large to unroll; "auto" meshes use a grid.
MAX_HULL_PLANES = 64
#: Padded hull faces (Shapes convention).
PAD_OFFSET = 1e9


# --------------------------------------------------------------------------------------
# Elementwise kernels on flat coordinate arrays
# --------------------------------------------------------------------------------------


class Accumulator:
    """Running union of signed distances: ``o2``/``ins`` for square-root-free solids
    (boxes, hulls) and ``direct`` for the others. All arrays are ``(N,)``."""

    def __init__(self, n: int, dtype=jnp.float32):
        self.n = n
        self.dtype = dtype
        self.o2 = None
        self.ins = None
        self.direct = None

    # optimization_barrier: without it XLA:CPU fuses neighbouring solids into kernels that
    # recompute shared inputs (measured 3.5x slower on the RL-DP5 mesh model).
    def add_direct(self, d):
        d = lax.optimization_barrier(d)
        self.direct = d if self.direct is None else jnp.minimum(self.direct, d)

    def add_split(self, o2, ins):
        o2, ins = lax.optimization_barrier((o2, ins))
        self.o2 = o2 if self.o2 is None else jnp.minimum(self.o2, o2)
        self.ins = ins if self.ins is None else jnp.minimum(self.ins, ins)

    def result(self):
        """(N,) signed distance of the union; +inf when nothing was added."""
        out = None
        if self.o2 is not None:
            out = jnp.sqrt(self.o2) + self.ins
        if self.direct is not None:
            out = self.direct if out is None else jnp.minimum(out, self.direct)
        if out is None:
            out = jnp.full((self.n,), jnp.inf, self.dtype)
        return out


def sphere_sdf(x, y, z, center, radius):
    """Sphere: ``|p - c| - r``. center (3,), radius (); x, y, z (N,) -> (N,)."""
    dx, dy, dz = x - center[0], y - center[1], z - center[2]
    return jnp.sqrt(dx * dx + dy * dy + dz * dz) - radius


def capsule_sdf(x, y, z, a, b, radius):
    """Capsule around segment a-b (3,) with radius (): distance to segment minus r."""
    ab = b - a
    inv = 1.0 / jnp.maximum(jnp.dot(ab, ab), 1e-30)
    wx, wy, wz = x - a[0], y - a[1], z - a[2]
    t = jnp.clip((wx * ab[0] + wy * ab[1] + wz * ab[2]) * inv, 0.0, 1.0)
    rx, ry, rz = wx - t * ab[0], wy - t * ab[1], wz - t * ab[2]
    return jnp.sqrt(rx * rx + ry * ry + rz * rz) - radius


def cylinder_sdf(x, y, z, a, b, radius):
    """Solid cylinder between cap centres a, b (3,) with radius (): exact SDF (N,)."""
    ab = b - a
    h = jnp.sqrt(jnp.dot(ab, ab))
    u = ab / jnp.maximum(h, 1e-30)
    wx, wy, wz = x - a[0], y - a[1], z - a[2]
    t = wx * u[0] + wy * u[1] + wz * u[2]
    rx, ry, rz = wx - t * u[0], wy - t * u[1], wz - t * u[2]
    dr = jnp.sqrt(rx * rx + ry * ry + rz * rz) - radius
    dz = jnp.abs(t - 0.5 * h) - 0.5 * h
    outside = jnp.sqrt(jnp.square(jnp.maximum(dr, 0.0)) + jnp.square(jnp.maximum(dz, 0.0)))
    return outside + jnp.minimum(jnp.maximum(dr, dz), 0.0)


def box_terms(x, y, z, center, rotation, half):
    """Oriented box: (o2, ins) with sdf = sqrt(o2) + ins.

    center (3,), rotation (3,3) whose columns are the box axes in the world, half (3,).
    """
    qs = []
    for k in range(3):
        u = rotation[:, k]
        local = x * u[0] + y * u[1] + z * u[2] - jnp.dot(u, center)
        qs.append(jnp.abs(local) - half[k])
    o2 = sum(jnp.square(jnp.maximum(q, 0.0)) for q in qs)
    ins = jnp.minimum(jnp.maximum(jnp.maximum(qs[0], qs[1]), qs[2]), 0.0)
    return o2, ins


@jax.tree_util.register_dataclass
@dataclass(frozen=True, eq=False)
class HullFeatures:
    """A convex polytope's exterior features for :func:`hull_terms` (a pytree).

    ``edges`` static ((i, j), ...) face pairs with edge_c (E,) = n_i . n_j and edge_k (E,) =
    1 / (1 - c^2); ``cones`` static ((a, b, c), ...) with cone_ginv (K,3,3) = inverse Gram
    matrix of the three normals. ``edges`` and ``cones`` are pytree metadata (static under
    jit); the arrays are leaves."""

    edge_c: Optional[Array] = None
    edge_k: Optional[Array] = None
    cone_ginv: Optional[Array] = None
    edges: tuple = dataclasses.field(default=(), metadata=dict(static=True))
    cones: tuple = dataclasses.field(default=(), metadata=dict(static=True))


def hull_terms(x, y, z, normal, offset, nfaces: int, features: Optional[HullFeatures] = None):
    """Convex polytope ``{p : n_f . p <= b_f}``: (o2, ins) with sdf = sqrt(o2) + ins.

    normal (F,3), offset (F,) (only the first ``nfaces`` are used); ``features``: the edges
    and vertex cones (:class:`HullFeatures`) that make the exterior value exact. Without
    them (or with none listed) the exterior value is the max-plane lower bound.
    """
    s = [x * normal[f, 0] + y * normal[f, 1] + z * normal[f, 2] - offset[f] for f in range(nfaces)]
    lmax = s[0]
    for v in s[1:]:
        lmax = jnp.maximum(lmax, v)
    pos = jnp.maximum(lmax, 0.0)
    o2 = pos * pos
    if features is not None and (features.edges or features.cones):
        s = list(lax.optimization_barrier(tuple(s)))  # materialise once; edges/cones reuse them
        o2 = _cone_terms(s, features, _edge_terms(s, features, o2))
        o2 = jnp.where(lmax > 0.0, o2, 0.0)
    return o2, jnp.minimum(lmax, 0.0)


def _edge_terms(s, features: HullFeatures, o2):
    """``o2`` raised to the squared distance to each edge line whose normal wedge holds the
    point (plane values ``s``)."""
    sq = {}
    for e, (i, j) in enumerate(features.edges):
        c, k = features.edge_c[e], features.edge_k[e]
        si, sj = s[i], s[j]
        for f, v in ((i, si), (j, sj)):
            if f not in sq:
                sq[f] = v * v
        ok = (si - c * sj >= 0.0) & (sj - c * si >= 0.0)
        d2 = (sq[i] + sq[j] - 2.0 * c * si * sj) * k
        o2 = jnp.maximum(o2, jnp.where(ok, d2, 0.0))
    return o2


def _cone_terms(s, features: HullFeatures, o2):
    """``o2`` raised to the squared distance to each vertex whose simplicial normal cone
    holds the point (plane values ``s``)."""
    for m, (a, b, c) in enumerate(features.cones):
        g = features.cone_ginv[m]
        sa, sb, sc = s[a], s[b], s[c]
        la = g[0, 0] * sa + g[0, 1] * sb + g[0, 2] * sc
        lb = g[1, 0] * sa + g[1, 1] * sb + g[1, 2] * sc
        lc = g[2, 0] * sa + g[2, 1] * sb + g[2, 2] * sc
        ok = (la >= 0.0) & (lb >= 0.0) & (lc >= 0.0)
        d2 = la * sa + lb * sb + lc * sc
        o2 = jnp.maximum(o2, jnp.where(ok, d2, 0.0))
    return o2


def grid_sdf(lx, ly, lz, values, origin, cell):
    """Trilinear lookup of an SDF grid at grid-frame points.

    lx, ly, lz (N,) coordinates in the grid's frame (metres); values (nx,ny,nz) samples at
    ``origin + cell * (i, j, k)``; origin (3,); cell (). Points outside the grid are clamped
    to its boundary (callers mask them). Returns (N,).
    """
    nx, ny, nz = values.shape
    flat = values.reshape(-1)
    idx, frac = [], []
    for coord, o, n in ((lx, origin[0], nx), (ly, origin[1], ny), (lz, origin[2], nz)):
        g = (coord - o) / cell
        i = jnp.clip(jnp.floor(g), 0, n - 2)
        idx.append(i.astype(jnp.int32))
        frac.append(jnp.clip(g - i, 0.0, 1.0))
    base = (idx[0] * ny + idx[1]) * nz + idx[2]
    fx, fy, fz = frac
    out = 0.0
    for dx in (0, 1):
        wx = fx if dx else 1.0 - fx
        for dy in (0, 1):
            wy = fy if dy else 1.0 - fy
            for dz in (0, 1):
                wz = fz if dz else 1.0 - fz
                out = out + (wx * wy * wz) * flat[base + (dx * ny + dy) * nz + dz]
    return out


def shapes_signed_distance(shapes: Shapes, points: Float[Array, "N 3"]) -> Float[Array, "N"]:
    """Signed distance (N,) from points (N,3) to the union of world-frame ``Shapes``.

    Spheres, capsules, cylinders and boxes are exact. ``Shapes`` hulls carry only their
    half-spaces, so for them the value is exact inside and above the interior of each face
    and a lower bound (never an overestimate) near edges and vertices outside; the robot's
    own SDF (``robot_signed_distance``) keeps the edge/vertex data and is exact there.
    +inf where ``shapes`` is empty.
    """
    with jax.named_scope("shapes_sdf"):
        points = jnp.asarray(points)
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        acc = Accumulator(points.shape[0], points.dtype)
        for k in range(shapes.sphere_center.shape[0]):
            acc.add_direct(sphere_sdf(x, y, z, shapes.sphere_center[k], shapes.sphere_radius[k]))
        for k in range(shapes.capsule_a.shape[0]):
            acc.add_direct(capsule_sdf(x, y, z, shapes.capsule_a[k], shapes.capsule_b[k], shapes.capsule_radius[k]))
        for k in range(shapes.cylinder_a.shape[0]):
            acc.add_direct(cylinder_sdf(x, y, z, shapes.cylinder_a[k], shapes.cylinder_b[k], shapes.cylinder_radius[k]))
        for k in range(shapes.box_center.shape[0]):
            acc.add_split(*box_terms(x, y, z, shapes.box_center[k], shapes.box_rotation[k], shapes.box_half[k]))
        for k in range(shapes.hull_normal.shape[0]):
            acc.add_split(*hull_terms(x, y, z, shapes.hull_normal[k], shapes.hull_offset[k], shapes.hull_normal.shape[1]))
        return acc.result()


# --------------------------------------------------------------------------------------
# Host side: convex hull features
# --------------------------------------------------------------------------------------


@dataclass
class HullData:
    """A convex polytope's planes and exterior features (numpy, one frame).

    normal (F,3), offset (F,): ``n . p <= b`` inside; vertices (V,3);
    edges ((i, j), ...) with edge_c (E,), edge_k (E,); cones ((a, b, c), ...) with
    cone_ginv (K,3,3); center (3,), radius (): bounding sphere.
    """

    normal: np.ndarray
    offset: np.ndarray
    vertices: np.ndarray
    edges: tuple
    edge_c: np.ndarray
    edge_k: np.ndarray
    cones: tuple
    cone_ginv: np.ndarray
    center: np.ndarray
    radius: float

    @property
    def features(self) -> HullFeatures:
        """The exterior features as :func:`hull_terms` takes them."""
        return HullFeatures(self.edge_c, self.edge_k, self.cone_ginv, edges=self.edges, cones=self.cones)


def hull_data(points: np.ndarray) -> HullData:
    """Convex hull of points (P,3) (trimesh/qhull) with merged coplanar faces, its edges
    (adjacent face pairs) and the simplicial cones of each vertex's normal cone."""
    import trimesh

    pts = np.asarray(points, np.float64)
    hull = trimesh.Trimesh(pts, process=True).convex_hull
    verts = np.asarray(hull.vertices, np.float64)
    scale = float(np.max(np.ptp(verts, axis=0))) or 1.0
    tol = 1e-7 * max(scale, 1.0) + 1e-9
    tri_n = np.asarray(hull.face_normals, np.float64)
    tri_b = np.einsum("ij,ij->i", tri_n, verts[hull.faces[:, 0]])
    normals, offsets = [], []
    for n, b in zip(tri_n, tri_b):
        for n2, b2 in zip(normals, offsets):
            if 1.0 - float(n @ n2) < COPLANAR_COS_TOL and abs(b - b2) < tol:
                break
        else:
            normals.append(n)
            offsets.append(b)
    normal = np.asarray(normals)
    offset = np.asarray(offsets)
    incident = np.abs(verts @ normal.T - offset[None]) < 1e3 * tol  # (V, F)
    cos_min = np.cos(EDGE_MIN_ANGLE)
    edges, edge_c, edge_k = [], [], []
    nf = len(normal)
    for i in range(nf):
        for j in range(i + 1, nf):
            if np.count_nonzero(incident[:, i] & incident[:, j]) >= 2:
                c = float(normal[i] @ normal[j])
                if c < cos_min:
                    edges.append((i, j))
                    edge_c.append(c)
                    edge_k.append(1.0 / (1.0 - c * c))
    cones, ginv = [], []
    for v in range(len(verts)):
        faces = np.nonzero(incident[v])[0]
        if len(faces) < 3:
            continue
        mean = normal[faces].sum(0)
        mean /= np.linalg.norm(mean)
        e1 = np.cross(mean, [1.0, 0.0, 0.0] if abs(mean[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(mean, e1)
        ang = np.arctan2(normal[faces] @ e2, normal[faces] @ e1)
        ring = [int(f) for f in faces[np.argsort(ang)]]
        kept = []
        for f in ring:
            if not kept or normal[f] @ normal[kept[-1]] < cos_min:
                kept.append(f)
        if len(kept) > 1 and normal[kept[0]] @ normal[kept[-1]] >= cos_min:
            kept.pop()
        for m in range(1, len(kept) - 1):
            tri = (kept[0], kept[m], kept[m + 1])
            nm = normal[list(tri)]
            if abs(np.linalg.det(nm)) < 1e-6:
                continue
            cones.append(tri)
            ginv.append(np.linalg.inv(nm @ nm.T))
    lo, hi = verts.min(0), verts.max(0)
    center = 0.5 * (lo + hi)
    return HullData(
        normal=normal.astype(np.float32),
        offset=offset.astype(np.float32),
        vertices=verts.astype(np.float32),
        edges=tuple(edges),
        edge_c=np.asarray(edge_c, np.float32),
        edge_k=np.asarray(edge_k, np.float32),
        cones=tuple(cones),
        cone_ginv=np.asarray(ginv, np.float32).reshape(-1, 3, 3),
        center=center.astype(np.float32),
        radius=float(np.max(np.linalg.norm(verts - center, axis=1))),
    )


# --------------------------------------------------------------------------------------
# Host side: SDF grids for non-convex meshes
# --------------------------------------------------------------------------------------

#: Bump when the grid sampling changes (invalidates the disk cache).
GRID_VERSION = 1


@dataclass
class GridData:
    """SDF samples of a mesh in its own (link) frame: values (nx,ny,nz) at
    ``origin + cell * (i, j, k)``; bounds_min/max (3,): the mesh's bounding box."""

    values: np.ndarray
    origin: np.ndarray
    cell: float
    bounds_min: np.ndarray
    bounds_max: np.ndarray


def cache_dir() -> Path:
    """Disk cache of SDF grids: ``$JAXTRACK_CACHE`` or ``~/.cache/jaxtrack``."""
    env = os.environ.get("JAXTRACK_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxtrack"


@jax.jit
def _mesh_sdf_samples(points, tri):
    """Exact signed distance of points (P,3) to a closed triangle mesh tri (T,3,3):
    unsigned distance to the nearest triangle, sign from the generalized winding number
    (> 0.5 inside). Scans over triangles so memory stays O(P)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]

    def seg2(ax, ay, az, bx, by, bz):
        ex, ey, ez = bx - ax, by - ay, bz - az
        wx, wy, wz = x - ax, y - ay, z - az
        t = jnp.clip((wx * ex + wy * ey + wz * ez) / jnp.maximum(ex * ex + ey * ey + ez * ez, 1e-30), 0.0, 1.0)
        rx, ry, rz = wx - t * ex, wy - t * ey, wz - t * ez
        return rx * rx + ry * ry + rz * rz

    def body(carry, t):
        best, wind = carry
        a, b, c = t[0], t[1], t[2]
        n = jnp.cross(b - a, c - a)
        nn = jnp.maximum(jnp.dot(n, n), 1e-30)
        wx, wy, wz = x - a[0], y - a[1], z - a[2]
        sd = wx * n[0] + wy * n[1] + wz * n[2]
        # barycentric inside test of the projection via edge-normal signs
        inside = jnp.ones_like(x, bool)
        for p0, p1 in ((a, b), (b, c), (c, a)):
            en = jnp.cross(n, p1 - p0)
            inside &= ((x - p0[0]) * en[0] + (y - p0[1]) * en[1] + (z - p0[2]) * en[2]) >= 0.0
        d2 = jnp.where(inside, sd * sd / nn, jnp.minimum(jnp.minimum(
            seg2(*a, *b), seg2(*b, *c)), seg2(*c, *a)))
        best = jnp.minimum(best, d2)
        # solid angle (Van Oosterom & Strackee)
        A = (a[0] - x, a[1] - y, a[2] - z)
        B = (b[0] - x, b[1] - y, b[2] - z)
        C = (c[0] - x, c[1] - y, c[2] - z)
        la = jnp.sqrt(A[0] ** 2 + A[1] ** 2 + A[2] ** 2)
        lb = jnp.sqrt(B[0] ** 2 + B[1] ** 2 + B[2] ** 2)
        lc = jnp.sqrt(C[0] ** 2 + C[1] ** 2 + C[2] ** 2)
        dot = lambda u, v: u[0] * v[0] + u[1] * v[1] + u[2] * v[2]  # noqa: E731
        det = (A[0] * (B[1] * C[2] - B[2] * C[1]) - A[1] * (B[0] * C[2] - B[2] * C[0])
               + A[2] * (B[0] * C[1] - B[1] * C[0]))
        den = la * lb * lc + dot(A, B) * lc + dot(A, C) * lb + dot(B, C) * la
        wind = wind + 2.0 * jnp.arctan2(det, den)
        return (best, wind), None

    init = (jnp.full(x.shape, jnp.inf, points.dtype), jnp.zeros(x.shape, points.dtype))
    (best, wind), _ = lax.scan(body, init, tri)
    inside = wind / (4.0 * jnp.pi) > 0.5
    d = jnp.sqrt(best)
    return jnp.where(inside, -d, d)


def mesh_signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                         chunk: int = 65536) -> np.ndarray:
    """Exact signed distance (P,) of points (P,3) to a closed mesh (positive outside)."""
    tri = jnp.asarray(np.asarray(vertices, np.float32)[np.asarray(faces)])
    pts = np.asarray(points, np.float32)
    out = np.empty(len(pts), np.float32)
    for s in range(0, len(pts), chunk):
        part = pts[s:s + chunk]
        pad = chunk - len(part)
        res = _mesh_sdf_samples(jnp.asarray(np.pad(part, ((0, pad), (0, 0)))), tri)
        out[s:s + len(part)] = np.asarray(res)[: len(part)]
    return out


def build_sdf_grid(vertices: np.ndarray, faces: np.ndarray, cell: float = 0.005,
                   pad: float = 0.03, key: Optional[str] = None,
                   use_cache: bool = True) -> GridData:
    """Sample the SDF of a closed mesh (link frame) on a regular grid covering its bounds
    plus ``pad`` metres, cached on disk under ``cache_dir()/sdf`` by ``key`` (a hash of the
    mesh file and its placement; computed from the vertices when None)."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    lo, hi = vertices.min(0), vertices.max(0)
    h = hashlib.sha256()
    h.update(f"v{GRID_VERSION} cell={cell!r} pad={pad!r} ".encode())
    if key is None:
        h.update(np.ascontiguousarray(vertices.astype(np.float32)).tobytes())
        h.update(np.ascontiguousarray(faces.astype(np.int64)).tobytes())
    else:
        h.update(key.encode())
    path = cache_dir() / "sdf" / f"{h.hexdigest()[:32]}.npz"
    if use_cache and path.exists():
        try:
            with np.load(path) as z:
                return GridData(z["values"], z["origin"], float(z["cell"]), z["bounds_min"], z["bounds_max"])
        except Exception:  # corrupt cache entry: rebuild it
            pass
    origin = lo - pad
    shape = np.ceil((hi - lo + 2 * pad) / cell).astype(int) + 1
    axes = [origin[k] + cell * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = mesh_signed_distance(vertices, faces, grid).reshape(tuple(shape))
    data = GridData(values.astype(np.float32), origin.astype(np.float32), float(cell),
                    lo.astype(np.float32), hi.astype(np.float32))
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, values=data.values, origin=data.origin, cell=data.cell,
                                bounds_min=data.bounds_min, bounds_max=data.bounds_max)
            os.replace(tmp, path)
        except OSError:
            pass
    return data
