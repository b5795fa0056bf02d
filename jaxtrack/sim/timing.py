"""Per-camera capture timing: rate, phase offset and dropout intervals.

A scenario's ``fps`` is the master clock: tick ``i`` covers ``[i / fps, (i + 1) / fps)`` and
``Recording.stamps[i] = i / fps``. Camera ``c`` captures at

    t_k = phase_c + k / rate_c,   k = 0, 1, 2, ...

(``rate_c`` defaults to ``fps``, ``phase_c`` to 0 s), except captures inside one of its
dropout intervals ``t0 <= t_k < t1`` (the camera is silent). A capture belongs to the tick
whose interval holds it; ``rate_c <= fps`` (checked when the scenario is parsed), so a
tick holds at most one image per camera. The result is the ``(T, C)`` capture-stamp table
``Recording.camera_stamps`` (seconds, NaN where that camera delivered no new image in that
tick); the simulator renders every delivered image at its own capture time (robot and
objects posed at ``t_k``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CameraTiming", "capture_stamps", "is_synchronised", "TICK_EPS"]

#: Tolerance (in ticks) when assigning a capture time to a tick: ``floor(t * fps + TICK_EPS)``,
#: so a capture exactly on a tick boundary (``k / fps`` in floating point) belongs to tick k.
TICK_EPS = 1e-6


@dataclass(frozen=True)
class CameraTiming:
    """One camera's timing: ``rate`` Hz (None = the master fps), ``phase`` s (time of the
    first capture), ``dropouts``: tuple of ``(t0, t1)`` silent intervals (s, t1 exclusive)."""

    rate: float | None = None
    phase: float = 0.0
    dropouts: tuple = ()

    def synchronous(self, fps: float) -> bool:
        return (self.rate is None or abs(self.rate - fps) <= 1e-9 * fps) and self.phase == 0.0 and not self.dropouts


def is_synchronised(timings, fps: float) -> bool:
    """Every camera captures at every master tick start (no rate, phase or dropout set)."""
    return all(t.synchronous(fps) for t in timings)


def capture_stamps(timings, fps: float, num_ticks: int) -> np.ndarray:
    """``(num_ticks, C)`` float64 capture times (s), NaN where camera c delivers nothing in
    tick i (see the module docstring for the rule)."""
    out = np.full((num_ticks, len(timings)), np.nan)
    end = num_ticks / fps
    for c, tm in enumerate(timings):
        rate = fps if tm.rate is None else float(tm.rate)
        k = np.arange(int(np.ceil(max(end - tm.phase, 0.0) * rate)) + 1)
        t = tm.phase + k / rate
        t = t[t < end - 1e-12]
        for t0, t1 in tm.dropouts:
            t = t[~((t >= t0) & (t < t1))]
        tick = np.floor(t * fps + TICK_EPS).astype(np.int64)
        keep = (tick >= 0) & (tick < num_ticks)
        tick, t = tick[keep], t[keep]
        if len(np.unique(tick)) != len(tick):  # parse_scenario rejects rate > fps; guard anyway
            raise ValueError(f"camera {c}: rate {rate} Hz puts two captures in one tick of the {fps} Hz master clock")
        out[tick, c] = t
    return out
