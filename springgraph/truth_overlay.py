"""The ground truth moved into the estimate's world ``w``: what the plots and the Rerun recording overlay (``--gt``).

The metrics (:func:`springgraph.bench_sim.ground_truth_metrics`) align each estimated trajectory onto its
truth with a 4-DoF fit (yaw about z + translation, :func:`springgraph.metrics.compute_alignment`) over the
stamps associated within :data:`TRUTH_T_MAX_DIFF_S`. The overlay applies the inverse of that same fit to the
truth, so the estimate is drawn as solved and the truth as the metrics compared it. The fit never changes
the estimate's up direction or scale: a solve with gravity flipped shows the truth upside down, a wrong
scale shows a truth of another size (a flipped solve no longer looks as plausible as a right one).
"""

from __future__ import annotations

from springgraph.lie import inv_T
from springgraph.metrics import AlignMode, MetricsError, compute_alignment
from springgraph.trajectory import Trajectory, associate

TRUTH_T_MAX_DIFF_S = 0.003
"""s: a true pose and an estimated one are the same instant when their stamps differ by at most this."""


def truth_in_estimate_world(est: Trajectory, truth: Trajectory) -> Trajectory | None:
    """``truth`` (``T_gt_x``, its own world) as ``T_w_x`` in the world of ``est`` (``T_w_x``), over the time span
    of ``est``; None when the two cannot be aligned (fewer than 2 common stamps, no horizontal motion, a
    collapsed estimate), as the metrics then report no APE."""
    i_gt, i_est = associate(truth, est, TRUTH_T_MAX_DIFF_S)
    try:
        fit = compute_alignment(truth.subset(i_gt), est.subset(i_est), AlignMode.FOUR_DOF)  # est onto truth
    except MetricsError:
        return None
    span = (truth.t >= est.t[0] - TRUTH_T_MAX_DIFF_S) & (truth.t <= est.t[-1] + TRUTH_T_MAX_DIFF_S)
    return truth.subset(span).transformed(inv_T(fit.T))  # 4-DoF: scale 1, the inverse is rigid


def truth_overlay(base: Trajectory, camera: Trajectory, gt_base: Trajectory,
                  gt_camera: Trajectory) -> dict[str, Trajectory]:
    """``{"base": T_w_b, "camera": T_w_c}`` of the truth in the estimate's world, each aligned on its own
    estimate (as the metrics' APE); a trajectory that cannot be aligned is left out."""
    out = {}
    for name, est, gt in (("base", base, gt_base), ("camera", camera, gt_camera)):
        moved = truth_in_estimate_world(est, gt)
        if moved is not None:
            out[name] = moved
    return out
