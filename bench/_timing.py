"""Timing helper shared by the bench scripts (imported as a sibling: run them as files)."""

import time

import numpy as np


def best_of(fn, repeats):
    """Return the median and best wall time (s) of ``fn()`` over ``repeats`` calls.

    Parameters
    ----------
    fn : callable
        Called with no arguments.
    repeats : int
        Number of timed calls.

    Returns
    -------
    tuple of float
        (median, best) in seconds.
    """
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(np.min(times))
