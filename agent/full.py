"""The standard full MILP encoding of a whole formula (the comparison and the oracle).

Every step of every operator is encoded up front, with the margin rho on the
sets: a node that must hold ("hard") or holds when an indicator ``g`` is 1
("soft", ``g => node``) becomes

* ``p`` at k:   rows ``A y_k <= b - rho`` (hard) or big-M rows switched by g;
* ``!p`` at k:  face binaries ``w`` with ``a_i y_k >= b_i + rho`` when ``w_i = 1``
  and ``sum w >= 1`` (hard) / ``>= g`` (soft);
* ``&``, ``G``: every part with the same indicator;
* ``|``, ``F``: a binary ``z`` per branch, ``sum z >= 1`` (or ``>= g``), each branch soft in its z;
* ``a U[I] b`` at k: a binary ``z_j`` per ``j in k+I`` with ``sum z >= g``, ``b`` at j soft in ``z_j``,
  ``a`` at i soft in ``h_i = max_{j > i} z_j`` (``h_i >= z_j``, continuous in [0, 1]).

So: a binary for every step and predicate under ``!`` and for every step of
every ``|``/``F``/``U``; reach rows need none in a hard context. The big-M
values are the same tight per-face, per-step bounds as the lazy planner's.
In receding horizon, leaves at executed steps are constants (held or not).
"""
from __future__ import annotations

import math

import numpy as np

from agent.backend import Rows
from agent.program import TrajectoryProgram
from agent.requirements import (
    REACH, Requirement, add_avoid_binaries, add_reach, add_soft_reach,
)
from spec.mtl.ast import Always, And, Const, Eventually, Formula, Not, Or, Prop, Until
from spec.semantics import Leaf

Indicator = int | None  # None: the node must hold


class FullEncoder:
    """Adds the rows and binaries of a formula to a trajectory program."""

    def __init__(self, program: TrajectoryProgram, requirement, decided) -> None:
        """``requirement(leaf) -> Requirement``; ``decided(leaf) -> bool | None`` (executed steps)."""
        self.program = program
        self.model = program.model
        self.requirement = requirement
        self.decided = decided
        self.last = program.horizon

    def _binaries(self, n: int) -> np.ndarray:
        return self.model.add_columns(np.zeros(n), np.ones(n), np.zeros(n), integer=True)

    def _at_least(self, cols: np.ndarray, g: Indicator) -> None:
        """``sum cols >= 1`` (hard) or ``sum cols - g >= 0``."""
        if g is None:
            index, value, lower = cols, np.ones(len(cols)), 1.0
        else:
            index, value, lower = np.append(cols, g), np.append(np.ones(len(cols)), -1.0), 0.0
        self.model.add_rows(Rows(np.array([lower]), np.array([math.inf]), np.array([0], np.int32),
                                 np.asarray(index, np.int32), np.asarray(value, float)))

    def _fail(self, g: Indicator) -> None:
        """The node cannot hold: infeasible when hard, ``g = 0`` when soft."""
        if g is None:
            self.model.add_rows(Rows(np.array([1.0]), np.array([math.inf]), np.array([0], np.int32),
                                     np.zeros(0, np.int32), np.zeros(0)))
        else:
            self.model.set_col_bounds(np.array([g]), np.zeros(1), np.zeros(1))

    def _window(self, node: Formula, k: int) -> range:
        return range(k + int(node.interval.lo), int(min(k + node.interval.hi, self.last)) + 1)

    def encode(self, node: Formula, k: int, g: Indicator = None) -> None:
        """Make ``node`` hold at step k (``g`` None) or hold whenever ``g = 1``."""
        if isinstance(node, Const):
            if not node.value:
                self._fail(g)
            return
        if isinstance(node, (Prop, Not)):
            prop, negated = (node.arg, True) if isinstance(node, Not) else (node, False)
            leaf = Leaf(k, prop.name, negated, prop.agent)
            known = self.decided(leaf)
            if known is not None:
                if not known:
                    self._fail(g)
                return
            req: Requirement = self.requirement(leaf)
            if req.kind == REACH:
                add_reach(self.program, req) if g is None else add_soft_reach(self.program, req, g)
            else:
                add_avoid_binaries(self.program, req, indicator=g)
            return
        if isinstance(node, And):
            for a in node.args:
                self.encode(a, k, g)
            return
        if isinstance(node, Always):
            for j in self._window(node, k):
                self.encode(node.arg, j, g)
            return
        if isinstance(node, (Or, Eventually)):
            branches = [(a, k) for a in node.args] if isinstance(node, Or) else [(node.arg, j) for j in self._window(node, k)]
            if not branches:
                self._fail(g)
                return
            z = self._binaries(len(branches))
            self._at_least(z, g)
            for (child, j), zj in zip(branches, z):
                self.encode(child, j, int(zj))
            return
        if isinstance(node, Until):
            steps = list(self._window(node, k))
            if not steps:
                self._fail(g)
                return
            z = self._binaries(len(steps))
            self._at_least(z, g)
            for j, zj in zip(steps, z):
                self.encode(node.rhs, j, int(zj))
            prefix = list(range(k, steps[-1]))
            if prefix and not (isinstance(node.lhs, Const) and node.lhs.value):
                h = self.model.add_columns(np.zeros(len(prefix)), np.ones(len(prefix)), np.zeros(len(prefix)))
                blocks = []
                for i, hi in zip(prefix, h):
                    later = [zj for j, zj in zip(steps, z) if j > i]
                    for zj in later:
                        blocks.append(Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32),
                                           np.array([hi, zj], np.int32), np.array([1.0, -1.0])))
                if blocks:
                    self.model.add_rows(Rows.stack(blocks))
                for i, hi in zip(prefix, h):
                    self.encode(node.lhs, i, int(hi))
            return
        raise TypeError(f"not an MTL node: {node!r}")
