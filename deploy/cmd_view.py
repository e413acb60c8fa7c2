"""``mtlplan view [RECORD.json | --run-dir DIR] [--port P]``: the browser view of a run, live or replayed.

Without RECORD.json or ``--run-dir`` it attaches to the run started last from this folder (``runs/``).
"""
from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from deploy.rundir import newest_run_dir
from deploy.shell import _run_name, exit_on_sigterm
from spec.errors import MtlplanError
from spec.scenario import Scenario, load_scenario


def port_number(text: str) -> int:
    """argparse type for a TCP port on 127.0.0.1: 0 (any free port) to 65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{value} is not a port number (0-65535; 0 picks a free one)")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "view", help="watch and steer a run in the browser, or replay a finished run's record",
        description="Serve a page on 127.0.0.1 and print its URL (with a token; without it: 403).  "
                    "`mtlplan view --run-dir runs/NAME` attaches to a running run: the arena, robots, plans, "
                    "assignment and events, live; drag, draw or delete regions to change the world.  "
                    "`mtlplan view runs/NAME/record.json` replays a finished run with a time slider.",
    )
    parser.add_argument("record", nargs="?", type=Path, help="a finished run's record.json to replay")
    parser.add_argument("--run-dir", type=Path, default=None, metavar="DIR",
                        help="the folder of a running run (default: the newest under runs/)")
    parser.add_argument("--run", type=_run_name, default=None, metavar="NAME",
                        help="attach by run name instead (with --connect ENDPOINT)")
    parser.add_argument("-e", "--connect", default=None, metavar="ENDPOINT", help="the run's router, with --run")
    parser.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                        help="the run's scenario (default: DIR/scenario.toml)")
    parser.add_argument("--port", type=port_number, default=0, help="port on 127.0.0.1 (default: any free port)")
    parser.set_defaults(func=run)


def _scenario(args: argparse.Namespace) -> Scenario:
    if args.run_dir is not None and not args.run_dir.is_dir():
        raise MtlplanError(f"view: run folder {args.run_dir} does not exist")
    if args.scenario is not None:
        return load_scenario(args.scenario)
    if args.run_dir is not None and (args.run_dir / "scenario.toml").is_file():
        return load_scenario(args.run_dir / "scenario.toml")
    raise MtlplanError("view: give the run's scenario with --scenario FILE"
                       + (f" ({args.run_dir} has no scenario.toml)" if args.run_dir else ""))


def run(args: argparse.Namespace) -> int:
    live = args.run_dir is not None or args.run is not None
    if args.record is not None and live:
        raise MtlplanError("view: give either RECORD.json (replay) or --run-dir DIR / --run NAME (live), not both")
    if (args.run is None) != (args.connect is None):
        raise MtlplanError("view: --run NAME and --connect ENDPOINT go together")

    if args.record is not None and not args.record.is_file():
        raise MtlplanError(f"view: {args.record} does not exist")
    if args.record is None and not live:
        args.run_dir = newest_run_dir()  # the run started last from this folder
        print(f"view: attaching to the newest run, {args.run_dir}", flush=True)
    scenario = None if args.record is not None else _scenario(args)

    from deploy.view.runner import serve_live, serve_replay  # aiohttp only when a view is served

    def say(url: str) -> None:
        print(f"view: open {url}  (Ctrl-C to stop)", flush=True)

    exit_on_sigterm()  # SIGTERM unwinds like Ctrl-C: pages, server and zenoh session are closed
    try:
        if args.record is not None:
            asyncio.run(serve_replay(args.record, args.port, say))
        else:
            assert scenario is not None
            target = args.run if args.run is not None else args.run_dir
            asyncio.run(serve_live(target, scenario, args.port, args.connect, say))
    except KeyboardInterrupt:
        return 0
    return 0
