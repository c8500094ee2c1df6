"""Statistics for residual analysis and effect gates: whiteness, correlation, spectra, bootstrap, BIC.

All functions take plain numpy arrays (time along axis 0, uniform sampling at
``fs`` Hz where a rate matters) and have no side effects.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal as _signal
from scipy import stats as _stats


@dataclass(frozen=True)
class LjungBox:
    """Ljung-Box portmanteau test: ``Q = n (n + 2) sum_{k=1}^{h} rho_k^2 / (n - k)`` ~ chi2(h) under whiteness."""

    q: float
    p_value: float
    lags: int


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Sample autocorrelation ``rho_k``, k = 0..max_lag, of a 1-D series (mean removed), via FFT."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    n = len(x)
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    spec = np.fft.rfft(x, nfft)
    acov = np.fft.irfft(spec * np.conj(spec), nfft)[: max_lag + 1]
    if acov[0] <= 0:
        return np.zeros(max_lag + 1)
    return acov / acov[0]


def ljung_box(x: np.ndarray, lags: int = 20) -> LjungBox:
    """Ljung-Box whiteness test of a 1-D residual series; small ``p_value`` = not white."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    lags = int(min(lags, n - 2))
    rho = autocorrelation(x, lags)[1:]
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - k)))
    return LjungBox(q=q, p_value=float(_stats.chi2.sf(q, lags)), lags=lags)


def effective_n(x: np.ndarray) -> float:
    """Effective number of independent samples of a residual series under an AR(1) model.

    ``n_eff = n (1 - rho_1) / (1 + rho_1)`` (rho_1 clipped to [0, 0.999]); for a
    2-D array the channels' counts are summed.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 2:
        return float(sum(effective_n(x[:, j]) for j in range(x.shape[1])))
    if len(x) < 3:
        return float(len(x))
    rho = float(np.clip(autocorrelation(x, 1)[1], 0.0, 0.999))
    return float(max(2.0, len(x) * (1.0 - rho) / (1.0 + rho)))


def bic(rss: float, n: float, k: int) -> float:
    """Gaussian BIC ``n log(rss / n) + k log(n)`` (lower is better); ``n`` may be an effective count."""
    n = float(n)
    return float(n * np.log(max(rss, 1e-300) / n) + k * np.log(n))


def cross_correlation(r: np.ndarray, s: np.ndarray, max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised cross-correlation ``c(k) = corr(r[t], s[t - k])``, k = -max_lag..max_lag.

    Returns ``(lags, c)``; a peak at k > 0 means ``r`` lags ``s`` by k samples.
    """
    r = np.asarray(r, dtype=float) - np.mean(r)
    s = np.asarray(s, dtype=float) - np.mean(s)
    n = len(r)
    denom = np.sqrt(np.sum(r**2) * np.sum(s**2))
    lags = np.arange(-max_lag, max_lag + 1)
    if denom <= 0:
        return lags, np.zeros(len(lags))
    full = _signal.correlate(r, s, mode="full", method="fft")  # index n-1 is lag 0
    c = full[n - 1 - max_lag : n + max_lag] / denom
    return lags, c


def signature_correlation(residual: np.ndarray, signature: np.ndarray) -> float:
    """Fraction of residual energy a signature explains linearly (multi-channel R^2 in [0, 1]).

    Regresses each residual channel (N, C) on the matching signature channel
    (N, C) with one common gain; returns ``1 - rss / tss``.
    """
    r = np.asarray(residual, dtype=float).reshape(len(residual), -1)
    s = np.asarray(signature, dtype=float).reshape(len(signature), -1)
    r = r - r.mean(axis=0)
    s = s - s.mean(axis=0)
    ss = float(np.sum(s * s))
    tss = float(np.sum(r * r))
    if ss <= 0 or tss <= 0:
        return 0.0
    gain = float(np.sum(r * s)) / ss
    return float(np.clip(1.0 - np.sum((r - gain * s) ** 2) / tss, 0.0, 1.0))


def window_rms(x: np.ndarray, fs: float, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """RMS of ``x`` (N,) or (N, C) in consecutive windows of ``window_s`` seconds.

    Returns ``(t_centre (W,), rms (W,) or (W, C))``; a partial last window is dropped.
    """
    x = np.asarray(x, dtype=float)
    w = max(1, int(round(window_s * fs)))
    nw = len(x) // w
    if nw == 0:
        return np.zeros(0), np.zeros((0,) + x.shape[1:])
    xb = x[: nw * w].reshape((nw, w) + x.shape[1:])
    return (np.arange(nw) + 0.5) * w / fs, np.sqrt(np.mean(xb**2, axis=1))


def spectrum(x: np.ndarray, fs: float, seg_s: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """Welch power spectral density of ``x`` (N,) or (N, C) per channel: ``(f Hz, psd (F,) or (F, C))``, units^2/Hz."""
    x = np.asarray(x, dtype=float)
    nper = int(min(len(x), max(16, round(seg_s * fs))))
    f, p = _signal.welch(x, fs=fs, nperseg=nper, axis=0, detrend="constant")
    return f, p


def periodogram(x: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided periodogram of ``x`` (N,) or (N, C), mean removed, rectangular window: ``(f Hz, power)``
    with ``sum(power) = var(x)`` (Parseval): the bin powers :func:`band_rms` and the model-form check sum."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean(axis=0)
    n = len(x)
    spec = np.fft.rfft(x, axis=0)
    f = np.fft.rfftfreq(n, 1.0 / fs)
    weight = np.full(len(f), 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    return f, (np.abs(spec) ** 2) * weight.reshape((-1,) + (1,) * (x.ndim - 1)) / n**2


def band_rms(x: np.ndarray, fs: float, bands: Sequence[tuple[float, float]]) -> np.ndarray:
    """RMS of ``x`` (N,) or (N, C) inside each frequency band [lo, hi) Hz, by FFT masking: (B,) or (B, C).

    The band powers of adjacent bands add up to the total (Parseval), mean excluded.
    """
    f, power = periodogram(x, fs)
    out = []
    for lo, hi in bands:
        m = (f >= lo) & (f < hi)
        out.append(np.sqrt(np.sum(power[m], axis=0)))
    return np.asarray(out)


def _block_starts(lengths: Sequence[int], block: int) -> list[np.ndarray]:
    return [np.arange(0, max(1, n - block + 1)) for n in lengths]


def block_bootstrap_means(
    series: Sequence[np.ndarray], block: int, n_boot: int = 1000, seed: int = 0
) -> np.ndarray:
    """Moving-block bootstrap distribution of the pooled mean of per-sample values.

    ``series`` is one 1-D array per recording (blocks never cross recordings);
    each replicate draws, per recording, ``ceil(n / block)`` blocks of ``block``
    consecutive samples with replacement (blocks are pooled over recordings in
    proportion to their lengths). Returns ``(n_boot,)`` replicate means.
    """
    rng = np.random.default_rng(seed)
    series = [np.asarray(s, dtype=float) for s in series if len(s) > 0]
    if not series:
        return np.zeros(n_boot)
    block = int(max(1, block))
    # per-recording block sums via cumulative sums
    sums_per_rec = []
    counts = []
    for s in series:
        b = min(block, len(s))
        c = np.concatenate([[0.0], np.cumsum(s)])
        sums_per_rec.append((c[b:] - c[:-b], b))
        counts.append(int(np.ceil(len(s) / b)))
    total = np.zeros(n_boot)
    n_tot = np.zeros(n_boot)
    for (bs, b), k in zip(sums_per_rec, counts):
        idx = rng.integers(0, len(bs), size=(n_boot, k))
        total += bs[idx].sum(axis=1)
        n_tot += k * b
    return total / n_tot


def bootstrap_lower_bound(
    series: Sequence[np.ndarray], block: int, alpha: float = 0.05, n_boot: int = 1000, seed: int = 0
) -> float:
    """One-sided ``1 - alpha`` lower confidence bound of the pooled mean by moving-block bootstrap."""
    return float(np.quantile(block_bootstrap_means(series, block, n_boot, seed), alpha))


def block_sandwich_cov(jac: np.ndarray, resid: np.ndarray, groups: np.ndarray,
                       prior_prec: np.ndarray | None = None) -> np.ndarray:
    """Cluster-robust (block sandwich) covariance of least-squares parameters.

    ``cov = (J^T J)^-1 (sum_g J_g^T r_g r_g^T J_g) (J^T J)^-1`` with rows grouped
    by time block ``groups`` (int per row): honest under residual correlation
    within a block and heteroscedasticity. ``jac`` (M, P), ``resid`` (M,).
    Scaled by ``G / (G - 1)`` for G blocks. ``prior_prec`` (P,): diagonal Gaussian prior
    precision added to the bread (``(J^T J + diag(prior_prec))^-1``, the MAP estimate's sandwich).
    """
    jac = np.asarray(jac, dtype=float)
    resid = np.asarray(resid, dtype=float)
    groups = np.asarray(groups)
    H = jac.T @ jac
    if prior_prec is not None:
        H = H + np.diag(np.asarray(prior_prec, dtype=float))
    h_inv = np.linalg.pinv(H)
    score = jac * resid[:, None]
    uniq, inv = np.unique(groups, return_inverse=True)
    gsum = np.zeros((len(uniq), jac.shape[1]))
    np.add.at(gsum, inv, score)
    meat = gsum.T @ gsum
    g = len(uniq)
    corr = g / (g - 1) if g > 1 else 1.0
    return corr * h_inv @ meat @ h_inv
