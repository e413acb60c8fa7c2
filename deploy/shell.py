"""What every long-running mtlplan process command shares: its flags and its life cycle.

``mtlplan agent|hub|env`` take a scenario, ``--run NAME`` (the key prefix every
process of one run shares), the clock (``--lockstep`` / ``--realtime``) and
zenoh's connection flags.  :func:`serve` opens the session, runs the process
body, and closes the session on every way out (normal end, error, SIGINT,
SIGTERM -> exit codes 0, 2, 130, 143).
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Callable
from types import FrameType

from deploy.lifeline import watch_parent
from spec.keys import check_name
from spec.scenario import Scenario, default_scenario_path, load_scenario
from spec.transport import Transport, ZenohTransport, add_connection_arguments, config_from_args

DEFAULT_RUN = "mtlplan"


def _run_name(text: str) -> str:
    try:
        return check_name("run name", text)
    except Exception as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def agent_count(text: str) -> int:
    """argparse type for ``--agents N``: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"needs at least 1 agent, got {value}")
    return value


def add_process_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help=f"scenario TOML file (default: {default_scenario_path()})")
    parser.add_argument("--run", type=_run_name, default=DEFAULT_RUN,
                        help=f"run name shared by every process of the run (default {DEFAULT_RUN!r})")
    add_clock_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="log every dropped message and step")
    add_connection_arguments(parser)


def add_clock_arguments(parser: argparse.ArgumentParser) -> None:
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep",
                       help="advance when every live agent has sent its control (default)")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="realtime",
                       help="advance every dt of wall time; late re-plans keep the previous plan")
    parser.set_defaults(clock="lockstep")


def scenario_of(args: argparse.Namespace) -> Scenario:
    return load_scenario(args.scenario or default_scenario_path())


def _terminate(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C (closing sessions, stopping children) and exits 143."""
    signal.signal(signal.SIGTERM, _terminate)


def serve(args: argparse.Namespace, body: Callable[[Transport], None]) -> int:
    """Run ``body`` on a zenoh session built from the connection flags; the session is always closed."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format=f"%(asctime)s {args.command} %(levelname)s %(message)s")
    exit_on_sigterm()
    watch_parent()
    with ZenohTransport(config_from_args(args)) as transport:
        body(transport)
    return 0
