"""The dynamics part of every planning MILP (C_sys of Algorithm 5).

Columns: states ``x_0..x_H`` (``x_0`` fixed to the start), and each input
split into its positive and negative parts ``u_k = p_k - n_k`` with
``p, n >= 0``, so the L1 cost ``J = sum_k ||diag(R) u_k||_1 = sum_k R (p_k + n_k)``
(eq. 4.12-4.14: the parts are the slacks ``s = p + n >= |u|``, exact at the optimum).
Rows: ``x_{k+1} - A x_k - B (p_k - n_k) = 0`` for ``k = 0..H-1``.

:func:`reachable_boxes` bounds every state by interval arithmetic from the
start, the input box and the state box; the big-M of every face comes from
these boxes, per step, never from a magic number.
"""
from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from agent.backend import LinearModel, Rows, Solution
from spec.dynamics import Dynamics, state_limits
from spec.errors import UsageError
from spec.geometry import Polytope


def interval_map(matrix: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tight bounds of ``matrix @ x`` over the box ``lo <= x <= hi`` (``0 * inf = 0``)."""
    matrix = np.atleast_2d(matrix)
    if np.isfinite(lo).all() and np.isfinite(hi).all():
        positive, negative = np.maximum(matrix, 0.0), np.minimum(matrix, 0.0)
        return positive @ lo + negative @ hi, positive @ hi + negative @ lo
    with np.errstate(invalid="ignore"):
        at_lo = np.where(matrix == 0.0, 0.0, matrix * lo)
        at_hi = np.where(matrix == 0.0, 0.0, matrix * hi)
    return np.minimum(at_lo, at_hi).sum(axis=1), np.maximum(at_lo, at_hi).sum(axis=1)


def _is_box_on_states(workspace: Polytope, C: np.ndarray) -> bool:
    """True when the workspace is an axis box and every output is one state: then it is column bounds."""
    unit_rows = all(np.count_nonzero(row) == 1 and abs(row[np.flatnonzero(row)[0]]) == 1.0 for row in workspace.A)
    selectors = all(np.count_nonzero(row) == 1 and row[np.flatnonzero(row)[0]] == 1.0 for row in C)
    return unit_rows and selectors and len(workspace.b) == 2 * C.shape[0]


def reachable_boxes(dynamics: Dynamics, start: np.ndarray, steps: int,
                    limits: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``lo[k] <= x_k <= hi[k]`` containing every reachable state, ``k = 0..steps``.

    ``X_0 = {start}``, ``X_{k+1} = (A X_k ⊕ B U) ∩ limits`` in interval arithmetic
    (``limits`` defaults to ``[x_min, x_max]``).
    """
    x_min, x_max = (dynamics.x_min, dynamics.x_max) if limits is None else limits
    nx = dynamics.nx
    lo = np.empty((steps + 1, nx))
    hi = np.empty((steps + 1, nx))
    lo[0] = hi[0] = np.asarray(start, float)
    u_lo, u_hi = interval_map(dynamics.B, dynamics.u_min, dynamics.u_max)
    positive, negative = np.maximum(dynamics.A, 0.0), np.minimum(dynamics.A, 0.0)
    if np.isfinite(lo[0]).all() and np.isfinite(u_lo).all() and np.isfinite(u_hi).all():
        # every box stays finite: one step is z' = max(M z + c, floor) on z = [lo, -hi]
        step = np.block([[positive, -negative], [-negative, positive]])
        shift = np.concatenate([u_lo, -u_hi])
        floor = np.concatenate([x_min, -np.asarray(x_max, float)])
        z = np.concatenate([lo[0], -hi[0]])
        boxes = np.empty((steps + 1, 2 * nx))
        boxes[0] = z
        for k in range(steps):
            z = np.maximum(step @ z + shift, floor, out=boxes[k + 1])
        return boxes[:, :nx], -boxes[:, nx:]
    for k in range(steps):
        if np.isfinite(lo[k]).all() and np.isfinite(hi[k]).all():
            x_lo, x_hi = positive @ lo[k] + negative @ hi[k], positive @ hi[k] + negative @ lo[k]
        else:
            x_lo, x_hi = interval_map(dynamics.A, lo[k], hi[k])
        np.maximum(x_lo + u_lo, x_min, out=lo[k + 1])
        np.minimum(x_hi + u_hi, x_max, out=hi[k + 1])
    return lo, hi


def check_start_and_weights(dynamics: Dynamics, start: np.ndarray,
                            cost_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The start state (nx finite numbers) and cost weights (nu finite numbers >= 0), or a clear error."""
    weights = np.asarray(cost_weights, float).reshape(-1)
    if weights.shape != (dynamics.nu,) or np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise UsageError("planner", "cost_weights", f"must be {dynamics.nu} finite non-negative numbers, "
                                                       f"got {np.asarray(cost_weights).tolist()!r}")
    start = np.asarray(start, float).reshape(-1)
    if start.shape != (dynamics.nx,) or not np.all(np.isfinite(start)):
        raise UsageError("planner", "start", f"the start state must be {dynamics.nx} finite numbers, "
                                                f"got {start.tolist()!r}")
    return start, weights


@dataclass(frozen=True)
class ProgramLayout:
    """The part of a :class:`TrajectoryProgram` fixed by its inputs: column bounds and costs (states
    ``x_0..x_H``, then the input parts ``p``, then ``n``, numbered from ``first_col``), the rows of the
    dynamics and of the workspace, and the reachable boxes. Read-only: programs share it."""

    limits: tuple[np.ndarray, np.ndarray]
    col_lo: np.ndarray
    col_hi: np.ndarray
    cost: np.ndarray
    dynamics_rows: Rows
    workspace_rows: Rows | None
    box_lo: np.ndarray
    box_hi: np.ndarray
    boxes_finite: bool


#: layouts of recent programs, by the bytes of everything they depend on (re-plans and branches of one
#: problem, and every fresh planner on the same scene, build the same one)
_LAYOUTS: OrderedDict[bytes, ProgramLayout] = OrderedDict()
_LAYOUTS_KEPT = 32


def program_layout(dynamics: Dynamics, start: np.ndarray, horizon: int, weights: np.ndarray,
                   workspace: Polytope | None, first_col: int = 0) -> ProgramLayout:
    """The layout of a program on a model whose columns start at ``first_col`` (cached by value)."""
    parts = [dynamics.A, dynamics.B, dynamics.C, dynamics.u_min, dynamics.u_max, dynamics.x_min, dynamics.x_max,
             start, weights] + ([] if workspace is None else [workspace.A, workspace.b])
    key = repr((horizon, first_col, workspace is None, [np.shape(a) for a in parts])).encode() + b"".join(
        np.ascontiguousarray(a, dtype=float).tobytes() for a in parts)
    layout = _LAYOUTS.get(key)
    if layout is None:
        layout = _build_layout(dynamics, start, horizon, weights, workspace, first_col)
        _LAYOUTS[key] = layout
        if len(_LAYOUTS) > _LAYOUTS_KEPT:
            _LAYOUTS.popitem(last=False)
    else:
        _LAYOUTS.move_to_end(key)
    return layout


def _build_layout(dynamics: Dynamics, start: np.ndarray, H: int, weights: np.ndarray, workspace: Polytope | None,
                  first_col: int) -> ProgramLayout:
    d, nx, nu = dynamics, dynamics.nx, dynamics.nu
    limits = state_limits(dynamics, workspace)
    as_bounds = workspace is not None and _is_box_on_states(workspace, dynamics.C)
    x_lo = np.tile(limits[0] if as_bounds else dynamics.x_min, H + 1)
    x_hi = np.tile(limits[1] if as_bounds else dynamics.x_max, H + 1)
    x_lo[:nx] = x_hi[:nx] = start
    pos_lo, pos_hi = np.maximum(dynamics.u_min, 0.0), np.maximum(dynamics.u_max, 0.0)
    neg_lo, neg_hi = np.maximum(-dynamics.u_max, 0.0), np.maximum(-dynamics.u_min, 0.0)
    input_cost = np.tile(weights, H)
    cost = np.concatenate([np.zeros(len(x_lo)), input_cost, input_cost])
    col_lo = np.concatenate([x_lo, np.tile(pos_lo, H), np.tile(neg_lo, H)])
    col_hi = np.concatenate([x_hi, np.tile(pos_hi, H), np.tile(neg_hi, H)])
    n_x, n_u = (H + 1) * nx, H * nu
    x_cols = np.arange(first_col, first_col + n_x).reshape(H + 1, nx)
    p_cols = np.arange(first_col + n_x, first_col + n_x + n_u).reshape(H, nu)
    n_cols = p_cols + n_u
    # x_{k+1} - A x_k - B p_k + B n_k = 0 for k = 0..H-1
    pattern = np.hstack([np.eye(nx), -d.A, -d.B, d.B])
    columns = np.repeat(np.hstack([x_cols[1:], x_cols[:-1], p_cols, n_cols]), nx, axis=0)
    dynamics_rows = Rows.from_dense(np.tile(pattern, (H, 1)), columns, np.zeros(H * nx), np.zeros(H * nx))
    workspace_rows = None
    if workspace is not None and not as_bounds:
        f = len(workspace.b)
        normals = workspace.A @ dynamics.C
        workspace_rows = Rows.stack([Rows.from_dense(normals, x_cols[k], np.full(f, -math.inf), workspace.b)
                                     for k in range(1, H + 1)])
    box_lo, box_hi = reachable_boxes(dynamics, start, H, limits)
    arrays = [*limits, col_lo, col_hi, cost, box_lo, box_hi, *vars(dynamics_rows).values()]
    if workspace_rows is not None:
        arrays += list(vars(workspace_rows).values())
    for array in arrays:
        array.flags.writeable = False
    finite = bool(np.isfinite(box_lo).all() and np.isfinite(box_hi).all())
    return ProgramLayout(limits, col_lo, col_hi, cost, dynamics_rows, workspace_rows, box_lo, box_hi, finite)


class TrajectoryProgram:
    """min J(u) subject to the dynamics from ``x_0 = start`` (and the workspace), on a model.

    Also the map from "a linear function of y_k (or of x_k)" to model rows.
    """

    def __init__(self, model: LinearModel, dynamics: Dynamics, start: np.ndarray, horizon: int,
                 cost_weights: np.ndarray, workspace: Polytope | None = None) -> None:
        self.model = model
        self.dynamics = dynamics
        self.horizon = H = int(horizon)
        nx, nu = dynamics.nx, dynamics.nu
        start, weights = check_start_and_weights(dynamics, start, cost_weights)
        self.start = start
        self.weights = weights
        self.workspace = workspace
        layout = program_layout(dynamics, start, H, weights, workspace, model.num_cols)
        self.limits = layout.limits
        cols = model.add_columns(layout.col_lo, layout.col_hi, layout.cost)
        self.cost = layout.cost.copy()  # freeze() zeroes the costs of the past inputs
        n_x, n_u = (H + 1) * nx, H * nu
        self.x_cols = cols[:n_x].reshape(H + 1, nx)
        self.x_col_lists: list[list[int]] = self.x_cols.tolist()
        self.p_cols = cols[n_x:n_x + n_u].reshape(H, nu)
        self.n_cols = cols[n_x + n_u:].reshape(H, nu)
        self.dynamics_rows = model.add_rows(layout.dynamics_rows)
        self.workspace_rows = np.zeros((0, 0), dtype=np.int32)
        if layout.workspace_rows is not None:
            assert workspace is not None, "workspace rows come from a workspace"
            self.workspace_rows = model.add_rows(layout.workspace_rows).reshape(H, len(workspace.b))
        self.frozen_until = 0
        self.box_lo, self.box_hi = layout.box_lo, layout.box_hi
        self.boxes_finite = layout.boxes_finite
        #: per requirement, what only depends on it and this program (rows of a face, reachable ranges)
        self.cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
        #: the LP optimum with no avoid rows, keyed by the requirements held then (reach and the like): the
        #: relaxation that the face tree (agent.face_bound) starts from, solved by the search already
        self.relaxation: tuple[frozenset, Solution] | None = None

    def freeze(self, step: int, executed: np.ndarray, inputs: np.ndarray) -> None:
        """Fix the executed past ``x_0..x_step`` and the inputs before it (Alg. 10).

        The transitions and workspace rows inside the past are dropped (the
        executed states come from the robot, not from the model), the past
        inputs cost nothing more, and the reachable boxes restart from ``x_step``.
        """
        d = self.dynamics
        past = self.x_cols[: step + 1].reshape(-1)
        self.model.set_col_bounds(past, executed.reshape(-1), executed.reshape(-1))
        free = np.concatenate([self.dynamics_rows[: step * d.nx], self.workspace_rows[:step].reshape(-1)])
        self.model.set_row_bounds(free, np.full(len(free), -math.inf), np.full(len(free), math.inf))
        p, n = np.maximum(inputs[:step], 0.0), np.maximum(-inputs[:step], 0.0)
        past_p, past_n = self.p_cols[:step].reshape(-1), self.n_cols[:step].reshape(-1)
        self.model.set_col_bounds(past_p, p.reshape(-1), p.reshape(-1))
        self.model.set_col_bounds(past_n, n.reshape(-1), n.reshape(-1))
        self.cost[past_p] = 0.0
        self.cost[past_n] = 0.0
        self.model.set_objective(np.concatenate([self.cost, np.zeros(self.model.num_cols - len(self.cost))]))
        self.frozen_until = step
        self.start = executed[-1]
        lo, hi = reachable_boxes(d, executed[-1], self.horizon - step, self.limits)
        self.box_lo = np.vstack([executed[:-1], lo])
        self.box_hi = np.vstack([executed[:-1], hi])
        self.boxes_finite = bool(np.isfinite(self.box_lo).all() and np.isfinite(self.box_hi).all())
        self.cache.clear()
        self.relaxation = None

    def start_coasting(self) -> bool:
        """The next LP solve starts from the basis of the coasting plan: the free states basic (the
        transitions from the current step on determine them), every input at 0, the other rows' slacks
        basic. It is dual feasible (zero duals, input costs >= 0), so the dual simplex only repairs the
        rows the coasting plan breaks: 5 iterations instead of 90 for phi1's first LP at H = 20, 3
        instead of 169 at H = 40. False when the back end takes no basis."""
        basic_rows = np.ones(self.model.num_rows, dtype=bool)
        basic_rows[self.dynamics_rows[self.frozen_until * self.dynamics.nx:]] = False  # the transitions from now on
        return self.model.set_basis(self.x_cols[self.frozen_until + 1:].reshape(-1), np.flatnonzero(basic_rows))

    def bound_states_by_boxes(self) -> None:
        """Bound the states of the free steps by their reachable boxes (widened by 1e-9 relative): the
        dynamics imply these bounds, the solver's presolve cannot derive them. Not when a box is empty
        (an executed state beyond the state limits): the model stays as it is."""
        free = slice(self.frozen_until + 1, self.horizon + 1)
        cols = self.x_cols[free].reshape(-1)
        if not self.boxes_finite or len(cols) == 0:
            return
        lo, hi = self.box_lo[free].reshape(-1), self.box_hi[free].reshape(-1)
        if np.any(lo > hi):
            return
        slack = 1e-9 * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        self.model.set_col_bounds(cols, lo - slack, hi + slack)

    def rows_on(self, k: int, selector: np.ndarray, normals: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> Rows:
        """Rows ``lower <= normals @ selector @ x_k <= upper``."""
        return Rows.from_dense(np.asarray(normals) @ selector, self.x_cols[k], lower, upper)

    def range_on(self, k: int, selector: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``normals @ selector @ x_k`` over the reachable box of step k."""
        return interval_map(np.asarray(normals) @ selector, self.box_lo[k], self.box_hi[k])

    def coast(self) -> np.ndarray | None:
        """The model's column vector for zero input from the current state, if that stays in bounds."""
        d = self.dynamics
        if self.frozen_until > 0:
            return None
        states = np.empty((self.horizon + 1, d.nx))
        states[0] = self.start
        for k in range(self.horizon):
            states[k + 1] = d.A @ states[k]
        lo, hi = self.limits
        inside = np.all(states[1:] >= lo - 1e-9) and np.all(states[1:] <= hi + 1e-9)
        if not inside or np.any(d.u_min > 0) or np.any(d.u_max < 0):
            return None
        if self.workspace is not None and not np.all(self.workspace.contains(states[1:] @ d.C.T, tol=1e-9)):
            return None
        x = np.zeros(self.model.num_cols)
        x[self.x_cols] = states
        return x

    def states(self, x: np.ndarray) -> np.ndarray:
        return x[self.x_cols]

    def inputs(self, x: np.ndarray) -> np.ndarray:
        return x[self.p_cols] - x[self.n_cols]

    def outputs(self, x: np.ndarray) -> np.ndarray:
        return self.states(x) @ self.dynamics.C.T

    def input_cost(self, x: np.ndarray) -> float:
        """``J`` of the whole horizon, past inputs included."""
        return float(np.sum(np.abs(self.inputs(x)) * self.weights))
