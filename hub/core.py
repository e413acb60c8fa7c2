"""The hub's pure coordination logic (Algorithms 13 and 15): reports in, commands out.

:class:`HubCore` never touches a network or a planner. The in-process group
run and the hub process both feed it :class:`PlanReport` s and send the
:class:`HubCommand` s it returns:

- :meth:`HubCore.start` -- round 1: every agent plans its own spec (Alg. 13, 1-3).
- :meth:`HubCore.on_report` -- once every agent asked in the current round has
  answered, one hub step: (Type II) take the next-best assignment and rewrite
  to Type I; if the group robustness is negative, the critical leaf of the
  valuation over joint propositions (Alg. 14) of every violated top-level
  conjunct goes, as "be in my block at step k", to exactly the agents it
  names; and, for every pair of other agents closer than the planned separation,
  the lower-priority one is told to keep clear; when there is nothing to
  add, the cycle is settled (:attr:`HubCore.outcome`).
- :meth:`HubCore.begin_step` -- Alg. 15, once per executed step: new regions,
  re-assignment (a re-assigned team drops its group constraints), re-plan from
  the executed past; then the same loop.

Failures backtrack instead of ending the run at once, in the same round: the
failed agent's last feasible plan stands in for it; a new group leaf it could
not meet is blocked (valuation ``-inf``, DESIGN.md §2) and dropped by its
partners; collision constraints are soft -- dropped first, then escalated
(another side, the other agent yields); a Type II assignment whose leaves are
all blocked (or that used up its backtracks) gives way to the next-best one
(Murty). Only when nothing is left does the cycle end "infeasible", with a
sentence naming the group requirement.
"""
from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hub.collisions import COLLISION_TAG, Batch, CollisionRound, Escalation, min_separation
from hub.groupprops import GroupView, group_view
from hub.reach import out_of_reach, out_of_reach_text, reach_limits
from hub.typeii import AssignmentRound, AssignmentState, assignment_map
from hub.verdict import dense_plans, final_check, plan_hulls
from spec.geometry import Polytope, same_regions
from spec.messages import AddConstraints, DropConstraints, HubCommand, PlanReport, Replan, UpdateRegions
from spec.mtl.ast import And, Formula, to_text
from spec.semantics import Leaf, robustness, valuation
from spec.semantics.dense import motion_model
from spec.templates import TypeI, classify_group
from spec.tube import dynamics_tube, planned_separation
from spec.wire import HubStatus

GROUP_TAG = "group/"
#: how a hub cycle ends
CycleStatus = Literal["satisfied", "infeasible", "timeout"]


@dataclass(frozen=True)
class HubOptions:
    """Limits of the hub loop.

    ``max_rounds``: hub rounds per cycle (the open-loop plan, or one reactive
    step); ``max_assignments``: Type II assignments to try; ``max_backtracks``:
    group leaves an assignment may block before the next one is tried, per
    top-level conjunct of the group formula (independent sub-teams each get
    their budget: 16 groups of 3 shared 6 and gave up at once);
    ``collision_lookahead``: steps after the current one checked for collisions
    (None: to the horizon); ``deadline_s``: planning time each re-plan may take;
    ``reassign_margin``: a reactive step switches to another Type II assignment
    only if it costs less than the current one by this share of the current
    cost's magnitude (hysteresis: plans drift, near-equal costs must not make
    teams drop their constraints back and forth).
    """

    max_rounds: int = 200
    max_assignments: int = 50
    max_backtracks: int = 6
    collision_lookahead: int | None = None
    deadline_s: float | None = None
    reassign_margin: float = 0.1


@dataclass(frozen=True, eq=False)
class HubConfig:
    """What the hub knows of the task: agents (priority order), horizon, margins, regions, group formula."""

    run: str
    agents: tuple[str, ...]
    horizon: int
    dt: float
    rho: float
    safety_radius: float
    regions: Mapping[str, Polytope]
    group_formula: Formula | None
    group_spec: str | None = None
    workspace: Polytope | None = None
    #: the group spec and separation hold over the motion between samples (DESIGN.md §7), not only at them
    continuous: bool = True
    #: that motion: "flat_unicycle" (Bezier curves from [p, v] states) or "linear" (segments)
    model: str = "flat_unicycle"
    #: the centre distance the plans keep (None: the safety radius), see :attr:`separation`
    planned_separation: float | None = None
    #: per-axis speed and acceleration bounds of a double integrator: group leaves out of reach (hub.reach)
    reach_limits: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def separation(self) -> float:
        """safety_radius + 2 tube bounds from a scenario (:func:`spec.tube.planned_separation`)."""
        return self.safety_radius if self.planned_separation is None else self.planned_separation

    @classmethod
    def from_scenario(cls, scenario: Any, run: str = "local") -> HubConfig:
        """From a :class:`spec.scenario.Scenario`."""
        return cls(run=run, agents=scenario.agent_ids, horizon=scenario.horizon, dt=scenario.dt,
                   rho=scenario.rho, safety_radius=scenario.safety_radius, regions=dict(scenario.regions),
                   group_formula=scenario.group_formula, group_spec=scenario.group_spec,
                   workspace=scenario.workspace, continuous=not getattr(scenario, "sampled", False),
                   model=motion_model(scenario.dynamics),
                   planned_separation=planned_separation(scenario.safety_radius, dynamics_tube(scenario.dynamics)),
                   reach_limits=reach_limits(scenario.dynamics))


@dataclass(frozen=True)
class GroupOutcome:
    """How a hub cycle ended, with the numbers the run record shows."""

    status: CycleStatus
    explanation: str | None
    group_robustness: float
    min_separation: float
    assignment: Mapping[str, str]
    assignments_tried: int
    rounds: int


class HubCore(CollisionRound, AssignmentRound):
    """Pure hub state machine; see the module docstring for the protocol."""

    def __init__(self, config: HubConfig, options: HubOptions = HubOptions()) -> None:
        self.config = config
        self.options = options
        self.agents = tuple(config.agents)
        self.regions: dict[str, Polytope] = dict(config.regions)
        self.round = 0
        self.step = 0
        self.reports: dict[str, PlanReport] = {}
        self.outcome: GroupOutcome | None = None
        self.events: list[dict[str, Any]] = []
        self.total_rounds = 0
        #: cycles begun (the open-loop one, one per executed step, more after a change): the process
        #: publishes one status per settled cycle
        self.cycle = 0
        self._usable: dict[str, PlanReport] = {}  # last feasible report per agent
        self.parked: dict[str, np.ndarray] = {}  # robots nobody drives: predicted outputs (H+1, ny), obstacles
        self._pending: dict[str, list] = defaultdict(list)
        self._carried: dict[str, list] = {}
        self._cycle_rounds = 0
        self._waiting: set[str] = set()
        self._executed: dict[str, np.ndarray] = {}
        self._sent: dict[str, list[str]] = {}
        self._batches: dict[str, Batch] = {}
        self._sent_in: dict[str, int] = {}  # group batch tag -> the round that sends it
        self._blocked: set[Leaf] = set()
        self._backtracks = 0
        self._one_leaf = False
        self._escalation = Escalation(config.separation, config.rho, config.dt, config.workspace)
        self._counter = 0
        self._tag_base = ""  # a take-over's tags differ from those of the hub before it (see resume)
        #: agent -> tag prefixes of the constraints a previous hub gave it, kept at a take-over (see resume)
        self._inherited: dict[str, set[str]] = {}
        self._last_failure: str | None = None
        self._assigner: AssignmentState | None = None
        self._view: GroupView | None = None
        if config.group_formula is not None:
            task = classify_group(config.group_formula)
            if isinstance(task, TypeI):
                self._view = group_view(config.group_formula)
            else:
                self._assigner = AssignmentState(task)

    # ------------------------------------------------------------------ protocol
    @property
    def settled(self) -> bool:
        """No report outstanding and the current cycle has an outcome."""
        return not self._waiting and self.outcome is not None

    @property
    def assignment(self) -> dict[str, str]:
        """The current Type II assignment ``{proposition: agent}`` (empty for Type I)."""
        if self._assigner is None or self._assigner.current is None:
            return {}
        return assignment_map(self._assigner.template, self._assigner.current)

    @property
    def assignments_tried(self) -> int:
        return 0 if self._assigner is None else self._assigner.total

    def start(self) -> list[HubCommand]:
        """Round 1: every agent plans for its own spec from the start."""
        self._new_cycle(0)
        for agent in self.agents:
            self._pending.setdefault(agent, [])
        return self._send()

    def begin_step(self, step: int, regions: Mapping[str, Polytope] | None = None,
                   executed: Mapping[str, np.ndarray] | None = None,
                   own_past: Sequence[str] = ()) -> list[HubCommand]:
        """Alg. 15 at executed step ``step``: take new regions, re-assign, re-plan from the executed past.

        ``regions``: the current regions if they may have changed; ``executed``:
        each agent's executed states ``x_0..x_step`` when the caller knows them
        (then that agent re-plans); ``own_past``: agents that re-plan from the
        past they executed themselves (the caller does not know all of it, e.g.
        a restarted hub); agents otherwise keep their plans until a constraint
        asks them to re-plan (from ``step``).
        """
        self._new_cycle(step)
        if regions is not None and not same_regions(regions, self.regions):
            self.regions = dict(regions)
            for agent in self.agents:
                self._pending[agent].append(UpdateRegions(dict(regions)))
            self._drop_all(group=True, collision=True)
            if self._assigner is not None:
                self._assigner.failed = set()
            self.events.append({"step": step, "kind": "regions_changed"})
        self._reassign()
        for agent, states in (executed or {}).items():
            self._pending.setdefault(agent, [])  # the agent re-plans from its measured past
            self._executed[agent] = np.asarray(states, dtype=float)
        for agent in own_past:
            if agent in self.agents:
                self._pending.setdefault(agent, [])
        return self._coordinate()

    def resume(self, step: int, regions: Mapping[str, Polytope], executed: Mapping[str, np.ndarray],
               reports: Mapping[str, PlanReport], last_round: int, keep_constraints: bool = False) -> list[HubCommand]:
        """Take over at executed step ``step``: a restarted hub, or a new team after an agent was lost or came back.

        ``reports`` are the agents' current plans (recovered from them); a
        feasible one stands in for its agent if the first re-plan fails.
        Rounds go on after ``last_round``, so late answers to older rounds are
        ignored. Every agent re-plans from its executed past (``executed``
        where known, else its own); the loop goes on from there.

        A new team (``keep_constraints`` false) makes every agent drop all hub
        constraints it holds: they coordinated another team. A restarted hub
        of the same team keeps them (``keep_constraints``): they are the
        coordination the recovered plans already meet, so the agents re-plan
        warm, as on any step, instead of re-planning alone and having the
        group and collision constraints found again under the realtime budget
        (which made them late for several steps). This core cannot undo them
        one by one: an agent drops all of them when it fails with nothing of
        this core's to blame, and everyone does when the regions or the
        assignment change; this core's tags start after ``last_round`` so they
        never name an old constraint.
        """
        self.round = max(self.round, last_round)
        self.regions = dict(regions)
        for agent, report in reports.items():
            if agent in self.agents:
                self.reports[agent] = report
                if report.feasible:
                    self._usable[agent] = report
        self._new_cycle(step)
        if keep_constraints:
            self._tag_base = f"{last_round}-"
        for agent in self.agents:
            if keep_constraints:
                self._inherited[agent] = {GROUP_TAG, COLLISION_TAG}
            else:
                self._pending[agent] += [DropConstraints(GROUP_TAG), DropConstraints(COLLISION_TAG)]
            self._pending[agent].append(UpdateRegions(dict(regions)))
            if agent in executed:
                self._executed[agent] = np.asarray(executed[agent], dtype=float)
        return self._send()

    def on_report(self, report: PlanReport) -> list[HubCommand]:
        """Take one agent's report; when the round is complete, return the next round's commands."""
        if report.run != self.config.run or report.round != self.round or report.agent not in self._waiting:
            return []
        self.reports[report.agent] = report
        if report.feasible:
            self._usable[report.agent] = report
        self._waiting.discard(report.agent)
        if self._waiting:
            return []
        late = [a for a in self._sent if self.reports[a].status == "timeout"]
        if late:  # out of planning time is not infeasible: keep every constraint, the next cycle goes on
            return self._finish("timeout", f"agent(s) {', '.join(late)} ran out of planning time")
        failed = [a for a in self._sent if not self.reports[a].feasible]
        if failed and not self._recover(failed):
            return []
        return self._coordinate()

    def status(self) -> HubStatus:
        """The per-step status message (``spec.wire.HubStatus``)."""
        value = self.group_robustness()
        outcome = self.outcome
        note = "planning" if outcome is None else (outcome.status if not outcome.explanation
                                                  else f"{outcome.status}: {outcome.explanation}")
        return HubStatus(step=self.step, robustness=value if math.isfinite(value) else None,
                         assignment=self.assignment, rounds=self._cycle_rounds,
                         released=outcome is not None and outcome.status == "satisfied", note=note)

    def group_robustness(self) -> float:
        """Robustness of the original group formula on the current plans (``inf`` without one)."""
        if self.config.group_formula is None:
            return math.inf
        if len(self.reports) < len(self.agents):
            return -math.inf
        return robustness(self.config.group_formula, {a: r.outputs for a, r in self.reports.items()}, self.regions,
                          hull=plan_hulls(self.config, self.reports))

    # ------------------------------------------------------------------ rounds
    def _new_cycle(self, step: int) -> None:
        if self.outcome is not None and self.outcome.status == "infeasible":  # the plans moved on: search afresh
            self._blocked, self._backtracks = set(), 0
        self.step = step
        self.cycle += 1
        self.outcome = None
        self._cycle_rounds = 0
        self._waiting = set()
        self._pending = defaultdict(list, self._carried)  # what a cycle that ended early had not sent yet
        self._carried = {}
        self._executed = {}
        self._escalation.reset(b.pair for b in self._batches.values() if b.pair is not None)
        self._one_leaf = False

    def _send(self) -> list[HubCommand]:
        """One round: every agent with pending actions applies them, then re-plans from the current step."""
        actions, self._pending = self._pending, defaultdict(list)
        self.round += 1
        self._cycle_rounds += 1
        self.total_rounds += 1
        self._waiting = set(actions)
        self._sent = {a: list(dict.fromkeys(c.tag for x in acts if isinstance(x, AddConstraints)
                                            for c in x.constraints))
                      for a, acts in actions.items()}
        commands = []
        for agent in self.agents:
            if agent in actions:
                replan = Replan(self.step, self._executed.get(agent), self.options.deadline_s)
                commands.append(HubCommand(self.config.run, agent, self.round, tuple(actions[agent]) + (replan,)))
        return commands

    def _finish(self, status: CycleStatus, explanation: str | None = None) -> list[HubCommand]:
        # the constraint changes not sent yet are already in the batches: they go out with the next round
        # (dropping them left agents holding constraints the hub had forgotten, and vice versa)
        self._carried = {a: acts for a, acts in self._pending.items() if acts}
        self._pending = defaultdict(list)
        outputs = dense_plans(self.config, self.reports) or {a: r.outputs for a, r in self.reports.items()}
        self.outcome = GroupOutcome(
            status=status,
            explanation=explanation,
            group_robustness=self.group_robustness(),
            min_separation=min_separation(outputs, self.agents) if len(outputs) == len(self.agents) else math.inf,
            assignment=self.assignment,
            assignments_tried=self.assignments_tried,
            rounds=self._cycle_rounds,
        )
        return []

    def _outputs(self) -> dict[str, np.ndarray]:
        """Each agent's last feasible plan: what the hub coordinates on."""
        return {a: r.outputs for a, r in self._usable.items()}

    def _margin(self) -> np.ndarray:
        """The margin the group spec is held to per step: rho from the next step on; 0 for the executed
        past and the step that starts at the measured state (decided, as the agents decide them)."""
        margin = np.full(self.config.horizon + 1, self.config.rho)
        if self.step > 0:
            margin[: self.step + 1] = 0.0
        return margin

    def _tag(self, prefix: str) -> str:
        self._counter += 1
        return f"{prefix}{self._tag_base}{self._counter}/"

    def _add(self, batch: Batch) -> None:
        self._batches[batch.tag] = batch
        for agent, constraints in batch.constraints.items():
            self._pending[agent].append(AddConstraints(constraints))

    def _undo(self, batch: Batch, agents: Sequence[str] | None = None) -> None:
        """Drop ``batch`` from ``agents`` (default: all its members); forget it when nobody holds it."""
        for agent in list(batch.constraints) if agents is None else agents:
            if agent in batch.constraints:
                self._pending[agent].append(DropConstraints(batch.tag))
                del batch.constraints[agent]
        if not batch.constraints:
            self._batches.pop(batch.tag, None)

    def _drop_all(self, group: bool, collision: bool) -> None:
        """Drop every group and/or collision batch from every agent holding one."""
        holders: set[tuple[str, str]] = set()
        for tag, batch in list(self._batches.items()):
            if (batch.is_group and group) or (not batch.is_group and collision):
                holders.update((a, GROUP_TAG if batch.is_group else COLLISION_TAG) for a in batch.constraints)
                del self._batches[tag]
        for agent, prefixes in self._inherited.items():
            dropped = {p for p in prefixes if (p == GROUP_TAG and group) or (p == COLLISION_TAG and collision)}
            holders.update((agent, p) for p in dropped)
            prefixes -= dropped
        for agent, prefix in sorted(holders):
            self._pending[agent].append(DropConstraints(prefix))
        if group:
            self._blocked = set()
            self._backtracks = 0

    # ------------------------------------------------------------------ failures
    def _recover(self, failed: Sequence[str]) -> bool:
        """Undo what made agents infeasible (pending for the next round); False if the cycle ended."""
        # what each failed agent got and held before any undo: partners failing on one shared group leaf
        # must each see it (the first undo would leave the next with nothing new, as if its own spec failed)
        # (and a group batch no feasible plan of the agent has held yet: see _behind)
        sent = {a: [self._batches[t] for t in self._sent.get(a, []) if t in self._batches]
                + [b for b in self._batches.values() if b.is_group and b.tag not in self._sent.get(a, ())
                   and a in self._behind(b)] for a in failed}
        holding = {a: [b for b in self._batches.values() if a in b.constraints] for a in failed}
        handled: set[str] = set()
        for agent in failed:
            report = self.reports[agent]
            why = report.explanation or report.status
            if agent not in self._usable:
                self._finish("infeasible", f"agent {agent} cannot meet its own spec: {why}")
                return False
            new = [b for b in sent[agent] if b.tag not in handled]
            held = [b for b in holding[agent] if b.tag not in handled]
            if not new and any(b.tag in handled for b in sent[agent]):
                self._pending.setdefault(agent, [])  # its partner's failure already undid what it got
                continue
            handled.update(b.tag for b in new)
            squares = [b for b in held if not b.is_group]
            groups = [b for b in new if b.is_group]
            self._pending.setdefault(agent, [])  # the failed agent re-plans in any case
            if not new:  # old constraints no longer fit (new regions, drift of the executed past): re-derive
                if self._inherited.get(agent):  # those of the hub before this one: drop them all
                    self._pending[agent] += [DropConstraints(prefix) for prefix in sorted(self._inherited.pop(agent))]
                    continue
                if not held:
                    self._finish("infeasible", f"agent {agent} cannot meet its own spec: {why}")
                    return False
                for batch in held:
                    self._undo(batch)
                continue
            if squares and groups and not all(b.retried for b in groups):
                for batch in groups:  # collision rules are soft: retry the group constraints without them
                    batch.retried = True
                for square in squares:
                    self._undo(square, [agent])
                continue
            if len(groups) > 1:  # several new leaves: cannot tell which one failed; one per round from now
                self._one_leaf = True
                for batch in groups:
                    self._undo(batch)
            elif groups:
                batch = groups[0]
                leaf = batch.group_leaf
                self._blocked.add(leaf)
                self._backtracks += 1
                self._last_failure = f"{self._group.describe(leaf, self.config.dt)}: agent {agent}: {why}"
                self.events.append({"step": self.step, "kind": "group_backtrack", "agents": [agent],
                                    "leaf": leaf.prop, "at_step": leaf.step})
                self._undo(batch)
            for batch in new:
                if not batch.is_group:  # escalate this pair's collision rule
                    assert batch.pair is not None, "a collision batch names its pair"
                    self._escalation.escalate(batch.pair)
                    self._undo(batch)
        return True

    def _give_up(self) -> list[HubCommand]:
        """End the cycle as infeasible, naming the group requirement and the last failure."""
        reason = self._last_failure or "every choice of critical step is blocked"
        formula = self.config.group_formula
        assert formula is not None, "only a group spec can be given up on"
        spec_text = " ".join((self.config.group_spec or to_text(formula)).split())
        if self._assigner is None:
            return self._finish("infeasible", f"group spec '{spec_text}' cannot be met: {reason}")
        return self._finish(
            "infeasible",
            f"group spec '{spec_text}' cannot be met: no assignment of agents worked "
            f"({self._assigner.total} tried); last failure: {reason}",
        )

    # ------------------------------------------------------------------ the group formula
    @property
    def _group(self) -> GroupView:
        """The joint propositions of the Type I formula coordinated now (set whenever there is one)."""
        assert self._view is not None, "no Type I group formula to coordinate"
        return self._view

    # ------------------------------------------------------------------ one hub step
    def _coordinate(self) -> list[HubCommand]:
        """Add the next constraints (group first, then collisions) to the pending round and send it."""
        if self._cycle_rounds >= self.options.max_rounds:
            return self._finish("timeout", f"no satisfying group plan within {self.options.max_rounds} hub rounds")
        if self._assigner is not None and self._assigner.current is None and not self._next_assignment():
            return self._give_up()
        outputs = self._outputs()
        hulls = plan_hulls(self.config, self._usable)
        group_ok = self.config.group_formula is None or robustness(self.config.group_formula, outputs,
                                                                   self.regions, self._margin(), hulls) >= -1e-5
        if not group_ok:
            while not self._group_step(outputs, hulls):
                if not self._assignment_failed():
                    return self._give_up()
        failure = self._collision_step(outputs, hulls, busy=set(self._pending))
        if failure is not None:
            return self._finish("infeasible", failure)
        if self._pending:
            return self._send()
        complete = len(self._usable) == len(self.agents)  # the final check, once every agent has a plan
        failure = final_check(self.config, self.regions, self._usable, self.step) if complete else None
        return self._finish("infeasible", failure) if failure is not None else self._finish("satisfied")

    @property
    def backtrack_budget(self) -> int:
        """Group leaves the current formula may block: ``max_backtracks`` per top-level conjunct."""
        parts = len(self._view.formula.args) if self._view is not None and isinstance(self._view.formula, And) else 1
        return self.options.max_backtracks * parts

    def _group_step(self, outputs: Mapping[str, np.ndarray], hulls: Mapping[str, np.ndarray] | None = None) -> bool:
        """Constrain group critical leaves (Alg. 13, 13 and 20-22) for exactly the agents they name.

        Every violated conjunct of a top-level ``&`` must hold anyway, so each
        gets its own critical leaf in the same round (one leaf per round after
        a failure that several new leaves could have caused). False when the
        current Type I formula cannot be met any more.
        """
        if self._backtracks > self.backtrack_budget:
            return False
        view = self._group
        now = {a: self._executed[a][-1] if a in self._executed else r.states[self.step]
               for a, r in self._usable.items()}  # where the agents are: leaves they cannot reach in time go too
        reach = out_of_reach(view, now, self.regions, self.step, self.config.horizon, self.config.dt,
                             self.config.reach_limits)
        blocked = self._blocked | view.frozen_leaves(self.step) | reach  # x_0..x_step are fixed: leaves decided
        steps = sorted(set().union(*(r.constrained_steps for r in self._usable.values())))
        regions = view.regions(self.regions)
        trajectories = view.trajectories(outputs)
        joint_hulls = None if hulls is None else view.trajectories(hulls)
        parts = view.formula.args if isinstance(view.formula, And) and not self._one_leaf else (view.formula,)
        leaves: list[Leaf] = []
        for part in parts:
            crit = valuation(part, trajectories, regions, steps, blocked, self._margin(), joint_hulls)
            if crit.value >= 0:
                continue
            if crit.leaf is None or crit.value == -math.inf:
                if reach:
                    self._last_failure = f"every step left is blocked, {out_of_reach_text(view, reach, self.agents)}"
                return False
            if crit.leaf not in leaves:
                leaves.append(crit.leaf)
        if not leaves:  # the rewritten formula holds though the original does not: nothing left to constrain
            return False
        active = {b.leaf: b for b in self._batches.values() if b.is_group}
        for leaf in leaves:
            if leaf in active:  # a plan that breaks its own hub constraint: never constrain it twice; but plans
                behind = self._behind(active[leaf])  # made before it (a cycle cut short) say nothing: re-plan
                for agent in behind:
                    self._pending.setdefault(agent, [])
                if not behind:
                    self._blocked.add(leaf)
                    self._backtracks += 1
                continue
            tag = self._tag(GROUP_TAG)
            self._sent_in[tag] = self.round + 1  # the next round sends it (what _finish left over goes with it)
            constraints = view.constraints(leaf, self.regions, self.config.dt, tag)
            self._add(Batch(tag, {a: (c,) for a, c in constraints.items()}, leaf=leaf))
        return True

    def _behind(self, batch: Batch) -> list[str]:
        """The members of group ``batch`` whose last feasible plan does not hold it: made before the round that
        sent it (in realtime a cycle cut short at the step's end leaves the answers to that round unread)."""
        sent = self._sent_in.get(batch.tag, 0)
        return [a for a in batch.constraints if a not in self._usable or self._usable[a].round < sent]
