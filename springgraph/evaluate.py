"""Library function behind ``springgraph evaluate``: associate, align, APE and RPE.

``evaluate(ref, est, ...)`` works on :class:`Trajectory` objects;
``evaluate_files`` reads TUM or EuRoC first. The result serialises to JSON with
evo-like names and renders as a text table; nothing here prints or writes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from springgraph.formats import read_trajectory
from springgraph.metrics import (
    Alignment,
    AlignMode,
    DeltaUnit,
    MetricsError,
    PoseErrorResult,
    RpeResult,
    ape,
    compute_alignment,
    rpe,
)
from springgraph.trajectory import Trajectory, associate


@dataclass(frozen=True)
class EvaluationResult:
    """APE/RPE of an estimate against a reference after association and alignment.

    ``ref_matched`` and ``est_aligned`` are the associated poses (ref world frame)
    the metrics were computed on.
    """

    ape: PoseErrorResult
    rpe: RpeResult | None
    alignment: Alignment
    matches: int
    ref_name: str
    est_name: str
    t_max_diff: float
    t_offset: float
    ref_matched: Trajectory = field(repr=False)
    est_aligned: Trajectory = field(repr=False)
    warnings: tuple[str, ...] = ()

    def to_dict(self, arrays: bool = False) -> dict:
        """JSON-ready dict with stable evo-like names (errors m and deg)."""
        out = {
            "ref_name": self.ref_name,
            "est_name": self.est_name,
            "matches": self.matches,
            "t_max_diff": self.t_max_diff,
            "t_offset": self.t_offset,
            "alignment": self.alignment.to_dict(),
            "ape_trans": self.ape.trans.to_dict(),
            "ape_rot_deg": self.ape.rot_deg.to_dict(),
            "rpe_trans": self.rpe.trans.to_dict() if self.rpe else None,
            "rpe_rot_deg": self.rpe.rot_deg.to_dict() if self.rpe else None,
            "rpe_delta": self.rpe.delta if self.rpe else None,
            "rpe_delta_unit": self.rpe.delta_unit.value if self.rpe else None,
            "rpe_pairs": int(len(self.rpe.pairs)) if self.rpe else 0,
            "warnings": list(self.warnings),
        }
        if arrays:
            out["ape_arrays"] = {k: v for k, v in self.ape.to_dict(arrays=True).items() if k not in ("trans", "rot_deg")}
            if self.rpe:
                out["rpe_arrays"] = {
                    k: v for k, v in self.rpe.to_dict(arrays=True).items() if k in ("t", "errors_trans", "errors_rot_deg", "pairs")
                }
        return out

    def table(self) -> str:
        """Human-readable summary table."""
        cols = ("rmse", "mean", "median", "std", "min", "max")
        rows = [("APE trans (m)", self.ape.trans), ("APE rot (deg)", self.ape.rot_deg)]
        if self.rpe:
            u = {"s": "s", "m": "m", "f": "frames"}[self.rpe.delta_unit.value]
            rows += [
                (f"RPE trans (m) / {self.rpe.delta:g} {u}", self.rpe.trans),
                (f"RPE rot (deg) / {self.rpe.delta:g} {u}", self.rpe.rot_deg),
            ]
        w = max(len(r[0]) for r in rows)
        lines = [f"reference: {self.ref_name}", f"estimate:  {self.est_name}"]
        lines.append(
            f"matches: {self.matches} (t_max_diff {self.t_max_diff:g} s, t_offset {self.t_offset:g} s)   "
            f"alignment: {self.alignment.mode.value}, scale {self.alignment.s:.6g}"
        )
        lines.append(" " * w + "".join(f" {c:>12}" for c in cols))
        for name, st in rows:
            lines.append(f"{name:<{w}}" + "".join(f" {getattr(st, c):12.6g}" for c in cols))
        lines.extend(f"warning: {m}" for m in self.warnings)
        return "\n".join(lines)


def evaluate(
    ref: Trajectory,
    est: Trajectory,
    align: AlignMode | str = AlignMode.SE3,
    t_max_diff: float = 0.01,
    t_offset: float = 0.0,
    delta: float = 1.0,
    delta_unit: DeltaUnit | str = DeltaUnit.SECONDS,
    all_pairs: bool = False,
) -> EvaluationResult:
    """Associate ``est`` (stamps + ``t_offset`` s) to ``ref`` within ``t_max_diff`` s, align, compute APE and RPE.

    An RPE delta longer than the matched stretch gives ``rpe=None`` and a warning.
    """
    align = AlignMode(align)
    delta_unit = DeltaUnit(delta_unit)
    i_ref, i_est = associate(ref, est, t_max_diff=t_max_diff, t_offset=t_offset)
    need = {AlignMode.SE3: 3, AlignMode.SIM3: 3, AlignMode.FOUR_DOF: 2, AlignMode.NONE: 1}[align]
    if len(i_ref) < need:
        raise MetricsError(
            f"only {len(i_ref)} of {len(est)} estimate poses match the reference within t_max_diff={t_max_diff:g} s "
            f"(t_offset={t_offset:g} s); {align.value} alignment needs {need}. "
            f"Reference spans {ref.t[0]:.3f}-{ref.t[-1]:.3f} s, estimate {est.t[0]:.3f}-{est.t[-1]:.3f} s"
        )
    ref_m = ref.subset(i_ref)
    est_m = est.subset(i_est)
    alignment = compute_alignment(ref_m, est_m, align)
    est_a = alignment.apply(est_m)
    warnings: list[str] = []
    if len(i_ref) < len(est):
        warnings.append(f"{len(est) - len(i_ref)} estimate poses had no reference pose within t_max_diff")
    ape_res = ape(ref_m, est_a)
    try:
        rpe_res: RpeResult | None = rpe(ref_m, est_a, delta, delta_unit, all_pairs=all_pairs)
    except MetricsError as exc:
        rpe_res = None
        warnings.append(str(exc))
    return EvaluationResult(
        ape=ape_res,
        rpe=rpe_res,
        alignment=alignment,
        matches=int(len(i_ref)),
        ref_name=ref.name,
        est_name=est.name,
        t_max_diff=float(t_max_diff),
        t_offset=float(t_offset),
        ref_matched=ref_m,
        est_aligned=est_a,
        warnings=tuple(warnings),
    )


def evaluate_files(ref_path: str | os.PathLike, est_path: str | os.PathLike, **kwargs) -> EvaluationResult:
    """:func:`evaluate` on two trajectory files (TUM or EuRoC each)."""
    return evaluate(read_trajectory(ref_path), read_trajectory(est_path), **kwargs)
