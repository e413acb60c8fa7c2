"""The whole critical path of a valuation, not just its end (fast mode's lookahead).

The engine is :mod:`spec.semantics.engine` (the same recursion as
``spec.semantics.robustness``, sampled or continuous); this module names what
the planner uses of it:

* the **obligations** of the chosen branch: every leaf on the critical leaf's
  proposition that the sub-formula right below the deepest disjunction on the
  path (``|``, ``F``, ``U``; the root if there is none) requires through ``&``
  and ``G`` alone. Any trajectory that satisfies that branch meets them all,
  so adding the violated ones together cuts off nothing that branch allows;
* the **alternatives**: at every disjunction on the path, the critical leaf of
  each branch not taken, with its value, so both sides of a critical
  disjunction can be weighed instead of committing blindly.
"""
from spec.semantics.engine import Alternative, CriticalPath, LeafFunction, critical_path, root_value

__all__ = ["Alternative", "CriticalPath", "LeafFunction", "critical_path", "root_value"]
