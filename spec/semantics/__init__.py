"""Semantics of MTL on sampled trajectories: robust (with critical pair), valuation with memory, boolean;
continuous time between the samples through the control points of each step's curve (``hull``)."""
from spec.semantics.boolean import holds
from spec.semantics.engine import Leaf
from spec.semantics.robustness import (
    Critical,
    RegionHistory,
    critical,
    critical_over_time,
    evaluate,
    robustness,
    robustness_signal,
    step_gaps,
    trajectory_leaves,
    valuation,
)

__all__ = [
    "Critical", "Leaf", "RegionHistory", "critical", "critical_over_time", "evaluate", "holds", "robustness",
    "robustness_signal", "step_gaps", "trajectory_leaves", "valuation",
]
