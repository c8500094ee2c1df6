"""VO gaps: the VO stamps split into segments at gaps, before any other step of a solve.

A gap in the VO (tracking lost, frames dropped, two recordings in one file) leaves the
camera and base splines without data over its span, and both splines have knots uniform
in time: a 1000 s gap would make them as large as the span (memory grows with the time
span, not with the data) and a 20 s one lets the base drift freely between the two sides.
So a solve first splits the VO at every gap longer than ``max_vo_gap`` (default
:func:`default_max_gap`: ``max(0.25 s, 5 x`` the median frame interval``)``); segments shorter
than ``min_vo_segment`` are dropped. :func:`springgraph.estimator.solve` then solves every other
segment on its own and pools them into one scale and gravity (``vo_segments: pool``, the
default; :mod:`~springgraph.estimator.pooling`); a :class:`~springgraph.estimator.SpringProblem`
is one graph and takes the longest segment (:func:`select_vo_segment`; also ``vo_segments:
longest``). Everything is reported: :attr:`VOSegment` rows in ``result.json`` (``segments``) and
a warning naming the time left out (docs/estimator.md, "VO gaps"). Cost: O(number of stamps).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from springgraph.errors import EstimationError
from springgraph.trajectory import Trajectory, frame_interval_problem

__all__ = ["MIN_GAP_FLOOR_S", "GAP_INTERVALS", "VOSegment", "SegmentSelection", "default_max_gap", "split_at_gaps",
           "select_vo_segment", "usable_segments", "pooled_summary"]

MIN_GAP_FLOOR_S = 0.25
"""s: the default gap threshold is never below this (30 Hz VO: 7 missing frames; measured, docs/estimator.md)."""

GAP_INTERVALS = 5.0
"""The default gap threshold in median frame intervals (above :data:`MIN_GAP_FLOOR_S` for VO slower than 20 Hz)."""

USED = "solved"
TOO_SHORT = "dropped: shorter than min_vo_segment"
NOT_USED = "not used: only the longest segment is solved"
POOLED = "solved, pooled"
NOT_POOLED = "solved, not pooled: unreliable while another segment is reliable"


@dataclass(frozen=True)
class VOSegment:
    """A run of VO stamps without a gap: first and last stamp [s], number of frames, whether it was solved."""

    start: float
    end: float
    frames: int
    used: bool
    status: str  # "solved", "solved, pooled", "solved, not pooled: ...", "dropped: ..." or "not used: ..."

    @property
    def duration(self) -> float:
        """s, last minus first stamp."""
        return self.end - self.start

    def to_dict(self) -> dict:
        """Plain data for ``result.json``."""
        return dict(start=float(self.start), end=float(self.end), duration=float(self.duration),
                    frames=int(self.frames), used=bool(self.used), status=self.status)


@dataclass(frozen=True)
class SegmentSelection:
    """Outcome of :func:`select_vo_segment`: the VO to solve, every segment, the threshold [s] and the warnings."""

    vo: Trajectory
    segments: tuple[VOSegment, ...]
    max_gap: float
    warnings: tuple[str, ...]

    @property
    def split(self) -> bool:
        """True when the VO had at least one gap (more than one segment)."""
        return len(self.segments) > 1


def default_max_gap(t: np.ndarray) -> float:
    """s: ``max(MIN_GAP_FLOOR_S, GAP_INTERVALS x median(diff(t)))`` for stamps ``t`` [s]."""
    t = np.asarray(t, float)
    if len(t) < 2:
        return MIN_GAP_FLOOR_S
    return max(MIN_GAP_FLOOR_S, GAP_INTERVALS * float(np.median(np.diff(t))))


def split_at_gaps(t: np.ndarray, max_gap: float) -> list[tuple[int, int]]:
    """Index ranges ``[a, b)`` of the runs of stamps ``t`` [s] (increasing) with no step above ``max_gap`` [s]."""
    t = np.asarray(t, float)
    if len(t) == 0:
        return []
    cut = np.nonzero(np.diff(t) > max_gap)[0] + 1
    bounds = np.concatenate([[0], cut, [len(t)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _span(seg: VOSegment) -> str:
    return f"t {seg.start:.2f}-{seg.end:.2f} s"


def _listed(segs: list[VOSegment], most: int = 4) -> str:
    """``"t 30.00-40.00 s (300 frames), ..."``, at most ``most`` named."""
    parts = [f"{_span(s)} ({s.frames} frames)" for s in segs[:most]]
    if len(segs) > most:
        parts.append(f"and {len(segs) - most} more")
    return ", ".join(parts)


def select_vo_segment(vo: Trajectory, max_gap: float | None = None, min_duration: float = 2.0) -> SegmentSelection:
    """Split ``vo`` at gaps longer than ``max_gap`` [s] (None: :func:`default_max_gap`) and pick the segment to solve.

    One segment: ``vo`` itself, no warning. Several: the longest (duration, then frames) is solved,
    with a warning that names the gaps and every segment left out; segments shorter than
    ``min_duration`` [s] count as dropped. Raises :class:`EstimationError` when the VO has gaps and no
    segment is at least ``min_duration`` long (the message lists the segments).
    """
    t = vo.t
    units = frame_interval_problem(t)  # before anything is sized by the span
    if units:
        raise EstimationError(f"VO {units}")
    gap = default_max_gap(t) if max_gap is None else float(max_gap)
    ranges = split_at_gaps(t, gap)
    if len(ranges) <= 1:
        seg = VOSegment(float(t[0]), float(t[-1]), len(t), True, USED) if len(t) else None
        return SegmentSelection(vo, (seg,) if seg else (), gap, ())
    durations = np.array([t[b - 1] - t[a] for a, b in ranges])
    frames = np.array([b - a for a, b in ranges])
    best = int(np.lexsort((-frames, -durations))[0])  # longest, then most frames, then earliest
    gaps = np.diff(t)[np.diff(t) > gap]
    rows = []
    for i, (a, b) in enumerate(ranges):
        if i == best:
            status = USED
        else:
            status = TOO_SHORT if durations[i] < min_duration else NOT_USED
        rows.append(VOSegment(float(t[a]), float(t[b - 1]), int(b - a), i == best, status))
    used = rows[best]
    head = (f"VO has {len(gaps)} gap{'s' if len(gaps) > 1 else ''} longer than max_vo_gap {gap:.4g} s "
            f"(longest {gaps.max():.4g} s): split into {len(rows)} segments")
    if durations[best] < min_duration:
        raise EstimationError(f"{head}, none at least min_vo_segment {min_duration:g} s long "
                              f"(longest {used.duration:.2f} s): {_listed(rows)}")
    dropped = [r for r in rows if r.status == TOO_SHORT]
    unused = [r for r in rows if r.status == NOT_USED]
    left_out = sum(r.duration for r in dropped + unused)
    msg = (f"{head}; solved only the longest, {_span(used)} ({used.frames} frames); left out "
           f"{left_out:.3g} s of VO in {len(dropped) + len(unused)} segment{'s' if len(rows) > 2 else ''}")
    if unused:
        msg += f", not used (one graph takes one segment; springgraph.estimator.solve pools them): {_listed(unused)}"
    if dropped:
        msg += f"; dropped as shorter than min_vo_segment {min_duration:g} s: {_listed(dropped)}"
    sel = np.arange(*ranges[best])
    return SegmentSelection(vo.subset(sel), tuple(rows), gap, (msg,))


def usable_segments(vo: Trajectory, max_gap: float | None = None,
                    min_duration: float = 2.0) -> tuple[list[tuple[int, int]], SegmentSelection]:
    """Index ranges ``[a, b)`` of the segments of ``vo`` at least ``min_duration`` [s] long, and the
    :func:`select_vo_segment` outcome (threshold, rows; raises as it does when none is long enough)."""
    sel = select_vo_segment(vo, max_gap, min_duration)
    ranges = split_at_gaps(vo.t, sel.max_gap)
    return [r for r, row in zip(ranges, sel.segments) if row.status != TOO_SHORT], sel


def pooled_summary(sel: SegmentSelection, pooled: list[bool]) -> tuple[list[VOSegment], str]:
    """Rows and the warning of a pooled solve: each segment's status (pooled, not pooled, dropped) and the time
    left out; ``pooled`` is one flag per segment longer than ``min_vo_segment``, in time order."""
    flags = iter(pooled)
    rows = []
    for r in sel.segments:
        if r.status == TOO_SHORT:
            rows.append(r)
        else:
            rows.append(replace(r, used=True, status=POOLED if next(flags) else NOT_POOLED))
    n_gaps = len(rows) - 1
    longest = max(b.start - a.end for a, b in zip(rows[:-1], rows[1:]))
    dropped = [r for r in rows if r.status == TOO_SHORT]
    solved = [r for r in rows if r.status != TOO_SHORT]
    n_pooled = sum(r.status == POOLED for r in rows)
    msg = (f"VO has {n_gaps} gap{'s' if n_gaps > 1 else ''} longer than max_vo_gap {sel.max_gap:.4g} s (longest "
           f"{longest:.4g} s): split into "
           f"{len(rows)} segments; solved {len(solved)} apart and pooled {n_pooled} into one scale and gravity "
           f"(one VO map)")
    not_pooled = [r for r in rows if r.status == NOT_POOLED]
    if not_pooled:
        msg += f"; not pooled (unreliable): {_listed(not_pooled)}"
    if dropped:
        msg += (f"; dropped as shorter than min_vo_segment: {_listed(dropped)} "
                f"({sum(r.duration for r in dropped):.3g} s of VO left out)")
    return rows, msg
