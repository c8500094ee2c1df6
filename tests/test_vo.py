"""VO front end: poses match the truth after Sim(3) alignment; cache; error paths."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import springgraph.vo as vo
from springgraph.errors import VOError
from springgraph.formats import CameraIntrinsics
from springgraph.metrics import umeyama_alignment
from springgraph.render import render_video, synthetic_camera_path
from springgraph.trajectory import Trajectory
from springgraph.vo import klt as vo_klt
from springgraph.vo.intrinsics import scale_intrinsics
from springgraph.vo.video import iter_frames

FPS = 20


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """3 s, 320x240, 20 fps rendered clip of a synthetic handheld path (~0.5 m/s, 3 deg wobble)."""
    traj = synthetic_camera_path(seconds=3.0, seed=0)
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    return render_video(traj, intr, tmp_path_factory.mktemp("vo") / "clip", fps=FPS, seed=0, progress=False)


def _ape_sim3(truth: Trajectory, t0: float, est: Trajectory) -> float:
    """Position RMSE [m] after Sim(3) alignment; est times are container times (truth time - t0)."""
    idx = np.array([np.argmin(np.abs(truth.t - t0 - t)) for t in est.t])
    assert np.all(np.abs(truth.t[idx] - t0 - est.t) < 1e-3)
    p_true = truth.positions[idx]
    R, t, s = umeyama_alignment(est.positions, p_true, with_scale=True)
    err = s * est.positions @ R.T + t - p_true
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def test_klt_matches_truth_after_sim3(clip, tmp_path):
    res = vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt", cache_dir=tmp_path, progress=False)
    assert res.num_frames == 61 and res.registered_fraction > 0.95
    np.testing.assert_allclose(np.diff(res.trajectory.t), 1.0 / FPS, atol=1e-3)
    ape = _ape_sim3(clip.T_w_c_frames, clip.container_t0_s, res.trajectory)
    assert ape < 0.015, f"KLT APE {ape * 1000:.1f} mm"


def test_colmap_matches_truth_after_sim3(clip, tmp_path):
    res = vo.run_vo(
        clip.video_path, clip.intrinsics_path, method="colmap", stride=2, max_frames=14,
        cache_dir=tmp_path, progress=False,
    )
    assert res.num_frames == 14 and res.registered_fraction > 0.9
    np.testing.assert_allclose(np.diff(res.trajectory.t)[:3], 2.0 / FPS, atol=1e-3)
    ape = _ape_sim3(clip.T_w_c_frames, clip.container_t0_s, res.trajectory)
    assert ape < 0.01, f"COLMAP APE {ape * 1000:.1f} mm"
    assert len(res.info["landmarks_per_frame"]) == len(res.trajectory)  # per-frame stats, as the KLT ones
    assert min(res.info["landmarks_per_frame"]) > 20 and 0 < np.median(res.info["reproj_px_per_frame"]) < 1.5


def test_cache_hit_skips_vo(clip, tmp_path, monkeypatch):
    kw = dict(method="klt", max_frames=30, cache_dir=tmp_path, progress=False)
    first = vo.run_vo(clip.video_path, clip.intrinsics_path, **kw)
    assert not first.from_cache and len(list(tmp_path.glob("*.json"))) == 1

    def boom(*args, **kwargs):
        raise AssertionError("VO ran despite a cached result")

    monkeypatch.setattr(vo_klt, "run_klt", boom)
    second = vo.run_vo(clip.video_path, clip.intrinsics_path, **kw)
    assert second.from_cache
    np.testing.assert_array_equal(second.trajectory.T, first.trajectory.T)
    np.testing.assert_array_equal(second.trajectory.t, first.trajectory.t)
    with pytest.raises(AssertionError):  # other settings: a different key, VO runs
        vo.run_vo(clip.video_path, clip.intrinsics_path, **{**kw, "max_frames": 29})


def test_unreadable_video_and_missing_intrinsics(clip, tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all" * 100)
    for path in (junk, tmp_path / "missing.mp4"):
        with pytest.raises(VOError, match="video|frames"):
            vo.run_vo(path, clip.intrinsics_path, method="klt", use_cache=False, progress=False)
    with pytest.raises(VOError, match="intrinsics"):
        vo.run_vo(clip.video_path, None, method="klt", use_cache=False, progress=False)
    with pytest.raises(VOError, match="intrinsics file not found"):
        vo.run_vo(clip.video_path, tmp_path / "none.yaml", method="klt", use_cache=False, progress=False)
    wrong = CameraIntrinsics(fx=500.0, fy=500.0, cx=319.5, cy=239.5, width=640, height=480)
    with pytest.raises(VOError, match="640x480"):
        vo.run_vo(clip.video_path, wrong, method="klt", use_cache=False, progress=False)
    with pytest.raises(VOError, match="unknown VO method"):
        vo.run_vo(clip.video_path, clip.intrinsics_path, method="orb", use_cache=False, progress=False)


def test_too_few_registered_frames(clip, tmp_path):
    with pytest.raises(VOError, match=r"registered 0 of 3 frames \(0%\).*no initial pair"):
        vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt", max_frames=3, use_cache=False, progress=False)


def test_failed_vo_is_not_cached(clip, tmp_path):
    """A VO run that fails (too few registered frames) leaves no cache entry: a rerun tries again."""
    cache = tmp_path / "cache"
    for _ in range(2):
        with pytest.raises(VOError, match="registered 0 of 3 frames"):
            vo.run_vo(clip.video_path, clip.intrinsics_path, method="klt", max_frames=3, cache_dir=cache, progress=False)
        assert not cache.exists() or not list(cache.iterdir())


def test_tracking_loss_is_reported(clip, tmp_path):
    """Frames go black halfway: KLT loses track and says where and what fraction registered."""
    path = tmp_path / "lost.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (320, 240))
    for fr in iter_frames(clip.video_path, max_frames=40):
        writer.write(fr.image if fr.index < 30 else np.zeros_like(fr.image))
    writer.release()
    with pytest.raises(VOError, match=r"registered 30 of 40 frames \(75%\).*tracking lost at frame 30"):
        vo.run_vo(path, clip.intrinsics_path, method="klt", min_registered_fraction=0.9, use_cache=False,
                  progress=False)


def test_resize_scales_intrinsics(clip):
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    half = scale_intrinsics(intr, 160, 120)
    assert (half.fx, half.cx, half.cy) == (125.0, 79.5, 59.5)
    frames = list(iter_frames(clip.video_path, stride=3, resize=0.5, max_frames=4))
    assert [f.index for f in frames] == [0, 3, 6, 9] and frames[0].image.shape == (120, 160, 3)
    np.testing.assert_allclose([f.t for f in frames], np.array([0, 3, 6, 9]) / FPS, atol=1e-3)
