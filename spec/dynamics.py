"""Discrete-time linear robot models ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k``.

The default model is the flat output of a unicycle (DESIGN.md §2): a double
integrator per axis with state ``[x, y, vx, vy]`` and input ``[ax, ay]``,
sampled exactly with a zero-order hold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spec.errors import MtlplanError
from spec.geometry import Polytope


@dataclass(frozen=True, eq=False)
class Dynamics:
    """A sampled linear model with box bounds on the input and the state.

    ``u_min <= u_k <= u_max`` and ``x_min <= x_k <= x_max`` (entries may be
    ``+-inf``); ``dt`` is the sampling period in seconds.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        for name in ("A", "B", "C", "u_min", "u_max", "x_min", "x_max"):
            value = np.array(getattr(self, name), dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        nx = self.A.shape[0] if self.A.ndim == 2 else -1
        problems = []
        if self.A.ndim != 2 or self.A.shape != (nx, nx) or nx == 0:
            problems.append(f"A must be a non-empty square matrix, got shape {self.A.shape}")
        elif self.B.ndim != 2 or self.B.shape[0] != nx or self.B.shape[1] == 0:
            problems.append(f"B must have {nx} rows and at least one column, got shape {self.B.shape}")
        elif self.C.ndim != 2 or self.C.shape[1] != nx or self.C.shape[0] == 0:
            problems.append(f"C must have {nx} columns and at least one row, got shape {self.C.shape}")
        else:
            nu = self.B.shape[1]
            for name, size in (("u_min", nu), ("u_max", nu), ("x_min", nx), ("x_max", nx)):
                if getattr(self, name).shape != (size,):
                    problems.append(f"{name} must have {size} entries, got shape {getattr(self, name).shape}")
            if not problems:
                if np.any(self.u_min > self.u_max):
                    problems.append("u_min must not exceed u_max")
                if np.any(self.x_min > self.x_max):
                    problems.append("x_min must not exceed x_max")
        if not self.dt > 0:
            problems.append(f"dt must be positive, got {self.dt}")
        if problems:
            raise MtlplanError("; ".join(problems))

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    @property
    def ny(self) -> int:
        return self.C.shape[0]


def double_integrator(dt: float, dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold sampling of ``p'' = a`` in ``dim`` axes.

    State ``[p, v]`` (positions then velocities): ``Ad = [[I, dt I], [0, I]]``,
    ``Bd = [[dt^2/2 I], [dt I]]``.
    """
    eye, zero = np.eye(dim), np.zeros((dim, dim))
    A = np.block([[eye, dt * eye], [zero, eye]])
    B = np.vstack([0.5 * dt * dt * eye, dt * eye])
    return A, B


def flat_state(pose: tuple[float, float, float], speed: float) -> np.ndarray:
    """The flat-unicycle state ``(x, y, v cos theta, v sin theta)`` of a unicycle at ``pose = (x, y, theta)``
    moving at signed forward speed ``v``."""
    x, y, theta = pose
    return np.array([x, y, speed * math.cos(theta), speed * math.sin(theta)])


def flat_unicycle(dt: float, a_max: float, v_max: float) -> Dynamics:
    """The unicycle's flat-output model (eq. 4.27-4.30): a planar double integrator.

    State ``[x, y, vx, vy]``, input ``[ax, ay]``, output ``(x, y)``;
    ``|a| <= a_max`` and ``|v| <= v_max`` per axis, positions unbounded.
    For ``dt = 0.5``: ``Ad = [[1,0,.5,0],[0,1,0,.5],[0,0,1,0],[0,0,0,1]]``,
    ``Bd = [[.125,0],[0,.125],[.5,0],[0,.5]]``.
    """
    if not (a_max > 0 and v_max > 0):
        raise MtlplanError(f"a_max and v_max must be positive, got a_max={a_max}, v_max={v_max}")
    A, B = double_integrator(dt)
    C = np.hstack([np.eye(2), np.zeros((2, 2))])
    return Dynamics(
        A=A,
        B=B,
        C=C,
        u_min=np.full(2, -a_max),
        u_max=np.full(2, a_max),
        x_min=np.array([-np.inf, -np.inf, -v_max, -v_max]),
        x_max=np.array([np.inf, np.inf, v_max, v_max]),
        dt=dt,
    )


def workspace_box(workspace: Polytope) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of a polytope given as an axis box (rows ``±e_i``) or any 2-D polygon."""
    points = workspace.vertices()
    return points.min(axis=0), points.max(axis=0)


def state_limits(dynamics: Dynamics, workspace: Polytope | None) -> tuple[np.ndarray, np.ndarray]:
    """The state box, narrowed by the workspace's bounding box on every state an output row selects."""
    lo, hi = dynamics.x_min.copy(), dynamics.x_max.copy()
    if workspace is None:
        return lo, hi
    box_lo, box_hi = workspace_box(workspace)
    for row, (w_lo, w_hi) in zip(dynamics.C, zip(box_lo, box_hi)):
        picked = np.flatnonzero(row)
        if len(picked) == 1 and row[picked[0]] == 1.0:
            lo[picked[0]] = max(lo[picked[0]], w_lo)
            hi[picked[0]] = min(hi[picked[0]], w_hi)
    return lo, hi
