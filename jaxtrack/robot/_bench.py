"""Self-filter timing: ``python -m jaxtrack.robot._bench [--repeats 200]``.

153,216 points (4 x 224 x 171) against the built-in robot and (when ../shared is present)
the real RL-DP5 mesh model; medians of jitted, ``block_until_ready`` calls, compiled
separately (:func:`jaxtrack.timing.time_compiled`). A reference kernel (8 capsules, plain
elementwise: the simplest layout a self-filter can have) runs side by side as the
machine-load baseline: compare the other figures with it, not across machines or loads.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..timing import time_compiled
from . import DistanceOptions, forward_kinematics, load_robot, self_filter
from .geometry import capsule_sdf

N_POINTS = 4 * 224 * 171


def _median_ms(fn, args, repeats):
    return time_compiled(fn, args, repeats)["median_ms"]


def _scene(robot, q, seed=0):
    """A workspace cloud: 15% of the points within 10 cm of the arm, the rest on a room box."""
    rng = np.random.default_rng(seed)
    T = np.asarray(forward_kinematics(robot, q))
    n_near = int(0.15 * N_POINTS)
    near = T[rng.integers(1, 6, n_near), :3, 3] + rng.normal(size=(n_near, 3)) * 0.1
    far = rng.uniform([-2.0, -2.0, 0.0], [2.0, 2.0, 2.5], (N_POINTS - n_near, 3))
    return jnp.asarray(np.concatenate([near, far]), jnp.float32), jnp.asarray(T)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--real", default=str(Path(__file__).resolve().parents[3] / "shared" / "robots"
                                          / "igus_robolink_rl_dp_5" / "igus_robolink_rl_dp_5.urdf"))
    a = ap.parse_args(argv)
    q = jnp.asarray([0.4, 0.3, -1.2, 0.5, 0.1], jnp.float32)
    robots = [("built-in robolink_rl_dp5", load_robot("robolink_rl_dp5"))]
    if Path(a.real).is_file():
        robots.append(("real RL-DP5 meshes (4 exact polytopes + 2 SDF grids)", load_robot(a.real)))
    pts, T = _scene(robots[0][1], q)
    valid = jnp.ones(N_POINTS, bool)
    m = jnp.float32(0.02)

    A = jnp.asarray(np.random.default_rng(1).normal(size=(8, 3)) * 0.3, jnp.float32)

    def caps8(p, A):
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        d = capsule_sdf(x, y, z, A[0], A[0] + 0.2, 0.05)
        for k in range(1, 8):
            d = jnp.minimum(d, capsule_sdf(x, y, z, A[k], A[k] + 0.2, 0.05))
        return d

    print(f"{N_POINTS} points, median of {a.repeats} jitted calls, {jax.devices()[0].platform}")
    print(f"  baseline: 8 capsules, elementwise               {_median_ms(caps8, (pts, A), a.repeats):7.3f} ms")
    for label, robot in robots:
        f = lambda r, T, p, v, m: self_filter(r, T, p, v, m)  # noqa: E731
        ms = _median_ms(f, (robot, T, pts, valid, m), a.repeats)
        print(f"  self_filter, {label:40s} {ms:7.3f} ms  ({N_POINTS / ms / 1e3:.0f} M points/s)")
        if robot.geometry.needs_culling:
            g = lambda r, T, p, v, m: self_filter(r, T, p, v, m, options=DistanceOptions(strategy="dense"))  # noqa: E731
            print(f"    same without culling (strategy='dense')              "
                  f"{_median_ms(g, (robot, T, pts, valid, m), max(a.repeats // 10, 5)):7.3f} ms")


if __name__ == "__main__":
    main()
