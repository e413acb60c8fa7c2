"""``mtlplan run``'s machinery: start env, hub and one OS process per agent, watch, record.

The launcher opens a zenoh session in router mode on a free loopback port,
secured by per-run credentials unless ``secure=False`` (:mod:`deploy.rundir`
writes them, ``process.json`` and ``connection.json``, into the run folder;
the router's access control gives the user's tools, who hold only
``connection.json``, read and inject rights); every child joins it as a
client with ``--run-dir FOLDER``, which makes it read ``process.json``.  The :class:`deploy.record.Recorder`
subscribes to the whole run and keeps what the record needs (the bulky part in
``journal.jsonl`` of the run folder).
"""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zenoh

from deploy.forkserver import ForkedProcess, ForkServer
from deploy.hosts import SecondHost
from deploy.journal import JOURNAL_FILE
from deploy.lifeline import Interrupts, child_environment, signal_name
from deploy.record import Recorder
from deploy.rundir import RunInfo, lease_for_team, prepare_run
from spec.errors import MtlplanError
from spec.health import peak_rss_kib
from spec.keys import Keys
from spec.scenario import Scenario
from spec.transport import Transport, ZenohTransport

log = logging.getLogger("mtlplan.launcher")

#: seconds between two queries of every process's dropped-message counts
STATS_POLL_S = 1.0
#: a crashed env is restarted this many times (it resumes from the agents' last states), then the run fails
ENV_RESTARTS = 2
#: a crashed hub is restarted this many times (it recovers the agents' plans); then the agents go on alone
HUB_RESTARTS = 2
#: a team of at least this many agents has them forked from one pre-imported process (:mod:`deploy.forkserver`;
#: smaller teams and restarts start each agent with an interpreter of its own)
FORK_SERVER_MIN_AGENTS = 9


def free_port(address: str = "127.0.0.1") -> int:
    """A TCP port on ``address`` that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((address, 0))
        return int(sock.getsockname()[1])


@dataclass
class Child:
    """One spawned process and where its output goes."""

    role: str
    ident: str
    proc: subprocess.Popen | ForkedProcess
    log_path: Path
    log_file: TextIO
    argv: list[str] = field(default_factory=list)
    #: the process's peak resident set (MiB) as last read from /proc; its own final report replaces it
    #: in the record (wait4's ru_maxrss would not do: Linux starts a child's at its parent's RSS at fork)
    max_rss_mb: float | None = None

    def describe(self) -> dict[str, Any]:
        return {"role": self.role, "id": self.ident, "pid": self.proc.pid, "host": socket.gethostname(),
                "returncode": self.poll(), "log": str(self.log_path),
                "max_rss_mb": None if self.max_rss_mb is None else round(self.max_rss_mb, 1)}

    def poll(self) -> int | None:
        """The exit code once the process has ended, else None (and its peak RSS so far is read)."""
        if self.proc.returncode is None:
            peak = peak_rss_kib(self.proc.pid)
            self.max_rss_mb = peak / 1024 if peak is not None else self.max_rss_mb
        return self.proc.poll()

    def wait(self, timeout: float) -> int | None:
        """:meth:`poll` until the process ends or ``timeout`` seconds pass (then None)."""
        deadline = time.monotonic() + timeout
        while (code := self.poll()) is None and time.monotonic() < deadline:
            time.sleep(0.02)
        return code

    def tail(self, lines: int = 5) -> str:
        """The last ``lines`` lines of the process's log (what it said before it died)."""
        self.log_file.flush()
        text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        return "\n    ".join(text[-lines:]) or "(no output)"


class Launcher:
    """Runs one scenario end to end on this machine and writes the record.

    With ``second_host`` the agents named in ``remote_agents`` run in its network namespace (another
    "machine", :mod:`deploy.hosts`) and the router listens on the veth pair's end on this side.
    """

    def __init__(self, scenario: Scenario, scenario_path: Path, out_dir: Path, clock: str = "lockstep",
                 run_name: str | None = None, timeout_s: float = 900.0, quiet: bool = False,
                 extra_agent_args: Sequence[str] = (),
                 on_tick: Callable[[Launcher, Recorder], None] | None = None, secure: bool = True,
                 second_host: SecondHost | None = None, remote_agents: Collection[str] = ()) -> None:
        self.scenario = scenario
        self.scenario_path = scenario_path
        self.out_dir = out_dir
        self.clock = clock
        self.keys = Keys(run_name or f"run-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}")
        self.timeout_s = timeout_s
        self.quiet = quiet
        self.extra_agent_args = list(extra_agent_args)
        self.on_tick = on_tick  # called from the watch loop every tick (fault injection)
        self.children: list[Child] = []
        self.crashed: list[dict[str, Any]] = []
        self.endpoint = ""
        self.secure = secure
        self.info: RunInfo | None = None  # connection.json: written before the first child starts
        self.fork_servers: dict[bool, ForkServer] = {}  # fork a large team's first agents: here / on the second host
        self.interrupts = Interrupts()
        self.second_host = second_host
        self.remote_agents = frozenset(remote_agents) if second_host is not None else frozenset()

    def say(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)

    def client_config(self) -> zenoh.Config:
        """A fresh zenoh config for one more session on this run's router (credential included)."""
        if self.info is None:
            raise MtlplanError("the run has not started: no router to join yet")
        return self.info.zenoh_config()

    def _spawn(self, role: str, ident: str, argv: list[str], fork: bool = False) -> Child:
        """Start ``mtlplan ROLE`` for ``ident``; with ``fork`` (an agent here) from the fork server if there is one."""
        log_dir = self.out_dir / "logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        earlier = sum(1 for c in self.children if (c.role, c.ident) == (role, ident))
        log_path = log_dir / (f"{role}-{ident}.log" if not earlier else f"{role}-{ident}.{earlier}.log")
        log_file = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - the child writes it for its lifetime; closed by _stop_all()
        args = [role, str(self.scenario_path), "--run", self.keys.run, f"--{self.clock}", *argv,
                "--run-dir", str(self.out_dir.resolve())]
        cmd = [sys.executable, "-m", "deploy.cli", *args]
        remote = self.second_host is not None and role == "agent" and ident in self.remote_agents
        proc: subprocess.Popen | ForkedProcess
        forked = self._forked(remote, args, log_path) if fork else None
        if forked is not None:
            proc = forked
        else:
            if remote and self.second_host is not None:
                cmd = self.second_host.command(cmd)
            proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env=child_environment())
        child = Child(role, ident, proc, log_path, log_file, list(argv))
        self.children.append(child)
        return child

    def _forked(self, remote: bool, args: list[str], log_path: Path) -> ForkedProcess | None:
        """``mtlplan ARGS`` forked by the fork server of its host, or None without one (one that fails is dropped)."""
        server = self.fork_servers.get(remote)
        if server is None:
            return None
        try:
            return server.spawn(args, log_path)
        except MtlplanError as err:
            print(f"mtlplan run: {err}; starting the other agents one by one", file=sys.stderr, flush=True)
            server.close()
            del self.fork_servers[remote]
            return None

    def respawn(self, child: Child) -> Child:
        """Start ``child``'s command again (same role, id and flags; a restart after a crash or a kill)."""
        return self._spawn(child.role, child.ident, child.argv)

    def run(self) -> dict[str, Any]:
        """Start everything, print progress, wait for the end; returns the record (also written)."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        address = "127.0.0.1" if self.second_host is None else self.second_host.address
        endpoint = self.endpoint = f"tcp/{address}:{free_port(address)}"
        self.info, config = prepare_run(self.out_dir, self.keys.run, endpoint, self.secure,
                                        lease_for_team(len(self.scenario.agents)))
        recorder = Recorder(self.keys, self.scenario, self.out_dir / JOURNAL_FILE)
        started = time.monotonic()
        with self.interrupts:
            return self._run(recorder, started, config)

    def _run(self, recorder: Recorder, started: float, config: zenoh.Config) -> dict[str, Any]:
        with ZenohTransport(config) as transport:
            recorder.attach(transport)
            self.say(f"run {self.keys.run}: {len(self.scenario.agents)} agents, H={self.scenario.horizon}, "
                     f"dt={self.scenario.dt:g}s, {self.clock}, zenoh router on {self.endpoint}")
            if self.second_host is not None and self.remote_agents:
                self.say(f"  {len(self.remote_agents)} agents run in network namespace {self.second_host.namespace} "
                         f"({self.second_host.remote_address}, over a veth pair)")
            if self.secure:
                self.say(f"  join it with the credential in {self.out_dir / 'connection.json'}")
            else:
                print("mtlplan run: WARNING: --open: every local process can read, publish and steer this run",
                      file=sys.stderr, flush=True)
            interrupted: BaseException | None = None
            try:
                self._spawn("hub", "hub", [])
                if len(self.scenario.agents) >= FORK_SERVER_MIN_AGENTS:
                    self._start_fork_servers()
                for agent in self.scenario.agents:
                    self.interrupts.check()
                    self._spawn("agent", agent.id, ["--id", agent.id, *self.extra_agent_args], fork=True)
                env = self._spawn("env", "env", [])
                failure = self._watch(recorder, env, started, transport)
                self._finish(grace_s=10.0 if failure is None else 0.0)  # after a failure nobody will finish
            except (KeyboardInterrupt, SystemExit) as stop:  # Ctrl-C / SIGTERM: stop, but keep the record
                interrupted = stop  # from here on further signals are only noted: the clean-up is not cut short
                failure = f"interrupted by {signal_name(stop)} at step {recorder.latest_step()}"
            finally:
                self._poll_stats(transport, recorder)  # the last counts of whoever still runs
                self._stop_all()
            time.sleep(0.1)
        wall = time.monotonic() - started
        record = recorder.build(
            [c.describe() for c in self.children],
            {"clock": self.clock, "run": self.keys.run, "wall_s": wall, "steps": self.scenario.horizon,
             "startup_s": recorder.step_done_at[0] - started if 0 in recorder.step_done_at else None,
             "agents": len(self.scenario.agents), "failure": failure,
             "interrupted": None if interrupted is None else signal_name(interrupted), "crashed": self.crashed,
             "launcher_max_rss_mb": round((peak_rss_kib() or 0) / 1024, 1)},
        )
        recorder.close()
        (self.out_dir / "record.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
        from deploy.plot import plot_record  # matplotlib only once the run is over: the children start sooner

        plot_record(record, self.out_dir / "paths.png")
        if interrupted is not None:
            raise interrupted
        if failure:
            raise MtlplanError(failure)
        return record

    def _start_fork_servers(self) -> None:
        """One fork server on this host, and one in the second host's namespace if agents run there."""
        hosts = [False] + ([True] if self.second_host is not None and self.remote_agents else [])
        for remote in hosts:
            prefix = self.second_host.command([]) if remote and self.second_host is not None else []
            try:
                self.fork_servers[remote] = ForkServer(
                    self.out_dir / "logs" / ("forkserver-remote.log" if remote else "forkserver.log"), prefix)
            except MtlplanError as err:
                print(f"mtlplan run: {err}; starting the agents one by one", file=sys.stderr, flush=True)

    def _watch(self, recorder: Recorder, env: Child, started: float, transport: Transport) -> str | None:
        """Print progress until the env ends; an env that keeps crashing or the timeout ends the run early.

        A crashed agent is reported (which and why, also as a ``process_died`` event) and the run goes
        on: the hub re-assigns its roles.  A crashed hub is restarted (at most :data:`HUB_RESTARTS` times;
        the agents execute their plans meanwhile) and takes over from the agents' plans.  A crashed env is
        restarted (at most :data:`ENV_RESTARTS` times) and picks the world up from the agents' last states.
        Every :data:`STATS_POLL_S` the processes' dropped-message counts are queried.
        """
        next_poll = time.monotonic() + STATS_POLL_S
        while True:
            self.interrupts.check()
            recorder.say_progress(self.say)
            reported = {c["pid"] for c in self.crashed}
            for child in list(self.children):
                rc = child.poll()
                if rc not in (None, 0) and child.proc.pid not in reported:
                    bound = {"env": ENV_RESTARTS, "hub": HUB_RESTARTS}.get(child.role, 0)
                    restart = sum(c["role"] == child.role for c in self.crashed) < bound
                    report = self._crashed(child, rc, recorder, "restarting it" if restart
                                           else "the run goes on without it" if child.role != "env" else "")
                    if child.role == "env" and not restart:
                        return report
                    if restart:
                        again = self.respawn(child)  # it resumes from what the others know
                        env = again if child.role == "env" else env
            if time.monotonic() >= next_poll:
                self._poll_stats(transport, recorder)
                next_poll = time.monotonic() + STATS_POLL_S
            if self.on_tick is not None:
                self.on_tick(self, recorder)
            if env.poll() == 0:
                while not recorder.progress.empty():
                    self.say(recorder.progress_line(recorder.progress.get()))
                return None
            if time.monotonic() - started > self.timeout_s:
                return f"run did not finish within {self.timeout_s:.0f} s (last complete step {recorder.latest_step()})"

    def _crashed(self, child: Child, returncode: int, recorder: Recorder, next_step: str) -> str:
        """Report a child that ended badly: which, why (signal or exit code), its last log lines, what now."""
        why = (f"was killed by {signal.Signals(-returncode).name}" if returncode < 0
               else f"exited with code {returncode}")
        step = recorder.latest_step()
        self.crashed.append({"role": child.role, "id": child.ident, "pid": child.proc.pid, "step": step,
                             "returncode": returncode, "why": why})
        recorder.note(step, "process_died", role=child.role, id=child.ident, pid=child.proc.pid, why=why,
                      **({"agents": [child.ident]} if child.role == "agent" else {}))
        report = f"{child.role} {child.ident} (pid {child.proc.pid}) {why}:\n    {child.tail()}"
        if next_step:
            print(f"mtlplan run: {report}\n  {next_step}", file=sys.stderr, flush=True)
        return report

    def _poll_stats(self, transport: Transport, recorder: Recorder) -> None:
        for key, payload in transport.query(self.keys.all_stats, timeout_s=0.5):
            recorder._on_sample(key, payload)

    def _finish(self, grace_s: float) -> None:
        deadline = time.monotonic() + grace_s
        for child in self.children:
            while child.wait(min(0.1, max(0.0, deadline - time.monotonic()))) is None \
                    and time.monotonic() < deadline:
                self.interrupts.check()

    def _stop_all(self) -> None:
        """Terminate what still runs (SIGTERM, then SIGKILL after 3 s) and close the logs."""
        for child in self.children:
            if child.poll() is None:
                child.proc.terminate()
        deadline = time.monotonic() + 3.0
        for child in self.children:
            if child.wait(max(0.0, deadline - time.monotonic())) is None:
                child.proc.kill()
                child.wait(30.0)
            child.log_file.close()
        for server in self.fork_servers.values():
            server.close()
        self.fork_servers.clear()
