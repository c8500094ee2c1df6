"""Segments of one VO map, solved apart, pooled into one scale and one gravity (docs/estimator.md, "VO gaps").

Between gaps the segments share only the log-scale ``S(0)`` and the gravity tilt of ``R_w_vo``
(one VO map: one frame, one scale); each has its own base and camera splines and spring state,
and the yaw is a gauge. The joint graph's Hessian is then block-diagonal in the segments apart
from those shared columns, so, to first order, its solution for them is the information-weighted
mean of the segments' own solutions (Schur complement of each segment's private variables).
Pooling the segments solved one by one is that joint solve, at each segment's own cost.

Per segment ``i``, ``x_i = [log s_i, E^T Log_g(g_i)]`` (3,): log-scale and the gravity direction
``g_vo`` in the tangent plane of the reference direction ``g`` (orthonormal basis ``E``, (3, 2)),
with covariance ``C_i`` from the marginals (``info['log_scale_sigma']``, ``scale_gravity_cov_vo``,
``gravity_cov_vo``, carried to the plane at ``g``). What the reported sigma adds to the marginal
one (knot-spacing systematic term, an ambiguous gravity mode) is a systematic ``D_i`` (diagonal)
taken as fully correlated between segments (a model error does not average out; conservative):
``x_i = x + e_i + D_i b``, ``e_i ~ N(0, C_i)`` independent, ``b ~ N(0, I)`` shared. Then

- weights ``W_i = (C_i + D_i^2)^-1``, ``x = A sum W_i x_i`` with ``A = (sum W_i)^-1``;
- ``Cov(x) = A (sum W_i C_i W_i) A + (A sum W_i D_i)(A sum W_i D_i)^T``;
- agreement, for scale and for gravity apart: ``chi2 = sum (x_i - x)^T V_i^-1 (x_i - x)`` over
  the block (``V_i = C_i + D_i^2``), on ``n - 1`` and ``2 (n - 1)`` degrees of freedom; above its
  mean the block's sigma is scaled by ``sqrt(chi2 / dof)`` (the Birge ratio, as the Particle Data
  Group combines measurements); with a p-value below ``alpha / 2`` the segments disagree and the
  result is ``reliable: false``.

Pooled: the segments whose result is reliable, or all with finite sigmas when none is (then the
result is unreliable). The reference direction is re-centred on the pooled one (two passes).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.stats import chi2 as chi2_dist

from springgraph.estimator.config import SolveResult
from springgraph.lie import so3_exp
from springgraph.observability import UNRELIABLE_PREFIX, observability_warnings
from springgraph.trajectory import Trajectory

__all__ = ["tangent_basis", "sphere_log", "sphere_exp", "segment_estimate", "pool_estimates", "pool_results",
           "pooled_shares"]

DOWN = np.array([0.0, 0.0, -1.0])


def tangent_basis(g: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector ``g``."""
    a = np.eye(3)[int(np.argmin(np.abs(g)))]
    e1 = np.cross(g, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(g, e1)], axis=1)


def sphere_log(g_ref: np.ndarray, g: np.ndarray) -> np.ndarray:
    """(3,) tangent vector at ``g_ref`` pointing to ``g`` with the great-circle angle [rad] as length."""
    c = float(np.clip(g_ref @ g, -1.0, 1.0))
    v = g - c * g_ref
    n = np.linalg.norm(v)
    return np.zeros(3) if n < 1e-15 else v / n * np.arccos(c)


def sphere_exp(g_ref: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The unit vector reached from ``g_ref`` along the tangent vector ``v`` [rad] (inverse of :func:`sphere_log`)."""
    n = np.linalg.norm(v)
    return g_ref.copy() if n < 1e-15 else np.cos(n) * g_ref + np.sin(n) * v / n


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking unit vector ``a`` to ``b``."""
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-15:
        return np.eye(3)
    return so3_exp(axis / s * np.arctan2(s, c))


def segment_estimate(result: SolveResult, g_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x_i`` (3,), ``C_i`` (3, 3) and ``D_i`` (3,) of one segment's result about ``g_ref`` (module docstring).

    ``C_i`` from the marginals (autocorrelation-inflated, ``result.info``); ``D_i`` the part of the reported
    sigmas above them: log-scale ``sqrt(max(0, (sigma_s / s)^2 - C_ss))`` and gravity
    ``sqrt(max(0, sigma_G^2 - lambda_max(C_gg)))`` [rad] on both tangent axes.
    """
    E = tangent_basis(g_ref)
    g = np.asarray(result.gravity_vo, float)
    R = _rotation_between(g, g_ref)  # carries the tangent plane at g to the one at g_ref
    P_g = E.T @ R @ np.asarray(result.info["gravity_cov_vo"], float) @ R.T @ E
    c_sg = E.T @ R @ np.asarray(result.info["scale_gravity_cov_vo"], float)
    C = np.empty((3, 3))
    C[0, 0] = float(result.info["log_scale_sigma"]) ** 2
    C[0, 1:] = C[1:, 0] = c_sg
    C[1:, 1:] = 0.5 * (P_g + P_g.T)
    x = np.r_[np.log(result.scale), E.T @ sphere_log(g_ref, g)]
    d_s = np.sqrt(max(0.0, (result.scale_sigma / result.scale) ** 2 - C[0, 0]))
    lam = float(np.max(np.linalg.eigvalsh(C[1:, 1:])))
    d_g = np.sqrt(max(0.0, np.radians(result.gravity_sigma_deg) ** 2 - lam))
    return x, C, np.array([d_s, d_g, d_g])


def _birge(xs: list[np.ndarray], x: np.ndarray, Vs: list[np.ndarray], idx: slice) -> tuple[float, int]:
    """``chi2`` of the block ``idx`` of the segments ``xs`` about ``x`` under their covariances ``Vs``, and its dof."""
    chi2 = float(sum((xi[idx] - x[idx]) @ np.linalg.solve(V[idx, idx], xi[idx] - x[idx]) for xi, V in zip(xs, Vs)))
    return chi2, (len(xs) - 1) * len(range(3)[idx])


def pool_estimates(xs: list[np.ndarray], Cs: list[np.ndarray], Ds: list[np.ndarray]) -> dict:
    """Pooled ``x`` (3,), its covariance (3, 3), and per block (``scale``, ``gravity``) ``chi2``, dof, p-value and
    Birge ratio (module docstring; each block's covariance rows scaled by its own ratio when above 1, so that a
    disagreement in scale is not diluted by agreeing gravity axes)."""
    Vs = [C + np.diag(D ** 2) for C, D in zip(Cs, Ds)]
    Ws = [np.linalg.inv(V) for V in Vs]
    A = np.linalg.inv(sum(Ws))
    x = A @ sum(W @ xi for W, xi in zip(Ws, xs))
    M = A @ sum(W @ np.diag(D) for W, D in zip(Ws, Ds))
    cov = A @ sum(W @ C @ W for W, C in zip(Ws, Cs)) @ A + M @ M.T
    blocks = {}
    factor = np.ones(3)
    for name, idx in (("scale", slice(0, 1)), ("gravity", slice(1, 3))):
        chi2, dof = _birge(xs, x, Vs, idx)
        birge = float(np.sqrt(chi2 / dof)) if dof else 1.0
        factor[idx] = max(1.0, birge)
        blocks[name] = dict(chi2=chi2, dof=dof, p_value=float(chi2_dist.sf(chi2, dof)) if dof else 1.0,
                            birge_ratio=birge)
    cov = factor[:, None] * cov * factor[None, :]
    return dict(x=x, cov=0.5 * (cov + cov.T), **blocks)


def pooled_shares(results: list[SolveResult]) -> dict | None:
    """The information shares (``info['information_shares']``, estimator/information.py) of pooled segments:
    every segment's windows, each share times the segment's fraction of the pooled information (scale:
    its marginal information of log-scale; gravity: the trace of its tilt block). None when a segment has none."""
    shares = [r.info.get("information_shares") for r in results]
    if not shares or any(not s or "marginal_information" not in s for s in shares):
        return None
    M = [np.asarray(s["marginal_information"], float) for s in shares]
    w_s = np.array([m[0, 0] for m in M])
    w_g = np.array([np.trace(m[1:, 1:]) for m in M])
    if not (np.all(np.isfinite(w_s)) and np.all(np.isfinite(w_g)) and w_s.sum() > 0 and w_g.sum() > 0):
        return None
    w_s, w_g = w_s / w_s.sum(), w_g / w_g.sum()
    out = dict(window_s=shares[0]["window_s"],
               t_start=[t for s in shares for t in s["t_start"]], t_end=[t for s in shares for t in s["t_end"]],
               scale_share=[a * w for s, w in zip(shares, w_s) for a in s["scale_share"]],
               gravity_share=[a * w for s, w in zip(shares, w_g) for a in s["gravity_share"]],
               prior_scale_share=float(sum(s["prior_scale_share"] * w for s, w in zip(shares, w_s))),
               prior_gravity_share=float(sum(s["prior_gravity_share"] * w for s, w in zip(shares, w_g))),
               segment_weights=dict(scale=w_s.tolist(), gravity=w_g.tolist()),
               definition="pooled VO segments: each segment's window shares times its fraction of the pooled "
                          "information (docs/estimator.md, 'VO gaps')")
    return out


def _pooled_state(results: list[SolveResult]) -> tuple[float, np.ndarray, np.ndarray, dict]:
    """Pooled scale, ``g_vo`` (3,), the (3, 3) covariance of ``[log s, tangent at g_vo]`` and the pooling numbers."""
    g_ref = np.asarray(results[0].gravity_vo, float)
    for _ in range(2):  # re-centre the tangent plane on the pooled direction
        parts = [segment_estimate(r, g_ref) for r in results]
        pooled = pool_estimates(*map(list, zip(*parts)))
        g_ref = sphere_exp(g_ref, tangent_basis(g_ref) @ pooled["x"][1:])
        g_ref /= np.linalg.norm(g_ref)
    return float(np.exp(pooled["x"][0])), g_ref, pooled["cov"], pooled


def pool_results(results: list[SolveResult], names: list[str], alpha: float, scale_rel_warn: float,
                 gravity_warn_deg: float) -> tuple[SolveResult, list[bool]]:
    """One :class:`SolveResult` for the segments ``results`` of one VO map (``names``: "t 0.00-3.00 s" each).

    Scale, gravity and their sigmas pooled (module docstring); trajectories, residuals and VO stamps
    concatenated, each segment's own solution; cost, iterations and timings summed; ``info['pooling']``
    holds the numbers. Returns the result and which segments were pooled.
    """
    finite = [bool(np.isfinite(r.scale_sigma) and np.isfinite(r.gravity_sigma_deg) and r.scale > 0
                   and np.all(np.isfinite(np.asarray(r.info.get("gravity_cov_vo", np.nan), float)))) for r in results]
    reliable = [f and r.reliable for f, r in zip(finite, results)]
    use = reliable if any(reliable) else finite
    reasons: list[str] = []
    if not any(use):
        reasons.append("no segment has a usable scale and gravity (every segment's uncertainty is singular)")
        use = [True] * len(results)
    elif not any(reliable):
        reasons.append("every segment is unreliable (see the segments' warnings): pooled all of them")
    pooled_rs = [r for r, u in zip(results, use) if u]
    i_ref = max((i for i, u in enumerate(use) if u), key=lambda i: len(results[i].camera))  # longest pooled
    ref = results[i_ref]
    if len(pooled_rs) > 1 and all(f for f, u in zip(finite, use) if u):
        scale, g_vo, cov, numbers = _pooled_state(pooled_rs)
        scale_sigma = scale * float(np.sqrt(cov[0, 0]))
        grav_sigma = float(np.degrees(np.sqrt(max(float(np.max(np.linalg.eigvalsh(cov[1:, 1:]))), 0.0))))
        for name in ("scale", "gravity"):  # two tests: each at alpha / 2
            b = numbers[name]
            if b["p_value"] < alpha / 2:
                reasons.append(f"the segments disagree on {name} beyond their sigmas (chi2 {b['chi2']:.1f} on "
                               f"{b['dof']} degrees of freedom, p {b['p_value']:.2g} < {alpha / 2:g}); its sigma "
                               f"scaled by the Birge ratio {b['birge_ratio']:.2f}")
        numbers = dict(x=numbers["x"].tolist(), cov=numbers["cov"].tolist(), scale=numbers["scale"],
                       gravity=numbers["gravity"])
    else:
        scale, g_vo, scale_sigma, grav_sigma = ref.scale, np.asarray(ref.gravity_vo, float), ref.scale_sigma, \
            ref.gravity_sigma_deg
        numbers = dict(note="one segment pooled: its own result")
    # R_w_vo: the reference segment's, tilted (in the VO frame) so that R^T [0, 0, -1] is the pooled g_vo
    R_w_vo = np.asarray(ref.R_w_vo, float) @ _rotation_between(np.asarray(ref.gravity_vo, float), g_vo).T
    warnings = [UNRELIABLE_PREFIX + r for r in reasons]
    warnings += observability_warnings(scale, scale_sigma, grav_sigma, scale_rel_warn, gravity_warn_deg)
    for name, r, u in zip(names, results, use):
        own = [w for w in r.warnings if not w.startswith(("scale weakly", "gravity weakly"))]
        warnings += [f"segment {name}{'' if u else ' (not pooled)'}: {w}" for w in own]
    timings: dict[str, float] = {}
    for r in results:
        for k, v in r.timings.items():
            timings[k] = timings.get(k, 0.0) + float(v)

    def cat(attr: str) -> np.ndarray | None:
        arrays = [getattr(r, attr) for r in results]
        return None if any(a is None for a in arrays) else np.concatenate(arrays)

    def traj(attr: str) -> Trajectory:
        parts = [getattr(r, attr) for r in results]
        return Trajectory(np.concatenate([p.t for p in parts]), np.concatenate([p.T for p in parts]), parts[0].name)

    numbers.update(segments=names, pooled=list(use), reference=names[i_ref])
    info = dict(ref.info, pooling=numbers, segment_info=[r.info for r in results])
    shares = pooled_shares(pooled_rs) if len(pooled_rs) > 1 else ref.info.get("information_shares")
    if shares is not None:
        info["information_shares"] = shares
    else:
        info.pop("information_shares", None)  # the reference segment's alone would misstate the pooled answer
    out = replace(ref, base=traj("base"), camera=traj("camera"), scale=float(scale), scale_sigma=float(scale_sigma),
                  R_w_vo=R_w_vo, gravity_vo=g_vo, gravity_sigma_deg=float(grav_sigma),
                  cost=float(sum(r.cost for r in results)), iterations=int(sum(r.iterations for r in results)),
                  converged=all(r.converged for r in results), warnings=warnings, timings=timings, info=info,
                  residual_t=cat("residual_t"), physics_residuals=cat("physics_residuals"),
                  vo_residuals=cat("vo_residuals"), reliable=not reasons)
    return out, use
