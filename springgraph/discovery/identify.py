"""Equation-error identification of a :class:`~.greybox.GreyBoxModel` (generalised least squares).

Levenberg-Marquardt on the whitened residual ``r(x) @ L`` (``L L^T = Sigma^-1``)
with forward-difference Jacobians in scaled units ``z = x / scale``.
Candidate effects are refit jointly by a chord method: the Jacobian columns
of the current model (at its optimum, where the candidate's parameters are
zero and the extended model equals the current one) are reused and only the
candidate's columns are recomputed each step: the linearisation "via the
derivative signature" of each effect, at a few evaluations per candidate.
Covariances are block sandwich estimates (:func:`stats.block_sandwich_cov`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from springgraph.discovery import stats
from springgraph.discovery.data import RecordingKinematics
from springgraph.discovery.greybox import NONNEGATIVE, GreyBoxModel, stack, time_groups


@dataclass
class Fit:
    """A fitted model: ``x``, ``cov`` (block sandwich), whitener ``L``, raw train residuals, whitened Jacobian."""

    model: GreyBoxModel
    x: np.ndarray
    cov: np.ndarray
    L: np.ndarray
    train: list[np.ndarray]
    jac: np.ndarray
    rss: float

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    def n_rows(self) -> int:
        return int(sum(r.size for r in self.train))


def _clip(model: GreyBoxModel, x: np.ndarray) -> np.ndarray:
    x = x.copy()
    for i, n in enumerate(model.names):
        if n in NONNEGATIVE and x[i] < 0:
            x[i] = 0.0
    return x


def _resid(model: GreyBoxModel, recs: Sequence[RecordingKinematics], x: np.ndarray, L: np.ndarray) -> np.ndarray:
    return stack(model.residuals(recs, x), L)


def jacobian_columns(
    model: GreyBoxModel, recs: Sequence[RecordingKinematics], x: np.ndarray, L: np.ndarray, idx: Sequence[int],
    r0: np.ndarray, step: float = 0.05,
) -> np.ndarray:
    """Forward-difference columns d r / d x_i (whitened residual) for ``i`` in ``idx``; step ``step * scale_i``.

    Steps go upwards (non-negative parameters stay feasible).
    """
    J = np.empty((len(r0), len(idx)))
    for c, i in enumerate(idx):
        h = step * model.scales[i]
        xk = x.copy()
        xk[i] += h
        J[:, c] = (_resid(model, recs, xk, L) - r0) / h
    return J


def _prior_cost(model: GreyBoxModel, x: np.ndarray) -> float:
    """Penalty of the weak stiffness prior (:data:`greybox.K_PRIOR_SIGMA`): ``sum prec (x - x0)^2``."""
    return float(np.sum(model.prior_prec * (x - model.x0) ** 2))


def _lm(model, recs, x, L, J, r, free: np.ndarray, n_iter: int, refresh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LM iterations on parameters ``free`` (bool mask); ``refresh(x, r, J) -> J`` updates Jacobian columns.

    Minimises ``|r|^2 + sum prec (x - x0)^2`` (``model.prior_prec``: the weak stiffness prior)."""
    cost = float(r @ r) + _prior_cost(model, x)
    lam = 1e-3
    s = model.scales
    for _ in range(n_iter):
        Jz = J[:, free] * s[free][None, :]
        pz = model.prior_prec[free] * s[free] ** 2  # prior precision in scaled units
        H = Jz.T @ Jz + np.diag(pz)
        g = Jz.T @ r + pz * (x[free] - model.x0[free]) / s[free]
        improved = False
        for _ in range(6):
            dz = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            xn = x.copy()
            xn[free] += dz * s[free]
            xn = _clip(model, xn)
            rn = _resid(model, recs, xn, L)
            cn = float(rn @ rn) + _prior_cost(model, xn)
            if cn < cost:
                improved = True
                rel = (cost - cn) / max(cost, 1e-300)
                x, r, cost = xn, rn, cn
                lam = max(lam / 10.0, 1e-7)
                break
            lam *= 10.0
        if not improved or rel < 1e-7:
            break
        J = refresh(x, r, J)
    return x, r, J


def _finish(model, recs, x, L, r, J, block_s: float) -> Fit:
    groups = time_groups(recs, block_s, L.shape[1])
    cov = stats.block_sandwich_cov(J, r, groups, model.prior_prec)
    return Fit(model, x, cov, L, model.residuals(recs, x), J, float(r @ r))


def fit_full(
    model: GreyBoxModel, recs: Sequence[RecordingKinematics], L: np.ndarray, x_start: np.ndarray | None = None,
    n_iter: int = 4, block_s: float = 1.0,
) -> Fit:
    """Fit all parameters of ``model`` (full Jacobian every iteration)."""
    x = _clip(model, model.x0.copy() if x_start is None else np.asarray(x_start, float))
    idx = list(range(len(x)))
    r = _resid(model, recs, x, L)
    J = jacobian_columns(model, recs, x, L, idx, r)
    x, r, J = _lm(model, recs, x, L, J, r, np.ones(len(x), bool), n_iter,
                  lambda xx, rr, JJ: jacobian_columns(model, recs, xx, L, idx, rr))
    return _finish(model, recs, x, L, r, J, block_s)


def fit_extended(fit: Fit, effect: str, recs: Sequence[RecordingKinematics], n_iter: int = 3, block_s: float = 1.0) -> Fit:
    """Joint refit of ``fit.model`` plus ``effect`` by the chord method (reuses ``fit.jac`` for old parameters)."""
    model = fit.model.extend(effect)
    x = fit.model.lift(fit.x, model)
    new = [model.index(n) for n in model.names if n not in fit.model.names]
    old = [model.index(n) for n in fit.model.names]
    r = _resid(model, recs, x, fit.L)
    J = np.empty((len(r), len(model.names)))
    J[:, old] = fit.jac
    J[:, new] = jacobian_columns(model, recs, x, fit.L, new, r)

    def refresh(xx, rr, JJ):
        JJ = JJ.copy()
        JJ[:, new] = jacobian_columns(model, recs, xx, fit.L, new, rr)
        return JJ

    x, r, J = _lm(model, recs, x, fit.L, J, r, np.ones(len(x), bool), n_iter, refresh)
    return _finish(model, recs, x, fit.L, r, J, block_s)


def heldout_residuals(fit: Fit, recs: Sequence[RecordingKinematics]) -> list[np.ndarray]:
    """Raw residuals (N_i, 6) of the fitted model on (held-out) recordings."""
    return fit.model.residuals(recs, fit.x)


def bic_of(fit: Fit, n_eff: float) -> float:
    """BIC on the whitened training residual with an effective sample count ``n_eff`` (rows)."""
    ms = fit.rss / max(fit.n_rows(), 1)
    return stats.bic(ms * n_eff, n_eff, len(fit.x))
