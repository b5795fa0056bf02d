"""Frame assembly for real rigs (master clock, stale/missing/reused cameras) against a
plain-Python oracle of the policy; rosbag2 sqlite3 bags; ``jaxtrack info`` and the reading
flags of ``jaxtrack track``; bad data inside a recording masked and counted."""

import json

import numpy as np
import pytest

from conftest import shared_path
from jaxtrack import io as jio
from jaxtrack.io import ros2
from jaxtrack.io.writer import McapOut

START_NS = 1_700_000_000_000_000_000
INTR = [5.0, 5.0, 1.0, 0.5]
H, W = 2, 3


# --------------------------------------------------------------------------------------
# the oracle: the policy, offline, in plain Python
# --------------------------------------------------------------------------------------


def oracle(streams, master, period, max_age, lead, rate_start=None):
    """Ticks and, per tick and source, (chosen stamp or None, reused). ``streams``: sorted
    capture stamps per source; ``master``: index (None: a fixed clock from ``rate_start``)."""
    end = max(s[-1] for s in streams if s)
    ticks = []
    if master is None:
        t = rate_start
        while t <= end:
            ticks.append(t)
            t += period
    else:
        last = None
        for s in streams[master]:
            if last is not None and s <= last + period // 2:
                continue
            if last is not None:
                t = last + period
                while t <= s - period // 2 - 1:
                    ticks.append(t)
                    t += period
            ticks.append(s)
            last = s
        t = last + period
        while t <= end - period // 2:
            ticks.append(t)
            t += period
    used = [set() for _ in streams]
    rows = []
    for T in ticks:
        row = []
        for c, st in enumerate(streams):
            cands = [s for s in st if T - max_age <= s <= T + lead]
            if not cands:
                row.append((None, False))
                continue
            s = max(cands)
            row.append((s, s in used[c]))
            used[c].add(s)
        rows.append(row)
    return ticks, rows


def _streams(spec, seconds, seed):
    """Capture stamps per camera: spec = [(rate_hz, offset_s, jitter_s, [(gap_from_s, gap_to_s)])]."""
    rng = np.random.default_rng(seed)
    out = []
    for rate, off, jit, gaps in spec:
        k = np.arange(int(seconds * rate))
        t = k / rate + off + rng.uniform(-jit, jit, k.size)
        keep = np.ones(k.size, bool)
        for a, b in gaps:
            keep &= ~((t >= a) & (t < b))
        out.append(sorted({START_NS + int(round(x * 1e9)) for x in t[keep]}))
    return out


def _write_rig(path, streams):
    """One 16UC1 image + CameraInfo per capture stamp; pixel value = camera * 1000 + message number + 1."""
    events = []
    for c, st in enumerate(streams):
        for k, s in enumerate(st):
            events.append((s, c, k))
    events.sort()
    with McapOut(path) as out:
        tfs = [ros2.TransformMsg(START_NS, "base_link", f"cam{c}", np.array([c, 0.0, 0]), np.array([0, 0, 0, 1.0]))
               for c in range(len(streams))]
        out.add(out.ros("/tf_static", ros2.TF_MESSAGE), START_NS, ros2.encode_tf(tfs))
        for s, c, k in events:
            inf = out.ros(f"/cam{c}/depth/camera_info", ros2.CAMERA_INFO)
            img = out.ros(f"/cam{c}/depth/image_raw", ros2.IMAGE)
            out.add(inf, s, ros2.encode_camera_info(s, f"cam{c}", H, W, INTR))
            out.add(img, s, ros2.encode_image(s, f"cam{c}", np.full((H, W), c * 1000 + k + 1, np.uint16), "16UC1"))


SCENARIOS = {
    # two cameras triggered together, a third 15 ms later, camera 1 silent for 1.2 s (issue case)
    "unsynced_and_silent": ([(30, 0, 0, []), (30, 0.0005, 0, [(1.0, 2.2)]), (30, 0.015, 0, [])], {}),
    # mixed rates with jitter: the half-rate camera is reused, never fresh twice
    "rates_jitter": ([(30, 0, 0.001, []), (15, 0.002, 0.001, []), (30, 0.010, 0.001, []), (45, 0.004, 0.001, [])],
                     {}),
    # the master camera drops out: ticks go on at its nominal period
    "master_gap": ([(30, 0, 0.0005, [(0.8, 1.3)]), (30, 0.012, 0.0005, []), (20, 0.005, 0, [])], {}),
    # a named master and a longer max_age
    "named_master": ([(30, 0, 0.001, []), (15, 0.003, 0.0005, [(1.5, 1.8)]), (25, 0.020, 0.001, [])],
                     {"master": 1, "max_age": 0.05}),
    # a fixed clock faster than one camera, slower than another
    "fixed_rate": ([(30, 0.001, 0.001, []), (45, 0.006, 0.001, [(0.5, 0.9)])], {"rate": 36.0, "max_age": 0.02}),
}


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_assembly_matches_the_policy_oracle(tmp_path, name):
    spec, kw = SCENARIOS[name]
    streams = _streams(spec, 3.0, seed=len(name))
    p = tmp_path / f"{name}.mcap"
    _write_rig(p, streams)
    with pytest.warns(RuntimeWarning) if name == "unsynced_and_silent" else _no_warning() as rec:
        it = jio.iter_frames(p, joint_topic=False, **kw)
        frames = list(it)
    o = it.options
    age = it.max_age_ns
    if "rate" not in kw:
        nominal = 1e9 / spec[it.master_slot][0]
        assert abs(it.period_ns - nominal) < 0.02 * nominal
        if "master" not in kw:  # the fastest camera
            assert spec[it.master_slot][0] == max(r for r, *_ in spec)
    start = streams[0][0] if "rate" not in kw else min(s[0] for s in streams)
    ticks, rows = oracle(streams, it.master_slot, it.period_ns, age, int(o.tolerance * 1e9),
                         rate_start=start)
    assert [fi.stamp_ns for _, fi in frames] == ticks
    for (fr, fi), row in zip(frames, rows, strict=True):
        for c, (s, reused) in enumerate(row):
            assert bool(fr.camera_valid[c]) == (s is not None)
            if s is None:
                assert np.all(fr.depth[c] == 0)
                continue
            k = streams[c].index(s)
            assert fr.depth[c, 0, 0] == pytest.approx((c * 1000 + k + 1) * 1e-3)
            assert fi.camera_stamps_ns[c] == s and bool(fi.camera_reused[c]) == reused
            assert fr.camera_stamp[c] == np.float32((s - frames[0][1].stamp_ns) * 1e-9)
            np.testing.assert_allclose(fr.extrinsics[c][:3, 3], [c, 0, 0])
    for c, ss in enumerate(it.stats.sources):
        chosen = [r[c] for r in rows]
        assert ss.used == sum(1 for s, ru in chosen if s is not None and not ru)
        assert ss.reused == sum(1 for s, ru in chosen if ru)
        assert ss.masked == sum(1 for s, _ in chosen if s is None) == it.stats.camera_missing[c]
        assert ss.superseded == len(streams[c]) - ss.used
        assert ss.messages == len(streams[c])
        st = streams[c]
        assert ss.rate_hz == pytest.approx((len(st) - 1) / ((st[-1] - st[0]) * 1e-9), rel=1e-9)
        assert ss.longest_gap_s == pytest.approx(max(np.diff(st).max(), max(x[-1] for x in streams) - st[-1]) * 1e-9)
    if name == "unsynced_and_silent":
        # one frame per master tick (not one per distinct stamp), the silent camera named
        assert abs(len(frames) - 90) <= 1
        assert it.stats.silent == ["/cam1/depth/image_raw"]
        assert any("/cam1/depth/image_raw" in str(r.message) and "silent" in str(r.message) for r in rec)
        assert it.stats.sources[1].longest_gap_s > 1.2
        assert it.stats.sources[2].phase_ms == pytest.approx(15.0, abs=0.5)


class _no_warning:
    def __enter__(self):
        return []

    def __exit__(self, *exc):
        return False


# --------------------------------------------------------------------------------------
# rosbag2 sqlite3
# --------------------------------------------------------------------------------------


from jaxtrack.io.db3 import mcap_to_db3  # noqa: E402


def test_db3_reads_like_the_mcap_and_tracks_identically(tmp_path):
    from jaxtrack import Tracker
    from jaxtrack.types import Config

    streams = _streams(SCENARIOS["rates_jitter"][0], 1.0, seed=3)
    p = tmp_path / "rig.mcap"
    _write_rig(p, streams)
    mcap_to_db3(p, tmp_path / "bag")
    db3_file = next((tmp_path / "bag").glob("*.db3"))
    assert jio.reader.bag_storage(tmp_path / "bag") == "sqlite3"
    a = list(jio.iter_frames(p, joint_topic=False))
    for path in (tmp_path / "bag", db3_file):
        b = list(jio.iter_frames(path, joint_topic=False))
        assert len(a) == len(b) > 20
        for (fa, ia), (fb, ib) in zip(a, b, strict=True):
            assert ia.stamp_ns == ib.stamp_ns
            for k in ("depth", "camera_valid", "intrinsics", "extrinsics", "camera_stamp", "stamp"):
                np.testing.assert_array_equal(getattr(fa, k), getattr(fb, k))
    ra, rb = jio.read_recording(p, joint_topic=False), jio.read_recording(db3_file, joint_topic=False)
    tr = Tracker(Config(num_cameras=4, image_height=H, image_width=W, max_clusters=4, max_tracks=4))
    _, oa = tr.run(tr.init(), ra.stacked())
    _, ob = tr.run(tr.init(), rb.stacked())
    for x, y in zip(jax_leaves(oa), jax_leaves(ob), strict=True):
        np.testing.assert_array_equal(x, y)


def jax_leaves(tree):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_bad_db3_is_one_error(tmp_path):
    (tmp_path / "x.db3").write_bytes(b"not sqlite at all")
    with pytest.raises(jio.McapFormatError, match="x.db3"):
        jio.iter_frames(tmp_path / "x.db3")


# --------------------------------------------------------------------------------------
# jaxtrack info and the reading flags of jaxtrack track
# --------------------------------------------------------------------------------------


def _cloud_bag(path, with_tf=False):
    with McapOut(path) as out:
        if with_tf:
            tfs = [ros2.TransformMsg(START_NS, "world", "lidar", np.zeros(3), np.array([0, 0, 0, 1.0]))]
            out.add(out.ros("/tf_static", ros2.TF_MESSAGE), START_NS, ros2.encode_tf(tfs))
        pc = out.ros("/points", ros2.POINT_CLOUD2)
        rng = np.random.default_rng(0)
        for k in range(6):
            ns = START_NS + k * 100_000_000
            blob = rng.normal(0, 0.02, (40, 3)) + [0.5 + 0.1 * k, 0, 0.5]
            out.add(pc, ns, ros2.encode_pointcloud2(ns, "lidar", blob.astype(np.float32)))


def test_info_lists_topics_tree_and_the_flags_that_fix_what_is_missing(tmp_path, capsys):
    from jaxtrack.cli import main

    p = tmp_path / "c.mcap"
    _cloud_bag(p)
    assert main(["info", str(p)]) == 0
    text = capsys.readouterr().out
    assert "/points" in text and "sensor_msgs/msg/PointCloud2" in text and "--base-frame" in text
    assert "--no-robot" in text and "--extrinsics FILE or --static-tf" in text
    assert "frame assembly (6 frames)" in text and "used 6" in text  # per-camera read stats
    assert main(["info", str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["clouds"][0]["topic"] == "/points" and d["clouds"][0]["nominal_rate_hz"] == pytest.approx(10.0)
    assert d["joint_topic"] is None and d["topics"][0]["count"] == 6
    assert d["read"]["sources"][0]["used"] == 6 and d["read"]["sources"][0]["rate_hz"] == pytest.approx(10.0)
    q = tmp_path / "t.mcap"
    _cloud_bag(q, with_tf=True)
    d = jio.info.recording_info(q)
    assert d["base_frame"] == "world" and d["tf_tree"] == ["world", "  lidar (static)"]
    assert [m["fix"] for m in d["missing"]] == ["--no-robot"]


def test_track_flags_static_tf_extrinsics_topics_start_duration(tmp_path, capsys):
    from jaxtrack.cli import main

    p = tmp_path / "c.mcap"
    _cloud_bag(p)
    assert main(["track", str(p), "--no-robot"]) == 2
    assert "--base-frame" in capsys.readouterr().err
    ext = tmp_path / "ext.yaml"
    ext.write_text("base_frame: world\nextrinsics:\n  lidar: {translation: [0, 0, 1], rotation: [0, 0, 0, 1]}\n")
    csv = tmp_path / "a.csv"
    assert main(["track", str(p), "--no-robot", "--extrinsics", str(ext), "--topics", "/points",
                 "--start", "0.15", "--duration", "0.3", "--csv", str(csv), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 3 and s["read"]["sources"][0]["topic"] == "/points"
    z = [float(r.split(",")[7]) for r in csv.read_text().splitlines()[1:]]
    assert z and all(abs(v - 1.5) < 0.05 for v in z)  # lifted by the extrinsics' 1 m
    csv2 = tmp_path / "b.csv"
    assert main(["track", str(p), "--no-robot", "--base-frame", "world", "--static-tf", "world", "lidar",
                 "0", "0", "1", "0", "0", "0", "1", "--start", "0.15", "--duration", "0.3", "--csv", str(csv2)]) == 0
    assert csv2.read_text() == csv.read_text()
    cfg = tmp_path / "cfg.yaml"  # the same poses in the tracker config
    cfg.write_text("base: default\nextrinsics:\n  lidar: {translation: [0, 0, 1], rotation: [0, 0, 0, 1]}\n")
    csv3 = tmp_path / "c.csv"
    assert main(["track", str(p), "--config", str(cfg), "--no-robot", "--base-frame", "world", "--start", "0.15",
                 "--duration", "0.3", "--csv", str(csv3)]) == 0
    assert csv3.read_text() == csv.read_text()
    assert main(["track", str(p), "--no-robot", "--topics", "/nope"]) == 2
    assert "--topics" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("extrinsics:\n  lidar: {translation: [0, 0]}\n")
    assert main(["track", str(p), "--no-robot", "--extrinsics", str(bad)]) == 2
    assert "lidar" in capsys.readouterr().err


@pytest.mark.slow
def test_moveit_bag_tracks_from_the_command_line_with_flags_only(tmp_path, capsys):
    from jaxtrack.cli import main

    bag = shared_path("data", "real", "moveit_perception")
    ext = tmp_path / "ext.yaml"
    ext.write_text("extrinsics:\n  camera_rgb_optical_frame:\n    translation: [0, 0, 1]\n"
                   "    rotation: [1, 0, 0, 0]\n")
    assert main(["info", str(bag)]) == 0
    assert "--base-frame" in capsys.readouterr().out
    assert main(["track", str(bag), "--no-robot", "--base-frame", "world", "--extrinsics", str(ext), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 1 and s["tracks_seen"] >= 1


# --------------------------------------------------------------------------------------
# bad data inside a recording: masked and counted
# --------------------------------------------------------------------------------------


def test_corrupt_empty_and_oversized_images_mask_their_camera(tmp_path):
    p = tmp_path / "bad.mcap"
    period = 33_333_333
    with McapOut(p) as out:
        tfs = [ros2.TransformMsg(START_NS, "base_link", f"cam{c}", np.zeros(3), np.array([0, 0, 0, 1.0]))
               for c in range(2)]
        out.add(out.ros("/tf_static", ros2.TF_MESSAGE), START_NS, ros2.encode_tf(tfs))
        js = out.ros("/joint_states", ros2.JOINT_STATE)
        for k in range(8):
            s = START_NS + k * period
            q = [np.nan] if k in (2, 3) else [0.1 * k]
            out.add(js, s, ros2.encode_joint_state(s, ["j"], q))
            for c in range(2):
                inf = out.ros(f"/cam{c}/depth/camera_info", ros2.CAMERA_INFO)
                img = out.ros(f"/cam{c}/depth/image_raw", ros2.IMAGE)
                out.add(inf, s, ros2.encode_camera_info(s, f"cam{c}", H, W, INTR))
                data = ros2.encode_image(s, f"cam{c}", np.full((H, W), 1000 + k, np.uint16), "16UC1")
                if c == 1 and k == 2:
                    data = data[:-4]  # pixels cut short
                elif c == 1 and k == 4:
                    data = ros2.encode_image(s, "cam1", np.zeros((0, 0), np.uint16), "16UC1")  # 0 x 0
                elif c == 1 and k == 6:  # a header claiming 100000 x 100000 pixels over 12 bytes of data
                    data = bytearray(data)
                    data[24:32] = np.array([100000, 100000], "<u4").tobytes()  # height, width after 'cam1'
                    data = bytes(data)
                out.add(img, s, data)
    with pytest.warns(RuntimeWarning):
        it = jio.iter_frames(p, ["j"], max_age=0.0)
        frames = list(it)
    assert len(frames) == 8
    valid = [bool(fr.camera_valid[1]) for fr, _ in frames]
    assert valid == [True, True, False, True, False, True, False, True]
    assert it.stats.corrupt == 3 and it.stats.sources[1].corrupt == 3 and it.stats.sources[1].masked == 3
    assert it.stats.joints_invalid == 2
    # the NaN joint states were dropped: frames 2 and 3 interpolate between the valid 1 and 4
    np.testing.assert_allclose([fr.joints[0] for fr, _ in frames], 0.1 * np.arange(8), atol=1e-6)
    assert all(np.isfinite(fr.joints).all() for fr, _ in frames)


@pytest.mark.parametrize("all_bad", [False, True])
def test_frames_before_any_valid_joint_state_are_skipped_and_counted(tmp_path, all_bad):
    p = tmp_path / "j.mcap"
    with McapOut(p) as out:
        tfs = [ros2.TransformMsg(START_NS, "base_link", "lidar", np.zeros(3), np.array([0, 0, 0, 1.0]))]
        out.add(out.ros("/tf_static", ros2.TF_MESSAGE), START_NS, ros2.encode_tf(tfs))
        js, pc = out.ros("/joint_states", ros2.JOINT_STATE), out.ros("/points", ros2.POINT_CLOUD2)
        for k in range(5):
            s = START_NS + k * 100_000_000
            out.add(js, s, ros2.encode_joint_state(s, ["j"], [np.inf] if k < 2 or all_bad else [1.0]))
            out.add(pc, s, ros2.encode_pointcloud2(s, "lidar", np.ones((4, 3), np.float32)))
    with pytest.warns(RuntimeWarning, match="joint"):
        it = jio.iter_frames(p, ["j"])
        frames = list(it)
    if all_bad:
        assert it.stats.joints_invalid == 5 and it.stats.frames_skipped == 5 and frames == []
        return
    assert it.stats.joints_invalid == 2 and it.stats.frames_skipped == 0
    assert len(frames) == 5 and frames[0][1].joints_held  # held from the first valid state (k = 2)
    assert all(fr.joints[0] == 1.0 for fr, _ in frames)
