"""Ctrl-C (SIGINT) that is never lost and never cuts a write in half.

Python turns SIGINT into ``KeyboardInterrupt`` at whatever bytecode runs next. Two places
go wrong in a jaxtrack run:

* code whose exceptions Python drops (prints as "Exception ignored in ..."): a
  garbage-collector callback (JAX registers one), a weakref callback or a ``__del__`` run
  while the collector frees garbage or when a last reference goes; the run goes on to exit 0;
* the middle of an output write (a frame's tracks message written, its scene message not).

``sigint_handler()`` (installed by the command line for the whole run) raises
``KeyboardInterrupt`` as Python does, except inside a gc callback: there it delivers the
signal again a moment later, when the callback has returned. A ``KeyboardInterrupt`` that
Python drops anyway (raised in a weakref callback or a finaliser; Python hands it to
``sys.unraisablehook``) is caught there and delivered again the same way, not printed.
``deferred_interrupts()`` holds SIGINT back for a block (one frame's writes, closing a
file) and raises ``KeyboardInterrupt`` at its end if one arrived. Both only act in the main
thread; elsewhere they do nothing.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import sys
import threading

__all__ = ["deferred_interrupts", "in_gc_callback", "on_interrupt_signal", "sigint_handler"]

#: seconds after which an interrupt that arrived inside a gc callback is delivered again
REDELIVER_S = 0.02

_deferring = 0
_pending = False


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def in_gc_callback(frame) -> bool:
    """True when ``frame`` (or a caller of it) is a function registered in ``gc.callbacks``."""
    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks} - {None}
    while frame is not None and codes:
        if frame.f_code in codes:
            return True
        frame = frame.f_back
    return False


def _redeliver():
    os.kill(os.getpid(), signal.SIGINT)


def _redeliver_later():
    t = threading.Timer(REDELIVER_S, _redeliver)
    t.daemon = True
    t.start()


def _unraisable_hook(previous):
    """A ``sys.unraisablehook`` that delivers again a ``KeyboardInterrupt`` Python dropped in
    the main thread (a weakref callback, a finaliser) and hands the rest to ``previous``."""

    def hook(unraisable):
        if issubclass(unraisable.exc_type, KeyboardInterrupt) and _main_thread():
            _redeliver_later()
            return
        previous(unraisable)

    return hook


def on_interrupt_signal(signum, frame):
    """The signal handler: ``KeyboardInterrupt`` now, after a gc callback, or at the end of
    a ``deferred_interrupts`` block. Install it for SIGTERM too to stop as Ctrl-C does."""
    global _pending
    if _deferring:
        _pending = True
        return
    if in_gc_callback(frame):
        # raising here would be swallowed by the gc: deliver the signal again afterwards
        _redeliver_later()
        return
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigint_handler(signum: int = signal.SIGINT):
    """Within the block, ``signum`` (SIGINT; SIGTERM for ``sigterm_as_interrupt``) raises
    ``KeyboardInterrupt`` that no gc callback, weakref callback or finaliser swallows and
    that waits for the end of a ``deferred_interrupts`` block."""
    if not _main_thread():
        yield
        return
    old = signal.signal(signum, on_interrupt_signal)
    old_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable_hook(old_hook)
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        signal.signal(signum, old)


@contextlib.contextmanager
def deferred_interrupts():
    """Hold SIGINT (and SIGTERM where it is turned into an interrupt) back until the end
    of the block, then raise ``KeyboardInterrupt`` if one arrived. Nests."""
    global _deferring, _pending
    if not _main_thread():
        yield
        return
    old = None
    if _deferring == 0:
        _pending = False
        current = signal.getsignal(signal.SIGINT)
        if current is not on_interrupt_signal:
            old = signal.signal(signal.SIGINT, on_interrupt_signal)
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if _deferring == 0:
            if old is not None:
                signal.signal(signal.SIGINT, old)
            if _pending:
                _pending = False
                raise KeyboardInterrupt
