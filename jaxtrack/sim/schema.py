"""Validation helpers for the simulator's YAML files: every error names the file and the key
path (``scenario.yaml: objects[2].motion.points: ...``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError

__all__ = ["ScenarioError", "Node"]


# --------------------------------------------------------------------------------------
# Validation helpers: every error names the key path
# --------------------------------------------------------------------------------------


class Node:
    def __init__(self, data: Any, path: str, where: str):
        self.data, self.path, self.where = data, path, where

    def err(self, msg: str, key: str | None = None):
        p = self.path if key is None else (f"{self.path}.{key}" if self.path else key)
        return ScenarioError(f"{self.where}{p}: {msg}")

    def mapping(self, allowed: tuple) -> dict:
        if self.data is None:
            return {}
        if not isinstance(self.data, dict):
            raise self.err(f"expected a mapping, got {self.data!r}")
        bad = sorted(set(self.data) - set(allowed))
        if bad:
            raise self.err(f"unknown key(s) {bad}; expected some of {list(allowed)}")
        return self.data

    def child(self, key, default=None) -> "Node":
        d = self.data if isinstance(self.data, dict) else {}
        p = f"{self.path}.{key}" if self.path else str(key)
        return Node(d.get(key, default), p, self.where)

    def item(self, i) -> "Node":
        return Node(self.data[i], f"{self.path}[{i}]", self.where)

    def _given(self, key, required: bool):
        """(True, value) when ``key`` holds a non-null value; (False, None) when it is absent
        and optional; raises naming the key when it is absent and required."""
        d = self.data if isinstance(self.data, dict) else {}
        if key not in d or d[key] is None:
            if required:
                raise self.err("required", key)
            return False, None
        return True, d[key]

    def number(self, key, default=None, lo=None, hi=None, positive=False, required=False):
        given, v = self._given(key, required)
        if not given:
            return default
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise self.err(f"expected a number, got {v!r}", key)
        if positive and v <= 0:
            raise self.err(f"must be > 0, got {v!r}", key)
        if lo is not None and v < lo:
            raise self.err(f"must be >= {lo}, got {v!r}", key)
        if hi is not None and v > hi:
            raise self.err(f"must be <= {hi}, got {v!r}", key)
        return float(v)

    def vector(self, key, n=3, default=None, required=False):
        given, v = self._given(key, required)
        if not given:
            return None if default is None else np.asarray(default, np.float64)
        try:
            a = np.asarray(v, np.float64)
        except (TypeError, ValueError):
            raise self.err(f"expected a list of {n} numbers, got {v!r}", key) from None
        if a.shape != (n,) or not np.all(np.isfinite(a)) or isinstance(v, (str, bool)):
            raise self.err(f"expected a list of {n} numbers, got {v!r}", key)
        return a

    def matrix(self, key, cols, required=True):
        d = self.data if isinstance(self.data, dict) else {}
        if key not in d:
            if required:
                raise self.err("required", key)
            return None
        try:
            a = np.asarray(d[key], np.float64)
        except (TypeError, ValueError):
            a = None
        want = "a list of numbers" if cols is None else f"a list of [{', '.join(['.'] * cols)}] rows"
        if a is None or a.dtype == object or (a.ndim != (1 if cols is None else 2)) or (cols and a.shape[1] != cols) \
                or not np.all(np.isfinite(a)):
            raise self.err(f"expected {want}, got {d[key]!r}", key)
        return a

    def string(self, key, default=None, required=False, choices=None):
        given, v = self._given(key, required)
        if not given:
            return default
        if not isinstance(v, str):
            raise self.err(f"expected a string, got {v!r}", key)
        if choices is not None and v not in choices:
            raise self.err(f"expected one of {list(choices)}, got {v!r}", key)
        return v
