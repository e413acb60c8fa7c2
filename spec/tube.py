"""The tracking tube (DESIGN.md §4): how far the executed robot can be from its plan's continuous motion.

Shared by the agent (which tracks with it), the hub (which plans separation
with it) and the deploy layer (which checks the margins against it), so it
lives here, pure, on the model matrices only.

Tube: the plan's nominal ``(X_k, v_k)`` is tracked with ``u_k = v_k + K (X_k - X_nom_k)``
(the ``u = K x + v`` of eq. 2.39 with ``v = v_k - K X_nom_k``).  With
``A_cl = A + B K`` stable and ``P`` solving ``A_cl^T P A_cl <= P``, scaled so
``P >= C^T C``, the function ``psi(e) = sqrt(e^T P e)`` never grows along the
closed loop and bounds the output error: ``|C e| <= psi(e)``.  A plan with
robustness ``r`` is therefore certified for the real robot while
``psi(X - X_nom) <= r`` (the tube radius).

Tube bound (:func:`tube_bound`), how far the executed robot can be from the
plan's continuous motion.  The real step is the model's step plus a drift,
``e_{k+1} = A_cl e_k + w_k``; assume ``psi(w_k) <= W = f a_max dt^2``
(:data:`DRIFT_FRACTION` f: the unicycle and the physics against the double
integrator) and that the tracked input stays inside the input box (no
clipping).  The simulated robot earns the assumption with its onboard loop
(:class:`env.world.FlatDrive`: it follows the model's motion of the step at
the physics rate, turning on the spot as a unicycle must and catching up
with the drive's headroom above ``a_max``); every run measures it
(``tracking.max_drift`` against ``drift_bound``) and the record says when it
failed.
``psi`` contracts by ``lambda = ||P^1/2 A_cl P^-1/2||_2 < 1`` per step, so from
``e_0 = 0`` (a plan starts at the measured state) ``psi(e_k) <= W / (1 - lambda)``
at every sample.  Within a step, at ``t`` in ``[0, dt]`` with ``u = v + K e_k``
held, the model's position error is ``M(t) e_k`` with
``M(t) = C + t C_v + (t^2 / 2) K`` (``C_v`` picks the velocity), at most
``gamma psi(e_k)`` with ``gamma = max_t ||M(t) P^-1/2||_2``, plus the drift
accumulated in the step (at most ``W``).  Hence every point of the executed
path is within ``delta = gamma W / (1 - lambda) + W`` of the nominal curve, and
a body of radius ``r`` stays clear of what the plan avoids by ``rho`` when
``rho >= r + delta``; two bodies whose plans keep ``safety_radius + 2 delta``
apart keep ``safety_radius`` apart (:func:`planned_separation`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# DESIGN.md §4: the printed gain, stabilising for the flat unicycle model at dt = 0.5.
PRINTED_K = np.array([[-1.25, 0.0, -2.39, 0.0], [0.0, -1.25, 0.0, -2.39]])
#: assumed bound W on the physics' drift per control step, in psi (m), as a fraction of ``a_max dt^2`` (how far
#: the largest acceleration moves the robot in a step): how far one executed step may end from the model's
#: step ``A x + B u`` under the same input.  Each run measures it (``tracking.max_drift``): below 0.01 m in the
#: default and team12 runs, below 0.02 m on hard manoeuvres (tests/test_tracking.py), against W = 0.03 m there.
DRIFT_FRACTION = 0.06


@dataclass(frozen=True)
class Tube:
    """Tracking gain ``K``, metric ``P`` (``psi(e) = sqrt(e^T P e)``) and closed loop ``A + B K``."""

    K: np.ndarray
    P: np.ndarray
    A_cl: np.ndarray

    def psi(self, error: np.ndarray) -> float:
        e = np.asarray(error, dtype=float)
        return float(math.sqrt(max(0.0, e @ self.P @ e)))


def tracked_input(tube: Tube, x: np.ndarray, x_nom: np.ndarray, v_nom: np.ndarray,
                  u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """The tube's tracking law ``u = v_nom + K (x - x_nom)``, clipped to the input box ``[u_min, u_max]``."""
    return np.clip(np.asarray(v_nom, float) + tube.K @ (np.asarray(x, float) - np.asarray(x_nom, float)),
                   u_min, u_max)


def design_tube(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> Tube:
    """The tube of DESIGN.md §4 for ``x+ = A x + B u``, ``y = C x``.

    ``K`` = the printed gain if it stabilises this model, else the discrete LQR
    gain for ``Q = I, R = I``.  ``P`` solves ``A_cl^T P A_cl - P = -I`` (so
    ``A_cl^T P A_cl < P``) scaled by ``lambda_max(C P^-1 C^T)`` so that
    ``P >= C^T C``.
    """
    A, B, C = (np.asarray(m, dtype=float) for m in (A, B, C))
    K = PRINTED_K if PRINTED_K.shape == (B.shape[1], A.shape[0]) else None
    if K is None or max(abs(np.linalg.eigvals(A + B @ K))) >= 1.0:
        S = _solve_dare(A, B)
        K = -np.linalg.solve(B.T @ S @ B + np.eye(B.shape[1]), B.T @ S @ A)
    A_cl = A + B @ K
    P = _solve_discrete_lyapunov(A_cl.T, np.eye(A.shape[0]))
    P = 0.5 * (P + P.T)
    scale = float(max(np.linalg.eigvalsh(C @ np.linalg.solve(P, C.T))))
    return Tube(K=K, P=P * scale, A_cl=A_cl)


def _solve_dare(A: np.ndarray, B: np.ndarray, tol: float = 1e-12, max_doublings: int = 64) -> np.ndarray:
    """The stabilising ``S`` of ``S = A^T S A - A^T S B (I + B^T S B)^-1 B^T S A + I`` (``Q = R = I``).

    Structure-preserving doubling (Chu, Fan & Lin 2005): from ``A_0 = A, G_0 = B B^T, H_0 = Q``,
    ``W = I + G_k H_k``, ``A_k+1 = A_k W^-1 A_k``, ``G_k+1 = G_k + A_k W^-1 G_k A_k^T``,
    ``H_k+1 = H_k + A_k^T H_k W^-1 A_k``; ``H_k -> S`` quadratically.
    """
    n = A.shape[0]
    a, g, h = A.copy(), B @ B.T, np.eye(n)
    for _ in range(max_doublings):
        w = np.eye(n) + g @ h
        w_a = np.linalg.solve(w, a)
        h_next = h + a.T @ h @ w_a
        g = g + a @ np.linalg.solve(w, g) @ a.T
        a = a @ w_a
        converged = float(np.linalg.norm(h_next - h)) <= tol * max(1.0, float(np.linalg.norm(h_next)))
        h = h_next
        if converged:
            return 0.5 * (h + h.T)
    raise ValueError("the tracking model's Riccati equation did not converge (is (A, B) stabilisable?)")


def _solve_discrete_lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``X`` with ``a X a^T - X + q = 0``, from ``(I - a (x) a) vec X = vec q`` (row-major ``vec``)."""
    n = a.shape[0]
    return np.linalg.solve(np.eye(n * n) - np.kron(a, a), q.ravel()).reshape(n, n)


def _symmetric_sqrt(P: np.ndarray) -> np.ndarray:
    """The principal square root ``V diag(sqrt w) V^T`` of a symmetric positive definite ``P``."""
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    return (V * np.sqrt(w)) @ V.T


@dataclass(frozen=True)
class TubeBound:
    """The tube's numbers (see the module docstring): ``delta = gamma W / (1 - lambda) + W``."""

    contraction: float  # lambda
    spread: float  # gamma
    drift: float  # W
    at_samples: float  # W / (1 - lambda): bound on psi(e_k)
    delta: float  # bound on the distance of the executed path from the nominal curve (m)


def drift_bound(u_min: np.ndarray, u_max: np.ndarray, dt: float) -> float:
    """The assumed drift per step ``W = DRIFT_FRACTION * a_max * dt^2``, ``a_max`` the largest input bound."""
    a_max = float(np.max(np.abs(np.concatenate([np.asarray(u_min, float), np.asarray(u_max, float)]))))
    return DRIFT_FRACTION * a_max * dt * dt


def tube_bound(tube: Tube, dt: float, drift: float, samples: int = 101) -> TubeBound:
    """``lambda``, ``gamma`` (on ``samples`` times in ``[0, dt]``) and ``delta`` for the flat model's tube
    (states ``[position, velocity]``) under a drift of at most ``drift`` per step."""
    root = _symmetric_sqrt(tube.P)
    inv_root = np.linalg.inv(root)
    contraction = float(np.linalg.norm(root @ tube.A_cl @ inv_root, 2))
    if contraction >= 1.0:
        return TubeBound(contraction, math.inf, drift, math.inf, math.inf)
    ny = tube.K.shape[0]
    spread = max(float(np.linalg.norm((np.hstack([np.eye(ny), t * np.eye(ny)]) + 0.5 * t * t * tube.K) @ inv_root, 2))
                 for t in np.linspace(0.0, dt, samples))
    at_samples = drift / (1.0 - contraction)
    return TubeBound(contraction, spread, drift, at_samples, spread * at_samples + drift)




def dynamics_tube(dynamics) -> TubeBound | None:
    """The tube bound of a robot with this model (a :class:`spec.dynamics.Dynamics`) tracking its plans;
    None for a model the tracker does not drive (states that are not ``[position, velocity]``)."""
    d = dynamics
    if d.nx != 2 * d.ny:
        return None
    return tube_bound(design_tube(d.A, d.B, d.C), d.dt, drift_bound(d.u_min, d.u_max, d.dt))


def planned_separation(safety_radius: float, bound: TubeBound | None) -> float:
    """The centre distance plans must keep, ``safety_radius + 2 delta``, so that two executed robots,
    each within ``delta`` of its plan's motion, keep ``safety_radius`` (just the radius without a tube)."""
    return safety_radius if bound is None else safety_radius + 2.0 * bound.delta
