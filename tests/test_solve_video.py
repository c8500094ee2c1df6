"""``springgraph solve --video``: error paths (clear message, exit code 2, no output folder) and end-to-end accuracy."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from springgraph.cli.main import main
from springgraph.formats import CameraIntrinsics, read_tum
from springgraph.render import render_video, synthetic_camera_path
from springgraph.rig import load_rig
from springgraph.simulator import simulate, write_simulation
from springgraph.training import default_model_path
from springgraph.vo.video import iter_frames

RIG = str(Path(__file__).resolve().parents[1] / "configs" / "rig.yaml")


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    traj = synthetic_camera_path(seconds=2.0, seed=3)
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=159.5, cy=119.5, width=320, height=240)
    return render_video(traj, intr, tmp_path_factory.mktemp("clip") / "clip", fps=20, seed=3, progress=False)


def _solve(args, capsys):
    rc = main(["solve", *args, "--exact-rig", RIG, "--vo", "klt", "--no-plots"])
    return rc, capsys.readouterr().err


def test_unreadable_video(tmp_path, capsys, clip):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00garbage" * 500)
    out = tmp_path / "out"
    rc, err = _solve(["--video", str(junk), "--intrinsics", str(clip.intrinsics_path), "--out", str(out),
                      "--vo-cache", str(tmp_path / "cache")], capsys)
    assert rc == 2 and "error" in err and ("video" in err or "frames" in err)
    assert not out.exists()


def test_missing_intrinsics(tmp_path, capsys, clip):
    out = tmp_path / "out"
    rc, err = _solve(["--video", str(clip.video_path), "--out", str(out)], capsys)
    assert rc == 2 and "intrinsics" in err
    assert not out.exists()


def test_vo_losing_track_says_fraction_and_writes_nothing(tmp_path, capsys, clip):
    lost = tmp_path / "lost.mp4"
    writer = cv2.VideoWriter(str(lost), cv2.VideoWriter_fourcc(*"mp4v"), 20, (320, 240))
    for fr in iter_frames(clip.video_path):
        writer.write(fr.image if fr.index < 15 else np.zeros_like(fr.image))
    writer.release()
    out = tmp_path / "out"
    rc, err = _solve(["--video", str(lost), "--intrinsics", str(clip.intrinsics_path), "--out", str(out),
                      "--vo-cache", str(tmp_path / "cache")], capsys)
    assert rc == 2 and "registered" in err and "%" in err
    assert not out.exists()


# From-video accuracy on a short KLT clip (6 s, 30 fps, 320x240, pattern C, smooth base, shipped DFN), as the
# issue-5 closing note reports it: seeds 1-3 measured err_s 0.022 / 0.030 / 0.027 and err_G 5.7 / 8.9 / 15.0 deg,
# with the truth inside 3 sigma in all three. The tolerances below are that report, not the goal (3 %, 1 deg).
VIDEO_ERR_S_TOL = 0.06
VIDEO_ERR_G_TOL_DEG = 20.0


def test_solve_video_end_to_end_recovers_scale_and_gravity(tmp_path, capsys):
    """Simulated rig -> rendered clip -> ``solve --video`` (KLT VO, shipped DFN) -> all outputs; scale and gravity
    within the reported from-video tolerances and inside the estimator's own 3-sigma bounds."""
    rig = load_rig(RIG)
    sim = simulate(rig, "C", seconds=6.0, seed=1, handheld=0.0)
    write_simulation(sim, tmp_path / "sim")
    intr = CameraIntrinsics(fx=250.0, fy=250.0, cx=160.0, cy=120.0, width=320, height=240)
    clip = render_video(sim.camera, intr, tmp_path / "video", fps=30, seed=1, progress=False)
    assert abs(clip.container_t0_s) < 1e-9  # the truth's stamps are the container's: --gt needs no offset
    out = tmp_path / "out"
    rc = main(["solve", "--video", str(clip.video_path), "--intrinsics", str(clip.intrinsics_path),
               "--model", str(default_model_path()), "--vo", "klt", "--out", str(out), "--gt", str(tmp_path / "sim"),
               "--vo-cache", str(tmp_path / "cache")])
    assert rc == 0, capsys.readouterr().err
    for name in ("base.tum", "camera.tum", "vo.tum", "result.json", "metrics.json", "trajectories.png",
                 "residuals.png", "residuals.npz"):
        assert (out / name).is_file(), name
    result = json.loads((out / "result.json").read_text())
    for key in ("scale", "scale_sigma", "R_w_vo", "gravity_vo", "gravity_sigma_deg", "cost", "iterations",
                "converged", "warnings", "vo"):
        assert key in result, key
    assert abs(np.linalg.norm(result["gravity_vo"]) - 1) < 1e-9 and result["scale"] > 0
    assert result["vo"]["registered_fraction"] >= 0.8
    vo = read_tum(out / "vo.tum")
    assert len(read_tum(out / "base.tum")) == len(vo) == len(read_tum(out / "camera.tum"))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["err_s"] <= VIDEO_ERR_S_TOL, metrics["err_s"]
    assert metrics["err_G_deg"] <= VIDEO_ERR_G_TOL_DEG, metrics["err_G_deg"]
    assert metrics["err_s"] <= 3 * result["scale_sigma"] / result["scale"]
    assert metrics["err_G_deg"] <= 3 * result["gravity_sigma_deg"]
