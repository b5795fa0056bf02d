"""Output files that never destroy data: clobber checks and atomic writes.

``check_outputs`` runs before a command opens anything: it refuses (``OutputConflictError``,
one line, nothing written) when an output is the same file as an input or as another output.
"The same file" is decided on what the paths point at, not how they are spelled: existing
files by device and inode (``os.stat``, so symlinks and hard links are seen through), paths
that do not exist yet by their resolved absolute path. A directory input (a ROS 2 bag)
counts with every file in it.

``AtomicFile`` writes ``PATH`` through a temporary file in the same directory and renames it
onto ``PATH`` only when the file is complete, so ``PATH`` is either its old self or the new
complete file, never a truncated mix. The temporary file is created exclusively (never
overwriting anything: ``PATH.tmp``, or ``PATH.1.tmp``, ... when that exists) and removed on
every failure: an ``OSError`` while writing (read-only file system, disk full, a parent that
is a file), any exception or Ctrl-C (unless the writer keeps the part written, see
``partial_ok``), the interpreter exiting.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import weakref
from collections.abc import Iterable, Mapping
from pathlib import Path

from ..errors import JaxtrackIOError, OutputConflictError
from ..interrupts import deferred_interrupts

__all__ = ["AtomicFile", "atomic_output", "check_outputs", "file_keys", "save_figure", "write_text"]

PathLike = str | os.PathLike

_OPEN: weakref.WeakSet[AtomicFile] = weakref.WeakSet()


@atexit.register
def _discard_open_files():
    for f in list(_OPEN):
        with contextlib.suppress(Exception):
            f.abort()


def _create_exclusive(path: Path) -> tuple[int, Path]:
    """Create ``PATH.tmp`` (or ``PATH.N.tmp``) that did not exist; return (fd, path)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for i in range(1000):
        tmp = path.with_name(f"{path.name}.tmp" if i == 0 else f"{path.name}.{i}.tmp")
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise JaxtrackIOError(f"{path}: 1000 temporary files {path.name}.N.tmp already exist next to it; remove them")


class AtomicFile:
    """``PATH`` written through a temporary file (see the module docstring).

    Args:
      path: the output file.
      mode: ``"w"`` (text) or ``"wb"``; ``open_kw``: passed to ``open`` (``newline=""`` ...).
      partial_ok: on an exception other than ``OSError`` (e.g. Ctrl-C or a bad message in
        the middle of a recording), commit what was written instead of discarding it:
        for streams whose every frame is complete when written (tracks CSV, MCAP).

    Use as a context manager (``with AtomicFile(p, "w") as fh:``) or call ``commit()`` /
    ``abort()``.
    """

    def __init__(self, path: PathLike, mode: str = "wb", *, partial_ok: bool = False, **open_kw):
        self.path = Path(path)
        self.partial_ok = partial_ok
        self.done = False
        if self.path.is_dir():
            raise JaxtrackIOError(f"{self.path}: the output path is a directory; give a file path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = _create_exclusive(self.path)
        try:
            self.file = os.fdopen(fd, mode, **open_kw)
        except BaseException:
            os.close(fd)
            self._unlink()
            raise
        _OPEN.add(self)

    def _unlink(self):
        with contextlib.suppress(OSError):
            os.unlink(self.tmp)

    def commit(self):
        """Flush, fsync and rename the temporary file onto ``PATH`` (Ctrl-C held back
        meanwhile). On an error the temporary file is removed and ``PATH`` is untouched."""
        if self.done:
            return
        self.done = True
        _OPEN.discard(self)
        try:
            with deferred_interrupts():
                self.file.flush()
                with contextlib.suppress(OSError):
                    os.fsync(self.file.fileno())
                self.file.close()
                os.replace(self.tmp, self.path)
        except BaseException:
            with contextlib.suppress(Exception):
                self.file.close()
            self._unlink()
            raise

    def abort(self):
        """Close and remove the temporary file; ``PATH`` is untouched."""
        if self.done:
            return
        self.done = True
        _OPEN.discard(self)
        with contextlib.suppress(Exception):
            self.file.close()
        self._unlink()

    def finish(self, exc: BaseException | None):
        """End after a block that raised ``exc`` (None: it did not): commit or abort."""
        if exc is None or (self.partial_ok and not isinstance(exc, OSError)):
            self.commit()
        else:
            self.abort()

    def __enter__(self):
        return self.file

    def __exit__(self, exc_type, exc, tb):
        self.finish(exc)
        return False


def atomic_output(path: PathLike, mode: str = "w", **kw) -> AtomicFile:
    """``with atomic_output(path) as fh:`` -> the file object of an ``AtomicFile``."""
    return AtomicFile(path, mode, **kw)


def _members(path: Path) -> Iterable[Path]:
    for root, _dirs, files in os.walk(path):
        for f in files:
            yield Path(root) / f


def file_keys(path: PathLike) -> set:
    """What identifies the file at ``path``: its resolved absolute path, and (when it
    exists) its (device, inode)."""
    keys = {("path", os.path.realpath(os.path.abspath(os.fspath(path))))}
    with contextlib.suppress(OSError):
        st = os.stat(path)
        keys.add(("inode", st.st_dev, st.st_ino))
    return keys


def check_outputs(inputs: Mapping[str, object], outputs: Mapping[str, object]) -> None:
    """Refuse outputs that are an input or another output.

    Args:
      inputs: label (e.g. ``"INPUT"``, ``"--config"``) -> a path, a list of paths or None.
        A directory counts with every file below it.
      outputs: label (e.g. ``"--out"``) -> a path, a list of paths or None.

    Raises:
      OutputConflictError naming both paths and the flag to change.
    """

    def items(d):
        for label, v in d.items():
            if v is None:
                continue
            for p in (v if isinstance(v, (list, tuple, set)) else [v]):
                if p is not None:
                    yield label, Path(os.fspath(p))

    seen: dict = {}
    for label, p in items(inputs):
        paths = [p] + (list(_members(p)) if p.is_dir() else [])
        for q in paths:
            for k in file_keys(q):
                seen.setdefault(k, ("input", label, q))
    for label, p in items(outputs):
        for k in file_keys(p):
            hit = seen.get(k)
            if hit is None:
                continue
            kind, other_label, other = hit
            how = "" if os.path.abspath(other) == os.path.abspath(p) else " (through a link)"
            what = f"the input {other.name} ({other_label})" if kind == "input" else f"the {other_label} output"
            raise OutputConflictError(f"{label} {p}: same file as {what}{how}; nothing written, "
                                      f"choose another {label} path")
        for k in file_keys(p):
            seen.setdefault(k, ("output", label, p))


def write_text(path: PathLike, text: str) -> str:
    """Write ``text`` to ``path`` atomically; return the path as a string."""
    with AtomicFile(path, "w") as fh:
        fh.write(text)
    return str(path)


def save_figure(fig, path: PathLike, **savefig_kw) -> str:
    """``fig.savefig`` to ``path`` atomically (the format from the suffix, default png)."""
    path = Path(path)
    with AtomicFile(path, "wb") as fh:
        fig.savefig(fh, format=path.suffix[1:].lower() or "png", **savefig_kw)
    return str(path)
