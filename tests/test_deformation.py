"""The deformation rate ``xi_D = vee(D^-1 dD/dt)`` against finite differences and the adjoint form."""

import numpy as np
import torch

from springgraph.deformation import deformation_np, deformation_twist, deformation_twist_np
from springgraph.lie import se3_adjoint, se3_log, inv_T, so3_exp
from springgraph.spline import SplitPoseSpline


def _random_spline(rng: np.random.Generator, K: int = 12, dt: float = 0.2) -> SplitPoseSpline:
    R = so3_exp(rng.normal(scale=0.6, size=(K, 3)))
    p = rng.normal(scale=0.3, size=(K, 3))
    return SplitPoseSpline(0.0, dt, R, p, 4)


def _cases(seed: int = 0):
    rng = np.random.default_rng(seed)
    sb, sc = _random_spline(rng), _random_spline(rng)
    t = np.linspace(0.7, 1.5, 9)
    return sb, sc, t


def test_deformation_twist_matches_central_differences():
    sb, sc, t = _cases()
    b, c = sb.evaluate(t), sc.evaluate(t)
    xi = deformation_twist_np(b.T_w_x, b.omega_x, b.v_w, c.T_w_x, c.omega_x, c.v_w)
    h = 1e-5
    D0 = deformation_np(b.T_w_x, c.T_w_x)
    Dp = deformation_np(sb.pose(t + h), sc.pose(t + h))
    Dm = deformation_np(sb.pose(t - h), sc.pose(t - h))
    fd = (se3_log(inv_T(D0) @ Dp) - se3_log(inv_T(D0) @ Dm)) / (2 * h)
    np.testing.assert_allclose(xi, fd, rtol=1e-6, atol=1e-7)
    assert np.abs(xi).max() > 0.1  # the test motion does deform


def test_deformation_twist_is_relative_body_twist():
    sb, sc, t = _cases(1)
    b, c = sb.evaluate(t), sc.evaluate(t)
    xi = deformation_twist_np(b.T_w_x, b.omega_x, b.v_w, c.T_w_x, c.omega_x, c.v_w)
    D = deformation_np(b.T_w_x, c.T_w_x)

    def body(s):
        return np.concatenate([s.omega_x, np.einsum("nji,nj->ni", s.T_w_x[:, :3, :3], s.v_w)], 1)

    expect = body(c) - np.einsum("nij,nj->ni", se3_adjoint(inv_T(D)), body(b))
    np.testing.assert_allclose(xi, expect, rtol=1e-10, atol=1e-12)


def test_torch_twin_equals_numpy():
    sb, sc, t = _cases(2)
    b, c = sb.evaluate(t), sc.evaluate(t)
    xi = deformation_twist_np(b.T_w_x, b.omega_x, b.v_w, c.T_w_x, c.omega_x, c.v_w)
    D = torch.tensor(deformation_np(b.T_w_x, c.T_w_x))
    tt = lambda x: torch.tensor(np.asarray(x))
    xi_t = deformation_twist(D, tt(c.T_w_x[:, :3, :3]), tt(b.omega_x), tt(b.v_w), tt(c.omega_x), tt(c.v_w))
    np.testing.assert_allclose(xi_t.numpy(), xi, rtol=1e-12, atol=1e-13)
