"""MTL constraints at one step or over one step's motion, and their rows (GetMTLconstraints, Alg. 6).

A :class:`Requirement` says "``S_m x_{k_m}`` is inside (reach) / outside
(avoid) the polytope ``{z : N z <= c + d_m}`` for every point m", where a
point is a (step, selector, offset shift) triple: ``S = C`` and one point for
a sample constraint; for a segment constraint (DESIGN.md §7) the control
points of the step's curve -- flat unicycle ``C x_k``, ``(C + dt/2 [0 I]) x_k``,
``C x_{k+1}``; otherwise ``C x_k``, ``C x_{k+1}`` -- and, for separation from
another robot, shifts ``d_m`` that follow that robot's control points. ``S`` may
also select the velocities (the non-holonomic guard). ``(N, c)`` already carries
the margin (``c = b - rho`` to reach, ``c = b + rho`` to avoid).

Encodings, all on a :class:`~agent.program.TrajectoryProgram` (one row per point and face):

* reach: ``N S_m x <= c + d_m`` (rows only);
* avoid with one chosen face i: ``n_i S_m x >= c_i + d_mi`` for every m: one face serves all points;
* avoid with binaries (eq. 4.4 with ``w = 1 - z``): ``n_i S_m x - M_i w_i >= c_i + d_mi - M_i``,
  ``sum_i w_i >= g`` (``g = 1``, or an indicator of the full encoding), where
  ``M_i = max_m (c_i + d_mi - min n_i S_m x)`` over the reachable boxes: tight, per face and step;
* elastic (eq. 4.5-4.6): the same with ``+- e`` on every row, ``e >= 0`` costed 1.
"""
from __future__ import annotations

import math
import weakref
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from typing import NamedTuple

import numpy as np

from agent.backend import Rows
from agent.program import TrajectoryProgram, interval_map
from spec.dynamics import Dynamics
from spec.errors import GeometryError
from spec.semantics import Leaf


class Kind(StrEnum):
    """Inside the polytope (reach) or outside it (avoid)."""

    REACH = "reach"
    AVOID = "avoid"


class Source(StrEnum):
    """Who asked for a requirement: the agent's own spec, the hub, or the non-holonomic guard."""

    SPEC = "spec"
    HUB = "hub"
    GUARD = "guard"


REACH, AVOID = Kind.REACH, Kind.AVOID
SPEC, HUB, GUARD = Source.SPEC, Source.HUB, Source.GUARD


class HubKey(NamedTuple):
    """The key of hub constraint ``number`` (in the order the hub sent them) of batch ``tag``.

    A tuple, so it equals the plain ``("hub", tag, index)`` and hashes alike.
    """

    source: str
    tag: str
    number: int


class GuardKey(NamedTuple):
    """The key of the non-holonomic guard at ``step`` (equal to the plain ``("guard", step)``)."""

    source: str
    step: int


#: a spec requirement is keyed by its leaf (``spec.semantics.Leaf``), the others by these tuples
RequirementKey = Leaf | HubKey | GuardKey


def hub_index(key: RequirementKey) -> int | None:
    """The hub constraint number of a hub requirement's key; None for the others."""
    if isinstance(key, tuple) and len(key) == 3 and key[0] == Source.HUB:
        return HubKey._make(key).number
    return None


@dataclass(frozen=True, eq=False)
class Point:
    """Where a requirement holds: ``selector @ x_step``, with ``shift`` (per face) added to the offsets."""

    step: int
    selector: np.ndarray
    shift: np.ndarray | None = None


#: per dynamics, the selector ``C (A + I) / 2`` of the flat unicycle's middle control point
_MIDDLE: weakref.WeakKeyDictionary[Dynamics, np.ndarray] = weakref.WeakKeyDictionary()
#: ``N S`` of recent (normals, selector) pairs, keyed by identity (the entry holds both, so ids stay unique),
#: and per face the nonzero entries of its row
_PRODUCTS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[list[int], list[float]]]]] = {}
_PRODUCTS_KEPT = 256


def _product(normals: np.ndarray, selector: np.ndarray) -> tuple[np.ndarray, list[tuple[list[int], list[float]]]]:
    """``normals @ selector`` and, per row, its nonzero entries (indices, values); computed once for the
    same two arrays (regions and selectors are shared by every requirement on them; never written to)."""
    key = (id(normals), id(selector))
    hit = _PRODUCTS.get(key)
    if hit is not None and hit[0] is normals and hit[1] is selector:
        return hit[2], hit[3]
    if len(_PRODUCTS) >= _PRODUCTS_KEPT:
        _PRODUCTS.clear()
    product = normals @ selector
    product.flags.writeable = False
    nonzeros = [([j for j, v in enumerate(row) if v != 0.0], [v for v in row if v != 0.0]) for row in product.tolist()]
    _PRODUCTS[key] = (normals, selector, product, nonzeros)
    return product, nonzeros


def segment_points(dynamics: Dynamics, step: int, quadratic: bool) -> tuple[Point, ...]:
    """The control points of the motion over step ``step`` (DESIGN.md §7): ``C x_k``, ``C (A + I)/2 x_k``
    (the flat unicycle's ``p_k + dt/2 v_k``), ``C x_{k+1}``; or the segment's two ends."""
    C = dynamics.C
    if not quadratic:
        return (Point(step, C), Point(step + 1, C))
    middle = _MIDDLE.get(dynamics)
    if middle is None:
        middle = _MIDDLE[dynamics] = C @ (dynamics.A + np.eye(dynamics.nx)) / 2
        middle.flags.writeable = False
    return (Point(step, C), Point(step, middle), Point(step + 1, C))


def control_points(dynamics: Dynamics, states: np.ndarray, quadratic: bool) -> np.ndarray:
    """The control points ``(H, m, ny)`` of every step's curve of a state trajectory ``(H+1, nx)``."""
    points = segment_points(dynamics, 0, quadratic)
    return np.stack([states[p.step: p.step + len(states) - 1] @ p.selector.T for p in points], axis=1)


def is_quadratic(dynamics: Dynamics) -> bool:
    """Whether the motion between samples is a quadratic Bezier curve (else the straight segment is taken).

    It is when the model is the exact discretisation of ``x' = F x + G u`` with the input held,
    ``F^2 = 0`` (``A = I + dt F``) and ``C G = 0`` (the input bends the outputs, never moves them
    directly): the flat unicycle, and stacks of it (the centralised team). Then ``y(t)`` is
    quadratic on each step with control points ``C x_k``, ``C (A + I)/2 x_k``, ``C x_{k+1}``.
    ``C G = 0`` reads ``C (3I - A) B = 0`` (``G = (3I - A) B / (2 dt)``).
    """
    known = _QUADRATIC.get(dynamics)
    if known is None:
        A, B, C = dynamics.A, dynamics.B, dynamics.C
        eye = np.eye(dynamics.nx)
        scale = max(1.0, float(np.abs(A).max()), float(np.abs(B).max()))
        nilpotent = np.allclose((A - eye) @ (A - eye), 0.0, atol=1e-12 * scale)
        bends = np.allclose(C @ (3 * eye - A) @ B, 0.0, atol=1e-12 * scale)
        known = _QUADRATIC[dynamics] = bool(nilpotent and bends and not np.allclose(A, eye))
    return known


#: :func:`is_quadratic` of the models asked about (a model's matrices do not change)
_QUADRATIC: weakref.WeakKeyDictionary[Dynamics, bool] = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class Requirement:
    """One constraint, at one step or over one step's motion, named in spec terms by ``label``.

    ``points`` empty: the one point ``(step, selector)``; else every point in it
    (``step`` is then the first point's step: the step the constraint belongs to).
    """

    key: RequirementKey
    kind: Kind
    step: int
    normals: np.ndarray
    offsets: np.ndarray
    selector: np.ndarray
    label: str
    source: Source
    points: tuple[Point, ...] = ()
    placed: tuple[tuple[int, np.ndarray, np.ndarray], ...] = field(init=False, repr=False)
    #: per point: its step (P,)
    point_steps: np.ndarray = field(init=False, repr=False)
    _steps: tuple[int, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        points = self.points or (Point(self.step, self.selector),)
        placed = tuple((int(p.step), np.asarray(p.selector, float),
                        self.offsets if p.shift is None else self.offsets + np.asarray(p.shift, float))
                       for p in points)
        object.__setattr__(self, "placed", placed)
        object.__setattr__(self, "_steps", tuple(k for k, _, _ in placed))
        object.__setattr__(self, "point_steps", np.array(self._steps, dtype=int))

    @cached_property
    def _products(self) -> list[tuple[np.ndarray, list[tuple[list[int], list[float]]]]]:
        normals = np.asarray(self.normals, float)
        return [_product(normals, S) for _, S, _ in self.placed]

    @cached_property
    def point_rows(self) -> np.ndarray:
        """``N S_m`` per point, (P, faces, nx)."""
        return np.stack([rows for rows, _ in self._products])

    @cached_property
    def point_offsets(self) -> np.ndarray:
        """``c + d_m`` per point, (P, faces)."""
        return np.stack([c for _, _, c in self.placed])

    @cached_property
    def _face_nonzeros(self) -> tuple[tuple[tuple[list[int], list[float]], ...], ...]:
        """Per face, per point: the nonzero entries (state indices, values) of ``n_i S_m`` (the rows of one face)."""
        per_point = [nonzeros for _, nonzeros in self._products]
        return tuple(tuple(point[face] for point in per_point) for face in range(self.faces))

    @cached_property
    def set_identity(self) -> tuple:
        """Which set it keeps out of (or in), with how many points: equal for the same rows on the same set."""
        return (self.kind, self.normals.tobytes(), self.offsets.tobytes(), self.selector.tobytes(), self.size)

    @property
    def faces(self) -> int:
        return len(self.offsets)

    @property
    def size(self) -> int:
        """Points held (rows per face)."""
        return len(self.placed)

    @property
    def last_step(self) -> int:
        return max(k for k, _, _ in self.placed)

    def point_margins(self, states: np.ndarray, step: int | None = None) -> np.ndarray:
        """``c + d_m - N S_m x`` per point and face, (points, faces) (>= 0: inside that face's halfspace);
        with ``step``: the same requirement moved to start at ``step`` (cut at the last state)."""
        move = 0 if step is None else step - self.step
        last = len(states) - 1
        at = states[[min(max(k + move, 0), last) for k in self._steps]]  # (P, nx)
        return self.point_offsets - np.matmul(self.point_rows, at[:, :, None])[:, :, 0]

    def margins(self, states: np.ndarray, step: int | None = None) -> np.ndarray:
        """Per face, the worst point's margin ``max_m (c + d_m - N S_m x)`` (``<= 0``: every point is
        outside through that face)."""
        return self.point_margins(states, step).max(axis=0)

    @staticmethod
    def margins_of(reqs: Sequence[Requirement], states: np.ndarray) -> list[np.ndarray]:
        """``[r.margins(states) for r in reqs]``, the same numbers from one product per number of faces
        (the chains of a search share their sets)."""
        out: list[np.ndarray] = [np.empty(0)] * len(reqs)
        by_faces: dict[int, list[int]] = {}
        for i, r in enumerate(reqs):
            by_faces.setdefault(r.faces, []).append(i)
        last = len(states) - 1
        for group in by_faces.values():
            members = [reqs[i] for i in group]
            steps = np.concatenate([r.point_steps for r in members]).clip(0, last)
            rows = np.concatenate([r.point_rows for r in members])  # (sum P, F, nx)
            offsets = np.concatenate([r.point_offsets for r in members])
            margins = offsets - np.matmul(rows, states[steps][:, :, None])[:, :, 0]
            starts = np.cumsum([0] + [r.size for r in members[:-1]])
            for i, worst in zip(group, np.maximum.reduceat(margins, starts, axis=0)):
                out[i] = worst
        return out

    def best_face(self, states: np.ndarray, step: int | None = None) -> int:
        """The face the trajectory is farthest outside of at this step (or ``step``), all points
        together: the natural side to stay out on."""
        return int(np.argmin(self.margins(states, step)))


def seconds(step: int, dt: float) -> str:
    """``"3.0 s"``: a step as a time, one decimal at least."""
    text = f"{step * dt:.3f}".rstrip("0")
    return text + "0 s" if text.endswith(".") else text + " s"


def _cached(program: TrajectoryProgram, req: Requirement, what: Hashable, make):
    """``make()``, computed once per requirement and program."""
    entry = program.cache.setdefault(req, {})
    if what not in entry:
        entry[what] = make()
    return entry[what]


def _ranges(program: TrajectoryProgram, req: Requirement) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of ``N S_m x_{k_m}`` per point and face over the reachable boxes, (points, faces) each."""
    return _cached(program, req, "ranges", lambda: _compute_ranges(program, req))


def _compute_ranges(program: TrajectoryProgram, req: Requirement) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = program.box_lo[req.point_steps], program.box_hi[req.point_steps]  # (P, nx)
    rows = req.point_rows
    if program.boxes_finite:
        positive, negative = np.maximum(rows, 0.0), np.minimum(rows, 0.0)
        lo, hi = lo[:, :, None], hi[:, :, None]
        return ((np.matmul(positive, lo) + np.matmul(negative, hi))[:, :, 0],
                (np.matmul(positive, hi) + np.matmul(negative, lo))[:, :, 0])
    got = [interval_map(m, a, b) for m, a, b in zip(rows, lo, hi)]
    return np.stack([g[0] for g in got]), np.stack([g[1] for g in got])


def _offsets(req: Requirement) -> np.ndarray:
    return req.point_offsets


def _rows(program: TrajectoryProgram, req: Requirement, lower: np.ndarray, upper: np.ndarray,
          faces: slice = slice(None)) -> Rows:
    """Rows ``lower[m] <= N[faces] S_m x_{k_m} <= upper[m]`` for every point m, point after point."""
    matrix = req.point_rows[:, faces]  # (P, F, nx)
    count, width = matrix.shape[0] * matrix.shape[1], matrix.shape[2]
    columns = np.repeat(program.x_cols[req.point_steps], matrix.shape[1], axis=0)  # (P * F, nx)
    return Rows.from_dense(matrix.reshape(count, width), columns, np.asarray(lower, float).reshape(-1),
                           np.asarray(upper, float).reshape(-1))


def big_m(program: TrajectoryProgram, req: Requirement) -> np.ndarray:
    """Per-face ``M_i = max_m (c_i + d_mi - min n_i S_m x)`` (avoid: every row holds for any reachable
    state when relaxed)."""
    low, _ = _ranges(program, req)
    m = np.maximum(_offsets(req) - low, 0.0).max(axis=0)
    if not np.all(np.isfinite(m)):
        raise GeometryError(
            f"cannot encode '{req.label}': the state at step {req.step} is unbounded in that direction; "
            "give the dynamics finite state bounds or a workspace"
        )
    return m


def possible_faces(program: TrajectoryProgram, req: Requirement) -> list[int]:
    """Faces whose outer halfspace ``n_i S_m x >= c_i + d_mi`` meets the reachable box of every point."""
    def make() -> list[int]:
        _, high = _ranges(program, req)
        ok = np.all(high >= _offsets(req) - 1e-9, axis=0)
        return [i for i in range(req.faces) if ok[i]]

    return list(_cached(program, req, "possible faces", make))


def box_verdict(program: TrajectoryProgram, req: Requirement) -> bool | None:
    """What the reachable boxes alone say of ``req``: True if every reachable state meets it (reach: every
    point inside every face, ``max n_i S_m x <= c_i + d_mi``; avoid: one face clear for every point, ``min
    n_i S_m x >= c_i + d_mi``), False if none can (reach: a point beyond a face; avoid: no usable face),
    None otherwise. Its rows are then redundant (True) or infeasible (False): the same plans without them."""
    low, high = _ranges(program, req)
    offsets = _offsets(req)
    if req.kind == REACH:
        if np.all(high <= offsets):
            return True
        return False if np.any(low > offsets + 1e-9) else None
    if np.any(np.all(low >= offsets, axis=0)):
        return True
    return False if not possible_faces(program, req) else None


def add_reach(program: TrajectoryProgram, req: Requirement) -> None:
    """``N S_m x <= c + d_m`` for every point."""
    offsets = _offsets(req)
    program.model.add_rows(_rows(program, req, np.full_like(offsets, -math.inf), offsets))


def face_row(program: TrajectoryProgram, req: Requirement, face: int) -> Rows:
    """``n_i S_m x >= c_i + d_mi`` for every point m: outside through face i (one row per point)."""
    def make() -> Rows:
        columns = program.x_col_lists
        starts: list[int] = []
        index: list[int] = []
        value: list[float] = []
        for k, (states, values) in zip(req._steps, req._face_nonzeros[face]):
            starts.append(len(index))
            index.extend(columns[k][j] for j in states)
            value.extend(values)
        return Rows(req.point_offsets[:, face].copy(), np.full(req.size, math.inf), np.array(starts, np.int32),
                    np.array(index, np.int32), np.array(value, float))

    return _cached(program, req, ("face", face), make)


def add_face(program: TrajectoryProgram, req: Requirement, face: int) -> None:
    program.model.add_rows(face_row(program, req, face))


def change_face(program: TrajectoryProgram, req: Requirement, row: int, old: int, new: int) -> None:
    """Turn the face rows of ``req`` from model row ``row`` on from face ``old`` to face ``new``, in place."""
    program.model.change_rows(row, face_row(program, req, old), face_row(program, req, new))


def add_avoid_binaries(program: TrajectoryProgram, req: Requirement, indicator: int | None = None,
                       elastic: int | None = None) -> np.ndarray:
    """Face binaries ``w``: ``n_i S_m x - M_i w_i (+ e) >= c_i + d_mi - M_i``, ``sum w >= 1`` (or ``>= g``).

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
    offsets = _offsets(req)
    rows = _rows(program, req, offsets - m, np.full_like(offsets, math.inf))
    extra_cols = [np.tile(w, req.size)]
    extra_vals = [np.tile(-m, req.size)]
    if elastic is not None:
        extra_cols.append(np.full(rows.count, elastic))
        extra_vals.append(np.ones(rows.count))
    model.add_rows(_append_columns(rows, extra_cols, extra_vals))
    if indicator is None:
        model.add_rows(Rows(np.array([1.0]), np.array([math.inf]), np.array([0], np.int32), w, np.ones(req.faces)))
    else:
        index = np.append(w, indicator).astype(np.int32)
        value = np.append(np.ones(req.faces), -1.0)
        model.add_rows(Rows(np.array([0.0]), np.array([math.inf]), np.array([0], np.int32), index, value))
    return w


def add_soft_reach(program: TrajectoryProgram, req: Requirement, indicator: int) -> None:
    """``g = 1  =>  N S_m x <= c + d_m``: ``n_i S_m x + M g <= c + d + M``, ``M = max n_i S_m x - c - d``."""
    _, high = _ranges(program, req)
    offsets = _offsets(req)
    m = np.maximum(high - offsets, 0.0)
    if not np.all(np.isfinite(m)):
        raise GeometryError(
            f"cannot encode '{req.label}' under a disjunction: the state at step {req.step} is unbounded; "
            "give the dynamics finite state bounds or a workspace"
        )
    rows = _rows(program, req, np.full_like(offsets, -math.inf), offsets + m)
    program.model.add_rows(_append_columns(rows, [np.full(rows.count, indicator)], [m.reshape(-1)]))


def add_elastic_reach(program: TrajectoryProgram, req: Requirement, elastic: int) -> None:
    """``N S_m x - e <= c + d_m`` (eq. 4.5)."""
    offsets = _offsets(req)
    rows = _rows(program, req, np.full_like(offsets, -math.inf), offsets)
    program.model.add_rows(_append_columns(rows, [np.full(rows.count, elastic)], [-np.ones(rows.count)]))


def _append_columns(rows: Rows, cols: list[np.ndarray], vals: list[np.ndarray]) -> Rows:
    """``rows`` with one more coefficient per row and per (cols[j][i], vals[j][i]) pair."""
    ends = np.append(rows.starts[1:], len(rows.index))
    index = [np.concatenate([rows.index[rows.starts[i]:ends[i]], [c[i] for c in cols]]) for i in range(rows.count)]
    value = [np.concatenate([rows.value[rows.starts[i]:ends[i]], [v[i] for v in vals]]) for i in range(rows.count)]
    starts = np.concatenate([[0], np.cumsum([len(a) for a in index])[:-1]])
    return Rows(rows.lower, rows.upper, starts.astype(np.int32),
                np.concatenate(index).astype(np.int32), np.concatenate(value))
