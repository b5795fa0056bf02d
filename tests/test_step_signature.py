"""Tracker.step / Tracker.run keep one compiled signature: frames that mean the same thing
(Python float/int or float64 stamps, list joints, float64 depth, int8 or missing masks, a
params replacement given as Python floats) never compile the step again.

Oracle: ``jax.jit``'s own cache size (``tracker._step._cache_size()``) stays 1, and every
variant gives bit-identical outputs to the canonical float32/bool frame."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxtrack.pipeline import Tracker
from jaxtrack.types import Config, Frame

CFG = Config(num_cameras=1, image_height=8, image_width=8, max_points=16, grid_origin=(-1.0, -1.0, 0.0),
             grid_shape=(40, 40, 20), max_voxels=64, max_clusters=4, max_tracks=4)


def _frames():
    depth = np.zeros((1, 8, 8), np.float32)
    depth[0, 2:5, 2:5] = 1.0
    intr = np.array([[5.0, 5.0, 3.5, 3.5]], np.float32)
    ext = np.eye(4, dtype=np.float32)[None]
    pts = np.zeros((16, 3), np.float32)
    pts[:6] = [0.3, 0.3, 0.5]
    canonical = Frame(stamp=np.float32(0.5), joints=np.zeros((0,), np.float32), depth=depth, intrinsics=intr,
                      extrinsics=ext, camera_valid=np.ones(1, bool), points=pts, valid=np.ones(16, bool))
    variants = [
        Frame(stamp=0.5, joints=[], depth=depth.astype(np.float64), intrinsics=intr.tolist(), extrinsics=ext,
              camera_valid=None, points=pts.tolist(), valid=None),
        Frame(stamp=np.float64(0.5), joints=np.zeros((0,), np.float64), depth=jnp.asarray(depth), intrinsics=intr,
              extrinsics=ext.astype(np.float64), camera_valid=np.ones(1, np.int8), points=pts, valid=np.ones(16, np.int8)),
        Frame(stamp=jnp.float32(0.5), joints=jnp.zeros((0,)), depth=depth, intrinsics=intr, extrinsics=ext,
              camera_valid=[True], points=pts.astype(np.float64), valid=[1] * 16),
    ]
    return canonical, variants


def test_step_compiles_once_for_equivalent_inputs():
    tracker = Tracker(CFG)
    canonical, variants = _frames()
    s0 = tracker.init()
    _, ref = tracker.step(s0, canonical)
    assert tracker._step._cache_size() == 1
    for f in variants:
        _, out = tracker.step(s0, f)
        assert tracker._step._cache_size() == 1
        jax.tree_util.tree_map(np.testing.assert_array_equal, out, ref)
    for stamp in (1, [1.0], np.array([[1.0]])):  # Python int, (1,) and (1, 1) stamps
        tracker.step(s0, Frame(**{**canonical.__dict__, "stamp": stamp, "joints": np.zeros((1, 0))}))
        assert tracker._step._cache_size() == 1
    tracker.step(s0, canonical, params=tracker.params.replace(d_th1=0.1))  # a Python float leaf
    assert tracker._step._cache_size() == 1


def test_run_compiles_once_for_equivalent_stacks():
    tracker = Tracker(CFG)
    canonical, _ = _frames()
    stack = lambda fs: jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]), *fs)
    ref = tracker.run(tracker.init(), stack([canonical] * 3))[1]
    none_masks = Frame(**{**stack([canonical] * 3).__dict__, "camera_valid": None, "valid": None,
                          "stamp": [0.5, 0.5, 0.5]})
    out = tracker.run(tracker.init(), none_masks)[1]
    assert tracker._run._cache_size() == 1
    jax.tree_util.tree_map(np.testing.assert_array_equal, out, ref)
