"""Independent pieces of work of one analysis over the cores this process may use, in threads, and
the results they share (:class:`RecentResults`).

The analysis' array work (numpy's element-wise functions and BLAS, the compiled integrators)
releases the GIL, so independent pieces (the runs of a set, the members of a boundary ensemble,
the blocks of a Fourier design) run side by side in threads.  Each piece is computed as it would
be alone and the results are returned in order: the same values whatever the number of threads.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Hashable, Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Generic, TypeVar

__all__ = ["worker_threads", "map_in_threads", "RecentResults"]

T = TypeVar("T")
R = TypeVar("R")
K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


_in_piece = threading.local()  # set in the threads of map_in_threads


def worker_threads() -> int:
    """Threads for independent pieces of work: the cores this process may use, at most
    ``NUMBA_NUM_THREADS`` where that is set (a campaign's worker processes share the cores:
    ``gear_rattle_analysis.campaign.engine`` gives each its part)."""
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - platforms without affinity
        cores = max(1, os.cpu_count() or 1)
    share = os.environ.get("NUMBA_NUM_THREADS", "")
    return max(1, min(cores, int(share))) if share.strip().isdigit() else cores


def map_in_threads(work: Callable[[T], R], items: Iterable[T], on_each: Callable[[int], None] | None = None,
                   max_workers: int | None = None) -> list[R]:
    """``[work(x) for x in items]`` over :func:`worker_threads` threads (or ``max_workers``), in order.

    ``on_each(done)`` is called in the calling thread as each result arrives, in order (``done``
    results so far).  An exception of a piece propagates.  Called from a piece of an outer call, it
    works in the calling thread (the outer level keeps the cores busy already).
    """
    items = list(items)
    workers = min(max_workers if max_workers is not None else worker_threads(), len(items))
    if workers <= 1 or getattr(_in_piece, "active", False):
        results = []
        for x in items:
            results.append(work(x))
            if on_each is not None:
                on_each(len(results))
        return results
    def piece(x: T) -> R:
        _in_piece.active = True
        return work(x)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = []
        for r in pool.map(piece, items):
            results.append(r)
            if on_each is not None:
                on_each(len(results))
        return results


_MISSING = object()


class RecentResults(Generic[K, V]):
    """The results of the last ``entries`` distinct keys, each computed once while kept.

    :meth:`get` returns the kept result of a key or computes it; a key asked for while another
    thread computes it waits for that result instead of computing it again (the members of an
    ensemble, predicted side by side, ask for the same run's parts at the same time).
    """

    def __init__(self, entries: int) -> None:
        if entries < 1:
            raise ValueError(f"RecentResults needs at least 1 entry, got {entries!r}")
        self.entries = int(entries)
        self._items: dict[K, V] = {}
        self._pending: dict[K, threading.Event] = {}
        self._lock = threading.Lock()

    def get(self, key: K, compute: Callable[[], V]) -> V:
        """The result kept for ``key``, else ``compute()`` (kept, the oldest dropped beyond ``entries``)."""
        while True:
            with self._lock:
                hit = self._items.pop(key, _MISSING)
                if hit is not _MISSING:
                    self._items[key] = hit  # most recent last
                    return hit  # type: ignore[return-value]
                pending = self._pending.get(key)
                if pending is None:
                    pending = self._pending[key] = threading.Event()
                    break
            pending.wait()  # another thread computes it: its result, or ours if it failed or was dropped
        try:
            value = compute()
        except BaseException:
            with self._lock:
                del self._pending[key]
            pending.set()
            raise
        with self._lock:
            while len(self._items) >= self.entries:
                self._items.pop(next(iter(self._items)))
            self._items[key] = value
            del self._pending[key]
        pending.set()
        return value

    def clear(self) -> None:
        """Drop every kept result."""
        with self._lock:
            self._items.clear()
