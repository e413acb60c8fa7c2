"""``mtlplan env [SCENARIO]``: the environment process (pymunk world, regions, clock)."""
from __future__ import annotations

import argparse
from pathlib import Path

from deploy.shell import add_process_arguments, finite_at_least_zero, scenario_of, serve
from env.process import EnvProcess
from spec.transport import Transport


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "env", help="run the environment process (simulated robots and regions)",
        description="Simulate the robots of a scenario in pymunk, publish their states and the regions "
                    "(scripted events and injected changes), and keep the clock.",
    )
    add_process_arguments(parser)
    parser.add_argument("--slip", type=finite_at_least_zero, default=0.0,
                        help="wheel slip: each wheel speed is scaled by 1 + SLIP * N(0,1) (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the wheel slip (default 0)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = scenario_of(args)
    text = Path(scenario.source).read_text(encoding="utf-8")  # answered on env/scenario (`mtlplan record`)

    def body(transport: Transport) -> None:
        counters = EnvProcess(transport, args.run, scenario, args.clock, args.slip, args.seed,
                              scenario_text=text).run()
        print(f"env: {scenario.horizon} steps, {counters.controls_missed} missing controls, "
              f"{counters.malformed} malformed messages dropped, {counters.injects_applied} injects applied",
              flush=True)

    return serve(args, body)
