"""``mtlplan hub [SCENARIO]``: the hub process (group coordination, assignment, collisions)."""
from __future__ import annotations

import argparse

from deploy.shell import add_process_arguments, scenario_of, serve
from hub.process import HubProcess
from spec.transport import Transport


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "hub", help="run the hub process (group spec, assignment, collision avoidance)",
        description="Coordinate the agents of a scenario once per executed step: send each agent the "
                    "constraints the group spec needs of it (at the step where it is closest to failing), "
                    "choose which agent serves which region when the group spec leaves that open, and tell "
                    "the one of two agents closer than the safety radius to keep clear of the other.",
    )
    add_process_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = scenario_of(args)

    def body(transport: Transport) -> None:
        hub = HubProcess(transport, args.run, scenario, args.clock)
        hub.run()
        print(f"hub: {hub.core.total_rounds} rounds, {hub.malformed} malformed messages dropped", flush=True)

    return serve(args, body)
