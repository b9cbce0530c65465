"""Independent pieces of work of one analysis over the cores this process may use, in threads.

The analysis' array work (numpy's element-wise functions and BLAS, the compiled integrators)
releases the GIL, so independent pieces (the runs of a set, the members of a boundary ensemble,
the blocks of a Fourier design) run side by side in threads.  Each piece is computed as it would
be alone and the results are returned in order: the same values whatever the number of threads.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["worker_threads", "map_in_threads"]

T = TypeVar("T")
R = TypeVar("R")


def worker_threads() -> int:
    """Threads for independent pieces of work: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - platforms without affinity
        return max(1, os.cpu_count() or 1)


def map_in_threads(work: Callable[[T], R], items: Iterable[T], on_each: Callable[[int], None] | None = None,
                   max_workers: int | None = None) -> list[R]:
    """``[work(x) for x in items]`` over :func:`worker_threads` threads (or ``max_workers``), in order.

    ``on_each(done)`` is called in the calling thread as each result arrives, in order (``done``
    results so far).  An exception of a piece propagates.
    """
    items = list(items)
    workers = min(max_workers if max_workers is not None else worker_threads(), len(items))
    if workers <= 1:
        results = []
        for x in items:
            results.append(work(x))
            if on_each is not None:
                on_each(len(results))
        return results
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = []
        for r in pool.map(work, items):
            results.append(r)
            if on_each is not None:
                on_each(len(results))
        return results
