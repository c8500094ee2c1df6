"""VO accuracy in the bench's unit: camera-pose jitter after Sim(3) alignment and a high-pass, in % of the swing.

For VO poses ``T_vo_c`` at the frames ``k`` and the true camera ``T_w_c``:

1. Sim(3) (Umeyama, positions): ``p_w ~ s R_w_vo p_vo + t``.
2. Residuals: position ``e_k = s R_w_vo p_vo,k + t - p_w,k`` [m, world frame]; rotation
   ``phi_k = Log(R_w_c,k^T R_w_vo R_vo_c,k)`` [rad, camera frame: a right perturbation, as the
   bench's VO noise, :func:`springgraph.bench_sim.make_vo`].
3. High-pass: a zero-phase Butterworth (order 2, ``sosfiltfilt``) at ``highpass_hz`` on every
   axis of ``e`` and ``phi``, sampled at the median frame interval. It removes the VO's slow
   drift and the constant rotation offset, which the spline fit and the Sim(3) absorb; what is
   left is the pose noise the estimator fits the spring's swing against (the default rig's
   modes are 1.5-9 Hz, the bench's base motion 0.2-1.3 Hz, docs/physics.md; the default
   cutoff 1 Hz passes the 1.5 Hz swing mode at 84 % amplitude).
4. Jitter: ``RMS_k |e_hp,k|`` [mm] and ``RMS_k |phi_hp,k|`` [deg], and the same in % of the RMS
   swing (``RMS |e_trans|``, ``RMS |e_rot|`` of the simulated deflection minus its mean, :func:`swing_rms`):
   the unit of the ``bench sim`` noise rows, whose level ``p`` is white noise of RMS norm ``p`` %
   of the swing (the 1 Hz high-pass keeps 95 % of the RMS of 30 Hz white noise; ``bench_vo.py``
   prints the bench's noise levels read through this same metric).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import signal

from springgraph.errors import SpringgraphError, fmt_num
from springgraph.lie import so3_log
from springgraph.metrics import umeyama_alignment
from springgraph.trajectory import Trajectory, associate

__all__ = ["JitterError", "PoseJitter", "swing_rms", "highpass", "pose_jitter"]


class JitterError(SpringgraphError):
    """Too few matched frames, or a clip too short for the high-pass."""


@dataclass(frozen=True)
class PoseJitter:
    """Jitter of one VO trajectory (module docstring); ``*_raw``: after the Sim(3), before the high-pass."""

    n_frames: int
    highpass_hz: float
    scale: float  # s [m per VO unit]
    trans_mm: float
    rot_deg: float
    trans_pct_swing: float
    rot_pct_swing: float
    trans_mm_raw: float
    rot_deg_raw: float

    def to_dict(self) -> dict:
        return asdict(self)


def swing_rms(e: np.ndarray) -> tuple[float, float]:
    """``(RMS |e_rot| [rad], RMS |e_trans| [m])`` of the deflection twist ``e`` (N, 6) = (rotation, translation)
    minus its mean: the bench's unit of VO noise."""
    d = np.asarray(e, dtype=float)
    d = d - d.mean(axis=0)
    return float(np.sqrt(np.mean((d[:, :3] ** 2).sum(1)))), float(np.sqrt(np.mean((d[:, 3:] ** 2).sum(1))))


def highpass(x: np.ndarray, fs_hz: float, cutoff_hz: float, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth high-pass along axis 0 (``sosfiltfilt``; gain ``|H|^2``)."""
    sos = signal.butter(order, cutoff_hz, btype="highpass", fs=fs_hz, output="sos")
    return signal.sosfiltfilt(sos, np.asarray(x, dtype=float), axis=0)


def pose_jitter(truth: Trajectory, est: Trajectory, swing: tuple[float, float], highpass_hz: float = 1.0,
                t_max_diff: float = 0.005) -> PoseJitter:
    """Jitter of ``est`` (``T_vo_c``, any scale and frame) against ``truth`` (``T_w_c``, same clock) [module docstring].

    ``swing = (RMS |e_rot| rad, RMS |e_trans| m)`` (:func:`swing_rms`). Frames are matched within
    ``t_max_diff`` [s]; missing frames are ignored by the filter (it runs over the matched series).
    """
    i_ref, i_est = associate(truth, est, t_max_diff)
    if len(i_ref) < 20:
        raise JitterError(f"pose jitter: only {len(i_ref)} frames matched the truth (need 20)")
    ref, vo = truth.subset(i_ref), est.subset(i_est)
    R, t, s = umeyama_alignment(vo.positions, ref.positions, with_scale=True)
    e = s * vo.positions @ R.T + t - ref.positions
    phi = so3_log(np.swapaxes(ref.rotations, -1, -2) @ (R @ vo.rotations))
    fs = 1.0 / float(np.median(np.diff(ref.t)))
    if not 0 < highpass_hz < 0.5 * fs:
        raise JitterError(f"pose jitter: high-pass {fmt_num(highpass_hz)} Hz must be inside (0, {0.5 * fs:g}) Hz "
                          "(half the frame rate)")
    e_hp, phi_hp = highpass(e, fs, highpass_hz), highpass(phi, fs, highpass_hz)
    rms = lambda x: float(np.sqrt(np.mean(np.sum(x * x, axis=1))))
    return PoseJitter(
        n_frames=len(i_ref), highpass_hz=float(highpass_hz), scale=float(s),
        trans_mm=1000.0 * rms(e_hp), rot_deg=float(np.rad2deg(rms(phi_hp))),
        trans_pct_swing=100.0 * rms(e_hp) / swing[1], rot_pct_swing=100.0 * rms(phi_hp) / swing[0],
        trans_mm_raw=1000.0 * rms(e), rot_deg_raw=float(np.rad2deg(rms(phi - phi.mean(axis=0)))),
    )
