"""The single-agent planner API (contract: AgentPlanner, PlannerOptions, PlanResult).

``AgentPlanner`` holds one agent's problem and its lazy search state across
calls: the hub adds and drops constraints, the runtime recedes the horizon
and changes regions, and each ``plan()`` continues from the constraints
already found (warm start), within a time budget.

HiGHS options, chosen by measurement on this 2-core machine (medians over
seeds 0-2, side by side; see the report of the planner issue):

* pure LPs (every fast-mode iteration): presolve off, simplex, devex dual
  edge weights -- the re-solves after a row or two changed start from the last
  basis, where presolve and steepest-edge set-up are pure overhead (~15 %);
* lazy MILPs (exact mode, fast fallbacks, IIS): the sub-MIP heuristics RINS
  and RENS off -- 1.6-2.1x faster on phi1/phi2 at H = 20 and 40; a partial MIP
  start from the previous faces made them slower, so there is none;
* the full encoding's MILP: RINS and RENS off too -- never slower at H = 20,
  40, 80 (1.0-2.5x faster), so it runs with its best options as well; and
  the feasibility-jump heuristic, the analytic centre and restarts off --
  measured on phi1/phi2 H = 20, 40 and on family instances that are not
  benchmark instances (``deploy/bench_families.py`` layout seeds 100-109; the
  benchmark's are 0-2), against RINS/RENS off alone: median CPU time x0.86
  (phi, H = 20), x0.90 (H = 40), x0.61 (tight, shortest feasible horizon),
  x0.94 (hold H = 16), x0.90 (stones H = 12), x0.81 (keys H = 20), x0.82
  (pairs H = 16), x0.99 (tight infeasible), x1.00 (hold H = 14); never above
  x1.08 on one instance
  (3-10 instances per family: the medians of instance medians).
"""
from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import cast

import numpy as np

from agent.backend import HIGHS, SolverSettings, check_solver
from agent.full import solve_full, solve_routed
from agent.program import TrajectoryProgram, check_start_and_weights
from agent.requirements import HUB, control_points, hub_index, is_quadratic
from agent.search import (
    ROBUSTNESS_TOL,
    Counters,
    LazySearch,
    Outcome,
    Problem,
    hub_requirement,
    make_strategy,
    route,
    spec_requirement,
)
from spec.dynamics import Dynamics
from spec.errors import UnknownNameError, UsageError
from spec.geometry import Polytope, same_regions
from spec.kinds import ENCODINGS, MODES, Encoding, PlannerMode, PlanStatus
from spec.messages import HubConstraint
from spec.mtl.ast import Formula
from spec.scenario import Scenario
from spec.semantics import Leaf, critical, robustness
from spec.semantics.dense import DENSE_PER_STEP, curve_samples, scaled_formula

#: HiGHS options for pure LPs (see the module docstring)
LAZY_LP_OPTIONS: tuple[tuple[str, bool | int | float | str], ...] = (
    ("presolve", "off"),
    ("solver", "simplex"),
    ("simplex_dual_edge_weight_strategy", 1),
)
#: HiGHS options for the lazy loop's MILPs
LAZY_MIP_OPTIONS: tuple[tuple[str, bool | int | float | str], ...] = (
    ("mip_heuristic_run_rins", False),
    ("mip_heuristic_run_rens", False),
)
#: HiGHS options for the full encoding's MILP (``--encoding full`` and fast mode's route to it)
FULL_MIP_OPTIONS: tuple[tuple[str, bool | int | float | str], ...] = (
    ("mip_heuristic_run_rins", False),
    ("mip_heuristic_run_rens", False),
    ("mip_heuristic_run_feasibility_jump", False),
    ("mip_find_analytic_centre", False),
    ("mip_allow_restart", False),
)


@dataclass(frozen=True)
class PlannerOptions:
    """How to plan: encoding, mode, solver and budget."""

    encoding: Encoding = "lazy"
    mode: PlannerMode = "fast"
    solver: str = HIGHS
    threads: int = 1
    time_limit_s: float | None = None
    seed: int = 0
    nonholonomic_guard: float | None = None
    #: constraints at the samples only (today's discrete semantics) instead of over the whole motion
    sampled: bool = False
    #: fast mode: after the search, prove the plan optimal or find the optimum with the improvement MILP
    #: (agent.improve; up to 20x the search's time). Off by default: it costs a MILP on every plan, where
    #: the search is a few LPs (bench single)
    improve: bool = False

    def for_scenario(self, scenario: Scenario) -> PlannerOptions:
        """These options with the scenario's ``sampled = true`` applied (the flag or the key: either)."""
        return replace(self, sampled=True) if getattr(scenario, "sampled", False) and not self.sampled else self

    def check(self) -> None:
        """Raise a clear error for any option that makes no sense."""
        where = "planner options"
        if self.encoding not in ENCODINGS:
            raise UnknownNameError("encoding", str(self.encoding), ENCODINGS, where)
        if self.mode not in MODES:
            raise UnknownNameError("mode", str(self.mode), MODES, where)
        check_solver(self.solver)
        if not isinstance(self.improve, bool):
            raise UsageError(where, "improve", f"must be true or false, got {self.improve!r}")
        if not isinstance(self.sampled, bool):
            raise UsageError(where, "sampled", f"must be true or false, got {self.sampled!r}")
        if not (isinstance(self.threads, int) and self.threads >= 1):
            raise UsageError(where, "threads", f"must be a whole number >= 1, got {self.threads!r}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise UsageError(where, "time_limit_s", f"must be positive, got {self.time_limit_s!r}")
        if self.nonholonomic_guard is not None and not self.nonholonomic_guard > 0:
            raise UsageError(where, "nonholonomic_guard", f"must be a positive speed, got {self.nonholonomic_guard!r}")


@dataclass
class PlanResult:
    """One planning call's answer (arrays over the whole horizon, the executed past included).

    ``status`` "feasible" (meets the local spec with margin rho and every hub
    constraint), "infeasible" (with ``explanation``) or "timeout" (the best
    iterate so far, not yet feasible). ``robustness`` is the local spec's, from
    ``spec.semantics`` on the original sets. ``binaries``: face binaries the
    lazy MILP holds (fast mode resolves most of them by LPs: see
    ``lp_solves``/``milp_solves``), or every binary of the full encoding (in fast mode's route to it,
    of its strong model, :mod:`agent.tightening`: fewer, the reachable boxes decide some leaves).
    """

    status: PlanStatus
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    cost: float
    robustness: float
    iterations: int
    binaries: int
    solve_s: float
    explanation: str | None = None
    constraints: list[str] = field(default_factory=list)
    lp_solves: int = 0
    milp_solves: int = 0
    #: which method produced the plan: "fast" or "exact" (the lazy search), "improvement-milp" (fast
    #: mode's final MILP found it cheaper: with --improve, or after a disjunction cut with branches open,
    #: see agent.improve), "full" (the full encoding: asked for, or fast mode's portfolio on a small or
    #: choice-heavy problem, from the search's plan, or after a conflict or a stall; agent.search.route)
    method: str = ""
    #: the cost is proven optimal (within the MIP gap): "full" and "improvement-milp" plans, and fast
    #: plans that the improvement MILP proved optimal
    optimal: bool = False


class AgentPlanner:
    """One agent's MTL planner: lazy (Algorithm 5, fast or exact) or the full encoding."""

    def __init__(self, agent_id: str, dynamics: Dynamics, x0: np.ndarray, formula: Formula | None,
                 regions: Mapping[str, Polytope], horizon: int, rho: float, cost_weights: np.ndarray,
                 options: PlannerOptions = PlannerOptions(), *, workspace: Polytope | None = None) -> None:
        options.check()
        if not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
            raise UsageError(f"agent {agent_id}", "horizon", f"must be a whole number of steps >= 1, got {horizon!r}")
        if not (rho >= 0 and math.isfinite(rho)):
            raise UsageError(f"agent {agent_id}", "rho", f"must be a finite number >= 0, got {rho!r}")
        if options.nonholonomic_guard is not None and dynamics.nx != 2 * dynamics.ny:
            raise UsageError(f"agent {agent_id}", "nonholonomic_guard",
                                f"needs a [position, velocity] state; this model has {dynamics.nx} states "
                                f"for {dynamics.ny} outputs")
        self.agent_id = str(agent_id)
        self.options = options
        lazy = options.encoding == "lazy"
        settings = SolverSettings(options.solver, options.threads, options.seed, LAZY_LP_OPTIONS,
                                  LAZY_MIP_OPTIONS if lazy else FULL_MIP_OPTIONS, FULL_MIP_OPTIONS)
        start, weights = check_start_and_weights(dynamics, x0, cost_weights)
        # the walls are solid: the planned centre keeps rho from them, like from any region it avoids
        held = workspace.shrink(rho) if workspace is not None and rho > 0 else workspace
        self._problem = Problem(dynamics, start, formula, dict(regions), int(horizon), float(rho), weights,
                                settings, held, options.nonholonomic_guard,
                                continuous=not options.sampled, quadratic=is_quadratic(dynamics))
        self._hub: list[tuple[HubConstraint, int]] = []
        self._hub_count = 0
        self._search: LazySearch | None = None
        self._first_route: str | None = None  # fast mode's portfolio for the first plan (agent.search.route)
        self._last_inputs = np.zeros((int(horizon), dynamics.nu))

    # ------------------------------------------------------------------ hub and runtime hooks
    def add_constraints(self, cs: Iterable[HubConstraint]) -> None:
        """Enforce extra hub constraints from the next ``plan()`` on."""
        for c in cs:
            if c.kind not in ("reach", "avoid"):
                raise UnknownNameError("constraint kind", str(c.kind), ("reach", "avoid"), f"hub constraint {c.tag!r}")
            last = self._problem.horizon - (1 if c.segment else 0)
            if not 0 <= int(c.step) <= last:
                raise UsageError(f"agent {self.agent_id}", f"hub constraint {c.label!r}",
                                 f"step {c.step} is outside 0..{last}")
            if c.polytope.dim != self._problem.dynamics.ny:
                raise UsageError(f"agent {self.agent_id}", f"hub constraint {c.label!r}",
                                 f"a {c.polytope.dim}-D set for {self._problem.dynamics.ny} outputs")
            self._hub.append((c, self._hub_count))
            self._hub_count += 1
            if self._search is not None and self._enforceable(int(c.step)):
                self._search.state.pending.append(hub_requirement(self._problem, c, self._hub[-1][1]))

    def drop_constraints(self, tag_prefix: str) -> None:
        """Forget every hub constraint whose tag starts with ``tag_prefix``.

        Exact mode keeps the constraints found so far (its MILP re-chooses every
        face); fast mode starts its search afresh (keeping NF), since the faces
        it committed to may only have suited the dropped constraints.
        """
        dropped = {index for c, index in self._hub if c.tag.startswith(tag_prefix)}
        if not dropped:
            return
        self._hub = [(c, index) for c, index in self._hub if index not in dropped]
        if self._search is None:
            return
        search = self._search.state
        search.pending = [r for r in search.pending if hub_index(r.key) not in dropped]
        if self._search.strategy.restarts_on_change:
            self._search = LazySearch(self._problem, self._search.strategy)
            self._search.state.nf = search.nf
            self._search.state.pending = self._hub_requirements()
            return
        for e in [e for e in search.entries if e.req.source == HUB and hub_index(e.req.key) in dropped]:
            search.remove(e.req.key)

    @property
    def regions(self) -> Mapping[str, Polytope]:
        """The region sets the planner plans against now."""
        return self._problem.regions

    def update_regions(self, regions: Mapping[str, Polytope]) -> None:
        """New region sets (moved, added, removed); NF is forgotten (it was about the old sets).

        Exact mode keeps its constraints on the new sets (the warm start of the
        next MILP); fast mode starts afresh, since the faces it committed to
        belonged to the old geometry. The same sets again (a restarted hub
        sends the regions it found) change nothing: the search stays warm.
        """
        if same_regions(self._problem.regions, regions):
            return
        self._problem.regions = dict(regions)
        self._first_route = None
        if self._search is None:
            return
        if self._search.strategy.restarts_on_change:
            self._search = None
            return
        search = self._search.state
        for e in search.entries:
            if isinstance(e.req.key, Leaf):
                e.req = spec_requirement(self._problem, e.req.key)
        search.nf.clear()
        search.conflicts.clear()
        search.rebuild()

    def recede(self, step: int, executed_states: np.ndarray) -> None:
        """Freeze ``x_0..x_step`` as executed and re-plan the rest from ``x_step`` (Algorithm 10).

        Constraints at executed steps are dropped (they are decided); the others
        stay as the warm start of the next ``plan()``.
        """
        executed = np.asarray(executed_states, float)
        p = self._problem
        if not (isinstance(step, (int, np.integer)) and 0 <= step <= p.horizon):
            raise UsageError(f"agent {self.agent_id}", "recede", f"step {step!r} is outside 0..{p.horizon}")
        if executed.shape != (step + 1, p.dynamics.nx) or not np.all(np.isfinite(executed)):
            raise UsageError(f"agent {self.agent_id}", "recede",
                                f"executed states must be finite with shape ({step + 1}, {p.dynamics.nx}), "
                                f"got {executed.shape}")
        p.frozen = (int(step), executed, self._last_inputs[:step].copy())
        if self._search is None:
            return
        search = self._search.state
        search.entries = [e for e in search.entries if e.req.step > step]
        search.pending = [r for r in search.pending if r.step > step]
        search.nf.clear()
        search.conflicts.clear()
        search.rebuild()

    @property
    def constrained_steps(self) -> list[int]:
        """T: the start (or current) step and every step with an enforced constraint."""
        if self._search is None:
            anchor = 0 if self._problem.frozen is None else self._problem.frozen[0]
            return sorted({anchor} | {int(c.step) for c, _ in self._hub if self._enforceable(int(c.step))})
        return self._search.state.constrained_steps

    def _enforceable(self, step: int) -> bool:
        frozen = self._problem.frozen
        return frozen is None or step > frozen[0]

    def _hub_requirements(self) -> list:
        return [hub_requirement(self._problem, c, i) for c, i in self._hub if self._enforceable(int(c.step))]

    # ------------------------------------------------------------------ planning
    def plan(self, deadline_s: float | None = None) -> PlanResult:
        """Plan (or continue planning) within ``deadline_s`` seconds from now (and the options' limit)."""
        t0 = time.monotonic()
        budgets = [b for b in (deadline_s, self.options.time_limit_s) if b is not None]
        deadline = t0 + min(budgets) if budgets else None
        if self.options.encoding == "full":  # the baseline: no portfolio, so no count of its binaries
            return self._plan_full(t0, deadline)
        way = self._route()
        if way == "choices":  # under a re-planning budget a plan to fall back on first (agent.search.route)
            way = "full" if deadline_s is None else "warm"
        if self._search is None and way == "full":
            return self._plan_full(t0, deadline)
        if self._search is None:
            strategy = make_strategy(self.options.mode, self.options.improve, warm_full=way == "warm")
            self._search = LazySearch(self._problem, strategy)
            self._search.state.pending = self._hub_requirements()
        search = self._search
        state = search.state
        state.counters = Counters()
        outcome = search.run(deadline)
        return self._result(outcome, state.program, state.counters, state.binaries,
                            [e.req.label for e in state.entries], t0, search.best)

    def _route(self) -> str:
        """Fast mode's portfolio for a problem without hub constraints (agent.search.route), else "search"."""
        if self.options.mode != "fast" or self._hub:
            return "search"
        if self._first_route is None:
            self._first_route = route(self._problem)
        return self._first_route

    def _plan_full(self, t0: float, deadline: float | None) -> PlanResult:
        """The full encoding: ``--encoding full`` as it is (the baseline), or fast mode's route to it
        (agent.search.route) with the full encoding's HiGHS options, each leaf's rows once and the strong
        model (agent.tightening)."""
        hub = self._hub_requirements()
        solve = solve_routed if self.options.encoding == "lazy" else solve_full
        program, sol = solve(self._problem, hub, deadline)
        model, labels = program.model, [req.label for req in hub]
        counters = Counters(iterations=1, milp_solves=1 if sol.integer else 0,
                            lp_solves=0 if sol.integer else 1)
        if sol.status == "infeasible":
            outcome = Outcome("infeasible", None,
                              "infeasible: no trajectory satisfies the specification "
                              "(the full MILP encoding is infeasible)")
        elif sol.status == "timeout":
            outcome = Outcome("timeout", sol.x, "the time budget ran out before the full MILP was solved")
        else:
            outcome = Outcome("feasible", sol.x, optimal=True)
        outcome.method = "full"
        return self._result(outcome, program, counters, model.num_integer, labels, t0, None)

    def _result(self, outcome: Outcome, program: TrajectoryProgram, counters: Counters, binaries: int,
                labels: list[str], t0: float, best: Outcome | None) -> PlanResult:
        p = self._problem
        x = outcome.x if outcome.x is not None else (best.x if best is not None else None)
        if x is None:
            states = _coast(p.dynamics, program.start, p.horizon, p.frozen)
            inputs = np.zeros((p.horizon, p.dynamics.nu))
            if p.frozen is not None:
                inputs[: p.frozen[0]] = p.frozen[2]
            cost = float(np.sum(np.abs(inputs) * p.cost_weights))
        else:
            states, inputs, cost = program.states(x), program.inputs(x), program.input_cost(x)
        outputs = states @ p.dynamics.C.T
        status, explanation = cast(PlanStatus, outcome.status), outcome.explanation  # the search's outcomes are these
        if status == "feasible":
            failure = final_check(p, states)
            if failure is not None:
                status, explanation = "infeasible", failure
        if status == "feasible":
            self._last_inputs = inputs.copy()
        rob = math.inf if p.formula is None else float(robustness(p.formula, outputs, p.regions))
        return PlanResult(
            status=status, states=states, inputs=inputs, outputs=outputs, cost=cost, robustness=rob,
            iterations=counters.iterations, binaries=int(binaries), solve_s=time.monotonic() - t0,
            explanation=explanation, constraints=labels,
            lp_solves=counters.lp_solves, milp_solves=counters.milp_solves,
            method=outcome.method, optimal=outcome.optimal and status == "feasible",
        )


def _coast(dynamics: Dynamics, start: np.ndarray, horizon: int, frozen) -> np.ndarray:
    """The trajectory with zero input from the start (or the current state after the executed past)."""
    first = 0 if frozen is None else frozen[0]
    states = np.zeros((horizon + 1, dynamics.nx))
    if frozen is not None:
        states[: first + 1] = frozen[1]
    else:
        states[0] = start
    for k in range(first, horizon):
        states[k + 1] = dynamics.A @ states[k]
    return states


def dense_motion(dynamics: Dynamics, states: np.ndarray, per_step: int = DENSE_PER_STEP) -> np.ndarray:
    """The planning model's continuous motion ``(H * per_step + 1, ny)``, sample j at time ``j dt / per_step``:
    the flat unicycle's Bezier curves, or the straight segments of any other model (DESIGN.md §7)."""
    return curve_samples(control_points(dynamics, np.asarray(states, float), is_quadratic(dynamics)), per_step)


def final_check(problem: Problem, states: np.ndarray) -> str | None:
    """The returned plan against the local spec at margin rho, by ``spec.semantics`` (None: it holds).

    Continuous: on the dense motion (:func:`dense_motion`, intervals ``DENSE_PER_STEP`` times
    finer); ``sampled``: on the samples. The executed past (receding horizon) counts at margin 0,
    as the search decided it, and so does the step that starts at the measured state (only its end
    is the plan's).
    """
    formula = problem.formula
    if formula is None:
        return None
    per_step = DENSE_PER_STEP if problem.continuous else 1
    points = dense_motion(problem.dynamics, states, per_step) if per_step > 1 else states @ problem.dynamics.C.T
    margin = np.full(len(points), problem.rho)
    if problem.frozen is not None:  # the executed past and the motion that starts at the measured state
        margin[: (problem.frozen[0] + 1) * per_step] = 0.0
    judged = scaled_formula(formula, per_step) if per_step > 1 else formula
    if robustness(judged, points, problem.regions, margin, grid=per_step) >= -ROBUSTNESS_TOL:
        return None
    crit = critical(judged, points, problem.regions, margin, grid=per_step)
    motion = "continuous motion" if per_step > 1 else "samples"
    where = ""
    if crit.leaf is not None:
        verb = "outside of" if crit.leaf.negated else "inside"
        where = f": {verb} {crit.leaf.prop} at {crit.leaf.step * problem.dynamics.dt / per_step:.2f} s"
    return (f"the plan fails the final check on its {motion}: the spec holds with margin "
            f"{crit.value + problem.rho:.3g} < rho = {problem.rho:g}{where}")


def plan_agent(scenario: Scenario, agent_id: str, options: PlannerOptions = PlannerOptions()) -> PlanResult:
    """Plan one agent of a scenario alone (its own spec, the scenario's regions and workspace)."""
    agent = next((a for a in scenario.agents if a.id == str(agent_id)), None)
    if agent is None:
        raise UnknownNameError("agent", str(agent_id), scenario.agent_ids, scenario.source)
    planner = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions,
                           scenario.horizon, scenario.rho, agent.cost_weights, options.for_scenario(scenario),
                           workspace=scenario.workspace)
    return planner.plan()
