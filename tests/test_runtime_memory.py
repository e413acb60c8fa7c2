"""The whole runtime (env, hub, agents, recorder) over the in-memory transport, in threads."""
import threading
import time

import msgpack
import numpy as np

from agent.core import AgentCore
from agent.process import AgentProcess
from deploy.launcher import Recorder
from env.process import EnvProcess
from hub.process import HubProcess
from spec.geometry import Polytope
from spec.keys import Keys
from spec.messages import HubCommand, Replan
from spec.scenario import default_scenario_path, load_scenario
from spec.semantics import critical_over_time, robustness
from spec.transport import MemoryBus, MemoryTransport
from spec.wire import AgentState, Control, InjectCommand, encode

SCENARIO = load_scenario(default_scenario_path())


def run_in_memory(scenario, inject_at_step=None, inject=None, timeout_s=240.0, noise=None, clock="lockstep"):
    bus = MemoryBus()
    run = "mem"
    processes.clear()
    recorder = Recorder(Keys(run), scenario)
    observer = MemoryTransport(bus)
    recorder.attach(observer)
    threads = []
    errors = []

    def start(target):
        def body():
            try:
                target()
            except Exception as exc:  # noqa: BLE001 - surfaced by the test
                errors.append(exc)
        thread = threading.Thread(target=body, daemon=True)
        thread.start()
        threads.append(thread)

    transports = [MemoryTransport(bus) for _ in range(len(scenario.agents) + 2)]
    hub = HubProcess(transports[0], run, scenario, clock)
    start(hub.run)
    agents = [AgentProcess(transport, run, scenario, agent.id, AgentCore.from_scenario(run, scenario, agent.id), clock)
              for transport, agent in zip(transports[2:], scenario.agents)]
    for agent in agents:
        start(agent.run)
    env = EnvProcess(transports[1], run, scenario, clock)
    start(env.run)
    deadline = time.monotonic() + timeout_s
    while threads[-1].is_alive() and time.monotonic() < deadline and not errors:
        if inject is not None and recorder.latest_step() >= inject_at_step:
            observer.publish(Keys(run).env_cmd, encode(inject))
            inject = None
        if noise is not None and recorder.latest_step() >= 1:
            for key, payload in noise(Keys(run)):
                observer.publish(key, payload)
            noise = None
        time.sleep(0.02)
    assert not errors, errors
    for thread in threads:
        thread.join(timeout=10)
    bus.flush()
    assert not any(t.is_alive() for t in threads), "a process did not finish"
    record = recorder.build([], {"clock": clock})
    for t in transports + [observer]:
        t.close()
    bus.stop()
    processes.update(hub=hub, agents=agents)
    return record, env.counters


processes: dict = {}  # the last run's hub and agent process objects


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
        assert critical_over_time(agent.formula, outputs[agent.id], history).value >= 0
    assert critical_over_time(SCENARIO.group_formula, outputs, history).value >= 0
    # the group task is met at the moved wp1: on the final regions too
    assert robustness(SCENARIO.group_formula, outputs, history[-1][1]) >= 0
    assert record["min_separation"] >= SCENARIO.safety_radius
    changes = [e for e in record["events"] if e["kind"] == "regions_changed"]
    assert [(e["step"], e["cause"]) for e in changes] == [(12, "scripted move wp1"), (15, "scripted add block")]
    assert all(e["steps_to_feasible"] is not None and e["steps_to_feasible"] >= 0 for e in changes)
    latencies = [v for values in record["latencies"].values() for v in values]
    assert all(v is not None and 0 < v < 30 for v in latencies)


def test_realtime_releases_the_replan_from_the_measured_start_and_counts_every_round():
    """Regression: on the real-time clock the hub re-plans from the measured step 0 after the open-loop plan;
    that cycle's status was never published (one status per step), so every robot executed step 1 on the
    open-loop plan, recorded as a missed deadline and a fallback, and its rounds were missing from the record."""
    scenario = load_scenario(default_scenario_path().parent / "phi1.toml")
    record, counters = run_in_memory(scenario, clock="realtime")
    assert record["runtime"]["complete"] and counters.malformed == 0
    first = [e for e in record["events"] if e["step"] <= 1 and e["kind"] in ("deadline_missed", "fallback")]
    assert not first, first
    hub = processes["hub"]
    assert sum(h["rounds"] for h in record["hub"]) == hub.work.rounds == hub.core.total_rounds
    assert record["hub"][0]["step"] == 0 and record["hub"][0]["rounds"] >= 2  # open loop and the re-plan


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
        assert critical_over_time(agent.formula, outputs, history).value >= 0
        assert not early.contains(outputs[step:12]).any()


def test_inject_naming_no_region_is_ignored_and_counted():
    record, counters = run_in_memory(SCENARIO, inject_at_step=2,
                                     inject=InjectCommand("remove", "nowhere", None, source="test"))
    assert counters.injects_rejected == 1 and counters.injects_applied == 0
    assert [h["step"] for h in record["regions_history"]] == [0, 12, 15]


def garbage(keys):
    """Random bytes, wrong versions, wrong types and messages of strangers on every subscribed key."""
    rng = np.random.default_rng(5)
    targets = [keys.state("1"), keys.regions, keys.control("1"), keys.plan("1"), keys.hub_cmd("1"),
               keys.hub_status, keys.env_cmd, keys.state("ghost"), keys.control("ghost")]
    for key in targets:
        for _ in range(40):
            yield key, rng.bytes(int(rng.integers(0, 200)))
        yield key, msgpack.packb({"v": 2, "type": "AgentState", "body": {}})
        yield key, encode(AgentState("ghost", 1, 0.5, (0.0, 0.0, 0.0), 0.0))
        yield key, msgpack.packb({"v": 1, "type": "AgentState", "body": {"agent": "1", "step": 0, "time": 0.0,
                                  "pose": [float("nan"), 0, 0], "speed": 0, "revision": 0, "touching": []}})
    stranger = HubCommand("other-run", "1", 1, (Replan(0),))
    yield keys.hub_cmd("1"), encode(stranger)
    yield keys.control("ghost"), encode(Control("ghost", 1, 1, (0.0, 0.0), ((0.0, 0.0),), 0.0))


def test_bad_payloads_on_every_key_are_dropped_and_the_run_goes_on():
    record, counters = run_in_memory(SCENARIO, noise=garbage)
    assert record["runtime"]["complete"]
    assert all(a["satisfied"] for a in record["agents"].values()) and record["group"]["satisfied"]
    assert counters.malformed > 100 and processes["hub"].malformed > 50
    assert processes["agents"][0].malformed > 100
    assert record["runtime"]["malformed_dropped"] > 300  # the recorder listens to everything
