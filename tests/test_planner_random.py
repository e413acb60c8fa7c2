"""Randomised scenes (hypothesis): what the lazy planner returns is checked by the spec semantics
and by the full encoding; its critical path agrees with ``spec.semantics.valuation``."""
from __future__ import annotations

import math
from unittest.mock import patch

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import AgentPlanner, PlannerOptions
from agent.critical import critical_path
from spec.dynamics import flat_unicycle
from spec.geometry import Polytope
from spec.mtl import compile_spec
from spec.semantics import Leaf, robustness, step_gaps, trajectory_leaves, valuation

DT, H, RHO = 0.5, 12, 0.3
DYNAMICS = flat_unicycle(DT, a_max=2.0, v_max=3.0)
WORKSPACE = Polytope.box([-10.0, -5.0], [10.0, 5.0])
TEMPLATES = (
    "G !obs & G[4.5,6] goal",
    "G !obs & F[3,6] goal",
    "(!obs) U[0,6] goal",
    "G !obs & F (goal | alt)",
    "G[0,3] !obs & F[4,6] G[0,1] goal",
)


def box(centre: tuple[float, float], size: tuple[float, float]) -> Polytope:
    c, s = np.array(centre), np.array(size) / 2
    return Polytope.box(np.clip(c - s, [-10, -5], [9, 4]), np.clip(c + s, [-9, -4], [10, 5]))


points = st.tuples(st.floats(-8, 8), st.floats(-4, 4))
sizes = st.tuples(st.floats(1.0, 4.0), st.floats(1.0, 4.0))
scenes = st.fixed_dictionaries({
    "start": st.tuples(st.floats(-9, -5), st.floats(-4, 4)),
    "obs": st.tuples(points, sizes),
    "goal": st.tuples(points, sizes),
    "alt": st.tuples(points, sizes),
    "spec": st.sampled_from(TEMPLATES),
})


def plan(scene: dict, **options):
    regions = {name: box(*scene[name]) for name in ("obs", "goal", "alt")}
    formula = compile_spec(scene["spec"], DT, regions)
    start = np.array([*scene["start"], 0.0, 0.0])
    p = AgentPlanner("1", DYNAMICS, start, formula, regions, H, RHO, np.ones(2),
                     PlannerOptions(time_limit_s=30.0, **options), workspace=WORKSPACE)
    return formula, regions, p.plan()


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenes)
def test_lazy_plans_satisfy_the_spec_and_infeasible_only_where_full_agrees(scene: dict) -> None:
    with patch("agent.planner.route", lambda problem: "search"):  # small or choice-heavy: search them anyway
        formula, regions, lazy = plan(scene)
    assert lazy.method in ("fast", "full", "improvement-milp")
    assert lazy.status in ("feasible", "infeasible")
    if lazy.status == "feasible":
        assert robustness(formula, lazy.outputs, regions) >= RHO - 1e-6
        assert np.allclose(lazy.states[1:], lazy.states[:-1] @ DYNAMICS.A.T + lazy.inputs @ DYNAMICS.B.T, atol=1e-6)
        assert np.all(np.abs(lazy.inputs) <= 2.0 + 1e-6)
    else:
        assert lazy.explanation
    _, _, full = plan(scene, encoding="full")
    assert (full.status == "infeasible") == (lazy.status == "infeasible")
    if full.status == "feasible":
        assert lazy.cost >= full.cost * (1 - 1e-3)  # the full optimum, up to the MIP gap


@settings(max_examples=10, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(scenes)
def test_exact_mode_agrees_with_the_full_encoding_on_feasibility(scene: dict) -> None:
    formula, regions, exact = plan(scene, mode="exact")
    _, _, full = plan(scene, encoding="full")
    assert (full.status == "infeasible") == (exact.status == "infeasible")
    if exact.status == "feasible":
        assert robustness(formula, exact.outputs, regions) >= RHO - 1e-6


FORMULAS = (
    "G[0,3] !p & F[2,6] q", "(p | q) U[1,5] !q", "F G[0,2] (p & !q)", "G (p | F[0,2] q)",
    "(!p) U q", "F[0,3] (p U[0,2] q) & G[4,8] !p", "G[0,2] F[1,3] p | q",
)
REGIONS_1D = {"p": Polytope.box([0.0], [1.0]), "q": Polytope.box([1.5], [3.0])}


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(FORMULAS),
       st.lists(st.floats(-2.0, 4.0), min_size=9, max_size=9),
       st.sets(st.integers(0, 8), max_size=4),
       st.sets(st.tuples(st.integers(0, 8), st.sampled_from(("p", "q")), st.booleans()), max_size=3))
def test_critical_path_agrees_with_the_valuation_with_memory(text, ys, steps, blocked) -> None:
    formula = compile_spec(text, 1.0, REGIONS_1D)
    traj = np.array(ys)[:, None]
    constrained = sorted(steps | {0})
    blocked_leaves = {Leaf(k, p, neg) for k, p, neg in blocked}
    expected = valuation(formula, traj, REGIONS_1D, constrained, blocked_leaves, margin=0.2)
    n, base, _ = trajectory_leaves(traj, REGIONS_1D, 0.2)
    gaps = step_gaps(n, constrained)

    def leaves(prop, negated):
        values = base(prop, negated)[0]
        out = values / gaps
        for leaf in blocked_leaves:
            if (leaf.prop, leaf.negated) == (prop.name, negated):
                out[leaf.step] = math.inf if values[leaf.step] > 0 else -math.inf
        return out

    path = critical_path(formula, n, leaves)
    assert path.value == expected.value or math.isclose(path.value, expected.value, rel_tol=1e-12)
    if math.isfinite(expected.value):
        assert path.leaf == expected.leaf
