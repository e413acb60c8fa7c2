"""End to end with real OS processes over zenoh on loopback (``mtlplan run``), checked with the spec semantics.

One lockstep run of the default scenario, started with no arguments at all, takes a live burst of bad
payloads and bad liveliness tokens at every process (one run for both, for the suite's time), sent with the
run's process credential (a process of the run gone wrong: the user credential's would be refused at the
router, see test_faults_security): each process
must drop and count exactly what reached it (the counts land in the record, per process), and the run must
end as a clean run does.
"""
import re
import subprocess
from collections import Counter

import pytest
from faults_live import DEFAULT, MTLPLAN, LiveRun, check_record

from deploy.fuzz import garbage, subscribers

pytestmark = pytest.mark.slow
PER_KEY = 100


def test_mtlplan_run_with_no_arguments_runs_the_default_scenario_through_a_live_burst(tmp_path):
    run = LiveRun(cwd=tmp_path)  # no scenario, no --out: the default scenario, its folder under ./runs
    keys = run.keys
    bad_tokens = {keys.alive("agent", "ghost"): ["hub", "env", "recorder"],
                  keys.alive("hub", "evil"): ["env", "recorder", *(f"agent/{a}" for a in DEFAULT.agent_ids)],
                  f"{keys.prefix}/alive/robot/1": ["env", "recorder"]}
    expected: Counter[str] = Counter()
    who = subscribers(keys, DEFAULT)
    run.wait_for_line(r"^step +0/")  # every process is up and subscribed
    session = run.session(process=True)
    for token, receivers in bad_tokens.items():
        session.declare_token(token)
        expected.update(receivers)
    sent = 0
    for key, payload in garbage(keys, DEFAULT, PER_KEY, seed=7):
        session.publish(key, payload)
        expected.update(who[key])
        sent += 1
    assert run.finish() == 0, "\n".join(run.lines[-10:] + run.errors[-5:])
    assert any(re.search(r"step +40/40", line) for line in run.lines)
    (out,) = (tmp_path / "runs").iterdir()
    record = check_record(out)
    changes = [e for e in record["events"] if e["kind"] == "regions_changed"]
    assert [e["step"] for e in changes] == [12, 15]
    assert record["runtime"]["clock"] == "lockstep"
    assert all(len(v) == DEFAULT.horizon and all(x is not None for x in v) for v in record["latencies"].values())
    assert not [e for e in record["events"] if e["kind"] in ("agent_joined", "agent_lost", "hub_back", "hub_lost")]
    # the burst: every process dropped and counted exactly what reached it
    counted = {("agent/" + p["id"] if p["role"] == "agent" else p["role"]): p["dropped_messages"]
               for p in record["processes"]}
    counted["recorder"] = record["runtime"]["dropped_messages"]["recorder"]
    assert sent == PER_KEY * (4 * len(DEFAULT.agents) + 3)
    assert counted == dict(expected)
    # the record draws again, and a broken one is refused in one sentence
    redrawn = subprocess.run([*MTLPLAN, "plot", str(out / "record.json"), "-o", str(tmp_path / "again.png")],
                             capture_output=True, text=True, timeout=60, check=False)
    assert redrawn.returncode == 0 and (tmp_path / "again.png").stat().st_size > 10_000
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    refused = subprocess.run([*MTLPLAN, "plot", str(broken)], capture_output=True, text=True, timeout=60, check=False)
    assert refused.returncode == 2 and "not a JSON run record" in refused.stderr
