"""No orphans: children that end when their launcher is gone, and a census of what is left.

The launcher starts every child in its own session with ``MTLPLAN_PARENT_PID``
set to its pid.  :func:`watch_parent` (called by every process command) polls
the parent pid; once the launcher is gone -- even killed with SIGKILL, which
no cleanup code survives -- the child is re-parented, notices within
:data:`POLL_S` and sends itself SIGTERM, taking its normal way out (zenoh
session closed).  :func:`survivors` lists live processes of given sessions:
after a run it must be empty.  :class:`spec.interrupts.Interrupts` (signals raised at safe points) is
re-exported here for the launcher and the recorder.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from spec.interrupts import Interrupts

__all__ = ["Interrupts", "child_environment", "exit_on_sigterm", "signal_name", "survivors", "watch_parent"]

PARENT_ENV = "MTLPLAN_PARENT_PID"
POLL_S = 0.5


def child_environment() -> dict[str, str]:
    """The environment for a child of this process: ours plus the lifeline."""
    return {**os.environ, PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"}


_watching = False


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C (closing sessions, stopping children) and exits 143 (the CLI says so)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)


def watch_parent() -> None:
    """If started by a launcher (``MTLPLAN_PARENT_PID``), SIGTERM ourselves when it is gone (once per process;
    the CLI calls it first thing, so that a child still importing on a loaded machine goes too)."""
    global _watching
    wanted = os.environ.get(PARENT_ENV)
    if _watching or not wanted or not wanted.isdigit():
        return
    _watching = True
    parent = int(wanted)

    def poll() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=poll, name="lifeline", daemon=True).start()


def survivors(sessions: Iterable[int]) -> list[int]:
    """Pids of live (not zombie) processes whose session id is in ``sessions`` (Linux ``/proc``)."""
    wanted = set(sessions)
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state ppid pgrp session ...
        if fields[0] != "Z" and int(fields[3]) in wanted:
            found.append(int(entry.name))
    return sorted(found)


def signal_name(stop: BaseException) -> str:
    """The signal behind an interruption: Ctrl-C is SIGINT, ``SystemExit(128 + n)`` signal n."""
    if isinstance(stop, SystemExit) and isinstance(stop.code, int) and stop.code > 128:
        return signal.Signals(stop.code - 128).name
    return "SIGINT"
