"""Ctrl-C and SIGTERM as a note that a main loop raises at a safe point, never from the signal handler.

An exception raised from a signal handler can land anywhere: inside ``queue.get`` between a lock's
acquire and release ("release unlocked lock"), inside a zenoh call, inside a solve.  While an
:class:`Interrupts` is entered the handlers only note the first signal; :meth:`Interrupts.check` raises
it as ``KeyboardInterrupt`` (SIGINT) or ``SystemExit(128 + n)`` (the CLI exits 130 / 143 with its one
line), and :meth:`Interrupts.get` waits on a queue in slices of :data:`POLL_S`, checking between them.
Signals after the first are ignored (a clean-up in progress is not cut short).  Outside the main thread
nothing is installed.  :func:`at_safe_points` puts a process's ``run`` method under its ``interrupts``.
"""
from __future__ import annotations

import functools
import queue
import signal
import threading
import time
from collections.abc import Callable
from typing import Any, Concatenate, ParamSpec, Protocol, TypeVar

#: the longest a noted signal waits in :meth:`Interrupts.get` before it is raised (seconds)
POLL_S = 0.1

T = TypeVar("T")
P = ParamSpec("P")


class Interrupts:
    """The first SIGINT / SIGTERM while entered, raised by :meth:`check` (once)."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._saved: dict[int, Any] = {}

    def __enter__(self) -> Interrupts:
        if threading.current_thread() is threading.main_thread():
            self._saved = {sig: signal.signal(sig, self._note) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)
        self._saved = {}

    def _note(self, signum: int, _frame: object) -> None:
        if self.received is None:
            self.received = signum

    def check(self) -> None:
        """Raise the noted signal, once."""
        received, self.received = self.received, None
        if received == signal.SIGINT:
            raise KeyboardInterrupt
        if received is not None:
            raise SystemExit(128 + received)

    def get(self, inbox: queue.Queue[T], timeout_s: float | None = None) -> T:
        """``inbox.get(timeout=timeout_s)`` that raises a noted signal within :data:`POLL_S` (``queue.Empty``
        after ``timeout_s``, as ``queue.get`` does)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            self.check()
            wait = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            try:
                return inbox.get(timeout=max(wait, 0.0))
            except queue.Empty:
                if deadline is not None and time.monotonic() >= deadline:
                    raise


class _Interruptible(Protocol):
    interrupts: Interrupts


S = TypeVar("S", bound=_Interruptible)


def at_safe_points(run: Callable[Concatenate[S, P], T]) -> Callable[Concatenate[S, P], T]:
    """Decorate a process's ``run``: signals are noted while it runs, raised where it checks its
    ``interrupts`` (and once more when it returns: a signal during the last step still ends the process
    with the signal's exit code)."""

    @functools.wraps(run)
    def noting(self: S, *args: P.args, **kwargs: P.kwargs) -> T:
        with self.interrupts:
            result = run(self, *args, **kwargs)
            self.interrupts.check()
            return result

    return noting
