"""Consistency check 5: do the two halves of the recording agree on the scale? (``consistency_halves``)

Monocular VO can change its scale within a recording: a map re-triangulated after a weak start, a
relocalisation, a slow drift. Its reprojection errors stay small, so the front end does not notice, and
one constant scale then fits neither part. Measured on a rendered clip (pattern C, seed 5, 12 s,
320x240, ``klt_ba``; docs/BENCH.md, "From video"): the VO's first 4 s are at half the scale of the
rest (Sim(3) fits to the truth per window: 0.14 against 0.305 m per VO unit) with 0.3 px reprojection
errors, and the solve reported a scale 2.6x the full-clip alignment's at a 7 % sigma, reliable.

The check solves each half of the VO again on its own, from scratch (initialisation included, no
post-solve terms, no marginals), and compares the two scales:

    d = ln(s_second / s_first)        unreliable when |d| > consistency_halves (0.69: a factor 2)     (E23)

The threshold is a factor, not a number of sigmas: halves are half as long, and on VO without a scale
change their scales differ by up to 0.29 in ``ln`` on smooth and recorded bases at 5 s halves, at 4-6
statistical sigmas (the short solves' biases); on the footfall base by up to 1.3, where the half solves
themselves fail (docs/BENCH.md). A failure widens the scale sigma by the larger distance of a half's scale
to the answer, as check 1 does with the other mode. Recordings shorter than ``2 * HALF_MIN_S`` are not
checked; a half that cannot be solved skips the check (recorded in ``info``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from springgraph.errors import SpringgraphError
from springgraph.estimator.config import ScaleModel, SolveResult
from springgraph.estimator.uncertainty import set_sigmas
from springgraph.progress import Progress
from springgraph.trajectory import Trajectory

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["HALF_MIN_S", "halves_check", "halves_check_applies", "halves_reason", "widen_for_halves"]

HALF_MIN_S = 4.9
"""The shortest half [s] the check solves: a 10 s recording of 30 Hz VO (9.97 s from first to last pose) is checked."""


def halves_check_applies(problem: "SpringProblem") -> bool:
    """Whether check 5 runs: ``consistency_halves`` set and the VO at least ``2 * HALF_MIN_S`` long."""
    t = problem.vo.t
    return problem.config.consistency_halves is not None and float(t[-1] - t[0]) >= 2 * HALF_MIN_S


def halves_check(problem: "SpringProblem", progress: Progress | None = None) -> dict:
    """Solve both halves of the VO from scratch (module docstring); ``passed``, ``log_ratio`` ``d`` (E23),
    ``scales`` [m per VO unit], ``t_split`` [s], ``threshold``; ``skipped`` with the reason when a half fails."""
    cfg = problem.config
    vo = problem.vo
    t_split = 0.5 * float(vo.t[0] + vo.t[-1])
    half_cfg = cfg.without_post_solve(max_vo_gap=problem.vo_segments.max_gap,  # the VO is one segment already
                                      scale_model=ScaleModel.CONSTANT)
    scales = []
    for sel in (vo.t < t_split, vo.t >= t_split):
        try:  # the problem's own user factors stay out: they may read variables a half does not have
            half = type(problem)(Trajectory(vo.t[sel], vo.T[sel], vo.name), problem.model, half_cfg, progress=progress)
            scales.append(float(half.solve(marginals=False).scale))
        except SpringgraphError as exc:
            return dict(passed=True, skipped=f"a half could not be solved: {exc}", t_split=t_split)
    d = float(np.log(scales[1] / scales[0]))
    return dict(passed=bool(abs(d) <= cfg.consistency_halves), log_ratio=d, scales=scales, t_split=t_split,
                threshold=float(cfg.consistency_halves))


def halves_reason(halves: dict) -> str:
    """The warning's text for a failed check 5."""
    s1, s2 = halves["scales"]
    return (f"the two halves of the recording give scales a factor {np.exp(abs(halves['log_ratio'])):.1f} apart "
            f"({s1:.4g} and {s2:.4g} before and after t = {halves['t_split']:.1f} s): the VO's scale changes "
            f"along the recording, or the answer depends on which part of it is solved")


def widen_for_halves(problem: "SpringProblem", result: SolveResult, halves: dict) -> None:
    """A failed check 5's systematic term: the scale sigma with the larger distance of a half's scale to the
    answer in quadrature (gravity unchanged); the sigma before is kept in ``halves``."""
    halves["scale_sigma_before"] = float(result.scale_sigma)
    d_s = max(abs(s - float(result.scale)) for s in halves["scales"])
    set_sigmas(problem, result, float(np.hypot(result.scale_sigma, d_s)), float(result.gravity_sigma_deg))
