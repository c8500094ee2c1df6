"""Grey-box rig model: the simulator's physics with identifiable parameters, fitted by equation error.

The physics is :func:`springgraph.physics.camera_accelerations`
(docs/physics.md), never a copy: this module only maps a parameter vector ``x`` to a
:class:`springgraph.physics.Physics` and compares predicted with measured
camera outputs.

Parameters (mass ``m`` and inertia ``J`` stay at the rig's values, so the
stiffness parameters are effectively mass-normalised ``K/m``, ``K/J``):

- ``k_rx, k_ry, k_rz, [k_tx, k_ty,] k_tz`` (4 or 6): log stiffness scale per deflection axis,
  ``K6 = D K6_rig D``, ``D = diag(exp(k / 2))`` (keeps K6 SPD and the spring's
  translation-tilt coupling ratio). The lateral translation axes (``k_tx, k_ty``)
  are fitted only when the model keeps the lateral tip-force subspace in the
  metric (``lateral=True``; ``None`` decides by :func:`lateral_is_soft`; default
  ``False``, the projection: keeping the subspace inflates the alpha residual
  scale, which down-weights every angular channel, and under narrow-band motion
  a free lateral scale can drive K6 indefinite). For a laterally stiff spring (the old short beam,
  ~1000 N/m) the predicted lateral force is dominated by mocap noise in the
  deflection (``K_lat sigma_p / m`` ~0.3 m/s^2 at 50 um, far above the measured
  force noise): that 2-D output subspace is then left out of the metric
  (:class:`Metric`) and the lateral stiffness stays at the rig's value (a free
  scale would run off to zero). For the coil spring (30-36 N/m) the same noise
  is ~0.01 m/s^2, the lateral force carries the swing dynamics, and dropping
  it both wastes information and biases parameters that act through it,
- ``e0_rx, e0_ry, e0_rz, e0_tx, e0_ty`` (5): rest-deformation correction [rad, m]
  (the axial rest length stays the rig's geometry: see :mod:`.effects`, preload),
- the parameters of every effect in the model (:data:`.effects.LIBRARY`).

Equation error on the fit grid of each :class:`~.data.RecordingKinematics`::

    r(t) = LP[y_meas](t + tau) - LP[y_pred(x; T_w_b(t), T_w_c(t + tau), twists)]      (N, 6)

``LP`` the same zero-phase low-pass on both sides; ``tau`` the time offset.
Residuals are whitened with a fixed 6x6 covariance ``Sigma`` (generalised least
squares): the stiff lateral spring directions turn mocap noise in the
deflection into large but strongly correlated force/torque noise, which
``Sigma`` down-weights.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from springgraph.discovery.data import RecordingKinematics, lowpass
from springgraph.discovery.effects import spec
from springgraph.errors import ConfigError
from springgraph.lie import make_T
from springgraph.physics import Physics, camera_accelerations, resolve_effects, rig_modes, state_from_pose
from springgraph.rig import Rig
from springgraph.simulator import CameraSim, simulate_camera

BASE_PARAMS: tuple[str, ...] = ("k_rx", "k_ry", "k_rz", "k_tz", "e0_rx", "e0_ry", "e0_rz", "e0_tx", "e0_ty")
BASE_UNITS: tuple[str, ...] = ("log",) * 4 + ("rad",) * 3 + ("m",) * 2
BASE_SCALES: tuple[float, ...] = (0.05,) * 4 + (3e-3,) * 3 + (3e-4,) * 2
#: base parameters when the lateral stiffness is fitted too (laterally soft spring)
BASE_PARAMS_LATERAL: tuple[str, ...] = ("k_rx", "k_ry", "k_rz", "k_tx", "k_ty", "k_tz",
                                        "e0_rx", "e0_ry", "e0_rz", "e0_tx", "e0_ty")
BASE_SCALES_LATERAL: tuple[float, ...] = (0.05,) * 6 + (3e-3,) * 3 + (3e-4,) * 2
_K_AXES = (0, 1, 2, 5)  # deflection axes whose stiffness scale is fitted (rot x, y, z; axial)
_K_AXES_LATERAL = (0, 1, 2, 3, 4, 5)
#: lateral tip stiffness (N/m) above which the lateral force subspace is left out of the metric (``lateral=None``):
#: at 200 N/m, 50 um of mocap noise in the deflection is ~0.07 m/s^2 of predicted specific force on a 0.15 kg
#: camera, the size of the measured-force residual; the coil rig (30-36 N/m) is far below, the old beam (~1000) far above.
LATERAL_SOFT_MAX = 200.0
#: weak Gaussian prior on every log stiffness scale ``k_*`` (sigma, log units), centred on the rig's value
#: (``k = 0``). Rule: a stiffness axis the motion does not excite (e.g. the rotation axes under a vertical-only
#: drive) has a Jacobian column made of mocap noise alone (``K e_noise``, no signal): equation error then pulls
#: its scale towards zero stiffness without bound (errors in variables) and the unpenalised fit ran off to
#: ``exp`` overflow / a singular K6. The prior adds ``(k / K_PRIOR_SIGMA)^2`` to the LM cost and
#: ``1 / K_PRIOR_SIGMA^2`` to the information of each ``k``: an excited axis carries ~1e5-1e7 times more
#: information (data sigma ~1e-3 .. 1e-4 in log), so its estimate is unchanged; an unexcited one stays within
#: ~a prior sigma of the rig's stiffness (+-40 %, the tolerance of a datasheet/static-deflection stiffness).
K_PRIOR_SIGMA = 0.35


def lateral_is_soft(rig: Rig) -> bool:
    """True when the rig's lateral tip stiffness ``max(K6[3,3], K6[4,4])`` is below :data:`LATERAL_SOFT_MAX`."""
    return bool(max(rig.K6[3, 3], rig.K6[4, 4]) < LATERAL_SOFT_MAX)
#: parameters bounded below by zero (dissipation cannot be negative; the simulator drops it at <= 0)
NONNEGATIVE = {"beta", "mu", "c"}


def present_effects(rig: Rig) -> tuple[str, ...]:
    """Effects already in ``rig``: its ``effects`` plus ``damping`` (beta > 0) and ``cubic_stiffness`` (cubic > 0)."""
    out = []
    if rig.beta > 0 or "damping" in rig.effects:
        out.append("damping")
    if rig.cubic > 0 or "cubic_stiffness" in rig.effects:
        out.append("cubic_stiffness")
    out += [k for k in rig.effects if k not in out]
    return tuple(out)


@dataclass
class GreyBoxModel:
    """Parametrised rig: nominal ``rig`` plus ``effects`` (names); ``x0`` starts at the rig's own values."""

    rig: Rig
    effects: tuple[str, ...] = ()
    lateral: bool | None = False
    names: tuple[str, ...] = field(init=False)
    scales: np.ndarray = field(init=False)
    x0: np.ndarray = field(init=False)
    #: derived in ``__post_init__``: nominal physics, fitted stiffness axes, base-parameter count, prior precision
    _phys0: Physics = field(init=False, repr=False, compare=False)
    k_axes: tuple[int, ...] = field(init=False, repr=False, compare=False)
    n_k: int = field(init=False, repr=False, compare=False)
    n_base: int = field(init=False, repr=False, compare=False)
    prior_prec: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        present = present_effects(self.rig)
        self.effects = tuple(dict.fromkeys(list(present) + list(self.effects)))
        for e in self.effects:
            spec(e)
        phys = resolve_effects(self.rig)
        self._phys0 = phys
        if self.lateral is None:
            self.lateral = lateral_is_soft(self.rig)
        self.k_axes = _K_AXES_LATERAL if self.lateral else _K_AXES
        self.n_k = len(self.k_axes)
        base_names, base_scales = (BASE_PARAMS_LATERAL, BASE_SCALES_LATERAL) if self.lateral else (BASE_PARAMS, BASE_SCALES)
        self.n_base = len(base_names)
        names, scales, x0 = list(base_names), list(base_scales), [0.0] * len(base_names)
        start = {
            "beta": phys.beta, "kappa": phys.cubic, "rho": float(self.rig.effects.get("coupling", 0.0)),
            "r_x": phys.r_c[0], "r_y": phys.r_c[1], "r_z": phys.r_c[2], "tau": phys.time_offset,
            "mu": phys.coulomb, "c": phys.air_drag, "P": phys.preload,
        }
        for e in self.effects:
            s = spec(e)
            names += s.params
            scales += s.scales
            x0 += [float(start[p]) for p in s.params]
        self.names = tuple(names)
        self.scales = np.asarray(scales, dtype=float)
        self.x0 = np.asarray(x0, dtype=float)
        # prior precision per parameter (1 / sigma^2 in x units; 0 = no prior): the stiffness scales only
        self.prior_prec = np.zeros(len(self.names))
        self.prior_prec[:self.n_k] = 1.0 / K_PRIOR_SIGMA**2

    # ------------------------------------------------------------------ mapping
    def index(self, name: str) -> int:
        return self.names.index(name)

    def effect_slice(self, effect: str) -> slice:
        """Indices of ``effect``'s parameters in ``x``."""
        p = spec(effect).params
        i = self.index(p[0])
        return slice(i, i + len(p))

    def value(self, x: np.ndarray, name: str, default: float = 0.0) -> float:
        return float(x[self.index(name)]) if name in self.names else default

    def stiffness(self, x: np.ndarray) -> np.ndarray:
        """``D K6_rig D`` (without the coupling effect) (6, 6)."""
        k = np.zeros(6)
        k[list(self.k_axes)] = np.asarray(x[:self.n_k], dtype=float)
        d = np.exp(0.5 * k)
        K = d[:, None] * self.rig.K6 * d[None, :]
        return 0.5 * (K + K.T)

    def physics(self, x: np.ndarray) -> Physics:
        """Simulator parameters for ``x``."""
        x = np.asarray(x, dtype=float)
        K = self.stiffness(x)
        if "coupling" in self.effects:
            k = self.value(x, "rho") * np.sqrt(K[2, 2] * K[5, 5])
            K[2, 5] += k
            K[5, 2] += k
        e0 = self.rig.e0 + np.concatenate([x[self.n_k:self.n_k + 5], [0.0]])
        p = self._phys0
        r_c = np.array([self.value(x, n) for n in ("r_x", "r_y", "r_z")]) if "com_offset" in self.effects else np.zeros(3)
        return Physics(
            mass=p.mass, J=p.J, T_b_root=p.T_b_root, T_k_tip=p.T_k_tip, e0=e0, K6=K,
            beta=self.value(x, "beta") if "damping" in self.effects else 0.0,
            cubic=self.value(x, "kappa") if "cubic_stiffness" in self.effects else 0.0,
            preload=self.value(x, "P"), coulomb=self.value(x, "mu"), air_drag=self.value(x, "c"),
            r_c=r_c, time_offset=self.value(x, "tau"), g_w=p.g_w,
        )

    def extend(self, effect: str) -> "GreyBoxModel":
        """Same rig with ``effect`` added (its parameters start at 0)."""
        return GreyBoxModel(self.rig, self.effects + (effect,), self.lateral)

    def lift(self, x: np.ndarray, other: "GreyBoxModel") -> np.ndarray:
        """``x`` of this model expressed in ``other`` (a superset model); new parameters at ``other.x0``."""
        out = other.x0.copy()
        for i, n in enumerate(self.names):
            out[other.index(n)] = x[i]
        return out

    # --------------------------------------------------------------- prediction
    def predict(self, rec: RecordingKinematics, x: np.ndarray, phys: Physics | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(y_meas, y_pred)`` (N, 6) band-limited on ``rec``'s grid, time offset applied to the camera stream."""
        phys = self.physics(x) if phys is None else phys
        tau = phys.time_offset
        cam = rec.camera_at(tau)
        b = rec.base
        f, a = camera_accelerations(phys, b.T_w_x, b.omega_x, b.v_w, cam.T_w_x, cam.omega_x, cam.v_w)
        y = lowpass(np.concatenate([f, a], axis=1), rec.fs, rec.cfg.cutoff_hz, rec.cfg.filter_order)
        return rec.measured_at(tau), y

    def residuals(self, recs: Sequence[RecordingKinematics], x: np.ndarray) -> list[np.ndarray]:
        """Residuals (N_i, 6) per recording, edges trimmed, referred to the COM.

        ``r = y_meas - y_pred`` at the optical centre, then ``r_f += r_c x r_alpha``
        (``f_c = f_k + alpha x r_c + omega x (omega x r_c)``: the omega terms cancel),
        so the residual's noise structure does not depend on ``com_offset``.
        """
        phys = self.physics(x)
        out = []
        for rec in recs:
            ym, yp = self.predict(rec, x, phys)
            r = (ym - yp)[rec.mask]
            if np.any(phys.r_c):
                r[:, :3] += np.cross(phys.r_c, r[:, 3:])
            out.append(r)
        return out

    # ------------------------------------------------------------------ output
    def damping_ratio(self, x: np.ndarray, beta: float | None = None) -> float:
        """Simulator damping ratio ``zeta = beta omega_1 / 2`` (lowest undamped mode of the fitted rig, upright)."""
        beta = self.value(x, "beta") if beta is None else beta
        phys = self.physics(x)
        undamped = Physics(**{**phys.__dict__, "beta": 0.0, "coulomb": 0.0})
        try:
            w1 = 2 * np.pi * float(rig_modes(undamped)["freq_hz"][0])
        except (ConfigError, np.linalg.LinAlgError):  # fitted rig without equilibrium: use the nominal rig's mode
            nominal = Physics(**{**self._phys0.__dict__, "beta": 0.0, "coulomb": 0.0})
            w1 = 2 * np.pi * float(rig_modes(nominal)["freq_hz"][0])
        return 0.5 * beta * w1

    def effect_values(self, x: np.ndarray, cov: np.ndarray | None = None) -> dict[str, dict]:
        """Per effect: ``value`` and ``sigma`` in the simulator's units (damping as zeta, com_offset as 3-vector)."""
        out = {}
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0)) if cov is not None else np.zeros(len(x))
        for e in self.effects:
            sl = self.effect_slice(e)
            v, s = x[sl].copy(), sig[sl].copy()
            if e == "damping":
                k = self.damping_ratio(x, 1.0)
                v, s = v * k, s * k
            out[e] = {"value": v.tolist() if len(v) > 1 else float(v[0]),
                      "sigma": s.tolist() if len(s) > 1 else float(s[0]),
                      "fitted": dict(zip(spec(e).params, x[sl].tolist()))}
        return out

    def to_rig(self, x: np.ndarray, name: str | None = None, only: Sequence[str] | None = None) -> Rig:
        """The fitted rig (simulator/``load_rig`` compatible): K6 as a matrix, e0, and the effects.

        Effects the nominal rig held as fields (``beta``, ``cubic``) stay fields;
        other effects are written in ``effects`` (damping as zeta). ``only``
        restricts which non-present effects are written (default all).
        """
        present = present_effects(self.rig)
        K = self.stiffness(x)
        effects = dict(self.rig.effects)
        beta = self.value(x, "beta") if ("damping" in present and "damping" not in self.rig.effects) else 0.0
        cubic = self.value(x, "kappa") if ("cubic_stiffness" in present and "cubic_stiffness" not in self.rig.effects) else 0.0
        for e in self.effects:
            if e in present and e not in self.rig.effects and e in ("damping", "cubic_stiffness"):
                continue
            if only is not None and e not in present and e not in only:
                continue
            v = self.effect_values(x)[e]["value"]
            if e in NONNEGATIVE_EFFECTS:
                v = max(0.0, float(v))
            effects[e] = v
        return self.rig.replace(
            K6=K, e0=self.rig.e0 + np.concatenate([x[self.n_k:self.n_k + 5], [0.0]]), beta=max(beta, 0.0), cubic=max(cubic, 0.0),
            spring={"model": "matrix", "K6": K.tolist(), "fitted_by": "springgraph discover"},
            effects=effects, name=name or f"{self.rig.name}_discovered", source="",
        )


NONNEGATIVE_EFFECTS = {"damping", "coulomb_friction", "air_drag", "cubic_stiffness"}


def camera_state0(model: GreyBoxModel, x: np.ndarray, rec: RecordingKinematics) -> np.ndarray:
    """Integrator state (13,) of the COM at the recording's first camera stamp, from the measured camera spline."""
    phys = model.physics(x)
    lo, _ = rec.camera_spline.valid_range()
    s = rec.camera_spline.evaluate(np.array([max(rec.camera_traj.t[0], lo)]))
    r = phys.r_c
    T_w_k = s.T_w_x[0] @ make_T(np.eye(3), -r)
    v_w_k = s.v_w[0] - s.R_w_x[0] @ np.cross(s.omega_x[0], r)
    return state_from_pose(T_w_k, v_w_k, s.omega_x[0])


def forward_simulate(model: GreyBoxModel, x: np.ndarray, rec: RecordingKinematics,
                     seconds: float | None = None) -> CameraSim:
    """Camera simulated from the measured base motion (spline) with the fitted model (:func:`simulator.simulate_camera`).

    Starts at the first camera stamp from the measured camera state; returns the
    :class:`~springgraph.simulator.CameraSim` on a uniform grid from the first
    measured camera stamp at the median stamp interval (the first ``seconds`` s only, if given).
    """
    t_meas = rec.camera_traj.t
    dt = float(np.median(np.diff(t_meas)))  # file stamps carry rounding: simulate on a uniform grid
    n = len(t_meas) if seconds is None else int(min(len(t_meas), round(seconds / dt) + 1))
    t = t_meas[0] + dt * np.arange(n)
    phys = model.physics(x)
    lo, hi = rec.base_spline.valid_range()
    base = rec.base_spline

    def base_fn(tt):
        s = base.evaluate(np.clip(tt, lo, hi))
        return s.T_w_x, s.omega_x, s.v_w

    return simulate_camera(phys, base_fn, t, state0=camera_state0(model, x, rec))


def lateral_force_directions(model: GreyBoxModel) -> np.ndarray:
    """``G`` (6, 2): output ``[f_c; alpha_c]`` per newton of lateral tip force (tip x, y axes).

    ``f = R_k_tip F / m``, ``alpha = J^-1 (p_k_tip x R_k_tip F)``. The lateral spring
    directions of a stiff beam make the *predicted* lateral force dominated by mocap
    noise in the deflection (``K_lat sigma_p``, ~10x the measured-force noise);
    the fit and the gates then leave this 2-D output subspace out. A model with
    ``lateral=True`` (soft coil spring) keeps it: ``G`` is (6, 0).
    """
    if model.lateral:
        return np.zeros((6, 0))
    p = model._phys0
    R, t = p.T_k_tip[:3, :3], p.T_k_tip[:3, 3]
    Jinv = np.linalg.inv(p.J)
    G = np.zeros((6, 2))
    for j in range(2):
        F = R[:, j]
        G[:3, j] = F / p.mass
        G[3:, j] = Jinv @ np.cross(t, F)
    return G


@dataclass(frozen=True)
class Metric:
    """Output metric: channel scales ``sigma`` (6,) and the projection that drops the lateral-force subspace.

    ``L`` (6, 4): ``u = r @ L`` is the scaled residual with the lateral tip-force
    directions ``G`` removed (orthogonal complement of ``diag(1/sigma) G``);
    ``project(r)`` gives the residual in physical units with the best-fitting
    lateral-force component removed (oblique projection, same metric).
    """

    sigma: np.ndarray
    G: np.ndarray

    @property
    def L(self) -> np.ndarray:
        S = np.diag(1.0 / self.sigma)
        if self.G.shape[1] == 0:
            return S
        A = S @ self.G
        U, _, _ = np.linalg.svd(A, full_matrices=True)
        return S @ U[:, A.shape[1]:]

    def project(self, r: np.ndarray) -> np.ndarray:
        if self.G.shape[1] == 0:
            return np.asarray(r, dtype=float)
        S = np.diag(1.0 / self.sigma)
        A = S @ self.G
        c = (r @ S) @ np.linalg.pinv(A).T
        return r - c @ self.G.T


def make_metric(model: GreyBoxModel, residuals: Sequence[np.ndarray] | None = None,
                sigma_f: float = 0.05, sigma_alpha: float = 0.5) -> Metric:
    """Metric with per-group scales from ``residuals`` (projected RMS of f and alpha) or the given defaults."""
    G = lateral_force_directions(model)
    m = Metric(np.array([sigma_f] * 3 + [sigma_alpha] * 3), G)
    if residuals is not None:
        R = m.project(np.concatenate(list(residuals), axis=0))
        sf = float(np.sqrt(np.mean(R[:, :3] ** 2)))
        sa = float(np.sqrt(np.mean(R[:, 3:] ** 2)))
        m = Metric(np.array([max(sf, 1e-6)] * 3 + [max(sa, 1e-6)] * 3), G)
    return m


def sample_loss(residuals: Sequence[np.ndarray], L: np.ndarray) -> list[np.ndarray]:
    """Per-sample whitened loss ``|r L|^2`` per recording."""
    return [np.sum((r @ L) ** 2, axis=1) for r in residuals]


def time_groups(recs: Sequence[RecordingKinematics], block_s: float, n_cols: int = 4) -> np.ndarray:
    """Block id of every residual entry (rows x ``n_cols`` metric channels, stacked like :func:`stack`)."""
    out = []
    base = 0
    for rec in recs:
        n = int(rec.mask.sum())
        g = base + (np.arange(n) // max(1, int(round(block_s * rec.fs))))
        out.append(np.repeat(g, n_cols))
        base = int(g.max()) + 1 if n else base
    return np.concatenate(out)


def stack(residuals: Sequence[np.ndarray], L: np.ndarray) -> np.ndarray:
    """Whitened residuals of all recordings as one vector (row-major: sample, channel)."""
    return np.concatenate([(r @ L).ravel() for r in residuals])
