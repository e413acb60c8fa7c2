"""The whole critical path of a valuation, not just its end (fast mode's lookahead).

``spec.semantics.valuation`` returns the root value and the critical leaf.
The fast planner also wants to know *how* the min/max chain got there:

* the **obligations** of the chosen branch: every leaf on the critical leaf's
  proposition that the sub-formula right below the deepest disjunction on the
  path (``|``, ``F``, ``U``; the root if there is none) requires through ``&``
  and ``G`` alone. Any trajectory that satisfies that branch meets them all,
  so adding the violated ones together cuts off nothing that branch allows;
* the **alternatives**: at every disjunction on the path, the critical leaf of
  each branch not taken, with its value, so both sides of a critical
  disjunction can be weighed instead of committing blindly.

Leaf values come from the caller; they are combined by the recursion of
``spec.semantics`` with its tie rules (earliest step, then leftmost
sub-formula). A test checks root value and leaf against
``spec.semantics.valuation`` on the same leaf values.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spec.mtl.ast import Always, And, Const, Eventually, Formula, Not, Or, Prop, Until
from spec.semantics import Leaf

#: values (N,) of the leaf (proposition, negated)
LeafFunction = Callable[[Prop, bool], np.ndarray]


@dataclass(frozen=True)
class Alternative:
    """The best leaf of a branch not taken at a disjunction, and that branch's value."""

    value: float
    leaf: Leaf


@dataclass
class CriticalPath:
    value: float
    leaf: Leaf | None
    obligations: list[Leaf] = field(default_factory=list)
    alternatives: list[Alternative] = field(default_factory=list)


# a branch: (node, step) or, for Until, (node, step, k') = "rhs at k' and lhs on [step, k')"
Branch = tuple


class _Values:
    """Value arrays (N,) of every node, computed once."""

    def __init__(self, n: int, leaves: LeafFunction) -> None:
        self.n = n
        self.leaves = leaves
        self.memo: dict[int, np.ndarray] = {}

    def __call__(self, node: Formula) -> np.ndarray:
        key = id(node)
        if key not in self.memo:
            self.memo[key] = self._compute(node)
        return self.memo[key]

    def steps(self, node: Formula, t: int) -> range:
        """``t + I`` cut at the last step."""
        return range(t + int(node.interval.lo), int(min(t + node.interval.hi, self.n - 1)) + 1)

    def _compute(self, node: Formula) -> np.ndarray:
        n = self.n
        if isinstance(node, Const):
            return np.full(n, math.inf if node.value else -math.inf)
        if isinstance(node, (Prop, Not)):
            prop, negated = (node.arg, True) if isinstance(node, Not) else (node, False)
            return np.asarray(self.leaves(prop, negated), dtype=float)
        if isinstance(node, (And, Or)):
            stacked = np.stack([self(a) for a in node.args])
            return stacked.min(axis=0) if isinstance(node, And) else stacked.max(axis=0)
        lo, hi = int(node.interval.lo), int(min(node.interval.hi, n - 1))
        if isinstance(node, (Always, Eventually)):
            values = self(node.arg)
            minimum = isinstance(node, Always)
            identity = math.inf if minimum else -math.inf
            pick = np.minimum if minimum else np.maximum
            out = np.full(n, identity)
            if node.interval.hi >= n - 1 and lo < n:  # [k+lo, end]: a running extremum from the end
                tail = pick.accumulate(values[::-1])[::-1]
                out[: n - lo] = tail[lo:]
                return out
            for j in range(lo, hi + 1):
                out[: n - j] = pick(out[: n - j], values[j:])
            return out
        if isinstance(node, Until):
            lhs, rhs = self(node.lhs), self(node.rhs)
            best = np.full(n, -math.inf)
            prefix = np.full(n, math.inf)  # min of lhs over [k, k + j)
            for j in range(0, hi + 1):
                if j >= lo:
                    cand = np.full(n, -math.inf)
                    cand[: n - j] = np.minimum(rhs[j:], prefix[: n - j])
                    best = np.maximum(best, cand)
                step_in = np.full(n, math.inf)
                step_in[: n - j] = lhs[j:]
                prefix = np.minimum(prefix, step_in)
            return best
        raise TypeError(f"not an MTL node: {node!r}")


def _leaf_of(node: Formula, step: int) -> Leaf:
    prop, negated = (node.arg, True) if isinstance(node, Not) else (node, False)
    return Leaf(step, prop.name, negated, prop.agent)


class _Walker:
    def __init__(self, values: _Values) -> None:
        self.v = values

    def value(self, branch: Branch) -> float:
        if len(branch) == 2:
            node, t = branch
            return float(self.v(node)[t])
        node, t, k = branch
        lhs = self.v(node.lhs)[t:k]
        return float(min(self.v(node.rhs)[k], lhs.min() if len(lhs) else math.inf))

    def conjuncts(self, branch: Branch) -> list[Branch]:
        """What a conjunctive branch requires together (And, G, an Until branch)."""
        if len(branch) == 3:
            node, t, k = branch
            return [(node.rhs, k)] + [(node.lhs, j) for j in range(t, k)]
        node, t = branch
        if isinstance(node, And):
            return [(a, t) for a in node.args]
        return [(node.arg, k) for k in self.v.steps(node, t)]

    def options(self, node: Formula, t: int) -> list[Branch]:
        """The branches of a disjunctive node (Or, F, U) at step t, in tie order."""
        if isinstance(node, Or):
            return [(a, t) for a in node.args]
        if isinstance(node, Eventually):
            return [(node.arg, k) for k in self.v.steps(node, t)]
        return [(node, t, k) for k in self.v.steps(node, t)]

    def descend(self, branch: Branch, decisions: list[tuple[list[Branch], int]]) -> Leaf | None:
        """Follow the min/max chain from ``branch`` to its leaf, noting each disjunction passed."""
        while True:
            if len(branch) == 3:
                parts = self.conjuncts(branch)
                lhs = [float(self.v(nd)[k]) for nd, k in parts[1:]]
                # the rhs is the witness unless the lhs prefix is strictly smaller
                if lhs and min(lhs) < float(self.v(parts[0][0])[parts[0][1]]):
                    branch = parts[1 + int(np.argmin(lhs))]
                else:
                    branch = parts[0]
                continue
            node, t = branch
            if isinstance(node, (Prop, Not)):
                return _leaf_of(node, t)
            if isinstance(node, Const):
                return None
            if isinstance(node, (And, Always)):
                parts = self.conjuncts(branch)
                if not parts:
                    return None
                branch = parts[int(np.argmin([self.value(b) for b in parts]))]
                continue
            opts = self.options(node, t)
            if not opts:
                return None
            chosen = int(np.argmax([self.value(b) for b in opts]))
            decisions.append((opts, chosen))
            branch = opts[chosen]

    def obligations(self, branch: Branch, like: Leaf) -> list[Leaf]:
        """Every leaf on ``like``'s proposition (and sign) that ``branch`` requires through ``&``,
        ``G`` (and its own Until split) alone."""
        out: list[Leaf] = []
        stack = [branch]
        while stack:
            current = stack.pop()
            if len(current) == 2:
                node, t = current
                if isinstance(node, (Prop, Not)):
                    leaf = _leaf_of(node, t)
                    if (leaf.prop, leaf.negated, leaf.agent) == (like.prop, like.negated, like.agent):
                        out.append(leaf)
                    continue
                if not isinstance(node, (And, Always)):
                    continue
            stack.extend(self.conjuncts(current))
        return out


def root_value(formula: Formula, n: int, leaves: LeafFunction) -> float:
    """The value at step 0 alone."""
    return float(_Values(n, leaves)(formula)[0])


def critical_path(formula: Formula, n: int, leaves: LeafFunction) -> CriticalPath:
    """Root value at step 0, the critical leaf, the obligations of its branch and the alternatives."""
    values = _Values(n, leaves)
    walker = _Walker(values)
    decisions: list[tuple[list[Branch], int]] = []
    leaf = walker.descend((formula, 0), decisions)
    path = CriticalPath(float(values(formula)[0]), leaf)
    if leaf is None:
        return path
    opts, chosen = decisions[-1] if decisions else ([(formula, 0)], 0)
    path.obligations = walker.obligations(opts[chosen], leaf)
    for opts, chosen in decisions:
        for i, branch in enumerate(opts):
            value = walker.value(branch)
            if i == chosen or value == -math.inf:
                continue
            alt_leaf = walker.descend(branch, [])
            if alt_leaf is not None:
                path.alternatives.append(Alternative(value, alt_leaf))
    return path
