"""Replay a recorded platform trajectory (TUM or EuRoC poses ``T_w_x``) as the simulator's base motion.

:class:`RecordedBaseMotion` drives :func:`springgraph.simulator.simulate` (``base_motion=``)
with a window ``[start, start + seconds]`` of a real recording, re-based to ``t = 0``
(``start`` counts from the file's first stamp). See ``docs/real_base.md``.

- Fit: a cubic (order 4, C2) :class:`~springgraph.spline.SplitPoseSpline`, least squares
  (:func:`~springgraph.spline_fit.fit_pose_spline`), knot spacing ``knot_dt`` (default
  :data:`SAMPLES_PER_KNOT` = 5 median sample intervals: 0.05 s at 100 Hz; finer knots fit
  the mocap noise, whose second derivative then dominates the base acceleration above 10 Hz).
  Pose, body ``omega_b``/``alpha_b`` and world ``v_w``/``a_w`` are the spline's exact values.
- Preroll: before ``t = 0`` the base plays the recording through the time warp ``tau(t)``,
  ``tau' = r(t)`` (quintic smoothstep from 0 at ``t = -preroll`` to 1 at ``t = 0``), so it is
  at rest at ``tau = -preroll / 2`` for ``t <= -preroll`` and joins the recording with
  matching pose, velocity and acceleration (C2) at ``t = 0``; the camera starts at static
  equilibrium. Where the file has less data before the window (or after it, a
  :data:`TAIL_S` tail for time offsets), the missing part is the point reflection of the
  recording about its first (last) sample (``p' = 2 p_f - p``, ``R' = R_f R^T R_f``).
- Mount: ``first-pose`` (default) keeps the world-frame motion and starts the base upright
  at ``p0``: ``R_w_b(t) = R_rec(t) R_rec(0)^T``, ``p_w_b(t) = p_rec(t) - p_rec(0) + p0``
  (gravity stays physically right); ``identity`` uses the recorded poses as they are. Both
  need a gravity-aligned, z-up recording world (motion capture usually is; TUM RGB-D is).

Two hand-held recordings ship as test windows (``tests/data/README.md``): motion-capture
ground truth (100 Hz) of the TUM RGB-D benchmark, Sturm, Engelhard, Endres, Burgard,
Cremers, "A Benchmark for the Evaluation of RGB-D SLAM Systems", IROS 2012 (CC BY 4.0).
"""

from __future__ import annotations

import hashlib
import tempfile
from enum import Enum
from pathlib import Path

import numpy as np

from springgraph.errors import ConfigError, FormatError
from springgraph.formats import read_trajectory, read_tum
from springgraph.lie import make_T, so3_log
from springgraph.motion import BaseState
from springgraph.spline import SplitPoseSpline
from springgraph.spline_fit import fit_pose_spline
from springgraph.textfile import read_text
from springgraph.trajectory import Trajectory, frame_interval_problem

__all__ = [
    "TUM_RGBD_CITATION", "SAMPLES_PER_KNOT", "TAIL_S", "Mount", "RecordedBaseMotion", "read_recording",
    "recording_citation", "load_recorded_base", "window_start_range", "pick_window_start",
]

TUM_RGBD_CITATION = (
    "J. Sturm, N. Engelhard, F. Endres, W. Burgard, D. Cremers, \"A Benchmark for the Evaluation of RGB-D "
    "SLAM Systems\", IROS 2012; TUM RGB-D benchmark, https://cvg.cit.tum.de/data/datasets/rgbd-dataset, CC BY 4.0"
)
SAMPLES_PER_KNOT = 5  # default knot spacing in median sample intervals
GAP_SAMPLES = 5.0  # a stamp step above this many median intervals is a gap
TAIL_S = 0.25  # replayed data past the window end [s] (time offsets evaluate there)
_MARGIN_KNOTS = 3  # fitted data beyond the evaluated range, in knots
_TUM_COLUMNS = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]


class Mount(str, Enum):
    """How recorded poses become base poses (module docstring)."""

    FIRST_POSE = "first-pose"
    IDENTITY = "identity"


def _mount(value: Mount | str) -> Mount:
    try:
        return Mount(value)
    except ValueError:
        raise ConfigError(f"unknown mount {value!r} (choose from {', '.join(m.value for m in Mount)})") from None


# ---------------------------------------------------------------------------------------- reading


def read_recording(path: str | Path) -> Trajectory:
    """:func:`~springgraph.formats.read_trajectory`, also accepting a TUM file whose column-name
    line ``timestamp tx ty tz qx qy qz qw`` is not commented out (as in some TUM RGB-D files)."""
    try:
        return read_trajectory(path)
    except FormatError as exc:
        lines = read_text(path).splitlines()  # the reader's own FormatError for a file that is not text
        first = next((k for k, ln in enumerate(lines) if ln.strip() and not ln.strip().startswith("#")), None)
        if first is None or lines[first].split() != _TUM_COLUMNS or exc.line != first + 1:
            raise
        lines[first] = "# " + lines[first]
        with tempfile.TemporaryDirectory() as tmp:
            fixed = Path(tmp) / Path(path).name
            fixed.write_text("\n".join(lines) + "\n", encoding="utf-8")
            try:
                traj = read_tum(fixed)
            except FormatError as inner:
                raise FormatError(str(path), inner.line, str(inner).split(": ", 1)[-1]) from None
        return Trajectory(traj.t, traj.T, name=str(path))


def recording_citation(path: str | Path) -> str:
    """The citation a recording asks for: the TUM RGB-D one for its ground-truth files, else ``""``."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        head = "".join(fh.readline() for _ in range(5))
    return TUM_RGBD_CITATION if "rgbd_dataset_freiburg" in head else ""


# ---------------------------------------------------------------------------------------- windows


def _rate(traj: Trajectory) -> float:
    """Median sample interval [s]."""
    if len(traj) < 3:
        raise ConfigError(f"recording {traj.name}: needs at least 3 poses, has {len(traj)}")
    units = frame_interval_problem(traj.t)  # before anything is sized by the span
    if units:
        raise ConfigError(f"recording {traj.name}: {units}")
    return float(np.median(np.diff(traj.t)))


def _segment(t: np.ndarray, lo: float, hi: float, gap: float, name: str) -> tuple[int, int]:
    """Index range [i0, i1) of the gap-free run of stamps ``t`` containing the window [lo, hi]."""
    steps = np.diff(t)
    big = np.nonzero(steps > gap)[0]  # gap between samples j and j + 1
    inside = big[(t[big + 1] > lo) & (t[big] < hi)]
    if len(inside):
        j = int(inside[0])
        raise ConfigError(
            f"recording {name}: {steps[j]:.3f} s gap without poses at t = {t[j]:.3f} s (from the first stamp), "
            f"inside the window [{lo:.3f}, {hi:.3f}] s (gaps over {gap:.3f} s are not bridged); choose another --start")
    before, after = big[t[big + 1] <= lo], big[t[big] >= hi]
    i0 = int(before[-1] + 1) if len(before) else 0
    i1 = int(after[0] + 1) if len(after) else len(t)
    return i0, i1


def window_start_range(traj: Trajectory, seconds: float) -> list[tuple[float, float]]:
    """Intervals of valid window starts [s from the first stamp]: windows of ``seconds`` with no gap."""
    dt = _rate(traj)
    t = traj.t - traj.t[0]
    steps = np.diff(t)
    big = np.nonzero(steps > GAP_SAMPLES * dt)[0]
    runs = np.split(np.arange(len(t)), big + 1)
    out = []
    for r in runs:
        lo, hi = float(t[r[0]]), float(t[r[-1]]) - seconds
        if hi >= lo:
            out.append((lo, hi))
    return out


def pick_window_start(traj: Trajectory, seconds: float, rng: np.random.Generator) -> float:
    """A start [s] drawn uniformly over :func:`window_start_range` (seeded by ``rng``)."""
    ranges = window_start_range(traj, seconds)
    if not ranges:
        raise ConfigError(f"recording {traj.name}: no gap-free window of {seconds:g} s")
    lengths = np.array([hi - lo for lo, hi in ranges])
    k = int(rng.choice(len(ranges), p=lengths / lengths.sum())) if lengths.sum() > 0 else 0
    lo, hi = ranges[k]
    return float(round(lo + rng.uniform(0.0, 1.0) * (hi - lo), 3))


def _reflect(t: np.ndarray, T: np.ndarray, k: int, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Point reflection about sample ``k`` of the samples within ``length`` s on the other side."""
    sel = (np.abs(t - t[k]) <= length) & (np.arange(len(t)) != k)
    sel &= (t > t[k]) if k == 0 else (t < t[k])
    R_f, p_f = T[k, :3, :3], T[k, :3, 3]
    R = R_f @ np.swapaxes(T[sel, :3, :3], 1, 2) @ R_f
    return 2 * t[k] - t[sel], make_T(R, 2 * p_f - T[sel, :3, 3])


def _quintic_step(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``S(s) = 10 s^3 - 15 s^4 + 6 s^5`` on [0, 1] (clipped), its integral from 0 and its derivative."""
    s = np.clip(s, 0.0, 1.0)
    S = s**3 * (10 - 15 * s + 6 * s * s)
    I = s**4 * (2.5 - 3 * s + s * s)
    dS = 30 * s**2 * (1 - s) ** 2
    return S, I, dS


# ---------------------------------------------------------------------------------------- the motion


class RecordedBaseMotion:
    """Base motion replaying ``traj`` over ``[start, start + seconds]`` (module docstring).

    ``evaluate(t)`` [s] gives :class:`~springgraph.motion.BaseState` (pose ``T_w_b``, body
    ``omega_b``, ``alpha_b``, world ``v_w``, ``a_w`` of the base origin) for any
    ``t <= seconds + TAIL_S``; ``info`` is JSON-able (written to truth.json).
    """

    def __init__(
        self,
        traj: Trajectory,
        start: float = 0.0,
        seconds: float | None = None,
        mount: Mount | str = Mount.FIRST_POSE,
        preroll: float = 1.0,
        knot_dt: float | None = None,
        p0: tuple[float, float, float] = (0.0, 0.0, 1.2),
        source: dict | None = None,
    ) -> None:
        mnt = _mount(mount)
        dt = _rate(traj)
        t_file = traj.t - traj.t[0]
        duration = float(t_file[-1])
        if seconds is None:
            seconds = duration - start
        for name, v, ok in (("start", start, start >= 0), ("seconds", seconds, seconds > 0),
                            ("preroll", preroll, preroll >= 0)):
            if not (np.isfinite(v) and ok):
                raise ConfigError(f"{name} must be {'positive' if name == 'seconds' else '>= 0'}, got {v}")
        h = float(round(SAMPLES_PER_KNOT * dt, 6) if knot_dt is None else knot_dt)
        if not (np.isfinite(h) and h > 0):
            raise ConfigError(f"knot spacing must be positive, got {knot_dt}")
        if start + seconds > duration + 0.5 * dt:
            raise ConfigError(f"recording {traj.name}: window [{start:g}, {start + seconds:g}] s ends after the "
                              f"recording ({duration:.3f} s from its first stamp)")
        if seconds < max(4 * h, 10 * dt):
            raise ConfigError(f"window of {seconds:g} s too short: needs at least {max(4 * h, 10 * dt):.3g} s "
                              f"(4 knots of {h:g} s and 10 samples)")
        i0, i1 = _segment(t_file, start, start + seconds, GAP_SAMPLES * dt, traj.name)
        # fitted data: preroll reach (tau >= -preroll / 2) and the tail, plus a margin, from the gap-free run
        lo = start - 0.5 * preroll - _MARGIN_KNOTS * h
        hi = start + seconds + TAIL_S + _MARGIN_KNOTS * h
        t, T = t_file[i0:i1], traj.T[i0:i1]
        keep = (t >= lo) & (t <= hi)
        t, T = t[keep], T[keep]
        # reflect only where the data leave less than one knot of the margin (not for stamp jitter)
        slack = (_MARGIN_KNOTS - 1) * h
        before = float(t[0]) - lo if float(t[0]) > lo + slack else 0.0
        after = hi - float(t[-1]) if float(t[-1]) < hi - slack else 0.0
        parts_t, parts_T = [t], [T]
        if before > 0:
            tr, Tr = _reflect(t, T, 0, before)
            parts_t.insert(0, tr[::-1])
            parts_T.insert(0, Tr[::-1])
        if after > 0:
            tr, Tr = _reflect(t, T, len(t) - 1, after)
            parts_t.append(tr[::-1])
            parts_T.append(Tr[::-1])
        fit = Trajectory(np.concatenate(parts_t) - start, np.concatenate(parts_T), traj.name)
        self.spline: SplitPoseSpline = fit_pose_spline(fit, h)
        self.seconds = float(seconds)
        self.preroll = float(preroll)
        self.mount = mnt
        self._t_end = float(seconds + TAIL_S)
        s0 = self.spline.evaluate(np.zeros(1))
        R0, p_rec0 = s0.T_w_x[0, :3, :3], s0.T_w_x[0, :3, 3]
        self.R_x = R0.T if mnt is Mount.FIRST_POSE else np.eye(3)  # R_w_b = R_rec R_x
        self.dp_w = np.asarray(p0, float) - p_rec0 if mnt is Mount.FIRST_POSE else np.zeros(3)
        # fit quality on the window's own samples, and the base acceleration over the window
        w = (fit.t >= 0) & (fit.t <= seconds)
        sw = self.spline.evaluate(fit.t[w])
        res_p = sw.T_w_x[:, :3, 3] - fit.positions[w]
        res_r = so3_log(np.swapaxes(fit.rotations[w], 1, 2) @ sw.T_w_x[:, :3, :3])
        dense = self.spline.evaluate(np.linspace(0.0, seconds, max(2, int(seconds * 400) + 1)))
        self.info: dict = {
            "pattern": "recorded",
            "orientation": "upright" if mnt is Mount.FIRST_POSE else "recorded",
            **(source or {}),
            "window_s": [float(start), float(start + seconds)],
            "seconds": float(seconds),
            "mount": mnt.value,
            "p0": list(map(float, p0)) if mnt is Mount.FIRST_POSE else None,
            "preroll_s": float(preroll),
            "spline": {"order": 4, "knot_spacing_s": h, "n_knots": self.spline.num_knots},
            "sample_interval_s": dt,
            "n_samples": int(w.sum()),
            "reflected_s": {"before": round(before, 6), "after": round(after, 6)},
            "fit_residual_rms": {"position_mm": float(1e3 * np.sqrt(np.mean(np.sum(res_p**2, 1)))),
                                 "rotation_deg": float(np.degrees(np.sqrt(np.mean(np.sum(res_r**2, 1)))))},
            "base_accel_rms_m_s2": float(np.sqrt(np.mean(np.sum(dense.a_w**2, 1)))),
            "base_alpha_rms_rad_s2": float(np.sqrt(np.mean(np.sum(dense.alpha_x**2, 1)))),
        }

    def time_warp(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Recording time ``tau(t)`` [s] and its first two derivatives (identity for t >= 0)."""
        t = np.asarray(t, float)
        if self.preroll <= 0:
            return t, np.ones_like(t), np.zeros_like(t)
        P = self.preroll
        S, I, dS = _quintic_step((t + P) / P)
        pre = t < 0
        tau = np.where(pre, -P * (0.5 - I), t)
        return tau, np.where(pre, S, 1.0), np.where(pre, dS / P, 0.0)

    def evaluate(self, t: np.ndarray | float) -> BaseState:
        """Base kinematics at times ``t`` [s] (any order; at rest before ``-preroll``)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if len(t) and t.max() > self._t_end + 1e-9:
            raise ConfigError(f"base evaluated at t = {t.max():.4f} s, past the replayed recording "
                              f"(window end {self.seconds:g} s + {TAIL_S:g} s)")
        tau, d1, d2 = self.time_warp(t)
        s = self.spline.evaluate(tau)
        d1, d2 = d1[:, None], d2[:, None]
        omega = d1 * s.omega_x
        alpha = d2 * s.omega_x + d1**2 * s.alpha_x
        v_w = d1 * s.v_w
        a_w = d2 * s.v_w + d1**2 * s.a_w
        R = s.T_w_x[:, :3, :3] @ self.R_x
        p = s.T_w_x[:, :3, 3] + self.dp_w
        return BaseState(t, make_T(R, p), omega @ self.R_x, alpha @ self.R_x, v_w, a_w)  # R_x^T w as rows


def load_recorded_base(
    path: str | Path,
    start: float = 0.0,
    seconds: float | None = None,
    mount: Mount | str = Mount.FIRST_POSE,
    preroll: float = 1.0,
    knot_dt: float | None = None,
    p0: tuple[float, float, float] = (0.0, 0.0, 1.2),
) -> RecordedBaseMotion:
    """:class:`RecordedBaseMotion` from a TUM/EuRoC file; ``info`` names the file, its sha256 and citation."""
    path = Path(path)
    _mount(mount)  # bad arguments fail before reading
    traj = read_recording(path)
    source = {"source_file": path.name, "source_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
              "citation": recording_citation(path)}
    return RecordedBaseMotion(traj, start, seconds, mount, preroll, knot_dt, p0, source)
