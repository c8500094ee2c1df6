"""``klt_ba`` VO front end: window bundle adjustment and rolling-shutter un-rolling on synthetic data, the rendered
clip, repeatability, CLI."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest

import springgraph.vo as vo
from springgraph.cli import cmd_demo, cmd_solve
from springgraph.errors import VOError
from springgraph.formats import CameraIntrinsics
from springgraph.lie import make_T, se3_exp, so3_exp
from springgraph.metrics import umeyama_alignment
from springgraph.pipeline import solve_video
from springgraph.render import RenderSettings, render_video, synthetic_camera_path
from springgraph.trajectory import Trajectory
from springgraph.vo.rolling_shutter import frame_twists, unroll_observations
from springgraph.vo.window_ba import BAOptions, BAProblem, bundle_adjust, problem_errors_px

FPS = 20
K = np.array([[250.0, 0.0, 160.0], [0.0, 250.0, 120.0], [0.0, 0.0, 1.0]])


def _pose_err_mm(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Distance [mm] between the camera centres of two ``T_c_w``."""
    c = lambda T: -T[:3, :3].T @ T[:3, 3]
    return 1000.0 * float(np.linalg.norm(c(T_a) - c(T_b)))


def test_window_ba_beats_pnp_poses_on_synthetic_views():
    """8 views of 300 points (0.5 px noise, points off by ~5 cm as from a short-baseline triangulation):
    the bundle adjustment lowers the reprojection error and the pose error of the PnP poses."""
    rng = np.random.default_rng(3)
    n_views, n_pts = 8, 300
    X = np.column_stack([rng.uniform(-2, 2, n_pts), rng.uniform(-1.5, 1.5, n_pts), rng.uniform(3, 6, n_pts)])
    T_true = {s: make_T(so3_exp(np.array([0.01, -0.02 * s, 0.0])), np.array([-0.15 * s, 0.02 * s, 0.0]))
              for s in range(n_views)}
    X_noisy = X + rng.normal(0, 0.05, X.shape)
    slots, ids, xy = [], [], []
    T_pnp = {}
    for s, T in T_true.items():
        Xc = X @ T[:3, :3].T + T[:3, 3]
        x = Xc[:, :2] / Xc[:, 2:3] + rng.normal(0, 0.5 / 250.0, (n_pts, 2))
        slots += [s] * n_pts
        ids += list(range(n_pts))
        xy.append(x)
        ok, rvec, tvec = cv2.solvePnP(X_noisy, x, np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        T_pnp[s] = make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
    T0 = {s: (T_true[s] if s < 2 else T_pnp[s]) for s in T_true}  # two held poses: the gauge
    prob = BAProblem(dict(T0), {i: X_noisy[i] for i in range(n_pts)}, np.array(slots), np.array(ids),
                     np.concatenate(xy), {0, 1})
    rep = bundle_adjust(K, prob, BAOptions(max_iterations=20))
    err_before = np.mean([_pose_err_mm(T0[s], T_true[s]) for s in range(2, n_views)])
    err_after = np.mean([_pose_err_mm(prob.T_c_w[s], T_true[s]) for s in range(2, n_views)])
    assert rep.num_frames == n_views and rep.num_points == n_pts and rep.num_observations == n_views * n_pts
    assert rep.rms_before_px > 2.0 * rep.rms_after_px, rep
    assert rep.rms_after_px < 0.8  # the 0.5 px per axis noise (0.71 px norm) less the fitted freedom
    assert err_after < 0.5 * err_before, (err_before, err_after)  # measured: 21.0 -> 5.0 mm
    np.testing.assert_allclose(np.sqrt(np.mean(problem_errors_px(K, prob) ** 2)), rep.rms_after_px)
    np.testing.assert_array_equal(prob.T_c_w[0], T_true[0])  # held


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """3 s, 320x240, 20 fps rendered clip of a synthetic handheld path (~0.5 m/s, 3 deg wobble)."""
    traj = synthetic_camera_path(seconds=3.0, seed=0)
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    return render_video(traj, intr, tmp_path_factory.mktemp("vo") / "clip", fps=FPS, seed=0, progress=False)


def _ape(clip, est) -> float:
    """Position RMSE [m] of ``est`` (container times) against the clip's truth after Sim(3) alignment."""
    truth, t0 = clip.T_w_c_frames, clip.container_t0_s
    idx = np.array([np.argmin(np.abs(truth.t - t0 - t)) for t in est.t])
    R, t, s = umeyama_alignment(est.positions, truth.positions[idx], with_scale=True)
    return float(np.sqrt(np.mean(np.sum((s * est.positions @ R.T + t - truth.positions[idx]) ** 2, axis=1))))


def test_klt_ba_matches_truth_and_repeats(clip, tmp_path):
    kw = dict(method="klt_ba", use_cache=False, progress=False)
    res = vo.run_vo(clip.video_path, clip.intrinsics_path, **kw)
    assert res.method == "klt_ba" and res.num_frames == 61 and res.registered_fraction > 0.95
    ape = _ape(clip, res.trajectory)
    assert ape < 0.015, f"klt_ba APE {ape * 1000:.1f} mm"
    n = len(res.trajectory)
    for key in ("tracks_per_frame", "landmarks_per_frame", "reproj_px_per_frame"):
        assert len(res.info[key]) == n, key
    assert np.median(res.info["landmarks_per_frame"]) > 50
    assert 0.0 < np.median(res.info["reproj_px_per_frame"]) < 1.0
    assert res.info["num_keyframes"] >= 10
    again = vo.run_vo(clip.video_path, clip.intrinsics_path, **kw)
    np.testing.assert_array_equal(again.trajectory.T, res.trajectory.T)
    assert again.info == res.info


def test_klt_reports_per_frame_tracks(clip):
    res = vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt", max_frames=30, use_cache=False,
                    progress=False)
    assert len(res.info["tracks_per_frame"]) == len(res.trajectory)
    assert np.median(res.info["landmarks_per_frame"]) > 50


@pytest.mark.parametrize("module, argv", [(cmd_solve, ["--video", "c.mp4", "--model", "m.pt", "--out", "o"]),
                                          (cmd_demo, [])])
def test_cli_accepts_every_vo_method(module, argv):
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    (vo_action,) = [a for a in parser._actions if "--vo" in a.option_strings]
    assert set(vo_action.choices) == {m.value for m in vo.VOMethod}
    assert parser.parse_args(argv + ["--vo", "klt_ba"]).vo == "klt_ba"


def test_readout_needs_klt_ba(clip):
    with pytest.raises(VOError, match="klt_ba"):
        solve_video(clip.video_path, clip.intrinsics_path, None, vo_method="klt", readout_s=0.025, progress=False)
    parser = argparse.ArgumentParser()
    cmd_solve.add_arguments(parser)
    argv = ["--video", "c.mp4", "--model", "m.pt", "--out", "o", "--vo", "klt_ba", "--readout-ms"]
    assert parser.parse_args(argv + ["25"]).readout_ms == 25.0
    assert parser.parse_args(argv + ["auto"]).readout_ms is None
    for bad in ("-1", "fast"):
        with pytest.raises(SystemExit):
            parser.parse_args(argv + [bad])


def test_unroll_observations_recovers_global_shutter_projection():
    """A rolling-shutter camera (25 ms readout, 1 rad/s + 0.5 m/s): the un-rolled observations of the true
    landmarks match the global-shutter projection to a small fraction of the raw skew."""
    rng = np.random.default_rng(5)
    H, readout = 240, 0.025
    xi = np.array([0.3, 1.0, -0.2, 0.5, 0.1, 0.0])  # [omega rad/s, v m/s] in the camera frame
    T = {s: se3_exp(s / FPS * xi) for s in range(3)}  # constant velocity: T(t) = exp(t xi) T(0)
    X = np.column_stack([rng.uniform(-2, 2, 200), rng.uniform(-1.5, 1.5, 200), rng.uniform(3, 6, 200)])
    X_w = {i: X[i] for i in range(200)}

    def project(T_c_w, P):
        Pc = P @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        return Pc[:, :2] / Pc[:, 2:3]

    x_gs = project(T[1], X)
    x_rs = x_gs.copy()
    for _ in range(5):  # the row a point lands on depends on the rolling-shutter pose itself
        tau = ((K[1, 1] * x_rs[:, 1] + K[1, 2] + 0.5) / H - 0.5) * readout
        x_rs = np.array([project(se3_exp(t * xi) @ T[1], X[i:i + 1])[0] for i, t in enumerate(tau)])
    frame_obs = {1: {i: x_rs[i] for i in range(200)}}
    twists = frame_twists(T, 1.0 / FPS)
    np.testing.assert_allclose(twists[1], xi, atol=1e-9)
    out = unroll_observations(frame_obs, X_w, T, twists, K, H, readout)
    x_un = np.array([out[1][i] for i in range(200)])
    skew_px = 250.0 * np.abs(x_rs - x_gs).max()
    left_px = 250.0 * np.abs(x_un - x_gs).max()
    assert skew_px > 2.0, skew_px  # the effect is there
    assert left_px < 0.05 * skew_px, (skew_px, left_px)


def test_klt_ba_finds_and_corrects_the_readout(tmp_path):
    """A 15 ms rolling-shutter clip: ``estimate_readout`` finds the readout within 5 ms and the corrected poses
    are closer to the truth than the uncorrected ones."""
    traj = synthetic_camera_path(seconds=3.0, seed=0)
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    rs = render_video(traj, intr, tmp_path / "rs", fps=FPS, seed=0, settings=RenderSettings(readout_s=0.015),
                      progress=False)
    kw = dict(method="klt_ba", use_cache=False, progress=False)
    plain = vo.run_vo(rs.video_path, rs.intrinsics_path, **kw)
    est = vo.run_vo(rs.video_path, rs.intrinsics_path, klt_ba_options=vo.KLTBAOptions(estimate_readout=True), **kw)
    assert abs(est.info["readout_s"] - 0.015) < 0.005, est.info["readout_s"]
    ape_plain, ape_est = (_ape(rs, r.trajectory) for r in (plain, est))
    assert ape_est < 0.7 * ape_plain, (ape_plain, ape_est)


def test_klt_ba_starts_a_new_model_after_a_loss(clip, monkeypatch):
    """A track lost early (PnP failing at frame 12, forced) starts a new model from the next frame: the longer,
    later model is the trajectory, the early one a segment (its own frame and scale), and the result says
    so; without ``reinit_after_loss`` the early model is all there is and run_vo refuses it."""
    real = vo.klt.KLTTracker.solve_pnp

    def lose_frame_12(self, slot, refine_only, prior):
        return 0 if (slot == 12 and not refine_only) else real(self, slot, refine_only, prior)

    monkeypatch.setattr(vo.klt.KLTTracker, "solve_pnp", lose_frame_12)
    res = vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt_ba", use_cache=False, progress=False)
    assert res.info["models"] >= 2 and res.info["main_model"] >= 1
    assert res.info["losses"][0].startswith("tracking lost at frame 12 ")
    assert len(res.segments) >= 1 and len(res.segments[0]) <= 12  # the early model: frames before the loss
    assert res.segments[0].t[-1] < res.trajectory.t[0]  # the main model starts after it
    assert len(res.trajectory) > max(len(s) for s in res.segments)
    assert res.registered_fraction == pytest.approx(len(res.trajectory) / res.num_frames)
    assert "diagnosis" not in res.info or not res.info["diagnosis"].startswith("tracking lost at frame 12")
    assert _ape(clip, res.trajectory) < 0.02
    # a loss that leaves the longest model short: refused, the message names the models
    with pytest.raises(VOError, match=r"the VO split into \d+ models of \d+, \d+"):
        vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt_ba", use_cache=False, progress=False,
                  min_registered_fraction=0.99)
    with pytest.raises(VOError, match="tracking lost at frame 12"):
        vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt_ba", use_cache=False, progress=False,
                  klt_ba_options=vo.KLTBAOptions(reinit_after_loss=False))


def test_vo_split_is_a_warning_of_the_solve():
    """A VO of several models: the solve's warning says how many, why, and what was left out; one model: none."""
    from springgraph.pipeline import vo_split_warning
    main = Trajectory(np.arange(20) / 20.0, np.tile(np.eye(4), (20, 1, 1)))
    other = Trajectory(np.arange(5) / 20.0, np.tile(np.eye(4), (5, 1, 1)))
    res = vo.VOResult(trajectory=main, registered_fraction=20 / 30, num_frames=30, segments=[other], timings={},
                      method="klt_ba", settings={}, info={"losses": ["tracking lost at frame 5 (t = 0.250 s)"]})
    assert vo_split_warning(res) == ("VO split into 2 models (tracking lost at frame 5 (t = 0.250 s)); the longest, "
                                     "20 of 30 frames, was solved, the other 5 registered frames were left out")
    res.segments = []
    assert vo_split_warning(res) is None
