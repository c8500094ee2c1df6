"""Output paths and all-or-nothing writing (issue 13, "Reliability", output rows).

Every command checks its output path before any compute (an existing file, a parent that
is a file, a read-only folder, a non-empty folder without ``--overwrite``), ``--overwrite``
replaces a folder whole, a failed command (``demo`` included) leaves nothing behind, and a
failed plot never discards computed results. Heavy stages are monkeypatched: each test
takes well under a few seconds.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

import springgraph.outputs as outputs
import springgraph.pipeline  # noqa: F401  imported now, so the lazy CLI imports find the patched module attributes
from springgraph.atomic import atomic_output_dir, atomic_output_file
from springgraph.cli.main import main
from springgraph.errors import OutputPathError, SpringgraphError, VOError
from springgraph.estimator import SolveResult
from springgraph.formats import write_tum
from springgraph.lie import make_T, so3_exp
from springgraph.resources import config_path
from springgraph.trajectory import Trajectory


def _traj(seconds: float = 2.0, rate: float = 30.0, t0: float = 0.0) -> Trajectory:
    t = t0 + np.arange(int(seconds * rate)) / rate
    p = np.c_[0.1 * np.sin(t), 0.05 * np.cos(t), 0.02 * t]
    return Trajectory(t, make_T(so3_exp(np.c_[0.1 * np.sin(t), 0.0 * t, 0.2 * t]), p))


def _fake_result(vo: Trajectory) -> SolveResult:
    """A solve result of the right shape (what the estimator returns), made in microseconds."""
    n = len(vo)
    return SolveResult(base=vo, camera=vo, scale=1.0, scale_sigma=0.01, R_w_vo=np.eye(3),
                       gravity_vo=np.array([0.0, 0.0, -1.0]), gravity_sigma_deg=0.5, cost=1.0, iterations=3,
                       converged=True, warnings=["an estimator warning"], knot_spacing=0.1,
                       camera_knot_spacing=0.05, formulation="two_stage", residual_t=vo.t,
                       physics_residuals=np.zeros((n, 6)), vo_residuals=np.zeros((n, 6)))


class _FakeProblem:
    """Stands in for :class:`SpringProblem` (the estimator is not what these tests test)."""

    def __init__(self, vo, model, cfg=None, progress=None):
        self.vo = vo

    def solve(self) -> SolveResult:
        return _fake_result(self.vo)


@pytest.fixture()
def vo_file(tmp_path) -> Path:
    path = tmp_path / "inputs" / "vo.tum"
    write_tum(path, _traj())
    return path


@pytest.fixture()
def fake_estimator(monkeypatch):
    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", _FakeProblem)  # what solve() builds


def _solve_args(vo_file: Path, out: Path, *extra: str) -> list[str]:
    return ["solve", "--trajectory", str(vo_file), "--exact-rig", str(config_path("rig.yaml")), "--out", str(out),
            *extra]


def _listing(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones included) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _no_hidden(folder: Path) -> None:
    left = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert not left, f"hidden staging/check folders left behind: {left}"


# --- the checks and the atomic writers -----------------------------------------------------------


def test_check_allows_missing_and_empty_folders_and_creates_nothing(tmp_path):
    assert outputs.check_output_dir(tmp_path / "a" / "b" / "out") == (tmp_path / "a" / "b" / "out").resolve()
    (tmp_path / "empty").mkdir()
    outputs.check_output_dir(tmp_path / "empty")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_atomic_dir_creates_missing_parents_with_normal_permissions(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    with atomic_output_dir(out) as stage:
        (stage / "x.txt").write_text("1")
    assert (out / "x.txt").read_text() == "1"
    assert out.stat().st_mode & 0o777 == 0o777 & ~_umask()  # not mkdtemp's 0700
    _no_hidden(out.parent)


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


@pytest.mark.parametrize("interrupt", [RuntimeError("stage failed"), KeyboardInterrupt()])
def test_atomic_dir_failure_leaves_nothing(tmp_path, interrupt):
    """An exception or Ctrl-C: no output folder, no staging folder, no parents created for it."""
    out = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(type(interrupt)):
        with atomic_output_dir(out) as stage:
            (stage / "half.txt").write_text("half")
            raise interrupt
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_existing_file_leaves_no_staging(tmp_path):
    """Issue row: ``--out`` an existing file gave a traceback and left a hidden staging folder."""
    (tmp_path / "out").write_text("keep")
    with pytest.raises(OutputPathError, match="out is an existing file"):
        with atomic_output_dir(tmp_path / "out") as stage:
            raise AssertionError(f"never staged ({stage})")
    assert _listing(tmp_path) == {"out": b"keep"}


def test_atomic_dir_overwrite_replaces_whole_and_keeps_empty_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("stale")
    (out / "sub").mkdir()
    (out / "sub" / "old.txt").write_text("stale")
    with pytest.raises(OutputPathError, match="--overwrite"):
        with atomic_output_dir(out):
            pass
    with atomic_output_dir(out, overwrite=True) as stage:
        (stage / "result.json").write_text("new")
    assert _listing(out) == {"result.json": b"new"}  # no stale metrics.json beside the new result
    _no_hidden(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    inode = empty.stat().st_ino
    with atomic_output_dir(empty) as stage:
        (stage / "a.txt").write_text("a")
    assert empty.stat().st_ino == inode and _listing(empty) == {"a.txt": b"a"}


def test_atomic_dir_overwrite_failure_keeps_the_old_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output_dir(out, overwrite=True):
            raise RuntimeError("compute failed")
    assert _listing(out) == {"old.txt": b"old"}
    _no_hidden(tmp_path)


def test_check_refuses_file_parent_and_folder_for_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputPathError, match=r"is a file, not a folder"):
        outputs.check_output_dir(tmp_path / "f" / "sub" / "out")
    with pytest.raises(OutputPathError, match=r"is an existing folder"):
        outputs.check_output_file(tmp_path)
    with pytest.raises(OutputPathError, match=r"exists; choose another name or pass --overwrite"):
        outputs.check_output_file(tmp_path / "f")
    outputs.check_output_file(tmp_path / "f", overwrite=True)
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        with atomic_output_file(tmp_path / "f" / "x.json"):
            pass
    assert _listing(tmp_path) == {"f": b"x"}


def test_check_refuses_read_only_folder(tmp_path, monkeypatch):
    """A read-only file system (EROFS; simulated: these tests may run as root, which ignores mode bits)."""
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(outputs.tempfile, "mkdtemp", read_only)
    with pytest.raises(OutputPathError, match=r"not writable \(Read-only file system\)"):
        outputs.check_output_dir(tmp_path / "out")
    with pytest.raises(OutputPathError, match="not writable"):
        outputs.check_output_file(tmp_path / "out.json")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into mode-0555 folders")
def test_check_refuses_unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(OutputPathError, match="not writable"):
            outputs.check_output_dir(ro / "out")
    finally:
        ro.chmod(0o755)


def test_overwrite_refuses_current_folder_and_inputs(tmp_path, monkeypatch):
    work = tmp_path / "work"
    work.mkdir()
    (work / "vo.tum").write_text("x")
    monkeypatch.chdir(work)
    with pytest.raises(OutputPathError, match="current folder"):
        outputs.check_output_dir(".", overwrite=True)
    with pytest.raises(OutputPathError, match="holds the input"):
        outputs.check_output_dir(work, overwrite=True, inputs=[work / "vo.tum"])
    with pytest.raises(OutputPathError, match="holds the input"):  # a cache inside the output: refused too
        outputs.check_output_dir(tmp_path / "new", inputs=[tmp_path / "new" / "cache"])


# --- every command: the path is checked before any compute ---------------------------------------


def _commands(tmp_path: Path, vo: Path, out: str) -> dict[str, list[str]]:
    rig = str(config_path("rig.yaml"))
    rec = str(tmp_path / "rec")
    return {
        "simulate": ["simulate", "--seconds", "1", "--no-progress", "--out", out],
        "solve": _solve_args(vo, Path(out)),
        "solve --video": ["solve", "--video", str(vo), "--intrinsics", str(vo), "--exact-rig", rig, "--out", out],
        "demo": ["demo", "--seconds", "0.3", "--no-progress", "--out", out],
        "discover": ["discover", "--train", rec, "--test", rec, "--out", out],
        "bench sim": ["bench", "sim", "--quick", "--out", out],
        "bench timing": ["bench", "timing", "--lengths", "1", "--out", out],
    }


@pytest.mark.parametrize("command", ["simulate", "solve", "solve --video", "demo", "discover", "bench sim",
                                     "bench timing"])
def test_every_command_refuses_existing_file_before_compute(tmp_path, vo_file, capsys, command):
    """Issue row: ``--out`` an existing file (solve: a traceback after 199 s and a hidden staging folder)."""
    (tmp_path / "taken").write_text("keep")
    before = _listing(tmp_path)
    t0 = time.perf_counter()
    rc = main(_commands(tmp_path, vo_file, str(tmp_path / "taken"))[command])
    elapsed = time.perf_counter() - t0
    assert rc == 2
    assert f"output folder {tmp_path / 'taken'} is an existing file" in capsys.readouterr().err
    assert _listing(tmp_path) == before
    _no_hidden(tmp_path)
    if command in ("solve", "solve --video", "demo", "discover"):  # their stacks import after the check
        assert elapsed < 1.0, f"{command} took {elapsed:.2f} s to refuse"


@pytest.mark.parametrize("command", ["simulate", "solve", "demo", "discover", "bench sim"])
def test_every_command_refuses_non_empty_folder_without_overwrite(tmp_path, vo_file, capsys, command):
    """Issue row: an existing non-empty folder was overwritten silently (a stale metrics.json stayed)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("from an earlier run")
    rc = main(_commands(tmp_path, vo_file, str(out))[command])
    assert rc == 2
    err = capsys.readouterr().err
    assert "exists and is not empty" in err and "--overwrite" in err
    assert _listing(out) == {"metrics.json": b"from an earlier run"}


@pytest.mark.parametrize("command", ["simulate", "solve", "demo"])
def test_out_under_a_file_or_read_only(tmp_path, vo_file, capsys, monkeypatch, command):
    """Issue row: ``--out`` under a file, or on a read-only path, gave a traceback."""
    (tmp_path / "file").write_text("x")
    assert main(_commands(tmp_path, vo_file, str(tmp_path / "file" / "out"))[command]) == 2
    assert f"{tmp_path / 'file'} is a file, not a folder" in capsys.readouterr().err

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(outputs.tempfile, "mkdtemp", read_only)
    assert main(_commands(tmp_path, vo_file, str(tmp_path / "ro" / "out"))[command]) == 2
    assert f"folder {tmp_path} is not writable (Read-only file system)" in capsys.readouterr().err
    assert _listing(tmp_path) == {"file": b"x", "inputs/vo.tum": (vo_file.read_bytes())}


def test_train_and_evaluate_check_their_output_files(tmp_path, vo_file, capsys):
    (tmp_path / "model.pt").write_bytes(b"old model")
    rec = str(tmp_path / "rec")
    assert main(["train", rec, "--out", str(tmp_path / "model.pt"), "--no-progress"]) == 2
    assert "model.pt exists; choose another name or pass --overwrite" in capsys.readouterr().err
    assert main(["train", rec, "--out", str(tmp_path), "--no-progress"]) == 2
    assert "is an existing folder" in capsys.readouterr().err
    (tmp_path / "metrics.json").write_text("old metrics")
    assert main(["train", rec, "--out", str(tmp_path / "new.pt"), "--no-progress"]) == 2
    assert "metrics.json exists" in capsys.readouterr().err
    assert main(["evaluate", "--ref", str(vo_file), "--est", str(vo_file), "--save_json", str(tmp_path / "model.pt")]) == 2
    assert "model.pt exists" in capsys.readouterr().err
    assert main(["evaluate", "--ref", str(vo_file), "--est", str(vo_file), "--plot", str(tmp_path / "f" / "p.png"),
                 "--save_json", str(tmp_path / "metrics.json" / "r.json")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert (tmp_path / "model.pt").read_bytes() == b"old model" and not (tmp_path / "new.pt").exists()
    assert not (tmp_path / "f").exists()
    _no_hidden(tmp_path)


# --- --overwrite replaces whole; solve writes results before plots --------------------------------


def test_solve_overwrite_replaces_folder_whole(tmp_path, vo_file, fake_estimator, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("stale metrics of an earlier run")
    assert main(_solve_args(vo_file, out, "--no-plots", "--overwrite")) == 0
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "camera.tum", "residuals.npz", "result.json"]
    _no_hidden(tmp_path)


def test_solve_failed_plot_keeps_results(tmp_path, vo_file, fake_estimator, monkeypatch, capsys):
    """A failed plot is a warning (printed and in result.json), exit 0, the results are all written."""
    def broken(result):
        raise ValueError("cannot draw this")

    monkeypatch.setattr("springgraph.pipeline.residual_figure", broken)
    out = tmp_path / "out"
    assert main(_solve_args(vo_file, out)) == 0
    printed = capsys.readouterr().out
    assert "warning: plot residuals.png failed and was not written (ValueError: cannot draw this)" in printed
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "camera.tum", "residuals.npz", "result.json",
                                                    "trajectories.png"]
    warnings = json.loads((out / "result.json").read_text())["warnings"]
    assert warnings[0] == "an estimator warning" and "plot residuals.png failed" in warnings[1]


def test_solve_failing_estimator_leaves_nothing(tmp_path, vo_file, monkeypatch, capsys):
    class Failing(_FakeProblem):
        def solve(self):
            raise SpringgraphError("the estimator gave up")

    monkeypatch.setattr("springgraph.estimator.segment_solve.SpringProblem", Failing)
    out = tmp_path / "deep" / "out"
    assert main(_solve_args(vo_file, out)) == 2
    assert "the estimator gave up" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inputs"]


def test_simulate_overwrite(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "video.mp4").write_bytes(b"an older run's video")
    assert main(["simulate", "--seconds", "0.5", "--no-progress", "--out", str(out), "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["base.tum", "camera.tum", "truth.json", "truth.npz"]


# --- demo: all or nothing ---------------------------------------------------------------------------


def _fake_solve_video(video_path, intrinsics, model, config=None, **kwargs):
    assert Path(video_path).is_file() and Path(intrinsics).is_file()
    vo = _traj(0.3)
    return SimpleNamespace(result=_fake_result(vo), vo=SimpleNamespace(
        trajectory=vo, from_cache=False, timings={"vo": 0.1}, registered_fraction=1.0, num_frames=9, segments=[vo]))


def _fake_metrics(*args, **kwargs) -> dict:
    return {"scale_gt": 1.0, "err_s": 0.01, "err_G_deg": 0.5, "ape_base_m": {"rmse": 0.001},
            "ape_camera_m": {"rmse": 0.002}}


def test_failing_demo_leaves_nothing(tmp_path, monkeypatch, capsys):
    """Issue row: a failing ``springgraph demo`` (was: ``--seconds 0.3``, refused up front now) left sim/, video/,
    vo_cache/ behind."""
    def too_short(video_path, *args, **kwargs):
        raise VOError(f"{video_path}: VO registered 2 of 9 frames")

    monkeypatch.setattr("springgraph.demo.solve_video", too_short)
    out = tmp_path / "demo"
    assert main(["demo", "--seconds", "2", "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'video' / 'video.mp4'}: VO registered 2 of 9 frames (nothing was written to {out})" in err
    assert ".staging" not in err
    assert list(tmp_path.iterdir()) == []


def test_demo_seconds_out_of_range_is_refused_before_compute(tmp_path, capsys):
    """Was: ``demo --seconds 0.3`` simulated and rendered for 4 s before the solve failed."""
    out = tmp_path / "demo"
    t0 = time.perf_counter()
    assert main(["demo", "--seconds", "0.3", "--no-progress", "--out", str(out)]) == 2
    assert time.perf_counter() - t0 < 5.0  # no torch or GTSAM work: refused on the arguments
    assert "demo --seconds = 0.3 is outside the allowed range [2, 120] s" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_demo_writes_everything_at_once_and_reports_failed_plots(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("springgraph.demo.solve_video", _fake_solve_video)
    monkeypatch.setattr("springgraph.demo.ground_truth_metrics_from_dir", _fake_metrics)
    monkeypatch.setattr("springgraph.pipeline.trajectory_figure", lambda *a, **k: 1 / 0)
    out = tmp_path / "demo"
    assert main(["demo", "--seconds", "2", "--no-progress", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "warning: plot trajectories.png failed and was not written (ZeroDivisionError" in printed
    assert sorted(p.name for p in out.iterdir()) == ["sim", "solve", "video"]  # vo_cache: VO was faked
    assert {p.name for p in (out / "solve").iterdir()} >= {"result.json", "metrics.json", "residuals.png"}
    assert not (out / "solve" / "trajectories.png").exists()
    assert f"outputs     {out / 'solve' / 'result.json'}" in printed  # the final paths, not the staging ones
    _no_hidden(tmp_path)


# --- discover: a failed plot keeps the analysis ------------------------------------------------------


def test_discover_failed_plot_keeps_analysis(tmp_path, monkeypatch, capsys):
    """Issue row: discover's plot stage failing ("no static equilibrium found") threw the analysis away."""
    import springgraph.discovery.report as report

    rig = SimpleNamespace(to_dict=lambda: {"name": "test rig"})
    result = SimpleNamespace(named=["damping"], ambiguous=[], gap={"before": 0.5, "after": 0.1}, steps=[],
                             rig_out=rig, test=[SimpleNamespace(name="rec3")], unexplained=False, warnings=[])
    monkeypatch.setattr("springgraph.discovery.workflow.discover_dirs", lambda *a, **k: result)
    monkeypatch.setattr(report, "report_dict", lambda r: {"named": r.named, "gap": r.gap})
    monkeypatch.setattr(report, "report_markdown", lambda d: "# report\n")

    def no_equilibrium(*args, **kwargs):
        raise SpringgraphError("no static equilibrium found")

    monkeypatch.setattr(report, "forward_check", no_equilibrium)
    monkeypatch.setattr(report, "_fig_spectra", lambda r: Figure(figsize=(1, 1)))
    out = tmp_path / "disc"
    rc = main(["discover", "--train", str(tmp_path), "--test", str(tmp_path), "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "warning: plot simulated_vs_measured.png failed" in printed and "no static equilibrium found" in printed
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "report.md", "residual_spectra.png", "rig.yaml"]
    d = json.loads((out / "report.json").read_text())
    assert d["named"] == ["damping"] and d["plots"] == ["residual_spectra.png"]
    assert "no static equilibrium found" in d["warnings"][0]
    assert "## Warnings" in (out / "report.md").read_text()


def test_evaluate_failed_plot_keeps_json(tmp_path, vo_file, monkeypatch, capsys):
    monkeypatch.setattr("springgraph.cli.cmd_evaluate.trajectory_figure", lambda *a, **k: 1 / 0)
    rc = main(["evaluate", "--ref", str(vo_file), "--est", str(vo_file), "--save_json", str(tmp_path / "r.json"),
               "--plot", str(tmp_path / "p.png")])
    assert rc == 0
    assert "warning: plot" in capsys.readouterr().out
    assert json.loads((tmp_path / "r.json").read_text())["matches"] == 60 and not (tmp_path / "p.png").exists()


def test_sigterm_leaves_no_staging_folder(tmp_path):
    """Was: a plain ``kill`` (SIGTERM) of a running ``demo`` left its hidden staging folder. Now it unwinds as
    Ctrl-C does: exit status 143, no output folder, no staging folder."""
    out = tmp_path / "demo_out"
    proc = subprocess.Popen([sys.executable, "-m", "springgraph.cli.main", "demo", "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path)
    deadline = time.monotonic() + 120.0
    while not list(tmp_path.glob(".demo_out.staging-*")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert list(tmp_path.glob(".demo_out.staging-*")), "the demo never started its staging folder"
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=60)
    assert rc == 128 + signal.SIGTERM, proc.stderr.read().decode()[-2000:]
    assert not out.exists() and not list(tmp_path.glob(".demo_out*"))
