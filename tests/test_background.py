"""Static scenery removal (jaxtrack.background): occupancy learning vs a numpy oracle of the
rule, the frozen model, the robot excluded from learning, RANSAC + least-squares planes vs
numpy, jit/vmap over the traced thresholds, the stage inside the fused step, files."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrack import Config, Frame, Params, pipeline
from jaxtrack import background as B
from jaxtrack.types import TRACK_CONFIRMED

N = 4096
CFG = Config(num_cameras=0, max_points=N, voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2), grid_shape=(40, 40, 44),
             max_voxels=2048, max_clusters=8, max_tracks=8)
PARAMS = Params().replace(crop_min=[-1.0, -1.0, -0.1], crop_max=[1.0, 1.0, 2.0], min_cluster_points=20, f_V=1.0)
ANGLE_TOL_DEG = 0.2  # RANSAC + least squares vs the numpy least-squares plane of the true inliers
OFFSET_TOL_M = 1e-3
TRUTH_ANGLE_TOL_DEG = 0.5  # vs the plane the points were drawn from (1 mm noise, 4096-point sample)
TRUTH_OFFSET_TOL_M = 2e-3


def _counts(per):
    """A Perception's counts as {name: int}."""
    return {f.name: int(getattr(per.counts, f.name)) for f in dataclasses.fields(per.counts)}


def _pad(pts, n=N):
    out = np.zeros((n, 3), np.float32)
    valid = np.zeros(n, bool)
    out[: len(pts)] = pts
    valid[: len(pts)] = True
    return out, valid


def _frame(pts, t=0.0, joints=None):
    p, v = _pad(pts)
    return Frame(stamp=np.float32(t), joints=np.zeros(0, np.float32) if joints is None else joints, points=p, valid=v)


def _scenery(rng, n_floor=1500, n_wall=1000):
    """Noisy floor (z = 0.025) and a wall (x = 0.775), mid-voxel, ~2.6 points per voxel and
    frame: what a background should learn."""
    floor = np.c_[rng.uniform(-0.6, 0.6, n_floor), rng.uniform(-0.6, 0.6, n_floor), 0.025 + rng.normal(0, 0.003, n_floor)]
    wall = np.c_[0.775 + rng.normal(0, 0.003, n_wall), rng.uniform(-0.6, 0.6, n_wall), rng.uniform(0.05, 0.85, n_wall)]
    return np.concatenate([floor, wall]).astype(np.float32)


def _person(rng, center=(0.0, 0.0), n=600):
    """A standing person-sized box of points, 0.1 .. 1.7 m above the floor."""
    return np.c_[rng.uniform(center[0] - 0.15, center[0] + 0.15, n), rng.uniform(center[1] - 0.1, center[1] + 0.1, n),
                 rng.uniform(0.1, 1.7, n)].astype(np.float32)


def _oracle_cells(pts, valid, origin, voxel, shape):
    f = np.floor((pts.astype(np.float32) - np.asarray(origin, np.float32)) * np.float32(1.0 / voxel))
    inside = valid & np.all((f >= 0) & (f < np.asarray(shape)), axis=1)
    ijk = np.clip(f, 0, np.asarray(shape) - 1).astype(np.int64)
    return ijk[:, 0] + shape[0] * (ijk[:, 1] + shape[1] * ijk[:, 2]), inside


def _oracle_counts(frames, params, config):
    """The occupancy rule in numpy: per voxel, the number of frames with >= 1 kept point."""
    counts = np.zeros(int(np.prod(config.grid_shape)), np.int64)
    lo, hi = np.asarray(params.get("crop_min")), np.asarray(params.get("crop_max"))
    for fr in frames:
        keep = fr.valid & np.all((fr.points >= lo) & (fr.points <= hi), axis=1)
        lin, inside = _oracle_cells(fr.points, keep, config.grid_origin, config.voxel_size, config.grid_shape)
        counts[np.unique(lin[inside])] += 1
    return counts


def _oracle_background(bg, pts, keep, fraction):
    lin, inside = _oracle_cells(pts, keep, bg.origin, bg.voxel_size, bg.shape)
    c = bg.counts[lin].astype(np.float32)
    return inside & (c > 0) & (c >= np.float32(fraction) * np.float32(bg.frames))


@pytest.fixture(scope="module")
def learned():
    """A background learned over 12 frames where a visitor passes through once (3 frames)."""
    rng = np.random.default_rng(0)
    frames = []
    for i in range(12):
        pts = _scenery(rng)
        if 4 <= i < 7:
            pts = np.concatenate([pts, _person(rng, center=(-0.4 + 0.2 * i, 0.3))])
        frames.append(_frame(pts, t=i / 45))
    bg = B.learn(frames, config=CFG, params=PARAMS, seconds=None)
    return bg, frames


def test_learning_counts_equal_the_numpy_occupancy_rule(learned):
    bg, frames = learned
    assert bg.frames == 12 and bg.counts.dtype == np.uint16
    np.testing.assert_array_equal(bg.counts, _oracle_counts(frames, PARAMS, CFG))
    # a learning window in seconds takes only the first frames
    short = B.learn(frames, config=CFG, params=PARAMS, seconds=5.5 / 45)
    assert short.frames == 6
    np.testing.assert_array_equal(short.counts, _oracle_counts(frames[:6], PARAMS, CFG))


@pytest.mark.parametrize("fraction", [0.0, 0.3, 0.5, 0.9, 1.0])
def test_removal_equals_the_oracle_under_jit(learned, fraction):
    bg, frames = learned
    rng = np.random.default_rng(1)
    pts = np.concatenate([_scenery(rng), _person(rng, center=(-0.3, -0.4))])
    fr = _frame(pts)
    keep = jnp.asarray(fr.valid)
    f = jax.jit(lambda p, x, k: B.remove(bg, p, x, k))
    rest, n_bg, n_pl = f(PARAMS.replace(background_fraction=fraction), jnp.asarray(fr.points), keep)
    expect = _oracle_background(bg, fr.points, fr.valid, fraction)
    np.testing.assert_array_equal(np.asarray(rest), fr.valid & ~expect)
    assert int(n_bg) == int(expect.sum()) and int(n_pl) == 0
    assert bg.background_voxels(fraction).sum() == np.sum((bg.counts > 0) & (bg.counts >= np.float32(fraction) * 12))


def test_vmap_over_thresholds_equals_one_by_one(learned):
    bg, _ = learned
    rng = np.random.default_rng(2)
    table = _table_points(rng, n=1500)
    pbg = B.learn([_frame(table)], config=CFG, params=PARAMS, occupancy=False, planes=1)
    both = dataclasses.replace(pbg, counts=bg.counts, frames=bg.frames)
    pts = np.concatenate([_scenery(rng, 1000, 600), table, _person(rng, center=(0.2, -0.3))])
    fr = _frame(pts)
    fractions = jnp.array([0.1, 0.5, 0.95], jnp.float32)
    dists = jnp.array([0.002, 0.01, 0.03], jnp.float32)
    params = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), PARAMS)
    params = params.replace(background_fraction=fractions, plane_distance=dists)
    rest, n_bg, n_pl = jax.jit(jax.vmap(lambda p: B.remove(both, p, jnp.asarray(fr.points), jnp.asarray(fr.valid))))(params)
    for i in range(3):
        on_bg = _oracle_background(both, fr.points, fr.valid, float(fractions[i]))
        n, d = both.planes[0, :3], both.planes[0, 3]
        s = fr.points @ both.plane_axes[0].T
        in_ext = np.all((s >= both.plane_extent[0, :, 0]) & (s <= both.plane_extent[0, :, 1]), axis=1)
        on_pl = fr.valid & ~on_bg & (np.abs(fr.points @ n + d) <= float(dists[i])) & in_ext
        # float32 products summed in another order: allow the points within 1e-6 m of the threshold to differ
        dist = np.abs(fr.points.astype(np.float64) @ n + d)
        edge = np.abs(dist - float(dists[i])) < 1e-6
        got = np.asarray(rest[i])
        np.testing.assert_array_equal(got[~edge], (fr.valid & ~on_bg & ~on_pl)[~edge])
        assert int(n_bg[i]) == on_bg.sum()
        assert abs(int(n_pl[i]) - on_pl.sum()) <= edge.sum()
    assert int(n_pl[0]) < int(n_pl[1]) < int(n_pl[2])  # the traced threshold acts


def test_still_person_after_learning_is_kept_and_tracked(learned):
    """The model is frozen: a person who walks in after learning and stands still for 2 s is
    never absorbed; its points are clustered and it is a confirmed track at the end."""
    bg, _ = learned
    cfg = CFG.replace(background=bg)
    tracker = pipeline.Tracker(cfg, PARAMS, robot=None)
    rng = np.random.default_rng(3)
    person = _person(rng, center=(-0.2, -0.5))
    frames = [_frame(np.concatenate([_scenery(rng), person]), t=i / 45) for i in range(90)]
    stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *frames)
    _, out = tracker.run(tracker.init(), stacked)
    c = jax.device_get(out.counts)
    assert np.all(c.clusters == 1) and np.all(c.tracks_alive == 1)
    # the person's voxels were empty while learning: none of its points is ever background
    lin, inside = _oracle_cells(person, np.ones(len(person), bool), bg.origin, bg.voxel_size, bg.shape)
    assert np.all(bg.counts[lin[inside]] == 0)
    assert np.all(c.clustered == len(person))
    # bookkeeping: every point is accounted for by exactly one stage
    total = (c.invalid + c.out_of_range + c.outside_crop + c.on_robot + c.on_background + c.on_plane + c.outside_grid
             + c.clustered + c.noise + c.voxels_dropped)
    np.testing.assert_array_equal(total, c.points_in)
    tr = jax.device_get(out.tracks)
    last = tr.id[-1] >= 0
    assert tr.status[-1][last].tolist() == [TRACK_CONFIRMED]
    np.testing.assert_allclose(tr.position[-1][last][0], person.mean(0), atol=0.01)
    # the same model without the frozen rule would be a different file: learning again absorbs the person
    relearned = B.learn(frames[:45], config=CFG, params=PARAMS)
    lin2, _ = _oracle_cells(person, np.ones(len(person), bool), bg.origin, bg.voxel_size, bg.shape)
    assert np.all(relearned.background_voxels(0.5)[lin2[inside]])


def test_robot_points_are_not_learned():
    """Learning sees points after the self-filter: voxels on the robot stay empty in the model
    (and are filled when the same frames are learned without the robot)."""
    from jaxtrack.reference import shapes_signed_distance_numpy, shapes_to_numpy
    from jaxtrack.robot import forward_kinematics, load_robot, robot_shapes

    robot = load_robot("robolink_rl_dp5")
    q = np.array([0.3, 0.4, -1.2, 0.2, 0.0], np.float32)[: robot.num_joints]
    shapes = shapes_to_numpy(robot_shapes(robot, forward_kinematics(robot, q)))
    rng = np.random.default_rng(4)
    cand = rng.uniform([-0.6, -0.6, 0.03], [0.6, 0.6, 1.0], (200_000, 3)).astype(np.float32)
    sdf = shapes_signed_distance_numpy(shapes, cand)
    surface = cand[np.abs(sdf) < 0.004][:1200]
    halo = cand[(sdf > 0.03) & (sdf < 0.04)][:400]  # kept by the 2 cm self-filter, within its 5 cm band
    scenes = [_scenery(rng, 1000, 800) for _ in range(4)]
    frames = [_frame(np.concatenate([sc, surface, halo]), t=i / 45, joints=q) for i, sc in enumerate(scenes)]
    with_robot = B.learn(frames, config=CFG, params=PARAMS, robot=robot)
    without = B.learn(frames, config=CFG, params=PARAMS, robot=None)
    lin, inside = _oracle_cells(surface, np.ones(len(surface), bool), CFG.grid_origin, CFG.voxel_size, CFG.grid_shape)
    # robot-only voxels: voxels the scenery never touches
    scen = np.zeros(with_robot.counts.size, bool)
    for sc in scenes:
        sl, si = _oracle_cells(sc, np.ones(len(sc), bool), CFG.grid_origin, CFG.voxel_size, CFG.grid_shape)
        scen[sl[si]] = True
    hl, hi = _oracle_cells(halo, np.ones(len(halo), bool), CFG.grid_origin, CFG.voxel_size, CFG.grid_shape)
    in_halo = np.zeros_like(scen)
    in_halo[hl[hi]] = True
    in_surface = np.zeros_like(scen)
    in_surface[lin[inside]] = True
    robot_only = np.flatnonzero(in_surface & ~scen & ~in_halo)
    halo_only = np.flatnonzero(in_halo & ~scen & ~in_surface)
    assert len(robot_only) > 50
    assert np.all(with_robot.counts[robot_only] == 0)
    assert np.all(without.counts[robot_only] == 4)
    assert len(halo_only) > 20 and np.all(with_robot.counts[halo_only] == 0)  # robot_band: one 5 cm voxel
    no_band = B.learn(frames, config=CFG, params=PARAMS, robot=robot, robot_band=0.0)
    assert np.all(no_band.counts[robot_only] == 0) and np.all(no_band.counts[halo_only] == 4)


def _table_points(rng, n=3000, normal=(0.05, -0.08, 1.0), d=-0.7, noise=0.001):
    """A tilted table top (unit normal ``normal``, n.x + d = 0), 1 mm noise."""
    nrm = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    u = np.cross(nrm, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    c = -d * nrm
    a, b = rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n)
    return (c + a[:, None] * u + b[:, None] * v + rng.normal(0, noise, n)[:, None] * nrm).astype(np.float32)


def _numpy_lsq(pts):
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[-1]
    return n, -n @ c


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(abs(np.dot(a, b)) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_plane_fit_matches_numpy_least_squares_on_a_synthetic_table():
    rng = np.random.default_rng(5)
    normal, d = np.array([0.05, -0.08, 1.0]), -0.7
    table = _table_points(rng, normal=normal, d=d)
    nrm = normal / np.linalg.norm(normal)
    on_top = _table_points(rng, n=300, normal=normal, d=d) + rng.uniform(0.02, 0.15, (300, 1)) * nrm  # objects on it
    objects = np.concatenate([on_top * [0.3, 0.3, 1.0], rng.uniform(-1, 1, (300, 3))]).astype(np.float32)  # + clutter
    wall = np.c_[np.full(1500, 0.6) + rng.normal(0, 0.001, 1500), rng.uniform(-0.5, 0.5, 1500),
                 rng.uniform(0.75, 1.5, 1500)].astype(np.float32)
    pts = np.concatenate([table, wall, objects])
    valid = np.ones(len(pts), bool)
    fit = jax.jit(lambda p, v, t, k: B.fit_planes(p, v, t, k, num_planes=3))
    planes, axes, ext, inl, ok = jax.device_get(fit(pts, valid, 0.005, jax.random.PRNGKey(0)))
    assert ok.tolist() == [True, True, False]  # table, wall, then no third plane among the clutter
    # plane 0 is the table: vs the numpy least-squares plane of its true inliers, and vs the truth
    n_np, d_np = _numpy_lsq(table.astype(np.float64))
    assert _angle_deg(planes[0, :3], n_np) < ANGLE_TOL_DEG
    assert abs(abs(planes[0, 3]) - abs(d_np)) < OFFSET_TOL_M
    assert _angle_deg(planes[0, :3], nrm) < TRUTH_ANGLE_TOL_DEG
    assert np.dot(planes[0, :3], nrm) > 0  # oriented up: the objects are on its positive side
    assert abs(planes[0, 3] - d) < TRUTH_OFFSET_TOL_M
    assert abs(inl[0] - len(table)) < 0.02 * len(table)
    n_w, _ = _numpy_lsq(wall.astype(np.float64))
    assert _angle_deg(planes[1, :3], n_w) < ANGLE_TOL_DEG
    # the extent holds the table and a wall point far beyond it is not "on" the table
    s = table @ axes[0].T
    assert np.all((s >= ext[0, :, 0]) & (s <= ext[0, :, 1]))
    bg = B.Background(CFG.grid_origin, CFG.voxel_size, CFG.grid_shape, planes=planes[:1], plane_axes=axes[:1],
                      plane_extent=ext[:1], plane_inliers=inl[:1])
    far = (-d * nrm + 2.0 * axes[0, 0]).astype(np.float32)[None]  # on the plane, 2 m off the table
    keep, _, n_pl = B.remove(bg, PARAMS, jnp.asarray(np.concatenate([far, table[:5]])), jnp.ones(6, bool))
    assert np.asarray(keep).tolist() == [True] + [False] * 5 and int(n_pl) == 5
    # support_pose puts the table at z = 0
    T = bg.support_pose(0)
    z = table @ T[:3, :3].T + T[:3, 3]
    assert abs(np.median(z[:, 2])) < 1e-3 and np.std(z[:, 2]) < 2e-3


def test_learned_planes_remove_the_table_in_the_step():
    rng = np.random.default_rng(6)
    table = _table_points(rng, normal=(0, 0, 1), d=-0.7)
    can = np.c_[rng.uniform(-0.05, 0.05, 400), rng.uniform(-0.05, 0.05, 400), rng.uniform(0.71, 0.85, 400)]
    fr = _frame(np.concatenate([table, can]).astype(np.float32))
    params = PARAMS.replace(plane_distance=0.01)
    bg = B.learn([fr], config=CFG, params=params, occupancy=False, planes=1)
    assert bg.counts is None and bg.num_planes == 1
    per = jax.jit(lambda p, f: pipeline.perceive(p, f, config=CFG.replace(background=bg)))(params, fr)
    c = _counts(per)
    assert c["on_plane"] >= len(table) and c["on_background"] == 0
    assert c["clusters"] == 1  # the can alone (its bottom centimetre went with the table)
    plain = _counts(jax.jit(lambda p, f: pipeline.perceive(p, f, config=CFG))(params, fr))
    assert plain["clusters"] == 1 and plain["clustered"] == len(table) + len(can)  # one blob: table + can


def test_save_load_round_trip_and_config(tmp_path, learned):
    from jaxtrack.config import ConfigError, dump_config, load_config

    bg, _ = learned
    rng = np.random.default_rng(7)
    planes = B.learn([_frame(_table_points(rng))], config=CFG, params=PARAMS, occupancy=False, planes=1)
    both = dataclasses.replace(bg, planes=planes.planes, plane_axes=planes.plane_axes, plane_extent=planes.plane_extent,
                               plane_inliers=planes.plane_inliers)
    path = tmp_path / "scene.npz"
    B.save(both, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.npz"]  # no temp file left
    back = B.load(path)
    assert back == both and hash(back) == hash(both) and back.source == str(path)
    np.testing.assert_array_equal(back.counts, both.counts)
    for k in ("planes", "plane_axes", "plane_extent", "plane_inliers"):
        np.testing.assert_array_equal(getattr(back, k), getattr(both, k))
    assert back.frames == both.frames and back.shape == both.shape and back.meta == both.meta
    # a tracker config names the file relative to itself
    (tmp_path / "cell.yaml").write_text("base: default\nconfig:\n  background: scene.npz\nparams:\n  plane_distance: 0.01\n")
    s = load_config(tmp_path / "cell.yaml")
    assert s.config.background == both and float(s.params.get("plane_distance")) == pytest.approx(0.01)
    assert "background: " + str(path) in dump_config(s)
    assert Config(num_cameras=0, max_points=8, background=str(path)).background == both
    # errors name the file and the key
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        B.load(tmp_path / "bad.npz")
    (tmp_path / "bad.yaml").write_text("config:\n  background: missing.npz\n")
    with pytest.raises(ConfigError, match="config.background.*missing.npz"):
        load_config(tmp_path / "bad.yaml")
    (tmp_path / "frac.yaml").write_text("params:\n  background_fraction: 1.5\n")
    with pytest.raises(ConfigError, match="background_fraction"):
        load_config(tmp_path / "frac.yaml")


def test_failed_save_leaves_the_old_file_and_no_temp(tmp_path, learned, monkeypatch):
    bg, _ = learned
    path = tmp_path / "scene.npz"
    path.write_bytes(b"old")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError):
        B.save(bg, path)
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["scene.npz"]


def _table_and_box_recording(t=45, h=48, w=64, box_from=15, seed=0):
    """One camera 2 m above the floor: a static table top (0.5 m high) all along, and a box
    (0.7 m high) that appears at frame ``box_from`` and stands still; 2 mm depth noise."""
    from jaxtrack.cameras import look_at
    from jaxtrack.dataset import Recording

    rng = np.random.default_rng(seed)
    fx = 60.0  # 2.5 cm between pixels on the table
    intr = np.array([[fx, fx, (w - 1) / 2, (h - 1) / 2]], np.float32)
    ext = look_at([0.0, 0.0, 2.0], [0.0, 0.0, 0.0], up=(0, 1, 0))[None]
    v, u = np.mgrid[0:h, 0:w]
    table = (u >= 4) & (u < 24)
    box = (u >= 40) & (u < 52) & (np.abs(v - h / 2) < 8)
    depth = np.zeros((t, 1, h, w), np.float32)
    for k in range(t):
        d = np.where(table, 1.5, 2.0)
        if k >= box_from:
            d = np.where(box, 1.3, d)
        depth[k, 0] = d + rng.normal(0, 0.002, (h, w))
    return Recording(stamps=np.arange(t) / 45.0, joint_names=("j1",), joints=np.zeros((t, 1), np.float32),
                     depth=depth, intrinsics=intr, extrinsics=ext, camera_frames=("cam",), base_frame="base_link",
                     start_ns=1_000_000_000)


@pytest.mark.slow
def test_track_flags_learn_save_and_load_a_background(tmp_path, capsys):
    """`jaxtrack track --learn-background 0.3 --save-background F`: the table (static during the
    first 0.3 s) is removed, the box that appears later is the only track; `--background F`
    gives the same."""
    import json

    from jaxtrack import io as jio
    from jaxtrack.cli import main

    src = tmp_path / "scene.mcap"
    jio.write_recording(src, _table_and_box_recording(), depth_encoding="32FC1")
    (tmp_path / "cell.yaml").write_text("base: default\nparams:\n  min_cluster_points: 5\n")
    common = ["track", str(src), "--config", str(tmp_path / "cell.yaml"), "--no-robot", "--json"]
    bg_file = tmp_path / "cell_background.npz"

    def run(*flags):
        assert main(common + list(flags)) == 0
        return json.loads(capsys.readouterr().out)

    learned = run("--learn-background", "0.3", "--save-background", str(bg_file))
    assert learned["tracks_seen"] == 1 and bg_file.exists()
    bg = B.load(bg_file)
    assert bg.frames == 14 and bg.num_planes == 0
    sc = learned["scenery_removed"]
    assert sc["on_background"] > 0.9 * 20 * 48 * 45 and sc["on_plane"] == 0  # the table's pixels, every frame
    loaded = run("--background", str(bg_file))
    assert loaded["tracks_seen"] == 1 and loaded["scenery_removed"]["on_background"] == sc["on_background"]
    # a bad combination is one line and exit 2
    assert main(common + ["--background", str(bg_file), "--remove-plane"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--background FILE.npz" in err[0]
