"""Byte-level fuzzing of everything a user hands jaxtrack: CDR messages, MCAP files and
tracker YAML files. A mutated input must give either a ``JaxtrackError`` whose one-line
form fits the command line (<= 200 characters, no newline) or a valid result: decoded
arrays of the declared shapes, a recording whose frames track without any NaN or inf in
the tracker state or in an alive track, settings whose every number is finite. Anything
else (another exception = a traceback for the user, a NaN, a case running past
``CASE_TIMEOUT_S`` = a hang) fails.

Mutations (hypothesis draws the seed, derandomised so CI is reproducible; positions are
uniform over the input): flip / overwrite / insert / delete bytes, truncate, duplicate a
span, overwrite 4 or 8 bytes with an extreme integer or float (0, -1, 2^31, NaN, inf, 1e30). ``FUZZ_EXAMPLES`` cases per target, about 400 in all.
"""

import math
import os
import signal
import struct
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxtrack.errors import MAX_LINE, JaxtrackError, one_line

CASE_TIMEOUT_S = 20
FUZZ_EXAMPLES = int(os.environ.get("JAXTRACK_FUZZ_EXAMPLES", "80"))

FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

_EXTREMES = [struct.pack("<i", v) for v in (0, -1, 2**31 - 1, -(2**31), 100000)] + \
    [struct.pack("<f", v) for v in (math.nan, math.inf, -math.inf, 1e30)] + \
    [struct.pack("<d", v) for v in (math.nan, math.inf, 1e300)] + [struct.pack("<Q", 2**63 - 1)]


def mutate(base: bytes, seed: int, keep: int = 0) -> bytes:
    """1-4 random mutations of ``base`` at uniformly drawn positions (the first ``keep``
    bytes, a file's magic, are left alone in 9 cases of 10)."""
    rng = np.random.default_rng(seed)
    b = bytearray(base)
    lo = keep if rng.random() < 0.9 else 0
    for _ in range(int(rng.integers(1, 5))):
        n = len(b)
        if n <= lo:
            break
        op = rng.choice(["flip", "flip", "set", "insert", "delete", "truncate", "dup", "extreme", "extreme"])
        pos = int(rng.integers(lo, n))
        if op == "flip":
            b[pos] ^= 1 << int(rng.integers(0, 8))
        elif op == "set":
            b[pos] = int(rng.integers(0, 256))
        elif op == "insert":
            b[pos:pos] = rng.bytes(int(rng.integers(1, 17)))
        elif op == "delete":
            del b[pos:pos + int(rng.integers(1, 17))]
        elif op == "truncate":
            del b[pos:]
        elif op == "dup":
            b[pos:pos] = b[pos:pos + int(rng.integers(1, 65))]
        else:
            v = _EXTREMES[int(rng.integers(0, len(_EXTREMES)))]
            b[pos:pos + len(v)] = v
    return bytes(b)


def mutated(base: bytes, keep: int = 0):
    """A hypothesis strategy of mutations of ``base`` (hypothesis draws the seed)."""
    return st.integers(0, 2**32 - 1).map(lambda seed: mutate(base, seed, keep))


@contextmanager
def time_limit(seconds=CASE_TIMEOUT_S):
    """Fail a case that runs longer than ``seconds`` (a hang) instead of blocking CI."""

    def alarm(signum, frame):
        raise TimeoutError(f"fuzz case ran past {seconds} s (hang)")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def assert_user_error(e: BaseException):
    """A rejected input: a JaxtrackError that prints as one line."""
    assert isinstance(e, JaxtrackError), f"{type(e).__name__} would be a traceback: {e!r}"
    line = one_line(e)
    assert line and "\n" not in line and len(line) <= MAX_LINE


def _outcome(fn):
    """fn() -> its result, or None after checking a raised error is a user error."""
    try:
        with time_limit():
            return fn()
    except TimeoutError:
        raise
    except BaseException as e:
        if isinstance(e, KeyboardInterrupt):
            raise
        assert_user_error(e)
        return None


# --------------------------------------------------------------------------------------
# CDR messages
# --------------------------------------------------------------------------------------

def _messages():
    from jaxtrack.io import ros2

    depth = (np.arange(12 * 10, dtype=np.float32).reshape(12, 10) % 7) * 0.3
    pix16, _ = ros2.depth_to_16uc1(depth)
    tf = [ros2.TransformMsg(5, "base_link", "cam", np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 0.0, 1.0]))]
    return {
        ros2.IMAGE + " 32FC1": (ros2.IMAGE, ros2.encode_image(5, "cam", depth, "32FC1")),
        ros2.IMAGE + " 16UC1": (ros2.IMAGE, ros2.encode_image(5, "cam", pix16, "16UC1")),
        ros2.CAMERA_INFO: (ros2.CAMERA_INFO, ros2.encode_camera_info(5, "cam", 12, 10, [20.0, 20.0, 4.5, 5.5])),
        ros2.JOINT_STATE: (ros2.JOINT_STATE, ros2.encode_joint_state(5, ["j1", "j2"], np.array([0.1, -0.2]))),
        ros2.TF_MESSAGE: (ros2.TF_MESSAGE, ros2.encode_tf(tf)),
        ros2.POINT_CLOUD2: (ros2.POINT_CLOUD2, ros2.encode_pointcloud2(5, "base_link", np.ones((9, 3), np.float32))),
    }


MESSAGES = _messages()


def _decode_and_convert(type_name, data):
    from jaxtrack.io import ros2

    msg = ros2.decode(type_name, data)
    if type_name == ros2.IMAGE:
        d = ros2.depth_image(msg)
        assert d.shape == (msg.height, msg.width) and d.dtype == np.float32
    elif type_name == ros2.POINT_CLOUD2:
        xyz, valid = ros2.cloud_xyz(msg)
        assert xyz.ndim == 2 and xyz.shape[1] == 3 and valid.shape == xyz.shape[:1]
        assert np.all(np.isfinite(xyz[valid]))
    return msg


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_fuzz_cdr_messages(name):
    type_name, base = MESSAGES[name]
    assert _decode_and_convert(type_name, base) is not None  # the unmutated message is valid

    @FUZZ
    @given(data=mutated(base))
    def case(data):
        _outcome(lambda: _decode_and_convert(type_name, data))

    case()


# --------------------------------------------------------------------------------------
# MCAP files
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def mcap_base(tmp_path_factory):
    from conftest import box_recording
    from jaxtrack import io as jio
    from jaxtrack.pipeline import Tracker
    from jaxtrack.types import Config, Params

    d = tmp_path_factory.mktemp("fuzz")
    rec = box_recording(t=6, h=12, w=16)
    jio.write_recording(d / "base.mcap", rec, depth_encoding="32FC1", compression="none")
    cfg = Config(num_cameras=1, image_height=12, image_width=16, voxel_size=0.05, grid_origin=(-1.0, -1.0, -0.2),
                 grid_shape=(40, 40, 16), max_voxels=256, max_clusters=8, max_tracks=4)
    tracker = Tracker(cfg, Params().replace(crop_min=[-1.0, -1.0, 0.0], min_cluster_points=3), None)
    return d, (d / "base.mcap").read_bytes(), tracker


def _track_is_finite(tracker, rec):
    frames = rec.stacked()
    if rec.depth is None or tuple(rec.depth.shape[1:]) != (1, 12, 16) or rec.points is not None:
        return  # another frame shape: a valid recording, but not this tracker's signature
    state, out = tracker.run(tracker.init(), frames)
    for leaf in __import__("jax").tree_util.tree_leaves(state):
        a = np.asarray(leaf)
        if a.dtype.kind == "f":
            assert np.all(np.isfinite(a)), "non-finite tracker state"
    tr = out.tracks
    alive = (np.asarray(tr.id) >= 0) & (np.asarray(tr.status) != 0)
    for field in ("position", "velocity", "position_std", "velocity_std", "volume"):
        v = np.asarray(getattr(tr, field))[alive]
        assert np.all(np.isfinite(v)), f"non-finite {field} of an alive track"
    cl = out.clusters
    valid = np.asarray(cl.valid)
    for field in ("centroid", "bbox_min", "bbox_max"):
        assert np.all(np.isfinite(np.asarray(getattr(cl, field))[valid])), f"non-finite {field} of a cluster"


def test_fuzz_mcap_files(mcap_base):
    from jaxtrack import io as jio

    d, base, tracker = mcap_base
    rec = jio.read_recording(d / "base.mcap", joint_topic=False, progress=False)
    _track_is_finite(tracker, rec)
    path = d / "case.mcap"

    @FUZZ
    @given(data=mutated(base, keep=8))
    def case(data):
        path.write_bytes(data)
        rec = _outcome(lambda: jio.read_recording(path, joint_topic=False, progress=False))
        if rec is not None:
            _track_is_finite(tracker, rec)

    case()


def _rewrite(records, mutated_data: dict) -> bytes:
    """An MCAP of ``records`` (schema, channel, message) with some messages' data replaced."""
    import io as _io

    from mcap.writer import Writer

    buf = _io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros2", library="fuzz")
    schemas, channels = {}, {}
    for i, (schema, channel, message) in enumerate(records):
        if schema.id not in schemas:
            schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
        if channel.id not in channels:
            channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
        w.add_message(channels[channel.id], message.log_time, mutated_data.get(i, message.data), message.publish_time)
    w.finish()
    return buf.getvalue()


def test_fuzz_mcap_message_payloads(mcap_base):
    """Structurally sound MCAPs whose messages (images, camera infos, joint states, TF) are
    mutated: decoding, frame assembly and tracking must reject or survive each."""
    from mcap.reader import make_reader

    from jaxtrack import io as jio

    d, _, tracker = mcap_base
    with open(d / "base.mcap", "rb") as f:
        records = list(make_reader(f).iter_messages())
    path = d / "payload.mcap"

    @FUZZ
    @given(seed=st.integers(0, 2**32 - 1))
    def case(seed):
        rng = np.random.default_rng(seed)
        picks = rng.choice(len(records), size=int(rng.integers(1, 4)), replace=False)
        path.write_bytes(_rewrite(records, {int(i): mutate(records[int(i)][2].data, seed + int(i), keep=4)
                                            for i in picks}))
        rec = _outcome(lambda: jio.read_recording(path, progress=False))
        if rec is not None:
            _track_is_finite(tracker, rec)

    case()


# --------------------------------------------------------------------------------------
# Tracker YAML
# --------------------------------------------------------------------------------------

def _settings_are_finite(s):
    import dataclasses

    for f in dataclasses.fields(s.config):
        v = getattr(s.config, f.name)
        for x in (v if isinstance(v, tuple) else (v,)):
            if isinstance(x, float):
                assert math.isfinite(x), f"config.{f.name} = {v}"
    for leaf in __import__("jax").tree_util.tree_leaves(s.params):
        assert np.all(np.isfinite(np.asarray(leaf)))


@pytest.mark.parametrize("name", ["default", "paper"])
def test_fuzz_config_yaml(tmp_path, name):
    from jaxtrack.config import CONFIG_DIR, load_config

    text = (CONFIG_DIR / f"{name}.yaml").read_bytes()
    # a standalone copy (the base: chain resolved by name from configs/)
    path = tmp_path / "c.yaml"

    @FUZZ
    @given(data=mutated(text))
    def case(data):
        path.write_bytes(data)
        s = _outcome(lambda: load_config(path))
        if s is not None:
            _settings_are_finite(s)

    case()


_HOSTILE = [math.nan, math.inf, -math.inf, 1e30, -1e30, -1, 0, 2**40, 10**100, True, None, "x", "", [], {},
            [math.nan, 0, 0], [1, 2], [[1]], {"a": 1}, "default", 1.5, -0.0]


def test_fuzz_config_values(tmp_path):
    """Every key of configs/default.yaml (and the ``base:`` key) set to hostile values:
    NaN, inf, huge, negative, wrong type, wrong length."""
    import copy

    from jaxtrack.config import CONFIG_DIR, parse_config, read_yaml

    base = read_yaml(CONFIG_DIR / "default.yaml")
    paths = [(sec, k) for sec in ("config", "params") for k in base[sec]] + [("base",), ("robot",), ("config",)]

    @FUZZ
    @given(seed=st.integers(0, 2**32 - 1))
    def case(seed):
        rng = np.random.default_rng(seed)
        data = copy.deepcopy(base)
        for _ in range(int(rng.integers(1, 3))):
            where = paths[int(rng.integers(0, len(paths)))]
            value = copy.deepcopy(_HOSTILE[int(rng.integers(0, len(_HOSTILE)))])
            if len(where) == 1:
                data[where[0]] = value
            else:
                data[where[0]][where[1]] = value
        s = _outcome(lambda: parse_config(data, where="fuzz.yaml: ", base_dir=CONFIG_DIR))
        if s is not None:
            _settings_are_finite(s)

    case()
