"""The run's verdict, judged on the dense executed motion of a run record (pure).

A run is satisfied when, on every agent's ``dense`` executed path (``per_step``
samples per control step, sample ``j`` at ``j dt / per_step``):

* every agent spec and the group spec hold, with the regions in force at each
  time (``regions_history``, its steps scaled by ``per_step``) and the robot's
  body for what must be avoided: a negated proposition ``!p`` counts only when
  the body of radius ``r`` is clear of ``p`` (``-Dist(y, p) - r >= 0``), a
  positive one when the centre is in ``p`` (``Dist(y, p) >= 0``);
* no two robots came closer than ``safety_radius`` at any sample;
* the record lists no contact (robot-robot, robot-wall, robot-solid).

Every robot's motion is judged.  An agent that did not drive every step (lost,
or joined late: ``driven_steps``) cannot answer for its own spec: a failure of
it is reported (``excused``) but does not fail the run; the group spec, the
separation and the contacts count for every robot.  Each failure says what, which
agent, when and where.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spec.errors import MtlplanError
from spec.geometry import Polytope
from spec.mtl import parse
from spec.mtl.ast import Formula, Prop, literals, props
from spec.semantics import Critical, evaluate, trajectory_leaves
from spec.semantics.dense import dense_formula


@dataclass(frozen=True)
class Judged:
    """One spec's result: ``satisfied`` (None: not judged), its body-aware robustness, why it failed."""

    satisfied: bool | None
    robustness: float | None = None
    failure: str | None = None

    def to_dict(self) -> dict[str, Any]:
        rob = None if self.robustness is None or not math.isfinite(self.robustness) else self.robustness
        return {"satisfied": self.satisfied, "robustness": rob, "failure": self.failure}


@dataclass(frozen=True)
class Verdict:
    """The whole run: per agent, the group, separation and contacts; ``failures`` in words."""

    agents: Mapping[str, Judged]
    group: Judged | None
    min_separation: float | None
    failures: Sequence[str] = field(default_factory=tuple)
    excused: Sequence[str] = field(default_factory=tuple)

    @property
    def satisfied(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict[str, Any]:
        return {"satisfied": self.satisfied, "failures": list(self.failures), "excused": list(self.excused),
                "agents": {a: j.to_dict() for a, j in self.agents.items()},
                "group": None if self.group is None else self.group.to_dict(),
                "min_separation": self.min_separation}


def judge(record: Mapping[str, Any]) -> Verdict:
    """The verdict of a run record (see the module docstring)."""
    dt = float(record["dt"])
    radius = float((record.get("guarantee") or {}).get("robot_radius", 0.0))
    agents: Mapping[str, Mapping[str, Any]] = record["agents"]
    per_step = {int(a["dense"]["per_step"]) for a in agents.values()}
    if len(per_step) != 1:
        raise MtlplanError(f"record: agents' dense paths differ in samples per step ({sorted(per_step)})")
    n = per_step.pop()
    history = _history(record, n)
    names = sorted({name for _, regions in history for name in regions})
    steps = (len(next(iter(agents.values()))["dense"]["outputs"]) - 1) // n
    failures: list[str] = []
    excused: list[str] = []
    paths: dict[str, np.ndarray] = {}
    for agent_id, entry in agents.items():
        samples = entry["dense"]["outputs"]
        missing = [j for j, p in enumerate(samples) if p is None]
        if missing:
            failures.append(f"agent {agent_id}: no executed motion recorded from t = {missing[0] * dt / n:.2f} s "
                            f"({len(missing)} of {len(samples)} samples missing): the run cannot be judged")
        paths[agent_id] = np.array([p if p is not None else [math.nan, math.nan] for p in samples], float)
    complete = not failures
    judged: dict[str, Judged] = {}
    for agent_id, entry in agents.items():
        text = entry.get("spec")
        if text is None or not complete:
            judged[agent_id] = Judged(None)
            continue
        formula = dense_formula(text, dt, n, _names(text, names), None, f"agents.{agent_id}.spec")
        judged[agent_id] = _spec(formula, paths[agent_id], history, radius, dt / n, f"agent {agent_id}")
        failure = judged[agent_id].failure
        if failure and sorted(entry.get("driven_steps", range(steps))) != list(range(steps)):
            excused.append(f"{failure} (its agent did not drive every step: lost or joined late)")
        elif failure:
            failures.append(failure)
    group = None
    group_entry = record.get("group")
    if group_entry and group_entry.get("spec") and complete:
        formula = dense_formula(group_entry["spec"], dt, n, _names(group_entry["spec"], names), list(agents),
                                "group.spec")
        group = _spec(formula, paths, history, radius, dt / n, "group")
        if group.failure:
            failures.append(group.failure)
    separation = None
    if complete and len(paths) > 1:
        separation, message = _separation(paths, float(record["safety_radius"]), dt / n)
        if message:
            failures.append(message)
    for contact in record.get("contacts", ()):
        who = " and ".join(f"robot {a}" for a in contact["agents"])
        what = {"wall": "the workspace wall", "solid": f"solid region {contact['other']!r}"}.get(
            contact["kind"], f"robot {contact['other']}")
        if contact["kind"] == "robot":
            what = "touched each other"
        else:
            what = f"touched {what}"
        failures.append(f"{who} {what} at t = {contact['time']:.2f} s at ({contact['x']:.2f}, {contact['y']:.2f})")
    return Verdict(judged, group, separation, tuple(failures), tuple(excused))


def _names(text: str, known: Sequence[str]) -> list[str]:
    """The regions a spec may name: those of the history and any it names that never existed (the empty set)."""
    return sorted(set(known) | {p.name for p in props(parse(text))})


def _history(record: Mapping[str, Any], per_step: int) -> list[tuple[int, dict[str, Polytope]]]:
    entries = record.get("regions_history") or [{"step": 0, "regions": record.get("regions", {})}]
    return [(int(e["step"]) * per_step, {n: Polytope.from_dict(p) for n, p in e["regions"].items()})
            for e in entries]


def _spec(formula: Formula, traj: np.ndarray | Mapping[str, np.ndarray],
          history: Sequence[tuple[int, Mapping[str, Polytope]]], radius: float, h: float, who: str) -> Judged:
    """Body-aware robustness over changing regions; a failure names the critical leaf's time and place."""
    result = body_robustness(formula, traj, history, radius)
    if result.value >= 0:
        return Judged(True, result.value)
    leaf = result.leaf
    if leaf is None:
        return Judged(False, result.value, f"{who}: spec cannot hold on the executed path")
    path = (None if leaf.agent is None else traj.get(leaf.agent)) if isinstance(traj, Mapping) else traj
    robot = f"robot {leaf.agent}" if leaf.agent else ("the robot" if not isinstance(traj, Mapping) else "no robot")
    where = "" if path is None else f" at ({path[leaf.step][0]:.2f}, {path[leaf.step][1]:.2f})"
    when = f"t = {leaf.step * h:.2f} s"
    if leaf.negated:
        why = f"{robot}'s body touched {leaf.prop!r}, which it must avoid, at {when}{where}"
    else:
        why = f"{robot} was not in {leaf.prop!r} when the spec needed it, at {when}{where}"
    return Judged(False, result.value, f"{who}: spec violated on the executed path: {why} "
                                       f"(robustness {result.value:.3f} m)")


def body_robustness(formula: Formula, traj: np.ndarray | Mapping[str, np.ndarray],
                    history: Sequence[tuple[int, Mapping[str, Polytope]]], radius: float) -> Critical:
    """Robustness with regions changing at the (dense) steps of ``history``; a negated leaf is
    ``-Dist - radius`` (the body of ``radius`` clear of the region), a positive one ``Dist``.

    A region the formula also asks to be *in* (the waypoint of ``(!p) U p``) is judged by the
    centre on both sides: the body necessarily touches such a region before the centre enters it.
    """
    n, _, agents = trajectory_leaves(traj, history[0][1])
    targets = reached_regions(formula)
    segments = []
    for j, (start, regions) in enumerate(history):
        end = history[j + 1][0] if j + 1 < len(history) else n
        if start < n and end > start:
            segments.append((start, min(end, n), trajectory_leaves(traj, regions)[1]))

    def leaf_values(prop: Prop, negated: bool, segment: bool = False) -> tuple[np.ndarray, np.ndarray]:
        values, who = np.full(n, math.inf if negated else -math.inf), np.full(n, -1)
        for start, end, leaves in segments:  # sampled semantics: the dense samples are the motion
            v, w = leaves(prop, negated)
            values[start:end], who[start:end] = v[start:end], w[start:end]
        return (values - radius if negated and prop.name not in targets else values), who

    return evaluate(formula, n, leaf_values, agents)


def reached_regions(formula: Formula) -> set[str]:
    """Names of the propositions that occur un-negated in a PNF formula (regions to be in)."""
    return {leaf.prop.name for leaf in literals(formula) if not leaf.negated}


def _separation(paths: Mapping[str, np.ndarray], safety_radius: float, h: float) -> tuple[float, str | None]:
    ids = sorted(paths)
    best, worst = math.inf, None
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            gaps = np.linalg.norm(paths[a] - paths[b], axis=1)
            j = int(np.argmin(gaps))
            if gaps[j] < best:
                best, worst = float(gaps[j]), (a, b, j)
    if worst is None or best >= safety_radius:
        return best, None
    a, b, j = worst
    mid = (paths[a][j] + paths[b][j]) / 2
    return best, (f"robots {a} and {b} came {best:.3f} m apart (safety radius {safety_radius:g} m) at "
                  f"t = {j * h:.2f} s near ({mid[0]:.2f}, {mid[1]:.2f})")
