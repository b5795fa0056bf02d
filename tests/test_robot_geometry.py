"""Signed distances against trimesh (``proximity.signed_distance``, ``contains``).

trimesh's sign convention is positive INSIDE; ours is positive outside, so we compare
with ``-trimesh``. Tessellated primitives are inscribed in the true solid, so the
tolerance adds the mesh's own tessellation error (computed from the mesh, not guessed).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from conftest import shared_path
from jaxtrack.robot import DistanceOptions, link_distances, load_robot, robot_shapes, shapes_signed_distance
from jaxtrack.robot.geometry import hull_data, hull_terms, mesh_signed_distance
from jaxtrack.types import Shapes

FLOAT_TOL = 5e-5       # m: float32 arithmetic on metre-scale coordinates
SIGN_BAND = 1e-3       # m: signs must agree outside this band around the surface
CONVEX_MESH_TOL = 1e-4  # m: exact polytope SDF vs trimesh (robot margins are centimetres)
MESHES = ("robots", "igus_robolink_rl_dp_5", "meshes")


def _samples(mesh, n=600, seed=0, noise=0.02):
    """Points on, near (Gaussian offsets), inside and around a mesh."""
    rng = np.random.default_rng(seed)
    surf = np.asarray(mesh.sample(n, seed=seed))
    lo, hi = mesh.bounds
    box = rng.uniform(lo - 0.05, hi + 0.05, (n, 3))
    near = surf + rng.normal(size=surf.shape) * noise
    tiny = surf + rng.normal(size=surf.shape) * 2e-3
    return np.concatenate([surf, near, tiny, box])


def _compare(ours, mesh, pts, tol, band=SIGN_BAND):
    ref = -trimesh.proximity.signed_distance(mesh, pts)  # ours: positive outside
    err = np.abs(np.asarray(ours, np.float64) - ref)
    assert err.max() <= tol, f"max |error| {err.max():.3g} m > {tol:.3g} m"
    inside = mesh.contains(pts)
    far = np.abs(ref) > band
    assert np.all((np.asarray(ours)[far] < 0) == inside[far]), "sign disagrees with trimesh.contains"
    return err.max()


def _empty():
    return Shapes.empty()


def _with(**kw):
    s = Shapes.empty()
    return Shapes(**{**{f: getattr(s, f) for f in s.__dataclass_fields__}, **kw})


def _pose(seed):
    rng = np.random.default_rng(seed)
    T = trimesh.transformations.random_rotation_matrix(rng.random(3))
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
    return T


def _sagitta(mesh, radius, axis_pts):
    """Largest gap between the true curved surface and the inscribed mesh."""
    c = mesh.triangles_center
    return float(radius - np.min(axis_pts(c))) if len(c) else 0.0


def test_sphere_vs_trimesh():
    T = _pose(1)
    r = 0.11
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=r)
    mesh.apply_transform(T)
    tess = _sagitta(mesh, r, lambda c: np.linalg.norm(c - T[:3, 3], axis=1))
    pts = _samples(mesh, n=250, seed=1)
    sh = _with(sphere_center=np.float32(T[None, :3, 3]), sphere_radius=np.float32([r]), sphere_id=np.int32([0]))
    ours = jax.jit(shapes_signed_distance)(sh, jnp.asarray(pts, jnp.float32))
    _compare(ours, mesh, pts, tess + FLOAT_TOL, band=max(SIGN_BAND, tess))


def _axis_radial(T):
    u = T[:3, 2]
    return lambda c: np.linalg.norm(np.cross(c - T[:3, 3], u), axis=1)


def test_capsule_vs_trimesh():
    T = _pose(2)
    r, h = 0.05, 0.3
    mesh = trimesh.creation.capsule(height=h, radius=r, count=[32, 32])
    mesh.apply_transform(T)
    c = mesh.triangles_center
    a, b = T[:3, :3] @ [0, 0, -h / 2] + T[:3, 3], T[:3, :3] @ [0, 0, h / 2] + T[:3, 3]
    t = np.clip((c - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
    tess = float(r - np.min(np.linalg.norm(c - (a + t[:, None] * (b - a)), axis=1)))
    pts = _samples(mesh, n=250, seed=2)
    sh = _with(capsule_a=np.float32([a]), capsule_b=np.float32([b]), capsule_radius=np.float32([r]),
               capsule_id=np.int32([0]))
    ours = jax.jit(shapes_signed_distance)(sh, jnp.asarray(pts, jnp.float32))
    _compare(ours, mesh, pts, tess + FLOAT_TOL, band=max(SIGN_BAND, tess))


def test_cylinder_vs_trimesh():
    T = _pose(3)
    r, h = 0.07, 0.25
    mesh = trimesh.creation.cylinder(radius=r, height=h, sections=256)
    mesh.apply_transform(T)
    tess = r * (1 - np.cos(np.pi / 256))
    a, b = T[:3, :3] @ [0, 0, -h / 2] + T[:3, 3], T[:3, :3] @ [0, 0, h / 2] + T[:3, 3]
    pts = _samples(mesh, seed=3)
    sh = _with(cylinder_a=np.float32([a]), cylinder_b=np.float32([b]), cylinder_radius=np.float32([r]),
               cylinder_id=np.int32([0]))
    ours = jax.jit(shapes_signed_distance)(sh, jnp.asarray(pts, jnp.float32))
    _compare(ours, mesh, pts, tess + FLOAT_TOL)


def test_box_vs_trimesh():
    T = _pose(4)
    ext = np.array([0.3, 0.12, 0.05])
    mesh = trimesh.creation.box(extents=ext, transform=T)
    pts = _samples(mesh, seed=4)
    sh = _with(box_center=np.float32([T[:3, 3]]), box_rotation=np.float32([T[:3, :3]]),
               box_half=np.float32([ext / 2]), box_id=np.int32([0]))
    ours = jax.jit(shapes_signed_distance)(sh, jnp.asarray(pts, jnp.float32))
    _compare(ours, mesh, pts, FLOAT_TOL)


def test_union_of_shapes_is_min():
    T = _pose(5)
    sh = _with(sphere_center=np.float32([[0, 0, 0], [0.2, 0, 0]]), sphere_radius=np.float32([0.1, 0.05]),
               sphere_id=np.int32([0, 1]),
               box_center=np.float32([T[:3, 3]]), box_rotation=np.float32([T[:3, :3]]),
               box_half=np.float32([[0.1, 0.05, 0.02]]), box_id=np.int32([2]))
    pts = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (500, 3)), jnp.float32)
    parts = []
    for k in range(2):
        parts.append(shapes_signed_distance(_with(sphere_center=sh.sphere_center[k:k + 1],
                                                  sphere_radius=sh.sphere_radius[k:k + 1],
                                                  sphere_id=sh.sphere_id[k:k + 1]), pts))
    parts.append(shapes_signed_distance(_with(box_center=sh.box_center, box_rotation=sh.box_rotation,
                                              box_half=sh.box_half, box_id=sh.box_id), pts))
    np.testing.assert_allclose(shapes_signed_distance(sh, pts), np.min(parts, axis=0), atol=1e-7)
    assert np.all(np.isinf(shapes_signed_distance(_empty(), pts)))


@pytest.mark.parametrize("kind", ["random", "icosphere"])
def test_exact_polytope_vs_trimesh(kind):
    """Exact exterior distance with edge and vertex terms (vertices of degree > 3 too);
    the max-plane lower bound alone is far off near edges, and never above the truth."""
    rng = np.random.default_rng(7)
    pts0 = rng.normal(size=(40, 3)) * [0.1, 0.07, 0.05] if kind == "random" else \
        trimesh.creation.icosphere(0, 0.1).vertices
    h = hull_data(pts0)
    mesh = trimesh.Trimesh(pts0).convex_hull
    pts = _samples(mesh, seed=8)
    xyz = [jnp.asarray(pts[:, k], jnp.float32) for k in range(3)]
    o2, ins = jax.jit(hull_terms, static_argnums=5)(*xyz, h.normal, h.offset, len(h.normal), h.features)
    _compare(np.asarray(jnp.sqrt(o2) + ins), mesh, pts, CONVEX_MESH_TOL)
    o2, ins = hull_terms(*xyz, h.normal, h.offset, len(h.normal))
    lower = np.asarray(jnp.sqrt(o2) + ins)
    ref = -trimesh.proximity.signed_distance(mesh, pts)
    assert np.all(lower <= ref + FLOAT_TOL) and np.max(ref - lower) > 1e-3


def test_mesh_signed_distance_vs_trimesh():
    """The grid sampler's exact SDF (point-triangle distance + winding number)."""
    mesh = trimesh.creation.annulus(r_min=0.03, r_max=0.08, height=0.04, sections=24)
    pts = _samples(mesh, n=300, seed=9)
    ours = mesh_signed_distance(mesh.vertices, mesh.faces, pts)
    _compare(ours, mesh, pts, FLOAT_TOL)


# ------------------------------------------------------------------------------------
# The real RL-DP5 collision meshes (convex ones as polytopes, non-convex ones as grids)
# ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_robot():
    """The real URDF (grids come from the user's cache after the first run)."""
    return load_robot(shared_path("robots", "igus_robolink_rl_dp_5", "igus_robolink_rl_dp_5.urdf"))


_link_distances = jax.jit(link_distances)


def _link_frame_sdf(robot, link, pts, n=1024):
    """Link-frame SDF of one link; points padded to n so one compilation serves all."""
    eye = jnp.tile(jnp.eye(4, dtype=jnp.float32), (robot.num_links, 1, 1))
    out = []
    for s in range(0, len(pts), n):
        part = np.zeros((n, 3), np.float32)
        part[: len(pts[s:s + n])] = pts[s:s + n]
        out.append(np.asarray(_link_distances(robot, eye, jnp.asarray(part)))[: len(pts[s:s + n]), link])
    return np.concatenate(out)


def test_real_convex_meshes_exact(real_robot):
    g = real_robot.geometry
    assert len(g.hull_link) == 4 and len(g.grid_link) == 2  # Joint0Coll, Joint1Coll are not convex
    for link in g.hull_link:
        name = {2: "Joint2Coll", 3: "Joint3Coll", 4: "Joint4Coll", 5: "Joint5Coll"}[link]
        mesh = trimesh.load(shared_path(*MESHES, name + ".dae"), force="mesh")
        pts = _samples(mesh, n=250, seed=link)
        _compare(_link_frame_sdf(real_robot, link, pts), mesh, pts, CONVEX_MESH_TOL)


def test_real_nonconvex_meshes_grid(real_robot):
    g = real_robot.geometry
    for k, link in enumerate(g.grid_link):
        mesh = trimesh.load(shared_path(*MESHES, g.grid_names[k]), force="mesh")
        half_cell = 0.5 * float(g.grid_cell[k])
        pts = _samples(mesh, n=150, seed=10 + link, noise=0.01)
        lo, hi = g.grid_origin[k], g.grid_origin[k] + g.grid_cell[k] * (np.array(g.grid_values[k].shape) - 1)
        pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
        # a trilinear grid is only half a cell accurate, so signs are checked outside that band
        _compare(_link_frame_sdf(real_robot, link, pts), mesh, pts, half_cell + FLOAT_TOL,
                 band=max(SIGN_BAND, half_cell))


def test_grid_cache_is_keyed_and_reused(tmp_path, monkeypatch):
    from jaxtrack.robot.geometry import build_sdf_grid, cache_dir

    monkeypatch.setenv("JAXTRACK_CACHE", str(tmp_path))
    assert cache_dir() == tmp_path
    mesh = trimesh.creation.annulus(r_min=0.02, r_max=0.05, height=0.02, sections=12)
    g1 = build_sdf_grid(mesh.vertices, mesh.faces, cell=0.01, pad=0.01, key="annulus-a")
    files = list((tmp_path / "sdf").glob("*.npz"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    g2 = build_sdf_grid(mesh.vertices, mesh.faces, cell=0.01, pad=0.01, key="annulus-a")
    assert files[0].stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(g1.values, g2.values)
    build_sdf_grid(mesh.vertices, mesh.faces, cell=0.01, pad=0.01, key="annulus-b")  # other mesh hash
    assert len(list((tmp_path / "sdf").glob("*.npz"))) == 2
    inside = g1.values[tuple(np.round((np.array([0.035, 0, 0]) - g1.origin) / g1.cell).astype(int))]
    assert inside < 0 and g1.values[0, 0, 0] > 0


def test_robot_shapes_enclose_robot_sdf():
    """robot_shapes (what the simulator ray-casts) and robot_signed_distance agree for the
    built-in robot: primitives are the same solids; with a margin the shapes grow."""
    from jaxtrack.robot import forward_kinematics, robot_signed_distance

    robot = load_robot("robolink_rl_dp5")
    T = forward_kinematics(robot, jnp.asarray([0.4, 0.3, -1.2, 0.5, 0.1]))
    pts = jnp.asarray(np.random.default_rng(0).uniform([-0.6, -0.6, -0.05], [0.6, 0.6, 0.9], (4000, 3)),
                      jnp.float32)
    sh = robot_shapes(robot, T)
    assert set(np.asarray(sh.box_id)) | set(np.asarray(sh.cylinder_id)) <= set(range(robot.num_links))
    np.testing.assert_allclose(shapes_signed_distance(sh, pts), robot_signed_distance(robot, T, pts), atol=1e-6)
    m = 0.03
    inflated = shapes_signed_distance(robot_shapes(robot, T, margin=m), pts)
    rounded = robot_signed_distance(robot, T, pts, margin=m)
    assert np.all(inflated <= rounded + 1e-6)  # face offsetting is a superset of the rounded inflation
    inside = np.asarray(rounded) < -1e-4
    assert np.all(np.asarray(inflated)[inside] < 0)


def test_robot_shapes_of_mesh_robot_enclose_it(real_robot):
    """Grid meshes appear in Shapes as their convex hull, so the shapes enclose the robot."""
    from jaxtrack.robot import forward_kinematics, robot_signed_distance

    T = forward_kinematics(real_robot, jnp.asarray([0.4, 0.3, -1.2, 0.5, 0.1]))
    sh = robot_shapes(real_robot, T)
    assert sh.hull_normal.shape[0] == 6
    pts = jnp.asarray(np.random.default_rng(1).uniform([-0.6, -0.6, -0.05], [0.6, 0.6, 0.9], (4000, 3)),
                      jnp.float32)
    exact = robot_signed_distance(real_robot, T, pts, options=DistanceOptions(strategy="dense"))
    hull_lb = shapes_signed_distance(sh, pts)
    assert np.all(np.asarray(hull_lb)[np.asarray(exact) < -0.003] < 0)
