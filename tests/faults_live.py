"""Helpers for the fault tests that drive a real ``mtlplan run`` (processes over zenoh on loopback)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from deploy.rundir import read_process_info, read_run_info
from spec.geometry import Polytope
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario
from spec.semantics import critical_over_time
from spec.transport import ZenohTransport, build_config

MTLPLAN = [sys.executable, "-m", "deploy.cli"]
SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
DEFAULT = load_scenario(default_scenario_path())


def children_of(pid: int) -> dict[int, str]:
    """``{pid: command line}`` of the live direct children of ``pid`` (Linux ``/proc``)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            found[int(entry.name)] = cmdline
    return found


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


class LiveRun:
    """``mtlplan run ARGS`` in the background: its output lines, its children, a zenoh session of our own."""

    def __init__(self, *args: str, cwd: Path) -> None:
        self.proc = subprocess.Popen([*MTLPLAN, "run", *args], cwd=cwd, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []
        self.errors: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, self.lines), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, self.errors), daemon=True).start()
        header = self.wait_for_line(r"run (\S+): .* zenoh router on (\S+)", timeout_s=60)
        self.run, self.endpoint = header.groups()
        self.info = None if "--open" in args else read_run_info(
            cwd / self.wait_for_line(r"join it with the credential in (\S+)/connection.json", timeout_s=10)[1])
        self.keys = Keys(self.run)
        self._session: ZenohTransport | None = None

    @staticmethod
    def _read(stream, sink: list[str]) -> None:
        for line in stream:
            sink.append(line.rstrip("\n"))

    def wait_for_line(self, pattern: str, timeout_s: float = 120.0) -> re.Match:
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            while seen < len(self.lines):
                found = re.search(pattern, self.lines[seen])
                seen += 1
                if found:
                    return found
            assert self.proc.poll() is None or seen < len(self.lines), (
                f"run ended before {pattern!r}:\n" + "\n".join(self.lines + self.errors))
            time.sleep(0.02)
        raise AssertionError(f"no line matching {pattern!r} within {timeout_s} s:\n" + "\n".join(self.lines))

    def wait_for_step(self, step: int, timeout_s: float = 120.0) -> None:
        self.wait_for_line(rf"^step +({step}|{step + 1}|{step + 2})/", timeout_s)

    def children(self) -> dict[int, str]:
        return children_of(self.proc.pid)

    def child(self, role: str, ident: str | None = None) -> int:
        """Pid of the live child running ``mtlplan ROLE`` (``--id IDENT`` for agents)."""
        for pid, cmd in self.children().items():
            if f" {role} " in cmd and (ident is None or f"--id {ident} " in cmd):
                return pid
        raise AssertionError(f"no live {role} {ident or ''} child")

    def command_of(self, pid: int) -> list[str]:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")[:-1]

    def session(self, process: bool = False) -> ZenohTransport:
        """A client session on the run's router (closed by :meth:`finish`): with the user credential of
        ``connection.json`` (read-only but for injects), or with ``process`` the run's process credential."""
        if self._session is None:
            info = self.info and (read_process_info(self.info.folder) if process else self.info)
            self._session = ZenohTransport(info.zenoh_config() if info else build_config(
                connect=[self.endpoint], mode="client", multicast_scouting=False))
        return self._session

    def finish(self, timeout_s: float = 180.0) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            if self._session is not None:
                self._session.close()

    def stop(self, sig: int) -> None:
        os.kill(self.proc.pid, sig)


def record_of(out: Path) -> dict:
    return json.loads((out / "record.json").read_text())


def events(record: dict, kind: str) -> list[dict]:
    return [e for e in record["events"] if e["kind"] == kind]


def respawn(command: list[str], cwd: Path, log: Path) -> subprocess.Popen:
    """Start a killed child's command again, as the fault drills do (its own session, like the launcher)."""
    return subprocess.Popen(command, cwd=cwd, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)


def check_record(out: Path) -> dict:
    """The record of a default-scenario run in ``out``: every spec and the group hold on the executed outputs
    over the regions as they changed, one process per role, every process ended with 0."""
    record = json.loads((out / "record.json").read_text())
    assert (out / "paths.png").stat().st_size > 10_000
    history = [(h["step"], {n: Polytope.from_dict(p) for n, p in h["regions"].items()})
               for h in record["regions_history"]]
    outputs = {a: np.array(d["outputs"]) for a, d in record["agents"].items()}
    assert set(outputs) == set(DEFAULT.agent_ids)
    for agent in DEFAULT.agents:
        assert outputs[agent.id].shape == (DEFAULT.horizon + 1, 2)
        assert critical_over_time(agent.formula, outputs[agent.id], history).value >= 0, agent.id
    assert critical_over_time(DEFAULT.group_formula, outputs, history).value >= 0
    roles = sorted(p["role"] for p in record["processes"])
    assert roles == ["agent"] * len(DEFAULT.agents) + ["env", "hub"]
    assert len({p["pid"] for p in record["processes"]}) == len(roles)
    assert all(p["returncode"] == 0 for p in record["processes"])
    peaks = {(p["role"], p["id"]): p["max_rss_mb"] for p in record["processes"]}
    assert all(isinstance(mb, float) and 10 < mb < 1000 for mb in peaks.values()), peaks  # each its own, not 0
    assert all(mb < 90 for (role, _), mb in peaks.items() if role == "agent"), peaks  # lean agents (issue 13)
    return record
