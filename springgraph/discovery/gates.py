"""Gates against inventing effects: held-out block-bootstrap improvement, BIC, parameter CI.

A candidate effect is accepted only if, with all parameters refit jointly on the
training recordings,

1. its held-out loss improves, with the one-sided ``1 - alpha`` moving-block
   bootstrap lower bound of the mean per-sample improvement above zero
   (and the relative improvement above ``min_rel_improvement``),
2. the training BIC (effective sample count, :func:`stats.effective_n`) drops
   by more than ``bic_margin``,
3. the ``1 - alpha`` confidence interval of every one of its parameters
   excludes zero (``|theta| > z sigma`` with a block-sandwich sigma).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats as _stats

from springgraph.discovery import stats


@dataclass(frozen=True)
class GateConfig:
    """Thresholds of the gates. ``block_s``: bootstrap block length, s."""

    alpha: float = 0.05
    block_s: float = 1.0
    n_boot: int = 1000
    min_rel_improvement: float = 0.15
    bic_margin: float = 10.0
    seed: int = 0

    @property
    def z(self) -> float:
        """Two-sided normal quantile of the CI."""
        return float(_stats.norm.ppf(1.0 - self.alpha / 2.0))


@dataclass(frozen=True)
class GateResult:
    """Outcome of the three gates for one candidate (serialisable with ``to_dict``)."""

    heldout_before: float
    heldout_after: float
    rel_improvement: float
    bootstrap_lb: float
    delta_bic: float
    ci_excludes_zero: bool
    passed_heldout: bool
    passed_bic: bool

    @property
    def passed(self) -> bool:
        return self.passed_heldout and self.passed_bic and self.ci_excludes_zero

    def to_dict(self) -> dict:
        d = asdict(self)
        d["passed"] = self.passed
        return d


def ci_excludes_zero(values: np.ndarray, cov: np.ndarray, alpha: float) -> bool:
    """True when the ``1 - alpha`` confidence region of ``values`` excludes zero.

    One parameter: ``|theta| > z_{1-alpha/2} sigma``; several (e.g. a 3-vector
    offset): Wald test ``theta^T cov^-1 theta > chi2_{1-alpha}(p)``.
    """
    values = np.atleast_1d(np.asarray(values, dtype=float))
    cov = np.atleast_2d(np.asarray(cov, dtype=float))
    if not np.all(np.isfinite(cov)):
        return False
    w = float(values @ np.linalg.pinv(cov) @ values)
    return bool(w > _stats.chi2.ppf(1.0 - alpha, len(values)))


def evaluate_gates(
    loss_before: Sequence[np.ndarray],
    loss_after: Sequence[np.ndarray],
    bic_before: float,
    bic_after: float,
    values: np.ndarray,
    cov: np.ndarray,
    fs: float,
    cfg: GateConfig,
) -> GateResult:
    """Apply the gates.

    ``loss_before/after``: per held-out recording, per-sample loss (weighted
    squared residual summed over channels) without / with the candidate.
    ``values``, ``cov``: the candidate's parameters and their covariance.
    ``fs``: sample rate of the losses, Hz (sets the bootstrap block length).
    """
    diff = [np.asarray(b) - np.asarray(a) for b, a in zip(loss_before, loss_after)]
    before = float(np.mean(np.concatenate(loss_before)))
    after = float(np.mean(np.concatenate(loss_after)))
    rel = (before - after) / before if before > 0 else 0.0
    block = int(max(1, round(cfg.block_s * fs)))
    lb = stats.bootstrap_lower_bound(diff, block, cfg.alpha, cfg.n_boot, cfg.seed)
    dbic = float(bic_after - bic_before)
    return GateResult(
        heldout_before=float(np.sqrt(before)),
        heldout_after=float(np.sqrt(after)),
        rel_improvement=float(rel),
        bootstrap_lb=float(lb),
        delta_bic=dbic,
        ci_excludes_zero=ci_excludes_zero(values, cov, cfg.alpha),
        passed_heldout=bool(lb > 0.0 and rel > cfg.min_rel_improvement),
        passed_bic=bool(dbic < -cfg.bic_margin),
    )


def significantly_better(
    loss_a: Sequence[np.ndarray], loss_b: Sequence[np.ndarray], fs: float, cfg: GateConfig
) -> bool:
    """True when model ``a``'s held-out loss is below ``b``'s with bootstrap lower bound of ``b - a`` above 0.

    Used to tell candidate effects apart: two passing candidates of which neither
    is significantly better than the other are confounded by this data.
    """
    diff = [np.asarray(b) - np.asarray(a) for a, b in zip(loss_a, loss_b)]
    block = int(max(1, round(cfg.block_s * fs)))
    return bool(stats.bootstrap_lower_bound(diff, block, cfg.alpha, cfg.n_boot, cfg.seed + 1) > 0.0)
