"""Batched linearisation of many ``gtsam.CustomFactor`` s through one torch call.

A :class:`TorchFactorBatch` owns a residual function ``fn(X, data) -> r`` that
is evaluated on a batch of *samples*. Sample ``n`` reads the variables with
keys ``keys[n, 0..S-1]`` (one per *slot*; all samples share the slot kinds).
A factor is a run of samples with the same key tuple; its residual is the
concatenation of its samples' residuals (so one factor per spline segment
holding all its samples, or one factor per sample, are the same code).

Jacobians come from torch autograd at zero tangent perturbation with exactly
GTSAM's retractions (gtsam 4.3, checked in ``tests/test_factors.py``)::

    Pose3:  X(delta) = X Exp(delta),  delta = [omega, v]   (Pose3.retract)
    Rot3:   R(delta) = R Exp(delta)                         (Rot3.retract)
    Vector: x(delta) = x + delta

so ``J = d r(X(delta)) / d delta |_0`` is what ``factor.linearize`` must hold. Only this first
derivative at zero is needed, so the graph is differentiated through the first-order form
``X (I + delta^)`` (:func:`retract_first_order`), which has the same value and the same first
derivative at 0 with a fraction of the torch ops (reverse mode runs once per residual row).
A batch may also hold a ``jac_fn`` (:data:`JacobianFn`): the same residual with a part of it
(the physics factor's base spline) on tangent leaves with closed-form Jacobians, which the batch
chains with reverse mode through the rest.

Cache: the first factor of a linearisation (or ``graph.error``) that finds the
cache not matching *its own* input values recomputes the whole batch at the
``Values`` it was handed, and every later factor checks its own inputs against
the stored snapshot before reading its slot (never a stale result). Residual-
only calls (``jacobians is None``) run under ``torch.no_grad``.

Inside :func:`values_pass` (a caller's promise that one ``Values`` object is not modified while
one graph call runs: the LM loop's ``graph.linearize`` / ``graph.error``), a batch checks its
cache against that object once per pass, all its keys, instead of once per factor: GTSAM hands
every factor the same object (the callbacks receive the very Python object passed in). Outside a
pass, and for any other ``Values``, the per-factor check above. The pass is per thread (post-solve
re-solves run side by side, estimator/post_solve.py); its serial numbers are unique over all threads.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from enum import Enum

import gtsam
import numpy as np
import torch

from springgraph import lie_torch as LT

__all__ = ["VarKind", "TorchFactorBatch", "read_variable", "retract_torch", "retract_first_order", "tangent_dim",
           "values_pass"]

Tensor = torch.Tensor


class _PassState(threading.local):
    """This thread's :func:`values_pass`: its ``Values`` object (None outside one) and the pass's serial
    number (from one counter over all threads, so a serial never means two passes)."""

    values: gtsam.Values | None = None
    serial: int = 0


_Pass = _PassState()
_PASS_SERIALS = itertools.count(1)  # next() on a count is atomic under the GIL


@contextmanager
def values_pass(values: gtsam.Values) -> Iterator[None]:
    """Declare ``values`` unmodified for the block (wrap one ``graph.linearize`` or ``graph.error`` call in it):
    the batches then validate their caches against it once per pass (module docstring). Every pass is new:
    a batch re-checks its keys in the next pass even on the same object (it may have been modified between)."""
    prev = _Pass.values
    _Pass.serial = next(_PASS_SERIALS)
    _Pass.values = values
    try:
        yield
    finally:
        _Pass.values = prev
        _Pass.serial = next(_PASS_SERIALS)


class VarKind(Enum):
    """Kinds of GTSAM variables a batched factor can read."""

    POSE3 = "pose3"
    ROT3 = "rot3"
    VECTOR = "vector"


def tangent_dim(kind: VarKind, vec_dim: int = 1) -> int:
    """Tangent dimension of a variable kind (``vec_dim`` for vectors)."""
    return {VarKind.POSE3: 6, VarKind.ROT3: 3, VarKind.VECTOR: vec_dim}[kind]


def read_variable(values: gtsam.Values, key: int, kind: VarKind) -> np.ndarray:
    """Numeric value of ``key``: Pose3 -> (4, 4), Rot3 -> (3, 3), Vector -> (d,)."""
    if kind is VarKind.POSE3:
        return values.atPose3(key).matrix()
    if kind is VarKind.ROT3:
        return values.atRot3(key).matrix()
    return np.atleast_1d(values.atVector(key))


def _read_token(values: gtsam.Values, key: int, kind: VarKind) -> tuple[np.ndarray, object]:
    """``key``'s value as an array (:func:`read_variable`) and a token to compare later values with
    (:func:`_unchanged`): the gtsam object itself for Pose3 / Rot3, the vector's bytes for vectors."""
    if kind is VarKind.POSE3:
        X = values.atPose3(key)
        return X.matrix(), X
    if kind is VarKind.ROT3:
        X = values.atRot3(key)
        return X.matrix(), X
    v = np.atleast_1d(values.atVector(key))
    return v, v.tobytes()


def _unchanged(values: gtsam.Values, key: int, kind: VarKind, token: object) -> bool:
    """True when ``key`` holds exactly the value ``token`` was read from (no tolerance; NaN never equal).

    GTSAM's own ``equals`` with tolerance 0 compares in C++, about 4x cheaper than reading the
    matrix into numpy and comparing there, which matters: it runs for every key of every factor.
    """
    if kind is VarKind.POSE3:
        return values.atPose3(key).equals(token, 0.0)
    if kind is VarKind.ROT3:
        return values.atRot3(key).equals(token, 0.0)
    return np.atleast_1d(values.atVector(key)).tobytes() == token


def retract_torch(X: Tensor, delta: Tensor, kind: VarKind) -> Tensor:
    """GTSAM retraction in torch (see module docstring), batched."""
    if kind is VarKind.POSE3:
        return X @ LT.se3_exp(delta)
    if kind is VarKind.ROT3:
        return X @ LT.so3_exp(delta)
    return X + delta


def retract_first_order(X: Tensor, delta: Tensor, kind: VarKind) -> Tensor:
    """:func:`retract_torch` to first order in ``delta`` (``X (I + delta^)``): the same value and the same
    first derivatives at ``delta = 0``, far fewer torch ops. Only for Jacobians at zero tangent."""
    if kind is VarKind.POSE3:
        return LT.se3_exp_first_order(X, delta)
    if kind is VarKind.ROT3:
        return LT.so3_exp_first_order(X, delta)
    return X + delta


def _as_tensor(v: np.ndarray | Tensor) -> Tensor:
    """Float data -> float64 tensor; integer data unchanged."""
    t = v if torch.is_tensor(v) else torch.as_tensor(np.asarray(v))
    return t.to(torch.float64) if t.is_floating_point() else t


ResidualFn = Callable[[list[Tensor], dict[str, Tensor]], Tensor]
JacobianFn = Callable[[list[Tensor], dict[str, Tensor]], tuple[Tensor, list[tuple[Tensor, Tensor]]]]
"""``jac_fn(X, data) -> (r, [(z, C), ...])``: the residual of ``fn`` (same values), differentiable w.r.t. the
retracted ``X`` and tangent leaves ``z`` (N, q) it made, each with its analytic Jacobian ``C = dz/d delta``
(N, q, D); the batch chains ``J = dr/d delta + sum dr/dz C`` (a part of ``fn`` with a cheap closed-form
derivative kept out of reverse mode)."""


class TorchFactorBatch:
    """One batched torch residual behind many CustomFactors.

    Args:
        fn: ``fn(X, data) -> r (N, m)``: ``X[j]`` is slot j's variable for every
            sample ((N, 4, 4) Pose3, (N, 3, 3) Rot3, (N, d) Vector), float64;
            ``data`` holds the per-sample constant tensors (leading dim N).
        kinds: kind of each slot, length S.
        keys: (N, S) integer GTSAM keys per sample.
        data: per-sample constants (numpy or torch, leading dim N).
        residual_dim: m, residual size per sample.
        vec_dims: tangent size of Vector slots, by slot index (default 1).
        group: ``"run"`` (one factor per run of samples with equal keys) or
            ``"sample"`` (one factor per sample).
        jac_fn: optional :data:`JacobianFn` used for Jacobians instead of differentiating ``fn`` whole.
    """

    def __init__(
        self,
        fn: ResidualFn,
        kinds: Sequence[VarKind],
        keys: np.ndarray,
        data: dict[str, np.ndarray | Tensor],
        residual_dim: int,
        vec_dims: dict[int, int] | None = None,
        group: str = "run",
        jac_fn: JacobianFn | None = None,
    ) -> None:
        self.fn = fn
        self.jac_fn = jac_fn
        self.kinds = list(kinds)
        self.keys = np.asarray(keys, dtype=np.int64).reshape(-1, len(self.kinds))
        self.N = self.keys.shape[0]
        self.m = int(residual_dim)
        vec_dims = vec_dims or {}
        self.dims = [tangent_dim(k, vec_dims.get(j, 1)) for j, k in enumerate(self.kinds)]
        self.offsets = np.concatenate([[0], np.cumsum(self.dims)]).astype(int)
        self.data = {k: _as_tensor(v) for k, v in data.items()}
        # unique variables per slot kind, and each sample's index into them
        self.unique_keys: dict[VarKind, list[int]] = {}
        self._slot_index: list[np.ndarray] = []
        for j, kind in enumerate(self.kinds):
            self.unique_keys.setdefault(kind, [])
            self._slot_index.append(np.zeros(0, dtype=np.int64))
        for kind in list(self.unique_keys):
            cols = [j for j, k in enumerate(self.kinds) if k is kind]
            uk, inv = np.unique(self.keys[:, cols], return_inverse=True)
            inv = inv.reshape(self.N, len(cols))
            self.unique_keys[kind] = [int(k) for k in uk]
            for c, j in enumerate(cols):
                self._slot_index[j] = inv[:, c]
        self._kind_of: dict[int, VarKind] = {k: kind for kind, klist in self.unique_keys.items() for k in klist}
        # factors: runs of equal key rows (or single samples)
        if group == "sample" or self.N == 0:
            starts = np.arange(self.N)
        else:
            change = np.any(self.keys[1:] != self.keys[:-1], axis=1)
            starts = np.concatenate([[0], 1 + np.nonzero(change)[0]])
        ends = np.concatenate([starts[1:], [self.N]]).astype(int)
        self.factor_ranges = [(int(a), int(b)) for a, b in zip(starts, ends)]
        # runs of consecutive slots of one kind and tangent size, [a, b): retracted in one call
        self.slot_runs: list[tuple[int, int]] = []
        for j, kind in enumerate(self.kinds):
            if self.slot_runs and self.kinds[j - 1] is kind and self.dims[j - 1] == self.dims[j]:
                self.slot_runs[-1] = (self.slot_runs[-1][0], j + 1)
            else:
                self.slot_runs.append((j, j + 1))
        # cache
        self._snapshot: dict[int, object] | None = None
        self._pass_valid = -1  # the _Pass.serial in which the cache is known to match the pass's values
        self._r: np.ndarray | None = None
        self._J: np.ndarray | None = None
        self.n_evaluations = 0
        self.n_linearisations = 0
        self.eval_seconds = 0.0
        self._vec_dims, self._group = vec_dims, group
        self._active: np.ndarray | None = None  # samples evaluated (set_active); None: all
        self._sub: TorchFactorBatch | None = None

    @property
    def n_active(self) -> int:
        """Samples evaluated (:meth:`set_active`)."""
        return self.N if self._active is None else len(self._active)

    def set_active(self, mask: np.ndarray) -> None:
        """Evaluate only the samples of ``mask`` (N,) from now on, the others' residuals and Jacobians read as
        zero: for a graph that has dropped some of the batch's factors (a fixed-lag smoother's
        marginalisation), whose variables the ``Values`` no longer hold."""
        mask = np.asarray(mask, bool)
        self._snapshot = self._r = self._J = None
        if mask.all():
            self._active, self._sub = None, None
            return
        idx = np.nonzero(mask)[0]
        self._active = idx
        self._sub = TorchFactorBatch(self.fn, self.kinds, self.keys[idx], {k: v[idx] for k, v in self.data.items()},
                                     self.m, self._vec_dims, self._group, self.jac_fn)

    # ------------------------------------------------------------------ evaluation
    def _read_all(self, values: gtsam.Values) -> tuple[dict[int, object], list[Tensor]]:
        snap: dict[int, object] = {}
        stacked: dict[VarKind, Tensor] = {}
        for kind, klist in self.unique_keys.items():
            arrs = []
            for k in klist:
                a, snap[k] = _read_token(values, k, kind)
                arrs.append(a)
            stacked[kind] = torch.as_tensor(np.stack(arrs), dtype=torch.float64)
        X0 = [stacked[kind][torch.as_tensor(self._slot_index[j])] for j, kind in enumerate(self.kinds)]
        return snap, X0

    def evaluate(self, values: gtsam.Values, jacobians: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals (N, m) and, if asked, Jacobians (N, m, D) at ``values``; refreshes the cache."""
        if self._sub is not None:  # only the active samples (set_active)
            r_a, J_a = self._sub.evaluate(values, jacobians)
            r = np.zeros((self.N, self.m))
            r[self._active] = r_a
            J = None
            if J_a is not None:
                J = np.zeros((self.N, self.m, int(self.offsets[-1])))
                J[self._active] = J_a
            self._snapshot, self._r, self._J = self._sub._snapshot, r, J
            self.n_evaluations += 1
            self._pass_valid = _Pass.serial if values is _Pass.values else -1
            return r, J
        t_start = time.perf_counter()
        snap, X0 = self._read_all(values)
        if jacobians:
            delta = torch.zeros(self.N, int(self.offsets[-1]), dtype=torch.float64, requires_grad=True)
            # first-order retraction: exactly the retraction's value and Jacobian at delta = 0, cheaper
            X = self._retract_runs(X0, delta)
            chains: list[tuple[Tensor, Tensor]] = []
            if self.jac_fn is not None:
                r, chains = self.jac_fn(X, self.data)
            else:
                r = self.fn(X, self.data)
            g = self._row_gradients(r, [delta] + [z for z, _ in chains])
            J = g[0]
            for gz, (_, C) in zip(g[1:], chains):
                J = J + torch.einsum("mnq,nqd->mnd", gz, C)
            J = J.permute(1, 0, 2).detach().numpy()
            r_np = r.detach().numpy()
            self.n_linearisations += 1
        else:
            with torch.no_grad():
                r_np = self.fn(X0, self.data).numpy()
            J = None
        self.n_evaluations += 1
        self.eval_seconds += time.perf_counter() - t_start
        self._snapshot, self._r, self._J = snap, np.ascontiguousarray(r_np, dtype=np.float64), J
        self._pass_valid = _Pass.serial if values is _Pass.values else -1
        return self._r, self._J

    def _row_gradients(self, r: Tensor, inputs: list[Tensor]) -> list[Tensor]:
        """``d r[:, i] / d x`` for every residual row i and input x: (m, N, dim x) each, zeros where unused."""
        eye = torch.eye(self.m, dtype=r.dtype)[:, None, :].expand(self.m, self.N, self.m)
        try:
            g = list(torch.autograd.grad(r, inputs, grad_outputs=eye, is_grads_batched=True, allow_unused=True))
        except RuntimeError:  # a model op without a batching rule: one backward per output
            rows = [torch.autograd.grad(r[:, i].sum(), inputs, retain_graph=i < self.m - 1, allow_unused=True)
                    for i in range(self.m)]
            g = [None if rows[0][j] is None else torch.stack([row[j] for row in rows], 0) for j in range(len(inputs))]
        return [torch.zeros((self.m,) + x.shape, dtype=x.dtype) if gx is None else gx for gx, x in zip(g, inputs)]

    def _retract_runs(self, X0: list[Tensor], delta: Tensor) -> list[Tensor]:
        """:func:`retract_first_order` of every slot, one call per run of consecutive slots of one kind and
        tangent size (:attr:`slot_runs`; stacked, then unbound: the same values, fewer torch ops to
        differentiate through)."""
        X: list[Tensor] = []
        sizes = [(b - a) * self.dims[a] for a, b in self.slot_runs]
        for (a, b), part in zip(self.slot_runs, delta.split(sizes, 1)):
            kind = self.kinds[a]
            if b - a == 1:
                X.append(retract_first_order(X0[a], part, kind))
            else:
                Xr = retract_first_order(torch.stack(X0[a:b], 1), part.unflatten(1, (b - a, self.dims[a])), kind)
                X.extend(Xr.unbind(1))
        return X

    def _valid_for(self, values: gtsam.Values, fkeys: Sequence[int], fkinds: Sequence[VarKind],
                   need_jac: bool) -> bool:
        """Whether the cache holds the factor's inputs ``fkeys`` at ``values`` (and Jacobians if ``need_jac``)."""
        if self._snapshot is None or (need_jac and self._J is None):
            return False
        if values is _Pass.values and _Pass.values is not None:  # inside a pass: all the batch's keys, once
            if self._pass_valid != _Pass.serial:
                if not self._unchanged_all(values):
                    return False
                self._pass_valid = _Pass.serial
            return True
        for k, kind in zip(fkeys, fkinds):
            ref = self._snapshot.get(k)
            if ref is None or not _unchanged(values, k, kind, ref):
                return False
        return True

    def _unchanged_all(self, values: gtsam.Values) -> bool:
        """Whether every variable the cache was evaluated from holds its snapshot value in ``values``."""
        kind_of = self._kind_of
        return all(_unchanged(values, k, kind_of[k], ref) for k, ref in self._snapshot.items())

    # ------------------------------------------------------------------ factors
    def factors(self, noise_model_fn: Callable[[int], gtsam.noiseModel.Base]) -> list[gtsam.CustomFactor]:
        """One ``CustomFactor`` per sample run; ``noise_model_fn(n_samples)`` gives its noise model."""
        out = []
        for a, b in self.factor_ranges:
            out.append(self._make_factor(a, b, noise_model_fn(b - a)))
        return out

    def _make_factor(self, a: int, b: int, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
        fkeys = [int(k) for k in self.keys[a]]
        fkinds = self.kinds
        offs = self.offsets
        batch = self

        def error_func(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
            need = jacobians is not None
            if not batch._valid_for(values, fkeys, fkinds, need):
                batch.evaluate(values, jacobians=need)
            r = batch._r[a:b].reshape(-1)
            if need:
                J = batch._J[a:b]  # (n, m, D)
                for j in range(len(fkeys)):
                    jacobians[j] = J[:, :, offs[j]: offs[j + 1]].reshape(-1, offs[j + 1] - offs[j])
            return r

        return gtsam.CustomFactor(noise, fkeys, error_func)
