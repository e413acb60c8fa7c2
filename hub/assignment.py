"""k-best linear assignments (Murty's method) and their products.

An assignment of ``M`` propositions (rows) to ``L >= M`` agents (columns)
picks one distinct column per row; its cost is ``sum_j Phi[j, h(j)]``.
:func:`k_best_assignments` yields all of them in non-decreasing cost, lazily:
the best one from ``scipy.optimize.linear_sum_assignment`` (rectangular), then
Murty's partition of the remaining solution space — for the best solution's
pairs ``(j_1, l_1) .. (j_M, l_M)`` the i-th sub-problem forces pairs
``1..i-1`` and forbids pair ``i`` — each solved the same way, best first from a
heap. Forbidden entries are ``+inf``; a sub-problem without a full assignment
is dropped.

:func:`k_best_product` combines several independent such streams (one per
template of an ``&``/``|`` group spec) into tuples in non-decreasing total cost.

Whether a team can still make a Type II task at all: :func:`earliest_arrival`
bounds from below when a robot can be in a region, :func:`soonest_joint_arrival`
the soonest all regions can hold distinct robots (a bottleneck assignment).
"""
from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator, Sequence
from typing import TypeVar

import numpy as np
from scipy.optimize import linear_sum_assignment

T = TypeVar("T")


def _solve(cost: np.ndarray) -> tuple[float, tuple[int, ...]] | None:
    """Best assignment of every row to a distinct column, or None if ``+inf`` entries leave none."""
    try:
        rows, cols = linear_sum_assignment(cost)
    except ValueError:  # "cost matrix is infeasible"
        return None
    total = float(cost[rows, cols].sum())
    if not np.isfinite(total):
        return None
    assignment = np.empty(cost.shape[0], dtype=int)
    assignment[rows] = cols
    return total, tuple(int(c) for c in assignment)


def _restricted(cost: np.ndarray, forced: Sequence[tuple[int, int]],
                forbidden: Sequence[tuple[int, int]]) -> np.ndarray:
    out = cost.copy()
    for row, col in forbidden:
        out[row, col] = np.inf
    for row, col in forced:
        keep = out[row, col]
        out[row, :] = np.inf
        out[:, col] = np.inf
        out[row, col] = keep
    return out


def k_best_assignments(cost: np.ndarray) -> Iterator[tuple[float, tuple[int, ...]]]:
    """``(total cost, assignment)`` in non-decreasing cost; ``assignment[j]`` is row j's column.

    ``cost`` is (M, L) with ``M <= L``, finite except ``+inf`` for forbidden pairs.
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2 or cost.shape[0] > cost.shape[1]:
        raise ValueError(f"cost matrix must be (M, L) with M <= L, got shape {cost.shape}")
    if np.isnan(cost).any() or np.isneginf(cost).any():
        raise ValueError("cost matrix must not hold NaN or -inf")
    if cost.shape[0] == 0:
        yield 0.0, ()
        return
    counter = itertools.count()
    first = _solve(cost)
    if first is None:
        return
    Pair = tuple[int, int]
    heap: list[tuple[float, int, tuple[int, ...], tuple[Pair, ...], tuple[Pair, ...]]] = [
        (first[0], next(counter), first[1], (), ())]
    while heap:
        total, _, assignment, forced, forbidden = heapq.heappop(heap)
        yield total, assignment
        fixed = {row for row, _ in forced}
        free = [(row, col) for row, col in enumerate(assignment) if row not in fixed]
        for i, pair in enumerate(free):
            sub_forced = forced + tuple(free[:i])
            sub_forbidden = forbidden + (pair,)
            solved = _solve(_restricted(cost, sub_forced, sub_forbidden))
            if solved is not None:
                heapq.heappush(heap, (solved[0], next(counter), solved[1], sub_forced, sub_forbidden))


def k_best_product(streams: Sequence[Iterator[tuple[float, T]]]) -> Iterator[tuple[float, tuple[T, ...]]]:
    """Tuples ``(item_1, .., item_n)``, one from each sorted stream, in non-decreasing summed cost.

    Streams are read lazily; index vectors are expanded from the best one by
    incrementing one coordinate at a time (a heap with a visited set).
    """
    seen_items: list[list[tuple[float, T]]] = [[] for _ in streams]

    def item(i: int, k: int) -> tuple[float, T] | None:
        while len(seen_items[i]) <= k:
            nxt = next(streams[i], None)
            if nxt is None:
                return None
            seen_items[i].append(nxt)
        return seen_items[i][k]

    start = tuple(0 for _ in streams)
    firsts = [item(i, 0) for i in range(len(streams))]
    known = [f for f in firsts if f is not None]
    if len(known) < len(firsts):
        return
    heap: list[tuple[float, tuple[int, ...]]] = [(sum(f[0] for f in known), start)]
    visited = {start}
    while heap:
        total, index = heapq.heappop(heap)
        yield total, tuple(_seen(item(i, k))[1] for i, k in enumerate(index))
        for i in range(len(index)):
            nxt = index[:i] + (index[i] + 1,) + index[i + 1:]
            if nxt in visited:
                continue
            candidate = item(i, nxt[i])
            if candidate is None:
                continue
            visited.add(nxt)
            heapq.heappush(heap, (total - _seen(item(i, index[i]))[0] + candidate[0], nxt))


def _seen(entry: tuple[float, T] | None) -> tuple[float, T]:
    """An item already read from its stream (the heap only holds index vectors of read items)."""
    assert entry is not None, "an index vector on the heap points at items already read"
    return entry


def earliest_arrival(position: np.ndarray, velocity: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     v_max: np.ndarray, a_max: np.ndarray) -> float:
    """A lower bound on the time a double integrator at ``(position, velocity)`` needs to enter the box
    ``[lo, hi]`` under ``|v_i| <= v_max_i`` and ``|a_i| <= a_max_i``.

    Per axis: brake any speed away from the box, then accelerate to ``v_max`` and cruise (bang-coast,
    without stopping at the box); the larger of the axes' times.  Obstacles and the coupling of the
    axes only add time, so a box this says is out of reach in time is out of reach.
    """
    worst = 0.0
    for x, v, a, b, vm, am in zip(position, velocity, lo, hi, v_max, a_max, strict=True):
        if a <= x <= b:
            continue
        gap, towards = (a - x, v) if x < a else (x - b, -v)
        worst = max(worst, _axis_time(float(gap), float(towards), float(vm), float(am)))
    return worst


def _axis_time(gap: float, speed: float, v_max: float, a_max: float) -> float:
    """Least time to cover ``gap > 0`` from ``speed`` (positive: towards it), ``|v| <= v_max``, ``|a| <= a_max``."""
    if speed < 0:  # brake first: that takes -speed / a_max and adds speed^2 / (2 a_max) to the way
        return -speed / a_max + _axis_time(gap + speed * speed / (2 * a_max), 0.0, v_max, a_max)
    speed = min(speed, v_max)
    ramp = (v_max * v_max - speed * speed) / (2 * a_max)
    if gap <= ramp:
        return (np.sqrt(speed * speed + 2 * a_max * gap) - speed) / a_max
    return (v_max - speed) / a_max + (gap - ramp) / v_max


def soonest_joint_arrival(times: np.ndarray) -> tuple[float, tuple[int, ...]] | None:
    """The least ``T`` such that every row (a region) gets a distinct column (an agent) arriving by ``T``
    (``times[j, l]``: when agent l can be in region j), with that assignment; None without enough columns.

    A bottleneck assignment: the smallest threshold on ``times`` that still leaves a full assignment.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 2 or times.shape[0] > times.shape[1]:
        return None
    if times.shape[0] == 0:
        return 0.0, ()
    for threshold in np.unique(times[np.isfinite(times)]):
        solved = _solve(np.where(times <= threshold, 0.0, np.inf))
        if solved is not None:
            return float(threshold), solved[1]
    return None
