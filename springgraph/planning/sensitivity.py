"""Sensitivities of the VO poses to the plan's parameters, and their Fisher information.

Parameters (columns, in this order; :data:`INTEREST` are the first three):

- ``log_s`` log-scale, ``s`` in metres per VO unit (first order: the relative scale error);
- ``phi = [tilt_x, tilt_y, yaw]`` [rad]: left perturbation ``R_vo_w = Exp(phi) R_vo_w0`` of the
  VO frame's orientation (gravity in the VO frame moves by ``phi x g``; ``yaw`` does not move it);
- ``t_vo`` (3) [m]: VO offset;
- ``x0`` (12): spring state at the first frame: body rotation [rad], COM position [m],
  world velocity [m/s], body angular velocity [rad/s];
- ``c_k`` (6 each): controls of a uniform B-spline base perturbation of order ``k`` (4 cubic,
  6 quintic as the estimator's base) ``d(t) = sum_k B_k(t) c_k`` (``[dtheta_b, dp_w]``, rad and m;
  :class:`BaseGrid`).

VO model at frame ``i`` (the measured pose is the camera's in an unknown Sim(3), noise on the
metric position [m] and right-multiplied on the rotation [rad], as
:func:`springgraph.bench_sim.make_vo`)::

    R_vo_c,i = R_vo_w R_w_c,i Exp(n_r),   p_vo_c,i = (R_vo_w p_w_c,i + t_vo + n_p) / s

Linearised at the truth (``R_vo_w0 = I``, ``s = 1``, ``t_vo = 0``: the Fisher information does not
depend on them), the whitened residual rows of frame ``i`` are::

    r_rot = (dtheta_c,i + R_w_c,i^T dphi) / sigma_r
    r_pos = (dp_w_c,i - p_w_c,i dlog_s - [p_w_c,i]x dphi + dt_vo) / sigma_p

with ``dtheta_c, dp_w_c`` the camera pose change from the tangent-linear physics
(:mod:`springgraph.planning.tangent`) driven by ``x0`` and ``c_k``. The Fisher information of the
data is ``J^T J`` over all frames (whitened ``J``); it is accumulated in blocks of frames, each
block only over the columns whose knots have started (the physics is causal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from springgraph.lie import hat, quat_xyzw_to_R
from springgraph.motion import BaseState
from springgraph.planning.tangent import StepJacobians, perturb_base
from springgraph.spline import cumulative_basis

__all__ = ["INTEREST", "N_STATIC", "N_INIT", "BaseGrid", "bspline_weights", "init_map", "pose_map",
           "FisherData", "pose_sensitivities", "fisher_information", "PerturbedBase"]

INTEREST = ("log_scale", "tilt_x", "tilt_y")
"""The parameters of interest (first columns); every other column is a nuisance."""
N_STATIC = 7  # log_s, phi (3), t_vo (3)
N_INIT = 12  # spring state at the first frame


@dataclass(frozen=True)
class BaseGrid:
    """Uniform B-spline knots of order ``order`` of the base perturbation: first segment starts at
    ``t0`` [s], spacing ``dt`` [s], ``count`` controls (``count - order + 1`` segments); control
    ``k`` acts on ``[t0 + (k - order + 1) dt, t0 + (k + 1) dt]``."""

    t0: float
    dt: float
    count: int
    order: int = 4

    @classmethod
    def covering(cls, t_last: float, dt: float, t0: float = 0.0, order: int = 4) -> "BaseGrid":
        """The grid from ``t0`` whose segments cover ``[t0, t_last]``."""
        n_seg = max(1, int(math.ceil((t_last - t0) / dt - 1e-9)))
        return cls(float(t0), float(dt), n_seg + order - 1, int(order))


def bspline_weights(grid: BaseGrid, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First control index ``s`` (N,), weights ``B`` (N, k) and ``dB/dt`` (N, k) [1/s] of controls
    ``s .. s+k-1`` at times ``t`` (``k`` the order): ``B_j = lambda_j - lambda_{j+1}`` of the
    cumulative basis :func:`springgraph.spline.cumulative_basis` (``lambda_0 = 1``, ``lambda_k = 0``);
    for ``k = 4``, ``B = [(1-u)^3, 3u^3 - 6u^2 + 4, -3u^3 + 3u^2 + 3u + 1, u^3] / 6``."""
    k = grid.order
    x = (np.asarray(t, float) - grid.t0) / grid.dt
    s = np.clip(np.floor(x).astype(int), 0, grid.count - k)
    lam, dlam, _ = cumulative_basis(x - s, k, grid.dt)
    zero = np.zeros_like(lam[:, :1])
    return s, lam - np.concatenate([lam[:, 1:], zero], 1), dlam - np.concatenate([dlam[:, 1:], zero], 1)


def init_map(state: np.ndarray) -> np.ndarray:
    """(13, 12): state change of the 12 minimal initial-state coordinates (module docstring) at ``state``.

    Rotation: ``q' = q (x) [dtheta/2, 1]``, so ``dq_v = 1/2 (q_w I + [q_v]x) dtheta``, ``dq_w = -1/2 q_v . dtheta``."""
    qv, qw = state[:3], state[3]
    E = np.zeros((13, 12))
    E[:3, :3] = 0.5 * (qw * np.eye(3) + hat(qv))
    E[3, :3] = -0.5 * qv
    E[4:13, 3:12] = np.eye(9)
    return E


def pose_map(state: np.ndarray, r_c: np.ndarray) -> np.ndarray:
    """(6, 13): camera pose change ``[dtheta_c (body); dp_w_c]`` from a state change at ``state``.

    ``dtheta = 2 vec(q^-1 (x) dq) = 2 (q_w dq_v - dq_w q_v - q_v x dq_v)`` (unit ``q``); the optical
    centre ``p_w_c = p_w_k + R_w_k r_c`` moves by ``dp_w_k - R_w_k [r_c]x dtheta``."""
    qv, qw = state[:3], state[3]
    C = np.zeros((6, 13))
    C[:3, :3] = 2.0 * (qw * np.eye(3) - hat(qv))
    C[:3, 3] = -2.0 * qv
    R = quat_xyzw_to_R(state[None, :4])[0]
    C[3:, 4:7] = np.eye(3)
    C[3:, :4] = -R @ hat(np.asarray(r_c, float)) @ C[:3, :4]
    return C


@dataclass(frozen=True)
class FisherData:
    """Fisher information of the VO data (whitened, unit noise) for the first ``n_frames`` frames.

    ``info`` (P, P) over ``N_STATIC + N_INIT + 6 grid.count`` columns (module docstring) with
    ``grid`` the knots that act on those frames; ``t_frames`` (n_frames,) [s]."""

    info: np.ndarray
    grid: BaseGrid
    t_frames: np.ndarray


def _intervals(jac: StepJacobians, grid: BaseGrid, n_s: int, n_int: int):
    """Composed maps over each frame interval: ``Psi`` (n_int, 13, 13), ``G`` (n_int, 13, 6 n_act)
    (effect of the interval's local controls ``k_lo .. k_lo + n_act``) and ``k_lo`` (n_int,)."""
    h = jac.h
    j_all = np.arange(n_int * n_s).reshape(n_int, n_s)
    tau = jac.t[j_all][..., None] + np.array([0.0, 0.5 * h, h])  # (n_int, n_s, 3)
    s_all, W_all, dW_all = bspline_weights(grid, tau.reshape(-1))
    s_all = s_all.reshape(n_int, n_s, 3)
    k_lo = s_all.min(axis=(1, 2))
    n_act = min(grid.count, int((s_all.max(axis=(1, 2)) - k_lo).max()) + grid.order)
    k_lo = np.minimum(k_lo, grid.count - n_act)
    W_all, dW_all = W_all.reshape(n_int, n_s, 3, grid.order), dW_all.reshape(n_int, n_s, 3, grid.order)
    Psi = np.broadcast_to(np.eye(13), (n_int, 13, 13)).copy()
    G = np.zeros((n_int, 13, n_act, 6))
    rows = np.arange(n_int)[:, None, None]
    stage = np.arange(3)[None, :, None]
    for l in range(n_s):
        j = j_all[:, l]
        Ph, Ga = jac.Phi[j], jac.Gamma[j]  # (n_int, 13, 13), (n_int, 13, 3, 12)
        Psi = Ph @ Psi
        G = np.einsum("nij,njac->niac", Ph, G)
        col = s_all[:, l, :, None] - k_lo[:, None, None] + np.arange(grid.order)[None, None, :]  # (n_int, 3, k)
        Wl = np.zeros((n_int, 3, n_act))
        dWl = np.zeros((n_int, 3, n_act))
        np.add.at(Wl, (rows, stage, col), W_all[:, l])
        np.add.at(dWl, (rows, stage, col), dW_all[:, l])
        G += np.einsum("nisc,nsa->niac", Ga[..., :6], Wl) + np.einsum("nisc,nsa->niac", Ga[..., 6:], dWl)
    return Psi, G.reshape(n_int, 13, n_act * 6), k_lo, n_act


def _frame_sensitivities(jac: StepJacobians, r_c: np.ndarray, n_s: int, n_frames: int, grid: BaseGrid):
    """Yield ``(m, state, H, used)`` for each frame ``m``: ``H`` (6, used) the camera pose change
    ``[dtheta_c; dp_w_c]`` per unit of the first ``used`` physics columns (``x0``, then controls)."""
    n_int = n_frames - 1
    Psi, G, k_lo, n_act = _intervals(jac, grid, n_s, n_int) if n_int > 0 else (None, None, None, 0)
    S = np.zeros((13, N_INIT + 6 * grid.count))
    S[:, :N_INIT] = init_map(jac.states[0])
    used = N_INIT
    for m in range(n_frames):
        x = jac.states[m * n_s]
        yield m, x, pose_map(x, r_c) @ S[:, :used], used
        if m < n_int:
            S = Psi[m] @ S
            a = N_INIT + 6 * int(k_lo[m])
            S[:, a: a + 6 * n_act] += G[m]
            used = max(used, a + 6 * n_act)


def _check_frames(jac: StepJacobians, n_s: int, n_frames: int) -> np.ndarray:
    if n_frames < 2 or (n_frames - 1) * n_s > len(jac.Phi):
        raise ValueError(f"{n_frames} frames every {n_s} steps need {(n_frames - 1) * n_s} linearised steps, "
                         f"have {len(jac.Phi)}")
    return jac.t[0] + jac.h * n_s * np.arange(n_frames)


def pose_sensitivities(jac: StepJacobians, r_c: np.ndarray, n_s: int, n_frames: int,
                       knot_dt: float, order: int = 4) -> tuple[np.ndarray, BaseGrid]:
    """``dT_w_c / d(x0, c)``: (n_frames, 6, N_INIT + 6 count) camera pose changes ``[dtheta_c (body,
    rad); dp_w_c (m)]`` per unit initial state and base control (module docstring), and the grid
    (knots every ``knot_dt`` [s], spline ``order``)."""
    t_frames = _check_frames(jac, n_s, n_frames)
    grid = BaseGrid.covering(float(t_frames[-1]), knot_dt, float(jac.t[0]), order)
    out = np.zeros((n_frames, 6, N_INIT + 6 * grid.count))
    for m, _, H, used in _frame_sensitivities(jac, r_c, n_s, n_frames, grid):
        out[m, :, :used] = H
    return out, grid


def fisher_information(jac: StepJacobians, r_c: np.ndarray, n_s: int, n_frames: int, knot_dt: float,
                       sigma_rot: float, sigma_pos: float, snapshots: tuple[int, ...] = (),
                       block: int = 96, order: int = 4) -> dict[int, FisherData]:
    """Fisher information ``J^T J`` (whitened) of frames ``0, n_s, 2 n_s, ...`` (``n_frames``) of ``jac``.

    ``r_c`` optical centre in the COM frame [m]; ``knot_dt`` base knot spacing [s] (spline ``order``); VO noise
    ``sigma_rot`` [rad] and ``sigma_pos`` [m] per axis. Returns ``{k: FisherData}`` for the first
    ``k`` frames, ``k`` in ``snapshots`` and ``n_frames``.
    """
    t_frames = _check_frames(jac, n_s, n_frames)
    grid = BaseGrid.covering(float(t_frames[-1]), knot_dt, float(jac.t[0]), order)
    P = N_STATIC + N_INIT + 6 * grid.count
    info = np.zeros((P, P))
    buf = np.zeros((6 * block, P))
    nb = 0
    out: dict[int, FisherData] = {}
    wanted = sorted(set(int(k) for k in snapshots if 1 < k < n_frames) | {n_frames})
    for m, x, H, used in _frame_sensitivities(jac, r_c, n_s, n_frames, grid):
        R_w_c = quat_xyzw_to_R(x[None, :4])[0]
        p_w_c = x[4:7] + R_w_c @ r_c
        rows = buf[6 * nb: 6 * nb + 6]
        rows[:3, 1:4] = R_w_c.T
        rows[3:, 0] = -p_w_c
        rows[3:, 1:4] = -hat(p_w_c)
        rows[3:, 4:7] = np.eye(3)
        rows[:, N_STATIC: N_STATIC + used] = H
        rows[:3] /= sigma_rot
        rows[3:] /= sigma_pos
        nb += 1
        if nb == block or (m + 1) in wanted or m == n_frames - 1:
            width = N_STATIC + used
            Jb = buf[: 6 * nb, :width]
            info[:width, :width] += Jb.T @ Jb
            buf[: 6 * nb] = 0.0
            nb = 0
        if (m + 1) in wanted:
            count = BaseGrid.covering(float(t_frames[m]), knot_dt, float(jac.t[0]), order).count
            w = N_STATIC + N_INIT + 6 * count
            out[m + 1] = FisherData(info[:w, :w].copy(), BaseGrid(grid.t0, grid.dt, count, order),
                                    t_frames[: m + 1].copy())
    return out


class PerturbedBase:
    """``base`` (anything with ``evaluate(t) -> BaseState``) perturbed by the B-spline ``d(t) = sum_k B_k(t)
    c_k`` of ``controls`` (count, 6) on ``grid`` (:func:`springgraph.planning.tangent.perturb_base`):
    the base the columns ``c_k`` stand for, for :func:`springgraph.simulator.simulate_camera`."""

    def __init__(self, base: Any, grid: BaseGrid, controls: np.ndarray) -> None:
        self.base, self.grid = base, grid
        self.controls = np.asarray(controls, float).reshape(grid.count, 6)

    def evaluate(self, t: np.ndarray) -> BaseState:
        t = np.atleast_1d(np.asarray(t, float))
        s, B, dB = bspline_weights(self.grid, t)
        idx = s[:, None] + np.arange(self.grid.order)[None, :]
        c = self.controls[idx]  # (N, k, 6)
        d = np.concatenate([np.einsum("nk,nkc->nc", B, c), np.einsum("nk,nkc->nc", dB, c)], 1)
        return perturb_base(self.base.evaluate(t), d)
