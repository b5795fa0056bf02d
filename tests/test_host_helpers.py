"""Host helpers shared by the front doors: jsonsafe (JSON-safe values), capacity (a Config
fitted to recordings, frames padded with a mask), timing (statistics of compiled calls)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxtrack import capacity, jsonsafe, timing
from jaxtrack.errors import UsageError
from jaxtrack.sim.toy import toy_config, toy_recording


def test_jsonsafe_tree_has_no_nan_and_plain_types():
    x = {"a": np.float32("nan"), 1: np.array([1.5, np.inf]), "c": np.int64(3), "d": (np.bool_(True), None),
         "e": float("-inf"), "f": "text"}
    out = jsonsafe.tree(x)
    assert json.dumps(out, allow_nan=False, sort_keys=True) == (
        '{"1": [1.5, null], "a": null, "c": 3, "d": [true, null], "e": null, "f": "text"}')
    assert type(out["c"]) is int and type(out["d"][0]) is bool
    assert jsonsafe.number(np.float64(2.25)) == 2.25 and jsonsafe.number(None) is None


def test_fit_config_takes_capacities_from_the_recordings():
    a, b = toy_recording(20, name="a"), toy_recording(10, seed=1, name="b")
    cfg = capacity.fit_config(toy_config(max_points=8, num_cameras=0), [a, b])
    assert (cfg.num_cameras, cfg.image_height, cfg.image_width, cfg.max_points) == (0, 1, 1, 512)
    wider = dataclasses.replace(b, points=np.zeros((10, 600, 3), np.float32), valid=np.zeros((10, 600), bool))
    assert capacity.fit_config(toy_config(), [a, wider]).max_points == 600
    depth = dataclasses.replace(a, depth=np.zeros((20, 2, 4, 5), np.float32), intrinsics=np.ones((2, 4)),
                                extrinsics=np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(UsageError, match="depth image shape.*a: .*b: None"):   # one line and exit 2 in the CLI
        capacity.fit_config(toy_config(), [depth, b])
    with pytest.raises(UsageError, match="some recordings carry point clouds and some do not: a, b"):
        capacity.fit_config(toy_config(), [a, dataclasses.replace(b, points=None, valid=None)])
    c = capacity.fit_config_to_shape(toy_config(), (2, 4, 5), 0)
    assert (c.num_cameras, c.image_height, c.image_width, c.max_points) == (2, 4, 5, 0)


def test_pad_frames_repeats_the_last_frame_and_masks_it():
    rec = toy_recording(5)
    frames, mask = capacity.pad_frames(rec.stacked(1, 4), 6)
    np.testing.assert_array_equal(mask, [True, True, True, False, False, False])
    np.testing.assert_array_equal(frames.stamp, np.asarray(rec.stamps[[1, 2, 3, 3, 3, 3]], np.float32))
    np.testing.assert_array_equal(frames.points[3:], np.broadcast_to(rec.points[3], (3,) + rec.points.shape[1:]))
    full = capacity.stacked_frames(rec, 7, 520)
    assert full.points.shape == (7, 520, 3) and not full.valid[:, 512:].any()
    np.testing.assert_array_equal(full.valid[5], np.concatenate([rec.valid[4], np.zeros(8, bool)]))  # 512 -> 520


def test_timing_statistics_and_compiled_calls():
    st = timing.stats_ms([0.004, 0.001, 0.002, 0.003])
    assert st["median_ms"] == pytest.approx(2.5) and st["min_ms"] == pytest.approx(1.0)
    assert st["mean_ms"] == pytest.approx(2.5) and st["n"] == 4 and st["max_ms"] == pytest.approx(4.0)
    assert st["p99_ms"] == pytest.approx(float(np.percentile([4.0, 1.0, 2.0, 3.0], 99)))
    r = timing.time_compiled(lambda x: jnp.sum(x * x), (jnp.arange(8.0),), repeats=5)
    assert r["n"] == 5 and r["compile_s"] > 0 and 0 < r["min_ms"] <= r["median_ms"] <= r["p99_ms"] <= r["max_ms"]
    calls = []
    out = timing.time_calls(lambda x: calls.append(1) or jax.numpy.asarray(x), [(1.0,)] * 3, warmup=2)
    assert out["n"] == 3 and len(calls) == 5  # 2 warm-up calls are not counted


def _proc_status_mib(key):
    """A size of this process from the kernel (``key`` ``VmHWM``: peak resident set size,
    ``VmRSS``: the current one; /proc/self/status, kB) in MiB; None where there is no /proc."""
    try:
        with open("/proc/self/status") as fh:
            line = next(ln for ln in fh if ln.startswith(key + ":"))
    except (OSError, StopIteration):
        return None
    return int(line.split()[1]) / 1024.0


def test_peak_rss_is_the_kernels_peak_in_mib():
    """``timing.peak_rss_mb`` against the kernel's own counters (Linux /proc; 1 MiB of slack
    for their page accounting): between VmHWM read just before and just after, and with a
    64 MiB block held, at least the current VmRSS, which includes the block. Without /proc:
    positive and non-decreasing."""
    before = _proc_status_mib("VmHWM")
    got = timing.peak_rss_mb()
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, every page touched
    grown = timing.peak_rss_mb()
    now, after = _proc_status_mib("VmRSS"), _proc_status_mib("VmHWM")
    assert got > 0 and grown >= got
    if before is not None:
        assert before - 1.0 <= got <= after + 1.0
        assert grown >= now - 1.0 and now >= 64.0
    assert block[-1] == 1.0
