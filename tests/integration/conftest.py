"""Fixtures of the integration tests: real processes, loopback only, one ROS domain per graph.

The domain ids of these tests come from 30-59 (``RATTLE_IT_DOMAIN_RANGE`` overrides, else
``RATTLE_ROS_DOMAIN_RANGE`` when set, the root conftest's range), each held
with an exclusive flock on ``/tmp/gear_rattle_ros_domain_<id>.lock`` (the same lock files as the
root conftest's pool, so the two never hand out the same id at the same time).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


class _Pool:
    def __init__(self) -> None:
        text = os.environ.get("RATTLE_IT_DOMAIN_RANGE") or os.environ.get("RATTLE_ROS_DOMAIN_RANGE") or "30-59"
        lo, hi = (int(x) for x in text.split("-"))
        self.ids = range(lo, hi + 1)
        self.held: dict[int, int] = {}

    def acquire(self) -> int:
        for domain_id in self.ids:
            if domain_id in self.held:
                continue
            fd = os.open(f"/tmp/gear_rattle_ros_domain_{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self.held[domain_id] = fd
            return domain_id
        raise RuntimeError(f"no free ROS domain id in {self.ids}")

    def release(self, domain_id: int) -> None:
        fd = self.held.pop(domain_id, None)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


_POOL = _Pool()


@pytest.fixture(scope="session")
def it_domains():
    """Callable handing out fresh domain ids; all released at the end of the session."""
    got: list[int] = []

    def take() -> int:
        d = _POOL.acquire()
        got.append(d)
        return d

    yield take
    for d in got:
        _POOL.release(d)
