"""Recordings of the rig: the camera driven by a base motion, integrated in time.

:func:`simulate_camera` integrates the rig's dynamics (:mod:`springgraph.physics`,
docs/physics.md) for a given base motion; :func:`simulate` makes a seeded
recording (base pattern, mocap noise, truth) and :func:`write_simulation` writes it.

Integration: classical RK4 on (unit quaternion, p, v, w) at ``rate_hz *
substeps`` (>= 1080 Hz; substeps chosen from the linearised rig's fastest
eigenvalue), quaternion renormalised each step. The right-hand side is plain
Python float arithmetic (:func:`springgraph.physics.rhs.make_rhs`); base
kinematics and all outputs are evaluated vectorised in numpy.

The physics names (``Effect``, ``EFFECTS``, ``Physics``, ``resolve_effects``,
``static_equilibrium``, ``rig_modes`` ...) are re-exported here from
:mod:`springgraph.physics`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from springgraph.atomic import atomic_output_dir
from springgraph.errors import ConfigError, fmt_num
from springgraph.formats import write_tum
from springgraph.jsonable import write_json
from springgraph.lie import inv_T, make_T, quat_xyzw_to_R, se3_exp, so3_exp, so3_log
from springgraph.motion import BaseMotion, BaseState, make_base_motion, orientation_matrix
from springgraph.physics import (
    EFFECTS,
    Effect,
    Physics,
    as_physics,
    auto_substeps,
    camera_accelerations,
    com_accelerations,
    equilibrium_state,
    offset_kinematics,
    resolve_effects,
    rig_energy,
    rig_modes,
    spring_wrench,
    state_from_pose,
    static_equilibrium,
)
from springgraph.physics.modes import MAX_RK4_STEPS, check_step_budget
from springgraph.physics.rhs import NearPiError, base_stage_tuples, make_rhs
from springgraph.ranges import Range, check_range
from springgraph.rig import Rig
from springgraph.spline import PoseSplineSample
from springgraph.trajectory import Trajectory

__all__ = [
    "Effect",
    "EFFECTS",
    "Physics",
    "resolve_effects",
    "SimResult",
    "CameraSim",
    "simulate",
    "simulate_camera",
    "check_step_budget",
    "MAX_RK4_STEPS",
    "write_simulation",
    "camera_accelerations",
    "com_accelerations",
    "spring_wrench",
    "static_equilibrium",
    "rig_modes",
    "rig_energy",
    "auto_substeps",
    "equilibrium_state",
    "state_from_pose",
]


@runtime_checkable
class EvaluatesBase(Protocol):
    """A base motion source with ``evaluate(t)``: a :class:`BaseMotion` (returns a
    :class:`BaseState`) or a fitted pose spline (returns a :class:`PoseSplineSample`)."""

    def evaluate(self, t: np.ndarray) -> BaseState | PoseSplineSample:
        ...


def _evaluate_base(base: Any, t: np.ndarray) -> BaseState:
    """Base kinematics from a :class:`BaseMotion`, a spline (``evaluate(t)`` with ``T_w_x,
    omega_x, v_w``) or a callable ``t -> (T_w_b, omega_b, v_w)``."""
    if isinstance(base, EvaluatesBase):
        s = base.evaluate(t)
    elif callable(base):
        s = base(t)
    else:
        raise ConfigError("base motion must have evaluate(t) or be a callable t -> (T_w_b, omega_b, v_w)")
    if isinstance(s, BaseState):
        return s
    if isinstance(s, tuple):
        T, w, v = s[:3]
    elif isinstance(s, PoseSplineSample):
        T, w, v = s.T_w_x, s.omega_x, s.v_w
    else:
        raise ConfigError("base motion must give a BaseState, a PoseSplineSample or (T_w_b, omega_b, v_w)")
    T, w, v = np.asarray(T, float), np.asarray(w, float), np.asarray(v, float)
    z = np.zeros_like(w)
    return BaseState(np.asarray(t, float), T, w, z, v, z)


@dataclass(frozen=True)
class CameraSim:
    """Camera driven by a base: values at output times ``t`` (N,) [s] (stamps of the camera
    stream; the physical time is ``t - time_offset``). ``T_w_c`` (N,4,4) optical centre;
    ``T_w_k`` COM; ``v_w_c``, ``a_w_c`` [m/s, m/s^2] world; ``omega_c``, ``alpha_c`` body;
    ``f_c`` specific force (camera frame); ``e``, ``e_dot`` tip deflection and rate;
    ``state`` (N,13) integrator state (q_xyzw, p_w_k, v_w_k, omega_k)."""

    t: np.ndarray
    T_w_c: np.ndarray
    T_w_k: np.ndarray
    v_w_c: np.ndarray
    a_w_c: np.ndarray
    omega_c: np.ndarray
    alpha_c: np.ndarray
    f_c: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    state: np.ndarray
    substeps: int
    integration_rate_hz: float


RATE_RANGE = Range(0.0, 1e5, lo_open=True, unit="Hz")
"""Allowed mocap output rate of :func:`simulate`."""
SECONDS_RANGE = Range(0.0, 86400.0, lo_open=True, unit="s")
"""Allowed recording length of :func:`simulate` (the RK4 step budget usually binds first)."""
def simulate_camera(
    rig: Rig | Physics,
    base_motion: Any,
    t: np.ndarray,
    effects: dict | None = None,
    state0: np.ndarray | None = None,
    substeps: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> CameraSim:
    """Drive the camera with a given base motion and return it at the uniform stamps ``t``.

    ``base_motion``: a :class:`BaseMotion`, a fitted spline (``evaluate(t)`` returning
    ``T_w_x, omega_x, v_w``, e.g. :class:`springgraph.spline.SplitPoseSpline` of measured
    base poses) or a callable ``t -> (T_w_b, omega_b, v_w)``; only pose and twist enter
    the physics. Integration starts at ``t[0] - time_offset`` from ``state0`` (13,)
    (default: static equilibrium moving rigidly with the base) with RK4 at
    ``substeps / dt``. ``progress(fraction)`` is called now and then.
    """
    phys = as_physics(rig, effects)
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2:
        raise ConfigError("simulate_camera needs at least two output times")
    dt = float(t[1] - t[0])
    if dt <= 0 or not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-12):
        raise ConfigError("output times must be uniformly spaced and increasing")
    n_sub = int(substeps) if substeps else auto_substeps(phys, 1.0 / dt)
    if n_sub < 1:
        raise ConfigError(f"substeps must be >= 1, got {substeps}")
    h = dt / n_sub
    n_out = len(t)
    check_step_budget(n_out, n_sub, 1.0 / dt)
    n_steps = (n_out - 1) * n_sub
    s0 = t[0] - phys.time_offset
    t_half = s0 + 0.5 * h * np.arange(2 * n_steps + 1)
    base_all = _evaluate_base(base_motion, t_half)
    stages = base_stage_tuples(phys, base_all)
    x = list(map(float, equilibrium_state(phys, base_all, 0) if state0 is None else np.asarray(state0, float)))
    rhs = make_rhs(phys)
    out = np.empty((n_out, 13))
    out[0] = x
    hh, h6 = 0.5 * h, h / 6.0
    every = max(1, n_steps // 100)
    rng13 = range(13)
    for j in range(n_steps):
        B0, Bh, B1 = stages[2 * j], stages[2 * j + 1], stages[2 * j + 2]
        try:
            k1 = rhs(x, B0)
            k2 = rhs([x[i] + hh * k1[i] for i in rng13], Bh)
            k3 = rhs([x[i] + hh * k2[i] for i in rng13], Bh)
            k4 = rhs([x[i] + h * k3[i] for i in rng13], B1)
        except NearPiError:
            raise ConfigError(f"spring deflection reached 180 deg at t = {t_half[2 * j]:.3f} s (rig far too soft?)") from None
        x = [x[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) for i in rng13]
        n = 1.0 / math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
        x[0] *= n; x[1] *= n; x[2] *= n; x[3] *= n
        if (j + 1) % n_sub == 0:
            out[(j + 1) // n_sub] = x
        if progress is not None and (j % every == 0):
            progress(j / n_steps)
    if not np.all(np.isfinite(out)):
        raise ConfigError("integration diverged (non-finite state); try more substeps")
    if progress is not None:
        progress(1.0)
    k = slice(None, None, 2 * n_sub)  # the output stamps among the half-step stages
    base_out = BaseState(base_all.t[k], base_all.T_w_b[k], base_all.omega_b[k], base_all.alpha_b[k],
                         base_all.v_w[k], base_all.a_w[k])
    return _camera_outputs(phys, t, out, base_out, n_sub, 1.0 / h)


def _camera_outputs(phys: Physics, t, states, base_out: BaseState, n_sub: int, rate: float) -> CameraSim:
    R_w_k = quat_xyzw_to_R(states[:, :4])
    T_w_k = make_T(R_w_k, states[:, 4:7])
    v_w_k, omega_k = states[:, 7:10], states[:, 10:13]
    acc = com_accelerations(phys, base_out.T_w_b, base_out.omega_b, base_out.v_w, T_w_k, v_w_k, omega_k)
    T_w_c, v_w_c, a_w_c, f_c = offset_kinematics(phys, T_w_k, v_w_k, omega_k, acc["a_w"], acc["alpha_k"])
    return CameraSim(t, T_w_c, T_w_k, v_w_c, a_w_c, omega_k.copy(), acc["alpha_k"], f_c, acc["e"], acc["e_dot"], states, n_sub, rate)


# ======================================================================= simulate


@dataclass(frozen=True)
class SimResult:
    """A simulated recording. ``base``, ``camera`` as written (mocap noise included, world
    frame, 360 Hz by default); ``f_c``, ``alpha_c``, ``omega_c`` (N,3) true camera
    specific force [m/s^2], angular acceleration [rad/s^2], angular velocity [rad/s] in
    the camera frame at the camera stamps; ``truth`` JSON-able metadata; ``arrays``
    further true arrays (``e``, ``e_dot``, ``v_w_c``, ``a_w_c``, noise-free poses ...)."""

    base: Trajectory
    camera: Trajectory
    f_c: np.ndarray
    alpha_c: np.ndarray
    omega_c: np.ndarray
    truth: dict
    arrays: dict = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.camera.t


def _add_mocap_noise(T: np.ndarray, rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> np.ndarray:
    if sigma_m <= 0 and sigma_deg <= 0:
        return T
    n = len(T)
    out = T.copy()
    if sigma_deg > 0:
        out[:, :3, :3] = T[:, :3, :3] @ so3_exp(rng.normal(0.0, np.radians(sigma_deg), size=(n, 3)))
    if sigma_m > 0:
        out[:, :3, 3] = T[:, :3, 3] + rng.normal(0.0, sigma_m, size=(n, 3))
    return out


def _swing_stats(phys: Physics, T_w_b: np.ndarray, T_w_k: np.ndarray, orientation: str) -> dict:
    Tb0 = make_T(orientation_matrix(orientation), np.zeros(3))
    T_eq = static_equilibrium(phys, Tb0)
    D_eq = inv_T(Tb0) @ T_eq
    D = inv_T(T_w_b) @ T_w_k
    rel = inv_T(D_eq)[None] @ D
    ang = np.degrees(np.linalg.norm(so3_log(rel[:, :3, :3]), axis=1))
    disp = np.linalg.norm(D[:, :3, 3] - D_eq[:3, 3], axis=1) * 100
    unloaded = phys.T_b_root @ se3_exp(phys.e0) @ inv_T(phys.T_k_tip)
    sag = (unloaded[:3, 3] - D_eq[:3, 3]) @ (Tb0[:3, :3].T @ -phys.g_w / np.linalg.norm(phys.g_w))
    return {
        "swing_rms_deg": float(np.sqrt(np.mean(ang**2))),
        "swing_max_deg": float(ang.max()),
        "swing_rms_cm": float(np.sqrt(np.mean(disp**2))),
        "swing_max_cm": float(disp.max()),
        "static_sag_cm": float(sag * 100),
    }


def simulate(
    rig: Rig,
    pattern: str = "C",
    seconds: float = 30.0,
    seed: int = 1,
    orientation: str = "upright",
    intensity: float = 1.0,
    handheld: float = 1.0,
    effects: dict | None = None,
    rate_hz: float = 360.0,
    mocap_noise: tuple[float, float] = (0.0, 0.0),
    *,
    substeps: int | None = None,
    preroll: float = 1.0,
    progress: Callable[[float], None] | None = None,
    base_motion: BaseMotion | None = None,
) -> SimResult:
    """Simulate a recording: seeded base motion ``pattern`` (A-D, rest) and the camera on ``rig``.

    Streams at ``rate_hz`` with stamps ``k / rate_hz``, k = 0 .. round(seconds rate_hz) - 1.
    The base ramps up from rest during ``preroll`` s before t = 0; the camera starts there
    at static equilibrium, so the recording has no start-up transient. ``effects``:
    ``{name: parameter}`` (see :data:`EFFECTS`), merged over the rig's own.
    ``mocap_noise = (metres, degrees)``: white noise on both written streams.
    ``base_motion``: drive the rig with this base instead of the pattern's (any object
    with ``evaluate(t) -> BaseState`` and an ``info`` dict holding ``pattern`` and
    ``orientation``, e.g. a replayed recording); ``pattern``, ``intensity`` and
    ``handheld`` are then ignored.
    """
    phys = resolve_effects(rig, effects)
    sigma_m, sigma_deg = (float(v) for v in mocap_noise)
    if sigma_m < 0 or sigma_deg < 0:
        raise ConfigError("mocap_noise must be >= 0")
    rate_hz = check_range(rate_hz, RATE_RANGE, "rate_hz")
    seconds = check_range(seconds, SECONDS_RANGE, "seconds")
    if substeps is not None:
        substeps = int(check_range(substeps, Range(1, 1e6), "substeps"))
    n = int(round(seconds * rate_hz))
    if n < 2:
        raise ConfigError(f"seconds * rate_hz must give at least two samples, got {fmt_num(seconds)} s at "
                          f"{fmt_num(rate_hz)} Hz")
    n_pre = int(math.ceil(max(preroll - phys.time_offset, 0.0) * rate_hz - 1e-9))
    n_sub = substeps or auto_substeps(phys, rate_hz)
    check_step_budget(n + n_pre, n_sub, rate_hz)  # before the base motion or any array is made
    motion = base_motion if base_motion is not None else make_base_motion(
        pattern, seconds, seed, orientation, intensity, handheld, preroll=preroll)
    t_all = np.arange(-n_pre, n) / rate_hz
    sim = simulate_camera(phys, motion, t_all, state0=None, substeps=substeps, progress=progress)
    keep = slice(n_pre, None)
    t = t_all[keep]
    base_state = motion.evaluate(t)
    rng = np.random.default_rng([int(seed), 2])
    T_b_meas = _add_mocap_noise(base_state.T_w_b, rng, sigma_m, sigma_deg)
    T_c_meas = _add_mocap_noise(sim.T_w_c[keep], rng, sigma_m, sigma_deg)
    base = Trajectory(t, T_b_meas, name="base")
    camera = Trajectory(t, T_c_meas, name="camera")
    # base pose at the camera's physical time, for the deflection statistics
    base_phys = motion.evaluate(t - phys.time_offset)
    stats = _swing_stats(phys, base_phys.T_w_b, sim.T_w_k[keep], orientation)
    truth = {
        "format": "springgraph-simulation/1",
        "rig": rig.to_dict(),
        "rig_fingerprint": rig.fingerprint(),
        "effects": phys.effects,
        "effect_units": {k: EFFECTS[k][0] for k in phys.effects},
        "effective": {
            "beta_s": phys.beta, "cubic_per_rad2": phys.cubic, "K6": phys.K6.tolist(), "preload_N": phys.preload,
            "coulomb_Nm": phys.coulomb, "air_drag_kg_per_m": phys.air_drag, "com_offset_m": phys.r_c.tolist(),
            "time_offset_s": phys.time_offset,
        },
        "pattern": motion.info["pattern"],
        "orientation": motion.info["orientation"],
        "seconds": float(seconds),
        "seed": int(seed),
        "intensity": float(intensity),
        "handheld": float(handheld),
        "rate_hz": float(rate_hz),
        "mocap_noise": {"position_m": sigma_m, "rotation_deg": sigma_deg},
        "motion": motion.info,
        "integrator": {"method": "RK4 (quaternion, renormalised)", "rate_hz": round(sim.integration_rate_hz, 6), "substeps": sim.substeps},
        "conventions": {
            "world": "z up, g_w = [0, 0, -gravity]",
            "camera_frame": "optical centre (COM + com_offset), OpenCV axes",
            "f_c": "R_w_c^T (a_w_c - g_w), camera frame, m/s^2",
            "tangent_order": "[omega, v]",
            "time_offset": "camera stamp t shows the camera at true time t - time_offset; base stamps are true time",
        },
        "stats": stats,
        "files": {"base": "base.tum", "camera": "camera.tum", "arrays": "truth.npz"},
        "arrays": {
            "file": "truth.npz",
            "fields": {
                "t": "camera stamps [s] (N,)",
                "f_c": "true specific force, camera frame [m/s^2] (N,3)",
                "alpha_c": "true angular acceleration, camera frame [rad/s^2] (N,3)",
                "omega_c": "true angular velocity, camera frame [rad/s] (N,3)",
                "v_w_c": "optical-centre velocity, world [m/s] (N,3)",
                "a_w_c": "optical-centre acceleration, world [m/s^2] (N,3)",
                "e": "spring tip deflection [rad, m] (N,6), [omega, v]",
                "e_dot": "deflection rate [rad/s, m/s] (N,6)",
                "T_w_b": "noise-free base poses at the stamps (N,4,4)",
                "T_w_c": "noise-free camera poses at the stamps (N,4,4)",
            },
        },
    }
    arrays = {
        "t": t,
        "f_c": sim.f_c[keep],
        "alpha_c": sim.alpha_c[keep],
        "omega_c": sim.omega_c[keep],
        "v_w_c": sim.v_w_c[keep],
        "a_w_c": sim.a_w_c[keep],
        "e": sim.e[keep],
        "e_dot": sim.e_dot[keep],
        "T_w_b": base_state.T_w_b,
        "T_w_c": sim.T_w_c[keep],
    }
    return SimResult(base, camera, arrays["f_c"], arrays["alpha_c"], arrays["omega_c"], truth, arrays)


def write_simulation_files(result: SimResult, folder: str | os.PathLike) -> None:
    """Write ``base.tum``, ``camera.tum``, ``truth.npz`` and ``truth.json`` into the existing ``folder``
    (a staging folder: no atomicity of its own; :func:`write_simulation` is the all-or-nothing writer)."""
    tr = result.truth
    stage = Path(folder)
    head = (
        f"springgraph simulate: pattern {tr['pattern']} orientation {tr['orientation']} seed {tr['seed']} "
        f"rig {tr['rig']['name']} ({tr['rig_fingerprint']})"
    )
    write_tum(stage / "base.tum", result.base, header=f"{head}\nbase T_w_b, world frame z up\ntimestamp tx ty tz qx qy qz qw")
    write_tum(stage / "camera.tum", result.camera, header=f"{head}\ncamera T_w_c (optical centre), world frame z up\ntimestamp tx ty tz qx qy qz qw")
    with open(stage / "truth.npz", "wb") as fh:
        np.savez(fh, **result.arrays)
    write_json(stage / "truth.json", tr)


def write_simulation(result: SimResult, out_dir: str | os.PathLike, overwrite: bool = False) -> dict[str, str]:
    """Write ``DIR/base.tum``, ``DIR/camera.tum``, ``DIR/truth.json`` and ``DIR/truth.npz`` atomically.

    Returns the written paths by role. Nothing appears in ``out_dir`` if writing fails;
    an existing non-empty ``out_dir`` is refused unless ``overwrite``, which replaces it
    whole (:func:`springgraph.atomic.atomic_output_dir`).
    """
    with atomic_output_dir(out_dir, overwrite=overwrite) as stage:
        write_simulation_files(result, stage)
    out = Path(out_dir)
    return {k: str(out / f) for k, f in (("base", "base.tum"), ("camera", "camera.tum"), ("truth", "truth.json"), ("arrays", "truth.npz"))}
