"""``mtlplan run [SCENARIO] [--out DIR] [--agents N] [--lockstep|--realtime] [--view [PORT]]``.

A whole run on this machine.
"""
from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path

from deploy.cmd_view import port_number
from deploy.generate import generate_scenario
from deploy.guarantee import check_margin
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
                             "(the default admits only holders of the run folder's credentials: process.json "
                             "for the run's processes, connection.json to read the run and inject)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--sampled", action="store_true",
                        help="plan with constraints at the samples only (writes DIR/scenario.toml with sampled = true)")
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
        check_margin(scenario, execute=True)
    else:
        path = Path(args.scenario) if args.scenario else default_scenario_path()
        scenario = load_scenario(path)  # a bad scenario leaves no output folder behind
        check_margin(scenario, execute=True)
        out.mkdir(parents=True, exist_ok=True)
        if not (out / "scenario.toml").exists():
            shutil.copyfile(path, out / "scenario.toml")  # the run folder alone tells what ran (mtlplan view)
    if args.sampled and not scenario.sampled:  # every process reads the scenario file: give them one that says so
        text = "sampled = true\n" + path.read_text(encoding="utf-8")
        path = out / "scenario.toml"
        path.write_text(text, encoding="utf-8")
        scenario = parse_scenario(text, str(path))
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
    """Print one line per agent, the group and the verdict's failures; True when the run is satisfied on its
    dense executed motion (:mod:`deploy.verdict`)."""
    verdict = record["verdict"]
    for agent_id, data in record["agents"].items():
        judged = verdict["agents"][agent_id]
        unjudged = "no spec" if data["spec"] is None else "not judged (no complete motion)"
        word = {True: "satisfied", False: "VIOLATED", None: unjudged}[judged["satisfied"]]
        track = data.get("tracking") or {}
        deviation = track.get("max_deviation_m")
        tube = "" if deviation is None else f", tracked within {deviation:.3f} m (tube bound {track['bound_m']:.3f})"
        if track.get("drift_within_assumption") is False:
            tube += f"; drift {track['max_drift']:.3f} above the assumed {track['drift_bound']:.3f} per step"
        print(f"agent {agent_id}: {word} (robustness {_m(judged['robustness'])}), last plan {data['status']}, "
              f"{data['replans']} plans{tube}")
    group = record.get("group")
    if group:
        judged = verdict["group"] or {"satisfied": None, "robustness": None}
        print(f"group: {'satisfied' if judged['satisfied'] else 'VIOLATED'} (robustness {_m(judged['robustness'])}), "
              f"assignment {group['assignment'] or '-'}, {group['rounds']} hub rounds")
    sep = record.get("min_separation")
    if sep is not None:
        print(f"closest approach between agents: {float(sep):.3f} m (safety radius {record['safety_radius']:g} m)")
    print(f"contacts: {len(record.get('contacts', []))}")
    print(f"wall time {record['runtime']['wall_s']:.1f} s ({record['runtime']['clock']})")
    for failure in verdict["failures"]:
        print(f"NOT SATISFIED: {failure}")
    for excused in verdict.get("excused", ()):
        print(f"not counted: {excused}")
    ok = bool(record["runtime"].get("complete")) and verdict["satisfied"]
    print("run satisfied on the executed motion (every physics sub-step)" if ok else "run NOT satisfied")
    return ok


def _m(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f} m"
