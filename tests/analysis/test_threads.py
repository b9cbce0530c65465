"""The analysis' thread helpers: results in order whatever the threads, each kept result computed once."""

from __future__ import annotations

import threading
import time

import pytest

from gear_rattle_analysis.threads import RecentResults, map_in_threads


def test_map_in_threads_keeps_the_order_and_reports_each_result():
    done = []

    def slow_square(x: int) -> int:
        time.sleep(0.002 * (5 - x % 5))  # later items finish first
        return x * x

    out = map_in_threads(slow_square, range(12), on_each=done.append, max_workers=3)
    assert out == [x * x for x in range(12)]
    assert done == list(range(1, 13))
    assert map_in_threads(slow_square, [], max_workers=3) == []
    assert map_in_threads(slow_square, [3], max_workers=1) == [9]


def test_map_in_threads_raises_what_a_piece_raises():
    def fail_on_three(x: int) -> int:
        if x == 3:
            raise ValueError("three")
        return x

    with pytest.raises(ValueError, match="three"):
        map_in_threads(fail_on_three, range(6), max_workers=2)


def test_recent_results_computes_each_kept_key_once_and_drops_the_oldest():
    calls = []
    kept = RecentResults(2)

    def compute(key: str):
        return lambda: calls.append(key) or key.upper()

    assert kept.get("a", compute("a")) == "A"
    assert kept.get("b", compute("b")) == "B"
    assert kept.get("a", compute("a")) == "A"  # kept; now the most recent
    assert kept.get("c", compute("c")) == "C"  # drops b, the oldest
    assert kept.get("a", compute("a")) == "A"
    assert kept.get("b", compute("b")) == "B"
    assert calls == ["a", "b", "c", "b"]
    kept.clear()
    assert kept.get("a", compute("a")) == "A"
    assert calls == ["a", "b", "c", "b", "a"]
    with pytest.raises(ValueError):
        RecentResults(0)


def test_recent_results_a_key_asked_for_while_computed_waits_for_that_result():
    kept = RecentResults(4)
    started, release = threading.Event(), threading.Event()
    calls = []

    def compute():
        calls.append(1)
        started.set()
        release.wait(5.0)
        return object()

    first = []
    t = threading.Thread(target=lambda: first.append(kept.get("k", compute)))
    t.start()
    assert started.wait(5.0)
    second = []
    t2 = threading.Thread(target=lambda: second.append(kept.get("k", compute)))
    t2.start()
    release.set()
    t.join(5.0)
    t2.join(5.0)
    assert len(calls) == 1 and first[0] is second[0]


def test_recent_results_a_failed_computation_is_not_kept():
    kept = RecentResults(4)

    def fail():
        raise RuntimeError("no")

    with pytest.raises(RuntimeError):
        kept.get("k", fail)
    assert kept.get("k", lambda: 7) == 7


def test_map_in_threads_inside_a_piece_works_in_that_piece_s_thread():
    def inner_threads(_: int) -> set[int]:
        return set(map_in_threads(lambda _x: threading.get_ident(), range(4), max_workers=4))

    for idents in map_in_threads(inner_threads, range(3), max_workers=3):
        assert len(idents) == 1


def test_worker_threads_take_a_campaign_worker_s_share(monkeypatch):
    from gear_rattle_analysis import threads

    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    cores = threads.worker_threads()
    assert cores >= 1
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    assert threads.worker_threads() == 1
    monkeypatch.setenv("NUMBA_NUM_THREADS", str(cores + 5))
    assert threads.worker_threads() == cores
    monkeypatch.setenv("NUMBA_NUM_THREADS", "many")
    assert threads.worker_threads() == cores
