"""predictor node: the model's disconnection amplitude for each forcing setpoint, beside the measurement.

Inputs: the forcing plan (``/forcing/plan``: eps and phase of every run) and the eccentricity
fits (``/analysis/eccentricity``, one per run at the end of its baseline).  For each (run, fit)
pair the node calls ``gear_rattle_analysis.predict.predict_amplitude`` (Eq. 43 with the
interface forcing of Eqs. 38-41, H_crit of Eqs. 46-48) and publishes one Prediction on
``/analysis/prediction`` (reliable, transient local).  It publishes when the setpoint (eps,
phase) or the fit changes, never at the sample rate.  The model runs in a worker thread so the
node keeps answering; predictions of identical inputs are cached.
"""

from __future__ import annotations

import math
import queue
import sys
import threading

from gear_rattle_analysis import topics as suite_topics
from gear_rattle_analysis.plan import ForcingPlan

from .analyser import fit_time_phase, spin_node

__all__ = ["PredictorNode", "main"]

TWO_PI = 2.0 * math.pi


def _node_base():
    from rclpy.node import Node

    return Node


class PredictorNode(_node_base()):  # type: ignore[misc]
    """ROS node ``predictor``."""

    PARAMS = {"rig_file": "", "n_steady_periods": 30, "model_name": "eq43_stiff_eccentricity"}

    def __init__(self, **kwargs) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        from gear_rattle_analysis.params import RigConfig, load_rig
        from gear_rattle_msgs.msg import EccentricityFit, Prediction

        super().__init__("predictor", **kwargs)
        for name, default in self.PARAMS.items():
            self.declare_parameter(name, default)
        rig_file = str(self.get_parameter("rig_file").value)
        self.config = load_rig(rig_file) if rig_file else RigConfig()
        self.n_steady = int(self.get_parameter("n_steady_periods").value)
        self._Prediction = Prediction
        reliable = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        plan_qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self.pub = self.create_publisher(Prediction, suite_topics.ANALYSIS_PREDICTION.name, reliable)
        # volatile: also matches the player's publisher (a bag may carry the plan without its offered
        # QoS); the generator re-publishes the active plan every second for late joiners
        self.create_subscription(String, suite_topics.FORCING_PLAN.name, self._on_plan, plan_qos)
        self.create_subscription(EccentricityFit, suite_topics.ANALYSIS_ECCENTRICITY.name, self._on_fit, reliable)
        self._plan_text = ""
        self.runs: dict[str, tuple[float, float, float]] = {}  # run id -> (eps, phase, rotation_hz)
        self.fits: dict[str, tuple[float, float]] = {}  # run id -> (amplitude, time phase)
        self.done: dict[str, tuple] = {}
        self.cache: dict[tuple, object] = {}
        self.work: queue.Queue = queue.Queue()
        self.published = 0
        self._worker = threading.Thread(target=self._work_loop, daemon=True)
        self._worker.start()
        self.get_logger().info(f"predictor: model {self.get_parameter('model_name').value}, rig {self.config.name!r}")

    def _on_plan(self, msg) -> None:
        if msg.data == self._plan_text:
            return
        self._plan_text = msg.data
        try:
            plan = ForcingPlan.from_json(msg.data)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"ignored malformed plan: {exc}")
            return
        for r in plan.runs:
            self.runs[r.run_id] = (r.eps_rad, r.phase_rad, r.rotation_hz)
        for run_id in list(self.fits):
            self._maybe_predict(run_id)

    def _on_fit(self, msg) -> None:
        tp = fit_time_phase(msg)
        if not math.isfinite(tp):
            self.get_logger().warning(f"fit of {msg.run_id} carries no time phase: ignored")
            return
        self.fits[msg.run_id] = (float(msg.amplitude_rad), tp)
        self._maybe_predict(msg.run_id)

    def _maybe_predict(self, run_id: str) -> None:
        if run_id not in self.runs or run_id not in self.fits:
            return
        key = (*self.runs[run_id], *self.fits[run_id])
        if self.done.get(run_id) == key:
            return  # nothing changed: no new prediction
        self.done[run_id] = key
        self.work.put((run_id, key, self.get_clock().now()))

    def _work_loop(self) -> None:
        from gear_rattle_analysis.dte import EccentricityFit, relative_phase
        from gear_rattle_analysis.predict import predict_amplitude

        while True:
            run_id, key, stamp = self.work.get()
            eps, phase, rot, amp, tp = key
            try:
                res = self.cache.get(key)
                if res is None:
                    res = predict_amplitude(self.config.rig, self.config.model, amp, tp, eps, phase, rot, self.n_steady)
                    self.cache[key] = res
            except Exception as exc:  # noqa: BLE001 - a model failure is reported, the node goes on
                self.get_logger().error(f"{run_id}: prediction failed: {exc!r}")
                continue
            m = self._Prediction()
            m.header.stamp = stamp.to_msg()
            m.model_name = res.model_name
            m.run_id = run_id
            m.eps_rad = eps
            fit = EccentricityFit(amp, 0.0, 0.0, 0.0, 0, tp, rot)
            m.phase_rel_rad = float(relative_phase(phase, fit) % TWO_PI)
            m.predicted_amplitude_rad = float(res.amplitude_rad)
            m.interface_forcing_h = float(res.h)
            m.interface_forcing_h_crit = float(res.h_crit)
            m.interface_phase_j_rad = float(res.j_rad)
            self.pub.publish(m)
            self.published += 1
            self.get_logger().info(
                f"{run_id}: predicted {res.amplitude_rad:.4e} rad (H {res.h:.3f}, H_crit {res.h_crit:.3f})"
            )


def main(argv: list[str] | None = None) -> int:
    return spin_node(PredictorNode, argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
