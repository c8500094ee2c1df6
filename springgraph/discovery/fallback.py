"""Nonparametric residual model: how much of what is left a small learned correction explains (it names nothing).

A sparse linear regression (sequentially thresholded ridge, as in SINDy) of the final
model's residual on a library of deformation features, fitted on the training
recordings and scored on the held-out ones. Features per fit sample (band-limited
with the comparison filter, like the residual):

    xi     = [Log(R_D); p_D] - mean        deformation D = T_w_b^-1 T_w_c  [rad, m]   (6)
    xi_dot = d xi / dt                      (finite differences on the fit grid)  [rad/s, m/s]  (6)
    xi_i xi_j, i <= j                       quadratic terms                               (21)

Targets: the projected physical residual channels ``[f_c; alpha_c]`` (m/s^2, rad/s^2),
one regression per channel. Features are standardised on the training samples; a
coefficient whose standardised size is below ``threshold`` times the channel's residual
RMS is set to zero and the rest refit (``n_sweeps`` times).

Reported: held-out specific-force RMS before / after the correction and the fraction of
the held-out *structured* gap (residual power above the noise model, :mod:`.modelform`)
it closes, ``1 - excess_after / excess_before`` (power).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from springgraph.discovery.data import RecordingKinematics, lowpass
from springgraph.lie import inv_T, so3_log


@dataclass(frozen=True)
class FallbackConfig:
    """``ridge`` (relative to the mean feature variance, standardised units), ``threshold`` [1], ``n_sweeps``."""

    enabled: bool = True
    ridge: float = 1e-3
    threshold: float = 0.05
    n_sweeps: int = 5


@dataclass(frozen=True)
class FallbackResult:
    """Held-out outcome of the residual model (:meth:`to_dict` is ``fallback`` in report.json)."""

    n_terms: int
    heldout_f_rms_before: float
    heldout_f_rms_after: float
    heldout_gap_closed: float
    train_f_rms_after: float
    kind: str = "sparse regression on deformation features"

    def to_dict(self) -> dict:
        """Plain-JSON dict (the field names)."""
        return asdict(self)


def deformation_features(rec: RecordingKinematics, tau: float = 0.0) -> np.ndarray:
    """Feature matrix (N_fit, 33) of ``rec`` on its masked fit grid (module docstring), band-limited."""
    D = inv_T(rec.base.T_w_x) @ rec.camera_at(tau).T_w_x
    xi = np.concatenate([so3_log(D[:, :3, :3]), D[:, :3, 3]], axis=1)
    xi = xi - xi[rec.mask].mean(axis=0)
    rate = np.gradient(xi, 1.0 / rec.fs, axis=0)
    iu = np.triu_indices(6)
    quad = (xi[:, :, None] * xi[:, None, :])[:, iu[0], iu[1]]
    F = np.concatenate([xi, rate, quad], axis=1)
    F = lowpass(F, rec.fs, rec.cfg.cutoff_hz, rec.cfg.filter_order)
    return F[rec.mask]


def sparse_fit(X: np.ndarray, Y: np.ndarray, cfg: FallbackConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sequentially thresholded ridge of ``Y`` (N, C) on ``X`` (N, P): ``(coef (P, C) standardised, mean, scale)``."""
    mu, sd = X.mean(axis=0), X.std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    Z = (X - mu) / sd
    lam = cfg.ridge * len(Z)
    coef = np.zeros((Z.shape[1], Y.shape[1]))
    for c in range(Y.shape[1]):
        y = Y[:, c] - Y[:, c].mean()
        active = np.ones(Z.shape[1], bool)
        tol = cfg.threshold * float(np.sqrt(np.mean(y**2)))
        b = np.zeros(Z.shape[1])
        for _ in range(cfg.n_sweeps):
            if not active.any():
                break
            Za = Z[:, active]
            b = np.zeros(Z.shape[1])
            b[active] = np.linalg.solve(Za.T @ Za + lam * np.eye(Za.shape[1]), Za.T @ y)
            keep = np.abs(b) >= tol
            if np.array_equal(keep, active):
                break
            active = keep
        coef[:, c] = np.where(active, b, 0.0)
    return coef, mu, sd


def _apply(coef: np.ndarray, mu: np.ndarray, sd: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``Y`` minus the correction (channel means refit on ``Y`` itself: a constant offset is not structure)."""
    P = ((X - mu) / sd) @ coef
    out = Y - P
    return out - out.mean(axis=0)


def _f_power(R: Sequence[np.ndarray]) -> float:
    return float(np.mean(np.concatenate(list(R), axis=0)[:, :3] ** 2))


def fit_fallback(train_res: Sequence[np.ndarray], test_res: Sequence[np.ndarray],
                 train: Sequence[RecordingKinematics], test: Sequence[RecordingKinematics], tau: float,
                 noise_f_power: float, cfg: FallbackConfig) -> FallbackResult:
    """Fit on ``train_res`` (projected residuals per training recording), score on ``test_res``.

    ``tau`` the fitted time offset [s] (camera samples at ``t + tau``), ``noise_f_power`` the noise model's
    specific-force power [(m/s^2)^2] (:class:`.modelform.ModelFormResult`, ``noise_floor_f_rms^2``).
    """
    Xtr = np.concatenate([deformation_features(r, tau) for r in train], axis=0)
    Ytr = np.concatenate(list(train_res), axis=0)
    coef, mu, sd = sparse_fit(Xtr, Ytr - Ytr.mean(axis=0), cfg)
    after_tr = _apply(coef, mu, sd, Xtr, Ytr)
    after = [_apply(coef, mu, sd, deformation_features(r, tau), y) for r, y in zip(test, test_res)]
    before = [y - y.mean(axis=0) for y in test_res]
    pb, pa = _f_power(before), _f_power(after)
    ex_b = max(pb - noise_f_power, 0.0)
    closed = float(1.0 - max(pa - noise_f_power, 0.0) / ex_b) if ex_b > 0 else 0.0
    return FallbackResult(int(np.count_nonzero(np.any(coef != 0, axis=1))), float(np.sqrt(pb)), float(np.sqrt(pa)),
                          closed, float(np.sqrt(np.mean(after_tr[:, :3] ** 2))))
