"""``mtlplan run [SCENARIO] [--out DIR] [--agents N] [--lockstep|--realtime] [--view [PORT]]``: a whole run on this machine."""
from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

from deploy.generate import generate_scenario
from deploy.cmd_view import port_number
from deploy.launcher import Launcher
from deploy.shell import add_clock_arguments, agent_count, exit_on_sigterm, positive_seconds
from spec.errors import MtlplanError
from spec.health import summarise_drops
from spec.scenario import default_scenario_path, load_scenario, parse_scenario


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="plan and execute a scenario with env, hub and one process per agent",
        description="Start the environment, the hub and one OS process per agent on this machine, wired "
                    "over zenoh on loopback; print progress; write DIR/record.json and DIR/paths.png.",
    )
    parser.add_argument("scenario", nargs="?", help=f"scenario TOML file (default: {default_scenario_path()})")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output folder (default: a new folder under runs/)")
    parser.add_argument("--agents", type=agent_count, default=None, metavar="N",
                        help="run a generated N-agent scenario instead (see `mtlplan generate`)")
    add_clock_arguments(parser)
    parser.set_defaults(clock=None)  # lockstep, or realtime with --view (robots moving at their own pace)
    parser.add_argument("--view", nargs="?", type=port_number, const=0, default=None, metavar="PORT",
                        help="serve the live browser view on 127.0.0.1[:PORT] and print its URL "
                             "(implies --realtime unless --lockstep is given)")
    parser.add_argument("--timeout", type=positive_seconds, default=900.0, metavar="S",
                        help="give up after S seconds (default 900)")
    parser.add_argument("--open", action="store_true",
                        help="no per-run credential: every local process may join, read and steer the run "
                             "(the default admits only holders of the run folder's connection.json)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = args.out or Path("runs") / f"{stamp}-{args.agents or Path(args.scenario or 'default').stem}"
    if args.agents is not None:
        if args.scenario:
            raise MtlplanError("run: give either SCENARIO or --agents N, not both")
        out.mkdir(parents=True, exist_ok=True)
        path = out / "scenario.toml"
        path.write_text(generate_scenario(args.agents), encoding="utf-8")
        scenario = parse_scenario(path.read_text(encoding="utf-8"), str(path))
    else:
        path = Path(args.scenario) if args.scenario else default_scenario_path()
        scenario = load_scenario(path)  # a bad scenario leaves no output folder behind
        out.mkdir(parents=True, exist_ok=True)
        if not (out / "scenario.toml").exists():
            shutil.copyfile(path, out / "scenario.toml")  # the run folder alone tells what ran (mtlplan view)
    exit_on_sigterm()
    logging.basicConfig(level=logging.WARNING, format="mtlplan run: %(message)s")
    drops = summarise_drops()  # a flood of bad payloads: one line per second, not one per payload
    clock = args.clock or ("realtime" if args.view is not None else "lockstep")
    view = None
    if args.view is not None:
        from deploy.view.runner import LauncherView  # aiohttp only for runs that serve the view

        view = LauncherView(scenario, args.view)
    try:
        record = Launcher(scenario, path.resolve(), out, clock=clock, timeout_s=args.timeout,
                          quiet=args.quiet, secure=not args.open, on_tick=view.on_tick if view else None).run()
    finally:
        drops.flush()
        if view is not None:
            view.stop()
    ok = summarize(record)
    print(f"wrote {out / 'record.json'} and {out / 'paths.png'}")
    return 0 if ok else 1


def summarize(record: dict) -> bool:
    """Print one line per agent and the group; True when every spec holds on the executed run."""
    ok = bool(record["runtime"].get("complete"))
    for agent_id, data in record["agents"].items():
        verdict = {True: "satisfied", False: "VIOLATED", None: "no spec"}[data["satisfied"]]
        print(f"agent {agent_id}: {verdict} (robustness {data['robustness']}), last plan {data['status']}, "
              f"{data['replans']} plans")
        ok = ok and data["satisfied"] is not False
    group = record.get("group")
    if group:
        print(f"group: {'satisfied' if group['satisfied'] else 'violated'} (robustness {group['robustness']}), "
              f"assignment {group['assignment'] or '-'}, {group['rounds']} hub rounds")
        ok = ok and group["satisfied"]
    sep = record.get("min_separation")
    if sep is not None:
        print(f"closest approach between agents: {float(sep):.3f} m (safety radius {record['safety_radius']:g} m)")
    print(f"wall time {record['runtime']['wall_s']:.1f} s ({record['runtime']['clock']})")
    return ok
