"""``mtlplan bench scale``: its table row from a record, and its argument parsing (no runs)."""
from __future__ import annotations

import argparse

import pytest

from deploy.bench_scale import _host_counts, _team_sizes, row_of


def test_row_of_a_record():
    record = {
        "step_latencies": {"1": [0.001, 0.002, None], "2": [0.003, 0.004, 0.1]},
        "latencies": {"1": [0.01, None, None], "2": [0.02, 0.03, None]},
        "processes": [{"role": "agent", "id": "1", "max_rss_mb": 61.0},
                      {"role": "agent", "id": "2", "max_rss_mb": 64.5},
                      {"role": "hub", "id": "hub", "max_rss_mb": 95.0,
                       "counters": {"hub_rounds": 40, "hub_work_ms": 2000, "hub_cpu_ms": 1000, "hub_calls": 90,
                                    "startup_hub_up_ms": 1500, "startup_settled_ms": 9000, "startup_rounds": 7}},
                      {"role": "env", "id": "env", "max_rss_mb": None}],
        "runtime": {"clock": "lockstep", "complete": True, "startup_s": 4.5, "wall_s": 12.0,
                    "launcher_max_rss_mb": 90.0, "failure": None,
                    "dropped_messages": {"recorder": 1, "processes": 2, "total": 3},
                    "crashed": [{"role": "env"}, {"role": "agent"}]},
        "events": [{"kind": "agent_lost", "step": 3}, {"kind": "agent_joined", "step": 5}, {"kind": "reassigned"}],
        "verdict": {"satisfied": False, "agents": {}, "group": None, "failures": ["agent 1 violated"]},
        "agents": {}, "group": None,
    }
    row = row_of(record, 2)
    assert row["hosts"] == 1 and row_of(record, 2, hosts=2)["hosts"] == 2
    assert row["step_ms"][2] == pytest.approx(100.0) and row["step_ms"][0] == pytest.approx(3.0)
    assert row["replan_p99_ms"] == pytest.approx(29.8)
    assert row["rss_mb"] == {"agent": 64.5, "hub": 95.0}
    assert (row["dropped"], row["membership"], row["env_restarts"], row["startup_s"]) == (3, 2, 1, 4.5)
    assert row["satisfied"] is False
    assert (row["hub_rounds"], row["hub_round_ms"], row["hub_round_cpu_ms"]) == (40, 50.0, 25.0)
    assert row["startup_marks"] == {"hub up": 1.5, "settled": 9.0} and row["startup_rounds"] == 7
    record["processes"][2].pop("counters")  # a hub that never reported: no time per round
    assert row_of(record, 2)["hub_round_ms"] is None


def test_team_sizes():
    assert _team_sizes("12,24, 48") == [12, 24, 48]
    with pytest.raises(argparse.ArgumentTypeError, match="whole numbers"):
        _team_sizes("12,many")
    with pytest.raises(argparse.ArgumentTypeError, match=">= 1"):
        _team_sizes("0")


def test_host_counts():
    assert _host_counts("2") == [2] and _host_counts("1,2") == [1, 2]
    for bad in ("3", "two", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="--hosts takes 1, 2 or 1,2"):
            _host_counts(bad)
