"""What ``springgraph solve --online`` writes: ``online.csv``, ``online.png`` and ``result.json`` (all or nothing).

``online.csv``, one row per estimate of the stream (after the start, on every update and batch re-seed, and the
final one)::

    t,scale,scale_sigma,gravity_x,gravity_y,gravity_z,gravity_sigma_deg,converged

``t`` [s] the newest VO stamp used, ``scale`` and ``scale_sigma`` [m per VO unit], ``gravity_x/y/z`` the
unit gravity direction in the VO frame (``gravity_vo``), ``gravity_sigma_deg`` [deg] (both sigmas with
the latest batch's systematic terms, :mod:`springgraph.estimator.online`), ``converged`` 0 or 1. With ground
truth two more columns: ``err_s`` (relative scale error, signed) and ``err_G_deg`` [deg].

``online.png``: with ground truth, the scale error [%] and the gravity error [deg] against time with their
3-sigma bands (the convergence figure of VI-initialisation papers); without, the scale and the gravity
direction's angle to the final estimate with their sigma bands.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from springgraph.atomic import atomic_output_dir
from springgraph.estimator.online import OnlineEstimate, Stream
from springgraph.jsonable import write_json
from springgraph.metrics import gravity_error_deg
from springgraph.plots import render_pngs_or_warn

__all__ = ["online_table", "online_figure", "write_online_outputs"]

CSV_HEADER = "t,scale,scale_sigma,gravity_x,gravity_y,gravity_z,gravity_sigma_deg,converged"


def online_table(history: Sequence[OnlineEstimate], truth: tuple[float, np.ndarray] | None = None) -> str:
    """The CSV text of ``history`` (module docstring); ``truth``: ``(scale, gravity_vo)`` adds the error columns."""
    head = CSV_HEADER + (",err_s,err_G_deg" if truth else "")
    rows = [head]
    for e in history:
        g = e.gravity_vo
        row = (f"{e.t:.6f},{e.scale:.9g},{e.scale_sigma:.6g},{g[0]:.9f},{g[1]:.9f},{g[2]:.9f},"
               f"{e.gravity_sigma_deg:.6g},{int(e.converged)}")
        if truth:
            row += f",{e.scale / truth[0] - 1:.6g},{gravity_error_deg(truth[1], g):.6g}"
        rows.append(row)
    return "\n".join(rows) + "\n"


def online_figure(history: Sequence[OnlineEstimate], truth: tuple[float, np.ndarray] | None = None) -> Figure:
    """Scale and gravity against time with sigma bands (module docstring)."""
    t = np.array([e.t for e in history])
    s = np.array([e.scale for e in history])
    rel = np.array([e.scale_sigma / e.scale for e in history])
    g_sig = np.array([e.gravity_sigma_deg for e in history])
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    ax_s, ax_g = fig.subplots(2, 1, sharex=True)
    if truth:
        err_s = 100 * (s / truth[0] - 1)
        err_g = np.array([gravity_error_deg(truth[1], e.gravity_vo) for e in history])
        ax_s.fill_between(t, -300 * rel, 300 * rel, alpha=0.25, label="3 sigma")
        ax_s.plot(t, err_s, "o-", ms=3, label="online scale error")
        ax_s.axhline(0.0, color="k", linewidth=0.5)
        ax_s.set_ylabel("scale error (%)")
        ax_g.fill_between(t, 0.0, 3 * g_sig, alpha=0.25, label="3 sigma")
        ax_g.plot(t, err_g, "o-", ms=3, label="online gravity error")
        ax_g.set_ylabel("gravity error (deg)")
        fig.suptitle("online estimate against the ground truth")
    else:
        ax_s.fill_between(t, s * (1 - rel), s * (1 + rel), alpha=0.25, label="1 sigma")
        ax_s.plot(t, s, "o-", ms=3, label="online scale")
        ax_s.set_ylabel("scale (m per VO unit)")
        ang = np.array([gravity_error_deg(history[-1].gravity_vo, e.gravity_vo) for e in history])
        ax_g.fill_between(t, 0.0, g_sig, alpha=0.25, label="1 sigma")
        ax_g.plot(t, ang, "o-", ms=3, label="gravity: angle to the final estimate")
        ax_g.set_ylabel("gravity angle (deg)")
        fig.suptitle("online estimate (no ground truth)")
    ax_g.set_xlabel("VO time (s)")
    for ax in (ax_s, ax_g):
        ax.grid(True, linewidth=0.3)
        ax.legend(loc="best", fontsize="small")
    return fig


def write_online_outputs(out_dir: str | os.PathLike, stream: Stream, truth: tuple[float, np.ndarray] | None = None,
                         plots: bool = True, overwrite: bool = False, extra_json: dict | None = None) -> list[str]:
    """Write ``online.csv``, ``online.png`` (unless ``plots`` is off) and ``result.json`` (the final estimate, the
    stream's settings and timings, the start, the batch re-seeds, the latest batch's warnings, errors with
    ``truth``) into ``out_dir``, all or
    nothing; returns the warnings of plots that failed (also in ``result.json``)."""
    final = stream.estimate()
    start, latest = stream.startup_result, stream.batch_result
    summary = dict(mode="online", **final.to_dict(),
                   settings=dict(lag=stream.lag, update_every=stream.update_every, startup=stream.startup,
                                 settle=stream.settle, camera_window=stream.camera_window, smoother=stream.smoother,
                                 smoother_iterations=stream.smoother_iterations, reseed=stream.reseed,
                                 reseed_delay=stream.reseed_delay, reseed_wait=stream.reseed_wait),
                   systematic=dict(scale_rel=stream.systematic[0], gravity_deg=stream.systematic[1]),
                   timings=dict(startup=stream.seconds_startup, online=stream.seconds_online,
                                waiting_for_reseeds=stream.seconds_waiting,
                                realtime_factor=stream.realtime_factor, started_at_vo_time=stream.t_started),
                   start=dict(scale=start.scale, scale_sigma=start.scale_sigma, gravity_vo=start.gravity_vo,
                              gravity_sigma_deg=start.gravity_sigma_deg, knot_spacing=start.knot_spacing,
                              physics_sigmas=start.physics_sigmas, reliable=start.reliable),
                   reseeds=list(stream.reseeds),
                   warnings=list(latest.warnings))
    if truth:
        err_g = gravity_error_deg(truth[1], final.gravity_vo)
        summary["metrics"] = dict(scale_gt=truth[0], gravity_vo_gt=truth[1], err_s=abs(final.scale / truth[0] - 1),
                                  err_G_deg=err_g,
                                  covered_s=bool(abs(final.scale / truth[0] - 1) <= 3 * final.scale_sigma / final.scale),
                                  covered_G=bool(err_g <= 3 * final.gravity_sigma_deg))
    if extra_json:
        summary.update(extra_json)
    with atomic_output_dir(out_dir, overwrite=overwrite) as stage:
        (stage / "online.csv").write_text(online_table(stream.history, truth), encoding="utf-8")
        pngs, warnings = {}, []
        if plots:
            pngs, warnings = render_pngs_or_warn({"online.png": lambda: online_figure(stream.history, truth)})
        for name, data in pngs.items():
            (stage / name).write_bytes(data)
        summary["warnings"] += warnings
        write_json(stage / "result.json", summary)
    return warnings
