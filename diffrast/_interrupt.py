"""Deferred Ctrl-C: a first SIGINT is a request, honoured at the next safe point.

A `KeyboardInterrupt` raised while XLA compiles or runs (inside a callback from C++) can
leave the runtime in a state that crashes the interpreter at exit. Inside `deferred()` (main
thread only; elsewhere a no-op), a first Ctrl-C only sets a flag that long-running loops read
between steps (`requested`) and that commands turn into a `KeyboardInterrupt` where it is
safe (`check`); a second Ctrl-C raises at once. Nested `deferred()` blocks share the outer
block's request, and the outermost one restores the previous handler and clears it.
"""

from __future__ import annotations

import contextlib
import signal
import threading

_STATE = {"depth": 0, "requested": False, "shielded": 0}


def _handler(signum, frame):
    if _STATE["requested"]:
        raise KeyboardInterrupt
    _STATE["requested"] = True


@contextlib.contextmanager
def deferred():
    """Defer Ctrl-C to the safe points for the duration of the block (see the module)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _STATE["depth"]:
        _STATE["depth"] += 1
        try:
            yield
        finally:
            _STATE["depth"] -= 1
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _STATE.update(depth=1, requested=False)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _STATE.update(depth=0, requested=False)


def requested() -> bool:
    """Whether Ctrl-C asked to stop."""
    return _STATE["requested"]


def request() -> None:
    """Ask to stop, as a first Ctrl-C does (for threads that cannot receive signals)."""
    _STATE["requested"] = True


def clear() -> None:
    _STATE["requested"] = False


def check() -> None:
    """A safe point: raise `KeyboardInterrupt` if Ctrl-C asked to stop (not while
    `shielded`)."""
    if _STATE["requested"] and not _STATE["shielded"]:
        raise KeyboardInterrupt


@contextlib.contextmanager
def shielded():
    """Safe points do not raise in this block (e.g. while a fit's results are written: they
    are what the user keeps); the request stays pending for the caller to see."""
    _STATE["shielded"] += 1
    try:
        yield
    finally:
        _STATE["shielded"] -= 1
