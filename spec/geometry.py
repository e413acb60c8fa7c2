"""Convex polytopes ``P = {y : A y <= b}`` with exact Euclidean signed distances.

Every row ``a_i`` of ``A`` is scaled to unit length (``b_i`` with it), so the
slack ``b_i - a_i . y`` is the Euclidean distance from ``y`` to the hyperplane
of facet ``i``.  The signed distance used by the robust MTL semantics is

    Dist(y, P) = +min_i (b_i - a_i . y)   if y in P   (depth: distance to the complement)
               = -min_{x in P} ||y - x||  otherwise    (distance to the set)

Outside points are projected onto ``P`` in closed form for boxes (any
dimension: clip to the bounds) and 2-D polygons (nearest point of the edges),
block by block for products of polytopes (DESIGN.md eq. 6.5), and by the
least-distance program of Lawson & Hanson (one NNLS solve per point) for any
other polytope.  All operations are vectorised over a trajectory of points.
"""
from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spec.errors import GeometryError

FloatArray = NDArray[np.float64]

_REL_TOL = 1e-9  # tolerance relative to the size of the data (flatness, collinearity, tiny edges)
_PARALLEL = 1e-12  # |sin| between two facet normals below which they count as parallel


def _fmt(vector: ArrayLike) -> str:
    """A short human-readable tuple, e.g. ``(1, -0.5)``."""
    return "(" + ", ".join(f"{float(v) + 0.0:.6g}" for v in np.ravel(vector)) + ")"


def _tolerance(b: FloatArray) -> float:
    """Absolute tolerance for quantities of the size of ``b``."""
    return _REL_TOL * max(1.0, float(np.abs(b).max()))


def _normalised(A: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Check shapes and finiteness, reject zero rows, scale every row of ``A`` to unit length."""
    A = np.array(A, dtype=float)
    b = np.array(b, dtype=float)
    if A.ndim != 2 or A.shape[0] == 0 or A.shape[1] == 0:
        raise GeometryError(
            f"A must be a non-empty matrix (one row per halfspace, one column per dimension); got shape {A.shape}"
        )
    if b.shape != (A.shape[0],):
        raise GeometryError(f"b must have one entry per row of A ({A.shape[0]} rows); got shape {b.shape}")
    bad = ~(np.isfinite(A).all(axis=1) & np.isfinite(b))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise GeometryError(f"halfspace {i} is not finite: a = {_fmt(A[i])}, b = {b[i]:g}")
    norms = np.linalg.norm(A, axis=1)
    zero = norms <= 1e-12 * norms.max()
    if zero.any():
        i = int(np.flatnonzero(zero)[0])
        raise GeometryError(f"row {i} of A is zero {_fmt(A[i])}: a halfspace needs a non-zero normal")
    norms[np.abs(norms - 1.0) <= 4 * np.finfo(float).eps] = 1.0  # unit rows stay bit-exact (round trips)
    A /= norms[:, None]
    b /= norms
    single = np.count_nonzero(A, axis=1) == 1
    A[single] = np.sign(A[single])  # exact +-e_j for axis-aligned rows
    return A, b


def _box_bounds(A: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """``(lo, hi)`` if every row is an axis normal ``+-e_j`` (then ``P = [lo, hi]``), else None."""
    if not (np.count_nonzero(A, axis=1) == 1).all():
        return None
    axis = np.abs(A).argmax(axis=1)
    upper = A[np.arange(len(A)), axis] > 0
    hi = np.full(A.shape[1], np.inf)
    lo = np.full(A.shape[1], -np.inf)
    for j, up, bound in zip(axis.tolist(), upper.tolist(), b.tolist()):  # a few rows: faster than ufunc.at
        if up:
            hi[j] = min(hi[j], bound)
        else:
            lo[j] = max(lo[j], -bound)
    return lo, hi


def _chebyshev_ball(A: FloatArray, b: FloatArray) -> tuple[FloatArray, float]:
    """Centre and radius of the largest ball in ``P``; raise GeometryError if ``P`` is empty, flat or unbounded.

    Boxes and 2-D polytopes in closed form (numpy); otherwise the LP ``max r s.t. a_i . c + r <= b_i``
    and the recession-cone test ``P`` bounded <=> rank A = n and no ``d`` with ``A d <= 0, A d != 0``.
    """
    tol = _tolerance(b)
    box = _box_bounds(A, b)
    if box is not None:
        lo, hi = box
        for j in range(A.shape[1]):
            if not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
                side = "below" if np.isfinite(hi[j]) else ("above" if np.isfinite(lo[j]) else "either side")
                raise GeometryError(f"polytope is unbounded: nothing bounds coordinate {j} from {side}")
        width = hi - lo
        j = int(width.argmin())
        if width[j] < -tol:
            raise GeometryError(f"polytope is empty: coordinate {j} must be >= {lo[j]:g} and <= {hi[j]:g}")
        if width[j] <= tol:
            raise GeometryError(f"polytope has no interior: coordinate {j} is pinned to {lo[j]:g} (flat box)")
        return (lo + hi) / 2, float(width.min() / 2)
    m, n = A.shape
    if n == 2:
        center, radius, escape = _planar_chebyshev_ball(A, b)
    else:
        center, radius, escape = _lp_chebyshev_ball(A, b)
    if radius == np.inf:
        raise GeometryError("polytope is unbounded: it contains balls of any radius")
    if radius < -tol:
        raise GeometryError(
            f"polytope is empty: no point satisfies all {m} halfspaces "
            f"(every point violates one of them by at least {-radius:.3g})"
        )
    if radius <= tol:
        raise GeometryError("polytope has no interior: its largest inscribed ball has radius 0 (a flat set)")
    if np.linalg.matrix_rank(A) < n:
        direction = np.linalg.svd(A)[2][-1]
        raise GeometryError(f"polytope is unbounded: it extends without end along {_fmt(direction)}")
    if escape is not None:
        raise GeometryError(f"polytope is unbounded: it extends without end along {_fmt(escape)}")
    return center, radius


def _planar_chebyshev_ball(A: FloatArray, b: FloatArray) -> tuple[FloatArray, float, FloatArray | None]:
    """2-D Chebyshev ball in closed form: ``(centre, radius, escape)``, radius ``inf`` if unbounded.

    The unit normals ``a_i`` at angles ``theta_i``: if some cyclic gap between consecutive angles
    exceeds ``pi``, a ``d`` with ``A d < 0`` exists and the LP is unbounded; a gap of ``pi`` leaves a
    recession direction ``escape`` (``A d <= 0``), the reverse of the middle of the arc of normals.
    Otherwise the LP ``max r s.t. a_i . c + r <= b_i`` (rank 2, so it has a vertex) is solved by
    its vertices: every nonsingular triple ``[a_i 1; a_j 1; a_k 1] (c, r) = b`` that is feasible;
    the centre is the mean of the optimal vertices (it lies in the convex set of optimal centres).
    """
    m = len(b)
    angles = np.sort(np.arctan2(A[:, 1], A[:, 0]))
    gaps = np.diff(np.r_[angles, angles[0] + 2 * np.pi])
    widest = int(gaps.argmax())
    if gaps[widest] > np.pi + _PARALLEL:
        return np.zeros(2), np.inf, None
    escape = None
    if gaps[widest] >= np.pi - _PARALLEL:
        middle = angles[(widest + 1) % m] + (2 * np.pi - gaps[widest]) / 2
        escape = -np.array([np.cos(middle), np.sin(middle)])
    if np.linalg.matrix_rank(A) < 2:  # all normals on one line, both ways: a strip
        return np.zeros(2), _strip_halfwidth(A, b), escape
    lifted = np.column_stack([A, np.ones(m)])
    triples = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(m), 3)), dtype=np.intp)
    found: list[np.ndarray] = []
    for chunk in np.array_split(triples.reshape(-1, 3), max(1, len(triples) // 60_000)):
        systems = lifted[chunk]  # (T, 3, 3)
        chunk_b = b[chunk]
        keep = np.abs(np.linalg.det(systems)) > _PARALLEL
        solutions = np.linalg.solve(systems[keep], chunk_b[keep][:, :, None])[:, :, 0]
        slack = b[None, :] - solutions @ lifted.T
        found.append(solutions[slack.min(axis=1) >= -_tolerance(b)])
    feasible = np.concatenate(found)
    if not len(feasible):
        raise GeometryError("could not check the polytope: no vertex of its Chebyshev-ball LP is feasible (round-off)")
    radius = float(feasible[:, 2].max())
    best = feasible[feasible[:, 2] >= radius - _tolerance(b)]
    return best[:, :2].mean(axis=0), radius, escape


def _strip_halfwidth(A: FloatArray, b: FloatArray) -> float:
    """Largest depth of ``P`` when all normals are parallel: half the narrowest opposite pair's width
    (``(b_i + b_j)/2`` for ``a_j = -a_i``), or ``inf`` if every normal points the same way."""
    opposite = A @ A.T < 0
    if not opposite.any():
        return np.inf
    return float(((b[:, None] + b[None, :]) / 2)[opposite].min())


def _lp_chebyshev_ball(A: FloatArray, b: FloatArray) -> tuple[FloatArray, float, FloatArray | None]:
    """The Chebyshev-ball and recession-cone LPs for an n-D polytope (``n != 2``), by scipy's own HiGHS.

    scipy is imported here only: an agent (2-D regions) never pays for it, and scipy's bundled
    HiGHS keeps no state shared with the planner's highspy (whose ``threads`` is fixed at its first solve).
    """
    from scipy.optimize import linprog

    m, n = A.shape
    ball = linprog(
        c=np.r_[np.zeros(n), -1.0],
        A_ub=np.column_stack([A, np.ones(m)]),
        b_ub=b,
        bounds=[(None, None)] * (n + 1),
        method="highs",
    )
    if ball.status == 3:
        return np.zeros(n), np.inf, None
    if ball.status != 0:
        raise GeometryError(f"could not check the polytope: the Chebyshev-ball LP failed ({ball.message})")
    escape = None
    if np.linalg.matrix_rank(A) == n:
        cone = linprog(c=A.sum(axis=0), A_ub=A, b_ub=np.zeros(m), bounds=[(-1.0, 1.0)] * n, method="highs")
        if cone.status == 0 and -float(cone.fun) > 1e-9:
            escape = cone.x / np.linalg.norm(cone.x)
    return ball.x[:n].copy(), -float(ball.fun), escape


def _polygon_edges(A: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The facets of a bounded 2-D polytope as segments ``(starts, ends)``, counter-clockwise.

    Facet ``i`` lies on the line ``b_i a_i + t d_i`` with ``d_i = (-a_i2, a_i1)``; halfspace ``j``
    keeps ``(a_j . d_i) t <= b_j - b_i (a_j . a_i)``, which clips ``t`` to ``[t_lo, t_hi]``.
    """
    tangent = np.column_stack([-A[:, 1], A[:, 0]])
    cos = tangent @ A.T  # cos[i, j] = a_j . d_i
    room = b[None, :] - b[:, None] * (A @ A.T)
    parallel = np.abs(cos) <= _PARALLEL
    tol = _tolerance(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = room / cos
    t_hi = np.where(cos > _PARALLEL, ratio, np.inf).min(axis=1)
    t_lo = np.where(cos < -_PARALLEL, ratio, -np.inf).max(axis=1)
    ok = ~(parallel & (room < -tol)).any(axis=1) & np.isfinite(t_lo) & np.isfinite(t_hi)
    ok &= np.where(ok, t_hi - t_lo, 0.0) > tol
    order = np.flatnonzero(ok)[np.argsort(np.arctan2(A[ok, 1], A[ok, 0]), kind="stable")]
    base = A[order] * b[order, None]
    return base + t_lo[order, None] * tangent[order], base + t_hi[order, None] * tangent[order]


def _segment_gaps(points: FloatArray,
                  segments: tuple[FloatArray, FloatArray, FloatArray]) -> tuple[FloatArray, FloatArray]:
    """``y - q_e`` (x and y parts, shape ``(N, E)``) from each 2-D point to the nearest point ``q_e`` of
    each segment ``s_e + t d_e``, ``t = clip((y - s_e) . d_e / |d_e|^2, 0, 1)``; ``segments = (s, d, 1/|d|^2)``."""
    starts, span, inv_len2 = segments
    dx, dy = span.T
    rx = points[:, :1] - starts[:, 0]
    ry = points[:, 1:] - starts[:, 1]
    t = np.minimum(np.maximum((rx * dx + ry * dy) * inv_len2, 0.0), 1.0)
    return rx - t * dx, ry - t * dy


def _least_distance_projection(A: FloatArray, b: FloatArray, points: FloatArray) -> FloatArray:
    """Euclidean projection of each point onto ``{x : A x <= b}`` by least-distance programming.

    With ``x = y + z``: ``min ||z|| s.t. -A z >= A y - b``.  Lawson & Hanson (LDP): solve the NNLS
    ``min_{u >= 0} ||E u - f||`` with ``E = [-A^T; (A y - b)^T]``, ``f = e_{n+1}``; for ``r = E u - f``
    the minimiser is ``z = -r_{1..n} / r_{n+1}``.
    """
    from scipy.optimize import nnls  # n-D polytopes only (boxes and 2-D polygons project in closed form)

    n = A.shape[1]
    target = np.zeros(n + 1)
    target[n] = 1.0
    projected = np.empty_like(points)
    for k, y in enumerate(points):
        system = np.vstack([-A.T, (A @ y - b)[None, :]])
        weights, _ = nnls(system, target)
        residual = system @ weights - target
        if abs(residual[n]) < 1e-300:
            raise GeometryError("least-distance projection failed: the polytope looks empty")
        projected[k] = y - residual[:n] / residual[n]
    return projected


@dataclass(frozen=True, eq=False, repr=False)
class Polytope:
    """The convex polytope ``{y : A y <= b}``: non-empty interior, bounded, rows of ``A`` of unit length.

    Immutable: ``A`` and ``b`` are read-only arrays.  Products of polytopes remember their
    factors (``blocks``), so their distances are computed block by block, exactly.
    """

    A: FloatArray
    b: FloatArray
    _center: FloatArray = field(init=False)
    _radius: float = field(init=False)
    _blocks: tuple[Polytope, ...] = field(init=False)

    def __post_init__(self) -> None:
        A, b = _normalised(self.A, self.b)
        center, radius = _chebyshev_ball(A, b)
        self._set(A, b, center, radius, ())

    def _set(self, A: FloatArray, b: FloatArray, center: FloatArray, radius: float,
             blocks: tuple[Polytope, ...]) -> None:
        for array in (A, b, center):
            array.flags.writeable = False
        for name, value in (("A", A), ("b", b), ("_center", center), ("_radius", radius), ("_blocks", blocks)):
            object.__setattr__(self, name, value)

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickling: restore the attributes and make the arrays read-only again."""
        self.__dict__.update(state)
        for array in (self.A, self.b, self._center):
            array.flags.writeable = False

    @classmethod
    def _trusted(cls, A: FloatArray, b: FloatArray, center: FloatArray, radius: float,
                 blocks: tuple[Polytope, ...] = ()) -> Polytope:
        """A polytope from data already normalised and known to be valid (no LP)."""
        poly = object.__new__(cls)
        poly._set(A, b, center, radius, blocks)
        return poly

    # ----------------------------------------------------------------- constructors
    @classmethod
    def box(cls, lo: ArrayLike, hi: ArrayLike) -> Polytope:
        """The axis-aligned box ``{y : lo <= y <= hi}`` (any dimension; ``lo < hi`` on every axis)."""
        lo_arr = np.asarray(lo, dtype=float)
        hi_arr = np.asarray(hi, dtype=float)
        if lo_arr.ndim != 1 or lo_arr.shape != hi_arr.shape or lo_arr.size == 0:
            raise GeometryError(
                f"box bounds lo and hi must be vectors of the same length; got shapes {lo_arr.shape} and {hi_arr.shape}"
            )
        n = lo_arr.size
        return cls(np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([hi_arr, -lo_arr]))

    @classmethod
    def polygon(cls, vertices: ArrayLike) -> Polytope:
        """The convex polygon with these 2-D vertices, in either orientation.

        Repeated points and points on a straight edge are dropped; a vertex where the boundary turns
        against the polygon's orientation (signed area) or doubles back is rejected, as is a boundary
        that winds more than once (total turning ``!= 2 pi``).  Facet ``i`` of the counter-clockwise
        polygon has the outward normal ``(e_y, -e_x)`` of its edge ``e = v_{i+1} - v_i``.
        """
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3:
            raise GeometryError(f"polygon needs at least 3 vertices given as (x, y) pairs; got shape {v.shape}")
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise GeometryError(f"polygon vertex {i} is not finite: {_fmt(v[i])}")
        tol = _REL_TOL * max(1.0, float(np.abs(v).max()))
        index = np.flatnonzero(np.linalg.norm(v - np.roll(v, 1, axis=0), axis=1) > tol)
        distinct = v[index]
        x, y = distinct[:, 0], distinct[:, 1]
        area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
        if len(index) < 3 or abs(area) <= tol * tol:
            spread = (np.linalg.svd(distinct - distinct.mean(axis=0), compute_uv=False) if len(index) >= 3
                      else [0.0, 0.0])
            if spread[1] > tol:  # the points span the plane: the order, not the shape, has no area (a bow-tie)
                raise GeometryError("polygon is not convex: its boundary crosses itself (list the vertices in order "
                                    "around the polygon, clockwise or counter-clockwise)")
            raise GeometryError("polygon has no area: its vertices are collinear or coincide")
        incoming = v[index] - v[np.roll(index, 1)]
        outgoing = np.roll(incoming, -1, axis=0)
        cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
        dot = np.einsum("ik,ik->i", incoming, outgoing)
        straight = np.abs(cross) <= _REL_TOL * np.linalg.norm(incoming, axis=1) * np.linalg.norm(outgoing, axis=1)
        back = straight & (dot < 0)
        if back.any():
            i = int(index[np.flatnonzero(back)[0]])
            raise GeometryError(f"polygon is not convex: its boundary doubles back at vertex {i} {_fmt(v[i])}")
        index, cross, dot = index[~straight], cross[~straight], dot[~straight]
        corners = v[index]
        wrong = np.flatnonzero(np.sign(cross) != np.sign(area))
        if wrong.size:
            i = int(index[wrong[0]])
            turn, running = ("right", "counter-clockwise") if area > 0 else ("left", "clockwise")
            raise GeometryError(
                f"polygon is not convex: at vertex {i} {_fmt(v[i])} the boundary turns {turn} "
                f"while the polygon runs {running}"
            )
        windings = abs(float(np.arctan2(cross, dot).sum())) / (2 * np.pi)
        if windings > 1.5:
            raise GeometryError(f"polygon is not convex: its boundary winds around {windings:.0f} times "
                                "(it crosses itself)")
        if area < 0:
            corners = corners[::-1]
        edges = np.roll(corners, -1, axis=0) - corners
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        return cls(normals, np.einsum("ik,ik->i", normals, corners))

    @staticmethod
    def product(parts: Sequence[Polytope]) -> Polytope:
        """The joint polytope ``P_1 x ... x P_L`` (DESIGN.md eq. 6.5): block-diagonal ``A``, stacked ``b``."""
        parts = tuple(parts)
        if not parts or not all(isinstance(p, Polytope) for p in parts):
            raise GeometryError("Polytope.product needs a non-empty sequence of Polytope objects")
        blocks = tuple(block for part in parts for block in part.blocks)
        if len(blocks) == 1:
            return blocks[0]
        return Polytope._trusted(
            _block_diagonal([p.A for p in blocks]),
            np.concatenate([p.b for p in blocks]),
            np.concatenate([p.center for p in blocks]),
            min(p.inradius for p in blocks),
            blocks,
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Polytope:
        """Inverse of :meth:`to_dict`: ``{"A": [[...], ...], "b": [...]}``."""
        if not isinstance(data, Mapping) or "A" not in data or "b" not in data:
            got = sorted(data) if isinstance(data, Mapping) else type(data).__name__
            raise GeometryError(f"a polytope is a mapping with keys 'A' and 'b'; got {got}")
        return cls(data["A"], data["b"])

    def to_dict(self) -> dict[str, list]:
        """Plain lists ``{"A": rows, "b": offsets}`` for msgpack / JSON."""
        return {"A": self.A.tolist(), "b": self.b.tolist()}

    # ----------------------------------------------------------------- derived sets
    def shrink(self, margin: float) -> Polytope:
        """``{y : A y <= b - m}``: the points at depth ``>= m``; an error if that leaves nothing."""
        m = _margin(margin)
        if m >= self._radius - _tolerance(self.b):
            raise GeometryError(
                f"shrinking by {m:g} makes the polytope empty: its largest inscribed ball has radius {self._radius:g}"
            )
        blocks = tuple(p.shrink(m) for p in self._blocks)
        return Polytope._trusted(self.A, self.b - m, self._center, self._radius - m, blocks)

    def bloat(self, margin: float) -> Polytope:
        """``{y : A y <= b + m}``: every facet pushed outwards by ``m``."""
        m = _margin(margin)
        blocks = tuple(p.bloat(m) for p in self._blocks)
        return Polytope._trusted(self.A, self.b + m, self._center, self._radius + m, blocks)

    def translate(self, offset: ArrayLike) -> Polytope:
        """``P + o = {y : A y <= b + A o}``."""
        o = np.asarray(offset, dtype=float)
        if o.shape != (self.dim,) or not np.isfinite(o).all():
            raise GeometryError(f"offset must be a finite vector of length {self.dim}; "
                                f"got {np.asarray(offset).tolist()}")
        blocks = tuple(p.translate(part) for p, part in zip(self._blocks, np.split(o, self._splits)))
        return Polytope._trusted(self.A, self.b + self.A @ o, self._center + o, self._radius, blocks)

    # ----------------------------------------------------------------- properties
    @property
    def dim(self) -> int:
        """Dimension ``n`` of the space (columns of ``A``)."""
        return self.A.shape[1]

    @property
    def center(self) -> FloatArray:
        """A Chebyshev centre: the centre of a largest inscribed ball (the midpoint for a box)."""
        return self._center

    @property
    def inradius(self) -> float:
        """Radius of the largest inscribed ball = the largest depth ``max_y min_i (b_i - a_i . y)``."""
        return self._radius

    @property
    def blocks(self) -> tuple[Polytope, ...]:
        """The factors of a product polytope, in order; ``(self,)`` for any other polytope."""
        return self._blocks or (self,)

    @cached_property
    def _box(self) -> tuple[FloatArray, FloatArray] | None:
        return _box_bounds(self.A, self.b)

    @cached_property
    def _segments(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """2-D facets as ``(starts, spans, 1 / |span|^2)``, counter-clockwise."""
        starts, ends = _polygon_edges(self.A, self.b)
        span = ends - starts
        return starts, span, 1.0 / np.einsum("ek,ek->e", span, span)

    @cached_property
    def _splits(self) -> list[int]:
        """Column indices where the blocks of a product start (after the first)."""
        return np.cumsum([p.dim for p in self._blocks])[:-1].tolist()

    def vertices(self) -> FloatArray:
        """The vertices of a 2-D polytope (facet ends, from the halfspaces), counter-clockwise,
        starting at the lowest vertex (the leftmost of those at the lowest y)."""
        if self.dim != 2:
            raise GeometryError(f"vertices() needs a 2-D polytope; this one is {self.dim}-D")
        starts = self._segments[0]
        tol = _tolerance(self.b)
        corners = starts[np.linalg.norm(starts - np.roll(starts, 1, axis=0), axis=1) > tol]
        lowest = corners[:, 1] <= corners[:, 1].min() + tol
        first = int(np.flatnonzero(lowest)[corners[lowest, 0].argmin()])
        return np.roll(corners, -first, axis=0) + 0.0

    # ----------------------------------------------------------------- distances
    def _points(self, points: ArrayLike) -> tuple[FloatArray, bool]:
        """Points as an ``(N, n)`` array, and whether a single point ``(n,)`` was given."""
        y = np.asarray(points, dtype=float)
        if y.ndim == 2 and y.shape[1] == self.dim:
            return y, False
        if y.ndim == 1 and y.shape[0] == self.dim:
            return y[None, :], True
        raise GeometryError(
            f"points must have shape (N, {self.dim}) or ({self.dim},) for this {self.dim}-D polytope; "
            f"got shape {y.shape}"
        )

    def _depth(self, y: FloatArray) -> FloatArray:
        """``min_i (b_i - a_i . y)`` per point: the depth inside, minus the largest violation outside."""
        return (self.b - y @ self.A.T).min(axis=1)

    def _project(self, y: FloatArray) -> FloatArray:
        """Euclidean projection ``argmin_{x in P} ||y - x||`` of every point (the point itself if inside)."""
        box = self._box
        if box is not None:
            return np.minimum(np.maximum(y, box[0]), box[1])
        if self._blocks:
            parts = np.split(y, self._splits, axis=1)
            return np.hstack([p._project(part) for p, part in zip(self._blocks, parts)])
        inside = self._depth(y) >= 0
        if self.dim == 2:
            gx, gy = _segment_gaps(y, self._segments)
            nearest = (gx * gx + gy * gy).argmin(axis=1)[:, None]
            gap = np.hstack([np.take_along_axis(gx, nearest, 1), np.take_along_axis(gy, nearest, 1)])
            return np.where(inside[:, None], y, y - gap)
        projected = y.copy()
        projected[~inside] = _least_distance_projection(self.A, self.b, y[~inside])
        return projected

    def _distance(self, y: FloatArray, depth: FloatArray) -> FloatArray:
        """Euclidean distance ``min_{x in P} ||y - x||`` per point (0 inside), given ``depth = self._depth(y)``."""
        box = self._box
        if box is not None:
            excess = np.maximum(np.maximum(box[0] - y, y - box[1]), 0.0)
            return np.sqrt(np.einsum("ik,ik->i", excess, excess))
        if self._blocks:
            parts = np.split(y, self._splits, axis=1)
            block = np.array([p._distance(part, p._depth(part)) for p, part in zip(self._blocks, parts)])
            return np.sqrt(np.einsum("kn,kn->n", block, block))
        if self.dim == 2:
            gx, gy = _segment_gaps(y, self._segments)
            return np.where(depth < 0, np.sqrt((gx * gx + gy * gy).min(axis=1)), 0.0)
        gap = y - self._project(y)
        return np.sqrt(np.einsum("ik,ik->i", gap, gap))

    def signed_distance(self, points: ArrayLike) -> FloatArray | float:
        """``Dist(y, P)`` per point: ``min_i (b_i - a_i . y)`` inside, ``-||y - proj_P(y)||`` outside.

        ``points`` of shape ``(N, n)`` give shape ``(N,)``; one point ``(n,)`` gives a float.
        Product polytopes: the minimum block depth if inside every block, else
        ``-sqrt(sum_k dist_k^2)``.  Outside, ``-dist <= -max_i(a_i . y - b_i) < 0`` is enforced
        against round-off, so the sign always agrees with :meth:`contains`.
        """
        y, single = self._points(points)
        box = self._box
        if box is not None:  # the same numbers as below in fewer steps: a_i . y is exactly +-y_j here
            gap = np.maximum(box[0] - y, y - box[1])  # per axis, how far outside its slab
            depth = -gap.max(axis=1)
            outside = depth < 0
            if outside.any():
                excess = np.maximum(gap, 0.0)
                depth = np.where(outside, np.minimum(-np.sqrt(np.einsum("ik,ik->i", excess, excess)), depth), depth)
            return float(depth[0]) if single else depth
        depth = self._depth(y)
        if (depth < 0).any():
            depth = np.where(depth < 0, np.minimum(-self._distance(y, depth), depth), depth)
        return float(depth[0]) if single else depth

    def closest_boundary_point(self, points: ArrayLike) -> FloatArray:
        """Nearest point of the boundary of ``P``: ``y + s_i a_i`` on the nearest facet ``i`` inside
        (``s_i = b_i - a_i . y``, the depth), the projection onto ``P`` outside.  Shape as ``points``."""
        y, single = self._points(points)
        slack = self.b - y @ self.A.T
        facet = slack.argmin(axis=1)
        depth = slack[np.arange(len(y)), facet]
        nearest = y + depth[:, None] * self.A[facet]
        outside = depth < 0
        if outside.any():
            nearest[outside] = self._project(y[outside])
        return nearest[0] if single else nearest

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """``A y <= b + tol`` per point (``(N,)`` booleans, or a bool for one point)."""
        y, single = self._points(points)
        inside = self._depth(y) >= -tol
        return bool(inside[0]) if single else inside

    def __repr__(self) -> str:
        box = self._box
        if box is not None:
            return f"Polytope.box(lo={_fmt(box[0])}, hi={_fmt(box[1])})"
        kind = f", product of {len(self._blocks)}" if self._blocks else ""
        return f"Polytope(dim={self.dim}, halfspaces={len(self.b)}{kind})"


def _block_diagonal(blocks: Sequence[FloatArray]) -> FloatArray:
    """The block-diagonal matrix ``diag(B_1, ..., B_L)`` of these 2-D arrays."""
    joint = np.zeros(np.sum([block.shape for block in blocks], axis=0))
    r = c = 0
    for block in blocks:
        joint[r:r + block.shape[0], c:c + block.shape[1]] = block
        r, c = r + block.shape[0], c + block.shape[1]
    return joint


def _margin(margin: float) -> float:
    """A margin must be a finite number ``>= 0``."""
    if not (np.isfinite(m := float(margin)) and m >= 0):
        raise GeometryError(f"margin must be a finite number >= 0; got {margin!r}")
    return m


def same_regions(a: Mapping[str, Polytope], b: Mapping[str, Polytope]) -> bool:
    """The same names with the same ``A x <= b`` sets (exactly: a region that moved is another set)."""
    return set(a) == set(b) and all(a[n].A.shape == b[n].A.shape and np.array_equal(a[n].A, b[n].A)
                                    and np.array_equal(a[n].b, b[n].b) for n in a)
