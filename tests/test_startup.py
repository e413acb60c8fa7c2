"""Start-up that scales: the env's and the hub's waits time out on no progress, naming who is missing."""
from __future__ import annotations

import threading

import pytest

from env.process import EnvProcess
from hub.process import HubProcess
from spec.errors import MtlplanError
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario
from test_faults_fuzz import CaptureTransport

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
