"""The host time base of ``Tracker`` (epoch stamps in, small float32 seconds to the step,
exact re-anchoring) and ``Frame.from_points`` / ``Frame.from_depth``."""

import dataclasses

import jax
import numpy as np
import pytest

from jaxtrack import Tracker
from jaxtrack.types import Config, Frame

SEVEN_DAYS_NS = 7 * 86_400 * 10**9
EPOCH_NS = 1_700_000_000 * 10**9
POS_TOL, VEL_TOL = 1e-4, 1e-3  # m, m/s: the time base's targets
RATE, SECONDS, CAP = 5.0, 150.0, 64  # 150 s crosses the 64 s re-anchoring twice


def _blob_frames(stamps):
    """A 30-point blob moving at 0.02 m/s in x; Frame.from_points with stamps as given."""
    rng = np.random.default_rng(0)
    out = []
    for i, s in enumerate(stamps):
        t = i / RATE
        pts = rng.normal(0, 0.01, (30, 3)) + [-1.5 + 0.02 * t, 0.3, 0.5]
        out.append(Frame.from_points(pts, capacity=CAP, stamp=s))
    return out


def _stack(frames):
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *frames)


@pytest.fixture(scope="module")
def tracker():
    from jaxtrack.types import Params

    # wide volume / count gates: a 30-point blob's volume is noisy; this test is about time
    return Tracker(Config(num_cameras=0, max_points=CAP, max_clusters=4, max_tracks=4),
                   Params().replace(f_V=10.0, f_n=10.0))


def _tracks(tracker, frames):
    _, out = tracker.run(tracker.init(), _stack(frames))
    alive = np.asarray(out.tracks.id) >= 0
    return np.asarray(out.tracks.position), np.asarray(out.tracks.velocity), alive


def test_epoch_stamps_give_the_tracks_of_relative_stamps(tracker):
    n = int(SECONDS * RATE)
    k = np.arange(n, dtype=np.int64)
    rel_ns = k * int(1e9 / RATE)
    base = _tracks(tracker, _blob_frames(rel_ns * 1e-9))  # float64 seconds from 0
    v = base[1][-1][base[2][-1]]
    assert v.shape[0] == 1 and abs(v[0, 0] - 0.02) < 0.018  # the blob's velocity, not 0 (the default filter is tuned for agile objects: its velocity noise on a 1 cm-noise blob is ~1 cm/s)
    for shifted in (EPOCH_NS + rel_ns, EPOCH_NS + SEVEN_DAYS_NS + rel_ns,  # int64 ns
                    (EPOCH_NS + rel_ns) * 1e-9):  # ROS epoch float64 seconds
        got = _tracks(tracker, _blob_frames(shifted))
        np.testing.assert_array_equal(got[2], base[2])
        np.testing.assert_allclose(got[0][base[2]], base[0][base[2]], atol=POS_TOL)
        np.testing.assert_allclose(got[1][base[2]], base[1][base[2]], atol=VEL_TOL)


def test_step_loop_equals_run_across_re_anchoring(tracker):
    n = int(SECONDS * RATE)
    stamps = EPOCH_NS + np.arange(n, dtype=np.int64) * int(1e9 / RATE)
    frames = _blob_frames(stamps)
    pos, vel, alive = _tracks(tracker, frames)
    state = tracker.init()
    for i, f in enumerate(frames):
        state, out = tracker.step(state, f)
        if i in (319, 320, 321, n - 1):  # around the re-anchoring at 64 s (frame 320)
            a = np.asarray(out.tracks.id) >= 0
            np.testing.assert_array_equal(a, alive[i])
            np.testing.assert_allclose(np.asarray(out.tracks.position)[a], pos[i][a], atol=1e-5)
            np.testing.assert_allclose(np.asarray(out.tracks.velocity)[a], vel[i][a], atol=1e-4)
    assert tracker.timebase.anchor_ns > stamps[0]
    assert 0 < float(out.stamp) < 64.0  # the step only ever saw small stamps
    assert float(state.last_stamp) < 64.0


def test_from_points_pads_masks_and_refuses_what_does_not_fit():
    f = Frame.from_points(np.array([[0, 0, 1.0], [np.nan, 0, 0], [1, 2, 3]]), capacity=5, stamp=3, joints=[0.1])
    assert f.points.shape == (5, 3) and f.valid.tolist() == [True, False, True, False, False]
    assert f.stamp.dtype == np.int64 and f.joints.tolist() == [np.float32(0.1)]
    cfg = Config(num_cameras=0, max_points=4)
    assert Frame.from_points(np.zeros((4, 3)), capacity=cfg).points.shape == (4, 3)
    with pytest.raises(ValueError, match="max_points"):
        Frame.from_points(np.zeros((5, 3)), capacity=cfg)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Frame.from_points(np.zeros((5, 2)), capacity=8)
    with pytest.raises(ValueError, match="num_cameras: 0"):
        Frame.from_points(np.zeros((1, 3)), capacity=Config())


def test_from_depth_pads_and_tracker_names_the_key():
    cfg = Config(num_cameras=2, image_height=4, image_width=5, max_clusters=2, max_tracks=2)
    d = np.full((2, 3, 4), 1.5, np.float32)
    f = Frame.from_depth(d, [[2, 2, 1, 1]] * 2, np.stack([np.eye(4)] * 2), stamp=0.5, config=cfg)
    assert f.depth.shape == (2, 4, 5) and np.all(f.depth[:, 3] == 0) and np.all(f.depth[:, :3, :4] == 1.5)
    with pytest.raises(ValueError, match="image_height"):
        Frame.from_depth(np.zeros((2, 6, 5)), [[1, 1, 1, 1]] * 2, np.stack([np.eye(4)] * 2), config=cfg)
    with pytest.raises(ValueError, match="num_cameras"):
        Frame.from_depth(np.zeros((3, 4, 5)), [[1, 1, 1, 1]] * 3, np.stack([np.eye(4)] * 3), config=cfg)
    tr = Tracker(cfg)
    with pytest.raises(ValueError, match="Frame.from_points"):
        tr.step(tr.init(), Frame.from_points(np.zeros((3, 3)), capacity=3))
    cloud = Tracker(Config(num_cameras=0, max_points=3, max_clusters=2, max_tracks=2))
    with pytest.raises(ValueError, match="max_points"):
        cloud.step(cloud.init(), Frame.from_points(np.zeros((3, 3)), capacity=4))
    with pytest.raises(ValueError, match="num_cameras = 0"):
        cloud.step(cloud.init(), dataclasses.replace(Frame.from_points(np.zeros((3, 3)), capacity=3), depth=f.depth))


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e30])
def test_a_stamp_that_is_not_a_time_keeps_the_state_and_is_counted(tracker, bad):
    frames = _blob_frames(np.arange(6) * 0.2)
    state = tracker.init()
    for f in frames[:5]:
        state, _ = tracker.step(state, f)
    before = tracker.timebase.rejected
    with pytest.warns(RuntimeWarning, match="not a time"):
        kept, out = tracker.step(state, dataclasses.replace(frames[5], stamp=np.float64(bad)))
    for a, b in zip(jax.tree_util.tree_leaves(kept), jax.tree_util.tree_leaves(state), strict=True):
        np.testing.assert_array_equal(a, b)
    assert tracker.timebase.rejected == before + 1 and np.isfinite(np.asarray(out.tracks.position)).all()
    state, out = tracker.step(kept, frames[5])  # the next good frame goes on
    assert np.isfinite(np.asarray(state.x)).all() and float(out.stamp) == pytest.approx(1.0)
