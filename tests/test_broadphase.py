"""The hub's broad phase finds every close (pair, step) that all pairs would, and no more after the exact test."""
import itertools
import math

import numpy as np
import pytest

from hub.broadphase import close_pairs, least_distance, point_pairs
from hub.collisions import find_conflicts, hull_nearest, segment_conflicts


def _brute_points(points, agents, reach):
    out = set()
    for (a, pa), (b, pb) in itertools.combinations(enumerate(agents), 2):
        gaps = np.linalg.norm(points[pa] - points[pb], axis=1)
        out |= {(a, b, int(k)) for k in np.flatnonzero(gaps < reach)}
    return out


@pytest.mark.parametrize("seed", range(6))
def test_point_pairs_match_all_pairs(seed):
    rng = np.random.default_rng(seed)
    n, steps = int(rng.integers(2, 40)), int(rng.integers(1, 12))
    agents = [str(i) for i in range(n)]
    points = {a: rng.uniform(-3, 3, size=(steps, 2)) for a in agents}
    if seed == 0:  # a column of robots on one x (the generated scenarios' start) and coincident points
        points = {a: np.column_stack([np.zeros(steps), np.full(steps, 0.5 * i)]) for i, a in enumerate(agents)}
        points["1"] = points["0"].copy()
    reach = float(rng.uniform(0.2, 1.5))
    i, j, k, gaps = point_pairs(points, agents, reach)
    found = set(zip(i.tolist(), j.tolist(), k.tolist()))
    assert found == _brute_points(points, agents, reach)
    assert (gaps < reach).all() and (i < j).all()
    every = min(np.linalg.norm(points[a] - points[b], axis=1).min() for a, b in itertools.combinations(agents, 2))
    assert least_distance(points, agents) == pytest.approx(every)


def test_close_pairs_keep_every_overlapping_box_and_one_dimension():
    rng = np.random.default_rng(7)
    lo = rng.uniform(-5, 5, size=(30, 4, 1))
    hi = lo + rng.uniform(0, 2, size=lo.shape)
    i, j, k = close_pairs(lo, hi, 0.3)
    found = set(zip(i.tolist(), j.tolist(), k.tolist()))
    brute = {(a, b, s) for a, b in itertools.combinations(range(30), 2) for s in range(4)
             if lo[a, s, 0] - 0.3 <= hi[b, s, 0] and lo[b, s, 0] - 0.3 <= hi[a, s, 0]}
    assert found == brute
    assert close_pairs(lo[:1], hi[:1], 0.3)[0].size == 0


@pytest.mark.parametrize("seed", range(3))
def test_segment_and_sample_conflicts_match_all_pairs(seed):
    rng = np.random.default_rng(seed)
    agents = [f"r{i}" for i in range(25)]
    hulls = {a: rng.uniform(-4, 4, size=(8, 3, 2)) for a in agents}
    found = {(c.first, c.second, c.step) for c in segment_conflicts(hulls, agents, 0.7, 2, 6)}
    brute = {(a, b, k) for a, b in itertools.combinations(agents, 2) for k in range(2, 7)
             if np.linalg.norm(hull_nearest(hulls[a][k] - hulls[b][k])) < 0.7}
    assert found == brute and found
    outputs = {a: h[:, 0] for a, h in hulls.items()}
    sampled = find_conflicts(outputs, agents, 1.0, 0, 7)
    assert {(c.first, c.second, c.step) for c in sampled} == {
        (agents[a], agents[b], k) for a, b, k in _brute_points(outputs, agents, 1.0)}
    assert [(agents.index(c.first), agents.index(c.second), c.step) for c in sampled] == sorted(
        (agents.index(c.first), agents.index(c.second), c.step) for c in sampled)
    assert least_distance({"a": np.zeros((3, 2))}, ["a"]) == math.inf
