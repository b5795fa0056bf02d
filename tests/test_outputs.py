"""No command destroys a user's file: outputs that are an input (or another output) are
refused before anything is written, whatever the spelling (same path, relative path,
symlink, hard link, a file inside a bag directory); every output is written atomically and
a failed write (read-only file system, full disk, a parent that is a file) leaves no
temporary file and every existing file byte-identical.

Oracle: the SHA-256 of every file under the test directory before and after the run
(inputs and pre-existing outputs must not change), the directory listing (no ``*.tmp``
left), and the CLI contract (exit 2, one line on stderr, at most 200 characters).
"""

import errno
import hashlib
import os
import shutil

import pytest

from conftest import box_recording
from jaxtrack import io as jio
from jaxtrack.cli import main
from jaxtrack.errors import OutputConflictError
from jaxtrack.io.files import AtomicFile, check_outputs

TINY_CONFIG = """\
config:
  voxel_size: 0.05
  grid_origin: [-1.0, -1.0, -0.2]
  grid_shape: [40, 40, 16]
  max_voxels: 512
  max_clusters: 8
  max_tracks: 4
params:
  crop_min: [-1.0, -1.0, 0.0]
  min_cluster_points: 3
"""


def digests(root) -> dict:
    """relative path -> sha256 of every regular file under root (symlinks by target)."""
    out = {}
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = os.path.join(dirpath, f)
            if os.path.isfile(p):
                with open(p, "rb") as fh:
                    out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


def temp_files(root) -> list:
    return [os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs if f.endswith(".tmp")]


@pytest.fixture
def work(tmp_path):
    rec = box_recording(t=12)
    jio.write_recording(tmp_path / "v.mcap", rec, depth_encoding="32FC1")
    (tmp_path / "tiny.yaml").write_text(TINY_CONFIG)
    (tmp_path / "old.mcap").write_bytes(b"an earlier output the user keeps")
    return tmp_path


def _one_line_exit_2(argv, capsys, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and len(err[0]) <= 200, err
    assert needle in err[0], err[0]
    return err[0]


@pytest.mark.parametrize("flags, needle", [
    (["--out", "{d}/v.mcap"], "--out"),                       # the input itself (was: replaced, exit 0)
    (["--csv", "{d}/v.mcap"], "--csv"),                       # (was: truncated to a CSV header)
    (["--out", "{d}/o.mcap", "--csv", "{d}/o.mcap"], "--csv"),  # two outputs, one file (was: CSV lost)
    (["--out", "{d}/sub/../v.mcap"], "--out"),                # another spelling of the input
    (["--out", "{d}/link.mcap"], "through a link"),           # symlink to the input
    (["--csv", "{d}/hard.mcap"], "through a link"),           # hard link to the input
    (["--out", "{d}/tiny.yaml"], "--config"),                 # the config file
    (["--csv", "{d}/base.yaml"], "--config"),                 # a file of the config's base: chain
])
def test_track_refuses_outputs_that_are_inputs(work, capsys, flags, needle):
    d = str(work)
    (work / "sub").mkdir()
    os.symlink(work / "v.mcap", work / "link.mcap")
    os.link(work / "v.mcap", work / "hard.mcap")
    shutil.copy(work / "tiny.yaml", work / "base.yaml")
    (work / "tiny.yaml").write_text("base: base.yaml\n")
    before = digests(work)
    argv = ["track", f"{d}/v.mcap", "--config", f"{d}/tiny.yaml", "--no-robot"] + [f.format(d=d) for f in flags]
    _one_line_exit_2(argv, capsys, needle)
    assert digests(work) == before and not temp_files(work)
    assert not (work / "o.mcap").exists()


def test_track_refuses_a_file_inside_an_input_bag_directory(work, capsys):
    bag = work / "bag"
    bag.mkdir()
    shutil.copy(work / "v.mcap", bag / "bag_0.mcap")
    before = digests(work)
    _one_line_exit_2(["track", str(bag), "--no-robot", "--csv", str(bag / "bag_0.mcap")], capsys, "bag_0.mcap")
    assert digests(work) == before


def test_demo_and_tune_refuse_outputs_that_are_inputs(work, capsys):
    out = work / "out"
    out.mkdir()
    os.link(work / "tiny.yaml", out / "report.json")  # demo would write report.json over the config
    before = digests(work)
    _one_line_exit_2(["demo", "--config", str(work / "tiny.yaml"), "--out", str(out), "--no-recording"],
                     capsys, "through a link")
    assert digests(work) == before
    os.symlink(work / "v.mcap", out / "results.csv")  # tune would write results.csv over a recording
    before = digests(work)
    _one_line_exit_2(["tune", str(work / "v.mcap"), "--space", "tracking", "--out", str(out)], capsys, "results.csv")
    assert digests(work) == before


def test_check_outputs_allows_distinct_files(work):
    check_outputs({"INPUT": work / "v.mcap"}, {"--out": work / "new.mcap", "--csv": work / "new.csv"})
    with pytest.raises(OutputConflictError):
        check_outputs({"INPUT": work / "v.mcap"}, {"--out": [work / "a.csv", work / "a.csv"]})


def test_parent_is_a_file_is_one_line_and_leaves_nothing(work, capsys):
    (work / "afile").write_text("x")
    before = digests(work)
    line = _one_line_exit_2(["track", str(work / "v.mcap"), "--config", str(work / "tiny.yaml"), "--no-robot",
                             "--out", str(work / "afile" / "o.mcap")], capsys, "afile")
    assert "not a directory" in line
    assert digests(work) == before and not temp_files(work)


def test_read_only_file_system_is_one_line(work, capsys, monkeypatch):
    from jaxtrack.io import files

    def erofs(path):  # what os.open(O_CREAT) raises on a read-only mount
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path) + ".tmp")

    monkeypatch.setattr(files, "_create_exclusive", erofs)
    before = digests(work)
    line = _one_line_exit_2(["track", str(work / "v.mcap"), "--config", str(work / "tiny.yaml"), "--no-robot",
                             "--out", str(work / "old.mcap")], capsys, "read-only")
    assert "old.mcap" in line
    assert digests(work) == before and not temp_files(work)


class _FullDisk:
    """A file object whose writes fail with ENOSPC once ``budget`` bytes are written."""

    def __init__(self, f, budget):
        self._f, self._budget = f, budget

    def write(self, b):
        self._budget -= len(b)
        if self._budget < 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._f.write(b)

    def __getattr__(self, name):
        return getattr(self._f, name)


@pytest.mark.parametrize("target", ["out", "csv"])
def test_full_disk_removes_the_temp_file_and_keeps_the_old_output(work, monkeypatch, target):
    from jaxtrack.io import files
    from jaxtrack.io.replay import track_recording

    real = files.os.fdopen
    monkeypatch.setattr(files.os, "fdopen", lambda fd, mode, **kw: _FullDisk(real(fd, mode, **kw), 600))
    (work / "old.csv").write_text("an earlier table\n")
    before = digests(work)
    kw = {"out": work / "old.mcap"} if target == "out" else {"csv": work / "old.csv"}
    with pytest.raises(OSError) as e:
        track_recording(work / "v.mcap", str(work / "tiny.yaml"), progress=False, joint_topic=False, **kw)
    assert e.value.errno == errno.ENOSPC
    assert digests(work) == before and not temp_files(work)


def test_atomic_file_commits_only_complete_files(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), AtomicFile(p, "w") as fh:
        fh.write("new, half")
        raise RuntimeError("boom")
    assert p.read_text() == "old" and not temp_files(tmp_path)
    (tmp_path / "a.txt.tmp").write_text("an unrelated file named like our temp")
    with AtomicFile(p, "w") as fh:
        fh.write("new")
    assert p.read_text() == "new" and (tmp_path / "a.txt.tmp").read_text().startswith("an unrelated")
    # Ctrl-C in the middle of report.json: the old one stays
    with pytest.raises(KeyboardInterrupt), AtomicFile(p, "w") as fh:
        fh.write('{"half": ')
        raise KeyboardInterrupt
    assert p.read_text() == "new" and temp_files(tmp_path) == [str(tmp_path / "a.txt.tmp")]  # only the user's
    # a stream (tracks CSV) keeps the complete rows
    with pytest.raises(KeyboardInterrupt), AtomicFile(p, "w", partial_ok=True) as fh:
        fh.write("rows so far")
        raise KeyboardInterrupt
    assert p.read_text() == "rows so far"


def test_an_earlier_temp_file_is_left_alone_and_recoverable(work):
    """A PATH.tmp from an earlier killed run holds a user's salvageable data: a new writer
    uses PATH.1.tmp, and recover_mcap maps PATH.N.tmp back to PATH."""
    from jaxtrack.io.writer import TrackWriter

    shutil.copy(work / "v.mcap", work / "o.mcap.tmp")
    before = digests(work)
    with TrackWriter(work / "o.mcap") as tw:
        assert tw.out.tmp.name == "o.mcap.1.tmp"
    assert digests(work)["o.mcap.tmp"] == before["o.mcap.tmp"] and not (work / "o.mcap.1.tmp").exists()
    (work / "o.mcap").unlink()
    os.replace(work / "o.mcap.tmp", work / "o.mcap.1.tmp")
    info = jio.recover_mcap(work / "o.mcap.1.tmp")
    assert info["path"] == str(work / "o.mcap") and info["messages"] > 0
