"""Compaction (``jaxtrack.compact``) and the step's perception on compacted candidates.

Oracles: numpy on the full arrays for ``bucketed``; ``self_filter_per_camera`` (camera
blocks in frame order) for ``self_filter_by_source``; the step's own perception with only
the last bucket (no compaction: every pixel in frame order) for the compacted perception,
which must agree exactly (the same points, in the same order, reach the same code)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrack import compact, pipeline, sim
from jaxtrack.config import load_config
from jaxtrack.robot import forward_kinematics, load_robot, self_filter
from jaxtrack.robot.filter import self_filter_by_source, self_filter_per_camera

EXACT_TOL = 1e-5  # float32: two evaluations of the same maths


def _body(xs, full):
    x, m = xs
    y = jnp.where(m, 2.0 * x + 1.0, 0.0)
    return (jnp.sum(y), jnp.sum(m.astype(jnp.int32))), (y, m)


@pytest.mark.parametrize("n", [1000, 1001])  # 1000: blocks of 8; 1001: blocks of 32 with padding
@pytest.mark.parametrize("density", [0.0, 0.02, 0.2, 1.0])
def test_bucketed_equals_the_body_on_all_points(n, density):
    rng = np.random.default_rng(int(density * 100) + n)
    x = rng.normal(size=n).astype(np.float32)
    m = rng.uniform(size=n) < density
    fn = jax.jit(lambda x, m: compact.bucketed(m, (x, m), _body, points=(64, 256), fills=(-7.0, False)))
    (s, k), (y, mm) = fn(x, m)
    want = np.where(m, 2.0 * x + 1.0, 0.0)
    np.testing.assert_allclose(float(s), want.sum(), rtol=1e-5, atol=1e-4)
    assert int(k) == int(m.sum())
    np.testing.assert_array_equal(np.asarray(mm), m)
    # rows the body saw hold its values; rows of blocks without any True hold the fill
    saw = np.asarray(y) != -7.0
    np.testing.assert_allclose(np.asarray(y)[saw], want[saw], atol=EXACT_TOL)
    assert np.all(saw[m])
    # vmap (a batched bucket index runs every branch) equals the loop
    xs, ms = np.stack([x, x[::-1]]), np.stack([m, np.roll(m, 5)])
    (sv, kv), (yv, _) = jax.vmap(fn)(xs, ms)
    for i in range(2):
        (si, ki), (yi, _) = fn(xs[i], ms[i])
        np.testing.assert_allclose(float(sv[i]), float(si), rtol=1e-6)
        assert int(kv[i]) == int(ki)
        np.testing.assert_array_equal(np.asarray(yv[i]), np.asarray(yi))


def test_spread_candidates_are_gathered_one_by_one_into_a_small_bucket():
    """Candidates in no scan order touch nearly every block; gathered one by one, the bucket
    is sized by their number (oracle: numpy on all points), under jit and vmap."""
    n, k = 4096, 100
    rng = np.random.default_rng(7)
    x = rng.normal(size=n).astype(np.float32)
    m = np.zeros(n, bool)
    m[rng.choice(n, k, replace=False)] = True
    m[::16] = True  # one candidate in every block of 16 at least: blocks alone would need all of them
    assert compact.active_blocks(m) == n // 16 and compact.blocks_needed(m, by_points=True) == -(-int(m.sum()) // 16)
    # by blocks (the default: depth images) a partly filled block counts whole
    img = np.zeros(n, bool)
    img[np.arange(0, 1024, 2)] = True   # 512 candidates in 64 blocks: the 1024-point bucket by blocks
    assert compact.blocks_needed(img) == compact.active_blocks(img) == 64
    assert compact.bucket_points(compact.blocks_needed(img), n, (512, 1024)) == 1024

    def body(xs, full):
        (s, c), per = _body(xs, full)
        return (s, c, jnp.int32(xs[0].shape[0])), per

    fn = jax.jit(lambda x, m: compact.bucketed(m, (x, m), body, points=(64, 512), fills=(-7.0, False), by_points=True))
    (s, c, rows), (y, mm) = fn(x, m)
    assert int(rows) == 512 < n  # the 512-point bucket, not the whole input
    want = np.where(m, 2.0 * x + 1.0, 0.0)
    np.testing.assert_allclose(float(s), want.sum(), rtol=1e-5, atol=1e-4)
    assert int(c) == int(m.sum())
    np.testing.assert_array_equal(np.asarray(mm), m)
    np.testing.assert_allclose(np.asarray(y), np.where(m, want, -7.0), atol=EXACT_TOL)  # only candidates seen
    # the timing helpers pick and fill the same bucket
    assert compact.bucket_points(compact.blocks_needed(m, by_points=True), n, (64, 512)) == 512
    got = jax.jit(lambda x, m: compact.gather(m, (x, m), 512, by_points=True))(x, m)
    np.testing.assert_array_equal(np.asarray(got[0])[: int(m.sum())], x[m])
    assert not np.asarray(got[1])[int(m.sum()):].any()
    (sv, cv, _), (yv, _) = jax.vmap(fn)(np.stack([x, -x]), np.stack([m, m]))
    np.testing.assert_allclose(np.asarray(yv[0]), np.asarray(y), atol=EXACT_TOL)
    np.testing.assert_allclose(float(sv[1]), np.where(m, -2.0 * x + 1.0, 0.0).sum(), rtol=1e-5, atol=1e-4)
    # the image-like mask: its blocks' bucket, every candidate seen
    fn2 = jax.jit(lambda x, m: compact.bucketed(m, (x, m), body, points=(512, 1024), fills=(-7.0, False)))
    (s2, c2, rows2), (y2, _) = fn2(x, img)
    assert int(rows2) == 1024 and int(c2) == int(img.sum())
    seen = np.repeat(img.reshape(-1, 16).any(axis=1), 16)   # the rest of an active block rides along
    np.testing.assert_allclose(np.asarray(y2), np.where(seen, np.where(img, 2.0 * x + 1.0, 0.0), -7.0), atol=EXACT_TOL)


def test_bucket_index_picks_the_first_size_that_holds_the_count():
    sizes = compact.bucket_sizes([8, 2, 32], 100)
    assert sizes == (2, 8, 32, 100)
    got = [int(compact.bucket_index(jnp.int32(c), sizes)) for c in (0, 2, 3, 8, 9, 33, 100)]
    assert got == [0, 0, 1, 1, 2, 3, 3]


@pytest.fixture(scope="module")
def builtin():
    return load_robot("robolink_rl_dp5")


def test_self_filter_by_source_equals_each_camera_block_at_its_own_joints(builtin):
    """Points of three cameras and a cloud, shuffled: each keeps its own source's answer."""
    rng = np.random.default_rng(3)
    q = np.zeros(builtin.num_joints, np.float32)
    qs = jnp.asarray(np.stack([q + 0.3, q - 0.2, q + 0.1]), jnp.float32)
    q_frame = jnp.asarray(q, jnp.float32)
    per = 256
    pts = jnp.asarray(rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 0.9], (4 * per, 3)), jnp.float32)
    valid = jnp.ones(4 * per, bool)
    want_k, want_s = self_filter_per_camera(builtin, qs, q_frame, pts, valid, 0.02, 1.0, num_depth_points=3 * per)
    source = np.repeat(np.arange(4), per).astype(np.int32)   # 3 = the cloud
    perm = rng.permutation(4 * per)
    fn = jax.jit(lambda p, v, s, m: self_filter_by_source(builtin, qs, q_frame, p, v, s, m, 1.0))
    keep, sdf = fn(pts[perm], valid[perm], jnp.asarray(source[perm]), 0.02)
    np.testing.assert_array_equal(np.asarray(keep), np.asarray(want_k)[perm])
    np.testing.assert_allclose(np.asarray(sdf), np.asarray(want_s)[perm], atol=EXACT_TOL)
    # the poses differ, so the test can fail: camera 0's points against the frame pose differ
    k0, _ = self_filter(builtin, forward_kinematics(builtin, q_frame), pts[:per], valid[:per], 0.02, 1.0)
    assert np.any(np.asarray(k0) != np.asarray(want_k[:per]))
    keeps, _ = jax.vmap(fn, (None, None, None, 0))(pts[perm], valid[perm], jnp.asarray(source[perm]),
                                                  jnp.asarray([0.0, 0.05]))
    np.testing.assert_array_equal(np.asarray(keeps[0]), np.asarray(fn(pts[perm], valid[perm],
                                                                      jnp.asarray(source[perm]), 0.0)[0]))


@pytest.fixture(scope="module")
def paper_frames(builtin):
    rec = sim.simulate(sim.load_scenario("paper"), robot=builtin, seed=1, progress=False, frames=3)
    return [rec.frame(i) for i in range(len(rec))]


def _perceive_all(config, params, robot, frames, buckets, monkeypatch):
    monkeypatch.setattr(compact, "POINT_BUCKETS", buckets)
    fn = jax.jit(lambda p, f: pipeline.perceive(p, f, config=config, robot=robot))
    return [jax.device_get(fn(params, pipeline._as_jnp_frame(f))) for f in frames]


def _assert_same(a, b):
    la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for (path, x), y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), atol=EXACT_TOL,
                                   err_msg=jax.tree_util.keystr(path))


@pytest.mark.parametrize("per_camera", [False, True])
def test_compacted_perception_equals_perception_of_every_pixel(builtin, paper_frames, per_camera, monkeypatch):
    s = load_config("default")
    config = s.config.replace(point_labels=True)
    frames = paper_frames
    if per_camera:  # each camera exposed at other joints: the self-filter poses the robot per camera
        frames = [dataclasses.replace(f, camera_joints=np.stack([np.asarray(f.joints) + d for d in
                                                                 (0.0, 0.05, -0.05, 0.1)]).astype(np.float32))
                  for f in frames]
    small = _perceive_all(config, s.params, builtin, frames, (8192, 16384, 32768), monkeypatch)
    full = _perceive_all(config, s.params, builtin, frames, (), monkeypatch)
    for a, b in zip(small, full):
        _assert_same(a, b)
    cand = int(np.asarray(small[0].counts.points_in - small[0].counts.invalid - small[0].counts.out_of_range
                          - small[0].counts.outside_crop))
    assert 0 < cand < 32768 < config.total_points  # a small bucket was used, not the whole frame
    assert int(small[0].counts.clusters) >= 1 and int(small[0].counts.on_robot) > 0


def test_a_shuffled_point_cloud_is_perceived_in_a_small_bucket(builtin, paper_frames, monkeypatch):
    """A point cloud in no scan order (a paper frame's pixels, shuffled): the compacted
    perception equals the perception of every point although nearly every block holds a
    candidate (oracle: the step's perception with only the last bucket)."""
    from jaxtrack.cameras import deproject_numpy
    from jaxtrack.types import Frame

    fr = paper_frames[1]
    pts = np.concatenate([deproject_numpy(fr.depth[c], fr.intrinsics[c], fr.extrinsics[c]) for c in
                          range(fr.depth.shape[0])]).astype(np.float32)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    pts = pts[np.random.default_rng(0).permutation(len(pts))]
    s = load_config("default")
    config = s.config.replace(num_cameras=0, max_points=len(pts), point_labels=True)
    frame = Frame(stamp=np.float32(0.0), joints=np.asarray(fr.joints, np.float32), points=pts,
                  valid=np.ones(len(pts), bool))
    cand = jax.jit(lambda p, f: pipeline.candidates(p.perception, f, config=config).candidate)(
        s.params, pipeline._as_jnp_frame(frame))
    blocks, need = compact.active_blocks(cand), compact.blocks_needed(cand, by_points=True)
    assert need * 16 <= 32768 < blocks * 16  # by blocks the whole cloud; by points a small bucket
    small = _perceive_all(config, s.params, builtin, [frame], (8192, 16384, 32768), monkeypatch)
    full = _perceive_all(config, s.params, builtin, [frame], (), monkeypatch)
    _assert_same(small[0], full[0])
    assert int(small[0].counts.clusters) >= 1 and int(small[0].counts.on_robot) > 0


def test_bench_stages_time_the_steps_own_buckets(builtin):
    """``jaxtrack bench``'s stages on small images of the paper rig: every stage timed on
    every frame, the clustering stage fed the points the step clusters (oracle: the step's
    own perception with point labels: its kept points)."""
    from conftest import small_scenario
    from jaxtrack import bench

    rec = sim.simulate(small_scenario("paper", (64, 48)), robot=builtin, seed=2, progress=False, frames=4)
    s = load_config("default")
    c, h, w = rec.depth.shape[1:]
    config = s.config.replace(num_cameras=c, image_height=h, image_width=w)
    tracker = pipeline.Tracker(config, s.params, builtin)
    frames = bench._device_frames(rec, 4)
    stages, kept = bench._stages(config, tracker.params, jax.device_put(builtin), tracker, frames)
    assert set(stages) == {"deproject_and_cuts", "self_filter", "cluster", "background", "track"}
    assert all(v["n"] == 4 and v["median_ms"] > 0 for v in stages.values())
    assert stages["track"]["program"]["kernels"] > 10
    fn = jax.jit(lambda p, f: pipeline.perceive(p, f, config=config.replace(point_labels=True), robot=builtin))
    for fr, pts in zip(frames, kept):
        per = fn(tracker.params, fr)
        want = np.asarray(per.points)[np.asarray(per.keep)]
        # same points (rows); two compilations of the deprojection may round differently by an ulp
        np.testing.assert_allclose(pts[np.lexsort(pts.T)], want[np.lexsort(want.T)], atol=EXACT_TOL, rtol=0)
        assert len(pts) > 0


def test_program_size_counts_instructions_and_the_kernels_that_run():
    """``timing.program_size`` on programs whose kernels are known: ``x + 1`` is one fused
    kernel; multiply, sort, add, sort, multiply are five (a sort is never fused), and the
    instruction count includes the fused bodies and the sorts' comparators."""
    from jaxtrack.timing import _opcode, program_size

    one = program_size(jax.jit(lambda x: x + 1).lower(jnp.ones(4)).compile())
    five = program_size(jax.jit(lambda x: jnp.sort(jnp.sort(x * 2) + 1) * 3).lower(jnp.ones(4)).compile())
    assert one["kernels"] == 1 and five["kernels"] == 5
    assert five["instructions"] > one["instructions"] >= 3

    # a loop over a tuple carry (its shape has spaces in it) is one kernel at the top level
    def loop(x, n):
        return jax.lax.while_loop(lambda c: c[0] < n, lambda c: (c[0] + 1, jnp.sort(c[1]) * 2.0), (0, x))[1]

    looped = program_size(jax.jit(loop).lower(jnp.ones(4), 3).compile())
    assert looped["kernels"] >= 1 and looped["instructions"] > one["instructions"]
    assert _opcode("(s32[], f32[4]{0}, /*index=2*/(f32[2], s32[])) while(%tuple), condition=%c, body=%b") == "while"
    assert _opcode("f32[32,9]{1,0} fusion(%a, %b), kind=kLoop") == "fusion"
