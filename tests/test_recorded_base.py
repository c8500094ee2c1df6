"""Replaying recorded base motion (springgraph.recorded_base): fit, kinematics, errors, CLI.

Data: 12 s windows of TUM RGB-D motion-capture ground truth (tests/data/README.md; Sturm et al.,
"A Benchmark for the Evaluation of RGB-D SLAM Systems", IROS 2012, CC BY 4.0).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from springgraph.bench_sim import BenchRow, parse_bases
from springgraph.cli.cmd_bench import _table
from springgraph.cli.main import main
from springgraph.errors import ConfigError, FormatError
from springgraph.formats import read_tum
from springgraph.lie import make_T, so3_log
from springgraph.recorded_base import (
    TUM_RGBD_CITATION, RecordedBaseMotion, load_recorded_base, pick_window_start, read_recording, window_start_range,
)
from springgraph.trajectory import Trajectory

DATA = Path(__file__).parent / "data"
FR1 = DATA / "tum_fr1_xyz_12s.txt"
FR3 = DATA / "tum_fr3_walking_xyz_12s.txt"


def _rot_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(so3_log(np.swapaxes(Ra, -1, -2) @ Rb), axis=-1))


@pytest.mark.parametrize("path", [FR1, FR3])
def test_fit_reproduces_recorded_poses(path: Path) -> None:
    traj = read_tum(path)
    m = load_recorded_base(path, start=1.0, seconds=8.0, mount="identity")
    t = traj.t - traj.t[0] - 1.0
    w = (t >= 0) & (t <= 8.0)
    b = m.evaluate(t[w])
    err_mm = 1e3 * np.linalg.norm(b.T_w_b[:, :3, 3] - traj.positions[w], axis=1)
    err_deg = _rot_deg(traj.rotations[w], b.T_w_b[:, :3, :3])
    assert np.sqrt(np.mean(err_mm**2)) < 0.6 and err_mm.max() < 5.0
    # fr3 holds single-sample mocap glitches (5 deg out and back), which the fit rightly does not follow
    assert np.sqrt(np.mean(err_deg**2)) < 0.3 and np.percentile(err_deg, 99) < 1.0 and err_deg.max() < 5.0
    assert m.info["spline"]["knot_spacing_s"] == pytest.approx(0.05)
    assert m.info["fit_residual_rms"]["position_mm"] < 0.6
    assert 0.2 < m.info["base_accel_rms_m_s2"] < 5.0  # hand-held motion, not mocap noise


def test_first_pose_mount_keeps_world_motion_and_starts_upright() -> None:
    ident = load_recorded_base(FR3, 0.5, 6.0, mount="identity")
    first = load_recorded_base(FR3, 0.5, 6.0, mount="first-pose", p0=(0.1, 0.2, 1.0))
    t = np.linspace(-1.5, 6.0, 400)
    a, b = ident.evaluate(t), first.evaluate(t)
    np.testing.assert_allclose(first.evaluate(0.0).T_w_b[0], make_T(np.eye(3), np.array([0.1, 0.2, 1.0])), atol=1e-12)
    Ra0, Rb0 = a.T_w_b[:, :3, :3] @ a.T_w_b[-1, :3, :3].T, b.T_w_b[:, :3, :3] @ b.T_w_b[-1, :3, :3].T
    np.testing.assert_allclose(Ra0, Rb0, atol=1e-9)  # world-frame relative rotations agree
    np.testing.assert_allclose(a.T_w_b[:, :3, 3] - a.T_w_b[-1, :3, 3], b.T_w_b[:, :3, 3] - b.T_w_b[-1, :3, 3], atol=1e-9)
    np.testing.assert_allclose(a.v_w, b.v_w, atol=1e-12)
    w_w_a = np.einsum("nij,nj->ni", a.T_w_b[:, :3, :3], a.omega_b)
    w_w_b = np.einsum("nij,nj->ni", b.T_w_b[:, :3, :3], b.omega_b)
    np.testing.assert_allclose(w_w_a, w_w_b, atol=1e-9)


@pytest.mark.parametrize("mount", ["first-pose", "identity"])
def test_derivatives_match_finite_differences_through_the_preroll(mount: str) -> None:
    m = load_recorded_base(FR1, 0.0, 6.0, mount=mount)  # no data before: the preroll uses the reflection
    assert m.info["reflected_s"]["before"] > 0
    t = np.linspace(-1.4, 6.2, 3001)
    h = 1e-5
    b, bp, bm = m.evaluate(t), m.evaluate(t + h), m.evaluate(t - h)
    v = (bp.T_w_b[:, :3, 3] - bm.T_w_b[:, :3, 3]) / (2 * h)
    w = so3_log(np.swapaxes(bm.T_w_b[:, :3, :3], 1, 2) @ bp.T_w_b[:, :3, :3]) / (2 * h)
    np.testing.assert_allclose(v, b.v_w, atol=1e-6)
    np.testing.assert_allclose(w, b.omega_b, atol=1e-6)
    np.testing.assert_allclose((bp.v_w - bm.v_w) / (2 * h), b.a_w, atol=1e-3)
    np.testing.assert_allclose((bp.omega_b - bm.omega_b) / (2 * h), b.alpha_b, atol=2e-3)
    rest = m.evaluate(np.array([-3.0, -2.0, -1.0]))  # at rest before -preroll
    np.testing.assert_allclose(rest.T_w_b[0], rest.T_w_b[2], atol=1e-12)
    for f in (rest.v_w, rest.a_w, rest.omega_b, rest.alpha_b):
        assert np.all(f == 0)


def _write(path: Path, rows: list[str]) -> Path:
    path.write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return path


def _rows(t: np.ndarray) -> list[str]:
    return [f"{ti:.4f} {0.1 * np.sin(ti):.5f} 0 1 0 0 0 1" for ti in t]


def test_bad_inputs_give_clear_errors(tmp_path: Path) -> None:
    t = np.arange(0, 5, 0.01)
    rows = _rows(t)
    bad = rows.copy()
    bad[100] = bad[100].replace(" 0 1 0", " nan 1 0", 1)
    with pytest.raises(FormatError, match="NaN"):
        load_recorded_base(_write(tmp_path / "nan.txt", bad))
    back = rows.copy()
    back[50], back[51] = back[51], back[50]
    with pytest.raises(FormatError, match="not after the previous"):
        load_recorded_base(_write(tmp_path / "back.txt", back))
    gap = _write(tmp_path / "gap.txt", [r for r, ti in zip(rows, t) if not 2.0 < ti < 2.2])
    with pytest.raises(ConfigError, match="gap"):
        load_recorded_base(gap, start=1.0, seconds=2.0)
    load_recorded_base(gap, start=2.3, seconds=2.0)  # a gap outside the window is fine
    ok = _write(tmp_path / "ok.txt", rows)
    with pytest.raises(ConfigError, match="too short"):
        load_recorded_base(ok, start=1.0, seconds=0.05)
    with pytest.raises(ConfigError, match="ends after the recording"):
        load_recorded_base(ok, start=3.0, seconds=4.0)
    with pytest.raises(ConfigError, match="unknown mount"):
        load_recorded_base(ok, mount="sideways")
    with pytest.raises(ConfigError, match="start must be"):
        load_recorded_base(ok, start=-1.0, seconds=1.0)
    m = load_recorded_base(ok, start=0.0, seconds=2.0)
    with pytest.raises(ConfigError, match="past the replayed recording"):
        m.evaluate(np.array([3.0]))


def test_uncommented_tum_column_line_is_accepted(tmp_path: Path) -> None:
    p = tmp_path / "raw.txt"
    p.write_text("# ground truth trajectory\ntimestamp tx ty tz qx qy qz qw\n" + "\n".join(_rows(np.arange(0, 1, 0.01))) + "\n")
    traj = read_recording(p)
    assert len(traj) == 100 and traj.name == str(p)


def test_seeded_window_starts_avoid_gaps() -> None:
    t = np.concatenate([np.arange(0, 3, 0.01), np.arange(3.5, 12, 0.01)])
    traj = Trajectory(t, np.tile(np.eye(4), (len(t), 1, 1)), "synthetic")
    assert window_start_range(traj, 5.0) == [(3.5, pytest.approx(11.99 - 5.0))]
    starts = [pick_window_start(traj, 5.0, np.random.default_rng([s, 3])) for s in range(20)]
    assert starts == [pick_window_start(traj, 5.0, np.random.default_rng([s, 3])) for s in range(20)]
    assert all(3.5 <= s <= 7.0 for s in starts) and len(set(starts)) > 10
    RecordedBaseMotion(traj, starts[0], 5.0)  # every drawn window is valid


def test_simulate_cli_replays_a_recording(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sim"
    rc = main(["simulate", "--base-trajectory", str(FR3), "--start", "2", "--seconds", "3", "--out", str(out),
               "--no-progress"])
    assert rc == 0
    capsys.readouterr()
    for f in ("base.tum", "camera.tum", "truth.json", "truth.npz"):
        assert (out / f).is_file()
    truth = json.loads((out / "truth.json").read_text())
    s = truth["stats"]
    assert np.isfinite(s["swing_rms_deg"]) and 0.3 < s["swing_rms_deg"] < 30 and 0.05 < s["swing_rms_cm"] < 20
    mo = truth["motion"]
    assert truth["pattern"] == "recorded" and mo["mount"] == "first-pose" and mo["window_s"] == [2.0, 5.0]
    assert mo["citation"] == TUM_RGBD_CITATION and "Sturm" in mo["citation"]
    assert mo["source_file"] == FR3.name and mo["source_sha256"] == hashlib.sha256(FR3.read_bytes()).hexdigest()
    base = read_tum(out / "base.tum")
    assert len(base) == 3 * 360
    np.testing.assert_allclose(base.T[0, :3, 3], [0.0, 0.0, 1.2], atol=1e-9)


def test_bench_bases_name_their_rows(tmp_path: Path) -> None:
    kinds = parse_bases(["smooth", "handheld", str(FR1)])
    assert [k.label for k in kinds] == ["smooth", "handheld", FR1.name]
    assert [k.handheld for k in kinds[:2]] == [0.0, 1.0] and kinds[0].motion(5.0, 1) is None
    m1, m2 = kinds[2].motion(5.0, 1), kinds[2].motion(5.0, 1)
    assert m1.info["window_s"] == m2.info["window_s"] and m1.info["citation"] == TUM_RGBD_CITATION
    with pytest.raises(ConfigError, match="neither smooth"):
        parse_bases([str(tmp_path / "missing.txt")])
    row = BenchRow(0.0, 0.0, 1, 0.01, 0.5, 0.03, 0.01, 0.3, True, True, 1.0, True, 0)
    table = _table([row, row], 1, 5.0, "test", ["smooth", FR1.name])
    assert "| base |" in table and f"| {FR1.name} | 0 | 0 |" in table and "| smooth | 0 | 0 |" in table
    assert "| base |" not in _table([row], 1, 5.0, "test")
