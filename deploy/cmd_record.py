"""``mtlplan record --run NAME [--out DIR] [connection flags]``: record a run started elsewhere (a fleet).

Joins the run as one more zenoh client, learns its scenario from the env, and
writes DIR/record.json and DIR/paths.png when the run ends, as ``mtlplan run``
does (:mod:`deploy.recording`).  Exit status: 0 when the recorded run is
complete and satisfied, 1 when it is not, 2 for an error (nothing answered,
the env left before the end), 130 / 143 after Ctrl-C / SIGTERM (the partial
record is written first).
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from deploy.cmd_run import summarize
from deploy.journal import JOURNAL_FILE
from deploy.lifeline import exit_on_sigterm
from deploy.recording import JoinedRecorder
from deploy.rundir import CONNECTION_FILE
from deploy.shell import _run_name, add_run_dir_argument, positive_seconds, session_config
from spec.errors import MtlplanError
from spec.health import summarise_drops
from spec.keys import Keys
from spec.transport import ZenohTransport, add_connection_arguments

DEFAULT_TIMEOUT_S = 60.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "record", help="join a running run from any host and write its record.json and paths.png",
        description="Join the run NAME (started by hand, host by host, or by `mtlplan run` elsewhere) as one "
                    "more zenoh client; learn its scenario from its environment process; print the progress "
                    "lines; and when the run ends write DIR/record.json, DIR/paths.png and DIR/scenario.toml, "
                    "as `mtlplan run` does (DIR/journal.jsonl holds the per-step data streamed meanwhile).  "
                    "Joined late, the steps before it joined are absent from the "
                    "record (runtime.joined says from which step it holds data).  Ctrl-C or SIGTERM writes what "
                    "it has.  Example: `mtlplan record --run field --out field-record --mode client "
                    "--connect tcp/192.168.1.10:7447`.",
    )
    parser.add_argument("--run", type=_run_name, default=None, metavar="NAME",
                        help="the run's name (the --run every process of the run was started with)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: a new folder under runs/)")
    add_run_dir_argument(parser, "join the run started in folder DIR by `mtlplan run` on this machine (its "
                                 "connection.json) instead of giving --run and connection flags")
    parser.add_argument("--timeout", type=positive_seconds, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"wait at most S seconds for the run's env to answer (default {DEFAULT_TIMEOUT_S:g})")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    add_connection_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.run is None:
        raise MtlplanError("record: give --run NAME (with the connection flags that reach its router), "
                           "or --run-dir DIR")
    out = args.out or Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-record-{args.run}"
    for taken in ("record.json", JOURNAL_FILE, CONNECTION_FILE):  # a record, or a run writing one there now
        if (out / taken).exists():
            raise MtlplanError(f"record: {out} already holds {taken} (another run's folder); give another --out")
    config = session_config(args)
    exit_on_sigterm()
    logging.basicConfig(level=logging.WARNING, format="mtlplan record: %(message)s", stream=sys.stderr)
    drops = summarise_drops()

    def say(text: str) -> None:
        if not args.quiet:
            print(text, flush=True)

    try:
        with ZenohTransport(config) as transport:
            record = JoinedRecorder(transport, Keys(args.run), out, args.timeout, say).run()
    finally:
        drops.flush()
    ok = summarize(record)
    print(f"wrote {out / 'record.json'} and {out / 'paths.png'}")
    return 0 if ok else 1
