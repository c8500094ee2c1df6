"""What the online mode reports (:mod:`springgraph.estimator.online`): one estimate of the stream
(:class:`OnlineEstimate`), and the part of a batch solve's sigmas that the stream carries on
(:func:`batch_systematic`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from springgraph.estimator.config import SolveResult

__all__ = ["OnlineEstimate", "batch_systematic"]


@dataclass(frozen=True)
class OnlineEstimate:
    """The stream's estimate after the VO up to ``t`` [s]: ``scale`` [m per VO unit], ``R_w_vo`` (3, 3),
    ``gravity_vo`` (unit, VO frame), sigmas (``scale_sigma`` [m per VO unit], ``gravity_sigma_deg`` [deg]:
    the statistical ones ``*_stat`` and the latest batch's systematic part in quadrature,
    :mod:`springgraph.estimator.online`),
    the flags of :mod:`springgraph.estimator.online`, ``n_frames`` VO poses pushed, ``n_samples`` physics samples used
    (marginalised ones included)."""

    t: float
    scale: float
    scale_sigma: float
    R_w_vo: np.ndarray
    gravity_vo: np.ndarray
    gravity_sigma_deg: float
    converged: bool
    reliable: bool
    n_frames: int
    n_samples: int
    scale_sigma_stat: float = float("nan")
    gravity_sigma_stat_deg: float = float("nan")
    sigma_inflation: float = 1.0  # sqrt(tau) of the window's physics residuals, in the *_stat sigmas

    def to_dict(self) -> dict:
        """Plain-JSON form (lists for arrays)."""
        d = asdict(self)
        d.update(R_w_vo=np.asarray(self.R_w_vo).tolist(), gravity_vo=np.asarray(self.gravity_vo).tolist())
        return d


def batch_systematic(result: SolveResult) -> tuple[float, float]:
    """What a batch solve added to its statistical sigmas: ``sqrt(sigma^2 - sigma_stat^2)`` for the scale
    (relative) and gravity [deg]. That is its systematic terms (knot spacing E12, camera smoothing E12e) and
    the consistency checks' widening for another gravity mode (E16), whatever the config ran; the statistical
    sigma is the knot term's ``scale_sigma_stat`` (or, without it, the smoothing term's sigma before it)."""
    knot, smooth = result.info.get("knot_systematic", {}), result.info.get("smoothing_systematic", {})
    stat_s = knot.get("scale_sigma_stat", smooth.get("scale_sigma_before", result.scale_sigma))
    stat_g = knot.get("gravity_sigma_stat_deg", smooth.get("gravity_sigma_before_deg", result.gravity_sigma_deg))
    d_s = float(np.sqrt(max(result.scale_sigma ** 2 - stat_s ** 2, 0.0))) / result.scale
    d_g = float(np.sqrt(max(result.gravity_sigma_deg ** 2 - stat_g ** 2, 0.0)))
    return d_s, d_g
