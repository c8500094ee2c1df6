"""``springgraph bench sim`` (seed Sec. IV-B protocol) and ``springgraph bench timing``."""

from __future__ import annotations

import argparse
import json

HELP = "run benchmarks (simulation protocol, timing)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", required=True)
    s = sub.add_parser("sim", help="simulation protocol: noise {0,3,5,10}%%, outliers {1,3,5}%% at 3%% noise")
    s.add_argument("--rig", default=None, help="rig YAML (default: the shipped configs/rig.yaml)")
    s.add_argument("--seeds", type=int, default=6)
    s.add_argument("--seconds", type=float, default=30.0)
    s.add_argument("--quick", action="store_true", help="2 seeds, 10 s, rows 0%% and 3%% noise and 5%% outliers")
    s.add_argument("--config", help="solve.yaml")
    s.add_argument("--out", default="bench_sim", help="folder for table.md, rows.csv, rows.json")
    s.add_argument("--handheld", type=float, default=0.0,
                   help="footfall excitation knob of the simulated base (default 0: smooth; see README for why)")
    s.add_argument("--model", default="exact", metavar="exact|MODEL.pt",
                   help="spring model: the rig's analytic model (default) or a DFN file")
    s.add_argument("--undamped", action="store_true", help="switch the rig's damping off (the analytic model is then D-only)")
    t = sub.add_parser("timing", help="solve time vs sequence length")
    t.add_argument("--rig", default=None, help="rig YAML (default: the shipped configs/rig.yaml)")
    t.add_argument("--lengths", default="10,30,90", help="seconds, comma separated")
    t.add_argument("--config", help="solve.yaml")
    t.add_argument("--out", default="bench_timing")


def _table(rows, seeds, seconds, setting: str = "") -> str:
    import numpy as np

    from springgraph.bench_sim import SEED_TABLE

    lines = [
        f"springgraph bench sim: pattern C ({setting}), {seconds:g} s, VO 30 Hz from camera truth with a random "
        f"Sim(3), {seeds} seeds per row.",
        "Noise unit: level p = per-axis Gaussian noise whose RMS norm is p% of the RMS spring swing "
        "(rotation and translation separately). Outliers: random poses.",
        "",
        "| noise % | outliers % | APE mean / median / std [m] (seed) | err_s mean (seed) | err_G mean [deg] (seed) "
        "| 3-sigma coverage s / G | median rel. sigma_s | median sigma_G [deg] | s/solve |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r.noise_pct, r.outlier_pct) for r in rows}, key=lambda k: (k[1], k[0]))
    cov_all = []
    for k in keys:
        rr = [r for r in rows if (r.noise_pct, r.outlier_pct) == k]
        a = np.array([r.ape_m for r in rr])
        es = np.array([r.err_s for r in rr])
        eg = np.array([r.err_G_deg for r in rr])
        cs = np.mean([r.covered_s for r in rr])
        cg = np.mean([r.covered_G for r in rr])
        cov_all += [r.covered_s and r.covered_G for r in rr]
        sd = SEED_TABLE.get(k, (np.nan, np.nan, np.nan))
        lines.append(
            f"| {k[0]:g} | {k[1]:g} | {a.mean():.3f} / {np.median(a):.3f} / {a.std():.3f} ({sd[0]:.3f}) | "
            f"{es.mean():.4f} ({sd[1]:.3f}) | {eg.mean():.2f} ({sd[2]:.2f}) | {cs:.0%} / {cg:.0%} | "
            f"{np.median([r.scale_rel_sigma for r in rr]):.3g} | {np.median([r.gravity_sigma_deg for r in rr]):.3g} | "
            f"{np.mean([r.seconds for r in rr]):.1f} |")
    lines.append("")
    lines.append(f"Overall 3-sigma coverage (scale and gravity both): {np.mean(cov_all):.0%} of {len(cov_all)} runs.")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    import csv
    import io

    import torch
    from tqdm import tqdm

    from springgraph.atomic import atomic_output_dir
    from springgraph.bench_sim import NOISE_LEVELS, OUTLIER_LEVELS, run_case
    from springgraph.estimator import SolveConfig
    from springgraph.rig import load_rig
    from springgraph.spring_model import ExactSpringModel

    torch.set_num_threads(1)
    rig = load_rig(args.rig)
    model_name = getattr(args, "model", "exact")
    if model_name == "exact":  # the rig's analytic model, with its damping unless the sims are undamped
        model = ExactSpringModel(rig, damping=not getattr(args, "undamped", False))
    else:
        from springgraph.training import load_model

        model = load_model(model_name, expected_rig_fingerprint=rig.fingerprint(), dtype=torch.float64)
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    if args.bench == "timing":
        from springgraph.bench_sim import timing_case

        out = [timing_case(rig, model, float(x), cfg) for x in tqdm(args.lengths.split(","), desc="bench timing")]
        lines = ["| length [s] | VO poses | base knots | factors | total [s] | camera fit | init | LM | iterations "
                 "| per linearisation [s] | per LM iteration [s] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for d in out:
            lines.append(f"| {d['seconds']:g} | {d['n_vo']} | {d['n_base_knots']} | {d['n_factors']} | {d['total_s']:.1f} | "
                         f"{d['camera_fit_s']:.1f} | {d['init_s']:.1f} | {d['lm_s']:.1f} | {d['iterations']} | "
                         f"{d['linearize_s']:.3f} | {d['iteration_s']:.3f} |")
        table = "\n".join(lines) + "\n"
        with atomic_output_dir(args.out) as stage:
            (stage / "timing.md").write_text(table, encoding="utf-8")
            (stage / "timing.json").write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
        print(table)
        return 0
    if args.bench == "sim":
        seeds, seconds = args.seeds, args.seconds
        cases = [(p, 0.0) for p in NOISE_LEVELS] + [(3.0, o) for o in OUTLIER_LEVELS]
        if args.quick:
            seeds, seconds = min(seeds, 2), min(seconds, 10.0)
            cases = [(0.0, 0.0), (3.0, 0.0), (3.0, 5.0)]
        rows, details = [], []
        for (p, o) in tqdm(cases, desc="bench sim"):
            for seed in range(1, seeds + 1):
                row, det = run_case(rig, model, p, o, seed, seconds, cfg, handheld=args.handheld,
                                    effects={"damping": 0.0} if args.undamped else None)
                rows.append(row)
                details.append(dict(row=row.to_dict(), **det))
        setting = (f"handheld {args.handheld:g}, {'undamped' if args.undamped else 'damped'} rig {rig.name}, "
                   f"spring model {model_name}")
        table = _table(rows, seeds, seconds, setting)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0].to_dict()))
        w.writeheader()
        for r in rows:
            w.writerow(r.to_dict())
        with atomic_output_dir(args.out) as stage:
            (stage / "table.md").write_text(table, encoding="utf-8")
            (stage / "rows.csv").write_text(buf.getvalue(), encoding="utf-8")
            (stage / "rows.json").write_text(json.dumps(details, indent=1, default=float) + "\n", encoding="utf-8")
        print(table)
        return 0
    return 2
