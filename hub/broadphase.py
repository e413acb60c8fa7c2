"""Broad phase for the hub's separation checks: which (pair, step) can be close at all, in time linear in N.

Every agent's motion over a step lies in the box of its control points (a
Bezier curve lies in the hull of its control points; a sample is a box of
size 0). Two motions closer than ``reach`` have boxes closer than ``reach``
on every axis, so after growing each box by ``reach / 2`` on every side their
boxes overlap. :func:`close_pairs` finds every such overlapping pair of one
step with a uniform grid (cells as wide as the largest grown box, so a box
meets only the cells next to the one holding its lower corner): one sort of
the ``N K`` boxes by (step, cell) and one ``searchsorted`` per neighbour
cell, ``O(N K log(N K))`` plus the pairs found, instead of all ``N^2 K``
pairs. The exact tests (the hull's nearest point, the dense samples) then run
on the candidates only.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

#: half of the 3 x 3 neighbourhood of a cell (and the cell itself): each pair of neighbouring cells once
_HALF_NEIGHBOURS = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))


def close_pairs(lo: np.ndarray, hi: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, k)`` with ``i < j``: the items whose boxes at step ``k`` come within ``reach`` on every axis.

    ``lo``, ``hi`` ``(L, K, n)``: the lower and upper corners of item ``l``'s box at step ``k``. Every pair
    whose boxes are closer than ``reach`` (in every norm) is returned; some farther ones may be too.
    """
    lo = np.asarray(lo, dtype=float) - reach / 2
    hi = np.asarray(hi, dtype=float) + reach / 2
    n_items, n_steps, dim = lo.shape
    empty = np.zeros(0, dtype=np.intp)
    if n_items < 2 or n_steps == 0:
        return empty, empty, empty
    axes = min(dim, 2)
    cell = max(float((hi[..., :axes] - lo[..., :axes]).max()), 1e-9)
    corner = np.floor(lo[..., :axes] / cell).astype(np.int64)  # (L, K, axes)
    if axes == 1:
        corner = np.concatenate([corner, np.zeros_like(corner)], axis=2)
    corner -= corner.reshape(-1, 2).min(axis=0) - 1  # every cell index and its neighbours >= 0
    width = int(corner[..., 1].max()) + 2
    height = int(corner[..., 0].max()) + 2
    steps = np.broadcast_to(np.arange(n_steps), (n_items, n_steps))
    keys = ((steps * height + corner[..., 0]) * width + corner[..., 1]).ravel()
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    position = np.arange(len(order))
    found_p, found_q = [], []
    for dx, dy in _HALF_NEIGHBOURS:
        target = sorted_keys + dx * width + dy
        left = np.searchsorted(sorted_keys, target, "left")
        right = np.searchsorted(sorted_keys, target, "right")
        if dx == 0 and dy == 0:
            left = position + 1  # the same cell: each pair once
        counts = np.maximum(right - left, 0)
        total = int(counts.sum())
        if not total:
            continue
        p = np.repeat(position, counts)
        starts = np.repeat(left - np.cumsum(counts) + counts, counts)
        found_p.append(p)
        found_q.append(starts + np.arange(total))
    if not found_p:
        return empty, empty, empty
    first, second = order[np.concatenate(found_p)], order[np.concatenate(found_q)]
    a, k = np.divmod(first, n_steps)
    b = second // n_steps
    overlap = ((lo[a, k] <= hi[b, k]) & (lo[b, k] <= hi[a, k])).all(axis=1)
    a, b, k = a[overlap], b[overlap], k[overlap]
    return np.minimum(a, b), np.maximum(a, b), k


def point_pairs(points: Mapping[str, np.ndarray], agents: Sequence[str], reach: float,
                first: int = 0, last: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(i, j, k, distance)`` for every pair of agents (indices into ``agents``, ``i < j``) whose points
    ``points[a][k]`` (``first <= k <= last``) are closer than ``reach``; ``k`` counts from ``first``."""
    stacked = np.stack([np.asarray(points[a], dtype=float)[first:None if last is None else last + 1]
                        for a in agents])
    i, j, k = close_pairs(stacked, stacked, reach)
    gaps = np.linalg.norm(stacked[i, k] - stacked[j, k], axis=1)
    near = gaps < reach
    return i[near], j[near], k[near], gaps[near]


def least_distance(points: Mapping[str, np.ndarray], agents: Sequence[str], first: int = 0,
                   guess: float = 1.0) -> float:
    """The smallest ``||y^a_k - y^b_k||`` over pairs and steps ``k >= first`` (``inf`` for fewer than two):
    the broad phase at a reach that grows from ``guess`` until some pair is within it."""
    if len(agents) < 2:
        return math.inf
    stacked = np.stack([np.asarray(points[a], dtype=float)[first:] for a in agents])
    if stacked.shape[1] == 0:
        return math.inf
    extent = float(np.linalg.norm(stacked.max(axis=(0, 1)) - stacked.min(axis=(0, 1))))
    if not math.isfinite(extent):
        return math.nan
    reach = max(guess, 1e-6)
    while True:  # ends: once reach > extent, every pair of one step is within it
        _, _, _, gaps = point_pairs(points, agents, reach, first)
        if len(gaps):
            return float(gaps.min())
        reach = 4.0 * reach
