"""Ctrl-C at any moment stops a run with exit code 130 and complete, matching outputs.

* In process: an interrupt that arrives where Python drops exceptions (prints them as
  "Exception ignored in ...") -- a garbage-collector callback (JAX registers one), a weakref
  callback run by a collection, a finaliser -- is delivered after it, within 2 s, and
  nothing reaches ``sys.unraisablehook``; an interrupt inside ``deferred_interrupts`` waits
  for the end of the block.
* Subprocess: ``python -m jaxtrack.cli track --format both`` receives SIGINT while
  importing, while JAX starts, once its outputs are open (compiling) and in the middle of
  the frame loop. Oracle: exit code 130, no traceback or "Exception ignored" on stderr, the
  input's SHA-256 unchanged, no temporary file left, and the outputs either all absent or all
  complete: the ROS 2 MCAP reads back with as many ``/jaxtrack/markers`` as (CDR)
  ``/jaxtrack/tracks`` messages, the JSON MCAP with as many ``/jaxtrack/scene`` as
  ``/jaxtrack/tracks``, both hold the same tracks frame by frame, and the CSV holds, frame
  by frame, exactly those tracks.
"""

import csv
import gc
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import weakref
from pathlib import Path

import pytest

from jaxtrack.interrupts import deferred_interrupts, sigint_handler

REPO = Path(__file__).resolve().parents[1]


def _interrupt_once(fired: list) -> None:
    """Send SIGINT (the first time) and run bytecodes, during which Python runs the handler."""
    if not fired:
        fired.append(1)
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10000):
            pass


class _Finalised:
    def __init__(self, fired):
        self.fired = fired

    def __del__(self):
        _interrupt_once(self.fired)


class _Node:
    pass


def _drop_interrupt_in(where: str, fired: list) -> None:
    """Run code whose exceptions Python drops ("Exception ignored in ...") and send SIGINT
    from inside it: a gc callback, a weakref callback run by a collection, a finaliser run
    when the last reference goes (no collection)."""
    if where == "gc_callback":
        def callback(phase, info):
            if phase == "start":
                _interrupt_once(fired)

        gc.callbacks.append(callback)
        try:
            gc.collect()
        finally:
            gc.callbacks.remove(callback)
    elif where == "weakref_callback_in_a_collection":
        node = _Node()
        node.cycle = node  # only the collector frees it
        ref = weakref.ref(node, lambda r: _interrupt_once(fired))
        del node
        gc.collect()
        assert ref() is None
    else:
        _Finalised(fired)  # freed at once


@pytest.mark.parametrize("where", ["gc_callback", "weakref_callback_in_a_collection", "finaliser"])
def test_interrupt_where_python_drops_exceptions_is_delivered_after_it(where):
    fired, dropped = [], []
    previous = sys.unraisablehook
    sys.unraisablehook = dropped.append  # what Python would print as "Exception ignored in ..."
    try:
        with sigint_handler():
            t0 = time.monotonic()
            with pytest.raises(KeyboardInterrupt):
                _drop_interrupt_in(where, fired)
                while time.monotonic() - t0 < 5:
                    time.sleep(0.001)
            assert fired and time.monotonic() - t0 < 2
    finally:
        sys.unraisablehook = previous
    assert dropped == []


def test_deferred_interrupts_wait_for_the_end_of_the_block():
    """The interrupt is held to the end of the block, then raised, and the handler that was
    there before comes back (Python's default; SIG_IGN when the shell started the run in the
    background, as POSIX shells do without job control)."""
    done = []
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt), deferred_interrupts():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        done.append("first write")
        with deferred_interrupts():  # nested: still held
            time.sleep(0.01)
        done.append("second write")
    assert done == ["first write", "second write"]
    assert signal.getsignal(signal.SIGINT) is before


def _sha(p) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def _wait_for(cond, proc, timeout=240.0):
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        time.sleep(0.01)
    return True


def _loaded(pid: int, name: str) -> bool:
    """Whether process ``pid`` has mapped a file whose path contains ``name``."""
    try:
        return name in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    from conftest import box_recording
    from jaxtrack import io as jio
    from test_outputs import TINY_CONFIG

    d = tmp_path_factory.mktemp("sigint")
    jio.write_recording(d / "v.mcap", box_recording(t=1500, speed=0.3, wrap=60), depth_encoding="32FC1")
    (d / "tiny.yaml").write_text(TINY_CONFIG)
    return d


def _tracks_per_frame(path, companion: str) -> list:
    """The track ids of each ``/jaxtrack/tracks`` message of an output MCAP (CDR
    ``TrackArray`` or JSON, by the channel's encoding), after checking that the file holds
    as many ``companion`` messages (markers / scene) as tracks messages."""
    from mcap.reader import make_reader

    from ros_decoders import decode_mcap_ros2

    with open(path, "rb") as f:
        msgs = list(make_reader(f).iter_messages())
    frames = []
    for s, c, m in msgs:
        if c.topic != "/jaxtrack/tracks":
            continue
        if c.message_encoding == "cdr":
            frames.append([t.id for t in decode_mcap_ros2(s.name, s.data.decode(), m.data).tracks])
        else:
            frames.append([t["id"] for t in json.loads(m.data)["tracks"]])
    assert sum(c.topic == companion for _, c, _ in msgs) == len(frames), (path, companion)
    return frames


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["import", "startup", "outputs_open", "frames"])
def test_sigint_at_any_moment_exits_130_with_matching_outputs(long_recording, tmp_path, moment):
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc to see when the child process imports JAX")
    src = long_recording / "v.mcap"
    digest = _sha(src)
    out, out_json, table = tmp_path / "o.mcap", tmp_path / "o.json.mcap", tmp_path / "o.csv"
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu")
    env.pop("JAXTRACK_DEBUG", None)
    proc = subprocess.Popen([sys.executable, "-m", "jaxtrack.cli", "track", str(src), "--no-robot",
                             "--config", str(long_recording / "tiny.yaml"), "--out", str(out), "--format", "both",
                             "--csv", str(table)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    csv_tmp = tmp_path / "o.csv.tmp"
    if moment in ("import", "startup"):  # JAX's native library is being loaded: mid-import
        assert _wait_for(lambda: _loaded(proc.pid, "jaxlib"), proc), proc.communicate()
        time.sleep(0.0 if moment == "import" else 1.0)
    elif moment == "outputs_open":
        assert _wait_for(csv_tmp.exists, proc), proc.communicate()
    else:
        assert _wait_for(lambda: csv_tmp.exists() and csv_tmp.stat().st_size > 4000, proc), proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, (proc.returncode, stderr[-2000:])
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr[-2000:]
    assert _sha(src) == digest
    assert not list(tmp_path.glob("*.tmp"))
    assert out.exists() == out_json.exists() == table.exists()
    if not out.exists():
        assert moment in ("import", "startup"), stderr[-2000:]
        return
    tracks = _tracks_per_frame(out, "/jaxtrack/markers")
    assert _tracks_per_frame(out_json, "/jaxtrack/scene") == tracks
    with open(table) as fh:
        rows = list(csv.DictReader(fh))
    by_frame = {}
    for r in rows:
        by_frame.setdefault(int(r["frame"]), []).append(int(r["id"]))
    assert set(by_frame) <= set(range(len(tracks)))
    for k, ids in enumerate(tracks):
        assert by_frame.get(k, []) == ids
    if moment == "frames":
        assert len(tracks) > 0 and rows
