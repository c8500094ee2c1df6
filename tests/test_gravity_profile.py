"""Profile-likelihood gravity sigma (``gravity_profile: true``): agrees with the Hessian where the cost is quadratic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.models.exact import ExactSpringModel

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def solved():
    torch.set_num_threads(1)
    rig = load_rig(ROOT / "configs" / "rig.yaml")
    sim = simulate(rig, "C", seconds=6.0, seed=2, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, (0.05, 0.005), 0.0, 0.0, np.random.default_rng(1002))
    cfg = SolveConfig(knot_systematic=False, gravity_profile=True, gravity_profile_iterations=15)
    return SpringProblem(vo, ExactSpringModel(rig, damping=True), cfg).solve(), truth


def test_profile_matches_the_marginal_on_a_quadratic_cost(solved):
    """Noise-free VO: the cost is close to quadratic in gravity, so the profile's curvature sigma along each
    principal tilt direction must agree with the marginal (Hessian) sigma (measured 0.31 / 0.21 deg against
    0.24 deg raw marginal); a wrong probe direction, step or curvature formula breaks the agreement."""
    res, _ = solved
    gp = res.info["gravity_profile"]
    raw_marginal = gp["marginal_sigma_deg"] / res.sigma_inflation
    assert len(gp["axes"]) == 2
    for axis in gp["axes"]:
        assert np.isfinite(axis["sigma_deg"])
        assert abs(np.dot(axis["direction_vo"], res.gravity_vo)) < 1e-9  # a tilt, not a turn about gravity
        assert 0.5 * raw_marginal < axis["sigma_deg"] < 2.0 * raw_marginal, (axis, raw_marginal)
    a, b = gp["axes"]
    assert abs(np.dot(a["direction_vo"], b["direction_vo"])) < 1e-9


def test_reported_gravity_sigma_is_the_wider_of_the_two(solved):
    res, truth = solved
    gp = res.info["gravity_profile"]
    assert res.gravity_sigma_deg == pytest.approx(max(gp["marginal_sigma_deg"], gp["profile_sigma_deg"]))
    err = np.degrees(np.arccos(np.clip(res.gravity_vo @ truth["gravity_vo"], -1, 1)))
    assert err <= 3 * res.gravity_sigma_deg
    assert res.timings["gravity_profile"] > 0


def test_profile_with_the_knot_systematic_term():
    """``gravity_profile: true`` with the default knot-systematic re-solves (README's advice for noisy VO):
    the re-solves run without marginals and must not run a profile of their own (they did, and the profile
    of a solve without marginals raised numpy's LinAlgError); the reported sigma holds both terms."""
    torch.set_num_threads(1)
    rig = load_rig(ROOT / "configs" / "rig.yaml")
    sim = simulate(rig, "C", seconds=5.0, seed=3, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, _ = make_vo(cam, swing_rms(sim.arrays["e"]), 3.0, 0.0, np.random.default_rng(1003))
    cfg = SolveConfig(gravity_profile=True, consistency_check=False, gravity_profile_iterations=10)
    res = SpringProblem(vo, ExactSpringModel(rig, damping=True), cfg).solve()
    gp, knot = res.info["gravity_profile"], res.info["knot_systematic"]
    assert "skipped" not in gp and len(gp["axes"]) == 2
    assert [r["cold"] for r in knot["resolves"]] == [False, False, True]  # noisy VO: E12c's cold coarser solve too
    # the knot term is added after the profile: sigma = hypot(max(marginal, profile), knot change)
    assert res.gravity_sigma_deg == pytest.approx(np.hypot(max(gp["marginal_sigma_deg"], gp["profile_sigma_deg"]),
                                                           knot["gravity_delta_deg"]))
