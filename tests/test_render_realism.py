"""Realistic rendering: exposure-time motion blur, rolling shutter, sensor noise, frame rate, scene kinds, ranges.

The geometric tests use one textured plane ``z_w = 2 m`` with a vertical step edge at ``x_w = 0`` seen by a
camera at the origin looking along world z (optical frame = world frame at rest), so a camera moving along
``x`` at ``v`` [m/s] moves the edge by ``-f v / Z`` [px/s] and a camera turning about its ``y`` axis at
``omega`` [rad/s] moves it by about ``-f omega`` [px/s] near the image centre.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from springgraph.cli.main import main
from springgraph.errors import ConfigError
from springgraph.formats import CameraIntrinsics, read_tum, write_opencv_intrinsics
from springgraph.lie import make_T, so3_exp
from springgraph.render import (
    RENDER_INFO_NAME,
    FrameRenderer,
    RenderSettings,
    Scene,
    SceneKind,
    SensorNoise,
    TexturedPlane,
    default_scene,
    frame_times,
    interpolate_poses,
    read_render_info,
    render_frames,
    render_video,
    synthetic_camera_path,
)
from springgraph.trajectory import Trajectory

cv2.setNumThreads(1)

W, H, F = 160, 120, 100.0  # image [px], focal length [px]
Z_PLANE = 2.0  # [m]
FPS = 5.0  # long frame period, so exposures and readouts of 100 ms are allowed
T_STAMP = 0.4  # the frame (index 2 at 5 fps) whose edge sits at the image centre [s]


def _intr(w: int = W, h: int = H, f: float = F) -> CameraIntrinsics:
    return CameraIntrinsics(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)


def _edge_scene() -> Scene:
    """A 4 m x 4 m plane at z = 2 m: dark (40) for x_w < 0, bright (220) for x_w >= 0; 1 cm texels."""
    tex = np.full((400, 400, 3), 40, np.uint8)
    tex[:, 200:] = 220
    return Scene(planes=(TexturedPlane(make_T(np.eye(3), [0.0, 0.0, Z_PLANE]), (4.0, 4.0), tex),))


def _flat_scene(level: int) -> Scene:
    return Scene(planes=(TexturedPlane(make_T(np.eye(3), [0.0, 0.0, Z_PLANE]), (8.0, 8.0),
                                       np.full((64, 64, 3), level, np.uint8)),))


def _moving_camera(velocity_mps: float = 0.0, omega_y_rps: float = 0.0) -> Trajectory:
    """T_w_c at 360 Hz over [0, 1] s: x = v (t - T_STAMP), rotation Exp([0, omega (t - T_STAMP), 0])."""
    t = np.arange(361) / 360.0
    dt = t - T_STAMP
    R = so3_exp(np.stack([0 * dt, omega_y_rps * dt, 0 * dt], axis=1))
    p = np.stack([velocity_mps * dt, 0 * dt, 0 * dt], axis=1)
    return Trajectory(t, make_T(R, p))


def _frame_at_stamp(traj: Trajectory, settings: RenderSettings, scene: Scene, seed: int = 0) -> np.ndarray:
    """The frame stamped T_STAMP (grey, float)."""
    for t, _, img in render_frames(traj, _intr(), fps=FPS, scene=scene, seed=seed, settings=settings):
        if abs(t - T_STAMP) < 1e-9:
            return img
    raise AssertionError("no frame at T_STAMP")


def _edge_columns(grey: np.ndarray) -> np.ndarray:
    """Per row, the sub-pixel column where a dark-to-bright edge crosses the mid level (linear interpolation)."""
    lo, hi = 40.0, 220.0
    mid = 0.5 * (lo + hi)
    cols = []
    for row in grey:
        k = int(np.nonzero(row >= mid)[0][0])
        cols.append(k - 1 + (mid - row[k - 1]) / (row[k] - row[k - 1]))
    return np.array(cols)


def _grey(img: np.ndarray) -> np.ndarray:
    return img[..., 1].astype(float)  # the texture is grey: all channels equal


# ------------------------------------------------------------------------- motion blur


def test_blur_spreads_the_edge_by_velocity_times_exposure():
    v, exposure = 4.0, 0.1
    traj = _moving_camera(velocity_mps=v)
    sharp = _grey(_frame_at_stamp(traj, RenderSettings(), _edge_scene()))
    blur = _grey(_frame_at_stamp(traj, RenderSettings(exposure_s=exposure, max_subframes=64), _edge_scene()))
    expected_px = F * v * exposure / Z_PLANE  # box blur of length f v E / Z = 20 px

    def spread(img):  # edge width of a ramp: total step / steepest gradient (a box of length L gives L)
        d = np.abs(np.diff(img[H // 2]))
        return d.sum() / d.max()

    assert spread(sharp) < 2.0
    assert spread(blur) == pytest.approx(expected_px, rel=0.1)
    # mid-exposure convention: the blurred edge is centred where the sharp one is at the stamp
    np.testing.assert_allclose(np.median(_edge_columns(blur)), np.median(_edge_columns(sharp)), atol=0.5)
    energy = lambda im: float(np.mean(np.diff(im, axis=1) ** 2))
    assert energy(blur) < 0.2 * energy(sharp)


def test_zero_exposure_is_the_sharp_render_exactly():
    traj = synthetic_camera_path(seconds=0.5, seed=2, speed_mps=1.0)
    scene = default_scene(1, center_w=traj.positions.mean(axis=0), texel_m=0.03)
    renderer = FrameRenderer(scene, _intr())
    renderer.choose_levels(traj.positions)
    for t, T, img in render_frames(traj, _intr(), fps=10, scene=scene, settings=RenderSettings(exposure_s=0.0)):
        np.testing.assert_array_equal(img, renderer.render(interpolate_poses(traj, np.array([t]))[0]))
        np.testing.assert_allclose(T, interpolate_poses(traj, np.array([t]))[0])


# ------------------------------------------------------------------------- rolling shutter


def test_rolling_shutter_shears_a_vertical_edge_by_rate_times_readout():
    omega, readout = 1.0, 0.1
    traj = _moving_camera(omega_y_rps=omega)
    rs = _grey(_frame_at_stamp(traj, RenderSettings(readout_s=readout, row_bands=40), _edge_scene()))
    gs = _grey(_frame_at_stamp(traj, RenderSettings(), _edge_scene()))
    cols_rs, cols_gs = _edge_columns(rs), _edge_columns(gs)
    rows = np.arange(H)
    slope = np.polyfit(rows, cols_rs, 1)[0]
    # turning about +y_c moves scene points towards -u: du/dt = -f omega (near the centre), so
    # row r (seen readout (r + 0.5) / H - readout / 2 after the stamp) is shifted by -f omega readout / H per row
    assert slope == pytest.approx(-F * omega * readout / H, rel=0.05)
    assert np.ptp(cols_gs) < 0.1  # global shutter: a straight vertical edge
    # stamp convention: the middle rows see the pose at the stamp (within a band's half-height in time)
    mid = slice(H // 2 - 1, H // 2 + 1)
    np.testing.assert_allclose(cols_rs[mid].mean(), cols_gs[mid].mean(), atol=0.3)
    assert cols_rs[-1] < cols_rs[0]  # the bottom row shows the later pose


def test_row_bands_approach_the_per_row_definition():
    # brute force: row r from a full render at its own time t_r = t_k + ((r + 0.5) / H - 0.5) readout
    readout = 0.1
    traj = synthetic_camera_path(seconds=1.0, seed=5, speed_mps=1.5, wobble_deg=6.0)
    scene = default_scene(2, center_w=traj.positions.mean(axis=0), texel_m=0.03)
    renderer = FrameRenderer(scene, _intr())
    renderer.choose_levels(traj.positions)
    t_k = 0.4  # a frame time at FPS
    t_rows = t_k + ((np.arange(H) + 0.5) / H - 0.5) * readout
    brute = np.stack([renderer.render(T)[r] for r, T in enumerate(interpolate_poses(traj, t_rows))]).astype(float)

    def frame(**kw):
        for t, _, img in render_frames(traj, _intr(), fps=FPS, scene=scene, settings=RenderSettings(**kw)):
            if abs(t - t_k) < 1e-9:
                return img.astype(float)

    per_row = frame(readout_s=readout, row_bands=H)
    banded = frame(readout_s=readout, row_bands=24)
    gs = frame()
    assert np.abs(per_row - brute).max() <= 1  # one band per row is the definition (up to warp rounding)
    err_banded, err_gs = np.abs(banded - brute).mean(), np.abs(gs - brute).mean()
    assert err_gs > 5.0  # the readout visibly changes the frame
    assert err_banded < 0.2 * err_gs


def test_zero_readout_is_global_shutter():
    traj = _moving_camera(velocity_mps=1.0, omega_y_rps=0.5)
    gs = _frame_at_stamp(traj, RenderSettings(), _edge_scene())
    zero = _frame_at_stamp(traj, RenderSettings(readout_s=0.0, row_bands=40), _edge_scene())
    np.testing.assert_array_equal(gs, zero)


@pytest.mark.parametrize("dist", [(0.0, 0.0, 0.0, 0.0), (-0.25, 0.08, 0.001, -0.002)])
def test_row_bands_tile_the_frame_at_a_still_camera(dist):
    traj = synthetic_camera_path(seconds=0.5, seed=4)
    still = Trajectory(traj.t, np.repeat(traj.T[:1], len(traj), axis=0))
    scene = default_scene(3, center_w=still.positions[0], texel_m=0.03)
    i = _intr()
    intr = CameraIntrinsics(fx=i.fx, fy=i.fy, cx=i.cx, cy=i.cy, dist=np.array(dist), width=W, height=H)
    gs = next(render_frames(still, intr, fps=10, scene=scene))[2]
    rs = next(render_frames(still, intr, fps=10, scene=scene, settings=RenderSettings(readout_s=0.05, row_bands=7)))[2]
    # bands at one pose reassemble the global-shutter frame (up to the warp's fixed-point rounding: +-1 DN)
    diff = np.abs(gs.astype(int) - rs.astype(int))
    assert diff.max() <= 1 and np.mean(diff > 0) < 1e-3


# ------------------------------------------------------------------------- noise


def test_noise_is_seeded_and_its_std_matches_shot_plus_read():
    traj = _moving_camera()
    noise = SensorNoise(full_well_e=2000.0, read_noise_e=8.0)
    level = 128
    a = _frame_at_stamp(traj, RenderSettings(noise=noise), _flat_scene(level), seed=7).astype(float)
    b = _frame_at_stamp(traj, RenderSettings(noise=noise), _flat_scene(level), seed=7).astype(float)
    c = _frame_at_stamp(traj, RenderSettings(noise=noise), _flat_scene(level), seed=8).astype(float)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    g = 2000.0 / 255.0  # e-/DN
    model_std = np.sqrt(level / g + (8.0 / g) ** 2 + 1.0 / 12.0)  # shot + read + rounding [DN]
    assert noise.std_dn(level) == pytest.approx(np.sqrt(level / g + (8.0 / g) ** 2))
    assert a.std() == pytest.approx(model_std, rel=0.03)  # 57600 samples: the estimate's own spread is 0.3 %
    assert a.mean() == pytest.approx(level, abs=0.1)


# ------------------------------------------------------------------------- frame rate


@pytest.mark.parametrize("fps", [30.0, 60.0, 120.0])
def test_frame_rate_gives_count_and_stamps(fps):
    traj = synthetic_camera_path(seconds=1.0, seed=0)
    stamps = [t for t, _, _ in render_frames(traj, _intr(32, 24, 25.0), fps=fps,
                                             scene=_flat_scene(100))]
    assert len(stamps) == int(fps) + 1 == len(frame_times(traj, fps))
    np.testing.assert_allclose(stamps, np.arange(len(stamps)) / fps, atol=1e-12)


def test_render_video_records_its_settings_and_stamps(tmp_path):
    traj = synthetic_camera_path(seconds=0.5, seed=0)
    settings = RenderSettings(exposure_s=0.004, readout_s=0.01, noise=SensorNoise(6000, 5), scene=SceneKind.POOR)
    res = render_video(traj, _intr(64, 48, 50.0), tmp_path / "clip", fps=60, seed=1, settings=settings, progress=False)
    info = json.loads((tmp_path / "clip" / RENDER_INFO_NAME).read_text())
    assert info == res.info == read_render_info(res.video_path)
    assert (info["fps"], info["frames"], info["width"], info["height"]) == (60.0, 31, 64, 48)
    assert (info["exposure_ms"], info["readout_ms"], info["scene"]) == (4.0, 10.0, "poor")
    assert info["noise"]["full_well_e"] == 6000 and info["noise"]["read_noise_e"] == 5
    assert info["stamp"].startswith("mid-exposure of the middle row")
    cap = cv2.VideoCapture(str(res.video_path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 31
    cap.release()
    with open(res.video_path, "ab") as fh:  # another video under the same name: the sidecar no longer applies
        fh.write(b"\0")
    assert read_render_info(res.video_path) is None


# ------------------------------------------------------------------------- scenes


def test_poor_scene_has_fewer_corners_than_rich():
    traj = synthetic_camera_path(seconds=0.2, seed=0)
    intr = _intr(320, 240, 250.0)

    def corners(kind):
        scene = default_scene(0, center_w=traj.positions.mean(axis=0), kind=kind)
        img = next(render_frames(traj, intr, fps=10, scene=scene))[2]
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        pts = cv2.goodFeaturesToTrack(grey, 600, 0.005, 8.0, blockSize=7)  # the KLT front end's detector settings
        return 0 if pts is None else len(pts)

    rich, poor = corners(SceneKind.RICH), corners(SceneKind.POOR)
    assert rich > 300
    assert poor < 0.5 * rich


# ------------------------------------------------------------------------- ranges


def test_bad_values_raise_config_error_with_the_range():
    with pytest.raises(ConfigError, match=r"exposure = -1 is outside the allowed range \[0, 1\] s"):
        RenderSettings(exposure_s=-1.0)
    with pytest.raises(ConfigError, match=r"blur exposure = 50 is outside the allowed range \[0, 33\.3+\d*\] ms"):
        RenderSettings(exposure_s=0.05).check_for(30.0)
    with pytest.raises(ConfigError, match=r"rolling-shutter readout = 10 is outside .*\[0, 8\.3+\d*\] ms"):
        RenderSettings(readout_s=0.01).check_for(120.0)
    with pytest.raises(ConfigError, match=r"fps = 500 is outside the allowed range \[1, 240\] Hz"):
        RenderSettings().check_for(500.0)
    with pytest.raises(ConfigError, match=r"noise full well = 10 is outside the allowed range \[100, 1e\+06\] e-"):
        SensorNoise(10.0, 1.0)
    with pytest.raises(ValueError):
        RenderSettings(scene="medium")


def test_cli_records_render_settings_and_refuses_bad_ones(tmp_path, capsys):
    intr = tmp_path / "cam.yaml"
    write_opencv_intrinsics(intr, _intr(48, 36, 40.0))
    bad = tmp_path / "bad"
    assert main(["simulate", "--seconds", "0.5", "--out", str(bad), "--no-progress", "--video",
                 "--intrinsics", str(intr), "--fps", "60", "--rolling-shutter", "20"]) == 2
    assert "[0, 16.6" in capsys.readouterr().err and not bad.exists()
    assert main(["simulate", "--seconds", "0.5", "--out", str(bad), "--no-progress", "--blur-exposure", "5"]) == 2
    assert "need --video" in capsys.readouterr().err and not bad.exists()
    out = tmp_path / "sim"
    assert main(["simulate", "--seconds", "0.5", "--out", str(out), "--no-progress", "--video", "--intrinsics",
                 str(intr), "--fps", "60", "--blur-exposure", "4", "--rolling-shutter", "8", "--noise", "6000", "5",
                 "--scene", "poor"]) == 0
    truth = json.loads((out / "truth.json").read_text())
    info = json.loads((out / RENDER_INFO_NAME).read_text())
    assert truth["video"] == info
    assert (info["fps"], info["exposure_ms"], info["readout_ms"], info["scene"]) == (60.0, 4.0, 8.0, "poor")
    camera = read_tum(out / "camera.tum")
    assert info["frames"] == len(frame_times(camera, 60.0)) and info["container_t0_s"] == camera.t[0]
