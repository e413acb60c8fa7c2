"""Robust semantics, critical pairs and the valuation with memory, against hand-computed values."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from spec.errors import FormulaError
from spec.geometry import Polytope
from spec.mtl import Always, And, Eventually, Interval, Not, Or, Prop, Until, discretize, parse, pnf
from spec.semantics import Leaf, critical, holds, robustness, robustness_signal, step_gaps, valuation

# 1-D so every value is computable by hand: p = [0, 1], q = [1.5, 3].
REGIONS = {"p": Polytope.box([0.0], [1.0]), "q": Polytope.box([1.5], [3.0])}
Y = np.array([[0.5], [2.0], [0.2], [-1.0], [0.9]])
# Dist to p: [0.5, -1.0, 0.2, -1.0, 0.1]; Dist to q: [-1.0, 0.5, -1.3, -2.5, -0.6]


def f(text):
    return discretize(pnf(parse(text)), 1.0)


@pytest.mark.parametrize("text, value, leaf", [
    ("p", 0.5, (0, "p", False)),
    ("!p", -0.5, (0, "p", True)),
    ("p & q", -1.0, (0, "q", False)),
    ("p | q", 0.5, (0, "p", False)),
    ("G p", -1.0, (1, "p", False)),            # tie between steps 1 and 3: earliest wins
    ("F[1,2] q", 0.5, (1, "q", False)),
    ("G[2,10] p", -1.0, (3, "p", False)),       # window cut at the end
    ("F[3,4] !q", 2.5, (3, "q", True)),
    ("p U q", 0.5, (1, "q", False)),            # k'=1: min(q1, p0) = 0.5, tie goes to the right side
    ("(!q) U q", 0.5, (1, "q", False)),         # the k' exclusive convention: satisfiable
    ("p U[2,3] q", -1.3, (2, "q", False)),
    ("G[0,1] (p | q)", 0.5, (0, "p", False)),
    ("F G[0,1] !q", 1.3, (2, "q", True)),     # G[0,1] !q = [-.5, -.5, 1.3, .6, .6]
])
def test_hand_computed_values_and_critical_pairs(text, value, leaf):
    crit = critical(f(text), Y, REGIONS)
    assert crit.value == pytest.approx(value)
    assert (crit.step, crit.prop, crit.negated) == leaf


def test_signal_and_empty_windows():
    np.testing.assert_allclose(robustness_signal(f("F[0,1] p"), Y, REGIONS), [0.5, 0.2, 0.2, 0.1, 0.1])
    empty = critical(f("F[10,20] p"), Y, REGIONS)
    assert empty.value == -math.inf and empty.leaf is None
    assert robustness(f("G[10,20] p"), Y, REGIONS) == math.inf
    assert robustness(f("true"), Y, REGIONS) == math.inf


def test_margin_shifts_every_leaf():
    assert robustness(f("G !q & F p"), Y, REGIONS, margin=0.25) == pytest.approx(
        robustness(f("G !q & F p"), Y, REGIONS) - 0.25)


def test_missing_region_is_the_empty_set():
    assert robustness(f("G !later"), Y, REGIONS) == math.inf
    assert robustness(f("F later"), Y, REGIONS) == -math.inf


def test_group_semantics():
    group = {"a": Y, "b": Y + 1.0}   # b: [1.5, 3.0, 1.2, 0.0, 1.9]
    # p@b: dist to [0,1] = [-0.5, -2.0, -0.2, 0.0, -0.9]
    assert robustness(f("p@b"), group, REGIONS) == pytest.approx(-0.5)
    crit = critical(f("F[1,1] q"), group, REGIONS)   # some agent in q at 1: b at 3.0 has depth 0.0, a has 0.5
    assert crit.value == pytest.approx(0.5) and crit.agent == "a"
    crit = critical(f("G[0,0] !p"), group, REGIONS)  # no agent in p at 0: a is in it by 0.5
    assert crit.value == pytest.approx(-0.5) and (crit.agent, crit.negated) == ("a", True)
    assert robustness(f("q@a & q@b"), group, REGIONS) == pytest.approx(-1.0)


def test_step_gaps():
    np.testing.assert_allclose(step_gaps(5, [1, 3]), [1, 1e-3, 2, 1e-3, 1])
    np.testing.assert_allclose(step_gaps(3, []), [1e-3] * 3)


def test_valuation_scales_by_gap_and_blocks():
    crit = valuation(f("G p"), Y, REGIONS, constrained_steps=[0, 4])
    # R = [eps, 4, 4, 4, eps]; values p/R = [500, -0.25, 0.05, -0.25, 100]
    assert crit.value == pytest.approx(-0.25) and crit.step == 1
    crit = valuation(f("G p"), Y, REGIONS, constrained_steps=[0, 4], blocked={Leaf(1, "p", False)})
    assert crit.value == -math.inf and crit.step == 1
    crit = valuation(f("F p"), Y, REGIONS, constrained_steps=[0, 4], blocked={Leaf(0, "p", False)})
    assert crit.value == math.inf and crit.step == 0


# ---- properties on random formulas and trajectories -------------------------------------------

PROPS = ["p", "q"]
leaves = st.sampled_from(PROPS).map(Prop)
intervals = st.tuples(st.integers(0, 3), st.integers(0, 3)).map(lambda t: Interval(min(t), max(t)))


def formulas(allow_until=True):
    def extend(children):
        options = [
            children.map(Not),
            st.lists(children, min_size=2, max_size=3).map(lambda a: And(tuple(a))),
            st.lists(children, min_size=2, max_size=3).map(lambda a: Or(tuple(a))),
            st.tuples(children, intervals).map(lambda t: Always(t[0], t[1])),
            st.tuples(children, intervals).map(lambda t: Eventually(t[0], t[1])),
        ]
        if allow_until:
            options.append(st.tuples(children, children, intervals).map(lambda t: Until(t[0], t[1], t[2])))
        return st.one_of(*options)
    return st.recursive(leaves, extend, max_leaves=6)


trajectories = st.lists(st.floats(-2, 4, allow_nan=False), min_size=1, max_size=8).map(
    lambda v: np.array(v)[:, None])


@settings(max_examples=300, deadline=None)
@given(formulas(), trajectories)
def test_robustness_sign_agrees_with_boolean_semantics(formula, traj):
    try:
        phi = pnf(formula)
    except FormulaError:
        assume(False)
    rho = robustness(phi, traj, REGIONS)
    assume(abs(rho) > 1e-9)
    assert (rho > 0) == holds(phi, traj, REGIONS)


@settings(max_examples=300, deadline=None)
@given(formulas(allow_until=False), trajectories)
def test_pnf_of_negation_is_minus_robustness(formula, traj):
    assert robustness(pnf(Not(formula)), traj, REGIONS) == pytest.approx(-robustness(pnf(formula), traj, REGIONS))


@settings(max_examples=200, deadline=None)
@given(formulas(), trajectories)
def test_critical_leaf_attains_the_root_value(formula, traj):
    try:
        phi = pnf(formula)
    except FormulaError:
        assume(False)
    crit = critical(phi, traj, REGIONS)
    if crit.leaf is None:
        assert math.isinf(crit.value)
        return
    dist = REGIONS[crit.prop].signed_distance(traj[crit.step:crit.step + 1])[0]
    assert crit.value == pytest.approx(-dist if crit.negated else dist)


def test_regions_that_change_over_time():
    from spec.semantics import critical_over_time
    moved = {"p": Polytope.box([1.5], [2.5]), "q": REGIONS["q"]}
    # p is [0,1] for steps 0-1, then [1.5,2.5]: Dist to p = [0.5, -1.0, -1.3, -2.5, -0.6]
    crit = critical_over_time(f("G[2,4] !p"), Y, [(0, REGIONS), (2, moved)])
    assert crit.value == pytest.approx(0.6) and crit.step == 4
    assert critical_over_time(f("F p"), Y, [(0, {}), (3, REGIONS)]).value == pytest.approx(0.1)
