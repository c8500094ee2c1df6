"""Prescribed base motions (seed appendix patterns A-D) with exact pose, twist and acceleration.

Patterns: ``A`` pure (horizontal) translation, ``B`` pure rotation, ``C``
translation + vertical, ``D`` rotation + vertical, plus ``rest`` (base still).
Orientations (the base's attitude relative to gravity): ``upright`` (base z
up), ``side`` (base turned 90 deg about its x axis), ``inverted`` (180 deg).

Each channel (x, y, z [m]; yaw, pitch, roll [rad]) is, analytically::

    q(t) = r(t) * sum_i a_i sin(2 pi f_i t + phi_i)          smooth multi-sine, f_i in [0.2, 1.3] Hz
         + handheld * (footfalls + taps + stop-and-go moves)

``r`` is a C2 ramp from 0 (``t <= -preroll``) to 1 (``t >= 0``) so the base
starts at rest before the recording; footfalls are compact C2 dips
``A (1 - s^2)^3`` (width ~80 ms, ~1.8 Hz step rate, jittered), taps the same
with ~40 ms width at Poisson times, stop-and-go are minimum-jerk moves (jerk
discontinuous) separated by pauses. Pose: ``p_w_b = p0 + [x, y, z]``,
``R_w_b = Rz(yaw) Ry(pitch) Rx(roll) R_orient``; body angular velocity and
acceleration follow from the ZYX kinematics exactly. Everything is drawn
from ``numpy.random.default_rng(seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from springgraph.errors import ConfigError
from springgraph.lie import make_T, so3_exp

__all__ = ["Pattern", "Orientation", "BaseState", "BaseMotion", "make_base_motion", "orientation_matrix"]


class Pattern(str, Enum):
    """Seed appendix motion patterns (plus ``REST``)."""

    A = "A"  # pure translation
    B = "B"  # pure rotation
    C = "C"  # translation + vertical
    D = "D"  # rotation + vertical
    REST = "rest"  # base at rest (tests, equilibrium)


class Orientation(str, Enum):
    """Base attitude relative to gravity."""

    UPRIGHT = "upright"
    SIDE = "side"
    INVERTED = "inverted"


def orientation_matrix(orientation: Orientation | str) -> np.ndarray:
    """``R_orient`` (3,3): upright I, side Rx(90 deg), inverted Rx(180 deg)."""
    o = _enum(Orientation, orientation, "orientation")
    angle = {Orientation.UPRIGHT: 0.0, Orientation.SIDE: 0.5 * np.pi, Orientation.INVERTED: np.pi}[o]
    return so3_exp(np.array([angle, 0.0, 0.0]))


def _enum(cls, value, what: str):
    try:
        return cls(value)
    except ValueError:
        names = ", ".join(m.value for m in cls)
        raise ConfigError(f"unknown {what} {value!r} (choose from {names})") from None


@dataclass(frozen=True)
class BaseState:
    """Base kinematics at times ``t`` (N,): ``T_w_b`` (N,4,4); body ``omega_b`` [rad/s],
    ``alpha_b`` [rad/s^2]; world ``v_w``, ``a_w`` of the base origin [m/s, m/s^2]."""

    t: np.ndarray
    T_w_b: np.ndarray
    omega_b: np.ndarray
    alpha_b: np.ndarray
    v_w: np.ndarray
    a_w: np.ndarray


# ------------------------------------------------------------------ channel terms


def _smoothstep(s: np.ndarray):
    """Quintic 0->1 step ``10 s^3 - 15 s^4 + 6 s^5`` on [0, 1] and its first two s-derivatives."""
    s = np.clip(s, 0.0, 1.0)
    inside = (s > 0) & (s < 1)
    v = s**3 * (10 - 15 * s + 6 * s * s)
    d1 = np.where(inside, 30 * s**2 * (1 - s) ** 2, 0.0)
    d2 = np.where(inside, 60 * s * (1 - s) * (1 - 2 * s), 0.0)
    return v, d1, d2


def _bump(s: np.ndarray):
    """C2 compact dip ``(1 - s^2)^3`` on [-1, 1] and its first two s-derivatives."""
    inside = np.abs(s) < 1
    u = np.where(inside, 1 - s * s, 0.0)
    v = u**3
    d1 = -6 * s * u**2
    d2 = -6 * u**2 + 24 * s * s * u
    return v, np.where(inside, d1, 0.0), np.where(inside, d2, 0.0)


@dataclass
class _Channel:
    """One scalar coordinate: ramped multi-sine plus a list of compact events."""

    freqs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    amps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    bumps: list = field(default_factory=list)  # (t_center, half_width, amplitude)
    steps: list = field(default_factory=list)  # (t_start, duration, distance)

    def evaluate(self, t: np.ndarray, ramp):
        q = np.zeros_like(t)
        dq = np.zeros_like(t)
        ddq = np.zeros_like(t)
        if len(self.freqs):
            w = 2 * np.pi * self.freqs
            arg = np.outer(t, w) + self.phases
            s, c = np.sin(arg), np.cos(arg)
            m0 = s @ self.amps
            m1 = c @ (self.amps * w)
            m2 = -(s @ (self.amps * w * w))
            r0, r1, r2 = ramp
            q += r0 * m0
            dq += r1 * m0 + r0 * m1
            ddq += r2 * m0 + 2 * r1 * m1 + r0 * m2
        for tc, hw, amp in self.bumps:
            i0, i1 = np.searchsorted(t, [tc - hw, tc + hw])
            if i1 <= i0:
                continue
            v, d1, d2 = _bump((t[i0:i1] - tc) / hw)
            q[i0:i1] += amp * v
            dq[i0:i1] += amp * d1 / hw
            ddq[i0:i1] += amp * d2 / hw**2
        for ts, dur, dist in self.steps:
            v, d1, d2 = _smoothstep((t - ts) / dur)
            q += dist * v
            dq += dist * d1 / dur
            ddq += dist * d2 / dur**2
        return q, dq, ddq


# Translation channels x, y, z [m]; rotation channels yaw, pitch, roll [rad]. RMS at intensity 1.
_SMOOTH_RMS = {"x": 0.08, "y": 0.06, "z": 0.04, "yaw": np.radians(15.0), "pitch": np.radians(8.0), "roll": np.radians(8.0)}
_PATTERN_CHANNELS = {
    Pattern.A: ("x", "y"),
    Pattern.B: ("yaw", "pitch", "roll"),
    Pattern.C: ("x", "y", "z"),
    Pattern.D: ("yaw", "pitch", "roll", "z"),
    Pattern.REST: (),
}
# Footfall dips per pattern: channel -> (amplitude at intensity 1 [m or rad], alternate sign left/right).
_FOOTFALL = {
    Pattern.A: {"x": (0.006, False), "y": (0.009, True)},
    Pattern.B: {"pitch": (np.radians(1.5), False), "roll": (np.radians(1.5), True), "yaw": (np.radians(1.0), True)},
    Pattern.C: {"z": (-0.008, False), "x": (0.006, False), "y": (0.009, True)},
    Pattern.D: {"z": (-0.008, False), "pitch": (np.radians(1.5), False), "roll": (np.radians(1.5), True)},
    Pattern.REST: {},
}
_TAP_AMP = {"x": 0.005, "y": 0.005, "z": 0.005, "yaw": np.radians(2.0), "pitch": np.radians(2.0), "roll": np.radians(2.0)}
_MOVE = {Pattern.A: ("x", 0.4), Pattern.C: ("x", 0.4), Pattern.B: ("yaw", np.radians(30.0)), Pattern.D: ("yaw", np.radians(30.0))}


@dataclass
class BaseMotion:
    """Analytic base trajectory; ``evaluate(t)`` gives exact pose, twist and acceleration."""

    channels: dict
    p0: np.ndarray
    R_orient: np.ndarray
    preroll: float
    info: dict

    def evaluate(self, t: np.ndarray | float) -> BaseState:
        """Base kinematics at sorted times ``t`` [s] (any range: still before ``-preroll``)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        order = None
        if len(t) > 1 and np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            t = t[order]
        r = _smoothstep((t + self.preroll) / self.preroll) if self.preroll > 0 else (np.ones_like(t), 0 * t, 0 * t)
        ramp = (r[0], r[1] / max(self.preroll, 1e-12), r[2] / max(self.preroll, 1e-12) ** 2)
        val = {name: ch.evaluate(t, ramp) for name, ch in self.channels.items()}
        zero = (np.zeros_like(t),) * 3
        x, y, z = (val.get(n, zero) for n in ("x", "y", "z"))
        (ps, dps, ddps), (th, dth, ddth), (ph, dph, ddph) = (val.get(n, zero) for n in ("yaw", "pitch", "roll"))
        p = self.p0 + np.stack([x[0], y[0], z[0]], -1)
        v_w = np.stack([x[1], y[1], z[1]], -1)
        a_w = np.stack([x[2], y[2], z[2]], -1)
        R = (
            so3_exp(np.stack([0 * ps, 0 * ps, ps], -1))
            @ so3_exp(np.stack([0 * th, th, 0 * th], -1))
            @ so3_exp(np.stack([ph, 0 * ph, 0 * ph], -1))
        )
        sth, cth, sph, cph = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
        w = np.stack([dph - dps * sth, dth * cph + dps * cth * sph, -dth * sph + dps * cth * cph], -1)
        a = np.stack(
            [
                ddph - ddps * sth - dps * dth * cth,
                ddth * cph - dth * dph * sph + ddps * cth * sph - dps * dth * sth * sph + dps * dph * cth * cph,
                -ddth * sph - dth * dph * cph + ddps * cth * cph - dps * dth * sth * cph - dps * dph * cth * sph,
            ],
            -1,
        )
        Ro = self.R_orient
        out = BaseState(t, make_T(R @ Ro, p), w @ Ro, a @ Ro, v_w, a_w)  # (Ro^T w) as row vectors: w @ Ro
        if order is not None:
            inv = np.empty_like(order)
            inv[order] = np.arange(len(order))
            out = BaseState(*(getattr(out, f)[inv] for f in ("t", "T_w_b", "omega_b", "alpha_b", "v_w", "a_w")))
        return out


def make_base_motion(
    pattern: Pattern | str = "C",
    seconds: float = 30.0,
    seed: int = 1,
    orientation: Orientation | str = "upright",
    intensity: float = 1.0,
    handheld: float = 1.0,
    preroll: float = 1.0,
    p0: tuple[float, float, float] = (0.0, 0.0, 1.2),
) -> BaseMotion:
    """Seeded base motion for ``pattern`` over [0, seconds] (valid for any t; still before -preroll).

    ``intensity`` scales every amplitude (1 = typical handheld: ~6-8 cm / ~8-15 deg RMS
    smooth motion); ``handheld`` scales the non-smooth part (0 = smooth multi-sine only).
    """
    pat = _enum(Pattern, pattern, "pattern")
    orient = _enum(Orientation, orientation, "orientation")
    if not (np.isfinite(intensity) and intensity >= 0):
        raise ConfigError(f"intensity must be >= 0, got {intensity}")
    if not (np.isfinite(handheld) and handheld >= 0):
        raise ConfigError(f"handheld must be >= 0, got {handheld}")
    if not (np.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"seconds must be positive, got {seconds}")
    rng = np.random.default_rng(seed)
    t_end = seconds + 1.0
    channels: dict[str, _Channel] = {}
    for name in _PATTERN_CHANNELS[pat]:
        f = np.sort(rng.uniform(0.2, 1.3, size=5))
        phases = rng.uniform(0, 2 * np.pi, size=5)
        a = rng.uniform(0.5, 1.0, size=5) / f
        a *= intensity * _SMOOTH_RMS[name] / np.sqrt(0.5 * np.sum(a * a))
        channels[name] = _Channel(f, a, phases)
    n_foot = n_tap = n_move = 0
    if handheld > 0 and pat is not Pattern.REST:
        k = intensity * handheld
        # footfalls: ~1.8 Hz step rate, jittered period and amplitude
        t_f, side = rng.uniform(0.0, 0.5), 1.0
        while t_f < t_end:
            for name, (amp, alternate) in _FOOTFALL[pat].items():
                sign = side if alternate else 1.0
                channels[name].bumps.append((t_f, 0.08, k * sign * amp * rng.uniform(0.6, 1.4)))
            side = -side
            n_foot += 1
            t_f += rng.uniform(0.48, 0.64)
        # taps: Poisson times, random channel and sign
        names = list(_PATTERN_CHANNELS[pat])
        t_tap = rng.exponential(4.0)
        while t_tap < t_end:
            name = names[rng.integers(len(names))]
            channels[name].bumps.append((t_tap, 0.04, k * _TAP_AMP[name] * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.0)))
            n_tap += 1
            t_tap += rng.exponential(4.0)
        # stop-and-go: minimum-jerk moves back and forth separated by pauses
        name, dist = _MOVE[pat]
        t_m, sign = rng.uniform(0.5, 2.0), 1.0
        while t_m < t_end:
            dur = rng.uniform(1.0, 2.0)
            channels[name].steps.append((t_m, dur, k * sign * dist * rng.uniform(0.6, 1.2)))
            n_move += 1
            sign = -sign
            t_m += dur + rng.uniform(0.5, 2.0)
    info = {
        "pattern": pat.value,
        "orientation": orient.value,
        "seconds": float(seconds),
        "seed": int(seed),
        "intensity": float(intensity),
        "handheld": float(handheld),
        "preroll_s": float(preroll),
        "p0": list(map(float, p0)),
        "band_hz": [0.2, 1.3],
        "n_footfalls": n_foot,
        "n_taps": n_tap,
        "n_moves": n_move,
    }
    return BaseMotion(channels, np.array(p0, dtype=float), orientation_matrix(orient), float(preroll), info)
