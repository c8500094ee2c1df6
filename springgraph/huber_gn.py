"""Gauss-Newton on a Huber objective (sparse): the Huber fits of :mod:`springgraph.spline_fit`.

Minimises, over ``x``, with residuals ``r(x)`` (the first ``n_robust`` Huber, the rest plain)

    F(x) = sum_{q < n_robust} rho_c(r_q) + 1/2 sum_{q >= n_robust} r_q^2,
    rho_c(r) = r^2 / 2 (|r| <= c),  c |r| - c^2 / 2 (|r| > c),

by Gauss-Newton steps ``(J^T H J) dx = -J^T psi(r)``, ``psi = rho_c'`` (``r`` clipped to
``[-c, c]``), whose curvature ``H`` is 1 inside and ``beta c / |r|`` outside:

- ``beta = 1`` is IRLS (the weights ``rho_c'(r) / r``): its quadratic model majorises ``F`` (for
  linear ``r``), so its full step never increases ``F``, but it converges only linearly, at a
  rate set by the share of residuals outside;
- ``beta -> 0`` is Newton's step with the Huber loss's own curvature (0 outside), which
  converges in a few steps once the set of residuals outside stops changing (finitely for
  linear ``r``), but overshoots where that set is still changing or where only residuals
  outside hold a direction.

``beta`` adapts like Levenberg-Marquardt's damping: a full step that meets the Armijo test is
taken and ``beta`` drops tenfold (to ``beta_min``); one that fails raises ``beta`` tenfold and the
step is recomputed; at ``beta = 1`` a failing step is backtracked. The stationary points are those
of IRLS.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

__all__ = ["huber_loss", "huber_objective", "huber_gauss_newton"]


def huber_loss(r: np.ndarray, c: float) -> np.ndarray:
    """Huber's ``rho(|r|)`` elementwise: ``r^2 / 2`` inside ``c``, ``c |r| - c^2 / 2`` outside."""
    a = np.abs(r)
    return np.where(a <= c, 0.5 * a * a, c * a - 0.5 * c * c)


def huber_objective(r: np.ndarray, n_robust: int, c: float) -> float:
    """``F`` of the module docstring for residuals ``r``."""
    return float(huber_loss(r[:n_robust], c).sum() + 0.5 * np.dot(r[n_robust:], r[n_robust:]))


def huber_gauss_newton(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], sp.spmatrix],
                       x0: np.ndarray, n_robust: int, c: float, xtol: float, max_iter: int = 100,
                       beta_min: float = 1e-3) -> tuple[np.ndarray, dict]:
    """Minimiser of the Huber objective ``F`` (module docstring) from ``x0``.

    ``fun(x)`` the residuals, ``jac(x)`` their sparse Jacobian; stops when a step's largest
    component is below ``xtol`` (units of ``x``; taken when it decreases ``F``), when
    backtracking at ``beta = 1`` cannot decrease ``F``, or after ``max_iter`` linear solves.
    Returns ``x`` and ``info`` (``iterations``: linear solves, ``nfev``, ``cost`` = F, ``beta`` at the end).
    """
    x = np.asarray(x0, float).copy()
    r = fun(x)
    F = huber_objective(r, n_robust, c)
    nfev, it, beta = 1, 0, beta_min
    J = g = None
    while it < max_iter:
        it += 1
        if J is None:  # new linearisation point
            J = sp.csr_matrix(jac(x))
            a = np.maximum(np.abs(r[:n_robust]), 1e-300)
            inside = a <= c
            psi = r.copy()
            psi[:n_robust] = np.clip(r[:n_robust], -c, c)
            g = J.T @ psi
        h = np.ones(len(r))
        h[:n_robust] = np.where(inside, 1.0, beta * c / a)
        dx = -splu((J.T @ sp.diags(h) @ J).tocsc(), permc_spec="MMD_AT_PLUS_A").solve(g)
        slope = float(g @ dx)
        r_new = fun(x + dx)
        nfev += 1
        F_new = huber_objective(r_new, n_robust, c)
        step = 1.0
        if not F_new <= F + 1e-4 * slope:
            if np.max(np.abs(dx)) < xtol:  # a step below xtol that rounding keeps from decreasing F: converged
                break
            if beta < 1.0:  # the model overshot: towards IRLS
                beta = min(1.0, 10.0 * beta)
                continue
            while not F_new <= F + 1e-4 * step * slope and step >= 1e-6:
                step *= 0.5
                r_new = fun(x + step * dx)
                nfev += 1
                F_new = huber_objective(r_new, n_robust, c)
            if not F_new < F:  # no decrease left: at the minimum to rounding
                break
        else:
            beta = max(beta_min, 0.1 * beta)
        x, r, F = x + step * dx, r_new, F_new
        J = None
        if step == 1.0 and np.max(np.abs(dx)) < xtol:
            break
    return x, dict(iterations=it, nfev=nfev, cost=F, beta=beta)
