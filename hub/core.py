"""The hub's pure coordination logic (Algorithms 13 and 15): reports in, commands out.

:class:`HubCore` never touches a network or a planner. The in-process group
run and the hub process both feed it :class:`PlanReport` s and send the
:class:`HubCommand` s it returns:

- :meth:`HubCore.start` -- round 1: every agent plans its own spec (Alg. 13, 1-3).
- :meth:`HubCore.on_report` -- once every agent asked in the current round has
  answered, one hub step: (Type II) pick the next-best assignment and rewrite
  to Type I; if the group robustness is negative, the group critical leaf of
  the valuation over joint propositions (Alg. 14) goes, as "be in my block at
  step k", to exactly the agents it names; else, if two agents come closer
  than the safety radius, the lower-priority one gets an avoidance square;
  else the cycle is settled (:attr:`HubCore.outcome`).
- :meth:`HubCore.begin_step` -- Alg. 15, once per executed step: new regions,
  re-assignment (a re-assigned team drops its group constraints), re-plan from
  the executed past; then the same loop.

Failures backtrack instead of ending the run at once: an agent that cannot
meet a new group constraint blocks that leaf (valuation ``-inf``, DESIGN.md
§2) and its partners drop it; collision squares are dropped first (they are
soft: re-derived each round); a Type II assignment whose leaves are all
blocked (or that used up its backtracks) gives way to the next-best one
(Murty), and only when none is left is the group spec reported infeasible.
"""
from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from hub.collisions import avoidance, find_conflicts, min_separation, yielder
from hub.groupprops import GroupView, group_view
from hub.typeii import Assignment, assignment_cost, assignment_map, ranked_assignments, rewrite
from spec.geometry import Polytope
from spec.messages import AddConstraints, DropConstraints, HubCommand, HubConstraint, PlanReport, Replan, UpdateRegions
from spec.mtl.ast import Formula, to_text
from spec.semantics import Leaf, robustness, valuation
from spec.templates import TypeI, classify_group
from spec.wire import HubStatus

GROUP_TAG = "group/"
COLLISION_TAG = "collision/"
OUTCOMES = ("satisfied", "infeasible", "timeout")


@dataclass(frozen=True)
class HubOptions:
    """Limits of the hub loop.

    ``max_rounds``: hub rounds per cycle (the open-loop plan, or one reactive
    step); ``max_assignments``: Type II assignments to try; ``max_backtracks``:
    group leaves an assignment may block before the next one is tried;
    ``collision_lookahead``: steps after the current one checked for collisions
    (None: to the horizon); ``deadline_s``: planning time each re-plan may take.
    """

    max_rounds: int = 200
    max_assignments: int = 50
    max_backtracks: int = 6
    collision_lookahead: int | None = None
    deadline_s: float | None = None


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

    @classmethod
    def from_scenario(cls, scenario: Any, run: str = "local") -> HubConfig:
        """From a :class:`spec.scenario.Scenario`."""
        return cls(run=run, agents=scenario.agent_ids, horizon=scenario.horizon, dt=scenario.dt,
                   rho=scenario.rho, safety_radius=scenario.safety_radius, regions=dict(scenario.regions),
                   group_formula=scenario.group_formula, group_spec=scenario.group_spec)


@dataclass(frozen=True)
class GroupOutcome:
    """How a hub cycle ended: ``status`` in :data:`OUTCOMES`, with the numbers the run record shows."""

    status: str
    explanation: str | None
    group_robustness: float
    min_separation: float
    assignment: Mapping[str, str]
    assignments_tried: int
    rounds: int


@dataclass
class _Batch:
    """Constraints added together under one tag: a group leaf for its members, or one collision square."""

    tag: str
    constraints: dict[str, HubConstraint]
    leaf: Leaf | None = None
    pair: tuple[str, str] | None = None  # (yielder, other) for a collision square
    retried: bool = False

    @property
    def is_group(self) -> bool:
        return self.leaf is not None


@dataclass
class _Assigner:
    """Type II state: the template, the best-first stream of assignments, the current one."""

    template: Any
    ranking: Iterator[tuple[float, Assignment]] | None = None
    current: Assignment | None = None
    tried: int = 0  # taken from the current ranking (bounded by HubOptions.max_assignments)
    total: int = 0  # taken over the whole run (reported)


class HubCore:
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
        self._cycle_rounds = 0
        self._waiting: set[str] = set()
        self._executed: dict[str, np.ndarray] = {}
        self._sent: dict[str, list[str]] = {}
        self._batches: dict[str, _Batch] = {}
        self._blocked: set[Leaf] = set()
        self._backtracks = 0
        self._failed_yields: set[tuple[str, str, int]] = set()
        self._counter = 0
        self._last_failure: str | None = None
        self._assigner: _Assigner | None = None
        self._view: GroupView | None = None
        if config.group_formula is not None:
            task = classify_group(config.group_formula)
            if isinstance(task, TypeI):
                self._view = group_view(config.group_formula)
            else:
                self._assigner = _Assigner(task)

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

    @property
    def rewritten(self) -> Formula | None:
        """The Type I formula (over joint propositions) the hub currently plans for."""
        return None if self._view is None else self._view.formula

    def start(self) -> list[HubCommand]:
        """Round 1: every agent plans for its own spec from the start."""
        self._new_cycle(0)
        return self._send({a: [] for a in self.agents})

    def begin_step(self, step: int, regions: Mapping[str, Polytope] | None = None,
                   executed: Mapping[str, np.ndarray] | None = None) -> list[HubCommand]:
        """Alg. 15 at executed step ``step``: take new regions, re-assign, re-plan from the executed past.

        ``regions``: the current regions if they may have changed; ``executed``:
        each agent's executed states ``x_0..x_step`` when the caller knows them
        (then that agent re-plans); agents otherwise keep their plans until a
        constraint asks them to re-plan (from ``step``).
        """
        self._new_cycle(step)
        actions: dict[str, list] = defaultdict(list)
        if regions is not None and not _same_regions(regions, self.regions):
            self.regions = dict(regions)
            for agent in self.agents:
                actions[agent].append(UpdateRegions(dict(regions)))
            self._drop_all(actions, group=True, collision=True)
            self._failed_yields = set()
            self.events.append({"step": step, "kind": "regions_changed"})
        self._reassign(actions)
        for agent, states in (executed or {}).items():
            actions.setdefault(agent, [])  # the agent re-plans from its measured past
            self._executed[agent] = np.asarray(states, dtype=float)
        if actions:
            return self._send(actions)
        return self._coordinate()

    def on_report(self, report: PlanReport) -> list[HubCommand]:
        """Take one agent's report; when the round is complete, return the next round's commands."""
        if report.run != self.config.run or report.round != self.round or report.agent not in self._waiting:
            return []
        self.reports[report.agent] = report
        self._waiting.discard(report.agent)
        if self._waiting:
            return []
        failed = [a for a in self._sent if not self.reports[a].feasible]
        return self._recover(failed) if failed else self._coordinate()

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
        if self.config.group_formula is None or len(self.reports) < len(self.agents):
            return math.inf if self.config.group_formula is None else -math.inf
        return robustness(self.config.group_formula, self._outputs(), self.regions)

    # ------------------------------------------------------------------ rounds
    def _new_cycle(self, step: int) -> None:
        self.step = step
        self.outcome = None
        self._cycle_rounds = 0
        self._waiting = set()
        self._executed: dict[str, np.ndarray] = {}

    def _send(self, actions: Mapping[str, Sequence[Any]]) -> list[HubCommand]:
        """One round: every listed agent applies its actions, then re-plans from the current step."""
        self.round += 1
        self._cycle_rounds += 1
        self.total_rounds += 1
        self._waiting = set(actions)
        self._sent = {a: [c.tag for x in acts if isinstance(x, AddConstraints) for c in x.constraints]
                      for a, acts in actions.items()}
        commands = []
        for agent in self.agents:
            if agent not in actions:
                continue
            replan = Replan(self.step, self._executed.get(agent), self.options.deadline_s)
            commands.append(HubCommand(self.config.run, agent, self.round, tuple(actions[agent]) + (replan,)))
        return commands

    def _finish(self, status: str, explanation: str | None = None) -> list[HubCommand]:
        outputs = self._outputs()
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
        return {a: r.outputs for a, r in self.reports.items()}

    def _tag(self, prefix: str) -> str:
        self._counter += 1
        return f"{prefix}{self._counter}/"

    def _add(self, actions: dict[str, list], batch: _Batch) -> None:
        self._batches[batch.tag] = batch
        for agent, constraint in batch.constraints.items():
            actions[agent].append(AddConstraints((constraint,)))

    def _undo(self, actions: dict[str, list], batch: _Batch, agents: Sequence[str] | None = None) -> None:
        """Drop ``batch`` from ``agents`` (default: all its members); forget it when nobody holds it."""
        for agent in list(batch.constraints) if agents is None else agents:
            if agent in batch.constraints:
                actions[agent].append(DropConstraints(batch.tag))
                del batch.constraints[agent]
        if not batch.constraints:
            self._batches.pop(batch.tag, None)

    def _drop_all(self, actions: dict[str, list], group: bool, collision: bool) -> None:
        """Drop every group and/or collision batch from every agent holding one."""
        holders = set()
        for tag, batch in list(self._batches.items()):
            if batch.is_group and group or not batch.is_group and collision:
                holders.update((a, GROUP_TAG if batch.is_group else COLLISION_TAG) for a in batch.constraints)
                del self._batches[tag]
        for agent, prefix in sorted(holders):
            actions[agent].append(DropConstraints(prefix))
        if group:
            self._blocked = set()
            self._backtracks = 0

    # ------------------------------------------------------------------ failures
    def _recover(self, failed: Sequence[str]) -> list[HubCommand]:
        """Undo what made agents infeasible; end the cycle only when nothing is left to undo."""
        actions: dict[str, list] = defaultdict(list)
        for agent in failed:
            report = self.reports[agent]
            why = report.explanation or report.status
            new = [self._batches[t] for t in self._sent.get(agent, []) if t in self._batches]
            squares = [b for b in self._batches.values() if not b.is_group and agent in b.constraints]
            if not new:
                held = [b for b in self._batches.values() if agent in b.constraints]
                if not held:
                    return self._finish("infeasible", f"agent {agent} cannot meet its own spec: {why}")
                for batch in held:  # old constraints no longer fit (new regions, executed drift): re-derive
                    self._undo(actions, batch)
                continue
            for batch in new:
                if batch.is_group:
                    if squares and not batch.retried:
                        batch.retried = True
                        for square in squares:
                            self._undo(actions, square, [agent])
                        actions.setdefault(agent, [])  # re-plan with the group constraint, without the squares
                        continue
                    self._blocked.add(batch.leaf)
                    self._backtracks += 1
                    self._last_failure = f"{self._view.describe(batch.leaf, self.config.dt)}: agent {agent}: {why}"
                    self.events.append({"step": self.step, "kind": "group_backtrack", "agents": [agent],
                                        "leaf": batch.leaf.prop, "at_step": batch.leaf.step})
                    self._undo(actions, batch)
                else:
                    who, other = batch.pair
                    self._failed_yields.add((who, other, batch.constraints[who].step))
                    self._undo(actions, batch)
        if not actions:
            return self._coordinate()
        return self._send(actions)

    def _assignment_failed(self) -> list[HubCommand]:
        """The current Type I formula cannot be met: try the next assignment, or report the group requirement."""
        if self._assigner is None:
            return self._give_up()
        self.events.append({"step": self.step, "kind": "assignment_failed", "assignment": self.assignment})
        self._assigner.current = None
        actions: dict[str, list] = defaultdict(list)
        self._drop_all(actions, group=True, collision=False)
        if not self._next_assignment():
            return self._give_up()
        return self._send(actions) if actions else self._coordinate()

    def _give_up(self) -> list[HubCommand]:
        """End the cycle as infeasible, naming the group requirement and the last failure."""
        reason = self._last_failure or "every choice of critical step is blocked"
        spec_text = " ".join((self.config.group_spec or to_text(self.config.group_formula)).split())
        if self._assigner is None:
            return self._finish("infeasible", f"group spec '{spec_text}' cannot be met: {reason}")
        return self._finish(
            "infeasible",
            f"group spec '{spec_text}' cannot be met: no assignment of agents worked "
            f"({self._assigner.total} tried); last failure: {reason}",
        )

    # ------------------------------------------------------------------ assignment
    def _next_assignment(self) -> bool:
        assigner = self._assigner
        if assigner.ranking is None:
            assigner.ranking = self._ranking()
        if assigner.tried >= self.options.max_assignments:
            return False
        best = next(assigner.ranking, None)
        if best is None:
            return False
        self._use(best[1])
        return True

    def _ranking(self) -> Iterator[tuple[float, Assignment]]:
        steps = {a: r.constrained_steps for a, r in self.reports.items()}
        return ranked_assignments(self._assigner.template, self.agents, self._outputs(), steps, self.regions)

    def _use(self, assignment: Assignment) -> None:
        assigner = self._assigner
        assigner.current = assignment
        assigner.tried += 1
        assigner.total += 1
        self._view = group_view(rewrite(assigner.template, assignment, self.agents))
        self._blocked = set()
        self._backtracks = 0
        self._last_failure = None
        self.events.append({"step": self.step, "kind": "assigned", "assignment": self.assignment})

    def _reassign(self, actions: dict[str, list]) -> None:
        """Alg. 15 steps 13-16: switch to a strictly cheaper assignment on the current plans."""
        assigner = self._assigner
        if assigner is None or assigner.current is None or len(self.reports) < len(self.agents):
            return
        ranking = self._ranking()
        best = next(ranking, None)
        steps = {a: r.constrained_steps for a, r in self.reports.items()}
        current = assignment_cost(assigner.template, assigner.current, self.agents, self._outputs(), steps, self.regions)
        if best is None or best[1] == assigner.current or not best[0] < current - 1e-9:
            return
        self._drop_all(actions, group=True, collision=False)
        assigner.ranking = ranking
        assigner.tried = 0
        self._use(best[1])
        self.events[-1]["kind"] = "reassigned"

    # ------------------------------------------------------------------ one hub step
    def _coordinate(self) -> list[HubCommand]:
        if self._cycle_rounds >= self.options.max_rounds:
            return self._finish("timeout", f"no satisfying group plan within {self.options.max_rounds} hub rounds")
        if self._assigner is not None and self._assigner.current is None and not self._next_assignment():
            return self._give_up()
        outputs = self._outputs()
        if self.group_robustness() < 0:
            return self._group_step(outputs)
        return self._collision_step(outputs)

    def _group_step(self, outputs: Mapping[str, np.ndarray]) -> list[HubCommand]:
        """Constrain the group critical leaf (Alg. 13, 13 and 20-22) for exactly the agents it names."""
        if self._backtracks > self.options.max_backtracks:
            return self._assignment_failed()
        view = self._view
        blocked = self._blocked | (view.frozen_leaves(self.step) if self.step > 0 else set())
        steps = sorted(set().union(*(r.constrained_steps for r in self.reports.values())))
        regions = view.regions(self.regions)
        crit = valuation(view.formula, view.trajectories(outputs), regions, steps, blocked)
        if crit.leaf is None or crit.value == -math.inf:
            return self._assignment_failed()
        active = [b for b in self._batches.values() if b.leaf == crit.leaf]
        if active:
            members = ", ".join(active[0].constraints)
            return self._finish("infeasible", f"agents {members} report plans that break their group constraint "
                                              f"{view.describe(crit.leaf, self.config.dt)}")
        constraints = view.constraints(crit.leaf, self.regions, self.config.dt, self._tag(GROUP_TAG))
        actions: dict[str, list] = defaultdict(list)
        self._add(actions, _Batch(constraints[next(iter(constraints))].tag, constraints, leaf=crit.leaf))
        return self._send(actions)

    def _collision_step(self, outputs: Mapping[str, np.ndarray]) -> list[HubCommand]:
        """One avoidance square per colliding pair, for the lower-priority agent (§6.6)."""
        radius = self.config.safety_radius
        last = self.config.horizon
        if self.options.collision_lookahead is not None:
            last = min(last, self.step + self.options.collision_lookahead)
        conflicts = find_conflicts(outputs, self.agents, radius, self.step + 1, last)
        if not conflicts:
            return self._finish("satisfied")
        actions: dict[str, list] = defaultdict(list)
        priority = {a: r.robustness for a, r in self.reports.items()}
        for conflict in conflicts:
            who, other = yielder(conflict, priority, self.agents)
            if (who, other, conflict.step) in self._failed_yields:
                who, other = other, who
            if (who, other, conflict.step) in self._failed_yields:
                return self._finish(
                    "infeasible",
                    f"agents {conflict.first} and {conflict.second} cannot keep {radius:g} m apart at "
                    f"{conflict.step * self.config.dt:.1f} s: neither can yield",
                )
            tag = self._tag(COLLISION_TAG)
            square = avoidance(who, other, conflict.step, outputs[other][conflict.step], radius, self.config.dt, tag)
            self._add(actions, _Batch(tag, {who: square}, pair=(who, other)))
        self.events.append({"step": self.step, "kind": "collision_avoidance",
                            "pairs": [[c.first, c.second, c.step] for c in conflicts]})
        return self._send(actions)


def _same_regions(a: Mapping[str, Polytope], b: Mapping[str, Polytope]) -> bool:
    if set(a) != set(b):
        return False
    return all(a[n].A.shape == b[n].A.shape and np.array_equal(a[n].A, b[n].A) and np.array_equal(a[n].b, b[n].b)
               for n in a)
