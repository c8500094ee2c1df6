"""Report of a discovery run: report.json, report.md, figures, and the updated rig.yaml (all atomic).

Figures (matplotlib object API, Agg):

- ``residual_vs_signature_<k>_<effect>.png``: held-out residual of the model
  before step k against the effect's fitted contribution (its signature),
- ``simulated_vs_measured.png``: camera deflection simulated from the measured
  base motion (forward simulation) with the base and the final model against
  the measured one (first seconds of the first held-out recording),
- ``residual_spectra.png``: Welch spectra of the held-out residual before/after.
"""

from __future__ import annotations

import os

import numpy as np
import yaml
from matplotlib.figure import Figure

from springgraph.atomic import atomic_output_dir
from springgraph.config import config_to_mapping
from springgraph.discovery import diagnostics, stats
from springgraph.discovery.greybox import forward_simulate
from springgraph.discovery.workflow import DiscoveryResult
from springgraph.jsonable import to_jsonable, write_json
from springgraph.lie import inv_T, so3_log
from springgraph.plots import render_pngs_or_warn


def report_dict(result: DiscoveryResult) -> dict:
    """The JSON document (stable field names: named, ambiguous, steps, gap, rounds, diagnostics, ...)."""
    m = result.metric
    fs = result.test[0].fs
    before = [m.project(r) for r in result.base_fit.model.residuals(result.test, result.base_fit.x)]
    after = [m.project(r) for r in result.final_fit.model.residuals(result.test, result.final_fit.x)]
    d = result.to_dict()
    d.update({
        "format": "springgraph-discovery/1",
        "units": {"gap": "m/s^2 (held-out RMS of the specific-force residual, lateral spring-force subspace removed)",
                  "params": "simulator effect units (damping: ratio zeta; com_offset: m, camera frame)"},
        "library": list(result.config.library),
        "train": [r.name for r in result.train],
        "test": [r.name for r in result.test],
        "rig_in": result.rig_in.name,
        "rig_out": "rig.yaml",
        "base_params": dict(zip(result.base_fit.model.names, map(float, result.base_fit.x))),
        "final_params": dict(zip(result.final_fit.model.names, map(float, result.final_fit.x))),
        "final_sigma": dict(zip(result.final_fit.model.names, map(float, result.final_fit.sigma))),
        "metric_sigma": result.metric.sigma.tolist(),
        "diagnostics": {"before": diagnostics.summarise(before, fs), "after": diagnostics.summarise(after, fs)},
        "gates": config_to_mapping(result.config.gates),
        "kinematics": config_to_mapping(result.config.kinematics),
    })
    return to_jsonable(d)  # NaN stays a float here; write_json writes it as null with a reason


def _fmt(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{a:.4g}" for a in v) + "]"
    return f"{v:.4g}"


def _model_form_lines(d: dict) -> list[str]:
    """The model-form verdict: unexplained or not, where the residual lives, the gap left."""
    mf = d.get("model_form")
    if not mf:
        return ["", "## Model-form check", "", "Not available (see warnings)."]
    verdict = ("**unexplained: true**: structure is left in the held-out residual that no accepted effect "
               "explains" if mf["unexplained"] else "unexplained: false: the held-out residual is consistent with "
               "measurement noise")
    lines = ["", "## Model-form check", "", verdict + ".", "",
             f"Residual / noise-model power (all bands, metric-weighted): {mf['residual_to_noise_power']:.3g} "
             f"(p = {mf['p_value']:.2g}; unexplained when above {1 + mf['min_excess']:.2g} at p < {mf['alpha']:.2g}).",
             f"Noise floor (specific force, from the mocap noise estimated in the recordings): "
             f"{mf['noise_floor_f_rms']:.4f} m/s^2; structured specific-force RMS above it: "
             f"{mf['structured_f_rms_before']:.4f} (base model) -> {mf['structured_f_rms_after']:.4f} m/s^2 (final)."]
    if mf["gap_left_fraction"] is not None:
        lines.append(f"Fraction of the structured gap left after the named effects: {mf['gap_left_fraction']:.2f}.")
    if mf["unexplained"] and mf["where"]:
        lines += ["", "Where the residual lives (band x channel, share of the excess power, residual / noise power):", "",
                  "| band (Hz) | channel | share of excess | residual / noise | p |", "|---|---|---|---|---|"]
        for c in mf["where"][:8]:
            lines.append(f"| {c['band_hz'][0]:g}-{c['band_hz'][1]:g} | {c['channel']} | {100 * c['excess_share']:.0f}% | "
                         f"{c['ratio']:.3g} | {c['p_value']:.2g} |")
    fb = d.get("fallback")
    if fb:
        lines += ["", f"Nonparametric residual model ({fb['kind']}, {fb['n_terms']} terms, fitted on the training "
                      f"recordings): closes {100 * fb['heldout_gap_closed']:.0f}% of the held-out structured gap "
                      f"(specific-force RMS {fb['heldout_f_rms_before']:.4f} -> {fb['heldout_f_rms_after']:.4f} m/s^2). "
                      "It detects what is left; it names nothing."]
    return lines


def _evidence_lines(d: dict) -> list[str]:
    """Per named effect: held-out gain per recording, CI, stability on the training subsets."""
    lines = ["", "## Evidence per accepted effect", ""]
    if not d["steps"]:
        return lines + ["No effect accepted."]
    for s in d["steps"]:
        st = s.get("stability")
        lines.append(f"- **{s['effect']}**: held-out RMS {s['heldout_rms_before']:.4f} -> {s['heldout_rms_after']:.4f} "
                     f"m/s^2, bootstrap bound {s['bootstrap_lb']:.3g}, delta BIC {s['delta_bic']:.1f}; CI (95%) "
                     + "; ".join(f"{k} [{s['ci'][k][0]:.4g}, {s['ci'][k][1]:.4g}]" for k in s["params"]))
        if st is None:
            lines.append("  - stability: not checked (ambiguous group or gate disabled)")
            continue
        gains = ", ".join(f"{100 * g:.0f}%" for g in st["heldout_gain"])
        lines.append(f"  - held-out gain per recording: {gains}; stability gate "
                     f"{'passed' if st['passed'] else 'failed'} (CIs overlap: {st['ci_overlap']})")
        for sub in st["subsets"]:
            ci = "; ".join(f"[{lo:.4g}, {hi:.4g}]" for lo, hi in sub["ci"])
            lines.append(f"  - subset {' + '.join(sub['recordings'])}: fitted {ci}, held-out gain "
                         f"{100 * sub['rel_improvement']:.0f}%, gates {'passed' if sub['passed'] else 'failed'}")
    return lines


def report_markdown(d: dict) -> str:
    """Human-readable summary: verdict, model-form check, evidence, step table, candidate tables per round."""
    lines = ["# Model-discrepancy report", ""]
    lines.append(f"Named effects: {', '.join(d['named']) or 'none'}")
    amb = "; ".join(" / ".join(g) for g in d["ambiguous"]) or "none"
    lines.append(f"Ambiguous (cannot be told apart by this data): {amb}")
    lines.append(f"Unexplained structure left: {'yes' if d.get('unexplained') else 'no'}")
    lines.append(f"Held-out specific-force RMS: {d['gap']['before']:.4f} -> {d['gap']['after']:.4f} m/s^2")
    lines += _model_form_lines(d)
    lines += _evidence_lines(d)
    lines += ["", "## Steps", "",
              "| effect | parameter +- CI (95%) when added | final joint fit | held-out RMS before | after | delta BIC | bootstrap bound | note |",
              "|---|---|---|---|---|---|---|---|"]
    for s in d["steps"]:
        par = "; ".join(f"{k} = {v:.4g} [{s['ci'][k][0]:.4g}, {s['ci'][k][1]:.4g}]" for k, v in s["params"].items())
        note = ("ambiguous with " + ", ".join(s["ambiguous_with"])) if s["ambiguous_with"] else ""
        fin = "; ".join(f"{k} = {v:.4g} [{s['final_ci'][k][0]:.4g}, {s['final_ci'][k][1]:.4g}]"
                        for k, v in s.get("final_params", {}).items())
        lines.append(f"| {s['effect']} | {par} | {fin} | {s['heldout_rms_before']:.4f} | {s['heldout_rms_after']:.4f} | "
                     f"{s['delta_bic']:.1f} | {s['bootstrap_lb']:.3g} | {note} |")
    for i, rnd in enumerate(d["rounds"]):
        lines += ["", f"## Candidates, round {i + 1}", "",
                  "| effect | value | sigma | held-out gain | bootstrap bound | delta BIC | CI excl. 0 | passed | stable |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for c in rnd:
            stable = "" if "stability" not in c else str(c["stability"]["passed"])
            lines.append(f"| {c['effect']} | {_fmt(c['value'])} | {_fmt(c['sigma'])} | {100 * c['rel_improvement']:.2f}% | "
                         f"{c['bootstrap_lb']:.3g} | {c['delta_bic']:.1f} | {c['ci_excludes_zero']} | {c['passed']} | {stable} |")
    lines += ["", "Gates: held-out improvement with one-sided block-bootstrap lower bound > 0 and above the minimum "
              "relative gain, BIC drop (effective sample count), parameter confidence region excluding zero; then "
              "stability: the same gates on disjoint training subsets with overlapping CIs (fitted units), and a gain "
              "on every held-out recording. "
              "Residuals: band-limited equation error referred to the COM; the 2-D lateral spring-force output "
              "subspace (dominated by mocap noise through the stiff lateral spring) is left out.", ""]
    return "\n".join(lines)


def _fig_signature(result: DiscoveryResult, k: int) -> Figure:
    prev, new = result.history[k], result.history[k + 1]
    rec = result.test[0]
    r_before = result.metric.project(prev.model.residuals([rec], prev.x)[0])
    r_after = result.metric.project(new.model.residuals([rec], new.x)[0])
    contrib = r_before - r_after
    t = rec.t[rec.mask]
    j = int(np.argmax(np.sum(contrib**2, axis=0)))
    fig = Figure(figsize=(10, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1)
    ax1.plot(t, r_before[:, j], lw=0.8, label="residual before")
    ax1.plot(t, contrib[:, j], lw=0.8, label=f"{result.steps[k].effect} signature (fitted)")
    ax1.set_xlabel("t (s)")
    ax1.set_ylabel(diagnostics.CHANNELS[j])
    ax1.legend(fontsize="small")
    ax1.set_title(f"step {k + 1}: {result.steps[k].effect}")
    ax2.plot(contrib[:, j], r_before[:, j], ".", ms=1.5)
    ax2.set_xlabel("signature")
    ax2.set_ylabel("residual before")
    return fig


def _deflection_angle(T_w_b: np.ndarray, T_w_c: np.ndarray) -> np.ndarray:
    D = inv_T(T_w_b) @ T_w_c
    return np.degrees(so3_log(D[:, :3, :3]))


def forward_check(result: DiscoveryResult, seconds: float) -> dict:
    """Forward simulation from the measured base (first held-out recording, first ``seconds`` s), base vs final model.

    Returns ``t_meas``, ``meas`` (deflection rotation vector of ``T_b_c``, deg) and per model
    ``{t, sim, rms_deg}``, the RMS of simulated minus measured deflection angle (deg).
    """
    rec = result.test[0]
    lo, hi = rec.base_spline.valid_range()
    t = rec.camera_traj.t
    keep = t <= t[0] + seconds
    meas = _deflection_angle(rec.base_spline.pose(np.clip(t[keep], lo, hi)), rec.camera_traj.T[keep])
    out = {"t_meas": t[keep], "meas": meas, "models": {}}
    for label, fit in (("base model", result.base_fit), ("final model", result.final_fit)):
        sim = forward_simulate(fit.model, fit.x, rec, seconds)
        tau = fit.model.physics(fit.x).time_offset
        ang = _deflection_angle(rec.base_spline.pose(np.clip(sim.t - tau, lo, hi)), sim.T_w_c)
        ref = np.stack([np.interp(sim.t, t[keep], meas[:, i]) for i in range(3)], axis=1)
        out["models"][label] = {"t": sim.t, "sim": ang, "rms_deg": float(np.sqrt(np.mean((ang - ref) ** 2)))}
    return out


def _fig_forward(check: dict) -> Figure:
    fig = Figure(figsize=(10, 6), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for label, m in check["models"].items():
        for i in range(3):
            axes[i].plot(m["t"], m["sim"][:, i], lw=0.8, label=f"simulated, {label} (RMS {m['rms_deg']:.2f} deg)")
    for i in range(3):
        axes[i].plot(check["t_meas"], check["meas"][:, i], "k", lw=0.6, label="measured")
        axes[i].set_ylabel(f"D rot {'xyz'[i]} (deg)")
    axes[0].legend(fontsize="small", ncol=3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle("camera deflection (rotation vector of T_b_c), forward simulation from the measured base")
    return fig


def _fig_spectra(result: DiscoveryResult) -> Figure:
    m = result.metric
    fs = result.test[0].fs
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    axes = fig.subplots(1, 2)
    for label, fit in (("before", result.base_fit), ("after", result.final_fit)):
        R = np.concatenate([m.project(r) for r in fit.model.residuals(result.test, fit.x)], axis=0)
        f, p = stats.spectrum(R, fs)
        axes[0].semilogy(f, p[:, :3].sum(axis=1), label=label)
        axes[1].semilogy(f, p[:, 3:].sum(axis=1), label=label)
    axes[0].set_title("specific-force residual PSD ((m/s^2)^2/Hz)")
    axes[1].set_title("angular-acceleration residual PSD ((rad/s^2)^2/Hz)")
    for ax in axes:
        ax.set_xlabel("frequency (Hz)")
        ax.legend()
    return fig


def write_report(result: DiscoveryResult, out_dir: str | os.PathLike, plots: bool = True, sim_seconds: float = 4.0,
                 overwrite: bool = False) -> dict:
    """Write OUT/report.json, OUT/report.md, OUT/rig.yaml and (``plots``) the figures; returns the JSON dict.

    Written through :func:`atomic_output_dir` (a non-empty ``out_dir`` is refused
    unless ``overwrite``, which replaces it whole). The figures come after the
    results: one that fails (e.g. the forward simulation finds no static
    equilibrium) is left out and named in ``warnings`` (JSON and markdown); the
    analysis is written all the same.
    """
    d = report_dict(result)
    rig_yaml = yaml.safe_dump(result.rig_out.to_dict(), sort_keys=False)
    with atomic_output_dir(out_dir, overwrite=overwrite) as stage:
        (stage / "rig.yaml").write_text(
            "# springgraph discover: rig with the accepted effects (load with springgraph.rig.load_rig)\n" + rig_yaml,
            encoding="utf-8",
        )
        figures: dict[str, bytes] = {}
        warnings: list[str] = []
        if plots:
            makers = {f"residual_vs_signature_{k + 1}_{step.effect}.png": (lambda k=k: _fig_signature(result, k))
                      for k, step in enumerate(result.steps)}

            def forward() -> Figure:
                check = forward_check(result, sim_seconds)
                d["forward_check"] = {"seconds": sim_seconds, "recording": result.test[0].name,
                                      **{k: v["rms_deg"] for k, v in check["models"].items()}}
                return _fig_forward(check)

            makers["simulated_vs_measured.png"] = forward
            makers["residual_spectra.png"] = lambda: _fig_spectra(result)
            figures, warnings = render_pngs_or_warn(makers, dpi=100)
            d["plots"] = sorted(figures)
        d["warnings"] = list(result.warnings) + warnings
        for name, data in figures.items():
            (stage / name).write_bytes(data)
        md = report_markdown(d)
        if d["warnings"]:
            md += "\n## Warnings\n\n" + "".join(f"- {w}\n" for w in d["warnings"])
        (stage / "report.md").write_text(md, encoding="utf-8")
        write_json(stage / "report.json", d)
    return d
