"""Ray-casting depth renderer for pinhole cameras over analytic solids and planes.

The scene is data: a :class:`Scene` holds a padded :class:`~jaxtrack.types.Shapes` (padding
entries have ``id = -1``) plus a fixed number of infinite planes, so one compiled renderer
draws every scenario and every frame whose capacities agree.

Conventions (as :mod:`jaxtrack.cameras`): optical frame x right, y down, z forward;
intrinsics ``[fx, fy, cx, cy]`` with pixel centres at integer coordinates; extrinsics are
camera-to-base 4x4 transforms. Each pixel's ray is ``o + t * d`` with ``d`` the world-frame
image of the camera-frame direction ``((u - cx)/fx, (v - cy)/fy, 1)``, so the ray parameter
``t`` *is* the depth (z along the optical axis).

Every solid is intersected analytically as an interval ``[t_in, t_out]`` of the ray inside
it (intersections of convex sets are intersections of intervals, unions are minima of entry
parameters). A camera inside a solid sees it at depth 0 (blocked, later cut by the range).

Id image: the ``*_id`` of the nearest solid or plane hit; ``NO_HIT = -1`` where the ray hits
nothing. Conventions used by the simulator: robot links ``0 .. 999``, objects
``OBJECT_ID_BASE + i``, planes ``PLANE_ID_BASE + j``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..cameras import pixel_rays
from ..types import Shapes, pytree_dataclass

__all__ = [
    "NO_HIT",
    "OBJECT_ID_BASE",
    "PLANE_ID_BASE",
    "FAR",
    "Scene",
    "intrinsics_from_fov",
    "ray_sphere",
    "ray_capsule",
    "ray_cylinder",
    "ray_box",
    "ray_hull",
    "ray_plane",
    "cast_rays",
    "bounding_spheres",
    "hull_bounding_sphere",
    "render_camera",
    "render",
    "pad_shapes",
    "concat_shapes",
    "shape_counts",
]

NO_HIT = -1
OBJECT_ID_BASE = 1000
PLANE_ID_BASE = 2000
FAR = 1.0e30  # "no intersection" ray parameter (finite, so that FAR * 0 is never NaN)
_EPS = 1.0e-12


@pytree_dataclass
class Scene:
    """What the renderer draws (world = robot base frame).

    Attributes:
      shapes: padded Shapes; entries with ``*_id < 0`` are padding and never hit.
      plane_normal (P,3), plane_offset (P,): the surface ``normal . x = offset`` (hit from
        either side); a zero normal is padding. plane_id (P,) int32 (< 0: padding).
      hull_center (Hn,3), hull_radius (Hn,): a bounding sphere of each hull (a half-space
        hull has no cheap bound; see :func:`hull_bounding_sphere`), used only to skip hulls a
        camera cannot see. A radius of ``FAR`` never skips.
    """

    shapes: Shapes
    plane_normal: Float[Array, "P 3"]
    plane_offset: Float[Array, "P"]
    plane_id: Int[Array, "P"]
    hull_center: Float[Array, "Hn 3"]
    hull_radius: Float[Array, "Hn"]

    @staticmethod
    def make(shapes: Shapes, plane_normal=None, plane_offset=None, plane_id=None, hull_center=None, hull_radius=None):
        """Scene with defaults: no planes; hull bounds that never skip."""
        nh = np.shape(shapes.hull_id)[0]
        pn = np.zeros((0, 3), np.float32) if plane_normal is None else plane_normal
        po = np.zeros((0,), np.float32) if plane_offset is None else plane_offset
        pid = (PLANE_ID_BASE + np.arange(np.shape(po)[0], dtype=np.int32)) if plane_id is None else plane_id
        hc = np.zeros((nh, 3), np.float32) if hull_center is None else hull_center
        hr = np.full((nh,), FAR, np.float32) if hull_radius is None else hull_radius
        return Scene(shapes, pn, po, pid, hc, hr)


def intrinsics_from_fov(width: int, height: int, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    """Pinhole ``[fx, fy, cx, cy]`` of a ``width x height`` image whose outer pixel edges
    span ``hfov_deg x vfov_deg`` (pixel centres at integers, so cx = (W - 1) / 2)."""
    fx = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2.0)
    fy = 0.5 * height / np.tan(np.deg2rad(vfov_deg) / 2.0)
    return np.array([fx, fy, (width - 1) / 2.0, (height - 1) / 2.0], np.float32)


# --------------------------------------------------------------------------------------
# Intervals of rays inside ONE convex solid. o: (3,) shared origin; d: (3,N) directions
# (structure of arrays: rays on the minor axis so XLA vectorizes over them); dd = |d|^2 (N,).
# Quantities that depend only on o and the solid are scalars, computed once per solid.
# --------------------------------------------------------------------------------------


def _interval_t(t_in, t_out):
    """First visible parameter of an interval: entry if ahead, 0 if the origin is inside,
    FAR if the interval is empty or behind."""
    hit = (t_in <= t_out) & (t_out > 0.0)
    return jnp.where(hit, jnp.maximum(t_in, 0.0), FAR)


def _dot(d, v):
    """(3,N) directions . (3,) vector -> (N,) as plain elementwise arithmetic."""
    return d[0] * v[0] + d[1] * v[1] + d[2] * v[2]


def _sphere_interval(o, d, dd, center, radius):
    oc = o - center
    b = _dot(d, oc)
    c = jnp.dot(oc, oc) - radius * radius
    disc = b * b - dd * c
    ok = disc >= 0.0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    return jnp.where(ok, (-b - sq) / dd, FAR), jnp.where(ok, (-b + sq) / dd, -FAR)


def _slab(o_s, d_s, lo, hi):
    """Interval where ``lo <= o_s + t d_s <= hi`` (o_s, lo, hi scalars; d_s (N,))."""
    par = jnp.abs(d_s) < _EPS
    inv = 1.0 / jnp.where(par, 1.0, d_s)
    t1 = (lo - o_s) * inv
    t2 = (hi - o_s) * inv
    inside = (o_s >= lo) & (o_s <= hi)
    t_in = jnp.where(par, jnp.where(inside, -FAR, FAR), jnp.minimum(t1, t2))
    t_out = jnp.where(par, jnp.where(inside, FAR, -FAR), jnp.maximum(t1, t2))
    return t_in, t_out


def _cylinder_interval(o, d, dd, a, b, radius):
    """Solid cylinder with flat caps at ``a`` and ``b``: the infinite cylinder's interval
    intersected with the axial slab."""
    axis = b - a
    h = jnp.linalg.norm(axis)
    u = axis / jnp.maximum(h, _EPS)
    oa = o - a
    ou = jnp.dot(oa, u)
    du = _dot(d, u)
    qa = dd - du * du
    qb = _dot(d, oa) - du * ou
    qc = jnp.dot(oa, oa) - ou * ou - radius * radius
    par = qa < 1e-9 * dd
    disc = qb * qb - qa * qc
    ok = disc >= 0.0
    sq = jnp.sqrt(jnp.where(ok, disc, 0.0))
    qa_s = jnp.where(par, 1.0, qa)
    c_in = jnp.where(par, jnp.where(qc <= 0.0, -FAR, FAR), jnp.where(ok, (-qb - sq) / qa_s, FAR))
    c_out = jnp.where(par, jnp.where(qc <= 0.0, FAR, -FAR), jnp.where(ok, (-qb + sq) / qa_s, -FAR))
    s_in, s_out = _slab(ou, du, 0.0, h)
    return jnp.maximum(c_in, s_in), jnp.minimum(c_out, s_out)


def _box_interval(o, d, center, rotation, half):
    ob = rotation.T @ (o - center)  # origin in the box frame
    t_in, t_out = -FAR, FAR
    for k in range(3):
        a_in, a_out = _slab(ob[k], _dot(d, rotation[:, k]), -half[k], half[k])
        t_in, t_out = jnp.maximum(t_in, a_in), jnp.minimum(t_out, a_out)
    return t_in, t_out


def _hull_interval(o, d, normal, offset, nfaces=None):
    """Slab method over the faces (a fori_loop over the first ``nfaces`` faces, all F when
    None; rays vectorized)."""
    num = offset - normal @ o  # (F,)

    def face(f, carry):
        t_in, t_out = carry
        den = _dot(d, normal[f])
        nf = num[f]
        par = jnp.abs(den) < _EPS
        tf = nf / jnp.where(par, 1.0, den)
        t_in = jnp.where(den < -_EPS, jnp.maximum(t_in, tf), t_in)
        t_out = jnp.where(den > _EPS, jnp.minimum(t_out, tf), jnp.where(par & (nf < 0.0), -FAR, t_out))
        return t_in, t_out

    n = d.shape[1]
    init = (jnp.full((n,), -FAR, d.dtype), jnp.full((n,), FAR, d.dtype))
    faces = normal.shape[0]
    if faces == 0:
        return init
    if nfaces is not None:
        return jax.lax.fori_loop(0, nfaces, face, init)
    return jax.lax.fori_loop(0, faces, face, init, unroll=min(4, faces))


def _dd(d):
    return d[0] * d[0] + d[1] * d[1] + d[2] * d[2]


def ray_sphere(o, d, center, radius):
    """First-hit ray parameter of one sphere: (N,) for o (3,), d (3,N); FAR for a miss,
    0 when the origin is inside."""
    return _interval_t(*_sphere_interval(o, d, _dd(d), center, radius))


def ray_cylinder(o, d, a, b, radius):
    """One solid cylinder with flat caps (cap centres a, b): (N,)."""
    return _interval_t(*_cylinder_interval(o, d, _dd(d), a, b, radius))


def ray_capsule(o, d, a, b, radius):
    """One capsule = capped cylinder U sphere(a) U sphere(b): (N,)."""
    dd = _dd(d)
    t = _interval_t(*_cylinder_interval(o, d, dd, a, b, radius))
    t = jnp.minimum(t, _interval_t(*_sphere_interval(o, d, dd, a, radius)))
    return jnp.minimum(t, _interval_t(*_sphere_interval(o, d, dd, b, radius)))


def ray_box(o, d, center, rotation, half):
    """One oriented box (rotation columns = box axes, half extents (3,)): (N,)."""
    return _interval_t(*_box_interval(o, d, center, rotation, half))


def ray_hull(o, d, normal, offset):
    """One convex hull ``normal . x <= offset`` (normal (F,3), offset (F,); padded faces:
    normal 0, offset > 0): (N,)."""
    return _interval_t(*_hull_interval(o, d, normal, offset))


def ray_plane(o, d, normal, offset):
    """One plane as a surface ``normal . x = offset``, hit from either side ahead: (N,)."""
    den = _dot(d, normal)
    num = offset - jnp.dot(normal, o)
    par = jnp.abs(den) < _EPS
    t = num / jnp.where(par, 1.0, den)
    return jnp.where(par | (t <= 0.0), FAR, t)


def _kinds(scene: Scene):
    """(intersection function, id array, parameter arrays) per kind, planes last."""
    s = scene.shapes
    return [
        (ray_sphere, s.sphere_id, (s.sphere_center, s.sphere_radius)),
        (ray_capsule, s.capsule_id, (s.capsule_a, s.capsule_b, s.capsule_radius)),
        (ray_cylinder, s.cylinder_id, (s.cylinder_a, s.cylinder_b, s.cylinder_radius)),
        (ray_box, s.box_id, (s.box_center, s.box_rotation, s.box_half)),
        (ray_hull, s.hull_id, (s.hull_normal, s.hull_offset)),
        (ray_plane, scene.plane_id, (scene.plane_normal, scene.plane_offset)),
    ]


def _scan_nearest(fn, ids, params, o, d, carry):
    """Running nearest hit over the entries of one kind (lax.scan over entries: one fused
    elementwise pass over the rays per entry, memory O(N))."""
    if ids.shape[0] == 0:
        return carry

    def body(c, x):
        best, bid = c
        sid, *p = x
        t = jnp.where(sid >= 0, fn(o, d, *p), FAR)
        closer = t < best
        return (jnp.where(closer, t, best), jnp.where(closer, sid.astype(jnp.int32), bid)), None

    return jax.lax.scan(body, carry, (ids, *params), unroll=min(2, ids.shape[0]))[0]


def cast_rays(scene: Scene, origin: Float[Array, "3"], dirs: Float[Array, "3 N"], planes: bool = True,
              solids: bool = True):
    """Nearest hit along each ray ``origin + t * dirs[:, n]``.

    Returns ``t (N,)`` (FAR where nothing is hit) and ``ids (N,)`` int32 (NO_HIT = -1).
    ``planes`` / ``solids`` (static) restrict the cast to the planes or to the solids.
    """
    n = dirs.shape[1]
    carry = (jnp.full((n,), FAR, dirs.dtype), jnp.full((n,), NO_HIT, jnp.int32))
    kinds = _kinds(scene)
    with jax.named_scope("cast_rays"):
        for fn, ids, params in (kinds[:-1] if solids else []) + (kinds[-1:] if planes else []):
            carry = _scan_nearest(fn, ids, params, origin, dirs, carry)
    return carry


# --------------------------------------------------------------------------------------
# Culling: a camera casts a solid only when the solid's bounding sphere meets the camera's
# view cone (apex at the camera, axis = optical axis, half-angle = the corner pixel's).
# Cameras run in a lax.scan (not vmap) so that the per-solid lax.cond really skips work.
# --------------------------------------------------------------------------------------


def hull_bounding_sphere(normal: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, float]:
    """Host-side bounding sphere (centre (3,), radius) of the hull ``normal . x <= offset``
    (padded faces with a zero normal are ignored): its vertices from the half-space
    intersection around the Chebyshev centre, then centre = mid of their bounding box."""
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    normal, offset = np.asarray(normal, np.float64), np.asarray(offset, np.float64)
    real = np.any(normal != 0, axis=1)
    a, b = normal[real], offset[real]
    nrm = np.linalg.norm(a, axis=1)
    res = linprog(np.r_[np.zeros(3), -1.0], A_ub=np.c_[a, nrm], b_ub=b, bounds=[(None, None)] * 3 + [(0, None)])
    if not res.success or res.x[3] <= 0:
        raise ValueError("hull has no interior (empty or degenerate half-space set)")
    verts = HalfspaceIntersection(np.c_[a, -b], res.x[:3]).intersections
    center = 0.5 * (verts.min(0) + verts.max(0))
    return center, float(np.max(np.linalg.norm(verts - center, axis=1)))


def bounding_spheres(scene: Scene):
    """Bounding sphere of every solid in kind order (sphere, capsule, cylinder, box, hull):
    centers (S_all,3), radii (S_all,)."""
    s = scene.shapes
    ca = 0.5 * jnp.linalg.norm(s.capsule_b - s.capsule_a, axis=-1)
    cy = 0.5 * jnp.linalg.norm(s.cylinder_b - s.cylinder_a, axis=-1)
    centers = [s.sphere_center, 0.5 * (s.capsule_a + s.capsule_b), 0.5 * (s.cylinder_a + s.cylinder_b), s.box_center,
               scene.hull_center]
    radii = [s.sphere_radius, ca + s.capsule_radius, jnp.sqrt(cy * cy + s.cylinder_radius**2),
             jnp.linalg.norm(s.box_half, axis=-1), scene.hull_radius]
    return (jnp.concatenate([jnp.asarray(c, jnp.float32).reshape(-1, 3) for c in centers]),
            jnp.concatenate([jnp.asarray(r, jnp.float32).reshape(-1) for r in radii]))


def _view_cone(intrinsics, extrinsics, height, width):
    """Unit optical axis (3,) and cos of the half-angle to the farthest image corner."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    us = jnp.array([-0.5, width - 0.5])
    vs = jnp.array([-0.5, height - 0.5])
    x = (us[:, None] - cx) / fx
    y = (vs[None, :] - cy) / fy
    cos_half = jnp.min(1.0 / jnp.sqrt(1.0 + x * x + y * y))
    return extrinsics[:3, 2], cos_half


def _sees(origin, axis, cos_half, center, radius):
    """Does the sphere (center, radius) meet the cone? (scalar bool, conservative)."""
    v = center - origin
    dist = jnp.linalg.norm(v)
    sin_b = jnp.clip(radius / jnp.maximum(dist, _EPS), 0.0, 1.0)
    cos_b = jnp.sqrt(1.0 - sin_b * sin_b)
    sin_h = jnp.sqrt(jnp.maximum(1.0 - cos_half * cos_half, 0.0))
    cos_g = jnp.dot(axis, v) / jnp.maximum(dist, _EPS)
    # angle(axis, v) <= half-angle + angular radius  <=>  cos(gamma) >= cos(alpha + beta)
    cos_ab = jnp.where(sin_b * cos_half + cos_b * sin_h >= 1.0, -1.0, cos_half * cos_b - sin_h * sin_b)
    return (dist <= radius) | (cos_g >= cos_ab - 1e-6)


def _hull_faces(normal):
    """Number of faces up to the last real (non-zero) one: (Hn,) int32."""
    real = jnp.any(normal != 0, axis=-1)
    return jnp.max(jnp.where(real, jnp.arange(normal.shape[-2])[None, :] + 1, 0), axis=-1).astype(jnp.int32)


def _ray_hull_n(o, d, normal, offset, nfaces):
    """ray_hull over the first ``nfaces`` (traced) faces only (a while loop)."""
    return _interval_t(*_hull_interval(o, d, normal, offset, nfaces))


def _cast_culled(scene: Scene, origin, dirs, axis, cos_half):
    """cast_rays with every solid behind a ``lax.cond`` on "this camera can see it"; hulls
    loop over their real faces only. Planes are always cast."""
    s = scene.shapes
    n = dirs.shape[1]
    centers, radii = bounding_spheres(scene)
    kinds = [
        (ray_sphere, s.sphere_id, (s.sphere_center, s.sphere_radius)),
        (ray_capsule, s.capsule_id, (s.capsule_a, s.capsule_b, s.capsule_radius)),
        (ray_cylinder, s.cylinder_id, (s.cylinder_a, s.cylinder_b, s.cylinder_radius)),
        (ray_box, s.box_id, (s.box_center, s.box_rotation, s.box_half)),
        (_ray_hull_n, s.hull_id, (s.hull_normal, s.hull_offset, _hull_faces(s.hull_normal))),
    ]
    carry = (jnp.full((n,), FAR, dirs.dtype), jnp.full((n,), NO_HIT, jnp.int32))
    first = 0
    for fn, ids, params in kinds:
        k = ids.shape[0]
        if k:
            seen = (ids >= 0) & jax.vmap(_sees, in_axes=(None, None, None, 0, 0))(
                origin, axis, cos_half, centers[first:first + k], radii[first:first + k])

            def body(c, x, fn=fn):
                best, bid = c
                sid, vis, *p = x
                t = jax.lax.cond(vis, lambda: fn(origin, dirs, *p), lambda: jnp.full((n,), FAR, dirs.dtype))
                closer = t < best
                return (jnp.where(closer, t, best), jnp.where(closer, sid.astype(jnp.int32), bid)), None

            carry = jax.lax.scan(body, carry, (ids, seen, *params))[0]
        first += k
    return _scan_nearest(ray_plane, scene.plane_id, (scene.plane_normal, scene.plane_offset), origin, dirs, carry)


def render(scene: Scene, intrinsics: Float[Array, "C 4"], extrinsics: Float[Array, "C 4 4"],
           height: int, width: int):
    """Noise-free depth (C,H,W) float32 (z along the optical axis, 0 = no return) and
    ids (C,H,W) int32 (NO_HIT where nothing is hit) of every camera. ``height`` and
    ``width`` are static (``jax.jit(render, static_argnums=(3, 4))``).

    Cameras run in a ``lax.scan``; inside, each solid is cast only when its bounding sphere
    meets the camera's view cone (``lax.cond``), so padding slots and solids out of view
    cost nothing; the image equals :func:`render_camera`'s (every ray, every solid).
    """

    def one(_, cam):
        k, e = cam
        rays = pixel_rays(k, height, width).reshape(-1, 3)
        dirs = e[:3, :3] @ rays.T
        axis, cos_half = _view_cone(k, e, height, width)
        t, ids = _cast_culled(scene, e[:3, 3], dirs, axis, cos_half)
        depth = jnp.where(t < FAR, t, 0.0).astype(jnp.float32)
        return None, (depth.reshape(height, width), ids.reshape(height, width))

    with jax.named_scope("render"):
        return jax.lax.scan(one, None, (intrinsics, extrinsics))[1]


def render_camera(scene: Scene, intrinsics: Float[Array, "4"], extrinsics: Float[Array, "4 4"],
                  height: int, width: int):
    """One camera, every ray cast (no culling; the reference path): depth (H,W), ids (H,W)."""
    rays = pixel_rays(intrinsics, height, width).reshape(-1, 3)
    dirs = extrinsics[:3, :3] @ rays.T  # (3,N) world directions with camera-frame z = 1
    t, ids = cast_rays(scene, extrinsics[:3, 3], dirs)
    depth = jnp.where(t < FAR, t, 0.0).astype(jnp.float32)
    return depth.reshape(height, width), ids.reshape(height, width)


# --------------------------------------------------------------------------------------
# Shapes helpers (host or traced): concatenate, pad to a fixed capacity
# --------------------------------------------------------------------------------------

_KINDS = {
    "sphere": ("sphere_center", "sphere_radius", "sphere_id"),
    "capsule": ("capsule_a", "capsule_b", "capsule_radius", "capsule_id"),
    "cylinder": ("cylinder_a", "cylinder_b", "cylinder_radius", "cylinder_id"),
    "box": ("box_center", "box_rotation", "box_half", "box_id"),
    "hull": ("hull_normal", "hull_offset", "hull_id"),
}


def shape_counts(shapes: Shapes) -> dict:
    """Entries per kind (including padding): {"sphere": S, ..., "hull": Hn, "faces": F}.
    Works on a batched Shapes too (leading axes ignored)."""
    out = {k: int(np.shape(getattr(shapes, f[-1]))[-1]) for k, f in _KINDS.items()}
    out["faces"] = int(np.shape(shapes.hull_offset)[-1])
    return out


def _pad_faces(shapes: Shapes, faces: int, xp):
    f = shapes.hull_offset.shape[-1]
    if f == faces:
        return shapes.hull_normal, shapes.hull_offset
    if f > faces:
        raise ValueError(f"hull has {f} faces, more than the capacity {faces}")
    lead = shapes.hull_offset.shape[:-1]
    n = xp.concatenate([shapes.hull_normal, xp.zeros(lead + (faces - f, 3), shapes.hull_normal.dtype)], axis=-2)
    o = xp.concatenate([shapes.hull_offset, xp.full(lead + (faces - f,), 1e9, shapes.hull_offset.dtype)], axis=-1)
    return n, o


def concat_shapes(*parts: Shapes, faces: int | None = None, axis: int = 0) -> Shapes:
    """Concatenate Shapes per kind along the entity axis (``axis``: 0 for unbatched, 1 for a
    leading time axis). Hull faces are padded to ``faces`` (default: the largest)."""
    xp = jnp if any(isinstance(x, jax.Array) for p in parts for x in jax.tree_util.tree_leaves(p)) else np
    faces = max(int(p.hull_offset.shape[-1]) for p in parts) if faces is None else faces
    padded = []
    for p in parts:
        n, o = _pad_faces(p, faces, xp)
        padded.append(dict(vars(p), hull_normal=n, hull_offset=o))
    kw = {}
    for fields in _KINDS.values():
        for f in fields:
            kw[f] = xp.concatenate([pp[f] for pp in padded], axis=axis)
    return Shapes(**kw)


def pad_shapes(shapes: Shapes, capacity: dict, axis: int = 0) -> Shapes:
    """Pad each kind to ``capacity[kind]`` entries (id -1) and hull faces to
    ``capacity["faces"]``; raises naming the kind when it holds more than its capacity."""
    xp = jnp if any(isinstance(x, jax.Array) for x in jax.tree_util.tree_leaves(shapes)) else np
    have = shape_counts(shapes)
    n, o = _pad_faces(shapes, int(capacity.get("faces", have["faces"])), xp)
    src = dict(vars(shapes), hull_normal=n, hull_offset=o)
    kw = {}
    for kind, fields in _KINDS.items():
        cap = int(capacity.get(kind, have[kind]))
        extra = cap - have[kind]
        if extra < 0:
            raise ValueError(f"{have[kind]} {kind} shapes exceed the capacity {kind}={cap}")
        for f in fields:
            a = src[f]
            shp = list(a.shape)
            shp[axis] = extra
            fill = -1 if f.endswith("_id") else (1e9 if f == "hull_offset" else 0)
            kw[f] = xp.concatenate([a, xp.full(shp, fill, a.dtype)], axis=axis)
    return Shapes(**kw)
