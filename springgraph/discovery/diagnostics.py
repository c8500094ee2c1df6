"""Where model and measurement disagree: residuals per axis, window, band; whiteness; signatures.

Residuals are ``r = y_meas - y_pred`` (N, 6) on the fit grid, channels
``[f_x, f_y, f_z]`` (m/s^2) and ``[alpha_x, alpha_y, alpha_z]`` (rad/s^2), camera frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from springgraph.discovery import stats

CHANNELS = ("f_x", "f_y", "f_z", "alpha_x", "alpha_y", "alpha_z")
DEFAULT_BANDS: tuple[tuple[float, float], ...] = ((0.0, 1.0), (1.0, 2.0), (2.0, 4.0), (4.0, 8.0), (8.0, 30.0))


def per_axis_rms(residuals: Sequence[np.ndarray]) -> dict[str, float]:
    """RMS per channel over all recordings."""
    r = np.concatenate(list(residuals), axis=0)
    return {c: float(np.sqrt(np.mean(r[:, j] ** 2))) for j, c in enumerate(CHANNELS)}


def specific_force_rms(residuals: Sequence[np.ndarray]) -> float:
    """RMS of the specific-force residual ``|r_f|`` (m/s^2): ``sqrt(mean_i sum_xyz r^2 / 3)``."""
    r = np.concatenate(list(residuals), axis=0)[:, :3]
    return float(np.sqrt(np.mean(r**2)))


def whiteness(residuals: Sequence[np.ndarray], lags: int = 20) -> dict[str, dict[str, float]]:
    """Ljung-Box Q and p per channel (recordings tested separately, worst p kept)."""
    out = {}
    for j, c in enumerate(CHANNELS):
        tests = [stats.ljung_box(r[:, j], lags) for r in residuals]
        worst = min(tests, key=lambda x: x.p_value)
        out[c] = {"q": worst.q, "p_value": worst.p_value, "lags": worst.lags}
    return out


def windows(residuals: Sequence[np.ndarray], fs: float, window_s: float = 2.0) -> list[dict]:
    """Specific-force and angular RMS per time window, per recording (``[{recording, t, f_rms, alpha_rms}]``)."""
    out = []
    for k, r in enumerate(residuals):
        t, w = stats.window_rms(r, fs, window_s)
        for i in range(len(t)):
            out.append({
                "recording": k,
                "t": float(t[i]),
                "f_rms": float(np.sqrt(np.mean(w[i, :3] ** 2))),
                "alpha_rms": float(np.sqrt(np.mean(w[i, 3:] ** 2))),
            })
    return out


def bands(residuals: Sequence[np.ndarray], fs: float, edges=DEFAULT_BANDS) -> list[dict]:
    """RMS per frequency band and channel, power-averaged over recordings."""
    edges = [(lo, min(hi, fs / 2 + 1e-9)) for lo, hi in edges if lo < fs / 2]
    power = sum(stats.band_rms(r, fs, edges) ** 2 * len(r) for r in residuals)
    n = sum(len(r) for r in residuals)
    rms = np.sqrt(power / n)
    return [
        {"band_hz": [float(lo), float(hi)], **{c: float(rms[b, j]) for j, c in enumerate(CHANNELS)}}
        for b, (lo, hi) in enumerate(edges)
    ]


def signature_scores(
    residuals: Sequence[np.ndarray], signatures: Mapping[str, Sequence[np.ndarray]], fs: float, max_lag_s: float = 0.1
) -> dict[str, dict[str, float]]:
    """For each named signature (one (N, 6) array per recording, NaN-free): explained fraction and lag.

    ``r2`` is the residual energy a single gain on the signature explains (zero
    lag); ``peak_corr`` / ``peak_lag_s`` the largest normalised cross-correlation
    over +-``max_lag_s`` (pooled channels), a lag hinting at a timing effect.
    """
    R = np.concatenate(list(residuals), axis=0)
    out = {}
    max_lag = max(1, int(round(max_lag_s * fs)))
    for name, sig in signatures.items():
        S = np.concatenate(list(sig), axis=0)
        r2 = stats.signature_correlation(R, S)
        num = np.zeros(2 * max_lag + 1)
        for r, s in zip(residuals, sig):
            for j in range(R.shape[1]):
                if np.std(s[:, j]) > 0 and np.std(r[:, j]) > 0:
                    lags, c = stats.cross_correlation(r[:, j], s[:, j], max_lag)
                    num += c * np.std(r[:, j]) * np.std(s[:, j]) * len(r)
        den = np.sqrt(np.sum(R**2) * np.sum(S**2)) + 1e-300
        c = num / den
        k = int(np.argmax(np.abs(c)))
        out[name] = {"r2": r2, "peak_corr": float(c[k]), "peak_lag_s": float((k - max_lag) / fs)}
    return out


def summarise(residuals: Sequence[np.ndarray], fs: float, signatures: Mapping[str, Sequence[np.ndarray]] | None = None) -> dict:
    """All diagnostics as one JSON-able dict."""
    d = {
        "specific_force_rms": specific_force_rms(residuals),
        "per_axis_rms": per_axis_rms(residuals),
        "whiteness": whiteness(residuals),
        "bands": bands(residuals, fs),
        "windows": windows(residuals, fs),
    }
    if signatures:
        d["signatures"] = signature_scores(residuals, signatures, fs)
    return d
