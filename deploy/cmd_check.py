"""``mtlplan check [SCENARIO]``: load and validate a scenario, print what it holds."""
from __future__ import annotations

import argparse
from collections.abc import Iterable

import numpy as np

from deploy.guarantee import check_margin, scenario_tube
from spec.geometry import Polytope
from spec.scenario import Scenario, default_scenario_path, load_scenario
from spec.templates import describe_group


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "check", help="validate a scenario file and print its summary",
        description="Parse and validate a scenario (default: the built-in one) and print a summary: "
                    "timing, dynamics, regions, agents with their specs, events and the group template.",
    )
    parser.add_argument("scenario", nargs="?", help=f"scenario TOML file (default: {default_scenario_path()})")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario or default_scenario_path())
    check_margin(scenario)
    print(summary(scenario))
    return 0


def _num(value: float) -> str:
    return f"{value:g}"


def _vec(values: Iterable[float]) -> str:
    return "(" + ", ".join(_num(v) for v in values) + ")"


def describe_region(polytope: Polytope) -> str:
    """``box x [lo, hi] y [lo, hi]`` for an axis-aligned box, else the polygon's vertices."""
    vertices = polytope.vertices()
    axis_aligned = np.all(np.sum(np.abs(polytope.A) > 1e-12, axis=1) == 1)
    if axis_aligned and len(vertices) == 4:
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        return f"box x [{_num(lo[0])}, {_num(hi[0])}] y [{_num(lo[1])}, {_num(hi[1])}]"
    return f"polygon {' '.join(_vec(v) for v in vertices)}"


def _bounds(lo: np.ndarray, hi: np.ndarray) -> str:
    """Per-entry ``[lo, hi]``, or one ``|.| <= m`` when every entry is symmetric with the same bound."""
    if np.all(lo == -hi) and np.all(hi == hi[0]):
        return f"|.| <= {_num(hi[0])}"
    return " ".join(f"[{_num(a)}, {_num(b)}]" for a, b in zip(lo, hi))


def _tube(scenario: Scenario) -> str:
    bound = scenario_tube(scenario)
    if bound is None:
        return ""
    return (f"; tracking tube bound {bound.delta:.3f} m, so rho >= "
            f"{scenario.robot.radius + bound.delta:.3f} m is needed")


def summary(scenario: Scenario) -> str:
    """The human-readable summary ``mtlplan check`` prints."""
    d = scenario.dynamics
    lines = [
        f"scenario  {scenario.name}  ({scenario.source})",
        f"timing    dt {_num(scenario.dt)} s, horizon {_num(scenario.horizon_s)} s = {scenario.horizon} steps",
        f"margins   rho {_num(scenario.rho)}, safety radius {_num(scenario.safety_radius)} m, "
        f"robot radius {_num(scenario.robot.radius)} m, axle {_num(scenario.robot.axle)} m{_tube(scenario)}",
        f"dynamics  {d.nx} states, {d.nu} inputs, {d.ny} outputs; input {_bounds(d.u_min, d.u_max)}; "
        f"state {_bounds(d.x_min, d.x_max)}",
        f"workspace {describe_region(scenario.workspace)}",
        f"regions   ({len(scenario.regions)})",
    ]
    width = max((len(name) for name in scenario.regions), default=0)
    lines += [f"  {name:<{width}}  {describe_region(p)}{'  (solid)' if name in scenario.solid else ''}"
              for name, p in scenario.regions.items()]
    lines.append(f"agents    ({len(scenario.agents)})")
    width = max(len(a.id) for a in scenario.agents)
    for agent in scenario.agents:
        spec = agent.spec_text if agent.spec_text is not None else "(no local spec)"
        cost = "" if np.all(agent.cost_weights == 1) else f"  cost {_vec(agent.cost_weights)}"
        lines.append(f"  {agent.id:<{width}}  start {_vec(agent.start)}  spec {spec}{cost}")
    lines.append(f"events    ({len(scenario.events)})")
    for event in scenario.events:
        change = "" if event.polytope is None else f" -> {describe_region(event.polytope)}"
        lines.append(f"  {_num(event.time)} s (step {event.step})  {event.kind} {event.region}{change}")
    if scenario.group_formula is None:
        lines.append("group     (none)")
    else:
        lines.append(f"group     {' '.join((scenario.group_spec or '').split())}")
        lines.append(f"template  {describe_group(scenario.group_formula, scenario.dt)}")
    return "\n".join(lines)
