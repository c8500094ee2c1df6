"""VO with gaps: split at gaps before any compute; every segment solved and pooled (``estimator.solve``), one
graph takes the longest (``SpringProblem``); everything reported (issue 13)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import torch
import yaml

from springgraph.cli.main import main
from springgraph.errors import ConfigError, EstimationError
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.estimator.camera_fit import coarse_inliers
from springgraph.estimator.segments import default_max_gap, select_vo_segment, split_at_gaps
from springgraph.formats import write_tum
from springgraph.models.exact import ExactSpringModel
from springgraph.resources import config_path
from springgraph.rig import load_rig
from springgraph.simulator import simulate
from springgraph.trajectory import Trajectory

# the cheapest solve that still runs every reporting step (the numbers are not what these tests check)
TINY = dict(gravity_candidates=4, scale_grid=3, n_starts=1, start_iterations=1, max_iterations=3, reweight=False,
            knot_systematic=False, consistency_check=False, camera_smoothing=None)


@pytest.fixture(scope="module")
def rig():
    torch.set_num_threads(1)
    return load_rig()


@pytest.fixture(scope="module")
def camera_30hz(rig) -> Trajectory:
    """5 s of 30 Hz camera poses of the default rig (pattern C, smooth base, seed 2)."""
    sim = simulate(rig, "C", seconds=5.0, seed=2, handheld=0.0)
    return sim.camera.subset(np.arange(0, len(sim.camera), 12))


def _with_gap(vo: Trajectory, at: int, gap: float) -> Trajectory:
    """``vo`` with every stamp from index ``at`` on shifted ``gap`` [s] later (poses unchanged)."""
    t = vo.t.copy()
    t[at:] += gap
    return Trajectory(t, vo.T, vo.name)


def test_split_at_gaps_and_the_default_threshold():
    t = np.r_[np.arange(90) / 30.0, 23.0 + np.arange(30) / 30.0]
    assert default_max_gap(t) == pytest.approx(0.25)  # 30 Hz: the 0.25 s floor
    assert default_max_gap(np.arange(50) * 0.2) == pytest.approx(1.0)  # 5 Hz: 5 frame intervals
    assert split_at_gaps(t, 0.25) == [(0, 90), (90, 120)]
    assert split_at_gaps(t[:90], 0.25) == [(0, 90)]


def test_a_20s_gap_solves_the_longest_segment_and_names_the_rest(camera_30hz):
    vo = _with_gap(camera_30hz, 90, 20.0)  # 3 s, a 20 s gap, 2 s
    sel = select_vo_segment(vo, None, min_duration=1.0)
    assert sel.split and len(sel.vo) == 90 and sel.vo.t[-1] < 3.0
    assert [s.used for s in sel.segments] == [True, False]
    assert sel.segments[1].status.startswith("not used")
    (w,) = sel.warnings
    assert "gap longer than max_vo_gap 0.25 s (longest 20.03 s)" in w and "left out 1.97 s" in w
    assert "t 23.00-24.97 s (60 frames)" in w
    # the same second segment below min_vo_segment is dropped, and said so
    short = select_vo_segment(vo, None, min_duration=2.5)
    assert short.segments[1].status.startswith("dropped") and "dropped as shorter than min_vo_segment 2.5 s" in \
        short.warnings[0]
    no_gap = select_vo_segment(camera_30hz)
    assert not no_gap.split and no_gap.vo is camera_30hz and no_gap.warnings == ()


def test_only_short_segments_is_an_error_naming_them(camera_30hz):
    vo = _with_gap(_with_gap(camera_30hz, 40, 5.0), 80, 5.0)  # 1.3 s, 1.3 s, 2.3 s
    with pytest.raises(EstimationError, match=r"none at least min_vo_segment 3 s long \(longest 2.30 s\)"):
        select_vo_segment(vo, None, min_duration=3.0)


def test_a_1000s_gap_is_bounded_by_the_data_not_the_span(rig, camera_30hz):
    """Was: a segfault after 2.5 min at 12.7 GB (splines sized by the 1000 s span). Now seconds, data-sized."""
    vo = _with_gap(camera_30hz, 90, 1000.0)
    t0 = time.perf_counter()
    problem = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(**TINY))
    elapsed = time.perf_counter() - t0
    assert problem.vo_segments.split and problem.vo.t[-1] - problem.vo.t[0] < 3.0
    assert problem.camera_spline.num_knots <= len(problem.vo) + problem.camera_spline.order
    assert problem.knots.count < 3.0 / problem.knots.dt + 2 * problem.knots.order
    assert len(problem.t_samples) <= 90
    assert elapsed < 30.0, elapsed  # about 1 s on an idle core
    assert "longest 1000 s" in problem.vo_segments.warnings[0]


def test_cli_solve_pools_the_segments_and_reports_them_in_result_json(camera_30hz, tmp_path, capsys, cheap_initialisation):
    """``solve --trajectory`` on VO with a 20 s gap: both segments solved and pooled, each one's own estimate in
    ``segments``, the pooled one at the top, trajectories over both; ``vo_segments: longest`` keeps one."""
    write_tum(tmp_path / "vo.tum", _with_gap(camera_30hz, 75, 20.0))
    (tmp_path / "solve.yaml").write_text(yaml.safe_dump(TINY))
    args = ["solve", "--trajectory", str(tmp_path / "vo.tum"), "--exact-rig", str(config_path("rig.yaml")),
            "--config", str(tmp_path / "solve.yaml"), "--no-plots", "--quiet"]
    rc = main(args + ["--out", str(tmp_path / "out")])
    assert rc == 0
    captured = capsys.readouterr()
    assert captured.err == ""  # --quiet: no progress output at all
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    segs = result["segments"]
    assert [s["used"] for s in segs] == [True, True] and [s["frames"] for s in segs] == [75, 75]
    assert segs[1]["start"] == pytest.approx(camera_30hz.t[75] + 20.0)
    assert all(s["status"].startswith("solved") and s["scale"] > 0 for s in segs)
    (w,) = [w for w in result["warnings"] if w.startswith("VO has 1 gap")]
    assert "solved 2 apart" in w and "warning: VO has 1 gap longer than max_vo_gap" in captured.out
    assert result["info"]["pooling"]["x"][0] == pytest.approx(np.log(result["scale"]))
    assert result["info"]["pooling"]["segments"][1].startswith("2 (t 22.50-")
    base = np.loadtxt(tmp_path / "out" / "base.tum")
    assert len(base) == 150 and base[-1, 0] > camera_30hz.t[75] + 20.0  # the trajectories cover both segments
    # vo_segments: longest -> one segment solved, the other named
    (tmp_path / "longest.yaml").write_text(yaml.safe_dump(dict(TINY, vo_segments="longest")))
    args[args.index(str(tmp_path / "solve.yaml"))] = str(tmp_path / "longest.yaml")
    assert main(args + ["--out", str(tmp_path / "out2")]) == 0
    result = json.loads((tmp_path / "out2" / "result.json").read_text())
    assert [s["used"] for s in result["segments"]] == [True, False]
    assert len(np.loadtxt(tmp_path / "out2" / "base.tum")) == 75


def test_cli_max_vo_gap_flag_and_its_errors(camera_30hz, tmp_path, capsys):
    write_tum(tmp_path / "vo.tum", camera_30hz)
    args = ["solve", "--trajectory", str(tmp_path / "vo.tum"), "--exact-rig", str(config_path("rig.yaml")),
            "--out", str(tmp_path / "out")]
    t0 = time.perf_counter()
    assert main(args + ["--max-vo-gap", "0.01"]) == 2  # every frame interval is a gap: all segments too short
    assert time.perf_counter() - t0 < 10.0  # refused before the model loads and anything is fitted
    assert "none at least min_vo_segment 2 s long" in capsys.readouterr().err
    assert main(args + ["--max-vo-gap", "-1"]) == 2
    assert "max_vo_gap must be a positive number" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="min_vo_segment"):
        SolveConfig(min_vo_segment=-1.0)


def test_a_dropped_frame_is_not_an_outlier(camera_30hz):
    """A pose beside a gap in the stamps was taken for an outlier (the neighbours' midpoint is not its time), which
    broke the camera spline (acceleration 17x the true one beside one dropped frame); a real outlier still is."""
    vo = camera_30hz.subset(np.r_[0:60, 62:len(camera_30hz)])  # two frames dropped
    assert coarse_inliers(vo).all()
    T = vo.T.copy()
    T[100, :3, 3] += 0.05  # 5 cm jump
    mask = coarse_inliers(Trajectory(vo.t, T))
    assert not mask[100] and mask.sum() == len(vo) - 1
