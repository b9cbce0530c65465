"""The simulated I/O controller as a real process, driven through the production UdpRigDriver.

* lockstep: a stale command is ignored and the waiting sample re-sent; 2000 steps of a PD servo on a constant-speed command (through int32 counter and
  uint32 sequence wrap-around), then SIGTERM: last applied torque zero, STATUS(SHUTDOWN), exit 0;
* realtime: ~1 kHz samples, the controller's own watchdog zeroes the torque when commands stop,
  RESET clears the latch, SIGINT exits 0;
* lockstep with ``--publish-clock``: ``/clock`` follows the sample stamps (needs rclpy);
* bad arguments exit 2.
Every child process is killed in a ``finally`` if it is still running.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from grio_support import SCHEDULE, write_key_file

from gear_rattle_nodes.hardware import UdpRigDriver
from gear_rattle_nodes.protocol import StatusBits, StatusEvent

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 30.0  # first sample: interpreter + numpy/numba import + JIT cache load


@pytest.fixture
def rig_file(tmp_path: Path) -> Path:
    seed = REPO / "rigs" / "seed_rig.yaml"
    if seed.exists():
        return seed
    from gear_rattle_analysis.params import RigConfig

    path = tmp_path / "rig.json"
    path.write_text(json.dumps(RigConfig().to_mapping()))
    return path


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class SimProcess:
    """A sim_controller child plus an open UdpRigDriver bound to its peer address."""

    def __init__(self, rig_file: Path, key_file: Path, env: dict[str, str], *args: str) -> None:
        self.controller_port = _free_udp_port()
        self.driver = UdpRigDriver("127.0.0.1", self.controller_port, "127.0.0.1", 0, 40000, str(key_file))
        self.driver.open()
        self.statuses: list = []
        self.driver.on_status(self.statuses.append)
        cmd = [
            sys.executable,
            "-m",
            "gear_rattle_nodes.hardware.sim_controller",
            "--rig",
            str(rig_file),
            "--listen",
            f"127.0.0.1:{self.controller_port}",
            "--peer",
            f"127.0.0.1:{self.driver.local_address[1]}",
            "--key-file",
            str(key_file),
            *args,
        ]
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def first_sample(self):
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            r = self.driver.read(0.25)
            if r is not None:
                return r
            if self.proc.poll() is not None:
                break
        raise AssertionError(f"no first sample from sim_controller: {self.proc.poll()=} {self._stderr()}")

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return ""
        return self.proc.stderr.read()[-2000:]

    def wait_status(self, event: StatusEvent, timeout_s: float = 5.0, since: int = 0):
        """The first STATUS ``event`` received after the first ``since`` STATUS datagrams."""
        deadline = time.monotonic() + timeout_s
        while True:
            for st in self.statuses[since:]:
                if st.event == event:
                    return st
            if time.monotonic() >= deadline:
                raise AssertionError(f"no STATUS {event.name} within {timeout_s} s (got {self.statuses[since:]})")
            self.driver.read(0.05)

    def stop(self, sig: int) -> dict:
        """Signal the child, collect the STATUS(SHUTDOWN) and the exit JSON line."""
        self.proc.send_signal(sig)
        status = self.wait_status(StatusEvent.SHUTDOWN)
        out, err = self.proc.communicate(timeout=10)
        assert self.proc.returncode == 0, err
        summary = json.loads(out.strip().splitlines()[-1])
        summary["_status"] = status
        return summary

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
        self.driver.close()


@pytest.fixture
def sim(rig_file, ros_env, tmp_path):
    started: list[SimProcess] = []
    key_file = write_key_file(tmp_path)

    def start(*args: str) -> SimProcess:
        p = SimProcess(rig_file, key_file, ros_env, *args)
        started.append(p)
        return p

    try:
        yield start
    finally:
        for p in started:
            p.close()


@pytest.mark.integration
def test_lockstep_pd_follows_constant_speed_then_sigterm_zeroes_torque(sim):
    p = sim(
        "--clock-mode",
        "lockstep",
        "--resend-ms",
        "50",
        "--seed",
        "3",
        "--counts-offset",
        str(2**31 - 2000),
        "--initial-sequence",
        str(2**32 - 700),
    )
    first = p.first_sample()
    assert first.sequence == 2**32 - 700
    # A command answering a sample that does not exist is stale: no step, the waiting sample is re-sent.
    assert p.driver.write(0.1, True, (first.sequence + 5) % 2**32)  # not a stop: a stop would be applied
    assert p.driver.read(0.3) is None
    assert p.driver.counters["rejected_duplicate"] >= 1
    kp, kd, omega = 142.0, 1.06, 2 * math.pi  # rig drive gains, 1 Hz rotation
    theta0, t0 = first.drive_angle_rad, first.hardware_time_s
    prev, r = None, first
    errors, rel = [], []
    t_start = time.monotonic()
    for _ in range(2000):
        t = r.hardware_time_s - t0
        ref = theta0 + omega * t
        errors.append(ref - r.drive_angle_rad)
        rel.append(r.relative_angle_rad)
        if len(errors) == 1000:
            rel_ref = (r.drive_angle_rad, r.hardware_time_s)
        vel = (
            omega
            if prev is None
            else (r.drive_angle_rad - prev.drive_angle_rad) / (r.hardware_time_s - prev.hardware_time_s)
        )
        torque = kp * (ref - r.drive_angle_rad) + kd * (omega - vel)
        assert p.driver.write(torque, True, r.sequence)
        prev, r = r, p.driver.read(5.0)
        assert r is not None, "lockstep reply missing"
        assert r.sequence == (prev.sequence + 1) % 2**32 and r.missing_before == 0
        assert r.command_answers_sequence == prev.sequence  # exactly one step per command
        assert r.hardware_stamp_ns - prev.hardware_stamp_ns == 1_000_000
    loop_s = time.monotonic() - t_start
    assert r.hardware_time_s - t0 == pytest.approx(2.0)
    # Constant speed followed: small tracking error after the start transient, exact mean speed.
    assert max(abs(e) for e in errors[300:]) < 0.01
    mean_speed = (r.drive_angle_rad - first.drive_angle_rad) / 2.0
    assert mean_speed == pytest.approx(omega, rel=2e-3)
    late_speed = (r.drive_angle_rad - rel_ref[0]) / (r.hardware_time_s - rel_ref[1])
    assert late_speed == pytest.approx(omega, rel=2e-3)
    # Counters wrapped on the wire and were unwrapped: the angle is continuous.
    assert r.raw_counts_drive < 0 < first.raw_counts_drive and r.sequence < first.sequence
    # The driven gear follows inside the backlash (1:1 pair, 0.03 rad full backlash, plus mesh deflection).
    print(
        f"tracking error after 0.3 s: max {max(abs(e) for e in errors[300:]):.2e} rad; relative angle range "
        f"{max(rel[300:]) - min(rel[300:]):.2e} rad"
    )
    assert max(rel[300:]) - min(rel[300:]) < 0.05
    c = p.driver.counters
    assert p.driver.unaccounted() == 0 and c["samples_accepted"] == 2001 and c["samples_missing"] == 0
    # only re-sends of a waiting sample, and what answered the HELLOs repeated while the controller
    # started (each SESSION but the last is unsolicited; its STATUS and sample are not for the PC's session)
    superseded = c["rejected_bad_mac"] + c["rejected_no_session"]  # sealed for a session not (or no longer) the PC's
    assert c["datagrams_rejected"] == c["rejected_duplicate"] + c["rejected_unsolicited"] + superseded
    assert superseded <= 3 * c["rejected_unsolicited"] and c["sessions_started"] == 1
    summary = p.stop(signal.SIGTERM)
    st = summary["_status"]
    assert st.applied_torque_nm == 0.0 and st.status & StatusBits.SHUTTING_DOWN
    assert not st.status & StatusBits.MOTOR_ENABLED
    assert summary["last_applied_torque_nm"] == 0.0 and summary["stop_reason"] == "SIGTERM"
    assert summary["steps"] == 2000 and summary["commands_accepted"] == 2000
    assert summary["commands_stale"] == summary["commands_rejected"] == 1 and summary["samples_resent"] >= 1
    assert summary["physics"] == "RigSimulator"
    print(f"lockstep: 2000 steps in {loop_s:.2f} s ({loop_s / 2000 * 1e6:.0f} us per round trip)")


@pytest.mark.integration
def test_realtime_watchdog_zeroes_torque_and_reset_clears(sim):
    p = sim("--clock-mode", "realtime", "--watchdog-ms", "100")
    r = p.first_sample()
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < 0.4:
        r = p.driver.read(0.2)
        if r is not None:
            n += 1
            p.driver.write(0.05, True, r.sequence)
    sim_span_s = r.hardware_time_s
    assert n > 100  # ~1 kHz nominal; a loaded 2-core machine lags
    assert r.status & StatusBits.COMMAND_RECEIVED and r.command_answers_sequence != 0
    # Clear any trip a load spike may have caused, re-arm with one command, then go silent.
    mark = len(p.statuses)
    assert p.driver.reset_faults()
    p.wait_status(StatusEvent.RESET_DONE, since=mark)
    mark = len(p.statuses)
    p.driver.write(0.05, True, p.driver.last_reading.sequence)
    t_last = time.monotonic()
    st = p.wait_status(StatusEvent.WATCHDOG, timeout_s=5.0, since=mark)
    assert time.monotonic() - t_last >= 0.09  # not before the 100 ms timeout
    assert st.status & StatusBits.WATCHDOG_TRIPPED and st.applied_torque_nm == 0.0
    assert not st.status & StatusBits.MOTOR_ENABLED
    r = p.driver.read(1.0)
    while r is not None and not r.status & StatusBits.WATCHDOG_TRIPPED:
        r = p.driver.read(1.0)
    assert r.applied_torque_nm == 0.0 and not r.motor_enabled and r.faulted
    p.driver.write(0.05, True, r.sequence)  # still latched: a command does not re-enable
    for _ in range(5):
        r = p.driver.read(1.0)
    assert r.status & StatusBits.WATCHDOG_TRIPPED and r.applied_torque_nm == 0.0
    mark = len(p.statuses)
    assert p.driver.reset_faults()
    st = p.wait_status(StatusEvent.RESET_DONE, since=mark)
    assert not st.status & StatusBits.WATCHDOG_TRIPPED
    summary = p.stop(signal.SIGINT)
    assert summary["watchdog_trips"] >= 1 and summary["last_applied_torque_nm"] == 0.0
    assert summary["stop_reason"] == "SIGINT"
    print(
        f"realtime: {n} samples in 0.4 s wall ({sim_span_s:.3f} s sim), deadline lateness mean "
        f"{summary['deadline_lateness_mean_us']:.0f} us max {summary['deadline_lateness_max_us']:.0f} us, "
        f"overruns {summary['deadline_overruns']}, grid resets {summary['deadline_resets']}"
    )


@pytest.mark.integration
@pytest.mark.ros
def test_lockstep_publishes_clock(sim, ros_domain_id):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    node = rclpy.create_node("clock_listener", context=ctx)
    stamps: list[int] = []
    node.create_subscription(
        Clock,
        "/clock",
        lambda m: stamps.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        p = sim("--clock-mode", "lockstep", "--publish-clock", "--clock-every", "10")
        r = p.first_sample()
        deadline = time.monotonic() + 10
        while node.count_publishers("/clock") == 0 and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert node.count_publishers("/clock") == 1
        for step in range(1, 301):
            p.driver.write(0.0, False, r.sequence)
            r = p.driver.read(5.0)
            assert r is not None
            ex.spin_once(timeout_sec=0.0)
            # the subscription sees the publisher before the publisher has matched the subscription (a
            # volatile writer drops what it publishes before): until a first stamp arrives, wait for it
            # after each publishing step (every 10th), then step at full speed
            deadline = time.monotonic() + 0.5
            while step % 10 == 0 and not stamps and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
        assert stamps, "no /clock message within 0.5 s of any of the 30 publishing steps"
        deadline = time.monotonic() + 3
        while (not stamps or stamps[-1] < r.hardware_stamp_ns) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert stamps and stamps[-1] == r.hardware_stamp_ns == 300_000_000  # sim time, published before the sample
        assert all(b > a for a, b in zip(stamps, stamps[1:])) and all(s % 10_000_000 == 0 for s in stamps)
        summary = p.stop(signal.SIGTERM)
        assert summary["clock_published"] == 31  # the initial instant + every 10th of 300 steps
        print(
            f"/clock publish cost: mean {summary['clock_publish_mean_us']:.1f} us, "
            f"max {summary['clock_publish_max_us']:.0f} us"
        )
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def test_bad_arguments_exit_2(tmp_path, capsys):
    from gear_rattle_nodes.hardware.sim_controller import main

    key = write_key_file(tmp_path)
    ends = ["--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9", "--key-file", str(key)]
    assert main(["--rig", str(tmp_path / "missing.yaml"), *ends]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["--rig", "x", "--listen", "nonsense", "--peer", "127.0.0.1:9", "--key-file", str(key)])
    assert info.value.code == 2 and "HOST:PORT" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:  # the key file is required
        main(["--rig", "x", "--listen", "127.0.0.1:0", "--peer", "127.0.0.1:9"])
    assert info.value.code == 2 and "--key-file" in capsys.readouterr().err
    rig = Path(__file__).resolve().parents[2] / "rigs" / "seed_rig.yaml"  # a valid rig file: the key is what is refused
    assert main(["--rig", str(rig), *ends, "--watchdog-ms", "0"]) == 2
    capsys.readouterr()
    open_key = write_key_file(tmp_path, mode=0o644, name="open.key")
    assert main(["--rig", str(rig), *ends[:4], "--key-file", str(open_key)]) == 2
    err = capsys.readouterr().err
    assert str(open_key) in err and "0644" in err and len(err.strip().splitlines()) == 1
    anywhere = ["--listen", "0.0.0.0:0", "--peer", "127.0.0.1:9", "--key-file", str(key)]
    assert main(["--rig", str(rig), *anywhere]) == 2
    assert "0.0.0.0" in capsys.readouterr().err


class _FakePhysics:
    """Counts-per-torque toy physics: each step adds round(100 * torque) counts to the drive."""

    def __init__(self) -> None:
        self.k = 0
        self.c1 = 0
        self.torques: list[float] = []

    def _reading(self):
        from types import SimpleNamespace

        return SimpleNamespace(
            time_s=self.k * 1e-3, counts_drive=self.c1, counts_driven=-self.c1, hardware_stamp_ns=self.k * 1_000_000
        )

    def reset(self):
        self.k = self.c1 = 0
        return self._reading()

    def step(self, torque_nm: float):
        self.torques.append(torque_nm)
        self.k += 1
        self.c1 += round(100 * torque_nm)
        return self._reading()


def _pc_socket():
    pc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pc.bind(("127.0.0.1", 0))
    pc.settimeout(1.0)
    return pc


def test_controller_logic_in_process():
    """Lockstep stepping, stale / replayed / unauthenticated / foreign datagrams, clipping, HELLO,
    RESET, watchdog latch, the stop rule."""
    from gear_rattle_analysis.params import RigConfig
    from gear_rattle_nodes.hardware.grio_session import PcEndpoint
    from gear_rattle_nodes.hardware.sim_controller import SimController, SimControllerConfig
    from gear_rattle_nodes.protocol import (
        EncoderSampleDatagram,
        ResetDatagram,
        SessionDatagram,
        StatusDatagram,
        TorqueCommandDatagram,
        encode,
    )

    pc = _pc_socket()
    peer = pc.getsockname()
    phys = _FakePhysics()
    ctl = SimController(
        RigConfig(),
        SimControllerConfig(listen=("127.0.0.1", 0), peer=peer, status_period_s=0.0),
        physics=phys,
        key_schedule=SCHEDULE,
    )
    end = PcEndpoint(SCHEDULE)
    try:
        ctl.reading = phys.reset()
        ctl.send_sample()  # no session yet: nothing is sent
        ctl.handle_datagram(encode(TorqueCommandDatagram(0, 0, 1.0, True, 0), SCHEDULE.hello), peer, 0)  # no session
        assert ctl.c["commands_unauthenticated"] == 1 and phys.k == 0
        ctl.handle_datagram(end.hello(0, 0), peer, 0)
        assert isinstance(end.open(pc.recv(100)), SessionDatagram) and end.has_session
        startup, ack, first = (end.open(pc.recv(100)) for _ in range(3))
        assert (startup.event, ack.event) == (StatusEvent.STARTUP, StatusEvent.HELLO_ACK)
        assert isinstance(first, EncoderSampleDatagram) and first.sequence == 0

        def cmd(seq, torque, answers, enable=True):
            return end.seal(TorqueCommandDatagram(seq, 0, torque, enable, answers))

        ctl.handle_datagram(cmd(1, 1.0, 0), peer, 0)  # valid: one step
        s1 = end.open(pc.recv(100))
        assert s1.sequence == 1 and s1.applied_torque_nm == 1.0 and s1.status & StatusBits.MOTOR_ENABLED
        ctl.handle_datagram(cmd(2, 1.0, 0), peer, 0)  # answers an old sample: stale
        ctl.handle_datagram(cmd(1, 1.0, 1), peer, 0)  # repeated command sequence: replayed
        ctl.handle_datagram(cmd(3, 1.0, 1), ("127.0.0.1", peer[1] + 1), 0)  # foreign source
        ctl.handle_datagram(b"GRIO garbage", peer, 0)  # malformed
        ctl.handle_datagram(encode(StatusDatagram(0, 0, StatusBits.NONE, 1), SCHEDULE.hello), peer, 0)  # direction
        forged = bytearray(cmd(4, 5.0, 1))
        forged[24] ^= 1
        ctl.handle_datagram(bytes(forged), peer, 0)  # a bit flipped: MAC mismatch
        ctl.handle_datagram(cmd(5000, 5.0, 1), peer, 0)  # far ahead: rejected, never adopted
        assert phys.k == 1
        ctl.handle_datagram(cmd(5, 99.0, 1), peer, 0)  # clipped at the 5.5 N m limit
        s2 = end.open(pc.recv(100))
        assert s2.applied_torque_nm == 5.5 and s2.status & StatusBits.TORQUE_SATURATED
        assert s2.status & StatusBits.COMMAND_REJECTED and s2.command_answers_sequence == 1
        ctl.handle_datagram(cmd(6, 2.0, 2, enable=False), peer, 0)  # disabled: zero torque
        assert end.open(pc.recv(100)).applied_torque_nm == 0.0
        assert phys.torques == [1.0, 5.5, 0.0]
        c = ctl.c
        assert c["commands_stale"] == 1 and c["commands_replayed"] == 1 and c["commands_far_ahead"] == 1
        assert c["commands_malformed"] == 1 and c["wrong_direction"] == 1 and c["commands_unauthenticated"] == 2
        assert c["dropped_wrong_source"] == 1 and c["commands_rejected"] == 7 and c["commands_accepted"] == 3
        # HELLO: a new session; its window starts at the HELLO's sequence, the motor is disabled.
        ctl.handle_datagram(end.hello(100, 0), peer, 0)
        session = end.open(pc.recv(100))
        ack, again = end.open(pc.recv(100)), end.open(pc.recv(100))
        assert isinstance(session, SessionDatagram) and ack.event == StatusEvent.HELLO_ACK and again.sequence == 3
        ctl.handle_datagram(cmd(101, 0.5, 3), peer, 0)
        assert end.open(pc.recv(100)).sequence == 4
        # Watchdog latch: torque zero even for enabled commands, until RESET.
        ctl.watchdog_armed, ctl.last_command_time_ns = True, 0
        ctl._check_watchdog(10**9)
        wd = end.open(pc.recv(100))
        assert wd.event == StatusEvent.WATCHDOG and wd.status & StatusBits.WATCHDOG_TRIPPED
        ctl.handle_datagram(cmd(102, 1.0, 4), peer, 0)
        s5 = end.open(pc.recv(100))
        assert s5.applied_torque_nm == 0.0 and not s5.status & StatusBits.MOTOR_ENABLED
        # RESET clears the latch, forgets the last command and arms the watchdog.
        ctl.handle_datagram(end.seal(ResetDatagram(103, 0)), peer, 10**9)
        done = end.open(pc.recv(100))
        assert done.event == StatusEvent.RESET_DONE and not done.status & StatusBits.WATCHDOG_TRIPPED
        assert not done.status & StatusBits.MOTOR_ENABLED and done.applied_torque_nm == 0.0
        assert ctl.watchdog_armed and ctl.commanded_torque_nm == 0.0 and not ctl.enabled
        ctl.handle_datagram(end.seal(ResetDatagram(103, 0)), peer, 10**9)  # a replayed RESET: refused
        assert ctl.c["resets"] == 1 and ctl.c["commands_replayed"] == 2
        ctl.handle_datagram(cmd(104, 1.0, 5), peer, 10**9)
        assert end.open(pc.recv(100)).applied_torque_nm == 1.0
        # The stop rule: a stop answering a sample already passed is applied at once, without a step.
        ctl.handle_datagram(cmd(105, 2.0, 6), peer, 10**9)  # step: sample 7
        end.open(pc.recv(100))
        steps = phys.k
        ctl.handle_datagram(cmd(106, 0.0, 6, enable=False), peer, 10**9)
        stop = end.open(pc.recv(100))
        assert stop.event == StatusEvent.STOP_APPLIED and stop.applied_torque_nm == 0.0
        assert not stop.status & StatusBits.MOTOR_ENABLED and phys.k == steps and ctl.c["stops_applied"] == 1
        ctl.handle_datagram(cmd(107, 3.0, 6), peer, 10**9)  # an enabled torque answering the past: stale
        assert ctl.c["commands_stale"] == 2 and not ctl.enabled
        summary = ctl.shutdown()
        final = end.open(pc.recv(100))
        assert final.event == StatusEvent.SHUTDOWN and final.applied_torque_nm == 0.0
        assert final.status & StatusBits.SHUTTING_DOWN and summary["last_applied_torque_nm"] == 0.0
    finally:
        pc.close()
        ctl.close()


def test_realtime_loop_in_process_runs_for_duration():
    """The deadline loop: one sample per period, stops itself after --duration-s of sim time."""
    from gear_rattle_analysis.params import RigConfig
    from gear_rattle_nodes.hardware.sim_controller import SimController, SimControllerConfig

    drv = UdpRigDriver("127.0.0.1", _free_udp_port(), "127.0.0.1", 0, 40000, key_schedule=SCHEDULE, send_hello=False)
    drv.open()
    settings = SimControllerConfig(
        listen=drv.controller_address, peer=drv.local_address, clock_mode="realtime", duration_s=0.1
    )
    ctl = SimController(RigConfig(), settings, physics=_FakePhysics(), key_schedule=SCHEDULE)
    try:
        drv.hello()  # taken by the controller's first drain, before its first period
        t0 = time.monotonic()
        ctl.run()
        wall_s = time.monotonic() - t0
        summary = ctl.shutdown()
    finally:
        ctl.close()
    try:
        readings = []
        while (r := drv.read(0.05)) is not None:
            readings.append(r)
        assert summary["stop_reason"] == "duration" and summary["steps"] == 100
        assert [r.sequence for r in readings] == list(range(101))
        assert wall_s >= 0.099  # never faster than the wall clock
        assert drv.last_status.event == StatusEvent.SHUTDOWN and summary["watchdog_trips"] == 0
    finally:
        drv.close()


def test_fault_injection_in_process():
    """--drop-probability loses samples (the lockstep re-send recovers them); --fault-at-s latches a fault."""
    from gear_rattle_analysis.params import RigConfig
    from gear_rattle_nodes.hardware.sim_controller import SimController, SimControllerConfig

    drv = UdpRigDriver("127.0.0.1", _free_udp_port(), "127.0.0.1", 0, 40000, key_schedule=SCHEDULE, send_hello=False)
    drv.open()
    settings = SimControllerConfig(
        listen=drv.controller_address,
        peer=drv.local_address,
        drop_probability=0.3,
        fault_at_s=0.05,
        status_period_s=0.0,
        seed=5,
    )
    ctl = SimController(RigConfig(), settings, physics=_FakePhysics(), key_schedule=SCHEDULE)
    try:
        ctl.reading = ctl.physics.reset()
        drv.hello()
        ctl._drain()
        first = drv.read(0.5)
        assert first is not None and first.sequence == 0 and drv.has_session  # re-sent after SESSION
        got = [first]
        for _ in range(100):
            ctl.step()
            r = drv.read(0.02)
            if r is None:  # dropped: the lockstep re-send brings the same sample
                ctl.send_sample(resend=True)
                r = drv.read(0.02)
            if r is not None:
                got.append(r)
        dropped = ctl.c["samples_dropped"]
        assert 10 < dropped < 60
        c = drv.counters
        assert c["samples_accepted"] == len(got) and drv.unaccounted() == 0
        assert c["samples_missing"] == 100 - (len(got) - 1)  # only samples whose re-send was dropped too
        assert drv.last_status.event == StatusEvent.FAULT and drv.last_status.status & StatusBits.CONTROLLER_FAULT
        faulted = [r for r in got if r.sequence >= 50]
        assert faulted and all(r.faulted and not r.motor_enabled for r in faulted)
        assert drv.reset_faults()
        ctl._drain()
        assert drv.read(0.0) is None
        assert (
            drv.last_status.event == StatusEvent.RESET_DONE and not drv.last_status.status & StatusBits.CONTROLLER_FAULT
        )
    finally:
        ctl.close()
        drv.close()


@pytest.mark.integration
def test_motor_stop_confirms_the_stop_through_a_session_of_its_own(sim, tmp_path):
    """The launcher's last resort: the PC side dies with the motor enabled (no stop sent); stop_motor
    binds the same PC endpoint, says HELLO, stops the motor and sees the controller confirm it."""
    from gear_rattle_nodes.hardware.motor_stop import stop_motor

    p = sim("--clock-mode", "lockstep", "--resend-ms", "50")
    r = p.first_sample()
    for _ in range(20):
        assert p.driver.write(1.5, True, r.sequence)
        r = p.driver.read(5.0)
    assert r.motor_enabled and r.applied_torque_nm == 1.5
    pc_port = p.driver.local_address[1]
    p.driver._sock.close()  # the servo dies: no last command
    p.driver._sock = None
    report = stop_motor("127.0.0.1", p.controller_port, "127.0.0.1", pc_port, str(tmp_path / "grio.key"))
    assert report.session and report.commands_sent == 3 and report.confirmed, report.summary()
    assert report.applied_torque_nm == 0.0 and not report.status & StatusBits.MOTOR_ENABLED
    assert "confirmed" in report.summary()
    p.proc.send_signal(signal.SIGTERM)
    out, _ = p.proc.communicate(timeout=10)
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["last_applied_torque_nm"] == 0.0 and summary["hellos"] >= 2


def test_motor_stop_without_a_controller_reports_no_session(tmp_path):
    from gear_rattle_nodes.hardware.motor_stop import stop_motor

    report = stop_motor("127.0.0.1", _free_udp_port(), "127.0.0.1", 0, str(write_key_file(tmp_path)), timeout_s=0.3)
    assert not report.session and not report.confirmed and "did not answer" in report.summary()


@pytest.mark.integration
def test_forged_replayed_and_far_ahead_commands_never_move_the_simulated_rig(sim):
    """The controller process in lockstep, forged datagrams sent from the PC's own address (a
    spoofed source) between genuine commands: none accepted, the applied torque is always the
    genuine one, and an authentic command far ahead locks nobody out."""
    from grio_support import OTHER_SCHEDULE

    from gear_rattle_nodes.protocol import TorqueCommandDatagram, encode

    p = sim("--clock-mode", "lockstep", "--resend-ms", "50", "--status-period-s", "0")
    r = p.first_sample()
    drv = p.driver
    sent: list[bytes] = []
    real_send = drv._send
    drv._send = lambda data: sent.append(data) or real_send(data)  # keep genuine datagrams to replay
    alien = OTHER_SCHEDULE.session(bytes(16), bytes(16)).pc_to_controller
    assert drv.write(0.5, True, r.sequence)
    r = drv.read(5.0)
    genuine = 1
    for step in range(200):
        seq = drv._tx_sequence  # forged first, then the genuine command: its answer shows all were taken
        forged = [
            encode(TorqueCommandDatagram(seq, 0, 5.0, True, r.sequence), alien),  # another key
            sent[-1][:-16] + bytes(16),  # no MAC
            sent[-1],  # a replay of the PC's last command
            bytes(b ^ (1 if i == 24 else 0) for i, b in enumerate(sent[-1])),  # a flipped bit
        ]
        for data in forged:
            drv._sock.sendto(data, drv.controller_address)
        if step == 100:  # an authentic command far ahead of the window: rejected, never adopted
            far = drv._endpoint.seal(TorqueCommandDatagram((seq + 5000) % 2**32, 0, 5.0, True, r.sequence))
            drv._sock.sendto(far, drv.controller_address)
        assert drv.write(0.5, True, r.sequence)
        genuine += 1
        r = drv.read(5.0)
        assert r is not None and r.applied_torque_nm == 0.5, (step, r)
    summary = p.stop(signal.SIGTERM)
    assert summary["commands_accepted"] == genuine == summary["steps"]
    assert summary["commands_unauthenticated"] == 3 * 200 and summary["commands_replayed"] == 200
    assert summary["commands_far_ahead"] == 1


@pytest.mark.integration
def test_realtime_reset_rearms_the_watchdog_and_applies_no_torque(sim):
    p = sim("--clock-mode", "realtime", "--watchdog-ms", "100")
    r = p.first_sample()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.3:  # drive with 2 N m
        r = p.driver.read(0.2)
        if r is not None:
            p.driver.write(2.0, True, r.sequence)
    mark = len(p.statuses)
    p.driver.write(2.0, True, p.driver.last_reading.sequence)
    p.wait_status(StatusEvent.WATCHDOG, timeout_s=5.0, since=mark)  # commands stop: the watchdog trips
    mark = len(p.statuses)
    assert p.driver.reset_faults()
    done = p.wait_status(StatusEvent.RESET_DONE, since=mark)
    assert not done.status & StatusBits.WATCHDOG_TRIPPED and done.applied_torque_nm == 0.0
    # No command after the reset: no torque (the last command is forgotten) and the watchdog, armed by
    # the reset, trips again.
    again = p.wait_status(StatusEvent.WATCHDOG, timeout_s=5.0, since=mark)
    assert again.status & StatusBits.WATCHDOG_TRIPPED
    later = p.driver.read(1.0)
    assert later is not None and later.applied_torque_nm == 0.0 and not later.motor_enabled
    summary = p.stop(signal.SIGINT)
    assert summary["watchdog_trips"] >= 2 and summary["resets"] == 1
