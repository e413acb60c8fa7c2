"""Semantics of MTL on sampled trajectories: robust (with critical pair), valuation with memory, boolean."""
from spec.semantics.boolean import holds
from spec.semantics.robustness import (
    Critical, Leaf, RegionHistory, critical, critical_over_time, evaluate, robustness, robustness_signal, step_gaps, trajectory_leaves, valuation,
)

__all__ = [
    "Critical", "Leaf", "RegionHistory", "critical", "critical_over_time", "evaluate", "holds", "robustness", "robustness_signal", "step_gaps",
    "trajectory_leaves", "valuation",
]
