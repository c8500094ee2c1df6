"""The exact spring model's forward pass against the textbook formulation it was rewritten from
(``xi = se3_log``, ``J_r^-1(xi)`` as a 6x6 matrix; the model applies it block-wise, issue #14)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from springgraph import lie_torch as LT
from springgraph.lie import se3_exp
from springgraph.models.exact import ExactSpringModel
from springgraph.models.operations import elastic_forward, invert_model, model_jacobian
from springgraph.rig import load_rig


def _reference(m: ExactSpringModel, D: torch.Tensor, xi_D: torch.Tensor | None) -> torch.Tensor:
    T_rt = m.T_root_b @ D @ m.T_c_tip
    xi = LT.se3_log(T_rt)
    e = xi - m.e0
    g = e @ m.K6.T + torch.cat([m.kd * e[..., :3] ** 3, torch.zeros_like(e[..., 3:])], -1)
    g[..., 5] = g[..., 5] - m.preload
    Jri = LT.se3_right_jacobian_inv(xi)
    if m.uses_deformation_rate:
        g = g + (Jri @ (xi_D @ m.Ad_tip_c.T)[..., None])[..., 0] @ m.C6.T
    W = -(Jri.transpose(-1, -2) @ g[..., None])[..., 0]
    R, p = m.T_c_tip[:3, :3], m.T_c_tip[:3, 3]
    F = W[..., 3:] @ R.T
    tau = W[..., :3] @ R.T + torch.linalg.cross(p.expand_as(F), F, dim=-1)
    return torch.cat([F / m.mass, tau @ m.J_inv.T], -1)


@pytest.mark.parametrize("damping", [False, True])
def test_exact_forward_matches_textbook_form(damping):
    m = ExactSpringModel(load_rig(), damping=damping)
    rng = np.random.default_rng(4)
    D0 = m.nominal_deflection()
    D = torch.tensor(np.stack([D0 @ se3_exp(rng.normal(size=6) * np.array([0.05] * 3 + [0.01] * 3)) for _ in range(50)]))
    xi_D = torch.tensor(rng.normal(size=(50, 6)))
    y = m(D, xi_D if m.uses_deformation_rate else None)
    y_ref = _reference(m, D, xi_D)
    np.testing.assert_allclose(y.numpy(), y_ref.numpy(), rtol=1e-12, atol=1e-12 * float(y_ref.abs().max()))


def test_invert_model_freezes_converged_samples():
    """``invert_model`` stops iterating a sample once its Newton step is below ``step_tol``: reachable targets
    batched with unreachable ones (which keep the loop going to ``iterations``) are solved to rounding,
    ``N(D) = y``, and agree with a Newton run on the reachable targets alone (all of which converge)."""
    m = ExactSpringModel(load_rig(), damping=False)
    rng = np.random.default_rng(5)
    D0 = m.nominal_deflection()
    D_true = np.stack([D0 @ se3_exp(rng.normal(size=6) * np.array([0.02] * 3 + [0.004] * 3)) for _ in range(40)])
    with torch.no_grad():
        y = elastic_forward(m, torch.tensor(D_true)).numpy()
    y_bad = y[:20] * 1e4  # far beyond what the spring can produce
    D_mix, res_mix = invert_model(m, np.concatenate([y, y_bad]), D0)
    D_alone, res_alone = invert_model(m, y, D0)
    assert np.max(res_mix[:40]) < 1e-10 and np.max(res_alone) < 1e-10
    assert np.min(res_mix[40:]) > 1e-3  # the unreachable ones did not converge: the loop ran to the end
    np.testing.assert_allclose(D_mix[:40], D_alone, rtol=0, atol=1e-12)
    np.testing.assert_allclose(D_mix[:40], D_true, rtol=0, atol=1e-9)


def test_invert_model_stops_a_float32_model_at_its_rounding_floor(monkeypatch):
    """A float32 model never meets the 1e-12 step tolerance (its outputs carry ~1e-6 of rounding): the
    inversion stops each sample once its residual is below sqrt(eps) and no longer falls, long before the
    ``iterations`` cap, at the float64 model's answer to within the float32 rounding."""
    import springgraph.models.operations as ops
    m64 = ExactSpringModel(load_rig(), damping=False)
    m32 = ExactSpringModel(load_rig(), damping=False).float()
    assert m32.dtype == torch.float32
    rng = np.random.default_rng(7)
    D0 = m64.nominal_deflection()
    D_true = np.stack([D0 @ se3_exp(rng.normal(size=6) * np.array([0.02] * 3 + [0.004] * 3)) for _ in range(40)])
    with torch.no_grad():
        y = elastic_forward(m64, torch.tensor(D_true)).numpy()
    rows = []
    jac = ops._jac_and_value
    monkeypatch.setattr(ops, "_jac_and_value", lambda model, D: rows.append(D.shape[0]) or jac(model, D))
    D32, res32 = invert_model(m32, y, D0, iterations=12)
    assert np.max(res32) < 1e-4  # at float32's floor (sqrt(eps) = 3.5e-4)
    assert sum(rows) <= 7 * len(y)  # the cap would be 1 + 11 * 40 rows; Newton needs 4-6 per sample
    np.testing.assert_allclose(D32, D_true, rtol=0, atol=1e-5)


def test_damped_model_at_rest_skips_the_viscous_term_exactly():
    """At a zero deformation rate that needs no gradient (``elastic_forward``) the damped model skips its
    viscous term: its response and at-rest Jacobian are bitwise the undamped model's (the term is exactly
    zero) and match the textbook form; a zero rate that needs a gradient keeps the term (dy/dxi_D != 0)."""
    rig = load_rig()
    md, mu = ExactSpringModel(rig, damping=True), ExactSpringModel(rig, damping=False)
    assert md.uses_deformation_rate and not mu.uses_deformation_rate
    rng = np.random.default_rng(6)
    D0 = md.nominal_deflection()
    D = torch.tensor(np.stack([D0 @ se3_exp(rng.normal(size=6) * np.array([0.05] * 3 + [0.01] * 3)) for _ in range(30)]))
    with torch.no_grad():
        y_d, y_u = elastic_forward(md, D), elastic_forward(mu, D)
    assert torch.equal(y_d, y_u)
    y_ref = _reference(md, D, torch.zeros(30, 6, dtype=torch.float64))
    np.testing.assert_allclose(y_d.numpy(), y_ref.numpy(), rtol=1e-12, atol=1e-12 * float(y_ref.abs().max()))
    assert np.array_equal(model_jacobian(md, D), model_jacobian(mu, D))
    xi = torch.zeros(30, 6, dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(md(D, xi).sum(), xi)
    assert float(g.abs().max()) > 0
