"""The whole runtime (env, hub, agents, recorder) over the in-memory transport, in threads."""
import threading
import time

import numpy as np

from agent.core import AgentCore
from agent.process import AgentProcess
from deploy.launcher import Recorder, timed_robustness
from env.process import EnvProcess
from hub.process import HubProcess
from spec.geometry import Polytope
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario
from spec.semantics import robustness
from spec.transport import MemoryBus, MemoryTransport
from spec.wire import InjectCommand, encode

SCENARIO = load_scenario(default_scenario_path())


def run_in_memory(scenario, inject_at_step=None, inject=None, timeout_s=240.0):
    bus = MemoryBus()
    run = "mem"
    recorder = Recorder(Keys(run), scenario)
    observer = MemoryTransport(bus)
    recorder.attach(observer)
    threads = []
    errors = []

    def start(target):
        def body():
            try:
                target()
            except Exception as exc:  # surfaced by the test
                errors.append(exc)
        thread = threading.Thread(target=body, daemon=True)
        thread.start()
        threads.append(thread)

    transports = [MemoryTransport(bus) for _ in range(len(scenario.agents) + 2)]
    start(HubProcess(transports[0], run, scenario).run)
    for transport, agent in zip(transports[2:], scenario.agents):
        start(AgentProcess(transport, run, scenario, agent.id, AgentCore.from_scenario(run, scenario, agent.id)).run)
    env = EnvProcess(transports[1], run, scenario)
    start(env.run)
    deadline = time.monotonic() + timeout_s
    while threads[-1].is_alive() and time.monotonic() < deadline:
        if inject is not None and recorder.latest_step() >= inject_at_step:
            observer.publish(Keys(run).env_cmd, encode(inject))
            inject = None
        time.sleep(0.02)
    for thread in threads:
        thread.join(timeout=10)
    bus.flush()
    assert not errors, errors
    assert not any(t.is_alive() for t in threads), "a process did not finish"
    record = recorder.build([], {"clock": "lockstep"})
    for t in transports + [observer]:
        t.close()
    bus.stop()
    return record, env.counters


def regions_history(record):
    return [(h["step"], {n: Polytope.from_dict(p) for n, p in h["regions"].items()}) for h in record["regions_history"]]


def test_default_scenario_end_to_end_satisfies_every_spec_with_the_scripted_changes():
    record, counters = run_in_memory(SCENARIO)
    assert record["runtime"]["complete"] and counters.controls_missed == 0 and counters.malformed == 0
    history = regions_history(record)
    assert [s for s, _ in history] == [0, 12, 15]  # wp1 moves at 6 s, block appears at 7.5 s
    outputs = {a: np.array(d["outputs"]) for a, d in record["agents"].items()}
    for agent in SCENARIO.agents:
        assert len(outputs[agent.id]) == SCENARIO.horizon + 1
        assert timed_robustness(agent.formula, outputs[agent.id], history) >= 0
    assert timed_robustness(SCENARIO.group_formula, outputs, history) >= 0
    # the group task is met at the moved wp1: on the final regions too
    assert robustness(SCENARIO.group_formula, outputs, history[-1][1]) >= 0
    assert record["min_separation"] >= SCENARIO.safety_radius
    changes = [e for e in record["events"] if e["kind"] == "regions_changed"]
    assert [(e["step"], e["cause"]) for e in changes] == [(12, "scripted move wp1"), (15, "scripted add block")]
    assert all(e["steps_to_feasible"] is not None and e["steps_to_feasible"] >= 0 for e in changes)
    latencies = [v for values in record["latencies"].values() for v in values]
    assert all(v is not None and 0 < v < 30 for v in latencies)


def test_an_injected_unsafe_block_is_avoided_from_the_step_it_arrives():
    # `block` does not exist until 7.5 s; inject it early right across agent 2's cheapest path
    early = Polytope.box([-6.0, -0.5], [-4.5, 1.5])
    record, counters = run_in_memory(SCENARIO, inject_at_step=2,
                                     inject=InjectCommand("add", "block", early, source="test"))
    assert counters.injects_applied == 1
    change = next(e for e in record["events"] if e["kind"] == "regions_changed" and e["cause"] == "test add block")
    step = change["step"]
    assert 2 <= step < 12 and change["steps_to_feasible"] is not None
    history = regions_history(record)
    for agent in SCENARIO.agents:
        outputs = np.array(record["agents"][agent.id]["outputs"])
        assert timed_robustness(agent.formula, outputs, history) >= 0
        assert not early.contains(outputs[step:12]).any()


def test_inject_naming_no_region_is_ignored_and_counted():
    record, counters = run_in_memory(SCENARIO, inject_at_step=2,
                                     inject=InjectCommand("remove", "nowhere", None, source="test"))
    assert counters.injects_rejected == 1 and counters.injects_applied == 0
    assert [h["step"] for h in record["regions_history"]] == [0, 12, 15]
