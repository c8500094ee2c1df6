"""Timestamped pose sequences and time association between them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from springgraph.errors import TrajectoryError, fmt_num
from springgraph.lie import inv_T

MAX_FRAME_INTERVAL_S = 1.0
"""The longest median interval [s] between poses accepted as input (VO or a replayed recording): VO slower than
1 Hz cannot follow a spring's modes (1.5 Hz and up on the default rig), motion capture runs at 30-1000 Hz, and
such intervals are usually stamps in ms, us or ns read as seconds, whose spans (millions of seconds) would size
the splines beyond any memory."""


@dataclass(frozen=True)
class Trajectory:
    """Poses ``T_w_x`` (N, 4, 4) at strictly increasing times ``t`` (N,), float64 seconds.

    ``name`` is free text (e.g. file path) used in messages.
    """

    t: np.ndarray
    T: np.ndarray
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        T = np.asarray(self.T, dtype=np.float64)
        label = f" ({self.name})" if self.name else ""
        if t.ndim != 1 or T.shape != (len(t), 4, 4):
            raise TrajectoryError(f"trajectory{label}: need t (N,) and T (N, 4, 4), got {t.shape} and {T.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(T))):
            raise TrajectoryError(f"trajectory{label}: contains NaN or inf")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise TrajectoryError(
                f"trajectory{label}: timestamps not strictly increasing at index {i + 1} "
                f"({fmt_num(t[i])} s -> {fmt_num(t[i + 1])} s)"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "T", T)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def positions(self) -> np.ndarray:
        """Positions ``p_w_x`` (N, 3)."""
        return self.T[:, :3, 3]

    @property
    def rotations(self) -> np.ndarray:
        """Rotations ``R_w_x`` (N, 3, 3)."""
        return self.T[:, :3, :3]

    def subset(self, idx: np.ndarray) -> "Trajectory":
        """Poses at the given indices (or boolean mask), keeping the name."""
        return Trajectory(self.t[idx], self.T[idx], self.name)

    def transformed(self, T_a_w: np.ndarray, scale: float = 1.0) -> "Trajectory":
        """Left-apply a similarity: positions ``s R p + t``, rotations ``R R_w_x``."""
        T_a_w = np.asarray(T_a_w, dtype=float)
        out = self.T.copy()
        out[:, :3, :3] = T_a_w[:3, :3] @ self.T[:, :3, :3]
        out[:, :3, 3] = scale * self.T[:, :3, 3] @ T_a_w[:3, :3].T + T_a_w[:3, 3]
        return Trajectory(self.t, out, self.name)

    def relative_to(self, other: "Trajectory") -> np.ndarray:
        """``T_other^-1 T_self`` pose by pose (same length required), (N, 4, 4)."""
        if len(other) != len(self):
            raise TrajectoryError("relative_to needs trajectories of equal length")
        return inv_T(other.T) @ self.T


def frame_interval_problem(t: np.ndarray) -> str | None:
    """Why stamps ``t`` [s] are not seconds of a usable rate: a median interval above :data:`MAX_FRAME_INTERVAL_S`
    (the message says what it usually is); None when they are, or with fewer than 2 stamps."""
    t = np.asarray(t, float)
    if len(t) < 2:
        return None
    dt = float(np.median(np.diff(t)))
    if dt <= MAX_FRAME_INTERVAL_S:
        return None
    return (f"poses {dt:.4g} s apart (median; span {t[-1] - t[0]:.4g} s), more than {MAX_FRAME_INTERVAL_S:g} s: "
            f"stamps must be in seconds (TUM); stamps in ns or ms read this way (EuRoC CSV ns stamps are converted)")


def associate(
    ref: Trajectory, est: Trajectory, t_max_diff: float = 0.01, t_offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Match each ``est`` stamp (plus ``t_offset``) to the nearest ``ref`` stamp within ``t_max_diff`` s.

    Like evo's ``--t_max_diff``: each reference pose is used at most once.
    Returns index arrays ``(i_ref, i_est)`` of equal length, increasing.
    """
    t_est = est.t + t_offset
    j = np.searchsorted(ref.t, t_est)
    j0 = np.clip(j - 1, 0, len(ref) - 1)
    j1 = np.clip(j, 0, len(ref) - 1)
    pick = np.where(np.abs(ref.t[j0] - t_est) <= np.abs(ref.t[j1] - t_est), j0, j1)
    ok = np.abs(ref.t[pick] - t_est) <= t_max_diff
    i_est = np.nonzero(ok)[0]
    i_ref = pick[ok]
    # keep the first est match per ref index
    _, first = np.unique(i_ref, return_index=True)
    first = np.sort(first)
    return i_ref[first], i_est[first]
