"""JSON-safe values for reports and messages (host side).

JSON has no NaN or infinity: :func:`number` turns a non-finite float into ``None`` (JSON
``null``), and :func:`tree` converts a nested structure of dicts, lists, tuples, numpy
arrays and numpy scalars into plain Python values with that rule, so that
``json.dumps(tree(x), allow_nan=False)`` never fails on a NaN. Used by ``jaxtrack demo``'s
``report.json``, ``jaxtrack tune``'s ``results.json`` and the ``/jaxtrack/tracks`` messages.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["number", "tree"]


def number(v):
    """A float for JSON: ``None`` for None, NaN and +-inf, else ``float(v)``."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def tree(v):
    """Nested dicts / lists / tuples / numpy values -> plain JSON-safe Python values.

    Dict keys become strings, arrays nested lists, numpy integers ``int``, numpy booleans
    ``bool``, floats :func:`number` (non-finite -> ``None``); other values pass through."""
    if isinstance(v, dict):
        return {str(k): tree(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [tree(x) for x in v]
    if isinstance(v, np.ndarray):
        return tree(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.floating, float)):
        return number(v)
    if isinstance(v, np.integer):
        return int(v)
    return v
