"""Measured recordings prepared for equation-error fitting: splines, filtered specific force, sample grid.

A recording folder (:mod:`springgraph.recording`) holds the base ``T_w_b`` and
camera ``T_w_c`` poses from motion capture (its simulator truth is not used
here). Both are smoothed by
:func:`springgraph.spline_fit.fit_pose_spline` (knots ``knot_dt``) and
differentiated. The measured camera output is

    y_c = [f_c; alpha_c],  f_c = R_w_c^T (a_w_c - g_w)  [m/s^2],  alpha_c  [rad/s^2]  (camera frame)

Double differentiation of noisy mocap is noisy and the spline's second
derivative has knot-rate artefacts, so measured and predicted outputs are both
passed through the same zero-phase low-pass (Butterworth, ``cutoff_hz``,
``filtfilt``) before they are compared ("compare in a band"), and the fit uses
samples decimated to ``fit_rate_hz`` with ``trim_s`` cut at both ends.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy import signal

from springgraph.errors import SpringgraphError
from springgraph.kinematics import specific_force_c
from springgraph.recording import load_recording
from springgraph.spline import PoseSplineSample, SplitPoseSpline
from springgraph.spline_fit import fit_pose_spline
from springgraph.trajectory import Trajectory


class DiscoveryError(SpringgraphError):
    """The discovery workflow could not run (bad recordings, failed fit)."""


@dataclass(frozen=True)
class KinematicsConfig:
    """How measured trajectories are smoothed, differentiated and sampled.

    ``knot_dt`` s (spline knots), ``cutoff_hz`` (comparison band upper edge,
    keep it above the spring modes and their first harmonics), ``fit_rate_hz``
    (fit grid), ``trim_s`` s (dropped at both ends), ``order`` spline order.
    """

    knot_dt: float = 0.02
    cutoff_hz: float = 6.0
    fit_rate_hz: float = 40.0
    trim_s: float = 0.5
    order: int = 4
    filter_order: int = 4


@lru_cache(maxsize=64)
def _butter_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """Second-order sections of the Butterworth low-pass (designed once per setting: the design costs more
    than filtering a recording, and the workflow filters thousands of times with a few settings)."""
    sos = signal.butter(order, cutoff_hz, fs=fs, output="sos")
    return sos


def lowpass(x: np.ndarray, fs: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 (``filtfilt``, gain ``|H|^2``)."""
    if cutoff_hz >= 0.5 * fs:
        return np.asarray(x, dtype=float)
    sos = _butter_sos(int(order), float(cutoff_hz), float(fs)).copy()  # a copy: scipy's filter wants a writable buffer
    return signal.sosfiltfilt(sos, np.asarray(x, dtype=float), axis=0)


def anti_alias_hz(cfg: KinematicsConfig) -> float:
    """Full-rate anti-alias edge before sampling on the fit grid: ``min(0.45 fit_rate, 2.5 cutoff)``."""
    return min(0.45 * cfg.fit_rate_hz, 2.5 * cfg.cutoff_hz)


def output_from_sample(s: PoseSplineSample, g_w: np.ndarray) -> np.ndarray:
    """``[f_c; alpha_c]`` (N, 6) from a camera spline sample: ``f_c = R_w_c^T (a_w_c - g_w)``."""
    f = specific_force_c(s.R_w_x, s.a_w, g_w)
    return np.concatenate([f, s.alpha_x], axis=1)


@dataclass
class RecordingKinematics:
    """One measured recording, ready for equation-error fits.

    ``t`` (N,) fit sample times on the base clock [s] (whole overlap; ``mask``
    (N,) marks the samples used, ``trim_s`` away from both ends so filter and
    spline edge effects stay out); ``base`` the base state there; ``camera_at(tau)`` the camera state at ``t + tau`` (camera stream
    clock shifted by ``tau``, the ``time_offset`` effect); ``measured_at(tau)``
    the band-limited measured output ``y_c`` (N, 6) at ``t + tau``.
    """

    name: str
    base_spline: SplitPoseSpline
    camera_spline: SplitPoseSpline
    t: np.ndarray
    base: PoseSplineSample
    t_hi: np.ndarray
    y_hi: np.ndarray
    base_traj: Trajectory
    camera_traj: Trajectory
    cfg: KinematicsConfig
    mask: np.ndarray
    y_raw_hi: np.ndarray | None = None
    _cam_cache: dict = field(default_factory=dict, repr=False)

    @property
    def fs(self) -> float:
        """Fit sample rate, Hz."""
        return self.cfg.fit_rate_hz

    def camera_at(self, tau: float = 0.0) -> PoseSplineSample:
        """Camera spline state at ``t + tau`` (cached per tau)."""
        key = round(float(tau), 12)
        if key not in self._cam_cache:
            if len(self._cam_cache) > 8:
                self._cam_cache.clear()
            lo, hi = self.camera_spline.valid_range()
            self._cam_cache[key] = self.camera_spline.evaluate(np.clip(self.t + tau, lo, hi))
        return self._cam_cache[key]

    def with_cutoff(self, cutoff_hz: float) -> "RecordingKinematics":
        """Same recording compared in another band (measured output re-filtered; splines shared)."""
        cfg = replace(self.cfg, cutoff_hz=float(cutoff_hz))
        fs_hi = 1.0 / float(np.median(np.diff(self.t_hi)))
        y_hi = lowpass(self.y_raw_hi, fs_hi, anti_alias_hz(cfg), cfg.filter_order)
        return replace(self, cfg=cfg, y_hi=y_hi, _cam_cache=self._cam_cache)

    def measured_at(self, tau: float = 0.0) -> np.ndarray:
        """Band-limited measured ``[f_c; alpha_c]`` (N, 6) at camera-clock times ``t + tau``.

        The full-rate series is anti-aliased (``anti_alias_hz``), sampled on the
        grid and then passed through exactly the grid-rate filter the prediction
        gets, so both sides see the same band edge (two Butterworth designs at
        different rates differ by ~1.5% at 2/3 of the edge).
        """
        tt = self.t + tau
        y = np.stack([np.interp(tt, self.t_hi, self.y_hi[:, j]) for j in range(6)], axis=1)
        return lowpass(y, self.fs, self.cfg.cutoff_hz, self.cfg.filter_order)


def prepare_recording(
    base: Trajectory, camera: Trajectory, g_w: np.ndarray, cfg: KinematicsConfig, name: str = ""
) -> RecordingKinematics:
    """Fit splines to ``base`` (``T_w_b``) and ``camera`` (``T_w_c``) and build the fit grid."""
    if len(base) < 20 or len(camera) < 20:
        raise DiscoveryError(f"{name}: recording too short ({len(base)} base, {len(camera)} camera poses)")
    bs = fit_pose_spline(base, cfg.knot_dt, order=cfg.order, max_nfev=3)
    cs = fit_pose_spline(camera, cfg.knot_dt, order=cfg.order, max_nfev=3)
    fs_hi = 1.0 / float(np.median(np.diff(camera.t)))
    t_hi = camera.t
    y_raw = output_from_sample(cs.evaluate(t_hi), g_w)
    y_hi = lowpass(y_raw, fs_hi, anti_alias_hz(cfg), cfg.filter_order)
    lo = max(base.t[0], camera.t[0]) + 2 * cfg.knot_dt
    hi = min(base.t[-1], camera.t[-1]) - 2 * cfg.knot_dt
    if hi - lo < 2.0 + 2 * cfg.trim_s:
        raise DiscoveryError(f"{name}: base and camera overlap for less than {2.0 + 2 * cfg.trim_s} s")
    t = np.arange(lo, hi, 1.0 / cfg.fit_rate_hz)
    mask = (t >= lo + cfg.trim_s) & (t <= hi - cfg.trim_s)
    return RecordingKinematics(
        name=name,
        base_spline=bs,
        camera_spline=cs,
        t=t,
        base=bs.evaluate(t),
        t_hi=t_hi,
        y_hi=y_hi,
        base_traj=base,
        camera_traj=camera,
        cfg=cfg,
        mask=mask,
        y_raw_hi=y_raw,
    )


def load_kinematics(path: str | os.PathLike, g_w: np.ndarray, cfg: KinematicsConfig) -> RecordingKinematics:
    """:func:`prepare_recording` of the recording folder ``path`` (:func:`springgraph.recording.load_recording`)."""
    rec = load_recording(path)
    return prepare_recording(rec.base, rec.camera, g_w, cfg, name=rec.path)
