"""The centralised baseline: the whole team as one agent with one MILP (§6.4, for comparison).

Dynamics are stacked block-diagonally: state ``(x^1, .., x^L)``, input
``(u^1, .., u^L)``, output ``(y^1, .., y^L, d^{12}, d^{13}, ..)`` where
``d^{lj} = y^l - y^j`` are the pairwise differences the collision rule needs.
A proposition ``p`` of agent ``a`` becomes the region ``p@a`` of the joint
output space: ``O(p)`` on a's block and, on every other block, the workspace
box bloated by its diameter ``D``. Positions are bounded to the workspace (state
bounds), so those other factors always hold with depth ``>= D`` -- more than any
region's depth -- and the joint signed distance equals ``Dist(y^a, O(p))``
exactly, inside and outside. The joint formula is the conjunction of

- every agent's own spec over its ``p@a``,
- the group spec with ``p@a`` as is, a bare ``p`` as ``p@1 | .. | p@L`` and a
  bare ``!p`` as ``!p@1 & .. & !p@L`` (the group semantics of a bare name),
- ``G !near@l,j`` for every pair: ``d^{lj}`` outside the square ``[-r_s, r_s]^2``
  (the same squares the decentralised hub uses, so ``||y^l - y^j|| >= r_s``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np
from scipy.linalg import block_diag

from spec.dynamics import Dynamics, state_limits, workspace_box
from spec.geometry import Polytope
from spec.mtl.ast import UNBOUNDED, Always, And, Const, Formula, Literal, Or, PnfTransformer, Prop, props


@dataclass(frozen=True, eq=False)
class JointProblem:
    """One planning problem for the whole team, and the map back to each agent's outputs."""

    agents: tuple[str, ...]
    dynamics: Dynamics
    start: np.ndarray
    formula: Formula
    regions: dict[str, Polytope]
    cost_weights: np.ndarray
    ny: int

    def split(self, joint: np.ndarray) -> dict[str, np.ndarray]:
        """Each agent's own output columns (N, ny) from joint outputs (N, >= L ny)."""
        return {a: np.asarray(joint)[:, i * self.ny:(i + 1) * self.ny] for i, a in enumerate(self.agents)}


def _rename(node: Formula, agent: str | None, agents: Sequence[str]) -> Formula:
    """Props of one agent's spec (``agent`` set) or of the group spec (``agent`` None) over joint regions."""
    return _Rename(agent, agents).visit(node)


class _Rename(PnfTransformer):
    """``p`` of agent ``a`` becomes ``p@a``; a group's bare ``p`` becomes ``p@a1 | ... | p@aN`` (any agent),
    so its negation becomes ``!p@a1 & ... & !p@aN``."""

    def __init__(self, agent: str | None, agents: Sequence[str]) -> None:
        self.agent, self.agents = agent, agents

    def visit_Literal(self, node: Literal) -> Formula:
        name, negated = node.prop.name, node.negated
        owner = self.agent if self.agent is not None else node.prop.agent
        if owner is not None:
            return Literal(Prop(f"{name}@{owner}"), negated)
        each = tuple(Literal(Prop(f"{name}@{b}"), negated) for b in self.agents)
        return And(each) if negated else Or(each)


def _names(node: Formula) -> set[str]:
    return {p.name for p in props(node)}


def centralised_problem(scenario: Any, collisions: bool = True) -> JointProblem:
    """The team of a :class:`spec.scenario.Scenario` as one agent (see the module docstring)."""
    agents = scenario.agent_ids
    dyn: Dynamics = scenario.dynamics
    count = len(agents)
    pairs = list(combinations(range(count), 2)) if collisions else []
    ny = dyn.ny
    C_blocks = block_diag(*[dyn.C] * count)
    differences = [C_blocks[l * ny:(l + 1) * ny] - C_blocks[j * ny:(j + 1) * ny] for l, j in pairs]
    C = np.vstack([C_blocks, *differences])

    lo, hi = workspace_box(scenario.workspace)
    x_min, x_max = state_limits(dyn, scenario.workspace)  # outputs that read one state: bounded to the workspace
    joint = Dynamics(
        A=block_diag(*[dyn.A] * count), B=block_diag(*[dyn.B] * count), C=C,
        u_min=np.tile(dyn.u_min, count), u_max=np.tile(dyn.u_max, count),
        x_min=np.tile(x_min, count), x_max=np.tile(x_max, count), dt=dyn.dt,
    )

    diameter = float(np.linalg.norm(hi - lo))
    free_position = Polytope.box(lo - diameter, hi + diameter)
    span = hi - lo
    free_difference = Polytope.box(-span - diameter, span + diameter)
    blocks = [free_position] * count + [free_difference] * len(pairs)

    def embedded(index: int, region: Polytope) -> Polytope:
        parts = list(blocks)
        parts[index] = region
        return Polytope.product(parts)

    parts: list[Formula] = []
    for agent in scenario.agents:
        if agent.formula is not None:
            parts.append(_rename(agent.formula, agent.id, agents))
    if scenario.group_formula is not None:
        parts.append(_rename(scenario.group_formula, None, agents))
    regions: dict[str, Polytope] = {}
    for name in set().union(*(_names(p) for p in parts)) if parts else set():
        region, owner = name.rsplit("@", 1)
        regions[name] = embedded(agents.index(owner), scenario.regions[region])
    radius = scenario.safety_radius
    for index, (l, j) in enumerate(pairs):
        name = f"near@{agents[l]},{agents[j]}"
        regions[name] = embedded(count + index, Polytope.box(np.full(ny, -radius), np.full(ny, radius)))
        parts.append(Always(Literal(Prop(name), negated=True), UNBOUNDED))
    formula = parts[0] if len(parts) == 1 else (And(tuple(parts)) if parts else Const(True))
    weights = np.concatenate([np.asarray(a.cost_weights, dtype=float) for a in scenario.agents])
    start = np.concatenate([np.asarray(a.start, dtype=float) for a in scenario.agents])
    return JointProblem(agents, joint, start, formula, regions, weights, ny)
