"""Extending the springgraph factor graph with your own factor, then solving.

A tape measure says the camera moved 0.50 m between two instants: we add a
known-scale prior (here from a simulated recording's truth) and solve. Any
gtsam factor over the documented keys works (``springgraph.factors``: B(k)
base controls, S(0) log-scale, G(0) R_w_vo, C(j) camera controls).

Run: ``python examples/extend_graph.py [--seconds 6]``.
"""

from __future__ import annotations

import argparse

import gtsam
import numpy as np
import torch


def main(seconds: float = 6.0) -> dict:
    from springgraph.bench_sim import make_vo
    from springgraph.estimator import SolveConfig, SpringProblem
    from springgraph.factors import S
    from springgraph.rig import load_rig
    from springgraph.simulator import simulate
    from springgraph.models.exact import ExactSpringModel

    torch.set_num_threads(1)
    # 1. data: a simulated recording and its VO (unknown Sim(3), 3 % noise)
    rig = load_rig("configs/rig.yaml")
    sim = simulate(rig, "C", seconds=seconds, seed=3)
    cam = sim.camera.subset(np.arange(0, len(sim.camera), 12))
    vo, truth = make_vo(cam, (0.05, 0.005), 3.0, 0.0, np.random.default_rng(0))

    # 2. build the graph (camera spline fitted to VO, physics factors, gauge prior)
    problem = SpringProblem(vo, ExactSpringModel(rig), SolveConfig(gravity_candidates=12, scale_grid=9, n_starts=1))

    # 3. add our own factor: tape measure between the camera at two VO stamps -> a known scale
    i, j = 10, len(vo) - 10
    d_vo = np.linalg.norm(vo.positions[j] - vo.positions[i])  # VO units
    d_tape = truth["scale"] * d_vo  # metres (what the tape would read), 1 % accurate
    problem.add_factor(gtsam.PriorFactorVector(S(0), np.array([np.log(d_tape / d_vo)]),
                                               gtsam.noiseModel.Isotropic.Sigma(1, 0.01)))

    # 4. initialise, optimise, marginals
    result = problem.solve()
    out = dict(scale=result.scale, scale_true=truth["scale"], scale_sigma=result.scale_sigma,
               gravity_sigma_deg=result.gravity_sigma_deg, converged=result.converged)
    print(out)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=6.0)
    main(ap.parse_args().seconds)
