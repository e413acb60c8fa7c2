"""``mtlplan router``: a zenoh router for star deployments (robots and tools connect to it)."""
from __future__ import annotations

import argparse
import threading

from deploy.shell import exit_on_sigterm
from spec.transport import ZenohTransport, add_connection_arguments, build_config

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "router", help="run a zenoh router that the other processes connect to",
        description=f"Run a zenoh session in router mode (listening on {DEFAULT_LISTEN} unless --listen "
                    "or --config say otherwise) until interrupted.",
    )
    add_connection_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    listen = args.listen or ([] if args.config else [DEFAULT_LISTEN])
    config = build_config(connect=args.connect, listen=listen, mode="router", config_file=args.config,
                          multicast_scouting=False if args.no_multicast_scouting else None)
    exit_on_sigterm()
    with ZenohTransport(config):
        print(f"mtlplan router listening on {', '.join(listen) or 'the config file endpoints'}; Ctrl-C stops it",
              flush=True)
        threading.Event().wait()
    return 0
