"""Residuals of a cumulative SO(3) B-spline fit to rotations, with their closed-form Jacobian.

The rotation half of :func:`springgraph.spline_fit.fit_pose_spline`. Controls are
parametrised about fixed initial values, ``R_j = R0_j Exp(x_j)`` (``x`` (K, 3) [rad],
control frame). A sample at ``t_n`` (segment ``i``, cumulative basis ``lambda``) is the
cumulative spline (docs/conventions.md, "Splines"; Sommer et al., CVPR 2020)

    R(t_n) = R_i A_1 ... A_{k-1},   A_j = Exp(lambda_j d_{i+j-1}),   d_m = Log(R_m^T R_{m+1}),

and the residuals are (rows ``3n .. 3n+2`` per sample, then ``3m .. 3m+2`` per second difference)

    r_n = w Log(R_meas_n^T R(t_n))   [rad, times w],      s_m = sw (d_{m+1} - d_m)   [rad, times sw].

Jacobian (right perturbations ``R -> R Exp(eps)``; ``J_r``, ``J_l`` the SO(3) right / left
Jacobians, :mod:`springgraph.lie`):

    d Log(E Exp(eps)) = J_r^-1(Log E) eps;   d_m: eps_{m+1} -> J_r^-1(d_m),  eps_m -> -J_l^-1(d_m);
    A_j(lambda_j (d + delta)) = A_j Exp(lambda_j J_r(lambda_j d) delta);
    R(t) from eps_i: P^T eps_i (P = A_1 ... A_{k-1}); from delta d in A_j: Q_j^T lambda_j J_r(lambda_j d) delta
    (Q_j = A_{j+1} ... A_{k-1});   x_j -> eps_j = J_r(x_j) dx_j.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from springgraph.lie import so3_exp, so3_left_jacobian_inv, so3_log, so3_right_jacobian, so3_right_jacobian_inv

__all__ = ["RotationFitResiduals"]


def _csr_pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[sp.csr_matrix, np.ndarray]:
    """CSR matrix of the (unique) entries ``(rows, cols)`` and the order taking entry data to its ``.data``."""
    m = sp.csr_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=shape)
    m.sort_indices()
    return m, m.data.astype(np.int64) - 1


class RotationFitResiduals:
    """Whitened rotation-fit residuals ``[r_n; s_m]`` (module docstring) and their sparse Jacobian in ``x``.

    ``R0`` (K, 3, 3) the controls at ``x = 0``; ``R_meas`` (N, 3, 3) measured rotations
    ``R_w_x``; ``i`` (N,) segment of each sample, ``lam`` (N, k) its cumulative basis;
    ``w`` the data weight [1/rad], ``sw`` the second-difference weight (0: no such rows).
    """

    def __init__(self, R0: np.ndarray, R_meas: np.ndarray, i: np.ndarray, lam: np.ndarray, w: float,
                 sw: float) -> None:
        self.R0 = np.asarray(R0, float)
        self.R_meas_T = np.swapaxes(np.asarray(R_meas, float), -1, -2)
        self.i = np.asarray(i, np.int64)
        self.lam = np.asarray(lam, float)
        self.w, self.sw = float(w), float(sw)
        self.K, self.k, self.N = len(self.R0), self.lam.shape[1], len(self.i)
        self.M = self.K - 2 if self.sw > 0 and self.K > 2 else 0
        self.idx = self.i[:, None] + np.arange(self.k - 1)[None, :]  # increments d_{i+j-1}, j = 1..k-1
        # entries: sample rows (N, 3 rows, k controls, 3 cols), then smoothness rows (M, 3, 3 controls, 3)
        a3 = np.arange(3)
        r = 3 * np.arange(self.N)[:, None, None, None] + a3[None, :, None, None]
        c = 3 * (self.i[:, None] + np.arange(self.k))[:, None, :, None] + a3
        shape = (self.N, 3, self.k, 3)
        rows, cols = [np.broadcast_to(r, shape).ravel()], [np.broadcast_to(c, shape).ravel()]
        if self.M:
            m = np.arange(self.M)
            r = 3 * self.N + 3 * m[:, None, None, None] + a3[None, :, None, None]
            c = 3 * (m[:, None] + np.arange(3))[:, None, :, None] + a3
            rows.append(np.broadcast_to(r, (self.M, 3, 3, 3)).ravel())
            cols.append(np.broadcast_to(c, (self.M, 3, 3, 3)).ravel())
        self.shape = (3 * (self.N + self.M), 3 * self.K)
        self._pattern, self._order = _csr_pattern(np.concatenate(rows), np.concatenate(cols), self.shape)

    @property
    def sparsity(self) -> sp.csr_matrix:
        """The Jacobian's sparsity pattern (ones), e.g. for scipy's ``jac_sparsity``."""
        s = self._pattern.copy()
        s.data[:] = 1.0
        return s

    def _controls(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R_c = self.R0 @ so3_exp(np.asarray(x, float).reshape(self.K, 3))
        return R_c, so3_log(np.swapaxes(R_c[:-1], -1, -2) @ R_c[1:])

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """``[w Log(R_meas^T R(t_n)); sw (d_{m+1} - d_m)]`` (3 (N + M),) at controls ``x`` (3K,) [rad]."""
        R_c, d = self._controls(x)
        A = so3_exp(self.lam[:, 1:, None] * d[self.idx])  # (N, k-1, 3, 3)
        R = R_c[self.i]
        for j in range(self.k - 1):
            R = R @ A[:, j]
        r = self.w * so3_log(self.R_meas_T @ R).ravel()
        return np.concatenate([r, self.sw * np.diff(d, axis=0).ravel()]) if self.M else r

    def jacobian(self, x: np.ndarray) -> sp.csr_matrix:
        """Sparse (3 (N + M), 3K) Jacobian of :meth:`residuals` at ``x`` (closed form, module docstring)."""
        x = np.asarray(x, float).reshape(self.K, 3)
        R_c, d = self._controls(x)
        Jx = so3_right_jacobian(x)  # (K, 3, 3): eps_j = J_r(x_j) dx_j
        Jr_inv_d, Jl_inv_d = so3_right_jacobian_inv(d), so3_left_jacobian_inv(d)
        k, lam = self.k, self.lam
        phi = lam[:, 1:, None] * d[self.idx]  # (N, k-1, 3)
        A = so3_exp(phi)
        JA = lam[:, 1:, None, None] * so3_right_jacobian(phi)  # lambda_j J_r(lambda_j d)
        Q = np.empty((self.N, k, 3, 3))  # Q[:, j] = A_{j+1} ... A_{k-1} (j = 0..k-1; Q[:, 0] = P)
        Q[:, k - 1] = np.eye(3)
        for j in range(k - 2, -1, -1):
            Q[:, j] = A[:, j] @ Q[:, j + 1]
        QT = np.swapaxes(Q, -1, -2)
        E = self.R_meas_T @ (R_c[self.i] @ Q[:, 0])
        L = self.w * so3_right_jacobian_inv(so3_log(E))  # (N, 3, 3)
        G = np.zeros((self.N, k, 3, 3))  # d(right perturbation of R(t)) / d eps_{i+m}
        G[:, 0] = QT[:, 0]
        for j in range(1, k):  # A_j: increment d_{i+j-1} between controls i+j-1 (a) and i+j (b)
            B = QT[:, j] @ JA[:, j - 1]
            G[:, j] += B @ Jr_inv_d[self.idx[:, j - 1]]
            G[:, j - 1] -= B @ Jl_inv_d[self.idx[:, j - 1]]
        blocks = [np.swapaxes(L[:, None] @ G @ Jx[self.i[:, None] + np.arange(k)], 1, 2).ravel()]  # (N, 3, k, 3)
        if self.M:
            m = np.arange(self.M)
            S = np.stack([Jl_inv_d[m], -Jl_inv_d[m + 1] - Jr_inv_d[m], Jr_inv_d[m + 1]], 1)  # (M, 3 ctrl, 3, 3)
            S = self.sw * S @ Jx[m[:, None] + np.arange(3)]
            blocks.append(np.swapaxes(S, 1, 2).ravel())
        J = self._pattern.copy()
        J.data = np.concatenate(blocks)[self._order]
        return J
