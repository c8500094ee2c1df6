"""VO with a gap: every segment solved and pooled against the longest alone and against the whole recording.

Run: ``python benchmarks/bench_vo_gaps.py [--seeds 1,2] [--seconds 20] [--gap 8,12] [--noise 3]``.

Per seed: the default rig (exact physics model), pattern C on the smooth base (``handheld 0``), 30 Hz
VO with the bench's noise (``--noise`` % of the spring swing, unknown Sim(3)), the frames in ``--gap``
[s] removed (tracking lost). Solved three ways: no gap (all frames), the gap pooled (``vo_segments:
pool``) and the longest segment only (``vo_segments: longest``). Prints one JSON line per solve:
err_s, err_G, the sigmas, reliable, and whether the truth is inside 3 sigma.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from springgraph.bench_sim import make_vo
from springgraph.estimator import SolveConfig, solve
from springgraph.jsonable import dumps_json
from springgraph.metrics import gravity_error_deg, scale_error
from springgraph.models.exact import ExactSpringModel
from springgraph.pose_jitter import swing_rms
from springgraph.progress import Progress
from springgraph.rig import load_rig
from springgraph.simulator import simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--gap", default="8,12", help="start,end [s] of the frames removed")
    ap.add_argument("--noise", type=float, default=3.0, help="VO noise, %% of the spring swing")
    ap.add_argument("--rig", default="configs/rig.yaml")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig(a.rig)
    model = ExactSpringModel(rig)
    g0, g1 = (float(x) for x in a.gap.split(","))
    cfg = SolveConfig()
    for seed in (int(s) for s in a.seeds.split(",")):
        sim = simulate(rig, "C", seconds=a.seconds, seed=seed, rate_hz=360.0, handheld=0.0)
        swing = swing_rms(sim.arrays["e"])
        vo, truth = make_vo(sim.camera.subset(np.arange(0, len(sim.camera), 12)), swing, a.noise, 0.0,
                            np.random.default_rng(1000 + seed))
        keep = np.nonzero((vo.t < vo.t[0] + g0) | (vo.t >= vo.t[0] + g1))[0]
        cases = {"no gap": (vo, cfg), "gap, pooled": (vo.subset(keep), cfg),
                 "gap, longest only": (vo.subset(keep), replace(cfg, vo_segments="longest"))}
        for name, (v, c) in cases.items():
            t0 = time.perf_counter()
            res = solve(v, model, c, progress=Progress())
            err_s, err_g = scale_error(truth["scale"], res.scale), gravity_error_deg(truth["gravity_vo"], res.gravity_vo)
            rel = res.scale_sigma / res.scale
            print(dumps_json(dict(seed=seed, case=name, seconds=a.seconds, gap=[g0, g1], noise_pct=a.noise,
                                  noise_mm_deg_per_axis=[1e3 * swing[1] * a.noise / 100 / np.sqrt(3),
                                                         np.degrees(swing[0]) * a.noise / 100 / np.sqrt(3)],
                                  frames=len(v), err_s=err_s, err_G_deg=err_g, sigma_s_rel=rel,
                                  sigma_G_deg=res.gravity_sigma_deg, in_3sigma=bool(err_s <= 3 * rel and
                                                                                      err_g <= 3 * res.gravity_sigma_deg),
                                  reliable=res.reliable, seconds_solve=time.perf_counter() - t0,
                                  segments=[s["status"] for s in res.segments]), indent=None), flush=True)


if __name__ == "__main__":
    main()
