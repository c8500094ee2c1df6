"""Online mode (springgraph.estimator.online): equal to the batch when nothing is marginalised, sigmas kept
by the smoother's marginalisation, coverage, input validation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from springgraph.bench_sim import make_vo
from springgraph.errors import ConfigError, EstimationError, TrajectoryError
from springgraph.estimator import Formulation, SolveConfig, SpringProblem
from springgraph.estimator.online import Stream
from springgraph.estimator.online_graph import control_prior
from springgraph.factors import G, S
from springgraph.lm import LMParams, levenberg_marquardt
from springgraph.metrics import gravity_error_deg
from springgraph.models.exact import ExactSpringModel
from springgraph.pose_jitter import swing_rms
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.trajectory import Trajectory
from search_settings import QUICK_SEARCH, NO_POST_SOLVE

ROOT = Path(__file__).resolve().parents[1]
FAST = dict(QUICK_SEARCH, **NO_POST_SOLVE, max_iterations=100)


@pytest.fixture(scope="module")
def rig():
    torch.set_num_threads(1)
    return load_rig()


def _vo(rig, seconds: float, seed: int = 1, noise: float = 3.0, handheld: float = 0.0):
    """30 Hz VO (bench noise ``noise`` % of the swing, a random Sim(3)) of the damped default rig, pattern C."""
    sim = simulate(rig, "C", seconds=seconds, seed=seed, handheld=handheld)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    return make_vo(cam, swing_rms(sim.arrays["e"]), noise, 0.0, np.random.default_rng(seed + 4))


def _fixed(truth: dict) -> SolveConfig:
    """A config with nothing chosen from the data's length: knots, camera smoothing, VO and physics sigmas fixed,
    so a 4 s start and the 7 s batch build the same kind of graph."""
    return SolveConfig(**FAST, reweight=False, base_knot_spacing=0.3, camera_smoothing=0.3,
                       vo_sigma_rot=truth["sigma_rot"], vo_sigma_trans=truth["sigma_trans"] / truth["scale"],
                       physics_sigma_lin=0.15, physics_sigma_ang=2.5)


def _run(stream: Stream, vo) -> None:
    for t, T in zip(vo.t, vo.T):
        stream.push(t, T)


def test_online_equals_batch_when_the_lag_covers_the_sequence(rig):
    """Lag longer than the VO: nothing is marginalised, so the smoother's graph is the batch graph up to the
    camera spline (local fits of the trailing window instead of one fit of all the VO), given the same weak prior
    between consecutive base controls (added to the batch as user factors). The optimum is the batch's: scale within 0.1 sigma, gravity (the flat direction)
    within 0.5 sigma, sigmas within 5 %; and the smoother stopped at its own graph's optimum (a further LM
    moves it by less than 0.01 sigma)."""
    model = ExactSpringModel(rig, damping=True)
    vo, truth = _vo(rig, 7.0)
    cfg = _fixed(truth)
    stream = Stream(model, cfg, lag=100.0, update_every=1.0, startup=4.0)
    _run(stream, vo)
    est = stream.finish()
    batch = SpringProblem(vo, model, replace(cfg, information_shares=False))
    for k in range(1, batch.knots.count):  # the smoother's weak control prior, in the batch graph too
        batch.add_factor(control_prior(k))
    res = batch.solve()
    assert stream.graph.n_samples == len(res.residual_t)  # the same physics samples
    ls_sigma = res.scale_sigma / res.scale
    assert abs(np.log(est.scale / res.scale)) < 0.1 * ls_sigma
    assert gravity_error_deg(res.gravity_vo, est.gravity_vo) < 0.5 * res.gravity_sigma_deg
    assert est.scale_sigma / est.scale == pytest.approx(ls_sigma, rel=0.05)
    assert est.gravity_sigma_deg == pytest.approx(res.gravity_sigma_deg, rel=0.05)
    graph, v0 = stream.graph.smoother.getFactors(), stream.graph.estimate
    v1, _ = levenberg_marquardt(graph, v0, LMParams(max_iterations=50, diagonal_damping=True))
    assert abs(v1.atVector(S(0))[0] - v0.atVector(S(0))[0]) < 0.01 * ls_sigma
    dG = np.degrees(np.linalg.norm(v0.atRot3(G(0)).localCoordinates(v1.atRot3(G(0)))))
    assert dG < 0.01 * res.gravity_sigma_deg


@pytest.mark.slow
def test_marginalisation_keeps_the_sigmas(rig):
    """A 1.5 s lag (base controls marginalised on every update) against no marginalisation on the same 7.5 s VO:
    GTSAM's marginal factors keep the information on scale and gravity, so the marginal sigmas (before the
    autocorrelation inflation, which each takes from the residuals in its own window) agree within 25 %: a
    marginal factor holds the information at the estimate of its time, which here differs from the final one
    by several degrees of gravity (measured: 1.15x the scale sigma, 0.90x the gravity sigma); information lost
    with the marginalised samples would widen them up to sqrt(7.5 s / 1.5 s) = 2.2x.
    The estimates are not asserted equal: the cost is not quadratic in gravity (docs/estimator.md, E13), a
    marginal factor is linear about the estimate of its time, and the marginalised gravity stays nearer the
    start's (measured on this case: 2.5 statistical sigmas apart in gravity, 0.3 in scale; the known
    limitation of docs/estimator.md, "Online mode", and of the strict xfail below)."""
    model = ExactSpringModel(rig, damping=True)
    vo, truth = _vo(rig, 7.5, seed=2)
    out = []
    for lag in (1.5, 100.0):
        stream = Stream(model, SolveConfig(**FAST), lag=lag, update_every=2.0, startup=4.0)
        _run(stream, vo)
        out.append(stream.finish())
    short, full = out
    assert short.n_samples == full.n_samples

    def raw(e):
        return e.scale_sigma_stat / e.scale / e.sigma_inflation, e.gravity_sigma_stat_deg / e.sigma_inflation

    (s1, g1), (s2, g2) = raw(short), raw(full)
    print(f"marginal sigmas, 1.5 s lag / none: scale {s1 / s2:.3f}, gravity {g1 / g2:.3f}")
    assert s1 == pytest.approx(s2, rel=0.25) and g1 == pytest.approx(g2, rel=0.25), (raw(short), raw(full))
    ls, dg = abs(np.log(short.scale / full.scale)), gravity_error_deg(short.gravity_vo, full.gravity_vo)
    print(f"short lag vs none: |d log s| {ls:.4f} = {ls / (full.scale_sigma_stat / full.scale):.2f} sigma, "
          f"d g {dg:.2f} deg = {dg / full.gravity_sigma_stat_deg:.2f} sigma")


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known limitation (docs/estimator.md, 'Online mode'): the linearised "
                   "marginal factors hold gravity near the latest batch's estimate; measured here before the "
                   "batch re-seeds: err_G 13.2 deg, 3.6 sigma; with them (the 8 s batch installed at the end): "
                   "err_G 6.8 deg inside 3 sigma, but its sigma 10.3 deg is just above this test's 10 deg "
                   "(scale: 3.1 % at sigma 3.8 %)")
def test_online_sigmas_cover_the_truth(rig):
    """9 s, 3 % VO noise, 1.5 s lag (marginalising): the truth inside 3 sigma (with the start's knot-spacing
    term, which the statistical sigma alone does not cover on this data), and the sigmas not vacuous (scale
    below 10 %, gravity below 10 deg)."""
    model = ExactSpringModel(rig, damping=True)
    vo, truth = _vo(rig, 9.0, seed=2)
    stream = Stream(model, SolveConfig(**{**FAST, "knot_systematic": True}), lag=1.5, update_every=2.0, startup=4.0)
    _run(stream, vo)
    e = stream.finish()
    err_s = abs(e.scale / truth["scale"] - 1)
    err_g = gravity_error_deg(truth["gravity_vo"], e.gravity_vo)
    print(f"err_s {err_s:.4f} sigma {e.scale_sigma / e.scale:.4f} (stat {e.scale_sigma_stat / e.scale:.4f}); "
          f"err_G {err_g:.2f} sigma {e.gravity_sigma_deg:.2f} (stat {e.gravity_sigma_stat_deg:.2f})")
    assert err_s <= 3 * e.scale_sigma / e.scale and err_g <= 3 * e.gravity_sigma_deg
    assert e.scale_sigma / e.scale < 0.10 and e.gravity_sigma_deg < 10.0
    assert e.reliable


@pytest.mark.benchmark
@pytest.mark.parametrize("handheld", [0.0, 1.0])
def test_online_coverage_over_seeds(rig, handheld):
    """Six seeded 12 s sequences (3 % VO noise, default config, 3 s lag): the truth inside 3 sigma in all, the
    sigmas not vacuous (scale below 50 %, gravity below 20 deg: the start's knot-spacing term makes the scale
    sigma several % on the smooth base and 20-30 % hand-held, as the batch's own on these bases).
    Measured (fails, docs/estimator.md, "Online mode"): smooth 5 of 6 inside, hand-held 2 of 6."""
    model = ExactSpringModel(rig, damping=True)
    rows = []
    for seed in range(1, 7):
        vo, truth = _vo(rig, 12.0, seed=seed, handheld=handheld)
        stream = Stream(model, SolveConfig(), lag=3.0)
        _run(stream, vo)
        e = stream.finish()
        err_s = abs(e.scale / truth["scale"] - 1)
        err_g = gravity_error_deg(truth["gravity_vo"], e.gravity_vo)
        rows.append((seed, err_s, e.scale_sigma / e.scale, err_g, e.gravity_sigma_deg))
        print(f"seed {seed}: err_s {err_s:.4f} sigma {e.scale_sigma / e.scale:.4f}, err_G {err_g:.2f} "
              f"sigma {e.gravity_sigma_deg:.2f}", flush=True)
    missed = [r for r in rows if r[1] > 3 * r[2] or r[3] > 3 * r[4]]
    assert not missed, f"truth outside 3 sigma in {len(missed)} of {len(rows)}: {missed}"
    assert all(r[2] < 0.5 and r[4] < 20.0 for r in rows), rows


def test_reseed_installs_a_batch_of_all_vo_so_far(rig):
    """A 3 s start on 7 s of VO with ``reseed`` 2: at 6 s of span all VO so far is solved as a batch on the
    re-seed thread; due at 9 s, it is installed at the end (``finish`` waits for it). The installed answer is a
    plain batch solve of those 6 s, bit for bit, and the smoother is rebuilt from it. A re-seed that fails is
    recorded and leaves the stream as it was: the same final estimate as a stream without re-seeds."""
    model = ExactSpringModel(rig, damping=True)
    vo, _ = _vo(rig, 7.0, seed=2)
    cfg = SolveConfig(**FAST)
    finals = {}
    for name, reseed in (("reseed", 2.0), ("none", None), ("failing", 2.0)):
        stream = Stream(model, cfg, lag=3.0, update_every=2.0, startup=3.0, reseed=reseed)
        if name == "failing":
            real = stream._batch

            def failing(vo_part, progress, real=real):
                if progress is None:  # the re-seed thread's batch (the start reports to the stream's progress)
                    raise EstimationError("stand-in: no initial solution")
                return real(vo_part, progress)

            stream._batch = failing
        _run(stream, vo)
        finals[name] = (stream, stream.finish())
    stream, est = finals["reseed"]
    (rec,) = stream.reseeds
    assert rec["installed"] and rec["span"] == pytest.approx(6.0, abs=0.04)
    assert rec["t_installed"] == vo.t[-1]  # due at 9 s, after the end: installed by finish
    sel = vo.t <= rec["t_end"]
    direct = SpringProblem(Trajectory(vo.t[sel], vo.T[sel], "vo"), model,
                           replace(cfg, gravity_profile=False, information_shares=False)).solve()
    assert rec["scale"] == direct.scale and rec["gravity_vo"] == direct.gravity_vo.tolist()
    assert stream.batch_result is not stream.startup_result and stream.batch_result.scale == direct.scale
    none_stream, none_est = finals["none"]
    assert none_stream.reseeds == [] and none_stream.batch_result is none_stream.startup_result
    assert est.scale != none_est.scale  # the re-seed changed the answer
    fail_stream, fail_est = finals["failing"]
    (failed,) = fail_stream.reseeds
    assert not failed["installed"] and "stand-in" in failed["error"]
    assert fail_est.scale == none_est.scale and np.array_equal(fail_est.gravity_vo, none_est.gravity_vo)
    assert fail_est.scale_sigma == none_est.scale_sigma


def test_stream_holds_the_gravity_of_a_dense_base_batch(rig):
    """``dense_gravity: true`` (E12f): the start's batch takes its gravity from a dense base and solves the rest
    with ``G(0)`` held there; the smoother holds it the same way through its updates (without the hold its knot
    base pulls gravity back towards the knot answer: here 4.8 deg within 3 s of updates), and reports the
    batch's gravity sigma."""
    model = ExactSpringModel(rig, damping=True)
    vo, truth = _vo(rig, 8.0, seed=1)
    stream = Stream(model, SolveConfig(**FAST, dense_gravity=True), lag=3.0, update_every=2.0, startup=5.0,
                    reseed=None)
    _run(stream, vo)
    est = stream.finish()
    batch = stream.batch_result
    dg = batch.info["dense_gravity"]
    assert dg["applied"] and stream.gravity_held and len(stream.history) >= 3  # updates after the start
    assert gravity_error_deg(batch.gravity_vo, est.gravity_vo) < 0.01  # held to 1e-4 rad
    knot_err = gravity_error_deg(truth["gravity_vo"], np.asarray(dg["knot_answer"]["gravity_vo"]))
    assert gravity_error_deg(truth["gravity_vo"], est.gravity_vo) < 0.25 * knot_err  # measured: 1.5 against 11.2 deg
    assert est.gravity_sigma_deg == batch.gravity_sigma_deg
    assert est.gravity_sigma_stat_deg == dg["dense"]["gravity_sigma_deg"]
    assert np.isfinite(est.scale_sigma) and est.reliable == batch.reliable


def test_reseed_without_waiting_installs_when_done(rig):
    """``reseed_wait: false``: a batch not done at its install time does not hold the stream up; it is installed
    at the first pose after it is done. The batch is a stand-in held by an event (it returns the start's
    problem and answer), so the timing is the test's."""
    import threading  # lazy import: only this test holds a batch back

    model = ExactSpringModel(rig, damping=True)
    vo, _ = _vo(rig, 7.0, seed=2)
    stream = Stream(model, SolveConfig(**FAST), lag=3.0, update_every=1.0, startup=3.0, reseed=2.0,
                    reseed_delay=0.0, reseed_wait=False)
    real, start, release = stream._batch, [], threading.Event()

    def keep_start(vo_part, progress):
        start.append(real(vo_part, progress))
        return start[-1]

    def held(vo_part):
        release.wait(timeout=60.0)
        return (*start[0], 0.0)

    stream._batch, stream._timed_batch = keep_start, held
    n = int(np.searchsorted(vo.t, vo.t[0] + 6.5))
    for t, T in zip(vo.t[:n], vo.T[:n]):  # past the 6 s batch's install time (reseed_delay 0)
        stream.push(t, T)
    assert stream._reseed_job is not None and stream.reseeds == []  # not done: not waited for
    n_estimates = len(stream.history)
    release.set()
    stream._reseed_job["future"].result(timeout=60.0)
    stream.push(vo.t[n], vo.T[n])
    (rec,) = stream.reseeds
    assert rec["installed"] and rec["waited_seconds"] < 0.5 and len(stream.history) > n_estimates


def test_batch_systematic_is_what_the_batch_added_to_its_statistical_sigmas():
    """The stream carries ``sqrt(sigma^2 - sigma_stat^2)`` of its latest batch (relative for the scale): all the
    batch's systematic terms and its mode widening, with the statistical sigma from the knot term's record,
    else the smoothing term's, else none added."""
    from types import SimpleNamespace  # lazy import: only this test builds a stand-in result

    from springgraph.estimator.online import batch_systematic  # lazy import: only this test calls it directly

    def result(info):
        return SimpleNamespace(scale=2.0, scale_sigma=0.10, gravity_sigma_deg=5.0, info=info)

    knot = dict(scale_sigma_stat=0.06, gravity_sigma_stat_deg=3.0)
    d_s, d_g = batch_systematic(result(dict(knot_systematic=knot)))
    assert d_s == pytest.approx(0.08 / 2.0) and d_g == pytest.approx(4.0)
    d_s, d_g = batch_systematic(result(dict(smoothing_systematic=dict(scale_sigma_before=0.08,
                                                                         gravity_sigma_before_deg=4.0))))
    assert d_s == pytest.approx(0.06 / 2.0) and d_g == pytest.approx(3.0)
    assert batch_systematic(result({})) == (0.0, 0.0)


def test_stream_validates_its_input(rig):
    model = ExactSpringModel(rig)
    with pytest.raises(ConfigError, match="two_stage"):
        Stream(model, SolveConfig(formulation=Formulation.JOINT))
    with pytest.raises(ConfigError, match="lag"):
        Stream(model, lag=-1.0)
    for bad in (1.0, 0.5, -2.0, float("nan")):
        with pytest.raises(ConfigError, match="reseed"):
            Stream(model, reseed=bad)
    with pytest.raises(ConfigError, match="reseed_delay"):
        Stream(model, reseed_delay=-0.1)
    st = Stream(model)
    with pytest.raises(EstimationError, match="no estimate yet"):
        st.estimate()
    with pytest.raises(TrajectoryError, match="NaN"):
        st.push(0.0, np.full((4, 4), np.nan))
    with pytest.raises(TrajectoryError, match="SE\\(3\\)"):
        st.push(0.0, 2 * np.eye(4))
    with pytest.raises(TrajectoryError, match="4x4"):
        st.push(0.0, np.eye(3))
    for i in range(6):
        st.push(i / 30, np.eye(4))
    with pytest.raises(TrajectoryError, match="not after"):
        st.push(0.1, np.eye(4))
    with pytest.raises(TrajectoryError, match="gap"):
        st.push(5.0, np.eye(4))
    assert st.n_frames == 6  # refused poses are not kept


def test_cli_solve_online(rig, tmp_path):
    """``solve --online`` writes online.csv (documented header, one row per estimate, errors with --gt),
    online.png and result.json of the final estimate."""
    import json  # lazy import: only this test reads JSON

    from springgraph.cli.exit_codes import EXIT_ERROR
    from springgraph.cli.main import main
    from springgraph.formats import write_tum
    from springgraph.online_outputs import CSV_HEADER

    sim = simulate(rig, "C", seconds=6.0, seed=1, handheld=0.0)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, swing_rms(sim.arrays["e"]), 3.0, 0.0, np.random.default_rng(5))
    write_tum(tmp_path / "vo.tum", vo)
    gt = tmp_path / "gt"
    gt.mkdir()
    write_tum(gt / "base.tum", sim.base)
    write_tum(gt / "camera.tum", sim.camera)
    import yaml  # lazy import: only this test writes YAML

    (tmp_path / "solve.yaml").write_text(yaml.safe_dump(FAST))
    rc = main(["solve", "--online", "--trajectory", str(tmp_path / "vo.tum"), "--exact-rig",
               str(ROOT / "configs" / "rig.yaml"), "--out", str(tmp_path / "out"), "--config",
               str(tmp_path / "solve.yaml"), "--gt", str(gt), "--startup", "4", "--update-every", "1", "-q"])
    assert rc == 0
    out = tmp_path / "out"
    lines = (out / "online.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER + ",err_s,err_G_deg"
    assert len(lines) >= 3  # the start, at least one update, the final estimate
    last = [float(x) for x in lines[-1].split(",")]
    r = json.loads((out / "result.json").read_text())
    assert r["mode"] == "online" and r["scale"] == pytest.approx(last[1], rel=1e-6)
    assert abs(np.linalg.norm(last[3:6]) - 1) < 1e-6
    assert r["metrics"]["err_s"] == pytest.approx(abs(last[8]), rel=1e-4)
    assert abs(r["metrics"]["err_s"] - abs(r["scale"] / truth["scale"] - 1)) < 0.01  # Umeyama truth ~ the Sim(3)
    assert (out / "online.png").stat().st_size > 1000
    rc = main(["solve", "--online", "--video", str(tmp_path / "x.mp4"), "--exact-rig", str(ROOT / "configs" / "rig.yaml"),
               "--out", str(tmp_path / "o2"), "-q"])
    assert rc == EXIT_ERROR and not (tmp_path / "o2").exists()


def test_start_follows_check4s_reported_answer(rig):
    """Clean VO of a 4 s hand-held start: consistency check 4 finds the finer base's gravity mode unconfirmed and
    reports the coarser base's answer; the smoother then starts from that problem (its knots and solution), not
    from the finer base's values."""
    model = ExactSpringModel(rig, damping=True)
    vo, _ = _vo(rig, 5.0, noise=0.0, handheld=1.0)
    stream = Stream(model, SolveConfig(knot_systematic=False), lag=3.0, update_every=2.0, startup=4.0)
    _run(stream, vo)
    start = stream.startup_result
    spacing = start.info["consistency"]["spacing_mode"]
    assert spacing is not None and spacing["reported"] == "coarser base"
    assert stream.graph.dt == pytest.approx(start.knot_spacing) and start.knot_spacing == pytest.approx(
        spacing["knot_spacing"])
    assert start.knot_spacing > spacing["finer_solution"]["knot_spacing"]
