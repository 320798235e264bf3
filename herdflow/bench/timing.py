"""Timing loops shared by the benchmark lists."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np


def steps_per_second(run_chunk: Callable[[], int], seconds: float) -> tuple[float, float]:
    """Steps per wall second and per CPU second of this process, of repeated ``run_chunk``
    calls (each returns the steps it did), timed until ``seconds`` have passed.

    The first call is a warm-up (compilation and caches) and is not timed. On a shared
    machine the CPU-time figure is the steadier one: it leaves out the time other processes
    held the cores.

    :param run_chunk: does some steps and returns how many
    :param seconds: wall time to measure for, at least one chunk
    :return: (steps per wall second, steps per CPU second)
    """
    run_chunk()
    done = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    while True:
        done += run_chunk()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed, done / max(time.process_time() - cpu_start, 1e-9)


def median_ms(fn: Callable[[], object], seconds: float, min_repeats: int = 5) -> float:
    """Median wall time of one ``fn()`` call in milliseconds, after one untimed warm-up call,
    over at least ``min_repeats`` calls and at least ``seconds`` of calls."""
    fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_repeats or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))
