"""The assembly policy for real rigs: one Frame per tick of a master clock.

Cameras without a common trigger expose at different instants, run at different rates and
drop out. jaxtrack does not group messages by "stamps close together" (that splits one
rig tick into two frames as soon as one camera is out of phase); it runs a **master
clock** and, at every tick ``T``, takes from each camera its **most recent** message with
a capture stamp in ``[T - max_age, T + lead]``:

* the clock: by default the camera (or cloud topic) with the shortest nominal period,
  estimated as the median spacing of its first stamps; each of its messages is a tick, and
  when it is silent for more than 1.5 periods ticks go on at its nominal period (the
  master then counts as masked). ``master=`` names another camera (index or topic);
  ``rate=`` (Hz) runs a fixed clock from the first sensor stamp instead.
* ``max_age`` (default one master period plus ``lead``): a camera whose newest message is
  older than this at a tick is **stale** and masked for that tick (``camera_valid`` False,
  counted ``masked``); a camera at half the master's rate is reused once, not masked.
* ``lead`` (``tolerance``, default 5 ms): a message stamped up to ``lead`` after the tick
  still belongs to it (cameras triggered with the master jitter around it).
* a message chosen for the first time is **fresh** (counted ``used``); chosen again at a
  later tick (a slower camera) it is **reused** (counted ``reused``), never counted fresh
  twice; a message no tick chose (a camera faster than the master) is **superseded**.

Trade-off: a larger ``max_age`` gives more complete frames (a slow or late camera still
contributes) with older points in them; a smaller one gives fresher, sparser frames. The
wait before a tick is emitted (``max_delay``) is latency bought for completeness.

``select`` is the policy on one tick and is what the streaming assembler and the tests'
plain-Python oracle both have to agree with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["Held", "SourceStats", "MasterClock", "nominal_period_ns", "select"]


@dataclass
class Held:
    """One received sensor message waiting to be chosen: capture stamp (ns), frame id, the
    decoded payload (None: the message was corrupt and masks its camera), and whether a
    tick already took it as fresh data."""

    stamp: int
    frame_id: str
    data: object
    used: bool = False


@dataclass
class SourceStats:
    """Read statistics of one camera or cloud topic.

    Attributes:
      topic; messages received; used (chosen fresh), reused (chosen again at a later tick),
      masked (ticks without a message within max_age, or with a corrupt one), superseded
      (messages no tick chose), corrupt (messages that could not be decoded),
      longest_gap_s (longest time between consecutive capture stamps, and from the last one
      to the end of the recording), rate_hz (observed message rate), phase_ms (circular
      mean offset of its fresh messages to the master ticks, in (-period/2, period/2]).
    """

    topic: str
    messages: int = 0
    used: int = 0
    reused: int = 0
    masked: int = 0
    superseded: int = 0
    corrupt: int = 0
    longest_gap_s: float = 0.0
    rate_hz: float = float("nan")
    phase_ms: float = float("nan")
    first_ns: Optional[int] = field(default=None, repr=False)
    last_ns: Optional[int] = field(default=None, repr=False)
    _phase: list = field(default_factory=lambda: [0.0, 0.0, 0], repr=False)

    def received(self, stamp: int) -> float:
        """Book one message; returns the gap (s) since the previous one (0 for the first)."""
        self.messages += 1
        gap = 0.0
        if self.last_ns is not None:
            gap = (stamp - self.last_ns) * 1e-9
            self.longest_gap_s = max(self.longest_gap_s, gap)
        self.first_ns = stamp if self.first_ns is None else min(self.first_ns, stamp)
        self.last_ns = stamp if self.last_ns is None else max(self.last_ns, stamp)
        return gap

    def phase_sample(self, offset_ns: int, period_ns: int) -> None:
        a = 2 * np.pi * offset_ns / period_ns
        self._phase[0] += np.cos(a)
        self._phase[1] += np.sin(a)
        self._phase[2] += 1

    def finish(self, period_ns: int, end_ns: Optional[int]) -> None:
        if self.messages > 1 and self.last_ns > self.first_ns:
            self.rate_hz = (self.messages - 1) / ((self.last_ns - self.first_ns) * 1e-9)
        if self._phase[2]:
            self.phase_ms = float(np.arctan2(self._phase[1], self._phase[0]) / (2 * np.pi) * period_ns * 1e-6)
        if end_ns is not None and self.last_ns is not None:
            self.longest_gap_s = max(self.longest_gap_s, (end_ns - self.last_ns) * 1e-9)

    def as_dict(self) -> dict:
        keys = ("topic", "messages", "used", "reused", "masked", "superseded", "corrupt", "longest_gap_s",
                "rate_hz", "phase_ms")
        out = {k: getattr(self, k) for k in keys}
        for k in ("rate_hz", "phase_ms"):  # JSON has no NaN: unknown is None
            out[k] = None if not np.isfinite(out[k]) else float(out[k])
        return out


def nominal_period_ns(stamps) -> Optional[int]:
    """Median positive spacing of a stamp sequence (ns), None with fewer than two."""
    s = np.sort(np.asarray(stamps, np.int64))
    d = np.diff(s)
    d = d[d > 0]
    return int(np.median(d)) if d.size else None


def select(held: list, tick: int, max_age: int, lead: int) -> Optional[int]:
    """Index into ``held`` (sorted by stamp) of the message a tick at ``tick`` takes: the most
    recent one stamped in ``[tick - max_age, tick + lead]``; None when there is none."""
    best = None
    for i, h in enumerate(held):
        if h.stamp > tick + lead:
            break
        if h.stamp >= tick - max_age:
            best = i
    return best


class MasterClock:
    """Tick stamps (ns) of the master clock, created as messages stream in.

    ``master`` is the slot whose messages are ticks (None: a fixed clock of ``period``
    from the first sensor stamp). ``on_message`` returns the new ticks a message creates;
    ``advance(watermark)`` the ticks the master missed once the other sensors have moved
    ``slack`` past them; ``finish(last)`` the remaining ones up to the last sensor stamp.
    """

    def __init__(self, period: int, master: Optional[int], slack: int):
        self.period = int(max(period, 1))
        self.master = master
        self.slack = int(slack)
        self.last: Optional[int] = None  # newest tick created

    def _fill_to(self, limit: int) -> list:
        out = []
        while self.last is not None and self.last + self.period <= limit:
            self.last += self.period
            out.append(self.last)
        return out

    def on_message(self, slot: int, stamp: int) -> list:
        if self.master is None:
            if self.last is None:
                self.last = stamp
                return [stamp]
            return self._fill_to(stamp)
        if slot != self.master:
            return []
        if self.last is None:
            self.last = stamp
            return [stamp]
        if stamp <= self.last + self.period // 2:
            return []  # the master's own jitter, or a message for a tick that exists
        out = self._fill_to(stamp - self.period // 2 - 1)
        self.last = stamp
        return out + [stamp]

    def advance(self, watermark: int) -> list:
        if self.master is None:
            return self._fill_to(watermark)
        return self._fill_to(watermark - self.slack - self.period // 2)

    def finish(self, last_stamp: Optional[int]) -> list:
        if last_stamp is None:
            return []
        if self.master is None:
            return self._fill_to(last_stamp)
        return self._fill_to(last_stamp - self.period // 2)
