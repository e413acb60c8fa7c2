"""Qualitative (true/false) MTL semantics on sampled trajectories.

Written straight from the definitions, one step at a time, as an independent
oracle for the robust semantics: ``robustness > 0`` implies the formula holds
and ``robustness < 0`` that it fails. A point is in ``p`` when it lies in the
closed polytope; windows are cut at the end of the trajectory.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from spec.geometry import Polytope
from spec.mtl.ast import Always, And, Const, Eventually, Formula, Literal, Or, Prop, Until, Visitor
from spec.semantics.robustness import Trajectory


def holds(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], k: int = 0) -> bool:
    """Whether ``formula`` (PNF, intervals in steps) holds at step ``k``."""
    return _Holds(traj, regions).visit(formula, k)


class _Holds(Visitor[bool]):
    """``visit(node, step)``: whether ``node`` holds at ``step`` of one trajectory (N, ny) or of a group's
    (agent -> (N, ny)), where ``p@a`` asks agent ``a`` and a bare ``p`` any agent."""

    def __init__(self, traj: Trajectory, regions: Mapping[str, Polytope]) -> None:
        self.regions = regions
        if isinstance(traj, Mapping):
            self.group: dict[str, np.ndarray] | None = {
                a: np.atleast_2d(np.asarray(t, dtype=float)) for a, t in traj.items()}
            self.n = len(next(iter(self.group.values())))
        else:
            self.group = None
            self.single = np.atleast_2d(np.asarray(traj, dtype=float))
            self.n = len(self.single)

    def window(self, node: Always | Eventually | Until, step: int) -> range:
        hi = node.interval.hi
        last = self.n - 1 if hi == float("inf") else min(self.n - 1, step + int(hi))
        return range(step + int(node.interval.lo), last + 1)

    def visit_Const(self, node: Const, step: int) -> bool:
        return node.value

    def visit_Literal(self, node: Literal, step: int) -> bool:
        return self.inside(node.prop, step) != node.negated

    def inside(self, prop: Prop, step: int) -> bool:
        region = self.regions.get(prop.name)
        if region is None:
            return False
        if self.group is None:
            return bool(np.all(region.contains(self.single[step : step + 1])))
        agents = [prop.agent] if prop.agent is not None else list(self.group)
        return any(bool(np.all(region.contains(self.group[a][step]))) for a in agents)

    def visit_And(self, node: And, step: int) -> bool:
        return all(self.visit(a, step) for a in node.args)

    def visit_Or(self, node: Or, step: int) -> bool:
        return any(self.visit(a, step) for a in node.args)

    def visit_Always(self, node: Always, step: int) -> bool:
        return all(self.visit(node.arg, j) for j in self.window(node, step))

    def visit_Eventually(self, node: Eventually, step: int) -> bool:
        return any(self.visit(node.arg, j) for j in self.window(node, step))

    def visit_Until(self, node: Until, step: int) -> bool:
        return any(self.visit(node.rhs, j) and all(self.visit(node.lhs, i) for i in range(step, j))
                   for j in self.window(node, step))
