"""jaxtrack.reference: numpy SDFs vs trimesh, single linkage vs scipy.ndimage.label, and the
whole reference pipeline on small synthetic scenes (tracks, velocities vs filterpy, life cycle)."""

import dataclasses

import numpy as np
import pytest
import scipy.ndimage
import trimesh

from conftest import PAPER_CONFIG, PAPER_PARAMS
from jaxtrack import Config, Frame, GroundTruth, Shapes
from jaxtrack.cameras import deproject_numpy
from jaxtrack.metrics import Counting, evaluate
from jaxtrack.reference import (
    HULL_EXACT_BAND,
    LINKAGE_FACTOR,
    KalmanCV,
    ReferenceTracker,
    algorithm1,
    hull_exact_distance,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_halfspaces,
    sdf_sphere,
    shapes_signed_distance_numpy,
    single_linkage_labels,
    stack_track_tables,
)

MESH_TOL = 2e-3      # m: tessellation error of the trimesh meshes (radius 0.1 m, fine meshes)
EXACT_TOL = 1e-9     # m: box and hull faces (flat, exact in the mesh)
KF_TOL = 1e-9        # reference filter vs filterpy (both float64)
VEL_TOL = 0.02       # m/s: KF velocity of a noise-free constant-velocity blob after 1 s
DT = 1.0 / 45.0


def _rot(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def _mesh_sdf(mesh, pts):
    return -trimesh.proximity.signed_distance(mesh, pts)  # trimesh: positive inside


def _probe(seed, n=150, scale=0.35):
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 3)) + np.array([0.1, -0.2, 0.3])


# ------------------------------------------------------------------ SDFs vs trimesh

def test_sdf_sphere_capsule_cylinder_box_match_trimesh():
    pts = _probe(0)
    c = np.array([0.1, -0.2, 0.3])
    sph = trimesh.creation.icosphere(subdivisions=5, radius=0.1).apply_translation(c)
    np.testing.assert_allclose(sdf_sphere(pts, c[None], [0.1])[:, 0], _mesh_sdf(sph, pts), atol=MESH_TOL)

    R = _rot(1)
    a, b = c - 0.15 * R[:, 2], c + 0.15 * R[:, 2]
    tf = np.eye(4)
    tf[:3, :3], tf[:3, 3] = R, c
    cap = trimesh.creation.capsule(height=0.3, radius=0.1, count=[64, 64], transform=tf)
    np.testing.assert_allclose(sdf_capsule(pts, a[None], b[None], [0.1])[:, 0], _mesh_sdf(cap, pts), atol=MESH_TOL)

    cyl = trimesh.creation.cylinder(radius=0.1, segment=[a, b], sections=256)
    np.testing.assert_allclose(sdf_cylinder(pts, a[None], b[None], [0.1])[:, 0], _mesh_sdf(cyl, pts), atol=MESH_TOL)

    half = np.array([0.2, 0.1, 0.05])
    box = trimesh.creation.box(extents=2 * half, transform=tf)
    np.testing.assert_allclose(sdf_box(pts, c[None], R[None], half[None])[:, 0], _mesh_sdf(box, pts), atol=EXACT_TOL)


def test_sdf_halfspaces_hull_exact_inside_lower_bound_outside():
    rng = np.random.default_rng(3)
    hull = trimesh.convex.convex_hull(rng.normal(size=(30, 3)) * 0.2 + [0.1, -0.2, 0.3])
    normal = hull.face_normals[None]
    offset = np.einsum("fi,fi->f", hull.face_normals, hull.triangles[:, 0])[None]
    pts = _probe(4, n=300)
    ours = sdf_halfspaces(pts, normal, offset)[:, 0]
    ref = _mesh_sdf(hull, pts)
    inside = ref < 0
    assert inside.sum() > 20 and (~inside).sum() > 20
    np.testing.assert_allclose(ours[inside], ref[inside], atol=1e-7)
    assert np.all(ours[~inside] <= ref[~inside] + 1e-7)           # a lower bound outside
    # exact outside where the nearest feature is a face: straight out from face centres
    out = hull.triangles_center + 0.05 * hull.face_normals
    face_region = np.abs(_mesh_sdf(hull, out) - 0.05) < 1e-7
    np.testing.assert_allclose(sdf_halfspaces(out[face_region], normal, offset)[:, 0], 0.05, atol=1e-7)
    # the exact exterior distance recovers trimesh's everywhere outside
    far = ~inside
    np.testing.assert_allclose(hull_exact_distance(pts[far], normal[0], offset[0]), ref[far], atol=1e-7)
    np.testing.assert_allclose(shapes_signed_distance_numpy(_hull_shapes(normal, offset), pts),
                               np.where(inside | (ours > HULL_EXACT_BAND), ours, ref), atol=1e-7)
    # padded faces (normal 0, offset 1e9) change nothing
    pad_n = np.concatenate([normal, np.zeros((1, 3, 3))], axis=1)
    pad_o = np.concatenate([offset, np.full((1, 3), 1e9)], axis=1)
    np.testing.assert_array_equal(sdf_halfspaces(pts, pad_n, pad_o), sdf_halfspaces(pts, normal, offset))


def _hull_shapes(normal, offset):
    return dataclasses.replace(Shapes.empty(normal.shape[1]), hull_normal=normal, hull_offset=offset,
                               hull_id=np.zeros(len(normal), np.int32))


def _shapes(sphere=(), capsule=()):
    s = Shapes.empty()
    kw = {}
    if sphere:
        kw.update(sphere_center=np.array([c for c, _ in sphere], np.float32),
                  sphere_radius=np.array([r for _, r in sphere], np.float32),
                  sphere_id=np.arange(len(sphere), dtype=np.int32))
    if capsule:
        kw.update(capsule_a=np.array([a for a, _, _ in capsule], np.float32),
                  capsule_b=np.array([b for _, b, _ in capsule], np.float32),
                  capsule_radius=np.array([r for _, _, r in capsule], np.float32),
                  capsule_id=np.arange(len(capsule), dtype=np.int32))
    return dataclasses.replace(s, **kw)


def test_shapes_signed_distance_is_min_over_kinds_and_inf_when_empty():
    pts = _probe(5)
    assert np.all(np.isinf(shapes_signed_distance_numpy(Shapes.empty(), pts)))
    s = _shapes(sphere=[((0, 0, 0.3), 0.1)], capsule=[((0.2, 0, 0), (0.2, 0, 0.5), 0.05)])
    exp = np.minimum(sdf_sphere(pts, [[0, 0, 0.3]], [0.1])[:, 0],
                     sdf_capsule(pts, [[0.2, 0, 0]], [[0.2, 0, 0.5]], [0.05])[:, 0])
    np.testing.assert_allclose(shapes_signed_distance_numpy(s, pts), exp, atol=1e-6)


def _robot_api(*names):
    """The robot helper's module, skipping until the named functions exist."""
    robot_mod = pytest.importorskip("jaxtrack.robot", reason="jaxtrack.robot not built yet")
    geometry = pytest.importorskip("jaxtrack.robot.geometry", reason="jaxtrack.robot.geometry not built yet")
    missing = [n for n in names if not hasattr(robot_mod, n) and not hasattr(geometry, n)]
    if missing:
        pytest.skip(f"jaxtrack.robot does not provide {missing} yet")
    return robot_mod, geometry


def _all_kinds_shapes():
    R = _rot(8)
    rng = np.random.default_rng(9)
    hull = trimesh.convex.convex_hull(rng.normal(size=(20, 3)) * 0.1 + [-0.3, 0.2, 0.5])
    s = _shapes(sphere=[((0, 0, 0.3), 0.1)], capsule=[((0.2, 0, 0), (0.2, 0, 0.5), 0.05)])
    return dataclasses.replace(
        s,
        cylinder_a=np.array([[0.0, 0.3, 0.1]], np.float32), cylinder_b=np.array([[0.1, 0.4, 0.4]], np.float32),
        cylinder_radius=np.array([0.06], np.float32), cylinder_id=np.array([2], np.int32),
        box_center=np.array([[-0.2, -0.2, 0.2]], np.float32), box_rotation=R[None].astype(np.float32),
        box_half=np.array([[0.1, 0.05, 0.08]], np.float32), box_id=np.array([3], np.int32),
        hull_normal=hull.face_normals[None].astype(np.float32),
        hull_offset=np.einsum("fi,fi->f", hull.face_normals, hull.triangles[:, 0])[None].astype(np.float32),
        hull_id=np.array([4], np.int32))


def test_numpy_sdf_agrees_with_robot_geometry_when_present():
    _, geometry = _robot_api("shapes_signed_distance")
    shapes = _all_kinds_shapes()
    pts = np.random.default_rng(10).uniform([-0.5, -0.5, -0.1], [0.5, 0.6, 0.8], (3000, 3)).astype(np.float32)
    ours = shapes_signed_distance_numpy(shapes, pts, exact_hulls=False)  # Shapes-only: plane bound
    theirs = np.asarray(geometry.shapes_signed_distance(shapes, pts))
    np.testing.assert_allclose(ours, theirs, atol=1e-5)


def test_numpy_sdf_of_posed_builtin_robot_when_present():
    robot_mod, geometry = _robot_api("load_robot", "forward_kinematics", "robot_shapes", "robot_signed_distance")
    robot = robot_mod.load_robot("robolink_rl_dp5")
    q = 0.5 * (np.asarray(robot.lower) + np.asarray(robot.upper))
    tf = robot_mod.forward_kinematics(robot, q)
    shapes = robot_mod.robot_shapes(robot, tf)
    if not len(np.asarray(shapes.hull_id)) + len(np.asarray(shapes.capsule_id)) + len(np.asarray(shapes.box_id)):
        pytest.skip("the built-in robot has no analytic geometry yet")
    pts = np.random.default_rng(6).uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0], (2000, 3)).astype(np.float32)
    ours = shapes_signed_distance_numpy(shapes, pts)
    theirs = np.asarray(robot_mod.robot_signed_distance(robot, tf, pts))
    np.testing.assert_allclose(ours, theirs, atol=1e-5)


# ------------------------------------------------------------------ clustering vs ndimage

def _partition_equal(a, b):
    """Same partition up to relabelling (a, b: (V,) labels)."""
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def _grids():
    rng = np.random.default_rng(7)
    out = [rng.random((12, 12, 10)) < d for d in (0.05, 0.15, 0.3)]
    snake = np.zeros((9, 9, 9), bool)
    for z in range(0, 9, 2):       # layers of serpentine rows linked diagonally
        for y in range(0, 9, 2):
            snake[:, y, z] = True
    spiral = np.zeros((11, 11, 3), bool)
    x, y, dx, dy = 5, 5, 1, 0
    for step in range(1, 10):      # a diagonal-step spiral in one layer
        for _ in range(step):
            spiral[x, y, 1] = True
            x, y = x + dx, y + dy
            spiral[x, y, 1] = True
        dx, dy = -dy, dx
    touching = np.zeros((10, 10, 10), bool)
    touching[1:4, 1:4, 1:4] = True
    touching[4:7, 4:7, 4:7] = True  # touches the first only at a corner: 26- but not 6-connected
    touching[8:10, 0:2, 0:2] = True  # separated by one empty voxel
    single = np.zeros((5, 5, 5), bool)
    single[2, 3, 1] = True
    pair = np.zeros((5, 5, 5), bool)
    pair[0, 0, 0] = pair[2, 0, 0] = True  # 2 voxels apart: distinct clusters
    return out + [snake, spiral, touching, single, pair, np.ones((6, 5, 4), bool)]


@pytest.mark.parametrize("grid", _grids())
def test_single_linkage_partition_equals_ndimage_label(grid):
    voxel = 0.05
    idx = np.argwhere(grid)
    centres = (idx + 0.5) * voxel + np.array([-2.0, -2.0, -0.5])
    ours = single_linkage_labels(centres, voxel)
    lab, n = scipy.ndimage.label(grid, structure=np.ones((3, 3, 3)))
    ref = lab[tuple(idx.T)]
    assert len(set(ours.tolist())) == n
    assert _partition_equal(ours, ref)


def test_linkage_threshold_between_26_neighbour_and_next_distance():
    assert np.sqrt(3) < LINKAGE_FACTOR < 2.0


# ------------------------------------------------------------------ the pipeline

def _lattice(center, size=(0.12, 0.12, 0.12), step=0.02):
    axes = [np.arange(-s / 2, s / 2 + 1e-9, step) for s in size]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g + np.asarray(center, np.float64)


BLOBS = [  # (start centre, velocity, size): the first is the largest
    (np.array([-0.6, 0.4, 1.0]), np.array([0.5, 0.0, 0.0]), (0.16, 0.16, 0.16)),
    (np.array([0.6, -0.5, 0.8]), np.array([0.0, -0.3, 0.2]), (0.12, 0.12, 0.12)),
]


def _frame(t, blobs=BLOBS, extra=None, n_cap=1500):
    pts = [_lattice(c + v * t, size) for c, v, size in blobs]
    if extra is not None:
        pts.append(extra)
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    out = np.zeros((n_cap, 3), np.float32)
    valid = np.zeros(n_cap, bool)
    out[:len(pts)], valid[:len(pts)] = pts, True
    out[len(pts):] = np.nan  # padding garbage must be ignored
    return Frame(stamp=np.float32(t), joints=np.zeros(0, np.float32), points=out, valid=valid)


def _config(**kw):
    base = dict(num_cameras=0, max_points=1500, volume_mode="bbox", max_tracks=8, max_clusters=8)
    base.update(kw)
    return Config(**{**PAPER_CONFIG, **base})


@pytest.fixture(scope="module")
def blob_run():
    cfg = _config(assignment="greedy")
    ref = ReferenceTracker(cfg, PAPER_PARAMS)
    res = ref.run([_frame(i * DT) for i in range(50)])
    return cfg, res


def test_reference_tracks_two_blobs_with_velocity(blob_run):
    cfg, res = blob_run
    last = res[-1]
    np.testing.assert_array_equal(last["tracks"]["ids"], [0, 1])   # largest born first
    assert all(r["counts"]["tracks_born"] == 0 for r in res[1:])
    assert all(r["counts"]["matched"] == 2 for r in res[1:])
    for k, (c, v, size) in enumerate(BLOBS):
        np.testing.assert_allclose(last["tracks"]["velocities"][k], v, atol=VEL_TOL)
        assert last["tracks"]["n"][k] == len(_lattice(c, size))
        np.testing.assert_allclose(last["clusters"]["centroids"][k], c + v * 49 * DT, atol=1e-9)
    assert list(last["tracks"]["has_velocity"]) == [True, True]
    assert not res[0]["tracks"]["has_velocity"].any() and res[1]["tracks"]["has_velocity"].all()


def test_reference_filter_equals_filterpy(blob_run):
    from filterpy.kalman import KalmanFilter

    cfg, res = blob_run
    p = PAPER_PARAMS
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.diag(np.asarray(p.get("r_diag"), np.float64))
    kf.x = np.concatenate([res[0]["clusters"]["centroids"][0], np.zeros(3)])
    kf.P = np.diag([float(p.get("p0_pos"))] * 3 + [float(p.get("p0_vel"))] * 3)
    for r0, r in zip(res[:-1], res[1:]):
        dt = r["stamp"] - r0["stamp"]
        kf.F = np.eye(6)
        kf.F[:3, 3:] = dt * np.eye(3)
        kf.Q = np.diag(np.asarray(p.get("q_diag"), np.float64)) * dt / float(p.get("dt_nominal"))
        kf.predict()
        kf.update(r["clusters"]["centroids"][0])
        np.testing.assert_allclose(r["tracks"]["positions"][0], kf.x[:3], atol=KF_TOL)
        np.testing.assert_allclose(r["tracks"]["velocities"][0], kf.x[3:], atol=KF_TOL)


def test_reference_scores_perfectly_against_ground_truth(blob_run):
    cfg, res = blob_run
    T = len(res)
    stamps = np.array([r["stamp"] for r in res])
    center = np.stack([[c + v * t for c, v, _ in BLOBS] for t in stamps])
    truth = GroundTruth(ids=np.array([10, 20]), names=("big", "small"), center=center, visible_centroid=center,
                        velocity=np.broadcast_to(np.stack([v for _, v, _ in BLOBS]), (T, 2, 3)).copy(),
                        n_visible=np.full((T, 2), 300), present=np.ones((T, 2), bool))
    table = stack_track_tables(res, cfg.max_tracks)
    assert table.id.shape == (T, cfg.max_tracks)
    # the paper's convention: every registered cluster counts from its first frame
    r = evaluate(truth, table, stamps, settle=0.5, counting=Counting(include_tentative=True))
    assert (r["mota"], r["idf1"], r["num_switches"], r["num_false_positives"]) == (1.0, 1.0, 0, 0)
    assert r["velocity_rmse"] < VEL_TOL


def test_reference_life_cycle_death_and_new_ids():
    """A blob hidden for 3 frames (max_coast = 3.5 periods) keeps its track; hidden one frame
    longer, the track dies and the blob comes back under a new id."""
    p = PAPER_PARAMS.replace(max_coast=3.5 * DT, max_coast_tentative=3.5 * DT)
    blob = [BLOBS[0]]
    for hidden, same_id in ((3, True), (4, False)):
        ref = ReferenceTracker(_config(), p)
        frames = [_frame(i * DT, blobs=blob if not (5 <= i < 5 + hidden) else []) for i in range(12)]
        res = ref.run(frames)
        assert list(res[-1]["tracks"]["ids"]) == ([0] if same_id else [1])
        if not same_id:
            assert res[5 + 3]["counts"]["tracks_died"] == 1 and res[5 + 3]["counts"]["tracks_alive"] == 0
    # coasting track keeps predicting along its velocity: matched again after the gap
    assert res[-1]["tracks"]["hits"][0] == 12 - (5 + 4)


def test_reference_cuts_noise_and_capacities():
    noise = _lattice([0.0, 0.0, 1.5], size=(0.04, 0.04, 0.0))   # 9 points < min_cluster_points
    above = _lattice([0.0, 0.0, 2.3], size=(0.1, 0.1, 0.0))     # above the ceiling crop
    robot_blob = _lattice([0.0, 0.8, 0.6], size=(0.1, 0.1, 0.1))
    f = _frame(0.0, extra=np.concatenate([noise, above, robot_blob]))
    shapes = _shapes(sphere=[((0.0, 0.8, 0.6), 0.1)])           # covers robot_blob
    ref = ReferenceTracker(_config(max_tracks=1, max_clusters=8), PAPER_PARAMS, shapes_fn=lambda q: shapes)
    r = ref.step(f)
    c = r["counts"]
    n_blobs = sum(len(_lattice(b[0], b[2])) for b in BLOBS)
    assert c["points_in"] == 1500 and c["invalid"] == 1500 - (n_blobs + len(noise) + len(above) + len(robot_blob))
    assert c["outside_crop"] == len(above) and c["on_robot"] == len(robot_blob)
    assert c["noise"] == len(noise) and c["clusters"] == 2 and c["clustered"] == n_blobs
    assert (c["tracks_born"], c["tracks_dropped"]) == (1, 1)      # M = 1
    assert np.isfinite(r["clusters"]["robot_distance"]).all()
    d_small = np.linalg.norm(_lattice(BLOBS[1][0], BLOBS[1][2]) - [0.0, 0.8, 0.6], axis=1).min() - 0.1
    assert abs(r["clusters"]["robot_distance"][1] - d_small) < 1e-6
    r2 = ReferenceTracker(_config(max_clusters=1), PAPER_PARAMS).step(f)
    assert r2["counts"]["clusters_dropped"] == 1 + 1   # the small blob, and the robot blob (no robot here)
    assert r2["clusters"]["n"][0] == len(_lattice(BLOBS[0][0], BLOBS[0][2]))


def test_reference_volume_modes():
    f = _frame(0.0)
    rb = ReferenceTracker(_config(volume_mode="bbox"), PAPER_PARAMS).step(f)
    np.testing.assert_allclose(rb["clusters"]["V"][0], 0.16 ** 3, rtol=1e-6)  # float32 points
    rv = ReferenceTracker(_config(volume_mode="voxels"), PAPER_PARAMS).step(f)
    assert rv["clusters"]["V"][0] == pytest.approx(rv["clusters"]["n_voxels"][0] * 0.05 ** 3)


def test_reference_depth_input_cuts():
    H, W = 12, 16
    depth = np.full((1, H, W), 1.0, np.float32)
    depth[0, 0, :4] = 0.0
    depth[0, 1, :3] = np.nan
    depth[0, 2, :2] = 5.0        # beyond range_max = 4
    K = np.array([[20.0, 20.0, 7.5, 5.5]], np.float32)
    E = np.eye(4, dtype=np.float32)[None]
    E[0, 2, 3] = 0.2             # camera 0.2 m above the base, looking up (+z)
    frame = Frame(stamp=np.float32(0), joints=np.zeros(0), depth=depth, intrinsics=K, extrinsics=E,
                  camera_valid=np.ones(1, bool))
    cfg = Config(num_cameras=1, image_height=H, image_width=W, max_points=0, **PAPER_CONFIG)
    ref = ReferenceTracker(cfg, PAPER_PARAMS.replace(min_cluster_points=1, crop_max=[2.0, 2.0, 3.0]))
    pts, sdf, c = ref.filter_points(frame)
    assert (c["points_in"], c["invalid"], c["out_of_range"]) == (H * W, 7, 2)
    exp = deproject_numpy(depth[0], K[0], E[0]).reshape(H, W, 3)[np.isfinite(depth[0]) & (depth[0] > 0) & (depth[0] <= 4)]
    np.testing.assert_allclose(pts, exp, atol=1e-12)
    masked = dataclasses.replace(frame, camera_valid=np.zeros(1, bool))
    assert ref.filter_points(masked)[2]["invalid"] == H * W


def test_algorithm1_paper_first_admissible_vs_greedy_nearest():
    p = dict(d_th1=0.075, d_th2=0.2, f_V=0.2, f_n=0.2)

    def track(z, v=(0, 0, 0)):
        kf = KalmanCV(z, [0.1] * 6, [1.0] * 3, DT, 1.0, 100.0)
        kf.x[3:] = v
        return type("T", (), dict(z_last=np.asarray(z, float), kf=kf, last_match_stamp=0.0, volume=1.0,
                                  n_points=100))()

    clusters = dict(centroids=np.array([[0.15, 0, 0], [0.01, 0, 0]]), V=np.array([1.0, 1.0]), n=np.array([100, 100]))
    trs = [track([0, 0, 0]), track([0.02, 0, 0])]
    assert algorithm1(trs, [False, False], clusters, 0.0, p, "paper") == [0, 0]   # both take the first
    assert algorithm1(trs, [False, False], clusters, 0.0, p, "greedy") == [1, 0]  # one-to-one, nearest first
    # with a velocity: predicted p(r) + v T (the corrected sign) and the tighter d_th1
    moving = [track([0.0, 0, 0], v=(1.5, 0, 0))]
    assert algorithm1(moving, [True], clusters, 0.1, p, "greedy") == [0]           # 0.15 predicted exactly
    assert algorithm1(moving, [True], clusters, 0.0, p, "greedy") == [1]
    bad_n = dict(clusters, n=np.array([100, 130]))                                # n gate: |30| >= 0.2*100
    assert algorithm1([track([0, 0, 0])], [False], bad_n, 0.0, p, "greedy") == [0]
    with pytest.raises(ValueError, match="assignment mode"):
        algorithm1(trs, [False, False], clusters, 0.0, p, "hungarian")


# ------------------------------------------------------------------ against the fused tracker

JAX_POS_TOL = 1e-4   # m: float32 fused tracker vs float64 reference
JAX_VEL_TOL = 1e-3   # m/s


def _cluster_table(cl, K):
    import jax.numpy as jnp

    from jaxtrack.types import ClusterTable

    n = len(cl["n"])
    pad = lambda a, fill=0.0, dt=np.float32: np.concatenate(  # noqa: E731
        [np.asarray(a, dt).reshape((n,) + np.shape(a)[1:]), np.full((K - n,) + np.shape(a)[1:], fill, dt)])
    return ClusterTable(
        centroid=jnp.asarray(pad(cl["centroids"])), n_points=jnp.asarray(pad(cl["n"], 0, np.int32)),
        n_voxels=jnp.asarray(pad(cl["n_voxels"], 0, np.int32)), volume=jnp.asarray(pad(cl["V"])),
        bbox_min=jnp.asarray(pad(cl["bbox_min"])), bbox_max=jnp.asarray(pad(cl["bbox_max"])),
        robot_distance=jnp.asarray(pad(cl["robot_distance"], np.inf)),
        camera_points=jnp.asarray(pad(cl["n"], 0, np.int32))[:, None],
        valid=jnp.asarray(np.arange(K) < n))


@pytest.mark.parametrize("mode", ["greedy", "paper"])
def test_fused_track_stage_reproduces_reference(mode):
    """The jitted track life cycle (jaxtrack.tracks.step) fed the reference's cluster tables
    gives the reference's tracks: ids, slots, positions, velocities. Voxel volumes with
    f_V = f_n = 0.3 make tracks die and get born (no exact-ratio ties at the gate). Run with
    the paper config's min_hits (3) and with confirmation at first sight (1), where a track
    seen once still dies after max_coast_tentative (one compiled step: min_hits is traced)."""
    import jax

    tracks = pytest.importorskip("jaxtrack.tracks")
    from jaxtrack.types import TrackerState

    cfg = _config(assignment=mode, volume_mode="voxels")
    step = jax.jit(lambda p, s, c, t: tracks.step(p, s, c, t, cfg))
    for min_hits in (3, 1):
        p = PAPER_PARAMS.replace(f_V=0.3, f_n=0.3, min_hits=min_hits, max_coast_tentative=2.5 * DT)
        ref = ReferenceTracker(cfg, p)
        res = ref.run([_frame(i * DT) for i in range(30)])
        table = stack_track_tables(res, cfg.max_tracks)
        assert table.id.max() >= 3   # the scene does exercise deaths and births
        state = TrackerState.init(cfg.max_tracks)
        for t, r in enumerate(res):
            state, out, _ = step(p, state, _cluster_table(r["clusters"], cfg.max_clusters), np.float32(r["stamp"]))
            np.testing.assert_array_equal(np.asarray(out.id), table.id[t])
            np.testing.assert_allclose(np.asarray(out.position), table.position[t], atol=JAX_POS_TOL)
            np.testing.assert_allclose(np.asarray(out.velocity), table.velocity[t], atol=JAX_VEL_TOL)
            np.testing.assert_array_equal(np.asarray(out.status), table.status[t])
