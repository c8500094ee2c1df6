"""The graph-extension example runs and its user factor takes effect."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np


def test_extend_graph_example():
    path = Path(__file__).resolve().parents[1] / "examples" / "extend_graph.py"
    spec = importlib.util.spec_from_file_location("extend_graph", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(seconds=5.0)
    # the known-scale prior (1 %) pins the scale, starting from a scale search over six decades;
    # the reported sigma includes the residual-autocorrelation inflation (estimator docstring)
    assert abs(out["scale"] / out["scale_true"] - 1) < 0.05
    assert out["scale_sigma"] / out["scale"] < 0.025
