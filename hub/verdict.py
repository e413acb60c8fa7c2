"""What the hub judges the team's plans on: their motion between the samples, and the final check.

In continuous mode (DESIGN.md §7) every plan's motion over a step is the
Bezier curve of its control points (flat unicycle: ``p_k``, ``p_k + dt/2 v_k``,
``p_{k+1}``) or the straight segment (any other model); the hub's valuation and
collision search read those control points, and its last word on a cycle is
:func:`final_check` on the dense joint motion (``DENSE_PER_STEP`` samples per
step): the group spec at margin rho and the planned separation between every pair.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from hub.broadphase import point_pairs
from spec.geometry import Polytope
from spec.messages import PlanReport
from spec.semantics import critical, robustness
from spec.semantics.dense import DENSE_PER_STEP, QUADRATIC_MODELS, control_points, curve_samples, scaled_formula

#: the final check's tolerance on robustness (LP feasibility tolerances are ~1e-7)
TOLERANCE = 1e-5


def plan_hulls(config: Any, reports: Mapping[str, PlanReport]) -> dict[str, np.ndarray] | None:
    """Continuous mode: the control points ``(H, m, ny)`` of every step's curve of each plan (else None)."""
    if not config.continuous:
        return None
    if config.model not in QUADRATIC_MODELS:  # the straight segments between the output samples
        return {a: np.stack([r.outputs[:-1], r.outputs[1:]], axis=1) for a, r in reports.items()}
    return {a: control_points(r.states, config.dt, config.model, r.outputs.shape[1]) for a, r in reports.items()}


def dense_plans(config: Any, reports: Mapping[str, PlanReport]) -> dict[str, np.ndarray] | None:
    """Continuous mode: each plan's motion, ``DENSE_PER_STEP`` samples per step (else None)."""
    hulls = plan_hulls(config, reports)
    return None if hulls is None else {a: curve_samples(h, DENSE_PER_STEP) for a, h in hulls.items()}


def final_check(config: Any, regions: Mapping[str, Polytope], reports: Mapping[str, PlanReport],
                step: int) -> str | None:
    """None when the plans pass; else one sentence saying what failed, who and when.

    The group spec holds with margin rho on the dense joint motion (continuous)
    or on the samples (sampled); the executed past and the step from the
    measured state count at margin 0. No two robots come closer than the
    planned separation (``config.separation``: the safety radius plus two tube bounds) at any dense
    sample from the next step on.
    """
    dense = dense_plans(config, reports)
    per_step = DENSE_PER_STEP if dense is not None else 1
    motion = dense if dense is not None else {a: r.outputs for a, r in reports.items()}
    # decided: the past and the step from the measured state -- in realtime the plans start one step
    # later (delay compensation), and that step is decided too, as the planner's own final check says
    start = min((r.from_step for r in reports.values()), default=step)
    first = (max(step, start) + 1) * per_step if step > 0 else 0
    formula = config.group_formula
    if formula is not None:
        margin = np.full(len(next(iter(motion.values()))), config.rho)
        margin[:first] = 0.0
        judged = scaled_formula(formula, per_step) if per_step > 1 else formula
        if robustness(judged, motion, regions, margin, grid=per_step) < -TOLERANCE:
            crit = critical(judged, motion, regions, margin, grid=per_step)
            where = ""
            if crit.leaf is not None:
                who = f"agent {crit.leaf.agent} " if crit.leaf.agent is not None else ""
                verb = "outside" if crit.leaf.negated else "inside"
                where = f": {who}{verb} {crit.leaf.prop} at {crit.leaf.step * config.dt / per_step:.2f} s"
            return (f"the group plan fails the final check: the group spec holds with margin "
                    f"{crit.value + config.rho:.3g} < rho = {config.rho:g}{where}")
    radius = config.separation
    agents = [x for x in config.agents if x in motion]
    if len(agents) < 2 or len(next(iter(motion.values()))) <= first:
        return None
    i, j, k, gaps = point_pairs(motion, agents, radius - 1e-6, first)  # the broad phase: close pairs only
    if len(gaps):
        worst = min(range(len(gaps)), key=lambda p: (i[p], j[p], gaps[p]))  # the first pair, its closest sample
        a, b, at_sample = agents[i[worst]], agents[j[worst]], first + int(k[worst])
        at = motion[a][at_sample]
        return (f"the group plan fails the final check: agents {a} and {b} come {gaps[worst]:.3f} m apart "
                f"(planned separation {radius:.3g} m: safety radius plus two tube bounds) "
                f"at {at_sample * config.dt / per_step:.2f} s "
                f"near ({at[0]:.2f}, {at[1]:.2f})")
    return None
