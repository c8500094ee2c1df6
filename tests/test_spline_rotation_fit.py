"""Closed-form Jacobian of the rotation spline fit (springgraph.spline_rotation_fit) and the Huber Gauss-Newton."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize._numdiff import approx_derivative

from springgraph.huber_gn import huber_gauss_newton, huber_objective
from springgraph.lie import so3_exp, so3_log
from springgraph.spline import SO3Spline, cumulative_basis, segment_index
from springgraph.spline_fit import huber_weights
from springgraph.spline_rotation_fit import RotationFitResiduals


def _problem(order: int, sw: float, seed: int = 0, K: int = 12, N: int = 40) -> tuple[RotationFitResiduals, np.ndarray]:
    rng = np.random.default_rng(seed)
    dt = 0.1
    t = np.sort(rng.uniform(0.0, (K - order + 1) * dt, N))
    i, u = segment_index(t, 0.0, dt, K, order)
    lam = cumulative_basis(u, order, dt)[0]
    R0 = so3_exp(np.cumsum(rng.normal(size=(K, 3)) * 0.4, 0))  # large increments, far from identity
    R_meas = so3_exp(rng.normal(size=(N, 3)))
    return RotationFitResiduals(R0, R_meas, i, lam, 2.0, sw), t


@pytest.mark.parametrize("order", [3, 4, 5])
@pytest.mark.parametrize("sw", [0.0, 3.0])
def test_jacobian_matches_finite_differences(order: int, sw: float) -> None:
    prob, _ = _problem(order, sw)
    x = np.random.default_rng(1).normal(size=3 * prob.K) * 0.3
    J = prob.jacobian(x)
    assert sp.issparse(J) and J.shape == (len(prob.residuals(x)), 3 * prob.K)
    J_fd = approx_derivative(prob.residuals, x, method="3-point")
    assert np.abs(J.toarray() - J_fd).max() < 1e-6 * max(1.0, np.abs(J_fd).max())
    # the sparsity pattern holds every nonzero
    assert np.all((np.abs(J_fd) > 1e-9) <= (prob.sparsity.toarray() > 0))


def test_residuals_are_the_spline_at_the_samples() -> None:
    prob, t = _problem(4, 0.0)
    x = np.random.default_rng(2).normal(size=3 * prob.K) * 0.3
    R_c = prob.R0 @ so3_exp(x.reshape(-1, 3))
    R = SO3Spline(0.0, 0.1, R_c, 4).rotation(t)
    r = prob.w * so3_log(prob.R_meas_T @ R).ravel()
    assert np.allclose(prob.residuals(x), r, atol=1e-12)


def _irls(A: np.ndarray, y: np.ndarray, c: float, rounds: int) -> np.ndarray:
    """Linear Huber regression ``A x ~ y`` (threshold ``c``) by ``rounds`` IRLS rounds from least squares: the reference."""
    x = np.linalg.lstsq(A, y, rcond=None)[0]
    for _ in range(rounds):
        w = huber_weights(A @ x - y, c)
        x = np.linalg.solve(A.T @ (w[:, None] * A), A.T @ (w * y))
    return x


def test_huber_gauss_newton_is_the_irls_fixed_point() -> None:
    """Linear Huber regression with gross outliers: the stationary point of F, as IRLS run to convergence."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(200, 5))
    y = A @ rng.normal(size=5) + 0.3 * rng.normal(size=200)
    y[::10] += 20.0
    c = 0.4
    x, info = huber_gauss_newton(lambda z: A @ z - y, lambda z: sp.csr_matrix(A), np.zeros(5), 200, c, 1e-12)
    x_irls = _irls(A, y, c, 2000)
    assert np.abs(x - x_irls).max() < 1e-9
    assert info["iterations"] < 20
    assert info["cost"] == pytest.approx(huber_objective(A @ x - y, 200, c))


def test_huber_gauss_newton_where_only_outliers_hold_a_direction() -> None:
    """A parameter seen by gross outliers only (Newton's curvature there ~ 0): no worse than long IRLS."""
    rng = np.random.default_rng(4)
    A = np.zeros((120, 4))
    A[:100, :3] = rng.normal(size=(100, 3))
    A[100:, 3] = 1.0 + rng.uniform(size=20)
    A[100:, :3] = 0.1 * rng.normal(size=(20, 3))
    y = A @ np.array([1.0, -2.0, 0.5, 3.0]) + 0.1 * rng.normal(size=120)
    y[100:] += rng.choice([-1.0, 1.0], 20) * rng.uniform(5.0, 50.0, 20)  # column 3: only outliers
    c = 0.2
    x, _ = huber_gauss_newton(lambda z: A @ z - y, lambda z: sp.csr_matrix(A), np.zeros(4), 120, c, 1e-12)
    x_irls = _irls(A, y, c, 5000)
    F, F_irls = huber_objective(A @ x - y, 120, c), huber_objective(A @ x_irls - y, 120, c)
    assert F <= F_irls + 1e-9 * F_irls
    g = A.T @ np.clip(A @ x - y, -c, c)
    assert np.abs(g).max() < 1e-6
