"""``mtlplan plan`` and ``mtlplan bench single``: summaries, the run record, exit codes."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from deploy import bench_single
from deploy.cli import main
from spec.scenario import default_scenario_path, load_scenario
from spec.semantics import robustness

SCENARIOS = default_scenario_path().parent
PHI1 = SCENARIOS / "phi1.toml"


def test_plan_prints_a_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(PHI1)]) == 0
    out = capsys.readouterr().out  # continuous: the curve between samples keeps out of unsafe too
    assert "agent 1: feasible" in out and "cost 10.008" in out and "robustness 0.500" in out
    assert main(["plan", str(PHI1), "--sampled"]) == 0
    out = capsys.readouterr().out
    assert "agent 1: feasible" in out and "cost 9.160" in out and "sampled" in out


@pytest.mark.parametrize("extra", [[], ["--encoding", "full"], ["--mode", "exact"]])
def test_plan_json_is_the_run_record(capsys: pytest.CaptureFixture[str], extra: list[str]) -> None:
    assert main(["plan", str(PHI1), "--json", *extra]) == 0
    record = json.loads(capsys.readouterr().out)
    scenario = load_scenario(PHI1)
    assert {"dt", "rho", "safety_radius", "regions", "dynamics", "agents"} <= set(record)
    assert record["regions"]["unsafe"]["b"] == scenario.regions["unsafe"].b.tolist()  # the original sets
    assert set(record["dynamics"]) == {"A", "B", "C", "u_min", "u_max"}
    agent = record["agents"]["1"]
    assert {"spec", "outputs", "states", "inputs", "cost", "robustness", "status", "iterations",
            "binaries", "solve_s"} <= set(agent)
    assert agent["status"] == "feasible" and agent["spec"] == scenario.agents[0].spec_text
    outputs = np.array(agent["outputs"])
    assert outputs.shape == (21, 2) and np.array(agent["inputs"]).shape == (20, 2)
    dense = np.array(agent["dense"]["outputs"])
    assert agent["dense"]["per_step"] == 10 and dense.shape == (201, 2)
    assert np.allclose(dense[::10], outputs)  # sample j * per_step is the plan's sample j
    assert robustness(scenario.agents[0].formula, outputs, scenario.regions) >= scenario.rho - 1e-6


def test_plan_one_agent_of_a_group_scenario_alone(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", str(SCENARIOS / "reach3.toml"), "--agent", "2", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert list(record["agents"]) == ["2"] and record["agents"]["2"]["status"] == "feasible"


def test_an_infeasible_plan_exits_1_with_the_explanation(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    late = tmp_path / "late.toml"
    late.write_text(PHI1.read_text().replace("G[8.5,10] goal", "G[1,2] goal"))
    assert main(["plan", str(late)]) == 1
    out = capsys.readouterr().out
    assert "agent 1: infeasible" in out and re.search(r"'be in goal at (1\.0|1\.5|2\.0) s'", out)


@pytest.mark.parametrize("args, message", [
    (["--solver", "NO_SUCH"], "unknown solver 'NO_SUCH'"),
    (["--agent", "9"], "unknown agent '9'"),
    (["--time-limit", "-1"], "time_limit_s"),
])
def test_bad_plan_arguments_exit_2_with_one_message(capsys: pytest.CaptureFixture[str], args: list[str],
                                                    message: str) -> None:
    assert main(["plan", str(PHI1), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bench_single_prints_the_side_by_side_table(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "single", "--cases", "phi1 H=20", "--seeds", "1", "--repeats", "1",
                 "--methods", "fast", "sampled", "full"])
    out = capsys.readouterr().out
    assert code == 0
    assert "fast/sampled" in out
    row = next(line for line in out.splitlines() if line.startswith("phi1 H=20"))
    # continuous lazy and full agree on the optimum; the sampled plan is cheaper (it may cut corners)
    assert "10.008/9.160/10.008" in row and row.rstrip().endswith("yes")
    # the full encoding ran at both option sets (the better one is named) and timed to the fast plan's cost
    head = next(line for line in out.splitlines() if line.startswith("case"))
    assert "full opts" in head and "full to fast ms" in head
    assert re.search(r"\s[td]\s+\d+\.\d\s", row), row


def test_the_time_to_reach_a_cost_stops_at_the_first_plan_that_cheap_and_says_when_none_is() -> None:
    scenario = next(c for c in bench_single.CASES if c.name == "phi1 H=20").build()
    anything = bench_single._reach(scenario, 0, 60.0, math.inf, defaults=False)
    optimum = bench_single._reach(scenario, 0, 60.0, 10.0076, defaults=False)
    assert anything is not None and optimum is not None
    assert bench_single._reach(scenario, 0, 60.0, 9.0, defaults=False) is None  # below the optimum 10.0075


def test_bench_single_ratios_pair_the_runs_of_one_round(monkeypatch: pytest.MonkeyPatch) -> None:
    """A slow spell in round 0 doubles both methods' times: the per-round ratios are 10, 10, 11 (median 10),
    while the ratio of the medians would be 11."""
    case = next(c for c in bench_single.CASES if c.name == "phi1 H=20")
    real = bench_single._plan
    seconds = {("fast", False): [2.0, 1.0, 1.0], ("full", False): [20.0, 10.0, 11.0], ("full", True): [99.0] * 3}
    results: dict = {}

    def scripted(scenario, method, seed, limit, defaults=False):
        key = (method, defaults)
        if key not in results:
            results[key] = real(scenario, method, seed, limit, defaults).result
        return bench_single.Sample(seconds[key].pop(0), results[key])

    monkeypatch.setattr(bench_single, "_plan", scripted)
    monkeypatch.setattr(bench_single, "_reach", lambda *a: None)
    seconds[("fast", False)].insert(0, 0.0)  # the untimed warm-up plan
    row = bench_single.measure(case, 1, 3, ["fast", "full"], 60.0)
    assert row["ratios"]["full/fast"] == [pytest.approx(10.0)]
    assert row["times"]["fast"] == [1.0] and row["times"]["full"] == [11.0] and row["options"] == ["tuned"]
