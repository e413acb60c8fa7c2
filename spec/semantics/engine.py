"""The one engine of robust MTL semantics: values of every node, the critical path, sampled or continuous.

Every node of a PNF formula (intervals in steps) gets two signals over the
samples ``k = 0 .. n-1``:

* ``V[k]``: its value at sample k;
* ``W[k]`` (continuous mode only): a sound lower bound of its value at every
  time of the segment ``[k, k+1]`` (DESIGN.md §7). ``W[n-1] = V[n-1]`` (the
  segment after the last sample has length zero).

Leaves come from the caller: ``V`` the sample values, ``W`` a hull value (e.g.
reach: the least depth over the control points of the step's curve; avoid: the
best face over all of them).  Combinators, with windows cut at ``n - 1``::

    &, |              min / max of both signals
    G[a,b]   V[t] = min(V[t+a..t+b],   W[t+a..t+b-1])   W[t] = min(V[t+a..t+b+1], W[t+a..t+b])
    F[a,b]   V[t] = max V[t+a..t+b]                     W[t] = max(V[t+a+1..t+b], W[t+a..t+b])
    U[a,b]   V[t] = max_{k'} min(V_rhs[k'], lhs over segments t..k'-1)
             W[t] = max(max_{k' in [t+a+1, t+b]} min(V_rhs[k'], W_lhs[t..k'-1]),
                        max_{j in [t+a, t+b]} min(W_rhs[j], W_lhs[t..j]))

The reach-avoid pattern ``(!p) U[0,b] ... p ...`` (every leaf of the lhs is a
negated proposition that the rhs requires) leaves its closing segment free:
lhs at the samples ``t..k'-1`` and on the segments ``t..k'-2`` only (before the
first entry into p the robot is outside p by definition).  In sampled mode
(``V`` only, the discrete semantics of DESIGN.md §1) the same pattern on a
trajectory sampled ``grid`` times per control step (a dense check) leaves the
lhs free after the last control sample before ``k'``.

Ties go to the earliest step (a sample before its segment), then the leftmost
sub-formula.  :func:`critical_path` also returns the obligations of the
critical branch and the alternatives at each disjunction (fast mode's lookahead).
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from spec.mtl.ast import Always, And, Const, Eventually, Formula, Literal, Or, Prop, Until, Visitor, literals

#: leaf values: V (n,) in sampled mode, or (V (n,), W (n-1,)) in continuous mode
LeafFunction = Callable[[Prop, bool], "np.ndarray | tuple[np.ndarray, np.ndarray | None]"]

INF = math.inf
#: a node's values: V (n,) and, in continuous mode, W (n,) (else None)
Values = tuple[np.ndarray, np.ndarray | None]


class Leaf(NamedTuple):
    """A proposition at a time step (``segment``: over the segment from ``step`` to ``step + 1``).

    A named tuple: leaves key the search's constraints and NF, so they are hashed and compared often.
    """

    step: int
    prop: str
    negated: bool
    agent: str | None = None
    segment: bool = False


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


@dataclass(frozen=True)
class ReachAvoidUntil(Until):
    """An ``Until`` known to be the reach-avoid pattern though its names do not show it.

    The hub's joint propositions (``hub.groupprops``) rename ``!wp1@1`` and
    ``wp1@1 & wp2@3`` apart; the formula they were rewritten from is the
    pattern, and its closing segment stays free in the rewritten one too.
    """


def is_reach_avoid(node: Until) -> bool:
    """``(!p & ..) U[0,b] (.. p ..)``: every lhs leaf negated, each named positively in the rhs."""
    if isinstance(node, ReachAvoidUntil):
        return True
    if int(node.interval.lo) != 0:
        return False
    lhs = literals(node.lhs)
    wanted = {leaf.prop.name for leaf in literals(node.rhs) if not leaf.negated}
    return bool(lhs) and all(leaf.negated and leaf.prop.name in wanted for leaf in lhs)


#: windows up to this width are slid one shift at a time (fewer numpy calls than the block method)
_LOOP_WIDTH = 8


def _slide(values: np.ndarray, lo: float, hi: float, minimum: bool) -> np.ndarray:
    """``out[t] = min/max values[t+lo .. t+hi]`` cut at the end (the identity when empty)."""
    n = len(values)
    identity = INF if minimum else -INF
    out = np.full(n, identity)
    lo = int(lo)
    if lo > n - 1 or hi < lo:
        return out
    pick = np.minimum if minimum else np.maximum
    if hi >= n - 1:  # [t+lo, end]: a running extremum from the end
        tail = pick.accumulate(values[::-1])[::-1]
        out[: n - lo] = tail[lo:]
        return out
    width = int(hi) - lo + 1
    if width <= _LOOP_WIDTH:
        for j in range(lo, int(hi) + 1):
            out[: n - j] = pick(out[: n - j], values[j:])
        return out
    # van Herk / Gil-Werman: blocks of the window's width, a running extremum forwards and backwards in each;
    # window t is the backward one at t (rest of its block) with the forward one at t + width - 1 (next block)
    shifted = values[lo:]
    m = len(shifted)
    padded = np.full(-(-(m + width - 1) // width) * width, identity)
    padded[:m] = shifted
    blocks = padded.reshape(-1, width)
    forward = pick.accumulate(blocks, axis=1).reshape(-1)
    backward = pick.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].reshape(-1)
    out[:m] = pick(backward[:m], forward[width - 1: width - 1 + m])
    return out


def _segments(w: np.ndarray | None) -> np.ndarray:
    """The segment values ``W`` of a node in continuous mode (where they always exist)."""
    assert w is not None, "segment values exist in continuous mode only"
    return w


def _shift(values: np.ndarray, j: int, fill: float) -> np.ndarray:
    """``out[t] = values[t + j]`` (``fill`` past the end)."""
    out = np.full(len(values), fill)
    if j < len(values):
        out[: len(values) - j] = values[j:]
    return out


class Semantics(Visitor[Values]):
    """Values ``(V, W)`` of every node of a PNF formula, computed once (``W`` is None in sampled mode)."""

    def __init__(self, n: int, leaves: LeafFunction, continuous: bool = False, grid: int = 1) -> None:
        self.n = n
        self.leaves = leaves
        self.continuous = continuous
        self.grid = max(int(grid), 1)
        self.memo: dict[int, Values] = {}
        self.pattern: dict[int, bool] = {}

    def __call__(self, node: Formula) -> Values:
        key = id(node)
        if key not in self.memo:
            self.memo[key] = self.visit(node)
        return self.memo[key]

    def value(self, node: Formula, t: int, segment: bool = False) -> float:
        v, w = self(node)
        if segment:
            assert w is not None, "segment values exist in continuous mode only"
            return float(w[t])
        return float(v[t])

    def reach_avoid(self, node: Until) -> bool:
        key = id(node)
        if key not in self.pattern:
            self.pattern[key] = is_reach_avoid(node)
        return self.pattern[key]

    def visit_Const(self, node: Const) -> Values:
        v = np.full(self.n, INF if node.value else -INF)
        return v, (v.copy() if self.continuous else None)

    def visit_Literal(self, node: Literal) -> Values:
        prop, negated = node.prop, node.negated
        got = self.leaves(prop, negated)
        v, w = (got, None) if isinstance(got, np.ndarray) else got
        v = np.asarray(v, dtype=float)
        if not self.continuous:
            return v, None
        if w is None:
            raise ValueError(f"continuous semantics need segment values for {prop.name!r}")
        return v, np.concatenate([np.asarray(w, dtype=float)[: self.n - 1], v[-1:]])

    def visit_And(self, node: And | Or) -> Values:
        parts = [self(a) for a in node.args]
        pick = np.minimum if isinstance(node, And) else np.maximum
        v = functools.reduce(pick, [p[0] for p in parts])
        return v, (functools.reduce(pick, [_segments(p[1]) for p in parts]) if self.continuous else None)

    visit_Or = visit_And

    def visit_Always(self, node: Always) -> Values:
        lo, hi = node.interval.lo, node.interval.hi
        av, aw = self(node.arg)
        if not self.continuous:
            return _slide(av, lo, hi, True), None
        aw = _segments(aw)
        v = np.minimum(_slide(av, lo, hi, True), _slide(aw, lo, hi - 1, True))
        w = np.minimum(_slide(av, lo, hi + 1, True), _slide(aw, lo, hi, True))
        return v, w

    def visit_Eventually(self, node: Eventually) -> Values:
        lo, hi = node.interval.lo, node.interval.hi
        av, aw = self(node.arg)
        v = _slide(av, lo, hi, False)
        if not self.continuous:
            return v, None
        aw = _segments(aw)
        return v, np.maximum(_slide(av, lo + 1, hi, False), _slide(aw, lo, hi, False))

    def visit_Until(self, node: Until) -> Values:
        n, cont = self.n, self.continuous
        lv, lhs_w = self(node.lhs)
        rv, rhs_w = self(node.rhs)
        lw = _segments(lhs_w) if cont else lv  # sampled mode reads no segment values
        rw = _segments(rhs_w) if cont else rv
        lo, last = int(node.interval.lo), int(min(node.interval.hi, n - 1))
        pattern = self.reach_avoid(node)
        rows = np.arange(n)
        v = np.full(n, -INF)
        w = np.full(n, -INF)  # returned in continuous mode only
        prefix_v = np.full(n, INF)   # min lv[t .. t+j-1]
        prefix_w = np.full(n, INF)   # min lw[t .. t+j-1]
        before_w = np.full(n, INF)   # min lw[t .. t+j-2]
        grid_cover = self._grid_cover(lv, last) if (pattern and not cont and self.grid > 1) else None
        for j in range(last + 1):
            inside = rows + j <= n - 1
            if not cont:
                cover = prefix_v if grid_cover is None else grid_cover[:, j]
            elif pattern:
                cover = np.minimum(prefix_v, before_w)
            else:
                cover = prefix_w
            if j >= lo:
                cand = np.where(inside, np.minimum(_shift(rv, j, -INF), cover), -INF)
                v = np.maximum(v, cand)
                if cont:
                    seg = np.minimum(_shift(rw, j, -INF), np.minimum(prefix_w, _shift(lw, j, INF)))
                    w = np.maximum(w, np.where(inside, seg, -INF))
                    if j >= lo + 1:
                        w = np.maximum(w, np.where(inside, np.minimum(_shift(rv, j, -INF), prefix_w), -INF))
            before_w = prefix_w.copy()
            prefix_v = np.minimum(prefix_v, _shift(lv, j, INF))
            if cont:
                prefix_w = np.minimum(prefix_w, _shift(lw, j, INF))
        return v, (w if cont else None)

    def _grid_cover(self, lv: np.ndarray, last: int) -> np.ndarray:
        """``cover[t, j] = min lv[t .. e]``, ``e = max(t, last control sample before t+j)`` (j >= 1)."""
        n, g = self.n, self.grid
        running = np.empty((n, last + 1))
        current = np.full(n, INF)
        for m in range(last + 1):
            current = np.minimum(current, _shift(lv, m, INF))
            running[:, m] = current
        rows = np.arange(n)[:, None]
        js = np.arange(last + 1)[None, :]
        ends = np.maximum(((rows + js - 1) // g) * g, rows) - rows
        cover = running[rows, np.clip(ends, 0, last)]
        cover[:, 0] = INF
        return cover


# a branch: (node, t, segment) or, for Until, (node, t, segment, k, rhs_segment) =
# "rhs at k (its segment if rhs_segment) and lhs over what covers [t, k)"
Branch = tuple


@dataclass(frozen=True)
class _Split:
    """The branches of a node at a step: all required (``&``, ``G``: ``conjunctive``) or one of them
    (``|``, ``F``, ``U``, in tie order)."""

    conjunctive: bool
    branches: list[Branch]


class _Walker(Visitor[Leaf | _Split | None]):
    """``visit(node, t, seg)``: a node's branches at step t (its segment if ``seg``), over the values of ``sem``."""

    def __init__(self, sem: Semantics) -> None:
        self.s = sem
        self.n = sem.n

    def _cut(self, t: int, lo: float, hi: float) -> range:
        return range(t + int(lo), int(min(t + hi, self.n - 1)) + 1)

    def value(self, branch: Branch) -> float:
        if len(branch) == 3:
            node, t, seg = branch
            return self.s.value(node, t, seg)
        return self._until_value(*branch)

    def _until_value(self, node: Until, t: int, seg: bool, k: int, rhs_seg: bool) -> float:
        """The value of an Until branch: the minimum over :meth:`until_parts`, by slices."""
        s = self.s
        lv, lhs_w = s(node.lhs)
        rv, rhs_w = s(node.rhs)
        lw = _segments(lhs_w) if s.continuous else lv  # sampled mode reads no segment values
        rw = _segments(rhs_w) if s.continuous else rv
        least = lambda a, lo, hi: float(a[lo:hi].min()) if hi > lo else INF  # noqa: E731
        if not s.continuous:
            if s.reach_avoid(node) and s.grid > 1 and k > t:
                return min(float(rv[k]), least(lv, t, max(t, ((k - 1) // s.grid) * s.grid) + 1))
            return min(float(rv[k]), least(lv, t, k))
        if rhs_seg:
            return min(float(rw[k]), least(lw, t, k + 1))
        if s.reach_avoid(node) and not seg:
            return min(float(rv[k]), least(lv, t, k), least(lw, t, k - 1))
        return min(float(rv[k]), least(lw, t, k))

    def _timed(self, node: Formula, samples: range, segments: range) -> list[Branch]:
        """Samples and segments of ``node`` in time order (a sample before its segment)."""
        out: list[Branch] = []
        for k in range(min(samples.start, segments.start), max(samples.stop, segments.stop)):
            if k in samples:
                out.append((node, k, False))
            if k in segments:
                out.append((node, k, True))
        return out

    def until_parts(self, branch: Branch) -> list[Branch]:
        """What an Until branch ``(node, t, seg, k, rhs_seg)`` requires together; the rhs first."""
        s = self.s
        node, t, seg, k, rhs_seg = branch
        rhs = (node.rhs, k, rhs_seg)
        if not s.continuous:
            if s.reach_avoid(node) and s.grid > 1 and k > t:
                end = max(t, ((k - 1) // s.grid) * s.grid)
                return [rhs] + [(node.lhs, j, False) for j in range(t, end + 1)]
            return [rhs] + [(node.lhs, j, False) for j in range(t, k)]
        if rhs_seg:
            return [rhs] + [(node.lhs, j, True) for j in range(t, k + 1)]
        if s.reach_avoid(node) and not seg:
            return [rhs] + self._timed(node.lhs, range(t, k), range(t, k - 1))
        return [rhs] + [(node.lhs, j, True) for j in range(t, k)]

    # visit(node, t, seg): the leaf of a literal, None for a constant, else the node's branches at step t

    def visit_Literal(self, node: Literal, t: int, seg: bool) -> Leaf:
        return Leaf(t, node.prop.name, node.negated, node.prop.agent, seg and t < self.n - 1)

    def visit_Const(self, node: Const, t: int, seg: bool) -> None:
        return None

    def visit_And(self, node: And | Or, t: int, seg: bool) -> _Split:
        return _Split(isinstance(node, And), [(a, t, seg) for a in node.args])

    visit_Or = visit_And

    def visit_Always(self, node: Always, t: int, seg: bool) -> _Split:
        lo, hi = node.interval.lo, node.interval.hi
        if not self.s.continuous:
            return _Split(True, [(node.arg, k, False) for k in self._cut(t, lo, hi)])
        if seg:
            return _Split(True, self._timed(node.arg, self._cut(t, lo, hi + 1), self._cut(t, lo, hi)))
        return _Split(True, self._timed(node.arg, self._cut(t, lo, hi), self._cut(t, lo, hi - 1)))

    def visit_Eventually(self, node: Eventually, t: int, seg: bool) -> _Split:
        lo, hi = node.interval.lo, node.interval.hi
        if not seg:
            return _Split(False, [(node.arg, k, False) for k in self._cut(t, lo, hi)])
        return _Split(False, self._timed(node.arg, self._cut(t, lo + 1, hi), self._cut(t, lo, hi)))

    def visit_Until(self, node: Until, t: int, seg: bool) -> _Split:
        lo, hi = node.interval.lo, node.interval.hi
        if not seg:
            return _Split(False, [(node, t, False, k, False) for k in self._cut(t, lo, hi)])
        out = [(node, t, True, k, False) for k in self._cut(t, lo + 1, hi)]
        out += [(node, t, True, k, True) for k in self._cut(t, lo, hi)]
        return _Split(False, sorted(out, key=lambda b: (b[3], b[4])))

    def descend(self, branch: Branch, decisions: list[tuple[list[Branch], int]]) -> Leaf | None:
        """Follow the min/max chain from ``branch`` to its leaf, noting each disjunction passed."""
        while True:
            if len(branch) == 5:
                parts = self.until_parts(branch)
                lhs = [self.value(b) for b in parts[1:]]
                # the rhs is the witness unless the lhs cover is strictly smaller
                if lhs and min(lhs) < self.value(parts[0]):
                    branch = parts[1 + int(np.argmin(lhs))]
                else:
                    branch = parts[0]
                continue
            split = self.visit(*branch)
            if not isinstance(split, _Split):
                return split
            if not split.branches:
                return None
            values = [self.value(b) for b in split.branches]
            if split.conjunctive:
                branch = split.branches[int(np.argmin(values))]
                continue
            chosen = int(np.argmax(values))
            decisions.append((split.branches, chosen))
            branch = split.branches[chosen]

    def obligations(self, branch: Branch, like: Leaf) -> list[Leaf]:
        """Every leaf on ``like``'s proposition (and sign) that ``branch`` requires through ``&``,
        ``G`` (and its own Until split) alone."""
        out: list[Leaf] = []
        stack = [branch]
        while stack:
            current = stack.pop()
            if len(current) == 5:
                stack.extend(self.until_parts(current))
                continue
            split = self.visit(*current)
            if isinstance(split, Leaf):
                if (split.prop, split.negated, split.agent) == (like.prop, like.negated, like.agent):
                    out.append(split)
            elif split is not None and split.conjunctive:
                stack.extend(split.branches)
        return out


def root_value(formula: Formula, n: int, leaves: LeafFunction, continuous: bool = False, grid: int = 1) -> float:
    """The value at step 0 alone."""
    return float(Semantics(n, leaves, continuous, grid)(formula)[0][0])


def critical_leaf(formula: Formula, n: int, leaves: LeafFunction, continuous: bool = False,
                  grid: int = 1) -> tuple[float, Leaf | None]:
    """Root value at step 0 and the leaf the min/max chain ends at."""
    sem = Semantics(n, leaves, continuous, grid)
    value = float(sem(formula)[0][0])
    return value, _Walker(sem).descend((formula, 0, False), [])


def critical_path(formula: Formula, n: int, leaves: LeafFunction, continuous: bool = False) -> CriticalPath:
    """Root value at step 0, the critical leaf, the obligations of its branch and the alternatives."""
    sem = Semantics(n, leaves, continuous)
    walker = _Walker(sem)
    decisions: list[tuple[list[Branch], int]] = []
    leaf = walker.descend((formula, 0, False), decisions)
    path = CriticalPath(float(sem(formula)[0][0]), leaf)
    if leaf is None:
        return path
    opts, chosen = decisions[-1] if decisions else ([(formula, 0, False)], 0)
    path.obligations = walker.obligations(opts[chosen], leaf)
    for opts, chosen in decisions:
        for i, branch in enumerate(opts):
            value = walker.value(branch)
            if i == chosen or value == -INF:
                continue
            alt_leaf = walker.descend(branch, [])
            if alt_leaf is not None:
                path.alternatives.append(Alternative(value, alt_leaf))
    return path
