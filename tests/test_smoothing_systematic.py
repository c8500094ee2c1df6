"""The stage-one smoothing systematic term (E12e, estimator/smoothing_systematic.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.errors import ConfigError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from search_settings import QUICK_SEARCH

FAST = dict(QUICK_SEARCH, max_iterations=15)


@pytest.fixture(scope="module")
def rig():
    torch.set_num_threads(1)
    return load_rig()


def _vo(rig, noise: float):
    """4 s of hand-held pattern C at 30 Hz, VO noise ``noise`` % of (0.05 rad, 5 mm) per axis, seed 2."""
    sim = simulate(rig, "C", seconds=4.0, seed=2, handheld=1.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, _ = make_vo(cam, (0.05, 0.005), noise, 0.0, np.random.default_rng(2))
    return vo


def test_noisy_vo_adds_the_more_smoothed_resolve_in_quadrature(rig):
    """On noisy VO the camera spline is refitted at 3x GCV's weight in both channels, the problem re-solved on
    it at the same base knots, and its changes of scale and gravity join the knot term's in quadrature."""
    problem = SpringProblem(_vo(rig, 30.0), ExactSpringModel(rig), SolveConfig(consistency_check=False, **FAST))
    assert problem.camera_smoothing > 0
    res = problem.solve()
    ks, ss = res.info["knot_systematic"], res.info["smoothing_systematic"]
    assert ss["factor"] == 3.0 and ss["converged"]
    main_weights = np.asarray(problem.camera_fit.info["camera_fit"]["smoothness"], float)
    np.testing.assert_allclose(ss["camera_smoothing"], 3.0 * main_weights, rtol=1e-12)
    assert ss["scale_delta"] == pytest.approx(abs(ss["scale"] - res.scale), rel=1e-12)
    assert ss["scale_delta"] > 0 and ss["gravity_delta_deg"] > 0  # another input: another answer
    # the knot term first, then this one: sigma^2 = stat^2 + knot^2 + smoothing^2 (E12e)
    assert ss["scale_sigma_before"] == pytest.approx(np.hypot(ks["scale_sigma_stat"], ks["scale_delta"]), rel=1e-12)
    assert res.scale_sigma == pytest.approx(np.sqrt(ks["scale_sigma_stat"] ** 2 + ks["scale_delta"] ** 2
                                                    + ss["scale_delta"] ** 2), rel=1e-12)
    assert res.gravity_sigma_deg == pytest.approx(np.sqrt(ks["gravity_sigma_stat_deg"] ** 2
                                                          + ks["gravity_delta_deg"] ** 2
                                                          + ss["gravity_delta_deg"] ** 2), rel=1e-12)
    assert res.timings["smoothing_systematic"] >= 0.0


def test_the_term_can_be_switched_off_and_skips_clean_vo(rig):
    """``smoothing_systematic: false`` leaves the sigmas to the other terms; on clean VO (no smoothing) the term
    does not apply at all."""
    off = SpringProblem(_vo(rig, 30.0), ExactSpringModel(rig),
                        SolveConfig(consistency_check=False, knot_systematic=False, smoothing_systematic=False, **FAST))
    res = off.solve()
    assert "smoothing_systematic" not in res.info and "smoothing_systematic" not in res.timings
    clean = SpringProblem(_vo(rig, 0.0), ExactSpringModel(rig),
                          SolveConfig(consistency_check=False, knot_systematic=False, **FAST))
    assert clean.camera_smoothing == 0
    assert "smoothing_systematic" not in clean.solve().info


@pytest.mark.parametrize("factor", [1.0, 0.5, 0.0])
def test_factor_must_smooth_more(factor):
    """The term solves the more-smoothed side only: a factor of 1 or below is refused."""
    with pytest.raises(ConfigError):
        SolveConfig.from_dict({"smoothing_systematic_factor": factor})


def test_position_factor_scales_only_the_position_channels_weight(rig):
    """``camera_smoothing_pos_factor`` (experimental) multiplies GCV's position-channel lambda and leaves the
    rotation channel's as GCV chose it."""
    # lazy import: only this test reads stage one's weight directly
    from springgraph.estimator.camera_fit import camera_smoothing_weight

    vo = _vo(rig, 30.0)
    dt = float(np.median(np.diff(vo.t)))
    (rot1, pos1), _ = camera_smoothing_weight(SolveConfig(), vo, dt, 4)
    (rot3, pos3), _ = camera_smoothing_weight(SolveConfig(camera_smoothing_pos_factor=3.0), vo, dt, 4)
    assert pos1 > 0
    assert rot3 == rot1 and pos3 == pytest.approx(3.0 * pos1, rel=1e-12)
    with pytest.raises(ConfigError, match="camera_smoothing_pos_factor"):
        SolveConfig(camera_smoothing_pos_factor=0.0)
