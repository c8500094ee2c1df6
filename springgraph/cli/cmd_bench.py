"""``springgraph bench sim`` (seed Sec. IV-B protocol) and ``springgraph bench timing``."""

from __future__ import annotations

import argparse
import sys
import csv
import io

import numpy as np
import torch

from springgraph.atomic import atomic_output_dir
from springgraph.cli.options import add_overwrite_argument
from springgraph.bench_length import length_figure, length_summary, parse_lengths
from springgraph.bench_sim import NOISE_LEVELS, OUTLIER_LEVELS, SEED_TABLE, parse_bases, run_case, timing_case
from springgraph.estimator import SolveConfig
from springgraph.jsonable import write_json
from springgraph.outputs import check_output_dir
from springgraph.plots import render_pngs_or_warn
from springgraph.progress import progress_bar
from springgraph.rig import load_rig
from springgraph.models.exact import ExactSpringModel
from springgraph.training import load_model


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", required=True)
    s = sub.add_parser("sim", help="simulation protocol: noise {0,3,5,10}%%, outliers {1,3,5}%% at 3%% noise")
    s.add_argument("--rig", default=None, help="rig YAML (default: the shipped rig.yaml)")
    s.add_argument("--seeds", type=int, default=6)
    s.add_argument("--seconds", default="30", metavar="T[,T,...]",
                   help="sequence length [s] (default %(default)s); several (e.g. 10,30,60,120): the protocol per "
                        "length, plus length.md and length.png (error and sigma against length, log-log)")
    s.add_argument("--quick", action="store_true", help="2 seeds, 10 s, rows 0%% and 3%% noise and 5%% outliers")
    s.add_argument("--noise", metavar="P,P,...", help="only these noise rows (%%, no outliers), e.g. 0,3,10")
    s.add_argument("--config", help="solve.yaml")
    s.add_argument("--out", default="bench_sim", help="folder for table.md, rows.csv, rows.json")
    s.add_argument("--handheld", type=float, default=0.0,
                   help="footfall excitation knob of the simulated base (default 0: smooth; see README for why); "
                        "ignored with --base")
    s.add_argument("--base", nargs="+", default=None, metavar="smooth|handheld|FILE",
                   help="base kinds, each its own rows: smooth (handheld 0), handheld (1), or a recorded TUM/EuRoC "
                        "trajectory replayed in windows of --seconds at seeded starts (docs/real_base.md; the TUM "
                        "RGB-D windows in tests/data: Sturm et al., IROS 2012, CC BY 4.0)")
    s.add_argument("--model", default="exact", metavar="exact|MODEL.pt",
                   help="spring model: the rig's analytic model (default) or a DFN file")
    s.add_argument("--undamped", action="store_true", help="switch the rig's damping off (the analytic model is then D-only)")
    add_overwrite_argument(s)
    t = sub.add_parser("timing", help="solve time vs sequence length")
    t.add_argument("--rig", default=None, help="rig YAML (default: the shipped rig.yaml)")
    t.add_argument("--lengths", default="10,30,90", help="seconds, comma separated")
    t.add_argument("--config", help="solve.yaml")
    t.add_argument("--out", default="bench_timing", help="folder for timing.md, timing.json")
    add_overwrite_argument(t)


_COLUMNS = ("| noise % | outliers % | APE mean / median / std [m] (seed) | err_s mean (seed) | err_G mean [deg] (seed) "
            "| 3-sigma coverage s / G | median rel. sigma_s | median sigma_G [deg] | reliable | reliable but outside 3 sigma "
            "| worst reliable error [sigma] | s/solve | median sigma_CRB s / G [%, deg] | median err / sigma_CRB s / G |")


def _row_cells(k: tuple[float, float], rr: list) -> str:
    """The table cells of the runs ``rr`` at (noise %, outlier %) ``k``."""
    a = np.array([r.ape_m for r in rr])
    sd = SEED_TABLE.get(k, (np.nan, np.nan, np.nan))
    return (f"{k[0]:g} | {k[1]:g} | {a.mean():.3f} / {np.median(a):.3f} / {a.std():.3f} ({sd[0]:.3f}) | "
            f"{np.mean([r.err_s for r in rr]):.4f} ({sd[1]:.3f}) | {np.mean([r.err_G_deg for r in rr]):.2f} ({sd[2]:.2f}) | "
            f"{np.mean([r.covered_s for r in rr]):.0%} / {np.mean([r.covered_G for r in rr]):.0%} | "
            f"{np.median([r.scale_rel_sigma for r in rr]):.3g} | {np.median([r.gravity_sigma_deg for r in rr]):.3g} | "
            f"{sum(r.reliable for r in rr)}/{len(rr)} | {sum(r.confidently_wrong for r in rr)} | "
            f"{_worst(rr)} | {np.mean([r.seconds for r in rr]):.1f} | {_crb_cells(rr)} |")


def _crb_cells(rr: list) -> str:
    """Median Cramer-Rao bound of the runs (scale %, gravity deg) and median error in bound sigmas ("-" without one)."""
    crb = [(r.crb_scale_rel, r.crb_gravity_deg, *r.crb_ratios) for r in rr if np.isfinite(r.crb_scale_rel)]
    if not crb:
        return "- | -"
    m = np.median(np.array(crb), axis=0)
    return f"{100 * m[0]:.3g} / {m[1]:.3g} | {m[2]:.3g} / {m[3]:.3g}"


def _worst(rr: list) -> str:
    """The largest error in reported sigmas among the runs reported reliable ("-" if none)."""
    z = [r.max_sigmas for r in rr if r.reliable]
    return f"{max(z):.1f}" if z else "-"


def _footer(rows: list) -> list[str]:
    cov = [r.covered_s and r.covered_G for r in rows]
    rel = [r for r in rows if r.reliable]
    return ["", f"Overall 3-sigma coverage (scale and gravity both): {np.mean(cov):.0%} of {len(cov)} runs; "
                f"{len(rel)} reported reliable, of which {sum(r.confidently_wrong for r in rel)} outside their 3 sigma "
                f"and {sum(r.max_sigmas > 10 for r in rel)} off by more than 10 sigma."]


def _table(rows, seeds, seconds, setting: str = "", bases: list[str] | None = None) -> str:
    """Markdown table of the bench rows, one line per (base, noise, outliers); ``bases[i]`` names ``rows[i]``'s base."""
    with_base = bases is not None
    labels = bases if with_base else [""] * len(rows)
    what = f"bases {', '.join(dict.fromkeys(bases))}" if with_base else "pattern C"
    lines = [
        f"springgraph bench sim: {what} ({setting}), {seconds:g} s, VO 30 Hz from camera truth with a random "
        f"Sim(3), {seeds} seeds per row" + (" (pattern C for the simulated bases)." if with_base else "."),
        "Noise unit: level p = per-axis Gaussian noise whose RMS norm is p% of the RMS spring swing "
        "(rotation and translation separately). Outliers: random poses. sigma_CRB: the Cramer-Rao bound of the "
        "case (springgraph plan, docs/planning.md; the inliers' noise, the solve's knot spacing).",
        "",
        ("| base " if with_base else "") + _COLUMNS,
        "|---" * (14 + with_base) + "|",
    ]
    for b in dict.fromkeys(labels):
        mine = [r for r, rb in zip(rows, labels) if rb == b]
        for k in sorted({(r.noise_pct, r.outlier_pct) for r in mine}, key=lambda k: (k[1], k[0])):
            rr = [r for r in mine if (r.noise_pct, r.outlier_pct) == k]
            lines.append(("| " + b + " | " if with_base else "| ") + _row_cells(k, rr))
    lines += _footer(rows)
    return "\n".join(lines) + "\n"


def _base_motions(kinds: list, seeds: int, seconds: float) -> dict:
    """Each (base, seed)'s recorded window of ``seconds`` (None for simulated bases); a recording without
    such a window is a ConfigError, raised here, before any compute."""
    return {(b.label, seed): b.motion(seconds, seed) for b in kinds for seed in range(1, seeds + 1)}


def _run_sim_bases(args: argparse.Namespace, rig, model, model_name: str, cfg, seeds: int, seconds: float,
                   cases: list, kinds: list, motions: dict) -> tuple[list, list, list[str], str]:
    """``bench sim --base ...``: the protocol once per base kind; rows, details, base labels and the table
    (which names each row's base)."""
    effects = {"damping": 0.0} if args.undamped else None
    rows, details, labels, windows = [], [], [], []
    for (b, seed), m in motions.items():
        if m is not None:
            windows.append(f"{b} seed {seed}: [{m.info['window_s'][0]:g}, {m.info['window_s'][1]:g}] s")
    for kind in kinds:
        for (p, o) in progress_bar(cases, desc=f"bench sim {kind.label}", unit="case"):
            for seed in range(1, seeds + 1):
                m = motions[(kind.label, seed)]
                row, det = run_case(rig, model, p, o, seed, seconds, cfg, handheld=kind.handheld, effects=effects,
                                    base_motion=m)
                rows.append(row)
                labels.append(kind.label)
                details.append(dict(base=kind.label, base_motion=None if m is None else m.info, row=row.to_dict(), **det))
    setting = f"{'undamped' if args.undamped else 'damped'} rig {rig.name}, spring model {model_name}"
    table = _table(rows, seeds, seconds, setting, labels)
    if windows:
        table += "\nRecorded windows (s after the file's first stamp; first-pose mount): " + "; ".join(windows) + ".\n"
        cites = sorted({k.source["citation"] for k in kinds if k.source.get("citation")})
        table += "".join(f"Recording source: {c}.\n" for c in cites)
    return rows, details, labels, table


def _run_sim_simulated(args: argparse.Namespace, rig, model, model_name: str, cfg, seeds: int, seconds: float,
                       cases: list) -> tuple[list, list, str]:
    """``bench sim`` without ``--base``: pattern C at ``--handheld``; rows, details and the table."""
    rows, details = [], []
    for (p, o) in progress_bar(cases, desc=f"bench sim {seconds:g} s", unit="case"):
        for seed in range(1, seeds + 1):
            row, det = run_case(rig, model, p, o, seed, seconds, cfg, handheld=args.handheld,
                                effects={"damping": 0.0} if args.undamped else None)
            rows.append(row)
            details.append(dict(row=row.to_dict(), **det))
    setting = (f"handheld {args.handheld:g}, {'undamped' if args.undamped else 'damped'} rig {rig.name}, "
               f"spring model {model_name}")
    return rows, details, _table(rows, seeds, seconds, setting)


def _run_sim(args: argparse.Namespace, rig, model, model_name: str, cfg, seeds: int, lengths: list[float],
             cases: list) -> int:
    """The protocol at each length; one length: table.md, rows.csv, rows.json; several: also length.md and
    length.png (springgraph.bench_length)."""
    kinds = parse_bases(args.base) if args.base is not None else None
    motions = {T: _base_motions(kinds, seeds, T) for T in lengths} if kinds is not None else {}
    rows, details, labels, tables, row_lengths = [], [], [], [], []
    for T in lengths:
        if kinds is not None:
            r, d, lab, table = _run_sim_bases(args, rig, model, model_name, cfg, seeds, T, cases, kinds, motions[T])
        else:
            r, d, table = _run_sim_simulated(args, rig, model, model_name, cfg, seeds, T, cases)
            lab = [f"pattern C, handheld {args.handheld:g}"] * len(r)
        rows += r
        row_lengths += [T] * len(r)
        details += [dict(seconds=T, **x) for x in d] if len(lengths) > 1 else d
        labels += lab
        tables.append(table)
    extra: dict[str, str | bytes] = {}
    if len(lengths) > 1:
        summary = length_summary(rows, labels, row_lengths)
        pngs, failed = render_pngs_or_warn({"length.png": lambda: length_figure(rows, labels, row_lengths)})
        extra = {"length.md": summary, **pngs}
        tables.append(summary + "".join(f"\n{w}\n" for w in failed))
    _write_bench(args.out, "\n".join(tables), rows, details, labels if kinds is not None else None,
                 overwrite=args.overwrite, extra=extra)
    return 0


def _write_bench(out: str, table: str, rows: list, details: list, labels: list[str] | None = None,
                 overwrite: bool = False, extra: dict[str, str | bytes] | None = None) -> None:
    """``table.md``, ``rows.csv`` (with a ``base`` column when ``labels`` are given), ``rows.json`` and the
    ``extra`` files (name -> text or bytes) in ``out``, all or nothing; the table is printed."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=(["base"] if labels is not None else []) + list(rows[0].to_dict()))
    w.writeheader()
    for i, r in enumerate(rows):
        w.writerow(({"base": labels[i]} if labels is not None else {}) | r.to_dict())
    with atomic_output_dir(out, overwrite=overwrite) as stage:
        (stage / "table.md").write_text(table, encoding="utf-8")
        (stage / "rows.csv").write_text(buf.getvalue(), encoding="utf-8")
        write_json(stage / "rows.json", details, indent=1, default=float)
        for name, content in (extra or {}).items():
            if isinstance(content, bytes):
                (stage / name).write_bytes(content)
            else:
                (stage / name).write_text(content, encoding="utf-8")
    print(table)


def run(args: argparse.Namespace) -> int:
    # the output folder first, before any compute (docs/architecture.md, "All-or-nothing output")
    check_output_dir(args.out, args.overwrite, inputs=[args.rig, args.config, getattr(args, "model", None),
                                                       *(getattr(args, "base", None) or [])])
    torch.set_num_threads(1)
    rig = load_rig(args.rig)
    model_name = getattr(args, "model", "exact")
    if model_name == "exact":  # the rig's analytic model, with its damping unless the sims are undamped
        model = ExactSpringModel(rig, damping=not getattr(args, "undamped", False))
    else:
        model = load_model(model_name, expected_rig_fingerprint=rig.fingerprint(), dtype=torch.float64)
    cfg = SolveConfig.from_yaml(args.config) if args.config else SolveConfig()
    if args.bench == "timing":
        out = [timing_case(rig, model, float(x), cfg) for x in progress_bar(args.lengths.split(","), desc="bench timing", unit="case")]
        # the knot term's and the checks' re-solves overlap on the post-solve pool: one wall time for both
        lines = ["| length [s] | VO poses | base knots | factors | total [s] | camera fit | init | LM | post-solve "
                 "re-solves (wall) | iterations | per linearisation [s] | per LM iteration [s] | peak RSS [MiB] (rise) |",
                 "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for d in out:
            lines.append(f"| {d['seconds']:g} | {d['n_vo']} | {d['n_base_knots']} | {d['n_factors']} | {d['total_s']:.1f} | "
                         f"{d['camera_fit_s']:.1f} | {d['init_s']:.1f} | {d['lm_s']:.1f} | {d['post_solve_s']:.1f} | "
                         f"{d['iterations']} | {d['linearize_s']:.3f} | "
                         f"{d['iteration_s']:.3f} | {d['peak_rss_mb']:.0f} ({d['peak_rss_rise_mb']:+.0f}) |")
        table = "\n".join(lines) + "\n"
        with atomic_output_dir(args.out, overwrite=args.overwrite) as stage:
            (stage / "timing.md").write_text(table, encoding="utf-8")
            write_json(stage / "timing.json", out, indent=1)
        print(table)
        return 0
    if args.bench == "sim":
        seeds, lengths = args.seeds, parse_lengths(args.seconds)
        cases = [(p, 0.0) for p in NOISE_LEVELS] + [(3.0, o) for o in OUTLIER_LEVELS]
        if args.quick:
            seeds, lengths = min(seeds, 2), [min(lengths[0], 10.0)]
            cases = [(0.0, 0.0), (3.0, 0.0), (3.0, 5.0)]
        if args.noise:
            try:
                cases = [(float(p), 0.0) for p in args.noise.split(",")]
            except ValueError:
                print(f"springgraph bench: --noise must be comma-separated numbers, got {args.noise!r}", file=sys.stderr)
                return 2
            if any(not (0.0 <= p < 1000.0) for p, _ in cases):
                print(f"springgraph bench: --noise levels must be in [0, 1000) %, got {args.noise!r}", file=sys.stderr)
                return 2
        return _run_sim(args, rig, model, model_name, cfg, seeds, lengths, cases)
    return 2
