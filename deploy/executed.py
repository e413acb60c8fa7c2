"""What each robot did, as the run record writes it: step-aligned lists, the dense path, the tracking numbers.

Per agent (``H`` steps, ``n`` physics sub-steps per step):

* ``states`` (H+1), ``outputs`` (H+1) and ``inputs`` (H) indexed by step, ``null``
  where a step has no value (no state arrived, or the agent sent no control:
  it was dead or had not joined); ``driven_steps``: the steps whose input the
  agent sent;
* ``dense = {"per_step": n, "outputs": [[x, y], ...]}``: the executed motion
  at every physics sub-step, sample ``j`` at time ``j dt / n`` (``H n + 1``
  samples; ``null`` where the environment reported nothing);
* ``tracking``: ``max_deviation_m``, the largest distance between the executed
  path and the tracked plan's continuous curve over the steps whose plan is
  known, against ``bound_m`` (the tube bound delta of
  :func:`spec.tube.tube_bound`); ``max_drift`` = ``max_k psi(x_{k+1} -
  A x_k - B u_k)`` against its assumed bound ``drift_bound`` (``drift_within_assumption``:
  whether the tube bound's assumption held in this run).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from spec.dynamics import Dynamics
from spec.semantics.dense import dense_outputs
from spec.tube import TubeBound

Path = Sequence[tuple[float, float]]


def aligned(values: Mapping[int, np.ndarray], length: int) -> list[list[float] | None]:
    """``[values[k] or None for k in 0..length-1]`` as plain lists."""
    return [None if values.get(k) is None else np.asarray(values[k], float).tolist() for k in range(length)]


def dense_path(states: Mapping[int, np.ndarray], paths: Mapping[int, Path], horizon: int, per_step: int,
               C: np.ndarray) -> list[list[float] | None]:
    """Sample 0 = the position at step 0, then per step k >= 1 the ``per_step`` sub-step positions ending at k."""
    first = states.get(0)
    out: list[list[float] | None] = [None if first is None else (C @ first).tolist()]
    for k in range(1, horizon + 1):
        path = paths.get(k)
        if path is not None and len(path) == per_step:
            out.extend([float(x), float(y)] for x, y in path)
        else:
            out.extend([None] * per_step)
    return out


def max_deviation(paths: Mapping[int, Path], nominal: Mapping[int, np.ndarray], dt: float,
                  per_step: int) -> tuple[float | None, int | None]:
    """Largest distance of the executed sub-step positions of step k from the nominal curve of step k
    (quadratic Bezier of the tracked plan's states k, k+1), over the steps where both are known; and its step."""
    worst, where = None, None
    for k, pair in nominal.items():
        path = paths.get(k + 1)
        if path is None or len(path) != per_step:
            continue
        curve = dense_outputs(pair, dt, per_step)[1:]
        distance = float(np.max(np.linalg.norm(np.asarray(path, float) - curve, axis=1)))
        if worst is None or distance > worst:
            worst, where = distance, k
    return worst, where


def max_drift(states: Mapping[int, np.ndarray], inputs: Mapping[int, np.ndarray], dynamics: Dynamics,
              P: np.ndarray) -> float | None:
    """``max_k psi(x_{k+1} - A x_k - B u_k)`` over the steps with both states and the input."""
    drifts = []
    for k, u in inputs.items():
        if k in states and k + 1 in states:
            w = states[k + 1] - dynamics.A @ states[k] - dynamics.B @ u
            drifts.append(float(np.sqrt(max(0.0, w @ P @ w))))
    return max(drifts) if drifts else None


def tracking_entry(paths: Mapping[int, Path], nominal: Mapping[int, np.ndarray], states: Mapping[int, np.ndarray],
                   inputs: Mapping[int, np.ndarray], dynamics: Dynamics, P: np.ndarray, bound: TubeBound,
                   dt: float, per_step: int) -> dict[str, Any]:
    deviation, step = max_deviation(paths, nominal, dt, per_step)
    drift = max_drift(states, inputs, dynamics, P)
    return {"max_deviation_m": deviation, "max_deviation_step": step, "bound_m": bound.delta,
            "within_bound": None if deviation is None else deviation <= bound.delta,
            "max_drift": drift, "drift_bound": bound.drift,
            "drift_within_assumption": None if drift is None else drift <= bound.drift,
            "steps_compared": len(nominal)}
