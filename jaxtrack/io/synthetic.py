"""Synthetic multi-camera MCAP recordings for I/O tests and throughput / memory measurement.

``write_synthetic`` streams a recording of any length to disk in constant memory: C depth
cameras (a tilted floor plane and a sphere orbiting through the view, plus sensor noise
and 3 % dropped pixels), joint states at the camera rate, static TF. Not a simulator
(that is ``jaxtrack.sim``): the content only has to look like depth data to the codecs.

``python -m jaxtrack.io.synthetic bench [--db3]`` prints reading throughput (frames/s) and the
peak memory of reading a 1-min against a 10-min recording (each in a fresh subprocess),
with ``--db3`` also of the same content as a rosbag2 sqlite3 bag.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass

import numpy as np

from ..cameras import look_at
from ..timing import peak_rss_mb
from .writer import CameraCalibration, RecordingEncoding, RecordingWriter

__all__ = ["SyntheticRig", "write_synthetic", "measure_read", "main"]


def _scene(c, h, w, n_distinct, seed=0):
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    frames = np.empty((n_distinct, c, h, w), np.float32)
    for k in range(n_distinct):
        for i in range(c):
            floor = 1.8 + 0.004 * (v - h / 2) + 0.001 * i * (u - w / 2)
            cu = w / 2 + 0.35 * w * np.cos(2 * np.pi * k / n_distinct + i)
            cv = h / 2 + 0.35 * h * np.sin(2 * np.pi * k / n_distinct + i)
            r2 = (u - cu) ** 2 + (v - cv) ** 2
            sphere = 1.2 - np.sqrt(np.maximum((0.12 * w) ** 2 - r2, 0)) / w
            d = np.where(r2 < (0.12 * w) ** 2, sphere, floor) + rng.normal(0, 0.003, (h, w))
            d[rng.random((h, w)) < 0.03] = 0
            frames[k, i] = d
    return frames


@dataclass(frozen=True)
class SyntheticRig:
    """The sensors a synthetic recording shows.

    Attributes:
      cameras: depth cameras on a ring looking at the scene; height, width: their image
        size (pixels); rate: frames per second (cameras and joint states); joints: joint
        count of the arm's state messages; jitter_s: camera stamps jitter by up to this (s).
    """

    cameras: int = 4
    height: int = 171
    width: int = 224
    rate: float = 45.0
    joints: int = 5
    jitter_s: float = 0.002


def _rig_calibration(rig: SyntheticRig):
    """Intrinsics (C,4) and camera-to-base extrinsics (C,4,4) of the ring of cameras."""
    fx = rig.width / (2 * np.tan(np.radians(31)))
    intr = np.tile([fx, fx, (rig.width - 1) / 2, (rig.height - 1) / 2], (rig.cameras, 1))
    ext = np.stack([look_at([0.3 * np.cos(a), 0.3 * np.sin(a), 0.05], [0, 0, 1.5])
                    for a in np.linspace(0, 2 * np.pi, rig.cameras, endpoint=False)])
    return intr, ext


def write_synthetic(path, seconds: float = 10.0, *, rig: SyntheticRig = SyntheticRig(), compression: str = "zstd",
                    n_distinct: int = 45, seed: int = 0) -> dict:
    """Write a synthetic recording of ``seconds`` (constant memory; the image content cycles
    through ``n_distinct`` frames). ``rig`` (:class:`SyntheticRig`): the camera count,
    image size, rate, joint count and camera stamp jitter. Returns the RecordingWriter
    summary."""
    rng = np.random.default_rng(seed)
    frames = _scene(rig.cameras, rig.height, rig.width, n_distinct, seed)
    intr, ext = _rig_calibration(rig)
    names = [f"joint{i + 1}" for i in range(rig.joints)]
    n = int(round(seconds * rig.rate))
    with RecordingWriter(path, CameraCalibration(intr, ext), joint_names=names, start_ns=1_700_000_000_000_000_000,
                         encoding=RecordingEncoding(compression=compression)) as w:
        for t in range(n):
            s = t / rig.rate
            q = np.sin(s + np.arange(rig.joints))
            cam = s + rng.uniform(0, rig.jitter_s, rig.cameras) if rig.jitter_s else None
            w.write_frame(s, q, depth=frames[t % n_distinct], camera_stamps=cam)
    return w.close() | {"seconds": seconds}


def measure_read(path, **kw) -> dict:
    """Read all frames of ``path`` with ``iter_frames``: wall frames/s, CPU ms per frame (all
threads; and the main thread alone, which bounds frames/s when the decompression thread
has a core of its own) and this process's peak RSS."""
    from .assemble import iter_frames

    t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    n = 0
    for _frame, _ in iter_frames(path, progress=False, **kw):
        n += 1
    dt = time.perf_counter() - t0
    cpu, main_cpu = time.process_time() - c0, time.thread_time() - m0
    return {"frames": n, "seconds": dt, "frames_per_s": n / dt,
            "cpu_ms_per_frame": 1e3 * cpu / max(n, 1), "main_thread_ms_per_frame": 1e3 * main_cpu / max(n, 1),
            "peak_rss_mb": peak_rss_mb()}


def _subprocess_measure(path) -> dict:  # a fresh process: peak RSS of the read alone
    code = ("import json,sys; from jaxtrack.io.synthetic import measure_read; "
            f"print(json.dumps(measure_read({str(path)!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jaxtrack.io.synthetic")
    ap.add_argument("what", choices=["bench"])
    ap.add_argument("--seconds", type=float, nargs="*", default=[60.0, 600.0])
    ap.add_argument("--dir", default=None)
    ap.add_argument("--db3", action="store_true", help="also read the same content as a sqlite3 (.db3) bag")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=a.dir) as d:
        for s in a.seconds:
            p = os.path.join(d, f"syn_{int(s)}s.mcap")
            t0 = time.perf_counter()
            info = write_synthetic(p, s)
            wt = time.perf_counter() - t0
            r = _subprocess_measure(p)
            print(json.dumps({"recording_s": s, "frames": r["frames"], "file_mb": round(info["bytes"] / 1e6, 1),
                              "write_s": round(wt, 1), "read_frames_per_s": round(r["frames_per_s"]),
                              "cpu_ms_per_frame": round(r["cpu_ms_per_frame"], 3),
                              "main_thread_ms_per_frame": round(r["main_thread_ms_per_frame"], 3),
                              "read_peak_rss_mb": round(r["peak_rss_mb"], 1)}), flush=True)
            if a.db3:  # the same content as a rosbag2 sqlite3 bag
                from .db3 import mcap_to_db3

                bag = os.path.join(d, f"syn_{int(s)}s_db3")
                mcap_to_db3(p, bag)
                r = _subprocess_measure(bag)
                print(json.dumps({"recording_s": s, "storage": "sqlite3", "frames": r["frames"],
                                  "read_frames_per_s": round(r["frames_per_s"]),
                                  "read_peak_rss_mb": round(r["peak_rss_mb"], 1)}), flush=True)
                shutil.rmtree(bag)
            os.remove(p)


if __name__ == "__main__":
    main()
