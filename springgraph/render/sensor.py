"""Sensor noise of the rendered frames: photon shot noise plus read noise, in electrons, quantised to 8-bit DN.

Convention (one linear sensor, no tone curve): the renderer's 8-bit values are
linear digital numbers (DN); ``full_well_e`` electrons map to 255 DN, so the
conversion gain is ``g = full_well_e / 255`` [e-/DN]. For a pixel whose
noise-free value is ``S`` [DN]:

    n_e   ~ Poisson(g S)               (shot noise, electrons)
    r_e   ~ Normal(0, read_noise_e^2)  (read noise, electrons)
    DN    = clip(round((n_e + r_e) / g), 0, 255)

so, before quantisation, ``var(DN) = S / g + (read_noise_e / g)^2`` [DN^2]
(:meth:`SensorNoise.std_dn`); rounding adds ``1/12`` DN^2. The three colour
channels are independent samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from springgraph.ranges import Range, check_range

__all__ = ["FULL_WELL_RANGE", "READ_NOISE_RANGE", "SensorNoise"]

FULL_WELL_RANGE = Range(100.0, 1e6, unit="e-")
READ_NOISE_RANGE = Range(0.0, 1000.0, unit="e-")


@dataclass(frozen=True)
class SensorNoise:
    """Shot + read noise (module docstring): ``full_well_e`` [e-] at 255 DN, ``read_noise_e`` [e- rms]."""

    full_well_e: float
    read_noise_e: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "full_well_e", check_range(self.full_well_e, FULL_WELL_RANGE, "noise full well"))
        object.__setattr__(self, "read_noise_e", check_range(self.read_noise_e, READ_NOISE_RANGE, "noise read noise"))

    @property
    def gain_e_per_dn(self) -> float:
        """Conversion gain ``g = full_well_e / 255`` [e-/DN]."""
        return self.full_well_e / 255.0

    def std_dn(self, signal_dn: np.ndarray | float) -> np.ndarray | float:
        """Noise std before quantisation [DN]: ``sqrt(S / g + (read_noise_e / g)^2)``."""
        g = self.gain_e_per_dn
        return np.sqrt(np.asarray(signal_dn, dtype=float) / g + (self.read_noise_e / g) ** 2)

    def apply(self, image_dn: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy uint8 image from the noise-free ``image_dn`` (any shape, float or uint8, DN in [0, 255])."""
        g = self.gain_e_per_dn
        electrons = np.clip(np.asarray(image_dn, dtype=np.float64), 0.0, 255.0) * g
        n_e = rng.poisson(electrons).astype(np.float64)
        if self.read_noise_e > 0:
            n_e += rng.normal(0.0, self.read_noise_e, n_e.shape)
        return np.clip(np.rint(n_e / g), 0, 255).astype(np.uint8)

    def to_dict(self) -> dict:
        return {"model": "shot+read", "full_well_e": self.full_well_e, "read_noise_e": self.read_noise_e,
                "gain_e_per_dn": self.gain_e_per_dn, "dn_max": 255}
