"""The post-solve re-solves side by side (``post_solve_workers``; docs/estimator.md, "Post-solve re-solves").

After the main solve, the knot-spacing term (:func:`~springgraph.estimator.uncertainty.add_knot_systematic`:
two or three re-solves) and the consistency checks (:mod:`~springgraph.estimator.consistency`: the
opposite-gravity re-solve, and on clean VO the coarser base from scratch) each solve a variant of the
problem from the same result. None reads what another writes (they read the estimate, its residuals
and its noise model, never the sigmas the others widen), so they can run at once. A
:class:`PostSolvePool` runs them on threads: torch and GTSAM do their numerical work outside Python's
global interpreter lock, so two threads on two cores finish two solves about 1.45x sooner than one after
the other. Each re-solve is deterministic and owns its problem, graph and factor caches: the results are
the same as the serial run's (``tests/test_post_solve.py``); only the wall times differ.

One of them needs no solution at all: the knot term's from-scratch solve of the coarser spacing (noisy VO,
E12c) reads only the problem's inputs. The solver submits it before its own initialisation, so that it
runs on the second core beside the main solve rather than after it
(:func:`~springgraph.estimator.uncertainty.start_cold_knot_resolve`).

If the main solve fails or is interrupted (Ctrl-C), the pool's ``with`` block is left with the error: the
pool then sets its cancel event, and every re-solve still running stops at its next progress report (an LM
iteration, an initialisation start: their silent :class:`~springgraph.progress.Progress` raises
:class:`~springgraph.progress.Cancelled`), so the error reaches the caller within about one iteration
instead of after the re-solves.

With one worker (``post_solve_workers: 1``) nothing runs in a thread: :meth:`PostSolvePool.submit` defers
the call until its result is asked for, so the re-solves run in the order the stages read them, with their
nested progress bars, as before the pool existed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, TypeVar

from springgraph.progress import Progress, ProgressMode

if TYPE_CHECKING:  # type hints only: problem.py imports the solver, which imports this module
    from springgraph.estimator.problem import SpringProblem

__all__ = ["PostSolvePool", "Deferred"]

T = TypeVar("T")


class Deferred:
    """A call run when its :meth:`result` is first asked for (the serial pool's "future"); raises as the call did."""

    def __init__(self, fn: Callable[..., Any], args: tuple, kwargs: dict) -> None:
        self._call: tuple | None = (fn, args, kwargs)
        self._value: Any = None
        self._error: BaseException | None = None

    def result(self) -> Any:
        """The call's return value (computed now, the first time)."""
        if self._call is not None:
            fn, args, kwargs = self._call
            self._call = None
            try:
                self._value = fn(*args, **kwargs)
            except BaseException as e:  # re-raised to every reader, as a Future does
                self._error = e
        if self._error is not None:
            raise self._error
        return self._value


class PostSolvePool:
    """Runs post-solve re-solves on ``workers`` threads (``workers`` 1: deferred, in the caller's thread).

    Use as a context manager; :meth:`submit` returns an object with ``result()``. A re-solve run on a
    thread must not print progress (the bars are not thread-safe): it reports to
    :meth:`progress_for`'s silent progress, and the stage that waits for it counts it.
    """

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"post_solve_workers must be >= 1, got {workers}")
        self.workers = int(workers)
        self._executor = ThreadPoolExecutor(self.workers, thread_name_prefix="post-solve") if workers > 1 else None
        self._cancel = threading.Event()  # set when the pool's block is left with an error: the re-solves stop

    @property
    def concurrent(self) -> bool:
        """Whether submitted calls run on threads."""
        return self._executor is not None

    def submit(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> "Future[T] | Deferred":
        """Start ``fn(*args, **kwargs)`` on a thread (or defer it, one worker); ``.result()`` waits for it."""
        if self._executor is None:
            return Deferred(fn, args, kwargs)
        return self._executor.submit(fn, *args, **kwargs)

    def progress_for(self, problem: "SpringProblem") -> Progress:
        """Where a submitted re-solve of ``problem`` reports: ``problem.progress`` when deferred, else silent,
        and stopped (:class:`~springgraph.progress.Cancelled`) once the pool is cancelled."""
        return Progress(ProgressMode.OFF, cancel=self._cancel) if self.concurrent else problem.progress

    def close(self, cancel: bool = False) -> None:
        """Wait for the running calls, drop those not started (no stage reads them any more) and stop the
        threads; ``cancel``: first tell the running calls to stop (at their next progress report)."""
        if cancel:
            self._cancel.set()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    def __enter__(self) -> "PostSolvePool":
        return self

    def __exit__(self, exc_type: type | None, *exc: object) -> None:
        self.close(cancel=exc_type is not None)
