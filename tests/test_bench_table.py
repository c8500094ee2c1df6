"""The bench table counts what matters for honesty: runs reported reliable, and those of them the truth is outside."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from springgraph.bench_sim import BenchRow
from springgraph.cli.cmd_bench import _table, _write_bench

DATA = Path(__file__).parent / "data"


def _row(seed: int, err_G: float, sigma_G: float, reliable: bool) -> BenchRow:
    covered = err_G <= 3 * sigma_G
    return BenchRow(0.0, 0.0, seed, 0.01, err_G, 0.003, 0.02, sigma_G, True, covered, 1.0, True, 0, reliable)


def test_reliable_columns_and_footer(tmp_path):
    rows = [_row(1, 1.0, 1.0, True),        # right and reliable
            _row(2, 178.0, 2.0, False),     # a flip, flagged
            _row(3, 40.0, 2.0, True)]       # confidently wrong: 20 sigma
    assert [r.confidently_wrong for r in rows] == [False, False, True]
    assert rows[2].max_sigmas == 20.0
    table = _table(rows, 3, 10.0, "test", ["smooth", "smooth", "handheld"])
    assert "| smooth | 0 | 0 |" in table and "| 1/2 | 0 | 1.0 |" in table  # reliable 1/2, none wrong, worst 1 sigma
    assert "| handheld | 0 | 0 |" in table and "| 1/1 | 1 | 20.0 |" in table
    assert "2 reported reliable, of which 1 outside their 3 sigma and 1 off by more than 10 sigma" in table
    _write_bench(str(tmp_path / "out"), table, rows, [dict(seed=r.seed) for r in rows], ["smooth", "smooth", "handheld"])
    with open(tmp_path / "out" / "rows.csv") as f:
        got = list(csv.DictReader(f))
    assert [g["base"] for g in got] == ["smooth", "smooth", "handheld"] and [g["reliable"] for g in got] == ["True", "False", "True"]
    assert json.loads((tmp_path / "out" / "rows.json").read_text())[2] == {"seed": 3}
    assert (tmp_path / "out" / "table.md").read_text() == table


def _len_row(seed: int, err_s: float, err_G: float) -> BenchRow:
    return BenchRow(3.0, 0.0, seed, err_s, err_G, 0.003, 0.02, 2.0, err_s <= 0.06, err_G <= 6.0, 99.0, True, 0, True)


def test_bench_by_length_summary_and_figure():
    """`bench sim --seconds 10,30,120`: per base and noise, the errors at each length as a fraction of
    the 30 s row; the log-log figure has one error and one sigma line per (base, noise) and labelled axes."""
    from springgraph.bench_length import length_figure, length_summary

    rows, labels, lengths = [], [], []
    for T, e in ((10.0, 0.04), (30.0, 0.02), (120.0, 0.01)):
        for seed in (1, 2):
            rows.append(_len_row(seed, e * seed, 2.0 * seed * 30.0 / T))  # solve time 99 s: not the length
            labels.append("handheld")
            lengths.append(T)
    summary = length_summary(rows, labels, lengths)
    # 30 s: mean err_s 0.03, err_G 3.0 deg; 120 s: 0.015 and 0.75 deg -> ratios 0.50 and 0.25
    assert "| handheld | 3 | 30 | 2 | 0.0300 | 3.00 |" in summary
    assert summary.splitlines()[4].endswith("| 0.50 | 0.25 |")
    assert summary.splitlines()[2].endswith("| 2.00 | 3.00 |")
    fig = length_figure(rows, labels, lengths)
    ax_s, ax_g = fig.axes
    assert ax_s.get_xscale() == "log" and ax_s.get_yscale() == "log"
    assert ax_s.get_xlabel() == "recording length [s]" and "[%]" in ax_s.get_ylabel() and "[deg]" in ax_g.get_ylabel()
    got = {ln.get_label(): ln.get_ydata() for ln in ax_s.get_lines()}
    assert np.allclose(got["handheld, 3 % noise: error"], [6.0, 3.0, 1.5])  # mean err_s [%] at 10, 30, 120 s
    assert np.allclose(got["handheld, 3 % noise: sigma"], [2.0, 2.0, 2.0])


def test_bench_lengths_refused_before_compute(tmp_path, capsys):
    """Bad lengths, and a recorded base with no gap-free window of a requested length, are refused before any
    solve, and no output folder is left."""
    from springgraph.bench_length import parse_lengths
    from springgraph.cli.main import main
    from springgraph.errors import ConfigError

    assert parse_lengths("10,30,60") == [10.0, 30.0, 60.0]
    for bad in ("10,x", "30,10", "10,10", "0.5", "1e9"):
        with pytest.raises(ConfigError, match="--seconds"):
            parse_lengths(bad)
    out = tmp_path / "bench"
    rc = main(["bench", "sim", "--base", str(DATA / "tum_fr1_xyz_12s.txt"), "--seconds", "5,60", "--seeds", "1",
               "--noise", "0", "--out", str(out)])
    assert rc != 0 and not out.exists()
    assert "no gap-free window of 60 s" in capsys.readouterr().err
