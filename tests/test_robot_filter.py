"""Self-filter: jit/vmap equal eager, margin sweeps compile once, culling is exact where it
matters, link distances; the built-in robot encloses the real collision meshes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from conftest import shared_path
from jaxtrack.robot import (
    DistanceOptions,
    forward_kinematics,
    link_distances,
    load_robot,
    robot_signed_distance,
    self_filter,
)

ENCLOSURE_TOL = 1e-5   # m: every real mesh vertex must be inside its link's primitives
EXACT_TOL = 1e-6       # m: culled and dense evaluations are the same arithmetic
N = 2048
Q = np.asarray([0.4, 0.3, -1.2, 0.5, 0.1], np.float32)
REAL = ("robots", "igus_robolink_rl_dp_5", "igus_robolink_rl_dp_5.urdf")


@pytest.fixture(scope="module")
def builtin():
    return load_robot("robolink_rl_dp5")


@pytest.fixture(scope="module")
def real():
    return load_robot(shared_path(*REAL))


def _points(robot, n=N, seed=0):
    """Half the points within a few cm of the posed robot, half anywhere in the workspace."""
    rng = np.random.default_rng(seed)
    T = np.asarray(forward_kinematics(robot, Q))
    centers = T[rng.integers(1, 6, n // 2), :3, 3]
    near = centers + rng.normal(size=(n // 2, 3)) * 0.08
    far = rng.uniform([-1.0, -1.0, -0.1], [1.0, 1.0, 1.5], (n - n // 2, 3))
    return jnp.asarray(np.concatenate([near, far]), jnp.float32), jnp.asarray(T)


_filter = jax.jit(self_filter, static_argnames="options")
_link_distances = jax.jit(link_distances)


def test_self_filter_jit_and_vmap_equal_eager(builtin):
    pts, T = _points(builtin)
    valid = jnp.asarray(np.random.default_rng(1).random(N) > 0.1)
    keep_e, sdf_e = self_filter(builtin, T, pts, valid, 0.02, 1.0)
    keep_j, sdf_j = _filter(builtin, T, pts, valid, 0.02, 1.0)
    np.testing.assert_array_equal(keep_e, keep_j)
    np.testing.assert_allclose(sdf_e, sdf_j, atol=1e-6)
    assert np.all(np.asarray(keep_e) == (np.asarray(valid) & (np.asarray(sdf_e) > 0.02)))
    assert 0 < np.count_nonzero(~np.asarray(keep_e) & np.asarray(valid)) < N // 2
    # vmap over margins, per-link scales and joint configurations
    margins = jnp.linspace(0.0, 0.07, 8)
    keeps, _ = jax.vmap(_filter, (None, None, None, None, 0, None))(builtin, T, pts, valid, margins, 1.0)
    for m, k in zip(margins, keeps):
        np.testing.assert_array_equal(k, np.asarray(valid) & (np.asarray(sdf_e) > np.asarray(m)))
    scales = jnp.stack([jnp.ones(builtin.num_links), jnp.full(builtin.num_links, 1.2)])
    _, sdfs = jax.vmap(_filter, (None, None, None, None, None, 0))(builtin, T, pts, valid, 0.02, scales)
    np.testing.assert_allclose(sdfs[1], _filter(builtin, T, pts, valid, 0.02, scales[1])[1], atol=1e-6)
    # scaling law about the link frames: with all links at the origin, sdf_s(p) = s * sdf(p / s)
    eye = jnp.tile(jnp.eye(4, dtype=jnp.float32), (builtin.num_links, 1, 1))
    np.testing.assert_allclose(_filter(builtin, eye, pts, valid, 0.0, 1.2)[1],
                               1.2 * _filter(builtin, eye, pts / 1.2, valid, 0.0, 1.0)[1], atol=2e-6)


def test_margin_sweep_compiles_once(builtin):
    pts, T = _points(builtin)
    valid = jnp.ones(N, bool)
    traces = []

    def f(robot, T, p, v, m, s):
        traces.append(1)
        return self_filter(robot, T, p, v, m, s)

    jf = jax.jit(f)
    removed = []
    for m in np.linspace(0.0, 0.07, 8, dtype=np.float32):
        keep, _ = jf(builtin, T, pts, valid, m, np.float32(1.0))
        removed.append(int(np.count_nonzero(~np.asarray(keep))))
    assert len(traces) == 1 and jf._cache_size() == 1
    assert removed == sorted(removed) and removed[-1] > removed[0]
    traces.clear()
    jax.jit(jax.vmap(f, (None, None, None, None, 0, None)))(builtin, T, pts, valid,
                                                            jnp.linspace(0, 0.07, 8), 1.0)
    assert len(traces) == 1


@pytest.mark.parametrize("margin", [0.0, 0.02, 0.1])
def test_culled_equals_dense_near_the_robot(real, margin):
    """The mesh model culls far points: keep masks are identical, distances are identical
    within margin + band and lower bounds beyond. capacity=64 forces many culling rounds."""
    from jaxtrack.robot.filter import EXACT_BAND

    assert real.geometry.needs_culling
    pts, T = _points(real, seed=2)
    valid = jnp.ones(N, bool)
    k_c, d_c = _filter(real, T, pts, valid, margin, 1.0, options=DistanceOptions(strategy="auto", capacity=64))
    k_d, d_d = _filter(real, T, pts, valid, margin, 1.0, options=DistanceOptions(strategy="dense"))
    np.testing.assert_array_equal(k_c, k_d)
    d_c, d_d = np.asarray(d_c), np.asarray(d_d)
    near = d_d <= margin + EXACT_BAND
    assert near.sum() > 200
    np.testing.assert_allclose(d_c[near], d_d[near], atol=EXACT_TOL)
    assert np.all(d_c <= d_d + EXACT_TOL)


def test_link_distances_and_robot_signed_distance(builtin):
    pts, T = _points(builtin, seed=4)
    ld = np.asarray(_link_distances(builtin, T, pts))
    assert ld.shape == (N, builtin.num_links)
    sdf = np.asarray(robot_signed_distance(builtin, T, pts))
    np.testing.assert_allclose(ld.min(axis=1), sdf, atol=1e-6)
    assert np.all(np.isinf(ld[:, builtin.link_index("tool0")]))  # no geometry on tool0
    np.testing.assert_allclose(robot_signed_distance(builtin, T, pts, margin=0.05), sdf - 0.05, atol=1e-6)
    # per-link scale only moves that link's distances
    s = np.ones(builtin.num_links, np.float32)
    s[builtin.link_index("link_2")] = 1.3
    ld2 = np.asarray(_link_distances(builtin, T, pts, scale=s))
    other = [i for i in range(builtin.num_links) if i != builtin.link_index("link_2")]
    np.testing.assert_allclose(ld2[:, other], ld[:, other], atol=1e-6)
    assert np.all(ld2[:, builtin.link_index("link_2")] <= ld[:, builtin.link_index("link_2")] + 1e-6)
    with pytest.raises(ValueError, match="scale"):
        link_distances(builtin, T, pts, scale=np.ones(3, np.float32))


def test_robot_without_geometry_is_infinitely_far(tmp_path):
    p = tmp_path / "bare.urdf"
    p.write_text('<robot name="bare"><link name="a"/><link name="b"/>'
                 '<joint name="j" type="continuous"><parent link="a"/><child link="b"/>'
                 '<axis xyz="0 0 1"/></joint></robot>')
    robot = load_robot(p)
    T = forward_kinematics(robot, np.zeros(1, np.float32))
    pts = jnp.zeros((5, 3), jnp.float32)
    assert np.all(np.isinf(robot_signed_distance(robot, T, pts)))
    keep, _ = self_filter(robot, T, pts, jnp.ones(5, bool), 0.02, 1.0)
    assert np.all(keep)


def test_builtin_encloses_real_collision_meshes(builtin, real):
    """Every vertex of the real Joint*Coll.dae lies inside its link's primitives, and the
    primitives add little volume (printed with -s)."""
    eye = jnp.tile(jnp.eye(4, dtype=jnp.float32), (builtin.num_links, 1, 1))
    meshes = {0: "Joint0Coll", 1: "Joint1Coll", 2: "Joint2Coll", 3: "Joint3Coll", 4: "Joint4Coll",
              5: "Joint5Coll"}
    total_mesh = total_prim = 0.0
    rng = np.random.default_rng(0)
    print("\nbuilt-in robolink_rl_dp5 primitives vs real collision meshes:")
    for link, name in meshes.items():
        mesh = trimesh.load(shared_path("robots", "igus_robolink_rl_dp_5", "meshes", name + ".dae"), force="mesh")
        v = np.zeros((1024, 3), np.float32)  # padded: one compilation for every mesh
        v[: len(mesh.vertices)] = mesh.vertices
        v[len(mesh.vertices):] = mesh.vertices[0]
        d = np.asarray(_link_distances(builtin, eye, jnp.asarray(v)))[:, link]
        assert d.max() <= ENCLOSURE_TOL, f"{name}: vertex {d.max():.2e} m outside the primitives"
        # primitives' volume by Monte Carlo in their bounding box (unions may overlap)
        lo = mesh.bounds[0] - 0.01
        hi = mesh.bounds[1] + 0.01
        samples = rng.uniform(lo, hi, (100_000, 3))
        inside = np.asarray(_link_distances(builtin, eye, jnp.asarray(samples, jnp.float32)))[:, link] <= 0
        prim = inside.mean() * np.prod(hi - lo)
        total_mesh += mesh.volume
        total_prim += prim
        print(f"  {name}: mesh {mesh.volume * 1e6:8.1f} cm3, primitives {prim * 1e6:8.1f} cm3 "
              f"(+{100 * (prim / mesh.volume - 1):.0f}%)")
        assert prim / mesh.volume < 1.5
    print(f"  total: mesh {total_mesh * 1e6:.0f} cm3, primitives {total_prim * 1e6:.0f} cm3 "
          f"(+{100 * (total_prim / total_mesh - 1):.1f}%)")
    assert total_prim / total_mesh < 1.25


def test_per_camera_posing_equals_each_block_filtered_at_its_own_joints(builtin):
    """``self_filter_per_camera``: camera c's pixel block against the robot at camera_joints[c],
    the cloud tail at the frame's joints; oracle: ``self_filter`` per block. Under jit and vmap."""
    from jaxtrack.robot.filter import self_filter_per_camera

    pts, _ = _points(builtin, n=3 * 512 + 256)
    valid = jnp.ones(pts.shape[0], bool)
    qs = jnp.asarray(np.stack([Q, Q + 0.3, Q - 0.2]), jnp.float32)
    q_frame = jnp.asarray(Q + 0.1, jnp.float32)
    fn = jax.jit(lambda cq, q, p, v, m: self_filter_per_camera(builtin, cq, q, p, v, m, 1.0, num_depth_points=1536))
    keep, sdf = fn(qs, q_frame, pts, valid, 0.02)
    want_k, want_s = [], []
    for c in range(3):
        k, s = self_filter(builtin, forward_kinematics(builtin, qs[c]), pts[c * 512:(c + 1) * 512],
                           valid[c * 512:(c + 1) * 512], 0.02, 1.0)
        want_k.append(k)
        want_s.append(s)
    k, s = self_filter(builtin, forward_kinematics(builtin, q_frame), pts[1536:], valid[1536:], 0.02, 1.0)
    np.testing.assert_array_equal(keep, np.concatenate(want_k + [k]))
    np.testing.assert_allclose(sdf, np.concatenate(want_s + [s]), atol=EXACT_TOL)
    # posing at other joints removes other points (the test can fail)
    assert np.any(np.asarray(keep[:512]) != np.asarray(self_filter(builtin, forward_kinematics(builtin, q_frame),
                                                                     pts[:512], valid[:512], 0.02, 1.0)[0]))
    margins = jnp.asarray([0.0, 0.05])
    keeps, _ = jax.vmap(fn, (None, None, None, None, 0))(qs, q_frame, pts, valid, margins)
    for m, kk in zip(margins, keeps):
        np.testing.assert_array_equal(kk, np.asarray(fn(qs, q_frame, pts, valid, m)[0]))
