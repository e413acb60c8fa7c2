"""One trajectory of the lazy search against the local spec, on the margin sets (fast and exact mode).

Leaf values are signed distances to the regions shrunk (``p``) or bloated
(``!p``) by rho, so a value >= 0 is exactly what the constraint rows
guarantee; continuous mode adds each leaf's segment values on the control
points of every step's curve. The critical path and the valuation with memory
come from :mod:`spec.semantics.engine` (via :mod:`agent.critical`).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from agent.critical import CriticalPath, critical_path, root_value
from agent.requirements import control_points
from spec.mtl.ast import Prop
from spec.semantics import Leaf, step_gaps, trajectory_leaves

if TYPE_CHECKING:
    from agent.search_state import SearchState


class Evaluation:
    """One trajectory against the spec on the margin sets: ``Dist(y_k, O(p) shrunk by rho)`` for
    ``p``, ``-Dist(y_k, O(p) bloated by rho)`` for ``!p`` (the sets the constraints use, so a
    value >= 0 is exactly what the rows guarantee); signed distances computed once per region.
    Continuous mode adds the segment values on the control points of every step's curve
    (``spec.semantics.robustness``'s hull values: >= 0 exactly when the segment rows hold).

    In receding horizon the executed steps are decided: a leaf there counts
    ``+inf`` if it held on the original set and ``-inf`` if not (a segment: when both ends are executed).
    """

    def __init__(self, search: SearchState, states: np.ndarray) -> None:
        shrunk, bloated = search.margin_sets()
        problem = search.problem
        self.search = search
        self.formula = problem.formula
        self.continuous = problem.continuous
        outputs = states @ problem.dynamics.C.T
        hull = control_points(problem.dynamics, states, problem.quadratic) if self.continuous else None
        self.n, self._inside, _ = trajectory_leaves(outputs, shrunk, hull=hull)
        _, self._outside, _ = trajectory_leaves(outputs, bloated, hull=hull)
        self._decided = search.first_free_step
        if self._decided:
            past = slice(0, self._decided)
            _, self._held, _ = trajectory_leaves(outputs[past], problem.regions,
                                                 hull=None if hull is None else hull[: self._decided - 1])
        self._cache: dict[tuple[str, str | None, bool, bool], np.ndarray] = {}

    def leaf(self, name: str, agent: str | None, negated: bool, segment: bool = False) -> np.ndarray:
        key = (name, agent, negated, segment)
        if key not in self._cache:
            prop = Prop(name, agent)
            values = (self._outside if negated else self._inside)(prop, negated, segment)[0].copy()
            if self._decided:
                held = self._held(prop, negated, segment)[0]
                values[: len(held)] = np.where(held >= 0, math.inf, -math.inf)
                if segment and len(held) < len(values):  # the segment from the measured state: its free end
                    values[len(held)] = self.leaf(name, agent, negated)[len(held) + 1]
            self._cache[key] = values
        return self._cache[key]

    def _plain(self, prop: Prop, negated: bool):
        v = self.leaf(prop.name, prop.agent, negated)
        return (v, self.leaf(prop.name, prop.agent, negated, True)) if self.continuous else v

    def path(self) -> CriticalPath:
        """Root value and its critical path."""
        assert self.formula is not None, "no spec: nothing has a critical path"
        return critical_path(self.formula, self.n, self._plain, self.continuous)

    def value(self) -> float:
        """Root value: ``>= 0`` iff the spec holds with margin rho."""
        return math.inf if self.formula is None else root_value(self.formula, self.n, self._plain, self.continuous)

    def valuation(self, blocked: set[Leaf]) -> CriticalPath:
        """The valuation with memory (Def. 4.5): ``/ R(k)``, ``±inf`` on blocked leaves (their sign)."""
        gaps = step_gaps(self.n, self.search.constrained_steps)
        by_leaf: dict[tuple[str, bool, bool], list[int]] = {}
        for b in blocked:
            by_leaf.setdefault((b.prop, b.negated, b.segment), []).append(b.step)

        def one(prop: Prop, negated: bool, segment: bool) -> np.ndarray:
            values = self.leaf(prop.name, prop.agent, negated, segment)
            out = values / gaps[: len(values)]
            for k in by_leaf.get((prop.name, negated, segment), ()):
                if 0 <= k < len(values):
                    out[k] = math.inf if values[k] > 0 else -math.inf
            return out

        def scaled(prop: Prop, negated: bool):
            v = one(prop, negated, False)
            return (v, one(prop, negated, True)) if self.continuous else v

        assert self.formula is not None, "no spec: nothing has a critical path"
        return critical_path(self.formula, self.n, scaled, self.continuous)
