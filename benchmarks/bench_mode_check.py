"""The gravity-mode check's decisions against the truth, on every base kind (benchmark, not a test).

    python benchmarks/bench_mode_check.py --base smooth handheld tests/data/tum_fr3_walking_xyz_12s.txt \\
        --seeds 1,2,3 --noise 0,3,10 --seconds 10 [--out DIR]

Each case: the default rig with its exact damped spring model, pattern C, the base kind as in
``springgraph bench sim --base`` (smooth, handheld, or a recorded TUM / EuRoC file replayed in a
seeded window; the TUM RGB-D recordings: Sturm et al., IROS 2012, CC BY 4.0), VO at 30 Hz from
camera truth in a random Sim(3) with the bench's noise unit (% of the spring's swing, printed in
mm / deg), the default two-stage solve. Per case it prints the reported answer's errors, the
gravity error of the answer the gravity-mode check judged ("checked": the finer base's where
check 4 swapped in the coarser base's answer), the alternative mode's, the check's statistics
(docs/estimator.md, "Consistency checks": the likelihood ratio E14, the autocorrelation-time z
of E15, the group-mean t of E15b) with the verdict each rule gives, the from-scratch re-solve on
the coarser base (check 4, clean VO only) and the final ``reliable``. At the end, per rule, the
flips (checked err_G > 90 deg) it passes and the right answers it flags, and the flips reported
reliable after all checks. Writes ``rows.json`` with ``--out``.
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

FLIP_DEG = 90.0
"""A solution whose gravity is more than this far from the truth [deg] is a flip."""

HEADER = ("| base | s | seed | noise % (mm / deg) | err_s | err_G [deg] | checked err_G [deg] | alternative err_G [deg] "
          "| LR / threshold "
          "| z (E15) | t (E15b) / threshold | verdict E15 | verdict E15b | coarser base from scratch [deg away] "
          "| its err_s / err_G [deg] | reliable | s/solve |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def run_case(rig, model, kind, seed: int, noise: float, seconds: float) -> dict:
    """Simulate, make VO, solve (default config); the mode check's numbers and both verdicts."""
    _, vo, truth, _ = simulate_vo_case(rig, seed, seconds, noise, handheld=kind.handheld,
                                       base_motion=kind.motion(seconds, seed))  # 30 Hz VO
    t0 = time.perf_counter()
    res = SpringProblem(vo, model, SolveConfig()).solve()
    wall = time.perf_counter() - t0
    m = res.info["consistency"]["gravity_mode"]
    lr_ok = m["lr"] > m["threshold"]
    spacing = res.info["consistency"].get("spacing_mode")
    return dict(base=kind.label, seconds=seconds, seed=seed, noise_pct=noise, wall_s=wall,
                noise_mm=1e3 * truth["sigma_trans"], noise_deg=float(np.degrees(truth["sigma_rot"])),
                err_s=scale_error(truth["scale"], res.scale), err_G=gravity_error_deg(truth["gravity_vo"], res.gravity_vo),
                alt_err_G=gravity_error_deg(truth["gravity_vo"], np.asarray(m["gravity_vo"])),
                lr=m["lr"], lr_threshold=m["threshold"], z=m["z"], z_threshold=m["z_threshold"], t=m["t"],
                t_threshold=m["t_threshold"], same_mode=m["same_mode"], reliable=bool(res.reliable),
                passed_z=bool(m["same_mode"] or (lr_ok and m["z"] > m["z_threshold"])),
                passed_t=bool(m["same_mode"] or (lr_ok and m["t"] > m["t_threshold"])),
                checked_err_G=gravity_error_deg(truth["gravity_vo"], np.asarray(
                    (spacing or {}).get("finer_solution", {}).get("gravity_vo", res.gravity_vo))),
                spacing_angle_deg=None if spacing is None else spacing["angle_deg"],
                spacing_err_s=None if spacing is None else scale_error(truth["scale"], spacing["scale"]),
                spacing_err_G=None if spacing is None else gravity_error_deg(truth["gravity_vo"],
                                                                            np.asarray(spacing["gravity_vo"])),
                sigma_s=res.scale_sigma / res.scale, sigma_G=res.gravity_sigma_deg)


def markdown_row(r: dict) -> str:
    """One table row of a case of :func:`run_case`."""
    verdict = lambda ok: "passed" if ok else "flagged"
    return (f"| {r['base']} | {r['seconds']:g} | {r['seed']} | {r['noise_pct']:g} ({r['noise_mm']:.2f} / "
            f"{r['noise_deg']:.2f}) | {r['err_s']:.1%} | {r['err_G']:.1f} | {r['checked_err_G']:.1f} | {r['alt_err_G']:.1f} | {r['lr']:.1f} / "
            f"{r['lr_threshold']:.1f} | {r['z']:.2f} | {r['t']:.2f} / {r['t_threshold']:.2f} | "
            f"{verdict(r['passed_z'])} | {verdict(r['passed_t'])} | "
            f"{'-' if r['spacing_angle_deg'] is None else format(r['spacing_angle_deg'], '.1f')} | "
            f"{_coarse_cell(r)} | "
            f"{'yes' if r['reliable'] else 'no'} | {r['wall_s']:.0f} |")


def _coarse_cell(r: dict) -> str:
    """The coarser-base re-solve's errors (check 4), ``-`` where it did not run."""
    if r["spacing_err_s"] is None:
        return "-"
    return f"{r['spacing_err_s']:.1%} / {r['spacing_err_G']:.1f}"


def summary(rows: list[dict]) -> list[str]:
    """Per rule: flips it would report reliable (the check passed on a flip), right answers it flags."""
    lines = []
    for key, name in (("passed_z", "E15 (z > 3.09)"), ("passed_t", "E15b (group-mean t)")):
        wrong = [r for r in rows if r[key] and r["checked_err_G"] > FLIP_DEG]
        flagged = [r for r in rows if not r[key] and r["checked_err_G"] <= FLIP_DEG]
        n_flips = sum(r["checked_err_G"] > FLIP_DEG for r in rows)
        lines.append(f"{name}: {len(wrong)} of {n_flips} flips passed the check (confidently wrong); "
                     f"{len(flagged)} of {len(rows) - n_flips} right-mode answers flagged")
    wrong = sum(r["reliable"] and r["err_G"] > FLIP_DEG for r in rows)
    lines.append(f"all checks: {wrong} flips reported reliable; {sum(not r['reliable'] for r in rows)} of {len(rows)} "
                 f"results unreliable")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", nargs="+", default=["handheld"], metavar="smooth|handheld|FILE")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--noise", default="0,3", help="VO noise, %% of the swing, comma separated")
    ap.add_argument("--seconds", default="10", help="window lengths [s], comma separated")
    ap.add_argument("--out", type=Path, default=None, help="folder for rows.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rig = load_rig()
    model = ExactSpringModel(rig, damping=True)
    cases = [(k, int(s), float(n), float(T)) for k in parse_bases(args.base) for T in args.seconds.split(",")
             for s in args.seeds.split(",") for n in args.noise.split(",")]
    rows = []
    print(HEADER, flush=True)
    for kind, seed, noise, seconds in progress_bar(cases, desc="bench mode check", unit="case"):
        rows.append(run_case(rig, model, kind, seed, noise, seconds))
        print(markdown_row(rows[-1]), flush=True)
    print("\n".join(summary(rows)))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "rows.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
