"""The errors a user can cause with a file, a flag or an argument.

Every one derives from ``JaxtrackError``; the command line prints such an error as one line
(naming the file and the fix) and exits with code 2, and so it does for an ``OSError``
(a missing file, a read-only or full disk). Any other exception is a bug in jaxtrack: the
command line shows its traceback and exits with code 1.

The classes also derive from the built-in exception they refine (``ValueError`` for bad
content, ``MemoryError`` for a size over a limit), so ``except ValueError`` keeps working.
They are importable from here and from where they were first defined
(``jaxtrack.config.ConfigError``, ``jaxtrack.robot.urdf.URDFError``,
``jaxtrack.sim.scenarios.ScenarioError``, ``jaxtrack.io.errors.*``).

This module imports nothing heavy (no JAX), so the command line can use it before JAX loads.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "JaxtrackError",
    "JaxtrackIOError",
    "OutputConflictError",
    "ScenarioError",
    "SizeLimitError",
    "URDFError",
    "UsageError",
    "one_line",
]

#: the longest line the command line prints for an error
MAX_LINE = 200


class JaxtrackError(Exception):
    """Base of every user-facing jaxtrack error.

    ``message`` is one line that names the file (or flag, or key) and the fix. ``details``
    (optional) is longer text, such as a list of topics: it is part of ``str(error)`` for
    Python users, but the command line prints only ``message``.
    """

    def __init__(self, message: str = "", *, details: str | None = None):
        super().__init__(message)
        self.message = str(message)
        self.details = details

    def __str__(self) -> str:
        return self.message + (f"\n{self.details}" if self.details else "")


class ConfigError(JaxtrackError, ValueError):
    """A configuration file or dict is malformed; the message names the key."""


class URDFError(JaxtrackError, ValueError):
    """A URDF file is malformed or describes an unsupported robot."""


class ScenarioError(JaxtrackError, ValueError):
    """A simulator scenario file is malformed; the message names the key."""


class JaxtrackIOError(JaxtrackError, ValueError):
    """Base class of all ``jaxtrack.io`` errors (recordings, messages, outputs)."""


class OutputConflictError(JaxtrackError, ValueError):
    """An output path is an input, or two outputs are the same file: nothing was written."""


class SizeLimitError(JaxtrackError, MemoryError):
    """An input or a configuration would need more memory than the limit (checked before
    allocating); the message gives the estimate and the limit."""


class UsageError(JaxtrackError, ValueError):
    """A bad combination of arguments or inputs (not a file's content)."""


def one_line(exc: BaseException, limit: int = MAX_LINE) -> str:
    """The one-line form of an error: its ``message`` (or, for an ``OSError``, the file and
    what to do), whitespace folded. Longer than ``limit`` characters, long paths in it lose
    their middle directories (``/data/.../run3/c.yaml``), then the text its middle, so the
    file's name (at the start) and the fix (at the end) both stay."""
    text = exc.message if isinstance(exc, JaxtrackError) else str(exc)
    if isinstance(exc, OSError) and not isinstance(exc, JaxtrackError):
        text = _os_error_line(exc)
    text = " ".join(text.split()) or type(exc).__name__
    words = text.split(" ")
    for i in sorted(range(len(words)), key=lambda i: -len(words[i])):
        if len(" ".join(words)) <= limit:
            break
        parts = words[i].split("/")
        if len(parts) > 3:
            words[i] = "/".join(parts[:2] + ["..."] + parts[-1:])
    text = " ".join(words)
    if len(text) <= limit:
        return text
    head = (limit - 5) // 2
    return text[:head].rstrip() + " ... " + text[len(text) - (limit - 5 - head):].lstrip()


_OS_FIXES = {
    "EROFS": "the file system is read-only: write the output elsewhere",
    "ENOSPC": "no space left on the device: free space or write the output elsewhere",
    "EDQUOT": "disk quota exceeded: free space or write the output elsewhere",
    "EFBIG": "file too large for this file system or limit: write the output elsewhere",
    "EACCES": "permission denied: check the file's permissions or choose another path",
    "EPERM": "operation not permitted: check the file's permissions or choose another path",
    "ENOENT": "no such file or directory: check the path",
    "ENOTDIR": "a parent of this path is a file, not a directory: choose another path",
    "EEXIST": "exists and is not a directory: choose another output path",
    "EISDIR": "is a directory: give a file path",
    "ENAMETOOLONG": "file name too long: choose a shorter path",
}


def _os_error_line(e: OSError) -> str:
    import errno as _errno

    name = _errno.errorcode.get(e.errno or 0, "")
    what = _OS_FIXES.get(name) or (e.strerror or str(e))
    where = e.filename if e.filename is not None else ""
    if e.filename2 is not None:
        where = f"{where} -> {e.filename2}"
    if not where:
        return str(e) if not e.strerror else what
    return f"{where}: {what}"
