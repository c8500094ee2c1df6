"""Progress output (springgraph.progress): bars on a terminal, one line per stage otherwise, nothing with --quiet."""

from __future__ import annotations

import argparse
import importlib
import io

import numpy as np
import pytest
import torch
import yaml

from springgraph.cli.main import main
from springgraph.formats import write_tum
from springgraph.progress import Progress, ProgressMode, as_progress, progress_bar
from springgraph.resources import config_path
from springgraph.rig import load_rig
from springgraph.simulator import simulate


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_lines_mode_prints_one_line_per_top_level_stage():
    out = io.StringIO()
    p = Progress(stream=out)  # not a terminal: lines
    assert p.mode is ProgressMode.LINES
    with p.stage("estimator: initialisation", total=3, unit="start") as st:
        for i in range(3):
            with p.stage(f"start {i + 1}/3: LM", total=100, unit="it") as lm:
                for k in range(100):
                    lm.update(1, f"cost {100 - k}")
            st.update(1, f"start {i + 1}/3 cost {i}")
    for _ in p.iterate(range(1000), "render", unit="frame"):
        pass
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in out.getvalue()
    assert lines[0].startswith("estimator: initialisation: 3/3 start in ") and lines[0].endswith("start 3/3 cost 2")
    assert lines[1].startswith("render: 1000/1000 frame in ")


def test_a_failed_stage_says_so():
    out = io.StringIO()
    with pytest.raises(RuntimeError):
        with Progress(ProgressMode.LINES, stream=out).stage("vo: incremental mapping", total=10):
            raise RuntimeError("lost track")
    assert out.getvalue().startswith("vo: incremental mapping: failed after ")


def test_off_prints_nothing_and_bars_draw_on_a_terminal():
    quiet = io.StringIO()
    p = as_progress(False)
    assert not p.enabled
    p2 = Progress(ProgressMode.OFF, stream=quiet)
    with p2.stage("estimator: LM", total=5) as st:
        st.update(5, "cost 1")
    assert quiet.getvalue() == ""
    term = _Terminal()
    bars = Progress(stream=term)
    assert bars.mode is ProgressMode.BARS
    with bars.stage("estimator: LM", total=5, unit="it") as st:
        st.update(2, "cost 3.5")
    assert "estimator: LM" in term.getvalue() and "\r" in term.getvalue()


def test_as_progress_and_the_older_callback_interface():
    seen: list[str] = []
    p = as_progress(seen.append)  # SpringProblem(progress=callable): told each top-level stage
    with p.stage("estimator: camera fit"):
        with p.stage("nested: LM"):
            p("a note")
    assert seen == ["estimator: camera fit"] and not p.enabled
    assert as_progress(None).mode is ProgressMode.OFF and as_progress(p) is p
    with pytest.raises(TypeError):
        as_progress("yes")
    bar = progress_bar(["a", "b"], desc="x", progress=False)
    assert list(bar) == ["a", "b"] and bar.n == 2 and bar.total == 2 and bar.closed


@pytest.fixture(scope="module")
def vo_file(tmp_path_factory):
    torch.set_num_threads(1)
    sim = simulate(load_rig(), "C", seconds=3.0, seed=2, handheld=0.0)
    path = tmp_path_factory.mktemp("progress") / "vo.tum"
    write_tum(path, sim.camera.subset(np.arange(0, len(sim.camera), 12)))
    return path


def test_cli_solve_progress_is_a_few_lines_when_not_a_terminal(vo_file, tmp_path, capsys, cheap_initialisation):
    """``solve --trajectory``: every estimator stage, LM with its cost, one line each in a log (stderr captured)."""
    cfg = dict(gravity_candidates=4, scale_grid=3, n_starts=1, start_iterations=2, max_iterations=4,
               knot_systematic=False, consistency_check=False, camera_smoothing=None)
    (tmp_path / "solve.yaml").write_text(yaml.safe_dump(cfg))
    args = ["solve", "--trajectory", str(vo_file), "--exact-rig", str(config_path("rig.yaml")),
            "--config", str(tmp_path / "solve.yaml"), "--no-plots"]
    assert main(args + ["--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert "\r" not in err and 4 <= len(lines) <= 12, err
    assert all(line.startswith("estimator: ") for line in lines), err
    names = [line.split(":")[1].strip() for line in lines]
    assert names[:3] == ["camera fit", "initialisation", "LM"] and "marginals" in names
    assert "start 1/1 cost" in lines[1] and "cost" in lines[2]
    assert main(args + ["--out", str(tmp_path / "quiet"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_cli_simulate_quiet_and_one_line(tmp_path, capsys):
    assert main(["simulate", "--seconds", "0.5", "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["simulate", "--seconds", "0.5", "--out", str(tmp_path / "b")]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("simulate: 100/100 % in "), lines


@pytest.mark.parametrize("command", ["solve", "demo", "simulate", "discover", "train"])
def test_every_long_command_takes_quiet(command):
    module = importlib.import_module(f"springgraph.cli.cmd_{command}")
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    required = {"solve": ["--trajectory", "x", "--model", "m", "--out", "o"], "demo": [],
                "simulate": ["--out", "o"], "discover": ["--train", "a", "--test", "b", "--out", "o"],
                "train": ["rec", "--out", "m.pt"]}[command]
    assert parser.parse_args(required + ["--quiet"]).quiet is True
    assert parser.parse_args(required + ["--no-progress"]).quiet is True  # the older spelling
    assert parser.parse_args(required).quiet is False
