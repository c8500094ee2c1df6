"""Stability gate: an effect is named only when it holds on disjoint parts of the data, not only pooled.

For the best candidate of a round (it has passed the pooled gates of :mod:`.gates`):

1. Disjoint training subsets (:func:`training_subsets`): with two or more training
   recordings, alternate recordings (``train[0::2]``, ``train[1::2]``); with one, the two
   time halves of its fit samples.
2. On each subset, the current model and the current model plus the candidate are
   refit (LM from the pooled estimates) and scored on the held-out recordings with the
   gates of the pooled fit (:func:`gates.evaluate_gates`: bootstrap bound of the held-out
   gain > 0, BIC drop, CI excluding zero), with the two size floors set to
   ``subset_min_rel_improvement`` and ``subset_bic_margin`` (default 0 both: practical
   size is the pooled fit's gate, on all the data; a subset has to show a significant
   gain and a BIC drop of its own, in the same direction, not a large one: under a
   model-form mismatch the unexplained residual dilutes every relative gain, and half
   the data carries half the evidence while the BIC penalty stays ``k log n``).
3. The candidate's parameter confidence intervals overlap between the subsets, parameter
   by parameter: ``x +- z sqrt(sigma^2 + sigma_sys^2)`` with the subset's block-sandwich
   ``sigma`` and the pooled fit's processing systematic ``sigma_sys`` (band edge and knot
   spacing, :func:`workflow.systematic_shift`), the same construction as the reported CI
   (the subsets share the processing, so its systematic is part of their disagreement).
4. The pooled fit improves *every* held-out recording (mean per-sample loss drop > 0
   on each, not only pooled).

``passed`` when all of 2-4 hold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from springgraph.discovery import stats
from springgraph.discovery.data import RecordingKinematics
from springgraph.discovery.gates import GateConfig, evaluate_gates
from springgraph.discovery.greybox import sample_loss
from springgraph.discovery.identify import Fit, bic_of, fit_full


@dataclass(frozen=True)
class StabilityConfig:
    """``enabled``: apply the gate; ``n_iter``: LM iterations of each subset refit;
    ``subset_min_rel_improvement`` [1], ``subset_bic_margin``: the size floors of a subset fit's gates
    (module docstring, 2)."""

    enabled: bool = True
    n_iter: int = 3
    subset_min_rel_improvement: float = 0.0
    subset_bic_margin: float = 0.0


@dataclass(frozen=True)
class SubsetFit:
    """The candidate on one training subset: recordings (names, and the time half when split in time),
    parameter values, CIs, and whether the subset's gates passed."""

    recordings: tuple[str, ...]
    values: tuple[float, ...]
    ci: tuple[tuple[float, float], ...]
    rel_improvement: float
    passed: bool
    gates: dict

    def to_dict(self) -> dict:
        return {"recordings": list(self.recordings), "values": list(self.values), "ci": [list(c) for c in self.ci],
                "rel_improvement": self.rel_improvement, "passed": self.passed, "gates": dict(self.gates)}


@dataclass(frozen=True)
class StabilityResult:
    """Outcome: ``subsets``, ``ci_overlap``, ``heldout_gain`` (relative loss drop per held-out recording),
    ``passed``."""

    subsets: tuple[SubsetFit, ...]
    ci_overlap: bool
    heldout_gain: tuple[float, ...]
    every_heldout_improves: bool

    @property
    def passed(self) -> bool:
        return bool(self.subsets) and all(s.passed for s in self.subsets) and self.ci_overlap and self.every_heldout_improves

    def to_dict(self) -> dict:
        return {"passed": self.passed, "ci_overlap": self.ci_overlap, "every_heldout_improves": self.every_heldout_improves,
                "heldout_gain": list(self.heldout_gain), "subsets": [s.to_dict() for s in self.subsets]}


def _time_half(rec: RecordingKinematics, half: int) -> RecordingKinematics:
    """``rec`` with only the first (``half = 0``) or second half of its fit samples in the mask."""
    idx = np.flatnonzero(rec.mask)
    keep = idx[: len(idx) // 2] if half == 0 else idx[len(idx) // 2:]
    mask = np.zeros_like(rec.mask)
    mask[keep] = True
    return replace(rec, mask=mask, name=f"{rec.name}[{'first' if half == 0 else 'second'} half]",
                   _cam_cache=rec._cam_cache)


def training_subsets(train: Sequence[RecordingKinematics]) -> list[list[RecordingKinematics]]:
    """Two disjoint subsets of the training data (module docstring, 1)."""
    train = list(train)
    if len(train) >= 2:
        return [train[0::2], train[1::2]]
    return [[_time_half(train[0], 0)], [_time_half(train[0], 1)]]


def intervals_overlap(cis: Sequence[Sequence[tuple[float, float]]]) -> bool:
    """True when, for every parameter, the intervals of all subsets share a point (``max lo <= min hi``)."""
    arr = np.asarray(cis, dtype=float)  # (S, P, 2)
    return bool(np.all(arr[:, :, 0].max(axis=0) <= arr[:, :, 1].min(axis=0)))


def per_recording_gain(loss_before: Sequence[np.ndarray], loss_after: Sequence[np.ndarray]) -> list[float]:
    """Relative drop of the mean per-sample loss on each recording, ``1 - mean(after) / mean(before)``."""
    return [float(1.0 - np.mean(a) / np.mean(b)) if np.mean(b) > 0 else 0.0 for b, a in zip(loss_before, loss_after)]


def check_stability(current: Fit, candidate: Fit, effect: str, train: Sequence[RecordingKinematics],
                    test: Sequence[RecordingKinematics], loss_before: Sequence[np.ndarray],
                    loss_after: Sequence[np.ndarray], gates: GateConfig, cfg: StabilityConfig,
                    z: float | None = None, sys_sigma: np.ndarray | None = None) -> StabilityResult:
    """Gate 2-4 of the module docstring for ``candidate`` (= ``current`` + ``effect``, fitted on all of ``train``);
    ``loss_before/after``: pooled fits' per-sample held-out losses per test recording; ``z`` the CI quantile
    (default the gates' normal ``z``); ``sys_sigma`` the effect's systematic sigma per parameter (fitted units)."""
    z = gates.z if z is None else float(z)
    sub_gates = replace(gates, min_rel_improvement=cfg.subset_min_rel_improvement, bic_margin=cfg.subset_bic_margin)
    L = current.L
    sl = candidate.model.effect_slice(effect)
    fs = test[0].fs
    subsets = []
    for sub in training_subsets(train):
        f_cur = fit_full(current.model, sub, L, current.x, n_iter=cfg.n_iter, block_s=gates.block_s)
        f_new = fit_full(candidate.model, sub, L, candidate.x, n_iter=cfg.n_iter, block_s=gates.block_s)
        n_eff = sum(stats.effective_n(r @ L) for r in f_cur.train)
        lb = sample_loss(current.model.residuals(test, f_cur.x), L)
        la = sample_loss(candidate.model.residuals(test, f_new.x), L)
        g = evaluate_gates(lb, la, bic_of(f_cur, n_eff), bic_of(f_new, n_eff), f_new.x[sl], f_new.cov[sl, sl], fs, sub_gates)
        v, s = f_new.x[sl], f_new.sigma[sl]
        if sys_sigma is not None:
            s = np.sqrt(s**2 + np.asarray(sys_sigma, float) ** 2)
        subsets.append(SubsetFit(tuple(r.name for r in sub), tuple(map(float, v)),
                                 tuple((float(a - z * b), float(a + z * b)) for a, b in zip(v, s)),
                                 g.rel_improvement, g.passed,
                                 {"bootstrap_lb": g.bootstrap_lb, "delta_bic": g.delta_bic,
                                  "passed_heldout": g.passed_heldout, "passed_bic": g.passed_bic,
                                  "ci_excludes_zero": g.ci_excludes_zero}))
    gain = per_recording_gain(loss_before, loss_after)
    return StabilityResult(tuple(subsets), intervals_overlap([s.ci for s in subsets]), tuple(gain),
                           bool(all(x > 0 for x in gain)))
