"""Murty's k-best assignments against brute force, their products, and collision detection."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from hub.assignment import earliest_arrival, k_best_assignments, k_best_product, soonest_joint_arrival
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


def test_earliest_arrival_is_bang_coast_per_axis_and_brakes_first_when_moving_away():
    v_max, a_max = np.array([3.0, 3.0]), np.array([2.0, 2.0])
    box_lo, box_hi = np.array([10.0, -1.0]), np.array([12.0, 1.0])
    # at rest 10 m short: 1.5 s to reach 3 m/s over 2.25 m, then 7.75 m at 3 m/s
    assert earliest_arrival(np.zeros(2), np.zeros(2), box_lo, box_hi, v_max, a_max) == pytest.approx(1.5 + 7.75 / 3)
    # moving away at 1 m/s: 0.5 s of braking, 0.25 m more to go
    away = earliest_arrival(np.zeros(2), np.array([-1.0, 0.0]), box_lo, box_hi, v_max, a_max)
    assert away == pytest.approx(0.5 + 1.5 + 8.0 / 3)
    # a short way is covered before top speed; inside the box is no way at all
    assert earliest_arrival(np.array([9.5, 0.0]), np.zeros(2), box_lo, box_hi, v_max, a_max) == pytest.approx(
        np.sqrt(2 * 0.5 / 2.0))
    assert earliest_arrival(np.array([11.0, 0.5]), np.array([3.0, 3.0]), box_lo, box_hi, v_max, a_max) == 0.0


def test_soonest_joint_arrival_minimises_the_latest_arrival():
    times = np.array([[1.0, 5.0, 9.0], [2.0, 3.0, 9.0]])  # regions x agents
    assert soonest_joint_arrival(times) == (3.0, (0, 1))
    assert soonest_joint_arrival(np.array([[1.0], [2.0]])) is None  # two regions, one robot
    assert soonest_joint_arrival(np.array([[np.inf, 4.0], [np.inf, 1.0]])) is None  # agent 0 reaches nothing
