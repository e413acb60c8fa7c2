"""Hub, env and router in one Linux network namespace, the agents in another, joined by a veth pair.

The agents' side also runs ``mtlplan record`` (a fleet's record, written by a process on another host than
the env): it learns the scenario from the run, and its record passes the checks a `mtlplan run` record does.
"""
import os
import shutil
import subprocess
import sys

import pytest
from faults_live import check_record

from deploy.record_check import check_run
from spec.scenario import default_scenario_path, load_scenario

pytestmark = pytest.mark.slow
SCENARIO = load_scenario(default_scenario_path())
SUFFIX = str(os.getpid() % 100000)
NS_A, NS_B = f"mtlA{SUFFIX}", f"mtlB{SUFFIX}"
VETH_A, VETH_B = f"mva{SUFFIX}", f"mvb{SUFFIX}"
ADDR_A, ADDR_B = "10.231.7.1", "10.231.7.2"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False)


@pytest.fixture
def namespaces():
    if shutil.which("ip") is None:
        pytest.skip("network-namespace test skipped: the `ip` tool (iproute2) is not installed")
    made = _ip("netns", "add", NS_A)
    if made.returncode != 0:
        pytest.skip(f"network-namespace test skipped: cannot create a namespace ({made.stderr.strip()})")
    try:
        steps = [
            ("netns", "add", NS_B),
            ("link", "add", VETH_A, "type", "veth", "peer", "name", VETH_B),
            ("link", "set", VETH_A, "netns", NS_A),
            ("link", "set", VETH_B, "netns", NS_B),
            ("-n", NS_A, "addr", "add", f"{ADDR_A}/24", "dev", VETH_A),
            ("-n", NS_B, "addr", "add", f"{ADDR_B}/24", "dev", VETH_B),
            ("-n", NS_A, "link", "set", VETH_A, "up"),
            ("-n", NS_B, "link", "set", VETH_B, "up"),
            ("-n", NS_A, "link", "set", "lo", "up"),
            ("-n", NS_B, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                pytest.skip(f"network-namespace test skipped: `ip {' '.join(step)}` failed ({done.stderr.strip()})")
        yield
    finally:
        _ip("netns", "del", NS_A)
        _ip("netns", "del", NS_B)


def _start(ns: str, *argv: str) -> subprocess.Popen:
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "deploy.cli", *argv]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_agents_in_another_namespace_over_a_veth_pair_and_a_record_from_there(namespaces, tmp_path):
    endpoint = f"tcp/{ADDR_A}:7447"
    client = ["--run", "netns", "--mode", "client", "--connect", endpoint, "--no-multicast-scouting"]
    scenario = str(default_scenario_path())
    router = _start(NS_A, "router", "--listen", endpoint, "--no-multicast-scouting")
    procs = []
    recorder = None
    try:
        recorder = _start(NS_B, "record", "--out", str(tmp_path / "record"), *client)  # no scenario: from the env
        procs.append(_start(NS_A, "hub", scenario, *client))
        procs += [_start(NS_B, "agent", scenario, "--id", a, *client) for a in SCENARIO.agent_ids]
        env = _start(NS_A, "env", scenario, *client)
        procs.append(env)
        out, _ = env.communicate(timeout=240)
        assert env.returncode == 0, out
        assert f"env: {SCENARIO.horizon} steps, 0 missing controls, 0 malformed" in out
        for proc in procs[:-1]:
            text, _ = proc.communicate(timeout=30)
            assert proc.returncode == 0, text
        said, _ = recorder.communicate(timeout=60)
        assert recorder.returncode == 0, said
        assert f"step {SCENARIO.horizon:3d}/{SCENARIO.horizon}" in said and "run satisfied" in said
        record = check_record(tmp_path / "record")  # the checks of a `mtlplan run` record
        assert check_run(tmp_path / "record") == []  # and the independent checker's
        assert record["runtime"]["joined"]["recorded_from_step"] == 0 and record["runtime"]["complete"]
        assert record["verdict"]["satisfied"] and not record["runtime"]["crashed"]
    finally:
        for proc in [*procs, *([recorder] if recorder is not None else []), router]:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()


@pytest.mark.parametrize("forked", [False, True])
def test_the_launcher_runs_every_second_agent_on_a_second_host(tmp_path, monkeypatch, forked):
    """``bench scale --hosts 2``'s launcher: the named agents run in another network namespace (their
    ``/proc/PID/ns/net`` differs from the launcher's, the others' does not), reach the router over the veth
    pair, and the run ends satisfied with the namespace gone afterwards; so too when the agents are forked
    (a large team's start: one fork server per host)."""
    import deploy.launcher
    from deploy.forkserver import ForkedProcess
    from deploy.hosts import SecondHost
    from deploy.launcher import Launcher

    monkeypatch.setattr(deploy.launcher, "FORK_SERVER_MIN_AGENTS", len(SCENARIO.agents) if forked else 1000)

    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("second-host test skipped: needs root and the `ip` tool")
    remote = SCENARIO.agent_ids[1::2]
    namespaces_seen: dict[str, str] = {}

    def look(launcher: Launcher, _recorder: object) -> None:
        for child in launcher.children:
            if child.role == "agent" and child.proc.poll() is None and child.ident not in namespaces_seen:
                namespaces_seen[child.ident] = os.readlink(f"/proc/{child.proc.pid}/ns/net")
                assert isinstance(child.proc, ForkedProcess) == forked

    with SecondHost() as host:
        launcher = Launcher(SCENARIO, default_scenario_path(), tmp_path, quiet=True, timeout_s=240,
                            on_tick=look, second_host=host, remote_agents=remote)
        record = launcher.run()
        assert launcher.endpoint.startswith(f"tcp/{host.address}:")
        namespace = host.namespace
    here = os.readlink("/proc/self/ns/net")
    assert set(namespaces_seen) == set(SCENARIO.agent_ids)
    assert {a for a, ns in namespaces_seen.items() if ns != here} == set(remote)
    assert record["verdict"]["satisfied"] and record["runtime"]["complete"] and not record["runtime"]["crashed"]
    assert namespace not in _ip("netns", "list").stdout
