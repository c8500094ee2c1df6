"""SIMEX noise-bias correction (springgraph.estimator.noise_bias; docs/estimator.md, "Noise-induced scale bias")."""

from __future__ import annotations

import numpy as np
import pytest

from springgraph.estimator import SolveConfig
from springgraph.estimator.camera_fit import fit_stage_one
from springgraph.estimator.noise_bias import add_vo_noise, simex_extrapolate, smoother_edf, vo_noise_sigmas
from springgraph.lie import make_T, so3_exp
from springgraph.trajectory import Trajectory


def _ols_log_slope(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.log(np.sum(x * y) / np.sum(x * x)))


def test_simex_removes_the_attenuation_of_a_linear_errors_in_variables_fit():
    """y = b x exactly, x seen with noise of variance 0.1 var(x): least squares shrinks b by 1 / 1.1 (-9 %);
    the SIMEX extrapolation (E22) from replicas with the noise variance doubled leaves the second-order rest,
    log(1.2 / 1.21) = -0.8 %."""
    rng = np.random.default_rng(7)
    n, b, su = 200_000, 2.5, np.sqrt(0.1)
    x = rng.normal(size=n)
    y = b * x
    xt = x + su * rng.normal(size=n)
    naive = _ols_log_slope(xt, y)
    reps = [_ols_log_slope(xt + su * rng.normal(size=n), y) for _ in range(4)]
    corrected, se = simex_extrapolate(naive, np.array(reps), 1.0)
    assert naive - np.log(b) == pytest.approx(np.log(1 / 1.1), abs=0.005)
    assert corrected - np.log(b) == pytest.approx(np.log(1.2 / 1.21), abs=0.005)
    assert 0 < se < 0.005


def test_simex_extrapolation_is_linear_in_zeta():
    """x(zeta) = x0 + c zeta extrapolates to x0 - c at zeta = -1, whatever zeta the replicas used."""
    for zeta in (0.5, 1.0, 2.0):
        x, se = simex_extrapolate(1.0, np.full(3, 1.0 + 0.3 * zeta), zeta)
        assert x == pytest.approx(0.7) and se == pytest.approx(0.0, abs=1e-12)


def test_smoother_edf_between_interpolation_and_a_line():
    """tr H: all K controls for a negligible penalty (more samples than controls), 2 (a straight line, the
    null space of the second difference) for a huge one, and falling in between."""
    t = np.linspace(0.0, 3.0, 91)
    dt, order = 0.1, 4
    K = int(np.ceil(3.0 / dt - 1e-9)) + order - 1
    edf = [smoother_edf(t, 0.0, dt, order, lam) for lam in (1e-9, 1.0, 1e9)]
    assert edf[0] == pytest.approx(K, rel=1e-4)
    assert edf[2] == pytest.approx(2.0, abs=0.05)
    assert edf[0] > edf[1] > edf[2]


def _smooth_vo(n: int = 300, rate: float = 30.0) -> Trajectory:
    t = np.arange(n) / rate
    w = 2 * np.pi * np.array([0.3, 0.5, 0.7])
    rv = 0.4 * np.sin(w[None] * t[:, None])
    p = np.stack([np.sin(w[0] * t), np.cos(w[1] * t), 0.5 * np.sin(w[2] * t + 1)], 1)
    return Trajectory(t, make_T(so3_exp(rv), p), "vo")


def test_vo_noise_sigmas_recover_the_added_noise():
    """Stage one on a smooth trajectory with known white noise: the dof-corrected residual sigmas are the
    noise's within 15 % (the fit's own residual sigmas fall short of it)."""
    rng = np.random.default_rng(3)
    s_rot, s_tr = 2e-3, 5e-3
    vo = add_vo_noise(_smooth_vo(), (s_rot, s_tr), rng)
    dt = 1 / 30.0
    fit = fit_stage_one(vo, SolveConfig(), dt)
    assert fit.smoothing > 0
    est = vo_noise_sigmas(vo, fit, dt, 4)
    assert est[0] == pytest.approx(s_rot, rel=0.15) and est[1] == pytest.approx(s_tr, rel=0.15)
    assert est[0] > fit.vo_sigmas[0] and est[1] > fit.vo_sigmas[1]


def test_add_vo_noise_has_the_asked_sigmas():
    vo = _smooth_vo(4000)
    noisy = add_vo_noise(vo, (1e-3, 2e-2), np.random.default_rng(0))
    dp = noisy.positions - vo.positions
    dr = np.array([np.linalg.norm(np.linalg.inv(a) @ b - np.eye(3)) for a, b in zip(vo.rotations[:200],
                                                                                     noisy.rotations[:200])])
    assert np.std(dp) == pytest.approx(2e-2, rel=0.05)
    assert np.sqrt(np.mean(dr ** 2) / 2 / 3) == pytest.approx(1e-3, rel=0.15)  # |R - I|_F^2 = 2 |theta|^2
