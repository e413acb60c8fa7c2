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
from spec.mtl.ast import Always, And, Const, Eventually, Formula, Not, Or, Prop, Until
from spec.semantics.robustness import Trajectory


def holds(formula: Formula, traj: Trajectory, regions: Mapping[str, Polytope], k: int = 0) -> bool:
    """Whether ``formula`` (PNF, intervals in steps) holds at step ``k``."""
    if isinstance(traj, Mapping):
        group = {a: np.atleast_2d(np.asarray(t, dtype=float)) for a, t in traj.items()}
        n = len(next(iter(group.values())))
    else:
        group = None
        single = np.atleast_2d(np.asarray(traj, dtype=float))
        n = len(single)

    def inside(prop: Prop, step: int) -> bool:
        region = regions.get(prop.name)
        if region is None:
            return False
        if group is None:
            return bool(np.all(region.contains(single[step : step + 1])))
        agents = [prop.agent] if prop.agent is not None else list(group)
        return any(bool(np.all(region.contains(group[a][step]))) for a in agents)

    def window(node: Always | Eventually | Until, step: int) -> range:
        hi = node.interval.hi
        last = n - 1 if hi == float("inf") else min(n - 1, step + int(hi))
        return range(step + int(node.interval.lo), last + 1)

    def at(node: Formula, step: int) -> bool:
        if isinstance(node, Const):
            return node.value
        if isinstance(node, Prop):
            return inside(node, step)
        if isinstance(node, Not):
            return not at(node.arg, step)
        if isinstance(node, And):
            return all(at(a, step) for a in node.args)
        if isinstance(node, Or):
            return any(at(a, step) for a in node.args)
        if isinstance(node, Always):
            return all(at(node.arg, j) for j in window(node, step))
        if isinstance(node, Eventually):
            return any(at(node.arg, j) for j in window(node, step))
        if isinstance(node, Until):
            return any(at(node.rhs, j) and all(at(node.lhs, i) for i in range(step, j)) for j in window(node, step))
        raise TypeError(f"not an MTL node: {node!r}")

    return at(formula, k)
