"""What would help a weakly observable demo: the what-if rows of its own recording plan.

When the demo's solve warns that scale or gravity is weakly observable, the clip is re-read as a
:class:`~springgraph.planning.RecordingPlan` (its rig, base, pattern, seed, length and frame rate, and
the VO noise the solve estimated, in mm / deg) and :func:`~springgraph.planning.what_if` ranks what
changes its Cramer-Rao bound most: a longer clip, a higher frame rate, more excitation, less VO
noise (docs/planning.md). The bound is that of the data, not of today's estimator, which sits above
it (docs/planning.md, "Calibration"): the rows say which change carries more information, and by
about how much.
"""

from __future__ import annotations

import math

from springgraph.errors import SpringgraphError
from springgraph.planning import RecordingPlan, what_if
from springgraph.rig import Rig

__all__ = ["weakly_observable", "what_would_help"]


def weakly_observable(warnings: list[str]) -> bool:
    """True when a solve's warnings say scale or gravity is weakly observable."""
    return any("weakly observable" in w for w in warnings)


def what_would_help(rig: Rig, base: str, pattern: str, seed: int, seconds: float, fps: float,
                    vo_sigmas: tuple[float, float], scale: float, knot_spacing: float) -> list[str]:
    """Lines naming the what-if changes of the plan (module docstring), the most helpful first.

    ``vo_sigmas`` (rad, VO units) and ``scale`` [m per VO unit] give the plan's VO noise; ``base``
    ``"smooth"`` or ``"handheld"``; ``knot_spacing`` [s] the solve's base knots. A plan that cannot be
    evaluated gives one line saying why (the demo's results stand without it).
    """
    try:
        plan = RecordingPlan(rig, base=base, pattern=pattern, seed=seed, seconds=seconds, fps=fps,
                             vo_noise_mm=max(1e3 * vo_sigmas[1] * scale, 1e-3),
                             vo_noise_deg=max(math.degrees(vo_sigmas[0]), 1e-4), knot_spacing=knot_spacing)
        bound, rows = what_if(plan)
    except SpringgraphError as exc:
        return [f"what would help: not evaluated ({exc})"]
    lines = [f"what would help (Cramer-Rao bound of this clip: scale {100 * bound.sigma_scale_rel:.2g} %, gravity "
             f"{bound.sigma_gravity_deg:.2g} deg at {plan.vo_noise_mm:.2g} mm / {plan.vo_noise_deg:.2g} deg VO noise, "
             "the data's limit, below the estimator's sigmas, which carry its model terms; "
             "each change's bound as a multiple of this one):"]
    for r in rows:
        if math.isfinite(r.scale_gain) and math.isfinite(r.gravity_gain):
            lines.append(f"  {r.change}: scale x{1 / r.scale_gain:.2f}, gravity x{1 / r.gravity_gain:.2f}")
        else:
            lines.append(f"  {r.change}: not evaluated ({r.note})")
    return lines
