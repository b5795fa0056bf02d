"""A small TF buffer: static and time-stamped transforms, chained between any two frames.

Edges are parent-from-child transforms (``tf2_msgs/msg/TFMessage`` semantics). Static edges
(from ``/tf_static`` or user-given) never expire; dynamic edges keep the last ``window_s``
seconds and are interpolated at the lookup stamp (translation linear, rotation slerp), held
at the ends. Memory is bounded by the window, not by the recording's length.
"""

from __future__ import annotations

import bisect
from collections import deque

import numpy as np

from ..errors import UsageError
from .errors import TransformError
from .ros2 import matrix_to_quat, quat_to_matrix, transform_matrix

__all__ = ["TFBuffer", "parse_extrinsics", "load_extrinsics", "static_tf_edge"]


def _slerp(q0, q1, a):
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
    return q / np.linalg.norm(q)


class TFBuffer:
    def __init__(self, window_s: float = 10.0):
        self.window_ns = int(window_s * 1e9)
        self.static: dict[tuple[str, str], np.ndarray] = {}  # (parent, child) -> 4x4
        self.dynamic: dict[tuple[str, str], deque] = {}  # (parent, child) -> deque[(ns, t, q)]
        self._parents: dict[str, str] = {}  # child -> parent
        self._cache: dict[tuple[str, str], np.ndarray] = {}  # static-only chains

    def frames(self) -> list[str]:
        s = set(self._parents) | set(self._parents.values())
        return sorted(s)

    def _link(self, parent: str, child: str):
        old = self._parents.get(child)
        if old is not None and old != parent:
            self.static.pop((old, child), None)
            self.dynamic.pop((old, child), None)
        self._parents[child] = parent
        self._cache.clear()

    def set_static(self, parent: str, child: str, matrix):
        self._link(parent, child)
        self.static[(parent, child)] = np.asarray(matrix, np.float64)

    def add(self, msg, static: bool):
        """Add one ``ros2.TransformMsg``."""
        if static:
            self.set_static(msg.parent, msg.child, transform_matrix(msg.translation, msg.rotation))
            return
        key = (msg.parent, msg.child)
        if self._parents.get(msg.child) != msg.parent or key not in self.dynamic:
            self._link(msg.parent, msg.child)
            self.static.pop(key, None)
            self.dynamic[key] = deque()
        buf = self.dynamic[key]
        item = (int(msg.stamp_ns), np.asarray(msg.translation, np.float64),
                np.asarray(msg.rotation, np.float64) / np.linalg.norm(msg.rotation))
        if buf and item[0] < buf[-1][0]:
            stamps = [b[0] for b in buf]
            buf.insert(bisect.bisect(stamps, item[0]), item)
        else:
            buf.append(item)
        while len(buf) > 2 and buf[-1][0] - buf[1][0] > self.window_ns:
            buf.popleft()

    def _edge(self, parent, child, stamp_ns):
        m = self.static.get((parent, child))
        if m is not None:
            return m, True
        buf = self.dynamic[(parent, child)]
        stamps = [b[0] for b in buf]
        i = bisect.bisect_left(stamps, stamp_ns)
        if i == 0:
            _, t, q = buf[0]
        elif i == len(buf):
            _, t, q = buf[-1]
        else:
            (s0, t0, q0), (s1, t1, q1) = buf[i - 1], buf[i]
            a = (stamp_ns - s0) / max(s1 - s0, 1)
            t, q = t0 + a * (t1 - t0), _slerp(q0, q1, a)
        out = np.eye(4)
        out[:3, :3] = quat_to_matrix(q)
        out[:3, 3] = t
        return out, False

    def _chain(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._parents and len(chain) < 1000:
            chain.append(self._parents[chain[-1]])
        return chain

    def lookup(self, target: str, source: str, stamp_ns: int = 0) -> np.ndarray:
        """(4, 4) float64 transform taking points in ``source`` into ``target``.

        Raises:
          TransformError: when the frames are not connected (names both and the known frames).
        """
        if target == source:
            return np.eye(4)
        cached = self._cache.get((target, source))
        if cached is not None:
            return cached
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TransformError(
                f"cannot connect frame {source!r} to base frame {target!r}: no TF path; "
                f"{source!r} chains up to {up_s[-1]!r}, {target!r} to {up_t[-1]!r}; known frames: "
                f"{self.frames() or 'none (no /tf or /tf_static messages and no extrinsics given)'}")
        all_static = True

        def to_common(chain):
            nonlocal all_static
            m = np.eye(4)
            for child in chain[:chain.index(common)]:
                e, st = self._edge(self._parents[child], child, stamp_ns)
                all_static &= st
                m = e @ m
            return m  # common-from-frame

        m = np.linalg.inv(to_common(up_t)) @ to_common(up_s)
        if all_static:
            self._cache[(target, source)] = m
        return m

    @staticmethod
    def to_msg_parts(matrix):
        """(4, 4) -> (translation (3,), quaternion xyzw (4,))."""
        m = np.asarray(matrix, np.float64)
        return m[:3, 3].copy(), matrix_to_quat(m[:3, :3])


def parse_extrinsics(doc, where: str = "extrinsics") -> dict:
    """{frame id or topic: (4, 4) camera-to-base} from a mapping whose entries are either
    ``{translation: [x, y, z], rotation: [qx, qy, qz, qw]}`` or ``{matrix: 4x4 rows}``.

    Raises:
      TransformError naming ``where`` and the entry.
    """
    if not isinstance(doc, dict) or not doc:
        raise TransformError(f"{where}: expected a mapping of camera frame id (or topic) -> pose, got {doc!r}")
    out = {}
    for key, v in doc.items():
        at = f"{where}.{key}"
        try:
            if isinstance(v, dict) and "matrix" in v:
                m = np.asarray(v["matrix"], np.float64)
                if m.shape != (4, 4) or not np.allclose(m[3], [0, 0, 0, 1]):
                    raise UsageError("matrix must be 4x4 with last row 0 0 0 1")
            elif isinstance(v, dict) and set(v) >= {"translation", "rotation"}:
                t = np.asarray(v["translation"], np.float64).reshape(3)
                q = np.asarray(v["rotation"], np.float64).reshape(4)
                if not np.linalg.norm(q) > 0:
                    raise UsageError("rotation quaternion is zero")
                m = transform_matrix(t, q)
            else:
                raise UsageError("give translation: [x, y, z] and rotation: [qx, qy, qz, qw], or matrix: (4x4)")
            if not np.all(np.isfinite(m)):
                raise UsageError("non-finite values")
        except (ValueError, TypeError) as exc:
            raise TransformError(f"{at}: {exc}") from exc
        out[str(key)] = m
    return out


def load_extrinsics(path) -> tuple[dict, "str | None"]:
    """Read an extrinsics YAML file: ``extrinsics:`` (see ``parse_extrinsics``) and an
    optional ``base_frame:``. Returns (extrinsics, base_frame or None)."""
    from pathlib import Path

    import yaml

    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise TransformError(f"--extrinsics {p}: cannot read ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise TransformError(f"--extrinsics {p}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(doc, dict) or "extrinsics" not in doc:
        raise TransformError(f"--extrinsics {p}: expected a mapping with an 'extrinsics:' entry "
                             "(camera frame id -> translation/rotation or matrix)")
    unknown = sorted(set(doc) - {"extrinsics", "base_frame"})
    if unknown:
        raise TransformError(f"--extrinsics {p}: unknown key(s) {unknown}; expected extrinsics, base_frame")
    return parse_extrinsics(doc["extrinsics"], f"{p}: extrinsics"), doc.get("base_frame")


def static_tf_edge(values) -> tuple:
    """``--static-tf PARENT CHILD x y z qx qy qz qw`` -> (parent, child, (4, 4))."""
    if len(values) != 9:
        raise TransformError(f"--static-tf needs PARENT CHILD x y z qx qy qz qw (9 values), got {len(values)}")
    parent, child, *nums = values
    try:
        v = np.array([float(x) for x in nums])
    except ValueError as exc:
        raise TransformError(f"--static-tf {parent} {child}: x y z qx qy qz qw must be numbers ({exc})") from exc
    if not np.all(np.isfinite(v)) or not np.linalg.norm(v[3:]) > 0:
        raise TransformError(f"--static-tf {parent} {child}: values must be finite and the quaternion non-zero")
    return parent, child, transform_matrix(v[:3], v[3:])
