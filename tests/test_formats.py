"""Trajectory and intrinsics file formats: round trips, fixtures, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from springgraph.errors import FormatError
from springgraph.formats import (
    CameraIntrinsics,
    read_euroc_gt,
    read_intrinsics,
    read_trajectory,
    read_tum,
    write_opencv_intrinsics,
    write_tum,
)
from springgraph.lie import make_T, so3_exp
from springgraph.trajectory import Trajectory

DATA = Path(__file__).parent / "data"
EUROC_K = (458.654, 457.296, 367.215, 248.375)
EUROC_D = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05)


def random_trajectory(n: int = 50, seed: int = 0, t0: float = 1403636580.0) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = t0 + np.cumsum(rng.uniform(0.01, 0.05, n))
    T = make_T(so3_exp(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)) * 3)
    return Trajectory(t, T)


def test_tum_round_trip(tmp_path):
    traj = random_trajectory()
    path = tmp_path / "a.tum"
    write_tum(path, traj, header="written by a test\nsecond line")
    back = read_tum(path)
    text = path.read_text().splitlines()
    assert text[0] == "# written by a test" and text[1] == "# second line"
    assert len(text[2].split()) == 8
    np.testing.assert_allclose(back.t, traj.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.T, traj.T, rtol=0, atol=1e-12)
    assert back.name == str(path)


def test_tum_fixture_with_comments_and_blank_lines():
    traj = read_tum(DATA / "traj_small.tum")
    assert len(traj) == 4
    np.testing.assert_allclose(traj.t, [1.0, 1.1, 1.2, 1.3])
    np.testing.assert_allclose(traj.positions[3], [0.3, 0.2, 0.05])
    # 0.2 rad about z
    np.testing.assert_allclose(traj.rotations[2][:2, :2], [[np.cos(0.2), -np.sin(0.2)], [np.sin(0.2), np.cos(0.2)]], atol=1e-9)
    assert read_trajectory(DATA / "traj_small.tum").t.tolist() == traj.t.tolist()


@pytest.mark.parametrize(
    "body, line, what",
    [
        ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", 3, "expected 8 columns"),
        ("1 0 0 0 0 0 0 1\n2 0 nan 0 0 0 0 1\n", 3, "NaN"),
        ("1 0 0 0 0 0 0 1\n2 0 inf 0 0 0 0 1\n", 3, "NaN/inf"),
        ("1 0 0 0 0 0 0 1\n2 0 abc 0 0 0 0 1\n", 3, "not a number"),
        ("1 0 0 0 0 0 0 1\n\n1 0 0 0 0 0 0 1\n", 4, "not after the previous"),
        ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", 3, "not after the previous"),
        ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 0\n", 3, "zero norm"),
    ],
)
def test_bad_tum_names_file_and_line(tmp_path, body, line, what):
    path = tmp_path / "bad.tum"
    path.write_text("# header\n" + body)
    with pytest.raises(FormatError) as exc:
        read_tum(path)
    msg = str(exc.value)
    assert f"{path}:{line}:" in msg and what in msg
    assert exc.value.line == line and exc.value.path == str(path)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(FormatError, match="not found"):
        read_tum(tmp_path / "nope.tum")
    (tmp_path / "empty.tum").write_text("# only a comment\n")
    with pytest.raises(FormatError, match="no poses"):
        read_trajectory(tmp_path / "empty.tum")


def test_euroc_read():
    traj = read_euroc_gt(DATA / "euroc_gt_small.csv")
    assert len(traj) == 3
    assert traj.t[0] == pytest.approx(1403636580.838555648, abs=1e-6)
    np.testing.assert_allclose(np.diff(traj.t), [0.0049997, 0.0050002], atol=1e-6)
    np.testing.assert_allclose(traj.positions[0], [4.688319, -1.786938, 0.783338])
    # quaternion wxyz -> R, compare with scipy (xyzw)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat([-0.153029, -0.827383, -0.082152, 0.534108]).as_matrix()
    np.testing.assert_allclose(traj.rotations[0], R, atol=1e-6)
    assert len(read_trajectory(DATA / "euroc_gt_small.csv")) == 3


def test_euroc_sniffed_and_bad_line(tmp_path):
    src = (DATA / "euroc_gt_small.csv").read_text()
    p = tmp_path / "gt.txt"  # no .csv extension: sniffed by commas
    p.write_text(src)
    assert len(read_trajectory(p)) == 3
    lines = src.splitlines()
    lines[2] = lines[2].replace("4.688177", "nan")
    p.write_text("\n".join(lines))
    with pytest.raises(FormatError, match=rf"{p}:3:.*NaN"):
        read_trajectory(p)
    lines = src.splitlines()
    lines[3] = "1403636580838555648,1,2,3,1,0,0,0"
    p.write_text("\n".join(lines))
    with pytest.raises(FormatError, match=rf"{p}:4:.*not after"):
        read_euroc_gt(p)


def _check_euroc_cam(intr: CameraIntrinsics) -> None:
    np.testing.assert_allclose([intr.fx, intr.fy, intr.cx, intr.cy], EUROC_K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(intr.dist, EUROC_D, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name", ["intrinsics_opencv.yaml", "camchain_kalibr.yaml", "intrinsics_plain.txt"])
def test_intrinsics_formats_agree(name):
    intr = read_intrinsics(DATA / name)
    _check_euroc_cam(intr)
    if name != "intrinsics_plain.txt":
        assert (intr.width, intr.height) == (752, 480)
    np.testing.assert_allclose(intr.K, [[EUROC_K[0], 0, EUROC_K[2]], [0, EUROC_K[1], EUROC_K[3]], [0, 0, 1]])


def test_opencv_fixture_matches_cv2_filestorage():
    fs = cv2.FileStorage(str(DATA / "intrinsics_opencv.yaml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    fs.release()
    np.testing.assert_allclose(read_intrinsics(DATA / "intrinsics_opencv.yaml").K, K)


def test_write_opencv_intrinsics_round_trip(tmp_path):
    intr = read_intrinsics(DATA / "camchain_kalibr.yaml")
    path = tmp_path / "out.yaml"
    write_opencv_intrinsics(path, intr)
    back = read_intrinsics(path)
    _check_euroc_cam(back)
    assert (back.width, back.height) == (752, 480)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), intr.K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fs.getNode("distortion_coefficients").mat().ravel(), intr.dist, rtol=0, atol=1e-15)
    assert int(fs.getNode("image_width").real()) == 752
    fs.release()
    # also without resolution and distortion
    write_opencv_intrinsics(path, CameraIntrinsics(500.0, 500.0, 320.0, 240.0))
    back = read_intrinsics(path)
    assert back.width is None and np.all(back.dist == 0)


@pytest.mark.parametrize(
    "text, match",
    [
        ("cam0:\n  camera_model: omni\n  intrinsics: [1, 1, 1, 1]\n", "cam.yaml:2: cam0.camera_model: 'omni' not supported"),
        ("cam0:\n  camera_model: pinhole\n  distortion_model: equidistant\n  intrinsics: [1, 1, 1, 1]\n", "equidistant"),
        ("cam0:\n  intrinsics: [1, 1, 1]\n", "fu, fv, pu, pv"),
        ("something: 3\n", "unrecognised intrinsics YAML"),
        ("500 500 320\n", "4 or 8 numbers"),
        ("500 500 320 x\n", "not a number"),
        (
            "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            "   data: [ 1., 0., 1., 0., 1., 1., 0., 0., 1. ]\n"
            "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0.1 ]\n",
            "k3",
        ),
    ],
)
def test_bad_intrinsics(tmp_path, text, match):
    path = tmp_path / "cam.yaml"
    path.write_text(text)
    with pytest.raises(FormatError, match=match) as exc:
        read_intrinsics(path)
    assert str(path) in str(exc.value)


def test_kalibr_other_camera(tmp_path):
    text = (DATA / "camchain_kalibr.yaml").read_text()
    path = tmp_path / "chain.yaml"
    path.write_text(text + text.replace("cam0:", "cam1:").replace("458.654", "400.0"))
    assert read_intrinsics(path, camera="cam1").fx == 400.0
    with pytest.raises(FormatError, match="no camera 'cam2'"):
        read_intrinsics(path, camera="cam2")
