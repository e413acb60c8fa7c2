"""``mtlplan agent --id ID [SCENARIO]``: one agent's process (its own lazy MILP and tracking)."""
from __future__ import annotations

import argparse

from agent.core import AgentCore
from agent.planner import PlannerOptions
from agent.process import AgentProcess
from deploy.shell import add_process_arguments, scenario_of, serve
from spec.errors import UnknownNameError
from spec.transport import Transport


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "agent", help="run one agent's process (planning and tracking)",
        description="Plan for one agent of a scenario (its own spec plus the hub's constraints), re-plan "
                    "every step from the executed past, and send wheel commands to the environment.",
    )
    parser.add_argument("--id", required=True, dest="agent_id", help="the agent's id in the scenario")
    add_process_arguments(parser)
    parser.add_argument("--solver", default="highs", help="MILP solver: highs (default) or a PuLP solver name")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = scenario_of(args)
    if args.agent_id not in scenario.agent_ids:
        raise UnknownNameError("agent", args.agent_id, scenario.agent_ids, f"scenario {scenario.source}")
    core = AgentCore.from_scenario(args.run, scenario, args.agent_id, PlannerOptions(solver=args.solver))

    def body(transport: Transport) -> None:
        process = AgentProcess(transport, args.run, scenario, args.agent_id, core, args.clock)
        process.run()

    return serve(args, body)
