"""Initialisation of the estimator without the answer.

1. Spring equilibrium ``D_eq``: the model's nominal deflection (rig geometry,
   or the training input mean) moved to the closest deflection where the
   model predicts ``alpha_c = 0`` and ``|f_c| = |g|``.
2. Gravity: for each candidate up direction ``u`` in the VO frame (a
   Fibonacci grid, then a finer cap around the best), the quasi-static
   target ``y = [|g| R_vo_c^T u; alpha_c]`` (camera-spline ``alpha_c``; the
   unknown-scale acceleration dropped) is inverted through the model,
   ``N(D) = y`` per sample (damped Newton, batched), giving an implied base
   ``R_vo_b = R_vo_c R_b_c^T``. The base is smooth, so the right direction is
   the one with the smallest implied base angular acceleration.
3. Scale: with ``u`` fixed, the full target
   ``y = [R_vo_c^T (s a_vo + |g| u); alpha_c]`` is inverted for log-spaced ``s``
   over ``[scale_min, scale_max]``; score = implied base acceleration (linear
   in m/s^2 over ``sigma_lin``, angular over ``sigma_ang``), squared mean.
4. The ``n_starts`` best local minima (at least a factor 3 apart) become LM
   starts; base controls from a spline fit to the implied base poses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from springgraph.constants import GRAVITY
from springgraph.estimator.config import SolveConfig
from springgraph.estimator.knots import KnotGrid
from springgraph.lie import inv_T, se3_adjoint, so3_exp
from springgraph.models.operations import invert_model, model_jacobian, nominal_deflection
from springgraph.spline import SplitPoseSpline, cumulative_basis, segment_index
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory

__all__ = ["starts_for_up", "fibonacci_sphere", "align_up", "ImpliedBaseScorer", "InitialStart", "initial_candidates"]


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) nearly uniform unit vectors."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], 1)


def align_up(u: np.ndarray) -> np.ndarray:
    """Smallest rotation ``R_w_vo`` with ``R_w_vo u = e_z`` (up in VO -> world z)."""
    u = np.asarray(u, float) / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(u, z)
    s, c = np.linalg.norm(axis), float(u @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else so3_exp(np.array([np.pi, 0.0, 0.0]))
    return so3_exp(axis / s * np.arctan2(s, c))


def _cap(u: np.ndarray, n: int, radius: float) -> np.ndarray:
    """``n`` directions within ``radius`` rad of ``u`` (including ``u``)."""
    R = align_up(u).T  # maps z to u
    g = fibonacci_sphere(4 * n)
    g = g[np.arccos(np.clip(g[:, 2], -1, 1)) <= radius]
    return np.concatenate([u[None], g @ R.T], 0)


class ImpliedBaseScorer:
    """Implied-base roughness for candidate (up direction ``u`` in VO, scale ``s``) pairs at the init samples.

    Inputs: the spring ``model``, the stage-one ``camera_spline`` ``T_vo_c(t)``, the physics sample
    times ``t_samples`` [s], the base knot grid ``knots`` and the ``config`` (``init_rate_hz``,
    ``physics_sigma_lin`` / ``physics_sigma_ang``). The scores use a subset of the samples: at
    ``rate_hz`` (default ``config.init_rate_hz``), at least 3 per base knot interval, at most
    ``max_samples`` (a centred window). ``check``: called before each batch of candidates is scored (e.g.
    :meth:`springgraph.progress.Progress.check_cancelled`, which raises once the work is cancelled).
    """

    def __init__(self, model: nn.Module, camera_spline: SplitPoseSpline, t_samples: np.ndarray, knots: KnotGrid,
                 config: SolveConfig, rate_hz: float | None = None, max_samples: int = 240,
                 check: Callable[[], None] | None = None) -> None:
        self.model = model
        self.check = check
        dt_vo = float(np.median(np.diff(t_samples)))
        # at least 3 samples per base knot interval, so the spline projection is a real smoother
        rate = max(rate_hz or config.init_rate_hz, 3.0 / knots.dt)
        step = max(1, int(np.floor(1.0 / (rate * dt_vo))))
        t = t_samples[::step]
        if len(t) > max_samples:  # a centred window keeps the cost bounded on long recordings
            a = (len(t) - max_samples) // 2
            t = t[a: a + max_samples]
        self.t = t
        self.h = float(np.median(np.diff(self.t)))
        cam = camera_spline.evaluate(self.t)
        self.R_vo_c, self.p_vo_c = cam.T_w_x[:, :3, :3], cam.T_w_x[:, :3, 3]
        self.a_vo, self.alpha_c = cam.a_w, cam.alpha_x
        self.D0 = nominal_deflection(self.model)
        self.sl, self.sa = config.physics_sigma_lin, config.physics_sigma_ang
        self.n_eval = 0
        # spline projection at the init samples (base knots), and the whitened model Jacobian
        i, u = segment_index(self.t, knots.t0, knots.dt, knots.count, knots.order)
        lam = cumulative_basis(u, knots.order, knots.dt)[0]
        Bw = lam - np.concatenate([lam[:, 1:], np.zeros((len(lam), 1))], 1)
        Bm = np.zeros((len(self.t), knots.count))
        for j in range(knots.order):
            Bm[np.arange(len(self.t)), i + j] = Bw[:, j]
        Bm = Bm[:, np.abs(Bm).sum(0) > 0]
        self.P = Bm @ np.linalg.pinv(Bm)
        J = model_jacobian(self.model, torch.as_tensor(self.D0[None]))[0]
        # deflection D = T_b^-1 T_c: a base error dx (base frame) changes D by ~ -Ad(D^-1) dx; magnitude only
        self.WJ = (np.diag([1 / self.sl] * 3 + [1 / self.sa] * 3) @ J @ se3_adjoint(inv_T(self.D0)))

    def implied_base(self, U: np.ndarray, s: np.ndarray | None, R_vo_c: np.ndarray, p_vo_c: np.ndarray,
                     a_vo: np.ndarray, alpha_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base poses (M, n, 4, 4) in the world (R_w_vo = align_up(u)) and inversion residuals (M, n).

        ``s`` None: quasi-static (no linear acceleration; rotations only are meaningful).
        """
        M, n = len(U), len(R_vo_c)
        acc = GRAVITY * U[:, None, :] + (0.0 if s is None else s[:, None, None] * a_vo[None])
        f = np.einsum("nji,mnj->mni", R_vo_c, np.broadcast_to(acc, (M, n, 3)))
        y = np.concatenate([f, np.broadcast_to(alpha_c, f.shape)], -1).reshape(-1, 6)
        D, res = invert_model(self.model, y, self.D0)
        D = D.reshape(M, n, 4, 4)
        R_w_vo = np.stack([align_up(u) for u in U])  # (M, 3, 3)
        T_w_c = np.empty((M, n, 4, 4))
        T_w_c[...] = np.eye(4)
        T_w_c[..., :3, :3] = R_w_vo[:, None] @ R_vo_c[None]
        sc = np.ones(M) if s is None else s
        T_w_c[..., :3, 3] = sc[:, None, None] * np.einsum("mij,nj->mni", R_w_vo, p_vo_c)
        self.n_eval += M
        return T_w_c @ inv_T(D), res.reshape(M, n)

    def score(self, U: np.ndarray, s: np.ndarray | None) -> np.ndarray:
        """Linearised physics cost of the implied base's spline misfit, robust (median), (M,).

        The implied base is projected onto the base spline (linear least squares on
        positions and rotation-matrix entries, basis ``P``); the misfit
        ``[dtheta; dp]`` (base frame) maps to physics residuals through the model
        Jacobian at the nominal deflection, whitened by the physics sigmas.
        """
        if self.check is not None:
            self.check()
        Tb, res = self.implied_base(U, s, self.R_vo_c, self.p_vo_c, self.a_vo, self.alpha_c)
        R, p = Tb[..., :3, :3], Tb[..., :3, 3]
        M, n = R.shape[:2]
        Rf = np.einsum("ij,mjab->miab", self.P, R)
        pf = np.einsum("ij,mjb->mib", self.P, p)
        E = np.swapaxes(R, -1, -2) @ Rf
        dth = 0.5 * np.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
        dp = np.einsum("mnji,mnj->mni", R, pf - p)
        r = np.einsum("ij,mnj->mni", self.WJ, np.concatenate([dth, dp], -1))
        if s is None:  # quasi-static: rotation misfit only is meaningful
            r = np.einsum("ij,mnj->mni", self.WJ[:, :3], dth)
        return np.median((r**2).sum(-1), axis=1) + 1e3 * np.median(res, axis=1) ** 2


@dataclass(frozen=True)
class InitialStart:
    """One LM start: ``scale`` [m per VO unit], ``R_w_vo`` (3, 3), world base controls ``base_T`` (K_b, 4, 4)."""

    scale: float
    R_w_vo: np.ndarray
    base_T: np.ndarray


def initial_candidates(model: nn.Module, camera_spline: SplitPoseSpline, t_samples: np.ndarray, knots: KnotGrid,
                       config: SolveConfig, check: Callable[[], None] | None = None) -> tuple[list[InitialStart], dict]:
    """LM starts, best first, and a summary ``info`` (module docstring); inputs as :class:`ImpliedBaseScorer`.

    Coordinate search: quasi-static gravity grid; scale scan over decades; then
    alternating refinement of gravity (caps of shrinking radius) and scale
    (finer log grids) with the full dynamic target.
    """
    cfg = config
    sc = ImpliedBaseScorer(model, camera_spline, t_samples, knots, config, check=check)
    U = fibonacci_sphere(cfg.gravity_candidates)
    g_scores = sc.score(U, None)
    u = U[int(np.argmin(g_scores))]
    u = _refine_u(sc, u, None, (0.35,))
    scales = _scale_grid(cfg)
    s_scores = sc.score(np.broadcast_to(u, (len(scales), 3)), scales)
    order = np.argsort(s_scores)
    chosen: list[int] = []
    for i in order:
        if all(abs(np.log(scales[i] / scales[j])) > np.log(3.0) for j in chosen):
            chosen.append(int(i))
        if len(chosen) >= cfg.n_starts:
            break
    cands = _refined_candidates(sc, u, [float(scales[i]) for i in chosen], scales, config)
    starts = _starts_from(sc, cands, camera_spline, t_samples, knots, config)
    info = dict(up_vo=[c[2].tolist() for c in cands], scale_candidates=[c[1] for c in cands],
                scores=[c[0] for c in cands], n_scored=sc.n_eval)
    return starts, info


def starts_for_up(model: nn.Module, camera_spline: SplitPoseSpline, t_samples: np.ndarray, knots: KnotGrid,
                  config: SolveConfig, up_vo: np.ndarray) -> list[InitialStart]:
    """LM starts, best first, with the up direction held near ``up_vo`` (3,) (VO frame): the scale scan
    and refinement of :func:`initial_candidates` without its gravity search (the consistency check's
    alternative gravity mode, :mod:`~springgraph.estimator.consistency`)."""
    cfg = config
    sc = ImpliedBaseScorer(model, camera_spline, t_samples, knots, config)
    u = np.asarray(up_vo, float) / np.linalg.norm(up_vo)
    scales = _scale_grid(cfg)
    s_scores = sc.score(np.broadcast_to(u, (len(scales), 3)), scales)
    best = [float(scales[int(np.argmin(s_scores))])]
    cands = _refined_candidates(sc, u, best, scales, config)
    return _starts_from(sc, cands, camera_spline, t_samples, knots, config)


def _refined_candidates(sc: ImpliedBaseScorer, u: np.ndarray, chosen_scales: list[float], scales: np.ndarray,
                        config: SolveConfig) -> list[tuple[float, float, np.ndarray]]:
    """``(score, scale, up_vo)`` per chosen scale after one gravity-cap and scale-grid refinement, best first."""
    step = np.log(scales[1] / scales[0]) if len(scales) > 1 else 0.5
    cands = []
    for s in chosen_scales:
        uu = u.copy()
        for radius, width in ((0.15, step),):
            uu = _refine_u(sc, uu, s, (radius,))
            grid = s * np.exp(np.linspace(-width, width, 9))
            ss = sc.score(np.broadcast_to(uu, (9, 3)), grid)
            s = float(grid[int(np.argmin(ss))])
        best = float(sc.score(uu[None], np.array([s]))[0])
        cands.append((best, s, uu))
    cands.sort(key=lambda c: c[0])
    return cands


def _starts_from(sc: ImpliedBaseScorer, cands: list[tuple[float, float, np.ndarray]], camera_spline: SplitPoseSpline,
                 t_samples: np.ndarray, knots: KnotGrid, config: SolveConfig) -> list[InitialStart]:
    """Base controls for each candidate from the implied base at the full sample rate (low-passed by a
    spline at ``init_base_smoothing`` [s] knots first, when that is set)."""
    cam = camera_spline.evaluate(t_samples)
    starts = []
    for _, s, uu in cands:
        Tb, _ = sc.implied_base(uu[None], np.array([s]), cam.T_w_x[:, :3, :3], cam.T_w_x[:, :3, 3], cam.a_w,
                                cam.alpha_x)
        traj = Trajectory(t_samples, Tb[0])
        if config.init_base_smoothing:  # low-pass the implied base first: its fast part is the VO-rate derivatives' error
            coarse = fit_pose_spline(traj, config.init_base_smoothing, config.order, max_nfev=10)
            traj = Trajectory(t_samples, coarse.pose(np.clip(t_samples, *coarse.valid_range())))
        sp = fit_pose_spline(traj, knots.dt, config.order, max_nfev=5)
        starts.append(InitialStart(scale=s, R_w_vo=align_up(uu), base_T=sp.T_ctrl))
    return starts


def _scale_grid(config: SolveConfig) -> np.ndarray:
    """``scale_grid`` log-spaced scale candidates over ``[scale_min, scale_max]`` [m per VO unit]."""
    return np.exp(np.linspace(np.log(config.scale_min), np.log(config.scale_max), config.scale_grid))


def _refine_u(sc: ImpliedBaseScorer, u: np.ndarray, s: float | None, radii: tuple[float, ...]) -> np.ndarray:
    for radius in radii:
        for _ in range(2):
            U2 = _cap(u, 8, radius)
            ss = sc.score(U2, None if s is None else np.full(len(U2), s))
            u_new = U2[int(np.argmin(ss))]
            moved = float(np.arccos(np.clip(u_new @ u, -1, 1)))
            u = u_new / np.linalg.norm(u_new)
            if moved < 0.5 * radius:
                break
    return u
