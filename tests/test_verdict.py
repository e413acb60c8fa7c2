"""The run verdict on hand-made records (deploy.verdict), the aligned recorder, the margin check."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from deploy.guarantee import check_margin, scenario_tube
from deploy.record import Recorder
from deploy.verdict import judge
from spec.errors import ScenarioError
from spec.geometry import Polytope
from spec.keys import Keys
from spec.scenario import default_scenario_path, load_scenario, parse_scenario
from spec.wire import AgentState, Control

DT, N = 0.5, 10
BLOCK = Polytope.box([2.0, -1.0], [3.0, 1.0])
GOAL = Polytope.box([6.0, -1.0], [8.0, 1.0])


def record(paths: dict[str, np.ndarray], spec: str = "G !block & F goal", group: str | None = None,
           contacts: list | None = None, history: list | None = None) -> dict:
    """A minimal run record: agents with dense paths (N samples per step), regions, margins."""
    steps = (len(next(iter(paths.values()))) - 1) // N
    regions = {"block": BLOCK.to_dict(), "goal": GOAL.to_dict()}
    return {
        "dt": DT, "safety_radius": 0.3, "guarantee": {"robot_radius": 0.1},
        "regions": regions, "regions_history": history or [{"step": 0, "regions": regions}],
        "agents": {a: {"spec": spec, "driven_steps": list(range(steps)),
                       "dense": {"per_step": N, "outputs": p.tolist()}} for a, p in paths.items()},
        "group": None if group is None else {"spec": group}, "contacts": contacts or [],
    }


def line(start, end, steps: int = 20) -> np.ndarray:
    return np.linspace(start, end, steps * N + 1)


def test_a_path_clear_of_the_block_that_reaches_the_goal_passes():
    verdict = judge(record({"1": line([0.0, 2.0], [7.0, 0.5]), "2": line([0.0, -2.0], [7.0, -0.5])}))
    assert verdict.satisfied and verdict.failures == ()
    assert verdict.agents["1"].satisfied and verdict.min_separation == pytest.approx(1.0)


def test_a_dense_path_that_cuts_the_block_fails_and_says_who_when_and_where():
    above = line([0.0, 1.05], [7.0, 1.05])  # the centre passes 0.05 m above the block: the body touches it
    verdict = judge(record({"1": above}, spec="G !block"))
    assert not verdict.satisfied and verdict.agents["1"].satisfied is False
    (failure,) = verdict.failures
    assert "agent 1" in failure and "'block'" in failure and "body touched" in failure
    assert "t = 2.90 s" in failure and "(2.03, 1.05)" in failure  # the first sample over the block
    assert verdict.agents["1"].robustness == pytest.approx(-0.05)


def test_samples_clear_but_the_motion_between_them_not_is_caught():
    samples = line([0.0, 0.0], [7.0, 0.0], 2)  # three samples per 10 s: the dense path crosses the block
    dense = np.interp(np.linspace(0, 2, 2 * N + 1), [0, 1, 2], samples[[0, N, 2 * N], 0])
    path = np.stack([dense, np.zeros_like(dense)], axis=1)
    assert not judge(record({"1": path}, spec="G !block")).satisfied


def test_regions_that_appear_later_count_from_their_step_on():
    through = line([0.0, 0.0], [7.0, 0.0], 4)
    gone = {"goal": GOAL.to_dict()}
    early = [{"step": 0, "regions": gone}, {"step": 1, "regions": {**gone, "block": BLOCK.to_dict()}}]
    assert judge(record({"1": through}, history=early)).satisfied is False  # crosses it at 0.55..0.85 s ..
    late = [{"step": 0, "regions": gone}, {"step": 2, "regions": {**gone, "block": BLOCK.to_dict()}}]
    assert judge(record({"1": through}, history=late)).satisfied  # .. the block comes at 1 s, behind it


def test_robots_closer_than_the_safety_radius_fail_with_the_time_and_place():
    verdict = judge(record({"1": line([0.0, 2.0], [7.0, 0.1]), "2": line([0.0, -2.0], [7.0, -0.1])},
                           spec="G !block"))
    assert not verdict.satisfied
    assert any("robots 1 and 2 came 0.200 m apart" in f and "t = 10.00 s" in f for f in verdict.failures)


def test_a_contact_fails_the_run_and_an_unjudged_agent_does_not():
    contact = {"time": 3.2, "step": 6, "kind": "wall", "agents": ["1"], "other": "wall", "x": 10.0, "y": 1.0}
    verdict = judge(record({"1": line([0.0, 2.0], [7.0, 0.5])}, contacts=[contact]))
    assert verdict.failures == ("robot 1 touched the workspace wall at t = 3.20 s at (10.00, 1.00)",)
    lost = record({"1": line([0.0, 0.0], [0.0, 0.5])})  # never reaches the goal ..
    lost["agents"]["1"]["driven_steps"] = [0, 1, 2]  # .. but its agent was gone after step 2
    verdict = judge(lost)
    assert verdict.satisfied and verdict.agents["1"].satisfied is False
    assert "'goal'" in verdict.excused[0] and "did not drive every step" in verdict.excused[0]


def test_the_group_spec_is_judged_on_the_dense_paths():
    paths = {"1": line([0.0, 2.0], [7.0, 0.5]), "2": line([0.0, -2.0], [0.0, -4.0])}
    ok = judge(record(paths, spec="G !block", group="F goal@1"))
    assert ok.satisfied and ok.group.satisfied
    bad = judge(record(paths, spec="G !block", group="F goal@2"))
    assert not bad.satisfied and "group" in bad.failures[0] and "robot 2" in bad.failures[0]


SCENARIO = load_scenario(default_scenario_path())


def test_the_recorder_keeps_steps_aligned_across_a_gap_and_ignores_the_shutdown():
    recorder = Recorder(Keys("r"), SCENARIO)
    h = SCENARIO.horizon
    for k in range(h + 1):
        for agent in SCENARIO.agent_ids:
            path = tuple((float(k) - 1 + j / 10, 0.0) for j in range(1, 11)) if k else ()
            recorder._state(AgentState(agent, k, k * DT, (float(k), 0.0, 0.0), 0.0, 0, (), path))
            if (agent != "2" or not 5 <= k < 9) and k < h:  # agent 2 is gone for steps 5..8
                recorder._control(Control(agent, k, 0, (0.1, 0.0), ((0.0, 0.0),) * 10, 0.0))
    recorder._on_alive(Keys("r").alive("agent", "2"), False)  # after the last step: leaving, not a loss
    rec = recorder.build([], {"wall_s": 1.0, "clock": "lockstep"})
    two = rec["agents"]["2"]
    assert len(two["states"]) == h + 1 and len(two["inputs"]) == h and len(two["outputs"]) == h + 1
    assert two["inputs"][4] == [0.1, 0.0] and two["inputs"][5:9] == [None] * 4 and two["inputs"][9] == [0.1, 0.0]
    assert two["driven_steps"] == [k for k in range(h) if not 5 <= k < 9]
    assert rec["agents"]["1"]["driven_steps"] == list(range(h))
    dense = two["dense"]
    assert dense["per_step"] == 10 and len(dense["outputs"]) == 10 * h + 1
    assert dense["outputs"][15] == pytest.approx([1.5, 0.0])
    assert not [e for e in rec["events"] if e["kind"] in ("agent_lost", "team_changed")]
    verdict = rec["verdict"]  # the made-up path drives through `unsafe`: every robot fails, agent 2 is excused
    assert verdict["agents"]["2"]["satisfied"] is False and any(e.startswith("agent 2:") for e in verdict["excused"])
    assert any(f.startswith("agent 1:") for f in verdict["failures"])


def test_a_margin_too_small_for_the_body_and_tube_is_refused_with_the_number_needed():
    bound = scenario_tube(SCENARIO)
    needed = SCENARIO.robot.radius + bound.delta
    assert 0 < bound.contraction < 1 and SCENARIO.rho >= needed
    check_margin(SCENARIO)
    small = parse_scenario(default_scenario_path().read_text().replace("rho = 0.31", "rho = 0.2"), "small.toml")
    with pytest.raises(ScenarioError, match=rf"small.toml: rho: 0.2 m is too small .* at least {needed:.3f} m"):
        check_margin(small)


def test_the_margin_check_applies_to_the_linear_model():
    """[position, velocity] linear models get their own tube; a position-only model has none: rho must cover
    the body, and run refuses it."""
    text = default_scenario_path().read_text()
    flat = 'model = "flat_unicycle"\na_max = 2.0\nv_max = 3.0\n'
    assert flat in text
    pv_text = text.replace(flat, 'model = "linear"\nA = [[1, 0, 0.5, 0], [0, 1, 0, 0.5], [0, 0, 1, 0], '
                           '[0, 0, 0, 1]]\nB = [[0.125, 0], [0, 0.125], [0.5, 0], [0, 0.5]]\n'
                           'C = [[1, 0, 0, 0], [0, 1, 0, 0]]\nu_min = [-2, -2]\nu_max = [2, 2]\n')
    pv = parse_scenario(pv_text, "pv.toml")
    assert scenario_tube(pv).delta == pytest.approx(scenario_tube(SCENARIO).delta)  # the flat model's matrices
    check_margin(pv, execute=True)
    with pytest.raises(ScenarioError, match=re.escape("pv.toml: rho: 0.2 m is too small")):
        check_margin(parse_scenario(pv_text.replace("rho = 0.31", "rho = 0.2"), "pv.toml"))
    single = text.replace(flat, 'model = "linear"\nA = [[1, 0], [0, 1]]\nB = [[0.5, 0], [0, 0.5]]\n'
                          'C = [[1, 0], [0, 1]]\nu_min = [-1, -1]\nu_max = [1, 1]\n').replace(", 0.0, 0.0]", "]")
    position_only = parse_scenario(single, "single.toml")
    assert scenario_tube(position_only) is None
    check_margin(position_only)  # rho 0.31 covers the 0.1 m body
    with pytest.raises(ScenarioError, match=r"single\.toml: dynamics: run tracks plans .* 2 states and 2 outputs"):
        check_margin(position_only, execute=True)
    with pytest.raises(ScenarioError, match=r"single\.toml: rho: 0\.05 m .* at least 0\.1 m .*no tracking tube"):
        check_margin(parse_scenario(single.replace("rho = 0.31", "rho = 0.05"), "single.toml"))


def test_a_solid_region_a_robot_starts_in_is_refused():
    text = default_scenario_path().read_text().replace(
        "[regions.wp1]\nbox = { x = [-5.0, -3.0], y = [2.5, 4.5] }",
        "[regions.wp1]\nbox = { x = [-8.5, -7.5], y = [1.5, 2.5] }\nsolid = true")
    with pytest.raises(ScenarioError, match=r"regions.wp1.solid: robot '1' \(agents\[0\]\) starts inside"):
        parse_scenario(text, "s.toml")
    assert math.isfinite(scenario_tube(SCENARIO).delta)


class _Sent:
    """A transport that keeps what is published."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))


class _Core:
    """An agent core whose every command answers with the next of ``reports``."""

    def __init__(self, reports: list) -> None:
        self.reports = reports

    def handle(self, _command: object) -> object:
        return self.reports.pop(0)


def _report(status: str, speed: float):
    from spec.messages import PlanReport
    h = SCENARIO.horizon
    states = np.zeros((h + 1, 4))
    states[:, 0] = -8.0 + speed * SCENARIO.dt * np.arange(h + 1)
    states[:, 1], states[:, 2] = 2.0, speed
    return PlanReport("r", "1", 0, 0, status, states[:, :2], states, np.zeros((h, 2)), 0.1, 0.0, ())


def test_a_plan_that_is_not_feasible_is_never_tracked():
    from agent.process import AgentProcess
    from spec.messages import HubCommand
    from spec.wire import decode
    transport = _Sent()
    agent = AgentProcess(transport, "r", SCENARIO, "1", _Core([_report("feasible", 1.0), _report("timeout", -1.0)]))
    agent.hub_alive = False  # lockstep without a hub: controls go at once
    controls = []
    for k, command in enumerate([True, True, False]):
        if command:
            agent._command(HubCommand("r", "1", k, ()))
        agent.state = AgentState("1", k, k * DT, (-8.0 + k * DT, 2.0, 0.0), 1.0)
        agent._maybe_control()
        controls.append(decode(transport.sent[-1][1], Control))
    assert [c.status for c in controls] == ["feasible", "fallback", "fallback"]
    assert agent.plan.status == "timeout" and agent.verified.status == "feasible"
    assert all(c.accel == pytest.approx((0.0, 0.0)) for c in controls)  # on the feasible plan: no correction


def test_check_plan_and_run_refuse_a_margin_too_small_with_the_number(tmp_path, capsys, monkeypatch):
    from deploy.cli import main
    monkeypatch.chdir(tmp_path)  # `run` would make runs/ here
    path = tmp_path / "thin.toml"
    path.write_text(default_scenario_path().read_text().replace("rho = 0.31", "rho = 0.1"))
    for command in ("check", "plan", "run"):
        assert main([command, str(path)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"mtlplan: error: {path}: rho: 0.1 m is too small") and err.endswith("at least 0.308 m")
        assert "\n" not in err
    assert not (tmp_path / "runs").exists()  # refused before any output folder


def test_the_recorder_keeps_each_contact_once_with_time_and_place():
    recorder = Recorder(Keys("r"), SCENARIO)
    both = (1.25, "robot", "2", 0.5, 4.0)
    recorder._state(AgentState("1", 3, 1.5, (0.4, 4.0, 0.0), 0.0, 0, (), (), (both,)))
    recorder._state(AgentState("2", 3, 1.5, (0.6, 4.0, 0.0), 0.0, 0, (), (), ((1.25, "robot", "1", 0.5, 4.0),)))
    recorder._state(AgentState("3", 4, 2.0, (9.85, 0.0, 0.0), 0.0, 0, (), (), ((1.9, "wall", "wall", 10.0, 0.0),)))
    rec = recorder.build([], {"wall_s": 1.0, "clock": "lockstep"})
    assert rec["contacts"] == [
        {"time": 1.25, "step": 2, "kind": "robot", "agents": ["1", "2"], "other": "2", "x": 0.5, "y": 4.0},
        {"time": 1.9, "step": 3, "kind": "wall", "agents": ["3"], "other": "wall", "x": 10.0, "y": 0.0}]
    assert [e["kind"] for e in rec["events"]].count("contact") == 2
    assert any("robot 1 and robot 2 touched each other at t = 1.25 s" in f for f in rec["verdict"]["failures"])


def test_reach_avoid_judges_the_waypoint_by_the_centre_and_pure_obstacles_by_the_body():
    """``(!wp) U wp``: the body touches wp before the centre enters it, so wp is judged by the
    centre; an obstacle the spec never asks to be in is still judged by the body."""
    from deploy.verdict import body_robustness
    from spec.mtl.normal import compile_spec

    wp = Polytope.box([2.0, -1.0], [4.0, 1.0])
    rock = Polytope.box([0.0, 0.05], [1.0, 2.0])
    path = np.column_stack([np.linspace(0.0, 3.0, 61), np.zeros(61)])  # enters wp at x = 2, passes rock 0.05 away
    regions = {"wp": wp, "rock": rock}
    reach_avoid = compile_spec("(!wp) U[0,6] wp", 0.1, regions)
    assert body_robustness(reach_avoid, path, [(0, regions)], radius=0.1).value >= 0.0
    avoid = compile_spec("G !rock & F wp", 0.1, regions)
    assert body_robustness(avoid, path, [(0, regions)], radius=0.1).value < 0.0  # the body (r = 0.1) grazes rock


def test_every_live_change_of_the_regions_is_an_inject_event_and_scripted_ones_are_not():
    from spec.wire import RegionsUpdate

    recorder = Recorder(Keys("r"), SCENARIO)
    regions = dict(SCENARIO.regions)
    recorder._regions(RegionsUpdate(0, 0.0, 0, regions, "start"))
    recorder._regions(RegionsUpdate(6, 3.0, 1, regions, "view move wp1; scripted add block; inject remove wp2"))
    injects = [e for e in recorder.events if e["kind"] == "inject"]
    assert [(e["step"], e["source"], e["action"], e["region"], e["revision"]) for e in injects] == [
        (6, "view", "move", "wp1", 1), (6, "inject", "remove", "wp2", 1)]
    assert [e["kind"] for e in recorder.events].count("regions_changed") == 1
