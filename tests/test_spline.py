"""Cumulative B-splines: derivatives vs finite differences, numpy == torch, autograd, GTSAM, fitting."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch

from springgraph import lie as L
from springgraph import lie_torch as LT
from springgraph import spline_torch as ST
from springgraph.spline import R3Spline, SE3Spline, SO3Spline, SplineError, SplitPoseSpline, cumulative_basis, cumulative_blending_matrix, segment_index
from springgraph.spline_fit import fit_pose_spline
from springgraph.spline_jacobian import position_weights, rotation_spline_jacobians
from springgraph.trajectory import Trajectory

torch.set_num_threads(1)

DT = 0.1
H = 1e-4  # finite-difference step [s]
REL = 1e-6  # relative tolerance of derivative checks (1e-6 on smooth data)


def _controls(K: int, seed: int = 0, rot_step: float = 0.25, pos_step: float = 0.1):
    """Smooth-ish random controls: rotations by accumulated rotation vectors, positions by random walk."""
    rng = np.random.default_rng(seed)
    R = L.so3_exp(np.cumsum(rng.normal(0, rot_step, (K, 3)), axis=0))
    p = np.cumsum(rng.normal(0, pos_step, (K, 3)), axis=0)
    return R, p


def _interior_times(spline, n: int = 200, seed: int = 3) -> np.ndarray:
    """Sample times away from knots (derivatives of order k-1 jump there), inside the valid range."""
    lo, hi = spline.valid_range()
    rng = np.random.default_rng(seed)
    seg = rng.integers(0, round((hi - lo) / spline.dt), n)
    return lo + (seg + rng.uniform(0.1, 0.9, n)) * spline.dt


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(a - b, axis=-1)) / np.max(np.linalg.norm(b, axis=-1)))


def _skew_vee(M: np.ndarray) -> np.ndarray:
    return L.vee((M - np.swapaxes(M, -1, -2)) / 2)


def _fd_rotation(Rf, t):
    """Body omega and alpha from central differences of R(t): R^T R' = [w]x, skew(R^T R'') = [alpha]x."""
    Rm, R0, Rp = Rf(t - H), Rf(t), Rf(t + H)
    Rt = np.swapaxes(R0, -1, -2)
    omega = _skew_vee(Rt @ (Rp - Rm) / (2 * H))
    alpha = _skew_vee(Rt @ (Rp - 2 * R0 + Rm) / H**2)
    return omega, alpha


def _fd_vector(f, t):
    fm, f0, fp = f(t - H), f(t), f(t + H)
    return (fp - fm) / (2 * H), (fp - 2 * f0 + fm) / H**2


# --------------------------------------------------------------------------- basis and time convention


@pytest.mark.parametrize("order", [2, 3, 4, 5, 6])
def test_cumulative_basis_properties(order: int) -> None:
    u = np.linspace(0, 1, 11)
    lam, dlam, ddlam = cumulative_basis(u, order)
    np.testing.assert_allclose(lam[:, 0], 1.0, atol=1e-15)
    assert np.all(np.diff(lam, axis=1) <= 1e-15)  # non-increasing in j
    b = lam - np.concatenate([lam[:, 1:], np.zeros((len(u), 1))], axis=1)  # ordinary B-spline weights
    assert np.all(b >= -1e-15)
    # continuity across a knot: lambda_j(u=1) == lambda_{j+1}(u=0) (shifted by one control)
    np.testing.assert_allclose(lam[-1, 1:], lam[0, :-1], atol=1e-15)
    np.testing.assert_allclose(dlam, np.gradient(lam, u, axis=0, edge_order=2), atol=0.02)
    torch_lam = ST.cumulative_basis(torch.tensor(u), order, 0.5)
    for a, b_ in zip(cumulative_basis(u, order, 0.5), torch_lam):
        np.testing.assert_allclose(b_.numpy(), a, atol=1e-14)


def test_cubic_blending_matrix_matches_basalt() -> None:
    expected = np.array([[6, 0, 0, 0], [5, 3, -3, 1], [1, 3, 3, -2], [0, 0, 0, 1]]) / 6.0
    np.testing.assert_allclose(cumulative_blending_matrix(4), expected, atol=1e-15)


def test_order2_is_linear_interpolation() -> None:
    p = np.random.default_rng(0).normal(size=(6, 3))
    s = R3Spline(1.0, 0.5, p, order=2)
    t = np.array([1.0, 1.25, 2.0, 3.5])
    np.testing.assert_allclose(s.evaluate(t)[0], [p[0], (p[0] + p[1]) / 2, p[2], p[5]], atol=1e-15)


def test_time_convention_and_range() -> None:
    K, k = 10, 4
    s = SplitPoseSpline(2.0, DT, *_controls(K), order=k)
    assert s.num_knots == K
    assert s.valid_range() == pytest.approx((2.0, 2.0 + (K - k + 1) * DT))
    i, u = s.segment(np.array([2.0, 2.0 + 2.5 * DT, s.valid_range()[1]]))
    np.testing.assert_array_equal(i, [0, 2, K - k])
    np.testing.assert_allclose(u, [0.0, 0.5, 1.0], atol=1e-12)
    t_many = np.linspace(*s.valid_range(), 97)
    i_np, u_np = segment_index(t_many, 2.0, DT, K, k)
    i_t, u_t = ST.segment_index(torch.tensor(t_many), 2.0, DT, K, k)
    np.testing.assert_array_equal(i_t.numpy(), i_np)
    np.testing.assert_array_equal(u_t.numpy(), u_np)
    for bad in [1.99, s.valid_range()[1] + 1e-3, np.nan]:
        with pytest.raises(SplineError, match="outside the spline's valid range"):
            s.evaluate(np.array([bad]))
        with pytest.raises(SplineError):
            ST.split_spline_eval_at(torch.tensor(s.R_ctrl), torch.tensor(s.p_ctrl), torch.tensor([bad]), 2.0, DT, k)
    with pytest.raises(SplineError, match="at least 4 controls"):
        SplitPoseSpline(0.0, DT, *_controls(3), order=4)


def test_continuity_across_knots() -> None:
    s = SplitPoseSpline(0.0, DT, *_controls(12, seed=1), order=4)
    tk = np.arange(1, 8) * DT
    a, b = s.evaluate(tk - 1e-9), s.evaluate(tk + 1e-9)
    for x, y in [(a.T_w_x, b.T_w_x), (a.omega_x, b.omega_x), (a.alpha_x, b.alpha_x), (a.v_w, b.v_w), (a.a_w, b.a_w)]:
        np.testing.assert_allclose(x, y, atol=1e-5)


# --------------------------------------------------------------------------- derivatives vs finite differences


@pytest.mark.parametrize("order", [4, 5])
def test_so3_derivatives_vs_finite_differences(order: int) -> None:
    s = SO3Spline(0.0, DT, _controls(14, seed=order)[0], order)
    t = _interior_times(s)
    R, omega, alpha = s.evaluate(t)
    omega_fd, alpha_fd = _fd_rotation(s.rotation, t)
    assert _rel_err(omega, omega_fd) < REL
    assert _rel_err(alpha, alpha_fd) < REL
    np.testing.assert_allclose(R, s.rotation(t), atol=1e-15)


@pytest.mark.parametrize("order", [4, 5])
def test_r3_derivatives_vs_finite_differences(order: int) -> None:
    s = R3Spline(0.0, DT, _controls(14, seed=order)[1], order)
    t = _interior_times(s)
    _, v, a = s.evaluate(t)
    v_fd, a_fd = _fd_vector(lambda x: s.evaluate(x)[0], t)
    assert _rel_err(v, v_fd) < REL
    assert _rel_err(a, a_fd) < REL


@pytest.mark.parametrize("order", [4, 5])
def test_split_spline_derivatives_vs_finite_differences(order: int) -> None:
    s = SplitPoseSpline(0.0, DT, *_controls(14, seed=10 + order), order)
    t = _interior_times(s)
    out = s.evaluate(t)
    omega_fd, alpha_fd = _fd_rotation(lambda x: s.pose(x)[:, :3, :3], t)
    v_fd, a_fd = _fd_vector(lambda x: s.pose(x)[:, :3, 3], t)
    assert _rel_err(out.omega_x, omega_fd) < REL
    assert _rel_err(out.alpha_x, alpha_fd) < REL
    assert _rel_err(out.v_w, v_fd) < REL
    assert _rel_err(out.a_w, a_fd) < REL
    np.testing.assert_allclose(out.T_w_x, s.pose(t), atol=1e-15)


@pytest.mark.parametrize("order", [4, 5])
def test_se3_derivatives_vs_finite_differences(order: int) -> None:
    R, p = _controls(14, seed=20 + order)
    s = SE3Spline(0.0, DT, L.make_T(R, p), order)
    t = _interior_times(s)
    out = s.evaluate(t)
    Tm, T0, Tp = s.pose(t - H), s.pose(t), s.pose(t + H)
    np.testing.assert_allclose(out.T_w_x, T0, atol=1e-15)
    Xi = L.inv_T(T0) @ (Tp - Tm) / (2 * H)  # hat(twist) = T^-1 dT/dt
    tw_fd = np.concatenate([_skew_vee(Xi[:, :3, :3]), Xi[:, :3, 3]], axis=1)
    assert _rel_err(out.xi_x, tw_fd) < REL
    twm, twp = s.evaluate(t - H).xi_x, s.evaluate(t + H).xi_x
    assert _rel_err(out.xi_dot_x, (twp - twm) / (2 * H)) < REL
    v_fd, a_fd = _fd_vector(lambda x: s.pose(x)[:, :3, 3], t)
    assert _rel_err(out.v_w, v_fd) < REL
    assert _rel_err(out.a_w, a_fd) < REL


def test_se3_and_split_splines_differ_in_acceleration() -> None:
    """Same controls, same rotation; the SE(3) spline's translation is not the R^3 B-spline (docs/conventions.md, "Splines")."""
    R, p = _controls(14, seed=31, rot_step=0.3)
    se3 = SE3Spline(0.0, DT, L.make_T(R, p), 4).evaluate(np.array([0.55, 0.62]))
    split = SplitPoseSpline(0.0, DT, R, p, 4).evaluate(np.array([0.55, 0.62]))
    np.testing.assert_allclose(se3.T_w_x[:, :3, :3], split.R_w_x, atol=1e-12)
    np.testing.assert_allclose(se3.xi_x[:, :3], split.omega_x, atol=1e-10)
    assert np.max(np.abs(se3.a_w - split.a_w)) > 1e-3


# --------------------------------------------------------------------------- torch


@pytest.mark.parametrize("order", [4, 5])
def test_torch_equals_numpy(order: int) -> None:
    R, p = _controls(40, seed=40 + order)
    s = SplitPoseSpline(0.5, DT, R, p, order)
    lo, hi = s.valid_range()
    t = np.r_[np.linspace(lo, hi, 1001), _interior_times(s)]
    ref = s.evaluate(t)
    out = ST.split_spline_eval_at(torch.tensor(R), torch.tensor(p), torch.tensor(t), 0.5, DT, order)
    for a, b in zip(out, [ref.R_w_x, ref.p_w_x, ref.omega_x, ref.alpha_x, ref.v_w, ref.a_w]):
        assert a.dtype == torch.float64
        np.testing.assert_allclose(a.numpy(), b, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(b))))


def test_torch_batched_shapes() -> None:
    R, p = _controls(4)
    Rb = torch.tensor(R).expand(2, 5, 4, 3, 3)
    pb = torch.tensor(p).expand(2, 5, 4, 3)
    u = torch.rand(2, 5, dtype=torch.float64)
    out = ST.split_spline_eval(Rb, pb, u, DT, 4)
    assert [tuple(o.shape) for o in out] == [(2, 5, 3, 3)] + [(2, 5, 3)] * 5


def _perturbed_eval(R0: torch.Tensor, p0: torch.Tensor, u: torch.Tensor, order: int):
    """Outputs as a function of Pose3-retraction perturbations delta (k, 6) = [dphi, dv] of the controls."""

    def f(delta: torch.Tensor) -> torch.Tensor:
        R = R0 @ LT.so3_exp(delta[:, :3])
        p = p0 + (R0 @ delta[:, 3:, None])[..., 0]
        R_w_x, p_w_x, omega, alpha, v, a = ST.split_spline_eval(R[None], p[None], u, DT, order)
        return torch.cat([R_w_x.reshape(len(u), -1), p_w_x, omega, alpha, v, a], -1)

    return f


@pytest.mark.parametrize("order", [4, 5])
def test_autograd_jacobian_vs_finite_differences(order: int) -> None:
    R, p = _controls(order, seed=50 + order)
    R[1] = R[0]  # one zero increment: gradients must stay finite there
    R0, p0 = torch.tensor(R), torch.tensor(p)
    u = torch.tensor([0.0, 0.3, 0.77, 1.0], dtype=torch.float64)
    f = _perturbed_eval(R0, p0, u, order)
    x0 = torch.zeros(order, 6, dtype=torch.float64)
    J = torch.autograd.functional.jacobian(f, x0).reshape(len(u), -1, order * 6)
    assert torch.all(torch.isfinite(J))
    h = 1e-6
    J_fd = torch.zeros_like(J)
    for c in range(order * 6):
        e = torch.zeros(order * 6, dtype=torch.float64)
        e[c] = h
        J_fd[..., c] = (f(e.reshape(order, 6)) - f(-e.reshape(order, 6))) / (2 * h)
    scale = J.abs().amax(dim=(0, 2), keepdim=True).clamp(min=1.0)
    assert float(((J - J_fd).abs() / scale).max()) < 1e-6


# --------------------------------------------------------------------------- GTSAM


def _gtsam_spline(T_ctrl: np.ndarray, density: float, pad_front: bool) -> gtsam.CumulativeSplineTrajectoryPose3:
    g = gtsam.CumulativeSplineTrajectoryPose3(density, pad_front)
    for T in T_ctrl:
        g.addControlPoint(gtsam.Pose3(T))
    return g


def test_se3_spline_matches_gtsam_where_kernels_coincide() -> None:
    """GTSAM 4.3 samples ``T_0 Exp(sum_i c_i(t) xi_i)`` (one exponential of summed increments,
    gtsam/basis/CumulativeSplineTrajectory.h), seed Eq. 1 the product ``T_i prod_j Exp(lambda_j xi_j)``.
    Its cubic kernel (IrwinHallCDF2) gives the same cumulative weights as ours, so the two agree
    exactly when the increments commute: pure translations and increments along one screw axis.
    Time: ``padFront=True`` is our convention with ``t0 = 0``, ``dt = 1/density``; ``padFront=False``
    shifts it by ``(k-1) dt``. Its ``sampleTrajectoryDerivative`` is ``d/dt sum_i c_i xi_i``, which
    equals our body twist only in the commuting case (it is not a body velocity in general)."""
    rng = np.random.default_rng(60)
    K = 9
    cases = {
        "translation": L.make_T(np.eye(3), np.cumsum(rng.normal(0, 0.3, (K, 3)), axis=0)),
        "screw": L.se3_exp(np.cumsum(rng.uniform(0.1, 0.8, K))[:, None] * np.array([0.3, -0.5, 0.4, 0.2, 0.1, -0.3])),
    }
    for density in [1.0, 4.0]:
        dt = 1.0 / density
        for name, T_ctrl in cases.items():
            for pad_front, t0 in [(True, 0.0), (False, 3 * dt)]:
                g = _gtsam_spline(T_ctrl, density, pad_front)
                ours = SE3Spline(t0, dt, T_ctrl, 4)
                t = np.linspace(*ours.valid_range(), 23)
                ref = np.stack([g.sampleTrajectory(x).matrix() for x in t])
                np.testing.assert_allclose(ours.pose(t), ref, atol=1e-12, err_msg=f"{name} {density} {pad_front}")
                tw = np.stack([g.sampleTrajectoryDerivative(x, 0.0, -1.0, 1) for x in t])
                np.testing.assert_allclose(ours.evaluate(t).xi_x, tw, atol=1e-11)


def test_se3_spline_differs_from_gtsam_for_general_rotations() -> None:
    """With non-commuting increments the kernels differ (documented above); with a window that
    starts at the sample's segment GTSAM becomes local, ``T_i Exp(sum_j lambda_j xi_{i+j})``, and
    differs from the product only at second order in the increments."""
    R, p = _controls(9, seed=61, rot_step=0.2)
    T_ctrl = L.make_T(R, p)
    g = _gtsam_spline(T_ctrl, 1.0, True)
    ours = SE3Spline(0.0, 1.0, T_ctrl, 4)
    t = np.array([2.3, 3.6, 4.5])
    ref_win = np.stack([g.sampleTrajectory(x, np.floor(x), np.floor(x) + 1e-9).matrix() for x in t])
    ref_all = np.stack([g.sampleTrajectory(x).matrix() for x in t])
    # emulate GTSAM's local (windowed) kernel with our basis
    i, u = ours.segment(t)
    lam = cumulative_basis(u, 4)[0]
    xi = ours._xi[i[:, None] + np.arange(3)]
    emulated = T_ctrl[i] @ L.se3_exp(np.einsum("nj,njc->nc", lam[:, 1:], xi))
    np.testing.assert_allclose(ref_win, emulated, atol=1e-12)
    d_win = np.max(np.abs(ours.pose(t) - ref_win))
    assert 1e-4 < d_win < 0.1
    assert np.max(np.abs(ours.pose(t) - ref_all)) > d_win


# --------------------------------------------------------------------------- fitting


def _truth_spline(K: int = 33, seed: int = 70) -> SplitPoseSpline:
    R, p = _controls(K, seed=seed, rot_step=0.15, pos_step=0.05)
    return SplitPoseSpline(0.0, DT, R, p, 4)


def _samples(s: SplitPoseSpline, rate: float = 100.0) -> Trajectory:
    lo, hi = s.valid_range()
    t = np.linspace(lo, hi, int(round((hi - lo) * rate)) + 1)
    return Trajectory(t, s.pose(t))


def _pose_errors(a: SplitPoseSpline, b: SplitPoseSpline, t: np.ndarray) -> tuple[float, float]:
    Ta, Tb = a.pose(t), b.pose(t)
    e_rot = np.linalg.norm(L.so3_log(np.swapaxes(Ta[:, :3, :3], -1, -2) @ Tb[:, :3, :3]), axis=1)
    e_pos = np.linalg.norm(Ta[:, :3, 3] - Tb[:, :3, 3], axis=1)
    return float(np.sqrt(np.mean(e_rot**2))), float(np.sqrt(np.mean(e_pos**2)))


def test_fit_recovers_spline_noise_free() -> None:
    truth = _truth_spline()
    traj = _samples(truth)
    fit = fit_pose_spline(traj, DT, order=4)
    assert fit.num_knots == truth.num_knots and fit.t0 == truth.t0
    np.testing.assert_allclose(fit.valid_range(), truth.valid_range(), atol=1e-12)
    np.testing.assert_allclose(fit.p_ctrl, truth.p_ctrl, atol=1e-7)
    np.testing.assert_allclose(fit.R_ctrl, truth.R_ctrl, atol=1e-7)
    e_rot, e_pos = _pose_errors(fit, truth, traj.t)
    assert e_rot < 1e-9 and e_pos < 1e-9


def _noisy(traj: Trajectory, sigma_p: float, sigma_r: float, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    T = traj.T.copy()
    T[:, :3, 3] += rng.normal(0, sigma_p, (len(traj), 3))
    T[:, :3, :3] = T[:, :3, :3] @ L.so3_exp(rng.normal(0, sigma_r, (len(traj), 3)))
    return Trajectory(traj.t, T)


def test_fit_with_noise_within_tolerance() -> None:
    truth = _truth_spline()
    traj = _samples(truth)
    noisy = _noisy(traj, 1e-3, np.deg2rad(0.1), seed=1)
    fit = fit_pose_spline(noisy, DT, order=4)
    e_rot, e_pos = _pose_errors(fit, truth, traj.t)
    # 10 samples per knot average the per-sample noise (3-D RMS sqrt(3) mm, sqrt(3) 0.1 deg) down
    assert e_pos < 0.5 * np.sqrt(3) * 1e-3 and e_rot < 0.5 * np.sqrt(3) * np.deg2rad(0.1)


def test_huber_fit_resists_outliers() -> None:
    truth = _truth_spline()
    traj = _noisy(_samples(truth), 1e-3, np.deg2rad(0.1), seed=2)
    rng = np.random.default_rng(3)
    bad = rng.choice(len(traj), size=len(traj) // 50, replace=False)  # 2% gross outliers
    T = traj.T.copy()
    T[bad, :3, 3] += rng.normal(0, 0.3, (len(bad), 3))
    T[bad, :3, :3] = T[bad, :3, :3] @ L.so3_exp(rng.normal(0, 0.5, (len(bad), 3)))
    corrupted = Trajectory(traj.t, T)
    plain = fit_pose_spline(corrupted, DT)
    robust = fit_pose_spline(corrupted, DT, huber=5e-3)
    e_plain = _pose_errors(plain, truth, traj.t)
    e_robust = _pose_errors(robust, truth, traj.t)
    assert e_robust[1] < 1e-3 and e_robust[0] < np.deg2rad(0.1)
    assert e_robust[1] < 0.2 * e_plain[1] and e_robust[0] < 0.2 * e_plain[0]


def test_fit_covers_time_range_and_smoothness() -> None:
    t = np.linspace(0.03, 2.0, 300)
    T = L.make_T(L.so3_exp(np.c_[np.sin(t), 0.5 * t, np.cos(2 * t)] * 0.3), np.c_[np.sin(3 * t), t, t**2])
    traj = Trajectory(t, T)
    fit = fit_pose_spline(traj, 0.25, order=5)
    lo, hi = fit.valid_range()
    assert lo == pytest.approx(t[0]) and hi >= t[-1]
    smooth = fit_pose_spline(traj, 0.25, order=5, smoothness=1e3)
    acc = np.abs(fit.evaluate(t).a_w).mean()
    acc_smooth = np.abs(smooth.evaluate(t).a_w).mean()
    assert acc_smooth < acc


def test_rotation_spline_jacobians_match_autograd():
    """springgraph.spline_jacobian: d R(t) (right tangent), d omega(t) w.r.t. the controls' right tangents and the
    position weights, against autograd through split_spline_eval with first-order perturbed controls."""
    g = torch.Generator().manual_seed(3)
    for k in (2, 4, 6):
        N, dt = 20, 0.1
        R = LT.so3_exp(torch.randn(N, k, 3, dtype=torch.float64, generator=g) * 0.7)
        p = torch.randn(N, k, 3, dtype=torch.float64, generator=g)
        u = torch.rand(N, dtype=torch.float64, generator=g)
        lam, dlam, _ = ST.cumulative_basis(u, k, dt)
        delta = torch.zeros(N, k, 6, dtype=torch.float64, requires_grad=True)
        Rt, pt, om, _, v, _ = ST.split_spline_eval(R + R @ LT.hat(delta[..., :3]), p + (R @ delta[..., 3:, None])[..., 0],
                                                u, dt, k)
        rho = LT.vee(Rt.detach().transpose(-1, -2) @ Rt)  # right tangent to first order (R^T dR is skew)
        R_t, om_t, J_rho, J_om = rotation_spline_jacobians(R, lam, dlam)
        np.testing.assert_array_equal(R_t.numpy(), Rt.detach().numpy())
        np.testing.assert_array_equal(om_t.numpy(), om.detach().numpy())
        b, db = position_weights(lam), position_weights(dlam)
        for out, J_rot, w in ((rho, J_rho, None), (om, J_om, None), (pt, None, b), (v, None, db)):
            rows = [torch.autograd.grad(out[:, i].sum(), delta, retain_graph=True)[0] for i in range(3)]
            ad = torch.stack(rows, 1)  # (N, 3, k, 6)
            if J_rot is not None:
                np.testing.assert_allclose(ad[..., :3].numpy(), J_rot.reshape(N, 3, k, 3).numpy(), atol=1e-12)
                np.testing.assert_allclose(ad[..., 3:].numpy(), 0.0, atol=1e-15)
            else:
                np.testing.assert_allclose(ad[..., 3:].numpy(), (w[:, :, None, None] * R).permute(0, 2, 1, 3).numpy(),
                                           atol=1e-12)
                np.testing.assert_allclose(ad[..., :3].numpy(), 0.0, atol=1e-15)
