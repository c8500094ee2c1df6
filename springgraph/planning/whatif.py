"""What changes a plan's bound most: the same plan 2x longer, at 2x the frame rate, with 2x the
excitation, with half the VO noise (:func:`what_if`).

- ``2x longer``: :func:`~springgraph.planning.bound.plan_bound` of the plan with ``2 seconds``
  (a simulated base is drawn again for the longer length from the same seed; a file base
  replays twice as much of the file, if it has it).
- ``2x frame rate``: the plan's own linearisation (its grid holds ``2 fps``,
  :data:`springgraph.planning.plan.GRID_FPS_MULTIPLE`) observed at ``2 fps`` over the same span.
- ``2x excitation``: the plan with ``2 intensity`` (every base amplitude doubled; simulated bases only).
- ``half the VO noise``: the plan's Fisher information of the data times 4 (the prior unchanged).

Each row gives the bound and the factor by which it falls (``old / new``: above 1 is better).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace

from springgraph.errors import ConfigError, fmt_num
from springgraph.planning.bound import PlanBound, bound_from_fisher, knot_spacing_of, plan_bound, swing_rms
from springgraph.planning.plan import PLAN_RANGES, RecordingPlan, linearise_plan
from springgraph.planning.sensitivity import fisher_information

__all__ = ["WhatIf", "what_if"]


@dataclass(frozen=True)
class WhatIf:
    """One changed plan: ``change`` (what), its ``sigma_scale_rel`` and ``sigma_gravity_deg``, the factors
    ``scale_gain = old / new`` and ``gravity_gain`` (NaN when not applicable, ``note`` says why)."""

    change: str
    sigma_scale_rel: float
    sigma_gravity_deg: float
    scale_gain: float
    gravity_gain: float
    note: str = ""

    def to_dict(self) -> dict:
        """Plain-JSON dict (stable field names)."""
        return asdict(self)


def _row(change: str, base: PlanBound, new: PlanBound | None, note: str = "") -> WhatIf:
    if new is None:
        return WhatIf(change, math.nan, math.nan, math.nan, math.nan, note)

    def gain(old: float, val: float) -> float:
        return old / val if val > 0 and math.isfinite(val) else math.nan

    return WhatIf(change, new.sigma_scale_rel, new.sigma_gravity_deg, gain(base.sigma_scale_rel, new.sigma_scale_rel),
                  gain(base.sigma_gravity_deg, new.sigma_gravity_deg), note)


def _score(row: WhatIf) -> float:
    """Geometric mean of the two gains (NaN rows last)."""
    if not (math.isfinite(row.scale_gain) and math.isfinite(row.gravity_gain)):
        return -math.inf
    return 0.5 * (math.log(row.scale_gain) + math.log(row.gravity_gain))


def what_if(plan: RecordingPlan) -> tuple[PlanBound, list[WhatIf]]:
    """The plan's bound and the what-if rows (module docstring), the most helpful change first."""
    t0 = time.perf_counter()
    lin = linearise_plan(plan)
    knot_dt = knot_spacing_of(plan)
    n_s = lin.steps_per_frame(plan.fps)
    sig_r, sig_p = math.radians(plan.vo_noise_deg), plan.vo_noise_mm * 1e-3
    fd = fisher_information(lin.jac, lin.r_c, n_s, plan.n_frames, knot_dt, sig_r, sig_p,
                            order=plan.base_order)[plan.n_frames]
    swing = swing_rms(lin, plan.n_frames, n_s)
    base = bound_from_fisher(plan, fd, knot_dt, swing, t_start=t0)
    rows = [_row("half the VO noise", base, bound_from_fisher(plan.replace(vo_noise_mm=plan.vo_noise_mm / 2,
                                                                           vo_noise_deg=plan.vo_noise_deg / 2),
                                                              fd, knot_dt, swing, data_weight=4.0))]
    # 2x frame rate on the same span: frames every n_s / 2 steps
    fast = plan.replace(fps=2 * plan.fps) if 2 * plan.fps <= PLAN_RANGES["fps"].hi else None
    if fast is not None and n_s % 2 == 0:
        n2 = 2 * plan.n_frames - 1
        fd2 = fisher_information(lin.jac, lin.r_c, n_s // 2, n2, knot_dt, sig_r, sig_p, order=plan.base_order)[n2]
        rows.append(_row(f"2x frame rate ({fmt_num(fast.fps)} Hz)", base, bound_from_fisher(fast, fd2, knot_dt, swing)))
    else:
        rows.append(_row("2x frame rate", base, None, "outside the allowed frame rates or the integration grid"))
    if plan.base_motion is not None:
        rows.append(_row("2x longer", base, None, "a given base motion has a fixed length"))
    else:
        try:
            longer = plan.replace(seconds=2 * plan.seconds)
            rows.append(_row(f"2x longer ({fmt_num(longer.seconds)} s)", base, plan_bound(longer)))
        except ConfigError as exc:
            rows.append(_row("2x longer", base, None, str(exc)))
    if plan.simulated and 2 * plan.intensity <= PLAN_RANGES["intensity"].hi:
        stronger = plan.replace(intensity=2 * plan.intensity)
        try:
            rows.append(_row(f"2x excitation (intensity {fmt_num(stronger.intensity)})", base, plan_bound(stronger)))
        except ConfigError as exc:  # e.g. the spring deflects past 180 deg
            rows.append(_row("2x excitation", base, None, str(exc)))
    else:
        rows.append(_row("2x excitation", base, None, "a recorded or given base has a fixed amplitude"
                         if not plan.simulated else "intensity would leave its allowed range"))
    rows.sort(key=_score, reverse=True)
    base = replace(base, seconds_compute=time.perf_counter() - t0)
    return base, rows
