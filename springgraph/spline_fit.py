"""Least-squares fitting of :class:`~springgraph.spline.SplitPoseSpline` to timestamped poses.

Positions are a sparse linear problem; rotations are refined by ``scipy.optimize.least_squares``
with the closed-form sparse Jacobian of :mod:`springgraph.spline_rotation_fit` (docs/conventions.md,
"Splines"). A Huber fit continues from the plain one by :func:`springgraph.huber_gn.huber_gauss_newton`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.sparse.linalg import splu
from scipy.spatial.transform import Rotation, Slerp

from springgraph.huber_gn import huber_gauss_newton
from springgraph.lie import so3_exp
from springgraph.spline import SplineError, SplitPoseSpline, cumulative_basis, segment_index
from springgraph.spline_rotation_fit import RotationFitResiduals
from springgraph.trajectory import Trajectory

__all__ = ["fit_pose_spline", "basis_matrix", "second_difference", "huber_weights", "fit_positions"]


def basis_matrix(i: np.ndarray, lam: np.ndarray, K: int) -> sp.csr_matrix:
    """Sparse (N, K) matrix of ordinary B-spline weights ``b_j = lambda_j - lambda_{j+1}``."""
    N, k = lam.shape
    b = lam - np.concatenate([lam[:, 1:], np.zeros((N, 1))], axis=1)
    rows = np.repeat(np.arange(N), k)
    cols = (i[:, None] + np.arange(k)[None, :]).ravel()
    return sp.csr_matrix((b.ravel(), (rows, cols)), shape=(N, K))


def second_difference(K: int) -> sp.csr_matrix:
    return sp.diags([np.ones(K - 2), -2 * np.ones(K - 2), np.ones(K - 2)], [0, 1, 2], shape=(K - 2, K)).tocsr()


def huber_weights(r: np.ndarray, c: float | None) -> np.ndarray:
    """IRLS weights of the Huber loss (per component): 1 inside ``c``, ``c / |r|`` outside."""
    if c is None:
        return np.ones_like(r)
    a = np.abs(r)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-300))


def fit_positions(
    B: sp.csr_matrix, p_meas: np.ndarray, w: float, smooth: float, huber: float | None, K: int
) -> np.ndarray:
    """Control positions (K, 3): argmin sum rho(w (B P - p_meas)) + smooth |D2 P|^2, per channel.

    Plain: the normal equations. Huber (threshold ``huber`` in weighted units, per component):
    from the plain solution, :func:`springgraph.huber_gn.huber_gauss_newton` on the (linear)
    residuals ``[w (B P - p); sqrt(smooth) D2 P]``, to a step below ``1e-12 max(1, |P|)``.
    """
    D2 = second_difference(K) if K > 2 else sp.csr_matrix((0, K))
    # a tiny second-difference prior keeps controls with little support (range ends) defined
    reg = smooth + 1e-10 * w * w * B.shape[0] / K
    lu = splu((w * w * (B.T @ B) + reg * (D2.T @ D2)).tocsc())
    P = np.stack([lu.solve(w * w * (B.T @ p_meas[:, c])) for c in range(3)], 1)
    if huber is None:
        return P
    J = sp.vstack([w * B, np.sqrt(reg) * D2]).tocsr()
    xtol = 1e-12 * max(1.0, float(np.max(np.abs(P))))
    N = B.shape[0]
    for c in range(3):
        y = np.concatenate([w * p_meas[:, c], np.zeros(D2.shape[0])])
        P[:, c] = huber_gauss_newton(lambda z: J @ z - y, lambda z: J, P[:, c], N, huber, xtol)[0]
    return P


def fit_pose_spline(
    traj: Trajectory,
    dt: float,
    order: int = 4,
    huber: float | None = None,
    smoothness: float = 0.0,
    rot_weight: float = 1.0,
    pos_weight: float = 1.0,
    max_nfev: int | None = None,
    tol: float = 1e-10,
    positions: bool = True,
) -> SplitPoseSpline:
    """Least-squares :class:`SplitPoseSpline` through timestamped poses ``traj`` (``T_w_x``).

    Knots: ``t0 = traj.t[0]``, ``K = ceil((t_end - t0) / dt) + k - 1`` controls, so
    ``valid_range()`` covers ``[t[0], t[-1]]``. Residuals per pose:
    ``rot_weight * Log(R_meas^T R(t))`` [rad] and ``pos_weight * (p(t) - p_meas)`` [m].
    ``smoothness > 0`` adds ``sqrt(smoothness)`` times the second differences of the
    control positions and of the rotation increments (a discrete acceleration
    penalty per control). ``huber`` (in weighted-residual units) makes the loss
    Huber with that threshold, per residual component (scipy's ``loss='huber'``,
    ``f_scale=huber``).

    The split spline's rotation and position residuals are decoupled: positions
    are solved exactly as a sparse linear problem (:func:`fit_positions`); rotations
    start from a slerp of the measurements at each control's centre time and are
    refined by ``scipy.optimize.least_squares`` (trf, lsmr) with the closed-form sparse
    Jacobian (:class:`springgraph.spline_rotation_fit.RotationFitResiduals`; each pose touches
    k controls), to ``tol`` (scipy's ``xtol``, ``ftol``, ``gtol``). With ``huber``, Gauss-Newton on
    the Huber objective (:func:`springgraph.huber_gn.huber_gauss_newton`) continues from that plain
    fit to a step below ``100 tol`` rad. ``positions=False``: rotations only, the control positions
    left at zero (for a caller that fits them itself).
    """
    k = int(order)
    dt = float(dt)
    if not dt > 0:
        raise SplineError(f"knot spacing dt must be > 0, got {dt}")
    if huber is not None and not huber > 0:
        raise SplineError(f"huber threshold must be > 0, got {huber}")
    t = traj.t
    if len(t) < 2:
        raise SplineError("need at least two poses to fit a spline")
    t0 = float(t[0])
    n_seg = max(1, int(np.ceil((t[-1] - t0) / dt - 1e-9)))
    K = n_seg + k - 1
    i, u = segment_index(t, t0, dt, K, k)
    lam = cumulative_basis(u, k, dt)[0]
    N = len(t)
    R_meas = traj.rotations

    # -- positions: linear in the controls
    B = basis_matrix(i, lam, K)
    p_ctrl = fit_positions(B, traj.positions, pos_weight, smoothness, huber, K) if positions else np.zeros((K, 3))

    # -- rotations: slerp initial values at control centre times, then least squares
    t_c = np.clip(t0 + (np.arange(K) + 1 - k / 2) * dt, t[0], t[-1])
    R_init = Slerp(t, Rotation.from_matrix(R_meas))(t_c).as_matrix()
    sw = np.sqrt(smoothness) if smoothness > 0 and K > 2 else 0.0
    prob = RotationFitResiduals(R_init, R_meas, i, lam, rot_weight, sw)
    sol = least_squares(prob.residuals, np.zeros(3 * K), jac=prob.jacobian, method="trf", tr_solver="lsmr",
                        max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=tol)
    x = sol.x
    if huber is not None:  # from the plain fit: Gauss-Newton on the Huber objective (springgraph.huber_gn)
        x = huber_gauss_newton(prob.residuals, prob.jacobian, x, 3 * N, huber, 100 * tol)[0]
    R_ctrl = R_init @ so3_exp(x.reshape(K, 3))
    return SplitPoseSpline(t0, dt, R_ctrl, p_ctrl, k)
