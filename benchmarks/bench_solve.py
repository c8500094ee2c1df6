"""Solve-time benchmark: time vs sequence length (10, 30, 90 s at 30 Hz VO), per linearisation and LM iteration.

Run: ``python benchmarks/bench_solve.py [--lengths 10,30,90] [--backend python|gtsam]``.
Same as ``springgraph bench timing``; ``--backend gtsam`` times gtsam's C++ LM over the same factors.
"""

from __future__ import annotations

import argparse

import torch

from springgraph.bench_sim import timing_case
from springgraph.estimator import SolveConfig
from springgraph.jsonable import dumps_json
from springgraph.rig import load_rig
from springgraph.models.exact import ExactSpringModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lengths", default="10,30,90")
    ap.add_argument("--backend", default="python")
    ap.add_argument("--grouping", default="sample")
    ap.add_argument("--rig", default="configs/rig.yaml")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig(a.rig)
    cfg = SolveConfig(backend=a.backend, factor_grouping=a.grouping)
    for x in a.lengths.split(","):
        print(dumps_json(timing_case(rig, ExactSpringModel(rig), float(x), cfg), indent=None), flush=True)


if __name__ == "__main__":
    main()
