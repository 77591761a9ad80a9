"""Shared helpers of the benchmark scripts: one core, repeated timings, medians."""

from __future__ import annotations

import os

# One core: set before NumPy/OpenCV load their thread pools.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def pin_to_one_core() -> None:
    """Restrict the process to a single CPU where the OS allows it."""
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        except OSError:
            pass


def median_time(fn: Callable[[], object], repeats: int = 5) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls [s] (for long calls)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def time_per_call(fn: Callable[[], object], repeats: int = 7, min_time_s: float = 0.2,
                  number: int | None = None) -> float:
    """Median wall time of one call [s] over ``repeats`` timed blocks of several calls.

    Blocks have ``number`` calls, or, by default, a length that doubles until a block takes
    ``min_time_s / repeats`` (for short calls whose single timing would drown in timer noise).
    """
    fn()
    n = number or 1
    while number is None:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        if time.perf_counter() - t0 >= min_time_s / repeats or n >= 1 << 20:
            break
        n *= 2
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)
