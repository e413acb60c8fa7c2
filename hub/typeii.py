"""Type II group specs: assign agents to the propositions of each template, rewrite as Type I (§6.4.2).

For template proposition ``p_j`` and agent ``l`` the cost is
``Phi[j, l] = -valuation(phi_lj, y^l)`` with

- reachability / reach-avoid: ``phi_lj = F[I1] G[I2] p_j`` (eq. 6.7),
- sequencing: ``phi_lj = F[W_j] p_j``, ``W_j`` the accumulated window
  ``[sum lo_i, sum hi_i]`` over the first j windows,

evaluated on agent l's current trajectory with its constrained steps (Def. 4.5),
in the semantics the hub coordinates in: with ``hulls`` (each agent's control
points of every step's curve, :func:`hub.verdict.plan_hulls`) the continuous
one of DESIGN.md §7 (a ``G`` window holds on the whole motion between its
samples, as the rewritten Type I formula must), else at the samples only
(``--sampled``).
A ``-inf`` valuation (no way to get there) forbids the pair; ``+inf`` is
clipped below the finite costs. Each template instance of an ``&``/``|``
combination is assigned on its own (one distinct agent per proposition), and
the combinations are enumerated best-first (:func:`hub.assignment.k_best_product`).

Rewrites (with assignment ``h``): reachability ``F[I1] G[I2] (p_1@h_1 & ..)``
(eq. 6.8); reach-avoid ``(& of !p_j@a over EVERY agent a) U[I1] G[I2] (p_1@h_1 & ..)``
— eq. 6.13 keeps only the assigned agents out, but a bare ``!p`` says no agent
is in ``p``, so all are kept out; sequencing ``F[I1] (p_1@h_1 & F[I2] (..))``
(eq. 6.18).

:class:`AssignmentRound` is the hub core's part that takes, re-ranks and gives up assignments.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hub.assignment import k_best_assignments, k_best_product
from hub.groupprops import GroupView, group_view
from hub.verdict import plan_hulls
from spec.geometry import Polytope
from spec.messages import PlanReport
from spec.mtl.ast import Always, And, Eventually, Formula, Interval, Literal, Or, Prop, Until
from spec.semantics import Leaf, valuation
from spec.templates import Combination, Reachability, ReachAvoid, Sequencing, Template

_POINT = Interval(0, 0)
Instance = Reachability | ReachAvoid | Sequencing
#: one tuple of agents per template instance (in :func:`instances` order), one agent per proposition
Assignment = tuple[tuple[str, ...], ...]


@dataclass
class AssignmentState:
    """The hub's Type II state: the template, the best-first stream of assignments, the current one."""

    template: Template
    ranking: Iterator[tuple[float, Assignment]] | None = None
    current: Assignment | None = None
    tried: int = 0  # taken from the current ranking (bounded by HubOptions.max_assignments)
    total: int = 0  # taken over the whole run (reported)
    failed: set[Assignment] = field(default_factory=set)  # assignments that failed since the regions last changed

    def take(self, assignment: Assignment) -> None:
        """``assignment`` is the current one from now on."""
        self.current = assignment
        self.tried += 1
        self.total += 1

    def fail(self) -> None:
        """The current assignment failed: it is not tried again until the regions change."""
        assert self.current is not None, "an assignment is in use when it fails"
        self.failed.add(self.current)
        self.current = None

    def take_next(self, rank: Callable[[], Iterator[tuple[float, Assignment]]], limit: int) -> Assignment | None:
        """The best assignment that has not failed, from the current ranking (``rank()`` makes one when there is
        none), taken as the current one; None when the ranking is exhausted or ``limit`` came from it."""
        if self.ranking is None:
            self.ranking = rank()
        while self.tried < limit:
            best = next(self.ranking, None)
            if best is None:
                return None
            if best[1] not in self.failed:
                self.take(best[1])
                return best[1]
        return None

    def cheaper(self, best: tuple[float, Assignment] | None, cost: float, margin: float) -> Assignment | None:
        """Alg. 15 steps 13-16: the head ``best`` of a fresh ranking if it has not failed and costs less than the
        current assignment's ``cost`` by more than ``margin * |cost|``, else None.  The ranking restarts either
        way: a later failure re-ranks on the plans of that time."""
        self.ranking, self.tried = None, 0
        if best is None or best[1] == self.current or best[1] in self.failed:
            return None
        return best[1] if best[0] < cost - (margin * abs(cost) + 1e-9) else None


def instances(template: Template) -> list[Instance]:
    """The template instances of a (possibly nested) combination, left to right."""
    if isinstance(template, Combination):
        return [leaf for part in template.parts for leaf in instances(part)]
    return [template]


def _held(props: Sequence[Formula], hold: Interval) -> Formula:
    body = props[0] if len(props) == 1 else And(tuple(props))
    return body if hold == _POINT else Always(body, hold)


def _probe(instance: Instance, j: int) -> Formula:
    """The single-agent formula whose valuation prices assigning an agent to ``instance.props[j]``."""
    prop = Literal(Prop(instance.props[j]))
    if isinstance(instance, Sequencing):
        windows = instance.windows[: j + 1]
        window = Interval(sum(w.lo for w in windows), sum(w.hi for w in windows))
        return Eventually(prop, window)
    return Eventually(_held([prop], instance.hold), instance.reach)


def cost_matrix(instance: Instance, agents: Sequence[str], outputs: Mapping[str, np.ndarray],
                constrained_steps: Mapping[str, Sequence[int]], regions: Mapping[str, Polytope],
                hulls: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
    """``Phi[j, l] = -valuation`` (rows: the instance's propositions, columns: agents); continuous with
    ``hulls`` (agent -> control points ``(H, m, ny)``), else sampled."""
    values = np.empty((len(instance.props), len(agents)))
    for j in range(len(instance.props)):
        probe = _probe(instance, j)
        for col, agent in enumerate(agents):
            values[j, col] = valuation(probe, outputs[agent], regions, constrained_steps.get(agent, ()),
                                       hull=None if hulls is None else hulls[agent]).value
    cost = -values
    finite = cost[np.isfinite(cost)]
    floor = (finite.min() - 1.0 - np.ptp(finite)) if finite.size else 0.0
    cost[np.isneginf(cost)] = floor
    return cost


def ranked_assignments(template: Template, agents: Sequence[str], outputs: Mapping[str, np.ndarray],
                       constrained_steps: Mapping[str, Sequence[int]], regions: Mapping[str, Polytope],
                       hulls: Mapping[str, np.ndarray] | None = None) -> Iterator[tuple[float, Assignment]]:
    """Every assignment for ``template`` in non-decreasing total cost (Murty per instance, then products);
    ``hulls`` as in :func:`cost_matrix`."""
    streams = []
    for instance in instances(template):
        cost = cost_matrix(instance, agents, outputs, constrained_steps, regions, hulls)
        streams.append(((total, tuple(agents[c] for c in cols)) for total, cols in k_best_assignments(cost)))
    return k_best_product(streams)


def assignment_cost(template: Template, assignment: Assignment, agents: Sequence[str],
                    outputs: Mapping[str, np.ndarray], constrained_steps: Mapping[str, Sequence[int]],
                    regions: Mapping[str, Polytope], hulls: Mapping[str, np.ndarray] | None = None) -> float:
    """Total cost of a given assignment on the current trajectories (``inf`` if a pair is forbidden);
    ``hulls`` as in :func:`cost_matrix`."""
    total = 0.0
    for instance, chosen in zip(instances(template), assignment):
        cost = cost_matrix(instance, agents, outputs, constrained_steps, regions, hulls)
        total += float(sum(cost[j, agents.index(a)] for j, a in enumerate(chosen)))
    return total


def rewrite(template: Template, assignment: Assignment, agents: Sequence[str]) -> Formula:
    """The Type I formula of ``template`` under ``assignment`` (eq. 6.8, 6.13 with every agent kept out, 6.18)."""
    chosen = iter(assignment)

    def visit(node: Template) -> Formula:
        if isinstance(node, Combination):
            parts = tuple(visit(p) for p in node.parts)
            return (And if node.conjunctive else Or)(parts)
        who = next(chosen)
        props = [Literal(Prop(p, a)) for p, a in zip(node.props, who)]
        if isinstance(node, Reachability):
            return Eventually(_held(props, node.hold), node.reach)
        if isinstance(node, ReachAvoid):
            outside = tuple(Literal(Prop(p, a), negated=True) for p in node.props for a in agents)
            lhs = outside[0] if len(outside) == 1 else And(outside)
            return Until(lhs, _held(props, node.hold), node.reach)
        tail: Formula | None = None
        for prop, window in reversed(list(zip(props, node.windows))):
            tail = Eventually(prop if tail is None else And((prop, tail)), window)
        assert tail is not None, "a sequencing template has at least one window"
        return tail

    return visit(template)


def assignment_map(template: Template, assignment: Assignment) -> dict[str, str]:
    """``{proposition: agent}`` for the run record; a proposition in several instances gets ``name#i``."""
    out: dict[str, str] = {}
    for i, (instance, chosen) in enumerate(zip(instances(template), assignment)):
        for prop, agent in zip(instance.props, chosen):
            out[prop if prop not in out else f"{prop}#{i + 1}"] = agent
    return out


class AssignmentRound:
    """The Type II part of a hub round, mixed into :class:`hub.core.HubCore` (its state: ``config``,
    ``options``, ``agents``, ``step``, ``regions``, ``events``, the feasible plans, the Type II state and
    the group search it restarts)."""

    # the hub core's state this part reads and changes (declared for the type checker; HubCore sets it)
    config: Any
    options: Any
    agents: tuple[str, ...]
    step: int
    regions: dict[str, Polytope]
    events: list[dict[str, Any]]
    _usable: dict[str, PlanReport]
    _assigner: AssignmentState | None
    _view: GroupView | None
    _blocked: set[Leaf]
    _backtracks: int
    _last_failure: str | None

    if TYPE_CHECKING:  # HubCore's (defined there; no stubs here at run time to shadow them)
        @property
        def assignment(self) -> dict[str, str]: ...

        def _outputs(self) -> dict[str, np.ndarray]: ...

        def _drop_all(self, group: bool, collision: bool) -> None: ...

    def _assignment_failed(self) -> bool:
        """The current Type I formula cannot be met: move to the next assignment; False if none is left."""
        if self._assigner is None:
            return False
        self.events.append({"step": self.step, "kind": "assignment_failed", "assignment": self.assignment})
        self._assigner.fail()
        self._drop_all(group=True, collision=False)
        return self._next_assignment()

    @property
    def _typeii(self) -> AssignmentState:
        """The Type II state (only a Type II group task gets here)."""
        assert self._assigner is not None, "not a Type II group task"
        return self._assigner

    def _next_assignment(self) -> bool:
        chosen = self._typeii.take_next(self._ranking, self.options.max_assignments)
        if chosen is not None:
            self._use(chosen)
        return chosen is not None

    def _ranking(self) -> Iterator[tuple[float, Assignment]]:
        """Assignments over the agents with a feasible plan (one that just joined may have none yet)."""
        steps = {a: r.constrained_steps for a, r in self._usable.items()}
        planned = tuple(a for a in self.agents if a in self._usable)
        return ranked_assignments(self._typeii.template, planned, self._outputs(), steps, self.regions,
                                  plan_hulls(self.config, self._usable))

    def _use(self, assignment: Assignment) -> None:
        """Coordinate the Type I formula of ``assignment`` (already the current one) from a fresh search."""
        self._view = group_view(rewrite(self._typeii.template, assignment, self.agents))
        self._blocked = set()
        self._backtracks = 0
        self._last_failure = None
        self.events.append({"step": self.step, "kind": "assigned", "assignment": self.assignment})

    def _reassign(self) -> None:
        """Alg. 15 steps 13-16: re-rank the assignments on the current plans; switch to a clearly cheaper one."""
        assigner = self._assigner
        if assigner is None or assigner.current is None or len(self._usable) < len(self.agents):
            return
        steps = {a: r.constrained_steps for a, r in self._usable.items()}
        current = assignment_cost(assigner.template, assigner.current, self.agents, self._outputs(), steps,
                                  self.regions, plan_hulls(self.config, self._usable))
        better = assigner.cheaper(next(self._ranking(), None), current, self.options.reassign_margin)
        if better is None:
            return
        self._drop_all(group=True, collision=False)
        assigner.take(better)
        self._use(better)
        self.events[-1]["kind"] = "reassigned"
