"""Gauss-Newton on a Huber objective (sparse): the Huber rotation fit of :mod:`springgraph.spline_fit`.

Minimises, over ``x``, with residuals ``r(x)`` (the first ``n_robust`` Huber, the rest plain)

    F(x) = sum_{q < n_robust} rho_c(r_q) + 1/2 sum_{q >= n_robust} r_q^2,
    rho_c(r) = r^2 / 2 (|r| <= c),  c |r| - c^2 / 2 (|r| > c),

by Gauss-Newton steps with the Huber loss's own curvature (``rho'' = 1`` inside, 0 outside;
outside a ``1e-3`` fraction of the IRLS weight ``c / |r|`` keeps the normal matrix definite),

    (J^T H J) dx = -J^T psi(r),   psi = rho_c' (r clipped to [-c, c]),

and a backtracking (Armijo) line search on ``F``. IRLS (weights ``c / |r|`` outside) is the
same step with the outside curvature overestimated; it converges only linearly, at a rate set
by the share of residuals outside, where this converges in a few steps once the set of
residuals outside stops changing (finitely for linear ``r``). Stationary points are the same.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

__all__ = ["huber_objective", "huber_gauss_newton"]


def huber_objective(r: np.ndarray, n_robust: int, c: float) -> float:
    """``F`` of the module docstring for residuals ``r``."""
    a = np.abs(r[:n_robust])
    rob = np.where(a <= c, 0.5 * a * a, c * a - 0.5 * c * c)
    return float(rob.sum() + 0.5 * np.dot(r[n_robust:], r[n_robust:]))


def huber_gauss_newton(fun: Callable[[np.ndarray], np.ndarray], jac: Callable[[np.ndarray], sp.spmatrix],
                       x0: np.ndarray, n_robust: int, c: float, xtol: float,
                       max_iter: int = 50) -> tuple[np.ndarray, dict]:
    """Minimiser of the Huber objective ``F`` (module docstring) from ``x0``.

    ``fun(x)`` the residuals, ``jac(x)`` their sparse Jacobian; stops when a step's largest
    component is below ``xtol`` (units of ``x``), when the line search cannot decrease ``F``,
    or after ``max_iter`` steps. Returns ``x`` and ``info`` (``iterations``, ``nfev``, ``cost`` = F).
    """
    x = np.asarray(x0, float).copy()
    r = fun(x)
    F = huber_objective(r, n_robust, c)
    nfev, it = 1, 0
    for it in range(1, max_iter + 1):
        J = sp.csr_matrix(jac(x))
        a = np.abs(r[:n_robust])
        inside = a <= c
        h = np.ones(len(r))
        h[:n_robust] = np.where(inside, 1.0, 1e-3 * c / np.maximum(a, 1e-300))
        psi = r.copy()
        psi[:n_robust] = np.clip(r[:n_robust], -c, c)
        g = J.T @ psi
        H = (J.T @ sp.diags(h) @ J).tocsc()
        dx = -splu(H, permc_spec="MMD_AT_PLUS_A").solve(g)
        slope = float(g @ dx)
        step = 1.0
        while True:
            x_new = x + step * dx
            r_new = fun(x_new)
            nfev += 1
            F_new = huber_objective(r_new, n_robust, c)
            if F_new <= F + 1e-4 * step * slope or step < 1e-6:
                break
            step *= 0.5
        if F_new > F:  # no decrease: at the minimum to rounding
            break
        x, r, F = x_new, r_new, F_new
        if np.max(np.abs(step * dx)) < xtol:
            break
    return x, dict(iterations=it, nfev=nfev, cost=F)
