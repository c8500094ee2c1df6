"""Least-squares fitting of :class:`~springgraph.spline.SplitPoseSpline` to timestamped poses.

Positions are a sparse linear (IRLS when robust) problem; rotations are refined by
``scipy.optimize.least_squares`` with a banded Jacobian sparsity (docs/conventions.md, "Splines").
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares
from scipy.sparse.linalg import splu
from scipy.spatial.transform import Rotation, Slerp

from springgraph.lie import so3_exp, so3_log
from springgraph.spline import SplineError, SplitPoseSpline, cumulative_basis, segment_index, so3_kernel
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
    """Control positions (K, 3): argmin sum rho(w (B P - p_meas)) + smooth |D2 P|^2 (IRLS, exact for linear)."""
    D2 = second_difference(K) if K > 2 else sp.csr_matrix((0, K))
    # a tiny second-difference prior keeps controls with little support (range ends) defined
    reg = smooth + 1e-10 * w * w * B.shape[0] / K
    R_reg = reg * (D2.T @ D2)
    P = None
    for _ in range(1 if huber is None else 50):
        if P is None:
            W = np.ones_like(p_meas)
        else:
            W = huber_weights(w * (B @ P - p_meas), huber)
        P_new = np.empty((K, 3))
        for c in range(3):
            Wc = sp.diags(w * w * W[:, c])
            P_new[:, c] = splu((B.T @ Wc @ B + R_reg).tocsc()).solve(B.T @ (Wc @ p_meas[:, c]))
        if P is not None and np.max(np.abs(P_new - P)) < 1e-12 * max(1.0, np.max(np.abs(P_new))):
            P = P_new
            break
        P = P_new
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
    are solved exactly as a sparse linear (IRLS when robust) problem; rotations
    start from a slerp of the measurements at each control's centre time and are
    refined by ``scipy.optimize.least_squares`` (trf, lsmr) with a banded
    ``jac_sparsity`` (each pose touches k controls), to ``tol`` (scipy's ``xtol``, ``ftol``,
    ``gtol``; the Huber IRLS stops at a step below ``100 tol`` rad). ``positions=False``: rotations
    only, the control positions left at zero (for a caller that fits them itself).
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
    idx = i[:, None] + np.arange(k - 1)[None, :]
    sw = np.sqrt(smoothness) if smoothness > 0 and K > 2 else 0.0
    R_meas_T = np.swapaxes(R_meas, -1, -2)

    def residuals(x: np.ndarray) -> np.ndarray:
        R_c = R_init @ so3_exp(x.reshape(K, 3))
        d = so3_log(np.swapaxes(R_c[:-1], -1, -2) @ R_c[1:])
        R = so3_kernel(R_c[i], d[idx], lam, lam, lam, derivatives=False)[0]
        r = rot_weight * so3_log(R_meas_T @ R).ravel()
        return np.concatenate([r, sw * np.diff(d, axis=0).ravel()]) if sw > 0 else r

    # sparsity: pose n -> controls i_n .. i_n + k - 1; smoothness row j -> controls j .. j + 2
    r = 3 * np.arange(N)[:, None, None, None] + np.arange(3)[None, :, None, None]
    c = 3 * (i[:, None] + np.arange(k))[:, None, :, None] + np.arange(3)
    r, c = np.broadcast_arrays(r, c)
    rows, cols = [r.ravel()], [c.ravel()]
    n_res = 3 * N
    if sw > 0:
        m = K - 2
        r = n_res + 3 * np.arange(m)[:, None, None, None] + np.arange(3)[None, :, None, None]
        c = 3 * (np.arange(m)[:, None] + np.arange(3))[:, None, :, None] + np.arange(3)
        r, c = np.broadcast_arrays(r, c)
        rows.append(r.ravel())
        cols.append(c.ravel())
        n_res += 3 * m
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    sparsity = sp.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_res, 3 * K))
    sparsity.data[:] = 1
    # Huber by IRLS around least_squares (scipy's own loss='huber' converged slowly here):
    # residuals scaled by sqrt(w), weights refreshed from the current solution
    sqrt_w = np.ones(n_res)
    x = np.zeros(3 * K)
    for it in range(1 if huber is None else 30):
        sol = least_squares(
            lambda z: sqrt_w * residuals(z), x, jac_sparsity=sparsity, method="trf", tr_solver="lsmr",
            max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=tol,
        )
        step = np.max(np.abs(sol.x - x))
        x = sol.x
        if huber is None or (it > 0 and step < 100 * tol):
            break
        r = residuals(x)
        sqrt_w[: 3 * N] = np.sqrt(huber_weights(r[: 3 * N], huber))
    R_ctrl = R_init @ so3_exp(x.reshape(K, 3))
    return SplitPoseSpline(t0, dt, R_ctrl, p_ctrl, k)
