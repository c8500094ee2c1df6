"""Uniform cumulative B-splines on SO(3), R^3, SE(3) and SO(3) x R^3 (numpy, vectorised).

Reference: Sommer, Usenko, Schubert, Demmel, Cremers, "Efficient derivative
computation for cumulative B-splines on Lie groups" (CVPR 2020); basalt-headers
is the style model. Seed Eq. 1 is the SE(3) cumulative spline, Eq. 2-3 its
first and second derivatives.

Time convention (basalt's, identical in :mod:`springgraph.spline_torch`):
control ``i`` belongs to time ``t0 + i dt``. A sample at ``t`` has
``s = (t - t0) / dt``, segment ``i = floor(s)``, ``u = s - i`` in [0, 1), and
depends on controls ``i .. i+k-1``. With ``K`` controls the spline is valid
on the closed interval ``[t0, t0 + (K - k + 1) dt]`` (the right end is
evaluated as ``i = K - k``, ``u = 1``). Control ``j`` has most weight near
``t0 + (j + 1 - k/2) dt``.

Equations (k = order, lambda = cumulative basis, ' = d/dt):

    lambda(u) = M~_k [1, u, ..., u^(k-1)]^T
    SO(3):  R = R_i prod_j A_j, A_j = Exp(lambda_j d_j), d_j = Log(R_{i+j-1}^T R_{i+j})
            omega_(j+1) = A_j^T omega_j + lambda_j' d_j                      (body, rad/s)
            alpha_(j+1) = A_j^T alpha_j + lambda_j'' d_j + lambda_j' omega_(j+1) x d_j
    R^3:    p = p_i + sum_j lambda_j (p_{i+j} - p_{i+j-1}); v, a with lambda', lambda''
    SE(3):  T = T_i prod_j Exp(lambda_j xi_j), xi_j = Log(T_{i+j-1}^-1 T_{i+j})  (seed Eq. 1)
            twist_(j+1) = Ad(A_j^-1) twist_j + lambda_j' xi_j                  (body [omega, v])
            twist'_(j+1) = Ad(A_j^-1) twist'_j + lambda_j'' xi_j + lambda_j' ad(twist_(j+1)) xi_j
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb, factorial

import numpy as np

from springgraph.errors import SpringgraphError, fmt_num
from springgraph.lie import inv_T, make_T, se3_ad, se3_adjoint, se3_exp, se3_log, so3_exp, so3_log
from springgraph.trajectory import Trajectory

__all__ = [
    "SplineError",
    "cumulative_blending_matrix",
    "cumulative_basis",
    "segment_index",
    "SO3Spline",
    "R3Spline",
    "SE3Spline",
    "SE3SplineSample",
    "SplitPoseSpline",
    "PoseSplineSample",
    "so3_kernel",
]


class SplineError(SpringgraphError, ValueError):
    """Bad spline input: too few controls, shapes, or a time outside the valid range."""


# --------------------------------------------------------------------------- basis


def cumulative_blending_matrix(order: int) -> np.ndarray:
    """Cumulative blending matrix ``M~`` (k, k): ``lambda(u) = M~ @ [1, u, ..., u^(k-1)]``.

    Uniform B-spline matrix (Qin 2000; basalt ``computeBlendingMatrix``) with rows
    summed from the bottom, so ``lambda_0 == 1``.
    """
    k = int(order)
    if k < 2:
        raise SplineError(f"spline order must be >= 2, got {order}")
    M = np.zeros((k, k))
    for n in range(k):  # power of u
        for j in range(k):  # control
            s = sum((-1.0) ** (q - j) * comb(k, q - j) * (k - q - 1.0) ** (k - 1 - n) for q in range(j, k))
            M[j, n] = comb(k - 1, k - 1 - n) * s
    M = np.cumsum(M[::-1], axis=0)[::-1]
    return M / factorial(k - 1)


_BLEND_CACHE: dict[int, np.ndarray] = {}


def _blend(order: int) -> np.ndarray:
    if order not in _BLEND_CACHE:
        _BLEND_CACHE[order] = cumulative_blending_matrix(order)
    return _BLEND_CACHE[order]


def cumulative_basis(u: np.ndarray, order: int = 4, dt: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cumulative basis ``lambda`` (..., k) and its first and second time derivatives.

    ``u`` (...) in [0, 1]; derivatives are d/dt = (1/dt) d/du, in 1/s and 1/s^2.
    """
    k = int(order)
    M = _blend(k)
    u = np.asarray(u, dtype=float)[..., None]
    n = np.arange(k, dtype=float)
    P = u**n
    dP = np.zeros_like(P)
    ddP = np.zeros_like(P)
    dP[..., 1:] = n[1:] * u ** (n[1:] - 1)
    if k > 2:
        ddP[..., 2:] = n[2:] * (n[2:] - 1) * u ** (n[2:] - 2)
    return P @ M.T, (dP @ M.T) / dt, (ddP @ M.T) / (dt * dt)


def segment_index(t: np.ndarray, t0: float, dt: float, num_knots: int, order: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Time (N,) [s] -> (segment i (N,) int, u (N,) in [0, 1]); sample depends on controls i..i+k-1.

    Raises :class:`SplineError` outside ``[t0, t0 + (K - k + 1) dt]`` (1e-9 dt slack).
    """
    n_seg = num_knots - order + 1
    if n_seg < 1:
        raise SplineError(f"spline of order {order} needs at least {order} controls, got {num_knots}")
    t = np.asarray(t, dtype=float)
    s = (t - t0) / dt
    eps = 1e-9
    bad = ~np.isfinite(s) | (s < -eps) | (s > n_seg + eps)
    if np.any(bad):
        raise SplineError(
            f"sample time(s) outside the spline's valid range [{fmt_num(t0)}, {fmt_num(t0 + n_seg * dt)}] s, "
            f"e.g. t = {fmt_num(t[bad].ravel()[0])} s"
        )
    s = np.clip(s, 0.0, float(n_seg))
    i = np.minimum(np.floor(s).astype(np.int64), n_seg - 1)
    return i, s - i


class _UniformSpline:
    """Knot bookkeeping shared by all splines: ``t0`` [s], ``dt`` [s], order k, ``num_knots`` K."""

    t0: float
    dt: float
    order: int

    def _init_knots(self, t0: float, dt: float, order: int, num_knots: int) -> None:
        self.t0, self.dt, self.order = float(t0), float(dt), int(order)
        if not self.dt > 0:
            raise SplineError(f"knot spacing dt must be > 0, got {dt}")
        if self.order < 2:
            raise SplineError(f"spline order must be >= 2, got {order}")
        if num_knots < self.order:
            raise SplineError(f"spline of order {order} needs at least {order} controls, got {num_knots}")
        self._K = int(num_knots)

    @property
    def num_knots(self) -> int:
        """Number of control points K."""
        return self._K

    def valid_range(self) -> tuple[float, float]:
        """``(t_min, t_max)`` [s], closed interval on which the spline is defined."""
        return self.t0, self.t0 + (self._K - self.order + 1) * self.dt

    def knot_times(self) -> np.ndarray:
        """Time ``t0 + j dt`` [s] of each control j (basalt convention), (K,)."""
        return self.t0 + self.dt * np.arange(self._K)

    def segment(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Time -> (segment index i, u); see :func:`segment_index`."""
        return segment_index(t, self.t0, self.dt, self._K, self.order)

    def _local(self, t: np.ndarray):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        i, u = self.segment(t)
        lam, dlam, ddlam = cumulative_basis(u, self.order, self.dt)
        idx = i[:, None] + np.arange(self.order - 1)[None, :]  # deltas i .. i+k-2
        return i, idx, lam, dlam, ddlam


# --------------------------------------------------------------------------- kernels


def so3_kernel(R0, d, lam, dlam, ddlam, derivatives: bool = True):
    """R (N,3,3), omega (N,3), alpha (N,3) from first control R0 (N,3,3), deltas d (N,k-1,3)."""
    R = R0.copy()
    omega = np.zeros(R0.shape[:-2] + (3,))
    alpha = np.zeros_like(omega)
    for j in range(1, lam.shape[-1]):
        dj = d[:, j - 1]
        A = so3_exp(lam[:, j, None] * dj)
        R = R @ A
        if derivatives:
            omega = np.einsum("nji,nj->ni", A, omega) + dlam[:, j, None] * dj
            alpha = (
                np.einsum("nji,nj->ni", A, alpha)
                + ddlam[:, j, None] * dj
                + dlam[:, j, None] * np.cross(omega, dj)
            )
    return R, omega, alpha


def _r3_kernel(p0, dp, lam, dlam, ddlam):
    """p, v, a (N,3) from first control p0 (N,3) and differences dp (N,k-1,3)."""
    p = p0 + np.einsum("nj,njc->nc", lam[:, 1:], dp)
    v = np.einsum("nj,njc->nc", dlam[:, 1:], dp)
    a = np.einsum("nj,njc->nc", ddlam[:, 1:], dp)
    return p, v, a


def _check_controls(R_ctrl: np.ndarray | None, p_ctrl: np.ndarray | None) -> int:
    K = None
    if R_ctrl is not None:
        if R_ctrl.ndim != 3 or R_ctrl.shape[1:] != (3, 3) or not np.all(np.isfinite(R_ctrl)):
            raise SplineError(f"R_ctrl must be finite (K, 3, 3), got shape {R_ctrl.shape}")
        K = R_ctrl.shape[0]
    if p_ctrl is not None:
        if p_ctrl.ndim != 2 or p_ctrl.shape[1] != 3 or not np.all(np.isfinite(p_ctrl)):
            raise SplineError(f"p_ctrl must be finite (K, 3), got shape {p_ctrl.shape}")
        if K is not None and p_ctrl.shape[0] != K:
            raise SplineError(f"R_ctrl has {K} controls but p_ctrl has {p_ctrl.shape[0]}")
        K = p_ctrl.shape[0]
    return int(K)


# --------------------------------------------------------------------------- SO(3), R^3


class SO3Spline(_UniformSpline):
    """Cumulative B-spline on SO(3): controls ``R_w_j`` (K, 3, 3)."""

    def __init__(self, t0: float, dt: float, R_ctrl: np.ndarray, order: int = 4) -> None:
        self.R_ctrl = np.asarray(R_ctrl, dtype=float)
        self._init_knots(t0, dt, order, _check_controls(self.R_ctrl, None))
        self._d = so3_log(np.swapaxes(self.R_ctrl[:-1], -1, -2) @ self.R_ctrl[1:])  # (K-1, 3)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``R_w_x`` (N,3,3), body ``omega_x`` (N,3) [rad/s], body ``alpha_x`` (N,3) [rad/s^2]."""
        i, idx, lam, dlam, ddlam = self._local(t)
        return so3_kernel(self.R_ctrl[i], self._d[idx], lam, dlam, ddlam)

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """``R_w_x`` (N, 3, 3) only (cheaper)."""
        i, idx, lam, dlam, ddlam = self._local(t)
        return so3_kernel(self.R_ctrl[i], self._d[idx], lam, dlam, ddlam, derivatives=False)[0]


class R3Spline(_UniformSpline):
    """Cumulative (equivalently ordinary) uniform B-spline on R^3: controls ``p_w_j`` (K, 3) [m]."""

    def __init__(self, t0: float, dt: float, p_ctrl: np.ndarray, order: int = 4) -> None:
        self.p_ctrl = np.asarray(p_ctrl, dtype=float)
        self._init_knots(t0, dt, order, _check_controls(None, self.p_ctrl))
        self._dp = np.diff(self.p_ctrl, axis=0)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``p_w_x`` [m], ``v_w`` [m/s], ``a_w`` [m/s^2], each (N, 3), world frame."""
        i, idx, lam, dlam, ddlam = self._local(t)
        return _r3_kernel(self.p_ctrl[i], self._dp[idx], lam, dlam, ddlam)


# --------------------------------------------------------------------------- split pose spline


@dataclass(frozen=True)
class PoseSplineSample:
    """Samples of a pose spline: ``T_w_x`` (N,4,4), body ``omega_x``/``alpha_x`` (N,3)
    [rad/s, rad/s^2], world ``v_w``/``a_w`` (N,3) [m/s, m/s^2] of the origin of x."""

    T_w_x: np.ndarray
    omega_x: np.ndarray
    alpha_x: np.ndarray
    v_w: np.ndarray
    a_w: np.ndarray

    @property
    def R_w_x(self) -> np.ndarray:
        return self.T_w_x[:, :3, :3]

    @property
    def p_w_x(self) -> np.ndarray:
        return self.T_w_x[:, :3, 3]


class SplitPoseSpline(_UniformSpline):
    """SO(3) x R^3 pose spline (rotation and position splines share the knots).

    Preferred over :class:`SE3Spline` where accelerations matter
    (docs/conventions.md, "Splines"): ``a_w`` is the exact second derivative of the position spline.
    Controls ``R_ctrl`` (K, 3, 3) = ``R_w_j``, ``p_ctrl`` (K, 3) = ``p_w_j`` [m].
    """

    def __init__(self, t0: float, dt: float, R_ctrl: np.ndarray, p_ctrl: np.ndarray, order: int = 4) -> None:
        self.rot = SO3Spline(t0, dt, R_ctrl, order)
        self.pos = R3Spline(t0, dt, p_ctrl, order)
        if self.rot.num_knots != self.pos.num_knots:
            raise SplineError(f"R_ctrl has {self.rot.num_knots} controls but p_ctrl has {self.pos.num_knots}")
        self._init_knots(t0, dt, order, self.rot.num_knots)

    @property
    def R_ctrl(self) -> np.ndarray:
        return self.rot.R_ctrl

    @property
    def p_ctrl(self) -> np.ndarray:
        return self.pos.p_ctrl

    @property
    def T_ctrl(self) -> np.ndarray:
        """Control poses (K, 4, 4) (what the estimator turns into ``Pose3`` variables)."""
        return make_T(self.R_ctrl, self.p_ctrl)

    def evaluate(self, t: np.ndarray) -> PoseSplineSample:
        """Pose, body angular velocity/acceleration and world linear velocity/acceleration at ``t`` (N,) [s]."""
        i, idx, lam, dlam, ddlam = self._local(t)
        R, omega, alpha = so3_kernel(self.R_ctrl[i], self.rot._d[idx], lam, dlam, ddlam)
        p, v, a = _r3_kernel(self.p_ctrl[i], self.pos._dp[idx], lam, dlam, ddlam)
        return PoseSplineSample(make_T(R, p), omega, alpha, v, a)

    def pose(self, t: np.ndarray) -> np.ndarray:
        """``T_w_x`` (N, 4, 4) only."""
        i, idx, lam, dlam, ddlam = self._local(t)
        R = so3_kernel(self.R_ctrl[i], self.rot._d[idx], lam, dlam, ddlam, derivatives=False)[0]
        p = self.p_ctrl[i] + np.einsum("nj,njc->nc", lam[:, 1:], self.pos._dp[idx])
        return make_T(R, p)

    def to_trajectory(self, t: np.ndarray, name: str = "") -> Trajectory:
        """Sampled poses as a :class:`Trajectory`."""
        return Trajectory(np.asarray(t, dtype=float), self.pose(t), name)


# --------------------------------------------------------------------------- SE(3)


@dataclass(frozen=True)
class SE3SplineSample:
    """``T_w_x`` (N,4,4); body twist ``xi_x = [omega_x, v_x]`` (N,6) with ``T^-1 dT/dt = hat(xi_x)``
    [rad/s, m/s]; its time derivative ``xi_dot_x`` (N,6); world ``v_w``, ``a_w`` (N,3) of the origin."""

    T_w_x: np.ndarray
    xi_x: np.ndarray
    xi_dot_x: np.ndarray
    v_w: np.ndarray
    a_w: np.ndarray


class SE3Spline(_UniformSpline):
    """Cumulative B-spline on SE(3) (seed Eq. 1): controls ``T_w_j`` (K, 4, 4).

    Note that its translation is coupled to rotation through the SE(3)
    exponential, so its world acceleration is not a B-spline of positions.
    """

    def __init__(self, t0: float, dt: float, T_ctrl: np.ndarray, order: int = 4) -> None:
        self.T_ctrl = np.asarray(T_ctrl, dtype=float)
        if self.T_ctrl.ndim != 3 or self.T_ctrl.shape[1:] != (4, 4) or not np.all(np.isfinite(self.T_ctrl)):
            raise SplineError(f"T_ctrl must be finite (K, 4, 4), got {self.T_ctrl.shape}")
        self._init_knots(t0, dt, order, self.T_ctrl.shape[0])
        self._xi = se3_log(inv_T(self.T_ctrl[:-1]) @ self.T_ctrl[1:])  # (K-1, 6)

    def pose(self, t: np.ndarray) -> np.ndarray:
        """``T_w_x`` (N, 4, 4)."""
        i, idx, lam, _, _ = self._local(t)
        T = self.T_ctrl[i].copy()
        xi = self._xi[idx]
        for j in range(1, self.order):
            T = T @ se3_exp(lam[:, j, None] * xi[:, j - 1])
        return T

    def evaluate(self, t: np.ndarray) -> SE3SplineSample:
        """Pose, body twist (Eq. 2), its derivative (Eq. 3), world linear velocity and acceleration."""
        i, idx, lam, dlam, ddlam = self._local(t)
        T = self.T_ctrl[i].copy()
        xi = self._xi[idx]
        tw = np.zeros((len(i), 6))
        tw_dot = np.zeros((len(i), 6))
        for j in range(1, self.order):
            x = xi[:, j - 1]
            A = se3_exp(lam[:, j, None] * x)
            T = T @ A
            Ad_inv = se3_adjoint(inv_T(A))
            tw = np.einsum("nij,nj->ni", Ad_inv, tw) + dlam[:, j, None] * x
            tw_dot = (
                np.einsum("nij,nj->ni", Ad_inv, tw_dot)
                + ddlam[:, j, None] * x
                + dlam[:, j, None] * np.einsum("nij,nj->ni", se3_ad(tw), x)
            )
        R = T[:, :3, :3]
        w, vb = tw[:, :3], tw[:, 3:]
        v_w = np.einsum("nij,nj->ni", R, vb)
        a_w = np.einsum("nij,nj->ni", R, tw_dot[:, 3:] + np.cross(w, vb))
        return SE3SplineSample(T, tw, tw_dot, v_w, a_w)
