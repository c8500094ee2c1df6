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
