"""``springgraph evaluate``: library result, JSON/PNG output, nothing written on failure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from springgraph.cli.main import main
from springgraph.evaluate import evaluate
from springgraph.formats import read_euroc_gt, write_tum
from springgraph.lie import make_T, so3_exp
from springgraph.trajectory import Trajectory

DATA = Path(__file__).parent / "data"


def smooth_trajectory(n: int = 200, rate: float = 50.0) -> Trajectory:
    t = 100.0 + np.arange(n) / rate
    p = np.c_[np.cos(t), np.sin(0.7 * t), 0.2 * np.sin(1.3 * t)]
    R = so3_exp(np.c_[0.1 * np.sin(t), 0.2 * np.cos(t), 0.5 * t])
    return Trajectory(t, make_T(R, p))


@pytest.fixture()
def files(tmp_path):
    ref = smooth_trajectory()
    rng = np.random.default_rng(0)
    R, t, s = so3_exp(np.array([0.1, -0.3, 1.0])), np.array([1.0, 2.0, -0.5]), 0.5
    est = ref.transformed(make_T(R, t), s)  # est = s R ref + t (VO frame, other scale)
    est = Trajectory(est.t + rng.uniform(-0.002, 0.002, len(est)), est.T)  # jittered stamps
    write_tum(tmp_path / "ref.tum", ref)
    write_tum(tmp_path / "est.tum", est)
    return tmp_path, ref, est, s


def test_evaluate_library_sim3_recovers_scale(files):
    _, ref, est, s = files
    res = evaluate(ref, est, align="sim3", t_max_diff=0.005)
    assert res.matches == len(ref)
    assert res.alignment.s == pytest.approx(1 / s, rel=1e-9)
    assert res.ape.trans.rmse < 1e-6 and res.ape.rot_deg.rmse < 1e-6
    assert res.rpe is not None and res.rpe.trans.rmse < 1e-6
    d = res.to_dict()
    json.dumps(d)
    assert {"ape_trans", "ape_rot_deg", "rpe_trans", "rpe_rot_deg", "alignment", "matches"} <= d.keys()
    assert "rmse" in d["ape_trans"] and "scale" in d["alignment"]
    json.dumps(res.to_dict(arrays=True))
    assert "APE trans (m)" in res.table()
    se3 = evaluate(ref, est, align="se3", t_max_diff=0.005)
    assert se3.ape.trans.rmse > 0.1  # scale mismatch shows without Sim(3)


def test_cli_writes_json_and_png(files, capsys):
    d, ref, _, s = files
    out_json, out_png = d / "out" / "res.json", d / "out" / "traj.png"
    rc = main(
        ["evaluate", "--ref", str(d / "ref.tum"), "--est", str(d / "est.tum"), "--align", "sim3",
         "--t_max_diff", "0.005", "--delta", "0.5", "--delta_unit", "s",
         "--save_json", str(out_json), "--plot", str(out_png)]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "APE trans" in printed and "RPE trans" in printed
    res = json.loads(out_json.read_text())
    assert res["matches"] == len(ref)
    assert res["ape_trans"]["rmse"] < 1e-6
    assert res["alignment"]["scale"] == pytest.approx(1 / s, rel=1e-9)
    assert res["rpe_delta"] == 0.5 and res["rpe_delta_unit"] == "s"
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (d / "out").iterdir()) == ["res.json", "traj.png"]  # no temp files left


def test_cli_euroc_reference_and_4dof(tmp_path):
    ref = read_euroc_gt(DATA / "euroc_gt_small.csv")
    c, s_ = np.cos(0.4), np.sin(0.4)
    est = ref.transformed(make_T(np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]]), np.array([1.0, 0, 0])))
    write_tum(tmp_path / "est.tum", est)
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--ref", str(DATA / "euroc_gt_small.csv"), "--est", str(tmp_path / "est.tum"),
               "--align", "4dof", "--delta", "1", "--delta_unit", "f", "--save_json", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["matches"] == 3 and res["ape_trans"]["rmse"] < 1e-6 and res["ape_rot_deg"]["max"] < 1e-4


def test_failing_cli_writes_nothing(files, capsys):
    d, *_ = files
    bad = d / "bad.tum"
    bad.write_text("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    out = d / "new"
    args = ["--save_json", str(out / "r.json"), "--plot", str(out / "p.png")]
    rc = main(["evaluate", "--ref", str(d / "ref.tum"), "--est", str(bad), *args])
    assert rc == 2
    assert f"{bad}:2" in capsys.readouterr().err
    # no overlap in time: association fails
    far = smooth_trajectory()
    write_tum(d / "far.tum", Trajectory(far.t + 1000.0, far.T))
    rc = main(["evaluate", "--ref", str(d / "ref.tum"), "--est", str(d / "far.tum"), *args])
    assert rc == 2
    assert "t_max_diff" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("flag, value", [("--t_max_diff", "-1"), ("--delta", "0")])
def test_non_positive_matching_window_or_delta_is_refused(files, capsys, flag, value):
    """``--t_max_diff -1`` ran to an empty association, ``--delta 0`` to a silently empty RPE."""
    d, *_ = files
    rc = main(["evaluate", "--ref", str(d / "ref.tum"), "--est", str(d / "ref.tum"), flag, value])
    assert rc == 2
    assert f"{flag} = {value} is outside the allowed range > 0" in capsys.readouterr().err
