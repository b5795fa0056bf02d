"""Wall-time statistics of compiled calls (host side), shared by ``jaxtrack bench`` and
``python -m jaxtrack.robot._bench``, and the process's peak memory that ``jaxtrack bench``,
``jaxtrack demo``, the soak and the MCAP read bench report (:func:`peak_rss_mb`).

Rules: compilation is timed apart from running (``lower().compile()``); every timed call
ends in ``jax.block_until_ready`` so the time is the call's latency, not its dispatch; the
figures are the median and the 99th percentile over many calls (a mean hides the tail a
real-time loop cares about); a few warm-up calls run first and are not counted.
"""

from __future__ import annotations

import re
import resource
import sys
import time
from typing import Callable, Sequence

import jax
import numpy as np

__all__ = ["minor_faults", "peak_rss_mb", "program_size", "stats_ms", "time_calls", "time_compiled"]


def peak_rss_mb() -> float:
    """This process's peak resident set size so far, in MiB (2^20 bytes): ``getrusage``'s
    ``ru_maxrss``, which Linux gives in kilobytes and macOS in bytes."""
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 2**20 if sys.platform == "darwin" else r / 1024.0


def stats_ms(samples_s) -> dict:
    """Seconds per call -> ``median_ms``, ``p99_ms``, ``mean_ms``, ``min_ms``, ``max_ms`` and ``n``
    (``max_ms``: the worst call, what a real-time loop must hold under its frame period)."""
    a = np.asarray(samples_s, np.float64) * 1e3
    return {
        "median_ms": float(np.median(a)),
        "p99_ms": float(np.percentile(a, 99)),
        "mean_ms": float(a.mean()),
        "min_ms": float(a.min()),
        "max_ms": float(a.max()),
        "n": int(a.size),
    }


def minor_faults() -> int:
    """This process's minor page faults so far (``getrusage``'s ``ru_minflt``, all threads):
    a page the kernel had to map and zero on first touch."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)


def time_calls(fn: Callable, args_list: Sequence, warmup: int = 3) -> dict:
    """:func:`stats_ms` of ``fn(*args)`` over ``args_list`` (each call blocked until ready),
    after ``warmup`` untimed calls on the first arguments, and ``page_faults_per_call``: the
    process's minor page faults over the timed calls / their number (memory the allocator
    took from the kernel again for each call: :mod:`jaxtrack.allocator`)."""
    for args in args_list[:warmup]:
        jax.block_until_ready(fn(*args))
    ts = []
    f0 = minor_faults()
    for args in args_list:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return dict(stats_ms(ts), page_faults_per_call=(minor_faults() - f0) / max(len(ts), 1))


def time_compiled(fn: Callable, args: tuple, repeats: int, warmup: int = 1) -> dict:
    """``jax.jit(fn)`` compiled for ``args`` (``compile_s`` reported apart), then
    :func:`time_calls` over ``repeats`` calls with the same arguments."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    return dict(time_calls(compiled, [args] * max(1, int(repeats)), warmup=warmup), compile_s=compile_s)


#: entry-computation instructions that only route buffers (no kernel runs for them)
_ROUTING = frozenset({"parameter", "get-tuple-element", "tuple", "bitcast", "constant"})


def program_size(compiled) -> dict | None:
    """The size of a compiled program, from its optimised HLO: ``instructions`` (every HLO
    instruction, fused bodies included: what compile time grows with) and ``kernels`` (the
    top-level operations that run one after another, fusions, library calls, loops and
    conditionals: on a CPU each costs a fixed dispatch of about a microsecond whatever its
    size, which dominates a small stage such as the tracker's). Unlike a time, both are the
    same on every run of the same code, so a change in them is a change of the program, not
    of the machine. None where the backend gives no HLO text."""
    try:
        text = compiled.as_text()
    except Exception:  # backend-dependent
        return None
    if not text:
        return None
    n = sum(1 for line in text.splitlines() if re.match(r"\s+(ROOT )?%?[\w.\-]+ = ", line))
    start = text.find("\nENTRY")
    entry = text[start:text.find("\n}", start)] if start >= 0 else ""
    ops = [_opcode(m.group(1)) for m in re.finditer(r"^\s+(?:ROOT )?%?[\w.\-]+ = (.*)$", entry, re.M)]
    return {"instructions": n, "kernels": sum(1 for op in ops if op and op not in _ROUTING)}


def _opcode(rhs: str) -> str | None:
    """The opcode of an HLO instruction's right-hand side ``SHAPE opcode(...)``, where the
    shape may be a (nested) tuple with spaces inside (a loop's or a conditional's)."""
    rest = rhs
    if rhs.startswith("("):
        depth = 0
        for i, ch in enumerate(rhs):
            depth += {"(": 1, ")": -1}.get(ch, 0)
            if depth == 0:
                rest = rhs[i + 1:]
                break
    else:
        rest = rhs.split(" ", 1)[1] if " " in rhs else ""
    m = re.match(r"\s*([\w\-]+)\(", rest)
    return m.group(1) if m else None
