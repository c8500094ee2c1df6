"""Progress output of long stages, the one place that prints it (on stderr, through tqdm).

Every stage that can take more than a couple of seconds (simulation, rendering, VO, the
estimator's camera fit, initialisation starts, LM iterations, post-solve re-solves,
training epochs, discovery rounds) reports through a :class:`Progress`, in one of three modes:

- ``bars`` (default when stderr is a terminal): one tqdm bar per stage; a nested stage (the
  LM run inside an initialisation start) gets its own bar below and is cleared when it ends;
- ``lines`` (default otherwise: logs, pipes, CI): one line per top-level stage when it ends
  (``"estimator: LM: 14 it in 3.2 s; cost 1234"``), nothing per iteration, nothing for nested
  stages, so a log holds a bounded number of lines;
- ``off`` (``--quiet``): nothing.

Library functions take ``progress: Progress | bool | None`` and call :func:`as_progress`
(``True``: ``auto``; ``False`` / ``None``: ``off``; a callable ``f(message)``, the older
estimator interface, is told each top-level stage's name).

A Progress made with ``cancel`` (a :class:`threading.Event`) also stops the work it reports on: once the
event is set, the next stage opened or updated raises :class:`Cancelled` (the post-solve pool's
re-solves, whose result nobody will read after the main solve failed or was interrupted).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from enum import StrEnum
from typing import Any, TextIO, TypeVar

from tqdm import tqdm

__all__ = ["ProgressMode", "Progress", "Stage", "Cancelled", "as_progress", "progress_bar"]

T = TypeVar("T")


class Cancelled(Exception):
    """The work reporting to a cancelled :class:`Progress` was stopped: its result is no longer wanted."""


class ProgressMode(StrEnum):
    """How a :class:`Progress` reports (module docstring)."""

    AUTO = "auto"  # bars on a terminal, lines otherwise
    BARS = "bars"
    LINES = "lines"
    OFF = "off"


class Stage:
    """One stage of a :class:`Progress`: a count towards ``total`` (None: unknown) and a note (cost, ...).

    Use as a context manager (``with progress.stage(...) as st: st.update(1, note="cost 12")``)
    or close it with :meth:`close`; iterating it (``Progress.iterate``) counts the items.
    """

    def __init__(self, owner: "Progress", name: str, total: int | None, unit: str, leave: bool,
                 iterable: Iterable[Any] | None = None) -> None:
        self.owner, self.name, self.total, self.unit = owner, name, total, unit
        self.depth = len(owner._stack)
        self.n = 0
        self.text = ""
        self.closed = False
        self.t0 = time.perf_counter()
        self._iterable = iterable
        self._bar: tqdm | None = None
        if owner.mode is ProgressMode.BARS:
            self._bar = tqdm(total=total, desc=name, unit=unit, file=owner.stream, leave=leave and self.depth == 0,
                             dynamic_ncols=True, mininterval=0.25)
        owner._stack.append(self)
        if self.depth == 0 and owner.callback is not None:
            owner.callback(name)

    def update(self, n: int = 1, note: str | None = None) -> None:
        """Count ``n`` more (items, iterations, starts); ``note`` replaces the stage's note."""
        self.owner.check_cancelled()
        self.n += n
        if note is not None:
            self.text = note
        if self._bar is not None:
            if note is not None:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.update(n)

    def note(self, text: str) -> None:
        """Replace the note shown with the stage (what it does now, a cost)."""
        self.owner.check_cancelled()
        self.text = text
        if self._bar is not None:
            self._bar.set_postfix_str(text)

    def set_total(self, total: int | None) -> None:
        """Change the expected count (e.g. once the number of candidates is known)."""
        self.total = total
        if self._bar is not None:
            self._bar.total = total
            self._bar.refresh()

    def close(self, failed: bool = False) -> None:
        """End the stage: the bar is closed (completed unless ``failed``), or its one line printed (``lines``)."""
        if self.closed:
            return
        self.closed = True
        owner = self.owner
        if self in owner._stack:
            owner._stack.remove(self)
        if self._bar is not None:
            if not failed and self._bar.total is not None and self._bar.n < self._bar.total:
                self._bar.total = self._bar.n  # ended early (LM converged): show it complete
            self._bar.close()
        elif owner.mode is ProgressMode.LINES and self.depth == 0:
            owner.stream.write(self.line(failed) + "\n")
            owner.stream.flush()

    def line(self, failed: bool = False) -> str:
        """The stage's one-line summary (``lines`` mode)."""
        dt = time.perf_counter() - self.t0
        if failed:
            return f"{self.name}: failed after {dt:.1f} s"
        count = f"{self.n}/{self.total} {self.unit}" if self.total is not None else f"{self.n} {self.unit}"
        done = f"{count} in {dt:.1f} s" if self.n or self.total else f"done in {dt:.1f} s"
        return f"{self.name}: {done}" + (f"; {self.text}" if self.text else "")

    def __enter__(self) -> "Stage":
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: Any) -> None:
        self.close(failed=exc_type is not None)

    def __iter__(self) -> Iterator[Any]:
        if self._iterable is None:
            raise TypeError(f"stage {self.name!r} wraps no iterable")
        ok = False
        try:
            for item in self._iterable:
                yield item
                self.update(1)
            ok = True
        finally:
            self.close(failed=not ok)


class Progress:
    """Where long stages report (module docstring): ``mode`` ``auto`` | ``bars`` | ``lines`` | ``off``,
    written to ``stream`` (default ``sys.stderr``); ``callback(name)`` is told each top-level stage;
    ``cancel``: once set, opening or updating a stage raises :class:`Cancelled`."""

    def __init__(self, mode: ProgressMode | str = ProgressMode.AUTO, stream: TextIO | None = None,
                 callback: Callable[[str], None] | None = None, cancel: threading.Event | None = None) -> None:
        self.cancel = cancel
        self.stream: TextIO = stream if stream is not None else sys.stderr
        mode = ProgressMode(mode)
        if mode is ProgressMode.AUTO:
            mode = ProgressMode.BARS if _isatty(self.stream) else ProgressMode.LINES
        self.mode = mode
        self.callback = callback
        self._stack: list[Stage] = []

    @classmethod
    def off(cls) -> "Progress":
        """A Progress that prints nothing (``--quiet``)."""
        return cls(ProgressMode.OFF)

    @property
    def enabled(self) -> bool:
        """False when nothing is printed."""
        return self.mode is not ProgressMode.OFF

    def check_cancelled(self) -> None:
        """Raise :class:`Cancelled` if this Progress's ``cancel`` event is set."""
        if self.cancel is not None and self.cancel.is_set():
            raise Cancelled("cancelled")

    def stage(self, name: str, total: int | None = None, unit: str = "step", leave: bool = True) -> Stage:
        """Open a stage (nested in the open one, if any); use it as a context manager."""
        self.check_cancelled()
        return Stage(self, name, total, unit, leave)

    def iterate(self, iterable: Iterable[T], name: str, total: int | None = None, unit: str = "it") -> Iterator[T]:
        """``iterable``'s items, counted as one stage (``total`` defaults to ``len(iterable)`` where it has one)."""
        if total is None and hasattr(iterable, "__len__"):
            total = len(iterable)  # type: ignore[arg-type]
        return iter(Stage(self, name, total, unit, True, iterable))

    def __call__(self, message: str) -> None:
        """A note on the innermost open stage (the older ``progress(message)`` interface)."""
        if self._stack:
            self._stack[-1].note(message)
        elif self.callback is not None:
            self.callback(message)


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def as_progress(progress: "Progress | bool | Callable[[str], None] | None") -> Progress:
    """``progress`` as a :class:`Progress`: itself; ``True`` auto; ``False`` / ``None`` off; a callable: told
    each top-level stage's name (prints nothing itself)."""
    if isinstance(progress, Progress):
        return progress
    if progress is None or progress is False:
        return Progress.off()
    if progress is True:
        return Progress()
    if callable(progress):
        return Progress(ProgressMode.OFF, callback=progress)
    raise TypeError(f"progress must be a Progress, a bool, a callable or None, got {type(progress).__name__}")


def progress_bar(iterable: Iterable[T] | None = None, *, desc: str, total: int | None = None, unit: str = "it",
                 progress: "Progress | bool | None" = True) -> Stage:
    """A stage named ``desc`` of ``progress`` (:func:`as_progress`), the drop-in for ``tqdm(...)``: iterate it
    (with ``iterable``) or call ``update(n)`` and ``close()``."""
    p = as_progress(progress)
    if iterable is not None and total is None and hasattr(iterable, "__len__"):
        total = len(iterable)  # type: ignore[arg-type]
    return Stage(p, desc, total, unit, True, iterable)
