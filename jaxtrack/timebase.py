"""The host-side time base of ``Tracker``: absolute stamps in, small float32 seconds out.

float32 seconds lose resolution as they grow (0.43 ms spacing at one hour, 7.8 ms at one
day, 62 ms at a week), so the compiled step never sees absolute time. The host keeps an
int64-nanosecond **anchor** (the first stamp rounded down to a multiple of 32 s, so
relative stamps pass unchanged); each frame's stamp (ROS epoch float64 seconds, int64
nanoseconds, or the reader's relative float32 seconds) becomes float32 seconds since the
anchor, computed in integers. When that offset reaches ``REANCHOR_S`` (64 s), the anchor
moves forward by a whole multiple of ``STEP_S`` (32 s) and the state's stamps move back by
the same amount: whole seconds are exact multiples of the float32 spacing of the stamps
being shifted, so the shift is exact and the tracker behaves the same whatever the stamps'
origin (a recording shifted by 1.7e9 s or by a week gives the same tracks).

Integer stamps are nanoseconds; floating-point stamps are seconds.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

__all__ = ["TimeBase", "stamp_ns", "REANCHOR_S", "STEP_S"]

REANCHOR_S = 64
STEP_S = 32
_STATE_STAMPS = ("last_stamp", "last_match_stamp")  # absolute-in-anchor fields a state may hold


def stamp_ns(stamp) -> Optional[int]:
    """A stamp as int nanoseconds (ints are ns, floats seconds); None if not finite."""
    a = np.asarray(stamp)
    if a.size == 1:
        a = a.reshape(())   # a stamp given as [t] or shape (1,)
    if a.dtype.kind in "iu":
        return int(a)
    if a.ndim:
        return None
    x = float(a)
    if not math.isfinite(x) or abs(x) > 9.2e9:
        return None
    return int(round(x * 1e9))


def _ns_array(stamps) -> np.ndarray:
    a = np.asarray(stamps)
    if a.dtype.kind in "iu":
        return a.astype(np.int64)
    a = np.asarray(a, np.float64)
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ValueError(f"frame stamps must be finite; stamp {bad} is {a.reshape(-1)[bad]}")
    return np.round(a * 1e9).astype(np.int64)


def shift_state(state, seconds: float):
    """``state`` with its stamp fields moved back by ``seconds`` (a whole number)."""
    if not seconds:
        return state
    import jax

    names = {f.name for f in dataclasses.fields(state)}
    step = jax.device_put(np.float32(seconds))  # explicit: no implicit transfer in Tracker.step
    kw = {n: getattr(state, n) - step for n in _STATE_STAMPS if n in names}
    return dataclasses.replace(state, **kw)


class TimeBase:
    """The anchor of one stream of frames (``Tracker`` holds one; ``reset`` starts anew)."""

    def __init__(self):
        self.anchor_ns: Optional[int] = None
        self.last_rel = np.float32(0.0)  # the last accepted frame's relative stamp
        self.rejected = 0  # frames whose stamp was not a time (NaN, inf, beyond +-292 years)

    def reset(self) -> None:
        self.anchor_ns = None
        self.last_rel = np.float32(0.0)

    def relative(self, ns: int) -> tuple[np.float32, int]:
        """(float32 seconds since the anchor, whole seconds the anchor moved by) for ``ns``."""
        if self.anchor_ns is None:  # a whole multiple of STEP_S: relative stamps below 32 s pass unchanged
            self.anchor_ns = (int(ns) // (STEP_S * 10**9)) * STEP_S * 10**9
        off = int(ns) - self.anchor_ns
        shift = 0
        if off >= REANCHOR_S * 10**9 or off < -REANCHOR_S * 10**9:
            shift = (off // (STEP_S * 10**9) - 1) * STEP_S
            self.anchor_ns += shift * 10**9
            off -= shift * 10**9
        return np.float32(off * 1e-9), shift

    def plan(self, stamps) -> tuple[np.ndarray, list]:
        """Relative float32 stamps of a stacked recording and the segments ``[(start, stop,
        shift)]`` that share an anchor (the state shifts by ``shift`` s before ``start``)."""
        ns = _ns_array(stamps).reshape(-1)
        rel = np.empty(ns.shape, np.float32)
        segs = []
        for i, s in enumerate(ns):
            rel[i], shift = self.relative(int(s))
            if shift or not segs:
                if segs:
                    segs[-1][1] = i
                segs.append([i, len(ns), shift])
        return rel, [tuple(s) for s in segs]

    def frame(self, frame):
        """(frame with float32 stamps relative to the anchor, anchor shift in s), or
        (frame at the last accepted stamp, None) when its stamp is not a time (counted)."""
        ns = stamp_ns(frame.stamp)
        if ns is None:
            self.rejected += 1
            import warnings

            warnings.warn(f"frame.stamp {frame.stamp!r} is not a time (float seconds or int nanoseconds): the frame "
                          "does not advance the tracker state; counted in tracker.timebase.rejected",
                          RuntimeWarning, stacklevel=3)
            return dataclasses.replace(frame, stamp=self.last_rel, camera_stamp=None if frame.camera_stamp is None
                                       else np.full(np.shape(frame.camera_stamp), self.last_rel, np.float32)), None
        rel, shift = self.relative(ns)
        self.last_rel = rel
        return _restamp(frame, rel, ns), shift


def _restamp(frame, rel, ns):
    cs = frame.camera_stamp
    if cs is not None:
        a = np.asarray(cs)
        off = (a.astype(np.int64) - ns) * 1e-9 if a.dtype.kind in "iu" else \
            np.asarray(a, np.float64) - (ns * 1e-9 if np.asarray(frame.stamp).dtype.kind in "iu" else float(frame.stamp))
        cs = np.asarray(np.float64(rel) + off, np.float32)
    return dataclasses.replace(frame, stamp=np.float32(rel), camera_stamp=cs)


def restamp_stacked(frames, rel):
    """Stacked frames with stamps ``rel`` (T,) (camera stamps moved by the same offsets)."""
    cs = frames.camera_stamp
    if cs is not None:
        a = np.asarray(cs, np.float64)
        st = np.asarray(frames.stamp)
        st = st.astype(np.int64) * 1e-9 if st.dtype.kind in "iu" else np.asarray(st, np.float64)
        cs = np.asarray(rel[:, None] + (a - st[:, None]), np.float32)
    return dataclasses.replace(frames, stamp=np.asarray(rel, np.float32), camera_stamp=cs)
