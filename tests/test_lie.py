"""SO(3)/SE(3) in numpy and torch: round trips, Jacobians vs numerical derivatives, GTSAM agreement."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch

from springgraph import lie as L
from springgraph import lie_torch as LT

torch.set_num_threads(1)

# angles exercised by the round trips: near identity, regular, near pi
ANGLES_NEAR_ZERO = [0.0, 1e-12, 1e-9, 1e-6, 1e-4, 1e-3, 0.1]
ANGLES_REGULAR = [0.5, 1.0, 2.0, 3.0]
ANGLES_NEAR_PI = [np.pi - 1e-2, np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-9, np.pi]


def numerical_jacobian(f, x0: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f: R^n -> R^m`` at ``x0`` (m, n)."""
    x0 = np.asarray(x0, dtype=float)
    cols = []
    for a in range(len(x0)):
        e = np.zeros_like(x0)
        e[a] = h
        cols.append((np.asarray(f(x0 + e)) - np.asarray(f(x0 - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def _axes(n: int, seed: int = 0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _random_twists(n: int, seed: int = 1, max_angle: float = 2.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = _axes(n, seed) * rng.uniform(0, max_angle, (n, 1))
    return np.concatenate([w, rng.normal(size=(n, 3))], axis=1)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("angle", ANGLES_NEAR_ZERO + ANGLES_REGULAR + ANGLES_NEAR_PI)
def test_so3_exp_log_round_trip_numpy(angle: float) -> None:
    phi = _axes(8) * angle
    R = L.so3_exp(phi)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    back = L.so3_log(R)
    if angle < np.pi - 1e-6:
        np.testing.assert_allclose(back, phi, atol=1e-9 if angle > np.pi - 1e-2 else 1e-13)
    else:  # at pi the axis sign is ambiguous: compare rotations
        np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=1e-9)
    np.testing.assert_allclose(L.so3_exp(back), R, atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES_NEAR_ZERO + ANGLES_REGULAR + [np.pi - 1e-2])
def test_so3_exp_log_round_trip_torch(angle: float) -> None:
    """lie_torch.so3_log is documented accurate up to about pi - 1e-3."""
    phi = torch.tensor(_axes(8) * angle)
    back = LT.so3_log(LT.so3_exp(phi))
    tol = 1e-9 if angle > 3.0 else 1e-13
    np.testing.assert_allclose(back.numpy(), phi.numpy(), atol=tol)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-3])
def test_se3_exp_log_round_trip(angle: float) -> None:
    xi = np.concatenate([_axes(6) * angle, np.random.default_rng(2).normal(size=(6, 3))], axis=1)
    T = L.se3_exp(xi)
    np.testing.assert_allclose(L.se3_log(T), xi, atol=1e-9)
    np.testing.assert_allclose(L.se3_exp(L.se3_log(T)), T, atol=1e-12)
    np.testing.assert_allclose(L.inv_T(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


# --------------------------------------------------------------------------- Jacobians


SO3_POINTS = [np.zeros(3), np.array([1e-7, -2e-7, 3e-7]), np.array([0.3, -0.2, 0.5]), np.array([1.2, 0.7, -1.9])]


@pytest.mark.parametrize("phi", SO3_POINTS)
def test_so3_jacobians_vs_numerical(phi: np.ndarray) -> None:
    R = L.so3_exp(phi)
    # right: Exp(phi + d) = Exp(phi) Exp(J_r d); left: Exp(phi + d) = Exp(J_l d) Exp(phi)
    Jr = numerical_jacobian(lambda x: L.so3_log(R.T @ L.so3_exp(x)), phi)
    Jl = numerical_jacobian(lambda x: L.so3_log(L.so3_exp(x) @ R.T), phi)
    np.testing.assert_allclose(L.so3_right_jacobian(phi), Jr, atol=1e-8)
    np.testing.assert_allclose(L.so3_left_jacobian(phi), Jl, atol=1e-8)
    # inverses: d Log(R Exp(d)) / dd and d Log(Exp(d) R) / dd at d = 0
    Jri = numerical_jacobian(lambda d: L.so3_log(R @ L.so3_exp(d)), np.zeros(3))
    Jli = numerical_jacobian(lambda d: L.so3_log(L.so3_exp(d) @ R), np.zeros(3))
    np.testing.assert_allclose(L.so3_right_jacobian_inv(phi), Jri, atol=1e-8)
    np.testing.assert_allclose(L.so3_left_jacobian_inv(phi), Jli, atol=1e-8)
    np.testing.assert_allclose(L.so3_right_jacobian_inv(phi) @ L.so3_right_jacobian(phi), np.eye(3), atol=1e-12)


SE3_POINTS = [np.zeros(6), np.array([1e-7, 0, -1e-7, 0.3, -0.1, 0.2]), np.array([0.3, -0.2, 0.5, 1.0, -2.0, 0.5])]


@pytest.mark.parametrize("xi", SE3_POINTS + [_random_twists(1, seed=5)[0]])
def test_se3_jacobians_vs_numerical(xi: np.ndarray) -> None:
    T = L.se3_exp(xi)
    Ti = L.inv_T(T)
    Jr = numerical_jacobian(lambda x: L.se3_log(Ti @ L.se3_exp(x)), xi)
    Jl = numerical_jacobian(lambda x: L.se3_log(L.se3_exp(x) @ Ti), xi)
    np.testing.assert_allclose(L.se3_right_jacobian(xi), Jr, atol=1e-7)
    np.testing.assert_allclose(L.se3_left_jacobian(xi), Jl, atol=1e-7)
    Jri = numerical_jacobian(lambda d: L.se3_log(T @ L.se3_exp(d)), np.zeros(6))
    Jli = numerical_jacobian(lambda d: L.se3_log(L.se3_exp(d) @ T), np.zeros(6))
    np.testing.assert_allclose(L.se3_right_jacobian_inv(xi), Jri, atol=1e-7)
    np.testing.assert_allclose(L.se3_left_jacobian_inv(xi), Jli, atol=1e-7)


def test_adjoint_identity() -> None:
    """``T Exp(xi) T^-1 = Exp(Ad_T xi)`` and ``ad`` is the derivative of ``Ad``."""
    xis = _random_twists(10, seed=3)
    T = L.se3_exp(_random_twists(10, seed=4))
    lhs = T @ L.se3_exp(xis) @ L.inv_T(T)
    rhs = L.se3_exp(np.einsum("nij,nj->ni", L.se3_adjoint(T), xis))
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    x, y = xis[0], xis[1]
    num = numerical_jacobian(lambda s: L.se3_adjoint(L.se3_exp(s[0] * x)) @ y, np.zeros(1))[:, 0]
    np.testing.assert_allclose(L.se3_ad(x) @ y, num, atol=1e-8)


# --------------------------------------------------------------------------- GTSAM


def test_agreement_with_gtsam() -> None:
    for xi in list(_random_twists(20, seed=6)) + SE3_POINTS:
        P = gtsam.Pose3.Expmap(xi)
        np.testing.assert_allclose(L.se3_exp(xi), P.matrix(), atol=1e-12)
        np.testing.assert_allclose(L.se3_log(P.matrix()), gtsam.Pose3.Logmap(P), atol=1e-10)
        np.testing.assert_allclose(L.se3_adjoint(P.matrix()), P.AdjointMap(), atol=1e-12)
        # gtsam's ExpmapDerivative is the right Jacobian; LogmapDerivative its inverse
        np.testing.assert_allclose(L.se3_right_jacobian(xi), gtsam.Pose3.ExpmapDerivative(xi), atol=1e-10)
        np.testing.assert_allclose(L.se3_right_jacobian_inv(xi), gtsam.Pose3.LogmapDerivative(xi), atol=1e-9)
        # Pose3.retract(d) == pose.compose(Expmap(d)) == T @ se3_exp(d)
        d = xi[::-1] * 0.1
        np.testing.assert_allclose(P.retract(d).matrix(), P.matrix() @ L.se3_exp(d), atol=1e-12)
        w = xi[:3]
        Rg = gtsam.Rot3.Expmap(w)
        np.testing.assert_allclose(L.so3_exp(w), Rg.matrix(), atol=1e-12)
        np.testing.assert_allclose(L.so3_log(Rg.matrix()), gtsam.Rot3.Logmap(Rg), atol=1e-10)
        np.testing.assert_allclose(L.so3_right_jacobian(w), gtsam.Rot3.ExpmapDerivative(w), atol=1e-10)
        np.testing.assert_allclose(L.so3_right_jacobian_inv(w), gtsam.Rot3.LogmapDerivative(w), atol=1e-9)
    for angle in [np.pi - 1e-4, np.pi - 1e-7]:
        w = _axes(1, seed=9)[0] * angle
        np.testing.assert_allclose(L.so3_log(gtsam.Rot3.Expmap(w).matrix()), w, atol=1e-7)


# --------------------------------------------------------------------------- torch vs numpy


def _torch_cases():
    xi = np.concatenate([_random_twists(30, seed=7), _random_twists(5, seed=8, max_angle=1e-6), np.zeros((1, 6))])
    return xi, torch.tensor(xi, dtype=torch.float64)


def test_torch_equals_numpy_float64() -> None:
    xi, xt = _torch_cases()
    w, wt = xi[:, :3], xt[:, :3]
    T = L.se3_exp(xi)
    pairs = [
        (L.hat(w), LT.hat(wt)),
        (L.so3_exp(w), LT.so3_exp(wt)),
        (L.so3_log(L.so3_exp(w)), LT.so3_log(LT.so3_exp(wt))),
        (L.so3_right_jacobian(w), LT.so3_right_jacobian(wt)),
        (L.so3_left_jacobian(w), LT.so3_left_jacobian(wt)),
        (L.so3_right_jacobian_inv(w), LT.so3_right_jacobian_inv(wt)),
        (L.so3_left_jacobian_inv(w), LT.so3_left_jacobian_inv(wt)),
        (T, LT.se3_exp(xt)),
        (L.se3_log(T), LT.se3_log(torch.tensor(T))),
        (L.inv_T(T), LT.inv_T(torch.tensor(T))),
        (L.se3_adjoint(T), LT.se3_adjoint(torch.tensor(T))),
        (L.se3_left_jacobian(xi), LT.se3_left_jacobian(xt)),
        (L.se3_right_jacobian(xi), LT.se3_right_jacobian(xt)),
        (L.se3_left_jacobian_inv(xi), LT.se3_left_jacobian_inv(xt)),
        (L.se3_right_jacobian_inv(xi), LT.se3_right_jacobian_inv(xt)),
    ]
    for k, (a, b) in enumerate(pairs):
        assert b.dtype == torch.float64
        np.testing.assert_allclose(b.numpy(), a, atol=1e-12, err_msg=f"pair {k}")


@pytest.mark.parametrize(
    "fn",
    [
        lambda x: LT.so3_exp(x[:3]),
        lambda x: LT.so3_log(LT.so3_exp(x[:3])),
        lambda x: LT.se3_exp(x),
        lambda x: LT.se3_log(LT.se3_exp(x)),
        lambda x: LT.so3_right_jacobian(x[:3]),
        lambda x: LT.so3_right_jacobian_inv(x[:3]),
        lambda x: LT.se3_left_jacobian(x),
        lambda x: LT.se3_left_jacobian_inv(x),
    ],
)
def test_torch_autograd_finite_at_zero_rotation(fn) -> None:
    for x0 in [np.zeros(6), np.array([0, 0, 0, 0.3, -0.2, 0.1])]:
        x = torch.tensor(x0, requires_grad=True)
        J = torch.autograd.functional.jacobian(fn, x)
        assert torch.all(torch.isfinite(J))
        # and it is the right number: compare with central differences
        Jn = numerical_jacobian(lambda v: fn(torch.tensor(v)).numpy(), x0, h=1e-6)
        np.testing.assert_allclose(J.numpy(), Jn, atol=1e-7)


def test_torch_so3_log_gradient_at_identity() -> None:
    """d Log(Exp(d)) / dd = I at d = 0, through autograd."""
    R0 = torch.eye(3, dtype=torch.float64)
    J = torch.autograd.functional.jacobian(lambda d: LT.so3_log(R0 @ LT.so3_exp(d)), torch.zeros(3, dtype=torch.float64))
    np.testing.assert_allclose(J.numpy(), np.eye(3), atol=1e-12)
