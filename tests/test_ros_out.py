"""ROS-native outputs on the tiny demo scene: every channel of ``recording.mcap`` and of
``jaxtrack track --out`` decodes with two independent decoders (mcap-ros2-support's dynamic
decoder and rosbags, from the schema text; standard types also with a ROS 2 distribution's
own definitions); markers reproduce the tracks; the ROS 2 node core assembles a live message
stream into the same tracks as the MCAP reader; no alive track has an unknown distance."""

import csv
import json
import threading

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.typesys import Stores

from jaxtrack import demo
from jaxtrack.cli import main as cli_main
from jaxtrack.io import markers as mk
from jaxtrack.io.writer import SIM_EPOCH_NS, json_sibling
from ros_decoders import decode_mcap_ros2, decode_rosbags
from test_demo import TINY

POS_TOL = 1e-6      # m: float32 positions survive float64 CDR exactly; 1e-6 is the target
NODE_TOL = 2e-6     # m: live stream vs the file's CSV (6 decimals): same frames, same float32 step
STANDARD = ("sensor_msgs/", "tf2_msgs/", "visualization_msgs/", "std_msgs/")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("ros")
    scen = d / "tiny.yaml"
    scen.write_text(yaml.safe_dump(dict(TINY, duration=0.8)))
    rep = demo.run_demo(d / "demo", scenario=str(scen), config="paper", seed=3, progress=False,
                        options=demo.DemoOptions(chunk=20, plots=False))
    rec = rep["files"]["recording"]
    out, table = d / "tracks.mcap", d / "tracks.csv"
    rc = cli_main(["track", rec, "--config", "paper", "--out", str(out), "--format", "both", "--csv", str(table),
                   "--predict", "0.5", "--live", "--port", "0", "--json"])
    assert rc == 0
    return {"dir": d, "report": rep, "recording": rec, "out": out, "csv": table}


def _channels(path):
    """[(channel, schema, [messages])] of an MCAP file, and its header profile."""
    with open(path, "rb") as fh:
        r = make_reader(fh)
        profile = r.get_header().profile
        by = {}
        for schema, channel, msg in r.iter_messages():
            by.setdefault(channel.id, (channel, schema, []))[2].append(msg)
    return list(by.values()), profile


def _decode_all(path, sample=None):
    """Decode every message (or ``sample`` per channel) with both decoders; return
    {topic: [(mcap_ros2 object, rosbags object)]}."""
    chans, profile = _channels(path)
    assert profile == "ros2"
    out = {}
    for ch, schema, msgs in chans:
        assert ch.message_encoding == "cdr" and schema.encoding == "ros2msg", ch.topic
        text = schema.data.decode()
        assert "offered_qos_profiles" in ch.metadata, ch.topic
        pairs = []
        for m in msgs[:sample] if sample else msgs:
            a = decode_mcap_ros2(schema.name, text, m.data)
            b = decode_rosbags(schema.name, text, m.data)
            if schema.name.startswith(STANDARD):  # the distribution's own definitions agree
                for store in (Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY):
                    decode_rosbags(schema.name, text, m.data, store=store)
            pairs.append((a, b))
        out[ch.topic] = pairs
    return out


def test_recording_is_all_cdr_and_decodes_twice(tiny_run):
    decoded = _decode_all(tiny_run["recording"], sample=6)
    assert {"/tf_static", "/joint_states", "/jaxtrack/ground_truth"} <= set(decoded)
    chans, _ = _channels(tiny_run["recording"])
    meta = {ch.topic: ch.metadata for ch, _, _ in chans}
    qos = yaml.safe_load(meta["/tf_static"]["offered_qos_profiles"])[0]
    assert qos["durability"] == 1 and qos["reliability"] == 1 and qos["depth"] >= 1  # transient local, reliable
    assert yaml.safe_load(meta["/joint_states"]["offered_qos_profiles"])[0]["durability"] == 2  # volatile
    a, b = decoded["/jaxtrack/ground_truth"][0]
    assert list(a.names) == list(b.names) == ["pendulum"]
    np.testing.assert_allclose([a.center[0].x, a.center[0].y, a.center[0].z],
                               [b.center[0].x, b.center[0].y, b.center[0].z])
    for topic, pairs in decoded.items():
        if topic != "/tf_static":
            stamp = pairs[0][0].header.stamp
            assert stamp.sec * 10**9 + stamp.nanosec >= SIM_EPOCH_NS, topic  # 2026, not 1970


def test_read_recording_gets_the_truth_back(tiny_run):
    from jaxtrack.io import read_recording

    rec = read_recording(tiny_run["recording"])
    assert rec.truth is not None and rec.truth.names == ("pendulum",)
    assert rec.start_ns >= SIM_EPOCH_NS
    assert len(rec) == tiny_run["report"]["frames"]
    pres = rec.truth.present[:, 0]
    assert pres.any() and np.all(np.isfinite(rec.truth.center[pres, 0]))


def test_track_output_ros2_file_decodes_twice_and_matches_json(tiny_run):
    out = tiny_run["out"]
    decoded = _decode_all(out)
    assert set(decoded) == {"/jaxtrack/tracks", "/jaxtrack/markers"}
    chans, profile = _channels(json_sibling(out))
    assert profile == "" and {ch.message_encoding for ch, _, _ in chans} == {"json"}
    js = {ch.topic: [json.loads(m.data) for m in msgs] for ch, _, msgs in chans}["/jaxtrack/tracks"]
    tracks = decoded["/jaxtrack/tracks"]
    marks = decoded["/jaxtrack/markers"]
    assert len(tracks) == len(marks) == len(js) == tiny_run["report"]["frames"]
    n_alive = 0
    for (ta, tb), (ma, _mb), j in zip(tracks, marks, js):
        ids = [t.id for t in ta.tracks]
        assert ids == [t.id for t in tb.tracks] == [t["id"] for t in j["tracks"]]
        pos = np.array([[t.pose.pose.position.x, t.pose.pose.position.y, t.pose.pose.position.z] for t in ta.tracks])
        np.testing.assert_allclose(pos.reshape(-1, 3), np.array([t["position"] for t in j["tracks"]]).reshape(-1, 3),
                                   atol=POS_TOL)
        spheres = {m.id: m for m in ma.markers if m.ns == "track" and m.action == 0}
        assert sorted(spheres) == sorted(ids)
        for t in ta.tracks:
            p = spheres[t.id].pose.position
            np.testing.assert_allclose([p.x, p.y, p.z], [t.pose.pose.position.x, t.pose.pose.position.y,
                                                         t.pose.pose.position.z], atol=POS_TOL)
            assert np.isfinite(t.min_robot_distance) and t.nearest_link, "alive track without a distance"
            assert t.prediction_horizon == 0.5 and np.all(np.array([t.predicted_position_std.x]) >= t.position_std.x)
            assert len(t.link_distances) == len(ta.link_names)
            n_alive += 1
        for t in j["tracks"]:
            assert t["min_robot_distance"] is not None and t["status"] in ("tentative", "confirmed", "coasting")
    assert n_alive > 10


def test_csv_has_the_collision_avoidance_columns(tiny_run):
    from jaxtrack.io.replay import CSV_COLUMNS

    rows = list(csv.DictReader(open(tiny_run["csv"])))
    assert rows and list(rows[0]) == CSV_COLUMNS
    for r in rows:
        assert r["min_robot_distance"] not in ("", "inf", "nan") and r["nearest_link"]
        d = float(r["min_robot_distance"])
        gap = np.linalg.norm([float(r[f"object_{c}"]) - float(r[f"robot_{c}"]) for c in "xyz"])
        if r["status_name"] == "coasting":  # coasting: the box's distance to its nearest link
            assert abs(gap - d) < 1e-3 and float(r["time_since_update"]) > 0
        assert float(r["time_since_update"]) >= 0.0
        # constant-velocity prediction: position + 0.5 s * velocity
        for c in "xyz":
            assert abs(float(r[f"predict_{c}"]) - (float(r[c]) + 0.5 * float(r[f"v{c}"]))) < 1e-5
            assert float(r[f"predict_{c}_std"]) >= float(r[f"{c}_std"])


def test_demo_reports_no_unknown_distance(tiny_run):
    cl = tiny_run["report"]["clearance"]
    assert cl["alive_rows"] > 0 and cl["non_finite_distance_rows"] == 0


# --------------------------------------------------------------------------------------
# markers: round trip, DELETE for ended tracks, coasting drawn differently
# --------------------------------------------------------------------------------------


def _records(seed, ids, coasting=()):
    rng = np.random.default_rng(seed)
    recs = []
    for i in ids:
        recs.append({"id": i, "status": "coasting" if i in coasting else "confirmed", "status_code": 3 if i in coasting else 2,
                     "position": rng.normal(size=3).astype(np.float32).tolist(),
                     "velocity": rng.normal(size=3).tolist(), "velocity_valid": True, "position_std": [0.01] * 3,
                     "velocity_std": [0.1] * 3, "n_points": 50, "volume": 0.001, "age": 3, "cluster": -1 if i in coasting else 0,
                     "time_since_update": 0.0, "min_robot_distance": 0.25, "extent": [[-0.05] * 3, [0.05] * 3]})
    return recs


def test_marker_round_trip_delete_and_coasting():
    st = mk.MarkerState()
    first = _records(0, [1, 2, 5])
    mk.marker_array(first, SIM_EPOCH_NS, state=st)
    second = _records(1, [2, 5], coasting=(5,))
    data = mk.marker_array(second, SIM_EPOCH_NS + 22_222_222, state=st)
    for dec in (decode_mcap_ros2, decode_rosbags):
        m = dec(mk.MARKER_ARRAY, mk.DEFINITIONS[mk.MARKER_ARRAY], data)
        deleted = {(x.ns, x.id) for x in m.markers if x.action == 2}
        assert deleted == {(ns, 1) for ns in ("track", "box", "velocity", "label")}
        spheres = {x.id: x for x in m.markers if x.ns == "track" and x.action == 0}
        assert sorted(spheres) == [2, 5]
        for r in second:
            p = spheres[r["id"]].pose.position
            np.testing.assert_allclose([p.x, p.y, p.z], r["position"], atol=POS_TOL)
        assert spheres[5].color.a < spheres[2].color.a  # coasting: translucent grey
        assert np.allclose([spheres[5].color.r, spheres[5].color.g, spheres[5].color.b], mk.COASTING_RGB)
        label = {x.id: x.text for x in m.markers if x.ns == "label"}
        assert "coasting" in label[5] and "coasting" not in label[2] and label[2].startswith("2 ")


# --------------------------------------------------------------------------------------
# the ROS 2 node below rclpy: a live message stream -> the same tracks as the file
# --------------------------------------------------------------------------------------


def test_node_core_assembles_a_live_stream_like_the_reader(tiny_run):
    from jaxtrack.config import load_config
    from jaxtrack.io.reader import McapSource
    from jaxtrack.io.replay import ReplayOptions, track_recording
    from jaxtrack.robot import load_robot
    from jaxtrack.ros import LiveSource, Publisher

    rec = tiny_run["recording"]
    file_src = McapSource(rec)
    topics = {t: i.type for t, i in file_src.topics.items() if i.type in
              ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo", "sensor_msgs/msg/JointState",
               "tf2_msgs/msg/TFMessage")}
    live = LiveSource(topics, first_timeout=30.0)

    def feed():
        for info, log_time, data in file_src.iter_messages(list(topics), progress=False):
            live.put(info.topic, bytes(data), log_time)
        live.close()

    sent = []
    pub = Publisher(lambda topic, ty, cdr: sent.append((topic, ty, cdr)), "base_link")
    th = threading.Thread(target=feed, daemon=True)
    th.start()
    s = load_config("paper")
    robot = load_robot(s.robot)
    summary = track_recording(live, (s.config, s.params), robot, progress=False, options=ReplayOptions(on_frame=pub))
    th.join(10)
    assert summary["frames"] == tiny_run["report"]["frames"] and live.dropped == 0
    ref = {}
    for r in csv.DictReader(open(tiny_run["csv"])):  # the CLI's run over the file, same config and robot
        ref.setdefault(int(r["frame"]), []).append((int(r["id"]), [float(r[c]) for c in "xyz"]))
    got = [decode_rosbags(ty, mk.DEFINITIONS[ty], cdr) for topic, ty, cdr in sent if ty == mk.TRACK_ARRAY]
    assert len(got) == summary["frames"]
    for f, g in enumerate(got):
        assert [t.id for t in g.tracks] == [i for i, _ in ref.get(f, [])]
        for t, (_, xyz) in zip(g.tracks, ref.get(f, [])):
            np.testing.assert_allclose([t.pose.pose.position.x, t.pose.pose.position.y, t.pose.pose.position.z],
                                       xyz, atol=NODE_TOL)
