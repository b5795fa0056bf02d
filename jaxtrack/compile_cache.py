"""JAX's persistent compilation cache for the command line.

Compiling the fused step takes seconds with the built-in robot and minutes with a robot
of real collision meshes (a bucketed step compiles the self-filter and the clustering once
per point bucket, :mod:`jaxtrack.compact`). Every ``jaxtrack`` command except ``bench``
(which times compilation) therefore keeps XLA's executables in JAX's own persistent cache,
so that the second run of the same configuration starts in seconds:

- the directory is ``$JAXTRACK_COMPILE_CACHE``, else ``$XDG_CACHE_HOME/jaxtrack/xla``, else
  ``~/.cache/jaxtrack/xla``;
- ``JAXTRACK_NO_COMPILE_CACHE=1`` (any value but empty or ``0``) turns it off; a directory that cannot be created or
  written turns it off silently (the run compiles as it would without it);
- only programs that took at least ``MIN_COMPILE_S`` to compile are kept.

The library itself never changes JAX's configuration: from Python, call :func:`enable`
(or set ``jax_compilation_cache_dir`` yourself).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

__all__ = ["MIN_COMPILE_S", "cache_dir", "enable"]

#: Programs that compile faster than this (s) are not written to the cache.
MIN_COMPILE_S = 1.0


def cache_dir() -> Path:
    """Where :func:`enable` keeps the cache (see the module docstring)."""
    if os.environ.get("JAXTRACK_COMPILE_CACHE"):
        return Path(os.environ["JAXTRACK_COMPILE_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxtrack" / "xla"


def enable(path: Optional[os.PathLike] = None) -> Optional[Path]:
    """Turn JAX's persistent compilation cache on at ``path`` (default :func:`cache_dir`).
    Returns the directory, or None when it is turned off (``JAXTRACK_NO_COMPILE_CACHE``) or
    the directory cannot be created or written."""
    if os.environ.get("JAXTRACK_NO_COMPILE_CACHE", "") not in ("", "0"):
        return None
    d = Path(path).expanduser() if path is not None else cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(d, os.W_OK | os.X_OK):
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    return d
