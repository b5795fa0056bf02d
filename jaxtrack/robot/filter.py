"""Signed distance to the posed robot, per-link distances and the self-filter.

Geometry is posed once per call ("transform the few"): every solid's parameters go to the
world frame, scaled about its link frame by ``scale`` (scalar or (L,)); points stay as
flat coordinate arrays. ``margin`` (absolute metres) and ``scale`` are traced, so a sweep
over them is one compilation and vmappable.

Exact-but-expensive solids (convex polytopes with their edge/vertex terms, SDF grids) are
culled: a cheap lower bound (face planes; the grid mesh's bounding box) is computed for
every point, and only points whose bound is within ``margin + EXACT_BAND`` of the robot are
gathered (fixed-size rounds of ``CULL_CAPACITY`` points in a ``while_loop``, so any
number of near points is handled) and evaluated exactly. The keep mask is therefore exact;
the returned distance is exact within ``margin + EXACT_BAND`` and a lower bound beyond.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float

from ..types import Shapes
from .geometry import (
    PAD_OFFSET,
    Accumulator,
    HullFeatures,
    box_terms,
    capsule_sdf,
    cylinder_sdf,
    grid_sdf,
    hull_terms,
    sphere_sdf,
)
from .kinematics import Robot

__all__ = [
    "EXACT_BAND",
    "CULL_CAPACITY",
    "DistanceOptions",
    "robot_shapes",
    "robot_signed_distance",
    "link_distances",
    "box_link_distances",
    "self_filter",
    "self_filter_per_camera",
    "self_filter_by_source",
]

#: Distances are exact up to ``margin + EXACT_BAND`` (m) from the robot; beyond, a lower bound.
EXACT_BAND = 0.05
#: Points evaluated exactly per culling round.
CULL_CAPACITY = 8192
STRATEGIES = ("auto", "dense", "cull")


@dataclass(frozen=True)
class DistanceOptions:
    """How the robot's signed distance is evaluated (static, hashable).

    Attributes:
      strategy: "auto" culls far points when the robot has exact polytopes or grids,
        "dense" evaluates every solid exactly for every point, "cull" forces culling.
      band: with culling the distance is exact within ``margin + band`` (m) of the robot
        and a lower bound beyond.
      capacity: points evaluated exactly per culling round.
    """

    strategy: str = "auto"
    band: float = EXACT_BAND
    capacity: int = CULL_CAPACITY


def _link_scale(robot: Robot, scale, dtype):
    s = jnp.asarray(scale, dtype)
    if s.ndim == 0:
        return jnp.broadcast_to(s, (robot.num_links,))
    if s.shape != (robot.num_links,):
        raise ValueError(f"scale must be a scalar or shape ({robot.num_links},) (one per link of "
                         f"{list(robot.link_names)}), got {s.shape}")
    return s


def _posed(robot: Robot, transforms, scale):
    """World-frame parameters of every solid (lists of small arrays, one entry per solid)."""
    g = robot.geometry
    dtype = jnp.result_type(transforms.dtype, jnp.float32)
    T = jnp.asarray(transforms, dtype)
    s = _link_scale(robot, scale, dtype)

    def pt(link, p):
        return T[link, :3, :3] @ (p * s[link]) + T[link, :3, 3]

    P = {"sphere": [], "capsule": [], "cylinder": [], "box": [], "hull": [], "grid": []}
    for k, l in enumerate(g.sphere_link):
        P["sphere"].append((l, pt(l, g.sphere_center[k]), g.sphere_radius[k] * s[l]))
    for k, l in enumerate(g.capsule_link):
        P["capsule"].append((l, pt(l, g.capsule_a[k]), pt(l, g.capsule_b[k]), g.capsule_radius[k] * s[l]))
    for k, l in enumerate(g.cylinder_link):
        P["cylinder"].append((l, pt(l, g.cylinder_a[k]), pt(l, g.cylinder_b[k]), g.cylinder_radius[k] * s[l]))
    for k, l in enumerate(g.box_link):
        P["box"].append((l, pt(l, g.box_center[k]), T[l, :3, :3] @ g.box_rotation[k], g.box_half[k] * s[l]))
    for k, l in enumerate(g.hull_link):
        nf = g.hull_nfaces[k]
        n = g.hull_normal[k, :nf] @ T[l, :3, :3].T
        b = g.hull_offset[k, :nf] * s[l] + n @ T[l, :3, 3]
        P["hull"].append((l, k, n, b))
    for k, l in enumerate(g.grid_link):
        P["grid"].append((l, k, T[l, :3, :3], T[l, :3, 3], s[l]))
    return P


def _eval(robot: Robot, P, points, exact: bool, per_link: bool):
    """Signed distance (N,) of the union, or per-link (N, L) when ``per_link``.

    exact=False gives the cheap lower bound (hull face planes only; grids by the distance
    to their mesh's bounding box)."""
    g = robot.geometry
    n = points.shape[0]
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    accs = {}

    def acc(link):
        key = link if per_link else 0
        if key not in accs:
            accs[key] = Accumulator(n, points.dtype)
        return accs[key]

    for l, c, r in P["sphere"]:
        acc(l).add_direct(sphere_sdf(x, y, z, c, r))
    for l, a, b, r in P["capsule"]:
        acc(l).add_direct(capsule_sdf(x, y, z, a, b, r))
    for l, a, b, r in P["cylinder"]:
        acc(l).add_direct(cylinder_sdf(x, y, z, a, b, r))
    for l, c, R, h in P["box"]:
        acc(l).add_split(*box_terms(x, y, z, c, R, h))
    for l, k, nrm, off in P["hull"]:
        if exact:
            features = HullFeatures(g.hull_edge_c[k], g.hull_edge_k[k], g.hull_cone_ginv[k],
                                    edges=g.hull_edges[k], cones=g.hull_cones[k])
            terms = hull_terms(x, y, z, nrm, off, nrm.shape[0], features)
        else:
            terms = hull_terms(x, y, z, nrm, off, nrm.shape[0])
        acc(l).add_split(*terms)
    for l, k, R, t, s in P["grid"]:
        lo, hi = g.grid_bounds_min[k] * s, g.grid_bounds_max[k] * s
        bc = R @ (0.5 * (lo + hi)) + t
        o2, ins = box_terms(x, y, z, bc, R, 0.5 * (hi - lo))
        if not exact:
            acc(l).add_split(o2, jnp.zeros_like(ins))
            continue
        # grid frame = link frame scaled by s: p_grid = R^T (p - t) / s
        lx = (x - t[0]) * R[0, 0] + (y - t[1]) * R[1, 0] + (z - t[2]) * R[2, 0]
        ly = (x - t[0]) * R[0, 1] + (y - t[1]) * R[1, 1] + (z - t[2]) * R[2, 1]
        lz = (x - t[0]) * R[0, 2] + (y - t[1]) * R[1, 2] + (z - t[2]) * R[2, 2]
        vals = g.grid_values[k]
        org = g.grid_origin[k]
        cell = g.grid_cell[k]
        d = s * grid_sdf(lx / s, ly / s, lz / s, vals, org, cell)
        top = org + cell * (jnp.asarray(vals.shape, points.dtype) - 1)
        inside = ((lx >= org[0] * s) & (lx <= top[0] * s) & (ly >= org[1] * s) & (ly <= top[1] * s)
                  & (lz >= org[2] * s) & (lz <= top[2] * s))
        acc(l).add_direct(jnp.where(inside, d, jnp.sqrt(o2)))
    if per_link:
        cols = [accs[l].result() if l in accs else jnp.full((n,), jnp.inf, points.dtype)
                for l in range(robot.num_links)]
        return jnp.stack(cols, axis=1)
    return acc(0).result()


def _prefix_count(mask):
    """Inclusive prefix sum (N,) int32 of a bool mask via two small triangular matmuls
    (XLA:CPU's cumsum is several times slower)."""
    B = 32
    n = mask.shape[0]
    n2 = -(-n // (B * B)) * (B * B)
    m = jnp.pad(mask.astype(jnp.float32), (0, n2 - n)).reshape(-1, B)
    tri = jnp.triu(jnp.ones((B, B), jnp.float32))
    a = m @ tri
    rs = a[:, -1].reshape(-1, B)
    b = rs @ tri
    gs = b[:, -1]
    c = jnp.cumsum(gs) - gs
    row_off = (b - rs + c[:, None]).reshape(-1)
    return (a + row_off[:, None]).reshape(-1)[:n].astype(jnp.int32)


def _culled(fn, near, points, fallback, capacity: int):
    """``where(near, fn(points), fallback)`` evaluating ``fn`` only on the near points,
    gathered in rounds of ``capacity`` (a while_loop runs as many rounds as needed)."""
    n = points.shape[0]
    cap = int(min(capacity, n))
    rounds_max = -(-n // cap)
    count = _prefix_count(near)
    total = count[-1] if n else jnp.int32(0)
    pos = jnp.where(near, count - 1, rounds_max * cap)
    idx = jnp.zeros((rounds_max * cap,), jnp.int32).at[pos].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    res0 = jnp.zeros((rounds_max * cap,), fallback.dtype)

    def cond(c):
        r, _ = c
        return r * cap < total

    def body(c):
        r, res = c
        sl = lax.dynamic_slice(idx, (r * cap,), (cap,))
        vals = fn(points[sl])
        return r + 1, lax.dynamic_update_slice(res, vals, (r * cap,))

    _, res = lax.while_loop(cond, body, (jnp.int32(0), res0))
    return jnp.where(near, res[jnp.minimum(pos, rounds_max * cap - 1)], fallback)


def _use_cull(robot: Robot, strategy: str) -> bool:
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    return strategy == "cull" or (strategy == "auto" and robot.geometry.needs_culling)


def _signed_distance(robot, transforms, points, margin, scale, options: DistanceOptions, valid=None):
    points = jnp.asarray(points)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if robot.geometry.num_solids == 0:
        return jnp.full(points.shape[:1], jnp.inf, jnp.result_type(points.dtype, jnp.float32))
    P = _posed(robot, jnp.asarray(transforms), scale)
    if not _use_cull(robot, options.strategy):
        return _eval(robot, P, points, exact=True, per_link=False)
    lb = _eval(robot, P, points, exact=False, per_link=False)
    # max(margin, 0): a grid's bounding-box bound is 0 (not negative) inside the box
    near = lb <= jnp.maximum(jnp.asarray(margin, lb.dtype), 0.0) + options.band
    if valid is not None:  # masked points (padding, invalid pixels) never cost an exact evaluation
        near = near & jnp.asarray(valid, bool)
    return _culled(lambda q: _eval(robot, P, q, exact=True, per_link=False), near, points, lb, options.capacity)


def robot_signed_distance(robot: Robot, transforms: Float[Array, "L 4 4"], points: Float[Array, "N 3"],
                          margin=0.0, scale=1.0, *, options: DistanceOptions = DistanceOptions()
                          ) -> Float[Array, "N"]:
    """Signed distance (N,) from points (N,3) to the posed robot inflated by ``margin``:
    ``sdf(robot scaled by scale) - margin`` (a rounded inflation). +inf without geometry.

    transforms (L,4,4) from ``forward_kinematics``; margin () metres; scale () or (L,).
    ``options`` (static :class:`DistanceOptions`): the strategy ("auto" culls far points
    when the robot has exact polytopes or grids, "dense" evaluates every solid exactly for
    every point, "cull" forces culling), its band and its round size. With culling the
    value is exact within ``margin + options.band`` and a lower bound beyond.
    """
    with jax.named_scope("robot_sdf"):
        d = _signed_distance(robot, transforms, points, margin, scale, options)
        return d - jnp.asarray(margin, d.dtype)


def link_distances(robot: Robot, transforms: Float[Array, "L 4 4"], points: Float[Array, "N 3"],
                   scale=1.0) -> Float[Array, "N L"]:
    """Exact signed distance (N, L) from every point to every link's geometry (+inf for
    links without geometry): the nearest distance to each link, for collision avoidance."""
    with jax.named_scope("link_distances"):
        points = jnp.asarray(points)
        P = _posed(robot, jnp.asarray(transforms), scale)
        return _eval(robot, P, points, exact=True, per_link=True)


#: Projection rounds of ``box_link_distances`` after the lattice start.
BOX_ITERATIONS = 6
#: Lattice points per box axis used to start ``box_link_distances`` (3 = corners, edge and
#: face centres and the centre).
BOX_SAMPLES = 3
#: Central-difference step (m) of the SDF gradient in ``box_link_distances``.
GRAD_STEP = 1e-3


def box_link_distances(robot: Robot, transforms: Float[Array, "L 4 4"], box_min: Float[Array, "M 3"],
                       box_max: Float[Array, "M 3"], scale=1.0, *, iterations: int = BOX_ITERATIONS,
                       samples: int = BOX_SAMPLES):
    """Signed distance from each of M axis-aligned boxes to each robot link, with the
    closest points: what collision avoidance needs per tracked object.

    Per (box, link) pair: start at the best of ``samples**3`` lattice points of the box,
    then ``iterations`` rounds of alternating projection -- step onto the link's surface
    along the SDF gradient (``x - sdf(x) * grad``, central differences of ``GRAD_STEP``),
    clip back into the box -- keeping the box point of smallest signed distance. For a
    convex link part this converges to the closest pair; the value is always the exact
    SDF at a point of the box, i.e. never below the true minimum. Boxes with
    ``box_min == box_max`` are points.

    Args:
      transforms: (L, 4, 4) from ``forward_kinematics``; box_min, box_max: (M, 3) base
        frame; scale: () or (L,) link scale (the robot surface the self-filter uses).
    Returns:
      distance (M, L) signed (negative: the box reaches into the link; +inf for links
      without geometry), point_object (M, L, 3) the box's closest point, point_robot
      (M, L, 3) the link's closest point (= point_object where the distance is inf).
    """
    box_min = jnp.asarray(box_min)
    box_max = jnp.maximum(jnp.asarray(box_max, box_min.dtype), box_min)
    m, nl = box_min.shape[0], robot.num_links
    dtype = jnp.result_type(box_min.dtype, jnp.float32)
    if robot.geometry.num_solids == 0 or m == 0:
        c = jnp.broadcast_to((0.5 * (box_min + box_max))[:, None, :], (m, nl, 3)).astype(dtype)
        return jnp.full((m, nl), jnp.inf, dtype), c, c
    with jax.named_scope("box_link_distances"):
        P = _posed(robot, jnp.asarray(transforms), scale)
        t = jnp.linspace(0.0, 1.0, samples, dtype=dtype)
        lattice = jnp.stack(jnp.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)  # (S, 3)
        pts = box_min[:, None, :] + lattice[None] * (box_max - box_min)[:, None, :]  # (M, S, 3)
        d0 = _eval(robot, P, pts.reshape(-1, 3), exact=True, per_link=True).reshape(m, -1, nl)
        j = jnp.argmin(d0, axis=1)  # (M, L)
        x = jnp.take_along_axis(pts, j[..., None], axis=1)  # (M, L, 3)
        lo = jnp.broadcast_to(box_min[:, None, :], (m, nl, 3))
        hi = jnp.broadcast_to(box_max[:, None, :], (m, nl, 3))
        link = jnp.broadcast_to(jnp.arange(nl), (m, nl)).reshape(-1)
        steps = jnp.concatenate([jnp.zeros((1, 3), dtype), GRAD_STEP * jnp.eye(3, dtype=dtype),
                                 -GRAD_STEP * jnp.eye(3, dtype=dtype)])  # (7, 3)

        def sdf_and_normal(x):
            q = (x.reshape(-1, 3)[None] + steps[:, None, :]).reshape(-1, 3)  # (7 * M * L, 3)
            d = _eval(robot, P, q, exact=True, per_link=True).reshape(7, -1, nl)
            d = jnp.take_along_axis(d, jnp.broadcast_to(link[None, :, None], (7, link.shape[0], 1)), 2)[..., 0]
            g = (d[1:4] - d[4:7]).T / (2 * GRAD_STEP)  # (M * L, 3)
            ok = jnp.all(jnp.isfinite(d), axis=0)
            g = jnp.where(ok[:, None], g, 0.0)
            n = g / jnp.maximum(jnp.linalg.norm(g, axis=-1, keepdims=True), 1e-12)
            return d[0].reshape(m, nl), n.reshape(m, nl, 3)

        def keep_best(x, d, best_x, best_d):
            better = d < best_d
            return jnp.where(better[..., None], x, best_x), jnp.where(better, d, best_d)

        def project(_, carry):
            x, best_x, best_d = carry
            d, n = sdf_and_normal(x)
            best_x, best_d = keep_best(x, d, best_x, best_d)
            surf = x - jnp.where(jnp.isfinite(d), d, 0.0)[..., None] * n
            return jnp.clip(surf, lo, hi), best_x, best_d

        # a loop, not unrolled: the robot's SDF is traced once for all rounds (compile time)
        best_d = jnp.take_along_axis(d0, j[:, None, :], axis=1)[:, 0, :]
        x, best_x, best_d = lax.fori_loop(0, iterations, project, (x, x, best_d))
        best_x, _ = keep_best(x, sdf_and_normal(x)[0], best_x, best_d)
        best_d, n_best = sdf_and_normal(best_x)
        robot_pt = best_x - jnp.where(jnp.isfinite(best_d), best_d, 0.0)[..., None] * n_best
        return best_d, best_x, robot_pt


def self_filter(robot: Robot, transforms: Float[Array, "L 4 4"], points: Float[Array, "N 3"],
                valid: Bool[Array, "N"], margin=0.02, scale=1.0, *, options: DistanceOptions = DistanceOptions()):
    """Remove points on the robot: ``keep = valid & (sdf > margin)``.

    Args:
      transforms: (L,4,4) link poses; points (N,3) base frame; valid (N,) bool.
      margin: () or (N,) absolute padding in metres (traced); scale: () or (L,) per-link scale of
        the geometry about each link frame (traced). vmap over either for sweeps.
      options: static :class:`DistanceOptions` (strategy, band, capacity; see
        ``robot_signed_distance``).
    Returns:
      keep (N,) bool, sdf (N,) signed distance to the (scaled, un-padded) robot surface:
      exact within ``margin + options.band`` for valid points, a lower bound beyond and for
      points that are not valid (see ``robot_signed_distance``).
    """
    with jax.named_scope("self_filter"):
        sdf = _signed_distance(robot, transforms, points, margin, scale, options, valid=valid)
        keep = jnp.asarray(valid, bool) & (sdf > jnp.asarray(margin, sdf.dtype))
        return keep, sdf


def self_filter_per_camera(robot: Robot, camera_joints: Float[Array, "C J"], joints: Float[Array, "J"],
                           points: Float[Array, "N 3"], valid: Bool[Array, "N"], margin=0.02, scale=1.0, *,
                           num_depth_points: int):
    """``self_filter`` with the robot posed at each camera's own capture time.

    ``points`` holds ``num_depth_points`` depth pixels first, camera by camera in equal blocks
    (``Frame`` order), then any cloud points; block ``c`` is filtered against the robot at
    ``camera_joints[c]`` (forward kinematics vmapped over cameras), the cloud points against
    ``joints``. Unsynchronised cameras see the arm where it was when they exposed, not where
    it is at the frame's stamp (at 2 m/s a 15 ms offset moves it 3 cm).
    """
    from .kinematics import forward_kinematics

    c = camera_joints.shape[0]
    per = num_depth_points // c
    margin = jnp.broadcast_to(jnp.asarray(margin, jnp.float32), points.shape[:1])  # () or (N,)
    tc = jax.vmap(lambda q: forward_kinematics(robot, q))(camera_joints)
    kd, sd = jax.vmap(lambda t, p, v, m: self_filter(robot, t, p, v, m, scale))(
        tc, points[:num_depth_points].reshape(c, per, 3), valid[:num_depth_points].reshape(c, per),
        margin[:num_depth_points].reshape(c, per))
    keep, sdf = kd.reshape(-1), sd.reshape(-1)
    if points.shape[0] > num_depth_points:
        kr, sr = self_filter(robot, forward_kinematics(robot, joints), points[num_depth_points:],
                             valid[num_depth_points:], margin[num_depth_points:], scale)
        keep, sdf = jnp.concatenate([keep, kr]), jnp.concatenate([sdf, sr])
    return keep, sdf


def self_filter_by_source(robot: Robot, camera_joints: Float[Array, "C J"], joints: Float[Array, "J"],
                          points: Float[Array, "P 3"], valid: Bool[Array, "P"], source, margin=0.02, scale=1.0):
    """``self_filter_per_camera`` for points in any order: ``source`` (P,) int32 is each point's
    camera (``0 .. C-1``; ``C`` or more: the point input, filtered against ``joints``). Every
    point is filtered against all C + 1 poses and keeps its own source's answer, so this
    costs (C + 1) self-filters of P points: for compacted candidates (P much smaller than the
    frame), not for whole frames."""
    from .kinematics import forward_kinematics

    c = camera_joints.shape[0]
    poses = jnp.concatenate([jax.vmap(lambda q: forward_kinematics(robot, q))(camera_joints),
                             forward_kinematics(robot, joints)[None]])
    kd, sd = jax.vmap(lambda t: self_filter(robot, t, points, valid, margin, scale))(poses)   # (C+1, P)
    sel = jnp.clip(jnp.asarray(source, jnp.int32), 0, c)[None]
    return jnp.take_along_axis(kd, sel, axis=0)[0], jnp.take_along_axis(sd, sel, axis=0)[0]


def robot_shapes(robot: Robot, transforms: Float[Array, "L 4 4"], margin=0.0, scale=1.0) -> Shapes:
    """World-frame ``Shapes`` of the posed robot, ``*_id`` = link index.

    ``margin`` inflates every solid by offsetting its surface: radii grow by ``margin``,
    boxes' half extents and hull offsets too, cylinders also lengthen by ``margin`` at
    each cap (sharp-edged, so a slight superset of the rounded inflation the SDF uses).
    Meshes kept as SDF grids appear as their convex hull (an enclosing solid the
    simulator can ray-cast).
    """
    g = robot.geometry
    dtype = jnp.result_type(jnp.asarray(transforms).dtype, jnp.float32)
    m = jnp.asarray(margin, dtype)
    P = _posed(robot, jnp.asarray(transforms), scale)

    def ids(rows):
        return jnp.asarray([r[0] for r in rows], jnp.int32).reshape(-1)

    def stack(rows, i, shape):
        return jnp.stack([r[i] for r in rows]).astype(dtype) if rows else jnp.zeros((0,) + shape, dtype)

    cyl = P["cylinder"]
    ca, cb = stack(cyl, 1, (3,)), stack(cyl, 2, (3,))
    if cyl:
        u = (cb - ca) / jnp.linalg.norm(cb - ca, axis=1, keepdims=True)
        ca, cb = ca - m * u, cb + m * u
    hull_rows = []
    for l, _k, n, b in P["hull"]:
        hull_rows.append((l, n, b))
    for l, k, R, t, sl in P["grid"]:
        n = g.grid_hull_normal[k] @ R.T
        real = jnp.any(g.grid_hull_normal[k] != 0, axis=1)
        b = jnp.where(real, g.grid_hull_offset[k] * sl + n @ t, PAD_OFFSET)
        hull_rows.append((l, n, b))
    nf = max([r[1].shape[0] for r in hull_rows] + [1])
    hn = [jnp.pad(r[1], ((0, nf - r[1].shape[0]), (0, 0))) for r in hull_rows]
    ho = [jnp.pad(r[2] + m, (0, nf - r[2].shape[0]), constant_values=PAD_OFFSET) for r in hull_rows]
    return Shapes(
        sphere_center=stack(P["sphere"], 1, (3,)), sphere_radius=stack(P["sphere"], 2, ()) + m,
        sphere_id=ids(P["sphere"]),
        capsule_a=stack(P["capsule"], 1, (3,)), capsule_b=stack(P["capsule"], 2, (3,)),
        capsule_radius=stack(P["capsule"], 3, ()) + m, capsule_id=ids(P["capsule"]),
        cylinder_a=ca, cylinder_b=cb, cylinder_radius=stack(cyl, 3, ()) + m, cylinder_id=ids(cyl),
        box_center=stack(P["box"], 1, (3,)), box_rotation=stack(P["box"], 2, (3, 3)),
        box_half=stack(P["box"], 3, (3,)) + m, box_id=ids(P["box"]),
        hull_normal=jnp.stack(hn).astype(dtype) if hn else jnp.zeros((0, nf, 3), dtype),
        hull_offset=jnp.stack(ho).astype(dtype) if ho else jnp.zeros((0, nf), dtype),
        hull_id=ids(hull_rows),
    )
