"""``springgraph solve --video`` error paths: clear message, exit code 2, and no output folder."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from springgraph.cli.main import main
from springgraph.formats import CameraIntrinsics
from springgraph.render import render_video, synthetic_camera_path
from springgraph.video import iter_frames

RIG = "configs/rig.yaml"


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
