"""The bench table counts what matters for honesty: runs reported reliable, and those of them the truth is outside."""

from __future__ import annotations

import csv
import json

from springgraph.bench_sim import BenchRow
from springgraph.cli.cmd_bench import _table, _write_bench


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
