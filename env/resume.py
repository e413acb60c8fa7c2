"""A restarted environment picks the world up where the agents last saw it (pure).

The environment keeps nothing on disk: the executed past lives with the
agents (and the hub, and any recorder).  A restarted env asks every agent for
the last :class:`spec.wire.AgentState` it received; :func:`resumed_world`
rebuilds the world at the newest step among them: each robot's pose, speed
and contacts as its agent last saw them (an agent one step behind -- the old
env died while publishing -- contributes its state of that step), the
scenario's regions with every scripted event up to that step applied, and a
new regions revision after every revision any agent has seen.  Regions
injected live into the old env are not known to the agents and are lost.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from env.world import RobotState, WorldState, initial_world
from spec.errors import MtlplanError
from spec.scenario import Scenario, apply_event
from spec.wire import AgentState


def resumed_world(scenario: Scenario, states: Mapping[str, AgentState], slip: float = 0.0,
                  seed: int = 0) -> WorldState:
    """The world at ``max(step)`` of ``states`` (one per robot of the scenario)."""
    missing = sorted(set(scenario.agent_ids) - set(states))
    if missing:
        raise MtlplanError(f"env: restarted, but no agent knows where robot{'s' if len(missing) > 1 else ''} "
                           f"{', '.join(missing)} {'are' if len(missing) > 1 else 'is'} (its agent is gone)")
    step = max(s.step for s in states.values())
    regions = dict(scenario.regions)
    for event in sorted(scenario.events, key=lambda e: e.step):
        if event.step <= step:
            regions = apply_event(regions, event)
    robots = {a: RobotState((s.pose[0], s.pose[1], s.pose[2]), s.speed, tuple(s.touching)) for a, s in states.items()
              if a in scenario.agent_ids}
    return replace(initial_world(scenario, slip, seed), step=step, robots=robots, regions=regions,
                   revision=max(s.revision for s in states.values()) + 1)
