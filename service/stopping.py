"""Stopping a driver on Ctrl-C or SIGTERM, at safe points only.

The signal handlers installed by :func:`on_signals` only record which signal came; the driver
acts on it where stopping is safe: between jobs, while it waits on Ray (:func:`wait` polls in
slices of ``POLL_S``) and while it sleeps (:func:`sleep`), by raising :class:`StopRequested`,
a ``KeyboardInterrupt``. A handler that raised by itself would land at whatever bytecode
ran when the signal came: inside MLflow while it started a thread pool, whose unregistered
worker then blocked the interpreter's exit for good, or inside a library's ``except
BaseException``, which swallowed it so the run finished and exited 0 (both seen, in
`tests/service/test_service_faults.py`'s stop test).

A second signal while the first stop is pending interrupts at once, as a plain Ctrl-C would
(for a driver stuck outside its safe points, in ``ray.init`` joining a cluster, say). The
request is process-wide, as signal handlers are; outside :func:`on_signals` nothing is ever
requested and :func:`check` is a no-op.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

POLL_S = 0.25  # how often a wait or a sleep looks for a stop request (s)
SIGNALS = (signal.SIGINT, signal.SIGTERM)

_requested: list[signal.Signals] = []  # the first signal that asked to stop, if any


class StopRequested(KeyboardInterrupt):
    """Raised at a safe point after Ctrl-C or SIGTERM asked the driver to stop."""


def requested() -> signal.Signals | None:
    """The signal that asked to stop (the first one), or None."""
    return _requested[0] if _requested else None


def check() -> None:
    """Raise :class:`StopRequested` if a stop was asked for."""
    if _requested:
        raise StopRequested(_requested[0].name)


def sleep(seconds: float) -> None:
    """``time.sleep(seconds)`` that raises :class:`StopRequested` within ``POLL_S`` of a
    stop request (and at once if one is pending)."""
    wait(_sleep_finishing_nothing, seconds)


def _sleep_finishing_nothing(t: float) -> list[Any]:
    time.sleep(t)
    return []


def wait(poll: Callable[[float], list[Any]], timeout: float) -> list[Any]:
    """``poll(t)`` (a blocking wait of at most ``t`` seconds, e.g. ``ray.wait`` on some refs,
    returning what finished) repeated in slices of ``POLL_S`` until something finishes or
    ``timeout`` passes; raises :class:`StopRequested` between slices once a stop is asked for."""
    deadline = time.monotonic() + timeout
    while True:
        check()
        left = deadline - time.monotonic()
        done = poll(max(0.0, min(POLL_S, left)))
        if done or left <= POLL_S:
            return done


def _record(signum: int, _frame: object) -> None:
    """The handler: record the first signal; a second one while that stop is still pending
    (the driver stuck outside its safe points, in ``ray.init`` say) interrupts at once."""
    if _requested:
        raise KeyboardInterrupt(signal.Signals(signum).name)
    _requested.append(signal.Signals(signum))


class SignalHandlers:
    """The handlers :func:`on_signals` installed; :meth:`take_back` re-installs them after a
    library replaced one (``ray.init`` sets its own SIGTERM handler, which calls ``sys.exit``)."""

    def __init__(self) -> None:
        self.previous: dict[signal.Signals, Any] = {}

    def take_back(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signals reach the main thread only; elsewhere nothing is installed
        for signum in SIGNALS:
            old = signal.signal(signum, _record)
            self.previous.setdefault(signum, old)

    def restore(self) -> None:
        for signum, old in self.previous.items():
            signal.signal(signum, old)
        self.previous.clear()


@contextmanager
def on_signals() -> Iterator[SignalHandlers]:
    """For the block, Ctrl-C and SIGTERM ask the driver to stop instead of interrupting it
    wherever it is; :func:`requested` says whether one came. Afterwards the previous handlers
    are back and the request is forgotten."""
    _requested.clear()
    handlers = SignalHandlers()
    handlers.take_back()
    try:
        yield handlers
    finally:
        handlers.restore()
        _requested.clear()
