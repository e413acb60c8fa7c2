"""Lazy MILP (fast and exact mode) against the full encoding, one robot, side by side.

Cases: the shipped ``phi1``/``phi2`` scenes at H = 20, 40, 80 (the goal
windows keep their place at the end of the horizon: ``phi1 = G !unsafe &
G[T-1.5,T] goal``, ``phi2 = G !unsafe & F[T-4.5,T-2.5] G[0,1.5] goal`` with
``T = H dt``) and ``scenarios/hard1.toml`` (three obstacles, ``F (goalA |
goalB)``, H = 40). Every time is one fresh planner, model build and all
solves included, CPU seconds of this process. Methods: ``fast`` (lazy, fast mode),
``exact`` (lazy, exact mode) and ``full`` (the full encoding), all in
continuous time (DESIGN.md §7), and ``sampled`` (lazy fast mode with
constraints at the samples only). Per HiGHS seed every method runs
``--repeats`` rounds, a round one run of each method (the same protocol for
all; the per-seed median counts); the table shows medians over seeds, the
medians of the per-seed ratios full/lazy and fast/sampled (what continuous
time costs the lazy planner; per seed the median over the rounds of the
ratio of one round's runs, so that a slow spell of the machine falls on
both), iterations, binaries and the objective values. Every plan is checked with
``spec.semantics`` (robustness >= rho), the continuous ones on their dense
motion (``spec.semantics.dense``).
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import cast

from agent import AgentPlanner, PlannerOptions, PlanResult
from agent.full import solve_full
from deploy.bench_families import FAMILIES, at_highs_defaults, run_families, run_random
from spec.kinds import Encoding, PlannerMode
from spec.mtl import compile_spec
from spec.scenario import Scenario, load_scenario
from spec.semantics import robustness
from spec.semantics.dense import DENSE_PER_STEP, dense_outputs, motion_model, scaled_formula

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
METHODS = ("fast", "improved", "sampled", "exact", "full")
DEFAULT_METHODS = ("fast", "sampled", "full")
#: the full encoding reaches the fast plan's cost at ``J <= cost (1 + REACH_TOL) + REACH_TOL``
REACH_TOL = 1e-6
#: ... trying at most this many improving solutions
REACH_MAX_SOLUTIONS = 4096


@dataclass(frozen=True)
class Case:
    name: str
    build: Callable[[], Scenario]


def _scaled(base: str, spec: Callable[[float], str], horizon: int) -> Callable[[], Scenario]:
    """The scene of ``scenarios/<base>.toml`` with ``horizon`` steps and the spec for ``T = horizon dt``."""

    def build() -> Scenario:
        scenario = load_scenario(SCENARIOS / f"{base}.toml")
        text = spec(horizon * scenario.dt)
        formula = compile_spec(text, scenario.dt, scenario.regions, source=f"{base} at H={horizon}")
        agents = tuple(dataclasses.replace(a, spec_text=text, formula=formula) for a in scenario.agents)
        return dataclasses.replace(scenario, name=f"{base} H={horizon}", horizon=horizon, agents=agents)

    return build


def phi1(T: float) -> str:
    return f"G !unsafe & G[{T - 1.5:g},{T:g}] goal"


def phi2(T: float) -> str:
    return f"G !unsafe & F[{T - 4.5:g},{T - 2.5:g}] G[0,1.5] goal"


CASES = (
    *(Case(f"phi1 H={h}", _scaled("phi1", phi1, h)) for h in (20, 40, 80)),
    *(Case(f"phi2 H={h}", _scaled("phi2", phi2, h)) for h in (20, 40, 80)),
    Case("hard1 H=40", lambda: load_scenario(SCENARIOS / "hard1.toml")),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3, metavar="N", help="HiGHS random seeds 0..N-1 (default: 3)")
    parser.add_argument("--repeats", type=int, default=3, metavar="R",
                        help="runs of every method per seed (default: 3)")
    parser.add_argument("--cases", nargs="*", default=None, metavar="NAME",
                        help="only the cases whose name starts with one of these (e.g. phi1 'phi2 H=20' hard1)")
    parser.add_argument("--methods", nargs="*", choices=METHODS, default=list(DEFAULT_METHODS),
                        help="which planners to run (default: fast sampled full)")
    parser.add_argument("--family", nargs="*", choices=FAMILIES, default=None, metavar="NAME",
                        help=f"instead of the cases: generated choice-heavy tasks ({', '.join(FAMILIES)}; "
                             "none named: all), fast against the full encoding")
    parser.add_argument("--instances", type=int, default=3, metavar="N",
                        help="--family: seeded instances per family (default: 3)")
    parser.add_argument("--random", type=int, default=None, metavar="N",
                        help="instead of the cases: N seeded random scenes, the fast plan's gap to the full optimum")
    parser.add_argument("--time-limit", type=float, default=120.0, metavar="S",
                        help="budget per planner call; a plan that runs out is reported, not feasible (default: 120 s)")


@dataclass
class Sample:
    seconds: float
    result: PlanResult


def _planner(scenario: Scenario, method: str, seed: int, limit: float, defaults: bool = False) -> AgentPlanner:
    """A fresh planner for ``method`` (``defaults``: the full encoding at HiGHS's MIP defaults)."""
    agent = scenario.agents[0]
    encoding, mode = ("full", "fast") if method == "full" else ("lazy", "exact" if method == "exact" else "fast")
    encoding, mode = cast(Encoding, encoding), cast(PlannerMode, mode)  # method is one of METHODS
    options = PlannerOptions(encoding=encoding, mode=mode, seed=seed, time_limit_s=limit, sampled=method == "sampled",
                             improve=method == "improved")
    planner = AgentPlanner(agent.id, scenario.dynamics, agent.start, agent.formula, scenario.regions,
                           scenario.horizon, scenario.rho, agent.cost_weights, options, workspace=scenario.workspace)
    if defaults:
        at_highs_defaults(planner)
    return planner


def _plan(scenario: Scenario, method: str, seed: int, limit: float, defaults: bool = False) -> Sample:
    """One fresh planner's plan and the CPU seconds of this process it took (HiGHS runs single-threaded here)."""
    t0 = time.process_time()
    result = _planner(scenario, method, seed, limit, defaults).plan()
    return Sample(time.process_time() - t0, result)


def _reach(scenario: Scenario, seed: int, limit: float, cost: float, defaults: bool) -> float | None:
    """CPU seconds the full encoding (model build included) takes until its incumbent costs at most ``cost``:
    the same solve stopped after its k-th improving solution (HiGHS is deterministic for one seed, so it
    follows the full solve's path), the least such k found by doubling then bisection; None if there is
    none within the limit."""
    def stopped_at(k: int) -> tuple[bool, float, bool]:  # (as cheap, seconds, the solve ended by itself)
        t0 = time.process_time()
        problem = _planner(scenario, "full", seed, limit, defaults)._problem
        stop = replace(problem, settings=replace(problem.settings, highs_mip_options=(
            *problem.settings.highs_mip_options, ("mip_max_improving_sols", k))))
        program, sol = solve_full(stop, [], time.monotonic() + limit)
        cheap = sol.x is not None and program.input_cost(sol.x) <= cost * (1 + REACH_TOL) + REACH_TOL
        return cheap, time.process_time() - t0, sol.status != "timeout" or sol.x is None

    low, high = 0, 1  # stopped at ``low`` it is not as cheap (0: nothing found yet)
    while True:
        cheap, seconds, ended = stopped_at(high)
        if cheap:
            break
        if ended or high >= REACH_MAX_SOLUTIONS:
            return None
        low, high = high, 2 * high
    while high - low > 1:
        middle = (low + high) // 2
        cheap, at_middle, _ = stopped_at(middle)
        low, high, seconds = (low, middle, at_middle) if cheap else (middle, high, seconds)
    return seconds


def measure(case: Case, seeds: int, repeats: int, methods: list[str], limit: float) -> dict:
    """Per method: per-seed median times and the last result; per lazy mode: per-seed ratios, each the median
    over the ``repeats`` rounds of the ratio of that round's two runs (a round runs every method once, so a slow
    or fast spell of the machine falls on both sides of a ratio). The full encoding runs at the tuned options
    and at HiGHS's defaults (``repeats`` each), the set with the better median counts; with ``fast``, also the
    time it takes (at that option set) to reach the fast plan's cost."""
    scenario = case.build()
    per_seed: dict[str, list[float]] = {m: [] for m in methods}
    last: dict[str, PlanResult] = {}
    options: list[str] = []  # per seed: the full encoding's better option set
    reach: list[float | None] = []
    per_round: dict[str, list[float]] = {}  # per ratio: per seed, the median of its rounds' ratios
    ok = True
    _plan(scenario, "fast", 0, limit)  # warm-up: first-call costs in numpy and HiGHS are not planning
    for seed in range(seeds):
        order = methods[seed % len(methods):] + methods[: seed % len(methods)]
        runners = [(m, defaults) for m in order for defaults in ((False, True) if m == "full" else (False,))]
        samples: dict[tuple[str, bool], list[Sample]] = {r: [] for r in runners}
        for _ in range(repeats):  # one run of each in turn: slow and fast spells of the machine fall on all alike
            for method, defaults in runners:
                samples[method, defaults].append(_plan(scenario, method, seed, limit, defaults))
        chosen: dict[str, list[Sample]] = {}
        for method in order:
            timed = [(statistics.median(s.seconds for s in samples[m, d]), d, samples[m, d])
                     for m, d in runners if m == method]
            seconds, defaults, runs = min(timed, key=lambda t: t[0])
            per_seed[method].append(seconds)
            chosen[method] = runs
            if method == "full":
                options.append("defaults" if defaults else "tuned")
            last[method] = result = runs[-1].result
            ok &= result.status == "feasible" and _meets(scenario, result, method != "sampled")
        pairs = [("full", m) for m in methods if m != "full" and "full" in methods]
        if "fast" in methods and "sampled" in methods:
            pairs.append(("fast", "sampled"))
        for over, under in pairs:  # per seed, the median over the rounds of the ratio of one round's runs
            per_round.setdefault(f"{over}/{under}", []).append(
                statistics.median(a.seconds / b.seconds for a, b in zip(chosen[over], chosen[under])))
        if "fast" in methods and "full" in methods and last["fast"].status == "feasible":  # once per seed
            reach.append(_reach(scenario, seed, limit, last["fast"].cost, options[-1] == "defaults"))
    return {"case": case.name, "times": per_seed, "ratios": per_round, "results": last, "ok": ok, "options": options,
            "reach": reach}


def _meets(scenario: Scenario, result: PlanResult, continuous: bool) -> bool:
    """robustness >= rho on the samples, and (continuous) on the dense motion of the planning model."""
    agent = scenario.agents[0]
    assert agent.formula is not None, "a benchmark case has a spec"
    if robustness(agent.formula, result.outputs, scenario.regions) < scenario.rho - 1e-6:
        return False
    if not continuous:
        return True
    dense = dense_outputs(result.states, scenario.dt, DENSE_PER_STEP, motion_model(scenario.dynamics))
    formula = scaled_formula(agent.formula, DENSE_PER_STEP)
    return robustness(formula, dense, scenario.regions, grid=DENSE_PER_STEP) >= scenario.rho - 1e-5


def _ms(seconds: list[float]) -> str:
    return f"{1000 * statistics.median(seconds):9.1f}" if seconds else f"{'-':>9}"


def header(methods: list[str]) -> str:
    names = [f"full/{m}" for m in methods if m != "full" and "full" in methods]
    if "fast" in methods and "sampled" in methods:
        names.append("fast/sampled")
    ratios = "".join(f"{n:>13}" for n in names)
    if "full" in methods:
        ratios += f"  {'full opts':>14}" + (f"  {'full to fast ms':>15}" if "fast" in methods else "")
    head = (f"{'case':<11}" + "".join(f"{m + ' ms':>11}" for m in methods) + ratios
            + f"  {'iterations':>10}  {'binaries':>14}  {'objective':>22}  {'gap %':>12}  ok")
    return head + "\n" + "-" * len(head)


def line(row: dict, methods: list[str]) -> str:
    res = row["results"]
    text = f"{row['case']:<11}" + "".join(f"  {_ms(row['times'][m])}" for m in methods)
    text += "".join(f"{statistics.median(row['ratios'][m]):13.2f}" for m in row["ratios"])
    if "full" in methods:
        text += f"  {','.join(o[0] for o in row['options']):>14}"
        if "fast" in methods:
            reach = row["reach"]
            text += f"  {_ms(reach) if reach and None not in reach else 'none':>15}"
    text += "  " + f"{'/'.join(str(res[m].iterations) for m in methods):>10}"
    text += "  " + f"{'/'.join(str(res[m].binaries) for m in methods):>14}"
    text += "  " + f"{'/'.join(f'{res[m].cost:.3f}' for m in methods):>22}"
    gaps = [100 * (res[m].cost / res["full"].cost - 1) for m in methods if m != "full"] if "full" in res else []
    text += "  " + f"{'/'.join(f'{g:+.1f}' for g in gaps) or '-':>12}"
    return text + "  " + ("yes" if row["ok"] else "NO")


def run(args: argparse.Namespace) -> int:
    if args.random is not None:
        return run_random(args.random, args.time_limit)
    if args.family is not None:
        return run_families(list(args.family) or list(FAMILIES), args.instances, args.seeds, args.repeats,
                            args.time_limit)
    cases = [c for c in CASES if args.cases is None or any(c.name.startswith(p) for p in args.cases)]
    methods = list(args.methods)
    print(header(methods), flush=True)
    ok = True
    for case in cases:
        row = measure(case, args.seeds, args.repeats, methods, args.time_limit)
        print(line(row, methods), flush=True)
        ok &= row["ok"]
    print(f"(columns per method: {'/'.join(methods)}; fast/exact/full: continuous time, sampled: lazy fast at the "
          "samples only; times are CPU ms of this process, medians over seeds of the per-seed median of one fresh "
          "planner each, model build and all solves, the runs of all methods in turn; ratios are medians of "
          "per-seed ratios, each the median of the ratios of one round's runs; gap = cost / full optimum - 1; full: "
          "the better per seed of the tuned options (t, RINS/RENS off, chosen on these cases) and HiGHS's "
          "defaults (d); full to fast: the full encoding's time until its incumbent is as cheap as the fast plan, "
          "one run per seed)")
    return 0 if ok else 1
