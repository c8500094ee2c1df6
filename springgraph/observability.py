"""Uncertainty of scale and gravity from the solved graph, and the observability warning.

- ``scale_sigma`` [m per VO unit]: ``s * sqrt(P_SS)`` with ``P_SS`` the marginal
  variance of the log-scale ``S(0)`` (first order).
- ``gravity_sigma_deg``: the gravity direction in the VO frame is
  ``g_vo = R_w_vo^T [0, 0, -1]``; with ``R_w_vo = R Exp(dtheta)``,
  ``d g_vo = [g_vo]x dtheta``, so ``P_g = [g]x P_GG [g]x^T`` (rank 2, tangent to
  the unit sphere). Reported: the square root of its largest eigenvalue, in
  degrees (the 1-sigma angle along the worst-determined tilt axis).
- Warning (:data:`SCALE_REL_SIGMA_WARN`): when ``scale_sigma / scale`` exceeds
  the threshold the scale is called unobservable from this recording (the
  base at rest, no spring excitation, a decoupled rig; docs/estimator.md).
  Likewise :data:`GRAVITY_SIGMA_WARN_DEG` for gravity.
- Degenerate (:func:`degenerate_reasons`): a sigma that could not be computed (the
  marginals are singular, e.g. a static camera) makes the result ``reliable: false``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from springgraph.lie import hat

__all__ = ["UNRELIABLE_PREFIX", "SCALE_REL_SIGMA_WARN", "GRAVITY_SIGMA_WARN_DEG", "scale_gravity_sigmas", "observability_warnings",
           "degenerate_reasons"]

UNRELIABLE_PREFIX = "unreliable: "
"""Prefix of the warnings that give the reasons of ``reliable: false`` (they come first)."""

#: relative scale standard deviation above which the scale is reported unobservable (5 %)
SCALE_REL_SIGMA_WARN = 0.05
#: gravity standard deviation [deg] above which gravity is reported poorly determined
GRAVITY_SIGMA_WARN_DEG = 2.0


def scale_gravity_sigmas(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, scale_key: int, rot_key: int
) -> dict:
    """Marginal sigmas of scale and gravity from ``gtsam.Marginals``; NaN where the system is singular.

    Also the covariances in the VO frame: ``gravity_cov_vo`` (3, 3) of ``g_vo`` and ``scale_gravity_cov_vo`` (3,),
    ``Cov(log s, g_vo)`` (module docstring: ``d g_vo = [g]x dtheta``), which pooling segments needs
    (:mod:`springgraph.estimator.pooling`)."""
    s = float(np.exp(values.atVector(scale_key)[0]))
    R = values.atRot3(rot_key).matrix()
    g_vo = R.T @ np.array([0.0, 0.0, -1.0])
    try:
        marg = gtsam.Marginals(graph, values)
        P_ss = float(marg.marginalCovariance(scale_key)[0, 0])
        P_gg = marg.marginalCovariance(rot_key)
        joint = marg.jointMarginalCovariance(gtsam.KeyVector([scale_key, rot_key]))
        P_sg = np.asarray(joint.at(scale_key, rot_key), float).reshape(1, 3)
    except RuntimeError:
        return dict(scale_sigma=float("nan"), log_scale_sigma=float("nan"), gravity_sigma_deg=float("nan"),
                    gravity_cov_vo=np.full((3, 3), np.nan), scale_gravity_cov_vo=np.full(3, np.nan))
    H = hat(g_vo)
    P_g = H @ P_gg @ H.T
    lam_max = float(np.max(np.linalg.eigvalsh(0.5 * (P_g + P_g.T))))
    return dict(
        scale_sigma=s * float(np.sqrt(max(P_ss, 0.0))),
        log_scale_sigma=float(np.sqrt(max(P_ss, 0.0))),
        gravity_sigma_deg=float(np.degrees(np.sqrt(max(lam_max, 0.0)))),
        gravity_cov_vo=P_g,
        scale_gravity_cov_vo=(P_sg @ H.T).ravel(),
    )


def observability_warnings(scale: float, scale_sigma: float, gravity_sigma_deg: float,
                           scale_rel_threshold: float = SCALE_REL_SIGMA_WARN,
                           gravity_threshold_deg: float = GRAVITY_SIGMA_WARN_DEG) -> list[str]:
    """Human-readable warnings when scale or gravity are poorly determined (thresholds in module docstring)."""
    out = []
    rel = scale_sigma / scale if scale > 0 else float("inf")
    if not np.isfinite(rel):
        out.append("scale weakly observable: not determined by the data (its sigma could not be computed); "
                   "do not trust the scale")
    elif rel > scale_rel_threshold:
        out.append(
            f"scale weakly observable: relative sigma {rel:.3g} > {scale_rel_threshold:g} "
            "(base at rest, little spring excitation or a decoupled rig?); do not trust the scale"
        )
    if not np.isfinite(gravity_sigma_deg):
        out.append("gravity weakly observable: not determined by the data (its sigma could not be computed)")
    elif gravity_sigma_deg > gravity_threshold_deg:
        out.append(f"gravity weakly observable: sigma {gravity_sigma_deg:.3g} deg > {gravity_threshold_deg:g} deg")
    return out


def degenerate_reasons(scale: float, scale_sigma: float, gravity_sigma_deg: float) -> list[str]:
    """Why a solution is degenerate (``reliable: false``): an uncertainty that could not be computed
    (NaN or inf sigma, singular marginals) or a non-positive scale. Empty when none applies."""
    out = []
    if not (np.isfinite(scale) and scale > 0):
        out.append(f"the scale estimate {float(scale):g} is not a positive number")
    if not np.isfinite(scale_sigma) or not np.isfinite(gravity_sigma_deg):
        which = " and ".join(n for n, v in (("scale", scale_sigma), ("gravity", gravity_sigma_deg)) if not np.isfinite(v))
        out.append(f"the {which} uncertainty could not be computed (singular information matrix): "
                   "the recording does not determine them (a static camera, no spring excitation?)")
    return out
