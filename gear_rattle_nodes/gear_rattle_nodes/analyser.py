"""analyser node (online): eccentricity fit, dynamic transmission error, one measurement per period.

For every run of the forcing plan (``/forcing/plan``) the node feeds the encoder samples
(``/encoder/sample``, one EncoderSample per message, and ``/encoder/samples``, EncoderSampleBatch:
it subscribes to both, so it follows a servo process with or without batching and replays of
either kind of bag) in the run's own Eq. 1 clock ``tau = stamp - T_k`` into
``gear_rattle_analysis.dte.OnlineDisconnectionTracker`` (Section 6 of the seed):

* over the baseline (after ``baseline_skip_s``, which lets the previous run's rattle die out) the
  eccentricity sinusoid is fitted; at the end of the baseline the fit is published on
  ``/analysis/eccentricity`` (EccentricityFit);
* from the end of the ramp, every complete forcing period gives one DisconnectionMeasurement on
  ``/analysis/measurement`` with the forcing phase relative to the eccentricity sinusoid
  (``dte.relative_phase``, in [0, 2 pi)).

Samples are classified by their stamps against the plan (not by message arrival order), so
the live result is deterministic and equal to :func:`offline_measurements` on the recorded bag,
and the same node fed by the player reproduces it.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

import numpy as np

from gear_rattle_analysis import dte
from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.plan import ForcingPlan

__all__ = ["AnalyserNode", "RunWindow", "run_windows", "offline_measurements", "main"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class RunWindow:
    """One run of a plan in ROS time and in its own clock."""

    index: int
    run_id: str
    eps_rad: float
    phase_rad: float
    rotation_hz: float
    start_ns: int  # tau = 0 of the run's Eq. 1
    baseline_start_s: float
    baseline_end_s: float
    forcing_start_s: float
    end_s: float


def run_windows(plan: ForcingPlan, baseline_skip_s: float) -> list[RunWindow]:
    out = []
    for k in range(plan.active_runs):
        r = plan.runs[k]
        skip = min(max(baseline_skip_s, 0.0), 0.5 * r.baseline_s)
        out.append(
            RunWindow(k, r.run_id, r.eps_rad, r.phase_rad, r.rotation_hz, plan.run_start_ns(k), skip, r.ramp_start_s,
                      r.forcing_start_s, r.end_s)
        )
    return out


def offline_measurements(
    plan: ForcingPlan, stamp_ns: np.ndarray, drive_rad: np.ndarray, driven_rad: np.ndarray, backlash_rad: float,
    baseline_skip_s: float = 1.0, boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD,
) -> dict[str, tuple[dte.EccentricityFit, list[dte.PeriodMeasurement]]]:
    """The batch twin of the node (``dte`` batch functions) over recorded samples: run id -> (fit, periods)."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    out = {}
    for w in run_windows(plan, baseline_skip_s):
        tau = (stamp_ns - w.start_ns) * 1e-9
        base = (tau >= w.baseline_start_s) & (tau < w.baseline_end_s)
        if base.sum() < 4:
            continue
        fit = dte.fit_eccentricity(drive_rad[base], drive_rad[base] - driven_rad[base], tau[base], w.rotation_hz)
        # the node pushes samples from the end of the baseline to the first one at or after the run's end
        after = np.nonzero(tau >= w.end_s)[0]
        stop = after[0] + 1 if after.size else tau.size
        sel = np.nonzero(tau >= w.baseline_end_s)[0]
        sel = sel[sel < stop]
        x = dte.dynamic_transmission_error(fit, drive_rad[sel], driven_rad[sel])
        exc = dte.moving_average(-x, dte.SMOOTHING_SAMPLES)
        periods = dte.per_period_amplitudes(
            tau[sel], exc, w.forcing_start_s, w.rotation_hz, w.phase_rad, backlash_rad, end_s=float(tau[sel][-1]),
            boundary_phase_rad=boundary_phase_rad,
        )
        out[w.run_id] = (fit, periods)
    return out


def _node_base():
    from rclpy.node import Node

    return Node


class AnalyserNode(_node_base()):  # type: ignore[misc]
    """ROS node ``analyser``."""

    PARAMS = {
        "rig_file": "",
        "backlash_rad": -1.0,  # < 0: from the rig file
        "baseline_skip_s": 1.0,
        "boundary_phase_rad": dte.DEFAULT_BOUNDARY_PHASE_RAD,
        "reliable_streams": True,
        "stream_depth": 20000,  # [samples]: the batch subscription holds this many samples' worth of batches
        "batch_size": 50,  # expected samples per EncoderSampleBatch (sizes the batch subscription's history only)
    }

    def __init__(self, **kwargs) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        from gear_rattle_msgs.msg import DisconnectionMeasurement, EccentricityFit, EncoderSample, EncoderSampleBatch

        from .encoder_bridge import SAMPLE_BATCH_TOPIC, SAMPLE_TOPIC
        from .qos import batch_stream_depth, stream_qos

        super().__init__("analyser", **kwargs)
        for name, default in self.PARAMS.items():
            self.declare_parameter(name, default)
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        backlash = float(g("backlash_rad"))
        if backlash <= 0:
            from gear_rattle_analysis.params import GearRig, load_rig

            rig_file = str(g("rig_file"))
            backlash = (load_rig(rig_file).rig if rig_file else GearRig()).backlash_rad
        self.backlash_rad = backlash
        self.baseline_skip_s = float(g("baseline_skip_s"))
        self.boundary_phase_rad = float(g("boundary_phase_rad"))
        self._DM, self._EF = DisconnectionMeasurement, EccentricityFit
        reliable_deep = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.fit_pub = self.create_publisher(EccentricityFit, suite_topics.ANALYSIS_ECCENTRICITY.name, reliable_deep)
        self.meas_pub = self.create_publisher(DisconnectionMeasurement, suite_topics.ANALYSIS_MEASUREMENT.name, reliable_deep)
        plan_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        # volatile: also matches the player's publisher (a bag may carry the plan without its offered
        # QoS); the generator re-publishes the active plan every second for late joiners
        self.create_subscription(String, suite_topics.FORCING_PLAN.name, self._on_plan, plan_qos)
        reliable, depth = bool(g("reliable_streams")), int(g("stream_depth"))
        self.create_subscription(EncoderSample, SAMPLE_TOPIC, self._on_sample, stream_qos(reliable, depth))
        self.create_subscription(
            EncoderSampleBatch, SAMPLE_BATCH_TOPIC, self._on_batch,
            stream_qos(reliable, batch_stream_depth(depth, max(int(g("batch_size")), 1))),
        )
        self._plan_text = ""
        self.plan: ForcingPlan | None = None
        self.windows: list[RunWindow] = []
        self.current: RunWindow | None = None
        self.finished: set[str] = set()
        self.tracker: dte.OnlineDisconnectionTracker | None = None
        self.pending: list = []  # samples that arrived before their plan
        self.published_periods = 0
        self.get_logger().info(f"analyser: backlash {self.backlash_rad:g} rad, baseline skip {self.baseline_skip_s:g} s")

    def _on_plan(self, msg) -> None:
        if msg.data == self._plan_text:
            return  # re-published plan: nothing new
        self._plan_text = msg.data
        try:
            plan = ForcingPlan.from_json(msg.data)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"ignored malformed plan: {exc}")
            return
        if self.plan is not None and plan.plan_id == self.plan.plan_id and plan.start_time_ns == self.plan.start_time_ns:
            self.plan = plan  # a cancel: fewer runs
            self.windows = run_windows(plan, self.baseline_skip_s)
            return
        self.plan = plan
        self.windows = run_windows(plan, self.baseline_skip_s)
        self.current, self.tracker = None, None
        self.finished = set()
        pending, self.pending = self.pending, []
        for stamp, a, b in pending:
            self._push(stamp, a, b)

    def _on_sample(self, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.plan is None:
            if len(self.pending) < 100000:
                self.pending.append((stamp, msg.drive_angle_rad, msg.driven_angle_rad))
            return
        self._push(stamp, msg.drive_angle_rad, msg.driven_angle_rad)

    def _on_batch(self, msg) -> None:
        stamps, drive, driven = msg.stamp_ns, msg.drive_angle_rad, msg.driven_angle_rad
        if self.plan is None:
            room = 100000 - len(self.pending)
            self.pending.extend(list(zip(stamps, drive, driven))[:max(room, 0)])
            return
        push = self._push
        for stamp, a, b in zip(stamps, drive, driven):
            push(stamp, a, b)

    def _window_at(self, stamp: int) -> RunWindow | None:
        for w in self.windows:
            tau = (stamp - w.start_ns) * 1e-9
            if 0.0 <= tau and w.run_id not in self.finished and (tau < w.end_s or w is self.current):
                return w
        return None

    def _push(self, stamp: int, drive: float, driven: float) -> None:
        w = self.current
        if w is None or (stamp - w.start_ns) * 1e-9 < 0.0:
            w = self._window_at(stamp)
            if w is None:
                return
            self.current = w
            self.tracker = dte.OnlineDisconnectionTracker(self.backlash_rad, self.boundary_phase_rad)
            self.tracker.start_run(w.eps_rad, w.phase_rad, w.rotation_hz, w.baseline_start_s, w.baseline_end_s,
                                   w.forcing_start_s)
        tau = (stamp - w.start_ns) * 1e-9
        for ev in self.tracker.push(tau, drive, driven):
            if isinstance(ev, dte.EccentricityFit):
                self._publish_fit(w, ev, stamp)
            else:
                self._publish_period(w, ev, stamp)
        if tau >= w.end_s:  # the first sample at or after the end closes the run
            self.finished.add(w.run_id)
            self.current, self.tracker = None, None

    def _stamp(self, msg, stamp_ns: int) -> None:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)

    def _publish_fit(self, w: RunWindow, fit: dte.EccentricityFit, stamp: int) -> None:
        m = self._EF()
        self._stamp(m, stamp)
        m.run_id = w.run_id
        m.amplitude_rad, m.phase_rad, m.offset_rad = fit.amplitude_rad, fit.phase_rad, fit.offset_rad
        m.residual_rms_rad, m.n_samples, m.rotation_hz = fit.residual_rms_rad, fit.n_samples, w.rotation_hz
        m.time_phase_rad = float(fit.time_phase_rad)
        self.fit_pub.publish(m)
        self.get_logger().info(
            f"{w.run_id}: eccentricity fit a = {fit.amplitude_rad:.3e} rad, time phase {fit.time_phase_rad:.3f} rad, "
            f"rms {fit.residual_rms_rad:.2e} rad, n = {fit.n_samples}"
        )

    def _publish_period(self, w: RunWindow, p: dte.PeriodMeasurement, stamp: int) -> None:
        m = self._DM()
        self._stamp(m, stamp)
        m.run_id = w.run_id
        m.period_index = int(p.period_index)
        self._stamp_time(m.period_start_time, w.start_ns + int(round(p.start_time_s * 1e9)))
        m.amplitude_rad = float(p.amplitude_rad)
        m.phase_rel_rad = float(dte.relative_phase(w.phase_rad, self.tracker.fit) % TWO_PI)
        m.eps_rad = w.eps_rad
        m.far_flank_hit = bool(p.far_flank_hit)
        self.meas_pub.publish(m)
        self.published_periods += 1

    @staticmethod
    def _stamp_time(t, ns: int) -> None:
        t.sec, t.nanosec = divmod(int(ns), 1_000_000_000)


def fit_time_phase(msg) -> float:
    """The dte time phase of an EccentricityFit message."""
    return float(msg.time_phase_rad)


def make_executor():
    """The executor of the analysis nodes.

    rclpy's EventsExecutor (experimental) was tried: it delivered 10000 messages in 0.66 s where a
    SingleThreadedExecutor spin_once loop took 20 s for 6000, but inside the full lockstep graph it
    saved no CPU in the analyser and burnt 0.4 CPU-s per sim-s in the nearly idle predictor, so the
    standard executor (``spin()``, not a ``spin_once`` loop) is used.
    """
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def _apply_nice(argv: list[str] | None) -> list[str] | None:
    """``--nice N`` (before ``--ros-args``): lower this process's CPU priority by N (observers yield
    the CPU to the servo loop and the simulated rig; in lockstep these set the graph's speed)."""
    if not argv or "--nice" not in argv:
        return argv
    argv = list(argv)
    i = argv.index("--nice")
    if i + 1 < len(argv):
        try:
            os.nice(int(argv[i + 1]))
        except (ValueError, OSError) as exc:
            print(f"[{argv[0]}] --nice {argv[i + 1]} ignored: {exc}", file=sys.stderr)
        del argv[i:i + 2]
    return argv


def spin_node(make_node, argv: list[str] | None = None) -> int:
    """Init rclpy, spin the node ``make_node()`` until shutdown or Ctrl-C, clean up; exit code 0.

    ``argv`` may hold ``--nice N`` (see :func:`_apply_nice`).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    argv = _apply_nice(argv)

    from .diagnostics import enable_stack_dumps

    enable_stack_dumps()  # stacks on SIGUSR1 (the launcher, before a SIGKILL)
    rclpy.init(args=argv)
    node = make_node()
    executor = make_executor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    return spin_node(AnalyserNode, argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
