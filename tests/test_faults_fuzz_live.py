"""A live burst of bad payloads and bad liveliness tokens at every process of a real ``mtlplan run``.

Each process must drop and count exactly what reached it (the counts land in
the run record, per process), and the run must end as a clean run does.
"""
from __future__ import annotations

from collections import Counter

import pytest
from faults_live import LiveRun, record_of

from deploy.fuzz import garbage, subscribers
from spec.scenario import default_scenario_path, load_scenario

pytestmark = pytest.mark.slow
PER_KEY = 100


def test_every_process_drops_and_counts_a_live_burst(tmp_path):
    scenario = load_scenario(default_scenario_path())
    out = tmp_path / "out"
    run = LiveRun("--out", str(out), cwd=tmp_path)
    keys = run.keys
    bad_tokens = {keys.alive("agent", "ghost"): ["hub", "env", "recorder"],
                  keys.alive("hub", "evil"): ["env", "recorder", *(f"agent/{a}" for a in scenario.agent_ids)],
                  f"{keys.prefix}/alive/robot/1": ["env", "recorder"]}
    expected: Counter[str] = Counter()
    who = subscribers(keys, scenario)
    run.wait_for_line(r"^step +0/")  # every process is up and subscribed
    session = run.session()
    for token, receivers in bad_tokens.items():
        session.declare_token(token)
        expected.update(receivers)
    sent = 0
    for key, payload in garbage(keys, scenario, PER_KEY, seed=7):
        session.publish(key, payload)
        expected.update(who[key])
        sent += 1
    assert run.finish() == 0, "\n".join(run.lines[-10:] + run.errors[-5:])
    record = record_of(out)
    counted = {("agent/" + p["id"] if p["role"] == "agent" else p["role"]): p["dropped_messages"]
               for p in record["processes"]}
    counted["recorder"] = record["runtime"]["dropped_messages"]["recorder"]
    assert sent == PER_KEY * (4 * len(scenario.agents) + 3)
    assert counted == dict(expected)
    assert record["runtime"]["complete"] and record["group"]["satisfied"]
    assert all(a["satisfied"] for a in record["agents"].values())
    assert not [e for e in record["events"] if e["kind"] in ("agent_joined", "agent_lost", "hub_back", "hub_lost")]
