"""``jaxtrack.allocator``: the glibc settings of the real-time loop, how the command line
restarts itself with them, and that they do what its docstring says (fresh memory faulted
in on every call without them, none with them), measured with ``jaxtrack.timing``."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from jaxtrack import allocator

REPO = Path(__file__).resolve().parents[1]
GLIBC = allocator._glibc()
needs_glibc = pytest.mark.skipif(not GLIBC, reason="GLIBC_TUNABLES is glibc's (Linux with glibc only)")

#: a block far above glibc's largest mmap threshold (32 MiB), written in full on every call
BLOCK = 96 * 2**20
PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096

FAULTS = """
import sys, numpy as np
from jaxtrack.timing import time_calls
try:  # numpy asks for huge pages itself on blocks of 4 MiB and more: not here (one fault per page)
    from numpy._core.multiarray import _set_madvise_hugepage
except ImportError:
    from numpy.core.multiarray import _set_madvise_hugepage
_set_madvise_hugepage(False)
r = time_calls(lambda: np.ones({n} // 8), [()] * 6, warmup=2)
print(r["page_faults_per_call"])
"""


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", allocator.ENV_SWITCH)}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(extra)
    return env


def _run(code, **env):
    return subprocess.run([sys.executable, "-c", code], env=_env(**env), capture_output=True, text=True, timeout=120,
                          check=True).stdout


def test_tunables_keep_the_users_own_settings_and_add_the_rest():
    assert allocator.tunables_for(None) == ":".join(f"{k}={v}" for k, v in allocator.TUNABLES.items())
    mine = "glibc.malloc.hugetlb=0:glibc.malloc.arena_max=2"
    merged = allocator.tunables_for(mine)
    assert merged.startswith(mine + ":")                       # theirs first, untouched
    parsed = allocator._parse(merged)
    assert parsed["glibc.malloc.hugetlb"] == "0"                # theirs wins
    assert parsed["glibc.malloc.mmap_max"] == "0" and parsed["glibc.malloc.arena_max"] == "2"
    assert merged.count("glibc.malloc.hugetlb") == 1
    assert allocator.active({"GLIBC_TUNABLES": merged})
    assert not allocator.active({"GLIBC_TUNABLES": mine}) and not allocator.active({})
    # glibc's older variables are the user's settings too
    legacy = {"MALLOC_MMAP_MAX_": "65536"}
    merged = allocator.tunables_for("", legacy)
    assert "glibc.malloc.mmap_max" not in merged and "glibc.malloc.trim_threshold=" in merged
    assert allocator.active(dict(legacy, GLIBC_TUNABLES=merged))


def test_describe_reports_the_settings_only_when_they_are_jaxtracks_own(monkeypatch):
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    monkeypatch.setenv("GLIBC_TUNABLES", allocator.tunables_for(None))
    d = allocator.describe()
    assert d["tunables_active"] == (GLIBC and allocator._glibc_version() >= "glibc 2.35")
    monkeypatch.setenv("GLIBC_TUNABLES", allocator.tunables_for("glibc.malloc.hugetlb=0"))
    assert allocator.active() and not allocator.describe()["tunables_active"]   # the user's 0 wins
    monkeypatch.setenv("GLIBC_TUNABLES", allocator.tunables_for(None))
    monkeypatch.setenv("LD_PRELOAD", "libjemalloc.so.2")
    assert not allocator.describe()["tunables_active"]


@needs_glibc
def test_restart_replaces_the_process_once_with_the_settings():
    """The code before the restart runs twice (the first process, then its replacement), the
    code after it once, in a process that has the settings; JAXTRACK_MALLOC=system skips it."""
    code = ("import os, sys; print('before', os.getpid(), flush=True)\n"
            "from jaxtrack.allocator import restart_with_tunables, active\n"
            "restart_with_tunables()\n"
            "print('after', os.getpid(), active(), os.environ.get('GLIBC_TUNABLES', '-'))\n")
    out = _run(code, GLIBC_TUNABLES="glibc.malloc.arena_max=4").split("\n")
    before = [line for line in out if line.startswith("before")]
    after = [line.split() for line in out if line.startswith("after")]
    assert len(before) == 2 and len(set(before)) == 1          # same process id: replaced, not forked
    assert len(after) == 1 and after[0][2] == "True" and after[0][3].startswith("glibc.malloc.arena_max=4:")
    skipped = _run(code, **{allocator.ENV_SWITCH: "system"}).split("\n")
    assert sum(line.startswith("before") for line in skipped) == 1 and "after" in skipped[1] and "False" in skipped[1]
    # a restarted process never restarts again, even when glibc erased a key (privileged binaries)
    once = _run(code, **{allocator.RESTARTED: "1"}).split("\n")
    assert sum(line.startswith("before") for line in once) == 1 and "False" in once[1]


@needs_glibc
def test_the_command_line_restarts_once_and_keeps_its_output_and_exit_codes():
    env = _env()
    run = [sys.executable, "-m", "jaxtrack.cli"]
    v = subprocess.run(run + ["--version"], env=env, capture_output=True, text=True, timeout=120)
    assert v.returncode == 0 and v.stdout.split() == ["0.1.0"]
    h = subprocess.run(run, env=env, capture_output=True, text=True, timeout=120)
    assert h.returncode == 2 and h.stdout.count("usage: jaxtrack") == 1


def test_the_command_line_is_the_restarting_entry():
    text = (REPO / "pyproject.toml").read_text()
    assert 'jaxtrack = "jaxtrack.cli:entry"' in text
    from jaxtrack import cli

    assert callable(cli.entry)


@needs_glibc
def test_without_the_settings_every_call_faults_its_block_in_and_with_them_none():
    """Oracle: the page count of the block. Without the settings glibc maps the 96 MiB block
    afresh on every call and the kernel faults in every page written; with them the block is
    reused from the heap."""
    pages = BLOCK / PAGE
    thp = Path("/sys/kernel/mm/transparent_hugepage/hpage_pmd_size")
    huge = int(thp.read_text()) if thp.exists() else 2 * 2**20
    plain = float(_run(FAULTS.format(n=BLOCK), **{allocator.ENV_SWITCH: "system"}))
    tuned = float(_run(FAULTS.format(n=BLOCK), GLIBC_TUNABLES=allocator.tunables_for(None)))
    # at most one fault per page; a kernel whose THP mode is "always" may map a huge page at a time
    assert 0.9 * BLOCK / huge <= plain <= 1.1 * pages, plain
    assert tuned <= 0.05 * plain, (plain, tuned)
