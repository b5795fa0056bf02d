"""Live view: publish never waits (no client: skipped; busy worker: the newer frame replaces
the older); a loopback WebSocket client receives and decodes (protobuf, from the advertised
schemas) the cloud, the robot and the tracks."""

import threading
import time
import types

import numpy as np
import pytest

from foxglove_client import FoxgloveClient
from jaxtrack.cameras import look_at
from jaxtrack.io.markers import track_records
from jaxtrack.live import TOPICS, LiveView, _deproject_strided, pace
from jaxtrack.robot import forward_kinematics, load_robot, robot_shapes
from jaxtrack.types import Frame
from test_io import _output


@pytest.fixture(scope="module")
def robot():
    return load_robot("robolink_rl_dp5")


def _frame(robot, h=24, w=32):
    fx = 20.0
    intr = np.array([[fx, fx, (w - 1) / 2, (h - 1) / 2]], np.float32)
    ext = np.asarray(look_at([1.2, 0.0, 1.0], [0.0, 0.0, 0.4], up=(0, 0, 1)), np.float32)[None]
    depth = np.full((1, h, w), 1.5, np.float32)
    depth[0, :3] = 0.0  # invalid rows
    return Frame(stamp=np.float32(0.0), joints=np.zeros(robot.num_joints, np.float32), depth=depth,
                 intrinsics=intr, extrinsics=ext, camera_valid=np.ones(1, bool))


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def test_publish_never_waits(robot, monkeypatch):
    view = LiveView(robot, port=0, max_hz=0)
    try:
        out = _output()
        recs = track_records(out)
        fr = _frame(robot)
        for _ in range(5):
            view.publish(1, fr, out, recs)
        assert view.skipped == 5 and view.published == 0  # nobody connected: nothing built
        gate = threading.Event()
        entered = threading.Event()

        def stuck(*a):
            entered.set()
            gate.wait(10)

        monkeypatch.setattr(view, "_send", stuck)
        view.listener.on_subscribe(None, None)  # as if a client subscribed
        view.publish(1, fr, out, recs)
        assert entered.wait(5)
        for i in range(20):  # the worker is stuck in _send: every publish still returns
            view.publish(2 + i, fr, out, recs)
        assert view.dropped == 19 and view._slot[0] == 21
        gate.set()
        assert view.flush(5)
        assert view.published == 2 and not view.errors
        view.min_period_ns = 10**8  # 10 Hz: frames within 0.1 s of the last handed over are skipped
        before = view.skipped
        view.publish(10**9, fr, out, recs)
        view.publish(10**9 + 5 * 10**7, fr, out, recs)
        assert view.skipped == before + 1
    finally:
        view.close()


def test_loopback_client_decodes_cloud_robot_and_tracks(robot):
    view = LiveView(robot, port=0, stride=2)
    client = FoxgloveClient(view.port)
    try:
        client.subscribe_all(TOPICS)
        assert _wait(lambda: view.clients >= len(TOPICS))
        fr = _frame(robot)
        out = _output()
        recs = track_records(out)
        stamp = 1_767_225_600_500_000_000
        view.publish(stamp, fr, out, recs)
        got = client.receive({t: 1 for t in TOPICS})
        assert all(len(got[t]) >= 1 for t in TOPICS), {t: len(v) for t, v in got.items()}
        log_time, pc = got[TOPICS[0]][0]
        assert log_time == stamp and pc.timestamp.seconds == stamp // 10**9
        expect = _deproject_strided(fr.depth, fr.intrinsics, fr.extrinsics, None, 2)
        assert pc.point_stride == 16 and len(pc.data) == 16 * len(expect) == 16 * 12 * 16 - 16 * 2 * 16
        xyz = np.frombuffer(pc.data, np.dtype([("p", "<f4", 3), ("c", "u1", 4)]))["p"]
        np.testing.assert_allclose(xyz, expect, atol=1e-6)
        _, scene = got[TOPICS[2]][0]
        assert [e.id for e in scene.entities] == [f"track/{r['id']}" for r in recs]
        assert scene.entities[0].texts[0].text.startswith(f"{recs[0]['id']} ")
        _, rb = got[TOPICS[1]][0]
        T = forward_kinematics(robot, fr.joints)
        sh = robot_shapes(robot, T)
        assert len(rb.entities[0].cubes) == len(sh.box_id) and len(rb.entities[0].cylinders) == len(sh.cylinder_id)
        np.testing.assert_allclose([rb.entities[0].cubes[0].pose.position.x, rb.entities[0].cubes[0].pose.position.y,
                                    rb.entities[0].cubes[0].pose.position.z], np.asarray(sh.box_center[0]), atol=1e-6)
        assert not view.errors
    finally:
        client.close()
        view.close()


def test_pace_real_time():
    t0 = time.perf_counter()
    assert pace(0, 10**9, t0, 0.0) == 0.0  # as fast as possible
    slept = pace(0, 50_000_000, t0, 1.0)  # 50 ms into the recording at real time
    assert time.perf_counter() - t0 >= 0.05 - 1e-3 and slept > 0


def test_strided_cloud_matches_the_numpy_deprojection_oracle():
    """The live cloud's points are ``cameras.deproject_numpy`` (float64) of every
    ``stride``-th pixel, cameras masked out left out, to 1e-5 m."""
    from jaxtrack.cameras import deproject_numpy, look_at

    rng = np.random.default_rng(0)
    c, h, w, stride = 3, 30, 40, 3
    depth = rng.uniform(0.2, 3.0, (c, h, w)).astype(np.float32)
    depth[0, :5] = np.nan
    depth[1, :, :4] = 0.0
    K = np.array([[30.0, 31.0, 20.0, 15.0], [25.0, 25.0, 19.5, 14.5], [40.0, 38.0, 21.0, 16.0]], np.float32)
    T = np.stack([look_at([1.0 + i, 0.5, 1.5], [0.0, 0.0, 0.3]) for i in range(c)]).astype(np.float32)
    valid = np.array([True, True, False])
    got = _deproject_strided(depth, K, T, valid, stride)
    want = []
    for i in range(c):
        if valid[i]:
            d = np.full((h, w), np.nan)
            d[::stride, ::stride] = depth[i, ::stride, ::stride]
            p = deproject_numpy(d, K[i], T[i])
            want.append(p[np.all(np.isfinite(p), axis=1)])
    np.testing.assert_allclose(got, np.concatenate(want), atol=1e-5)


def test_cluster_colours_match_a_loop_over_boxes():
    """Each point inside a valid cluster's box gets its track's colour (white when no
    track measured it), the last box winning where boxes overlap; the rest stay grey."""
    from jaxtrack.io.markers import PALETTE
    from jaxtrack.live import _CLUSTER_RGB8, _OTHER_RGB8, _colour_clusters

    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (3000, 3)).astype(np.float32)
    lo = rng.uniform(-1, 0.6, (6, 3)).astype(np.float32)
    hi = lo + rng.uniform(0.05, 0.5, (6, 3)).astype(np.float32)
    valid = np.array([True, True, False, True, True, True])
    cl = types.SimpleNamespace(valid=valid, bbox_min=lo, bbox_max=hi)
    owner = {0: 7, 3: 2}
    got = np.tile(np.asarray(_OTHER_RGB8, np.uint8), (len(pts), 1))
    _colour_clusters(pts, got, cl, owner)
    want = np.tile(np.asarray(_OTHER_RGB8, np.uint8), (len(pts), 1))
    for k in range(6):
        if not valid[k]:
            continue
        col = _CLUSTER_RGB8 if k not in owner else (PALETTE[owner[k] % len(PALETTE)] * 255).astype(np.uint8)
        for j, p in enumerate(pts):
            if all(lo[k, a] <= p[a] <= hi[k, a] for a in range(3)):
                want[j] = col
    assert (got == want).all()
    assert (got != np.asarray(_OTHER_RGB8, np.uint8)).any(axis=1).sum() > 30   # the boxes hold points


def test_bench_live_pairs_publishing_and_idle_blocks(robot):
    """``bench_live`` (``jaxtrack bench --live``): every figure is there and finite, the
    viewer received what the worker sent, and the paired blocks cover the frames asked for."""
    from conftest import small_scenario
    from jaxtrack import sim
    from jaxtrack.config import load_config
    from jaxtrack.live import bench_live

    rec = sim.simulate(small_scenario("paper", (64, 48)), robot=robot, seed=2, progress=False, frames=12)
    s = load_config("default")
    r = bench_live(rec, s.config, s.params, robot, n_frames=12, block=6)
    for k in ("plain_ms", "no_client_ms", "client_ms", "client_idle_ms", "overhead_no_client_ms", "overhead_client_ms"):
        assert np.isfinite(r[k]), k
    assert r["frames"] == 12 and r["block"] == 6 and r["sent"] >= 1 and r["client_messages"] >= r["sent"]
    assert np.isclose(r["overhead_client_ms"], r["client_ms"] - r["client_idle_ms"])
