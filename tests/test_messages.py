"""Hub <-> agent messages: lossless round trips through the wire codec, and clear errors on bad data."""
from __future__ import annotations

import math

import numpy as np
import pytest

from spec import wire
from spec.errors import WireError
from spec.geometry import Polytope
from spec.messages import AddConstraints, DropConstraints, HubCommand, HubConstraint, PlanReport, Replan, UpdateRegions

SQUARE = Polytope.box([0.0, 0.0], [1.0, 1.0])


def report(**changes) -> PlanReport:
    fields = {"run": "r", "agent": "1", "round": 3, "from_step": 0, "status": "feasible",
                  "outputs": np.zeros((5, 2)), "states": np.zeros((5, 4)), "inputs": np.ones((4, 2)),
                  "robustness": math.inf, "cost": 2.5, "constrained_steps": (1, 3), "explanation": None,
                  "iterations": 2, "binaries": 4, "solve_s": 0.01, "constraints": ("be in goal at 1.0 s",)}
    fields.update(changes)
    return PlanReport(**fields)


def command() -> HubCommand:
    constraint = HubConstraint("reach", 4, SQUARE, "group/1/", "be in wp1 with agents 1, 2 at 2.0 s (group)")
    return HubCommand("r", "1", 7, (
        DropConstraints("collision/"),
        AddConstraints((constraint,)),
        UpdateRegions({"wp1": SQUARE}),
        Replan(2, np.arange(12.0).reshape(3, 4), 0.5),
    ))


def test_command_round_trips_through_the_codec():
    sent = command()
    got = wire.decode(wire.encode(sent), HubCommand)
    assert got.round == 7 and got.agent == "1" and len(got.actions) == 4
    drop, add, regions, replan = got.actions
    assert drop.tag_prefix == "collision/"
    c = add.constraints[0]
    assert (c.kind, c.step, c.tag) == ("reach", 4, "group/1/")
    assert np.allclose(c.polytope.A, SQUARE.A) and np.allclose(c.polytope.b, SQUARE.b)
    assert set(regions.regions) == {"wp1"}
    assert got.replan is replan and replan.from_step == 2 and replan.deadline_s == 0.5
    assert np.array_equal(replan.executed_states, np.arange(12.0).reshape(3, 4))


def test_report_round_trips_with_infinite_robustness():
    for value in (math.inf, -math.inf, 0.25):
        got = wire.decode(wire.encode(report(robustness=value)), PlanReport)
        assert got.robustness == value
    got = wire.decode(wire.encode(report()), PlanReport)
    assert got.constrained_steps == (1, 3) and got.constraints == ("be in goal at 1.0 s",)
    assert np.array_equal(got.inputs, np.ones((4, 2)))


@pytest.mark.parametrize("field, value, needle", [
    ("status", "great", "PlanReport.status"),
    ("outputs", [[0.0, float("nan")]] * 5, "PlanReport.outputs"),
    ("inputs", [[0.0, 0.0]] * 2, "PlanReport.inputs"),
    ("robustness", "much", "PlanReport.robustness"),
    ("round", -1, "PlanReport.round"),
    ("constrained_steps", "all", "PlanReport.constrained_steps"),
])
def test_bad_report_fields_are_named(field, value, needle):
    data = report().to_dict()
    data[field] = value
    with pytest.raises(WireError, match=needle):
        PlanReport.from_dict(data)


def test_bad_command_fields_are_named():
    data = command().to_dict()
    data["actions"][1]["constraints"][0]["kind"] = "hover"
    with pytest.raises(WireError, match=r"HubCommand.actions\[1\].constraints\[0\].kind"):
        HubCommand.from_dict(data)
    data = command().to_dict()
    data["actions"][3]["executed_states"] = [[0.0] * 4]  # from_step 2 needs 3 rows
    with pytest.raises(WireError, match=r"actions\[3\].executed_states"):
        HubCommand.from_dict(data)
    data = command().to_dict()
    data["actions"].append({"type": "dance"})
    with pytest.raises(WireError, match=r"actions\[4\].type"):
        HubCommand.from_dict(data)
    data = command().to_dict()
    data["actions"][1]["constraints"][0]["polytope"] = {"A": [[1.0, 0.0]], "b": [1.0]}
    with pytest.raises(WireError, match="polytope"):
        HubCommand.from_dict(data)
    with pytest.raises(WireError, match="Replan must be the last"):
        HubCommand("r", "1", 1, (Replan(0), DropConstraints("x")))
