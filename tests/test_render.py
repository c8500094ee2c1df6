"""Renderer: video read-back (count, size, timestamps), determinism, geometry and z-buffer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from springgraph.formats import CameraIntrinsics, read_intrinsics
from springgraph.lie import make_T, so3_exp
from springgraph.render import (
    Scene,
    TexturedPlane,
    default_scene,
    frame_times,
    interpolate_poses,
    RenderSettings,
    SensorNoise,
    render_frames,
    render_video,
    synthetic_camera_path,
)
from springgraph.trajectory import Trajectory


def _intr(w: int = 160, h: int = 120, f: float = 120.0) -> CameraIntrinsics:
    return CameraIntrinsics(fx=f, fy=f, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    traj = synthetic_camera_path(seconds=1.0, rate_hz=360.0, seed=1)
    out = tmp_path_factory.mktemp("render") / "clip"
    return render_video(traj, _intr(320, 240, 250.0), out, fps=15, seed=3, progress=False), traj


def test_video_reads_back_with_count_size_and_timestamps(rendered):
    res, traj = rendered
    assert res.video_path.is_file() and res.intrinsics_path.is_file()
    n_expected = len(frame_times(traj, 15))
    assert n_expected == 16 and len(res.T_w_c_frames) == n_expected
    cap = cv2.VideoCapture(str(res.video_path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == n_expected
    stamps, shapes = [], set()
    while True:
        ok, img = cap.read()
        if not ok:
            break
        stamps.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
        shapes.add(img.shape)
    cap.release()
    assert len(stamps) == n_expected and shapes == {(240, 320, 3)}
    np.testing.assert_allclose(stamps, np.arange(n_expected) / 15.0, atol=1e-3)
    np.testing.assert_allclose(res.T_w_c_frames.t - res.container_t0_s, np.arange(n_expected) / 15.0, atol=1e-9)
    intr = read_intrinsics(res.intrinsics_path)
    assert (intr.width, intr.height) == (320, 240) and intr.fx == pytest.approx(250.0)


def test_render_is_seeded_and_deterministic():
    traj = synthetic_camera_path(seconds=0.2, seed=0)
    def frames(seed):
        scene = default_scene(seed, center_w=traj.positions.mean(axis=0), texel_m=0.03)
        return [f for _, _, f in render_frames(traj, _intr(), fps=10, scene=scene, seed=seed,
                                                 settings=RenderSettings(noise=SensorNoise(4000, 5)))]

    a, b, c = frames(5), frames(5), frames(6)
    assert len(a) == 3
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])
    assert a[0].std() > 20  # textured, not blank


def _two_plane_scene() -> Scene:
    def flat(bgr, shape=(16, 16)):
        return np.full(shape + (3,), bgr, np.uint8)

    near = TexturedPlane(make_T(np.eye(3), [0.0, 0.0, 1.0]), (0.5, 0.5), flat((0, 0, 255)))
    far = TexturedPlane(make_T(np.eye(3), [0.0, 0.0, 3.0]), (10.0, 10.0), flat((255, 0, 0)))
    return Scene(planes=(far, near))  # far first: the z-buffer, not the order, decides


def test_plane_projection_and_zbuffer():
    intr = _intr(160, 120, 100.0)
    traj = Trajectory(np.array([0.0, 1.0]), np.stack([np.eye(4), np.eye(4)]))  # optical axis = world z
    (_, _, img), _ = list(render_frames(traj, intr, fps=1, scene=_two_plane_scene()))
    assert tuple(img[60, 80]) == (0, 0, 255)  # near plane in front at the centre
    assert tuple(img[5, 5]) == (255, 0, 0)  # far plane around it
    # near plane's edge x = 0.25 m at z = 1 m projects to u = cx + f * 0.25 = 104.5
    row = img[60, :, 2].astype(int)
    edge = np.nonzero(row < 128)[0]
    assert edge[edge > 80][0] in (104, 105, 106)


def test_motion_blur_and_noise_options():
    traj = synthetic_camera_path(seconds=0.1, seed=0, speed_mps=2.0)
    scene = default_scene(2, center_w=traj.positions.mean(axis=0), texel_m=0.02)
    sharp = next(render_frames(traj, _intr(), fps=10, scene=scene))[2]
    blur = next(render_frames(traj, _intr(), fps=10, scene=scene, settings=RenderSettings(exposure_s=0.1)))[2]
    noisy = next(render_frames(traj, _intr(), fps=10, scene=scene, settings=RenderSettings(noise=SensorNoise(1000, 20))))[2]
    lap = lambda im: cv2.Laplacian(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY), cv2.CV_64F).var()
    assert lap(blur) < lap(sharp)
    # read noise alone is 20 / (1000 / 255) = 5.1 DN; shot noise adds sqrt(S / 3.9) (S ~ 128: 5.7 DN)
    assert 5.0 < np.std(noisy.astype(float) - sharp) < 10.0


def test_interpolate_poses_slerp_and_range():
    R1 = so3_exp(np.array([0.0, 0.0, 0.4]))
    traj = Trajectory(np.array([0.0, 1.0]), np.stack([np.eye(4), make_T(R1, [1.0, 2.0, 0.0])]))
    mid = interpolate_poses(traj, np.array([0.5]))[0]
    np.testing.assert_allclose(mid[:3, :3], so3_exp(np.array([0.0, 0.0, 0.2])), atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], [0.5, 1.0, 0.0])
    with pytest.raises(ValueError):
        interpolate_poses(traj, np.array([1.5]))


def test_failed_render_leaves_no_output(tmp_path):
    traj = synthetic_camera_path(seconds=0.2)
    bad = CameraIntrinsics(fx=100, fy=100, cx=50, cy=50)  # no image size
    with pytest.raises(ValueError):
        render_video(traj, bad, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
