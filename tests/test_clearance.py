"""Per-track clearance: box-to-link distances against a trimesh oracle, inside jit and vmap;
coasting tracks keep a finite distance from their predicted box in the fused step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxtrack.robot import box_link_distances, forward_kinematics, load_robot, robot_shapes

SAMPLE = 0.001                       # m: oracle's sampling step on the box surface
ORACLE_TOL = SAMPLE * np.sqrt(0.5)   # m: the sampled oracle is at most this above the true minimum
ABOVE_TOL = 3e-4                     # m: ours may exceed the oracle by this (float32, projection)
SURFACE_TOL = 3e-4                   # m: robot closest point's distance to the link surface
Q = np.asarray([0.4, 0.3, -1.2, 0.5, 0.1], np.float32)


@pytest.fixture(scope="module")
def robot():
    return load_robot("robolink_rl_dp5")


def _link_parts(robot, T):
    """Per link, numpy signed-distance functions of its posed parts (boxes, capped
    cylinders): the oracle, written here independently of ``jaxtrack.robot.geometry``."""
    sh = jax.device_get(robot_shapes(robot, T))
    assert len(sh.sphere_id) == len(sh.capsule_id) == len(sh.hull_id) == 0, "oracle covers boxes/cylinders"
    parts = {}

    def box(c, R, h):
        def f(p):
            q = np.abs((p - c) @ R) - h
            return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        return f

    def cylinder(a, b, r):
        u = (b - a) / np.linalg.norm(b - a)
        c, half = (a + b) / 2, np.linalg.norm(b - a) / 2

        def f(p):
            t = (p - c) @ u
            x = np.linalg.norm((p - c) - t[:, None] * u, axis=1) - r
            y = np.abs(t) - half
            return np.hypot(np.maximum(x, 0), np.maximum(y, 0)) + np.minimum(np.maximum(x, y), 0)
        return f

    for c, R, h, i in zip(sh.box_center, sh.box_rotation, sh.box_half, sh.box_id):
        parts.setdefault(int(i), []).append(box(*(np.asarray(v, np.float64) for v in (c, R, h))))
    for a, b, r, i in zip(sh.cylinder_a, sh.cylinder_b, sh.cylinder_radius, sh.cylinder_id):
        parts.setdefault(int(i), []).append(cylinder(*(np.asarray(v, np.float64) for v in (a, b, r))))
    return parts


def _trimesh_parts(robot, T):
    """The same parts as trimesh meshes (a second, mesh-based oracle for a few points)."""
    sh = jax.device_get(robot_shapes(robot, T))
    meshes = {}
    for c, R, h, i in zip(sh.box_center, sh.box_rotation, sh.box_half, sh.box_id):
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, c
        meshes.setdefault(int(i), []).append(trimesh.creation.box(extents=2 * h, transform=M))
    for a, b, r, i in zip(sh.cylinder_a, sh.cylinder_b, sh.cylinder_radius, sh.cylinder_id):
        meshes.setdefault(int(i), []).append(trimesh.creation.cylinder(radius=r, segment=[a, b], sections=256))
    return meshes


def _box_surface(lo, hi, h=SAMPLE):
    out = []
    for ax in range(3):
        o = [a for a in range(3) if a != ax]
        u = np.append(np.arange(lo[o[0]], hi[o[0]], h), hi[o[0]])
        v = np.append(np.arange(lo[o[1]], hi[o[1]], h), hi[o[1]])
        U, V = np.meshgrid(u, v)
        for val in (lo[ax], hi[ax]):
            p = np.zeros((U.size, 3))
            p[:, o[0]], p[:, o[1]], p[:, ax] = U.ravel(), V.ravel(), val
            out.append(p)
    return np.concatenate(out)


def _oracle(parts, pts):
    return np.min([f(pts) for f in parts], axis=0)


def _boxes(robot, T, n, seed):
    rng = np.random.default_rng(seed)
    c = np.asarray(T)[rng.integers(1, 6, n), :3, 3] + rng.normal(size=(n, 3)) * 0.2
    half = rng.uniform(0.01, 0.08, (n, 3))
    return (c - half).astype(np.float32), (c + half).astype(np.float32)


def test_box_link_distances_match_trimesh_oracle(robot):
    T = forward_kinematics(robot, Q)
    lo, hi = _boxes(robot, T, 5, seed=3)
    d, p_obj, p_rob = jax.jit(box_link_distances)(robot, T, lo, hi)
    d, p_obj, p_rob = map(np.asarray, (d, p_obj, p_rob))
    parts = _link_parts(robot, T)
    meshes = _trimesh_parts(robot, T)
    for k in range(robot.num_links):
        if k not in parts:
            assert np.all(np.isinf(d[:, k])), "links without geometry are infinitely far"
    checked = 0
    for m in range(5):
        surf = _box_surface(lo[m].astype(np.float64), hi[m].astype(np.float64))
        for link, fs in parts.items():
            if d[m, link] <= 0.005:
                continue  # overlapping: the sampled-surface oracle does not apply
            oracle = _oracle(fs, surf).min()
            assert -ORACLE_TOL - 1e-6 <= d[m, link] - oracle <= ABOVE_TOL, (m, link, d[m, link], oracle)
            # closest points: on the box, on the link surface, as far apart as the distance
            assert np.all(p_obj[m, link] >= lo[m] - 1e-6) and np.all(p_obj[m, link] <= hi[m] + 1e-6)
            assert abs(_oracle(fs, p_rob[m, link][None].astype(np.float64))[0]) <= SURFACE_TOL
            np.testing.assert_allclose(np.linalg.norm(p_obj[m, link] - p_rob[m, link]), d[m, link], atol=SURFACE_TOL)
            checked += 1
            if checked % 7 == 0:  # trimesh agrees with the numpy solids at the object's closest point
                near = min(trimesh.proximity.closest_point(mm, p_obj[m, link][None])[1][0] for mm in meshes[link])
                assert abs(near - d[m, link]) <= ABOVE_TOL + 1e-4
    assert checked >= 20


def test_box_link_distances_vmap_and_overlap(robot):
    """vmap over joint configurations equals the loop; a box through a link is negative;
    a point-sized box equals the point's per-link SDF (``link_distances``)."""
    from jaxtrack.robot import link_distances

    qs = jnp.stack([jnp.asarray(Q), jnp.asarray(Q) * 0.5])
    Ts = jax.vmap(lambda q: forward_kinematics(robot, q))(qs)
    lo, hi = _boxes(robot, Ts[0], 4, seed=5)
    f = jax.jit(box_link_distances)
    dv = jax.vmap(f, (None, 0, None, None))(robot, Ts, lo, hi)[0]
    for i in range(2):
        np.testing.assert_allclose(dv[i], f(robot, Ts[i], lo, hi)[0], atol=1e-6)
    T = np.asarray(Ts[0])
    c = T[2, :3, 3].astype(np.float32)
    d = np.asarray(f(robot, Ts[0], (c - 0.05)[None], (c + 0.05)[None])[0])
    assert d[0, 2] < 0
    p = lo[:1]
    np.testing.assert_allclose(f(robot, Ts[0], p, p)[0], link_distances(robot, Ts[0], p), atol=1e-6)


#: the occlusion scenario's ball is hidden from every camera by the arm at about t = 3 s
#: (ticks 126-144 at 45 fps); 60 ticks from 2.3 s see it confirmed, coasting and back
OCCLUSION_WINDOW = dict(first=104, frames=60)


def test_coasting_tracks_keep_a_finite_distance_in_the_step(robot):
    """The occlusion scenario's window around the ball's hiding, through the fused step
    (lax.scan): every alive track has a finite robot_distance and nearest link; coasting ones
    equal their box's link minimum."""
    from jaxtrack import Tracker, sim

    # at the short scenario runs' image size and chunk (test_sim_scenarios: SMALL, CHUNK):
    # fewer pixels to render and track
    rec = sim.simulate(sim.load_scenario("occlusion", image_size=(96, 72)), robot=robot, progress=False, chunk=10,
                       **OCCLUSION_WINDOW)
    tracker = Tracker.from_config("default", robot=robot, num_cameras=rec.depth.shape[1],
                                  image_height=rec.depth.shape[2], image_width=rec.depth.shape[3])
    _, outs = tracker.run(tracker.init(), rec.stacked())
    tr = jax.device_get(outs.tracks)
    alive = tr.id >= 0
    assert alive.sum() > 40
    assert np.all(np.isfinite(tr.robot_distance[alive]))
    assert np.all(tr.nearest_link[alive] >= 0)
    coast = alive & (tr.cluster < 0)
    assert coast.sum() > 0, "the arm hides the ball in this window"
    np.testing.assert_allclose(tr.robot_distance[coast], tr.link_distance[coast].min(axis=-1), atol=1e-6)
    gap = np.linalg.norm(tr.point_object - tr.point_robot, axis=-1)
    pos = alive & (tr.link_distance.min(axis=-1) > 0)
    np.testing.assert_allclose(gap[pos], tr.link_distance[pos].min(axis=-1), atol=SURFACE_TOL)
