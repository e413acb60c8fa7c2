"""Who the hub coordinates: the agents whose zenoh liveliness tokens are alive (pure logic).

The hub process feeds :meth:`Membership.update` with the comings and goings
of ``alive/agent/<id>`` tokens (a process killed with SIGKILL loses its token
as soon as its session's link drops, within the 1 s lease at worst).
:func:`team_for` decides what a set of live agents can still be asked to do:

- the team is the live agents in scenario (priority) order;
- a Type II task keeps its template: the hub's assignment re-distributes the
  roles over the team (it needs, per template instance, as many agents as the
  instance has propositions);
- a Type I task that names a lost agent can no longer be met: the team goes
  on without a group task (every agent keeps its own spec and collision
  avoidance), and gets the task back when the named agents are all alive again.

:meth:`Membership.take` adopts the new team and returns the
:class:`spec.health.HubEvent` s that tell the run about it.

A lost agent's robot stays in the world: the env brakes it straight ahead at
the deceleration ``a`` (:mod:`env.watchdog`), so from a state with position
``p``, heading ``theta`` and speed ``v`` at step ``k`` it is at
``p + sign(v) min(|v| t - a t^2 / 2, v^2 / (2 a)) (cos theta, sin theta)`` at
``t = (j - k) dt``; :func:`braking_path` gives that path, which the hub core
treats as an obstacle (:attr:`hub.core.HubCore.parked`) until the agent is back.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from hub.core import HubConfig, HubCore, HubOptions
from hub.typeii import instances
from spec.health import HubEvent
from spec.mtl.ast import Formula, props
from spec.templates import TypeI, classify_group
from spec.wire import AgentState


@dataclass(frozen=True)
class Team:
    """The live agents (scenario order), the group formula they pursue, and why the scenario's cannot be met."""

    agents: tuple[str, ...]
    group_formula: Formula | None
    unsatisfiable: str | None = None


def team_for(config: HubConfig, alive: Iterable[str]) -> Team:
    """What the agents in ``alive`` can be asked to do (see the module docstring)."""
    live = set(alive)
    agents = tuple(a for a in config.agents if a in live)
    formula = config.group_formula
    if formula is None:
        return Team(agents, None)
    task = classify_group(formula)
    if isinstance(task, TypeI):
        missing = sorted({p.agent for p in props(formula) if p.agent is not None} - set(agents))
        if missing:
            return Team(agents, None, f"the group task names agent{'s' if len(missing) > 1 else ''} "
                                      f"{', '.join(missing)}, which {'are' if len(missing) > 1 else 'is'} gone")
        return Team(agents, formula)
    needed = max(len(instance.props) for instance in instances(task))
    if len(agents) < needed:
        return Team(agents, None, f"the group task needs {needed} distinct agents, {len(agents)} are alive")
    return Team(agents, formula)


class Membership:
    """Live agents and the team in force; :attr:`changed` when a new team is due."""

    def __init__(self, config: HubConfig) -> None:
        self.config = config
        self.alive: set[str] = set()
        self.team = Team(config.agents, config.group_formula)

    def update(self, agent: str, alive: bool) -> None:
        """A liveliness token of ``agent`` appeared (``alive``) or vanished."""
        (self.alive.add if alive else self.alive.discard)(agent)

    @property
    def changed(self) -> bool:
        return team_for(self.config, self.alive).agents != self.team.agents

    def take(self, step: int) -> tuple[Team, list[HubEvent]]:
        """Adopt the team of the agents alive now; the events that announce it (at ``step``)."""
        old, new = self.team, team_for(self.config, self.alive)
        self.team = new
        lost = [a for a in old.agents if a not in new.agents]
        joined = [a for a in new.agents if a not in old.agents]
        what = "; ".join(part for part in (f"lost {', '.join(lost)}" if lost else "",
                                           f"back {', '.join(joined)}" if joined else "") if part)
        events = [HubEvent(step, "team_changed", new.agents,
                           f"{what}: the hub coordinates {', '.join(new.agents) or 'nobody'}")] if what else []
        if new.unsatisfiable and new.unsatisfiable != old.unsatisfiable:
            events.append(HubEvent(step, "task_unsatisfiable", tuple(lost) or new.agents,
                                   f"{new.unsatisfiable}; the other agents keep their own specs"))
        elif old.unsatisfiable and not new.unsatisfiable:
            events.append(HubEvent(step, "task_restored", tuple(joined) or new.agents,
                                   "every agent the group task needs is alive again"))
        return new, events

    def core_for(self, team: Team, options: HubOptions) -> HubCore:
        """A hub core that coordinates ``team`` only."""
        return HubCore(replace(self.config, agents=team.agents, group_formula=team.group_formula), options)


def braking_path(state: AgentState, decel: float, dt: float, horizon: int) -> np.ndarray:
    """Outputs ``(H+1, 2)`` of a robot braking from ``state`` (see the module docstring); steps before
    ``state.step`` hold its position then."""
    x, y, theta = state.pose
    v = state.speed
    t = np.clip(np.arange(horizon + 1) - state.step, 0, None) * dt
    if decel > 0:
        stop = abs(v) / decel
        travelled = np.where(t < stop, abs(v) * t - 0.5 * decel * t ** 2, abs(v) * stop - 0.5 * decel * stop ** 2)
    else:
        travelled = abs(v) * t
    travelled = math.copysign(1.0, v) * travelled
    return np.column_stack([x + travelled * math.cos(theta), y + travelled * math.sin(theta)])
