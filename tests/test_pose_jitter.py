"""Pose jitter: invariant to the VO's Sim(3), reads the bench's white VO noise at its level, drops slow drift."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from springgraph.bench_sim import make_vo
from springgraph.lie import make_T, so3_exp
from springgraph.pose_jitter import JitterError, pose_jitter, swing_rms
from springgraph.render import synthetic_camera_path
from springgraph.trajectory import Trajectory

SWING = (np.deg2rad(5.0), 0.015)  # RMS |e_rot| [rad], RMS |e_trans| [m]


@pytest.fixture(scope="module")
def camera() -> Trajectory:
    return synthetic_camera_path(seconds=40.0, rate_hz=30.0, seed=3)


def test_exact_vo_in_another_frame_and_scale_has_no_jitter(camera):
    vo, truth = make_vo(camera, SWING, 0.0, 0.0, np.random.default_rng(0))
    j = pose_jitter(camera, vo, SWING)
    assert j.trans_mm < 1e-6 and j.rot_deg < 1e-6
    assert j.scale == pytest.approx(truth["scale"], rel=1e-9)


def test_bench_white_noise_reads_at_its_level(camera):
    # white noise through the zero-phase high-pass keeps sqrt(mean |H|^4) of its RMS over (0, fs/2)
    fs, fc = 30.0, 1.0
    gain4 = lambda f: (f / fc) ** 8 / (1 + (f / fc) ** 4) ** 2
    kept = np.sqrt(integrate.quad(gain4, 0, fs / 2, limit=200)[0] / (fs / 2))
    vo, _ = make_vo(camera, SWING, 5.0, 0.0, np.random.default_rng(1))
    j = pose_jitter(camera, vo, SWING, highpass_hz=fc)
    n = len(camera)  # the RMS of n 3-vectors has a relative spread of about 1 / sqrt(6 n)
    tol = 4 / np.sqrt(6 * n)
    assert j.trans_pct_swing == pytest.approx(5.0 * kept, rel=tol)
    assert j.rot_pct_swing == pytest.approx(5.0 * kept, rel=tol)


def test_slow_drift_is_removed_by_the_high_pass(camera):
    t = camera.t - camera.t[0]
    drift = np.stack([0.02 * np.sin(2 * np.pi * 0.05 * t), 0 * t, 0 * t], axis=1)  # 2 cm at 0.05 Hz
    rot = so3_exp(np.stack([0 * t, 0 * t, np.deg2rad(2.0) * np.sin(2 * np.pi * 0.05 * t)], axis=1))
    est = Trajectory(camera.t, make_T(camera.rotations @ rot, camera.positions + drift))
    j = pose_jitter(camera, est, SWING, highpass_hz=1.0)
    assert j.trans_mm_raw > 5.0 and j.rot_deg_raw > 0.5
    assert j.trans_mm < 0.05 * j.trans_mm_raw and j.rot_deg < 0.05 * j.rot_deg_raw


def test_swing_rms_is_the_rms_norm_about_the_mean():
    e = np.zeros((4, 6))
    e[:, 0] = [1.0, -1.0, 1.0, -1.0]
    e[:, 3:] = 5.0  # a constant offset is not swing
    assert swing_rms(e) == (1.0, 0.0)


def test_too_few_frames_or_a_bad_cutoff_is_an_error(camera):
    with pytest.raises(JitterError, match="only 5 frames"):
        pose_jitter(camera, camera.subset(np.arange(5)), SWING)
    with pytest.raises(JitterError, match="high-pass 20 Hz"):
        pose_jitter(camera, camera, SWING, highpass_hz=20.0)
