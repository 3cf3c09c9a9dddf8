"""A stage clock: how long each named stage of a long run took, printed as it ends.

The demo and the benchmarks report their stages the same way (``[demo 12.3 s] train: 8.1
s``); :class:`StageClock` is that one piece of book-keeping. Use :meth:`StageClock.stage` as a
context manager around a stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

__all__ = ["StageClock"]


def _quiet(_message: str) -> None:
    return None


@dataclass
class StageClock:
    """Named stage durations of one run (seconds, wall clock) and the run's start.

    Parameters
    ----------
    label : str
        Prefix of the printed lines (``"demo"``, ``"bench"``).
    log : callable, optional
        Called with each line (default ``print``); None or ``quiet=True`` prints nothing.
    quiet : bool
        Record without printing.
    """

    label: str
    log: Callable[[str], None] | None = print
    quiet: bool = False
    start: float = field(default_factory=time.perf_counter)
    stages: list[tuple[str, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.quiet or self.log is None:
            self.log = _quiet

    def elapsed(self) -> float:
        """Seconds since the clock started."""
        return time.perf_counter() - self.start

    def record(self, name: str, t0: float) -> float:
        """Record a stage that started at ``t0`` (``time.perf_counter()``); returns seconds."""
        seconds = time.perf_counter() - t0
        self.stages.append((name, seconds))
        self.log(f"[{self.label} {self.elapsed():6.1f} s] {name}: {seconds:.1f} s")
        return seconds

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the ``with`` block as stage ``name`` (recorded only if it completes)."""
        t0 = time.perf_counter()
        yield
        self.record(name, t0)

    def total(self, prefix: str = "") -> float:
        """Seconds of the recorded stages whose name starts with ``prefix``."""
        return float(sum(s for n, s in self.stages if n.startswith(prefix)))
