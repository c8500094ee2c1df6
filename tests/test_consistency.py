"""Consistency checks: a broadband (hand-held) base never yields a confidently reported gravity flip.

The README's route (``springgraph simulate`` with its default footfall excitation, VO from
``camera.tum`` at 30 Hz, ``springgraph solve``) on a short recording converges, with a small
gravity sigma, on a solution whose gravity is upside down: the base spline cannot follow the
footfalls and the misfit favours the flipped mode (docs/estimator.md, "Consistency checks").
The estimator must then say ``reliable: false``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from springgraph.cli.main import main
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator import consistency
from springgraph.estimator.consistency import check_consistency, group_mean_t, vuong_z
from springgraph.formats import write_tum
from springgraph.models.exact import ExactSpringModel
from springgraph.resources import config_path
from springgraph.rig import load_rig
from springgraph.simulator import simulate, write_simulation

@pytest.fixture(scope="module")
def handheld_route(tmp_path_factory):
    """``simulate --pattern C --seconds 4 --seed 1`` (default hand-held footfalls) and 30 Hz VO from its camera."""
    torch.set_num_threads(1)
    rig = load_rig()
    sim = simulate(rig, "C", seconds=4.0, seed=1)
    out = tmp_path_factory.mktemp("route")
    write_simulation(sim, out / "sim")
    vo = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    write_tum(out / "vo.tum", vo)
    return rig, sim, vo, out


def test_broadband_base_never_reports_a_confident_flip(handheld_route, capsys):
    """``springgraph solve --trajectory vo.tum --exact-rig rig.yaml --gt sim/``: a flip is flagged, printed first."""
    _, _, _, out = handheld_route
    rc = main(["solve", "--trajectory", str(out / "vo.tum"), "--exact-rig", str(config_path("rig.yaml")),
               "--gt", str(out / "sim"), "--out", str(out / "solve"), "--no-plots"])
    assert rc == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    result = json.loads((out / "solve" / "result.json").read_text())
    metrics = json.loads((out / "solve" / "metrics.json").read_text())
    err_s, err_G = metrics["err_s"], metrics["err_G_deg"]
    mode = result["info"]["consistency"]["gravity_mode"]
    print(f"err_s {err_s:.3f}, err_G {err_G:.1f} deg (sigma {result['gravity_sigma_deg']:.2f}), reliable "
          f"{result['reliable']}, alternative mode {mode['angle_deg']:.0f} deg away, likelihood ratio {mode['lr']:.1f}")
    assert isinstance(result["reliable"], bool)
    if err_G > 90.0:  # a flip must be flagged, with the reason first in the file and on screen
        assert result["reliable"] is False
        first = result["warnings"][0]
        assert first.startswith("unreliable: ") and ("gravity ambiguous" in first or "decides the gravity" in first)
        assert printed[0].startswith("UNRELIABLE RESULT (reliable: false)")
    spacing = result["info"]["consistency"]["spacing_mode"]  # check 4: clean VO, so it ran, 1.5x coarser from scratch
    adopted = spacing is not None and spacing.get("reported") == "coarser base"
    if not mode["passed"] and not adopted:  # an unrejected mode is folded into the sigmas (E16): honestly uncertain
        assert result["gravity_sigma_deg"] >= mode["angle_deg"] > mode["gravity_sigma_before_deg"]
        assert result["scale_sigma"] >= abs(mode["scale"] - result["scale"])
        if err_G > 90.0:  # the flip's error is inside the widened sigma
            assert err_G <= 3 * result["gravity_sigma_deg"]
    assert spacing is not None
    spacing_note = [w for w in result["warnings"] if "the finer base (" in w]
    failed = spacing["angle_deg"] >= 30.0 or abs(spacing["scale_log_ratio"]) >= 0.2  # check 4's rule
    assert spacing["passed"] is (not failed) and set(spacing["failed_on"]) <= {"gravity", "scale"}
    assert bool(spacing_note) == failed
    if spacing_note:  # the coarser base's answer reported, with its own checks' verdict
        finer = spacing["finer_solution"]
        assert spacing["reported"] == "coarser base" and result["knot_spacing"] == pytest.approx(spacing["knot_spacing"])
        assert spacing["knot_spacing"] == pytest.approx(finer["knot_spacing"] * 0.45 / 0.30, rel=1e-6)
        assert result["scale"] == pytest.approx(spacing["scale"])
        assert result["reliable"] is spacing["coarser_reliable"]
        assert result["reliable"] is (not spacing["coarser_consistency"]["reasons"])
        if result["reliable"]:
            assert "passed its own consistency checks" in spacing_note[0]
        else:  # unreliable: the finer answer's distance in the sigmas (E16), and check 1's other mode of it
            assert spacing_note[0].startswith("unreliable: ")
            assert result["gravity_sigma_deg"] >= spacing["angle_deg"] * (1 - 1e-9)
            assert result["scale_sigma"] >= abs(finer["scale"] - result["scale"])
            if not mode["passed"]:
                assert result["scale_sigma"] >= abs(mode["scale"] - result["scale"])
    else:
        assert spacing["knot_spacing"] == pytest.approx(result["knot_spacing"] * 0.45 / 0.30, rel=1e-6)
    if result["reliable"]:  # never confidently wrong
        assert err_G <= 3 * result["gravity_sigma_deg"]
        assert err_s <= 3 * result["scale_sigma"] / result["scale"]


def test_vuong_z_needs_a_consistent_difference_not_a_few_samples():
    """The same total cost difference: spread over the recording it rejects the alternative, piled
    into a few samples (what a misfit burst does) it does not; autocorrelated noise lowers z."""
    rng = np.random.default_rng(0)
    n = 2000
    base = rng.normal(size=n)
    spread = base + 0.5                      # alternative worse by 0.5 per sample, total 1000
    burst = base.copy()
    burst[:10] += 100.0                      # the same total in 10 samples
    z_spread, z_burst = vuong_z(spread, base), vuong_z(burst, base)
    assert z_spread > 20 and abs(z_burst) < 3.09, (z_spread, z_burst)
    # positively correlated differences carry fewer independent samples: smaller z for the same mean
    white = rng.normal(size=n)
    corr = np.convolve(white, np.ones(20) / np.sqrt(20), mode="same")
    assert vuong_z(base + 0.2 + corr, base) < vuong_z(base + 0.2 + white, base)
    assert vuong_z(base - 0.5, base) < -20  # the alternative fits better: strongly negative


def test_group_mean_t_rejects_only_an_alternative_worse_in_every_stretch():
    """E15b: the alternative worse in every stretch of the recording gives a large t; worse on average but
    better in a third of it (a misfit that favours each mode somewhere) does not clear the Student-t
    threshold; the group count is capped by N."""
    from scipy.stats import t as student_t  # lazy import: only this test needs the quantile
    rng = np.random.default_rng(1)
    n, q = 540, 16
    base = rng.normal(size=n)
    steady = base + 0.3 + 0.5 * rng.normal(size=n)
    t_steady, groups = group_mean_t(steady, base, q)
    threshold = student_t.ppf(1 - 1e-3, groups - 1)
    assert groups == q and t_steady > 2 * threshold, (t_steady, threshold)
    # the same mean advantage, but the sign alternates in long stretches: 2/3 worse by 0.9, 1/3 better by 0.9
    stretch = np.repeat(np.where(np.arange(9) % 3 == 2, -0.9, 0.9), n // 9)
    t_mixed, _ = group_mean_t(base + stretch + 0.5 * rng.normal(size=n), base, q)
    assert 0 < t_mixed < threshold, (t_mixed, threshold)
    assert group_mean_t(base - 0.5, base, q)[0] == float("-inf")  # constant advantage of the alternative
    assert group_mean_t(base[:5] + 1.0 + rng.normal(size=5), base[:5], q)[1] == 5


def test_check4_keeps_the_finer_answer_where_later_steps_start_from_its_values(handheld_route, monkeypatch):
    """Check 4 failing under ``refine: collocation`` (whose re-solves start from the finer base's values): the
    finer answer stays, flagged, its sigmas widened to the other spacing's answer (E16); the swap is only
    for the plain solve (the route test above)."""
    rig, _, vo, _ = handheld_route
    cfg = SolveConfig(refine="collocation", consistency_check=False, knot_systematic=False, information_shares=False)
    problem = SpringProblem(vo, ExactSpringModel(rig, damping=True), cfg)
    result = problem.solve()
    scale, gravity = result.scale, np.array(result.gravity_vo)
    other = dict(passed=False, failed_on=["gravity", "scale"], knot_spacing=0.3, angle_deg=150.0,
                 scale_log_ratio=float(np.log(2.0)), gravity_vo=(-gravity).tolist(), scale=2.0 * scale,
                 converged=True)
    monkeypatch.setattr(consistency, "spacing_mode_check", lambda p, r, progress=None: other)  # a disagreeing coarser solve
    check_consistency(problem, result)
    assert result.scale == scale and np.allclose(result.gravity_vo, gravity)  # not swapped
    assert other["reported"].startswith("finer base")
    assert result.reliable is False and any("found gravity 150 deg away and a scale 50 % off: the base model decides "
                                            "the answer" in w for w in result.warnings)
    assert result.gravity_sigma_deg >= 150.0 and result.scale_sigma >= scale


def test_check4_rule_on_gravity_and_scale():
    """Check 4 fails on a gravity 30 deg or more away, on a scale whose log ratio reaches the threshold, on
    both, and on NaN; with the threshold off only gravity counts. The note names what disagreed."""
    from springgraph.estimator.consistency import spacing_disagreement, spacing_failures
    assert spacing_failures(10.0, 0.05, 0.2) == []
    assert spacing_failures(30.0, 0.0, 0.2) == ["gravity"]
    assert spacing_failures(5.0, -0.25, 0.2) == ["scale"]
    assert spacing_failures(150.0, 0.9, 0.2) == ["gravity", "scale"]
    assert spacing_failures(5.0, 0.9, None) == []
    assert spacing_failures(float("nan"), float("nan"), 0.2) == ["gravity", "scale"]
    note = spacing_disagreement(dict(failed_on=["scale"], angle_deg=3.0, scale_log_ratio=np.log(2.0)))
    assert note == "a scale 50 % off"  # the finer answer's scale is half the coarser's
    assert spacing_disagreement(dict(failed_on=["gravity"], angle_deg=150.4, scale_log_ratio=0.0)) == \
        "gravity 150 deg away"
