"""Bad inputs get a clear one-line error before any compute, degenerate results are flagged, JSON is strict.

One test per row of issue 13's table (inputs, JSON and messages), each asserting the message and that
the output folder is absent (or holds exactly the flagged result).
"""

from __future__ import annotations

import json
import pickle
import time
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import springgraph.cli.cmd_solve as cmd_solve
import springgraph.pipeline  # noqa: F401  imported now, so it binds the real SpringProblem (the CLI imports it lazily)
from springgraph.cli.exit_codes import EXIT_ERROR, EXIT_OK, EXIT_UNRELIABLE
from springgraph.cli.main import main
from springgraph.errors import ConfigError, FormatError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.formats import read_intrinsics, read_trajectory, read_tum, write_tum
from springgraph.jsonable import dumps_json, write_json
from springgraph.models.exact import ExactSpringModel
from springgraph.physics.effects import resolve_effects
from springgraph.physics.params import EFFECT_RANGES
from springgraph.rig import load_rig
from springgraph.simulator import MAX_RK4_STEPS, simulate
from springgraph.trajectory import Trajectory

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SOLVE_SMALL_VO = ["solve", "--trajectory", str(DATA / "traj_small.tum"), "--exact-rig", str(ROOT / "configs" / "rig.yaml")]
"""``springgraph solve`` of the small test VO with the default rig's exact model (the options each test adds follow)."""


def _strict_loads(text: str):
    """``json.loads`` that refuses NaN / Infinity (what a strict reader does)."""
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _static_vo(tmp_path: Path, seconds: float = 1.5) -> Path:
    t = np.arange(0.0, seconds, 1.0 / 30.0)
    path = tmp_path / "static.tum"
    write_tum(path, Trajectory(t, np.tile(np.eye(4), (len(t), 1, 1))))
    return path


# ------------------------------------------------------------------------------ strict JSON


def test_strict_json_writes_null_with_a_reason(tmp_path):
    d = {"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": np.float64("-inf")}, "e": np.arange(2),
         "s": float("nan"), "s_null_reason": "producer's own reason"}
    path = tmp_path / "x.json"
    write_json(path, d)
    back = _strict_loads(path.read_text())
    assert back["a"] is None and back["a_null_reason"] == "not a finite number: NaN"
    assert back["b"] == [1.0, None] and "1 value(s) not finite (+inf)" in back["b_null_reason"]
    assert back["c"] == {"d": None, "d_null_reason": "not a finite number: -inf"}
    assert back["e"] == [0, 1]
    assert back["s"] is None and back["s_null_reason"] == "producer's own reason"
    with pytest.raises(TypeError):
        dumps_json({"x": object()})
    assert not (tmp_path / "y.json").exists()


def _degenerate_problem(vo: Trajectory, model, config: SolveConfig | None = None, progress=None):
    """A real SpringProblem whose solve starts at rest (the initialisation search is skipped: test speed)."""
    cfg = SolveConfig(max_iterations=3, consistency_check=False, knot_systematic=False, reweight=False)

    class StartAtRest(SpringProblem):
        def solve(self, initial=None, yaw_reference=None):
            start = self.values_from(1.0, np.eye(3), np.tile(np.eye(4), (self.knots.count, 1, 1)))
            return super().solve(start if initial is None else initial, yaw_reference)

    return StartAtRest(vo, model, cfg, progress=progress)


def test_static_camera_is_flagged_with_strict_json(tmp_path, monkeypatch, capsys):
    """Static camera: no bare NaN in result.json (null + reason), reliable false with a readable
    reason (not "relative sigma nan > 0.05"), exit status 3 under --strict."""
    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", _degenerate_problem)  # what solve() builds
    vo = _static_vo(tmp_path)
    out = tmp_path / "out"
    rc = main(["solve", "--trajectory", str(vo), "--exact-rig", str(ROOT / "configs" / "rig.yaml"), "--out", str(out),
               "--no-plots", "--strict"])
    assert rc == EXIT_UNRELIABLE == 3
    printed = capsys.readouterr().out
    assert printed.startswith("UNRELIABLE RESULT") and "+- undetermined" in printed and "nan" not in printed
    text = (out / "result.json").read_text()
    r = _strict_loads(text)
    assert r["reliable"] is False
    assert r["scale_sigma"] is None and "singular" in r["scale_sigma_null_reason"]
    assert r["gravity_sigma_deg"] is None and "gravity_sigma_deg_null_reason" in r
    assert r["warnings"][0].startswith("unreliable: the scale and gravity uncertainty could not be computed")
    assert not any("nan" in w for w in r["warnings"])
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "camera.tum", "residuals.npz", "result.json"]


def test_exit_status_without_strict():
    assert cmd_solve.exit_status(reliable=False, strict=False) == EXIT_OK
    assert cmd_solve.exit_status(reliable=True, strict=True) == EXIT_OK
    assert cmd_solve.exit_status(reliable=False, strict=True) == EXIT_UNRELIABLE


# ------------------------------------------------------------------------------ parameter ranges


def test_huge_damping_is_a_range_error_before_compute(tmp_path, capsys):
    """``simulate --effect damping=1e9`` was a MemoryError ("Unable to allocate 20.1 TiB")."""
    out = tmp_path / "sim"
    t0 = time.perf_counter()
    rc = main(["simulate", "--seconds", "2", "--effect", "damping=1e9", "--out", str(out), "--no-progress"])
    assert rc == EXIT_ERROR and time.perf_counter() - t0 < 5.0
    assert "effect 'damping' = 1e+09 is outside the allowed range [0, 10]" in _error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("name, value", [(n, 1e9) for n in EFFECT_RANGES] + [("damping", -0.1), ("air_drag", -1.0)])
def test_every_effect_checks_its_range(name, value):
    rig = load_rig()
    with pytest.raises(ConfigError, match=rf"effect '{name}'.* = .* is outside the allowed range"):
        resolve_effects(rig, {name: value})


def test_simulation_step_budget(tmp_path):
    """A stiff rig or a very long recording is refused before anything is allocated."""
    with pytest.raises(ConfigError, match=r"RK4 steps .* more than the allowed"):
        simulate(load_rig(), "C", seconds=MAX_RK4_STEPS / 360.0, rate_hz=360.0)


def test_rig_yaml_values_checked_with_range(tmp_path, capsys):
    d = yaml.safe_load((ROOT / "configs" / "rig.yaml").read_text())
    d["mass"] = -0.15
    rig = tmp_path / "bad_rig.yaml"
    rig.write_text(yaml.safe_dump(d))
    out = tmp_path / "sim"
    assert main(["simulate", "--seconds", "2", "--rig", str(rig), "--out", str(out), "--no-progress"]) == EXIT_ERROR
    assert "bad_rig.yaml: rig: mass = -0.15 is outside the allowed range (0, 1000] kg" in _error_line(capsys)
    assert not out.exists()
    d["mass"] = 0.15
    d["spring"] = {"model": "diagonal", "k_rot": [1, 1, -1], "k_trans": [30, 30, 100]}
    rig.write_text(yaml.safe_dump(d))
    with pytest.raises(ConfigError, match="K6 .* must be symmetric positive definite"):
        load_rig(rig)


def test_solver_config_values_checked_with_range(tmp_path, capsys):
    cfg = tmp_path / "solve.yaml"
    cfg.write_text("max_iterations: 0\n")
    out = tmp_path / "out"
    rc = main(SOLVE_SMALL_VO + ["--config", str(cfg), "--out", str(out)])
    assert rc == EXIT_ERROR
    assert "solve.yaml: max_iterations = 0 is outside the allowed range [1, 1e+06]" in _error_line(capsys)
    assert not out.exists()
    with pytest.raises(ConfigError, match=r"consistency_alpha = 1.5 is outside the allowed range \(0, 1\)"):
        SolveConfig(consistency_alpha=1.5)


def test_discover_unknown_effect_lists_the_known_ones(tmp_path, capsys):
    """``discover --effects foo`` was a KeyError traceback."""
    out = tmp_path / "disc"
    rc = main(["discover", "--train", str(tmp_path / "a"), "--test", str(tmp_path / "b"), "--out", str(out),
               "--effects", "foo"])
    assert rc == EXIT_ERROR
    err = _error_line(capsys)
    assert "unknown effect(s) 'foo'" in err and "known effects: damping, coulomb_friction" in err
    assert not out.exists()


# ------------------------------------------------------------------------------ model files


class _NotPlainData:
    pass


@pytest.mark.parametrize("content, kind", [
    (b"hello, I am a text file\n", "a text file"),
    (bytes(np.random.default_rng(0).integers(0, 256, 3000).astype(np.uint8)), "not a torch archive"),
    (b"", "an empty file"),
    ("pickle", "it holds Python objects other than tensors"),
])
def test_model_file_that_is_not_a_model(tmp_path, capsys, content, kind):
    """A text file as model was "(IndexError: pop from empty list)" with torch's weights_only=False advice."""
    model = tmp_path / "model.pt"
    if content == "pickle":
        torch.save({"x": _NotPlainData()}, model, pickle_module=pickle)
    else:
        model.write_bytes(content)
    out = tmp_path / "out"
    rc = main(["solve", "--trajectory", str(DATA / "traj_small.tum"), "--model", str(model), "--out", str(out)])
    assert rc == EXIT_ERROR
    err = _error_line(capsys)
    assert f"model.pt: is not a springgraph model file ({kind}" in err
    assert "weights_only" not in err and "Error:" not in err
    assert not out.exists()


def test_model_for_another_rig_than_the_data(tmp_path, capsys):
    """The data carry a rig (a simulated truth.json): a model trained for another rig is refused."""
    gt = tmp_path / "sim"
    gt.mkdir()
    (gt / "truth.json").write_text(json.dumps({"rig_fingerprint": "0123456789abcdef"}))
    out = tmp_path / "out"
    rc = main(["solve", "--trajectory", str(DATA / "traj_small.tum"), "--out", str(out), "--gt", str(gt),
               "--model", str(ROOT / "springgraph" / "data" / "dfn_default.pt")])
    assert rc == EXIT_ERROR
    assert "not for this rig 0123456789abcdef" in _error_line(capsys)
    assert not out.exists()


def test_invalid_truth_json_names_file_and_line(tmp_path, capsys):
    gt = tmp_path / "sim"
    gt.mkdir()
    (gt / "truth.json").write_text('{\n  "rig_fingerprint": "abc",\n  oops\n}\n')
    rc = main(["solve", "--trajectory", str(DATA / "traj_small.tum"), "--out", str(tmp_path / "out"), "--gt", str(gt),
               "--exact-rig", str(ROOT / "configs" / "rig.yaml")])
    assert rc == EXIT_ERROR
    assert "truth.json:3: invalid JSON" in _error_line(capsys)


# ------------------------------------------------------------------------------ messages


def test_timestamp_errors_print_plain_numbers(tmp_path, capsys):
    """Timestamp errors showed ``np.float64(0.1)``."""
    bad = tmp_path / "vo.tum"
    bad.write_text("0.2 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n")
    out = tmp_path / "out"
    rc = main(["solve", "--trajectory", str(bad), "--exact-rig", str(ROOT / "configs" / "rig.yaml"), "--out", str(out)])
    assert rc == EXIT_ERROR
    err = _error_line(capsys)
    assert "vo.tum:2: timestamp 0.1 s is not after the previous one (0.2 s, line 1)" in err
    assert "np." not in err
    assert not out.exists()
    with pytest.raises(Exception, match=r"\(0.2 s -> 0.1 s\)") as exc:
        Trajectory(np.array([0.2, 0.1]), np.tile(np.eye(4), (2, 1, 1)), "x")
    assert "np." not in str(exc.value)


def test_corrupt_quaternion_is_refused_not_normalised(tmp_path):
    path = tmp_path / "q.tum"
    path.write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 7.071\n")
    with pytest.raises(FormatError, match=r"q.tum:2: quaternion norm 7.071 is not 1"):
        read_tum(path)


@pytest.mark.parametrize("text, line, match", [
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: x\n"
     "   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\n", 7, "camera_matrix.cols: not a number"),
    ("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n"
     "   dt: d\n   data: [ 500., 0., 3200., 0., 500., 240., 0., 0., 1. ]\n", 5, "principal point cx = 3200 px is outside"),
    ("cam0:\n  camera_model: pinhole\n  intrinsics: [458.6, 457.3, nan, 248.4]\n  resolution: [752, 480]\n", 3,
     "cam0.intrinsics: value is .nan. \\(NaN/inf not allowed\\)"),
    ("a: 2001-13-45\ncamera_matrix: [1]\n", None, "invalid YAML value"),
])
def test_intrinsics_errors_name_file_and_line(tmp_path, text, line, match):
    path = tmp_path / "cam.yaml"
    path.write_text(text)
    with pytest.raises(FormatError, match=match) as exc:
        read_intrinsics(path)
    assert exc.value.path == str(path) and exc.value.line == line


# ------------------------------------------------------------------------------ video


def test_unreadable_video_fails_before_the_model_loads(tmp_path, monkeypatch, capsys):
    """The error used to come after 10-17 s of model loading."""
    def no_model(*args, **kwargs):
        raise AssertionError("the model was loaded before the video was checked")

    monkeypatch.setattr("springgraph.training.load_model", no_model)  # cmd_solve imports both lazily
    monkeypatch.setattr("springgraph.models.exact.ExactSpringModel", no_model)
    junk = tmp_path / "clip.mp4"
    junk.write_bytes(b"this is not a video" * 200)
    out, cache = tmp_path / "out", tmp_path / "cache"
    t0 = time.perf_counter()
    rc = main(["solve", "--video", str(junk), "--intrinsics", str(DATA / "intrinsics_plain.txt"),
               "--model", str(ROOT / "springgraph" / "data" / "dfn_default.pt"), "--out", str(out),
               "--vo-cache", str(cache)])
    assert rc == EXIT_ERROR and time.perf_counter() - t0 < 3.0
    assert "clip.mp4: " in _error_line(capsys)
    assert not out.exists() and not cache.exists()


def test_bad_gt_folder_fails_before_the_solve(tmp_path, monkeypatch, capsys):
    """A ``--gt`` folder without base.tum (or with a malformed one) was found only after the whole solve (50-100 s)."""
    def no_solve(*args, **kwargs):
        raise AssertionError("the solve ran before --gt was checked")

    monkeypatch.setattr("springgraph.estimator.solve", no_solve)  # cmd_solve imports it lazily
    gt = tmp_path / "gt"
    gt.mkdir()
    out = tmp_path / "out"
    args = SOLVE_SMALL_VO + ["--gt", str(gt), "--out", str(out)]
    assert main(args) == EXIT_ERROR
    assert "gt/base.tum: file not found" in _error_line(capsys)
    (gt / "base.tum").write_text("0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n")
    (gt / "camera.tum").write_bytes((DATA / "traj_small.tum").read_bytes())
    assert main(args) == EXIT_ERROR
    assert "gt/base.tum:2: column 2: value is 'nan'" in _error_line(capsys)
    assert not out.exists()


def test_binary_rig_and_config_files_are_refused_in_one_line(tmp_path, capsys):
    """A rig or solve YAML that is not text was a UnicodeDecodeError traceback."""
    junk = bytes(np.random.default_rng(3).integers(128, 256, 300, dtype=np.uint8))
    rig, cfg = tmp_path / "rig.yaml", tmp_path / "solve.yaml"
    rig.write_bytes(junk)
    cfg.write_bytes(junk)
    out = tmp_path / "out"
    assert main(["simulate", "--seconds", "2", "--rig", str(rig), "--out", str(out), "--no-progress"]) == EXIT_ERROR
    assert "rig.yaml: not a YAML file of rig options: not UTF-8 text (byte 0x" in _error_line(capsys)
    rc = main(SOLVE_SMALL_VO + ["--config", str(cfg), "--out", str(out)])
    assert rc == EXIT_ERROR
    assert "solve.yaml: not a YAML file of solve options: not UTF-8 text (byte 0x" in _error_line(capsys)
    assert not out.exists()


def test_bad_stride_is_refused_first(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["solve", "--video", str(tmp_path / "none.mp4"), "--intrinsics", str(DATA / "intrinsics_plain.txt"),
               "--exact-rig", str(ROOT / "configs" / "rig.yaml"), "--out", str(out), "--stride", "0"])
    assert rc == EXIT_ERROR
    assert "--stride = 0 is outside the allowed range [1, 1e+06]" in _error_line(capsys)
    assert not out.exists()


def test_data_rig_from_the_video_folder(tmp_path):
    """``simulate --video`` writes truth.json beside video.mp4: that folder's rig is the data's rig."""
    (tmp_path / "truth.json").write_text(json.dumps({"rig_fingerprint": "feedfeedfeedfeed"}))
    args = Namespace(gt=None, video=str(tmp_path / "video.mp4"), trajectory=None)
    assert cmd_solve.data_rig_fingerprint(args) == "feedfeedfeedfeed"
    assert cmd_solve.data_rig_fingerprint(Namespace(gt=None, video=None, trajectory=None)) is None
    # ``simulate`` writes truth.json beside camera.tum too: a trajectory from that folder carries its rig
    args = Namespace(gt=None, video=None, trajectory=str(tmp_path / "camera.tum"))
    assert cmd_solve.data_rig_fingerprint(args) == "feedfeedfeedfeed"


def test_stamps_in_nanoseconds_are_refused_before_compute(tmp_path, capsys):
    """A TUM file with ns stamps read as seconds (frames 3e7 s apart) sized the camera spline by its span: 22 GB
    of memory in two minutes (``solve``), a 29 TiB allocation error (``simulate --base-trajectory``)."""
    tr = read_tum(DATA / "traj_small.tum")
    bad = tmp_path / "ns.tum"
    write_tum(bad, Trajectory((tr.t + 1.4e9) * 1e9, tr.T))
    out = tmp_path / "out"
    rc = main(["solve", "--trajectory", str(bad), "--exact-rig", str(ROOT / "configs" / "rig.yaml"), "--out", str(out)])
    assert rc == EXIT_ERROR
    err = _error_line(capsys)
    assert err.startswith("springgraph solve: error: VO poses ") and "stamps must be in seconds" in err
    rc = main(["simulate", "--base-trajectory", str(bad), "--out", str(out), "--no-progress"])
    assert rc == EXIT_ERROR
    assert "stamps must be in seconds" in _error_line(capsys)
    assert not out.exists()


def test_static_vo_library_result_is_unreliable():
    """Library path of the static camera: the result is unreliable and its dict serialises strictly."""
    vo = Trajectory(np.arange(0.0, 1.5, 1 / 30), np.tile(np.eye(4), (45, 1, 1)))
    res = _degenerate_problem(vo, ExactSpringModel(load_rig())).solve()
    assert res.reliable is False and np.isnan(res.scale_sigma)
    d = _strict_loads(dumps_json(res.to_dict()))
    assert d["scale_sigma"] is None and d["info"]["log_scale_sigma"] is None


def test_rolling_shutter_beyond_the_validated_readout_is_unreliable():
    """A klt_ba VO corrected for more readout than was validated end to end flags the result (the 25 ms clips of
    docs/BENCH.md: one reliable solve in five 3.4 sigma off); within it, and on global-shutter VO, nothing."""
    from types import SimpleNamespace

    from springgraph.pipeline import MAX_VALIDATED_READOUT_S, rolling_shutter_reason

    assert rolling_shutter_reason(SimpleNamespace(info={})) is None  # COLMAP / KLT: global shutter
    assert rolling_shutter_reason(SimpleNamespace(info={"readout_s": MAX_VALIDATED_READOUT_S})) is None
    reason = rolling_shutter_reason(SimpleNamespace(info={"readout_s": 0.025}))
    assert reason is not None and "readout 25.0 ms, beyond the 10 ms validated" in reason


def test_comma_separated_tum_file_says_how_it_was_read(tmp_path):
    """A TUM file with commas is read as EuRoC CSV (ns stamps): its seconds-stamps collapse to 0 ns, and the error
    said only that 0 s does not follow 0 s."""
    path = tmp_path / "commas.tum"
    path.write_text("0.0,0,0,0,1,0,0,0\n0.0028,0,0,0,1,0,0,0\n0.0056,0,0,0,1,0,0,0\n")
    with pytest.raises(FormatError, match=r"commas.tum:2: timestamp 0 s is not after .* \(read as EuRoC CSV: the "
                                          r"first column is integer nanoseconds\)"):
        read_trajectory(path)


def test_malformed_yaml_is_one_line_with_its_position(tmp_path, capsys):
    """PyYAML's message spans four lines (a quoted snippet and a caret); the error is one line with line and column."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("max_iterations: 5\nreweight: c: d\n")
    out = tmp_path / "out"
    rc = main(SOLVE_SMALL_VO + ["--config", str(bad), "--out", str(out)])
    assert rc == EXIT_ERROR
    assert "bad.yaml: invalid YAML: line 2, column 12: mapping values are not allowed here" in _error_line(capsys)
    assert main(["simulate", "--seconds", "2", "--rig", str(bad), "--out", str(out), "--no-progress"]) == EXIT_ERROR
    assert "bad.yaml: invalid YAML: line 2, column 12:" in _error_line(capsys)
    assert not out.exists()
