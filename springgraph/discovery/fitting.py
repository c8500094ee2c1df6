"""Weighted nonlinear least squares with a block-sandwich covariance (equation-error fits).

Minimises ``sum_i |r_i(x)|^2`` with ``r`` already whitened (divided by the
per-channel noise scale), over parameters ``x = x_scale * z`` (``z`` is what
the solver sees, so all unknowns are O(1)). Jacobians are forward differences
in ``z`` (step ``fd_step``): the models here are smooth and nearly linear in
their parameters, so a few Gauss-Newton steps converge.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from springgraph.discovery import stats


@dataclass(frozen=True)
class LsqResult:
    """Solution ``x``, covariance ``cov`` (block sandwich), whitened residuals ``r`` (M,), ``rss``, ``jac`` (M, P) in x."""

    x: np.ndarray
    cov: np.ndarray
    r: np.ndarray
    rss: float
    jac: np.ndarray
    nfev: int
    success: bool

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations of ``x``."""
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))


def _fd_jac(fun: Callable[[np.ndarray], np.ndarray], z: np.ndarray, r0: np.ndarray, step: float) -> np.ndarray:
    J = np.empty((len(r0), len(z)))
    for k in range(len(z)):
        zk = z.copy()
        zk[k] += step
        J[:, k] = (fun(zk) - r0) / step
    return J


def solve(
    fun: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    x_scale: np.ndarray,
    groups: np.ndarray,
    fd_step: float = 1e-3,
    max_nfev: int = 12,
) -> LsqResult:
    """Minimise ``|fun(x)|^2``; ``groups`` (M,) int: time block of each residual row for the covariance."""
    x0 = np.asarray(x0, dtype=float)
    x_scale = np.asarray(x_scale, dtype=float)
    n_eval = [0]

    def fz(z: np.ndarray) -> np.ndarray:
        n_eval[0] += 1
        return fun(z * x_scale)

    cache: dict = {}

    def f_cached(z: np.ndarray) -> np.ndarray:
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = fz(z)
        return cache[key]

    def jac(z: np.ndarray) -> np.ndarray:
        return _fd_jac(fz, z, f_cached(z), fd_step)

    z0 = x0 / x_scale
    if len(z0) == 0:
        r = fun(x0)
        return LsqResult(x0, np.zeros((0, 0)), r, float(r @ r), np.zeros((len(r), 0)), 1, True)
    sol = least_squares(f_cached, z0, jac=jac, method="trf", x_scale=1.0, max_nfev=max_nfev, xtol=1e-8, ftol=1e-10)
    z = sol.x
    r = f_cached(z)
    Jz = jac(z)
    J = Jz / x_scale[None, :]
    cov = stats.block_sandwich_cov(J, r, groups)
    return LsqResult(z * x_scale, cov, r, float(r @ r), J, n_eval[0], bool(sol.success))
