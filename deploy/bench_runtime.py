"""``mtlplan bench runtime``: the distributed runtime's speed, measured on real processes.

Per case one whole ``mtlplan run`` (env, hub, one OS process per agent over
zenoh on loopback) and from its record: wall time, per-step latency (state
received -> wheel command sent, hub rounds included) and planner time per
step, p50/p99 over agents and steps, missed re-planning deadlines, whether
every spec held, and the dissertation's receding-horizon time ``L * H * dt``
for comparison (agents solved one after another in one process).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deploy.cmd_run import summarize
from deploy.generate import generate_scenario
from deploy.launcher import Launcher
from spec.scenario import load_scenario, parse_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@dataclass(frozen=True)
class Case:
    name: str
    scenario: str  # file name under scenarios/, or "generated:N"
    clock: str


CASES = (
    Case("default (reach3 + 2 changes)", "default.toml", "lockstep"),
    Case("team12", "team12.toml", "lockstep"),
    Case("reach3", "reach3.toml", "realtime"),
    Case("reachavoid3", "reachavoid3.toml", "realtime"),
    Case("sequence3", "sequence3.toml", "realtime"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int, nargs="*", default=[], metavar="N",
                        help="also run generated N-agent scenarios in lockstep (e.g. --agents 24 48)")
    parser.add_argument("--only", choices=("lockstep", "realtime"), default=None, help="run only one clock's cases")


def _percentiles(values: list[float]) -> tuple[float, float]:
    if not values:
        return float("nan"), float("nan")
    arr = np.asarray(values) * 1000.0
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


def measure(case: Case, out: Path) -> dict:
    """One run of ``case``; returns the row of the table."""
    if case.scenario.startswith("generated:"):
        n = int(case.scenario.split(":")[1])
        path = out / "scenario.toml"
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(generate_scenario(n), encoding="utf-8")
        scenario = parse_scenario(path.read_text(encoding="utf-8"), str(path))
    else:
        path = SCENARIOS / case.scenario
        scenario = load_scenario(path)
    record = Launcher(scenario, path, out, clock=case.clock, quiet=True).run()
    step = [v for vs in record["step_latencies"].values() for v in vs if v is not None]
    plan = [v for vs in record["latencies"].values() for v in vs if v is not None]
    misses = sum(1 for e in record["events"] if e["kind"] == "deadline_missed")
    agents = len(scenario.agents)
    return {
        "case": case.name, "clock": case.clock, "agents": agents, "wall_s": record["runtime"]["wall_s"],
        "stepping_s": record["runtime"]["stepping_s"] or float("nan"),
        "step_p50_p99": _percentiles(step), "plan_p50_p99": _percentiles(plan), "misses": misses,
        "satisfied": summarize_quietly(record), "dissertation_s": agents * scenario.horizon * scenario.dt,
    }


def summarize_quietly(record: dict) -> bool:
    with contextlib.redirect_stdout(io.StringIO()):
        return summarize(record)


def run(args: argparse.Namespace) -> int:
    cases = [c for c in CASES if args.only in (None, c.clock)]
    cases += [Case(f"generated {n}", f"generated:{n}", "lockstep") for n in args.agents if args.only != "realtime"]
    header = (f"{'case':30s} {'clock':9s} {'L':>3s} {'wall s':>7s} {'steps s':>7s} {'step p50/p99 ms':>16s} "
              f"{'plan p50/p99 ms':>16s} {'missed':>6s} {'ok':>3s} {'L*H*dt s':>8s}")
    print(header)
    print("-" * len(header))
    ok = True
    with tempfile.TemporaryDirectory(prefix="mtlplan-bench-") as tmp:
        for i, case in enumerate(cases):
            row = measure(case, Path(tmp) / f"case{i}")
            ok = ok and row["satisfied"]
            s50, s99 = row["step_p50_p99"]
            p50, p99 = row["plan_p50_p99"]
            print(f"{row['case']:30s} {row['clock']:9s} {row['agents']:3d} "
                  f"{row['wall_s']:7.1f} {row['stepping_s']:7.1f} "
                  f"{s50:7.1f}/{s99:<8.1f} {p50:7.1f}/{p99:<8.1f} {row['misses']:6d} "
                  f"{'yes' if row['satisfied'] else 'NO':>3s} {row['dissertation_s']:8.0f}", flush=True)
    print("wall s: the whole `mtlplan run`, process start-up included; steps s: from the state of step 0 to the "
          "state of step H (realtime: H*dt by construction); step latency: state received -> wheel command sent, "
          "hub rounds included; plan: the agent's planner time per step; L*H*dt: the dissertation's "
          "receding-horizon time for the same run.")
    return 0 if ok else 1
