"""Gravity from a dense base under a jerk prior (``dense_gravity``, E12f, estimator/dense_gravity.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from springgraph.bench_sim import simulate_vo_case
from springgraph.errors import ConfigError, SpringgraphError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.dense_gravity import PSD_FLOOR, base_jerk_psds
from springgraph.metrics import gravity_error_deg
from springgraph.models.exact import ExactSpringModel
from springgraph.rig import load_rig
from springgraph.spline import SplitPoseSpline
from search_settings import QUICK_SEARCH, NO_POST_SOLVE

FAST = dict(QUICK_SEARCH, **NO_POST_SOLVE, max_iterations=60)


@pytest.fixture(scope="module")
def case():
    """10 s of the smooth bench base (pattern C, seed 1) at 3 % VO noise: the knot answer's gravity is 5 deg off."""
    torch.set_num_threads(1)
    rig = load_rig()
    _, vo, truth, _ = simulate_vo_case(rig, 1, 10.0, 3.0)
    return rig, vo, truth


def test_dense_base_gravity_replaces_the_knot_answers(case):
    """The answer's gravity is the dense base's (held to 1e-4 rad), the scale is the knot model's given it, and
    the sigmas are no smaller than the knot answer's: the scale's change joins in quadrature (E12f)."""
    rig, vo, truth = case
    # scale_rel_warn low enough that both answers carry a scale warning: the knot answer's must go
    res = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(dense_gravity=True, scale_rel_warn=1e-3,
                                                               **FAST)).solve()
    dg = res.info["dense_gravity"]
    assert dg["applied"] and dg["knot_spacing"] == 0.05
    assert all(q >= PSD_FLOOR for q in dg["jerk_psds"])
    knot = dg["knot_answer"]
    assert gravity_error_deg(dg["dense"]["gravity_vo"], res.gravity_vo) < 0.05
    assert dg["gravity_moved_deg"] == pytest.approx(gravity_error_deg(knot["gravity_vo"], res.gravity_vo), abs=1e-6)
    assert dg["log_scale_change"] == pytest.approx(np.log(res.scale / knot["scale"]), abs=1e-12)
    assert res.scale_sigma / res.scale == pytest.approx(np.hypot(knot["scale_sigma"] / knot["scale"],
                                                                 dg["log_scale_change"]), rel=1e-9)
    assert res.gravity_sigma_deg == max(knot["gravity_sigma_deg"], dg["dense"]["gravity_sigma_deg"])
    assert res.timings["dense_gravity"] > 0
    # the observability warnings are the new estimate's, each once (none left from the knot answer)
    scale_warnings = [w for w in res.warnings if w.startswith("scale weakly observable")]
    assert len(scale_warnings) == 1 and f"{res.scale_sigma / res.scale:.3g}" in scale_warnings[0]
    # the measured effect on this case (docs/BENCH.md, "A dense base under a jerk prior"): gravity from 5 deg
    # off to well under 1; the scale within a point of the knot answer's
    err_knot = gravity_error_deg(truth["gravity_vo"], knot["gravity_vo"])
    err_dense = gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
    assert err_knot > 3.0 and err_dense < 1.0
    assert abs(dg["log_scale_change"]) < 0.01


def test_off_by_default_and_only_with_the_two_stage_constant_scale_solve(case):
    """The default solve does not run it; it refuses the formulations it was not measured with."""
    rig, vo, _ = case
    assert SolveConfig().dense_gravity is False
    for bad in (dict(formulation="joint"), dict(scale_model="drift"), dict(refine="collocation")):
        with pytest.raises(ConfigError, match="dense_gravity"):
            SolveConfig(dense_gravity=True, **bad)
    with pytest.raises(ConfigError, match="dense_gravity_knot_spacing"):
        SolveConfig(dense_gravity=True, dense_gravity_knot_spacing=2.0)


def test_solve_flag_overrides_the_config_either_way(tmp_path):
    """``solve --dense-gravity`` / ``--no-dense-gravity`` over the config file's setting (or the default); with
    ``--refine collocation`` it is refused as the config is."""
    import argparse

    from springgraph.cli.cmd_solve import solve_config

    def cfg(flag, config=None, refine=None):
        return solve_config(argparse.Namespace(config=config, max_vo_gap=None, refine=refine, dense_gravity=flag))

    on = tmp_path / "solve.yaml"
    on.write_text("dense_gravity: true\n", encoding="utf-8")
    assert cfg(None).dense_gravity is False and cfg(True).dense_gravity is True
    assert cfg(None, str(on)).dense_gravity is True and cfg(False, str(on)).dense_gravity is False
    with pytest.raises(ConfigError, match="dense_gravity"):
        cfg(True, refine="collocation")


def test_base_psds_are_floored_and_need_a_few_knots():
    """A still base gives the floor; a span shorter than seven dense knots is refused before any solve."""
    K = 40
    still = SplitPoseSpline(0.0, 0.1, np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)), 4)
    assert base_jerk_psds(still, 0.5, 3.0, 0.05) == (PSD_FLOOR, PSD_FLOOR)
    with pytest.raises(SpringgraphError, match="too short"):
        base_jerk_psds(still, 0.5, 0.8, 0.05)


def test_a_dense_gravity_beyond_three_sigma_is_not_used(case, monkeypatch):
    """Two base models that disagree beyond the answer's own gravity sigma keep the knot answer, with a warning
    (a right answer once went to the flipped mode in the dense solve: 92 sigma). Here the gate is made tight."""
    import springgraph.estimator.dense_gravity as dense_gravity

    rig, vo, _ = case
    plain = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(**FAST)).solve()
    monkeypatch.setattr(dense_gravity, "GATE_SIGMAS", 1e-3)
    res = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(dense_gravity=True, **FAST)).solve()
    dg = res.info["dense_gravity"]
    assert not dg["applied"] and "beyond 0.001 sigma" in dg["reason"]
    assert res.scale == plain.scale and np.array_equal(res.gravity_vo, plain.gravity_vo)
    assert res.scale_sigma == plain.scale_sigma and res.gravity_sigma_deg == plain.gravity_sigma_deg
    assert any(w.startswith("dense_gravity not applied") for w in res.warnings)
