"""The real-time loop's own instruments and its status publishing, without ROS.

* ``LoopStats``: histograms (socket wait, compute, total), late ticks (total > one period),
  percentiles from the 10 us bins, the after-write maxima, garbage collections counted only while
  registered;
* ``UdpRigDriver`` with kernel receive stamps: ``last_socket_delay_ns`` is at least as long as a
  datagram demonstrably waited in the socket, and stays 0 with ``kernel_timestamps=False``;
* ``ServoLoop`` takes the 1 Hz status timers off the executor: it destroys them and publishes each
  node's RigStatus from the loop, one node per call, staggered.
"""

from __future__ import annotations

import gc
import socket
import time

import pytest
from grio_support import SCHEDULE, answer_hello

from gear_rattle_nodes import protocol as P
from gear_rattle_nodes.hardware.udp_driver import UdpRigDriver
from gear_rattle_nodes.servo_process import LoopStats, ServoLoop


def test_loop_stats_histograms_late_ticks_and_percentiles():
    s = LoopStats(1e-3)
    for _ in range(98):
        s.tick(20_000, 130_000)  # 20 us in the socket, 130 us to the write: 150 us
    s.tick(900_000, 200_000)  # 1.1 ms: late
    s.tick(-5, 2_500_000)  # a negative socket wait (clock step) counts as 0; 2.5 ms: late
    assert s.ticks == 100
    assert s.late == 2
    assert s.percentile_ms("total", 0.5) == pytest.approx(0.16)  # upper edge of the 150-160 us bin
    assert s.percentile_ms("compute", 0.99) == pytest.approx(0.21)
    assert s.percentile_ms("socket", 1.0) == pytest.approx(0.91)
    summary = s.summary()
    assert summary["total"]["max_ms"] == pytest.approx(2.5)
    assert summary["socket"]["max_ms"] == pytest.approx(0.9)
    assert summary["late"] == 2 and summary["ticks"] == 100
    s.after_write(300_000, 120_000)
    s.after_write(100_000, 400_000)
    assert s.summary()["after_write"]["max_ms"] == pytest.approx(0.3)
    assert s.summary()["after_write"]["publish_max_ms"] == pytest.approx(0.4)
    assert "100 ticks, 2 late" in s.brief()


def test_loop_stats_overflow_bin_and_empty():
    s = LoopStats(1e-3)
    assert s.percentile_ms("total", 0.5) != s.percentile_ms("total", 0.5)  # nan without samples
    s.tick(0, 10**9)  # 1 s: beyond the last bin, still counted there and as the maximum
    assert s.hist["total"][-1] == 1
    assert s.summary()["total"]["max_ms"] == pytest.approx(1000.0)


def test_loop_stats_counts_collections_only_while_started():
    s = LoopStats(1e-3)
    gc.collect()
    assert s.gc_runs == [0, 0, 0]
    s.start()
    try:
        gc.collect()
        assert s.gc_runs[2] == 1
        assert s.summary()["gc"][2]["runs"] == 1
    finally:
        s.close()
    gc.collect()
    assert s.gc_runs[2] == 1


def _sample(seq: int, keys) -> bytes:
    return P.encode(P.EncoderSampleDatagram(sequence=seq, hardware_stamp_ns=seq * 1_000_000, counts_drive=seq,
                                            counts_driven=seq, status=P.StatusBits.MOTOR_ENABLED), keys.controller_to_pc)


@pytest.mark.parametrize("stamped", [True, False])
def test_driver_reports_how_long_a_sample_waited_in_the_socket(stamped):
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    drv = UdpRigDriver("127.0.0.1", ctrl.getsockname()[1], "127.0.0.1", 0, key_schedule=SCHEDULE, send_hello=False,
                       kernel_timestamps=stamped)
    drv.open()
    try:
        drv.hello()
        keys = answer_hello(drv, ctrl.getsockname())
        addr = drv.local_address
        # a first datagram to warm up: Linux turns its arrival stamping on asynchronously after the
        # socket asks for it, and a datagram that arrives before gets stamped when it is read instead
        # (a wait of ~20 us reported for 50 ms, 2 runs in 18 on this machine)
        ctrl.sendto(_sample(1, keys), addr)
        time.sleep(0.02)
        assert drv.read(1.0) is not None
        ctrl.sendto(_sample(2, keys), addr)
        t_sent = time.time_ns()
        time.sleep(0.05)
        reading = drv.read(1.0)
        waited = time.time_ns() - t_sent
        assert reading is not None and reading.sequence == 2
        if stamped:
            # the datagram sat in the socket for the whole sleep: the reported wait covers it
            assert 0.05e9 <= drv.last_socket_delay_ns <= waited + 1_000_000
        else:
            assert drv.last_socket_delay_ns == 0
        assert drv.unaccounted() == 0
    finally:
        drv.close()
        ctrl.close()


class _FakeDriver:
    def reset_faults(self):
        return True


class _FakeNode:
    def __init__(self, name: str, period: float) -> None:
        self.name = name
        self.status_period_s = period
        self.status_timer = object() if period > 0 else None
        self.destroyed = []
        self.published = 0
        self.driver = _FakeDriver()
        self.period_s = 1e-3
        self.stream_messages = 0

    def destroy_timer(self, timer):
        self.destroyed.append(timer)

    def publish_status(self):
        self.published += 1

    def controller_shutdown(self, reason):
        pass


def test_servo_loop_publishes_the_status_itself_staggered():
    bridge, servo = _FakeNode("bridge", 1.0), _FakeNode("servo", 1.0)
    timers = (bridge.status_timer, servo.status_timer)
    t0 = time.monotonic()
    loop = ServoLoop(bridge, servo)
    assert bridge.destroyed == [timers[0]] and servo.destroyed == [timers[1]]
    assert bridge.status_timer is None and servo.status_timer is None
    assert servo.loop_stats is loop.stats
    loop.publish_status_due(t0 + 0.5)
    assert (bridge.published, servo.published) == (0, 0)
    loop.publish_status_due(t0 + 2.0)  # both due: one per call (one per tick), the bridge first
    assert (bridge.published, servo.published) == (1, 0)
    loop.publish_status_due(t0 + 2.0)
    assert (bridge.published, servo.published) == (1, 1)
    loop.publish_status_due(t0 + 2.0)
    assert (bridge.published, servo.published) == (1, 1)  # nothing due again before another period


def test_servo_loop_leaves_nodes_without_a_status_period_alone():
    bridge, servo = _FakeNode("bridge", 0.0), _FakeNode("servo", 1.0)
    loop = ServoLoop(bridge, servo)
    assert bridge.destroyed == []
    loop.publish_status_due(time.monotonic() + 10.0)
    loop.publish_status_due(time.monotonic() + 10.0)
    assert (bridge.published, servo.published) == (0, 1)
