"""Timing of an in-place batch integrator ``fn(X, n_steps, h)`` (the numba peers)."""

from __future__ import annotations

import statistics
import time


def time_in_place(fn, x0, n_steps: int, h: float, repeats: int, warm_steps: int = 1):
    """Compile-and-warm time of ``fn`` on a copy of ``x0`` (``warm_steps`` steps), then the run
    times of ``repeats`` calls of ``n_steps`` steps, each on a fresh copy of ``x0``.

    Returns ``(compile_s, run_s list, median run_s, final X of the last call)``."""
    t0 = time.perf_counter()
    fn(x0.copy(), warm_steps, h)
    comp = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        x = x0.copy()
        t0 = time.perf_counter()
        fn(x, n_steps, h)
        times.append(time.perf_counter() - t0)
    return comp, times, statistics.median(times), x
