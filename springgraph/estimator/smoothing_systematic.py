"""The stage-one smoothing systematic term (E12e; docs/estimator.md, "Systematic sigma terms").

On noisy VO, stage one fits a smoothing spline to the camera, at the weight ``lambda`` that
generalized cross-validation picks (docs/estimator.md, "Stage one: camera spline"). The physics
then reads the smoothed camera, so its scale depends on that weight. Noise left in the camera's
tilt and accelerations pulls the scale down (errors in variables). A broadband base makes GCV
smooth less, so more noise is left. GCV picks the weight for the pose fit, not for the physics.

Like the base knot spacing (E12), the weight is a modelling choice. The problem is solved again
with the camera spline smoothed ``smoothing_systematic_factor`` x more. The re-solve is
warm-started from the solution and keeps its noise model and base knots. Its changes of scale and
gravity enter the sigmas in quadrature, after the knot term's:

    sigma^2 = sigma_stat^2 + delta_knot^2 + delta_smooth^2,
    delta_smooth_s = |s' - s|,   delta_smooth_g = angle(g_vo, g_vo')                    (E12e)

Only the more-smoothed side is solved. Less smoothing leaves more noise in the camera, and its
scale falls further: that is the bias of a noisier input, not a spread of this answer (the same
argument as E12d's for the finer base). On clean VO (no smoothing) the term does not apply.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from springgraph.estimator.config import Formulation, SolveResult
from springgraph.estimator.post_solve import Deferred, PostSolvePool
from springgraph.estimator.uncertainty import (frozen_noise_config, gravity_change_deg, record_stage, set_sigmas,
                                               warm_resolve)
from springgraph.progress import Progress

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from concurrent.futures import Future

    from springgraph.estimator.problem import SpringProblem

__all__ = ["smoothing_systematic_applies", "submit_smoothing_resolve", "add_smoothing_systematic"]


def smoothing_systematic_applies(problem: "SpringProblem") -> bool:
    """Whether E12e applies: ``smoothing_systematic``, noisy VO (stage one smoothed the camera spline) and
    the two-stage formulation (where the smoothed spline is the physics' fixed input)."""
    cfg = problem.config
    return bool(cfg.smoothing_systematic and problem.camera_smoothing > 0
                and cfg.formulation is Formulation.TWO_STAGE)


def submit_smoothing_resolve(problem: "SpringProblem", result: SolveResult,
                             pool: PostSolvePool) -> "Future[dict] | Deferred | None":
    """Start E12e's re-solve on ``pool`` when it applies (:func:`smoothing_systematic_applies`), else None."""
    if not smoothing_systematic_applies(problem):
        return None
    return pool.submit(_smoothing_resolve, problem, result, pool.progress_for(problem))


def _smoothing_resolve(problem: "SpringProblem", result: SolveResult, progress: Progress | None = None) -> dict:
    """Re-solve with the camera spline refitted at ``smoothing_systematic_factor`` x the smoothing weight,
    warm from ``result``, with its noise model and base knots. Returns the changes of scale [m/VO] and
    gravity [deg], and for diagnosis the graph cost, the new weight and the wall time [s]."""
    cfg = problem.config
    factor = cfg.smoothing_systematic_factor
    alt_cfg = frozen_noise_config(problem, result, camera_smoothing_factor=cfg.camera_smoothing_factor * factor,
                                  base_knot_spacing=problem.knots.dt)
    alt, r_alt = warm_resolve(problem, result, alt_cfg, reuse_camera_fit=False, progress=progress)  # a new stage one
    d_g = gravity_change_deg(r_alt, result)
    smoothing = alt.camera_fit.info.get("camera_fit", {}).get("smoothness")
    return dict(factor=float(factor), scale=float(r_alt.scale), scale_delta=float(abs(r_alt.scale - result.scale)),
                gravity_delta_deg=d_g, converged=bool(r_alt.converged), cost=float(r_alt.cost),
                camera_smoothing=np.asarray(smoothing, float).tolist() if smoothing is not None else None,
                seconds=float(r_alt.timings.get("total", float("nan"))))


def add_smoothing_systematic(problem: "SpringProblem", result: SolveResult,
                             job: "Future[dict] | Deferred | None") -> None:
    """Fold E12e's re-solve ``job`` (from :func:`submit_smoothing_resolve`; None: it does not apply) into
    ``result``'s sigmas, in quadrature with what they hold (in place); details in ``info.smoothing_systematic``."""
    if job is None:
        return
    t0 = time.perf_counter()
    info = dict(scale_sigma_before=result.scale_sigma, gravity_sigma_before_deg=result.gravity_sigma_deg)
    with problem.progress.stage("estimator: smoothing systematic", total=1, unit="re-solve") as bar:
        resolve = job.result()
        bar.update(1, f"{resolve['factor']:.3g}x smoothing: scale {resolve['scale']:.6g}")
    set_sigmas(problem, result, np.hypot(result.scale_sigma, resolve["scale_delta"]),
               np.hypot(result.gravity_sigma_deg, resolve["gravity_delta_deg"]))
    info.update(resolve)
    result.info["smoothing_systematic"] = info
    record_stage(problem, result, "smoothing_systematic", t0)
