"""What a user sees (issue 15, part 4): ``--rerun FILE.rrd`` and the plots' truth overlay.

The recording is read back from the file (``rerun.chunk.RrdReader``) and its values compared with the solve's;
the estimator and VO are faked (tests/test_outputs.py's fakes), so every test takes a second or two.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import springgraph.outputs as outputs
import springgraph.pipeline  # noqa: F401  imported now, so the lazy CLI imports find the patched module attributes
from springgraph.cli.main import main
from springgraph.formats import CameraIntrinsics, write_tum
from springgraph.lie import make_T, so3_exp
from springgraph.pipeline import GroundTruth, residual_figure, trajectory_title
from springgraph.plots import trajectory_figure
from springgraph.trajectory import Trajectory
from springgraph.truth_overlay import truth_overlay
from test_outputs import _fake_metrics, _fake_result, _fake_solve_video, _FakeProblem, _listing, _solve_args, _traj

# yaw 0.7 rad about z and an offset: what a 4-DoF alignment removes
T_GT_W = make_T(so3_exp(np.array([0.0, 0.0, 0.7])), np.array([1.0, -2.0, 0.3]))
# gravity flipped: half a turn about x, which no 4-DoF alignment removes
T_FLIP = make_T(so3_exp(np.array([np.pi, 0.0, 0.0])), np.zeros(3))


def _read(path: Path) -> dict[str, list]:
    """``{entity path: [pyarrow RecordBatch, ...]}`` of a ``.rrd`` file, read back with rerun-sdk."""
    chunk = pytest.importorskip("rerun.chunk")
    if not hasattr(chunk, "RrdReader"):
        pytest.skip("this rerun-sdk has no rerun.chunk.RrdReader")
    out: dict[str, list] = {}
    for ch in chunk.RrdReader(str(path)).stream():
        out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return out


def _column(batches: list, name: str) -> list:
    """Every row of component column ``name`` over the chunks of one entity."""
    return [row for b in batches if name in b.schema.names for row in b.column(name).to_pylist()]


def _series(rec: dict[str, list], entity: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t [s], value)`` of a one-value Scalars entity, sorted by time."""
    ns = [b.column("time").to_numpy(zero_copy_only=False).astype("timedelta64[ns]").astype(np.int64)
          for b in rec[entity]]
    t = np.concatenate(ns) / 1e9
    v = np.array([row[0] for row in _column(rec[entity], "Scalars:scalars")])
    order = np.argsort(t)
    return t[order], v[order]


def _solved(seconds: float = 2.0) -> tuple[Trajectory, object]:
    """A VO trajectory and a fake solve of it with distinct scale, sigma and gravity (camera = base + 2 cm)."""
    vo = _traj(seconds)
    result = _fake_result(vo)
    result.scale, result.scale_sigma, result.gravity_sigma_deg = 2.5, 0.03, 0.8
    result.gravity_vo = np.array([0.0, 0.6, -0.8])
    cam = result.base.T @ make_T(np.eye(3), np.array([0.0, 0.0, 0.02]))
    result.camera = Trajectory(result.base.t, cam)
    return vo, result


# --- the recording, read back ----------------------------------------------------------------------


def test_recording_holds_the_solve(tmp_path):
    pytest.importorskip("rerun")
    from springgraph.rerun_log import build_recording, write_recording

    vo, result = _solved()
    result.segments = [dict(start=0.0, end=0.9, used=True, scale=2.4, gravity_sigma_deg=1.1),
                       dict(start=1.2, end=1.3, used=False, status="dropped: shorter than min_vo_segment")]
    truth = GroundTruth(result.base.transformed(T_GT_W), result.camera.transformed(T_GT_W))
    path = write_recording(tmp_path / "sub" / "run.rrd",
                           build_recording(result, vo=vo, truth=truth, metrics={"scale_gt": 2.4, "err_G_deg": 1.5},
                                           summary="scale 2.5"))
    rec = _read(path)
    n = len(result.base)
    t, scale = _series(rec, "/scale_m_per_vo_unit/estimate")
    np.testing.assert_allclose(t, result.base.t, atol=1e-9)
    np.testing.assert_array_equal(scale, np.full(n, 2.5))
    np.testing.assert_allclose(_series(rec, "/scale_m_per_vo_unit/plus_1_sigma")[1], 2.53)
    np.testing.assert_allclose(_series(rec, "/scale_m_per_vo_unit/minus_1_sigma")[1], 2.47)
    np.testing.assert_allclose(_series(rec, "/scale_m_per_vo_unit/truth")[1], 2.4)
    np.testing.assert_allclose(_series(rec, "/gravity_deg/sigma")[1], 0.8)
    np.testing.assert_allclose(_series(rec, "/gravity_deg/error_vs_truth")[1], 1.5)
    np.testing.assert_allclose([_series(rec, f"/gravity_vo/{a}")[1][0] for a in "xyz"], [0.0, 0.6, -0.8])
    t_seg, s_seg = _series(rec, "/scale_m_per_vo_unit/segment_1")  # a segment's own estimate over its span
    np.testing.assert_allclose(t_seg, [0.0, 0.9])
    np.testing.assert_array_equal(s_seg, [2.4, 2.4])
    np.testing.assert_array_equal(_series(rec, "/gravity_deg/segment_1_sigma")[1], [1.1, 1.1])
    assert "/scale_m_per_vo_unit/segment_2" not in rec  # dropped: no estimate of its own
    # the spring: 2 cm along the base's z at every stamp, no rotation; the truth the same (frame-free)
    np.testing.assert_allclose(_series(rec, "/spring_deflection_mm/estimate")[1], 20.0, atol=1e-9)
    np.testing.assert_allclose(_series(rec, "/spring_deflection_deg/estimate")[1], 0.0, atol=1e-6)
    np.testing.assert_allclose(_series(rec, "/spring_deflection_mm/truth")[1], 20.0, atol=1e-9)
    # poses: one transform per VO stamp; the VO camera mapped by the estimate's scale
    base_xyz = np.array([row[0] for row in _column(rec["/world/base"], "Transform3D:translation")])
    np.testing.assert_allclose(base_xyz, result.base.positions, atol=1e-5)
    vo_xyz = np.array([row[0] for row in _column(rec["/world/vo_camera"], "Transform3D:translation")])
    np.testing.assert_allclose(vo_xyz, 2.5 * vo.positions, atol=1e-5)
    # the truth, 4-DoF aligned back onto the estimate: it lies on the estimate
    truth_xyz = np.array([row[0] for row in _column(rec["/world/truth/camera"], "Transform3D:translation")])
    np.testing.assert_allclose(truth_xyz, result.camera.positions, atol=1e-5)
    for name in ("base", "camera", "vo_camera", "truth_base", "truth_camera"):
        strips = _column(rec[f"/world/paths/{name}"], "LineStrips3D:strips")
        assert len(strips) == 1 and len(strips[0]) == 1 and len(strips[0][0]) == n, name
    assert _column(rec["/summary"], "TextDocument:text") == [["scale 2.5"]]
    assert not any("image" in e for e in rec)  # no video: no frames


def _noise_video(path: Path, frames: int = 12, size: tuple[int, int] = (64, 48), fps: float = 30.0) -> Path:
    rng = np.random.default_rng(7)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for _ in range(frames):
        writer.write(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    writer.release()
    return path


def test_recording_holds_video_frames(tmp_path):
    pytest.importorskip("rerun")
    from springgraph.rerun_log import build_recording, write_recording

    vo, result = _solved(0.4)
    video = _noise_video(tmp_path / "clip.mp4")
    intr = CameraIntrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    path = write_recording(tmp_path / "run.rrd", build_recording(result, vo=vo, video=video, intrinsics=intr,
                                                                 frame_stride=3, max_width=32))
    rec = _read(path)
    blobs = _column(rec["/world/camera/image"], "EncodedImage:blob")
    assert len(blobs) == 4  # frames 0, 3, 6, 9 of 12
    image = cv2.imdecode(np.frombuffer(bytes(blobs[0][0]), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (24, 32, 3)  # downsampled to max_width
    K = np.array(_column(rec["/world/camera/image"], "Pinhole:image_from_camera")[0][0]).reshape(3, 3).T
    np.testing.assert_allclose(K[[0, 1, 0, 1], [0, 1, 2, 2]], [25.0, 25.0, 15.5, 11.5])  # intrinsics halved


# --- the CLI: checked before compute, written after the results -----------------------------------


@pytest.fixture()
def vo_and_gt(tmp_path) -> tuple[Path, Path]:
    """A VO file (VO units = m) and a truth folder: the same motion in another yaw and origin."""
    vo = _traj()
    write_tum(tmp_path / "inputs" / "vo.tum", vo)
    write_tum(tmp_path / "gt" / "base.tum", vo.transformed(T_GT_W))
    write_tum(tmp_path / "gt" / "camera.tum", vo.transformed(T_GT_W))
    return tmp_path / "inputs" / "vo.tum", tmp_path / "gt"


def test_solve_writes_the_recording(tmp_path, vo_and_gt, monkeypatch, capsys):
    pytest.importorskip("rerun")
    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", _FakeProblem)
    vo_file, gt = vo_and_gt
    rrd, out = tmp_path / "run.rrd", tmp_path / "out"
    assert main(_solve_args(vo_file, out, "--gt", str(gt), "--rerun", str(rrd))) == 0
    assert f"Rerun recording: {rrd}" in capsys.readouterr().out
    summary = json.loads((out / "result.json").read_text())
    rec = _read(rrd)
    np.testing.assert_array_equal(_series(rec, "/scale_m_per_vo_unit/estimate")[1], summary["scale"])
    np.testing.assert_allclose(_series(rec, "/gravity_deg/sigma")[1], summary["gravity_sigma_deg"])
    metrics = json.loads((out / "metrics.json").read_text())
    np.testing.assert_allclose(_series(rec, "/scale_m_per_vo_unit/truth")[1], metrics["scale_gt"])
    assert "/world/truth/base" in rec and "/world/paths/truth_camera" in rec
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_rerun_existing_file_refused_before_compute(tmp_path, vo_and_gt, monkeypatch, capsys):
    pytest.importorskip("rerun")  # without it the refusal names the missing extra (the next test)
    class NeverCalled(_FakeProblem):
        def solve(self):
            raise AssertionError("the solve ran before the --rerun path was checked")

    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", NeverCalled)
    def never_demo(*args, **kwargs):
        raise AssertionError("the demo ran before the --rerun path was checked")

    monkeypatch.setattr("springgraph.demo.run_demo", never_demo)
    vo_file, _ = vo_and_gt
    rrd = tmp_path / "taken.rrd"
    rrd.write_bytes(b"an earlier recording")
    before = _listing(tmp_path)
    assert main(_solve_args(vo_file, tmp_path / "out", "--rerun", str(rrd))) == 2
    assert main(["demo", "--no-progress", "--out", str(tmp_path / "demo"), "--rerun", str(rrd)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(f"output file {rrd} exists" in e and "--overwrite" in e for e in err)
    assert _listing(tmp_path) == before  # nothing written, the old recording kept


def test_rerun_without_rerun_sdk_refused_before_compute(tmp_path, vo_and_gt, monkeypatch, capsys):
    real = outputs.importlib.util.find_spec
    monkeypatch.setattr(outputs.importlib.util, "find_spec",
                        lambda name, *a: None if name == "rerun" else real(name, *a))
    vo_file, _ = vo_and_gt
    before = _listing(tmp_path)
    assert main(_solve_args(vo_file, tmp_path / "out", "--rerun", str(tmp_path / "run.rrd"))) == 2
    assert "--rerun needs rerun-sdk, which is not installed: install springgraph[viz]" in capsys.readouterr().err
    assert _listing(tmp_path) == before


def test_failed_recording_keeps_the_results(tmp_path, vo_and_gt, monkeypatch, capsys):
    pytest.importorskip("rerun")

    def broken(*args, **kwargs):
        raise ValueError("cannot log this")

    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", _FakeProblem)
    monkeypatch.setattr("springgraph.rerun_log.build_recording", broken)
    vo_file, _ = vo_and_gt
    rrd, out = tmp_path / "run.rrd", tmp_path / "out"
    assert main(_solve_args(vo_file, out, "--no-plots", "--rerun", str(rrd))) == 0
    assert f"warning: Rerun recording {rrd} failed and was not written (ValueError: cannot log this)" \
        in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "camera.tum", "residuals.npz", "result.json"]
    assert any("Rerun recording" in w for w in json.loads((out / "result.json").read_text())["warnings"])
    assert not rrd.exists()


def test_demo_writes_the_recording_with_video_frames(tmp_path, monkeypatch, capsys):
    pytest.importorskip("rerun")
    monkeypatch.setattr("springgraph.demo.solve_video", _fake_solve_video)
    monkeypatch.setattr("springgraph.demo.ground_truth_metrics_from_dir", _fake_metrics)
    out, rrd = tmp_path / "demo", tmp_path / "demo" / "demo.rrd"  # inside --out: written after the folder
    assert main(["demo", "--seconds", "2", "--no-progress", "--out", str(out), "--rerun", str(rrd)]) == 0
    assert f"rerun       {rrd}" in capsys.readouterr().out
    rec = _read(rrd)
    assert len(_column(rec["/world/camera/image"], "EncodedImage:blob")) == 20  # 2 s at 30 fps, every 3rd
    assert len(_column(rec["/world/camera/image"], "Pinhole:image_from_camera")) == 1
    np.testing.assert_allclose(_series(rec, "/scale_m_per_vo_unit/truth")[1], 1.0)  # the (fake) metrics
    assert sorted(p.name for p in out.iterdir()) == ["demo.rrd", "sim", "solve", "video"]


# --- the plots: truth overlay, labels, legends ----------------------------------------------------


def test_truth_overlay_undoes_yaw_and_offset_but_shows_a_flip():
    vo, result = _solved()
    right = truth_overlay(result.base, result.camera, result.base.transformed(T_GT_W),
                          result.camera.transformed(T_GT_W))
    np.testing.assert_allclose(right["camera"].positions, result.camera.positions, atol=1e-9)
    flipped = truth_overlay(result.base, result.camera, result.base.transformed(T_FLIP),
                            result.camera.transformed(T_FLIP))
    assert np.abs(flipped["camera"].positions - result.camera.positions).max() > 0.01  # the flip stays visible


def test_trajectory_figure_with_truth_has_truth_lines_labels_and_legend():
    vo, result = _solved()
    truth = truth_overlay(result.base, result.camera, result.base.transformed(T_FLIP), result.camera)
    fig = trajectory_figure({"base": result.base, "camera": result.camera}, ("xz", "xy"),
                            trajectory_title(result, _fake_metrics()), truth=truth)
    for ax in fig.axes:
        labels = [ln.get_label() for ln in ax.lines if not ln.get_label().startswith("_")]
        assert labels == ["base", "base (truth)", "camera", "camera (truth)"]
        assert ax.get_xlabel().endswith("(m)") and ax.get_ylabel().endswith("(m)")
        est, gt = ax.lines[0], ax.lines[2]  # base and its truth: same colour, truth dashed
        assert est.get_color() == gt.get_color() and gt.get_linestyle() == "--"
    legend = fig.axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["base", "base (truth)", "camera", "camera (truth)"]
    assert fig._suptitle.get_text() == ("estimate: scale 2.5 +- 0.03 m/VO unit (truth 1), gravity sigma 0.8 deg "
                                        "(error vs truth 0.5 deg)")
    plain = trajectory_figure({"base": result.base}, ("xz",))
    assert [ln.get_label() for ln in plain.axes[0].lines if not ln.get_label().startswith("_")] == ["base"]


def test_residual_figure_labels_every_axis_and_legend():
    vo, result = _solved()
    fig = residual_figure(result)
    for ax in fig.axes:
        assert ax.get_ylabel(), "an axis without a label"
    assert fig.axes[2].get_xlabel() == "t [s]"
    legends = [ax.get_legend() for ax in fig.axes[:3]]
    assert all(lg is not None for lg in legends)
    assert [t.get_text() for t in legends[2].get_texts()] == ["rot [deg]", "trans [VO units]"]
