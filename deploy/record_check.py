"""An independent check of a run folder's ``record.json``: step alignment, dynamics, specs.

``python -m deploy.record_check RUN_DIR...`` prints one line per folder and exits 1 if any fails.
It reads only the record and the folder's ``scenario.toml`` and judges with the qualitative
semantics of :mod:`spec.semantics.boolean` (written from the definitions, not the robust
semantics the runtime plans and judges with), on the samples:

- **alignment**: per agent ``states`` and ``outputs`` have ``H+1`` entries and ``inputs`` ``H``,
  indexed by step; ``inputs[k]`` is a value exactly at the steps in ``driven_steps``; a driven
  step has its state and the next one; ``outputs[k] = C states[k]`` wherever both are known;
- **dynamics**: every input within the model's bounds; between two known states a robot moves
  at most ``v_max dt`` (plus the slack :data:`MOVE_SLACK_M`), and at a driven step the measured next
  state is the model's ``A x + B u`` within :data:`PREDICTION_SLACK_M` (the physics drifts, it
  does not jump);
- **separation**: every two robots at least the safety radius apart at every sample;
- **specs**: every agent that drove the last step meets its own spec, and the group spec holds
  on the robots still driven at the end (a lost robot's role is the others'), both with the
  final regions; the record's own ``satisfied`` may not claim more than that.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from spec.geometry import Polytope
from spec.scenario import load_scenario
from spec.semantics.boolean import holds

#: a robot may move this much more than ``v_max dt`` in one step (tracking overshoot, the tube)
MOVE_SLACK_M = 0.1
#: how far (m) a measured state may land from the model's one-step prediction
PREDICTION_SLACK_M = 0.5


def check_run(folder: Path) -> list[str]:
    """The problems found in ``folder`` (empty: the record passes)."""
    record_path = folder / "record.json"
    if not record_path.is_file():
        return [f"{folder}: no record.json"]
    record = json.loads(record_path.read_text(encoding="utf-8"))
    scenario_path = _scenario_path(folder, record)
    scenario = load_scenario(scenario_path)
    problems: list[str] = []
    h = scenario.horizon
    d = scenario.dynamics
    arrays: dict[str, dict[str, list[Any]]] = {}
    for agent in scenario.agent_ids:
        entry = record["agents"].get(agent)
        if entry is None:
            problems.append(f"agent {agent}: missing from the record")
            continue
        arrays[agent] = entry
        problems += [f"agent {agent}: {p}" for p in _alignment(entry, h, d.C)]
        problems += [f"agent {agent}: {p}" for p in _dynamics(entry, d, scenario.dt, _v_max(scenario_path))]
    if problems:
        return problems
    problems += _separation(arrays, scenario.safety_radius, d.C.shape[0])
    regions = _final_regions(record, scenario)
    driven_at_end = [a for a in scenario.agent_ids if h - 1 in arrays[a]["driven_steps"]]
    for agent in driven_at_end:
        config = next(c for c in scenario.agents if c.id == agent)
        if config.formula is None:
            continue
        ok = holds(config.formula, np.array(arrays[agent]["outputs"], dtype=float), regions)
        if not ok:
            problems.append(f"agent {agent}: its spec does not hold on the recorded outputs")
        if record["agents"][agent].get("satisfied") and not ok:
            problems.append(f"agent {agent}: the record claims satisfied, the check says no")
    if scenario.group_formula is not None:
        team = {a: np.array(arrays[a]["outputs"], dtype=float) for a in driven_at_end}
        ok = bool(team) and holds(scenario.group_formula, team, regions)
        if not ok:
            problems.append(f"group spec does not hold on the robots driven at the end ({', '.join(driven_at_end)})")
        if (record.get("group") or {}).get("satisfied") and not ok:
            problems.append("group: the record claims satisfied, the check says no")
    return problems


def _alignment(entry: dict[str, Any], h: int, C: np.ndarray) -> list[str]:
    states, outputs, inputs = entry["states"], entry["outputs"], entry["inputs"]
    driven = set(entry["driven_steps"])
    problems = [f"{name} has {len(values)} entries, expected {want}"
                for name, values, want in (("states", states, h + 1), ("outputs", outputs, h + 1), ("inputs", inputs, h))
                if len(values) != want]
    if problems:
        return problems
    for k in range(h):
        if (inputs[k] is not None) != (k in driven):
            problems.append(f"step {k}: {'an input but not driven' if inputs[k] is not None else 'driven without input'}")
        if k in driven and (states[k] is None or states[k + 1] is None):
            problems.append(f"step {k}: driven, but its state or the next one is missing")
    for k in range(h + 1):
        if states[k] is not None and outputs[k] is not None and not np.allclose(C @ np.array(states[k]), outputs[k],
                                                                                 atol=1e-6):
            problems.append(f"step {k}: outputs are not C times the state")
    return problems[:5]


def _dynamics(entry: dict[str, Any], d: Any, dt: float, v_max: float | None) -> list[str]:
    states, inputs = entry["states"], entry["inputs"]
    ny = d.C.shape[0]
    problems = []
    for k, u in enumerate(inputs):
        if u is None:
            continue
        u = np.array(u, dtype=float)
        if np.any(u < d.u_min - 1e-6) or np.any(u > d.u_max + 1e-6):
            problems.append(f"step {k}: input {u.round(3).tolist()} outside the model's bounds")
        if states[k] is not None and states[k + 1] is not None:
            predicted = d.A @ np.array(states[k]) + d.B @ u
            miss = float(np.linalg.norm(predicted[:ny] - np.array(states[k + 1])[:ny]))
            if miss > PREDICTION_SLACK_M:
                problems.append(f"step {k}: the next state is {miss:.2f} m from the model's prediction")
    if v_max is not None:
        for k in range(len(states) - 1):
            if states[k] is not None and states[k + 1] is not None:
                step = float(np.linalg.norm(np.array(states[k + 1])[:ny] - np.array(states[k])[:ny]))
                if step > v_max * dt + MOVE_SLACK_M:
                    problems.append(f"step {k}: moved {step:.2f} m in one step (v_max dt = {v_max * dt:.2f} m)")
    return problems[:5]


def _scenario_path(folder: Path, record: dict[str, Any]) -> Path:
    """The run folder's copy of the scenario, else the file the record names."""
    copy = folder / "scenario.toml"
    return copy if copy.is_file() else Path(record["scenario"])


def _separation(arrays: dict[str, dict[str, Any]], radius: float, ny: int) -> list[str]:
    """Every two robots at least ``radius`` apart at every step where both states are known."""
    agents = sorted(arrays)
    for i, a in enumerate(agents):
        for b in agents[i + 1:]:
            for k, (sa, sb) in enumerate(zip(arrays[a]["states"], arrays[b]["states"])):
                if sa is not None and sb is not None:
                    gap = float(np.linalg.norm(np.array(sa)[:ny] - np.array(sb)[:ny]))
                    if gap < radius:
                        return [f"robots {a} and {b} are {gap:.3f} m apart at step {k} (safety radius {radius:g} m)"]
    return []


def _v_max(path: Path) -> float | None:
    import tomllib

    data = tomllib.loads(path.read_text(encoding="utf-8"))
    value = data.get("dynamics", {}).get("v_max")
    return float(value) if isinstance(value, (int, float)) else None


def _final_regions(record: dict[str, Any], scenario: Any) -> dict[str, Polytope]:
    history = record.get("regions_history") or []
    if not history:
        return dict(scenario.regions)
    last = history[-1]["regions"]
    return {name: Polytope(np.array(p["A"], dtype=float), np.array(p["b"], dtype=float)) for name, p in last.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.record_check", description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, metavar="RUN_DIR")
    args = parser.parse_args(argv)
    failed = 0
    for folder in args.folders:
        problems = check_run(folder)
        failed += bool(problems)
        print(f"{folder}: {'passed' if not problems else 'FAILED: ' + '; '.join(problems)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
