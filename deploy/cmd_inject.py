"""``mtlplan inject move|add|remove REGION ...``: change the environment of a running run.

The run is found through its folder (:mod:`deploy.rundir`): by default the run
started last from this folder (``runs/*/connection.json``), or ``--run-dir
DIR``; ``--run NAME`` with connection flags (``-e``/``-c``) reaches a run
elsewhere (a fleet).  The arguments are checked before connecting.  The env
answers whether it applied the change (:func:`deploy.injecting.send_inject`):
exit status 0 when applied, 2 with the env's reason otherwise.
"""
from __future__ import annotations

import argparse
import math

import numpy as np
import zenoh

from deploy.injecting import DEFAULT_TIMEOUT_S, send_inject
from deploy.rundir import RunInfo, newest_run_dir, read_run_info
from deploy.shell import _run_name, add_run_dir_argument
from spec.admission import check_region_name
from spec.errors import GeometryError, MtlplanError, UnknownNameError, WireError
from spec.geometry import Polytope
from spec.keys import Keys
from spec.transport import ZenohTransport, add_connection_arguments, config_from_args
from spec.wire import InjectCommand, RegionsUpdate, decode

QUERY_TIMEOUT_S = 3.0
#: coordinates beyond this (m) are no place in any arena
MAX_COORDINATE = 1e6


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "inject", help="move, add or remove a region while a run is going",
        description="Send a region change to the environment of a running run (by default the run started "
                    "last from this folder); it takes effect at the next control step, and the command says "
                    "whether it was applied (exit 0) or why not (exit 2).  Examples: "
                    "`mtlplan inject move wp1 --to 3 3.5`, `mtlplan inject add rock --box 0 1 -4 -3`, "
                    "`mtlplan inject remove rock`.",
    )
    parser.add_argument("kind", choices=("move", "add", "remove"))
    parser.add_argument("region", help="region name")
    shape = parser.add_mutually_exclusive_group()
    shape.add_argument("--to", nargs=2, type=float, metavar=("X", "Y"),
                       help="move: the region's new centre (its shape is kept)")
    shape.add_argument("--box", nargs=4, type=float, metavar=("X0", "X1", "Y0", "Y1"),
                       help="move/add: the new set, an axis box")
    shape.add_argument("--polygon", nargs="+", metavar="X,Y", help="move/add: the new set, a convex polygon")
    add_run_dir_argument(parser, "the folder of the run to change (default: the run started last from here, "
                                 "under runs/)")
    parser.add_argument("--run", type=_run_name, default=None,
                        help="run name, with -e/-c for a run that has no folder here")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"wait at most S seconds for the env's answer (default {DEFAULT_TIMEOUT_S:g})")
    add_connection_arguments(parser)
    parser.set_defaults(func=run)


def _coordinates(values: list[float], where: str) -> list[float]:
    for value in values:
        if not math.isfinite(value) or abs(value) > MAX_COORDINATE:
            raise MtlplanError(f"{where}: coordinate {value:g} is not a finite number within ±{MAX_COORDINATE:g} m")
    return values


def _new_set(args: argparse.Namespace) -> Polytope | None:
    """The set given by --box/--polygon (checked here, before any connection); None for --to or remove."""
    where = f"inject {args.kind} {args.region}"
    try:
        if args.box is not None:
            x0, x1, y0, y1 = _coordinates(args.box, f"{where}: --box")
            return Polytope.box([x0, y0], [x1, y1])
        if args.polygon is not None:
            try:
                vertices = [tuple(float(c) for c in p.split(",")) for p in args.polygon]
            except ValueError:
                raise MtlplanError(f"{where}: --polygon takes points as X,Y (got {' '.join(args.polygon)})") from None
            if any(len(v) != 2 for v in vertices):
                raise MtlplanError(f"{where}: --polygon takes points as X,Y (got {' '.join(args.polygon)})")
            for vertex in vertices:
                _coordinates(list(vertex), f"{where}: --polygon")
            return Polytope.polygon(vertices)
    except GeometryError as err:
        raise MtlplanError(f"{where}: {err}") from None
    return None


def check_arguments(args: argparse.Namespace) -> Polytope | None:
    """Everything that can be checked without the run: the name, the flags that fit the kind, the numbers."""
    where = f"inject {args.kind}"
    try:
        check_region_name(args.region, where)
    except WireError as err:
        raise MtlplanError(f"{err} (letters, digits and '_', not starting with a digit)") from None
    given = [flag for flag, value in (("--to", args.to), ("--box", args.box), ("--polygon", args.polygon))
             if value is not None]
    if args.kind == "remove" and given:
        raise MtlplanError(f"inject remove: takes no {given[0]}")
    if args.kind != "remove" and not given:
        raise MtlplanError(f"inject {args.kind}: give the new set with --to X Y, --box or --polygon")
    if args.kind == "add" and args.to is not None:
        raise MtlplanError("inject add: --to moves an existing region; give the new set with --box or --polygon")
    if args.to is not None:
        _coordinates(args.to, f"{where} {args.region}: --to")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise MtlplanError(f"inject: --timeout must be a positive number of seconds, got {args.timeout:g}")
    return _new_set(args)


def _target(args: argparse.Namespace) -> tuple[str, zenoh.Config]:
    """The run name and the zenoh config to reach it with."""
    flags = bool(args.connect or args.config or args.listen or args.mode)
    if args.run_info is not None:
        if flags:
            raise MtlplanError("inject: --run-dir brings its own connection; drop -e/-l/-m/-c")
        info: RunInfo = args.run_info
        if args.run not in (None, info.run):
            raise MtlplanError(f"inject: --run {args.run} and --run-dir {info.folder} (run {info.run}) disagree")
        return info.run, info.zenoh_config()
    if flags or args.run is not None:
        if args.run is None:
            raise MtlplanError("inject: with -e/-c, also give --run NAME (the run's first line names it)")
        return args.run, config_from_args(args)
    info = read_run_info(newest_run_dir())
    return info.run, info.zenoh_config()


def run(args: argparse.Namespace) -> int:
    polytope = check_arguments(args)
    run_name, config = _target(args)
    keys = Keys(run_name)
    with ZenohTransport(config) as transport:
        if args.to is not None:
            replies = transport.query(keys.regions, QUERY_TIMEOUT_S)
            if not replies:
                raise MtlplanError(f"inject: no environment of run {run_name!r} answered within "
                                   f"{QUERY_TIMEOUT_S:g} s (has the run ended?)")
            try:
                regions = decode(replies[0][1], RegionsUpdate).regions
            except WireError as err:
                raise MtlplanError(f"inject: the environment's answer is malformed: {err}") from None
            current = regions.get(args.region)
            if current is None:
                raise UnknownNameError("region", args.region, regions, "inject move")
            polytope = current.translate(np.asarray(args.to) - current.center)
        try:
            command = InjectCommand(args.kind, args.region, polytope, source="inject")
        except WireError as err:
            raise MtlplanError(f"inject {args.kind} {args.region}: {err}") from None
        answer = send_inject(transport, keys, command, args.timeout)
    if not answer.applied:
        raise MtlplanError(f"inject {args.kind} {args.region}: rejected by the environment of run "
                           f"{run_name!r}: {answer.reason}")
    print(f"applied: {args.kind} {args.region} in run {run_name!r} ({answer.reason}; regions revision "
          f"{answer.revision})")
    return 0
