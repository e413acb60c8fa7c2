"""The agent's pure message handler: hub commands in, plan reports out.

:class:`AgentCore` owns one :class:`agent.planner.AgentPlanner` and applies a
:class:`spec.messages.HubCommand`'s actions in order (drop / add hub
constraints, new regions, re-plan from a step). A command ending in
``Replan`` returns the :class:`spec.messages.PlanReport` the hub waits for.
The agent process (runtime) wraps exactly this object, so the in-process group
run and the distributed run share it.

Re-planning from step ``i > 0`` first freezes the executed past ``x_0..x_i``
(``planner.recede``): the states the hub sent, else the states the agent
observed (:meth:`AgentCore.observe`), else its own last plan.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from agent.planner import AgentPlanner, PlannerOptions, PlanResult
from spec.dynamics import Dynamics
from spec.errors import MtlplanError, WireError
from spec.messages import AddConstraints, DropConstraints, HubCommand, PlanReport, Replan, UpdateRegions


class AgentCore:
    """One agent's side of the hub protocol around its own lazy MILP planner."""

    def __init__(self, run: str, agent_id: str, planner: AgentPlanner, dynamics: Dynamics, x0: np.ndarray,
                 horizon: int) -> None:
        self.run = run
        self.agent_id = agent_id
        self.planner = planner
        self.dynamics = dynamics
        self.x0 = np.asarray(x0, dtype=float)
        self.horizon = horizon
        self.last: PlanResult | None = None
        self.from_step = 0
        self._observed: dict[int, np.ndarray] = {}

    @classmethod
    def from_scenario(cls, run: str, scenario: Any, agent_id: str,
                      options: PlannerOptions | None = None) -> AgentCore:
        """The core for agent ``agent_id`` of a :class:`spec.scenario.Scenario`."""
        config = next((a for a in scenario.agents if a.id == agent_id), None)
        if config is None:
            raise WireError(f"agent {agent_id!r} is not in scenario {scenario.name!r} "
                            f"(agents: {', '.join(scenario.agent_ids)})")
        planner = AgentPlanner(agent_id, scenario.dynamics, config.start, config.formula, scenario.regions,
                               scenario.horizon, scenario.rho, config.cost_weights,
                               (options if options is not None else PlannerOptions()).for_scenario(scenario),
                               workspace=scenario.workspace)
        return cls(run, agent_id, planner, scenario.dynamics, config.start, scenario.horizon)

    def observe(self, step: int, state: np.ndarray) -> None:
        """Record the measured state at ``step`` (the executed past used by the next re-plan)."""
        self._observed[int(step)] = np.asarray(state, dtype=float)

    def handle(self, command: HubCommand) -> PlanReport | None:
        """Apply ``command``'s actions in order; return the report if it asked for a re-plan."""
        if command.run != self.run or command.agent != self.agent_id:
            raise WireError(f"command for {command.agent!r} in run {command.run!r} reached agent "
                            f"{self.agent_id!r} of run {self.run!r}")
        for action in command.actions:
            if isinstance(action, DropConstraints):
                self.planner.drop_constraints(action.tag_prefix)
            elif isinstance(action, AddConstraints):
                self.planner.add_constraints(action.constraints)
            elif isinstance(action, UpdateRegions):
                self.planner.update_regions(action.regions)
            elif isinstance(action, Replan):
                return self._replan(command.round, action)
        return None

    def executed_past(self, step: int) -> np.ndarray:
        """``x_0..x_step`` as this agent knows them (see :meth:`_executed`)."""
        return self._executed(step)

    def _executed(self, step: int) -> np.ndarray:
        """``x_0..x_step``: observed states where known, else the last plan's."""
        planned = self.last.states if self.last is not None else np.tile(self.x0, (step + 1, 1))
        rows = [self._observed.get(k, planned[k]) for k in range(step + 1)]
        return np.array(rows, dtype=float)

    def _replan(self, round_id: int, request: Replan) -> PlanReport:
        step = request.from_step
        if step > 0 and (step != self.from_step or request.executed_states is not None):
            past = request.executed_states if request.executed_states is not None else self._executed(step)
            self.planner.recede(step, past)
        self.from_step = step
        try:
            result = self.planner.plan(request.deadline_s)
        except MtlplanError as err:  # e.g. a region too small for the margin: report, never crash the agent
            return self._report(round_id, None, str(err))
        self.last = result
        return self._report(round_id, result, None)

    def _report(self, round_id: int, result: PlanResult | None, failure: str | None) -> PlanReport:
        if result is None:  # the planner refused outright: report the last plan (or rest) as infeasible
            states, inputs, outputs = self._fallback()
            return PlanReport(self.run, self.agent_id, round_id, self.from_step, "infeasible", outputs, states,
                              inputs, float("-inf"), 0.0, tuple(self.planner.constrained_steps), failure)
        return PlanReport(
            run=self.run, agent=self.agent_id, round=round_id, from_step=self.from_step, status=result.status,
            outputs=result.outputs, states=result.states, inputs=result.inputs, robustness=result.robustness,
            cost=result.cost, constrained_steps=tuple(self.planner.constrained_steps),
            explanation=result.explanation, iterations=result.iterations, binaries=result.binaries,
            solve_s=result.solve_s, constraints=tuple(result.constraints),
        )

    def _fallback(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.last is not None:
            return self.last.states, self.last.inputs, self.last.outputs
        states = [self.x0]
        for _ in range(self.horizon):  # zero input from the start: a trajectory of the dynamics
            states.append(self.dynamics.A @ states[-1])
        rollout = np.array(states)
        return rollout, np.zeros((self.horizon, self.dynamics.nu)), rollout @ self.dynamics.C.T
