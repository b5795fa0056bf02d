"""Ray casting and sensor noise of jaxtrack.sim against independent oracles."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrack.cameras import deproject_numpy
from jaxtrack.sim import render as R
from jaxtrack.sim.noise import NoiseParams, apply_noise
from jaxtrack.sim.scenarios import camera_pose
from jaxtrack.types import Shapes

MARCH_STEP = 2e-4  # oracle: first inside sample along the ray, this fine
HIT_TOL = 2 * MARCH_STEP + 1e-5  # m: analytic hit vs marched hit (step + float32)
PLANE_TOL = 1e-5  # m: depth of a plane (float32 arithmetic only)
SURFACE_TOL = 2e-5  # m: rendered sphere points off the sphere surface
NOISE_REL_TOL = 0.03  # relative error of the measured sigma (~100k samples)
DROPOUT_TOL = 0.002  # absolute error of the measured dropout fraction

RNG = np.random.default_rng(7)


def _rot(rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


# ----- independent point-in-solid tests (numpy) ---------------------------------------


def _in_sphere(p, c, r):
    return np.linalg.norm(p - c, axis=-1) <= r


def _seg_dist(p, a, b):
    ab = b - a
    s = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + s[..., None] * ab), axis=-1), s


def _in_capsule(p, a, b, r):
    return _seg_dist(p, a, b)[0] <= r


def _in_cylinder(p, a, b, r):
    ab = b - a
    s = ((p - a) @ ab) / (ab @ ab)
    radial = np.linalg.norm((p - a) - s[..., None] * ab, axis=-1)
    return (s >= 0) & (s <= 1) & (radial <= r)


def _in_box(p, c, rot, half):
    return np.all(np.abs((p - c) @ rot) <= half, axis=-1)


def _in_hull(p, n, e):
    return np.all(p @ n.T <= e, axis=-1)


def _march(o, dirs, inside, t_max=4.0):
    """First parameter t at which o + t d is inside (inf if never), per ray."""
    ts = np.arange(0.0, t_max, MARCH_STEP)
    out = np.full(len(dirs), np.inf)
    for i, d in enumerate(dirs):
        hit = inside(o + ts[:, None] * d)
        if hit.any():
            out[i] = ts[np.argmax(hit)]
    return out


def _rays_towards(o, center, n, spread, rng):
    """n ray directions from o roughly at center (half of them hit a 0.1 m solid)."""
    tgt = center + rng.uniform(-spread, spread, (n, 3))
    return (tgt - o).astype(np.float32)


def _check(t_fast, t_oracle):
    t_fast = np.where(np.asarray(t_fast) >= R.FAR, np.inf, np.asarray(t_fast))
    hit_o, hit_f = np.isfinite(t_oracle), np.isfinite(t_fast)
    # rays grazing within a step of the surface may disagree on hit/miss; none else
    both = hit_o & hit_f
    assert both.sum() >= 20, "too few hits for a meaningful comparison"
    np.testing.assert_allclose(t_fast[both], t_oracle[both], atol=HIT_TOL)
    disagree = hit_o != hit_f
    assert disagree.sum() <= 2, f"{disagree.sum()} rays disagree on hit / miss"


O = np.array([0.05, -0.1, 0.02])


@pytest.mark.parametrize("kind", ["sphere", "capsule", "cylinder", "box", "hull", "plane"])
def test_intersection_against_marched_oracle(kind):
    rng = np.random.default_rng({"sphere": 1, "capsule": 2, "cylinder": 3, "box": 4, "hull": 5, "plane": 6}[kind])
    c = np.array([0.1, 0.2, 1.0])
    d = _rays_towards(O, c, 200, 0.16, rng)
    if kind == "sphere":
        r = 0.1
        t = jax.jit(R.ray_sphere)(O, d.T, c, r)
        oracle = _march(O, d, lambda p: _in_sphere(p, c, r))
    elif kind in ("capsule", "cylinder"):
        a, b, r = c - [0.08, 0.02, 0.05], c + [0.08, 0.02, 0.05], 0.05
        fn = R.ray_capsule if kind == "capsule" else R.ray_cylinder
        t = jax.jit(fn)(O, d.T, a, b, r)
        ins = _in_capsule if kind == "capsule" else _in_cylinder
        oracle = _march(O, d, lambda p: ins(p, a, b, r))
    elif kind == "box":
        rot, half = _rot(rng), np.array([0.12, 0.05, 0.02])
        t = jax.jit(R.ray_box)(O, d.T, c, rot, half)
        oracle = _march(O, d, lambda p: _in_box(p, c, rot, half))
    elif kind == "hull":
        # a random convex polytope: half-spaces tangent to a 0.1 m sphere, plus padding faces
        nrm = rng.normal(size=(14, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        off = nrm @ c + 0.1
        n_pad = np.concatenate([nrm, np.zeros((4, 3))])
        o_pad = np.concatenate([off, np.full(4, 1e9)])
        t = jax.jit(R.ray_hull)(O, d.T, n_pad, o_pad)
        oracle = _march(O, d, lambda p: _in_hull(p, nrm, off))
    else:
        nrm = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
        off = 1.3
        t = jax.jit(R.ray_plane)(O, d.T, nrm, off)
        # a plane as a thin slab: "inside" once the sign of n.x - offset flips
        s0 = np.sign(O @ nrm - off)
        oracle = _march(O, d, lambda p: np.sign(p @ nrm - off) != s0)
    _check(t, oracle)


def test_origin_inside_a_solid_is_blocked_and_behind_is_a_miss():
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], np.float32).T
    t_in = R.ray_sphere(np.zeros(3), d, np.zeros(3), 0.5)
    np.testing.assert_array_equal(np.asarray(t_in), [0.0, 0.0])
    t_behind = R.ray_sphere(np.zeros(3), d, np.array([0, 0, -2.0]), 0.5)
    assert float(t_behind[0]) >= R.FAR and float(t_behind[1]) == pytest.approx(1.5, abs=1e-6)


def _scene(with_hull=True, n_obj_spheres=2, seed=0):
    rng = np.random.default_rng(seed)
    e = Shapes.empty(8)
    kw = dict(vars(e))
    kw.update(
        sphere_center=rng.uniform([-0.4, -0.4, 0.8], [0.4, 0.4, 1.3], (n_obj_spheres, 3)).astype(np.float32),
        sphere_radius=np.full(n_obj_spheres, 0.08, np.float32),
        sphere_id=(R.OBJECT_ID_BASE + np.arange(n_obj_spheres)).astype(np.int32),
        capsule_a=np.array([[0.35, 0.35, 0.6]], np.float32), capsule_b=np.array([[0.45, 0.35, 0.9]], np.float32),
        capsule_radius=np.array([0.05], np.float32), capsule_id=np.array([1], np.int32),
        box_center=np.array([[-0.3, 0.3, 1.0]], np.float32), box_rotation=_rot(rng)[None].astype(np.float32),
        box_half=np.array([[0.2, 0.03, 0.01]], np.float32), box_id=np.array([R.OBJECT_ID_BASE + 10], np.int32),
    )
    hc, hr = np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    if with_hull:
        nrm = rng.normal(size=(8, 3))
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        cen = np.array([0.3, -0.3, 0.6])
        kw.update(hull_normal=nrm[None].astype(np.float32), hull_offset=(nrm @ cen + 0.07)[None].astype(np.float32),
                  hull_id=np.array([2], np.int32))
        c, r = R.hull_bounding_sphere(kw["hull_normal"][0], kw["hull_offset"][0])
        hc, hr = c[None].astype(np.float32), np.array([r], np.float32)
    s = R.pad_shapes(Shapes(**kw), dict(sphere=4, capsule=2, cylinder=2, box=2, hull=2, faces=12))
    hc = np.concatenate([hc, np.zeros((2 - len(hc), 3), np.float32)])
    hr = np.concatenate([hr, np.full(2 - len(hr), R.FAR, np.float32)])
    return R.Scene.make(s, np.array([[0, 0, 1.0]], np.float32), np.array([2.4], np.float32), None, hc, hr)


H, W = 48, 64
K4 = np.tile(R.intrinsics_from_fov(W, H, 62, 45), (4, 1))
E4 = np.stack([camera_pose([0.25 * np.cos(np.deg2rad(a)), 0.25 * np.sin(np.deg2rad(a)), 0.03], a, 20, 90)
               for a in (45, 135, 225, 315)]).astype(np.float32)


@pytest.fixture(scope="module")
def render_fn():
    return jax.jit(R.render, static_argnums=(3, 4))


def test_culled_render_equals_every_ray_every_solid(render_fn):
    sc = _scene()
    d_fast, i_fast = render_fn(sc, K4, E4, H, W)
    ref = jax.jit(jax.vmap(R.render_camera, in_axes=(None, 0, 0, None, None)), static_argnums=(3, 4))
    d_ref, i_ref = ref(sc, K4, E4, H, W)
    np.testing.assert_array_equal(np.asarray(i_fast), np.asarray(i_ref))
    # float32 ray-solid roots lose digits to cancellation near grazing incidence, and XLA fixes
    # no order for the arithmetic of two differently fused programs: 2e-5 of the depth (20 um
    # at 1 m, 1/500 of the 1 % depth noise the scenarios simulate)
    np.testing.assert_allclose(np.asarray(d_fast), np.asarray(d_ref), rtol=2e-5, atol=1e-6)
    seen = set(np.unique(np.asarray(i_ref)).tolist())
    assert {1, 2, R.PLANE_ID_BASE}.issubset(seen), seen


def test_plane_depth_is_exact():
    h_ceiling, z_cam = 2.4, 0.03
    sc = R.Scene.make(Shapes.empty(1), np.array([[0, 0, 1.0]], np.float32), np.array([h_ceiling], np.float32))
    e = camera_pose([0.1, 0.2, z_cam], 0, 0)[None].astype(np.float32)  # straight up
    d, ids = jax.jit(R.render, static_argnums=(3, 4))(sc, K4[:1], e, H, W)
    np.testing.assert_allclose(np.asarray(d), h_ceiling - z_cam, atol=PLANE_TOL)
    assert np.all(np.asarray(ids) == R.PLANE_ID_BASE)
    # tilted camera: z along the optical axis of a plane point is (h - z_cam) / (axis . ray)
    e2 = camera_pose([0.0, 0.0, z_cam], 30, 25)[None].astype(np.float32)
    d2, _ = jax.jit(R.render, static_argnums=(3, 4))(sc, K4[:1], e2, H, W)
    pts = deproject_numpy(np.asarray(d2[0]), K4[0], e2[0])
    np.testing.assert_allclose(pts[:, 2], h_ceiling, atol=PLANE_TOL)


def test_sphere_points_deproject_onto_its_surface(render_fn):
    sc = _scene(with_hull=False, n_obj_spheres=1, seed=3)
    c, r = np.asarray(sc.shapes.sphere_center[0], np.float64), float(sc.shapes.sphere_radius[0])
    d, ids = render_fn(sc, K4, E4, H, W)
    n = 0
    for k in range(4):
        pts = deproject_numpy(np.asarray(d[k]), K4[k], E4[k])
        m = np.asarray(ids[k]).reshape(-1) == R.OBJECT_ID_BASE
        n += m.sum()
        np.testing.assert_allclose(np.linalg.norm(pts[m] - c, axis=1), r, atol=SURFACE_TOL)
    assert n >= 20


def test_no_recompilation_across_scenes_of_equal_capacity(render_fn):
    render_fn(_scene(seed=0), K4, E4, H, W)
    before = render_fn._cache_size()
    for seed in (1, 2, 3):
        jax.block_until_ready(render_fn(_scene(seed=seed), K4, E4, H, W))
    assert render_fn._cache_size() == before


def test_pad_and_concat_keep_shapes_and_name_overflow():
    s = _scene().shapes
    with pytest.raises(ValueError, match="sphere"):
        R.pad_shapes(s, dict(sphere=1))
    both = R.concat_shapes(s, R.pad_shapes(Shapes.empty(3), dict(sphere=1)))
    assert R.shape_counts(both)["sphere"] == R.shape_counts(s)["sphere"] + 1
    assert both.hull_normal.shape[1] == s.hull_normal.shape[1]


# ----- noise ----------------------------------------------------------------------------


NZ = (4, 60, 100)  # one image shape for every noise test: one compilation


@pytest.fixture(scope="module")
def noise_fn():
    return jax.jit(apply_noise)


def _ramp(lo, hi):
    return jnp.asarray(np.broadcast_to(np.linspace(lo, hi, NZ[2], dtype=np.float32), NZ))


def test_noise_sigma_is_one_percent_of_depth_and_dropout_rate(noise_fn):
    z = _ramp(0.5, 3.5)
    p = NoiseParams()
    noisy, clean = noise_fn(jax.random.key(0, impl="rbg"), z, p)
    noisy, clean, z = np.asarray(noisy), np.asarray(clean), np.asarray(z)
    valid = noisy > 0
    rel = (noisy[valid] - z[valid]) / z[valid]
    assert abs(np.std(rel) / float(p.sigma_rel) - 1) < NOISE_REL_TOL
    assert abs(np.mean(rel)) < 4 * float(p.sigma_rel) / np.sqrt(valid.sum())
    assert abs((1 - valid.mean()) - float(p.dropout)) < DROPOUT_TOL
    np.testing.assert_array_equal(clean, valid)  # no flying pixels by default


def test_noise_is_seeded_and_range_limited(noise_fn):
    z = _ramp(0.05, 4.5)
    k = jax.random.key(5, impl="rbg")
    a, _ = noise_fn(k, z, NoiseParams())
    b, _ = noise_fn(k, z, NoiseParams())
    c, _ = noise_fn(jax.random.key(6, impl="rbg"), z, NoiseParams())
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.any(np.asarray(a) != np.asarray(c))
    a = np.asarray(a)
    assert np.all((a == 0) | ((a >= 0.1) & (a <= 4.0)))
    assert np.all(a[..., :1] == 0)  # 5 cm is below the 0.1 m minimum range
    assert np.all(a[..., -1:] == 0)  # 4.5 m is beyond the 4 m maximum range


def test_flying_pixels_blend_at_depth_edges(noise_fn):
    z = np.full(NZ, 2.0, np.float32)
    z[..., :50] = 1.0  # a vertical depth edge between columns 49 and 50
    p = NoiseParams(sigma_rel=jnp.float32(0.0), dropout=jnp.float32(0.0), flying_prob=jnp.float32(1.0))
    noisy, clean = noise_fn(jax.random.key(1, impl="rbg"), jnp.asarray(z), p)
    noisy, clean = np.asarray(noisy), np.asarray(clean)
    edge_cols = [49, 50]
    assert np.all(~clean[..., edge_cols]) and np.all(clean[..., [0, 10, 70, 99]])
    assert np.all((noisy[..., edge_cols] >= 1.0) & (noisy[..., edge_cols] <= 2.0))
    np.testing.assert_array_equal(noisy[..., :49], 1.0)


# ----- the robot as the cameras see it (jaxtrack.sim.visual) ---------------------------

INSIDE_TOL = 1e-4  # m: the collision model encloses the meshes it was built from with 0.1 mm


def test_kdop_encloses_the_points_with_at_most_26_faces():
    from jaxtrack.robot.geometry import hull_data
    from jaxtrack.sim.visual import KDOP_DIRECTIONS, KDOP_PAD, kdop_vertices

    pts = RNG.normal(size=(300, 3)) * [0.05, 0.02, 0.2] + [0.1, -0.2, 0.3]
    h = hull_data(kdop_vertices(pts))
    assert len(h.normal) <= 26
    assert np.all(pts @ h.normal.T <= h.offset + 1e-9)  # encloses every point
    # tight: the support along each of the 26 directions is the points' own, plus the pad
    verts = kdop_vertices(pts)
    np.testing.assert_allclose(np.max(verts @ KDOP_DIRECTIONS.T, axis=0),
                               np.max(pts @ KDOP_DIRECTIONS.T, axis=0) + KDOP_PAD, atol=1e-9)


def _solid_surface(shapes, k_kind, i):
    """Surface points (P,3) of entry i of a posed Shapes' kind (cylinder or box)."""
    from jaxtrack.sim.scene import ObjectShape, surface_points

    if k_kind == "cylinder":
        a, b, r = (np.asarray(x[i], np.float64) for x in (shapes.cylinder_a, shapes.cylinder_b, shapes.cylinder_radius))
        z = (b - a) / np.linalg.norm(b - a)
        x = np.cross(z, [1.0, 0, 0] if abs(z[0]) < 0.9 else [0, 1.0, 0])
        x /= np.linalg.norm(x)
        rot = np.stack([x, np.cross(z, x), z], axis=1)
        shape = ObjectShape("cylinder", radius=float(r), length=float(np.linalg.norm(b - a)))
        return surface_points(shape, (0.5 * (a + b))[None], rot[None])[0]
    c, rot, h = (np.asarray(x[i], np.float64) for x in (shapes.box_center, shapes.box_rotation, shapes.box_half))
    return surface_points(ObjectShape("box", size=tuple(2 * h)), c[None], rot[None])[0]


def test_primitive_visual_model_differs_from_and_lies_inside_the_collision_model():
    import importlib

    from jaxtrack.robot import forward_kinematics, load_robot, robot_shapes
    from jaxtrack.sim.visual import load_render_robot

    sim = importlib.import_module("jaxtrack.sim.simulate")
    robot = load_robot("robolink_rl_dp5")
    drawn, info = load_render_robot({"urdf": ("shared:none.urdf", "builtin:robolink_rl_dp5_visual"),
                                     "geometry": "visual"}, robot)
    assert info["absent_candidates"] and info["kind"].startswith("visual primitives")
    assert drawn.joint_names == robot.joint_names and drawn.link_names[:6] == robot.link_names[:6]
    g, c = drawn.geometry, robot.geometry
    assert len(g.cylinder_link) > len(c.cylinder_link)  # hubs and tubes instead of boxes
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(robot.lower, -2.0), np.minimum(robot.upper, 2.0)
    for q in rng.uniform(lo, hi, size=(2, robot.num_joints)).astype(np.float32):
        s = robot_shapes(drawn, forward_kinematics(drawn, jnp.asarray(q)))
        pts = np.concatenate([_solid_surface(s, "cylinder", i) for i in range(len(g.cylinder_link))]
                             + [_solid_surface(s, "box", i) for i in range(len(g.box_link))])
        sd = sim.robot_clearance(robot, q[None], pts[None].astype(np.float32))[0]
        assert np.all(sd <= INSIDE_TOL)  # never outside the filter model
        assert np.mean(sd < -0.005) > 0.3  # but not its surface either


def test_render_robot_errors_name_the_key():
    from jaxtrack.robot import load_robot
    from jaxtrack.sim.scenarios import ScenarioError, parse_scenario
    from jaxtrack.sim.visual import load_render_robot

    with pytest.raises(ScenarioError, match="render_robot: none of the URDF candidates exists"):
        load_render_robot({"urdf": ("/no/such.urdf",), "geometry": "visual", "where": "x.yaml: render_robot: "},
                          load_robot("robolink_rl_dp5"))
    base = {"cameras": {"rig": [{"name": "c0", "position": [0, 0, 0.03]}]}}
    with pytest.raises(ScenarioError, match="render_robot.geometry"):
        parse_scenario(dict(base, render_robot={"urdf": "a.urdf", "geometry": "shiny"}))
    with pytest.raises(ScenarioError, match="render_robot: needs a robot"):
        parse_scenario(dict(base, robot=None, render_robot={"urdf": "a.urdf"}))
    with pytest.raises(ScenarioError, match=r"cameras.rig\[0\].rate"):
        parse_scenario(dict(base, fps=30, cameras={"rig": [{"name": "c0", "position": [0, 0, 0.03], "rate": 60}]}))
    with pytest.raises(ScenarioError, match=r"cameras.rig\[0\].dropouts"):
        parse_scenario(dict(base, cameras={"rig": [{"name": "c0", "position": [0, 0, 0.03], "dropouts": [[2, 1]]}]}))
