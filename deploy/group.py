"""The in-process group run: one :class:`HubCore` and one :class:`AgentCore` per agent.

They exchange exactly the wire messages of the distributed runtime: every
command and report goes through :func:`spec.wire.encode` / ``decode`` on its
way, so only the transport differs. The agents a round asks to re-plan solve
in a thread pool (``GroupOptions.threads``).

- :func:`plan_group` -- the open-loop plan (Algorithm 13).
- :func:`run_reactive` -- Algorithm 15 as a library loop: each step apply the
  scenario's scripted events, let the hub re-assign and re-coordinate against
  the executed past, execute one step of every plan.
- :func:`plan_centralised` -- the baseline: the whole team as one agent.

The first two return a :class:`GroupResult`, checked with the spec semantics: every
agent's own spec, the group spec, and the pairwise separation.
"""
from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agent.core import AgentCore
from agent.planner import AgentPlanner, PlannerOptions
from hub.centralised import centralised_problem
from hub.collisions import min_separation
from hub.core import HubConfig, HubCore, HubOptions
from spec.geometry import Polytope
from spec.messages import HubCommand, PlanReport
from spec.scenario import Scenario, apply_event
from spec.semantics import robustness
from spec.wire import decode, encode


@dataclass(frozen=True)
class GroupOptions:
    """Planner options for every agent, hub limits, and how many agents re-solve at once."""

    planner: PlannerOptions = field(default_factory=PlannerOptions)
    hub: HubOptions = field(default_factory=HubOptions)
    threads: int = 1
    run: str = "local"


@dataclass
class GroupResult:
    """A finished group run and its check against the spec semantics."""

    scenario: Scenario
    status: str
    explanation: str | None
    reports: dict[str, PlanReport]
    regions: dict[str, Polytope]
    group_robustness: float
    local_robustness: dict[str, float]
    min_separation: float
    assignment: dict[str, str]
    rounds: int
    assignments_tried: int
    wall_s: float
    events: list[dict[str, Any]]
    step_s: list[float] = field(default_factory=list)

    @property
    def satisfied(self) -> bool:
        """Every agent's own spec, the group spec and the safety radius hold on the returned trajectories."""
        return (self.status == "satisfied" and self.group_robustness >= 0
                and all(v >= 0 for v in self.local_robustness.values())
                and self.min_separation >= self.scenario.safety_radius)


def check(scenario: Scenario, outputs: Mapping[str, np.ndarray],
          regions: Mapping[str, Polytope]) -> tuple[float, dict[str, float], float]:
    """``(group robustness, {agent: own-spec robustness}, smallest pairwise distance)`` (``inf`` where no spec)."""
    group = math.inf if scenario.group_formula is None else robustness(scenario.group_formula, dict(outputs), regions)
    local = {a.id: math.inf if a.formula is None else robustness(a.formula, outputs[a.id], regions)
             for a in scenario.agents}
    return group, local, min_separation(outputs, scenario.agent_ids)


class GroupRun:
    """Hub core and agent cores of one scenario, wired through the wire codec in this process."""

    def __init__(self, scenario: Scenario, options: GroupOptions = GroupOptions()) -> None:
        self.scenario = scenario
        self.options = options
        config = HubConfig.from_scenario(scenario, options.run)
        if options.planner.sampled:  # the --sampled flag: the hub judges the samples only, like the agents
            config = replace(config, continuous=False)
        self.hub = HubCore(config, options.hub)
        self.agents = {a: AgentCore.from_scenario(options.run, scenario, a, options.planner)
                       for a in scenario.agent_ids}
        self._pool = ThreadPoolExecutor(options.threads) if options.threads > 1 else None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()

    def __enter__(self) -> GroupRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _deliver(self, command: HubCommand) -> PlanReport | None:
        received = decode(encode(command), HubCommand)
        report = self.agents[received.agent].handle(received)
        return None if report is None else decode(encode(report), PlanReport)

    def settle(self, commands: Sequence[HubCommand]) -> None:
        """Deliver commands and feed the reports back until the hub sends nothing more."""
        while commands:
            if self._pool is None:
                reports = [self._deliver(c) for c in commands]
            else:
                reports = list(self._pool.map(self._deliver, commands))
            commands = [c for r in reports if r is not None for c in self.hub.on_report(r)]

    def result(self, started: float, regions: Mapping[str, Polytope], step_s: Sequence[float] = ()) -> GroupResult:
        hub = self.hub
        reports = dict(hub.reports)
        outputs = {a: r.outputs for a, r in reports.items()}
        group, local, separation = check(self.scenario, outputs, regions)
        outcome = hub.outcome
        return GroupResult(
            scenario=self.scenario,
            status=outcome.status if outcome is not None else "timeout",
            explanation=outcome.explanation if outcome is not None else "the hub did not settle",
            reports=reports, regions=dict(regions), group_robustness=group, local_robustness=local,
            min_separation=separation, assignment=hub.assignment, rounds=hub.total_rounds,
            assignments_tried=hub.assignments_tried, wall_s=time.perf_counter() - started,
            events=list(hub.events), step_s=list(step_s),
        )


def plan_group(scenario: Scenario, options: GroupOptions = GroupOptions()) -> GroupResult:
    """Open-loop group plan (Alg. 13) of a scenario, in one process."""
    started = time.perf_counter()
    with GroupRun(scenario, options) as run:
        run.settle(run.hub.start())
        return run.result(started, scenario.regions)


def run_reactive(scenario: Scenario, options: GroupOptions = GroupOptions()) -> GroupResult:
    """Alg. 15 in one process: plan, then every step apply events, re-coordinate, execute one step.

    The executed past is each agent's plan up to the current step (no physics
    here); the result's trajectories are the executed ones, and ``step_s``
    holds each step's coordination time. The group and local specs are
    checked on the final regions.
    """
    started = time.perf_counter()
    regions = dict(scenario.regions)
    step_s: list[float] = []
    with GroupRun(scenario, options) as run:
        run.settle(run.hub.start())
        for step in range(1, scenario.horizon + 1):
            tick = time.perf_counter()
            events = [e for e in scenario.events if e.step == step]
            for event in events:
                regions = apply_event(regions, event)
            run.settle(run.hub.begin_step(step, regions if events else None))
            step_s.append(time.perf_counter() - tick)
        return run.result(started, regions, step_s)


@dataclass
class CentralResult:
    """The centralised baseline's plan for the whole team, checked like a :class:`GroupResult`."""

    scenario: Scenario
    status: str
    explanation: str | None
    outputs: dict[str, np.ndarray]
    cost: float
    iterations: int
    binaries: int
    group_robustness: float
    local_robustness: dict[str, float]
    min_separation: float
    wall_s: float

    @property
    def satisfied(self) -> bool:
        return (self.status == "feasible" and self.group_robustness >= 0
                and all(v >= 0 for v in self.local_robustness.values())
                and self.min_separation >= self.scenario.safety_radius)


def plan_centralised(scenario: Scenario, options: PlannerOptions | None = None) -> CentralResult:
    """The whole team as one agent in one MILP (:mod:`hub.centralised`), lazy or full per ``options``."""
    started = time.perf_counter()
    problem = centralised_problem(scenario)
    planner = AgentPlanner("team", problem.dynamics, problem.start, problem.formula, problem.regions,
                           scenario.horizon, scenario.rho, problem.cost_weights, options or PlannerOptions())
    result = planner.plan()
    outputs = problem.split(result.outputs)
    group, local, separation = check(scenario, outputs, scenario.regions)
    return CentralResult(scenario, result.status, result.explanation, outputs, result.cost, result.iterations,
                         result.binaries, group, local, separation, time.perf_counter() - started)
