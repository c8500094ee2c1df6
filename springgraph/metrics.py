"""Trajectory error metrics (numpy/scipy only): alignment, APE, RPE, scale and gravity error.

Conventions follow evo: APE compares associated poses after aligning the
estimate to the reference; translation error ``|p_ref - p_est|`` (m), rotation
error the angle of ``R_ref^T R_est`` (deg). RPE compares relative motions
``E_ij = (T_ref_i^-1 T_ref_j)^-1 (T_est_i^-1 T_est_j)`` over pose pairs a delta
apart. Statistics carry evo's names (``rmse, mean, median, std, min, max, sse``;
``std`` is the population standard deviation, as numpy and evo).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from springgraph.errors import SpringgraphError
from springgraph.lie import inv_T, so3_log
from springgraph.trajectory import Trajectory


class MetricsError(SpringgraphError):
    """Metric inputs that cannot be evaluated (too few poses, degenerate geometry, bad delta)."""


class AlignMode(Enum):
    """How the estimate is aligned to the reference before APE/RPE."""

    SE3 = "se3"  # rotation + translation (Umeyama)
    SIM3 = "sim3"  # rotation + translation + scale (Umeyama)
    FOUR_DOF = "4dof"  # yaw about world z + translation (gravity-aligned estimates)
    NONE = "none"


class DeltaUnit(Enum):
    """Unit of the RPE delta."""

    SECONDS = "s"
    METERS = "m"  # path length travelled, as evo's ``--delta_unit m``
    FRAMES = "f"


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class Stats:
    """Summary of an error array, evo's statistic names; units of the errors."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float
    num: int

    def to_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in ("rmse", "mean", "median", "std", "min", "max", "sse", "num")}


def compute_stats(errors: np.ndarray) -> Stats:
    """Statistics of a 1-D error array (non-empty)."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise MetricsError("no errors to summarise")
    sse = float(np.sum(e * e))
    return Stats(
        rmse=float(np.sqrt(sse / e.size)),
        mean=float(np.mean(e)),
        median=float(np.median(e)),
        std=float(np.std(e)),
        min=float(np.min(e)),
        max=float(np.max(e)),
        sse=sse,
        num=int(e.size),
    )


# --------------------------------------------------------------------------- alignment


def umeyama_alignment(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991, Eqs. 40-42).

    ``src``, ``dst``: (N, 3) corresponding points. Returns ``R`` (3, 3), ``t`` (3,),
    ``s`` (1.0 when ``with_scale`` is False).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise MetricsError(f"umeyama: need matching (N, 3) point sets, got {src.shape} and {dst.shape}")
    n = src.shape[0]
    if n < 3:
        raise MetricsError(f"umeyama: need at least 3 point pairs, got {n}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float(np.sum(xs * xs) / n)
    cov = xd.T @ xs / n  # Sigma_xy, (3, 3)
    U, d, Vt = np.linalg.svd(cov)
    if d[1] <= 1e-12 * max(d[0], 1e-300) or var_s <= 0:
        raise MetricsError("umeyama: degenerate point set (all points collinear or identical)")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(d) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def yaw_alignment(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``dst ~ R_z(yaw) src + t`` (4-DoF, world z up), closed form.

    For gravity-aligned estimates: only yaw about z and translation are free.
    Returns ``R`` (3, 3) rotation about z, ``t`` (3,), ``s = 1.0``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise MetricsError(f"4-DoF alignment: need matching (N, 3) point sets, got {src.shape} and {dst.shape}")
    if src.shape[0] < 2:
        raise MetricsError(f"4-DoF alignment: need at least 2 point pairs, got {src.shape[0]}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    # maximise sum <R_z xs, xd> over yaw: tan(yaw) = sum(xs x xd)_z / sum(xs . xd)_xy
    num = float(np.sum(xs[:, 0] * xd[:, 1] - xs[:, 1] * xd[:, 0]))
    den = float(np.sum(xs[:, 0] * xd[:, 0] + xs[:, 1] * xd[:, 1]))
    if abs(num) + abs(den) <= 1e-300:
        raise MetricsError("4-DoF alignment: degenerate point set (no horizontal extent)")
    yaw = np.arctan2(num, den)
    c, s_ = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    t = mu_d - R @ mu_s
    return R, t, 1.0


@dataclass(frozen=True)
class Alignment:
    """Similarity ``x_ref = s R x_est + t`` applied to the estimate (ref/world frame)."""

    mode: AlignMode
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    s: float = 1.0

    @property
    def T(self) -> np.ndarray:
        """Rigid part as (4, 4)."""
        out = np.eye(4)
        out[:3, :3] = self.R
        out[:3, 3] = self.t
        return out

    def apply(self, traj: Trajectory) -> Trajectory:
        """Aligned copy of ``traj``: positions ``s R p + t``, rotations ``R R_w_x``."""
        return traj.transformed(self.T, self.s)

    def to_dict(self) -> dict:
        return {
            "mode": self.mode.value,
            "scale": float(self.s),
            "R": np.asarray(self.R).tolist(),
            "t": np.asarray(self.t).tolist(),
        }


def compute_alignment(ref: Trajectory, est: Trajectory, mode: AlignMode | str) -> Alignment:
    """Alignment of associated ``est`` onto ``ref`` (equal length, pose k matches pose k)."""
    mode = AlignMode(mode)
    if len(ref) != len(est):
        raise MetricsError(f"alignment needs associated trajectories of equal length, got {len(ref)} and {len(est)}")
    if mode is AlignMode.NONE:
        return Alignment(mode)
    if mode is AlignMode.FOUR_DOF:
        R, t, s = yaw_alignment(est.positions, ref.positions)
    else:
        R, t, s = umeyama_alignment(est.positions, ref.positions, with_scale=mode is AlignMode.SIM3)
    return Alignment(mode, R, t, s)


def align_trajectory(ref: Trajectory, est: Trajectory, mode: AlignMode | str) -> tuple[Trajectory, Alignment]:
    """Align associated ``est`` to ``ref``; returns ``(aligned_est, alignment)``."""
    alignment = compute_alignment(ref, est, mode)
    return alignment.apply(est), alignment


# --------------------------------------------------------------------------- APE / RPE


def _rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    if len(R) == 0:
        return np.zeros(0)
    return np.degrees(np.linalg.norm(so3_log(R), axis=-1))


@dataclass(frozen=True)
class PoseErrorResult:
    """Translation (m) and rotation (deg) errors and their statistics.

    ``t`` are the reference stamps (APE) or pair start stamps (RPE), float s.
    """

    trans: Stats
    rot_deg: Stats
    t: np.ndarray
    errors_trans: np.ndarray
    errors_rot_deg: np.ndarray

    def to_dict(self, arrays: bool = False) -> dict:
        out = {"trans": self.trans.to_dict(), "rot_deg": self.rot_deg.to_dict()}
        if arrays:
            out.update(
                t=self.t.tolist(), errors_trans=self.errors_trans.tolist(), errors_rot_deg=self.errors_rot_deg.tolist()
            )
        return out


@dataclass(frozen=True)
class RpeResult(PoseErrorResult):
    """RPE errors plus the pose pairs ``(i, j)`` (indices into the associated trajectories)."""

    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))
    delta: float = 1.0
    delta_unit: DeltaUnit = DeltaUnit.SECONDS

    def to_dict(self, arrays: bool = False) -> dict:
        out = super().to_dict(arrays)
        out.update(delta=self.delta, delta_unit=self.delta_unit.value, num_pairs=int(len(self.pairs)))
        if arrays:
            out["pairs"] = self.pairs.tolist()
        return out


def _check_equal(ref: Trajectory, est: Trajectory) -> None:
    if len(ref) != len(est):
        raise MetricsError(f"need associated trajectories of equal length, got {len(ref)} and {len(est)}")
    if len(ref) == 0:
        raise MetricsError("no associated poses")


def ape(ref: Trajectory, est: Trajectory) -> PoseErrorResult:
    """Absolute pose error of associated, already aligned ``est`` against ``ref``.

    Translation ``|p_ref - p_est|`` (m), rotation angle of ``R_ref^T R_est`` (deg).
    """
    _check_equal(ref, est)
    e_t = np.linalg.norm(ref.positions - est.positions, axis=1)
    e_r = _rotation_angle_deg(np.swapaxes(ref.rotations, -1, -2) @ est.rotations)
    return PoseErrorResult(compute_stats(e_t), compute_stats(e_r), ref.t.copy(), e_t, e_r)


def rpe_pairs(
    traj: Trajectory, delta: float, unit: DeltaUnit | str, all_pairs: bool = False, rel_tol: float = 0.1
) -> np.ndarray:
    """Index pairs ``(i, j)`` (K, 2) about ``delta`` apart along ``traj``.

    Consecutive pairs (default, as evo): ``i`` runs over ids spaced by ``delta``.
    ``all_pairs``: every ``i`` with a ``j`` whose separation is within
    ``rel_tol * delta`` of ``delta``. Seconds: elapsed time; meters: path length
    (evo's ``filter_pairs_by_path``); frames: index distance.
    """
    unit = DeltaUnit(unit)
    if not delta > 0:
        raise MetricsError(f"RPE delta must be positive, got {delta}")
    n = len(traj)
    if unit is DeltaUnit.FRAMES:
        if float(delta) != int(delta):
            raise MetricsError(f"RPE delta in frames must be an integer, got {delta}")
        d = int(delta)
        ids = np.arange(n - d) if all_pairs else np.arange(0, n, d)
        pairs = np.stack([ids, ids + d], 1) if all_pairs else np.stack([ids[:-1], ids[1:]], 1)
        return pairs.reshape(-1, 2).astype(int)
    if unit is DeltaUnit.SECONDS:
        s = traj.t - traj.t[0]
        eps = 1e-9 * max(1.0, float(delta))
    else:
        steps = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(steps)])
        eps = 0.0
    if all_pairs:
        tol = rel_tol * delta
        j = np.searchsorted(s, s + delta - eps)  # first j with s_j >= s_i + delta
        jm = np.clip(j - 1, 0, n - 1)
        jc = np.clip(j, 0, n - 1)
        pick = np.where(np.abs(s[jm] - s - delta) < np.abs(s[jc] - s - delta), jm, jc)
        i = np.arange(n)
        ok = (pick > i) & (np.abs(s[pick] - s - delta) <= tol + eps)
        return np.stack([i[ok], pick[ok]], 1).astype(int)
    if unit is DeltaUnit.SECONDS:
        ids = [0]
        while True:
            k = int(np.searchsorted(s, s[ids[-1]] + delta - eps))
            if k >= n:
                break
            ids.append(k)
    else:  # evo's consecutive path filter: an id each time the path since the last id reaches delta
        ids = []
        acc = 0.0
        for k in range(1, n):
            acc += steps[k - 1]
            if acc >= delta:
                ids.append(k)
                acc = 0.0
    ids_a = np.asarray(ids, dtype=int)
    return np.stack([ids_a[:-1], ids_a[1:]], 1).reshape(-1, 2) if len(ids_a) > 1 else np.zeros((0, 2), dtype=int)


def rpe(
    ref: Trajectory,
    est: Trajectory,
    delta: float = 1.0,
    delta_unit: DeltaUnit | str = DeltaUnit.SECONDS,
    all_pairs: bool = False,
    pairs_from_reference: bool = True,
) -> RpeResult:
    """Relative pose error over pairs ``delta`` apart (translation m, rotation deg).

    ``E_ij = (T_ref_i^-1 T_ref_j)^-1 (T_est_i^-1 T_est_j)``; pairs are picked on
    ``ref`` (``pairs_from_reference``, evo's ``--pairs_from_reference``) or on ``est``.
    ``est`` should be aligned first when its scale differs (Sim(3)).
    """
    _check_equal(ref, est)
    delta_unit = DeltaUnit(delta_unit)
    pairs = rpe_pairs(ref if pairs_from_reference else est, delta, delta_unit, all_pairs)
    if len(pairs) == 0:
        raise MetricsError(
            f"RPE: delta = {delta} {delta_unit.value} gives no pose pairs over {len(ref)} poses; use a smaller delta"
        )
    i, j = pairs[:, 0], pairs[:, 1]
    Q_rel = inv_T(ref.T[i]) @ ref.T[j]
    P_rel = inv_T(est.T[i]) @ est.T[j]
    E = inv_T(Q_rel) @ P_rel
    e_t = np.linalg.norm(E[:, :3, 3], axis=1)
    e_r = _rotation_angle_deg(E[:, :3, :3])
    return RpeResult(compute_stats(e_t), compute_stats(e_r), ref.t[i].copy(), e_t, e_r, pairs, float(delta), delta_unit)


# --------------------------------------------------------------------------- scalar errors


def scale_error(s_gt: float, s: float) -> float:
    """Relative scale error ``|s_gt - s| / s_gt`` (dimensionless); ``s_gt > 0``."""
    if not (np.isfinite(s_gt) and s_gt > 0):
        raise MetricsError(f"scale_error: true scale must be positive, got {s_gt}")
    return float(abs(s_gt - s) / s_gt)


def gravity_error_deg(g_true: np.ndarray, g_est: np.ndarray) -> float:
    """Angle (deg, in [0, 180]) between two gravity directions; magnitudes are ignored."""
    a = np.asarray(g_true, dtype=np.float64).reshape(3)
    b = np.asarray(g_est, dtype=np.float64).reshape(3)
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if not (na > 0 and nb > 0 and np.isfinite(na) and np.isfinite(nb)):
        raise MetricsError("gravity_error_deg: gravity vectors must be finite and non-zero")
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), float(a @ b))))
