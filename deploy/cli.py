"""The ``mtlplan`` command: one argparse parser, one module per sub-command.

Every module listed in :data:`COMMANDS` exposes ``register(subparsers)``, which
adds its sub-parser and sets ``func=run(args) -> int``.  Any
:class:`~spec.errors.MtlplanError` is printed as one message and exits 2.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence

from deploy.lifeline import exit_on_sigterm, watch_parent
from spec.errors import MtlplanError

COMMANDS = (
    "deploy.cmd_check",
    "deploy.cmd_generate",
    "deploy.cmd_certs",
    "deploy.cmd_run",
    "deploy.cmd_agent",
    "deploy.cmd_hub",
    "deploy.cmd_env",
    "deploy.cmd_router",
    "deploy.cmd_inject",
    "deploy.cmd_record",
    "deploy.cmd_view",
    "deploy.cmd_plot",
    "deploy.cmd_plan",
    "deploy.cmd_bench",
)


def command_name(module: str) -> str:
    """``deploy.cmd_run`` -> ``run``: every sub-command lives in ``deploy/cmd_<name>.py``."""
    return module.rsplit(".cmd_", 1)[1]


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or (``only``) the parser of one sub-command alone.

    Building one sub-command imports only its module, so a process started as
    ``mtlplan agent`` does not load the plotting, physics and benchmark code
    of the others (start-up time and memory per process).
    """
    parser = argparse.ArgumentParser(
        prog="mtlplan",
        description="Plan motion for teams of robots that provably meet Metric Temporal Logic tasks.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        if only is None or command_name(name) == only:
            importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mtlplan`` with ``argv`` (default: the process arguments); returns the exit code.

    Ctrl-C and SIGTERM end any command with one line (``mtlplan: interrupted`` / ``mtlplan: stopped by
    SIGTERM``) and exit 130 / 143, also while it is still starting up.
    """
    watch_parent()  # a launcher's child: gone with its launcher, even while still importing
    try:
        exit_on_sigterm()
        argv = list(sys.argv[1:] if argv is None else argv)
        known = {command_name(name) for name in COMMANDS}
        parser = build_parser(argv[0] if argv and argv[0] in known else None)
        try:
            args = parser.parse_args(argv)
        except SystemExit as done:  # --help, or a usage error argparse has already reported
            if isinstance(done.code, int) and done.code > 128:
                raise
            return int(done.code or 0)
        return int(args.func(args))
    except MtlplanError as err:
        print(f"mtlplan: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader went away (``mtlplan plan --json | head``): end quietly, as cat does
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's last flush does not fail again
        return 0
    except OSError as err:
        where = f": {err.filename}" if err.filename else ""
        print(f"mtlplan: error: {err.strerror or err}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mtlplan: interrupted", file=sys.stderr)
        return 130
    except SystemExit as stop:
        if isinstance(stop.code, int) and stop.code > 128:
            print(f"mtlplan: stopped by {signal.Signals(stop.code - 128).name}", file=sys.stderr)
            return stop.code
        raise


if __name__ == "__main__":
    sys.exit(main())
