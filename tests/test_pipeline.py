"""The fused step: correctness on synthetic scenes, jit == eager, vmap == loops, no recompiles,
and agreement with the numpy reference pipeline where the clustering definitions coincide."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import PAPER_CONFIG
from jaxtrack import Config, Frame, Params, TrackerState, pipeline
from jaxtrack.types import TRACK_CONFIRMED

POS_TOL = 5e-3  # m: centroid of a sampled blob vs its true centre (blob radius 4 cm, 300 pts)
VEL_TOL = 0.05  # m/s: KF velocity after settling on noise-free constant-velocity blobs
EXACT_TOL = 1e-5  # float32 agreement between two evaluations of the same maths

N_POINTS = 2048
CFG = Config(num_cameras=0, max_points=N_POINTS, max_clusters=8, max_tracks=8, max_voxels=1024,
             grid_origin=(-1.0, -1.0, 0.0), grid_shape=(40, 40, 40))
PARAMS = Params().replace(r_diag=[1e-4] * 3, q_diag=[1e-4] * 3 + [1e-1] * 3, p0_pos=1e-4, crop_min=[-1, -1, 0.0],
                          crop_max=[1, 1, 2.0], min_cluster_points=20,
                          # a 4 cm blob covers 8-13 voxels of 5 cm: voxel-count volume jumps by >20 % between
                          # frames, so the volume gate is opened here (gating is tested in test_associate)
                          f_V=1.0)


def blob_scene(t, centers0, vels, n_per=300, radius=0.04, seed=0, n=N_POINTS):
    """Points of spherical blobs moving at constant velocity, padded to ``n``."""
    rng = np.random.default_rng(seed)
    pts = np.zeros((n, 3), np.float32)
    valid = np.zeros((n,), bool)
    k = 0
    for c0, v in zip(centers0, vels):
        c = np.asarray(c0) + np.asarray(v) * t
        d = rng.normal(size=(n_per, 3))
        d *= radius * rng.uniform(0, 1, (n_per, 1)) ** (1 / 3) / np.linalg.norm(d, axis=1, keepdims=True)
        d -= d.mean(0)  # centroid exactly at c
        pts[k:k + n_per] = c + d
        valid[k:k + n_per] = True
        k += n_per
    return Frame(stamp=np.float32(t), joints=np.zeros((0,), np.float32), points=pts, valid=valid)


def stack(frames):
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *frames)


CENTERS = [(-0.5, 0.0, 1.0), (0.5, 0.2, 0.8)]
VELS = [(0.6, 0.0, 0.0), (0.0, -0.4, 0.2)]
T = 40
FRAMES = [blob_scene(i / 45, CENTERS, VELS, seed=i) for i in range(T)]
STACKED = stack(FRAMES)


@pytest.fixture(scope="module")
def tracker():
    return pipeline.Tracker(CFG, PARAMS, robot=None)


@pytest.fixture(scope="module")
def run_out(tracker):
    return tracker.run(tracker.init(), STACKED)


def test_two_blobs_tracked_with_stable_ids_and_velocities(run_out):
    state, out = run_out
    ids = np.asarray(out.tracks.id)
    status = np.asarray(out.tracks.status)
    # exactly two confirmed tracks at the end, ids 0 and 1 from frame 0 on
    assert sorted(ids[-1][status[-1] == TRACK_CONFIRMED].tolist()) == [0, 1]
    assert int(state.next_id) == 2
    pos = np.asarray(out.tracks.position[-1])
    vel = np.asarray(out.tracks.velocity[-1])
    t = (T - 1) / 45
    for c0, v in zip(CENTERS, VELS):
        truth = np.asarray(c0) + np.asarray(v) * t
        j = int(np.argmin(np.linalg.norm(pos - truth, axis=1)))
        assert np.linalg.norm(pos[j] - truth) < POS_TOL
        np.testing.assert_allclose(vel[j], v, atol=VEL_TOL)
    c = out.counts
    assert np.all(np.asarray(c.clusters) == 2)
    assert np.all(np.asarray(c.tracks_dropped) == 0) and np.all(np.asarray(c.clusters_dropped) == 0)
    # point bookkeeping: every point is accounted for by exactly one stage
    pin = np.asarray(c.points_in)
    assert np.all(pin == N_POINTS)
    total = (np.asarray(c.invalid) + np.asarray(c.out_of_range) + np.asarray(c.outside_crop) + np.asarray(c.on_robot)
             + np.asarray(c.outside_grid) + np.asarray(c.clustered) + np.asarray(c.noise) + np.asarray(c.voxels_dropped))
    np.testing.assert_array_equal(total, pin)


def test_jit_equals_eager(tracker):
    s_j, s_e = tracker.init(), tracker.init()
    for fr in FRAMES[:2]:  # eager is slow (while_loops run in Python); two frames cover birth and match
        s_j, o_j = tracker.step(s_j, fr)
        with jax.disable_jit():
            s_e, o_e = pipeline.step(PARAMS, s_e, jax.tree_util.tree_map(jnp.asarray, fr), config=CFG, robot=None)
    for a, b in zip(jax.tree_util.tree_leaves((s_j, o_j)), jax.tree_util.tree_leaves((s_e, o_e))):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=EXACT_TOL, rtol=EXACT_TOL)


def test_run_equals_step_loop(tracker, run_out):
    s = tracker.init()
    for i, fr in enumerate(FRAMES[:10]):
        s, o = tracker.step(s, fr)
        np.testing.assert_array_equal(np.asarray(o.tracks.id), np.asarray(run_out[1].tracks.id[i]))
        np.testing.assert_allclose(np.asarray(o.tracks.position), np.asarray(run_out[1].tracks.position[i]), atol=EXACT_TOL)


def test_constant_acceleration_tracker_runs_steps_and_predicts_ahead():
    """``motion: ca`` through the whole Tracker: a 9-long state, ``run`` equal to the step
    loop, the output covariance the [p; v] block (M, 6, 6), finite velocities near the blobs'
    (constant velocity here: the acceleration estimate stays small), and the predictor."""
    import dataclasses

    from jaxtrack.clearance import predictor

    tr = pipeline.Tracker(dataclasses.replace(CFG, motion="ca"), PARAMS, robot=None)
    s0 = tr.init()
    assert s0.x.shape == (CFG.max_tracks, 9)
    s_run, out = tr.run(s0, STACKED)
    s = s0
    for i, fr in enumerate(FRAMES):
        s, o = tr.step(s, fr)
        np.testing.assert_array_equal(np.asarray(o.tracks.id), np.asarray(out.tracks.id[i]))
        np.testing.assert_allclose(np.asarray(o.tracks.velocity), np.asarray(out.tracks.velocity[i]), atol=1e-5)
    assert out.tracks.covariance.shape[-2:] == (6, 6)
    last = jax.tree_util.tree_map(lambda a: np.asarray(a)[-1], out.tracks)
    live = (last.id >= 0) & last.velocity_valid
    assert live.sum() == len(CENTERS)
    for c, v in zip(CENTERS, VELS):
        k = np.argmin(np.linalg.norm(last.position[live] - (np.add(c, np.multiply(v, (T - 1) / 45))), axis=1))
        assert np.linalg.norm(last.velocity[live][k] - v) < 0.15
    h, pos, std = predictor(tr, 0.1)(s_run)
    assert h == 0.1 and pos.shape == (CFG.max_tracks, 3) and np.all(np.isfinite(std))


def test_no_recompilation_over_1000_frames():
    tr = pipeline.Tracker(CFG, PARAMS, robot=None)
    s = tr.init()
    rng = np.random.default_rng(1)
    for i in range(1000):
        k = int(rng.integers(1, 4))
        centers = rng.uniform(-0.6, 0.6, (k, 3)) + np.array([0, 0, 1.0])
        fr = blob_scene(i / 45, centers, np.zeros((k, 3)), n_per=int(rng.integers(20, 400)), seed=i)
        s, out = tr.step(s, fr)
    jax.block_until_ready(s)
    assert tr._step._cache_size() == 1


def test_vmap_over_8_parameter_sets_equals_8_runs(tracker):
    gates = np.linspace(0.02, 0.3, 8).astype(np.float32)
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 8), PARAMS)
    batch = batch.replace(d_th1=jnp.asarray(gates), d_th2=jnp.asarray(gates * 2))
    frames = STACKED  # the module's run length: tracker.run reuses run_out's compiled scan
    fn = jax.vmap(lambda p: pipeline.run(p, TrackerState.init(CFG.max_tracks), jax.tree_util.tree_map(jnp.asarray, frames),
                                         config=CFG, robot=None))
    bs, bo = jax.jit(fn)(batch)
    for i in [0, 3, 7]:
        p = PARAMS.replace(d_th1=gates[i], d_th2=gates[i] * 2)
        s, o = tracker.run(tracker.init(), frames, params=p)
        np.testing.assert_array_equal(np.asarray(bo.tracks.id[i]), np.asarray(o.tracks.id))
        np.testing.assert_allclose(np.asarray(bo.tracks.position[i]), np.asarray(o.tracks.position), atol=EXACT_TOL)
        np.testing.assert_array_equal(np.asarray(bs.next_id[i]), np.asarray(s.next_id))


def test_frame_mask_freezes_state(tracker):
    frames = STACKED
    mask = np.array([True] * 5 + [False] * (T - 5))
    s_m, _ = tracker.run(tracker.init(), frames, mask=mask)
    s_5 = tracker.init()
    for fr in FRAMES[:5]:
        s_5, _ = tracker.step(s_5, fr)
    for a, b in zip(jax.tree_util.tree_leaves(s_m), jax.tree_util.tree_leaves(s_5)):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=EXACT_TOL)


def test_bad_frame_shape_is_a_clear_error(tracker):
    fr = FRAMES[0]
    bad = dataclasses.replace(fr, points=np.zeros((10, 3), np.float32), valid=np.zeros((10,), bool))
    with pytest.raises(ValueError, match="frame.points has shape"):
        tracker.step(tracker.init(), bad)


# ---- the fused step vs the numpy/scikit-learn reference of the paper -------------------

REF_POS_TOL = 1e-4  # m: same maths, float32 (JAX) vs float64 (numpy)
REF_VEL_TOL = 1e-3  # m/s: velocity divides position differences by dt = 22 ms


@pytest.mark.parametrize("mode", ["greedy", "paper"])
def test_fused_step_reproduces_the_reference_pipeline(mode):
    """Blobs further apart than 2*sqrt(3) voxels: grid components == single linkage."""
    from jaxtrack.reference import ReferenceTracker, stack_track_tables

    cfg = dataclasses.replace(CFG, assignment=mode, volume_mode="bbox", **PAPER_CONFIG)
    # f_V/f_n away from ties between float32 and float64 at the gate boundary; the reference
    # implements the paper's method (fixed gates, no view re-anchoring)
    params = PARAMS.replace(f_V=0.3, f_n=0.3, view_gain=0.0)
    centers = [(-0.5, 0.0, 1.0), (0.5, 0.2, 0.8), (0.0, -0.5, 1.2)]
    vels = [(0.6, 0.0, 0.0), (0.0, -0.4, 0.2), (-0.3, 0.3, 0.0)]
    frames = [blob_scene(i / 45, centers, vels, n_per=200, seed=100 + i) for i in range(25)]
    ref = stack_track_tables(ReferenceTracker(cfg, params).run(frames), cfg.max_tracks)
    tr = pipeline.Tracker(cfg, params, robot=None)
    _, out = tr.run(tr.init(), stack(frames))
    np.testing.assert_array_equal(np.asarray(out.tracks.id), np.asarray(ref.id))
    np.testing.assert_allclose(np.asarray(out.tracks.position), np.asarray(ref.position), atol=REF_POS_TOL)
    np.testing.assert_allclose(np.asarray(out.tracks.velocity), np.asarray(ref.velocity), atol=REF_VEL_TOL)


def test_robot_points_are_removed_and_reported_per_track():
    """A cloud sampled on the posed built-in robot plus one blob: the robot's points are
    counted on_robot, never become a track, and the blob's robot distance is right."""
    from jaxtrack.reference import shapes_signed_distance_numpy, shapes_to_numpy
    from jaxtrack.robot import forward_kinematics, load_robot, robot_shapes

    robot = load_robot("robolink_rl_dp5")
    q = np.array([0.3, 0.4, -1.2, 0.2, 0.0], np.float32)[: robot.num_joints]
    tf = forward_kinematics(robot, q)
    shapes = shapes_to_numpy(robot_shapes(robot, tf))
    rng = np.random.default_rng(0)
    cand = rng.uniform([-0.6, -0.6, 0.03], [0.6, 0.6, 1.0], (200_000, 3)).astype(np.float32)
    d = shapes_signed_distance_numpy(shapes, cand)
    surface = cand[np.abs(d) < 0.004][:1500]  # points on the robot's surface
    blob = blob_scene(0.0, [(0.0, 0.0, 1.3)], [(0, 0, 0)], n_per=300).points[:300]
    n = 2048
    pts = np.zeros((n, 3), np.float32)
    pts[: len(surface)] = surface
    pts[len(surface): len(surface) + 300] = blob
    valid = np.zeros(n, bool)
    valid[: len(surface) + 300] = True
    cfg = dataclasses.replace(CFG, grid_origin=(-1.0, -1.0, -0.2), grid_shape=(40, 40, 44))
    tr = pipeline.Tracker(cfg, PARAMS.replace(crop_min=[-1, -1, 0.0]), robot=robot)
    frame = Frame(stamp=np.float32(0), joints=q, points=pts, valid=valid)
    _, out = tr.step(tr.init(), frame)
    c = out.counts.as_dict()
    assert c["on_robot"] == len(surface)
    assert c["clusters"] == 1 and c["tracks_alive"] == 1
    expect = shapes_signed_distance_numpy(shapes, blob).min()
    alive = np.asarray(out.tracks.id) >= 0
    np.testing.assert_allclose(np.asarray(out.tracks.robot_distance)[alive], [expect], atol=1e-4)


def _noisy_robot_depth(robot, q, seed=0, h=90, w=120):
    """One camera 3 m from the posed robot: a z-buffered depth image of points on its
    surface with 1 % depth noise along each pixel's ray (as a ToF camera sees it)."""
    from jaxtrack.cameras import look_at
    from jaxtrack.reference import shapes_signed_distance_numpy, shapes_to_numpy
    from jaxtrack.robot import forward_kinematics, robot_shapes

    shapes = shapes_to_numpy(robot_shapes(robot, forward_kinematics(robot, q)))
    rng = np.random.default_rng(seed)
    cand = rng.uniform([-0.6, -0.6, 0.03], [0.6, 0.6, 1.0], (400_000, 3))
    surf = cand[np.abs(shapes_signed_distance_numpy(shapes, cand)) < 0.003]
    ext = look_at([2.9, 0.6, 1.2], [0.0, 0.0, 0.4]).astype(np.float32)
    k = np.array([250.0, 250.0, (w - 1) / 2, (h - 1) / 2], np.float32)
    pc = (np.linalg.inv(ext) @ np.c_[surf, np.ones(len(surf))].T).T[:, :3]
    u = np.round(k[0] * pc[:, 0] / pc[:, 2] + k[2]).astype(int)
    v = np.round(k[1] * pc[:, 1] / pc[:, 2] + k[3]).astype(int)
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (pc[:, 2] > 0.1)
    depth = np.full((h, w), np.inf)
    np.minimum.at(depth, (v[ok], u[ok]), pc[ok, 2])
    depth = np.where(np.isfinite(depth), depth * (1.0 + 0.01 * rng.standard_normal((h, w))), 0.0)
    return depth[None].astype(np.float32), k[None], ext[None]


@pytest.mark.parametrize("sigmas", [0.0, 3.0])
def test_self_filter_margin_grows_with_depth_noise_as_in_the_reference(sigmas):
    """Oracle: the numpy reference's per-pixel rule ``sdf <= margin + sigmas * noise * z``
    (float64). The fused step removes the same robot pixels (within 0.5 %: float32 SDF at
    the margin's edge), and with 3 sigmas removes clearly more of the noisy robot than
    the fixed margin does (the test can fail)."""
    from jaxtrack.reference import ReferenceTracker
    from jaxtrack.robot import load_robot

    robot = load_robot("robolink_rl_dp5")
    q = np.array([0.3, 0.4, -1.2, 0.2, 0.0], np.float32)[: robot.num_joints]
    depth, k, ext = _noisy_robot_depth(robot, q)
    cfg = Config(num_cameras=1, image_height=depth.shape[1], image_width=depth.shape[2], max_points=0,
                 max_clusters=8, max_tracks=8, max_voxels=2048, **PAPER_CONFIG)
    counts = {}
    for s in (0.0, sigmas):
        # the reference has no mixed-pixel filter (it would take robot pixels before the self-filter)
        p = Params().replace(robot_sigmas=s, depth_noise=0.01, flying_angle=90.0)
        frame = Frame(stamp=np.float32(0.0), joints=q, depth=depth, intrinsics=k, extrinsics=ext,
                      camera_valid=np.ones(1, bool))
        per = jax.jit(lambda pp, fr: pipeline.perceive(pp, fr, config=cfg, robot=robot))(p, frame)
        ref = ReferenceTracker(cfg, p, robot).filter_points(frame)[2]
        got = int(per.counts.on_robot)
        assert abs(got - ref["on_robot"]) <= 0.005 * ref["on_robot"] + 1, (s, got, ref["on_robot"])
        counts[s] = got
    total = int(np.sum(depth > 0))
    if sigmas > 0:
        assert counts[sigmas] - counts[0.0] > 0.05 * total, (counts, total)
