"""Murty's k-best assignments against brute force, their products, and collision detection."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from hub.assignment import k_best_assignments, k_best_product
from hub.collisions import Conflict, avoidance, find_conflicts, yielder


@pytest.mark.parametrize("rows, cols, seed", [(1, 3, 0), (2, 3, 1), (3, 3, 2), (2, 5, 3), (3, 5, 4)])
def test_murty_lists_every_assignment_in_cost_order(rows, cols, seed):
    cost = np.random.default_rng(seed).uniform(-5, 5, size=(rows, cols))
    brute = sorted(sum(cost[j, c] for j, c in enumerate(p)) for p in itertools.permutations(range(cols), rows))
    found = list(k_best_assignments(cost))
    assert len(found) == len(brute)
    assert len({a for _, a in found}) == len(found)
    assert np.allclose([t for t, _ in found], brute)
    for total, assignment in found:
        assert len(set(assignment)) == rows
        assert total == pytest.approx(sum(cost[j, c] for j, c in enumerate(assignment)))


def test_murty_skips_forbidden_pairs():
    cost = np.array([[1.0, np.inf, 3.0], [np.inf, 2.0, np.inf]])
    found = list(k_best_assignments(cost))
    assert [a for _, a in found] == [(0, 1), (2, 1)]
    assert list(k_best_assignments(np.array([[np.inf, np.inf]]))) == []


def test_product_is_in_total_cost_order():
    a = [(0.0, "a0"), (1.0, "a1"), (5.0, "a2")]
    b = [(0.0, "b0"), (2.0, "b1")]
    got = list(k_best_product([iter(a), iter(b)]))
    assert len(got) == 6
    totals = [t for t, _ in got]
    assert totals == sorted(totals) and got[0] == (0.0, ("a0", "b0"))
    assert {items for _, items in got} == set(itertools.product(["a0", "a1", "a2"], ["b0", "b1"]))


def test_crossing_pair_is_found_at_its_closest_step():
    t = np.linspace(0.0, 1.0, 11)[:, None]
    outputs = {"1": np.hstack([-1 + 2 * t, 0 * t]), "2": np.hstack([0 * t, -1 + 2 * t]), "3": np.full((11, 2), 5.0)}
    # |(-1 + 2t, 0) - (0, -1 + 2t)| = sqrt(2) |1 - 2t|: 0 at step 5, 0.283 at steps 4 and 6
    conflicts = find_conflicts(outputs, ["1", "2", "3"], 0.25, 1, 10)
    assert conflicts == [Conflict("1", "2", 5, 0.0)]
    wide = find_conflicts(outputs, ["1", "2", "3"], 0.3, 1, 10)
    assert [c.step for c in wide] == [4, 5, 6]
    assert [c.step for c in find_conflicts(outputs, ["1", "2", "3"], 0.3, 6, 10)] == [6]
    who, other = yielder(conflicts[0], {"1": 0.5, "2": 0.2}, ["1", "2", "3"])
    assert (who, other) == ("2", "1")
    square = avoidance(who, other, 5, outputs[other][5], 0.3, 0.5, "collision/1/")
    assert square.kind == "avoid" and square.step == 5
    assert square.polytope.contains(np.array([[0.29, 0.0]]))[0]
    assert not square.polytope.contains(np.array([[0.31, 0.0]]))[0]
