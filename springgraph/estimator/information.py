"""Where the scale and gravity information came from: each time window's share of it.

At the solution, every factor ``f`` of the graph contributes ``A_f^T A_f`` to the information
``I = sum_f A_f^T A_f`` (``A_f`` its whitened Jacobian, robust weights applied, from
``graph.linearize``). With the parameters of interest ``i = (log s, tilt_1, tilt_2)`` (the
log-scale ``S(0)`` and the two gravity-tilt directions of ``G(0)``: the tangent directions
orthogonal to ``g_vo``, as :mod:`springgraph.observability`) and every other coordinate a
nuisance ``n`` (the yaw of ``G(0)`` among them), the marginal information is::

    I_marg = I_ii - I_in I_nn^-1 I_ni = M^T I M = sum_f (A_f M_f)^T (A_f M_f),   M = [1; -I_nn^-1 I_ni]

(``M_f`` the rows of ``M`` of ``f``'s variables): a sum of positive semi-definite terms, one per
factor. A data factor (physics, VO) belongs to the time window holding the mean control time of
its base controls (camera controls when it has none); every other factor (jerk prior, yaw gauge,
scale prior, user factors) is ``prior``. A window's share of the scale information is its
``(1/I_marg_00) sum_{f in window} (A_f M_f)^T (A_f M_f)``'s ``00`` entry; of the gravity
information, the trace of its tilt block over the trace of ``I_marg``'s. Shares are in [0, 1]
and, with the prior, add up to 1. ``I_nn`` is solved sparse after Jacobi scaling with a
relative ridge of :data:`RIDGE` (the trailing base controls past the last sample are nearly free).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gtsam
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from springgraph.factors import B, C, G, S

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["WINDOW_S", "RIDGE", "information_shares"]

WINDOW_S = 2.0
"""Default window length [s]."""
RIDGE = 1e-9
"""Relative ridge on the Jacobi-scaled nuisance information."""


_B_CHR, _C_CHR = gtsam.Symbol(B(0)).chr(), gtsam.Symbol(C(0)).chr()


def _tilt_basis(g_vo: np.ndarray) -> np.ndarray:
    """(3, 3): columns two unit tilt directions orthogonal to ``g_vo``, then ``g_vo`` (the yaw)."""
    g = g_vo / np.linalg.norm(g_vo)
    a = np.eye(3)[int(np.argmin(np.abs(g)))]
    u1 = np.cross(g, a)
    u1 /= np.linalg.norm(u1)
    return np.stack([u1, np.cross(g, u1), g], 1)


def _factor_time(keys: list[int], t_base: np.ndarray, camera_t0: float, camera_dt: float, camera_order: int) -> float:
    """Mean control time [s] of the base controls ``B(j)`` among ``keys`` (camera controls ``C(j)`` when it
    has none; a control's time is the centre of its support); NaN when it has neither."""
    tb, tc = [], []
    for key in keys:
        sym = gtsam.Symbol(key)
        c, j = sym.chr(), int(sym.index())
        if c == _B_CHR:
            tb.append(t_base[j])
        elif c == _C_CHR:
            tc.append(camera_t0 + (j + 1 - camera_order / 2) * camera_dt)
    return float(np.mean(tb or tc)) if (tb or tc) else float("nan")


def information_shares(problem: "SpringProblem", values: gtsam.Values, window_s: float = WINDOW_S) -> dict:
    """Per-window shares of the scale and gravity information at ``values`` (module docstring).

    Returns a JSON-able dict: ``window_s``; ``t_start``, ``t_end`` [s] of each window (from the first
    physics sample); ``scale_share``, ``gravity_share`` per window; ``prior_scale_share``,
    ``prior_gravity_share``; ``marginal_information`` (3, 3) ``I_marg`` of ``(log s, tilt_1, tilt_2)``
    [1, rad^-2] (its inverse is the marginal covariance, before any autocorrelation inflation); ``definition``.
    """
    graph = problem.graph
    spec = problem.spec
    n_data = len(spec.physics.factor_ranges) + (len(spec.vo.factor_ranges) if spec.vo is not None else 0)
    lin = graph.linearize(values)
    dims = values.dims()
    # columns: interest (S, G tilt 1, 2) first, then G's yaw, then every other variable
    order = [S(0), G(0)] + [k for k in values.keys() if k not in (S(0), G(0))]
    offset, col = {}, 0
    for k in order:
        offset[k] = col
        col += dims[k]
    n = col
    R_w_vo = values.atRot3(G(0)).matrix()
    Tg = _tilt_basis(R_w_vo.T @ np.array([0.0, 0.0, -1.0]))
    blocks = []
    rows, cols, vals = [], [], []
    r0 = 0
    for i in range(lin.size()):
        f = lin.at(i)
        A, _ = f.jacobian()
        keys = list(f.keys())
        c_idx = np.concatenate([offset[k] + np.arange(dims[k]) for k in keys])
        a = 0
        for k in keys:  # G(0) columns to the (tilt_1, tilt_2, yaw) coordinates
            if k == G(0):
                A = A.copy()
                A[:, a: a + 3] = A[:, a: a + 3] @ Tg
            a += dims[k]
        blocks.append((i, A, c_idx))
        rr, cc = np.nonzero(A)
        rows.append(rr + r0)
        cols.append(c_idx[cc])
        vals.append(A[rr, cc])
        r0 += A.shape[0]
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, n))
    H = (J.T @ J).tocsc()
    d = np.sqrt(np.maximum(H.diagonal(), 0.0))
    d[d == 0] = 1.0
    Ds = sp.diags(1.0 / d)
    Hs = (Ds @ H @ Ds).tocsc()
    k = 3
    Hnn = Hs[k:, k:] + RIDGE * sp.identity(n - k, format="csc")
    X = spla.splu(Hnn.tocsc()).solve(np.asarray(Hs[k:, :k].todense()))
    M = np.vstack([np.eye(k), -X]) / d[:, None] * d[None, :k]  # back to unscaled coordinates
    t_lo = float(problem.t_samples[0])
    t_base, cam = problem.knots.control_times(), problem.camera_spline
    n_win = max(1, int(np.ceil((float(problem.t_samples[-1]) - t_lo) / window_s - 1e-9)))
    win = np.zeros((n_win, k, k))
    prior = np.zeros((k, k))
    for i, A, c_idx in blocks:
        AM = A @ M[c_idx]
        contrib = AM.T @ AM
        t = _factor_time(list(lin.at(i).keys()), t_base, cam.t0, cam.dt, cam.order) if i < n_data else np.nan
        if np.isfinite(t):
            win[int(np.clip((t - t_lo) // window_s, 0, n_win - 1))] += contrib
        else:
            prior += contrib
    total = win.sum(0) + prior
    s_tot, g_tot = total[0, 0], np.trace(total[1:, 1:])

    def share(part: float, whole: float) -> float:
        """``part / whole``; NaN (no information at all, e.g. a static camera) without a numpy warning."""
        return float(part / whole) if whole > 0 else float("nan")

    return {
        "window_s": float(window_s),
        "t_start": [t_lo + w * window_s for w in range(n_win)],
        "t_end": [min(t_lo + (w + 1) * window_s, float(problem.t_samples[-1])) for w in range(n_win)],
        "scale_share": [share(w[0, 0], s_tot) for w in win],
        "gravity_share": [share(np.trace(w[1:, 1:]), g_tot) for w in win],
        "prior_scale_share": share(prior[0, 0], s_tot),
        "prior_gravity_share": share(np.trace(prior[1:, 1:]), g_tot),
        "marginal_information": total.tolist(),
        "definition": "share of the marginal information of log-scale and gravity tilt at the solution, per "
                      "window of data factors (docs/estimator.md, 'Information shares')",
    }
