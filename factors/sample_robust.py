"""Per-sample Huber inside a factor of many samples: GTSAM's robust cost and linearisation, per sample.

GTSAM's ``noiseModel.Robust`` acts on a factor's *whole* whitened residual, so a per-sample Huber used to
need one ``CustomFactor`` per sample, and every factor is a Python callback per linearisation and per
error evaluation (docs/estimator.md, "Batched evaluation"). Here one factor holds a run of samples with the
same keys (:attr:`TorchFactorBatch.factor_ranges`) under a unit noise model, and the per-sample robust
weighting is done in the factor, with exactly the numbers ``Robust(Huber(k), Diagonal(sigmas))`` gives a
one-sample factor (gtsam 4.3, ``NoiseModelFactor::error`` / ``linearize``, ``Robust::WhitenSystem``).

For sample ``i`` with residual ``r_i`` (m,) and whitened residual ``w_i = r_i / sigma`` (elementwise, as
``Diagonal::whiten``: times ``1 / sigma``), ``x_i = |w_i|``, Huber's loss and weight::

    rho(x) = x^2 / 2          (x <= k),     k x - k^2 / 2    (x > k)
    q(x)   = 1                (x <= k),     k / x            (x > k)

- error (``jacobians is None``, ``graph.error``): the factor returns ``c_i w_i`` with
  ``c_i = sqrt(2 rho(x_i)) / x_i`` (1 for inliers), so the unit noise model's ``|c_i w_i|^2 / 2 = rho(x_i)``:
  the cost is ``sum_i rho(|w_i|)``, the per-sample factors' cost;
- linearisation (``jacobians`` given): it returns ``sqrt(q_i) w_i`` and ``sqrt(q_i) dw_i/d delta``, the system
  ``Robust::WhitenSystem`` makes (whiten, then scale rows and right-hand side by ``sqrtWeight(|b|)``): the
  IRLS system of the per-sample factors, so LM takes the same steps.

The two returns are not derivative and function of each other (neither are GTSAM's robust factor's
linearisation and error); ``tests/test_factors.py`` checks both against per-sample ``Robust`` factors and
the Jacobians against central differences through GTSAM's retraction. The batch keeps the raw residuals
(``evaluate``, ``physics_residuals``); the weighted arrays here are recomputed whenever the batch has
evaluated since (never stale).
"""

from __future__ import annotations

import gtsam
import numpy as np

from springgraph.factors.batch import TorchFactorBatch

__all__ = ["SampleRobust", "sample_robust_factors"]


class SampleRobust:
    """The per-sample whitened, Huber-weighted residuals and Jacobians of a batch (module docstring).

    Args:
        batch: the factor batch, its residual (N, m).
        sigmas: (m,) residual sigmas (units of the residual rows), or None for an already whitened residual.
        huber_k: Huber threshold on ``|w_i|`` (whitened units), or None for a Gaussian cost.
    """

    def __init__(self, batch: TorchFactorBatch, sigmas: np.ndarray | None, huber_k: float | None) -> None:
        self.batch = batch
        self.inv_sigmas = None if sigmas is None else 1.0 / np.asarray(sigmas, float).reshape(batch.m)
        self.huber_k = None if huber_k is None else float(huber_k)
        self._stamp_err = self._stamp_lin = -1  # batch.n_evaluations the arrays were made from
        self._r_err: np.ndarray | None = None
        self._r_lin: np.ndarray | None = None
        self._J_lin: list[np.ndarray] | None = None

    def _whitened(self) -> tuple[np.ndarray, np.ndarray]:
        """``w`` (N, m) and ``|w|`` (N,) of the batch's cached residual."""
        r = self.batch._r
        w = r if self.inv_sigmas is None else r * self.inv_sigmas
        return w, np.sqrt(np.einsum("nm,nm->n", w, w))

    def error_residual(self) -> np.ndarray:
        """``c_i w_i`` (N, m): half its squared norm is ``rho(|w_i|)``."""
        if self._stamp_err != self.batch.n_evaluations:
            w, x = self._whitened()
            if self.huber_k is not None and np.any(x > self.huber_k):
                k = self.huber_k
                out = x > k
                c = np.ones_like(x)
                with np.errstate(invalid="ignore", over="ignore"):  # an LM trial's inf residual: NaN cost, rejected
                    c[out] = np.sqrt(2.0 * k * x[out] - k * k) / x[out]
                w = w * c[:, None]
            self._r_err, self._stamp_err = w, self.batch.n_evaluations
        return self._r_err

    def linear_system(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """``sqrt(q_i) w_i`` (N, m) and ``sqrt(q_i) dw_i / d delta``, GTSAM's reweighted system, the Jacobian as one
        contiguous (N, m, d_j) array per slot j (a factor's block is then a view, no copy per callback)."""
        if self._stamp_lin != self.batch.n_evaluations:
            w, x = self._whitened()
            J = self.batch._J if self.inv_sigmas is None else self.batch._J * self.inv_sigmas[None, :, None]
            if self.huber_k is not None and np.any(x > self.huber_k):
                out = x > self.huber_k
                sw = np.ones_like(x)
                sw[out] = np.sqrt(self.huber_k / x[out])
                w, J = w * sw[:, None], J * sw[:, None, None]
            offs = self.batch.offsets
            slots = [np.ascontiguousarray(J[:, :, offs[j]: offs[j + 1]]) for j in range(len(offs) - 1)]
            self._r_lin, self._J_lin, self._stamp_lin = w, slots, self.batch.n_evaluations
        return self._r_lin, self._J_lin


def sample_robust_factors(batch: TorchFactorBatch, sigmas: np.ndarray | None,
                          huber_k: float | None) -> list[gtsam.CustomFactor]:
    """One unit-noise ``CustomFactor`` per factor range of ``batch`` with each sample's own whitening by
    ``sigmas`` (m,) (None: whitened residual) and Huber at ``huber_k`` (None: Gaussian); module docstring."""
    robust = SampleRobust(batch, sigmas, huber_k)
    return [_make_factor(batch, robust, a, b) for a, b in batch.factor_ranges]


def _make_factor(batch: TorchFactorBatch, robust: SampleRobust, a: int, b: int) -> gtsam.CustomFactor:
    fkeys = [int(k) for k in batch.keys[a]]
    fkinds = batch.kinds
    rows = batch.m * (b - a)

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        need = jacobians is not None
        if not batch._valid_for(values, fkeys, fkinds, need):
            batch.evaluate(values, jacobians=need)
        if not need:
            return robust.error_residual()[a:b].reshape(-1)
        r, slots = robust.linear_system()
        for j, Js in enumerate(slots):
            jacobians[j] = Js[a:b].reshape(rows, -1)
        return r[a:b].reshape(-1)

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(rows), fkeys, error_func)
