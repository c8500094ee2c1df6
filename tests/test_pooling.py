"""Pooling VO segments of one map into one scale and gravity (estimator/pooling.py; issue 13, VO gaps)."""

from __future__ import annotations

import numpy as np
import pytest

from springgraph.estimator.config import SolveResult
from springgraph.estimator.pooling import (pool_estimates, pool_results, pooled_shares, segment_estimate, sphere_exp,
                                           sphere_log, tangent_basis)
from springgraph.plots import broken_at_gaps
from springgraph.lie import so3_exp
from springgraph.trajectory import Trajectory

DOWN = np.array([0.0, 0.0, -1.0])


def _result(scale: float, tilt_deg: tuple[float, float], rel_sigma: float, grav_sigma_deg: float, t0: float,
            reliable: bool = True, systematic: float = 0.0, frames: int = 20) -> SolveResult:
    """A segment's result: ``R_w_vo`` tilted by ``tilt_deg`` about x and y, isotropic marginals of the given sigmas
    (``systematic`` [fraction] added in quadrature to both reported sigmas only, as the knot term does)."""
    R = so3_exp(np.radians([tilt_deg[0], tilt_deg[1], 0.0]))
    g = R.T @ DOWN
    E = tangent_basis(g)
    s_g = np.radians(grav_sigma_deg)
    t = t0 + np.arange(frames) / 30.0
    T = np.repeat(np.eye(4)[None], frames, axis=0)
    return SolveResult(
        base=Trajectory(t, T, "base"), camera=Trajectory(t, T, "camera"), scale=scale,
        scale_sigma=scale * np.hypot(rel_sigma, systematic), R_w_vo=R, gravity_vo=g,
        gravity_sigma_deg=float(np.degrees(np.hypot(s_g, systematic))), cost=1.0, iterations=3, converged=True,
        warnings=[] if reliable else ["unreliable: a solution with gravity 170 deg away fits better"],
        knot_spacing=0.2, camera_knot_spacing=1 / 30, formulation="two_stage", reliable=reliable,
        timings=dict(total=1.0), residual_t=t, physics_residuals=np.zeros((frames, 6)), vo_residuals=np.zeros((frames, 6)),
        info=dict(log_scale_sigma=rel_sigma, gravity_cov_vo=s_g ** 2 * E @ E.T, scale_gravity_cov_vo=np.zeros(3)))


def test_sphere_log_and_exp_are_inverse():
    g = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    v = sphere_log(DOWN, g)
    assert abs(v @ DOWN) < 1e-12 and np.linalg.norm(v) == pytest.approx(np.arccos(g @ DOWN))
    assert sphere_exp(DOWN, v) == pytest.approx(g, abs=1e-12)
    E = tangent_basis(g)
    assert E.T @ E == pytest.approx(np.eye(2), abs=1e-12) and np.abs(E.T @ g).max() < 1e-12


def test_pool_estimates_is_the_information_weighted_mean():
    xs = [np.array([0.0, 0.01, 0.0]), np.array([0.1, -0.01, 0.02])]
    Cs = [np.diag([1e-2, 1e-4, 1e-4]), np.diag([4e-2, 4e-4, 1e-4])]
    no_sys = [np.zeros(3), np.zeros(3)]
    p = pool_estimates(xs, Cs, no_sys)
    w = [1 / 1e-2, 1 / 4e-2]
    assert p["x"][0] == pytest.approx((w[0] * 0.0 + w[1] * 0.1) / sum(w))
    assert p["scale"]["dof"] == 1 and p["gravity"]["dof"] == 2
    chi2_s = sum((xs[i][0] - p["x"][0]) ** 2 / Cs[i][0, 0] for i in range(2))
    chi2_g = sum(((xs[i][1:] - p["x"][1:]) ** 2 / np.diag(Cs[i])[1:]).sum() for i in range(2))
    assert p["scale"]["chi2"] == pytest.approx(chi2_s) and p["gravity"]["chi2"] == pytest.approx(chi2_g)
    base_var = 1 / sum(w)
    assert p["cov"][0, 0] == pytest.approx(base_var * max(1.0, p["scale"]["birge_ratio"] ** 2))
    # a systematic part common to both segments does not average out: the pooled sigma keeps it
    sys = [np.array([0.05, 0.0, 0.0])] * 2
    q = pool_estimates(xs, [C * 1e-6 for C in Cs], sys)
    assert np.sqrt(q["cov"][0, 0]) >= 0.05 * (1 - 1e-9)


def test_pool_estimates_with_correlations_is_the_stacked_least_squares():
    """Correlated scale and gravity (the marginals' cross term): the pooled x is the generalised least-squares
    solution of the stacked segments, checked against numpy's lstsq on the whitened stack."""
    rng = np.random.default_rng(4)
    xs, Cs = [], []
    for _ in range(3):
        L = rng.normal(size=(3, 3)) * 0.05
        Cs.append(L @ L.T + 1e-4 * np.eye(3))
        xs.append(rng.normal(size=3) * 0.05)
    p = pool_estimates(xs, Cs, [np.zeros(3)] * 3)
    Ls = [np.linalg.cholesky(np.linalg.inv(C)).T for C in Cs]  # whitening: L^T L = C^-1
    A = np.vstack(Ls)
    b = np.concatenate([L @ x for L, x in zip(Ls, xs)])
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    assert p["x"] == pytest.approx(x_ls, abs=1e-10)
    unscaled = np.linalg.inv(A.T @ A)
    f = np.r_[max(1, p["scale"]["birge_ratio"]), [max(1, p["gravity"]["birge_ratio"])] * 2]
    assert p["cov"] == pytest.approx(f[:, None] * unscaled * f[None, :], rel=1e-8, abs=1e-14)


def test_consistent_segments_pool_to_a_tighter_answer():
    a = _result(0.150, (1.0, 0.0), 0.02, 1.0, 0.0)
    b = _result(0.153, (1.3, 0.2), 0.02, 1.0, 10.0)
    pooled, used = pool_results([a, b], ["1", "2"], 1e-3, 0.05, 2.0)
    assert used == [True, True] and pooled.reliable
    assert 0.150 < pooled.scale < 0.153
    assert pooled.scale_sigma / pooled.scale == pytest.approx(0.02 / np.sqrt(2), rel=0.02)
    assert pooled.gravity_sigma_deg == pytest.approx(1.0 / np.sqrt(2), rel=0.02)
    # the pooled R_w_vo carries the pooled gravity
    assert pooled.R_w_vo.T @ DOWN == pytest.approx(pooled.gravity_vo, abs=1e-9)
    g_mid = sphere_exp(a.gravity_vo, 0.5 * sphere_log(a.gravity_vo, b.gravity_vo))
    assert np.degrees(np.arccos(np.clip(pooled.gravity_vo @ g_mid, -1, 1))) < 0.01
    assert len(pooled.camera) == 40 and pooled.cost == pytest.approx(2.0) and pooled.iterations == 6
    # the longest segment gives the other fields; it need not be the first (was: a ValueError comparing results)
    longer = _result(0.153, (1.3, 0.2), 0.02, 1.0, 10.0, frames=30)
    pooled, _ = pool_results([a, longer], ["1", "2"], 1e-3, 0.05, 2.0)
    assert pooled.info["pooling"]["reference"] == "2" and len(pooled.camera) == 50


def test_disagreeing_segments_are_unreliable_with_widened_sigmas():
    a = _result(0.10, (0.0, 0.0), 0.01, 0.5, 0.0)
    b = _result(0.20, (0.0, 0.0), 0.01, 0.5, 10.0)
    pooled, used = pool_results([a, b], ["1", "2"], 1e-3, 0.05, 2.0)
    assert not pooled.reliable
    assert pooled.warnings[0].startswith("unreliable: the segments disagree on scale beyond their sigmas")
    assert len([w for w in pooled.warnings if w.startswith("unreliable:")]) == 1  # gravity agrees
    info = pooled.info["pooling"]
    assert info["scale"]["birge_ratio"] > 10 and info["gravity"]["birge_ratio"] < 1e-6
    # widened by the Birge ratio, the pooled sigma covers both segments within about 1 sigma
    rel = pooled.scale_sigma / pooled.scale
    assert abs(np.log(0.2 / pooled.scale)) < 1.5 * rel and abs(np.log(0.1 / pooled.scale)) < 1.5 * rel


def test_an_unreliable_segment_is_not_pooled_while_a_reliable_one_exists():
    good = _result(0.15, (0.5, 0.0), 0.02, 1.0, 0.0)
    flipped = _result(0.05, (170.0, 0.0), 0.02, 1.0, 10.0, reliable=False)
    pooled, used = pool_results([good, flipped], ["1 (t 0-1 s)", "2 (t 10-11 s)"], 1e-3, 0.05, 2.0)
    assert used == [True, False] and pooled.reliable
    assert pooled.scale == pytest.approx(0.15) and pooled.gravity_vo == pytest.approx(good.gravity_vo)
    assert any(w.startswith("segment 2 (t 10-11 s) (not pooled): unreliable:") for w in pooled.warnings)
    flipped_too = _result(0.06, (172.0, 0.0), 0.02, 1.0, 20.0, reliable=False)
    both_bad, used = pool_results([flipped, flipped_too], ["1", "2"], 1e-3, 0.05, 2.0)
    assert used == [True, True] and not both_bad.reliable
    assert both_bad.warnings[0].startswith("unreliable: every segment is unreliable")


def test_segment_estimate_splits_the_reported_sigma_into_marginal_and_systematic():
    r = _result(0.2, (2.0, -1.0), 0.01, 0.5, 0.0, systematic=0.03)
    x, C, D = segment_estimate(r, r.gravity_vo)
    assert x == pytest.approx([np.log(0.2), 0.0, 0.0], abs=1e-12)
    assert np.sqrt(C[0, 0]) == pytest.approx(0.01) and np.sqrt(np.linalg.eigvalsh(C[1:, 1:])) == pytest.approx(
        [np.radians(0.5)] * 2)
    assert D == pytest.approx([0.03, 0.03, 0.03], rel=1e-6)


def _with_shares(r: SolveResult, info_s: float, info_g: float, shares: list[float]) -> SolveResult:
    """``r`` with information shares: windows of 1 s from its first stamp, the given scale and gravity shares."""
    t0 = float(r.camera.t[0])
    r.info["information_shares"] = dict(
        window_s=1.0, t_start=[t0 + k for k in range(len(shares))], t_end=[t0 + k + 1 for k in range(len(shares))],
        scale_share=list(shares), gravity_share=list(shares), prior_scale_share=1 - sum(shares),
        prior_gravity_share=1 - sum(shares), marginal_information=np.diag([info_s, info_g, info_g]).tolist())
    return r


def test_pooled_information_shares_weigh_each_segment_by_its_information():
    a = _with_shares(_result(0.150, (1.0, 0.0), 0.02, 1.0, 0.0), 300.0, 10.0, [0.7, 0.3])
    b = _with_shares(_result(0.151, (1.1, 0.0), 0.02, 1.0, 10.0), 100.0, 30.0, [1.0])
    s = pooled_shares([a, b])
    assert s["t_start"] == [0.0, 1.0, 10.0]
    assert s["scale_share"] == pytest.approx([0.75 * 0.7, 0.75 * 0.3, 0.25])  # scale information 300 : 100
    assert s["gravity_share"] == pytest.approx([0.25 * 0.7, 0.25 * 0.3, 0.75])  # tilt information 20 : 60
    assert sum(s["scale_share"]) + s["prior_scale_share"] == pytest.approx(1.0)
    pooled, _ = pool_results([a, b], ["1", "2"], 1e-3, 0.05, 2.0)
    assert pooled.info["information_shares"]["t_start"] == [0.0, 1.0, 10.0]
    del b.info["information_shares"]
    assert pooled_shares([a, b]) is None


def test_trajectory_plot_lines_break_at_gaps():
    t = np.r_[np.arange(10) / 30.0, 20.0 + np.arange(10) / 30.0]
    T = np.repeat(np.eye(4)[None], 20, axis=0)
    T[:, 0, 3] = np.arange(20)
    p = broken_at_gaps(Trajectory(t, T))
    assert p.shape == (21, 3) and np.isnan(p[10]).all() and p[11, 0] == 10.0
    assert broken_at_gaps(Trajectory(t[:10], T[:10])).shape == (10, 3)
