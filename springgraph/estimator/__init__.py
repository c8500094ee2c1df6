"""The estimator: one GTSAM factor graph for metric scale, gravity and the base trajectory.

Steps (:class:`SpringProblem`, keys in :mod:`springgraph.factors`; docs/estimator.md):

1. Camera spline ``T_vo_c(t)`` fitted to the VO poses with Huber VO factors
   (:mod:`~springgraph.estimator.camera_fit`: outlier pre-filter, GCV smoothing; stage one
   of the two-stage formulation; in the joint variant its controls ``C(j)`` stay variables
   of the main graph with their VO factors).
2. Base knots from the spring's lowest mode (:mod:`~springgraph.estimator.knots`); physics
   factors (:mod:`springgraph.factors.physics`) at the VO timestamps (one per sample by
   default, so the physics Huber loss acts per sample; or one per spline segment), all
   evaluated in one batched torch call per linearisation. Base controls are relative to
   camera anchors, which keeps scale and gravity movable.
3. Priors: yaw gauge of ``R_w_vo``; optional scale prior; optional white-noise-on-jerk base
   prior; any factor the user adds (:meth:`SpringProblem.add_factor`). The graph is built
   from an explicit spec (:mod:`~springgraph.estimator.graph`).
4. Initialisation without the answer (:mod:`~springgraph.estimator.initialisation`):
   gravity from a grid of directions scored by how smooth the base implied by inverting
   the spring model is (quasi-static), scale over decades, several LM starts, the lowest
   cost kept.
5. Levenberg-Marquardt (:mod:`springgraph.lm`, GTSAM semantics), noise re-estimation and a
   second solve (:mod:`~springgraph.estimator.solver`).
6. ``gtsam.Marginals`` for scale and gravity, inflated by the residuals' integrated
   autocorrelation time (samples of a spline fit are not independent); optional gravity
   profile and knot-spacing systematic term (:mod:`~springgraph.estimator.uncertainty`).

Online mode (:class:`Stream`, :mod:`~springgraph.estimator.online`): VO poses pushed as they arrive, a
batch start, then GTSAM's fixed-lag smoother over the base controls with scale and gravity long-lived.

Outputs (:class:`SolveResult`): base and camera trajectories (world frame, metres) at the
VO timestamps, ``scale`` [m per VO unit], ``R_w_vo``, ``gravity_vo`` (unit vector in the
VO frame), their sigmas, cost, iterations, convergence, knot spacings and warnings.
"""

from springgraph.estimator.camera_fit import choose_camera_smoothing, fit_camera_spline
from springgraph.estimator.config import (
    Backend,
    FactorGrouping,
    Formulation,
    PhysicsNoise,
    SegmentPolicy,
    SolveConfig,
    SolveResult,
)
from springgraph.estimator.knots import choose_base_knot_spacing
from springgraph.estimator.problem import SpringProblem
from springgraph.estimator.segment_solve import solve
from springgraph.estimator.online import OnlineEstimate, Stream  # after problem: the stream builds a SpringProblem

__all__ = ["Formulation", "Backend", "PhysicsNoise", "FactorGrouping", "SegmentPolicy", "SolveConfig", "SolveResult",
           "SpringProblem", "solve", "Stream", "OnlineEstimate", "fit_camera_spline", "choose_base_knot_spacing", "choose_camera_smoothing"]
