"""Pure pieces of fault handling: admission of messages, the brake of an orphaned robot, a resumed world."""
from __future__ import annotations

import itertools
import math
import re

import pytest

from deploy.fuzz import samples
from env.resume import resumed_world
from env.watchdog import brake_wheels
from spec.admission import admit
from spec.errors import MtlplanError, WireError
from spec.scenario import default_scenario_path, load_scenario
from spec.wire import AgentState, Control

SCENARIO = load_scenario(default_scenario_path())


def test_valid_messages_are_admitted_and_foreign_ones_named():
    for message in samples(SCENARIO, "r", "2").values():
        admit(message, SCENARIO, "r")  # the fuzz rejects only mutations of these
    state = samples(SCENARIO, "r", "2")["state"]
    with pytest.raises(WireError, match="arrived on agent '1'"):
        admit(state, SCENARIO, "r", key_ident="1")
    with pytest.raises(WireError, match="agent 'ghost' is not in scenario 'default'"):
        admit(AgentState("ghost", 1, 0.5, (0.0, 0.0, 0.0), 0.0), SCENARIO, "r")
    with pytest.raises(WireError, match=re.escape("step 41 outside 0..40")):
        admit(AgentState("1", 41, 0.5, (0.0, 0.0, 0.0), 0.0), SCENARIO, "r")
    with pytest.raises(WireError, match="wheel speed above 15 m/s"):
        admit(Control("1", 3, 3, (0.0, 0.0), ((16.0, 16.0),), 0.0), SCENARIO, "r")
    with pytest.raises(WireError, match="of run 'r', this is run 'other'"):
        admit(samples(SCENARIO, "r", "2")["plan"], SCENARIO, "other")


def test_an_orphaned_robot_brakes_straight_to_rest():
    wheels = brake_wheels(-1.3, dt=0.5, decel=2.0, substeps=10)
    speeds = [v_r for v_r, v_l in wheels]
    assert all(v_r == v_l for v_r, v_l in wheels)  # no turning
    assert speeds[0] == pytest.approx(-1.2) and speeds[-1] == pytest.approx(-0.3)  # 2 m/s^2 for 0.5 s
    assert all(abs(b) <= abs(a) for a, b in itertools.pairwise(speeds))
    assert brake_wheels(-0.3, dt=0.5, decel=2.0)[-1] == (0.0, 0.0)  # at rest, not reversing
    assert brake_wheels(0.0, 0.5, 2.0) == ((0.0, 0.0),) * 10


def test_a_restarted_env_resumes_where_the_agents_are():
    states = {"1": AgentState("1", 13, 6.5, (1.0, 2.0, 0.5), 0.7, 1, ("wp1",)),
              "2": AgentState("2", 13, 6.5, (-3.0, 0.0, math.pi), 1.1, 1),
              "3": AgentState("3", 12, 6.0, (-4.0, -2.0, 0.0), 0.2, 1)}  # one step behind
    world = resumed_world(SCENARIO, states)
    assert world.step == 13 and world.revision == 2
    assert world.robots["1"].pose == (1.0, 2.0, 0.5) and world.robots["1"].touching == ("wp1",)
    assert world.robots["3"].speed == 0.2
    moved = next(e for e in SCENARIO.events if e.step == 12)  # wp1 moved at 6 s: replayed
    assert world.regions["wp1"] is moved.polytope and "block" not in world.regions  # the block comes at 15
    with pytest.raises(MtlplanError, match="no agent knows where robot 3 is"):
        resumed_world(SCENARIO, {a: s for a, s in states.items() if a != "3"})
