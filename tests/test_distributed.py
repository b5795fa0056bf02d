"""Scale-out of jaxtrack.tune on JAX's own runtime, on CPU: the settings axis sharded over 4
host devices equals the unsharded sweep; two processes (jax.distributed over localhost,
gloo collectives) produce the same table as one process's unsharded sweep. Each case runs in fresh
subprocesses (device count and jax.distributed must be set before JAX starts)."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
#: seconds a worker subprocess may take (compilation dominates: ~10-20 s each here).
WORKER_TIMEOUT = 300
#: float fields (velocity sums, distances) may differ in the last bits between batch sizes.
FLOAT_RTOL = 1e-5

WORKER = r'''
import json, sys
from jaxtrack import tune
distributed = tune.init_distributed()  # from JAXTRACK_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID
import jax
import numpy as np
from jaxtrack.sim.toy import toy_config, toy_recording
from jaxtrack.types import Params

space = tune.parse_space({"mode": "grid", "params": {"d_th1": [0.03, 0.075, 0.15, 0.3, 0.5],
                                                     "r_diag": [1.0e-4, 1.0]}}, Params())   # 10 settings
recs = [toy_recording(60, seed=0, name="a"), toy_recording(45, seed=1, name="b")]
out = {}
for mode in sys.argv[2].split(","):
    devices = None if mode == "all" else jax.devices()[:1]
    res = tune.sweep(recs, space, config=toy_config(), options=tune.SweepOptions(devices=devices), holdout=["b"])
    c = res.counts
    out[mode] = dict(devices=res.memory["devices"], processes=jax.process_count(), chunk=res.memory["chunk"],
                     process_index=jax.process_index(), distributed=distributed,
                     ints={f: np.asarray(getattr(c, f)).tolist() for f in
                           ("num_objects", "num_predictions", "num_matches", "num_switches", "num_false_positives",
                            "num_misses", "cooc", "vel_count", "matched_slot")},
                     floats={f: np.asarray(getattr(c, f)).tolist() for f in ("dist_sum", "vel_sq_sum")},
                     order=res.order.tolist(), table=json.loads(res.table.to_json(orient="records")))
with open(sys.argv[1], "w") as fh:
    json.dump(out, fh)
'''


def _env(**extra):
    """The workers' environment: this run's XLA flags (tests/conftest.py's faster compile) less
    any host device count, which each case sets itself (``extra``'s XLA_FLAGS is appended)."""
    env = dict(os.environ)
    flags = [f for f in env.pop("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f]
    flags += extra.pop("XLA_FLAGS", "").split()
    if flags:
        env["XLA_FLAGS"] = " ".join(flags)
    for k in ("JAXTRACK_COORDINATOR", "JAXTRACK_NUM_PROCESSES", "JAXTRACK_PROCESS_ID", "JAXTRACK_DISTRIBUTED"):
        env.pop(k, None)
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def _start(tmp_path, name, modes, **env):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    out = tmp_path / f"{name}.json"
    p = subprocess.Popen([sys.executable, str(script), str(out), modes], cwd=str(tmp_path), env=_env(**env),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return p, out


def _finish(p, out):
    try:
        log, _ = p.communicate(timeout=WORKER_TIMEOUT)
    except subprocess.TimeoutExpired:
        p.kill()
        log, _ = p.communicate()
        pytest.fail(f"worker timed out after {WORKER_TIMEOUT} s:\n{log[-3000:]}")
    assert p.returncode == 0, log[-3000:]
    return json.loads(out.read_text())


def _same(a, b):
    for f, v in a["ints"].items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(b["ints"][f]), err_msg=f)
    for f, v in a["floats"].items():
        np.testing.assert_allclose(np.asarray(v), np.asarray(b["floats"][f]), rtol=FLOAT_RTOL, atol=1e-6, err_msg=f)
    assert a["order"] == b["order"]
    for ra, rb in zip(a["table"], b["table"]):
        assert ra.keys() == rb.keys()
        for k in ra:
            if isinstance(ra[k], float) and isinstance(rb[k], float):
                assert ra[k] == pytest.approx(rb[k], rel=FLOAT_RTOL, abs=1e-9), k
            else:
                assert ra[k] == rb[k], k


@pytest.fixture(scope="module")
def four(tmp_path_factory):
    """One process with 4 host devices: the sweep sharded over all of them ("all") and on
    one device ("one", the unsharded sweep that the two-process run is compared with too)."""
    p, out = _start(tmp_path_factory.mktemp("four"), "four", "all,one",
                    XLA_FLAGS="--xla_force_host_platform_device_count=4")
    return _finish(p, out)


def test_sharded_over_four_devices_equals_unsharded(four):
    res = four
    assert res["all"]["devices"] == 4 and res["one"]["devices"] == 1
    assert res["all"]["chunk"] % 4 == 0  # 10 settings padded to a multiple of the device count
    _same(res["all"], res["one"])


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path, four):
    """Two processes over localhost give the table of one process's unsharded sweep (the
    four-device process's single-device run: test_sharded_over_four_devices_equals_unsharded
    holds it equal to the sharded one)."""
    port = _free_port()
    coord = dict(JAXTRACK_COORDINATOR=f"127.0.0.1:{port}", JAXTRACK_NUM_PROCESSES="2")
    procs = [_start(tmp_path, f"proc{i}", "all", JAXTRACK_PROCESS_ID=str(i), **coord) for i in range(2)]
    try:
        results = [_finish(p, o) for p, o in procs]
    finally:
        for p, _ in procs:
            if p.poll() is None:
                p.kill()
    single = four["one"]
    for i, r in enumerate(results):
        assert r["all"]["processes"] == 2 and r["all"]["devices"] == 2 and r["all"]["process_index"] == i
        assert r["all"]["distributed"] is True
        _same(r["all"], single)
    assert single["processes"] == 1 and single["devices"] == 1 and single["distributed"] is False
