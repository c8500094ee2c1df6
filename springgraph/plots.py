"""Trajectory plots (matplotlib, Agg backend): top and side views of positions in metres.

Figures are built with the object API (``matplotlib.figure.Figure``), which
renders PNG through Agg without touching pyplot's global backend.

``trajectory_figure`` builds the figure (no I/O); ``plot_trajectories`` writes it
as an image atomically. Planes are named by their axes, e.g. ``"xz"`` plots
x horizontally and z vertically.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from springgraph.atomic import atomic_output_file
from springgraph.trajectory import Trajectory

_AXES = {"x": 0, "y": 1, "z": 2}


def _check_planes(planes: Sequence[str]) -> None:
    for p in planes:
        if len(p) != 2 or p[0] not in _AXES or p[1] not in _AXES or p[0] == p[1]:
            raise ValueError(f"plane must be two different axes of 'xyz', e.g. 'xz', got {p!r}")


def trajectory_figure(
    trajectories: Mapping[str, Trajectory], planes: Sequence[str] = ("xz", "xy"), title: str | None = None,
    shares: Mapping | None = None, truth: Mapping[str, Trajectory] | None = None,
) -> Figure:
    """One subplot per plane, every trajectory's positions ``p_w`` (m) drawn in each, equal axes; with
    ``shares`` (:func:`springgraph.estimator.information.information_shares`) a panel under them: each
    time window's share of the scale and gravity information (bars, %). ``truth``: true trajectories in the
    same world (:func:`springgraph.truth_overlay.truth_overlay`), each dashed in the colour of the trajectory
    of the same key and labelled ``"<key> (truth)"``."""
    _check_planes(planes)
    if shares is None:
        fig = Figure(figsize=(5.0 * len(planes), 4.6), layout="constrained")
        axes = fig.subplots(1, len(planes), squeeze=False)[0]
    else:
        fig = Figure(figsize=(5.0 * len(planes), 7.0), layout="constrained")
        grid = fig.add_gridspec(2, len(planes), height_ratios=(3.0, 1.4))
        axes = [fig.add_subplot(grid[0, i]) for i in range(len(planes))]
        _share_axes(fig.add_subplot(grid[1, :]), shares)
    for ax, plane in zip(axes, planes):
        a, b = _AXES[plane[0]], _AXES[plane[1]]
        for label, traj in trajectories.items():
            p = broken_at_gaps(traj)
            ax.plot(p[:, a], p[:, b], label=label, linewidth=1.2)
            color = ax.lines[-1].get_color()
            if len(p):
                ax.plot(p[:1, a], p[:1, b], "o", color=color, markersize=3)
            if truth is not None and label in truth:
                q = broken_at_gaps(truth[label])
                ax.plot(q[:, a], q[:, b], "--", color=color, linewidth=0.9, alpha=0.8, label=f"{label} (truth)")
        ax.set_xlabel(f"{plane[0]} (m)")
        ax.set_ylabel(f"{plane[1]} (m)")
        ax.set_title(f"{plane[0].upper()}-{plane[1].upper()}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, linewidth=0.3)
    axes[0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def broken_at_gaps(traj: Trajectory, intervals: float = 5.0) -> np.ndarray:
    """Positions (N', 3) [m] with a NaN row at every step between stamps longer than ``intervals`` median frame
    intervals, so a line is not drawn across a gap (VO segments, each with its own solution)."""
    p = traj.positions
    if len(p) < 3:
        return p
    dt = np.diff(traj.t)
    cut = np.nonzero(dt > intervals * float(np.median(dt)))[0] + 1
    return np.insert(p.astype(float), cut, np.nan, axis=0) if len(cut) else p


def _share_axes(ax, shares: Mapping) -> None:
    """Bars of each window's share of the scale and gravity information (%), over time [s]."""
    t0 = np.asarray(shares["t_start"], float)
    t1 = np.asarray(shares["t_end"], float)
    w = 0.4 * (t1 - t0)
    ax.bar(t0 + 0.5 * (t1 - t0) - 0.5 * w, 100 * np.asarray(shares["scale_share"]), w, label="scale", align="center")
    ax.bar(t0 + 0.5 * (t1 - t0) + 0.5 * w, 100 * np.asarray(shares["gravity_share"]), w, label="gravity",
           align="center")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("information (%)")
    ax.set_title(f"share of the scale / gravity information per {shares['window_s']:g} s window "
                 f"(prior: {100 * shares['prior_scale_share']:.2g} % / {100 * shares['prior_gravity_share']:.2g} %)",
                 fontsize="small")
    ax.grid(True, axis="y", linewidth=0.3)
    ax.legend(loc="best", fontsize="small")


def render_png(fig: Figure, dpi: int = 120) -> bytes:
    """PNG bytes of ``fig`` (lets a caller finish all work before writing anything)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def render_pngs_or_warn(makers: Mapping[str, Callable[[], Figure]], dpi: int = 120) -> tuple[dict[str, bytes], list[str]]:
    """PNG bytes of every figure ``makers[name]()`` that builds and renders; a failing one is left out.

    Returns ``(pngs, warnings)``: one warning per failed figure, naming it and the
    error, so a failed plot never discards a command's computed results
    (docs/architecture.md, "All-or-nothing output"). Ctrl-C still stops.
    """
    pngs: dict[str, bytes] = {}
    warnings: list[str] = []
    for name, make in makers.items():
        try:
            pngs[name] = render_png(make(), dpi)
        except Exception as exc:  # any plot failure (ours, matplotlib's, numpy's): report it, keep the results
            warnings.append(f"plot {name} failed and was not written ({type(exc).__name__}: {exc}); "
                            "the other outputs are complete")
    return pngs, warnings


def plot_trajectories(
    path: str | os.PathLike,
    trajectories: Mapping[str, Trajectory],
    planes: Sequence[str] = ("xz", "xy"),
    title: str | None = None,
    dpi: int = 120,
) -> None:
    """Write an X-Z / X-Y (or other ``planes``) plot of ``{label: Trajectory}`` to ``path`` (PNG), atomically."""
    data = render_png(trajectory_figure(trajectories, planes, title), dpi)
    with atomic_output_file(path) as tmp:
        tmp.write_bytes(data)
