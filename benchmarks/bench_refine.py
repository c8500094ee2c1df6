"""Two-stage solve against ``refine: collocation`` on broadband bases (benchmark, not a test).

    python benchmarks/bench_refine.py --base handheld tests/data/tum_fr3_walking_xyz_12s.txt \\
        --seeds 1,2 --noise 0,3 --seconds 10 [--out DIR]

Each case: the default rig with its exact damped spring model, pattern C, the base kind as in
``springgraph bench sim --base`` (smooth, handheld, or a recorded TUM / EuRoC file replayed in a
seeded window; the TUM RGB-D windows in tests/data: Sturm et al., IROS 2012, CC BY 4.0), VO at
30 Hz from camera truth in a random Sim(3) with the bench's noise unit (% of the spring's swing,
printed in mm / deg). One solve with ``refine: collocation`` per case gives both answers: the
two-stage one (``info.refine.two_stage``) and the refined one. Prints one markdown row per case
and the 3-sigma coverage; writes ``rows.json`` with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from springgraph.bench_sim import parse_bases, simulate_vo_case
from springgraph.estimator import SolveConfig, SpringProblem
from springgraph.metrics import gravity_error_deg, scale_error
from springgraph.models.exact import ExactSpringModel
from springgraph.progress import progress_bar
from springgraph.rig import load_rig

HEADER = ("| base | seed | noise % (mm / deg) | two-stage err_s / sigma | two-stage err_G / sigma [deg] | reliable "
          "| refined | refined err_s / sigma | refined err_G / sigma [deg] | reliable | s/solve |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def run_case(rig, model, kind, seed: int, noise: float, seconds: float) -> dict:
    """Simulate, make VO, solve with ``refine: collocation``; both answers against the truth."""
    _, vo, truth, _ = simulate_vo_case(rig, seed, seconds, noise, handheld=kind.handheld,
                                       base_motion=kind.motion(seconds, seed))  # 30 Hz VO
    t0 = time.perf_counter()
    res = SpringProblem(vo, model, SolveConfig(refine="collocation")).solve()
    wall = time.perf_counter() - t0
    ref = res.info["refine"]
    ts = ref.get("two_stage", dict(scale=res.scale, scale_sigma=res.scale_sigma, gravity_vo=list(res.gravity_vo),
                                   gravity_sigma_deg=res.gravity_sigma_deg, reliable=res.reliable))

    def score(scale, scale_sigma, g_vo, g_sigma, reliable) -> dict:
        e_s = scale_error(truth["scale"], scale)
        e_g = gravity_error_deg(truth["gravity_vo"], np.asarray(g_vo))
        rel_sigma = scale_sigma / scale if scale > 0 else float("inf")
        return dict(err_s=e_s, signed_s=scale / truth["scale"] - 1, sigma_s=rel_sigma, err_G=e_g, sigma_G=g_sigma,
                    reliable=bool(reliable), covered=bool(e_s <= 3 * rel_sigma and e_g <= 3 * g_sigma))

    return dict(base=kind.label, seed=seed, noise_pct=noise, seconds=seconds, applied=bool(ref["applied"]),
                noise_mm=1e3 * truth["sigma_trans"], noise_deg=float(np.degrees(truth["sigma_rot"])), wall_s=wall,
                two_stage=score(ts["scale"], ts["scale_sigma"], ts["gravity_vo"], ts["gravity_sigma_deg"], ts["reliable"]),
                refined=score(res.scale, res.scale_sigma, res.gravity_vo, res.gravity_sigma_deg, res.reliable),
                refine=ref)


def markdown_row(r: dict) -> str:
    """One table row of a case of :func:`run_case`."""
    a, b = r["two_stage"], r["refined"]
    cell = lambda x: (f"{x['err_s']:.1%} / {x['sigma_s']:.1%} | {x['err_G']:.1f} / {x['sigma_G']:.1f} | "
                      f"{'yes' if x['reliable'] else 'no'}")
    return (f"| {r['base']} | {r['seed']} | {r['noise_pct']:g} ({r['noise_mm']:.2f} / {r['noise_deg']:.2f}) | {cell(a)} "
            f"| {'yes' if r['applied'] else 'no (check passed)'} | {cell(b)} | {r['wall_s']:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", nargs="+", default=["handheld"], metavar="smooth|handheld|FILE")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--noise", default="0,3", help="VO noise, %% of the swing, comma separated")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None, help="folder for rows.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    cases = [(k, int(s), float(n)) for k in parse_bases(args.base) for s in args.seeds.split(",")
             for n in args.noise.split(",")]
    rows = []
    print(HEADER, flush=True)
    for kind, seed, noise in progress_bar(cases, desc="bench refine", unit="case"):
        rows.append(run_case(rig, model, kind, seed, noise, args.seconds))
        print(markdown_row(rows[-1]), flush=True)
    for which in ("two_stage", "refined"):
        cov = np.mean([r[which]["covered"] for r in rows])
        wrong = sum(r[which]["reliable"] and not r[which]["covered"] for r in rows)
        print(f"{which}: 3-sigma coverage (scale and gravity) {cov:.0%} of {len(rows)}; reliable but outside "
              f"3 sigma: {wrong}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "rows.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
