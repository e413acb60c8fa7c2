"""End to end with real OS processes over zenoh on loopback (``mtlplan run``), checked with the spec semantics."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spec.semantics import critical_over_time
from spec.geometry import Polytope
from spec.scenario import default_scenario_path, load_scenario

pytestmark = pytest.mark.slow
SCENARIO = load_scenario(default_scenario_path())
MTLPLAN = [sys.executable, "-m", "deploy.cli"]


def check_record(out: Path) -> dict:
    record = json.loads((out / "record.json").read_text())
    assert (out / "paths.png").stat().st_size > 10_000
    history = [(h["step"], {n: Polytope.from_dict(p) for n, p in h["regions"].items()})
               for h in record["regions_history"]]
    outputs = {a: np.array(d["outputs"]) for a, d in record["agents"].items()}
    assert set(outputs) == set(SCENARIO.agent_ids)
    for agent in SCENARIO.agents:
        assert outputs[agent.id].shape == (SCENARIO.horizon + 1, 2)
        assert critical_over_time(agent.formula, outputs[agent.id], history).value >= 0, agent.id
    assert critical_over_time(SCENARIO.group_formula, outputs, history).value >= 0
    roles = sorted(p["role"] for p in record["processes"])
    assert roles == ["agent"] * len(SCENARIO.agents) + ["env", "hub"]
    assert len({p["pid"] for p in record["processes"]}) == len(roles)
    assert all(p["returncode"] == 0 for p in record["processes"])
    peaks = {(p["role"], p["id"]): p["max_rss_mb"] for p in record["processes"]}
    assert all(isinstance(mb, float) and 10 < mb < 1000 for mb in peaks.values()), peaks  # each its own, not 0
    assert all(mb < 90 for (role, _), mb in peaks.items() if role == "agent"), peaks  # lean agents (issue 13)
    return record


def test_mtlplan_run_with_no_arguments_runs_the_default_scenario(tmp_path):
    result = subprocess.run([*MTLPLAN, "run"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert re.search(r"step +40/40", result.stdout)
    (out,) = (tmp_path / "runs").iterdir()
    record = check_record(out)
    changes = [e for e in record["events"] if e["kind"] == "regions_changed"]
    assert [e["step"] for e in changes] == [12, 15]
    assert record["runtime"]["clock"] == "lockstep" and record["runtime"]["malformed_dropped"] == 0
    assert all(len(v) == SCENARIO.horizon and all(x is not None for x in v) for v in record["latencies"].values())
    redrawn = subprocess.run([*MTLPLAN, "plot", str(out / "record.json"), "-o", str(tmp_path / "again.png")],
                             capture_output=True, text=True, timeout=60)
    assert redrawn.returncode == 0 and (tmp_path / "again.png").stat().st_size > 10_000
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    refused = subprocess.run([*MTLPLAN, "plot", str(broken)], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "not a JSON run record" in refused.stderr


def test_realtime_run_with_a_live_inject_from_another_terminal(tmp_path):
    out = tmp_path / "rt"
    proc = subprocess.Popen([*MTLPLAN, "run", "--realtime", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        header = proc.stdout.readline()
        run, endpoint = re.search(r"run (\S+): .* zenoh router on (\S+)", header).groups()
        for line in proc.stdout:
            if re.search(r"step +4/", line):
                break
        inject = subprocess.run([*MTLPLAN, "inject", "add", "rock", "--box", "-1", "1", "-4.5", "-3.5",
                                 "--run-dir", str(out)], capture_output=True, text=True, timeout=60)
        assert inject.returncode == 0 and "applied: add rock" in inject.stdout, inject.stderr
        bad = subprocess.run([*MTLPLAN, "inject", "move", "wp9", "--to", "0", "0", "--run-dir", str(out)],
                             capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and "unknown region 'wp9'" in bad.stderr
        rest = proc.stdout.read()
        assert proc.wait(timeout=120) == 0, rest
    finally:
        proc.kill()
    record = check_record(out)
    added = [e for e in record["events"] if e["kind"] == "regions_changed" and "rock" in e["regions"]]
    assert added and added[0]["cause"] == "inject add rock" and added[0]["step"] >= 4
    assert record["runtime"]["clock"] == "realtime"
    assert record["runtime"]["wall_s"] >= SCENARIO.horizon * SCENARIO.dt
