"""``mtlplan plan SCENARIO``: plan each agent (or the team, for a group spec) in this process."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any

from agent import PlannerOptions, PlanResult, plan_agent
from agent.backend import HIGHS
from agent.planner import dense_motion
from deploy.guarantee import check_margin
from deploy.record import json_number, plan_record
from spec.errors import UnknownNameError
from spec.kinds import ENCODINGS, MODES
from spec.scenario import Scenario, load_scenario
from spec.semantics.dense import DENSE_PER_STEP


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plan", help="plan a scenario's agents (lazy MILP or full encoding) and print the result",
        description="Plan every agent of a scenario alone with its own spec (or the whole team when the "
                    "scenario has a group spec) and print a summary, or the run record with --json.",
    )
    parser.add_argument("scenario", help="scenario TOML file")
    parser.add_argument("--agent", metavar="ID", help="plan only this agent, with its own spec alone")
    parser.add_argument("--encoding", choices=ENCODINGS, default="lazy",
                        help="lazy: a MILP that gets constraints only where a plan breaks the spec; "
                             "full: the whole spec encoded in one MILP (default: lazy)")
    parser.add_argument("--mode", choices=MODES, default="fast",
                        help="lazy mode: fast (LP-first search; small problems and conflicts go to the full "
                             "encoding; see --improve) or exact (the "
                             "dissertation's Algorithms 5-8 as written: complete, optimal for &/G-only specs)")
    parser.add_argument("--solver", default=HIGHS, metavar="NAME",
                        help="'highs' (built in) or any PuLP solver name, e.g. PULP_CBC_CMD (default: highs)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="S", help="planning budget per agent (s)")
    parser.add_argument("--seed", type=int, default=0, help="solver random seed (default: 0)")
    parser.add_argument("--guard", type=float, default=None, metavar="D",
                        help="non-holonomic guard: never |vx| <= D and |vy| <= D (for unicycle execution)")
    parser.add_argument("--sampled", action="store_true",
                        help="constraints at the samples only (discrete-time semantics), not over the motion "
                             "between them (also: sampled = true in the scenario)")
    parser.add_argument("--improve", action="store_true",
                        help="fast mode: after the search, prove the plan optimal or find the optimum with an "
                             "improvement MILP (the relaxed full encoding; up to 20x the search's time)")
    parser.add_argument("--json", action="store_true", help="print the run record (JSON) instead of a summary")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.sampled:  # the flag means the same as the key: the record says so
        scenario = dataclasses.replace(scenario, sampled=True)
    check_margin(scenario)
    options = PlannerOptions(encoding=args.encoding, mode=args.mode, solver=args.solver,
                             time_limit_s=args.time_limit, seed=args.seed, nonholonomic_guard=args.guard,
                             sampled=args.sampled, improve=args.improve).for_scenario(scenario)
    options.check()
    if scenario.group_formula is not None and args.agent is None:
        return _plan_group(args, scenario, options)
    ids = scenario.agent_ids if args.agent is None else (args.agent,)
    if args.agent is not None and args.agent not in scenario.agent_ids:
        raise UnknownNameError("agent", args.agent, scenario.agent_ids, scenario.source)
    results = {agent: plan_agent(scenario, agent, options) for agent in ids}
    if args.json:
        record = plan_record(scenario, results)
        add_dense(record, scenario, results)
        for agent, r in results.items():  # which planner produced the plan, and whether its cost is proven optimal
            record["agents"][agent].update(method=r.method, optimal=r.optimal)
        print(json.dumps(record))
    else:
        print(summary(scenario, results, options))
    return 0 if all(r.status == "feasible" for r in results.values()) else 1


def _plan_group(args: argparse.Namespace, scenario: Scenario, options: PlannerOptions) -> int:
    """The hook for group specs: the team is planned by the hub's in-process runner (deploy.group)."""
    from deploy.group import GroupOptions, plan_group

    result = plan_group(scenario, GroupOptions(planner=options))
    if args.json:
        record = plan_record(scenario, result.reports)
        add_dense(record, scenario, result.reports)
        record["group"] = {"spec": scenario.group_spec, "robustness": json_number(result.group_robustness),
                           "assignment": dict(result.assignment), "rounds": result.rounds,
                           "assignments_tried": result.assignments_tried}
        print(json.dumps(record))
    else:
        print(f"scenario {scenario.name}: group {result.status}, group robustness "
              f"{_fmt(result.group_robustness)} m, closest pair {_fmt(result.min_separation)} m apart "
              f"(safety radius {scenario.safety_radius:g} m), {result.rounds} hub rounds, {result.wall_s:.3f} s")
        if result.explanation and result.status != "satisfied":
            print(f"  {result.explanation}")
        roles: dict[str, list[str]] = {}
        for region, agent in result.assignment.items():
            roles.setdefault(agent, []).append(region)
        for agent in scenario.agent_ids:
            report = result.reports.get(agent)
            if report is None:
                print(f"agent {agent}: no plan")
                continue
            serves = f"  serves {', '.join(sorted(roles[agent]))}" if agent in roles else ""
            print(f"agent {agent}: {report.status}  own spec robustness "
                  f"{_fmt(result.local_robustness.get(agent, report.robustness))} m  cost {_fmt(report.cost)}{serves}")
    return 0 if result.satisfied else 1


def add_dense(record: dict, scenario: Scenario, plans: Mapping[str, Any]) -> None:
    """Per agent ``"dense": {"per_step": n, "outputs": [[x, y], ...]}``: the planning model's continuous
    motion, sample j at time ``j dt / n`` (``H n + 1`` samples; the Bezier curves or segments of DESIGN.md §7)."""
    for agent, plan in plans.items():
        entry = record["agents"].get(agent)
        if entry is not None:
            dense = dense_motion(scenario.dynamics, plan.states, DENSE_PER_STEP)
            entry["dense"] = {"per_step": DENSE_PER_STEP, "outputs": dense.tolist()}


def _fmt(value: float) -> str:
    return f"{value:.3f}" if math.isfinite(value) else ("inf" if value > 0 else "-inf")


def summary(scenario: Scenario, results: dict[str, PlanResult], options: PlannerOptions) -> str:
    """A few lines per agent: status, cost, robustness, effort; the explanation when infeasible."""
    how = (f"{options.encoding}" + (f"/{options.mode}" if options.encoding == "lazy" else "") + f", {options.solver}"
           + (", sampled" if options.sampled else ", continuous"))
    lines = [f"scenario {scenario.name}: H = {scenario.horizon} steps of {scenario.dt:g} s, "
             f"rho = {scenario.rho:g} ({how})"]
    specs = {a.id: a.spec_text for a in scenario.agents}
    for agent, r in results.items():
        lines.append(f"agent {agent}: {r.status}  cost {_fmt(r.cost)}  robustness {_fmt(r.robustness)} m  "
                     f"iterations {r.iterations}  binaries {r.binaries}  LPs {r.lp_solves}  MILPs {r.milp_solves}  "
                     f"{1000 * r.solve_s:.1f} ms  by {r.method}" + (" (proven optimal)" if r.optimal else ""))
        lines.append(f"  spec: {specs.get(agent) or '(none)'}")
        if r.status == "feasible":
            end = r.outputs[-1]
            lines.append(f"  {len(r.constraints)} constraints enforced; ends at ({end[0]:.2f}, {end[1]:.2f})")
        if r.explanation:
            lines.extend("  " + line for line in r.explanation.splitlines())
    return "\n".join(lines)
