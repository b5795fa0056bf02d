"""Unsynchronised rigs, measured: ``python -m jaxtrack.io.async_bench [rig [SCENARIO]]``.

``rig``: a simulated scene written as an MCAP where camera 1 is half a period out of phase,
camera 2 at half rate and camera 3 silent for a second, read with the master-clock policy,
tracked and scored against the same scene from four synchronised cameras (``rig()``).

Without arguments: self-filter posing per camera vs once per frame (``main()``).

Simulates the ``near_robot`` scenario's rig at 90 Hz with the arm driven fast (tip at about
2 m/s median), then builds 45 Hz frames where cameras 2 and 3 expose 11.1 ms (half a period)
after cameras 0 and 1. Three runs of the default tracker: all cameras synchronised, the
unsynchronised frames with the robot posed once at the frame stamp, and posed at each
camera's capture time (``Frame.camera_joints``). Prints JSON: points removed as the robot
(``on_robot``), clusters per frame (robot leftovers become extra clusters), confirmed track
ids. (Step time is ``jaxtrack bench``'s business, not this measurement's.)
"""

import dataclasses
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




def _write_rig(path, rec, deliver):
    """``rec`` (a 90 Hz simulation) as a recording where camera c publishes frame t only where
    ``deliver[t, c]``, each image stamped at its own capture time; joints at 90 Hz."""
    from .writer import CameraCalibration, RecordingWriter, _truth_frame

    cameras = CameraCalibration(rec.intrinsics, rec.extrinsics, rec.camera_frames)
    with RecordingWriter(path, cameras, joint_names=rec.joint_names, base_frame=rec.base_frame,
                         start_ns=rec.start_ns) as w:
        for t in range(len(rec)):
            w.write_frame(rec.stamps[t], rec.joints[t], depth=rec.depth[t], camera_valid=deliver[t],
                          truth=_truth_frame(rec.truth, t))


def rig(scenario: str = "crossing", seconds: float = 6.0) -> dict:
    """End to end through MCAP: a rig with camera 1 half a period out of phase, camera 2 at
    half rate, camera 3 silent for a second, against the same scene with all four cameras
    synchronised; read (master clock), tracked, scored with ``metrics.evaluate``."""
    import tempfile
    from pathlib import Path

    from .. import metrics
    from ..sim import load_scenario
    from .assemble import read_recording

    robot = load_robot("robolink_rl_dp5")
    with tempfile.TemporaryDirectory() as d:
        doc = yaml.safe_load(Path(load_scenario(scenario).source).read_text())
        doc.update(fps=90.0, duration=seconds)
        (Path(d) / "s.yaml").write_text(yaml.safe_dump(doc))
        rec = sim.simulate(str(Path(d) / "s.yaml"), robot=robot, progress=False)
        t = np.arange(len(rec))
        sync = np.repeat((t % 2 == 0)[:, None], 4, 1)
        unsync = np.stack([t % 2 == 0, t % 2 == 1, t % 4 == 0,
                           (t % 2 == 0) & ~((rec.stamps >= 2.0) & (rec.stamps < 3.0))], 1)
        res = {"scenario": scenario, "seconds": seconds}
        tr = Tracker.from_config("default", robot=robot)
        for name, deliver, kw in (("synchronised", sync, {}), ("unsynchronised", unsync, {}),
                                  ("unsynchronised_camera_joints", unsync, {"camera_joints": True})):
            p = Path(d) / f"{name}.mcap"
            if not p.exists():
                _write_rig(p, rec, deliver)
            r = read_recording(p, robot, **kw)
            frames = r.stacked()
            if kw:
                cj = np.stack([np.stack([np.interp(r.meta["camera_stamps"][:, c], rec.stamps, rec.joints[:, j])
                                         for j in range(rec.joints.shape[1])], -1) for c in range(4)], 1)
                frames = dataclasses.replace(frames, camera_joints=np.where(np.isnan(cj), r.joints[:, None], cj)
                                             .astype(np.float32))
            _, out = tr.run(tr.init(), frames)
            ev = metrics.evaluate(r.truth, jax.device_get(out.tracks), r.stamps)
            st = r.meta["read_stats"]
            res[name] = {"frames": len(r), "idf1": ev["idf1"], "mota": ev["mota"], "id_switches": ev["num_switches"],
                         "on_robot": int(np.sum(np.asarray(out.counts.on_robot))),
                         "cameras": [{k: s[k] for k in ("used", "reused", "masked")} for s in st["sources"]],
                         "silent": st["silent"]}
    return res


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["rig"]:
        print(json.dumps(rig(*sys.argv[2:3]), indent=1, default=float))
    else:
        main()
