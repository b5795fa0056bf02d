"""The process's memory allocator for the real-time loop (Linux with glibc).

Why
---
XLA:CPU allocates a compiled program's buffers with ``malloc`` on every call and frees them
when the call ends. glibc serves a block above its mmap threshold (32 MiB at most), or one
that does not fit a thread arena's heap (64 MiB), with a fresh ``mmap``, and hands freed memory
at the top of a heap back to the kernel (trimming). Each step then faults its buffers in again,
page by page, each page zeroed by the kernel: on a point cloud of 300,000 points per frame the
fused step took 3,615 minor page faults per call, at 600,000 points 6,632 (``jaxtrack bench``'s
``scaling`` rows report them as ``page_faults_per_call``). That is time the step spends in the
kernel, growing with the cloud and varying from call to call.

What
----
:data:`TUNABLES`, glibc's own settings (``GLIBC_TUNABLES``):

- ``glibc.malloc.mmap_max=0``: no block is mapped on its own where a heap can hold it;
- ``glibc.malloc.trim_threshold`` of 16 GiB: the top of the main heap is never handed back;
- ``glibc.malloc.hugetlb=1``: transparent huge pages (2 MiB per fault instead of 4 KiB) for
  the main heap and for blocks still mapped on their own, where the kernel's THP mode is
  ``madvise`` (no effect elsewhere; glibc 2.35 and later).

Measured with them (``jaxtrack bench``'s scaling rows): 1 fault per step at 300,000 points
instead of 3,615, 413 at 600,000 instead of 6,632. They do not remove every fault: glibc still
maps a block larger than a thread arena's heap (64 MiB) on its own, and unmaps a thread
arena's extra heap once it is wholly free, whatever the trim threshold; which of these the
remaining faults at 600,000 points are was not traced. The price: the main heap keeps the
most memory it ever held until the process exits (a real-time loop wants that: no
allocation reaches the kernel once the loop runs). Every child process inherits the variable.

glibc reads ``GLIBC_TUNABLES`` only when a process starts, so:

- the ``jaxtrack`` command and ``python -m jaxtrack.ros`` restart themselves once with them
  (:func:`restart_with_tunables`), before they import anything else; ``JAXTRACK_MALLOC=system``
  keeps the allocator as it is;
- from Python, start the interpreter with them: ``GLIBC_TUNABLES=$(python -m
  jaxtrack.allocator) python my_loop.py`` (a ROS 2 launch file or a systemd unit sets the
  variable the same way); :func:`active` says whether the running process has them.

Settings the user has already made (in ``GLIBC_TUNABLES`` or glibc's older ``MALLOC_MMAP_MAX_``
and ``MALLOC_TRIM_THRESHOLD_``) are kept, and win over these. On
other systems (macOS, Windows, musl) nothing happens: the variable is glibc's.
"""

from __future__ import annotations

import os
import sys

__all__ = ["TUNABLES", "LEGACY", "RESTARTED", "active", "tunables_for", "restart_with_tunables", "describe", "summary"]

#: glibc's malloc settings for the real-time loop (see the module docstring)
TUNABLES: dict[str, str] = {
    "glibc.malloc.mmap_max": "0",
    "glibc.malloc.trim_threshold": str(16 * 2**30),
    "glibc.malloc.hugetlb": "1",
}

#: set to ``system`` to keep the allocator as the process started with it
ENV_SWITCH = "JAXTRACK_MALLOC"


def _parse(value: str) -> dict[str, str]:
    """``a=1:b=2`` -> {a: 1, b: 2} (an entry without ``=`` maps to "")."""
    out = {}
    for item in filter(None, value.split(":")):
        key, _, val = item.partition("=")
        out[key] = val
    return out


#: glibc's older environment variables for the same settings: one the user set counts as
#: their own choice of that key
LEGACY = {"glibc.malloc.mmap_max": "MALLOC_MMAP_MAX_", "glibc.malloc.trim_threshold": "MALLOC_TRIM_THRESHOLD_"}

#: set in the restarted process: it never restarts again, whatever glibc did to the variable
#: (a privileged binary may have keys erased from ``GLIBC_TUNABLES``)
RESTARTED = "JAXTRACK_MALLOC_RESTARTED"


def _users(env) -> dict[str, str]:
    """The user's own settings of ``env``: ``GLIBC_TUNABLES`` and the legacy variables."""
    have = _parse(env.get("GLIBC_TUNABLES", ""))
    have.update({k: env[v] for k, v in LEGACY.items() if k not in have and v in env})
    return have


def tunables_for(current: str | None, env=None) -> str:
    """``GLIBC_TUNABLES`` with the keys of :data:`TUNABLES` that the user has not set
    appended to ``current`` (kept as it is: the user's settings win, in ``current`` or in a
    legacy ``MALLOC_*_`` variable of ``env``)."""
    have = _users(dict(env if env is not None else {}, GLIBC_TUNABLES=current or ""))
    add = [f"{k}={v}" for k, v in TUNABLES.items() if k not in have]
    return ":".join(filter(None, [current or "", *add]))


def active(env=None) -> bool:
    """Whether ``env`` (default: this process's environment, as it started) sets every key
    of :data:`TUNABLES` (with any value: a user's own choice counts; no restart needed)."""
    return all(k in _users(os.environ if env is None else env) for k in TUNABLES)


def _glibc_version() -> str:
    """``glibc 2.36`` on Linux with glibc, else "" (``confstr`` reads no file)."""
    if not sys.platform.startswith("linux"):
        return ""
    try:
        v = os.confstr("CS_GNU_LIBC_VERSION") or ""
    except (AttributeError, ValueError, OSError):
        return ""
    return v if v.startswith("glibc") else ""


def _glibc() -> bool:
    return bool(_glibc_version())


def describe() -> dict:
    """What the running process has, for reports (``jaxtrack bench``): ``tunables_active``
    only when every key has this module's value (a user's other value, a glibc older than
    2.35, which lacks ``hugetlb``, or a preloaded allocator say otherwise)."""
    users = _users(os.environ)
    version = _glibc_version()
    try:
        new_enough = tuple(int(x) for x in version.split()[-1].split(".")[:2]) >= (2, 35)
    except (ValueError, IndexError):
        new_enough = False
    preload = os.environ.get("LD_PRELOAD", "")
    return {"glibc": version, "tunables_active": bool(new_enough and not preload
                                                      and all(users.get(k) == v for k, v in TUNABLES.items())),
            "glibc_tunables": os.environ.get("GLIBC_TUNABLES", ""), "ld_preload": preload,
            "switch": os.environ.get(ENV_SWITCH, "")}


def summary(described: dict) -> str | None:
    """One line for a report's table from :func:`describe`'s dict (None off glibc)."""
    if not described.get("glibc"):
        return None
    if described["tunables_active"]:
        return "allocator: glibc with jaxtrack's real-time settings (jaxtrack.allocator; the main heap keeps its peak)"
    return "allocator: glibc as started (not jaxtrack.allocator's settings: JAXTRACK_MALLOC=system, or called from Python)"


def restart_with_tunables() -> None:
    """Replace this process by itself started with :data:`TUNABLES` (same interpreter, same
    command line, same process id), unless it already has them, has been restarted once
    (``JAXTRACK_MALLOC_RESTARTED``), ``JAXTRACK_MALLOC=system`` is set, the interpreter is
    frozen or unknown, or the system is not Linux with glibc. Call it first thing, before any
    other import or output: nothing before it survives. Returns only when there is nothing
    to do or the restart failed (the process then runs on as it is)."""
    if (os.environ.get(ENV_SWITCH, "") == "system" or os.environ.get(RESTARTED) or not _glibc() or active()
            or getattr(sys, "frozen", False) or not sys.executable):
        return
    argv = getattr(sys, "orig_argv", None)
    if not argv or not argv[0]:
        return
    env = dict(os.environ, GLIBC_TUNABLES=tunables_for(os.environ.get("GLIBC_TUNABLES"), os.environ))
    env[RESTARTED] = "1"
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, argv, env)
    except (OSError, ValueError, TypeError):
        return


if __name__ == "__main__":  # pragma: no cover - prints the value for a shell
    print(tunables_for(os.environ.get("GLIBC_TUNABLES"), os.environ))
