"""A recording plan: which rig, which base motion, how long, at which frame rate, with which VO.

:class:`RecordingPlan` states the plan (validated with the allowed ranges in the messages);
:func:`plan_base_motion` makes its base motion; :func:`linearise_plan` integrates the rig on it
(:func:`springgraph.simulator.simulate_camera`, RK4 on the plan's step grid, camera at static
equilibrium after a ``preroll`` s ramp-up, as :func:`springgraph.simulator.simulate`) and returns
the tangent-linear model of every step from ``t = 0`` (:mod:`springgraph.planning.tangent`).

Base kinds (:class:`BaseKind`): ``smooth`` is the seeded multi-sine base of
:func:`springgraph.motion.make_base_motion` (0.2-1.3 Hz, ``handheld = 0``); ``handheld`` adds
its footfalls, taps and stop-and-go moves (``handheld = 1``); a TUM/EuRoC file replays a
recorded platform trajectory (:func:`springgraph.recorded_base.load_recorded_base`, first-pose
mount). The base-motion nuisance is a B-spline perturbation of the base of order ``base_order``
(default 6, quintic, as the estimator's base spline) with knot spacing ``knot_spacing``
(default as the estimator's: ``0.30 / f_min``, ``f_min`` the rig's lowest mode, clipped to
[0.05, 0.4] s) and, optionally, the estimator's white-noise-on-jerk prior with PSDs
``jerk_psd = (m^2/s^5, rad^2/s^5)`` on third differences of its controls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from springgraph.errors import ConfigError, fmt_num
from springgraph.motion import Pattern, make_base_motion
from springgraph.physics import as_physics, auto_substeps, rig_modes
from springgraph.physics.modes import check_step_budget
from springgraph.physics.params import Physics
from springgraph.planning.tangent import StepJacobians, linearise
from springgraph.ranges import Range, check_range
from springgraph.recorded_base import load_recorded_base
from springgraph.rig import Rig
from springgraph.simulator import CameraSim, EvaluatesBase, simulate_camera

__all__ = ["BaseKind", "RecordingPlan", "PLAN_RANGES", "KNOT_FACTOR", "plan_base_motion", "default_knot_spacing",
           "plan_physics", "grid_rate", "Linearised", "linearise_plan", "GRID_FPS_MULTIPLE"]

KNOT_FACTOR = 0.30
"""Default base knot spacing ``KNOT_FACTOR / f_min`` [s], as the estimator's ``base_knot_factor``."""
GRID_FPS_MULTIPLE = 2
"""The integration grid is a multiple of this many times the frame rate (the 2x frame-rate what-if reuses it)."""
KNOT_CLIP = (0.05, 0.4)
"""Clip of the default knot spacing [s] (the estimator's)."""

PLAN_RANGES: dict[str, Range] = {
    "seconds": Range(0.0, 600.0, lo_open=True, unit="s"),
    "fps": Range(1.0, 500.0, unit="Hz"),
    "vo_noise_mm": Range(0.0, 1e4, lo_open=True, unit="mm"),
    "vo_noise_deg": Range(0.0, 90.0, lo_open=True, unit="deg"),
    "intensity": Range(0.0, 10.0, lo_open=True, unit="1"),
    "knot_spacing": Range(0.01, 10.0, unit="s"),
    "jerk_psd": Range(0.0, 1e12, lo_open=True, unit="m^2/s^5 or rad^2/s^5"),
    "min_rate_hz": Range(50.0, 1e5, unit="Hz"),
    "preroll": Range(0.0, 60.0, unit="s"),
    "base_order": Range(3, 8, unit="1"),
}
"""Allowed values of the plan's numbers (checked before any compute)."""


class BaseKind(str, Enum):
    """The simulated bases; any other ``base`` value is a trajectory file."""

    SMOOTH = "smooth"
    HANDHELD = "handheld"


@dataclass(frozen=True)
class RecordingPlan:
    """What will be recorded: ``rig``; ``base`` (``"smooth"``, ``"handheld"`` or a TUM/EuRoC path) with
    ``pattern`` (A-D), ``seed`` and ``intensity`` (amplitude scale; simulated bases only);
    ``seconds`` [s] of VO at ``fps`` [Hz] with per-axis noise ``vo_noise_mm`` [mm] on position and
    ``vo_noise_deg`` [deg] on rotation; base nuisance ``knot_spacing`` [s] (None: default, module
    docstring) of a spline of order ``base_order`` and ``jerk_psd`` (translation m^2/s^5, rotation
    rad^2/s^5; None: no prior);
    integration at >= ``min_rate_hz``; ``preroll`` [s] of base ramp-up before the first frame.
    ``base_motion``: a given base (``evaluate(t) -> BaseState`` over ``[-preroll, seconds]``, e.g. the
    bench's own) instead of making one from ``base``, which then only names it."""

    rig: Rig
    base: str = "smooth"
    pattern: str = "C"
    seconds: float = 10.0
    fps: float = 30.0
    vo_noise_mm: float = 0.5
    vo_noise_deg: float = 0.05
    intensity: float = 1.0
    seed: int = 1
    knot_spacing: float | None = None
    jerk_psd: tuple[float, float] | None = None
    min_rate_hz: float = 240.0
    preroll: float = 1.0
    base_order: int = 6
    base_motion: Any = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for name in ("seconds", "fps", "vo_noise_mm", "vo_noise_deg", "intensity", "min_rate_hz", "preroll"):
            object.__setattr__(self, name, check_range(getattr(self, name), PLAN_RANGES[name], name))
        order = check_range(self.base_order, PLAN_RANGES["base_order"], "base_order")
        if order != int(order):
            raise ConfigError(f"base_order must be a whole number, got {fmt_num(order)}")
        object.__setattr__(self, "base_order", int(order))
        if self.knot_spacing is not None:
            object.__setattr__(self, "knot_spacing", check_range(self.knot_spacing, PLAN_RANGES["knot_spacing"],
                                                                 "knot_spacing"))
        if self.jerk_psd is not None:
            if len(tuple(self.jerk_psd)) != 2:
                raise ConfigError(f"jerk_psd must be two numbers (translation m^2/s^5, rotation rad^2/s^5), "
                                  f"got {self.jerk_psd!r}")
            object.__setattr__(self, "jerk_psd", tuple(check_range(v, PLAN_RANGES["jerk_psd"], "jerk_psd")
                                                       for v in self.jerk_psd))
        try:
            Pattern(self.pattern)
        except ValueError:
            raise ConfigError(f"unknown pattern {self.pattern!r} (choose from A, B, C, D)") from None
        if self.pattern == Pattern.REST.value:
            raise ConfigError("pattern 'rest' keeps the base still: nothing to plan (choose from A, B, C, D)")
        if self.base_motion is not None:
            if not isinstance(self.base_motion, EvaluatesBase):
                raise ConfigError("base_motion must have evaluate(t) -> BaseState")
            if self.intensity != 1.0:
                raise ConfigError("intensity scales a simulated base only, not a given base_motion")
        elif not self.simulated:
            if not Path(self.base).is_file():
                raise ConfigError(f"base {self.base!r}: neither smooth, handheld nor an existing trajectory file")
            if self.intensity != 1.0:
                raise ConfigError("intensity scales a simulated base only (smooth, handheld), not a recorded file")
        if int(round(self.seconds * self.fps)) < 3:
            raise ConfigError(f"seconds * fps must give at least 3 frames, got {fmt_num(self.seconds)} s at "
                              f"{fmt_num(self.fps)} Hz")

    @property
    def simulated(self) -> bool:
        """True for the simulated bases (smooth, handheld), False for a trajectory file or a given base_motion."""
        return self.base_motion is None and self.base in (BaseKind.SMOOTH.value, BaseKind.HANDHELD.value)

    @property
    def n_frames(self) -> int:
        """VO frames at ``k / fps``, ``k = 0 .. round(seconds fps) - 1`` (as the simulator's stamps)."""
        return int(round(self.seconds * self.fps))

    def replace(self, **changes: Any) -> "RecordingPlan":
        """Copy with some fields changed (validated again)."""
        return replace(self, **changes)

    def describe(self) -> dict:
        """JSON-able summary (rig by name and fingerprint)."""
        return {"rig": self.rig.name, "rig_fingerprint": self.rig.fingerprint(), "base": self.base,
                "pattern": self.pattern, "seed": self.seed, "intensity": self.intensity, "seconds": self.seconds,
                "fps": self.fps, "vo_noise_mm": self.vo_noise_mm, "vo_noise_deg": self.vo_noise_deg,
                "knot_spacing_s": self.knot_spacing, "base_order": self.base_order, "jerk_psd": list(self.jerk_psd) if self.jerk_psd else None,
                "min_rate_hz": self.min_rate_hz, "preroll_s": self.preroll}


def plan_physics(plan: RecordingPlan) -> Physics:
    """The rig's resolved physics (its own effects applied)."""
    return as_physics(plan.rig, None)


def default_knot_spacing(rig: Rig) -> float:
    """``KNOT_FACTOR / f_min`` [s] clipped to :data:`KNOT_CLIP`, ``f_min`` [Hz] the rig's lowest mode (upright)."""
    f_min = float(np.min(rig_modes(rig)["freq_hz"]))
    return float(np.clip(KNOT_FACTOR / f_min, *KNOT_CLIP))


def plan_base_motion(plan: RecordingPlan, seconds: float | None = None) -> Any:
    """The plan's base motion over ``[0, seconds]`` (default the plan's) with its ramp-up before 0."""
    seconds = plan.seconds if seconds is None else float(seconds)
    if plan.base_motion is not None:
        if seconds > plan.seconds + 1e-9:
            raise ConfigError(f"the given base motion covers the plan's {fmt_num(plan.seconds)} s only")
        return plan.base_motion
    if plan.simulated:
        handheld = 1.0 if plan.base == BaseKind.HANDHELD.value else 0.0
        return make_base_motion(plan.pattern, seconds, plan.seed, "upright", plan.intensity, handheld,
                                preroll=plan.preroll)
    return load_recorded_base(plan.base, 0.0, seconds, preroll=plan.preroll)


@dataclass(frozen=True)
class Linearised:
    """A plan's nominal recording on the step grid ``t = k h`` (from ``t = 0``) and its tangent-linear
    model: ``jac`` (:class:`~springgraph.planning.tangent.StepJacobians`), ``camera`` the nominal
    camera on the same grid, ``r_c`` optical centre in the COM frame [m], ``steps_per_second``."""

    jac: StepJacobians
    camera: CameraSim
    r_c: np.ndarray
    steps_per_second: float

    def steps_per_frame(self, fps: float) -> int:
        """Steps between frames at ``fps`` [Hz] (the grid must hold a whole number of them)."""
        n = self.steps_per_second / fps
        if abs(n - round(n)) > 1e-6:
            raise ConfigError(f"fps {fmt_num(fps)} Hz does not divide the integration grid "
                              f"({fmt_num(self.steps_per_second)} Hz)")
        return int(round(n))


def grid_rate(plan: RecordingPlan) -> float:
    """Integration rate [Hz]: a multiple of ``GRID_FPS_MULTIPLE * fps`` at least ``min_rate_hz`` and fast
    enough for the rig's modes (:func:`springgraph.physics.auto_substeps`: RK4 error per step)."""
    f = plan.fps * GRID_FPS_MULTIPLE
    return f * auto_substeps(plan_physics(plan), f, min_rate_hz=plan.min_rate_hz)


def linearise_plan(plan: RecordingPlan, seconds: float | None = None) -> Linearised:
    """Integrate the plan's rig on its base and linearise every step of ``[0, seconds]`` (default the plan's).

    The step grid is :func:`grid_rate` (frame rates ``fps`` and ``2 fps`` share it). Raises
    :class:`ConfigError` on a too-long integration.
    """
    seconds = plan.seconds if seconds is None else float(seconds)
    phys = plan_physics(plan)
    rate = grid_rate(plan)
    h = 1.0 / rate
    n_frames = int(round(seconds * plan.fps))
    n_steps = int(round((n_frames - 1) / plan.fps * rate))
    n_pre = int(math.ceil(plan.preroll * rate - 1e-9))
    check_step_budget(n_pre + n_steps + 1, 1, rate)
    motion = plan_base_motion(plan, seconds)
    t = np.arange(-n_pre, n_steps + 1) / rate
    cam = simulate_camera(phys, motion, t, substeps=1)
    t0 = t[n_pre:]
    base_half = motion.evaluate(t0[0] - phys.time_offset + 0.5 * h * np.arange(2 * n_steps + 1))
    jac = linearise(phys, base_half, cam.state[n_pre:], t0, h)
    return Linearised(jac, cam, np.asarray(phys.r_c, float), rate)
