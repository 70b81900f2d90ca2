"""The timer the benchmark scripts share: the median wall time of repeated calls.

Medians, because these 2-core machines are shared and noisy; warm-up calls first, so that page
faults, lazily built structures and caches are not timed.
"""

from __future__ import annotations

import statistics
import time


def median_ms(function, repeats: int, warmup: int = 2) -> float:
    """Median wall time of ``function()`` over ``repeats`` calls, in milliseconds, after
    ``warmup`` untimed calls."""
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3
