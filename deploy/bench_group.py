"""``mtlplan bench group``: decentralised group planning against the centralised baseline.

Table 1, the five reference tasks (3-robot Type II reachability, reach-avoid,
sequencing; 6- and 12-agent Type I): median wall time of the in-process
group plan over ``--repeats`` runs (hub + every agent's lazy MILP, wire codec
included), hub rounds, whether the result satisfies every spec and the safety
radius (spec semantics), and the centralised lazy baseline -- the team as one
agent in one MILP, same solver, one run, ``--central-limit`` seconds -- with
the ratio centralised / decentralised (a lower bound when the baseline timed out).

Table 2, generated scenarios (``mtlplan generate``) of 3, 6, 12, 24, 48
agents: the same decentralised numbers, and the centralised baseline up to
``--central-max`` agents.
"""
from __future__ import annotations

import argparse
import statistics
from collections.abc import Sequence
from pathlib import Path

from agent.planner import PlannerOptions
from deploy.generate import generate_scenario
from deploy.group import GroupOptions, plan_centralised, plan_group
from spec.errors import MtlplanError
from spec.scenario import Scenario, load_scenario, parse_scenario

REFERENCE = ("reach3", "reachavoid3", "sequence3", "team6", "team12")
SCALING = (3, 6, 12, 24, 48)
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=5, help="decentralised runs per case (median; default 5)")
    parser.add_argument("--threads", type=int, default=1,
                        help="agents re-solving at once in the in-process run (default 1)")
    parser.add_argument("--central-limit", type=float, default=60.0, metavar="S",
                        help="time limit of each centralised run in seconds (default 60)")
    parser.add_argument("--central-max", type=int, default=12, metavar="N",
                        help="largest generated team the centralised baseline is run on (default 12)")
    parser.add_argument("--full", action="store_true",
                        help="also run the centralised full MILP encoding (slow)")
    parser.add_argument("--agents", type=lambda s: tuple(int(v) for v in s.split(",")), default=SCALING,
                        metavar="N,N,..", help="team sizes of the scaling table (default 3,6,12,24,48)")
    parser.add_argument("--solver", default=PlannerOptions().solver, help="MILP solver (default highs)")


def _decentralised(scenario: Scenario, repeats: int, options: GroupOptions) -> tuple[float, int, bool, str]:
    times = []
    for _ in range(repeats):
        result = plan_group(scenario, options)
        times.append(result.wall_s)
    verdict = "yes" if result.satisfied else f"no ({result.status})"
    return statistics.median(times), result.rounds, result.satisfied, verdict


def _central(scenario: Scenario, options: PlannerOptions) -> tuple[float, str]:
    result = plan_centralised(scenario, options)
    verdict = "yes" if result.satisfied else result.status
    return result.wall_s, verdict


def _ratio(central: float, status: str, mine: float) -> str:
    bound = ">=" if status == "timeout" else ""
    return f"{bound}{central / mine:.1f}x"


def _row(cells: Sequence[str], widths: Sequence[int]) -> str:
    return "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))


def _table(title: str, header: Sequence[str], rows: list[list[str]]) -> None:
    widths = [max(len(r[i]) for r in [list(header), *rows]) for i in range(len(header))]
    print(title)
    print(_row(header, widths))
    print(_row(["-" * w for w in widths], widths))
    for row in rows:
        print(_row(row, widths), flush=True)
    print()


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1 or args.threads < 1 or not args.central_limit > 0:
        raise MtlplanError("bench group: --repeats and --threads must be >= 1, --central-limit positive")
    planner = PlannerOptions(solver=args.solver)
    group_options = GroupOptions(planner=planner, threads=args.threads)
    central = PlannerOptions(solver=args.solver, time_limit_s=args.central_limit)
    full = PlannerOptions(solver=args.solver, encoding="full", time_limit_s=args.central_limit)

    header = ["task", "agents", "decentral s", "rounds", "satisfied", "central lazy s", "satisfied", "ratio"]
    if args.full:
        header += ["central full s", "satisfied"]
    rows = []
    for name in REFERENCE:
        scenario = load_scenario(SCENARIO_DIR / f"{name}.toml")
        mine, rounds, _, verdict = _decentralised(scenario, args.repeats, group_options)
        lazy_s, lazy_verdict = _central(scenario, central)
        row = [name, str(len(scenario.agents)), f"{mine:.3f}", str(rounds), verdict, f"{lazy_s:.2f}", lazy_verdict,
               _ratio(lazy_s, lazy_verdict, mine)]
        if args.full:
            full_s, full_verdict = _central(scenario, full)
            row += [f"{full_s:.2f}", full_verdict]
        rows.append(row)
    _table(f"Reference group tasks (median of {args.repeats} decentralised runs; centralised: one run, "
           f"limit {args.central_limit:g} s)", header, rows)

    rows = []
    for n in args.agents:
        scenario = parse_scenario(generate_scenario(n, 0), f"<generated {n} agents>")
        mine, rounds, _, verdict = _decentralised(scenario, args.repeats, group_options)
        if n <= args.central_max:
            lazy_s, lazy_verdict = _central(scenario, central)
            extra = [f"{lazy_s:.2f}", lazy_verdict, _ratio(lazy_s, lazy_verdict, mine)]
        else:
            extra = ["-", "-", "-"]
        rows.append([str(n), f"{mine:.3f}", str(rounds), verdict, *extra])
    _table("Scaling (generated scenarios, seed 0)",
           ["agents", "decentral s", "rounds", "satisfied", "central lazy s", "satisfied", "ratio"], rows)
    return 0
