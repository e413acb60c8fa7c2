"""Fuzz every subscriber in process: >= 10,000 bad payloads each, through the callbacks the processes declare.

Each process runs its real ``run()`` in a thread on a transport that records
what it declares; the test calls the declared callbacks with the payloads of
:mod:`deploy.fuzz` (all invalid by construction) and bad liveliness tokens,
then checks every one was counted as dropped, the process state is untouched,
and the process still does its job with the next valid message.
"""
from __future__ import annotations

import logging
import random
import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from agent.core import AgentCore
from agent.process import AgentProcess
from deploy.fuzz import MUTATIONS, bad_payloads, garbage, read_payloads, samples, subscribers, write_payloads
from deploy.launcher import Recorder
from env.process import EnvProcess
from env.world import initial_world
from hub.process import HubProcess
from spec.health import ProcessStats
from spec.keys import Keys
from spec.messages import HubCommand, PlanReport, Replan
from spec.scenario import default_scenario_path, load_scenario
from spec.wire import AgentState, HubStatus, RegionsUpdate, decode, encode

SCENARIO = load_scenario(default_scenario_path())
RUN = "fuzz"
KEYS = Keys(RUN)
PER_PROCESS = 10_000
BAD_TOKENS = [KEYS.alive("agent", "ghost"), KEYS.alive("hub", "evil"), KEYS.alive("env", "other"),
              KEYS.alive("agent", "99"), f"{KEYS.prefix}/alive/robot/1"]


class _Handle:
    def undeclare(self) -> None:
        pass


class CaptureTransport:
    """A transport that records declarations and publications; the test delivers samples itself."""

    def __init__(self) -> None:
        self.subscriptions: list[tuple[str, Callable]] = []
        self.alive_subscriptions: list[tuple[str, Callable]] = []
        self.queryables: dict[str, Callable] = {}
        self.tokens: list[str] = []
        self.published: list[tuple[str, bytes]] = []

    def publish(self, key, payload):
        self.published.append((key, payload))

    def subscribe(self, key_expr, callback):
        self.subscriptions.append((key_expr, callback))
        return _Handle()

    def declare_token(self, key):
        self.tokens.append(key)
        return _Handle()

    def subscribe_liveliness(self, key_expr, callback, history=True):
        self.alive_subscriptions.append((key_expr, callback))
        return _Handle()

    def queryable(self, key, handler):
        self.queryables[key] = handler
        return _Handle()

    def responder(self, key, handler):
        self.queryables[key] = handler
        return _Handle()

    def query(self, key_expr, timeout_s=1.0, payload=None):
        return []

    def wait_matching(self, key, timeout_s):
        return True

    def close(self):
        pass

    def callbacks(self, key: str, liveliness: bool = False) -> list[Callable]:
        table = self.alive_subscriptions if liveliness else self.subscriptions
        return [cb for expr, cb in table if zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key))]

    def deliver(self, key: str, payload: bytes) -> None:
        for callback in self.callbacks(key):
            callback(key, payload)

    def token(self, key: str, alive: bool) -> None:
        for expr, callback in self.alive_subscriptions:
            if zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)):
                callback(key, alive)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.01)


def bad_payloads_for(process: str) -> list[tuple[str, bytes]]:
    """At least PER_PROCESS payloads on the keys ``process`` decodes (per deploy.fuzz.subscribers)."""
    keys = [k for k, who in subscribers(KEYS, SCENARIO).items() if process in who]
    per_key = -(-PER_PROCESS // len(keys))
    return [(k, p) for k, p in garbage(KEYS, SCENARIO, per_key, seed=len(process)) if k in keys]


def throw(transport: CaptureTransport, process: str, tokens: bool = True) -> int:
    """Deliver the bulk (logging muted) and the bad tokens; returns how many items must have been dropped."""
    payloads = bad_payloads_for(process)
    assert len(payloads) >= PER_PROCESS
    logger = logging.getLogger("mtlplan")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        for key, payload in payloads:
            transport.deliver(key, payload)
    finally:
        logger.setLevel(level)
    dropped = len(payloads)
    if tokens:
        for key in BAD_TOKENS:
            if transport.callbacks(key, liveliness=True):
                transport.token(key, True)
                dropped += 1
    return dropped


def start(target: Callable[[], object]) -> threading.Thread:
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread


def stats_of(transport: CaptureTransport, role: str, ident: str) -> ProcessStats:
    return decode(transport.queryables[KEYS.stats(role, ident)]("q"), ProcessStats)


def test_each_drop_is_one_log_line(caplog):
    transport = CaptureTransport()
    recorder = Recorder(KEYS, SCENARIO)
    recorder.attach(transport)
    payloads = bad_payloads_for("recorder")[:200]
    with caplog.at_level(logging.WARNING, logger="mtlplan"):
        for key, payload in payloads:
            transport.deliver(key, payload)
    lines = [r for r in caplog.records if r.name.startswith("mtlplan")]
    assert len(lines) == len(payloads) == recorder.malformed
    assert all(r.getMessage().count("\n") == 0 and len(r.getMessage()) < 600 for r in lines)


def test_env_survives_the_fuzz_and_then_runs_the_world():
    transport = CaptureTransport()
    env = EnvProcess(transport, RUN, SCENARIO, start_timeout_s=60, step_timeout_s=10)
    thread = start(env.run)
    transport.wait_for(lambda: KEYS.alive("env", "env") in transport.tokens)
    dropped = throw(transport, "env")
    assert env.counters.malformed == dropped and stats_of(transport, "env", "env").dropped == dropped
    assert env.alive_agents == set() and not env.hub_alive and not env.first_plan_settled
    assert env.pending_injects == [] and env.counters.injects_applied == 0 and transport.published == []
    assert env.world.robots == initial_world(SCENARIO).robots and env.world.revision == 0
    for agent in SCENARIO.agent_ids:
        transport.token(KEYS.alive("agent", agent), True)
    transport.token(KEYS.alive("hub", "hub"), True)
    transport.wait_for(lambda: transport.published)
    regions = decode(transport.published[0][1], RegionsUpdate)
    assert regions.revision == 0 and set(regions.regions) == set(SCENARIO.regions)
    transport.deliver(KEYS.hub_status, encode(HubStatus(0, 0.1, {}, 1, True, "satisfied")))
    transport.wait_for(lambda: len(transport.published) >= 1 + len(SCENARIO.agents))
    states = [decode(p, AgentState) for k, p in transport.published[1:] if "/env/state/" in k][:len(SCENARIO.agents)]
    starts = {a.id: a.start for a in SCENARIO.agents}
    assert sorted(s.agent for s in states) == sorted(SCENARIO.agent_ids)
    assert all(s.step == 0 and np.allclose(s.pose[:2], starts[s.agent][:2]) for s in states)
    for agent in SCENARIO.agent_ids:  # agents gone: the robots brake and the env runs to the end
        transport.token(KEYS.alive("agent", agent), False)
    thread.join(timeout=30)
    assert not thread.is_alive()
    assert env.counters.malformed == dropped


def test_hub_survives_the_fuzz_and_then_starts_planning():
    transport = CaptureTransport()
    hub = HubProcess(transport, RUN, SCENARIO, start_timeout_s=60)
    start(hub.run)
    transport.wait_for(lambda: KEYS.alive("hub", "hub") in transport.tokens)
    dropped = throw(transport, "hub")
    assert hub.malformed == dropped and stats_of(transport, "hub", "hub").dropped == dropped
    assert hub.alive_agents == set() and hub.states == {} and hub.regions == {} and transport.published == []
    assert hub.core.round == 0
    for agent in SCENARIO.agent_ids:
        transport.token(KEYS.alive("agent", agent), True)
    transport.wait_for(lambda: len(transport.published) == len(SCENARIO.agents))
    commands = [decode(p, HubCommand) for _, p in transport.published]
    assert sorted(c.agent for c in commands) == sorted(SCENARIO.agent_ids)
    assert all(c.round == 1 and c.replan is not None and c.replan.from_step == 0 for c in commands)
    assert hub.alive_agents == set(SCENARIO.agent_ids)


def test_agent_survives_the_fuzz_and_then_plans():
    transport = CaptureTransport()
    agent = AgentProcess(transport, RUN, SCENARIO, "1", AgentCore.from_scenario(RUN, SCENARIO, "1"))
    start(agent.run)
    transport.wait_for(lambda: KEYS.alive("agent", "1") in transport.tokens)
    dropped = throw(transport, "agent/1")
    assert agent.malformed == dropped and stats_of(transport, "agent", "1").dropped == dropped
    assert agent.state is None and agent.plan is None and agent.settled_steps == set() and not agent.hub_alive
    assert transport.published == []
    transport.deliver(KEYS.hub_cmd("1"), encode(HubCommand(RUN, "1", 1, (Replan(0),))))
    transport.wait_for(lambda: transport.published)
    key, payload = transport.published[0]
    report = decode(payload, PlanReport)
    assert key == KEYS.plan("1") and report.round == 1 and report.feasible and report.robustness >= 0
    assert agent.malformed == dropped


def test_recorder_survives_the_fuzz_and_then_records():
    transport = CaptureTransport()
    recorder = Recorder(KEYS, SCENARIO)
    recorder.attach(transport)
    dropped = throw(transport, "recorder")
    assert recorder.malformed == dropped
    assert all(not log.states and not log.inputs and log.plan is None for log in recorder.agents.values())
    assert recorder.events == [] and recorder.regions_history == [] and recorder.hub == {}
    transport.deliver(KEYS.state("2"), encode(AgentState("2", 0, 0.0, (-8.0, 0.0, 0.0), 0.0)))
    assert list(recorder.agents["2"].states) == [0] and recorder.malformed == dropped


def test_the_payloads_are_varied():
    """The fuzz really covers every mutation class on every key kind (guards the generator)."""
    rng = random.Random(0)
    for kind, message in samples(SCENARIO, RUN, "1").items():
        stream = bad_payloads(rng, message, SCENARIO)
        seen = {next(stream)[0] for _ in range(2000)}
        assert seen >= set(MUTATIONS) - {"oversized"}, (kind, set(MUTATIONS) - seen)



def test_the_attackers_payloads_survive_the_file_unchanged(tmp_path):
    """bench faults hands the drawn payloads to its attacker process in a file (deploy.fuzz.attack)."""
    drawn = list(garbage(KEYS, SCENARIO, 3, seed=1)) + [(KEYS.regions, b"\0" * 70_000)]
    assert write_payloads(tmp_path / "p.msgpack", drawn) == len(drawn)
    assert read_payloads(tmp_path / "p.msgpack") == drawn
