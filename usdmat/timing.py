"""`StageTimer`: wall-clock seconds of a run's named stages, for the report, with progress events around them."""

from __future__ import annotations

import contextlib
import time

__all__ = ["StageTimer"]


class StageTimer:
    """Times named stages of one run; `timings` is what goes into the report.

    Parameters
    ----------
    progress : callable(stage: str, done: int, total: int) or None
        Told when a stage started with ``notify=True`` begins (done 0) and ends (done 1).

    >>> timer = StageTimer()
    >>> with timer.stage("read"):
    ...     pass
    >>> sorted(timer.timings), timer.stages
    (['read'], ['read'])
    """

    def __init__(self, progress=None) -> None:
        self.progress = progress
        self.timings: dict[str, float] = {}
        self.stages: list[str] = []  # the stages that ran to the end, in order
        self._start = time.perf_counter()

    @contextlib.contextmanager
    def stage(self, name: str, *, notify: bool = False, listed: bool = True):
        """Time the block as stage `name` (seconds add up when a stage runs twice); `listed` puts it in `stages`.

        Nothing is recorded when the block raises.
        """
        if notify and self.progress is not None:
            self.progress(name, 0, 1)
        t0 = time.perf_counter()
        yield
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        if listed and name not in self.stages:
            self.stages.append(name)
        if notify and self.progress is not None:
            self.progress(name, 1, 1)

    def add(self, timings: dict[str, float]) -> None:
        """Record the sub-stage timings a stage reported itself (e.g. "delight.fine")."""
        self.timings.update(timings)

    def finish(self) -> dict[str, float]:
        """`timings` with "total", the seconds since the timer was made."""
        self.timings["total"] = time.perf_counter() - self._start
        return self.timings
