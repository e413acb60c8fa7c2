"""MTL constraints at one step, and their rows (GetMTLconstraints, Alg. 6).

A :class:`Requirement` says "at step k, ``S x_k`` is inside (reach) / outside
(avoid) the polytope ``{z : N z <= c}``", where ``S`` selects the outputs
(``S = C``) or, for the non-holonomic guard, the velocities, and ``(N, c)``
already carries the margin (``c = b - rho`` to reach, ``c = b + rho`` to avoid).

Encodings, all on a :class:`~agent.program.TrajectoryProgram`:

* reach: ``N S x_k <= c`` (rows only);
* avoid with one chosen face i: ``n_i S x_k >= c_i`` (one row);
* avoid with binaries (eq. 4.4 with ``w = 1 - z``): ``n_i S x_k - M_i w_i >= c_i - M_i``,
  ``sum_i w_i >= g`` (``g = 1``, or an indicator of the full encoding), where
  ``M_i = c_i - min n_i S x_k`` over the reachable box of step k: tight, per face and step;
* elastic (eq. 4.5-4.6): the same with ``+- e`` on every row, ``e >= 0`` costed 1.
"""
from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np

from agent.backend import Rows
from agent.program import TrajectoryProgram
from spec.errors import GeometryError

REACH, AVOID = "reach", "avoid"
SPEC, HUB, GUARD = "spec", "hub", "guard"


@dataclass(frozen=True, eq=False)
class Requirement:
    """One constraint at one step, named in spec terms by ``label``."""

    key: Hashable
    kind: str
    step: int
    normals: np.ndarray
    offsets: np.ndarray
    selector: np.ndarray
    label: str
    source: str

    @property
    def faces(self) -> int:
        return len(self.offsets)

    def margins(self, states: np.ndarray, step: int | None = None) -> np.ndarray:
        """``c - N S x_k`` per face at this step (or ``step``) of a state trajectory
        (>= 0: inside that face's halfspace)."""
        return self.offsets - self.normals @ (self.selector @ states[self.step if step is None else step])

    def best_face(self, states: np.ndarray, step: int | None = None) -> int:
        """The face the trajectory is farthest outside of at this step (or ``step``):
        the natural side to stay out on."""
        return int(np.argmin(self.margins(states, step)))


def seconds(step: int, dt: float) -> str:
    """``"3.0 s"``: a step as a time, one decimal at least."""
    text = f"{step * dt:.3f}".rstrip("0")
    return text + "0 s" if text.endswith(".") else text + " s"


def big_m(program: TrajectoryProgram, req: Requirement) -> np.ndarray:
    """Per-face ``M_i = c_i - min n_i S x_k`` (avoid: the row holds for any reachable x_k when relaxed)."""
    low, _ = program.range_on(req.step, req.selector, req.normals)
    m = np.maximum(req.offsets - low, 0.0)
    if not np.all(np.isfinite(m)):
        raise GeometryError(
            f"cannot encode '{req.label}': the state at step {req.step} is unbounded in that direction; "
            "give the dynamics finite state bounds or a workspace"
        )
    return m


def possible_faces(program: TrajectoryProgram, req: Requirement) -> list[int]:
    """Faces whose outer halfspace ``n_i S x_k >= c_i`` meets the reachable box of step k."""
    _, high = program.range_on(req.step, req.selector, req.normals)
    return [i for i in range(req.faces) if high[i] >= req.offsets[i] - 1e-9]


def add_reach(program: TrajectoryProgram, req: Requirement) -> None:
    """``N S x_k <= c``."""
    program.model.add_rows(program.rows_on(req.step, req.selector, req.normals,
                                           np.full(req.faces, -math.inf), req.offsets))


def face_row(program: TrajectoryProgram, req: Requirement, face: int) -> Rows:
    """``n_i S x_k >= c_i``: outside through face i."""
    return program.rows_on(req.step, req.selector, req.normals[face:face + 1],
                           req.offsets[face:face + 1], np.array([math.inf]))


def add_face(program: TrajectoryProgram, req: Requirement, face: int) -> None:
    program.model.add_rows(face_row(program, req, face))


def change_face(program: TrajectoryProgram, req: Requirement, row: int, old: int, new: int) -> None:
    """Turn the face row of ``req`` at model row ``row`` from face ``old`` to face ``new``, in place."""
    program.model.change_row(row, face_row(program, req, old).index, face_row(program, req, new))


def add_avoid_binaries(program: TrajectoryProgram, req: Requirement, indicator: int | None = None,
                       elastic: int | None = None) -> np.ndarray:
    """Face binaries ``w``: ``n_i S x_k - M_i w_i (+ e) >= c_i - M_i``, ``sum w >= 1`` (or ``>= g``).

    Faces that no reachable state can use get ``w_i = 0`` (unless elastic: the stretch may need them).
    Returns the columns of ``w``.
    """
    model = program.model
    m = big_m(program, req)
    usable = np.ones(req.faces)
    if elastic is None:
        usable[:] = 0.0
        usable[possible_faces(program, req)] = 1.0
    w = model.add_columns(np.zeros(req.faces), usable, np.zeros(req.faces), integer=True)
    rows = program.rows_on(req.step, req.selector, req.normals, req.offsets - m, np.full(req.faces, math.inf))
    extra_cols = [w]
    extra_vals = [-m]
    if elastic is not None:
        extra_cols.append(np.full(req.faces, elastic))
        extra_vals.append(np.ones(req.faces))
    model.add_rows(_append_columns(rows, extra_cols, extra_vals))
    if indicator is None:
        model.add_rows(Rows(np.array([1.0]), np.array([math.inf]), np.array([0], np.int32), w, np.ones(req.faces)))
    else:
        index = np.append(w, indicator).astype(np.int32)
        value = np.append(np.ones(req.faces), -1.0)
        model.add_rows(Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32), index, value))
    return w


def add_soft_reach(program: TrajectoryProgram, req: Requirement, indicator: int) -> None:
    """``g = 1  =>  N S x_k <= c``: ``n_i S x_k + M_i g <= c_i + M_i``, ``M_i = max n_i S x_k - c_i``."""
    _, high = program.range_on(req.step, req.selector, req.normals)
    m = np.maximum(high - req.offsets, 0.0)
    if not np.all(np.isfinite(m)):
        raise GeometryError(
            f"cannot encode '{req.label}' under a disjunction: the state at step {req.step} is unbounded; "
            "give the dynamics finite state bounds or a workspace"
        )
    rows = program.rows_on(req.step, req.selector, req.normals, np.full(req.faces, -math.inf), req.offsets + m)
    program.model.add_rows(_append_columns(rows, [np.full(req.faces, indicator)], [m]))


def add_elastic_reach(program: TrajectoryProgram, req: Requirement, elastic: int) -> None:
    """``N S x_k - e <= c`` (eq. 4.5)."""
    rows = program.rows_on(req.step, req.selector, req.normals, np.full(req.faces, -math.inf), req.offsets)
    program.model.add_rows(_append_columns(rows, [np.full(req.faces, elastic)], [-np.ones(req.faces)]))


def _append_columns(rows: Rows, cols: list[np.ndarray], vals: list[np.ndarray]) -> Rows:
    """``rows`` with one more coefficient per row and per (cols[j][i], vals[j][i]) pair."""
    ends = np.append(rows.starts[1:], len(rows.index))
    index = [np.concatenate([rows.index[rows.starts[i]:ends[i]], [c[i] for c in cols]]) for i in range(rows.count)]
    value = [np.concatenate([rows.value[rows.starts[i]:ends[i]], [v[i] for v in vals]]) for i in range(rows.count)]
    starts = np.concatenate([[0], np.cumsum([len(a) for a in index])[:-1]])
    return Rows(rows.lower, rows.upper, starts.astype(np.int32),
                np.concatenate(index).astype(np.int32), np.concatenate(value))
