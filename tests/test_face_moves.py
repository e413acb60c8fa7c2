"""Fast mode's local search on the committed faces (agent.lazy_fast FastStrategy.improve)."""
from __future__ import annotations

from unittest.mock import patch

import pytest

from agent import AgentPlanner, PlannerOptions
from agent.lazy_fast import FastStrategy, _binds
from agent.requirements import Requirement, possible_faces
from agent.search_state import SearchState
from deploy.bench_single import _scaled, phi1, phi2
from spec.scenario import Scenario

SCENES = {"phi1 H=20": _scaled("phi1", phi1, 20)(), "phi2 H=24": _scaled("phi2", phi2, 24)(),
          "phi1 H=28": _scaled("phi1", phi1, 28)()}


def first_plan(scenario: Scenario) -> tuple[SearchState, FastStrategy]:
    """The search's state at its first plan that meets the spec, before any face move (and no face tree)."""
    a = scenario.agents[0]
    p = AgentPlanner(a.id, scenario.dynamics, a.start, a.formula, scenario.regions, scenario.horizon, scenario.rho,
                     a.cost_weights, PlannerOptions(), workspace=scenario.workspace)
    with patch.object(FastStrategy, "improve", return_value=False), patch("agent.lazy_fast.conjunctive",
                                                                         return_value=False):
        assert p.plan().status == "feasible"
    assert p._search is not None
    state = p._search.state
    assert isinstance(p._search.strategy, FastStrategy)
    return state, p._search.strategy


def one_face_changes(state: SearchState):
    """Every (entry, other usable face) of the committed avoid entries."""
    for e in [e for e in state.entries if e.face is not None]:
        for face in possible_faces(state.program, e.req):
            if face != e.face:
                yield e, face


def objective_with(state: SearchState, entry, face: int) -> float:
    """The LP optimum with ``entry`` on ``face`` (the state is put back)."""
    plan, old = state.solution, entry.face
    state.set_faces({entry.req.key: face})
    trial = state.solve(None)
    state.set_faces({entry.req.key: old})
    state.solution = plan
    return trial.objective


@pytest.mark.parametrize("name", list(SCENES))
def test_a_face_that_does_not_bind_cannot_be_traded_for_a_cheaper_plan(name: str) -> None:
    state, _ = first_plan(SCENES[name])
    plan = state.solution
    loose = [(e, f) for e, f in one_face_changes(state) if not _binds(plan, e)]
    assert loose, "the scene has committed faces that do not bind"
    for entry, face in loose:
        assert objective_with(state, entry, face) >= plan.objective - 1e-7 * max(1.0, abs(plan.objective))


@pytest.mark.parametrize("name", list(SCENES))
def test_the_moves_end_at_a_local_optimum_and_skip_faces_that_do_not_bind(name: str) -> None:
    state, strategy = first_plan(SCENES[name])
    start = state.solution.objective
    before = state.counters.lp_solves
    strategy.improve(state, None)
    lps, end = state.counters.lp_solves - before, state.solution.objective
    assert end <= start
    for entry, face in one_face_changes(state):  # no single face change is cheaper: a local optimum
        assert objective_with(state, entry, face) >= end - 1e-6 * max(1.0, abs(end))
    again, strategy = first_plan(SCENES[name])  # the same search, every listed move solved
    before = again.counters.lp_solves
    with patch("agent.lazy_fast._binds", return_value=True):
        strategy.improve(again, None)
    assert again.solution.objective == pytest.approx(end, rel=1e-9)
    unfiltered = again.counters.lp_solves - before
    assert lps < unfiltered if name == "phi1 H=20" else lps <= unfiltered  # phi1: a listed move went loose


@pytest.mark.parametrize("name", list(SCENES))
def test_the_margins_of_many_requirements_are_each_ones_margins(name: str) -> None:
    state, _ = first_plan(SCENES[name])
    reqs = [e.req for e in state.entries]  # reach and avoid, several sets and numbers of faces
    states = state.program.states(state.solution.x)
    for shift in (0.0, 0.5, -3.0):
        moved = states + shift
        together = Requirement.margins_of(reqs, moved)
        assert len(together) == len(reqs)
        for req, margins in zip(reqs, together):
            assert (margins == req.margins(moved)).all()
