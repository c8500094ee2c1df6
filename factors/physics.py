"""The physics factor: the spring model's specific force against the VO camera's acceleration.

Seed residual (docs/estimator.md), for a sample time ``t_i``::

    r_i = blockdiag(R_w_c, R_w_c) N(T_w_b(t_i)^-1 T_w_c(t_i)) + g6 - [s R_w_vo a_vo(t_i); R_w_vo alpha_vo(t_i)]

with ``g6 = [g_w; 0]``, ``g_w`` = :data:`springgraph.constants.G_W` (``[0, 0, -9.81]`` m/s^2) and ``N(D) = [f_c; alpha_c]``,
``f_c = R_w_c^T (a_w_c - g_w)``. So the first block is
``a_w_c(model) - a_w_c(VO)`` [m/s^2] and the second
``R_w_c (alpha_c(model) - alpha_c(VO))`` [rad/s^2], both in the world frame.

Frames and variables:

- base ``T_w_b(t)``: SO(3) x R^3 cumulative spline over the control poses
  ``T_w_bk = A_k(s, R_w_vo) B(k)``, knots ``t0_b + k dt_b``. ``B(k)`` (Pose3,
  metres) is the k-th control *relative to an anchor* ``A_k = [R_w_vo R_vo_a,
  s R_w_vo p_vo_a]``, the VO camera spline's pose at the knot's centre time
  scaled into the world. This change of variables keeps the base attached to
  the camera when ``s`` or ``R_w_vo`` change (``B(k)`` is roughly the inverse
  deflection); without it a scale step must move every base control by
  ``ds * |p|`` in concert, which LM cannot do on this very stiff problem;
- camera ``T_vo_c(t)``: spline in the VO frame (VO units), either a fixed fit to
  the VO poses (two-stage, the seed's formulation) or controls ``C(j)``
  (Pose3, VO frame) estimated jointly;
- scale ``s = exp(S(0))`` [m per VO unit] (``S(0)`` a 1-vector: log-scale keeps
  ``s > 0``); alignment ``R_w_vo = G(0)`` (Rot3);
- camera in the world: ``T_w_c = [R_w_vo R_vo_c, s R_w_vo p_vo_c]`` (the VO
  origin is the world origin: the world translation gauge);
- ``a_vo = d^2 p_vo_c / dt^2`` [VO units/s^2], ``alpha_vo = R_vo_c alpha_c``,
  ``alpha_c`` the camera spline's body angular acceleration [rad/s^2].

Damping-aware spring models (``model.uses_deformation_rate``, a viscous spring)
take ``N(D, xi_D)`` with the deformation rate ``xi_D = vee(D^-1 dD/dt)``
(:mod:`springgraph.deformation`) from the base spline's body rate and world
velocity and the camera spline's, ``v_w_c = s R_w_vo v_vo``; it is part of
the same torch function, so its Jacobians come from autograd as well.

Jacobians: the base spline is not differentiated by autograd. Its pose, rate and velocity at the
samples are a waist of the residual with closed-form derivatives (:mod:`springgraph.factors.base_chain`,
:mod:`springgraph.spline_jacobian`); reverse mode runs through the rest (deformation, spring model,
camera terms) and the batch chains the two (``TorchFactorBatch(jac_fn=...)``). The residual values are
those of the plain function ``fn``.
"""

from __future__ import annotations

import numpy as np
import torch

from springgraph import lie_torch as LT
from springgraph.constants import G_W
from springgraph.deformation import deformation_rt, deformation_twist_rt
from springgraph.factors.base_chain import base_waist
from springgraph.factors.batch import TorchFactorBatch, VarKind
from springgraph.lie import inv_T
from springgraph.models.operations import model_forward, model_jacobian, uses_rate
from springgraph.models.protocol import SpringModel
from springgraph.spline import segment_index
from springgraph.spline_torch import cumulative_basis, split_spline_eval

__all__ = ["compose_controls", "compose_controls_np", "relative_controls_np", "physics_batch_two_stage",
           "physics_batch_joint", "physics_terms", "deflection_whitening"]


def compose_controls(Bk: torch.Tensor, anchors: torch.Tensor, log_s: torch.Tensor, R_w_vo: torch.Tensor) -> torch.Tensor:
    """World base controls ``A_k B_k`` (..., k, 4, 4) from relative controls, VO anchors (..., k, 4, 4), ``log s`` (..., 1), ``R_w_vo``."""
    s = torch.exp(log_s)[..., None, :]  # (..., 1, 1)
    R = R_w_vo[..., None, :, :]
    A = LT.make_T(R @ anchors[..., :3, :3], s * (R @ anchors[..., :3, 3:])[..., 0])
    return A @ Bk


def compose_controls_np(Bk: np.ndarray, anchors: np.ndarray, scale: float, R_w_vo: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`compose_controls` for (K, 4, 4) controls."""
    A = np.tile(np.eye(4), (len(anchors), 1, 1))
    A[:, :3, :3] = R_w_vo @ anchors[:, :3, :3]
    A[:, :3, 3] = scale * anchors[:, :3, 3] @ R_w_vo.T
    return A @ Bk


def relative_controls_np(T_w_bk: np.ndarray, anchors: np.ndarray, scale: float, R_w_vo: np.ndarray) -> np.ndarray:
    """Inverse of :func:`compose_controls_np`: ``B_k = A_k^-1 T_w_bk``."""
    return inv_T(compose_controls_np(np.tile(np.eye(4), (len(anchors), 1, 1)), anchors, scale, R_w_vo)) @ T_w_bk


def _basis(u: np.ndarray, order: int, dt: float) -> torch.Tensor:
    """The samples' cumulative spline basis and its time derivatives, (N, 3, k) [1, 1/s, 1/s^2]
    (:func:`springgraph.spline_torch.cumulative_basis`): constant per sample, computed once per batch."""
    return torch.stack(cumulative_basis(torch.as_tensor(np.asarray(u, float)), order, dt), 1)


def _controls(X: list[torch.Tensor], anchors: torch.Tensor, log_s, R_w_vo,
              anchor_positions: bool = False) -> tuple[torch.Tensor, ...]:
    """World control rotations (N, k, 3, 3) and positions (N, k, 3) [m] of :func:`compose_controls`, composed
    as rotation and translation (``R_A R_B``, ``R_A p_B + p_A``) without the 4x4 matrices: fewer torch ops.
    ``anchor_positions``: also the anchors' world positions ``p_A = s R_w_vo p_vo_a`` (N, k, 3) [m]."""
    R_B, p_B = torch.stack(X, -3)[..., :3, :].split([3, 1], -1)
    s = torch.exp(log_s)[..., None, :]  # (N, 1, 1)
    R = R_w_vo[..., None, :, :]
    R_A = R @ anchors[..., :3, :3]
    p_A = s * (R @ anchors[..., :3, 3:])[..., 0]
    out = (R_A @ R_B, (R_A @ p_B)[..., 0] + p_A)
    return out + (p_A,) if anchor_positions else out


def _segment_representatives(seg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The first sample of each distinct value of ``seg`` (N,) (a base segment) and every sample's index into them."""
    uniq, inv = torch.unique(seg, return_inverse=True)
    first = torch.full((len(uniq),), len(seg), dtype=torch.long).scatter_reduce(0, inv, torch.arange(len(seg)), "amin")
    return first, inv


def _segment_controls(X: list[torch.Tensor], anchors: torch.Tensor, log_s, R_w_vo, seg: torch.Tensor | None,
                      anchor_positions: bool = False) -> tuple[torch.Tensor, ...]:
    """:func:`_controls`, computed once per base segment when ``seg`` (N,) is given and gathered back to the
    samples: the samples of a segment read the same controls, anchors, scale and alignment (a constant
    log-scale), so the same values with a fraction of the work (about 8 samples a segment at 30 Hz).
    Only for values: no gradient flows to the other samples' inputs."""
    if seg is None:
        return _controls(X, anchors, log_s, R_w_vo, anchor_positions)
    first, inv = _segment_representatives(seg)
    out = _controls([x[first] for x in X], anchors[first], log_s[first], R_w_vo[first], anchor_positions)
    return tuple(o[inv] for o in out)


def _base_spline(X: list[torch.Tensor], anchors: torch.Tensor, basis: torch.Tensor, dt: float, log_s: torch.Tensor,
                 R_w_vo: torch.Tensor, waist: dict | None,
                 seg: torch.Tensor | None = None) -> tuple[tuple[torch.Tensor, ...], list]:
    """Base pose, body rate [rad/s] and world velocity [m/s] at the samples from the relative controls ``X``.

    ``waist`` None: differentiable through the spline (autograd). Otherwise the tangent columns
    (``scale_cols``, ``rot_col``, ``D``; the base slots first) for :func:`springgraph.factors.base_chain.base_waist`:
    the spline's value attached to a tangent leaf, returned with its analytic Jacobian as ``[(z, C)]``.
    ``seg`` (N,): each sample's base segment, when the samples of a segment share the log-scale: the world
    controls are then composed once per segment wherever no gradient is taken through them
    (:func:`_segment_controls`).
    """
    k = len(X)
    if waist is None:
        grad = torch.is_grad_enabled() and any(x.requires_grad for x in list(X) + [log_s, R_w_vo])
        R_c, p_c = _segment_controls(X, anchors, log_s, R_w_vo, None if grad else seg)
        R_w_b, p_w_b, omega_b, _, v_w_b, _ = split_spline_eval(R_c, p_c, None, dt, k, basis.unbind(1),
                                                               angular_acceleration=False)
        return (R_w_b, p_w_b, omega_b, v_w_b), []
    with torch.no_grad():
        R_c, p_c, p_A = _segment_controls([x.detach() for x in X], anchors, log_s.detach(), R_w_vo.detach(), seg,
                                          True)
    outs, z, C = base_waist(R_c, p_c, p_A, basis, R_w_vo.detach(), **waist)
    return outs, [(z, C)]


def physics_terms(
    model: SpringModel,
    R_w_b: torch.Tensor, p_w_b: torch.Tensor,
    R_vo_c: torch.Tensor, p_vo_c: torch.Tensor, alpha_c: torch.Tensor, a_vo: torch.Tensor,
    log_s: torch.Tensor, R_w_vo: torch.Tensor,
    rates: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    drift: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """The seed residual (N, 6) from base pose, camera-spline quantities, log-scale and ``R_w_vo``.

    Units: rows 0-2 m/s^2, rows 3-5 rad/s^2, world frame (module docstring).
    ``rates = (omega_b, v_w_b, omega_c, v_vo)`` (body rad/s, world m/s, body rad/s,
    VO units/s) for damping-aware models. ``drift = (dlog_s/dt (N, 1) [1/s], v_vo (N, 3) [VO units/s])``
    for a time-varying scale (docs/estimator.md, E18): the camera's world acceleration is then
    ``d(s R_w_vo v_vo)/dt = s R_w_vo (a_vo + dlog_s/dt v_vo)``.
    """
    s = torch.exp(log_s)  # (N, 1)
    R_w_c = R_w_vo @ R_vo_c
    rate = uses_rate(model)
    if rate and rates is None:
        raise ValueError("a damping-aware spring model needs the base and camera velocities")
    if drift is not None:
        a_vo = a_vo + drift[0] * drift[1]
    # VO-frame vectors into the world, scaled, in one product: p_w_c, a_w_c(VO)[, v_w_c]
    cols = [p_vo_c, a_vo] + ([rates[3]] if rate else [])
    world = (s[..., None] * (R_w_vo @ torch.stack(cols, -1))).unbind(-1)
    p_w_c, a_vo_w = world[0], world[1]
    R_D, t_D = deformation_rt(R_w_b, p_w_b, R_w_c, p_w_c)
    D = LT.make_T(R_D, t_D)
    xi_D = None
    if rate:
        omega_b, v_w_b, omega_c, _ = rates
        xi_D = deformation_twist_rt(R_D, t_D, R_w_c, omega_b, v_w_b, omega_c, world[2])
    f_c, alpha_model = model_forward(model, D, xi_D).split(3, -1)
    g = torch.tensor(G_W, dtype=torch.float64)
    a_model, r_ang = (R_w_c @ torch.stack([f_c, alpha_model - alpha_c], -1)).unbind(-1)
    a_model = a_model + g
    return torch.cat([a_model - a_vo_w, r_ang], -1)


def physics_batch_two_stage(
    model: SpringModel,
    t: np.ndarray,
    base_t0: float, base_dt: float, base_keys: np.ndarray, anchors: np.ndarray,
    camera_sample,
    scale_key: int, rot_key: int,
    order: int = 4,
    group: str = "run",
    whiten: np.ndarray | None = None,
    scale_knots: tuple[np.ndarray, float, float] | None = None,
) -> TorchFactorBatch:
    """Physics residuals at times ``t`` (N,) [s] with the camera spline fixed (two-stage).

    ``whiten`` (N, 6, 6): optional fixed per-sample matrices ``W_i`` applied to the
    residual (``W_i r_i``; see :func:`deflection_whitening`), then use unit noise.

    ``scale_knots = (keys (M,), t0, dt)``: a time-varying log-scale, piecewise linear over the
    knots ``t0 + j dt`` (E18); ``scale_key`` is then unused and the slots are ``B(i..i+k-1),
    S(j), G(0), S(j+1)``: ``log s(t) = (1 - w) S(j) + w S(j+1)``, ``w = (t - t0) / dt - j``.

    ``camera_sample``: a :class:`springgraph.spline.PoseSplineSample` of the VO-fitted
    camera spline at ``t`` (``T_w_x`` read as ``T_vo_c``, ``alpha_x`` body, ``a_w`` in
    VO units/s^2). ``base_keys``: (K_b,) keys ``B(k)``. Slots: ``B(i..i+k-1), S(0), G(0)``. ``anchors`` (K_b, 4, 4): VO-frame anchor poses of the controls.
    """
    K = len(base_keys)
    t = np.asarray(t, float)
    n = len(t)
    i, u = segment_index(t, base_t0, base_dt, K, order)
    if scale_knots is None:
        s_keys = np.full((n, 1), scale_key)
    else:
        sk, s_t0, s_dt = np.asarray(scale_knots[0]), float(scale_knots[1]), float(scale_knots[2])
        x = (t - s_t0) / s_dt
        j = np.clip(np.floor(x).astype(int), 0, len(sk) - 2)
        s_w = x - j
        s_keys = sk[j][:, None]
    keys = np.concatenate([np.asarray(base_keys)[i[:, None] + np.arange(order)],
                           s_keys, np.full((n, 1), rot_key)], 1)
    T = camera_sample.T_w_x
    data = dict(basis=_basis(u, order, base_dt), R_vo_c=T[:, :3, :3], p_vo_c=T[:, :3, 3],
                alpha_c=camera_sample.alpha_x, a_vo=camera_sample.a_w,
                anc=np.asarray(anchors)[i[:, None] + np.arange(order)], seg=np.asarray(i, np.int64))
    rate = uses_rate(model)
    if rate or scale_knots is not None:
        data.update(omega_c=camera_sample.omega_x, v_vo=camera_sample.v_w)
    if scale_knots is not None:
        keys = np.concatenate([keys, sk[j + 1][:, None]], 1)
        data["s_w"] = s_w[:, None]
    if whiten is not None:
        data["W"] = np.asarray(whiten, float).reshape(len(t), 6, 6)

    D = 6 * order + 4 + (1 if scale_knots is not None else 0)

    def residual(X, d, jac: bool):
        log_s, drift = X[order], None
        scale_cols: list = [(6 * order, 1.0)]
        if "s_w" in d:  # E18: piecewise-linear log-scale between S(j) and S(j+1)
            log_s = (1.0 - d["s_w"]) * X[order] + d["s_w"] * X[order + 2]
            drift = ((X[order + 2] - X[order]) / s_dt, d["v_vo"])
            scale_cols = [(6 * order, 1.0 - d["s_w"]), (6 * order + 4, d["s_w"])]
        waist = dict(scale_cols=scale_cols, rot_col=6 * order + 1, D=D)
        (R_w_b, p_w_b, omega_b, v_w_b), chains = _base_spline(X[:order], d["anc"], d["basis"], base_dt, log_s,
                                                              X[order + 1], waist if jac else None,
                                                              None if "s_w" in d else d["seg"])
        rates = (omega_b, v_w_b, d["omega_c"], d["v_vo"]) if rate else None
        r = physics_terms(model, R_w_b, p_w_b, d["R_vo_c"], d["p_vo_c"], d["alpha_c"], d["a_vo"],
                          log_s, X[order + 1], rates, drift)
        if "W" in d:
            r = (d["W"] @ r[..., None])[..., 0]
        return r, chains

    def fn(X, d):
        return residual(X, d, False)[0]

    def jac_fn(X, d):
        return residual(X, d, True)

    kinds = [VarKind.POSE3] * order + [VarKind.VECTOR, VarKind.ROT3] + ([VarKind.VECTOR] if scale_knots is not None else [])
    return TorchFactorBatch(fn, kinds, keys, data, 6, group=group, jac_fn=jac_fn)


def deflection_whitening(model: SpringModel, D: np.ndarray, R_w_c: np.ndarray, sigma_D: tuple[float, float],
                         sigma_y: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample whitening ``W_i`` (N, 6, 6) of the physics residual, and ``Sigma_i`` (N, 6, 6).

    ``Sigma_i = Rb (J_i Sigma_D J_i^T + diag(sl^2 I3, sa^2 I3)) Rb^T`` with
    ``J_i = dN(D_i Exp(delta))/d delta`` (tangent ``[omega, v]``), ``Rb =
    blockdiag(R_w_c, R_w_c)``, ``Sigma_D = diag(sr^2 I3, st^2 I3)``:
    ``sigma_D = (sr rad, st m)`` is the deflection / base-misfit uncertainty, ``sigma_y
    = (sl m/s^2, sa rad/s^2)`` the model / acceleration noise. A stiff direction of
    the spring turns a sub-millimetre base misfit into a large force; this noise
    model expresses such residuals in deflection units instead. ``W_i = L_i^-1``
    with ``L_i L_i^T = Sigma_i`` so ``|W_i r_i|^2 = r_i^T Sigma_i^-1 r_i``.
    """
    J = model_jacobian(model, torch.as_tensor(np.asarray(D, float)))  # (N, 6, 6)
    sd = np.array([sigma_D[0]] * 3 + [sigma_D[1]] * 3) ** 2
    sy = np.array([sigma_y[0]] * 3 + [sigma_y[1]] * 3) ** 2
    Sc = np.einsum("nij,j,nkj->nik", J, sd, J) + np.diag(sy)
    Rb = np.zeros((len(D), 6, 6))
    Rb[:, :3, :3] = R_w_c
    Rb[:, 3:, 3:] = R_w_c
    L = np.linalg.cholesky(Sc)
    W = np.linalg.solve(L, np.swapaxes(Rb, -1, -2))
    Sigma = Rb @ Sc @ np.swapaxes(Rb, -1, -2)
    return W, Sigma


def physics_batch_joint(
    model: SpringModel,
    t: np.ndarray,
    base_t0: float, base_dt: float, base_keys: np.ndarray, anchors: np.ndarray,
    cam_t0: float, cam_dt: float, cam_keys: np.ndarray,
    scale_key: int, rot_key: int,
    order: int = 4,
    group: str = "run",
    camera_order: int | None = None,
) -> TorchFactorBatch:
    """Physics residuals at ``t`` (N,) [s] with camera controls ``C(j)`` as variables (joint variant).

    ``order``: base spline order ``k``; ``camera_order`` (default ``order``): camera spline order ``kc``.
    Slots: ``B(i..i+k-1), C(j..j+kc-1), S(0), G(0)``.
    """
    kc = order if camera_order is None else int(camera_order)
    t = np.asarray(t, float)
    ib, ub = segment_index(t, base_t0, base_dt, len(base_keys), order)
    ic, uc = segment_index(t, cam_t0, cam_dt, len(cam_keys), kc)
    n = len(t)
    keys = np.concatenate([np.asarray(base_keys)[ib[:, None] + np.arange(order)],
                           np.asarray(cam_keys)[ic[:, None] + np.arange(kc)],
                           np.full((n, 1), scale_key), np.full((n, 1), rot_key)], 1)

    ns, nr = order + kc, order + kc + 1  # slots of S(0), G(0)
    waist = dict(scale_cols=[(6 * ns, 1.0)], rot_col=6 * ns + 1, D=6 * ns + 4)

    def residual(X, d, jac: bool):
        (R_w_b, p_w_b, omega_b, v_w_b), chains = _base_spline(X[:order], d["anc"], d["basis_b"], base_dt, X[ns], X[nr],
                                                              waist if jac else None, d["seg"])
        Rc, pc = torch.stack(X[order: order + kc], -3)[..., :3, :].split([3, 1], -1)
        R_vo_c, p_vo_c, omega_c, alpha_c, v_vo, a_vo = split_spline_eval(Rc, pc[..., 0], None, cam_dt, kc,
                                                                         d["basis_c"].unbind(1))
        r = physics_terms(model, R_w_b, p_w_b, R_vo_c, p_vo_c, alpha_c, a_vo,
                          X[ns], X[nr], (omega_b, v_w_b, omega_c, v_vo))
        return r, chains

    def fn(X, d):
        return residual(X, d, False)[0]

    def jac_fn(X, d):
        return residual(X, d, True)

    kinds = [VarKind.POSE3] * (order + kc) + [VarKind.VECTOR, VarKind.ROT3]
    anc = np.asarray(anchors)[ib[:, None] + np.arange(order)]
    data = dict(basis_b=_basis(ub, order, base_dt), basis_c=_basis(uc, kc, cam_dt), anc=anc,
                seg=np.asarray(ib, np.int64))
    return TorchFactorBatch(fn, kinds, keys, data, 6, group=group, jac_fn=jac_fn)
