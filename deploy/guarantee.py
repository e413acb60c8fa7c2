"""What a scenario must leave room for so that the plan's guarantee holds for the real robot.

The planner keeps the flat output ``rho`` away from every region it avoids
(and inside every region it must reach).  The executed body of radius ``r``
is within the tube bound ``delta`` of the plan's continuous motion
(:func:`spec.tube.tube_bound`), so it stays clear when
``rho >= r + delta``.  ``check``, ``plan`` and ``run`` refuse a scenario
whose ``rho`` is smaller.  For the same reason the hub plans the robots
``safety_radius + 2 delta`` apart (:func:`spec.tube.planned_separation`).

A ``model = "linear"`` whose states are ``[position, velocity]`` (``nx = 2 ny``)
gets the same tube (designed on its own ``A, B, C``).  Any other linear model
has no tube: the tracker drives ``[position, velocity]`` plans only, so nothing
bounds how far a real robot would stray between samples.  Its plans are
guaranteed for the planning model's motion alone (the straight segments), so
``check`` and ``plan`` require ``rho`` to cover the body radius, and ``run``
refuses to execute it.
"""
from __future__ import annotations

from spec.errors import ScenarioError
from spec.scenario import Scenario
from spec.tube import TubeBound, dynamics_tube


def scenario_tube(scenario: Scenario) -> TubeBound | None:
    """The tube bound of the scenario's robot tracking its flat plans (None: a model the tracker does not drive,
    i.e. states that are not ``[position, velocity]``)."""
    return dynamics_tube(scenario.dynamics)


def check_margin(scenario: Scenario, execute: bool = False) -> None:
    """One sentence (a :class:`ScenarioError` on ``rho``, or on ``dynamics`` for a run of a model without a
    tube) when rho cannot cover the body and the tube; ``execute``: the scenario is to be run."""
    bound = scenario_tube(scenario)
    if bound is None:
        d = scenario.dynamics
        if execute:
            raise ScenarioError(scenario.source, "dynamics",
                                f"run tracks plans of a [position, velocity] model (nx = 2 ny) with a tube; this "
                                f"model has {d.nx} states and {d.ny} outputs, so it can be checked and planned "
                                f"but not run")
        if scenario.rho < scenario.robot.radius - 1e-9:
            raise ScenarioError(scenario.source, "rho",
                                f"{scenario.rho:g} m is too small for the robot: it must cover the body radius, "
                                f"so rho must be at least {scenario.robot.radius:g} m (this model has no "
                                f"tracking tube)")
        return
    needed = scenario.robot.radius + bound.delta
    if scenario.rho < needed - 1e-9:
        raise ScenarioError(scenario.source, "rho",
                            f"{scenario.rho:g} m is too small for the robot: it must cover the body radius "
                            f"{scenario.robot.radius:g} m plus the tracking tube bound {bound.delta:.3f} m, "
                            f"so rho must be at least {needed:.3f} m")
