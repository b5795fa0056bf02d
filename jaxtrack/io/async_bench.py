"""Self-filter posing per camera vs once per frame, measured: ``python -m jaxtrack.io.async_bench``.

Simulates the ``near_robot`` scenario's rig at 90 Hz with the arm driven fast (tip at about
2 m/s median), then builds 45 Hz frames where cameras 2 and 3 expose 11.1 ms (half a period)
after cameras 0 and 1. Three runs of the default tracker: all cameras synchronised, the
unsynchronised frames with the robot posed once at the frame stamp, and posed at each
camera's capture time (``Frame.camera_joints``). Prints JSON: points removed as the robot
(``on_robot``), clusters per frame (robot leftovers become extra clusters), confirmed track
ids. (Step time is ``jaxtrack bench``'s business, not this measurement's.)
"""

import json

import jax
import numpy as np
import yaml

from .. import Tracker, sim
from ..config import CONFIG_DIR
from ..robot import forward_kinematics, load_robot
from ..types import Frame


def _scenario(path):
    doc = yaml.safe_load((CONFIG_DIR / "scenarios" / "near_robot.yaml").read_text())

    doc.update(name="fast_arm", fps=90.0, duration=3.0)
    doc["trajectory"]["joints"] = {
        "joint1": {"center": 0.0, "amplitude": 0.9, "period": 1.5, "phase": 0.0},
        "joint2": {"center": 0.5, "amplitude": 0.3, "period": 1.3, "phase": 0.0},
        "joint3": {"center": -1.0, "amplitude": 0.5, "period": 1.1, "phase": 0.0},
        "joint4": {"center": 0.0, "amplitude": 0.5, "period": 1.0, "phase": 0.0},
        "joint5": {"center": 0.0, "amplitude": 0.5, "period": 1.0, "phase": 0.0}}
    doc["objects"][0]["motion"].update(t_closest=1.5, start=0.2, stop=2.8)
    path.write_text(yaml.safe_dump(doc))


def _frames(rec, even, src, per_camera):
    c, t = rec.depth.shape[1], len(even)
    return Frame(stamp=rec.stamps[even], joints=rec.joints[even].astype(np.float32),
                 depth=rec.depth[src, np.arange(c)[None, :]],
                 intrinsics=np.broadcast_to(rec.intrinsics, (t,) + rec.intrinsics.shape).astype(np.float32),
                 extrinsics=np.broadcast_to(rec.extrinsics, (t,) + rec.extrinsics.shape).astype(np.float32),
                 camera_valid=np.ones((t, c), bool),
                 camera_joints=rec.joints[src].astype(np.float32) if per_camera else None)


def main() -> None:
    import tempfile
    from pathlib import Path

    robot = load_robot("robolink_rl_dp5")
    with tempfile.TemporaryDirectory() as d:
        _scenario(Path(d) / "fast_arm.yaml")
        rec = sim.simulate(str(Path(d) / "fast_arm.yaml"), robot=robot, progress=False)
    n = len(rec) // 2 * 2
    even, odd = np.arange(0, n, 2), np.arange(1, n, 2)
    late = np.array([False, False, True, True])  # cameras 2 and 3 expose 11.1 ms after the tick
    tip = np.asarray(jax.jit(jax.vmap(lambda q: forward_kinematics(robot, q)))(rec.joints.astype(np.float32)))
    speed = np.linalg.norm(np.diff(tip[:, -1, :3, 3], axis=0), axis=1) * 90.0
    tr = Tracker.from_config("default", robot=robot)
    res = {"frames": len(even), "tip_speed_median_m_s": float(np.median(speed)), "tip_speed_max_m_s": float(speed.max())}
    sync = np.repeat(even[:, None], len(late), 1)
    unsync = np.where(late[None, :], odd[:, None], even[:, None])
    for name, src, per in (("synchronised", sync, False), ("async_posed_once", unsync, False),
                           ("async_posed_per_camera", unsync, True)):
        frames = _frames(rec, even, src, per)
        _, out = tr.run(tr.init(), frames)
        c = jax.device_get(out.counts)
        ids, st = np.asarray(out.tracks.id), np.asarray(out.tracks.status)
        res[name] = {"on_robot": int(np.sum(c.on_robot)), "clusters_per_frame": float(np.mean(c.clusters)),
                     "confirmed_track_ids": len(set(ids[(ids >= 0) & (st == 2)].tolist()))}
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
