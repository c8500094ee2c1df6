"""Collocation on a broadband (hand-held) base: at the truth it is not biased, and its sigmas exist.

The two-stage formulation started at the truth of a hand-held base drifts away (docs/BENCH.md,
"Collocation": 45 % scale error at 10 s): it differentiates 30 Hz VO twice and holds the base to a
band limit. The collocation options (docs/estimator.md, "Formulations") remove both; this checks,
on a short seeded case, that a solve started at the truth stays there with finite sigmas that
cover its error (the camera-control smoothness prior and the sigma floors keep the information
matrix regular).
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.factors import C
from springgraph.metrics import gravity_error_deg
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory

COLLOCATION = dict(formulation="joint", camera_knot_spacing=1 / 90, physics_sample_rate=90.0, base_knot_spacing=0.05,
                   jerk_psd_trans="auto", jerk_psd_rot="auto", reweight_rounds=5, physics_sigma_floor=(0.01, 0.1),
                   knot_systematic=False, consistency_check=False)


@pytest.mark.slow
def test_collocation_at_the_truth_of_a_handheld_base_stays_there():
    torch.set_num_threads(1)
    rig = load_rig()
    sim = simulate(rig, "C", seconds=4.0, seed=1, rate_hz=360.0, handheld=1.0)
    idx = np.arange(0, len(sim.camera), 12)  # 30 Hz VO
    vo, truth = make_vo(sim.camera.subset(idx), (0.05, 0.005), 0.0, 0.0, np.random.default_rng(1001))
    s, R_w_vo = truth["scale"], truth["R_vo_w"].T
    cfg = SolveConfig(vo_sigma_rot=2e-5, vo_sigma_trans=2e-6 / s, **COLLOCATION)
    prob = SpringProblem(vo, ExactSpringModel(rig, damping=True), cfg)
    # the truth in the estimator's world: origin at the VO origin
    shift = np.mean(s * vo.positions @ R_w_vo.T - sim.camera.subset(idx).positions, axis=0)
    kn, tb = prob.knots, sim.base.t
    sel = (tb >= kn.t0 - 1e-9) & (tb <= prob.t_samples[-1] + 1e-9)
    T_b = sim.arrays["T_w_b"][sel].copy()
    T_b[:, :3, 3] += shift
    base = fit_pose_spline(Trajectory(tb[sel], T_b), kn.dt, kn.order, max_nfev=50)
    values = prob.values_from(s, R_w_vo, base.T_ctrl)
    cs, tc = prob.camera_spline, sim.camera.t
    T_c = sim.arrays["T_w_c"].copy()
    T_c[:, :3, 3] += shift
    T_c[:, :3, :3] = R_w_vo.T @ T_c[:, :3, :3]
    T_c[:, :3, 3] = T_c[:, :3, 3] @ R_w_vo / s
    keep = tc >= cs.t0 - 1e-9
    cam = fit_pose_spline(Trajectory(tc[keep], T_c[keep]), cs.dt, cs.order, max_nfev=50)
    for j in range(min(cam.num_knots, cs.num_knots)):
        values.update(C(j), gtsam.Pose3(cam.T_ctrl[j]))
    res = prob.solve(values, yaw_reference=R_w_vo)
    err_s = abs(res.scale - s) / s
    err_g = gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
    print(f"collocation at the truth: err_s {err_s:.4f} (sigma {res.scale_sigma / res.scale:.4f}), "
          f"err_G {err_g:.2f} deg (sigma {res.gravity_sigma_deg:.2f}), psd {res.info['jerk_psds']}")
    assert err_s < 0.03 and err_g < 3.0  # the two-stage formulation drifts by tens of % from here
    assert np.isfinite(res.scale_sigma) and np.isfinite(res.gravity_sigma_deg)  # regular information matrix
    assert err_s <= 3 * res.scale_sigma / res.scale and err_g <= 3 * res.gravity_sigma_deg


def test_profile_likelihood_is_least_at_the_re_estimated_variance_components():
    """E19 and the variance-component rules (physics sigmas, solver; jerk PSD, E7b) are one likelihood:
    with everything else fixed, the profile NLL over a physics sigma or a jerk PSD is least where
    those rules put it (3 dims per sample per physics channel, 3 per quadruple per jerk channel)."""
    from scipy.optimize import minimize_scalar

    from springgraph.estimator.collocation import profile_nll
    from springgraph.factors.physics import compose_controls_np

    rig = load_rig()
    sim = simulate(rig, "C", seconds=4.0, seed=3, rate_hz=360.0, handheld=1.0)
    vo, truth = make_vo(sim.camera.subset(np.arange(0, len(sim.camera), 12)), (0.05, 0.005), 3.0, 0.0,
                        np.random.default_rng(7))
    cfg = SolveConfig(physics_huber_k=None, base_knot_spacing=0.1, jerk_psd_trans="auto", jerk_psd_rot="auto",
                      consistency_check=False, knot_systematic=False)
    prob = SpringProblem(vo, ExactSpringModel(rig, damping=True), cfg)
    s, R_w_vo = truth["scale"], truth["R_vo_w"].T
    base_T = compose_controls_np(np.tile(np.eye(4), (prob.knots.count, 1, 1)), prob.anchors, s, R_w_vo)
    values = prob.values_from(s, R_w_vo, base_T)
    q_hat = prob.estimate_jerk_psds(values)  # E7b (floored; this base is far above the floor)
    prob.set_jerk_psds(q_hat)
    r = prob.physics_residuals(values)
    rms_lin, sa = float(np.sqrt(np.mean(r[:, :3] ** 2))), float(np.sqrt(np.mean(r[:, 3:] ** 2)))

    def nll_lin(log_sl: float) -> float:
        prob.set_physics_sigmas((float(np.exp(log_sl)), sa))
        return profile_nll(prob, prob.graph.error(values))

    best = minimize_scalar(nll_lin, bracket=(np.log(rms_lin) - 1, np.log(rms_lin) + 1), tol=1e-10).x
    assert abs(np.exp(best) / rms_lin - 1) < 1e-3
    prob.set_physics_sigmas((rms_lin, sa))

    def nll_q(log_q: float) -> float:
        prob.set_jerk_psds((float(np.exp(log_q)), q_hat[1]))
        return profile_nll(prob, prob.graph.error(values))

    best_q = minimize_scalar(nll_q, bracket=(np.log(q_hat[0]) - 1, np.log(q_hat[0]) + 1), tol=1e-10).x
    assert q_hat[0] > 10 * cfg.jerk_psd_floor[0]
    assert abs(np.exp(best_q) / q_hat[0] - 1) < 1e-3


def test_refine_options_are_checked():
    from springgraph.errors import ConfigError

    with pytest.raises(ConfigError, match="refine must be one of"):
        SolveConfig(refine="dense")
    with pytest.raises(ConfigError, match="refines a two_stage solve"):
        SolveConfig(refine="collocation", formulation="joint")
    with pytest.raises(ConfigError, match="refine_psd_ratio"):
        SolveConfig(refine="collocation", refine_psd_ratio=0.5)
    assert SolveConfig.from_dict(SolveConfig(refine="collocation").to_dict()).refine == "collocation"


@pytest.mark.benchmark
def test_refine_resolves_the_gravity_flip_of_a_handheld_base():
    """Noise-free VO of a hand-held base: the two-stage solve flips gravity (flagged), the collocation
    refinement of both modes finds the right one, within 3 % / 3 deg and inside its 3 sigma, and keeps the
    other mode in its sigmas (reliable: false) when a start ended there (25-40 s idle, the slowest test: a
    benchmark since 2026-12-25, ``pytest -m benchmark``, to keep the default run under 10 min;
    docs/BENCH.md, "Collocation refinement", has the bench over seeds and bases)."""
    torch.set_num_threads(1)
    rig = load_rig()
    sim = simulate(rig, "C", seconds=4.0, seed=1, rate_hz=360.0, handheld=1.0)
    vo, truth = make_vo(sim.camera.subset(np.arange(0, len(sim.camera), 12)), (0.05, 0.005), 0.0, 0.0,
                        np.random.default_rng(1001))
    res = SpringProblem(vo, ExactSpringModel(rig, damping=True), SolveConfig(refine="collocation")).solve()
    ref = res.info["refine"]
    two_stage_err = gravity_error_deg(truth["gravity_vo"], np.asarray(ref["two_stage"]["gravity_vo"]))
    err_s = abs(res.scale - truth["scale"]) / truth["scale"]
    err_g = gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
    print(f"two-stage err_G {two_stage_err:.1f} deg (reliable {ref['two_stage']['reliable']}); refined err_s "
          f"{err_s:.4f} (sigma {res.scale_sigma / res.scale:.4f}), err_G {err_g:.2f} (sigma {res.gravity_sigma_deg:.2f})")
    assert ref["applied"] and not ref["two_stage"]["reliable"]
    assert two_stage_err > 90  # the flip this refinement exists for
    assert err_s < 0.03 and err_g < 3.0  # the refined answer is the right mode
    assert err_s <= 3 * res.scale_sigma / res.scale and err_g <= 3 * res.gravity_sigma_deg
    other_mode = [o for o in ref["starts"] if o.get("angle_deg", 0.0) >= 30.0]
    if other_mode:  # a start ended in the other mode: it stays in the sigmas, the result is not reliable
        assert not res.reliable and res.gravity_sigma_deg >= other_mode[0]["angle_deg"]
    else:
        assert res.reliable


def test_solve_refine_flag_reaches_the_config_and_is_refused_online(tmp_path):
    import argparse

    from springgraph.cli.cmd_solve import solve_config
    from springgraph.cli.main import main
    from springgraph.rig import DEFAULT_RIG_PATH

    cfg = solve_config(argparse.Namespace(config=None, max_vo_gap=None, refine="collocation"))
    assert cfg.refine == "collocation"
    assert solve_config(argparse.Namespace(config=None, max_vo_gap=None, refine=None)).refine == "none"
    vo = tmp_path / "vo.tum"
    vo.write_text("".join(f"{0.033 * i:.3f} {0.01 * i} 0 0 0 0 0 1\n" for i in range(40)))
    out = tmp_path / "out"
    assert main(["solve", "--trajectory", str(vo), "--exact-rig", str(DEFAULT_RIG_PATH), "--out", str(out),
                 "--online", "--refine", "collocation"]) == 2
    assert not out.exists()
