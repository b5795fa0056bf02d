"""The step makes no host round trips: after warm-up, with its inputs on the device, the
compiled step and ``Tracker.step`` run under ``jax.transfer_guard("disallow")`` (any implicit
host<->device transfer raises), and the compiled program holds no host callback.

Oracle: JAX's transfer guard (an implicit transfer is an error) and the lowered program's
text (no ``custom_call`` to a Python callback). Small frames (2,048-point clouds, built-in
robot) so the test is quick; the same code runs at the paper's size in ``jaxtrack bench``."""

import dataclasses

import jax
import numpy as np
import pytest

import jaxtrack
from jaxtrack import Frame, pipeline

N = 2048


@pytest.fixture(scope="module")
def tracker():
    return jaxtrack.Tracker.from_config("default", num_cameras=0, max_points=N, max_voxels=1024,
                                        max_clusters=8, max_tracks=8)


def _frame(i: int, stamp=None) -> Frame:
    """Two blobs moving at 0.5 m/s in x, one either side of the robot."""
    rng = np.random.default_rng(i)
    c = np.asarray([[1.0, 0.5, 1.0], [-1.0, 0.5, 1.0]]) + [0.5 * i / 45, 0.0, 0.0]
    pts = np.concatenate([rng.normal(c[0], 0.04, (300, 3)), rng.normal(c[1], 0.04, (300, 3))]).astype(np.float32)
    return Frame.from_points(pts, capacity=N, stamp=i / 45 if stamp is None else stamp,
                             joints=np.asarray([0.3, 0.2, -1.0, 0.0, 0.0], np.float32))


def test_compiled_step_has_no_host_callback(tracker):
    text = tracker.lower(tracker.init(), _frame(0)).as_text()
    assert "custom_call" not in text or "callback" not in text, "the step calls back into Python"


def test_step_runs_under_transfer_guard_disallow(tracker):
    state = tracker.init()
    for i in range(2):  # warm-up: compiles, and the first frame anchors the time base
        state, out = tracker.step(state, _frame(i))
    jax.block_until_ready(out)
    ref_state = state
    # the jitted step itself, every input already on the device, state carried
    params, robot = jax.device_put(tracker.params), jax.device_put(tracker.robot)
    frames = [jax.device_put(pipeline._as_jnp_frame(_frame(i))) for i in range(2, 5)]
    s = state
    with jax.transfer_guard("disallow"):
        for fr in frames:
            s, out = tracker._step(params, s, fr, robot)
        jax.block_until_ready(out)
    alive_jit = int((np.asarray(out.tracks.id) >= 0).sum())
    # Tracker.step: frames from the host (numpy, as a live loop reads them) and on the device;
    # the host stamp goes through the time base, host leaves in one explicit device_put
    with jax.transfer_guard("disallow"):
        for i in range(2, 5):
            ref_state, ref = tracker.step(ref_state, _frame(i))
        jax.block_until_ready(ref)
        dev = dataclasses.replace(jax.device_put(_frame(5)), stamp=np.float64(5 / 45))  # stamp: host value
        ref_state, ref = tracker.step(ref_state, dev)
        jax.block_until_ready(ref)
        # a stamp 100 s on moves the anchor (state stamps shifted on the device)
        ref_state, ref = tracker.step(ref_state, _frame(6, stamp=100.0))
        jax.block_until_ready(ref)
    assert alive_jit == 2
    assert int((np.asarray(ref.tracks.id) >= 0).sum()) >= 2

