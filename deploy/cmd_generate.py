"""``mtlplan generate --agents N [-o FILE] [--seed S]``: write a synthetic N-agent scenario."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from deploy.generate import generate_scenario
from deploy.shell import agent_count
from spec.scenario import parse_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "generate", help="write a synthetic N-agent scenario for scaling runs",
        description="Write an N-agent scenario: agents on the left edge, one waypoint per group of 3 "
                    "(Type I group spec), obstacles in the middle and a goal strip on the right, "
                    "all scaling with N.",
    )
    parser.add_argument("--agents", "-n", type=agent_count, required=True, metavar="N", help="number of agents")
    parser.add_argument("--output", "-o", metavar="FILE", help="where to write the TOML (default: stdout)")
    parser.add_argument("--seed", type=int, default=0, help="jitter of waypoints and obstacles (default 0)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    text = generate_scenario(args.agents, args.seed)
    target = args.output or "-"
    parse_scenario(text, f"<generated for {target}>")  # never write a file `check` would reject
    if target == "-":
        sys.stdout.write(text)
    else:
        Path(target).write_text(text, encoding="utf-8")
        agents = f"{args.agents} agent" + ("" if args.agents == 1 else "s")
        print(f"wrote {target}: {agents} (seed {args.seed})", file=sys.stderr)
    return 0
