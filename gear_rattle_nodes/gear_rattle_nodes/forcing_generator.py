"""forcing_generator node: run protocol and sweep schedule of the drive motion (seed Eq. 1).

The node owns *what* the drive does and *when*; it does not stream setpoints at 1 kHz.  A run
(``~/set_forcing``) or a sweep (``~/run_sweep`` action) becomes one :class:`ForcingPlan`, a
timeline in ROS time (sim time in lockstep)::

    [spin-up] run 0 (baseline, ramp, forcing) [ramp-down] run 1 ... [ramp-down] [spin-down] idle

published once (reliable, transient local) on ``/forcing/plan`` as JSON.  The servo process
evaluates the plan locally at each encoder sample's time, so nothing crosses a process boundary
at 1 kHz (docs/nodes.md, "servo path").  Run k follows Eq. 1 in its own clock
``tau = t - T_k``: ``theta1 = Theta_k + 2 pi Omega tau + eps(tau) cos(2 pi Omega tau + phi_k)``
(``gear_rattle_analysis.motion.RunSchedule``); the offsets ``Theta_k`` keep the gross rotation
continuous, the ramp-down (eps back to 0 over ``rampdown_s``) keeps the angle continuous between
runs, the spin-up / spin-down are the cosine-smoothed profile of ``RunSchedule.spinup_s``.

Limits (amplitude, rotation rate, peak acceleration: ``motion.validate_limits``) are checked
for every service request, action goal and parameter update; parameter updates are validated
as a whole (the default run built from all the new values must pass).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.motion import (
    DONE,
    FORCING,
    IDLE,
    RAMP,
    MotionError,
)
from gear_rattle_analysis.plan import (
    SEGMENT_TEXT,
    ForcingPlan,
    PlanSetpoint,
    SetpointCache,
    build_sweep,
    check_plan_limits,
)

from .qos import latched_qos

__all__ = ["ForcingPlan", "PlanSetpoint", "SetpointCache", "ForcingGenerator", "main", "SEGMENT_TEXT",
           "build_sweep", "check_plan_limits"]

TWO_PI = 2.0 * math.pi


# ============================================================================ the node
PARAMS: dict[str, Any] = {
    "rotation_hz": 1.0,
    "baseline_s": 20.0,
    "ramp_s": 2.0,
    "forcing_s": 60.0,
    "spinup_s": 2.0,
    "rampdown_s": 2.0,
    "start_delay_s": 0.2,
    # use_sim_time: a plan is made only once /clock has been received (before that the node's
    # time is 0 and the plan would start in the past of the rig); how long a request waits for it
    "clock_wait_s": 5.0,
    "default_eps_rad": 0.43,
    "default_phase_rad": 0.0,
    "eps_values_rad": [0.39, 0.43, 0.46],
    "phase_values_rad": [0.0, 1.5708, 3.1416, 4.7124],
    "max_eps_rad": 0.8,
    "max_rotation_hz": 5.0,
    "max_acceleration_rad_per_s2": 200.0,
    "feedback_period_s": 0.25,
    "setpoint_publish_hz": 20.0,
    "plan_republish_period_s": 1.0,
    "rig_file": "",
}


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    from .diagnostics import enable_stack_dumps

    enable_stack_dumps()  # stacks on SIGUSR1 (the launcher, before a SIGKILL)
    rclpy.init(args=argv)
    node = ForcingGenerator()
    executor = MultiThreadedExecutor(num_threads=3)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _rig_limits(rig_file: str) -> dict[str, Any]:
    """Drive limits (``max_*`` parameter defaults) from the ``drive`` section of ``rig_file`` ("": none)."""
    if not rig_file:
        return {}
    from gear_rattle_analysis.params import load_rig

    drive = load_rig(rig_file).drive
    return {
        "max_eps_rad": drive.max_eps_rad,
        "max_rotation_hz": drive.max_rotation_hz,
        "max_acceleration_rad_per_s2": drive.max_acceleration_rad_per_s2,
    }


def _node_base():
    from rclpy.node import Node

    return Node


class ForcingGenerator(_node_base()):  # type: ignore[misc]
    """ROS node ``forcing_generator``: ``~/set_forcing``, ``~/run_sweep``, ``/forcing/plan``."""

    def __init__(self, **kwargs) -> None:
        from rcl_interfaces.msg import SetParametersResult
        from rclpy.action import ActionServer, CancelResponse, GoalResponse
        from rclpy.callback_groups import ReentrantCallbackGroup
        from std_msgs.msg import String

        from gear_rattle_msgs.action import RunSweep
        from gear_rattle_msgs.msg import ForcingSetpoint
        from gear_rattle_msgs.srv import SetForcing

        super().__init__("forcing_generator", **kwargs)
        self._SetParametersResult = SetParametersResult
        self._ForcingSetpoint = ForcingSetpoint
        self._String = String
        self._RunSweep = RunSweep
        # the rig file first: its drive section gives the defaults of the limits declared after it
        rig_file = str(self.declare_parameter("rig_file", PARAMS["rig_file"]).value)
        rig_defaults = _rig_limits(rig_file)
        for name, default in PARAMS.items():
            if name != "rig_file":
                self.declare_parameter(name, rig_defaults.get(name, default))
        self._lock = threading.Lock()
        self._plan: ForcingPlan | None = None
        self._plan_count = 0
        self._goal_active = False
        self.plan_pub = self.create_publisher(String, suite_topics.FORCING_PLAN.name, latched_qos())
        self.setpoint_pub = self.create_publisher(ForcingSetpoint, suite_topics.FORCING_SETPOINT.name, 10)
        cb = ReentrantCallbackGroup()
        self.create_service(SetForcing, "~/set_forcing", self._on_set_forcing, callback_group=cb)
        self._action = ActionServer(
            self, RunSweep, "~/run_sweep", execute_callback=self._execute_sweep,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,
            cancel_callback=lambda _h: CancelResponse.ACCEPT, callback_group=cb,
        )
        self.add_on_set_parameters_callback(self._on_set_parameters)
        rate = float(self.get_parameter("setpoint_publish_hz").value)
        if rate > 0:
            self.create_timer(1.0 / rate, self._publish_setpoint, callback_group=cb)
        # re-publish the active plan now and then (wall clock): a recorder that subscribed before the
        # generator was discovered gets a volatile subscription and would miss the latched sample
        from rclpy.clock import Clock, ClockType

        self.create_timer(float(self.p("plan_republish_period_s")), self._republish, callback_group=cb,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        reason = self._validate_params({})
        if reason:
            raise SystemExit(f"forcing_generator: invalid parameters: {reason}")
        self.get_logger().info("ready: ~/set_forcing, ~/run_sweep; plan on /forcing/plan")

    # ------------------------------------------------------------------ parameters
    def p(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _validate_params(self, changes: dict[str, Any]) -> str | None:
        """Validate the whole parameter set with ``changes`` applied; a reason or None."""
        vals = {name: self.get_parameter(name).value for name in PARAMS}
        vals.update(changes)
        for name in ("max_eps_rad", "max_rotation_hz", "max_acceleration_rad_per_s2"):
            v = vals[name]
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                return f"{name} = {v!r}: must be a finite number > 0"
        for name in ("start_delay_s", "feedback_period_s", "rampdown_s", "spinup_s", "clock_wait_s"):
            v = vals[name]
            if not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                return f"{name} = {v!r}: must be a finite number >= 0"
        try:
            grid = build_sweep(
                list(dict.fromkeys([float(vals["default_eps_rad"]), *map(float, vals["eps_values_rad"])])),
                list(dict.fromkeys([float(vals["default_phase_rad"]), *map(float, vals["phase_values_rad"])])),
                vals["rotation_hz"], vals["baseline_s"], vals["ramp_s"], vals["forcing_s"], vals["spinup_s"],
            )
        except (MotionError, TypeError, ValueError) as exc:
            return str(exc)
        return check_plan_limits(
            grid, float(vals["spinup_s"]), float(vals["rampdown_s"]), vals["max_eps_rad"], vals["max_rotation_hz"],
            vals["max_acceleration_rad_per_s2"],
        )

    def _on_set_parameters(self, params):
        changes = {p.name: p.value for p in params if p.name in PARAMS}
        reason = self._validate_params(changes)
        if reason:
            self.get_logger().warning(f"parameter update rejected: {reason}")
            return self._SetParametersResult(successful=False, reason=reason)
        return self._SetParametersResult(successful=True)

    # ------------------------------------------------------------------ plans
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _wait_for_clock(self) -> str:
        """"" when the node's clock runs; else the reason no plan can be made.

        With ``use_sim_time`` the node's time is 0 until the first ``/clock`` message arrives.  A
        plan made then would start at t = 0.2 s while the rig's clock is already seconds further:
        the servo would find it half run (and refuse it, see ``pd_servo.max_late_start_s``).  So a
        request waits up to ``clock_wait_s`` (wall clock) for the first ``/clock``.
        """
        if not bool(self.get_parameter("use_sim_time").value):
            return ""
        deadline = time.monotonic() + float(self.p("clock_wait_s"))
        while self._now_ns() <= 0:
            if time.monotonic() >= deadline:
                return (f"no /clock received within clock_wait_s = {self.p('clock_wait_s'):g} s (use_sim_time is "
                        "true): is the simulated rig running and publishing /clock?")
            time.sleep(0.01)
        return ""

    def _make_plan(
        self, eps: list[float], phases: list[float], rotation_hz: float, baseline_s: float, ramp_s: float,
        forcing_s: float, prefix: str = "", run_id: str = "",
    ) -> tuple[ForcingPlan | None, str]:
        try:
            sweep = build_sweep(eps, phases, rotation_hz, baseline_s, ramp_s, forcing_s, self.p("spinup_s"), prefix)
            if run_id and len(sweep) == 1:
                object.__setattr__(sweep, "runs", [sweep.runs[0].with_id(run_id)])
        except MotionError as exc:
            return None, str(exc)
        reason = check_plan_limits(
            sweep, float(self.p("spinup_s")), float(self.p("rampdown_s")), self.p("max_eps_rad"),
            self.p("max_rotation_hz"), self.p("max_acceleration_rad_per_s2"),
        )
        if reason:
            return None, reason
        reason = self._wait_for_clock()
        if reason:
            return None, reason
        with self._lock:
            if self._plan is not None and self._now_ns() < self._plan.end_time_ns:
                return None, f"busy: plan {self._plan.plan_id} runs until t = {self._plan.end_time_ns * 1e-9:.3f} s"
            self._plan_count += 1
            start = self._now_ns() + int(self.p("start_delay_s") * 1e9)
            plan = ForcingPlan.from_sweep(f"plan{self._plan_count}", start, sweep, float(self.p("rampdown_s")))
            self._plan = plan
        self._publish_plan(plan)
        return plan, ""

    def _publish_plan(self, plan: ForcingPlan) -> None:
        self.plan_pub.publish(self._String(data=plan.to_json()))
        self.get_logger().info(
            f"plan {plan.plan_id}: {plan.active_runs} run(s), t = {plan.start_time_ns * 1e-9:.3f} .. "
            f"{plan.end_time_ns * 1e-9:.3f} s"
        )

    def _on_set_forcing(self, request, response):
        def pick(value: float, name: str) -> float:
            return float(value) if value > 0 else float(self.p(name))

        if any(not math.isfinite(v) for v in (request.eps_rad, request.phase_rad, request.rotation_hz)):
            response.accepted, response.reason = False, "eps_rad, phase_rad and rotation_hz must be finite"
            return response
        if min(request.baseline_s, request.ramp_s, request.forcing_s, request.eps_rad) < 0:
            response.accepted, response.reason = False, "eps_rad and durations must be >= 0"
            return response
        plan, reason = self._make_plan(
            [request.eps_rad], [request.phase_rad], pick(request.rotation_hz, "rotation_hz"),
            pick(request.baseline_s, "baseline_s"), pick(request.ramp_s, "ramp_s"), pick(request.forcing_s, "forcing_s"),
            run_id=request.run_id,
        )
        response.accepted = plan is not None
        response.reason = plan.runs[0].run_id if plan is not None else reason
        if plan is None:
            self.get_logger().warning(f"set_forcing rejected: {reason}")
        return response

    def _execute_sweep(self, goal_handle):
        goal = goal_handle.request
        result = self._RunSweep.Result()

        def pick(value: float, name: str) -> float:
            return float(value) if value > 0 else float(self.p(name))

        eps = list(goal.eps_values_rad) or list(self.p("eps_values_rad"))
        phases = list(goal.phase_values_rad) or list(self.p("phase_values_rad"))
        plan, reason = self._make_plan(
            eps, phases, pick(goal.rotation_hz, "rotation_hz"), pick(goal.baseline_s, "baseline_s"),
            pick(goal.ramp_s, "ramp_s"), pick(goal.forcing_s, "forcing_s"), goal.run_prefix,
        )
        if plan is None:
            self.get_logger().warning(f"run_sweep rejected: {reason}")
            result.success, result.message, result.runs_completed = False, f"rejected: {reason}", 0
            goal_handle.abort()
            return result
        total = len(plan.runs)
        period = max(float(self.p("feedback_period_s")), 0.02)
        cancelled = False
        while True:
            now = self._now_ns()
            t = (now - plan.start_time_ns) * 1e-9
            if goal_handle.is_cancel_requested and not cancelled:
                seg, k, _ = plan.locate(t)
                plan = plan.cancelled(max(k, 0))
                with self._lock:
                    self._plan = plan
                self._publish_plan(plan)
                cancelled = True
            if now >= plan.end_time_ns:
                break
            seg, k, _ = plan.locate(t)
            fb = self._RunSweep.Feedback()
            kk = k if k >= 0 else (0 if t < plan.spinup_s else plan.active_runs - 1)
            fb.run_index, fb.runs_total = kk, total
            fb.eps_rad, fb.phase_rad = plan.runs[kk].eps_rad, plan.runs[kk].phase_rad
            fb.segment = SEGMENT_TEXT.get(seg, str(seg))
            fb.fraction_done = float(min(max(t / plan.end_s, 0.0), 1.0))
            goal_handle.publish_feedback(fb)
            time.sleep(period)
        done = plan.active_runs
        result.runs_completed = done
        if cancelled:
            result.success, result.message = False, f"cancelled after run {done - 1} of {total}"
            goal_handle.canceled()
        else:
            result.success, result.message = True, f"{done} run(s) of plan {plan.plan_id} completed"
            goal_handle.succeed()
        return result

    def _republish(self) -> None:
        plan = self._plan
        if plan is not None and self._now_ns() < plan.end_time_ns + 2_000_000_000:
            self.plan_pub.publish(self._String(data=plan.to_json()))

    # ------------------------------------------------------------------ observer stream
    def _publish_setpoint(self) -> None:
        plan = self._plan
        msg = self._ForcingSetpoint()
        now = self.get_clock().now()
        msg.header.stamp = now.to_msg()
        if plan is None:
            self.setpoint_pub.publish(msg)
            return
        t = (now.nanoseconds - plan.start_time_ns) * 1e-9
        seg, k, tseg = plan.locate(t)
        a, v, ac, e, _ = plan.setpoints(np.array([t]))
        msg.drive_angle_rad, msg.drive_velocity_rad_per_s = float(a[0]), float(v[0])
        msg.drive_acceleration_rad_per_s2, msg.eps_rad = float(ac[0]), float(e[0])
        msg.rotation_hz = plan.rotation_hz
        msg.segment = seg if seg <= FORCING else (RAMP if seg == DONE and k >= 0 else IDLE)
        if k >= 0:
            msg.phase_rad = float(plan.runs[k].phase_rad % TWO_PI)
            msg.run_id = plan.runs[k].run_id
        msg.segment_time_s = float(tseg)
        self.setpoint_pub.publish(msg)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
