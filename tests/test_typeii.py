"""Type II ranking in the semantics the hub coordinates in: continuous (default) or sampled."""
import numpy as np

from hub.typeii import assignment_cost, cost_matrix, instances, ranked_assignments
from spec.geometry import Polytope
from spec.mtl import compile_spec
from spec.templates import classify_group

REGIONS = {"wp1": Polytope.box([0.0, 0.0], [1.0, 1.0])}
FAR = (9.0, 9.0)


def _hull(outputs: np.ndarray, bulge: dict[int, tuple[float, float]]) -> np.ndarray:
    """Control points ``(H, 3, 2)`` of each step's curve: straight (the middle point halfway) unless ``bulge``
    gives step k's middle control point."""
    middle = 0.5 * (outputs[:-1] + outputs[1:])
    for k, point in bulge.items():
        middle[k] = point
    return np.stack([outputs[:-1], middle, outputs[1:]], axis=1)


def test_type_ii_ranking_prices_the_motion_between_the_samples():
    """Agent 1 is deep in wp1 at the samples 2 and 3 but its curve between them leaves wp1 (through
    y = 2.5); agent 2 stays inside, shallower.  ``G[0,1] wp1`` in continuous time needs the whole step:
    only agent 2 holds it, so it is the cheaper one; on the samples alone agent 1 looks better."""
    template = classify_group(compile_spec("F[0,4] G[0,1] wp1", 1.0, REGIONS, None))
    deep = np.array([FAR, FAR, (0.5, 0.5), (0.5, 0.5), FAR, FAR])
    shallow = np.tile([0.8, 0.5], (6, 1))
    outputs = {"1": deep, "2": shallow}
    hulls = {"1": _hull(deep, {2: (0.5, 2.5)}), "2": _hull(shallow, {})}
    agents = ("1", "2")
    (instance,) = instances(template)
    sampled = cost_matrix(instance, agents, outputs, {}, REGIONS)
    continuous = cost_matrix(instance, agents, outputs, {}, REGIONS, hulls)
    assert sampled[0, 0] < sampled[0, 1] < 0  # samples only: agent 1 (depth 0.5) beats agent 2 (depth 0.2)
    assert continuous[0, 1] < 0 < continuous[0, 0]  # continuous: agent 1 leaves wp1 between its samples
    assert next(ranked_assignments(template, agents, outputs, {}, REGIONS))[1] == (("1",),)
    assert next(ranked_assignments(template, agents, outputs, {}, REGIONS, hulls))[1] == (("2",),)
    assert assignment_cost(template, (("2",),), agents, outputs, {}, REGIONS, hulls) == continuous[0, 1]
