"""Model-form check: is the residual left after the last accepted effect more than measurement noise?

Spectral test against the noise model (:mod:`.noise`). For a residual series ``r``
(one per held-out recording) and ``M`` noise-model draws ``n_m`` of the same length,
periodogram bins ``P_k`` (rectangular window, mean removed) are summed per frequency
band ``b`` and channel ``c``:

    ratio_bc = sum_k P_k[r] / mean_m sum_k P_k[n_m]

Under "residual = noise" each bin is ``S_k chi2_2 / 2``, so the band sum is a
weighted chi-square with Satterthwaite degrees of freedom
``nu = 2 (sum_k S_k)^2 / sum_k S_k^2`` (``S_k`` from the noise draws) and
``ratio ~ F(nu, M nu)``; ``p = F.sf(ratio)``. The same on the whole residual
(all bands, channels pooled with the metric's weights ``1 / sigma^2``; a pooled bin counted as one
scaled chi2_2, conservative for correlated channels) decides:

    unexplained = ratio_total > 1 + min_excess  and  p_total < alpha

``min_excess`` (default 0.5) is the practical floor: a residual within 1.5x the noise
power is not called structured (the noise model itself is an estimate, and spline
misfit of fast jerks adds a little). Cells (band, channel) with
``ratio > 1 + min_excess`` and ``p < alpha / n_cells`` (Bonferroni) are where the
residual lives. Under the null the false-alarm rate is at most ``alpha``, up to the F
approximation, even at ``min_excess = 0``; the pooled-bin choice makes it conservative
(about 0.01 at ``alpha = 0.05`` on coloured, cross-correlated noise,
tests/test_discovery_mismatch.py).

Gap left: ``excess = max(P_res - P_noise, 0)`` of the specific-force channels
(lateral spring-force subspace projected out, like the gap); the fraction of the
structured gap left is ``sqrt(excess_after / excess_before)`` (RMS ratio; before: the base model).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats as _st

from springgraph.discovery.data import RecordingKinematics
from springgraph.discovery.diagnostics import CHANNELS
from springgraph.discovery.greybox import GreyBoxModel, Metric
from springgraph.discovery.noise import noise_residuals, recording_noise
from springgraph.discovery.stats import periodogram


@dataclass(frozen=True)
class ModelFormConfig:
    """Knobs of the check: ``alpha`` test level, ``min_excess`` practical floor (residual power above
    ``1 + min_excess`` times the noise model's), ``n_rep`` noise-model draws, ``seed``, band edges [Hz]
    (the last band ends at the comparison band edge ``cutoff_hz``; bands above it are left out)."""

    alpha: float = 0.01
    min_excess: float = 0.5
    n_rep: int = 3
    seed: int = 0
    band_edges_hz: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0, 8.0)


@dataclass(frozen=True)
class SpectralCell:
    """One band x channel: ``ratio`` residual / noise-model power, ``p_value``, ``dof`` (Satterthwaite),
    ``excess_share`` of this cell in the residual's excess power over the noise model, all cells
    (channel powers weighted like the pooled test)."""

    band_hz: tuple[float, float]
    channel: str
    ratio: float
    p_value: float
    dof: float
    excess_share: float = 0.0

    def to_dict(self) -> dict:
        return {"band_hz": list(self.band_hz), "channel": self.channel, "ratio": self.ratio, "p_value": self.p_value,
                "dof": self.dof, "excess_share": self.excess_share}


@dataclass(frozen=True)
class ExcessTest:
    """The pooled test (``ratio``, ``p_value``, ``dof``) and all cells."""

    ratio: float
    p_value: float
    dof: float
    cells: tuple[SpectralCell, ...]


def _band_sums(series: Sequence[np.ndarray], fs: float, bands: Sequence[tuple[float, float]],
               pool: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per band (B, C): sum of bin powers over recordings, and sum of squared bin powers (for Satterthwaite).

    ``pool`` (C,): pool the channels first (bin power ``sum_c pool_c P_kc``, one column): a pooled bin is
    then treated as one scaled chi2_2, the conservative choice for correlated channels.
    """
    s1 = s2 = 0.0
    for x in series:
        f, p = periodogram(x, fs)
        if pool is not None:
            p = p @ np.asarray(pool, float)[:, None]
        m = np.stack([(f >= lo) & (f < hi) & (f > 0) for lo, hi in bands]).astype(float)  # (B, F)
        s1 = s1 + m @ p
        s2 = s2 + m @ p**2
    return np.asarray(s1), np.asarray(s2)


def _f_test(res: np.ndarray, noise_draws: np.ndarray, noise_sq: np.ndarray, n_rep: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ratio, p, dof`` of residual band power against the mean of the noise draws (arrays of equal shape)."""
    mean_noise = noise_draws.mean(axis=0)
    mean_sq = noise_sq.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(mean_noise > 0, res / mean_noise, np.inf)
        # Satterthwaite: S_k ~ noise bin power; E[P_k^2] = 2 S_k^2 for a chi2_2/2 bin, so sum S_k^2 ~ mean_sq / 2
        dof = np.where(mean_sq > 0, 2.0 * mean_noise**2 / (0.5 * mean_sq), 2.0)
    dof = np.clip(np.nan_to_num(dof, nan=2.0), 2.0, None)
    p = _st.f.sf(ratio, dof, n_rep * dof)
    return ratio, p, dof


def excess_test(residual: Sequence[np.ndarray], noise: Sequence[Sequence[np.ndarray]], fs: float,
                bands: Sequence[tuple[float, float]], channels: Sequence[str], weights: np.ndarray | None = None) -> ExcessTest:
    """Spectral test of ``residual`` (per recording (N_i, C)) against noise draws ``noise[m][i]`` (module docstring).

    ``weights`` (C,): channel weights of the pooled statistic (power multiplied by ``weights^2``; default 1).
    """
    n_rep = len(noise)
    r1, _ = _band_sums(residual, fs, bands)
    draws = [_band_sums(d, fs, bands) for d in noise]
    n1 = np.stack([d[0] for d in draws])
    n2 = np.stack([d[1] for d in draws])
    ratio, p, dof = _f_test(r1, n1, n2, n_rep)
    w2 = np.ones(r1.shape[1]) if weights is None else np.asarray(weights, float) ** 2
    whole = [(min(lo for lo, _ in bands), max(hi for _, hi in bands))]
    t1, _ = _band_sums(residual, fs, whole, w2)
    tdraws = [_band_sums(d, fs, whole, w2) for d in noise]
    t_ratio, t_p, t_dof = _f_test(t1[0], np.stack([d[0][0] for d in tdraws]), np.stack([d[1][0] for d in tdraws]), n_rep)
    excess = np.maximum(r1 - n1.mean(axis=0), 0.0) * w2[None, :]
    share = excess / max(float(excess.sum()), 1e-300)
    cells = tuple(SpectralCell((float(lo), float(hi)), channels[c], float(ratio[b, c]), float(p[b, c]), float(dof[b, c]),
                               float(share[b, c]))
                  for b, (lo, hi) in enumerate(bands) for c in range(r1.shape[1]))
    return ExcessTest(float(t_ratio[0]), float(t_p[0]), float(t_dof[0]), cells)


@dataclass
class ModelFormResult:
    """Outcome of the check (:meth:`to_dict` is the ``model_form`` entry of report.json).

    ``noise_floor_f_rms`` [m/s^2]: specific-force RMS of the noise model (projected like the gap);
    ``structured_f_rms_before/after`` [m/s^2]: RMS of the residual's excess over it, base / final model;
    ``gap_left_fraction``: their ratio (None when the base model had no excess).
    """

    unexplained: bool
    ratio: float
    p_value: float
    where: list[SpectralCell]
    cells: list[SpectralCell]
    noise_floor_f_rms: float
    structured_f_rms_before: float
    structured_f_rms_after: float
    gap_left_fraction: float | None
    mocap_noise: list[dict]
    config: ModelFormConfig
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "unexplained": self.unexplained,
            "residual_to_noise_power": self.ratio,
            "p_value": self.p_value,
            "where": [c.to_dict() for c in self.where],
            "cells": [c.to_dict() for c in self.cells],
            "noise_floor_f_rms": self.noise_floor_f_rms,
            "structured_f_rms_before": self.structured_f_rms_before,
            "structured_f_rms_after": self.structured_f_rms_after,
            "gap_left_fraction": self.gap_left_fraction,
            "mocap_noise": self.mocap_noise,
            "alpha": self.config.alpha,
            "min_excess": self.config.min_excess,
            "n_rep": self.config.n_rep,
            "notes": list(self.notes),
        }


def bands_below(edges: Sequence[float], cutoff_hz: float) -> list[tuple[float, float]]:
    """Consecutive bands of ``edges`` cut at ``cutoff_hz`` (the comparison band edge; nothing above it)."""
    e = sorted({float(v) for v in edges if v < cutoff_hz} | {float(cutoff_hz)})
    return list(zip(e[:-1], e[1:]))


def _f_power(residuals: Sequence[np.ndarray]) -> float:
    """Mean specific-force power ``mean(r_f^2)`` [(m/s^2)^2] over recordings (pooled samples)."""
    R = np.concatenate(list(residuals), axis=0)[:, :3]
    return float(np.mean(R**2))


def decide(test: ExcessTest, cfg: ModelFormConfig) -> tuple[bool, list[SpectralCell]]:
    """``unexplained`` and the cells where the residual lives (Bonferroni over the cells), largest excess first."""
    unexplained = bool(test.ratio > 1.0 + cfg.min_excess and test.p_value < cfg.alpha)
    n = max(1, len(test.cells))
    where = [c for c in test.cells if c.ratio > 1.0 + cfg.min_excess and c.p_value < cfg.alpha / n]
    where.sort(key=lambda c: -c.excess_share)
    return unexplained, where if unexplained else []


def summarise(residual_before: Sequence[np.ndarray], residual_after: Sequence[np.ndarray],
              noise_draws: Sequence[Sequence[np.ndarray]], fs: float, cutoff_hz: float, weights: np.ndarray,
              cfg: ModelFormConfig, mocap_noise: list[dict]) -> ModelFormResult:
    """The check on projected residuals (physical channels, (N_i, 6) per recording) and projected noise draws."""
    bands = bands_below(cfg.band_edges_hz, cutoff_hz)
    test = excess_test(residual_after, noise_draws, fs, bands, CHANNELS, weights)
    unexplained, where = decide(test, cfg)
    p_noise = float(np.mean([_f_power(d) for d in noise_draws]))
    ex_before = max(_f_power(residual_before) - p_noise, 0.0)
    ex_after = max(_f_power(residual_after) - p_noise, 0.0)
    frac = float(np.sqrt(ex_after / ex_before)) if ex_before > 0 else None
    notes = []
    if not unexplained and test.ratio > 1.0 + cfg.min_excess:
        notes.append("residual power above the practical floor but not significant at alpha")
    return ModelFormResult(unexplained, test.ratio, test.p_value, where, list(test.cells), float(np.sqrt(p_noise)),
                           float(np.sqrt(ex_before)), float(np.sqrt(ex_after)), frac, mocap_noise, cfg, notes)


def check_model_form(base_model: GreyBoxModel, base_x: np.ndarray, final_model: GreyBoxModel, final_x: np.ndarray,
                     metric: Metric, test: Sequence[RecordingKinematics], g_w: np.ndarray,
                     cfg: ModelFormConfig) -> ModelFormResult:
    """The check on the held-out recordings ``test``: the final model's residual against its noise model
    (:func:`noise.noise_residuals`), and the base model's residual for the gap left."""
    est = [recording_noise(r) for r in test]
    draws = noise_residuals(final_model, final_x, test, g_w, cfg.n_rep, cfg.seed, est)
    proj = [[metric.project(r) for r in d] for d in draws]
    before = [metric.project(r) for r in base_model.residuals(test, base_x)]
    after = [metric.project(r) for r in final_model.residuals(test, final_x)]
    mocap = [{"recording": r.name, "base": b.to_dict(), "camera": c.to_dict()} for r, (b, c) in zip(test, est)]
    return summarise(before, after, proj, test[0].fs, test[0].cfg.cutoff_hz, 1.0 / metric.sigma, cfg, mocap)
