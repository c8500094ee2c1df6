"""The scale sigma with and without the finer knot side's scale change, from ``bench sim`` runs (benchmark).

    springgraph bench sim --base smooth handheld --seconds 10,30 --seeds 6 --noise 3,10 --out grid_sim
    python benchmarks/bench_knot_fine_scale.py grid_sim/rows.json [more rows.json ...]

The knot-systematic term (docs/estimator.md, "Systematic sigma terms") re-solves at 1.25x and 0.8x the
base knot spacing (and on noisy VO the coarser one from scratch too) and folds the largest change into
the sigmas. ``bench sim`` keeps every re-solve's change in ``rows.json``; this script rebuilds each noisy
run's scale sigma both ways, with the finer side's scale change (``knot_systematic_fine_scale_noisy:
true``) and without it (false, E12d), the gravity-mode check's widening included, and checks the rebuild
against the reported sigma. It prints, per base, length and noise row: the mean scale error, the median
relative scale sigma both ways, how many runs have the truth inside 3 sigma (scale; scale and gravity),
and in how many the finer side set the scale sigma; then the share of runs within 1 / 2 / 3 sigma (a
calibrated Gaussian sigma: 68 / 95 / 99.7 %) and the runs outside 3 sigma. Clean-VO runs are skipped
(the rule does not touch them). Nothing is solved here.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np


def rebuild(detail: dict) -> dict | None:
    """One ``rows.json`` entry's scale sigma with and without the finer side; None for clean VO (no cold re-solve)."""
    r, m = detail["result"], detail["metrics"]
    ks = r["info"].get("knot_systematic", {})
    res = ks.get("resolves") or []
    if not any(x["cold"] for x in res):  # clean VO, or knot_systematic_cold off: the rule does not apply
        return None
    dt, s, s_gt = r["knot_spacing"], r["scale"], m["scale_gt"]
    d_with = max(x["scale_delta"] for x in res)
    d_without = max(x["scale_delta"] for x in res if x["knot_spacing"] > dt)
    mode = r["info"].get("consistency", {}).get("gravity_mode") or {}
    widen = abs(mode["scale"] - s) if mode and not mode.get("passed", True) else 0.0  # check 1's systematic term
    sig_with = math.hypot(math.hypot(ks["scale_sigma_stat"], d_with), widen)
    sig_without = math.hypot(math.hypot(ks["scale_sigma_stat"], d_without), widen)
    fine_rule = r["info"]["knot_systematic"].get("scale_delta_from")  # absent before E12d: the finer side counted
    reported = sig_with if fine_rule is None or len(fine_rule) == len(res) else sig_without
    return dict(base=Path(str(detail.get("base"))).name.replace("_groundtruth.txt", ""), seconds=detail.get("seconds"),
                noise=detail["row"]["noise_pct"], seed=detail["row"]["seed"], err_s=abs(s / s_gt - 1),
                rebuild_ratio=reported / r["scale_sigma"], rel_with=sig_with / s, rel_without=sig_without / s,
                z_with=abs(s - s_gt) / sig_with, z_without=abs(s - s_gt) / sig_without,
                z_gravity=m["err_G_deg"] / r["gravity_sigma_deg"], finer_set_it=d_with > d_without)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rows", nargs="+", help="rows.json of springgraph bench sim --base ...")
    args = ap.parse_args()
    runs = [x for p in args.rows for d in json.loads(Path(p).read_text(encoding="utf-8")) if (x := rebuild(d))]
    if not runs:
        print("no noisy-VO runs with a cold knot re-solve in these files")
        return 1
    ratios = [x["rebuild_ratio"] for x in runs]
    print(f"{len(runs)} noisy runs; rebuilt / reported scale sigma: {min(ratios):.6f} .. {max(ratios):.6f}")
    groups = defaultdict(list)
    for x in runs:
        groups[(x["base"], x["seconds"], x["noise"])].append(x)
    print("| base | length [s] | noise % | runs | err_s mean | median rel. sigma_s with / without the finer side "
          "| scale inside 3 sigma with / without | scale and gravity inside 3 sigma with / without | finer side set it |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (base, T, noise), xs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0, kv[0][2])):
        both = lambda z: sum(x[z] <= 3 and x["z_gravity"] <= 3 for x in xs)  # noqa: E731
        print(f"| {base} | {T:g} | {noise:g} | {len(xs)} | {100 * np.mean([x['err_s'] for x in xs]):.1f} % "
              f"| {100 * np.median([x['rel_with'] for x in xs]):.1f} / {100 * np.median([x['rel_without'] for x in xs]):.1f} % "
              f"| {sum(x['z_with'] <= 3 for x in xs)} / {sum(x['z_without'] <= 3 for x in xs)} "
              f"| {both('z_with')} / {both('z_without')} | {sum(x['finer_set_it'] for x in xs)} |")
    for name in ("z_with", "z_without"):
        z = np.array([x[name] for x in runs])
        print(f"{name}: within 1 / 2 / 3 sigma {100 * np.mean(z <= 1):.0f} / {100 * np.mean(z <= 2):.0f} / "
              f"{100 * np.mean(z <= 3):.0f} %, median {np.median(z):.2f}, max {z.max():.1f}")
    for x in runs:
        if max(x["z_with"], x["z_without"], x["z_gravity"]) > 3:
            print(f"outside 3 sigma: {x['base']} {x['seconds']:g} s, {x['noise']:g} %, seed {x['seed']}: err_s "
                  f"{100 * x['err_s']:.1f} %, z scale {x['z_with']:.1f} with / {x['z_without']:.1f} without, "
                  f"z gravity {x['z_gravity']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
