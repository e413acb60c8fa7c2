"""The independent record check (deploy.record_check) on small hand-made records: it passes a sound
one and names each kind of defect."""
from __future__ import annotations

import json

from deploy.record_check import check_run
from faults_live import SCENARIOS

REACH3 = (SCENARIOS / "reach3.toml").read_text()
STILL = REACH3.replace('spec = "G !unsafe & G[18.5,20] goal"', 'spec = "G !unsafe"').split("[group]")[0]


def folder_with(tmp_path, text: str, edit=lambda record: None):
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "scenario.toml").write_text(text)
    starts = {"1": [-8.0, 2.0], "2": [-8.0, 0.0], "3": [-8.0, -2.0]}
    h = 40
    agents = {a: {"states": [[x, y, 0.0, 0.0]] * (h + 1), "outputs": [[x, y]] * (h + 1),
                  "inputs": [[0.0, 0.0]] * h, "driven_steps": list(range(h)), "satisfied": True}
              for a, (x, y) in starts.items()}
    record = {"agents": agents, "group": None, "regions_history": [], "scenario": str(tmp_path / "scenario.toml")}
    edit(record)
    (tmp_path / "record.json").write_text(json.dumps(record))
    return tmp_path


def test_robots_standing_still_out_of_unsafe_pass(tmp_path):
    assert check_run(folder_with(tmp_path, STILL)) == []


def test_each_defect_is_named(tmp_path):
    def gap(record):
        record["agents"]["2"]["inputs"][5] = None  # the step is still listed as driven

    assert "step 5: driven without input" in check_run(folder_with(tmp_path / "a", STILL, gap))[0]

    def jump(record):
        record["agents"]["1"]["states"] = [[-8.0, 2.0, 0.0, 0.0]] * 20 + [[8.0, 2.0, 0.0, 0.0]] * 21
        record["agents"]["1"]["outputs"] = [s[:2] for s in record["agents"]["1"]["states"]]

    assert any("moved 16.00 m in one step" in p for p in check_run(folder_with(tmp_path / "b", STILL, jump)))

    def crash(record):
        record["agents"]["2"]["states"] = [[-8.0, 1.9, 0.0, 0.0]] * 41
        record["agents"]["2"]["outputs"] = [[-8.0, 1.9]] * 41

    assert any("robots 1 and 2 are 0.100 m apart" in p for p in check_run(folder_with(tmp_path / "c", STILL, crash)))
    claims = check_run(folder_with(tmp_path / "d", REACH3))  # the goal and the group task are never reached
    assert "agent 1: the record claims satisfied, the check says no" in claims
    assert any(p.startswith("group spec does not hold") for p in claims)
