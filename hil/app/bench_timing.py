"""How the rate benches (filter steps, replay frames) time what they run: items per second
over repetitions after one untimed run, as a median with the spread."""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable


def spread(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def timed(fn: Callable[[], int], repeat: int) -> dict[str, float]:
    """Rates (items per second) of ``fn``, which returns how many items it processed; after
    one untimed run, so imports and first calls are not counted."""
    fn()
    rates = []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        n = fn()
        rates.append(n / (time.perf_counter() - t0))
    return spread(rates)
