"""Agents forked from one process that has imported their code: a large team does not import it N times.

An agent process spends ~0.2 s of CPU before it does anything, nearly all of
it importing numpy, HiGHS and the planner; 48 of them on 2 cores are seconds of
start-up.  For a large team the launcher starts one fork server
(``python -m deploy.forkserver``), which imports the agent's code once, opens
no zenoh session (sessions do not survive ``fork``) and then, per request (a
JSON line on its stdin: the ``mtlplan`` arguments and the log file), forks
twice: the middle process exits at once, so the agent is re-parented to the
launcher, which made itself a *child subreaper*
(``prctl(PR_SET_CHILD_SUBREAPER)``) and so waits for it, reads its exit code or
signal and its ``/proc`` peak RSS, and kills it, as any child it spawned.  The
server answers each request with the agent's pid.  The agent starts a session
of its own (``setsid``), writes to its log, names its thread ``agent-<id>``
(what ``ps -o comm`` shows), waits until it is the launcher's child and runs
``deploy.cli.main`` with its arguments, which opens its own zenoh session.
Its RSS counts the pages it shares with the server, as an exec'd agent's
counts the same modules' pages.  When the launcher goes the server reads the
end of its stdin and exits; the agents notice their parent is gone as exec'd
ones do (:func:`deploy.lifeline.watch_parent`).
"""
from __future__ import annotations

import ctypes
import io
import json
import os
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from deploy.lifeline import PARENT_ENV, child_environment
from spec.errors import MtlplanError

#: Linux prctl options
PR_SET_NAME = 15
PR_SET_CHILD_SUBREAPER = 36
PR_GET_CHILD_SUBREAPER = 37
#: an agent waits at most this long to be re-parented to the launcher (the middle process exits at once)
REPARENT_S = 5.0
READY = "ready"


def _prctl(option: int, value: int | bytes) -> int:
    libc = ctypes.CDLL(None, use_errno=True)
    return int(libc.prctl(option, value, 0, 0, 0))


def set_subreaper(on: bool) -> bool:
    """Whether orphaned descendants of this process become its children (Linux >= 3.4), so that it can wait
    for them; returns the setting before."""
    before = ctypes.c_int(0)
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_GET_CHILD_SUBREAPER, ctypes.byref(before), 0, 0, 0) != 0 or \
            libc.prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) != 0:
        raise MtlplanError(f"cannot become a child subreaper: {os.strerror(ctypes.get_errno())}")
    return bool(before.value)


class ForkedProcess:
    """A ``subprocess.Popen``-like handle on an agent the fork server started and this process reaps."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The exit code once it has ended (``-N`` for signal N, as ``Popen``), else None."""
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not ours to wait for: only its presence tells
                if not Path(f"/proc/{self.pid}").exists():
                    self.returncode = 1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def _signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self._signal(signal.SIGTERM)

    def kill(self) -> None:
        self._signal(signal.SIGKILL)


class ForkServer:
    """The launcher's end: starts the server, has it fork agents, hands out :class:`ForkedProcess` handles."""

    def __init__(self, log_path: Path, prefix: Sequence[str] = ()) -> None:
        """``prefix``: what runs the server elsewhere (``ip netns exec NS``: its agents are forked there)."""
        self._was_subreaper = set_subreaper(True)
        self._log = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - the server writes it until close()
        self.proc = subprocess.Popen([*prefix, sys.executable, "-m", "deploy.forkserver"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self._log, text=True, start_new_session=True,
                                     env=child_environment())
        assert self.proc.stdout is not None
        said = self.proc.stdout.readline().strip()
        if said != READY:
            self.close()
            raise MtlplanError(f"the fork server did not start (it said {said!r}; see {log_path})")

    def spawn(self, argv: Sequence[str], log_path: Path) -> ForkedProcess:
        """A new ``mtlplan ARGV`` process writing to ``log_path`` (which exists), forked from the server."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            self.proc.stdin.write(json.dumps({"argv": list(argv), "log": str(log_path)}) + "\n")
            self.proc.stdin.flush()
            answer = self.proc.stdout.readline().strip()
        except OSError as err:
            raise MtlplanError(f"the fork server is gone ({err})") from None
        if not answer.isdigit():
            raise MtlplanError(f"the fork server could not start {' '.join(argv[:1])}: {answer or 'it is gone'}")
        return ForkedProcess(int(answer))

    def close(self) -> None:
        """End the server (its stdin closed: it exits), close its log, and stop being a subreaper (call it once
        every forked agent has been waited for)."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
        set_subreaper(self._was_subreaper)


# ---------------------------------------------------------------------------
# the server process


def _become(argv: list[str], log: str, title: str) -> None:
    """In the forked agent: its own session, its log, its name; once re-parented, ``mtlplan ARGV``. Never returns."""
    code = 1
    try:
        os.setsid()
        out = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(out, 2)
        os.close(out)
        os.close(null)
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True)
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        _prctl(PR_SET_NAME, title.encode()[:15])
        parent, deadline = int(os.environ[PARENT_ENV]), time.monotonic() + REPARENT_S
        while os.getppid() != parent and time.monotonic() < deadline:
            time.sleep(0.001)
        sys.argv = [sys.argv[0], *argv]
        from deploy.cli import main

        code = main(argv)
    except SystemExit as done:
        code = done.code if isinstance(done.code, int) else 1
    except BaseException:  # noqa: BLE001 - whatever it was, it goes to the log and the exit code says so
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)


def _fork(argv: list[str], log: str) -> int:
    """Fork twice (the middle process exits at once); the agent's pid."""
    read_end, write_end = os.pipe()
    middle = os.fork()
    if middle == 0:
        os.close(read_end)
        try:
            agent = os.fork()
            if agent == 0:
                os.close(write_end)
                ident = argv[argv.index("--id") + 1] if "--id" in argv else "?"
                _become(argv, log, f"{argv[0]}-{ident}")
            os.write(write_end, str(agent).encode())
        finally:
            os._exit(0)
    os.close(write_end)
    os.waitpid(middle, 0)
    with os.fdopen(read_end, "rb") as answer:
        return int(answer.read() or b"0")


def serve(requests: IO[str], replies: IO[str]) -> None:
    """Answer each request line with the forked agent's pid (or ``error: ...``) until ``requests`` ends."""
    replies.write(READY + "\n")
    replies.flush()
    for line in requests:
        try:
            request = json.loads(line)
            pid = _fork([str(a) for a in request["argv"]], str(request["log"]))
            replies.write(f"{pid}\n" if pid > 0 else "error: the agent was not forked\n")
        except (OSError, ValueError, KeyError, TypeError) as err:
            replies.write(f"error: {err}\n")
        replies.flush()


if __name__ == "__main__":
    import deploy.cli
    import deploy.cmd_agent  # noqa: F401 - the agent's code: numpy, HiGHS, the planner, zenoh (no session)

    serve(sys.stdin, sys.stdout)
