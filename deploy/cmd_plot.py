"""``mtlplan plot RECORD [-o PNG]``: redraw a run record's picture."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from deploy.plot import plot_record
from spec.errors import MtlplanError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("plot", help="draw a run record (paths, regions, timings) as a PNG",
                                   description="Draw DIR/record.json as a PNG: the workspace with the regions "
                                               "and every robot's path, the time each robot spent inside each "
                                               "region, and the re-planning time per step.")
    parser.add_argument("record", type=Path, help="record.json written by `mtlplan run`")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="PNG to write (default: paths.png next to the record)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        record = json.loads(args.record.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MtlplanError(f"{args.record}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise MtlplanError(f"{args.record}: not a JSON run record ({err})") from None
    if not isinstance(record, dict):
        raise MtlplanError(f"{args.record}: not a JSON run record (top level is not an object)")
    out = plot_record(record, args.output or args.record.with_name("paths.png"))
    print(out)
    return 0
