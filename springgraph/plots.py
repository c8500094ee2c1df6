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

from matplotlib.figure import Figure

from springgraph.atomic import atomic_output_file
from springgraph.trajectory import Trajectory

_AXES = {"x": 0, "y": 1, "z": 2}


def _check_planes(planes: Sequence[str]) -> None:
    for p in planes:
        if len(p) != 2 or p[0] not in _AXES or p[1] not in _AXES or p[0] == p[1]:
            raise ValueError(f"plane must be two different axes of 'xyz', e.g. 'xz', got {p!r}")


def trajectory_figure(
    trajectories: Mapping[str, Trajectory], planes: Sequence[str] = ("xz", "xy"), title: str | None = None
) -> Figure:
    """One subplot per plane, every trajectory's positions ``p_w`` (m) drawn in each, equal axes."""
    _check_planes(planes)
    fig = Figure(figsize=(5.0 * len(planes), 4.6), layout="constrained")
    axes = fig.subplots(1, len(planes), squeeze=False)[0]
    for ax, plane in zip(axes, planes):
        a, b = _AXES[plane[0]], _AXES[plane[1]]
        for label, traj in trajectories.items():
            p = traj.positions
            ax.plot(p[:, a], p[:, b], label=label, linewidth=1.2)
            if len(p):
                ax.plot(p[:1, a], p[:1, b], "o", color=ax.lines[-1].get_color(), markersize=3)
        ax.set_xlabel(f"{plane[0]} (m)")
        ax.set_ylabel(f"{plane[1]} (m)")
        ax.set_title(f"{plane[0].upper()}-{plane[1].upper()}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, linewidth=0.3)
    axes[0].legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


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
