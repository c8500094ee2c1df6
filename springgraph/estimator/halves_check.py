"""Consistency check 5: do the two halves of the recording agree on the scale? (``consistency_halves``)

Monocular VO can change its scale within a recording: a map re-triangulated after a weak start, a
relocalisation, a slow drift. Its reprojection errors stay small, so the front end does not notice, and
one constant scale then fits neither part. Measured on a rendered clip (pattern C, seed 5, 12 s,
320x240, ``klt_ba``; docs/BENCH.md, "From video"): the VO's first 4 s are at half the scale of the
rest (Sim(3) fits to the truth per window: 0.14 against 0.305 m per VO unit) with 0.3 px reprojection
errors, and the solve reported a scale 2.6x the full-clip alignment's at a 7 % sigma, reliable.

The check solves each half of the VO again on its own, from its own initialisation (the answer's noise
model and base knot spacing; the stage-one camera spline of all the VO, read within the half; no
post-solve terms, no marginals), and compares the two scales:

    d = ln(s_second / s_first)        unreliable when |d| > consistency_halves (0.5: a factor 1.65)    (E23)

Each half starts from scratch, not from the answer: warm from the answer, a half stays in the answer's
basin of the scale. On the clip above its halves then gave 0.263 and 0.282 (d = 0.07), and a synthetic VO
whose first 4 s are at 0.3x the scale -0.15; from scratch they give d = 0.84 (0.104 and 0.242) and -1.15.
The threshold is a factor, not a number of sigmas: on 24 10 s bench cases without a VO scale change
(3 and 10 % VO noise, seeds 1-3) the halves differ by up to 0.29 in ``ln`` on the smooth and recorded
bases, at several statistical sigmas (the 5 s solves' own biases), and on the footfall base by more than
1 exactly where the whole answer is 21-34 % off (3 of 6; docs/BENCH.md, "From video"). A failure widens
the scale sigma by the larger distance of a half's scale to the answer, as check 1 does with the other
mode. Recordings shorter than ``2 * HALF_MIN_S`` are not checked; a half that cannot be solved skips the
check (recorded in ``info``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from springgraph.errors import SpringgraphError
from springgraph.estimator.config import SolveResult
from springgraph.estimator.uncertainty import frozen_noise_config, set_sigmas
from springgraph.progress import Progress
from springgraph.trajectory import Trajectory

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["HALF_MIN_S", "half_solve", "halves_check_applies", "halves_reason", "halves_verdict", "split_time",
           "widen_for_halves"]

HALF_MIN_S = 4.9
"""The shortest half [s] the check solves: a 10 s recording of 30 Hz VO (9.97 s from first to last pose) is checked."""


def halves_check_applies(problem: "SpringProblem") -> bool:
    """Whether check 5 runs: ``consistency_halves`` set and the VO at least ``2 * HALF_MIN_S`` long."""
    t = problem.vo.t
    return problem.config.consistency_halves is not None and float(t[-1] - t[0]) >= 2 * HALF_MIN_S


def half_solve(problem: "SpringProblem", result: SolveResult, second: bool,
               progress: Progress | None = None) -> tuple[float, np.ndarray]:
    """The scale [m per VO unit] and gravity direction (3,) in the VO frame of the first (``second`` False) or
    second half of the VO, solved from its own initialisation with ``result``'s noise model and base knot
    spacing (module docstring). Raises :class:`~springgraph.errors.SpringgraphError` when the half cannot be
    solved."""
    vo = problem.vo
    t_split = split_time(problem)
    sel = (vo.t >= t_split) if second else (vo.t < t_split)
    # the answer's noise model and base knot spacing; the VO is one segment already
    half_cfg = frozen_noise_config(problem, result, base_knot_spacing=problem.knots.dt,
                                   max_vo_gap=problem.vo_segments.max_gap)
    # the problem's own user factors stay out: they may read variables a half does not have
    half = type(problem)(Trajectory(vo.t[sel], vo.T[sel], vo.name), problem.model, half_cfg, progress=progress,
                         camera_fit=problem.camera_fit)  # stage one of all the VO, read within the half
    r = half.solve(marginals=False)
    return float(r.scale), np.asarray(r.gravity_vo, float)


def split_time(problem: "SpringProblem") -> float:
    """The time [s] between the two halves: the middle of the VO."""
    return 0.5 * float(problem.vo.t[0] + problem.vo.t[-1])


def halves_verdict(problem: "SpringProblem", half_calls: Sequence[Callable[[], tuple[float, np.ndarray]]]) -> dict:
    """Check 5's record from the two halves (``half_calls``: each returns one half's scale and gravity, or raises
    as :func:`half_solve`): ``passed``, ``log_ratio`` ``d`` (E23), ``scales``, ``gravity_angle_deg`` (between the
    halves' gravity directions), ``t_split`` [s], ``threshold``; ``skipped`` with the reason when a half fails."""
    t_split = split_time(problem)
    try:
        halves = [call() for call in half_calls]
    except SpringgraphError as exc:
        return dict(passed=True, skipped=f"a half could not be solved: {exc}", t_split=t_split)
    scales = [float(h[0]) for h in halves]
    d = float(np.log(scales[1] / scales[0]))
    angle = float(np.degrees(np.arccos(np.clip(halves[0][1] @ halves[1][1], -1.0, 1.0))))
    threshold = float(problem.config.consistency_halves)
    return dict(passed=bool(abs(d) <= threshold), log_ratio=d, scales=scales, gravity_angle_deg=angle,
                t_split=t_split, threshold=threshold)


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
