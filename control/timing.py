"""Fixed-rate timing for the control thread: a precise periodic sleep and cycle statistics."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


class PeriodicSleeper:
    """Wakes at ``t0 + k * period_s`` on ``clock``: sleeps until ``spin_s`` before, then spins.

    Deadlines are absolute so errors do not accumulate; after a miss of more than one whole period
    the schedule restarts from now instead of firing a burst of late cycles.
    """

    def __init__(self, period_s: float, *, clock: Callable[[], float] = time.monotonic, spin_s: float = 0.001) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be positive, got {period_s}")
        self.period_s = period_s
        self._clock = clock
        self._spin_s = spin_s
        self._deadline: float | None = None
        self.resyncs = 0

    def wait(self) -> None:
        """Block until the next deadline (at most one period)."""
        now = self._clock()
        if self._deadline is None:
            self._deadline = now
        self._deadline += self.period_s
        if now > self._deadline:
            self.resyncs += 1
            self._deadline = now
            return
        coarse = self._deadline - now - self._spin_s
        if coarse > 0:
            time.sleep(coarse)
        # sleep(0) gives the GIL away while spinning, so a busy Python thread is not starved either.
        while self._clock() < self._deadline:
            time.sleep(0)


class CycleStats:
    """Ring buffers of cycle periods, work times and Ruckig update times."""

    def __init__(self, period_s: float, *, window: int, overrun_factor: float) -> None:
        self.period_s = period_s
        self._n = window
        self._period = np.zeros(window)
        self._work = np.zeros(window)
        self._ruckig = np.zeros(window)
        self._i = 0
        self._count = 0
        self._overrun_s = overrun_factor * period_s
        self.overruns = 0
        self.cycles = 0

    def add(self, period_s: float | None, work_s: float, ruckig_us: float) -> None:
        """Record one cycle; ``period_s`` is None on the first cycle (nothing to measure from)."""
        self.cycles += 1
        if period_s is None:
            return
        i = self._i
        self._period[i] = period_s
        self._work[i] = work_s
        self._ruckig[i] = ruckig_us
        self._i = (i + 1) % self._n
        self._count = min(self._count + 1, self._n)
        if period_s > self._overrun_s:
            self.overruns += 1

    def summary(self) -> dict[str, float]:
        """p50/p99/max of the period, its error from nominal, the work time (ms) and Ruckig (us)."""
        n = self._count
        out: dict[str, float] = {
            "rate_hz": 1.0 / self.period_s,
            "cycles": float(self.cycles),
            "overruns": float(self.overruns),
        }
        if n == 0:
            return out
        per = self._period[:n] * 1e3
        err = np.abs(per - self.period_s * 1e3)
        work = self._work[:n] * 1e3
        rk = self._ruckig[:n]
        out.update(
            period_p50_ms=float(np.percentile(per, 50)),
            period_p99_ms=float(np.percentile(per, 99)),
            period_max_ms=float(per.max()),
            period_error_p99_ms=float(np.percentile(err, 99)),
            period_error_max_ms=float(err.max()),
            work_p50_ms=float(np.percentile(work, 50)),
            work_p99_ms=float(np.percentile(work, 99)),
            work_max_ms=float(work.max()),
            ruckig_p50_us=float(np.percentile(rk, 50)),
            ruckig_p99_us=float(np.percentile(rk, 99)),
            ruckig_max_us=float(rk.max()),
        )
        return out
