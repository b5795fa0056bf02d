"""Scenarios, object motions, ground truth and simulate() of jaxtrack.sim."""

import importlib

import jax
import numpy as np
import pytest

from conftest import shared_path, small_scenario
from jaxtrack.sim import OBJECT_ID_BASE, ScenarioError, list_scenarios, load_scenario, parse_scenario, simulate
from jaxtrack.sim.scene import Pendulum

SIM = importlib.import_module("jaxtrack.sim.simulate")

FREQ_TOL = 0.003  # relative: true (finite-amplitude) pendulum frequency vs (1/2pi) sqrt(g/L)
CONSTRAINT_TOL = 1e-9  # m: |r| - L drift of the integrated pendulum
ENERGY_TOL = 1e-9  # J/kg: energy drift over 20 s
FD_TOL = 2e-3  # m/s: true velocity vs central difference of the centres at 45 fps
NEAR_GAP_MAX = 0.03  # m: near_robot must come this close
CLEAR_GAP_MIN = 0.10  # m: other scenarios' objects stay this far from the robot

SCENARIOS = ("paper", "crossing", "near_robot", "speed_sweep")


@pytest.fixture(scope="module")
def robot():
    path = shared_path("robots", "igus_robolink_rl_dp_5", "igus_robolink_rl_dp_5.urdf")
    return SIM._robot_api()[0](str(path))


def _zero_crossing_frequency(t, x):
    i = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    tz = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return (len(tz) - 1) / (tz[-1] - tz[0])


def test_pendulum_true_dynamics_frequency_and_energy():
    sc = load_scenario("paper")
    pend = sc.objects[0].motion
    assert isinstance(pend, Pendulum) and pend.length == 1.0
    smp = pend.sample(sc.stamps)
    r = smp.center - pend.pivot
    assert np.max(np.abs(np.linalg.norm(r, axis=1) - pend.length)) < CONSTRAINT_TOL
    energy = 0.5 * np.sum(smp.velocity**2, axis=1) + pend.gravity * r[:, 2]
    assert np.ptp(energy) < ENERGY_TOL
    f = _zero_crossing_frequency(sc.stamps, r[:, 0])
    theory = np.sqrt(9.81 / 1.0) / (2 * np.pi)
    assert abs(f / theory - 1) < FREQ_TOL, (f, theory)
    assert np.ptp(r[:, 0]) > 2 * np.ptp(r[:, 1]) > 0  # elliptical, mostly along x
    # a large amplitude really is slower (true dynamics, not the small-angle formula)
    big = Pendulum(pivot=pend.pivot, length=1.0, angle0=(0.8, 0.0), rate0=(0.0, 0.0))
    fb = _zero_crossing_frequency(sc.stamps, big.sample(sc.stamps).center[:, 0] - pend.pivot[0])
    assert fb < theory * (1 - 0.03)


@pytest.mark.parametrize("name", ["paper", "crossing", "speed_sweep"])
def test_ground_truth_velocity_is_the_derivative_of_the_centre(name):
    sc = load_scenario(name)
    t = sc.stamps
    dt = t[1] - t[0]
    for o in sc.objects:
        smp = o.motion.sample(t)
        fd = (smp.center[2:] - smp.center[:-2]) / (2 * dt)
        ok = smp.active[2:] & smp.active[:-2]
        if "jump_time" in o.meta:
            ok &= np.abs(t[1:-1] - o.meta["jump_time"]) > 1.5 * dt
        assert ok.sum() >= 2, o.name
        np.testing.assert_allclose(smp.velocity[1:-1][ok], fd[ok], atol=FD_TOL, err_msg=o.name)


def test_all_scenarios_load():
    assert set(SCENARIOS) <= set(list_scenarios())
    for name in SCENARIOS:
        sc = load_scenario(name)
        assert sc.num_frames == round(sc.duration * 45) and len(sc.cameras.names) == 4
        assert sc.cameras.intrinsics.shape == (4, 4) and sc.cameras.extrinsics.shape == (4, 4, 4)
        assert sc.objects


def test_speed_sweep_records_speeds_and_jumps_without_overlap():
    sc = load_scenario("speed_sweep")
    entry = [o for o in sc.objects if o.meta.get("sweep") == "entry"]
    jump = [o for o in sc.objects if o.meta.get("sweep") == "jump"]
    speeds = sorted({o.meta["entry_speed"] for o in entry})
    assert speeds[0] == 1 and speeds[-1] == 12 and 8.5 in speeds and 9.5 in speeds
    assert sorted({o.meta["jump"] for o in jump})[::8] == [1.0, 5.0]
    for group in (entry, jump):
        w = sorted(o.meta["window"] for o in group)
        assert all(b[0] > a[1] for a, b in zip(w, w[1:]))  # one at a time within a group
        assert w[-1][1] <= sc.duration
    for o in entry:
        smp = o.motion.sample(sc.stamps)
        sp = np.linalg.norm(smp.velocity[smp.active], axis=1)
        np.testing.assert_allclose(sp, o.meta["entry_speed"], rtol=1e-9)


BASE = {"cameras": {"rig": [{"name": "c0", "position": [0, 0, 0.03], "tilt_deg": 10}]}, "robot": None}


@pytest.mark.parametrize(
    "patch, needle",
    [
        ({"bogus": 1}, "bogus"),
        ({"duration": -1}, "duration"),
        ({"cameras": {"rig": []}}, "cameras.rig"),
        ({"cameras": {"rig": [{"name": "c0", "position": [0, 0]}]}}, r"cameras.rig\[0\].position"),
        ({"noise": {"sigma_rel": "big"}}, "noise.sigma_rel"),
        ({"noise": {"dropout": 2}}, "noise.dropout"),
        ({"room": {"ceiling": "high"}}, "room.ceiling"),
        ({"objects": [{"name": "a", "shape": {"type": "cube"}, "motion": {"type": "static", "position": [0, 0, 1]}}]},
         r"objects\[0\].shape.type"),
        ({"objects": [{"name": "a", "shape": {"type": "sphere", "radius": 0.1}, "motion": {"type": "spline",
          "times": [0, 1], "points": [[0, 0, 1]]}}]}, r"objects\[0\].motion.points"),
        ({"objects": [{"name": "a", "shape": {"type": "box", "size": [1, 1]}, "motion": {"type": "static",
          "position": [0, 0, 1]}}]}, r"objects\[0\].shape.size"),
        ({"trajectory": {"joints": {"joint1": {"amplitude": -1}}}}, "trajectory.joints.joint1.amplitude"),
        ({"sweep": {"entry": {"speeds": [1, -2]}}}, "sweep.entry.speeds"),
    ],
)
def test_bad_scenario_names_the_key(patch, needle):
    doc = dict(BASE, **patch)
    with pytest.raises(ScenarioError, match=needle):
        parse_scenario(doc, where="x.yaml: ")


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ScenarioError, match="paper"):
        load_scenario("no_such_scenario")


def test_joint_limits_and_names_are_checked(robot, tmp_path):
    doc = {"robot": "r", "cameras": BASE["cameras"], "trajectory": {"joints": {"joint2": {"center": 1.5,
                                                                                        "amplitude": 0.5}}}}
    with pytest.raises(ScenarioError, match="trajectory.joints.joint2"):
        simulate(parse_scenario(doc), robot=robot, frames=2, progress=False)
    doc["trajectory"] = {"joints": {"joint9": {"center": 0.0}}}
    with pytest.raises(ScenarioError, match="joint9"):
        simulate(parse_scenario(doc), robot=robot, frames=2, progress=False)


def test_near_robot_really_comes_within_3cm_and_others_stay_clear(robot):
    gap = SIM.object_clearance("near_robot", robot=robot)
    assert 0.0 < gap[0] <= NEAR_GAP_MAX
    assert np.all(SIM.object_clearance("crossing", robot=robot) > CLEAR_GAP_MIN)


def test_simulate_ground_truth_and_no_recompilation(robot):
    a = simulate("crossing", robot=robot, frames=8, chunk=4, progress=False)
    size = SIM._chunk._cache_size()
    b = simulate("paper", robot=robot, frames=8, chunk=4, progress=False, seed=1)
    assert SIM._chunk._cache_size() == size  # same capacities -> the same compiled renderer
    for rec, name in ((a, "crossing"), (b, "paper")):
        sc = load_scenario(name)
        tr = rec.truth
        assert rec.depth.shape == (8, 4, 171, 224) and rec.depth.dtype == np.float32
        assert rec.joints.shape == (8, 5) and rec.camera_frames == sc.cameras.names
        np.testing.assert_array_equal(tr.ids, OBJECT_ID_BASE + np.arange(len(sc.objects)))
        valid = rec.depth[rec.depth > 0]
        assert valid.min() >= 0.1 and valid.max() <= 4.0
        for k, o in enumerate(sc.objects):
            seen = tr.present[:, k] & (tr.n_visible[:, k] > 0)
            if not seen.any():
                continue
            off = np.linalg.norm(tr.visible_centroid[seen, k] - tr.center[seen, k], axis=1)
            assert np.all(off <= o.shape.bounding_radius), o.name
        assert np.all(np.isnan(tr.visible_centroid[tr.n_visible == 0]))
    assert a.truth.n_visible[:, 0].min() > 50  # the crossing ball is in view from its first frame
    # seeded: the same seed gives the same depth
    c = simulate("paper", robot=robot, frames=8, chunk=4, progress=False, seed=1)
    np.testing.assert_array_equal(b.depth, c.depth)


def test_simulate_without_robot_from_a_mapping():
    doc = dict(BASE, duration=0.2, objects=[{"name": "ball", "shape": {"type": "sphere", "radius": 0.1},
                                              "motion": {"type": "linear", "position": [0.0, 0.0, 1.2],
                                                         "velocity": [0.5, 0.0, 0.0]}}])
    rec = simulate(parse_scenario(doc), progress=False, chunk=4)
    assert rec.joints.shape == (9, 0) and rec.truth.n_visible.min() > 100
    # the visible centroid of a sphere seen from below is below its centre by < r
    dz = rec.truth.center[:, 0, 2] - rec.truth.visible_centroid[:, 0, 2]
    assert np.all((dz > 0) & (dz < 0.1))
    np.testing.assert_allclose(rec.truth.velocity[:, 0], [[0.5, 0, 0]] * 9)
    assert jax.tree_util.tree_leaves(rec.truth.present)[0].all()


# --------------------------------------------------------------------------------------
# The scenarios that exist to provoke tracker failures (short runs at small image sizes)
# --------------------------------------------------------------------------------------

NEW_SCENARIOS = ("handover", "merge", "occlusion", "fragment", "workcell", "async_rig", "async_rig_sync", "mixed_pixels")
SMALL = (96, 72)  # image size of the short runs (the rigs' fields of view are kept)
CHUNK = 10  # one chunk shape for every short run: one compilation per rig
HIDDEN_FRACTION = 0.02  # "hidden": fewer visible pixels than this fraction of the unoccluded median
FILTER_MARGIN = 0.02  # m: configs/default.yaml robot_margin


def _small(name, size=SMALL, **top):
    """Scenario ``name`` with smaller images (and top-level keys replaced by ``top``)."""
    return small_scenario(name, size, **top)


def _builtin():
    return SIM._robot_api()[0]("robolink_rl_dp5")


def _runs(mask):
    """(start, stop) index pairs of the True runs of a 1-D mask."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def test_new_scenarios_are_listed_parse_and_stay_short():
    known = list_scenarios()
    for name in NEW_SCENARIOS:
        assert name in known
        sc = load_scenario(name)
        assert sc.duration <= 12.0 and sc.objects, name
    from jaxtrack.cli import main  # the demo's --scenario takes any listed name
    assert callable(main)


def test_handover_pixels_move_from_one_camera_to_the_next():
    # the first half swing: the bob leaves tof_0's view (x > 0.1) for tof_1's (x < 0)
    rec = simulate(_small("handover"), robot=_builtin(), frames=40, chunk=CHUNK, progress=False)
    nvc = rec.truth.n_visible_camera[:, 0]  # (T,C)
    assert np.all(nvc[:, 2:] == 0)  # only tof_0 and tof_1 ever see it
    before = np.flatnonzero((nvc[:, 0] > 0.5 * nvc[:, 0].max()) & (nvc[:, 1] == 0))
    after = np.flatnonzero((nvc[:, 1] > 0.5 * nvc[:, 1].max()) & (nvc[:, 0] == 0))
    assert len(before) and len(after) and before[0] < after[-1]
    between = nvc[before[0]:after[-1]].sum(axis=1)
    assert between.min() <= 0.1 * between.max()  # the blind strip: (almost) no camera sees it
    assert np.all(rec.truth.present[:, 0])


def _aabb_gap(c1, h1, c2, h2):
    """Exact gap between axis-aligned boxes (centres (T,3), half extents (3,))."""
    sep = np.maximum(np.abs(c1 - c2) - (h1 + h2), 0.0)
    return np.linalg.norm(sep, axis=-1)


def test_merge_objects_pass_5_to_10_cm_apart_and_both_stay_visible():
    sc = load_scenario("merge")
    t = sc.stamps
    obj = {o.name: o for o in sc.objects}
    smp = {k: o.motion.sample(t) for k, o in obj.items()}
    for k in ("box_a", "box_b"):
        assert np.allclose(smp[k].rotation, np.eye(3))  # axis-aligned: the AABB gap is exact
    both = smp["box_a"].active & smp["box_b"].active
    g_box = np.where(both, _aabb_gap(smp["box_a"].center, 0.5 * np.array(obj["box_a"].shape.size),
                                     smp["box_b"].center, 0.5 * np.array(obj["box_b"].shape.size)), np.inf)
    both = smp["ball_c"].active & smp["ball_d"].active
    g_ball = np.where(both, np.linalg.norm(smp["ball_c"].center - smp["ball_d"].center, axis=1)
                      - obj["ball_c"].shape.radius - obj["ball_d"].shape.radius, np.inf)
    for g in (g_box, g_ball):
        assert 0.05 <= g.min() < 0.10
        assert np.sum(g < 0.10) / sc.fps >= 0.3  # closer than 10 cm for at least 0.3 s
    # both members of each pair are in view at their closest approach
    for g, pair in ((g_box, (0, 1)), (g_ball, (2, 3))):
        k = int(np.argmin(g))
        rec = simulate(_small("merge"), robot=_builtin(), first=k - 1, frames=3, chunk=CHUNK, progress=False)
        assert np.all(rec.truth.n_visible[:, list(pair)] > 20)


@pytest.mark.parametrize("name, t0, t1", [("ball", 2.5, 3.5), ("box", 6.5, 7.5)])
def test_occlusion_hides_the_object_for_03_to_05_s_while_present(name, t0, t1):
    sc = _small("occlusion")
    k = [o.name for o in sc.objects].index(name)
    first, n = int(round(t0 * sc.fps)), int(round((t1 - t0) * sc.fps))
    rec = simulate(sc, robot=_builtin(), first=first, frames=n, chunk=CHUNK, progress=False)
    nv, present = rec.truth.n_visible[:, k], rec.truth.present[:, k]
    assert present.all()
    ref = np.median(np.r_[nv[:5], nv[-5:]])
    assert ref > 30  # well visible before and after
    runs = _runs(nv <= HIDDEN_FRACTION * ref)
    assert len(runs) == 1, runs
    dur = (runs[0][1] - runs[0][0]) / sc.fps
    assert 0.3 - 1.5 / sc.fps <= dur <= 0.5 + 1.5 / sc.fps, dur
    assert np.all(np.isnan(rec.truth.visible_centroid[nv == 0, k]))


def test_fragment_board_touches_the_arm_and_the_margin_cuts_it_in_two():
    from scipy import ndimage

    from jaxtrack.cameras import deproject
    from jaxtrack.sim.scene import surface_points

    robot = _builtin()
    sc = load_scenario("fragment")
    t = sc.stamps[::15]
    _, joints = SIM._joint_matrix(sc, robot, t)
    (board,) = SIM.resolve_objects(sc, robot, t, joints)
    smp = board.motion.sample(t)
    gap = np.min(SIM.robot_clearance(robot, joints, surface_points(board.shape, smp.center, smp.rotation, n=8)), axis=1)
    assert np.all(gap > 0.001) and np.mean(gap < FILTER_MARGIN) >= 0.5, gap
    # two frames: the board's points outside the margin fall into two 5 cm voxel components
    rec = simulate(_small("fragment"), robot=robot, first=198, frames=2, chunk=CHUNK, progress=False)  # t = 4.4 s
    for i in range(2):
        pts = np.asarray(deproject(rec.depth[i], rec.intrinsics, rec.extrinsics)[0])
        pts = pts[np.asarray(rec.depth[i]).reshape(-1) > 0]
        near = pts[np.linalg.norm(pts - rec.truth.center[i, 0], axis=1) < board.shape.bounding_radius + 0.02]
        sd = SIM.robot_clearance(robot, rec.joints[i:i + 1], near[None])[0]
        assert np.sum(sd < FILTER_MARGIN) > 0.1 * len(near)  # much of what is seen there is within the margin
        keep = near[sd >= FILTER_MARGIN]
        vox = np.floor((keep - keep.min(0)) / 0.05).astype(int)
        grid = np.zeros(vox.max(0) + 1, bool)
        grid[tuple(vox.T)] = True
        assert ndimage.label(grid, structure=np.ones((3, 3, 3)))[1] == 2


@pytest.mark.parametrize("model", ["shared", "fallback"])
def test_workcell_walls_ceiling_in_view_and_robot_drawn_from_another_model(model, monkeypatch):
    from jaxtrack.cameras import deproject

    if model == "shared":  # the real RL-DP5 visual meshes
        shared_path("robots", "igus_robolink_rl_dp_5", "igus_robolink_rl_dp_5.urdf")
    else:  # jaxtrack's primitive visual model when the shared data are absent
        monkeypatch.setenv("JAXTRACK_SHARED", "/nonexistent")
    robot = _builtin()
    sc = _small("workcell", size=(106, 80), noise={"sigma_rel": 0.0, "dropout": 0.0, "flying_prob": 0.0})
    rec = simulate(sc, robot=robot, frames=1, chunk=1, progress=False)
    info = rec.meta["render_robot"]
    assert info["geometry"] == "visual" and info["source"] != robot.source
    assert ("meshes" in info["kind"]) == (model == "shared")
    pts = np.asarray(deproject(rec.depth[0], rec.intrinsics, rec.extrinsics)[0])[rec.depth[0].reshape(-1) > 0]
    assert np.sum(np.abs(pts[:, 2] - 2.4) < 0.01) > 200  # the ceiling
    walls = [np.sum(np.abs(pts[:, a] - s * 2.1) < 0.01) for a in (0, 1) for s in (-1, 1)]
    assert sum(w > 200 for w in walls) >= 2, walls
    # noise-free pixels on the drawn robot, measured against the filter model: the same model
    # would put every one within 0.1 mm of its surface
    sd = SIM.robot_clearance(robot, rec.joints[:1], pts[None].astype(np.float32))[0]
    on_robot = sd[sd < 0.03]
    assert len(on_robot) > 200
    assert np.mean(np.abs(on_robot) > 0.005) > 0.05
    assert rec.truth.n_visible[:, 0].min() > 100  # the person is in view
    assert rec.camera_stamps is None and len(rec.camera_frames) == 3


def test_async_rig_capture_stamps_follow_rates_phases_and_dropouts():
    sc = load_scenario("async_rig")
    got = sc.cameras.capture_stamps(sc.num_frames)
    # plain-Python oracle: walk each camera's captures, put each into the tick holding it
    fps, n = sc.fps, sc.num_frames
    spec = {"tof_0": (45.0, 0.0, []), "tof_1": (45.0, 0.0111111, []), "tof_2": (22.5, 0.0, []),
            "tof_3": (45.0, 0.0, [(3.0, 4.0)])}
    want = [[float("nan")] * len(spec) for _ in range(n)]
    for c, name in enumerate(sc.cameras.names):
        rate, phase, drops = spec[name]
        k = 0
        while phase + k / rate < n / fps - 1e-12:
            tk = phase + k / rate
            k += 1
            if any(a <= tk < b for a, b in drops):
                continue
            i = int(tk * fps + 1e-6)
            want[i][c] = tk
    np.testing.assert_array_equal(np.isnan(got), np.isnan(np.array(want)))
    np.testing.assert_allclose(got, np.array(want), rtol=0, atol=1e-12)
    assert np.isnan(got[:, 2]).sum() == n // 2 and np.isnan(got[:, 3]).sum() == 45
    assert load_scenario("async_rig_sync").cameras.capture_stamps(n) is None
    twin = load_scenario("async_rig_sync")
    assert [o.name for o in twin.objects] == [o.name for o in sc.objects] and twin.cameras.names == sc.cameras.names


def _one_camera(phase=None, dropouts=None, fps=45.0, joint_phase=0.0, shift=0.0):
    cam = {"name": "c0", "position": [0.247, 0.247, 0.03], "azimuth_deg": 45, "tilt_deg": 10, "roll_deg": 90}
    if phase is not None:
        cam["phase"] = phase
    if dropouts is not None:
        cam["dropouts"] = dropouts
    return parse_scenario({
        "duration": 0.2, "fps": fps, "noise": {"sigma_rel": 0.0, "dropout": 0.0},
        "cameras": {"width": 48, "height": 36, "rig": [cam]},
        "trajectory": {"joints": {"joint1": {"center": -0.785, "amplitude": 0.5, "period": 1.0, "phase": joint_phase},
                                  "joint4": {"center": 0.0, "amplitude": 0.8, "period": 0.7,
                                             "phase": joint_phase * 1.0 / 0.7}}},
        "objects": [{"name": "ball", "shape": {"type": "sphere", "radius": 0.08},
                     "motion": {"type": "linear", "position": [0.3 + 2.0 * shift, 0.5, 1.1], "velocity": [2.0, 0, 0]}}],
    })


def test_each_camera_is_rendered_at_its_own_capture_time():
    # a camera half a tick late sees what an on-time camera sees of the scene half a tick later
    robot, dt = _builtin(), 0.5 / 45.0
    late = simulate(_one_camera(phase=dt), robot=robot, chunk=3, progress=False)
    w = 2 * np.pi / 1.0
    ahead = simulate(_one_camera(joint_phase=w * dt, shift=dt), robot=robot, chunk=3, progress=False)
    np.testing.assert_allclose(late.camera_stamps[:, 0], late.stamps + dt, atol=1e-12)
    assert (late.depth > 0).sum() > 100
    # equal up to float32 rounding of the poses (a silhouette pixel may flip)
    assert np.mean(np.abs(late.depth - ahead.depth) > 1e-4) < 2e-3
    assert np.max(np.abs(late.truth.n_visible - ahead.truth.n_visible)) <= 2
    # a dropout: no image (depth 0, camera_valid False, stamp NaN) and no visible pixels
    gone = simulate(_one_camera(dropouts=[[0.05, 0.1]]), robot=robot, chunk=3, progress=False)
    off = (gone.stamps >= 0.05 - 1e-9) & (gone.stamps < 0.1 - 1e-9)
    assert off.sum() == 2 and np.all(np.isnan(gone.camera_stamps[off, 0])) and not gone.camera_valid[off, 0].any()
    assert np.all(gone.depth[off] == 0) and np.all(gone.truth.n_visible[off] == 0)
    assert np.all(gone.truth.n_visible[~off] > 0)


def test_write_recording_puts_each_image_at_its_capture_stamp(tmp_path):
    from mcap.reader import make_reader

    from jaxtrack.io import write_recording

    rec = simulate(_one_camera(phase=0.5 / 45.0, dropouts=[[0.05, 0.1]]), robot=_builtin(), chunk=3, progress=False)
    path = tmp_path / "async.mcap"
    write_recording(path, rec)
    times = {}
    with open(path, "rb") as fh:
        for _, ch, msg in make_reader(fh).iter_messages():
            times.setdefault(ch.topic, []).append(msg.log_time)
    want = rec.start_ns + np.round(rec.camera_stamps[np.isfinite(rec.camera_stamps[:, 0]), 0] * 1e9).astype(np.int64)
    for topic in ("/camera0/depth/image_raw", "/camera0/depth/camera_info"):
        np.testing.assert_array_equal(sorted(times[topic]), want)
    assert len(times["/joint_states"]) == len(rec)


def test_mixed_pixels_make_false_tracks_that_the_flying_pixel_filter_removes():
    """``mixed_pixels`` (crossing with time-of-flight mixed pixels) provokes the failure it
    exists for, and the default's mixed-pixel filter (``flying_angle``) cures it. The same
    compiled step runs twice (the angle is a traced parameter), scored by py-motmetrics
    (``metrics.evaluate``, the demo's scorer): with the filter off (90 deg, the paper's
    pipeline) the blended pixels around the silhouettes start tracks far from both objects;
    with the default the two objects are the only tracks, each keeping one id."""
    from jaxtrack import metrics
    from jaxtrack.config import load_config
    from jaxtrack.pipeline import Tracker

    robot = _builtin()
    rec = simulate(_small("mixed_pixels"), robot=robot, frames=90, first=90, chunk=CHUNK, progress=False)
    s = load_config("default")
    tracker = Tracker(s.config.replace(image_width=SMALL[0], image_height=SMALL[1]), s.params, robot)
    stacked = rec.stacked()
    scores, flying = {}, {}
    for angle in (float(s.params.perception.flying_angle), 90.0):
        _, out = tracker.run(tracker.init(), stacked, params=s.params.replace(flying_angle=angle))
        out = jax.device_get(out)
        scores[angle] = metrics.evaluate(rec.truth, out.tracks, rec.stamps)
        flying[angle] = int(np.sum(out.counts.perception.flying))
    on, off = scores[float(s.params.perception.flying_angle)], scores[90.0]
    assert flying[90.0] == 0 and flying[float(s.params.perception.flying_angle)] > 20 * len(rec)
    # the failure (at this image size, 90 frames: MOTA 0.82, 20 false positives, 12 misses)
    assert off["num_false_positives"] >= 10 and off["mota"] < 0.9
    assert on["num_false_positives"] == 0 and on["num_switches"] == 0
    assert on["mota"] >= 0.98 and on["idf1"] >= 0.98


def test_load_scenario_at_another_image_size_keeps_the_fields_of_view(tmp_path):
    """``load_scenario(name, image_size=(w, h))``: the rig's cameras at that size, each
    camera's field of view (hence fx / width, fy / height) and pose unchanged; everything
    else as in the file; a bad size or a parsed Scenario is a one-line ScenarioError."""
    full = load_scenario("paper")
    small = load_scenario("paper", image_size=(96, 72))
    assert (small.cameras.width, small.cameras.height) == (96, 72)
    f, s = np.asarray(full.cameras.intrinsics, np.float64), np.asarray(small.cameras.intrinsics, np.float64)
    np.testing.assert_allclose(s[:, 0] / 96, f[:, 0] / full.cameras.width, rtol=1e-6)
    np.testing.assert_allclose(s[:, 1] / 72, f[:, 1] / full.cameras.height, rtol=1e-6)
    np.testing.assert_allclose(s[:, 2:], [[47.5, 35.5]] * len(s))
    np.testing.assert_array_equal(small.cameras.extrinsics, full.cameras.extrinsics)
    assert small.cameras.names == full.cameras.names and small.num_frames == full.num_frames
    for bad in [(96,), (0, 72), (96.5, 72), ("a", 72), 96, "96", (float("inf"), 72), (True, True),
                np.ones((2, 2))]:
        with pytest.raises(ScenarioError, match="image_size") as e:
            load_scenario("paper", image_size=bad)
        assert "\n" not in str(e.value) and "paper.yaml" in str(e.value), bad
    with pytest.raises(ScenarioError, match="image_size"):
        load_scenario(full, image_size=(96, 72))
    # a file whose cameras are not a mapping: the parser's own one-line error, as without image_size
    bad_file = tmp_path / "bad.yaml"
    bad_file.write_text("base: paper\ncameras: 5\n")
    with pytest.raises(ScenarioError, match="cameras: expected a mapping") as e:
        load_scenario(bad_file, image_size=(96, 72))
    assert "\n" not in str(e.value)
