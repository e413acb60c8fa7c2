"""``mtlplan inject move|add|remove REGION ...``: change the environment of a running run."""
from __future__ import annotations

import argparse
import time

import numpy as np

from deploy.shell import DEFAULT_RUN, _run_name
from spec.errors import GeometryError, MtlplanError, UnknownNameError, WireError
from spec.geometry import Polytope
from spec.keys import Keys
from spec.transport import ZenohTransport, add_connection_arguments, config_from_args
from spec.wire import InjectCommand, RegionsUpdate, decode, encode

QUERY_TIMEOUT_S = 3.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inject", help="move, add or remove a region while a run is going",
        description="Send a region change to the environment of a running run; it takes effect at the "
                    "next control step.  Examples: `mtlplan inject move wp1 --to 3 3.5`, "
                    "`mtlplan inject add rock --box 0 1 -4 -3`, `mtlplan inject remove rock`.",
    )
    parser.add_argument("kind", choices=("move", "add", "remove"))
    parser.add_argument("region", help="region name")
    shape = parser.add_mutually_exclusive_group()
    shape.add_argument("--to", nargs=2, type=float, metavar=("X", "Y"),
                       help="move: the region's new centre (its shape is kept)")
    shape.add_argument("--box", nargs=4, type=float, metavar=("X0", "X1", "Y0", "Y1"),
                       help="move/add: the new set, an axis box")
    shape.add_argument("--polygon", nargs="+", metavar="X,Y", help="move/add: the new set, a convex polygon")
    parser.add_argument("--run", type=_run_name, default=DEFAULT_RUN, help=f"run name (default {DEFAULT_RUN!r})")
    add_connection_arguments(parser)
    parser.set_defaults(func=run)


def _shape(args: argparse.Namespace, current: Polytope | None) -> Polytope | None:
    where = f"inject {args.kind} {args.region}"
    try:
        if args.box is not None:
            x0, x1, y0, y1 = args.box
            return Polytope.box([x0, y0], [x1, y1])
        if args.polygon is not None:
            try:
                vertices = [tuple(float(c) for c in p.split(",")) for p in args.polygon]
            except ValueError:
                raise MtlplanError(f"{where}: --polygon takes points as X,Y (got {' '.join(args.polygon)})") from None
            return Polytope.polygon(vertices)
    except GeometryError as err:
        raise MtlplanError(f"{where}: {err}") from None
    if args.to is not None:
        if current is None:
            raise MtlplanError(f"{where}: --to needs an existing region to move")
        return current.translate(np.asarray(args.to) - current.center)
    return None


def run(args: argparse.Namespace) -> int:
    keys = Keys(args.run)
    with ZenohTransport(config_from_args(args)) as transport:
        replies = transport.query(keys.regions, QUERY_TIMEOUT_S)
        if not replies:
            raise MtlplanError(f"inject: no environment of run {args.run!r} answered within {QUERY_TIMEOUT_S:g} s")
        try:
            regions = decode(replies[0][1], RegionsUpdate).regions
        except WireError as err:
            raise MtlplanError(f"inject: the environment's answer is malformed: {err}") from None
        exists = args.region in regions
        if args.kind in ("move", "remove") and not exists:
            raise UnknownNameError("region", args.region, regions, f"inject {args.kind}")
        if args.kind == "add" and exists:
            raise MtlplanError(f"inject add: region {args.region!r} exists already; use `inject move`")
        polytope = None if args.kind == "remove" else _shape(args, regions.get(args.region))
        if args.kind != "remove" and polytope is None:
            raise MtlplanError(f"inject {args.kind}: give the new set with --to X Y, --box or --polygon")
        if args.kind == "remove" and (args.to or args.box or args.polygon):
            raise MtlplanError("inject remove: takes no --to/--box/--polygon")
        command = InjectCommand(args.kind, args.region, polytope, source="inject")
        if not transport.wait_matching(keys.env_cmd, QUERY_TIMEOUT_S):
            raise MtlplanError(f"inject: the environment of run {args.run!r} does not listen for changes")
        transport.publish(keys.env_cmd, encode(command))
        time.sleep(0.3)  # let the put leave before the session closes
    print(f"sent: {args.kind} {args.region} to run {args.run!r}")
    return 0
