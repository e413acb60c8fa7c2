"""Start-up that scales: the env's and the hub's waits time out on no progress, naming who is missing."""
from __future__ import annotations

import threading
from pathlib import Path

import pytest
from test_faults_fuzz import CaptureTransport

from env.process import EnvProcess
from hub.process import HubProcess
from spec.errors import MtlplanError
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario

RUN = "startup-test"
KEYS = Keys(RUN)
SCENARIO = load_scenario(default_scenario_path())


def run_in_thread(target) -> tuple[threading.Thread, list[BaseException]]:
    errors: list[BaseException] = []

    def body() -> None:
        try:
            target()
        except BaseException as exc:  # noqa: BLE001 - the test looks at it
            errors.append(exc)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread, errors


def test_env_names_the_agents_that_never_planned():
    """Everyone is up, one agent's plan went by, then nothing: the env gives up naming the other two."""
    transport = CaptureTransport()
    env = EnvProcess(transport, RUN, SCENARIO, start_timeout_s=1.0)
    thread, errors = run_in_thread(env.run)
    transport.wait_for(lambda: KEYS.alive("env", "env") in transport.tokens)
    for agent in SCENARIO.agent_ids:
        transport.token(KEYS.alive("agent", agent), True)
    transport.token(KEYS.alive("hub", "hub"), True)
    transport.wait_for(lambda: transport.callbacks(KEYS.plan(SCENARIO.agent_ids[0])))  # the env watches plans now
    transport.deliver(KEYS.plan(SCENARIO.agent_ids[0]), b"a report (only its key is read)")
    thread.join(timeout=60)
    assert not thread.is_alive()
    (error,) = errors
    assert isinstance(error, MtlplanError)
    others = ", ".join(SCENARIO.agent_ids[1:])
    assert f"no plan yet from agents {others}" in str(error), error


def test_the_wait_for_the_team_counts_from_the_last_arrival_and_names_the_missing():
    transport = CaptureTransport()
    hub = HubProcess(transport, RUN, SCENARIO, start_timeout_s=1.0)
    thread, errors = run_in_thread(hub.run)
    transport.wait_for(lambda: KEYS.alive("hub", "hub") in transport.tokens)
    for agent in SCENARIO.agent_ids[:-1]:
        transport.token(KEYS.alive("agent", agent), True)
    thread.join(timeout=60)
    assert not thread.is_alive()
    (error,) = errors
    assert f"waiting for agents {SCENARIO.agent_ids[-1]}: none came up for 1 s" in str(error), error
    env = EnvProcess(CaptureTransport(), RUN, SCENARIO, start_timeout_s=1.0)
    with pytest.raises(MtlplanError, match=r"waiting for 1, 2, 3, hub: nobody new came up for 1 s"):
        env._wait_for_team()


def test_a_process_that_said_goodbye_late_was_not_lost_unless_it_came_back(monkeypatch):
    """Final counts seconds behind the token's loss (a loaded machine) mean a normal end; after a
    re-join, the earlier loss was real."""
    import numpy as np

    import deploy.record
    from deploy.record import Recorder
    from spec.health import ProcessStats

    clock = [100.0]
    monkeypatch.setattr(deploy.record.time, "monotonic", lambda: clock[0])
    recorder = Recorder(KEYS, SCENARIO)
    for log_ in recorder.agents.values():
        log_.states[0] = np.zeros(4)  # the run has started: step 0 is out
    recorder._on_alive(KEYS.alive("agent", "1"), False)
    clock[0] += 8.0
    recorder._stats(ProcessStats("agent", "1", 11, 0, {}, True))
    recorder._on_alive(KEYS.alive("agent", "2"), False)
    recorder._on_alive(KEYS.alive("agent", "2"), True)  # restarted
    recorder._stats(ProcessStats("agent", "2", 12, 0, {}, True))
    kinds = [(e["kind"], e.get("agent")) for e in recorder.events]
    assert kinds == [("agent_lost", "2"), ("agent_joined", "2")]


def test_a_lockstep_step_waits_for_its_controls_while_hub_rounds_go_on():
    """Regression (generate --agents 24): a step whose hub rounds took longer than the step time-out had every
    robot coast for 120 s, three steps in a row; the time-out now counts from the last plan report, and
    while the hub and every agent are alive (a slow re-plan, nobody gone) lockstep waits on."""
    from spec.wire import AgentState, HubStatus, decode, encode

    transport = CaptureTransport()
    env = EnvProcess(transport, RUN, SCENARIO, start_timeout_s=0.5, step_timeout_s=0.5)
    _thread, errors = run_in_thread(env.run)
    transport.wait_for(lambda: KEYS.alive("env", "env") in transport.tokens)
    for agent in SCENARIO.agent_ids:
        transport.token(KEYS.alive("agent", agent), True)
    transport.token(KEYS.alive("hub", "hub"), True)
    transport.wait_for(lambda: transport.callbacks(KEYS.hub_status))
    for agent in SCENARIO.agent_ids:  # every agent has planned; the open-loop plan then takes long (100 agents)
        transport.deliver(KEYS.plan(agent), b"a report (only its key is read)")
    threading.Event().wait(1.2)
    assert not errors, errors  # nobody is missing: the env waits on instead of giving up (and being restarted)
    transport.deliver(KEYS.hub_status, encode(HubStatus(0, 0.1, {}, 1, True, "satisfied")))
    state_keys = {KEYS.state(a) for a in SCENARIO.agent_ids}
    published_steps = lambda: {decode(p, AgentState).step for key, p in list(transport.published)  # noqa: E731
                               if key in state_keys}
    transport.wait_for(lambda: 0 in published_steps())
    for _ in range(15):  # 1.5 s of hub rounds, three time-outs long: the env still waits for step 0's controls
        transport.deliver(KEYS.plan(SCENARIO.agent_ids[0]), b"a report (only its key is read)")
        threading.Event().wait(0.1)
        assert 1 not in published_steps() and not errors
    threading.Event().wait(1.0)  # no report for two time-outs, but the hub and every agent are alive: it waits
    assert 1 not in published_steps() and not errors
    transport.token(KEYS.alive("hub", "hub"), False)  # the hub is gone: it gives up on the controls at last
    transport.wait_for(lambda: 1 in published_steps())
    assert env.counters.controls_missed == len(SCENARIO.agent_ids)  # (the daemon thread coasts on to the end)


def _stat(pid: int) -> list[str]:
    text = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    return text[text.rindex(")") + 2:].split()  # state ppid pgrp session ...


def test_agents_forked_by_the_fork_server_are_the_launchers_children(tmp_path):
    """A forked agent is this process's child (its exit code and a SIGKILL are seen by waiting for it, as for
    an exec'd one), leads its own session, is named after its agent, writes to its log, and runs ``mtlplan``
    with its arguments (here: a client that finds no router and keeps trying, then a scenario that does
    not exist, which exits 2)."""
    import os
    import signal
    import time

    from deploy.forkserver import ForkServer

    server = ForkServer(tmp_path / "server.log")
    try:
        waiting_log, failing_log = tmp_path / "waiting.log", tmp_path / "failing.log"
        waiting = server.spawn(["agent", str(default_scenario_path()), "--id", "2", "--run", RUN, "--mode",
                                "client", "--connect", "tcp/127.0.0.1:9", "--no-multicast-scouting"], waiting_log)
        failing = server.spawn(["agent", str(tmp_path / "none.toml"), "--id", "1"], failing_log)
        deadline = time.monotonic() + 60
        while failing.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert failing.returncode == 2
        assert "none.toml" in failing_log.read_text()
        _state, ppid, _group, session = _stat(waiting.pid)[:4]
        assert int(ppid) == os.getpid() and int(session) == waiting.pid
        assert Path(f"/proc/{waiting.pid}/comm").read_text().strip() == "agent-2"
        while "no zenoh router answers" not in waiting_log.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)  # it runs the agent command: its client is trying to reach the router
        assert waiting.poll() is None
        os.kill(waiting.pid, signal.SIGKILL)
        while waiting.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert waiting.returncode == -signal.SIGKILL
    finally:
        server.close()
    assert server.proc.returncode == 0  # it ends when its stdin does
