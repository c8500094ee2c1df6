"""The library entry point :func:`solve`: every VO segment between gaps solved, then pooled.

VO without gaps is one :class:`~springgraph.estimator.problem.SpringProblem`. VO with gaps
(:mod:`~springgraph.estimator.segments`) is one problem per segment at least ``min_vo_segment``
long, each solved on its own (memory bounded by the longest segment, not the time span), pooled
into one scale and gravity (:mod:`~springgraph.estimator.pooling`: the joint solve to first
order, one VO map). ``vo_segments: longest`` solves only the longest segment instead.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np
from torch import nn

from springgraph.estimator.config import SegmentPolicy, SolveConfig, SolveResult
from springgraph.estimator.pooling import pool_results
from springgraph.estimator.problem import SpringProblem
from springgraph.estimator.segments import pooled_summary, usable_segments
from springgraph.progress import Progress, as_progress
from springgraph.trajectory import Trajectory

__all__ = ["solve"]


def _segment_row(row: dict, result: SolveResult) -> dict:
    """A ``segments`` row of ``result.json`` with the segment's own estimate beside its span."""
    return dict(row, scale=float(result.scale), scale_sigma=float(result.scale_sigma),
                gravity_vo=np.asarray(result.gravity_vo, float).tolist(),
                gravity_sigma_deg=float(result.gravity_sigma_deg), reliable=bool(result.reliable),
                cost=float(result.cost))


def solve(vo: Trajectory, model: nn.Module, config: SolveConfig | None = None,
          progress: Progress | Callable[[str], None] | None = None) -> SolveResult:
    """Solve ``vo`` (VO units, any frame) with ``model``: every segment between gaps, pooled (module docstring)."""
    cfg = config or SolveConfig()
    progress = as_progress(progress)
    ranges, sel = usable_segments(vo, cfg.max_vo_gap, cfg.min_vo_segment)
    if not sel.split or cfg.vo_segments is SegmentPolicy.LONGEST or len(ranges) == 1:
        return SpringProblem(vo, model, cfg, progress).solve()
    seg_cfg = replace(cfg, max_vo_gap=sel.max_gap)  # no gap inside a segment: each problem keeps it whole
    results, names = [], []
    for k, (a, b) in enumerate(ranges):
        seg_vo = vo.subset(np.arange(a, b))
        names.append(f"{k + 1} (t {seg_vo.t[0]:.2f}-{seg_vo.t[-1]:.2f} s)")
        with progress.stage(f"estimator: VO segment {k + 1}/{len(ranges)}") as bar:
            bar.note(f"t {seg_vo.t[0]:.2f}-{seg_vo.t[-1]:.2f} s, {len(seg_vo)} frames")
        results.append(SpringProblem(seg_vo, model, seg_cfg, progress).solve())
    result, pooled = pool_results(results, names, cfg.consistency_alpha, cfg.scale_rel_warn, cfg.gravity_warn_deg)
    rows, msg = pooled_summary(sel, pooled)
    solved = iter(results)
    result.segments = [_segment_row(r.to_dict(), next(solved)) if r.used else r.to_dict() for r in rows]
    # the segments' own gap warnings are about no gap (each is whole); the pooled one goes after the reasons
    head = [w for w in result.warnings if w.startswith("unreliable: ")]
    result.warnings = head + [msg] + [w for w in result.warnings if w not in head]
    return result
