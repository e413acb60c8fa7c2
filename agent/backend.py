"""Solver back ends behind one small incremental interface.

A model is ``min c^T x  s.t.  row_lo <= M x <= row_hi,  col_lo <= x <= col_hi,
x_j integer for j in J``. Columns and rows are only appended, or cut off at the
end (:meth:`LinearModel.truncate`), so the planner can add the constraint of a
critical point, try a face, and take it back without rebuilding.

* :class:`HighsModel` keeps one HiGHS instance (highspy low-level arrays), so a
  re-solve after appended rows starts the dual simplex from the last basis.
* :class:`PulpModel` keeps the arrays and hands a fresh ``pulp.LpProblem`` to
  any PuLP solver by name (CBC is bundled) at every solve.
"""
from __future__ import annotations

import inspect
import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Protocol

import numpy as np

from spec.errors import MtlplanError, UnknownNameError, UsageError

#: the native back end; every other solver name is a PuLP solver name
HIGHS = "highs"


@dataclass(frozen=True)
class Rows:
    """A block of rows ``lower <= M x <= upper`` with M in CSR form (starts, index, value)."""

    lower: np.ndarray
    upper: np.ndarray
    starts: np.ndarray
    index: np.ndarray
    value: np.ndarray

    @property
    def count(self) -> int:
        return len(self.lower)

    @cached_property
    def per_row(self) -> tuple[list[list[int]], list[list[float]]]:
        """Per row, its column indices and values as Python lists (to change rows one coefficient at a time)."""
        bounds = self.starts.tolist() + [len(self.index)]
        index, value = self.index.tolist(), self.value.tolist()
        spans = [slice(bounds[i], bounds[i + 1]) for i in range(self.count)]
        return [index[s] for s in spans], [value[s] for s in spans]

    @staticmethod
    def from_dense(matrix: np.ndarray, columns: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> Rows:
        """Rows ``lower <= matrix @ x[columns] <= upper``, zero coefficients dropped
        (``columns``: one index vector for all rows, or one per row)."""
        matrix = np.atleast_2d(np.asarray(matrix, dtype=float))
        columns = np.asarray(columns)
        keep = matrix != 0.0
        starts = np.zeros(len(matrix), dtype=np.int32)
        np.cumsum(keep.sum(axis=1)[:-1], out=starts[1:])
        index = columns[keep] if columns.ndim == 2 else columns[np.nonzero(keep)[1]]
        return Rows(np.asarray(lower, float).reshape(-1), np.asarray(upper, float).reshape(-1),
                    starts, index.astype(np.int32), matrix[keep])

    @staticmethod
    def stack(blocks: list[Rows]) -> Rows:
        """All rows of ``blocks``, in order."""
        offsets = np.cumsum([0] + [len(b.index) for b in blocks[:-1]])
        return Rows(
            np.concatenate([b.lower for b in blocks]),
            np.concatenate([b.upper for b in blocks]),
            np.concatenate([b.starts + off for b, off in zip(blocks, offsets)]).astype(np.int32),
            np.concatenate([b.index for b in blocks]).astype(np.int32),
            np.concatenate([b.value for b in blocks]),
        )


@dataclass(frozen=True)
class Solution:
    """Outcome of one solve: ``status`` is "optimal", "infeasible" or "timeout"
    (``x`` holds an incumbent after a timeout when one was found)."""

    status: str
    x: np.ndarray | None
    objective: float
    seconds: float
    integer: bool
    #: LP only: the row duals (None for a MILP or when the back end gives none)
    duals: np.ndarray | None = None


class LinearModel(Protocol):
    """What the planner needs from a MILP solver."""

    @property
    def num_cols(self) -> int: ...

    @property
    def num_rows(self) -> int: ...

    @property
    def num_integer(self) -> int: ...

    def add_columns(self, lower: np.ndarray, upper: np.ndarray, cost: np.ndarray,
                    integer: bool = False) -> np.ndarray: ...

    def add_rows(self, rows: Rows) -> np.ndarray: ...

    def set_col_bounds(self, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None: ...

    def set_row_bounds(self, rows: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None: ...

    def change_rows(self, first: int, old: Rows, new: Rows) -> None: ...

    def truncate(self, num_cols: int, num_rows: int) -> None: ...

    def set_objective(self, cost: np.ndarray) -> None: ...

    def solve(self, time_limit_s: float | None = None) -> Solution: ...

    def conflict_rows(self) -> list[int] | None: ...

    def start_from(self, values: np.ndarray, time_limit_s: float | None = None) -> bool: ...

    def set_basis(self, basic_cols: np.ndarray, basic_rows: np.ndarray) -> bool: ...


@dataclass(frozen=True)
class SolverSettings:
    """Solver choice and the knobs every back end understands."""

    solver: str = HIGHS
    threads: int = 1
    seed: int = 0
    #: extra HiGHS options (name, value) for pure LPs and for MILPs, chosen by measurement
    highs_lp_options: tuple[tuple[str, bool | int | float | str], ...] = ()
    highs_mip_options: tuple[tuple[str, bool | int | float | str], ...] = ()
    #: the MILP options of the full encoding when fast mode hands a problem to it (its routes, its decisions)
    highs_full_options: tuple[tuple[str, bool | int | float | str], ...] = ()


def check_solver(name: str) -> None:
    """Raise unless ``name`` is "highs" or a PuLP solver available here."""
    if name == HIGHS:
        return
    import pulp

    known = pulp.listSolvers()
    if name not in known:
        raise UnknownNameError("solver", name, [HIGHS, *known], "PlannerOptions.solver")
    available = pulp.listSolvers(onlyAvailable=True)
    if name not in available:
        raise UsageError("planner options", "solver",
                            f"{name!r} is not installed on this machine; available: {', '.join([HIGHS, *available])}")


def new_model(settings: SolverSettings) -> LinearModel:
    """An empty model for ``settings.solver``."""
    check_solver(settings.solver)
    if settings.solver == HIGHS:
        return HighsModel(settings)
    return PulpModel(settings)


class HighsModel:
    """One persistent HiGHS instance, silent, single-threaded unless told otherwise."""

    def __init__(self, settings: SolverSettings) -> None:
        # the raw core class: highspy.Highs() registers Python callbacks (a cost on
        # every solve) and prints a banner before any option can be set
        from highspy._core import _Highs

        self._h = _Highs()
        h = self._h
        h.setOptionValue("output_flag", False)
        h.setOptionValue("threads", int(settings.threads))
        h.setOptionValue("random_seed", int(settings.seed))
        self._options = {False: settings.highs_lp_options, True: settings.highs_mip_options}
        self._defaults = {name: h.getOptionValue(name)[1] for opts in self._options.values() for name, _ in opts}
        self._current: bool | None = None
        self._integer: list[int] = []

    def _use_options(self, integer: bool) -> None:
        """The option set of the problem kind about to be solved (LP or MILP)."""
        if self._current == integer:
            return
        h = self._h
        chosen = dict(self._options[integer])
        for name, default in self._defaults.items():
            value = chosen.get(name, default)
            if h.setOptionValue(name, value).name != "kOk":
                raise MtlplanError(f"HiGHS rejected option {name} = {value!r}")
        self._current = integer

    @property
    def num_cols(self) -> int:
        return self._h.getNumCol()

    @property
    def num_rows(self) -> int:
        return self._h.getNumRow()

    @property
    def num_integer(self) -> int:
        return len(self._integer)

    def add_columns(self, lower: np.ndarray, upper: np.ndarray, cost: np.ndarray, integer: bool = False) -> np.ndarray:
        first = self.num_cols
        n = len(lower)
        cols = np.arange(first, first + n, dtype=np.int32)
        self._h.addVars(n, np.asarray(lower, float), np.asarray(upper, float))
        cost = np.asarray(cost, float)
        if np.any(cost != 0.0):
            self._h.changeColsCost(n, cols, cost)
        if integer:
            self._h.changeColsIntegrality(n, cols, np.ones(n, dtype=np.uint8))
            self._integer.extend(cols.tolist())
        return cols

    def add_rows(self, rows: Rows) -> np.ndarray:
        first = self.num_rows
        self._h.addRows(rows.count, rows.lower, rows.upper, len(rows.index), rows.starts, rows.index, rows.value)
        return np.arange(first, first + rows.count, dtype=np.int32)

    def set_col_bounds(self, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        cols = np.asarray(cols, dtype=np.int32)
        self._h.changeColsBounds(len(cols), cols, np.asarray(lower, float), np.asarray(upper, float))

    def set_row_bounds(self, rows: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.int32)
        # present at run time; this highspy's type stubs omit it (a later one may not: then the ignore is unused)
        self._h.changeRowsBounds(len(rows), rows, np.asarray(lower, float), np.asarray(upper, float))  # type: ignore[attr-defined, unused-ignore]

    def change_rows(self, first: int, old: Rows, new: Rows) -> None:
        """Replace the rows from ``first`` on (whose nonzeros are those of ``old``) by the rows of ``new``."""
        h = self._h
        old_cols = old.per_row[0]
        new_cols, new_vals = new.per_row
        for i, cols in enumerate(new_cols):
            row = first + i
            for col in set(old_cols[i]).difference(cols):
                h.changeCoeff(row, col, 0.0)
            for col, value in zip(cols, new_vals[i]):
                h.changeCoeff(row, col, value)
        rows = np.arange(first, first + new.count, dtype=np.int32)
        self._h.changeRowsBounds(new.count, rows, new.lower, new.upper)  # type: ignore[attr-defined, unused-ignore]

    def set_objective(self, cost: np.ndarray) -> None:
        n = self.num_cols
        self._h.changeColsCost(n, np.arange(n, dtype=np.int32), np.asarray(cost, float))

    def truncate(self, num_cols: int, num_rows: int) -> None:
        if self.num_rows > num_rows:
            extra = np.arange(num_rows, self.num_rows, dtype=np.int32)
            self._h.deleteRows(len(extra), extra)
        if self.num_cols > num_cols:
            extra = np.arange(num_cols, self.num_cols, dtype=np.int32)
            self._h.deleteCols(len(extra), extra)
            self._integer = [c for c in self._integer if c < num_cols]

    def solve(self, time_limit_s: float | None = None) -> Solution:
        h = self._h
        self._use_options(bool(self._integer))
        h.setOptionValue("time_limit", math.inf if time_limit_s is None else max(float(time_limit_s), 1e-3))
        t0 = time.perf_counter()
        h.run()
        seconds = time.perf_counter() - t0
        status = h.getModelStatus().name
        known, point = h.getInfoValue("primal_solution_status")  # one field, not the whole info struct
        has_point = known.name == "kOk" and point == 2
        if status == "kOptimal":
            kind = "optimal"
        elif status in ("kInfeasible", "kUnboundedOrInfeasible"):
            kind = "infeasible"
        elif status in ("kTimeLimit", "kInterrupt", "kHighsInterrupt", "kSolutionLimit", "kIterationLimit"):
            kind = "timeout"
        else:
            raise MtlplanError(f"HiGHS stopped with status {status} on a {self.num_rows}-row model")
        x = duals = None
        if has_point and kind != "infeasible":
            solution = h.getSolution()
            x = np.array(solution.col_value)
            if not self._integer and solution.dual_valid:
                duals = np.array(solution.row_dual)
        objective = h.getInfoValue("objective_function_value")[1] if x is not None else math.inf
        return Solution(kind, x, objective, seconds, bool(self._integer), duals)


    def start_from(self, values: np.ndarray, time_limit_s: float | None = None) -> bool:
        """A MIP start for the next solve from the values of the first ``len(values)`` columns (a plan):
        the other columns are completed by a solve with those fixed. False when it has no completion."""
        h = self._h
        lp = h.getLp()
        n = len(values)
        cols = np.arange(n, dtype=np.int32)
        lower, upper = np.array(lp.col_lower_[:n]), np.array(lp.col_upper_[:n])
        fixed = np.clip(values, lower, upper)
        self.set_col_bounds(cols, fixed, fixed)
        try:
            completed = self.solve(time_limit_s)
        finally:
            self.set_col_bounds(cols, lower, upper)
        if completed.status != "optimal" or completed.x is None:
            return False
        all_cols = np.arange(self.num_cols, dtype=np.int32)
        return bool(h.setSolution(len(all_cols), all_cols, completed.x).name == "kOk")

    def set_basis(self, basic_cols: np.ndarray, basic_rows: np.ndarray) -> bool:
        """The next LP solve starts from this basis: these columns and rows basic, every other one nonbasic at
        its lower bound (finite there). False if HiGHS rejects it (then it starts as it would have)."""
        from highspy import HighsBasis, HighsBasisStatus

        lower, basic = HighsBasisStatus.kLower, HighsBasisStatus.kBasic
        cols, rows = [lower] * self.num_cols, [lower] * self.num_rows
        for c in np.asarray(basic_cols).tolist():
            cols[c] = basic
        for r in np.asarray(basic_rows).tolist():
            rows[r] = basic
        basis = HighsBasis()
        basis.col_status, basis.row_status, basis.valid = cols, rows, True
        return self._h.setBasis(basis).name == "kOk"

    def conflict_rows(self) -> list[int] | None:
        """After an infeasible LP: the rows of an irreducible infeasible subsystem (HiGHS's elastic IIS)."""
        if self._integer or self._h.getModelStatus().name != "kInfeasible":
            return None
        self._h.setOptionValue("iis_strategy", 2)
        status, iis = self._h.getIis()
        if status.name != "kOk" or not iis.valid_:
            return None
        return [int(r) for r in iis.row_index_]


class PulpModel:
    """The same model kept as arrays and solved by a PuLP solver chosen by name."""

    def __init__(self, settings: SolverSettings) -> None:
        self._settings = settings
        self._col_lo: list[float] = []
        self._col_hi: list[float] = []
        self._cost: list[float] = []
        self._integer: list[bool] = []
        self._rows: list[tuple[float, float, np.ndarray, np.ndarray]] = []

    @property
    def num_cols(self) -> int:
        return len(self._col_lo)

    @property
    def num_rows(self) -> int:
        return len(self._rows)

    @property
    def num_integer(self) -> int:
        return sum(self._integer)

    def add_columns(self, lower: np.ndarray, upper: np.ndarray, cost: np.ndarray, integer: bool = False) -> np.ndarray:
        first = self.num_cols
        self._col_lo.extend(np.asarray(lower, float).tolist())
        self._col_hi.extend(np.asarray(upper, float).tolist())
        self._cost.extend(np.asarray(cost, float).tolist())
        self._integer.extend([integer] * len(lower))
        return np.arange(first, self.num_cols, dtype=np.int32)

    def add_rows(self, rows: Rows) -> np.ndarray:
        first = self.num_rows
        ends = np.append(rows.starts[1:], len(rows.index))
        for i in range(rows.count):
            lo, hi = rows.starts[i], ends[i]
            self._rows.append((float(rows.lower[i]), float(rows.upper[i]),
                               rows.index[lo:hi].copy(), rows.value[lo:hi].copy()))
        return np.arange(first, self.num_rows, dtype=np.int32)

    def set_col_bounds(self, cols: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        for c, lo, hi in zip(np.asarray(cols).tolist(), np.asarray(lower, float).tolist(),
                             np.asarray(upper, float).tolist()):
            self._col_lo[c], self._col_hi[c] = lo, hi

    def set_row_bounds(self, rows: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        for r, lo, hi in zip(np.asarray(rows).tolist(), np.asarray(lower, float).tolist(),
                             np.asarray(upper, float).tolist()):
            _, _, index, value = self._rows[r]
            self._rows[r] = (lo, hi, index, value)

    def change_rows(self, first: int, old: Rows, new: Rows) -> None:
        ends = np.append(new.starts[1:], len(new.index))
        for i in range(new.count):
            part = slice(new.starts[i], ends[i])
            self._rows[first + i] = (float(new.lower[i]), float(new.upper[i]),
                                     new.index[part].copy(), new.value[part].copy())

    def set_objective(self, cost: np.ndarray) -> None:
        self._cost = np.asarray(cost, float).tolist()

    def truncate(self, num_cols: int, num_rows: int) -> None:
        del self._rows[num_rows:]
        for store in (self._col_lo, self._col_hi, self._cost, self._integer):
            del store[num_cols:]

    def conflict_rows(self) -> list[int] | None:
        """PuLP solvers report no IIS through PuLP."""
        return None

    def start_from(self, values: np.ndarray, time_limit_s: float | None = None) -> bool:
        """No MIP starts through PuLP here: the next solve starts cold."""
        return False

    def set_basis(self, basic_cols: np.ndarray, basic_rows: np.ndarray) -> bool:
        """No starting bases through PuLP: every solve starts cold."""
        return False

    def solve(self, time_limit_s: float | None = None) -> Solution:
        import pulp

        def bound(v: float) -> float | None:
            return None if math.isinf(v) else v

        problem = pulp.LpProblem("mtlplan", pulp.LpMinimize)
        xs = [
            problem.add_variable(f"x{j}", bound(lo), bound(hi), pulp.LpInteger if integer else pulp.LpContinuous)
            for j, (lo, hi, integer) in enumerate(zip(self._col_lo, self._col_hi, self._integer))
        ]
        problem += pulp.lpSum(c * xs[j] for j, c in enumerate(self._cost) if c != 0.0)
        for i, (lo, hi, index, value) in enumerate(self._rows):
            expr = pulp.lpSum(v * xs[j] for j, v in zip(index.tolist(), value.tolist()))
            if lo == hi:
                problem += (expr == lo, f"r{i}")
            else:
                if not math.isinf(lo):
                    problem += (expr >= lo, f"r{i}l")
                if not math.isinf(hi):
                    problem += (expr <= hi, f"r{i}u")
        wanted: dict = {"msg": False, "threads": self._settings.threads}
        if time_limit_s is not None:
            wanted["timeLimit"] = max(float(time_limit_s), 1e-3)
        solver_class = type(pulp.getSolver(self._settings.solver))
        accepted = inspect.signature(solver_class.__init__).parameters
        kwargs = {k: v for k, v in wanted.items() if k in accepted}  # e.g. GLPK_CMD takes no threads
        solver = pulp.getSolver(self._settings.solver, **kwargs)
        t0 = time.perf_counter()
        problem.solve(solver)
        seconds = time.perf_counter() - t0
        status = problem.sol_status
        if status in (pulp.LpSolutionInfeasible, pulp.LpSolutionUnbounded) or (
            status == pulp.LpSolutionNoSolutionFound and problem.status == pulp.LpStatusInfeasible
        ):
            return Solution("infeasible", None, math.inf, seconds, any(self._integer))
        if status == pulp.LpSolutionNoSolutionFound:
            return Solution("timeout", None, math.inf, seconds, any(self._integer))
        x = np.array([v.varValue if v.varValue is not None else 0.0 for v in xs], dtype=float)
        kind = "optimal" if status == pulp.LpSolutionOptimal else "timeout"
        return Solution(kind, x, float(np.dot(self._cost, x)), seconds, any(self._integer))
