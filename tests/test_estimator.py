"""Estimator: config, VO Huber fit under outliers, observability warning, truth consistency, CLI smoke."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from springgraph.bench_sim import make_vo
from springgraph.cli.main import main
from springgraph.errors import ConfigError
from springgraph.estimator import Formulation, SolveConfig, SpringProblem, fit_camera_spline
from springgraph.formats import write_tum
from springgraph.lie import make_T, so3_exp
from springgraph.models.exact import ExactSpringModel
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory
from search_settings import QUICK_SEARCH

ROOT = Path(__file__).resolve().parents[1]
FAST = dict(QUICK_SEARCH, max_iterations=15)


@pytest.fixture(scope="module")
def rig():
    torch.set_num_threads(1)
    return load_rig(ROOT / "configs" / "rig.yaml")


def _vo(rig, seconds, pattern="C", noise=3.0, outliers=0.0, seed=2, handheld=1.0):
    sim = simulate(rig, pattern, seconds=seconds, seed=seed, handheld=handheld)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, (0.05, 0.005), noise, outliers, np.random.default_rng(seed))
    return sim, cam, vo, truth


def test_config_file_loads():
    cfg = SolveConfig.from_yaml(ROOT / "configs" / "solve.yaml")
    assert cfg.formulation is Formulation.TWO_STAGE and cfg.huber_k == pytest.approx(1.345)
    with pytest.raises(ConfigError):
        SolveConfig.from_dict({"no_such_option": 1})


def test_huber_vo_fit_resists_outliers(rig):
    """5 % random-pose outliers: the Huber camera spline stays close to the truth; plain least squares does not."""
    sim, cam, vo, truth = _vo(rig, 4.0, noise=3.0, outliers=5.0)
    inl = np.ones(len(vo), bool)
    inl[truth["outliers"]] = False

    def err(spline):
        T = spline.pose(vo.t[inl])
        return float(np.sqrt(np.mean(np.sum((T[:, :3, 3] - vo.positions[inl]) ** 2, 1)))) * truth["scale"]

    e_huber = err(fit_camera_spline(vo, 0.05, huber_k=1.345)[0])
    e_plain = err(fit_camera_spline(vo, 0.05, huber_k=None)[0])
    assert e_huber < 1e-3  # m: sub-millimetre with 5 % gross outliers
    assert e_plain > 3 * e_huber  # measurably worse without Huber


def test_base_at_rest_warns(rig):
    """Base at rest: no spring excitation, the scale must be reported unobservable, not confident."""
    sim, cam, vo, truth = _vo(rig, 4.0, pattern="rest", noise=3.0)
    res = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(**FAST)).solve()
    assert any("scale weakly observable" in w for w in res.warnings)


@pytest.mark.parametrize("handheld", [0.0, 1.0])
def test_truth_start_is_consistent(rig, handheld):
    """Started at the truth (noise-free VO), the optimum stays within 3 reported sigmas of it."""
    sim, cam, vo, truth = _vo(rig, 4.0, noise=0.0, handheld=handheld)
    prob = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(**FAST))
    sp = fit_pose_spline(sim.base.subset(np.searchsorted(sim.base.t, prob.t_samples)), prob.base_dt, prob.config.order)
    R_w_vo = truth["R_vo_w"].T
    res = prob.solve(prob.values_from(truth["scale"], R_w_vo, _shift(sp.T_ctrl, vo, cam, truth)))
    err_s = abs(res.scale / truth["scale"] - 1)
    g_err = np.degrees(np.arccos(np.clip(res.gravity_vo @ truth["gravity_vo"], -1, 1)))
    assert err_s <= 3 * res.scale_sigma / res.scale
    assert g_err <= 3 * res.gravity_sigma_deg


def _shift(T_ctrl, vo, cam, truth):
    """True base controls expressed in the estimator's world (origin at the VO origin, yaw of R_w_vo)."""
    R_w_vo = truth["R_vo_w"].T
    # camera in the estimator world: s R_w_vo p_vo; in the true world: p_w. Offset between the two frames:
    off = truth["scale"] * (vo.positions[0] @ R_w_vo.T) - cam.positions[0]
    out = T_ctrl.copy()
    out[:, :3, 3] += off
    return out


def test_cli_solve_smoke(rig, tmp_path):
    sim, cam, vo, truth = _vo(rig, 4.0, noise=3.0)
    write_tum(tmp_path / "vo.tum", vo)
    (tmp_path / "solve.yaml").write_text(yaml.safe_dump(FAST))
    gt = tmp_path / "gt"
    gt.mkdir()
    write_tum(gt / "base.tum", sim.base)
    write_tum(gt / "camera.tum", sim.camera)
    rc = main(["solve", "--trajectory", str(tmp_path / "vo.tum"), "--exact-rig", str(ROOT / "configs" / "rig.yaml"),
               "--out", str(tmp_path / "out"), "--config", str(tmp_path / "solve.yaml"), "--gt", str(gt)])
    assert rc == 0
    out = tmp_path / "out"
    for f in ("base.tum", "camera.tum", "result.json", "metrics.json", "trajectories.png", "residuals.png"):
        assert (out / f).exists(), f
    r = json.loads((out / "result.json").read_text())
    for k in ("scale", "scale_sigma", "R_w_vo", "gravity_vo", "gravity_sigma_deg", "cost", "iterations", "converged",
              "warnings", "knot_spacing"):
        assert k in r
    assert abs(np.linalg.norm(r["gravity_vo"]) - 1) < 1e-9
    m = json.loads((out / "metrics.json").read_text())
    assert {"err_s", "err_G_deg", "ape_base_m"} <= set(m)


def test_smooth_motion_recovers_scale_and_gravity_without_the_answer(rig):
    """Regime where the estimator works today (measured): smooth base motion, noise-free 30 Hz VO,
    undamped rig (exact spring model), own initialisation: scale within 1.5 %, gravity within 1.5 deg,
    and the truth inside the reported 3 sigma."""
    sim = simulate(rig, "C", seconds=10.0, seed=2, handheld=0.0, effects={"damping": 0.0})
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, (0.05, 0.005), 0.0, 0.0, np.random.default_rng(1002))
    res = SpringProblem(vo, ExactSpringModel(rig), SolveConfig()).solve()
    err_s = abs(res.scale / truth["scale"] - 1)
    g_err = np.degrees(np.arccos(np.clip(res.gravity_vo @ truth["gravity_vo"], -1, 1)))
    assert 0.18 <= res.knot_spacing <= 0.22  # chosen from the spring's lowest mode (0.30 / 1.51 Hz)
    assert err_s < 0.015, (err_s, res.scale_sigma / res.scale)
    assert g_err < 1.5, (g_err, res.gravity_sigma_deg)
    assert err_s <= 3 * res.scale_sigma / res.scale and g_err <= 3 * res.gravity_sigma_deg
    # no false alarm of the consistency checks on a right answer: the flipped-gravity mode is far worse
    assert res.reliable, res.warnings
    assert res.info["consistency"]["gravity_mode"]["lr"] > res.info["consistency"]["gravity_mode"]["threshold"]
    print(f"err_s {err_s:.4f} (sigma {res.scale_sigma / res.scale:.4f}), err_G {g_err:.3f} deg (sigma {res.gravity_sigma_deg:.3f})")


def test_camera_smoothing_keeps_scale_under_vo_noise(rig):
    """3 % VO noise (unit: % of the RMS spring swing, bench_sim), smooth base, undamped rig, own init.

    Without camera smoothing the interpolating camera spline's accelerations are noise-dominated and the
    scale collapses (err_s -93..-99 %, measured). With GCV-chosen smoothing (camera_smoothing: auto) the
    measured result on this case is err_s -9.5 %, err_G 3.7 deg: the scale no longer collapses, but it is
    NOT yet accurate, and the reported sigmas (1.5 %, 2.5 deg) do not cover it, so coverage is not asserted.
    """
    sim = simulate(rig, "C", seconds=10.0, seed=3, handheld=0.0, effects={"damping": 0.0})
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    swing = swing_rms(sim.arrays["e"])
    vo, truth = make_vo(cam, swing, 3.0, 0.0, np.random.default_rng(1003))
    prob = SpringProblem(vo, ExactSpringModel(rig), SolveConfig())
    assert prob.camera_smoothing > 0  # GCV saw the noise
    res = prob.solve()
    err_s = abs(res.scale / truth["scale"] - 1)
    g_err = np.degrees(np.arccos(np.clip(res.gravity_vo @ truth["gravity_vo"], -1, 1)))
    assert err_s < 0.15, err_s
    assert g_err < 6.0, g_err


def test_per_channel_smoothing_handles_translation_only_noise(rig):
    """VO noise on positions only: one shared GCV weight leaves the positions unsmoothed (it is set by the clean
    rotations), so the camera acceleration carries the raw noise; per-channel weights smooth the positions."""
    sim = simulate(rig, "C", seconds=6.0, seed=3, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo0, truth = make_vo(cam, (0.05, 0.005), 0.0, 0.0, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    p = vo0.positions + rng.normal(size=vo0.positions.shape) * 3e-4 / truth["scale"]
    vo = Trajectory(vo0.t, make_T(vo0.rotations, p), "vo")
    a_true = sim.arrays["a_w_c"][np.searchsorted(sim.camera.t, vo.t)] @ truth["R_vo_w"].T / truth["scale"]
    inner = slice(15, -15)

    def accel_error(per_channel: bool) -> float:
        prob = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(camera_smoothing_per_channel=per_channel, **FAST))
        a = prob.camera_spline.evaluate(vo.t).a_w
        return float(np.sqrt(np.mean((a - a_true)[inner] ** 2)))

    shared, per = accel_error(False), accel_error(True)
    assert per < 0.5 * shared, (per, shared)  # measured: 0.52 vs 4.6 VO units/s^2


def test_knot_systematic_takes_the_larger_of_coarser_and_finer_base(rig):
    """E12: sigma = hypot(sigma_stat, max delta) over the 1.25x coarser and 1.25x finer re-solves."""
    sim, cam, vo, truth = _vo(rig, 4.0, noise=0.0, handheld=0.0)
    res = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(consistency_check=False, **FAST)).solve()
    ks = res.info["knot_systematic"]
    spacings = sorted(r["knot_spacing"] for r in ks["resolves"])
    assert spacings == pytest.approx([res.knot_spacing / 1.25, res.knot_spacing * 1.25])
    d_s = max(r["scale_delta"] for r in ks["resolves"])
    d_g = max(r["gravity_delta_deg"] for r in ks["resolves"])
    assert ks["scale_delta"] == d_s and ks["gravity_delta_deg"] == d_g
    assert res.scale_sigma == pytest.approx(np.hypot(ks["scale_sigma_stat"], d_s), rel=1e-12)
    assert res.gravity_sigma_deg == pytest.approx(np.hypot(ks["gravity_sigma_stat_deg"], d_g), rel=1e-12)
    assert not any(r["cold"] for r in ks["resolves"])  # clean VO: both warm-started


def test_knot_systematic_solves_the_coarser_base_from_scratch_on_noisy_vo(rig, monkeypatch):
    """E12c: on noisy VO the coarser spacing is solved warm and also from scratch (its own initialisation), the
    finer one warm; the largest change sets the sigma (the scale's: of the coarser ones, E12d). A cold solve is a plain ``solve()`` of the variant: no
    start handed in, so the initialisation runs (checked by the solves that got no initial values)."""
    import springgraph.estimator.problem as problem_module  # lazy import: only this test patches the class there
    sim, cam, vo, truth = _vo(rig, 4.0, noise=30.0)  # 1.5 mrad / 0.15 mm per axis: stage one smooths
    real, starts = problem_module.SpringProblem.solve, []

    def counting(self, initial=None, *args, **kwargs):
        starts.append((self.knots.dt, initial is None))
        return real(self, initial, *args, **kwargs)

    monkeypatch.setattr(problem_module.SpringProblem, "solve", counting)
    # the smoothing term (E12e, tests/test_smoothing_systematic.py) off: the knot term's sigma alone
    problem = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(consistency_check=False, smoothing_systematic=False,
                                                                   **FAST))
    assert problem.camera_smoothing > 0
    res = problem.solve()
    ks = res.info["knot_systematic"]
    coarse, fine, cold = ks["resolves"]
    assert not coarse["cold"] and not fine["cold"] and cold["cold"]
    assert cold["knot_spacing"] == coarse["knot_spacing"] > fine["knot_spacing"]
    made = [(dt, fresh) for dt, fresh in starts]
    assert (pytest.approx(coarse["knot_spacing"]), True) in made and (pytest.approx(coarse["knot_spacing"]), False) in made
    assert (pytest.approx(fine["knot_spacing"]), False) in made
    assert res.gravity_sigma_deg == pytest.approx(np.hypot(ks["gravity_sigma_stat_deg"], ks["gravity_delta_deg"]),
                                                  rel=1e-12)
    assert ks["gravity_delta_deg"] == max(r["gravity_delta_deg"] for r in (coarse, fine, cold))
    assert ks["scale_delta"] == max(r["scale_delta"] for r in (coarse, cold))  # E12d: not the finer side's scale
    res_warm = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(consistency_check=False, knot_systematic_cold=False,
                                                                   **FAST)).solve()
    assert [r["cold"] for r in res_warm.info["knot_systematic"]["resolves"]] == [False, False]


def test_solve_without_marginals_keeps_the_estimate(rig):
    """``solve(marginals=False)`` (the internal re-solves): the same estimate, cost and residuals as a full
    solve from the same start, the sigmas NaN and no warning or ``reliable: false`` made of them."""
    sim, cam, vo, truth = _vo(rig, 4.0, noise=3.0)
    cfg = SolveConfig(knot_systematic=False, consistency_check=False, **FAST)
    runs = []
    for marginals in (True, False):
        prob = SpringProblem(vo, ExactSpringModel(rig), cfg)
        start = prob.values_from(truth["scale"], truth["R_vo_w"].T, np.tile(np.eye(4), (prob.base_K, 1, 1)))
        runs.append(prob.solve(start, marginals=marginals))
    full, bare = runs
    assert bare.scale == full.scale and bare.cost == full.cost and np.array_equal(bare.gravity_vo, full.gravity_vo)
    np.testing.assert_array_equal(bare.physics_residuals, full.physics_residuals)
    assert np.isfinite(full.scale_sigma) and np.isnan(bare.scale_sigma) and np.isnan(bare.gravity_sigma_deg)
    assert bare.reliable and not any("observable" in w for w in bare.warnings)


def test_knot_systematic_fine_side_scale_on_noisy_vo(rig, monkeypatch):
    """E12d: with ``knot_systematic_fine_scale_noisy: false`` (default) the finer re-solve's scale change does not
    enter the scale sigma on noisy VO (its gravity change still does); true restores it. The re-solves are
    stand-ins with known changes, so only the rule is under test."""
    import copy  # lazy import: only this test copies a result
    from dataclasses import replace  # lazy import: likewise, one config per rule

    from springgraph.estimator import uncertainty  # lazy import: only this test patches the re-solves there

    sim, cam, vo, truth = _vo(rig, 4.0, noise=30.0)
    problem = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(consistency_check=False, knot_systematic=False,
                                                                   **FAST))
    assert problem.camera_smoothing > 0 and not problem.config.knot_systematic_fine_scale_noisy
    solved = problem.solve()
    stat_s, stat_g = solved.scale_sigma, solved.gravity_sigma_deg
    dt = problem.knots.dt

    def stand_in(delta_s, delta_g, cold):
        return lambda p, r, dt_alt, progress=None: dict(knot_spacing=dt_alt, scale=r.scale + delta_s,
                                                        scale_delta=delta_s, gravity_delta_deg=delta_g,
                                                        converged=True, cold=cold)

    def warm(p, r, dt_alt, progress=None):  # coarser: 0.01, finer: 0.05 (the largest scale change)
        return stand_in(0.01 if dt_alt > dt else 0.05, 1.0, False)(p, r, dt_alt)

    def cold(p, dt_alt, progress=None):  # the solve from scratch: scale +0.02, gravity 3 deg off (the largest)
        r = copy.deepcopy(solved)
        g = np.asarray(solved.gravity_vo, float)
        axis = np.cross(g, [1.0, 0.0, 0.0] if abs(g[0]) < 0.9 else [0.0, 1.0, 0.0])
        r.scale, r.gravity_vo = solved.scale + 0.02, so3_exp(np.radians(3.0) * axis / np.linalg.norm(axis)) @ g
        return r

    monkeypatch.setattr(uncertainty, "_knot_resolve", warm)
    monkeypatch.setattr(uncertainty, "_solve_cold", cold)
    for fine_scale, d_s, sides in ((False, 0.02, [0, 2]), (True, 0.05, [0, 1, 2])):
        problem.config = replace(problem.config, knot_systematic_fine_scale_noisy=fine_scale)
        res = copy.deepcopy(solved)
        uncertainty.add_knot_systematic(problem, res)
        ks = res.info["knot_systematic"]
        assert ks["scale_delta"] == pytest.approx(d_s, rel=1e-9) and ks["gravity_delta_deg"] == pytest.approx(3.0)
        assert ks["scale_delta_from"] == sides
        assert res.scale_sigma == pytest.approx(np.hypot(stat_s, d_s), rel=1e-12)
        assert res.gravity_sigma_deg == pytest.approx(np.hypot(stat_g, 3.0), rel=1e-12)
