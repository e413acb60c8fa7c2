"""Bad commands: exit code 2 and one clear sentence each, checked on the real command line."""
from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from deploy.launcher import free_port
from spec.keys import Keys
from spec.messages import InjectAnswer
from spec.scenario import default_scenario_path, load_scenario
from spec.transport import ZenohTransport, build_config
from spec.wire import InjectCommand, RegionsUpdate, decode, encode

pytestmark = pytest.mark.slow
MTLPLAN = [sys.executable, "-m", "deploy.cli"]
#: the same with Ctrl-C at its default: a shell starts background jobs (``cmd &``, nohup) with SIGINT
#: ignored, every child inherits that, and Python keeps an inherited ignore (the test's SIGINT was lost)
MTLPLAN_WITH_CTRL_C = [sys.executable, "-c", "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
                       "os.execv(sys.argv[1], sys.argv[1:])", *MTLPLAN]
DEFAULT = default_scenario_path()


def run_all(commands: list[list[str]], cwd: Path) -> list[subprocess.CompletedProcess]:
    """Run the commands side by side (each is mostly interpreter start-up)."""
    procs = [subprocess.Popen([*MTLPLAN, *c], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for c in commands]
    done = []
    for proc, command in zip(procs, commands):
        out, err = proc.communicate(timeout=60)
        done.append(subprocess.CompletedProcess(command, proc.returncode, out, err))
    return done


def assert_one_sentence(result: subprocess.CompletedProcess, *phrases: str) -> None:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, (result.args, result.returncode, result.stderr)
    assert len(lines) == 1 and lines[0].startswith("mtlplan: error: "), result.stderr
    assert "Traceback" not in result.stderr and all(p in lines[0] for p in phrases), (lines[0], phrases)


def test_bad_scenarios_and_agent_ids(tmp_path):
    text = DEFAULT.read_text()
    unknown_key = tmp_path / "unknown_key.toml"
    unknown_key.write_text(text.replace("rho = 0.31", "rho = 0.31\nrhoo = 0.1"))
    duplicate = tmp_path / "duplicate.toml"
    duplicate.write_text(text.replace('id = "2"', 'id = "1"'))
    results = run_all([
        ["run", str(unknown_key), "--out", str(tmp_path / "never")],
        ["hub", str(duplicate)],
        ["agent", "--id", "9"],
    ], tmp_path)
    assert_one_sentence(results[0], "unknown_key.toml", "rhoo", "unknown key")
    assert_one_sentence(results[1], "duplicate.toml", "duplicate agent id '1'")
    assert_one_sentence(results[2], "unknown agent '9'", "known: 1, 2, 3")
    assert not (tmp_path / "never").exists() and not (tmp_path / "runs").exists()


def test_conflicting_ports(tmp_path):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
    try:
        results = run_all([["router", "--listen", endpoint, "--no-multicast-scouting"],
                           ["hub", "--listen", endpoint, "--no-multicast-scouting"]], tmp_path)
    finally:
        taken.close()
    for result in results:
        assert_one_sentence(result, f"cannot listen on {endpoint}", "already in use")


def test_inject_checks_before_connecting_and_reports_the_envs_verdict(tmp_path):
    scenario = load_scenario(DEFAULT)
    keys = Keys("cmdtest")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    regions = encode(RegionsUpdate(3, 1.5, 0, scenario.regions, "initial"))
    received: list[InjectCommand] = []

    def env_answer(_key: str, payload: bytes, reply) -> None:  # an environment that is running
        command = decode(payload, InjectCommand)
        received.append(command)
        known = command.region in scenario.regions
        reply(encode(InjectAnswer(known, "applied at step 3" if known else f"no region {command.region!r}",
                                  1 if known else 0)))

    common = ["--run", keys.run, "--connect", endpoint, "--mode", "client", "--no-multicast-scouting"]
    with ZenohTransport(build_config(listen=[endpoint], mode="router", multicast_scouting=False)) as env:
        env.queryable(keys.regions, lambda _key: regions)
        env.responder(keys.inject, env_answer)
        results = run_all([
            ["inject", "move", "wp9", "--to", "0", "0", *common],
            ["inject", "remove", "nowhere", *common],
            ["inject", "move", "wp1", "--to", "3", "3.5", *common],
            ["inject", "remove", "wp1", *common[:1], "nobody", *common[2:], "--timeout", "2"],
        ], tmp_path)
    results += run_all([  # refused before any connection: no router needed
        ["inject", "add", "bad!name", "--box", "0", "1", "0", "1", *common],
        ["inject", "move", "wp2", "--to", "1e308", "1e308", *common],
        ["inject", "remove", "wp1", "--to", "1", "1", *common],
        ["inject", "remove", "wp1"],  # no flags: the newest run under ./runs, and there is none
    ], tmp_path)
    assert_one_sentence(results[0], "inject move", "unknown region 'wp9'", "known: goal, unsafe, wp1, wp2")
    assert_one_sentence(results[1], "inject remove nowhere: rejected", "no region 'nowhere'")
    assert results[2].returncode == 0 and "applied: move wp1" in results[2].stdout, results[2].stderr
    assert_one_sentence(results[3], "no environment of run 'nobody' answered")
    assert_one_sentence(results[4], "'bad!name' is not a region name")
    assert_one_sentence(results[5], "coordinate 1e+308 is not a finite number")
    assert_one_sentence(results[6], "inject remove: takes no --to")
    assert_one_sentence(results[7], "no run started from this folder")
    assert sorted((c.kind, c.region) for c in received) == [("move", "wp1"), ("remove", "nowhere")]


def _stderr_lines(proc: subprocess.Popen) -> queue.Queue[str]:
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stderr], daemon=True).start()
    return lines


def test_a_client_without_its_router_says_so_and_a_signal_stops_it_at_once(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens there
    proc = subprocess.Popen([*MTLPLAN, "inject", "remove", "wp1", "--run", "x", "-e", endpoint, "-m", "client"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = _stderr_lines(proc)
        first = lines.get(timeout=120)  # start-up on a loaded machine; then within ~1 s of trying
        assert f"no zenoh router answers at {endpoint} yet" in first and "still trying" in first, first
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 143
        rest = "".join(iter(lambda: lines.get(timeout=5), "mtlplan: stopped by SIGTERM\n"))
        assert "Traceback" not in rest
    finally:
        proc.kill()


def _wait_until_caught(pid: int, sig: int, timeout_s: float = 60.0) -> None:
    """Until process ``pid`` has a handler for ``sig`` (Linux: the SigCgt mask of /proc/PID/status)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = Path(f"/proc/{pid}/status").read_text()
        caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
        if caught >> (sig - 1) & 1:
            return
        time.sleep(0.005)
    raise AssertionError(f"process {pid} installed no handler for signal {sig} within {timeout_s} s")


@pytest.mark.parametrize("sig, code, line", [(signal.SIGINT, 130, "mtlplan: interrupted"),
                                             (signal.SIGTERM, 143, "mtlplan: stopped by SIGTERM")])
def test_a_signal_during_start_up_ends_the_run_with_one_line(tmp_path, sig, code, line):
    proc = subprocess.Popen([*MTLPLAN_WITH_CTRL_C, "run", "--out", str(tmp_path / "out")], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_until_caught(proc.pid, signal.SIGTERM)  # the CLI's first act (same pid after the exec); imports follow
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err and err.strip().splitlines()[-1] == line, err
