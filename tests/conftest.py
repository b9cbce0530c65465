"""Shared fixtures of the test suite.

ROS isolation: every test that talks ROS gets its own ``ROS_DOMAIN_ID`` from the
``ros_domain_id`` fixture and discovery limited to this host
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).  Ids are unique across concurrently running
pytest sessions too: each id handed out is held with an exclusive ``flock`` on
``/tmp/gear_rattle_ros_domain_<id>.lock`` for the test's duration.  The range is
``RATTLE_ROS_DOMAIN_RANGE`` (``"LO-HI"``, inclusive), default 20-99 (ROS allows 0-101 on Linux;
developers give their own shells disjoint ranges, e.g. 10-19).

Tests marked ``ros`` need rclpy and the built gear_rattle_msgs.  Outside ./rattle they are
skipped, with the import error as the reason, when rclpy cannot be imported; under
``./rattle test`` (``RATTLE_ROOT`` set) a failing import is an error, never a skip.
"""

from __future__ import annotations

import fcntl
import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
_DOMAIN_LOCK_DIR = Path(os.environ.get("RATTLE_ROS_DOMAIN_LOCK_DIR", "/tmp"))


def _domain_range() -> range:
    text = os.environ.get("RATTLE_ROS_DOMAIN_RANGE", "20-99")
    try:
        lo, hi = (int(part) for part in text.split("-"))
    except ValueError as exc:
        raise pytest.UsageError(f"RATTLE_ROS_DOMAIN_RANGE must be LO-HI, got {text!r}") from exc
    if not 0 <= lo <= hi <= 101:
        raise pytest.UsageError(f"RATTLE_ROS_DOMAIN_RANGE {text!r} outside 0-101")
    return range(lo, hi + 1)


class DomainIdPool:
    """Hands out ROS domain ids, each held by an exclusive file lock until released."""

    def __init__(self, ids: range):
        self._ids = ids
        self._next = 0
        self._held: dict[int, int] = {}  # id -> fd

    def acquire(self) -> int:
        n = len(self._ids)
        for k in range(n):
            domain_id = self._ids[(self._next + k) % n]
            if domain_id in self._held:
                continue
            fd = os.open(_DOMAIN_LOCK_DIR / f"gear_rattle_ros_domain_{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self._held[domain_id] = fd
            self._next = (self._next + k + 1) % n
            return domain_id
        raise RuntimeError(f"no free ROS domain id in {self._ids.start}-{self._ids.stop - 1}")

    def release(self, domain_id: int) -> None:
        fd = self._held.pop(domain_id, None)
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


@pytest.fixture(scope="session")
def domain_id_pool() -> DomainIdPool:
    return DomainIdPool(_domain_range())


@pytest.fixture
def ros_domain_id(domain_id_pool: DomainIdPool, monkeypatch: pytest.MonkeyPatch) -> int:
    """A ROS domain id of this test only; also set in os.environ (with LOCALHOST discovery)."""
    domain_id = domain_id_pool.acquire()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    yield domain_id
    domain_id_pool.release(domain_id)


@pytest.fixture(scope="module")
def module_ros_domain_id(domain_id_pool: DomainIdPool) -> int:
    """Like ros_domain_id, shared by the tests of one module (for module-scoped ROS graphs)."""
    domain_id = domain_id_pool.acquire()
    yield domain_id
    domain_id_pool.release(domain_id)


def ros_subprocess_env(domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a ROS subprocess of a test: this environment plus its own domain id."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(extra)
    return env


@pytest.fixture
def ros_env(ros_domain_id: int) -> dict[str, str]:
    """Environment (dict) for subprocesses that join this test's ROS domain."""
    return ros_subprocess_env(ros_domain_id)


@pytest.fixture
def ros_context(ros_domain_id: int):
    """A fresh rclpy Context initialised on this test's domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    if context.ok():
        rclpy.shutdown(context=context)


def _ros_import_error() -> str | None:
    try:
        import rclpy  # noqa: F401

        import gear_rattle_msgs.msg  # noqa: F401
    except Exception as exc:  # ImportError, or a missing shared library / type support
        return f"{type(exc).__name__}: {exc}"
    return None


_ANALYSIS_DIR = REPO_ROOT / "tests" / "analysis"
_ANALYSIS_RUNNER = "test_analysis_without_ros.py::test_analysis_tests_pass_without_ros"
_ANALYSIS_NODEIDS = pytest.StashKey[list]()
_ANALYSIS_RUN = pytest.StashKey[object]()


def _route_analysis_tests(config: pytest.Config, items: list[pytest.Item]) -> None:
    """When the rclpy-free runner (tests/foundation/test_analysis_without_ros.py) is selected,
    the selected tests of tests/analysis run there, in a subprocess that cannot import rclpy,
    instead of a second time in this session (they are reported as deselected here and the
    runner fails with their output if any fails).  They start at once, beside the session
    (RATTLE_ANALYSIS_CONCURRENT=0: only when the runner test comes).  RATTLE_ANALYSIS_IN_SESSION=1
    keeps them in the session."""
    if os.environ.get("RATTLE_ANALYSIS_IN_SESSION") == "1":
        return
    if not any(item.nodeid.endswith(_ANALYSIS_RUNNER) for item in items):
        return
    moved = [item for item in items if Path(str(item.path)).is_relative_to(_ANALYSIS_DIR)]
    if not moved:
        return
    config.stash[_ANALYSIS_NODEIDS] = [item.nodeid for item in moved]
    moved_ids = {id(item) for item in moved}
    items[:] = [item for item in items if id(item) not in moved_ids]
    config.hook.pytest_deselected(items=moved)
    if os.environ.get("RATTLE_ANALYSIS_CONCURRENT", "1") != "0":
        # start them now: they run on the other core while the ROS session's tests (mostly waiting on
        # processes and sockets) go on; the runner test waits for them
        sys.path.insert(0, str(REPO_ROOT / "tests" / "foundation"))
        from analysis_runner import start_analysis_tests

        config.stash[_ANALYSIS_RUN] = start_analysis_tests(config.stash[_ANALYSIS_NODEIDS])
        # and the runner test, which waits for them, goes last
        runner = [item for item in items if item.nodeid.endswith(_ANALYSIS_RUNNER)]
        items[:] = [item for item in items if not item.nodeid.endswith(_ANALYSIS_RUNNER)] + runner


def pytest_unconfigure(config: pytest.Config) -> None:
    run = config.stash.get(_ANALYSIS_RUN, None)
    if run is not None:
        run.stop()  # the session ended (interrupted, -x) without the runner test waiting for it


@pytest.fixture
def analysis_run(request: pytest.FixtureRequest):
    """The rclpy-free runner's subprocess started at collection (None: not started there)."""
    return request.config.stash.get(_ANALYSIS_RUN, None)


@pytest.fixture
def analysis_nodeids(request: pytest.FixtureRequest) -> list[str] | None:
    """Node ids of tests/analysis routed to the rclpy-free runner, or None (run them all)."""
    return request.config.stash.get(_ANALYSIS_NODEIDS, None)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    _route_analysis_tests(config, items)
    ros_items = [item for item in items if item.get_closest_marker("ros") is not None]
    if not ros_items:
        return
    error = _ros_import_error()
    if error is None:
        return
    if os.environ.get("RATTLE_ROOT"):
        raise pytest.UsageError(
            f"running under ./rattle but rclpy / gear_rattle_msgs cannot be imported ({error}); "
            f"python={sys.executable}"
        )
    skip = pytest.mark.skip(reason=f"rclpy / gear_rattle_msgs not importable ({error}); run through ./rattle test")
    for item in ros_items:
        item.add_marker(skip)
