"""Experiment design (springgraph.planning, ``springgraph plan``): sensitivities, the bound, the CLI.

- the vectorised right-hand side equals the simulator's scalar one;
- the VO pose sensitivities (tangent-linear RK4 through the rig physics) equal central
  differences of ``simulate_camera`` driven by the perturbed base and initial state;
- the bound equals the spread of a seeded Monte-Carlo: VO noise drawn on the simulated camera,
  every draw solved by Gauss-Newton on the same forward model (``simulate_camera``, Sim(3));
- priors only lower it; the CLI's JSON; bad input is a one-line error.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from springgraph.bench_sim import BenchRow
from springgraph.cli.cmd_bench import _table
from springgraph.cli.main import main
from springgraph.errors import ConfigError
from springgraph.lie import R_to_quat_xyzw, hat, quat_xyzw_to_R, so3_exp, so3_log
from springgraph.physics import as_physics
from springgraph.physics.rhs import base_stage_tuples, equilibrium_state, make_rhs
from springgraph.planning import RecordingPlan, plan_bound
from springgraph.planning.bound import bound_from_fisher, marginal_covariance, swing_rms
from springgraph.planning.plan import linearise_plan, plan_base_motion, plan_physics
from springgraph.physics.rhs import make_rhs_batch
from springgraph.planning.sensitivity import (N_INIT, N_STATIC, BaseGrid, PerturbedBase, bspline_weights,
                                              fisher_information, init_map, pose_sensitivities)
from springgraph.rig import load_rig
from springgraph.simulator import simulate_camera


@pytest.fixture(scope="module")
def rig():
    return load_rig()


@pytest.fixture(scope="module")
def small(rig):
    """A 2 s hand-held plan at 15 Hz (cheap), its linearisation and base motion."""
    plan = RecordingPlan(rig, base="handheld", seconds=2.0, fps=15.0, knot_spacing=0.3)
    return plan, linearise_plan(plan), plan_base_motion(plan)


def _camera(plan, lin, motion, grid, controls, dx0=None):
    """``simulate_camera`` from the linearisation's first state (plus ``dx0``, 12 minimal coordinates) on the
    base perturbed by ``controls``; camera poses at the plan's frames (N, 4, 4)."""
    x = lin.jac.states[0].copy()
    if dx0 is not None:
        q = R_to_quat_xyzw(quat_xyzw_to_R(x[None, :4])[0] @ so3_exp(dx0[:3]))
        x = np.concatenate([q, x[4:] + dx0[3:]])
    n_s = lin.steps_per_frame(plan.fps)
    t = lin.jac.t[0] + lin.jac.h * np.arange((plan.n_frames - 1) * n_s + 1)
    sim = simulate_camera(plan_physics(plan), PerturbedBase(motion, grid, controls), t, state0=x, substeps=1)
    return sim.T_w_c[::n_s]


def _pose_change(Tp, Tm, eps):
    """Central difference of camera poses as ``[dtheta_c (body); dp_w_c]`` per unit (N, 6)."""
    drot = so3_log(np.swapaxes(Tm[:, :3, :3], 1, 2) @ Tp[:, :3, :3]) / (2 * eps)
    return np.concatenate([drot, (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * eps)], 1)


def test_batched_rhs_equals_the_simulators(rig):
    phys = as_physics(rig, {"cubic_stiffness": 2.0, "air_drag": 0.05})
    base = plan_base_motion(RecordingPlan(rig, base="handheld", seconds=3.0)).evaluate(np.linspace(0.1, 2.9, 64))
    rng = np.random.default_rng(7)
    X = equilibrium_state(phys, base, 0)[None] + np.concatenate([np.zeros((64, 4)), rng.normal(0, 0.02, (64, 9))], 1)
    X[:, :4] += rng.normal(0, 0.05, (64, 4))
    X[:, :4] /= np.linalg.norm(X[:, :4], axis=1, keepdims=True)
    B = base_stage_tuples(phys, base)
    scalar = np.array([make_rhs(phys)(list(X[i]), B[i]) for i in range(64)])
    batched = make_rhs_batch(phys)(X.T.copy(), np.asarray(B).T).T
    assert np.allclose(batched, scalar, rtol=0, atol=1e-9 * np.abs(scalar).max())


@pytest.fixture(scope="module")
def offset(rig):
    """A 1.5 s hand-held plan on the rig with its optical centre 3 cm off the COM and cubic stiffness."""
    plan = RecordingPlan(rig.with_effects({"com_offset": [0.01, -0.02, 0.03], "cubic_stiffness": 3.0}),
                         base="handheld", seconds=1.5, fps=20.0, knot_spacing=0.3, base_order=4)
    return plan, linearise_plan(plan), plan_base_motion(plan)


@pytest.mark.parametrize("case", ["small", "offset"])
def test_sensitivities_match_finite_differences_of_simulate_camera(case, request):
    plan, lin, motion = request.getfixturevalue(case)
    assert np.any(lin.r_c != 0) == (case == "offset")
    H, grid = pose_sensitivities(lin.jac, lin.r_c, lin.steps_per_frame(plan.fps), plan.n_frames, 0.3,
                                 plan.base_order)
    assert H.shape == (plan.n_frames, 6, N_INIT + 6 * grid.count)
    zero = np.zeros((grid.count, 6))
    nominal = _camera(plan, lin, motion, grid, zero)
    n_s = lin.steps_per_frame(plan.fps)
    assert np.allclose(nominal, lin.camera.T_w_c[-len(lin.jac.states)::n_s], atol=1e-12)
    eps = 1e-5
    mid = grid.count // 2
    for k, c in [(1, 0), (mid, 2), (mid + 1, 3), (grid.count - 3, 5)]:  # base controls: rotation, translation
        C = zero.copy()
        C[k, c] = eps
        fd = _pose_change(_camera(plan, lin, motion, grid, C), _camera(plan, lin, motion, grid, -C), eps)
        an = H[:, :, N_INIT + 6 * k + c]
        assert np.abs(fd).max() > 1e-2  # the column matters
        assert np.abs(fd - an).max() < 1e-6 * np.abs(fd).max(), (k, c)
    for i in (1, 3, 7, 11):  # initial state: rotation, position, velocity, angular velocity
        d = np.zeros(12)
        d[i] = eps
        fd = _pose_change(_camera(plan, lin, motion, grid, zero, d), _camera(plan, lin, motion, grid, zero, -d), eps)
        assert np.abs(fd - H[:, :, i]).max() < 1e-6 * np.abs(fd).max(), i


def test_bspline_weights_cubic_formula_and_partition_of_unity():
    t = np.linspace(0.0, 0.9, 37)
    s, B, dB = bspline_weights(BaseGrid.covering(0.9, 0.2, 0.0, 4), t)
    u = t / 0.2 - s
    cubic = np.stack([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], -1) / 6
    assert np.allclose(B, cubic, atol=1e-14)
    h = 1e-7
    _, Bp, _ = bspline_weights(BaseGrid.covering(0.9, 0.2, 0.0, 4), t[1:-1] + h)
    _, Bm, _ = bspline_weights(BaseGrid.covering(0.9, 0.2, 0.0, 4), t[1:-1] - h)
    inner = (np.abs(u[1:-1] - 0.5) < 0.49)  # central differences inside a segment
    assert np.allclose(((Bp - Bm) / (2 * h))[inner], dB[1:-1][inner], atol=1e-6)
    _, B6, dB6 = bspline_weights(BaseGrid.covering(0.9, 0.2, 0.0, 6), t)
    assert np.allclose(B6.sum(1), 1.0, atol=1e-12) and np.allclose(dB6.sum(1), 0.0, atol=1e-9)
    assert np.all(B6 >= -1e-15)


def test_init_map_is_the_first_order_of_the_state_perturbation(small):
    _, lin, _ = small
    x = lin.jac.states[0]
    d = np.array([1e-6, -2e-6, 3e-6])
    q = R_to_quat_xyzw(quat_xyzw_to_R(x[None, :4])[0] @ so3_exp(d))
    if q @ x[:4] < 0:
        q = -q
    assert np.allclose(q - x[:4], init_map(x)[:4, :3] @ d, atol=1e-11)


def _vo_residuals(theta, plan, lin, motion, grid, meas_R, meas_p, sig_r, sig_p):
    """Whitened VO residuals ``pred - meas`` (N, 6) of the forward model at parameters ``theta``."""
    ls, phi, t_vo = theta[0], theta[1:4], theta[4:7]
    x0 = theta[N_STATIC: N_STATIC + N_INIT]
    ctrl = theta[N_STATIC + N_INIT:].reshape(grid.count, 6)
    T = _camera(plan, lin, motion, grid, ctrl, x0)
    R_vo = so3_exp(phi)
    r_rot = so3_log(np.swapaxes(meas_R, 1, 2) @ (R_vo[None] @ T[:, :3, :3]))
    r_pos = (T[:, :3, 3] @ R_vo.T + t_vo) - np.exp(ls) * meas_p
    return np.concatenate([r_rot / sig_r, r_pos / sig_p], 1).reshape(-1)


def test_bound_matches_monte_carlo_of_gauss_newton_on_the_forward_model(small):
    """40 seeded VO noise draws on the simulated camera; each solved by Gauss-Newton (Jacobian at the
    truth, residuals from simulate_camera) for all parameters; the spread of log-scale and gravity
    tilt against the bound (a 40-draw standard deviation is good to ~11 %)."""
    plan, lin, motion = small
    n_s = lin.steps_per_frame(plan.fps)
    sig_r, sig_p = math.radians(plan.vo_noise_deg), plan.vo_noise_mm * 1e-3
    fd = fisher_information(lin.jac, lin.r_c, n_s, plan.n_frames, 0.3, sig_r, sig_p,
                            order=plan.base_order)[plan.n_frames]
    bound = bound_from_fisher(plan, fd, 0.3, swing_rms(lin, plan.n_frames, n_s))
    C = marginal_covariance(fd.info)
    # the whitened Jacobian, assembled from the pose sensitivities (an independent path to fd.info)
    H, grid = pose_sensitivities(lin.jac, lin.r_c, n_s, plan.n_frames, 0.3, plan.base_order)
    truth = _camera(plan, lin, motion, grid, np.zeros((grid.count, 6)))
    R_w_c, p_w_c = truth[:, :3, :3], truth[:, :3, 3]
    N = plan.n_frames
    J = np.zeros((N, 6, N_STATIC + H.shape[2]))
    J[:, :3, 1:4] = np.swapaxes(R_w_c, 1, 2)
    J[:, 3:, 0] = -p_w_c
    J[:, 3:, 1:4] = -hat(p_w_c)
    J[:, 3:, 4:7] = np.eye(3)
    J[:, :, N_STATIC:] = H
    J[:, :3] /= sig_r
    J[:, 3:] /= sig_p
    J = J.reshape(6 * N, -1)
    assert np.allclose(J.T @ J, fd.info, rtol=1e-9, atol=1e-9 * np.abs(fd.info).max())
    rng = np.random.default_rng(16)
    est = []
    for _ in range(40):
        meas_R = R_w_c @ so3_exp(rng.normal(0, sig_r, (N, 3)))
        meas_p = p_w_c + rng.normal(0, sig_p, (N, 3))
        theta = np.zeros(J.shape[1])
        for _ in range(3):
            r = _vo_residuals(theta, plan, lin, motion, grid, meas_R, meas_p, sig_r, sig_p)
            theta = theta - np.linalg.lstsq(J, r, rcond=1e-12)[0]
        est.append(theta[:3])
    est = np.array(est)
    ratio_s = est[:, 0].std() / math.sqrt(C[0, 0])
    ratio_g = math.sqrt(np.mean((est[:, 1:3] ** 2).sum(1)) / np.trace(C[1:3, 1:3]))
    assert 0.7 < ratio_s < 1.35, ratio_s
    assert 0.7 < ratio_g < 1.35, ratio_g
    assert abs(bound.sigma_scale_rel - math.sqrt(C[0, 0])) < 1e-12


def test_priors_and_data_only_lower_the_bound(small, rig):
    plan, lin, _ = small
    free = plan_bound(plan, lin)
    prior = plan_bound(plan.replace(jerk_psd=(1.0, 1.0)), lin)
    assert prior.sigma_scale_rel < free.sigma_scale_rel
    assert prior.sigma_gravity_deg < free.sigma_gravity_deg
    quiet = plan_bound(plan.replace(vo_noise_mm=plan.vo_noise_mm / 2, vo_noise_deg=plan.vo_noise_deg / 2), lin)
    assert quiet.sigma_scale_rel == pytest.approx(free.sigma_scale_rel / 2, rel=1e-6)
    assert free.n_frames == plan.n_frames and free.n_knots == 7 + plan.base_order - 1  # 7 segments of 0.3 s


def test_cli_json_has_the_sigmas_and_the_what_if_rows(capsys):
    rc = main(["plan", "--base", "smooth", "--seconds", "1.5", "--fps", "10", "--vo-noise", "0.5", "0.05",
               "--knot-spacing", "0.3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sigma_scale_rel"] > 0 and out["sigma_gravity_deg"] > 0
    assert out["bound"]["plan"]["base"] == "smooth" and out["bound"]["n_frames"] == 15
    changes = {r["change"].split(" (")[0] for r in out["what_if"]}
    assert changes == {"2x longer", "2x frame rate", "2x excitation", "half the VO noise"}
    half = next(r for r in out["what_if"] if r["change"] == "half the VO noise")
    assert half["scale_gain"] == pytest.approx(2.0, rel=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--base", "no_such_file.tum"], "neither smooth, handheld nor an existing trajectory file"),
    (["--base", "smooth", "--seconds", "-1"], "seconds = -1 is outside the allowed range"),
    (["--base", "smooth", "--vo-noise", "0", "0.05"], "vo_noise_mm = 0 is outside the allowed range"),
    (["--base", "smooth", "--jerk-psd", "1", "-2"], "jerk_psd = -2 is outside the allowed range"),
])
def test_bad_input_is_a_one_line_error(args, message, capsys):
    base = {"--seconds": "2", "--fps": "15"}
    argv = ["plan"] + args
    for k, v in base.items():
        if k not in args:
            argv += [k, v]
    if "--vo-noise" not in args:
        argv += ["--vo-noise", "0.5", "0.05"]
    rc = main(argv + ["--no-table"])
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_plan_refuses_a_still_base_and_intensity_on_a_file(rig, tmp_path):
    with pytest.raises(ConfigError, match="rest"):
        RecordingPlan(rig, base="smooth", pattern="rest")
    f = tmp_path / "base.tum"
    f.write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n")
    with pytest.raises(ConfigError, match="intensity"):
        RecordingPlan(rig, base=str(f), intensity=2.0)


def test_bench_table_prints_the_bound_beside_the_row():
    rows = [BenchRow(3.0, 0.0, seed, err_s, 1.0, 0.003, 0.02, 2.0, True, True, 1.0, True, 0, True, crb_s, crb_g)
            for seed, err_s, crb_s, crb_g in ((1, 0.01, 0.005, 0.5), (2, 0.03, 0.01, 0.25), (3, 0.02, 0.01, 0.5))]
    assert rows[0].crb_ratios == pytest.approx((2.0, 2.0))
    table = _table(rows, 3, 10.0, "test")
    assert "median sigma_CRB s / G [%, deg] | median err / sigma_CRB s / G |" in table
    assert "| 1 / 0.5 | 2 / 2 |" in table  # medians: 1 % / 0.5 deg; errors 2 / 2 bound sigmas
    no_bound = BenchRow(0.0, 0.0, 1, 0.01, 1.0, 0.003, 0.02, 2.0, True, True, 1.0, True, 0, True)
    assert _table([no_bound], 1, 10.0, "test").rstrip().splitlines()[5].endswith("| - | - |")


def test_bench_case_bound_is_the_plan_bound_of_the_case(rig):
    """``case_bound``: the bench's own base motion, VO rate, inlier noise and the solve's knot spacing."""
    from types import SimpleNamespace

    from springgraph.bench_sim import case_bound
    from springgraph.motion import make_base_motion

    motion = make_base_motion("C", 2.0, 1, handheld=1.0)
    truth = {"sigma_rot": math.radians(0.05), "sigma_trans": 0.5e-3}
    res = SimpleNamespace(knot_spacing=0.3, info={})
    got = case_bound(rig, None, motion, 2.0, 15.0, truth, res)
    want = plan_bound(RecordingPlan(rig, base="handheld", seconds=2.0, fps=15.0, knot_spacing=0.3))
    assert got.sigma_scale_rel == pytest.approx(want.sigma_scale_rel, rel=1e-9)
    assert got.sigma_gravity_deg == pytest.approx(want.sigma_gravity_deg, rel=1e-9)
    assert case_bound(rig, None, motion, 2.0, 15.0, {"sigma_rot": 0.0, "sigma_trans": 0.0}, res) is None


def test_demo_advice_ranks_what_would_help():
    """The demo's "what would help" lines: the clip's own plan through what_if, each change's sigma as a
    multiple of today's (a longer clip lowers both); a plan that cannot be evaluated says why."""
    from springgraph.demo_advice import weakly_observable, what_would_help
    from springgraph.rig import load_rig

    rig = load_rig(None)
    lines = what_would_help(rig, "smooth", "C", 1, 6.0, 30.0, (1e-3, 1e-3), 1.0, 0.3)
    assert lines[0].startswith("what would help (Cramer-Rao bound of this clip: scale")
    longer = [ln for ln in lines if "2x longer (12 s)" in ln]
    assert len(longer) == 1
    f_s, f_g = (float(x.split("x")[-1]) for x in longer[0].split(":")[1].split(","))
    assert 0 < f_s < 1 and 0 < f_g < 1
    assert what_would_help(rig, "smooth", "rest", 1, 6.0, 30.0, (1e-3, 1e-3), 1.0, 0.3)[0].startswith(
        "what would help: not evaluated (pattern 'rest'")
    assert weakly_observable(["gravity weakly observable: sigma 4.3 deg > 2 deg"]) and not weakly_observable(["x"])
