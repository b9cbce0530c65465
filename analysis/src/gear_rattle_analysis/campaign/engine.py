"""The Dask engine of campaigns and batch analyses: a cluster, tasks, their outcomes.

:func:`open_engine` connects to an existing scheduler (``--scheduler ADDRESS``; an unreachable one
raises :class:`EngineError` after :data:`CONNECT_TIMEOUT_S`) or starts an embedded
``LocalCluster`` of worker processes, one thread each (``--workers N``, default the machine's
cores), each running the compiled kernels' parallel loops on ``cores // N`` threads
(``NUMBA_NUM_THREADS``) so that the workers do not oversubscribe the cores.  :func:`run_all` submits every call with ``retries`` (a task that raises is run again, up
to that many times) and reports each outcome as it arrives; a task whose worker dies is
rescheduled on another worker by the scheduler itself (up to its
``distributed.scheduler.allowed-failures`` deaths, then it fails with ``KilledWorker``).
Only this module imports Dask.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import IO, Any

from ..errors import OptionError

__all__ = ["EngineError", "Engine", "CONNECT_TIMEOUT_S", "MAX_WORKERS", "open_engine", "run_all"]

#: seconds to wait for a scheduler given by --scheduler before giving up
CONNECT_TIMEOUT_S = 10.0
#: most worker processes of an embedded cluster
MAX_WORKERS = 4096


class EngineError(OptionError):
    """The cluster an option names cannot be used (unreachable scheduler, no workers): one line, exit 2."""


@dataclass
class Engine:
    """A connected Dask client and what to tell the user about it."""

    client: Any
    address: str
    embedded: bool

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    @property
    def dashboard_link(self) -> str | None:
        """The dashboard address, when the scheduler serves one."""
        if "dashboard" not in self.client.scheduler_info().get("services", {}):
            return None
        try:
            return str(self.client.dashboard_link)
        except Exception:  # noqa: BLE001 - no dashboard is not an error
            return None

    def announce(self, stream: IO[str]) -> None:
        """One line: where the cluster is, how many workers, the dashboard when there is one."""
        kind = "embedded LocalCluster" if self.embedded else "scheduler"
        line = f"rattle: dask {kind} at {self.address}, {self.n_workers} workers"
        link = self.dashboard_link
        print(line + (f"; dashboard {link}" if link else "; no dashboard"), file=stream, flush=True)


@contextlib.contextmanager
def open_engine(scheduler: str | None, workers: int | None) -> Iterator[Engine]:
    """Connect to ``scheduler`` or start a LocalCluster of ``workers`` processes; close on exit."""
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise EngineError("--workers", workers, f"expected a whole number in [1, {MAX_WORKERS}]")
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise EngineError("--scheduler", scheduler, f"cannot reach the scheduler within {CONNECT_TIMEOUT_S:g} s "
                              f"({reason})") from None
        try:
            yield Engine(client, scheduler, embedded=False)
        finally:
            client.close()
        return
    cores = os.cpu_count() or 1
    n = workers or cores
    # the compiled kernels' own threads (numba prange) share the cores with the other workers
    numba_threads = str(max(1, cores // n))
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR, env={"NUMBA_NUM_THREADS": numba_threads})
    client = Client(cluster, set_as_default=False)
    try:
        yield Engine(client, cluster.scheduler_address, embedded=True)
    finally:
        client.close()
        cluster.close()


def run_all(engine: Engine, calls: Sequence[tuple[str, Callable, tuple]], *, retries: int,
            on_done: Callable[[str, Any], None], on_failed: Callable[[str, str], None],
            on_each: Callable[[], None] | None = None) -> None:
    """Run ``calls`` (key, function, arguments) on the cluster; report each outcome as it arrives.

    ``on_done(key, result)`` for a task that returned, ``on_failed(key, error line)`` for one that
    raised on every try or lost its worker too often.  A KeyboardInterrupt cancels what is left
    and propagates (what finished has been reported).
    """
    import uuid

    from distributed import as_completed

    token = uuid.uuid4().hex[:8]  # distinct keys for campaigns sharing one scheduler
    futures = {}
    for key, fn, args in calls:
        future = engine.client.submit(fn, *args, key=f"rattle-{key}-{token}", retries=retries, pure=False)
        futures[future] = key
    try:
        for future in as_completed(list(futures), loop=engine.client.loop):
            key = futures[future]
            if future.status == "finished":
                on_done(key, future.result())
            else:
                exc = future.exception()
                text = str(exc).splitlines()[0] if exc is not None and str(exc) else ""
                on_failed(key, f"{type(exc).__name__}: {text}" if text else type(exc).__name__)
            future.release()
            if on_each is not None:
                on_each()
    finally:
        pending = [f for f in futures if not f.done()]
        if pending:
            engine.client.cancel(pending)
