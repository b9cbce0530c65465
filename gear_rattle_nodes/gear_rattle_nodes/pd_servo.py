"""pd_servo node: PD position control of the drive gear at the encoder rate (seed Section 2.1).

The control law, saturation and fault latch are ``gear_rattle_analysis.servo.PDServo`` (the same
law the offline simulated rig uses).  The node adds: parameters (gains and limits default to the
rig file's ``drive`` section), the forcing plan (``/forcing/plan``, evaluated locally at each
sample's time with velocity and acceleration feedforward, so no setpoint crosses a process
boundary at 1 kHz), the watchdog on wall-clock time, the ``~/reset_fault`` service and the
observer topics ``/servo/command`` (ServoCommand per sample; with ``batch_size`` > 1 instead
``ServoCommandBatch`` on ``/servo/commands``, ``batch_size`` commands per message, docs/nodes.md
"Batched streams"), ``/servo/setpoint`` (the ForcingSetpoint actually applied, per sample) and
``/servo/status`` (RigStatus).

Safety: no fresh encoder sample within ``watchdog_timeout_s`` (wall clock) while the motor is driven,
a non-finite input, a
non-increasing or gapped hardware time, the controller announcing its shutdown, or (while a plan
runs) a sample whose status word shows a latched controller fault or controller watchdog trip
(``CONTROLLER_FAULT``, ``WATCHDOG_TRIPPED``: the controller applies no torque until RESET) gives zero torque
with the amplifier disabled and a latched fault until ``~/reset_fault``.  After a reset the servo
stays idle until the next plan (re-engaging a half-run plan would jump the setpoint).  For the same
reason a plan first seen more than ``max_late_start_s`` after its start (a generator whose clock
was not running, a plan delivered late) is refused: the servo stays idle for the whole plan, logs
the reason and reports it in ``/servo/status``.  Outside a plan the motor is disabled (STATE_IDLE,
zero torque).
"""

from __future__ import annotations

import math
import threading
import time
from array import array

from rclpy.node import Node

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.motion import DONE, FORCING, IDLE, RAMP
from gear_rattle_analysis.params import DriveParameters, load_rig
from gear_rattle_analysis.plan import ForcingPlan, SetpointCache
from gear_rattle_analysis.servo import PDServo, ServoState

from .hardware.interface import EncoderReading
from .protocol import StatusBits
from .qos import STATUS_DEPTH, batch_stream_depth, latched_qos, stream_qos

# controller status bits that mean "the commanded torque is not applied until RESET" (EncoderReading.faulted)
_CONTROLLER_LATCHES = StatusBits.CONTROLLER_FAULT | StatusBits.WATCHDOG_TRIPPED

__all__ = ["PdServoNode", "TickResult", "COMMAND_TOPIC", "COMMAND_BATCH_TOPIC"]

COMMAND_TOPIC = suite_topics.SERVO_COMMAND.name  # ServoCommand, one per control period (batch_size 0 or 1)
COMMAND_BATCH_TOPIC = suite_topics.SERVO_COMMANDS.name  # ServoCommandBatch, batch_size commands per message


class TickResult:
    __slots__ = ("torque_nm", "enable", "out", "sp", "run_index", "segment", "segment_time_s")

    def __init__(self, torque_nm, enable, out, sp, run_index, segment, segment_time_s):
        self.torque_nm = torque_nm
        self.enable = enable
        self.out = out
        self.sp = sp
        self.run_index = run_index
        self.segment = segment
        self.segment_time_s = segment_time_s


class PdServoNode(Node):
    """ROS node ``pd_servo`` (runs in the servo process, driven by the bridge's reads)."""

    PARAMS = {
        "rig_file": "",
        "kp_nm_per_rad": -1.0,  # < 0: from the rig file (drive.servo_kp_nm_per_rad)
        "kd_nms_per_rad": -1.0,
        "torque_limit_nm": -1.0,
        "velocity_filter_hz": -1.0,
        "feedforward_inertia_kgm2": -1.0,  # < 0: drive + driven inertia of the rig file
        "feedforward_damping_nms_per_rad": 0.0,
        "watchdog_timeout_s": 0.005,
        # a plan first engaged later than this after its start is refused (the setpoint would jump
        # by the motion already due: several rad once the spin-up is under way)
        "max_late_start_s": 0.25,
        "control_period_s": 0.001,
        "reliable_streams": True,
        "stream_depth": 5000,
        "publish_setpoint": False,  # the applied setpoint per sample on /servo/setpoint (costs a publish per tick)
        "status_period_s": 1.0,
        # lockstep flow control: hold the answer to the rig while the recorder is more than
        # flow_control_max_lag messages behind (its RigStatus on this topic, 1 Hz); "" = off
        "flow_control_status_topic": "",
        "flow_control_max_lag": 6000,
        "flow_control_max_wait_s": 10.0,
        "realtime_priority": 0,  # > 0: SCHED_FIFO priority of the servo loop thread (real rig: e.g. 80)
        "cpu_affinity": "",  # CPUs of the servo loop thread: "1", "2,3" or [2, 3] ("": any, the default)
        # > 1: ServoCommandBatch on /servo/commands, one per batch_size commands, instead of one
        # ServoCommand per command on /servo/command (0 or 1; the default, the real-time rig's)
        "batch_size": 1,
    }

    def __init__(self, **kwargs) -> None:
        from std_msgs.msg import String

        from gear_rattle_msgs.msg import ForcingSetpoint, RigStatus, ServoCommand, ServoCommandBatch
        from gear_rattle_msgs.srv import ResetFault

        super().__init__("pd_servo", **kwargs)
        from rcl_interfaces.msg import ParameterDescriptor

        for name, default in self.PARAMS.items():
            if name == "cpu_affinity":  # "1", 1, [2, 3] or "2,3": a launch variable "1" arrives as an integer
                self.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True))
            else:
                self.declare_parameter(name, default)
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        rig_file = str(g("rig_file"))
        rig = load_rig(rig_file) if rig_file else None
        drive = rig.drive if rig else DriveParameters()
        over = {}
        for pname, field in (
            ("kp_nm_per_rad", "servo_kp_nm_per_rad"),
            ("kd_nms_per_rad", "servo_kd_nms_per_rad"),
            ("torque_limit_nm", "torque_limit_nm"),
            ("velocity_filter_hz", "velocity_filter_hz"),
        ):
            if float(g(pname)) >= 0:
                over[field] = float(g(pname))
        if over:
            import dataclasses

            drive = dataclasses.replace(drive, **over)
        jff = float(g("feedforward_inertia_kgm2"))
        if jff < 0:
            jff = drive.drive_inertia_kgm2 + (rig.rig.driven_inertia_kgm2 if rig else 0.0)
        self.watchdog_timeout_s = float(g("watchdog_timeout_s"))
        self.max_late_start_s = float(g("max_late_start_s"))
        if not (math.isfinite(self.max_late_start_s) and self.max_late_start_s >= 0.0):
            raise SystemExit(f"pd_servo: max_late_start_s = {self.max_late_start_s!r}: must be a finite number >= 0")
        self.refused_plan: str = ""  # the reason the last plan was refused, for /servo/status
        self.period_s = float(g("control_period_s"))
        self.servo = PDServo(drive, jff, float(g("feedforward_damping_nms_per_rad")), self.watchdog_timeout_s)
        self.torque_limit_nm = self.servo.torque_limit_nm
        self.publish_setpoint = bool(g("publish_setpoint"))
        self._ServoCommand, self._ForcingSetpoint, self._RigStatus = ServoCommand, ForcingSetpoint, RigStatus
        qos = stream_qos(bool(g("reliable_streams")), int(g("stream_depth")))
        self.batch_size = max(int(g("batch_size")), 1)
        self._ServoCommandBatch = ServoCommandBatch
        if self.batch_size > 1:
            bqos = stream_qos(bool(g("reliable_streams")), batch_stream_depth(int(g("stream_depth")), self.batch_size))
            self.command_pub = self.create_publisher(ServoCommandBatch, COMMAND_BATCH_TOPIC, bqos)
        else:
            self.command_pub = self.create_publisher(ServoCommand, COMMAND_TOPIC, qos)
        self.stream_messages = 0  # messages published on /servo/command(s) and /servo/setpoint
        self.batch_flush_due = False  # a state change: the loop sends both batches at once
        self._new_batch()
        self.setpoint_pub = self.create_publisher(ForcingSetpoint, suite_topics.SERVO_SETPOINT.name, qos)
        self.status_pub = self.create_publisher(RigStatus, suite_topics.SERVO_STATUS.name, STATUS_DEPTH)
        self.create_subscription(String, suite_topics.FORCING_PLAN.name, self._on_plan, latched_qos())
        self.create_service(ResetFault, "~/reset_fault", self._on_reset)
        self.flow_topic = str(g("flow_control_status_topic"))
        self.flow_max_lag = int(g("flow_control_max_lag"))
        self.flow_max_wait_s = float(g("flow_control_max_wait_s"))
        self.flow_received: int | None = None  # messages the recorder has taken (written + lost + queued)
        self.flow_offset: int | None = None
        self.flow_waits = 0
        self.flow_wait_s = 0.0
        self.stream_peers: list = []  # nodes of this process whose stream_messages count too (the bridge)
        if self.flow_topic:
            self.create_subscription(RigStatus, self.flow_topic, self._on_flow_status, STATUS_DEPTH)
        period = float(g("status_period_s"))
        self.status_period_s = period
        # a timer on the executor; the servo process cancels it and publishes from its loop instead
        # (after a torque write: no executor wake-up, no GIL hand-over on the loop's latency path)
        self.status_timer = self.create_timer(period, self.publish_status) if period > 0 else None
        self._plan_text = ""
        self.plan: ForcingPlan | None = None
        self.cache: SetpointCache | None = None
        self.theta0: float | None = None
        self.aborted_plan: str | None = None
        self.engaged = False
        self.last_hw_t: float | None = None
        self.last_rx_mono: float | None = None
        self.fault_published = False
        self.reset_hook = None  # callable() that resets the controller's latches (driver RESET)
        self._cmd = ServoCommand()
        self._sp = ForcingSetpoint()
        self._last_state = None
        self.loop_stats = None  # servo_process.LoopStats of the loop driving this node (one line in /servo/status)
        self.lock = threading.Lock()
        self.get_logger().info(
            f"PD servo: kp {drive.servo_kp_nm_per_rad:g} N m/rad, kd {drive.servo_kd_nms_per_rad:g} N m s/rad, "
            f"J_ff {jff:g} kg m^2, torque limit {drive.torque_limit_nm:g} N m, watchdog {self.watchdog_timeout_s:g} s"
        )

    # ------------------------------------------------------------------ inputs
    def _on_plan(self, msg) -> None:
        if msg.data == self._plan_text:
            return  # the generator re-publishes its plan (late joiners): nothing new
        self._plan_text = msg.data
        try:
            plan = ForcingPlan.from_json(msg.data)
        except Exception as exc:  # noqa: BLE001 - a bad plan is logged and ignored
            self.get_logger().error(f"ignored malformed plan: {exc}")
            return
        same = self.plan is not None and plan.plan_id == self.plan.plan_id and plan.start_time_ns == self.plan.start_time_ns
        # blocks of 250 setpoints: one prefetch costs ~0.12 ms (1000: ~0.3-0.55 ms, once per second, which
        # delayed the pick-up of the next sample on a loaded machine)
        cache = SetpointCache(plan, self.period_s, 250)
        with self.lock:
            self.plan, self.cache = plan, cache
            if not same:
                self.theta0 = None
                self.engaged = False
                self.aborted_plan = None  # a new plan (a restarted generator may reuse an id)
        self.get_logger().info(f"plan {plan.plan_id} received ({plan.active_runs} runs)")

    def _on_flow_status(self, msg) -> None:
        # the recorder's RigStatus: taken = on disk (datagrams_accepted) + lost (datagrams_rejected: a
        # full disk stops its recording, not the rig) + waiting (messages_queued: writer queue, open chunk)
        received = int(msg.datagrams_accepted) + int(msg.datagrams_rejected) + int(msg.messages_queued)
        if self.flow_offset is None:  # messages published before the recorder subscribed never count
            self.flow_offset = self.published_streams - received
        self.flow_received = received

    @property
    def published_streams(self) -> int:
        """Stream messages published by this process (servo + bridge), what the recorder must take."""
        return self.stream_messages + sum(p.stream_messages for p in self.stream_peers)

    def flow_lag(self) -> int:
        if self.flow_received is None or self.flow_offset is None:
            return 0
        return self.published_streams - self.flow_offset - self.flow_received

    def flow_gate(self, should_stop=None) -> None:
        """Lockstep back-pressure: wait (the rig waits for our answer) until the recorder catches up.

        ``should_stop`` (a callable) ends the wait at once when it returns true: a stop request
        must never sit behind the recorder (the launcher's motor-stop deadline is a few seconds,
        ``flow_control_max_wait_s`` may be longer).
        """
        if not self.flow_topic or self.flow_lag() <= self.flow_max_lag:
            return
        t0 = time.monotonic()
        self.flow_waits += 1
        while self.flow_lag() > self.flow_max_lag // 2 and time.monotonic() - t0 < self.flow_max_wait_s:
            if should_stop is not None and should_stop():
                self.flow_wait_s += time.monotonic() - t0
                return
            time.sleep(0.002)
        self.flow_wait_s += time.monotonic() - t0
        if self.flow_lag() > self.flow_max_lag // 2:
            self.get_logger().warning(f"recorder still {self.flow_lag()} messages behind after {self.flow_max_wait_s} s")
            self.flow_offset = self.published_streams - (self.flow_received or 0)  # re-base, go on

    def _on_reset(self, request, response):
        with self.lock:
            was = self.servo.fault_reason
            if self.servo.faulted:
                self.aborted_plan = self.plan.plan_id if self.plan is not None else None
            self.servo.reset()
            self.engaged = False
            self.fault_published = False
        if self.reset_hook is not None:
            self.reset_hook()
        response.success = True
        response.message = f"cleared: {was}" if was else "no fault"
        self.get_logger().info(f"reset_fault: {response.message}")
        self.publish_status()
        return response

    def controller_shutdown(self, reason: str) -> None:
        with self.lock:
            self.servo.latch_fault(reason)

    # ------------------------------------------------------------------ the tick (on the loop thread)
    def update(self, reading: EncoderReading, stamp_ns: int) -> TickResult:
        """One servo step for a fresh sample; returns what to write to the driver."""
        with self.lock:
            return self._update(reading, stamp_ns)

    def _update(self, reading: EncoderReading, stamp_ns: int) -> TickResult:
        self.last_rx_mono = time.monotonic()
        t_hw = reading.hardware_stamp_ns * 1e-9
        self.last_hw_t = t_hw
        plan = self.plan
        sp = None
        k, seg, tseg = -1, IDLE, 0.0
        active = plan is not None and plan.plan_id != self.aborted_plan
        if active:
            t_plan = (stamp_ns - plan.start_time_ns) * 1e-9
            active = 0.0 <= t_plan < plan.end_s
        if active and not self.servo.faulted and reading.faulted:
            # the controller latched a fault or its own watchdog (e.g. a loop stall longer than its 20 ms):
            # it applies no torque until RESET, whatever we send. Driving on would silently run a plan on
            # a rig that does not move as commanded: latch our fault too (~/reset_fault RESETs both)
            bits = reading.status & _CONTROLLER_LATCHES
            self.servo.latch_fault(f"rig controller latched {bits.name or int(bits)}: it applies no torque "
                                   "until RESET (~/reset_fault)")
        if self.servo.faulted:
            out = self.servo.update(t_hw, reading.drive_angle_rad, 0.0, 0.0, 0.0)
            return TickResult(0.0, False, out, None, -1, IDLE, 0.0)
        if not active:
            if self.engaged:  # plan over: motor off, filter state kept fresh for the next plan
                self.engaged = False
            self.servo.reset() if self.servo.state != ServoState.READY else None
            out = self.servo.check_watchdog(t_hw)
            return TickResult(0.0, False, out, None, -1, IDLE, 0.0)
        if self.theta0 is None:
            if t_plan > self.max_late_start_s:
                # first seen half run: engaging would step the setpoint by the motion already due
                self.aborted_plan = plan.plan_id
                self.refused_plan = (f"plan {plan.plan_id} refused: first engaged {t_plan:.3f} s after its start "
                                     f"(> max_late_start_s = {self.max_late_start_s:g} s)")
                self.get_logger().error(self.refused_plan + "; the motor stays off for this plan")
                self.servo.reset() if self.servo.state != ServoState.READY else None
                return TickResult(0.0, False, self.servo.check_watchdog(t_hw), None, -1, IDLE, 0.0)
            self.theta0 = reading.drive_angle_rad
        # run index, segment and segment time only label /servo/setpoint: ``publish`` finds them
        # (plan.locate, ~50 us) off the latency path, and only when setpoints are published
        a, v, acc, e, s = self.cache.at(t_plan)
        sp = (self.theta0 + a, v, acc, e)
        out = self.servo.update(t_hw, reading.drive_angle_rad, sp[0], v, acc)
        self.engaged = True
        if out.state == ServoState.FAULT:
            return TickResult(0.0, False, out, sp, k, seg, tseg)
        torque = out.torque_nm
        if not math.isfinite(torque) or abs(torque) > self.torque_limit_nm:  # defence in depth
            torque = 0.0
        return TickResult(torque, True, out, sp, k, seg, tseg)

    def on_timeout(self) -> TickResult | None:
        """No sample within the read timeout: the watchdog (wall clock) latches a fault once armed."""
        if self.last_rx_mono is None or self.servo.faulted or not self.engaged:
            return None  # armed while the motor is driven (idle: torque already zero, motor disabled)
        elapsed = time.monotonic() - self.last_rx_mono
        if elapsed <= self.watchdog_timeout_s:
            return None
        if self.servo.state == ServoState.READY:
            self.servo.latch_fault(f"watchdog: no encoder sample for {elapsed:.6f} s > {self.watchdog_timeout_s:g} s")
        else:
            self.servo.check_watchdog(self.last_hw_t + elapsed)
        if not self.servo.faulted:  # hardware-time bookkeeping disagreed: latch anyway
            self.servo.latch_fault(f"watchdog: no encoder sample for {elapsed:.6f} s")
        out = self.servo.update(self.last_hw_t, 0.0, 0.0, 0.0, 0.0)
        return TickResult(0.0, False, out, None, -1, IDLE, 0.0)

    def fault_tick(self) -> TickResult:
        """The zero-torque output of a latched fault (for announcing it between samples)."""
        out = self.servo.update(self.last_hw_t or 0.0, 0.0, 0.0, 0.0, 0.0)
        return TickResult(0.0, False, out, None, -1, IDLE, 0.0)

    # ------------------------------------------------------------------ publishing (observers only)
    def publish(self, tick: TickResult, stamp_ns: int, encoder_sequence: int) -> None:
        """Publish the command of one tick (``batch_size`` <= 1) or add it to the batch.

        A full batch, or a state change, sets ``batch_flush_due``: the loop then sends this
        batch and the bridge's together (:meth:`flush_batch`).
        """
        out = tick.out
        enable = tick.enable
        if out.state == ServoState.FAULT:
            state, reason = 2, out.fault_reason  # ServoCommand.STATE_FAULT
        else:
            state, reason = (1 if enable else 0), ""  # STATE_RUNNING / STATE_IDLE
        if self.batch_size > 1:  # plain arrays: no rclpy message field setters on the loop thread
            self._b_stamp.append(stamp_ns)
            self._b_torque.append(float(tick.torque_nm))
            if enable:
                self._b_unsat.append(float(out.unsaturated_torque_nm))
                self._b_err.append(float(out.tracking_error_rad))
                self._b_sat.append(bool(out.saturated))
            else:
                self._b_unsat.append(0.0)
                self._b_err.append(0.0)
                self._b_sat.append(False)
            self._b_state.append(state)
            self._b_seq.append(encoder_sequence)
            if state == 2 and not self._b_fault:
                self._b_fault = reason
            if len(self._b_stamp) >= self.batch_size:
                self.batch_flush_due = True
        else:
            c = self._cmd
            c.header.stamp.sec, c.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            c.torque_nm = float(tick.torque_nm)
            c.unsaturated_torque_nm = float(out.unsaturated_torque_nm) if enable else 0.0
            c.tracking_error_rad = float(out.tracking_error_rad) if enable else 0.0
            c.saturated = bool(out.saturated) if enable else False
            c.state, c.fault_reason = state, reason
            c.encoder_sequence = encoder_sequence
            self.command_pub.publish(c)
            self.stream_messages += 1
        if state != self._last_state:
            self._last_state = state
            if self.batch_size > 1:
                self.batch_flush_due = True  # observers see a state change without waiting for the batch
            self.publish_status()
        if not self.publish_setpoint:
            return
        m = self._sp
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        plan = self.plan
        if tick.sp is not None and plan is not None:
            if tick.run_index < 0 and tick.segment == IDLE:  # not located yet (see _update)
                tick.segment, tick.run_index, tick.segment_time_s = plan.locate((stamp_ns - plan.start_time_ns) * 1e-9)
            m.drive_angle_rad, m.drive_velocity_rad_per_s, m.drive_acceleration_rad_per_s2, m.eps_rad = tick.sp
            m.rotation_hz = plan.rotation_hz
            seg = tick.segment
            m.segment = seg if seg <= FORCING else (RAMP if seg == DONE and tick.run_index >= 0 else IDLE)
            if tick.run_index >= 0:
                run = plan.runs[tick.run_index]
                m.phase_rad = float(run.phase_rad % (2 * math.pi))
                m.run_id = run.run_id
            else:
                m.phase_rad, m.run_id = 0.0, ""
            m.segment_time_s = float(tick.segment_time_s)
        else:
            m.drive_angle_rad = m.drive_velocity_rad_per_s = m.drive_acceleration_rad_per_s2 = m.eps_rad = 0.0
            m.segment, m.run_id, m.segment_time_s, m.phase_rad = IDLE, "", 0.0, 0.0
        self.setpoint_pub.publish(m)
        self.stream_messages += 1

    def _new_batch(self) -> None:
        self._b_stamp, self._b_torque, self._b_unsat, self._b_err = array("q"), array("d"), array("d"), array("d")
        self._b_sat: list[bool] = []
        self._b_state, self._b_seq = array("B"), array("I")
        self._b_fault = ""

    @property
    def batch_pending(self) -> int:
        """Commands held for the next batch (0 without batching)."""
        return len(self._b_stamp)

    def flush_batch(self) -> bool:
        """Publish the commands held for the batch now (if any); True when a batch went out."""
        self.batch_flush_due = False
        if not len(self._b_stamp):
            return False
        b = self._ServoCommandBatch()
        b.header.stamp.sec, b.header.stamp.nanosec = divmod(self._b_stamp[-1], 1_000_000_000)
        b.stamp_ns, b.torque_nm, b.unsaturated_torque_nm = self._b_stamp, self._b_torque, self._b_unsat
        b.tracking_error_rad, b.saturated, b.state = self._b_err, self._b_sat, self._b_state
        b.encoder_sequence, b.fault_reason = self._b_seq, self._b_fault
        self._new_batch()  # before publishing: a failed publish drops this batch, never repeats it
        self.command_pub.publish(b)
        self.stream_messages += 1
        return True

    def publish_status(self) -> None:
        msg = self._RigStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.node = self.get_name()
        if self.servo.faulted:
            msg.level, msg.faults = msg.LEVEL_FAULT, [self.servo.fault_reason]
        else:
            msg.level = msg.LEVEL_OK
        plan = self.plan
        msg.detail = f"state {self.servo.state.name}" + (f", plan {plan.plan_id}" if plan else "")
        if self.loop_stats is not None:
            msg.detail += "; " + self.loop_stats.brief()
        if self.refused_plan and plan is not None and plan.plan_id == self.aborted_plan:
            if msg.level == msg.LEVEL_OK:
                msg.level = msg.LEVEL_WARN
            msg.faults = [*msg.faults, self.refused_plan]
        self.status_pub.publish(msg)

