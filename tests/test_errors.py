"""One error hierarchy and the command line's contract: every user mistake is one line
(at most 200 characters, naming the file and the fix) and exit code 2; any other exception
is a bug and propagates (traceback, exit code 1). Config files are validated before anything
is allocated: ``base:`` cycles and types, non-finite numbers, grids and capacities over the
memory limit.

Oracle: the exit code, the number and length of stderr lines, and the words the line must
contain (the file's name, the key, the fix)."""

import errno
from pathlib import Path

import pytest

from jaxtrack import errors
from jaxtrack.cli import main

LINE_MAX = 200


def _line(argv, capsys, code=2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and len(err[0]) <= LINE_MAX, err
    return err[0]


def test_every_user_facing_error_derives_from_jaxtrack_error():
    from jaxtrack import config, io
    from jaxtrack.robot import urdf
    from jaxtrack.sim import scenarios

    classes = [config.ConfigError, urdf.URDFError, scenarios.ScenarioError, io.JaxtrackIOError, io.McapFormatError,
               io.TopicError, io.MessageDecodeError, io.JointMappingError, io.TransformError, config.ConfigSizeError,
               errors.OutputConflictError, errors.UsageError]
    for cls in classes:
        assert issubclass(cls, errors.JaxtrackError), cls
        assert issubclass(cls, ValueError), cls  # `except ValueError` keeps working
    assert config.ConfigError is errors.ConfigError and io.JaxtrackIOError is errors.JaxtrackIOError
    assert issubclass(errors.SizeLimitError, MemoryError)


def test_a_bug_is_not_dressed_up_as_a_user_error(monkeypatch, tmp_path):
    """ValueError / KeyError from inside jaxtrack used to print as "one line, exit 2"."""
    from jaxtrack.io import replay

    def bug(args):
        raise KeyError("internal table lookup")

    monkeypatch.setattr(replay, "main", bug)
    with pytest.raises(KeyError):
        main(["track", str(tmp_path / "x.mcap")])


@pytest.mark.parametrize("exc, needle", [
    (OSError(errno.ENOSPC, "No space left on device", "/data/out.mcap"), "/data/out.mcap: no space left"),
    (OSError(errno.EROFS, "Read-only file system", "/ro/out.mcap"), "read-only"),
    (errors.SizeLimitError("img.mcap: image 100000x100000 exceeds the pixel cap"), "pixel cap"),
])
def test_os_errors_and_size_limits_are_one_line_exit_2(monkeypatch, capsys, tmp_path, exc, needle):
    from jaxtrack.io import replay

    def fail(args):
        raise exc

    monkeypatch.setattr(replay, "main", fail)
    assert needle in _line(["track", str(tmp_path / "x.mcap")], capsys)


def test_long_messages_keep_the_file_and_the_fix():
    e = errors.ConfigError("/very/long/" + "x" * 300 + "/c.yaml: params.d_th1: must be >= 0; fix the value")
    assert errors.one_line(e) == "/very/.../c.yaml: params.d_th1: must be >= 0; fix the value"
    e = errors.ConfigError("c.yaml: " + "blah " * 100 + "; fix the value")
    line = errors.one_line(e)
    assert len(line) <= LINE_MAX and line.startswith("c.yaml: ") and line.endswith("fix the value")


def test_topic_errors_are_one_line_with_an_info_hint(tmp_path, capsys):
    """An MCAP without depth topics printed the whole topic table (11-12 lines)."""
    from jaxtrack.io.writer import TrackWriter

    p = tmp_path / "tracks_only.mcap"
    with TrackWriter(p):
        pass
    line = _line(["track", str(p), "--no-robot"], capsys)
    assert "tracks_only.mcap" in line and "jaxtrack info" in line


CONFIG_CASES = [
    ("a.yaml", {"a.yaml": "base: b.yaml\n", "b.yaml": "base: a.yaml\n"}, "loops (a.yaml -> b.yaml -> a.yaml)"),
    ("self.yaml", {"self.yaml": "base: self.yaml\n"}, "loops (self.yaml -> self.yaml)"),
    ("list.yaml", {"list.yaml": "base: [default]\n"}, "base: expected one file name"),
    ("nan.yaml", {"nan.yaml": "config:\n  grid_origin: [.nan, 0, 0]\n"}, "grid_origin[0]: must be a finite number"),
    ("inf.yaml", {"inf.yaml": "config:\n  voxel_size: .inf\n"}, "voxel_size: must be a finite number"),
    ("huge.yaml", {"huge.yaml": "config:\n  grid_shape: [4000, 4000, 4000]\n"}, "4000x4000x4000"),
    ("syntax.yaml", {"syntax.yaml": "params:\n  d_th1: [1\n  d_th2: 2\n"}, "syntax.yaml:3:"),
    ("binary.yaml", {"binary.yaml": b"\x7fELF\x02\x01\x01\x00\xff\xfe\x00\x00"}, "binary.yaml: not a YAML text file"),
]


@pytest.mark.parametrize("name, files, needle", CONFIG_CASES, ids=[c[0] for c in CONFIG_CASES])
def test_bad_config_files_are_one_line_exit_2(tmp_path, capsys, name, files, needle):
    for fname, text in files.items():
        (tmp_path / fname).write_bytes(text if isinstance(text, bytes) else text.encode())
    line = _line(["track", str(tmp_path / "x.mcap"), "--config", str(tmp_path / name)], capsys)
    assert needle in line, line


def test_binary_urdf_is_one_line(tmp_path, capsys):
    (tmp_path / "robot.urdf").write_bytes(b"\x7fELF\x02\x01\xff\xfe")
    line = _line(["track", str(tmp_path / "x.mcap"), "--urdf", str(tmp_path / "robot.urdf")], capsys)
    assert "robot.urdf: not a URDF text file" in line


def test_grid_over_the_memory_limit_names_estimate_and_limit(tmp_path, capsys, monkeypatch):
    """1200^3 cells passed validation and failed in XLA with RESOURCE_EXHAUSTED (6.9 GB)."""
    (tmp_path / "big.yaml").write_text("config:\n  grid_shape: [1200, 1200, 1200]\n")
    monkeypatch.setenv("JAXTRACK_MEMORY_LIMIT", "8GB")
    line = _line(["track", str(tmp_path / "x.mcap"), "--config", str(tmp_path / "big.yaml")], capsys)
    assert "6.92 GB" in line and "8 GB limit" in line and "voxel_size" in line
    from jaxtrack.config import ConfigSizeError, load_config

    with pytest.raises(ConfigSizeError):
        load_config(tmp_path / "big.yaml")
    monkeypatch.setenv("JAXTRACK_MEMORY_LIMIT", "64GB")
    assert load_config(tmp_path / "big.yaml").config.grid_shape == (1200, 1200, 1200)


def test_base_chain_still_merges(tmp_path):
    from jaxtrack.config import config_files, load_config

    (tmp_path / "a.yaml").write_text("base: b.yaml\nparams:\n  d_th1: 0.5\n")
    (tmp_path / "b.yaml").write_text("base: default\nparams:\n  d_th2: 0.25\n")
    s = load_config(tmp_path / "a.yaml")
    assert float(s.params.get("d_th1") if hasattr(s.params, "get") else s.params.d_th1) == 0.5
    assert float(s.params.get("d_th2") if hasattr(s.params, "get") else s.params.d_th2) == 0.25
    files = config_files(tmp_path / "a.yaml")
    assert [Path(f).name for f in files] == ["a.yaml", "b.yaml", "default.yaml"]

