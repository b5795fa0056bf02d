"""jaxtrack.io: CDR codecs against mcap-ros2-support, frame assembly, recording round trips,
tracker output, bad input, interrupted writes. Real data from ../shared (skipped when absent)."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from conftest import REPO, shared_path
from jaxtrack import io as jio
from jaxtrack.cameras import deproject_numpy, look_at
from jaxtrack.dataset import GroundTruth, Recording
from jaxtrack.io import ros2
from jaxtrack.io.writer import McapOut
from jaxtrack.types import (
    TRACK_CONFIRMED,
    TRACK_TENTATIVE,
    ClusterTable,
    Counts,
    Output,
    PerceptionCounts,
    TrackCounts,
    TrackTable,
)

DEPTH_16U_TOL = 0.0005 + 1e-6  # 16UC1 quantisation: half a millimetre
FLOAT32_TOL = 1e-6  # float32 round trips of metres
ROT_TOL = 1e-6  # extrinsics through float64 quaternions
RANGE_TOL = 1e-3  # m: the real Kinect cloud's per-axis bounds, printed to 1 mm below

MOVEIT_POINTS = 233_301
START_NS = 1_700_000_000_000_000_000


# --------------------------------------------------------------------------------------
# helpers: hand-made recordings
# --------------------------------------------------------------------------------------


def _depth_msgs(out, cam, frame, stamp_ns, depth_mm, intr, info_first=True, image_ns=None):
    """CameraInfo + 16UC1 Image of one camera."""
    img = out.ros(f"/cam{cam}/depth/image_raw", ros2.IMAGE)
    inf = out.ros(f"/cam{cam}/depth/camera_info", ros2.CAMERA_INFO)
    h, w = depth_mm.shape
    pair = [(inf, ros2.encode_camera_info(stamp_ns, frame, h, w, intr)),
            (img, ros2.encode_image(stamp_ns, frame, depth_mm, "16UC1"))]
    for ch, data in (pair if info_first else pair[::-1]):
        out.add(ch, stamp_ns if image_ns is None else image_ns, data)


def _static_tf(out, base, frames_mats, stamp_ns=START_NS):
    tfs = [ros2.TransformMsg(stamp_ns, base, f, m[:3, 3], ros2.matrix_to_quat(m[:3, :3])) for f, m in frames_mats]
    out.add(out.ros("/tf_static", ros2.TF_MESSAGE), stamp_ns, ros2.encode_tf(tfs))


def _recording(t=12, c=2, h=9, w=11, seed=0, points=False):
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.3, 4.0, (t, c, h, w)).astype(np.float32)
    depth[:, :, 0, 0] = 0.0
    depth[:, :, 1, 1] = np.nan
    cv = np.ones((t, c), bool)
    cv[3, 1] = False
    o = 2
    truth = GroundTruth(ids=np.array([4, 9]), names=("sphere", "plank"), center=rng.normal(size=(t, o, 3)),
                        visible_centroid=np.where(rng.random((t, o, 1)) < 0.3, np.nan, rng.normal(size=(t, o, 3))),
                        velocity=rng.normal(size=(t, o, 3)), n_visible=rng.integers(0, 50, (t, o)),
                        present=rng.random((t, o)) < 0.8)
    ext = np.stack([look_at([1.0, 0.2 * i, 0.3], [0, 0, 1.2]) for i in range(c)])
    rec = Recording(stamps=np.arange(t) / 45.0, joint_names=("j1", "j2", "j3"),
                    joints=rng.uniform(-1, 1, (t, 3)).astype(np.float32), depth=depth,
                    intrinsics=np.array([[10.0, 11.0, 5.0, 4.0], [9.5, 9.0, 5.5, 4.5]][:c], np.float32),
                    extrinsics=ext, camera_frames=tuple(f"cam{i}_optical" for i in range(c)), camera_valid=cv,
                    base_frame="base_link", start_ns=START_NS, truth=truth, meta={"scenario": "unit", "seed": seed})
    if points:
        rec.points = rng.normal(size=(t, 20, 3)).astype(np.float32)
        rec.valid = rng.random((t, 20)) < 0.7
    return rec


def _messages(path, topic):
    with open(path, "rb") as f:
        r = make_reader(f)
        return [(s, c, m) for s, c, m in r.iter_messages(topics=[topic])]


# --------------------------------------------------------------------------------------
# codecs
# --------------------------------------------------------------------------------------


def _generic_encode(type_name, obj):
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(type_name, ros2.MESSAGE_DEFINITIONS[type_name])[type_name](obj)


def test_encoders_decode_with_mcap_ros2():
    """Our CDR writer is read by mcap-ros2-support's decoder, field by field."""
    d = ros2.decode_generic
    img = np.arange(12, dtype=np.uint16).reshape(3, 4)
    m = d(ros2.IMAGE, ros2.MESSAGE_DEFINITIONS[ros2.IMAGE].encode(), ros2.encode_image(START_NS + 7, "camA", img, "16UC1"))
    assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (START_NS // 10**9, 7, "camA")
    assert (m.height, m.width, m.encoding, m.step) == (3, 4, "16UC1", 8)
    assert np.array_equal(np.frombuffer(bytes(m.data), "<u2").reshape(3, 4), img)
    m = d(ros2.CAMERA_INFO, ros2.MESSAGE_DEFINITIONS[ros2.CAMERA_INFO].encode(),
          ros2.encode_camera_info(5, "camA", 3, 4, [1.5, 2.5, 3.5, 4.5]))
    assert list(m.k) == [1.5, 0, 3.5, 0, 2.5, 4.5, 0, 0, 1]
    m = d(ros2.JOINT_STATE, ros2.MESSAGE_DEFINITIONS[ros2.JOINT_STATE].encode(),
          ros2.encode_joint_state(5, ["a", "bb"], [0.25, -1.0]))
    assert list(m.name) == ["a", "bb"] and list(m.position) == [0.25, -1.0]
    mat = look_at([0.1, 0.2, 0.3], [1, 1, 1]).astype(np.float64)
    t = ros2.TransformMsg(9, "base", "cam", mat[:3, 3], ros2.matrix_to_quat(mat[:3, :3]))
    m = d(ros2.TF_MESSAGE, ros2.MESSAGE_DEFINITIONS[ros2.TF_MESSAGE].encode(), ros2.encode_tf([t, t]))
    assert len(m.transforms) == 2 and m.transforms[1].child_frame_id == "cam"
    q = m.transforms[0].transform.rotation
    np.testing.assert_allclose(ros2.quat_to_matrix([q.x, q.y, q.z, q.w]), mat[:3, :3], atol=ROT_TOL)


def test_fast_decoders_match_mcap_ros2_on_its_own_encoding():
    """mcap-ros2-support encodes; our fast parsers decode the same fields."""
    hdr = {"stamp": {"sec": 12, "nanosec": 345}, "frame_id": "f"}
    js = ros2.decode_joint_state(_generic_encode(ros2.JOINT_STATE, {
        "header": hdr, "name": ["x", "yy", "zzz"], "position": [1.0, 2.0, 3.0], "velocity": [], "effort": [0.5]}))
    assert js.stamp_ns == 12 * 10**9 + 345 and js.names == ("x", "yy", "zzz") and list(js.position) == [1, 2, 3]
    ci = ros2.decode_camera_info(_generic_encode(ros2.CAMERA_INFO, {
        "header": hdr, "height": 2, "width": 3, "distortion_model": "rational_polynomial", "d": [0.1] * 8,
        "k": [7.0, 0, 8.0, 0, 9.0, 10.0, 0, 0, 1], "r": [0.0] * 9, "p": [0.0] * 12, "binning_x": 0,
        "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
    assert list(ci.intrinsics) == [7.0, 9.0, 8.0, 10.0]
    tf = ros2.decode_tf(_generic_encode(ros2.TF_MESSAGE, {"transforms": [{
        "header": hdr, "child_frame_id": "c",
        "transform": {"translation": {"x": 1.0, "y": 2.0, "z": 3.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}]}))
    assert tf[0].parent == "f" and tf[0].child == "c" and list(tf[0].translation) == [1, 2, 3]


@pytest.mark.parametrize("ftype,big,organized,pad", [("f4", False, True, 0), ("f8", True, False, 0),
                                                     ("f8", False, True, 24), ("f4", True, True, 8)])
def test_pointcloud2_any_layout(ftype, big, organized, pad):
    """x, y, z of float32/float64 at arbitrary offsets, extra fields, row padding, big-endian, NaNs."""
    rng = np.random.default_rng(1)
    h, w = (4, 5) if organized else (1, 20)
    xyz = rng.normal(size=(h * w, 3))
    xyz[[2, 7]] = np.nan
    e = ">" if big else "<"
    size = np.dtype(ftype).itemsize
    # layout: intensity (f4) at 0, z at 4, then x, an rgb u4, y; point_step padded to 40
    offs = {"z": 4, "x": 4 + size, "y": 8 + 2 * size}
    dt = np.dtype({"names": ["intensity", "z", "x", "rgb", "y"],
                   "formats": [e + "f4", e + ftype, e + ftype, e + "u4", e + ftype],
                   "offsets": [0, offs["z"], offs["x"], 4 + 2 * size, offs["y"]], "itemsize": 40})
    rec = np.zeros(h * w, dt)
    rec["x"], rec["y"], rec["z"] = xyz.T
    rows = rec.view(np.uint8).reshape(h, w * 40)
    data = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1).tobytes()
    code = 7 if ftype == "f4" else 8
    fields = [{"name": n, "offset": o, "datatype": t, "count": 1} for n, o, t in
              [("intensity", 0, 7), ("z", offs["z"], code), ("x", offs["x"], code), ("rgb", 4 + 2 * size, 6),
               ("y", offs["y"], code)]]
    raw = _generic_encode(ros2.POINT_CLOUD2, {
        "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "lidar"}, "height": h, "width": w,
        "fields": fields, "is_bigendian": big, "point_step": 40, "row_step": w * 40 + pad, "data": data,
        "is_dense": False})
    msg = ros2.decode_pointcloud2(raw)
    got, finite = ros2.cloud_xyz(msg)
    expect = xyz.astype(np.float32)
    assert finite.tolist() == np.isfinite(xyz).all(1).tolist()
    np.testing.assert_array_equal(got[finite], expect[finite])


def test_depth_image_step_padding_and_big_endian():
    img = np.arange(20, dtype=">u2").reshape(4, 5)
    padded = np.concatenate([img.view(np.uint8).reshape(4, 10), np.zeros((4, 6), np.uint8)], 1)
    msg = ros2.ImageMsg(0, "c", 4, 5, "16UC1", True, 16, memoryview(padded.tobytes()))
    np.testing.assert_allclose(ros2.depth_image(msg), img.astype(np.float32) * np.float32(0.001), rtol=0, atol=0)
    with pytest.raises(jio.MessageDecodeError, match="encoding 'rgb8'"):
        ros2.depth_image(ros2.ImageMsg(0, "c", 4, 5, "rgb8", False, 15, memoryview(bytes(60))))


# --------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------


def test_moveit_pointcloud2_real():
    bag = shared_path("data", "real", "moveit_perception")
    src = jio.McapSource(bag)
    topic = "/camera/depth_registered/points"
    info, _, data = src.first_message(topic)
    msg = ros2.decode(info.type, data, info.schema_data, info.encoding)
    xyz, finite = ros2.cloud_xyz(msg)
    assert (msg.height, msg.width, msg.point_step, msg.is_dense) == (480, 640, 32, False)
    assert int(finite.sum()) == MOVEIT_POINTS
    p = xyz[finite]
    for axis, lo, hi in [(0, -0.921, 0.600), (1, -0.600, 0.328), (2, 0.700, 1.649)]:
        assert abs(p[:, axis].min() - lo) < RANGE_TOL and abs(p[:, axis].max() - hi) < RANGE_TOL
    # the generic (mcap-ros2-support) path decodes the same points
    g = ros2._from_generic(info.type, ros2.decode_generic(info.type, info.schema_data, data))
    gx, gf = ros2.cloud_xyz(g)
    np.testing.assert_array_equal(gx[gf], p)
    # through frame assembly, with a static camera pose given instead of TF
    pose = look_at([0, 0, 1.0], [0, 0, 0])
    frames = list(jio.iter_frames(bag, cloud_topics=[topic], base_frame="world",
                                  extrinsics={"camera_rgb_optical_frame": pose}))
    assert len(frames) == 1
    fr, fi = frames[0]
    assert fr.points.shape == (480 * 640, 3) and int(fr.valid.sum()) == MOVEIT_POINTS and fr.depth is None
    np.testing.assert_allclose(fr.points[fr.valid], p @ pose[:3, :3].T + pose[:3, 3], atol=FLOAT32_TOL)


def _kinect_intrinsics(path):
    d = ET.fromstring("<r>" + path.read_text().split("?>", 1)[1] + "</r>").find("depth")
    return [float(d.find(k).text) for k in ("focal_length_x", "focal_length_y", "principal_point_x",
                                            "principal_point_y")], float(d.find("z_multiplication_factor").text)


def test_pcl_kinect_depth_through_mcap(tmp_path):
    import jax
    import tifffile

    from jaxtrack.cameras import deproject

    root = shared_path("data", "real", "pcl_kinect")
    intr, scale = _kinect_intrinsics(root / "intrinsics.xml")
    tiffs = sorted(root.glob("*_depth.tiff"))
    assert len(tiffs) == 3
    raw = [tifffile.imread(t) for t in tiffs]
    p = tmp_path / "kinect.mcap"
    with McapOut(p) as out:
        for i, d in enumerate(raw):
            assert d.dtype == np.uint16 and d.shape == (480, 640)
            # CameraInfo after the image for the second frame
            _depth_msgs(out, 0, "kinect_depth_optical", START_NS + i * 250_000_000, d, intr, info_first=i != 1)
    got = list(jio.iter_frames(p, base_frame="kinect_depth_optical",
                               extrinsics={"kinect_depth_optical": np.eye(4)}, joint_topic=False))
    assert len(got) == 3
    dep = jax.jit(deproject)
    for (fr, _fi), d in zip(got, raw):
        np.testing.assert_array_equal(fr.intrinsics[0], np.float32(intr))
        pts, finite, _ = dep(fr.depth, fr.intrinsics, fr.extrinsics)
        ref = deproject_numpy(d.astype(np.float64) * scale, intr)
        ok = np.isfinite(ref).all(1)
        assert np.array_equal(np.asarray(finite), ok)
        assert np.abs(np.asarray(pts)[ok] - ref[ok]).max() < FLOAT32_TOL * np.abs(ref[ok]).max() + FLOAT32_TOL


# --------------------------------------------------------------------------------------
# recordings
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding,tol", [("16UC1", DEPTH_16U_TOL), ("32FC1", 0.0)])
def test_recording_round_trip(tmp_path, encoding, tol):
    rec = _recording(points=True)
    info = jio.write_recording(tmp_path / "r.mcap", rec, depth_encoding=encoding)
    assert info["frames"] == len(rec) and not (tmp_path / "r.mcap.tmp").exists()
    # max_age below one period: a missing image is masked, not replaced by the camera's previous one
    back = jio.read_recording(tmp_path / "r.mcap", max_age=0.01)
    assert len(back) == len(rec) and back.start_ns == rec.start_ns
    np.testing.assert_allclose(back.stamps, rec.stamps, atol=1e-9)
    assert back.joint_names == rec.joint_names and back.camera_frames == rec.camera_frames
    np.testing.assert_array_equal(back.joints, rec.joints)
    np.testing.assert_array_equal(back.camera_valid, rec.camera_valid)
    m = rec.camera_valid
    good = np.isfinite(rec.depth) & (rec.depth > 0)
    assert np.all(back.depth[~m] == 0)
    np.testing.assert_allclose(back.depth[m][good[m]], rec.depth[m][good[m]], atol=tol, rtol=0)
    assert np.all((back.depth[m][~good[m]] == 0) | np.isnan(back.depth[m][~good[m]]))
    np.testing.assert_array_equal(back.intrinsics, rec.intrinsics)
    np.testing.assert_allclose(back.extrinsics, rec.extrinsics, atol=ROT_TOL)
    for i in range(len(rec)):
        np.testing.assert_array_equal(back.points[i][back.valid[i]], rec.points[i][rec.valid[i]])
    t, bt = rec.truth, back.truth
    assert tuple(bt.names) == t.names and np.array_equal(bt.ids, t.ids)
    for k in ("center", "visible_centroid", "velocity"):
        np.testing.assert_array_equal(getattr(bt, k), getattr(t, k))
    np.testing.assert_array_equal(bt.n_visible, t.n_visible)
    np.testing.assert_array_equal(bt.present, t.present)
    assert back.meta["scenario"] == "unit" and back.meta["read_stats"]["camera_missing"] == [0, 1]
    # stacked for Tracker.run
    st = back.stacked()
    assert st.depth.shape == (len(rec), 2, 9, 11) and st.stamp.dtype == np.float32


def test_assembly_jitter_rates_missing_and_joint_interpolation(tmp_path):
    """Cameras jitter by 3 ms, camera 1 runs at half rate, joints at 100 Hz are linear in time
    (interpolation exact), CameraInfo sometimes after its image."""
    p = tmp_path / "a.mcap"
    h, w = 6, 8
    intr = [5.0, 5.0, 4.0, 3.0]
    period = 22_222_222
    slope = np.array([0.5, -2.0])
    with McapOut(p) as out:
        _static_tf(out, "base_link", [("c0", look_at([1, 0, 0], [0, 0, 1])), ("c1", look_at([0, 1, 0], [0, 0, 1]))])
        js = out.ros("/joint_states", ros2.JOINT_STATE)
        events = []
        for k in range(0, 40):  # joint states, 100 Hz, extra joint "gripper" ignored
            ns = START_NS - 20_000_000 + k * 10_000_000
            q = slope * (ns - START_NS) * 1e-9
            events.append((ns, js, ros2.encode_joint_state(ns, ["gripper", "b", "a"], [9.0, q[1], q[0]])))
        for t in range(10):
            for c in (0, 1):
                if c == 1 and t % 2:
                    continue
                ns = START_NS + t * period + (3_000_000 if c == 1 else 0)
                d = np.full((h, w), 1000 + 10 * t + c, np.uint16)
                events.append((ns, ("cam", c, t), d))
        events.sort(key=lambda e: e[0])
        for ns, ch, data in events:
            if isinstance(ch, tuple):
                _depth_msgs(out, ch[1], f"c{ch[1]}", ns, data, intr, info_first=ch[2] % 3 != 0)
            else:
                out.add(ch, ns, data)
    # max_age below one period: the half-rate camera is masked on odd ticks
    it = jio.iter_frames(p, ["a", "b"], tolerance=0.004, max_age=0.01, camera_joints=True)
    frames = list(it)
    assert [fi.index for _, fi in frames] == list(range(10))
    assert it.camera_topics == ["/cam0/depth/image_raw", "/cam1/depth/image_raw"]
    for t, (fr, fi) in enumerate(frames):
        assert fi.stamp_ns == START_NS + t * period
        assert fr.camera_valid.tolist() == [True, t % 2 == 0]
        assert fr.depth[0, 0, 0] == pytest.approx((1000 + 10 * t) * 1e-3)
        if t % 2 == 0:
            assert fr.depth[1, 0, 0] == pytest.approx((1001 + 10 * t) * 1e-3)
            assert fi.camera_stamps_ns[1] == fi.stamp_ns + 3_000_000
            # joints at camera 1's own capture time (3 ms after the tick), interpolation exact
            np.testing.assert_allclose(fr.camera_joints[1], slope * (t * period + 3_000_000) * 1e-9, atol=1e-6)
        else:
            assert np.all(fr.depth[1] == 0)
        assert fr.stamp == np.float32(t * period * 1e-9)
        np.testing.assert_allclose(fr.joints, slope * t * period * 1e-9, atol=1e-6)
        np.testing.assert_allclose(fr.camera_joints[0], fr.joints, atol=1e-6)
        np.testing.assert_allclose(fr.extrinsics[1], look_at([0, 1, 0], [0, 0, 1]), atol=ROT_TOL)
    assert it.stats.camera_missing == [0, 5] and it.stats.frames == 10
    # default max_age (one master period): the slow camera's image is reused, flagged, never fresh twice
    it = jio.iter_frames(p, ["a", "b"], tolerance=0.004)
    frames = list(it)
    assert len(frames) == 10 and it.stats.camera_missing == [0, 0]
    for t, (fr, fi) in enumerate(frames):
        assert fr.camera_valid.tolist() == [True, True]
        assert fi.camera_reused.tolist() == [False, t % 2 == 1]
        assert fr.depth[1, 0, 0] == pytest.approx((1001 + 10 * (t - t % 2)) * 1e-3)
        assert fr.camera_stamp[1] == np.float32(((t - t % 2) * period + 3_000_000) * 1e-9)
    cam1 = it.stats.sources[1]
    assert (cam1.used, cam1.reused, cam1.masked, cam1.superseded) == (5, 5, 0, 0)
    assert cam1.rate_hz == pytest.approx(45 / 2, rel=1e-6) and cam1.phase_ms == pytest.approx(3.0, abs=1e-6)
    assert it.stats.master["master"] == "/cam0/depth/image_raw"


def test_assembly_reports_non_monotonic_late_and_overflow(tmp_path):
    p = tmp_path / "b.mcap"
    with McapOut(p) as out:
        _static_tf(out, "base_link", [("lidar", np.eye(4))])
        pc = out.ros("/points", ros2.POINT_CLOUD2)
        for t, sec in enumerate([0, 1, 2, 1.5, 3]):  # the 4th goes back in time
            ns = START_NS + int(sec * 1e9)
            n = 5 if t < 4 else 9  # last one overflows the capacity of 5 (from the first cloud)
            out.add(pc, START_NS + t * 10**9, ros2.encode_pointcloud2(ns, "lidar", np.full((n, 3), t, np.float32)))
    with pytest.warns(RuntimeWarning) as rec:
        it = jio.iter_frames(p, joint_topic=False, max_delay=0.0)
        frames = list(it)
    msgs = " ".join(str(r.message) for r in rec)
    assert "go backwards" in msgs and "max_points=5" in msgs
    # the message stamped 1.5 s arrives after the one at 2 s: older than what tick 2 takes, never used
    assert it.stats.non_monotonic == {"/points": 1} and it.stats.sources[0].superseded == 1
    assert len(frames) == 4 and it.stats.points_dropped == 4 and frames[-1][1].points_dropped == 4
    assert frames[-1][0].valid.all() and frames[-1][0].points.shape == (5, 3)


def test_assembly_errors_name_joints_frames_topics(tmp_path):
    p = tmp_path / "e.mcap"
    with McapOut(p) as out:
        _static_tf(out, "base_link", [("c0", np.eye(4))])
        out.add(out.ros("/joint_states", ros2.JOINT_STATE), START_NS,
                ros2.encode_joint_state(START_NS, ["j1", "j2"], [0.0, 0.0]))
        _depth_msgs(out, 0, "c0", START_NS, np.ones((3, 4), np.uint16), [1, 1, 1, 1])
        _depth_msgs(out, 1, "floating_cam", START_NS, np.ones((3, 4), np.uint16), [1, 1, 1, 1])
    with pytest.raises(jio.JointMappingError) as e:
        jio.iter_frames(p, ["j1", "j2", "elbow"])
    assert "elbow" in str(e.value) and "['j1', 'j2']" in str(e.value) and "'j1', 'j2', 'elbow'" in str(e.value)

    class FakeRobot:
        joint_names = ("j2",)
        base_link = "base_link"

    with pytest.raises(jio.TransformError) as e:
        jio.iter_frames(p, FakeRobot())
    assert "'floating_cam'" in str(e.value) and "'base_link'" in str(e.value) and "'c0'" in str(e.value)
    fr, fi = next(iter(jio.iter_frames(p, FakeRobot(), camera_topics=["/cam0/depth/image_raw"])))
    assert fr.joints.tolist() == [0.0]
    with pytest.raises(jio.TopicError) as e:
        jio.iter_frames(p, camera_topics=["/cam7/depth"])
    assert "'/cam7/depth'" in str(e.value) and "jaxtrack info" in str(e.value)
    with pytest.raises(jio.TopicError, match="expected 'sensor_msgs/msg/Image'"):
        jio.iter_frames(p, camera_topics=["/joint_states"])


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def good_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("io") / "good.mcap"
    jio.write_recording(p, _recording(t=40, h=120, w=160), compression="zstd")  # ~3 chunks
    return p


def test_bad_files(tmp_path, good_file):
    raw = good_file.read_bytes()
    cases = {
        "empty.mcap": (b"", "is empty"),
        "garbage.mcap": (os.urandom(5000), "not an MCAP file"),
        "truncated.mcap": (raw[: len(raw) * 2 // 3], "truncated or unfinished"),
    }
    for name, (data, text) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(jio.McapFormatError) as e:
            jio.read_recording(tmp_path / name)
        assert text in str(e.value) and name in str(e.value)
    # a corrupt chunk in an otherwise complete file
    bad = bytearray(raw)
    with open(good_file, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    mid = chunk.chunk_start_offset + chunk.chunk_length // 2
    bad[mid:mid + 64] = os.urandom(64)
    (tmp_path / "corrupt.mcap").write_bytes(bytes(bad))
    with pytest.raises(jio.McapFormatError, match="corrupt.mcap"):
        jio.read_recording(tmp_path / "corrupt.mcap")
    with pytest.raises(jio.McapFormatError, match="no such file"):
        jio.read_recording(tmp_path / "missing.mcap")
    # a truncated file is salvageable
    info = jio.recover_mcap(tmp_path / "truncated.mcap", tmp_path / "fixed.mcap")
    assert info["messages"] > 0
    assert 0 < len(jio.read_recording(tmp_path / "fixed.mcap")) < 40


def test_wrong_encoding_and_empty_topic(tmp_path):
    p = tmp_path / "w.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        s = w.register_schema(ros2.IMAGE, "ros2msg", ros2.MESSAGE_DEFINITIONS[ros2.IMAGE].encode())
        c = w.register_channel("/depth", "json", s)
        w.register_channel("/silent", "cdr", s)
        w.add_message(c, 1, b'{"height": 1}', 1)
        w.finish()
    with pytest.raises(jio.MessageDecodeError) as e:
        jio.iter_frames(p, camera_topics=["/depth"], base_frame="b", extrinsics={"/depth": np.eye(4)})
    assert "'/depth'" in str(e.value) and "'json'" in str(e.value)
    with pytest.raises(jio.TopicError) as e:
        jio.iter_frames(p, camera_topics=["/silent"])
    assert "'/silent'" in str(e.value) and "no messages" in str(e.value)


# --------------------------------------------------------------------------------------
# tracker output
# --------------------------------------------------------------------------------------


def _output(m=4, k=3, stamp=0.5, seed=0):
    rng = np.random.default_rng(seed)
    ids = np.array([3, -1, 7, 8][:m], np.int32)
    status = np.array([TRACK_CONFIRMED, 0, TRACK_TENTATIVE, TRACK_CONFIRMED][:m], np.int32)
    tracks = TrackTable(
        id=ids, status=status, position=rng.normal(size=(m, 3)).astype(np.float32),
        velocity=rng.normal(size=(m, 3)).astype(np.float32), velocity_valid=np.array([True, False, False, True]),
        position_std=np.ones((m, 3), np.float32), velocity_std=np.ones((m, 3), np.float32),
        n_points=np.array([100, 0, 20, 5], np.int32), volume=np.array([0.002, 0, 0.0005, 0.0001], np.float32),
        age=np.array([10, 0, 1, 4], np.int32), hits=np.array([9, 0, 1, 4], np.int32), missed=np.zeros(m, np.int32),
        time_since_update=np.zeros(m, np.float32), cluster=np.array([0, -1, -1, 2], np.int32), robot_distance=np.array([0.3, np.inf, np.inf, 0.1], np.float32))
    lo = rng.normal(size=(k, 3)).astype(np.float32)
    clusters = ClusterTable(centroid=lo + 0.05, n_points=np.array([100, 50, 5], np.int32),
                            n_voxels=np.array([9, 4, 1], np.int32), volume=np.full(k, 0.001, np.float32),
                            bbox_min=lo, bbox_max=lo + 0.1, robot_distance=np.full(k, 0.2, np.float32),
                            camera_points=np.array([[100], [50], [5]], np.int32), valid=np.array([True, True, True]))
    vals = {f: np.int32(i) for i, f in enumerate(Counts.field_names())}
    counts = Counts(PerceptionCounts(**{f: vals[f] for f in PerceptionCounts.__dataclass_fields__}),
                    TrackCounts(**{f: vals[f] for f in TrackCounts.__dataclass_fields__}))
    return Output(stamp=np.float32(stamp), tracks=tracks, clusters=clusters, counts=counts)


def test_track_writer_json_schema_and_scene(tmp_path):
    import jsonschema

    p = tmp_path / "tracks.mcap"
    with jio.TrackWriter(p, "base_link", start_ns=START_NS, options=jio.TrackFileOptions(cloud=True)) as tw:
        for i in range(5):
            tw.write(_output(stamp=i / 45, seed=i), points=np.ones((10, 3)), valid=np.arange(10) < 6)
    assert not (tmp_path / "tracks.mcap.tmp").exists()
    tracks = _messages(p, jio.writer.TRACKS_TOPIC)
    assert len(tracks) == 5
    schema = json.loads(tracks[0][0].data)
    assert tracks[0][0].encoding == "jsonschema" and tracks[0][1].message_encoding == "json"
    for i, (_, _, m) in enumerate(tracks):
        obj = json.loads(m.data)
        jsonschema.validate(obj, schema)
        assert obj["stamp_ns"] == START_NS + round(float(np.float32(i / 45)) * 1e9) == m.log_time
        assert [t["id"] for t in obj["tracks"]] == [3, 7, 8]  # only alive tracks
        assert obj["tracks"][0]["status"] == "confirmed" and obj["tracks"][1]["min_robot_distance"] is None
        assert obj["counts"]["points_in"] == 0 and obj["counts"]["matched"] == Counts.field_names().index("matched")
    scenes = _messages(p, jio.writer.SCENE_TOPIC)
    assert scenes[0][0].name == "foxglove.SceneUpdate" and scenes[0][0].encoding == "jsonschema"
    sch = json.loads(scenes[0][0].data)
    for _, _, m in scenes:
        obj = json.loads(m.data)
        jsonschema.validate(obj, sch)
        assert obj["deletions"][0]["type"] == 1
        ents = obj["entities"]
        assert [e["id"] for e in ents] == ["track/3", "track/7", "track/8"]
        for e in ents:
            assert e["frame_id"] == "base_link" and set(e["timestamp"]) == {"sec", "nsec"}
            assert len(e["spheres"]) == 1 and set(e["spheres"][0]) == {"pose", "size", "color"}
        assert len(ents[0]["arrows"]) == 1 and len(ents[1]["arrows"]) == 0  # velocity_valid
        a = ents[0]["arrows"][0]
        assert set(a) == {"pose", "shaft_length", "shaft_diameter", "head_length", "head_diameter", "color"}
        assert len(ents[0]["cubes"]) == 1 and len(ents[1]["cubes"]) == 0  # matched cluster bbox
    # the arrow points along the velocity: rotate +x by its quaternion
    out = _output(seed=4)
    q = a["pose"]["orientation"]
    d = ros2.quat_to_matrix([q["x"], q["y"], q["z"], q["w"]])[:, 0]
    v = out.tracks.velocity[0]
    np.testing.assert_allclose(d, v / np.linalg.norm(v), atol=1e-6)
    assert a["shaft_length"] == pytest.approx(0.5 * np.linalg.norm(v), rel=1e-6)
    clouds = _messages(p, jio.writer.CLOUD_TOPIC)
    xyz, fin = ros2.cloud_xyz(ros2.decode_pointcloud2(clouds[0][2].data))
    assert xyz.shape == (6, 3) and fin.all()


def test_interrupted_writer_in_process(tmp_path):
    p = tmp_path / "int.mcap"
    with pytest.raises(KeyboardInterrupt):
        with jio.TrackWriter(p) as tw:
            for i in range(7):
                tw.write(_output(stamp=i * 0.1))
            raise KeyboardInterrupt
    assert len(_messages(p, jio.writer.TRACKS_TOPIC)) == 7 and not (tmp_path / "int.mcap.tmp").exists()


_CHILD = textwrap.dedent("""
    import sys, time, numpy as np
    sys.path.insert(0, {tests!r})
    from test_io import _output
    from jaxtrack import io as jio
    mode, path = sys.argv[1], sys.argv[2]
    tw = jio.TrackWriter(path, options=jio.TrackFileOptions(chunk_size=2048))
    with jio.sigterm_as_interrupt():
        for i in range(100000):
            tw.write(_output(stamp=i * 0.01))
            if i == 40:
                print("ready", flush=True)
                if mode == "exit":
                    sys.exit(0)  # never closes: the atexit hook finishes the file
            time.sleep(0.002)
    tw.close()
""")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL", "exit"])
def test_interrupted_writer_subprocess(tmp_path, sig):
    """SIGTERM (via sigterm_as_interrupt) and interpreter exit finish PATH; SIGKILL leaves
    PATH.tmp whose complete chunks recover_mcap salvages."""
    p = tmp_path / "k.mcap"
    code = _CHILD.format(tests=str(REPO / "tests"))
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu")
    proc = subprocess.Popen([sys.executable, "-c", code, "exit" if sig == "exit" else "run", str(p)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    if sig != "exit":
        time.sleep(0.2)
        proc.send_signal(getattr(signal, sig))
    proc.wait(timeout=60)
    if sig == "SIGKILL":
        assert not p.exists() and (tmp_path / "k.mcap.tmp").exists()
        with pytest.raises(jio.McapFormatError, match="recover_mcap"):
            jio.McapSource(tmp_path / "k.mcap.tmp")
        info = jio.recover_mcap(tmp_path / "k.mcap.tmp")
        assert info["path"] == str(p) and info["messages"] >= 40
    else:
        assert not (tmp_path / "k.mcap.tmp").exists()
    n = len(_messages(p, jio.writer.TRACKS_TOPIC))
    assert n >= 40 if sig != "exit" else n == 41
    stamps = [json.loads(m.data)["stamp_ns"] for _, _, m in _messages(p, jio.writer.TRACKS_TOPIC)]
    assert stamps == sorted(stamps) and stamps[:2] == [0, 10_000_000]


# --------------------------------------------------------------------------------------
# throughput and memory
# --------------------------------------------------------------------------------------

RSS_GROWTH_MB = 15.0  # peak RSS of a 10x longer recording may exceed the short one by this
JOINT_TOL = 1e-4  # joints sin(t) interpolated between 45 Hz samples: error <= dt^2 / 8 = 6e-5


def test_four_camera_read_path_returns_every_frame_as_written(tmp_path):
    """The reading path ``jaxtrack bench`` times (``measure_read`` over ``iter_frames``) on a
    4-camera synthetic recording with jittered camera stamps: every frame, each camera's
    image of that frame (oracle: the synthetic scene, quantised to 16UC1 mm), the joints as
    written (sin(t + j), at the frame's stamp, held after the last sample), no camera
    missing or reused, and ``measure_read`` counts the same frames.
    (Its speed is reported by ``jaxtrack bench``, not asserted here.)"""
    from jaxtrack.io.synthetic import SyntheticRig, _scene, measure_read, write_synthetic

    p = tmp_path / "s.mcap"
    cams, h, w, rate, n_distinct = 4, 171, 224, 45.0, 45
    write_synthetic(p, 1.0, rig=SyntheticRig(cameras=cams, height=h, width=w, rate=rate), n_distinct=n_distinct)
    scene = _scene(cams, h, w, n_distinct)
    it = jio.iter_frames(p, progress=False)
    n = 0
    for frame, info in it:
        assert info.index == n and info.camera_valid.all() and not info.camera_reused.any()
        np.testing.assert_allclose(np.asarray(frame.depth), scene[n % n_distinct], atol=DEPTH_16U_TOL)
        t = np.clip((info.stamp_ns - START_NS) * 1e-9, 0.0, (round(rate) - 1) / rate)
        np.testing.assert_allclose(np.asarray(frame.joints), np.sin(t + np.arange(5)), atol=JOINT_TOL)
        n += 1
    stats = it.stats.as_dict()
    assert n == stats["frames"] == round(rate)
    assert stats["camera_missing"] == [0] * cams and stats["corrupt"] == 0 and stats["frames_skipped"] == 0
    assert [(s["messages"], s["used"]) for s in stats["sources"]] == [(n, n)] * cams
    m = measure_read(p)
    assert m["frames"] == n and m["frames_per_s"] > 0 and m["cpu_ms_per_frame"] > 0


def test_bench_reports_reading_throughput():
    from jaxtrack.bench import bench_read

    r = bench_read(2, 12, 16, seconds=0.5)
    assert r["frames"] == round(0.5 * 45) and r["repeats"] == 2
    assert all(np.isfinite(r[k]) and r[k] > 0 for k in ("frames_per_s", "cpu_ms_per_frame", "main_thread_ms_per_frame"))


@pytest.mark.slow
def test_peak_memory_independent_of_length(tmp_path):
    from jaxtrack.io.synthetic import SyntheticRig, _subprocess_measure, write_synthetic

    rss = {}
    for s in (60.0, 600.0):
        p = tmp_path / f"m{int(s)}.mcap"
        write_synthetic(p, s, rig=SyntheticRig(cameras=1, height=12, width=16), compression="lz4", n_distinct=9)
        r = _subprocess_measure(p)
        assert r["frames"] == round(s * 45)
        rss[s] = r["peak_rss_mb"]
        p.unlink()
    assert rss[600.0] - rss[60.0] < RSS_GROWTH_MB, rss


def test_tf_buffer_chains_static_and_interpolates_dynamic():
    from jaxtrack.io.tf import TFBuffer

    tf = TFBuffer()
    mount = look_at([0.1, 0.0, 0.2], [1, 0, 0.2]).astype(np.float64)
    tf.set_static("link2", "cam", mount)
    for ns, x, yaw in [(0, 0.0, 0.0), (10**9, 1.0, np.pi / 2)]:  # base -> link2 moves and turns
        q = [0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]
        tf.add(ros2.TransformMsg(ns, "base", "link2", np.array([x, 0, 0]), np.array(q)), static=False)
    mid = tf.lookup("base", "cam", 5 * 10**8)
    yaw = np.pi / 4
    link = np.eye(4)
    link[:3, :3] = ros2.quat_to_matrix([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)])
    link[0, 3] = 0.5
    np.testing.assert_allclose(mid, link @ mount, atol=ROT_TOL)
    np.testing.assert_allclose(tf.lookup("cam", "base", 0), np.linalg.inv(mount), atol=ROT_TOL)
    with pytest.raises(jio.TransformError, match="'elsewhere'"):
        tf.lookup("base", "elsewhere")


def test_overlapping_chunks_are_merged_in_log_time_order(tmp_path):
    p = tmp_path / "o.mcap"
    with open(p, "wb") as f:
        w = Writer(f, chunk_size=300)  # two messages per chunk
        w.start()
        s = w.register_schema(ros2.JOINT_STATE, "ros2msg", ros2.MESSAGE_DEFINITIONS[ros2.JOINT_STATE].encode())
        c = w.register_channel("/joint_states", "cdr", s)
        for t in [0, 30, 10, 20, 40, 50, 50, 60]:
            w.add_message(c, t, ros2.encode_joint_state(t, ["a"], [float(t)]) + bytes(100), t)
        w.finish()
    with open(p, "rb") as f:
        ch = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.message_start_time)
    assert len(ch) >= 4 and any(b.message_start_time < a.message_end_time for a, b in zip(ch, ch[1:]))
    src = jio.McapSource(p)
    got = [lt for _, lt, _ in src.iter_messages()]
    assert got == [0, 10, 20, 30, 40, 50, 50, 60]
    assert [ros2.decode_joint_state(d).position[0] for _, _, d in src.iter_messages()] == got
