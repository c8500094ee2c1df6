"""Error and sigma against recording length: ``springgraph bench sim --seconds 10,30,60,120``.

The bench protocol (:mod:`springgraph.bench_sim`) once per length; this module parses the lengths,
summarises the rows by (base, noise, length) and draws the log-log figure (issue 14, "bench by
length"): whether the information that accumulates with recording time is actually used. A
Cramer-Rao-limited estimator on a base that keeps exciting the spring gains ``sqrt(T)`` (slope
-1/2 on the log-log plot); one limited by a model bias stays flat.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from springgraph.bench_sim import BenchRow
from springgraph.errors import ConfigError

__all__ = ["parse_lengths", "length_summary", "length_figure", "MAX_LENGTH_S"]

MAX_LENGTH_S = 3600.0
"""The longest bench length [s] accepted (a solve's time and memory grow linearly with it)."""


def parse_lengths(text: str | float) -> list[float]:
    """``"10,30,60"`` -> ``[10.0, 30.0, 60.0]`` [s]: distinct, increasing, each in (2, MAX_LENGTH_S]."""
    items = [text] if isinstance(text, (int, float)) else str(text).split(",")
    try:
        out = [float(x) for x in items]
    except ValueError:
        raise ConfigError(f"--seconds must be a length or comma-separated lengths in s, got {text!r}") from None
    bad = [x for x in out if not (2.0 < x <= MAX_LENGTH_S)]
    if bad:
        raise ConfigError(f"--seconds: each length must be in (2, {MAX_LENGTH_S:g}] s, got {bad[0]:g}")
    if len(set(out)) != len(out) or sorted(out) != out:
        raise ConfigError(f"--seconds: lengths must be distinct and increasing, got {text!r}")
    return out


def _groups(rows: Sequence[BenchRow], labels: Sequence[str],
            lengths: Sequence[float]) -> dict[tuple[str, float], dict[float, list[BenchRow]]]:
    """``{(base, noise %): {length: rows}}`` in first-seen order (outlier rows apart by their own key);
    ``lengths[i]`` is row ``i``'s recording length [s] (``BenchRow.seconds`` is its solve time)."""
    out: dict[tuple[str, float], dict[float, list[BenchRow]]] = {}
    for r, b, T in zip(rows, labels, lengths):
        key = (b if r.outlier_pct == 0 else f"{b}, {r.outlier_pct:g} % outliers", r.noise_pct)
        out.setdefault(key, {}).setdefault(float(T), []).append(r)
    return out


def _stats(rr: list[BenchRow]) -> dict[str, float]:
    return dict(err_s=float(np.mean([r.err_s for r in rr])), err_G=float(np.mean([r.err_G_deg for r in rr])),
                sig_s=float(np.median([r.scale_rel_sigma for r in rr])),
                sig_G=float(np.median([r.gravity_sigma_deg for r in rr])),
                covered=float(np.mean([r.covered_s and r.covered_G for r in rr])),
                reliable=float(np.mean([r.reliable for r in rr])), n=len(rr))


def length_summary(rows: Sequence[BenchRow], labels: Sequence[str], lengths: Sequence[float],
                   reference_s: float = 30.0) -> str:
    """Markdown: per base and noise row, each length's mean errors, median sigmas, 3-sigma coverage and
    reliable share, and the errors as a fraction of those at ``reference_s`` (or the shortest length)."""
    lines = ["| base | noise % | length [s] | seeds | err_s mean | err_G mean [deg] | median rel. sigma_s "
             "| median sigma_G [deg] | 3-sigma coverage | reliable | err_s / err_s(ref) | err_G / err_G(ref) |",
             "|---" * 12 + "|"]
    for (base, noise), by_len in _groups(rows, labels, lengths).items():
        ref_len = reference_s if reference_s in by_len else min(by_len)
        ref = _stats(by_len[ref_len])
        for length in sorted(by_len):
            st = _stats(by_len[length])
            rs = st["err_s"] / ref["err_s"] if ref["err_s"] > 0 else float("nan")
            rg = st["err_G"] / ref["err_G"] if ref["err_G"] > 0 else float("nan")
            lines.append(f"| {base} | {noise:g} | {length:g} | {st['n']} | {st['err_s']:.4f} | {st['err_G']:.2f} | "
                         f"{st['sig_s']:.3g} | {st['sig_G']:.3g} | {100 * st['covered']:.0f}% | "
                         f"{100 * st['reliable']:.0f}% | {rs:.2f} | {rg:.2f} |")
    return "\n".join(lines) + f"\n\nRatios against the {reference_s:g} s row (the shortest length where there is none).\n"


def length_figure(rows: Sequence[BenchRow], labels: Sequence[str], lengths: Sequence[float]) -> Figure:
    """Log-log: mean error (solid) and median reported sigma (dashed) against length, scale [%] and
    gravity [deg], one colour per (base, noise); a slope -1/2 guide from the first point of each panel."""
    fig = Figure(figsize=(11, 4.5))
    ax_s, ax_g = fig.subplots(1, 2)
    groups = _groups(rows, labels, lengths)
    colours = [f"C{i % 10}" for i in range(len(groups))]
    firsts = {"s": [], "g": []}
    for colour, ((base, noise), by_len) in zip(colours, groups.items()):
        T = np.array(sorted(by_len))
        st = [_stats(by_len[t]) for t in T]
        tag = f"{base}, {noise:g} % noise"
        for ax, e, s, key in ((ax_s, "err_s", "sig_s", "s"), (ax_g, "err_G", "sig_G", "g")):
            scale = 100.0 if key == "s" else 1.0
            err = np.array([x[e] for x in st]) * scale
            sig = np.array([x[s] for x in st]) * scale
            ax.plot(T, err, "o-", color=colour, label=f"{tag}: error")
            ax.plot(T, sig, "s--", color=colour, alpha=0.7, label=f"{tag}: sigma")
            if err[0] > 0:
                firsts[key].append((T[0], err[0], T[-1]))
    for ax, key, unit in ((ax_s, "s", "scale error, sigma [%]"), (ax_g, "g", "gravity error, sigma [deg]")):
        if firsts[key]:
            t0, e0, t1 = firsts[key][0]
            tt = np.array([t0, t1])
            ax.plot(tt, e0 * np.sqrt(t0 / tt), ":", color="0.4", label="slope -1/2 (information that accumulates)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("recording length [s]")
        ax.set_ylabel(unit)
        ax.grid(True, which="both", alpha=0.3)
    ax_s.set_title("scale: mean error and median sigma")
    ax_g.set_title("gravity: mean error and median sigma")
    ax_s.legend(fontsize=7, loc="best")
    ax_g.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig
