"""What every long-running mtlplan process command shares: its flags and its life cycle.

``mtlplan agent|hub|env`` take a scenario, ``--run NAME`` (the key prefix every
process of one run shares), the clock (``--lockstep`` / ``--realtime``) and
zenoh's connection flags, or ``--run-dir DIR``: join the run of that folder
with the run name and process credential of its ``process.json`` (the tools'
``--run-dir`` reads ``connection.json``: :mod:`deploy.rundir`).
:func:`serve` opens the session, runs the process body, and closes the session
on every way out (normal end, error, SIGINT, SIGTERM -> exit codes 0, 2, 130, 143).
"""
from __future__ import annotations

import argparse
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path

import zenoh

from deploy.lifeline import exit_on_sigterm, watch_parent
from deploy.rundir import CONNECTION_FILE, PROCESS_FILE, RunInfo, read_run_info
from spec.errors import MtlplanError
from spec.health import summarise_drops
from spec.keys import name_problem
from spec.scenario import Scenario, default_scenario_path, load_scenario
from spec.transport import Transport, ZenohTransport, add_connection_arguments, config_from_args

DEFAULT_RUN = "mtlplan"


def _run_name(text: str) -> str:
    problem = name_problem("run name", text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def agent_count(text: str) -> int:
    """argparse type for ``--agents N``: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"needs at least 1 agent, got {value}")
    return value


class _RunDir(argparse.Action):
    """``--run-dir DIR``: read ``DIR/connection.json`` while parsing (a bad folder is a usage error) and take
    its run name (a later ``--run`` must agree, see :func:`session_config`)."""

    credential = CONNECTION_FILE  # a tool's; the run's own processes read PROCESS_FILE

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, value: object,
                 option_string: str | None = None) -> None:
        try:
            info = read_run_info(Path(str(value)), self.credential)
        except MtlplanError as err:
            parser.error(f"argument {option_string}: {err}")
        namespace.run_info = info
        if namespace.run in (None, DEFAULT_RUN):
            namespace.run = info.run


class _ProcessRunDir(_RunDir):
    """``--run-dir DIR`` of env, hub and agents: ``DIR/process.json``, the run's process credential."""

    credential = PROCESS_FILE


def add_run_dir_argument(parser: argparse.ArgumentParser, help_text: str, process: bool = False) -> None:
    """``--run-dir DIR``: a tool joins with ``connection.json``, a run's process (``process``) with ``process.json``."""
    parser.add_argument("--run-dir", action=_ProcessRunDir if process else _RunDir, dest="run_dir", metavar="DIR",
                        default=None, help=help_text)
    parser.set_defaults(run_info=None)


def positive_seconds(text: str) -> float:
    """argparse type for a duration: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def finite_at_least_zero(text: str) -> float:
    """argparse type for a finite number >= 0 (``nan``, ``inf`` and negatives are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def add_process_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help=f"scenario TOML file (default: {default_scenario_path()})")
    parser.add_argument("--run", type=_run_name, default=DEFAULT_RUN,
                        help=f"run name shared by every process of the run (default {DEFAULT_RUN!r})")
    add_clock_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true", help="log every dropped message and step")
    add_run_dir_argument(parser, "join the run started in folder DIR (its process.json: run name, router, "
                                 "process credential) instead of giving --run and connection flags", process=True)
    add_connection_arguments(parser)


def session_config(args: argparse.Namespace) -> zenoh.Config:
    """The zenoh config of a process command: the run folder's (``--run-dir``), else the connection flags."""
    info: RunInfo | None = getattr(args, "run_info", None)
    if info is None:
        return config_from_args(args)
    if args.run != info.run:
        raise MtlplanError(f"--run {args.run} and --run-dir {info.folder} (run {info.run}) disagree; give one")
    if args.connect or args.listen or args.config or args.mode:
        raise MtlplanError(f"--run-dir {info.folder} brings its own connection; drop -e/-l/-m/-c")
    return info.zenoh_config()


def add_clock_arguments(parser: argparse.ArgumentParser) -> None:
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep",
                       help="advance when every live agent has sent its control (default)")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="realtime",
                       help="advance every dt of wall time; late re-plans keep the previous plan")
    parser.set_defaults(clock="lockstep")


def scenario_of(args: argparse.Namespace) -> Scenario:
    return load_scenario(args.scenario or default_scenario_path())


def serve(args: argparse.Namespace, body: Callable[[Transport], None]) -> int:
    """Run ``body`` on a zenoh session built from the connection flags; the session is always closed."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format=f"%(asctime)s {args.command} %(levelname)s %(message)s")
    drops = None if args.verbose else summarise_drops()  # -v: every drop on its own line
    exit_on_sigterm()
    watch_parent()
    config = session_config(args)
    try:
        with ZenohTransport(config) as transport:
            body(transport)
    finally:
        if drops is not None:
            drops.flush()
    return 0
