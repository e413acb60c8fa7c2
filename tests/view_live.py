"""A real ``mtlplan run`` in a subprocess for the client and view tests: start it, find it, stop it."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

#: two robots, a real-time horizon long enough to act on a loaded machine (the tests stop the run when done),
#: wp1 to avoid (moving it makes robot 1 re-plan)
SCENARIO = """
name = "watch2"
dt = 0.5
horizon = 40.0
rho = 0.05
safety_radius = 0.3
workspace = { x = [-10.0, 10.0], y = [-5.0, 5.0] }
[regions.goal]
box = { x = [6.0, 9.0], y = [-1.5, 1.5] }
[regions.wp1]
box = { x = [-5.0, -3.0], y = [2.5, 4.5] }
[regions.wp2]
box = { x = [3.0, 5.0], y = [-4.5, -2.5] }
[dynamics]
model = "flat_unicycle"
a_max = 2.0
v_max = 3.0
[[agents]]
id = "1"
start = [-8.0, 2.0, 0.0, 0.0]
spec = "G !wp1 & G[38,40] goal"
[[agents]]
id = "2"
start = [-8.0, -2.0, 0.0, 0.0]
spec = "G !wp2 & G[38,40] goal"
"""

START_TIMEOUT_S = 90.0


@dataclass
class LiveRun:
    """A running ``mtlplan run`` and what it printed."""

    proc: subprocess.Popen
    out: Path
    lines: list[str] = field(default_factory=list)
    changed: threading.Condition = field(default_factory=threading.Condition)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.changed:
                self.lines.append(line.rstrip("\n"))
                self.changed.notify_all()
        with self.changed:
            self.lines.append("")  # EOF marker
            self.changed.notify_all()

    def wait_line(self, pattern: str, timeout: float = START_TIMEOUT_S) -> re.Match[str]:
        """The first printed line matching ``pattern`` (waits for it); fails if the run ends first."""
        regex = re.compile(pattern)
        with self.changed:
            def found() -> re.Match[str] | bool:
                for line in self.lines:
                    if (m := regex.search(line)) is not None:
                        return m
                return bool(self.lines) and self.lines[-1] == "" and self.proc.poll() is not None

            result = self.changed.wait_for(found, timeout)
        if not isinstance(result, re.Match):
            raise AssertionError(f"run never printed /{pattern}/; it printed:\n" + "\n".join(self.lines[-30:]))
        return result

    def endpoint(self) -> tuple[str, str]:
        """(run name, router endpoint) from the launcher's first line."""
        m = self.wait_line(r"^run (\S+): .* zenoh router on (\S+)")
        return m.group(1), m.group(2)

    def stop(self, timeout: float = 30.0) -> int:
        """SIGTERM (the record is still written, marked interrupted); returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            return self.proc.wait()


def start_run(tmp_path: Path, *extra: str, scenario: str = SCENARIO) -> LiveRun:
    """``mtlplan run SCENARIO --realtime --out tmp/run EXTRA...`` with its output read on a thread."""
    path = tmp_path / "scenario.toml"
    path.write_text(scenario, encoding="utf-8")
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "run", str(path), "--realtime", "--out", str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
        start_new_session=True, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    live = LiveRun(proc, out)
    threading.Thread(target=live._read, daemon=True).start()
    return live
