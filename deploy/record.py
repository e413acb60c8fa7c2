"""The run record (JSON): what a plan or a run produced, as plain lists of numbers.

Base format (the planner issue)::

    {"name", "scenario", "dt", "rho", "safety_radius", "workspace": {"A", "b"},
     "regions": {name: {"A", "b"}},                      # the original sets, not shrunk
     "dynamics": {"A", "B", "C", "u_min", "u_max"},
     "agents": {id: {"spec", "outputs", "states", "inputs", "cost", "robustness",
                     "status", "iterations", "binaries", "solve_s", "explanation"}}}

Other parts add keys to this dict ("group", "regions_history", "events",
"processes", ...). Non-finite numbers (robustness without a spec, an
infeasible plan) are written as ``null``: JSON has no infinity.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from spec.dynamics import Dynamics
from spec.geometry import Polytope
from spec.scenario import Scenario


class PlanLike(Protocol):
    """What an agent entry reads: an ``agent.PlanResult`` or a ``spec.messages.PlanReport``."""

    status: str
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    cost: float
    robustness: float
    iterations: int
    binaries: int
    solve_s: float
    explanation: str | None


def json_number(value: float | None) -> float | None:
    """A finite float, or None for nothing / +-inf / NaN."""
    if value is None or not math.isfinite(float(value)):
        return None
    return float(value)


def regions_out(regions: Mapping[str, Polytope]) -> dict[str, dict[str, list]]:
    return {name: poly.to_dict() for name, poly in regions.items()}


def dynamics_out(dynamics: Dynamics) -> dict[str, list]:
    return {"A": dynamics.A.tolist(), "B": dynamics.B.tolist(), "C": dynamics.C.tolist(),
            "u_min": dynamics.u_min.tolist(), "u_max": dynamics.u_max.tolist()}


def agent_entry(spec_text: str | None, plan: PlanLike) -> dict[str, Any]:
    """One agent's plan as plain data."""
    return {
        "spec": spec_text,
        "outputs": np.asarray(plan.outputs, float).tolist(),
        "states": np.asarray(plan.states, float).tolist(),
        "inputs": np.asarray(plan.inputs, float).tolist(),
        "cost": json_number(plan.cost),
        "robustness": json_number(plan.robustness),
        "status": plan.status,
        "iterations": int(plan.iterations),
        "binaries": int(plan.binaries),
        "solve_s": float(plan.solve_s),
        "explanation": plan.explanation,
    }


def plan_record(scenario: Scenario, plans: Mapping[str, PlanLike],
                regions: Mapping[str, Polytope] | None = None) -> dict[str, Any]:
    """The base record of ``plans`` (agent id -> plan) on ``scenario`` (its regions unless given)."""
    specs = {a.id: a.spec_text for a in scenario.agents}
    return {
        "name": scenario.name,
        "scenario": scenario.source,
        "dt": scenario.dt,
        "rho": scenario.rho,
        "safety_radius": scenario.safety_radius,
        "workspace": scenario.workspace.to_dict(),
        "regions": regions_out(scenario.regions if regions is None else regions),
        "dynamics": dynamics_out(scenario.dynamics),
        "agents": {agent: agent_entry(specs.get(agent), plan) for agent, plan in plans.items()},
    }
