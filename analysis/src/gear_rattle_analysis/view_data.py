"""The numbers behind the live view's derived channels (ROS-free, no Foxglove).

The Foxglove view node forwards the suite's topics unchanged and adds what a
rig engineer watches while a sweep runs; the values of those added channels are computed here,
from decoded messages given as plain objects with the fields of the ``gear_rattle_msgs``
definitions (rclpy messages, rosbags messages and ``types.SimpleNamespace`` alike):

* :class:`DteTrace`: the dynamic transmission error ``x`` (:func:`gear_rattle_analysis.dte.
  dynamic_transmission_error`, with the eccentricity fit of the current run) against the drive
  angle wrapped to ``[0, 2 pi)``, over the last ``window_samples`` samples;
* :class:`PeriodTable`: each forcing period's measured disconnection amplitude beside the
  prediction for its run, and per run the steady-state mean (:func:`gear_rattle_analysis.dte.
  steady_state_mean`) beside the prediction;
* :class:`SweepMap`: the sweep's grid (forcing phase x forcing amplitude of the plan's runs),
  each cell the steady-state mean amplitude of its run once measured, as an RGB image;
* :class:`StatusBoard`: the latest level, faults and detail of every node that reports a
  RigStatus, and which of them changed.

:class:`SweepView` ties them together: each ``on_*`` method takes one decoded message and returns
the derived messages to publish, as :class:`ViewOutput` (topic, log time, payload).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import dte
from . import topics as suite_topics
from .plan import ForcingPlan

__all__ = [
    "DTE_TOPIC",
    "PERIODS_TOPIC",
    "RUNS_TOPIC",
    "MAP_TOPIC",
    "STATUS_TOPIC",
    "JSON_SCHEMAS",
    "ViewDataError",
    "ViewOutput",
    "MapImage",
    "DteTrace",
    "PeriodTable",
    "SweepMap",
    "StatusBoard",
    "SweepView",
    "DECODED_TOPICS",
    "stamp_ns",
    "colour_map_rgb",
]

DTE_TOPIC = "/view/dte"
"""JSON: ``drive_angle_rad[]`` (wrapped) and ``dte_rad[]`` of the last samples, with the run id."""
PERIODS_TOPIC = "/view/periods"
"""JSON: one message per forcing period, measured and predicted amplitude [rad]."""
RUNS_TOPIC = "/view/runs"
"""JSON: per run of the plan, the steady-state mean measured amplitude and the prediction [rad]."""
MAP_TOPIC = "/view/map"
"""foxglove.RawImage (rgb8): the sweep map filling in run by run."""
STATUS_TOPIC = "/view/status"
"""JSON: level, faults and detail of every node reporting a RigStatus."""

DECODED_TOPICS: tuple[str, ...] = (
    suite_topics.FORCING_PLAN.name, suite_topics.ANALYSIS_ECCENTRICITY.name, suite_topics.ANALYSIS_MEASUREMENT.name,
    suite_topics.ANALYSIS_PREDICTION.name, suite_topics.ENCODER_SAMPLE.name, suite_topics.ENCODER_SAMPLES.name,
    suite_topics.ENCODER_STATUS.name, suite_topics.SERVO_STATUS.name, suite_topics.RECORDER_STATUS.name,
)
"""The forwarded topics whose messages :meth:`SweepView.on_message` decodes into derived channels."""

_NUMBER = {"type": ["number", "null"]}
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    DTE_TOPIC: {
        "type": "object", "title": "gear_rattle.view.DteTrace",
        "properties": {"run_id": {"type": "string"}, "stamp_ns": {"type": "integer"},
                       "drive_angle_rad": {"type": "array", "items": {"type": "number"}},
                       "dte_rad": {"type": "array", "items": {"type": "number"}},
                       "latest_drive_angle_rad": _NUMBER, "latest_dte_rad": _NUMBER},
    },
    PERIODS_TOPIC: {
        "type": "object", "title": "gear_rattle.view.Period",
        "properties": {"run_id": {"type": "string"}, "period_index": {"type": "integer"},
                       "measured_amplitude_rad": _NUMBER, "predicted_amplitude_rad": _NUMBER,
                       "eps_rad": _NUMBER, "phase_rel_rad": _NUMBER, "far_flank_hit": {"type": "boolean"}},
    },
    RUNS_TOPIC: {
        "type": "object", "title": "gear_rattle.view.Runs",
        "properties": {"runs": {"type": "array", "items": {"type": "object", "properties": {
            "run_id": {"type": "string"}, "eps_rad": _NUMBER, "phase_rad": _NUMBER,
            "measured_mean_rad": _NUMBER, "measured_periods": {"type": "integer"},
            "predicted_amplitude_rad": _NUMBER}}}},
    },
    STATUS_TOPIC: {
        "type": "object", "title": "gear_rattle.view.Status",
        "properties": {"worst_level": {"type": "integer"}, "nodes": {"type": "array", "items": {
            "type": "object", "properties": {"node": {"type": "string"}, "level": {"type": "integer"},
                                             "faults": {"type": "array", "items": {"type": "string"}},
                                             "detail": {"type": "string"}}}}},
    },
}
"""JSON schemas of the derived JSON channels (Foxglove shows their fields in message paths)."""

TWO_PI = 2.0 * math.pi
# viridis at 0, 0.25, 0.5, 0.75, 1 (RGB 0..255): the colour scale of the sweep map
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float)
_EMPTY_RGB = (40, 40, 40)


class ViewDataError(ValueError):
    """A derived view value cannot be computed from what was given (bad window, bad cell size)."""


@dataclass(frozen=True)
class ViewOutput:
    """One derived message: topic, log time [ns] and payload (a JSON-able dict or a :class:`MapImage`)."""

    topic: str
    log_time_ns: int
    payload: Any

    def json_bytes(self) -> bytes:
        """The payload as UTF-8 JSON (NaN written as null)."""
        return json.dumps(_json_safe(self.payload), separators=(",", ":")).encode("utf-8")


@dataclass(frozen=True)
class MapImage:
    """An RGB image (row-major, 3 bytes per pixel, row 0 at the top)."""

    width_px: int
    height_px: int
    rgb: bytes

    @property
    def step_bytes(self) -> int:
        """Bytes per row."""
        return 3 * self.width_px


def _json_safe(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def stamp_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (fields ``sec``, ``nanosec``) as nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def colour_map_rgb(values: np.ndarray, vmax: float) -> np.ndarray:
    """Values in ``[0, vmax]`` as viridis RGB (uint8, shape ``values.shape + (3,)``); NaN dark grey.

    Parameters
    ----------
    values : numpy.ndarray
        Any shape; NaN marks a cell without a value.
    vmax : float
        Value at the top of the scale (> 0).

    Returns
    -------
    numpy.ndarray
        uint8 RGB.
    """
    if not (vmax > 0 and math.isfinite(vmax)):
        raise ViewDataError(f"colour scale top vmax = {vmax!r}: must be positive and finite")
    v = np.asarray(values, dtype=float)
    u = np.clip(np.nan_to_num(v / vmax, nan=0.0), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    knots = np.arange(len(_VIRIDIS))
    rgb = np.stack([np.interp(u, knots, _VIRIDIS[:, c]) for c in range(3)], axis=-1)
    rgb[np.isnan(v)] = _EMPTY_RGB
    return np.round(rgb).astype(np.uint8)


class DteTrace:
    """The last samples' dynamic transmission error against the drive angle.

    Parameters
    ----------
    window_samples : int
        Samples kept (1000 = one revolution at 1 Hz and 1 kHz).
    every : int
        Keep one sample of ``every`` (decimation of the published trace).
    """

    def __init__(self, window_samples: int = 1000, every: int = 4) -> None:
        if window_samples < 1 or every < 1:
            raise ViewDataError(f"window_samples = {window_samples}, every = {every}: both must be >= 1")
        self.every = every
        self.size = max(1, window_samples // every)
        self.fit: dte.EccentricityFit | None = None
        self.run_id = ""
        self._drive = np.zeros(0)
        self._dte = np.zeros(0)
        self._phase = 0  # samples seen modulo every

    def set_fit(self, run_id: str, fit: dte.EccentricityFit) -> None:
        """Use ``fit`` (the eccentricity sinusoid of run ``run_id``) from the next samples on."""
        self.fit, self.run_id = fit, run_id
        self._drive, self._dte = np.zeros(0), np.zeros(0)

    def push(self, drive_angle_rad: np.ndarray, driven_angle_rad: np.ndarray) -> bool:
        """Add samples; returns whether the trace changed (False until a fit is known)."""
        if self.fit is None:
            return False
        drive = np.asarray(drive_angle_rad, dtype=float)
        driven = np.asarray(driven_angle_rad, dtype=float)
        take = np.arange((-self._phase) % self.every, drive.size, self.every)
        self._phase = (self._phase + drive.size) % self.every
        if take.size == 0:
            return False
        x = dte.dynamic_transmission_error(self.fit, drive[take], driven[take])
        self._drive = np.concatenate([self._drive, np.mod(drive[take], TWO_PI)])[-self.size:]
        self._dte = np.concatenate([self._dte, x])[-self.size:]
        return True

    def message(self, at_ns: int) -> dict[str, Any]:
        """The trace as the payload of :data:`DTE_TOPIC`."""
        return {
            "run_id": self.run_id, "stamp_ns": int(at_ns),
            "drive_angle_rad": self._drive.tolist(), "dte_rad": self._dte.tolist(),
            "latest_drive_angle_rad": float(self._drive[-1]) if self._drive.size else None,
            "latest_dte_rad": float(self._dte[-1]) if self._dte.size else None,
        }


@dataclass
class _RunRow:
    run_id: str
    eps_rad: float
    phase_rad: float
    periods: list[dte.PeriodMeasurement] = field(default_factory=list)
    predicted_amplitude_rad: float = float("nan")


class PeriodTable:
    """Measured amplitude per forcing period beside the prediction of its run.

    Parameters
    ----------
    transient_periods : int
        Periods after the ramp left out of a run's steady-state mean.
    """

    def __init__(self, transient_periods: int = dte.DEFAULT_TRANSIENT_PERIODS) -> None:
        self.transient_periods = transient_periods
        self.runs: dict[str, _RunRow] = {}

    def set_runs(self, runs: list[tuple[str, float, float]]) -> None:
        """The plan's runs as ``(run_id, eps_rad, phase_rad)``; clears what was measured."""
        self.runs = {rid: _RunRow(rid, eps, phase) for rid, eps, phase in runs}

    def _row(self, run_id: str, eps_rad: float = float("nan")) -> _RunRow:
        if run_id not in self.runs:
            self.runs[run_id] = _RunRow(run_id, eps_rad, float("nan"))
        return self.runs[run_id]

    def add_measurement(self, run_id: str, period_index: int, amplitude_rad: float, eps_rad: float,
                        phase_rel_rad: float, far_flank_hit: bool) -> dict[str, Any]:
        """Record one period; returns the payload of :data:`PERIODS_TOPIC`."""
        row = self._row(run_id, eps_rad)
        row.periods.append(dte.PeriodMeasurement(int(period_index), float("nan"), float(amplitude_rad),
                                                 bool(far_flank_hit)))
        return {"run_id": run_id, "period_index": int(period_index), "measured_amplitude_rad": float(amplitude_rad),
                "predicted_amplitude_rad": row.predicted_amplitude_rad, "eps_rad": float(eps_rad),
                "phase_rel_rad": float(phase_rel_rad), "far_flank_hit": bool(far_flank_hit)}

    def set_prediction(self, run_id: str, predicted_amplitude_rad: float) -> None:
        """The latest prediction for run ``run_id``."""
        self._row(run_id).predicted_amplitude_rad = float(predicted_amplitude_rad)

    def steady_mean(self, run_id: str) -> tuple[float, int]:
        """Steady-state mean measured amplitude of a run [rad] and the periods it averages."""
        row = self.runs.get(run_id)
        if row is None:
            return float("nan"), 0
        mean, _, n = dte.steady_state_mean(row.periods, self.transient_periods)
        return mean, n

    def runs_message(self) -> dict[str, Any]:
        """Every run's mean and prediction, the payload of :data:`RUNS_TOPIC`."""
        out = []
        for row in self.runs.values():
            mean, n = self.steady_mean(row.run_id)
            out.append({"run_id": row.run_id, "eps_rad": row.eps_rad, "phase_rad": row.phase_rad,
                        "measured_mean_rad": mean, "measured_periods": n,
                        "predicted_amplitude_rad": row.predicted_amplitude_rad})
        return {"runs": out}


class SweepMap:
    """The sweep's map: a cell per (forcing phase, forcing amplitude) of the plan's runs.

    Parameters
    ----------
    backlash_rad : float
        Top of the colour scale (an amplitude cannot exceed the backlash).
    cell_px : int
        Pixels per cell side in the image.
    """

    def __init__(self, backlash_rad: float, cell_px: int = 32) -> None:
        if cell_px < 1:
            raise ViewDataError(f"cell_px = {cell_px}: must be >= 1")
        colour_map_rgb(np.zeros(1), backlash_rad)  # checks the scale
        self.backlash_rad = backlash_rad
        self.cell_px = cell_px
        self.eps_axis_rad = np.zeros(0)
        self.phase_axis_rad = np.zeros(0)
        self.cells: dict[str, tuple[int, int]] = {}
        self.values = np.full((0, 0), np.nan)

    def set_runs(self, runs: list[tuple[str, float, float]]) -> None:
        """The plan's runs as ``(run_id, eps_rad, phase_rad)``: the axes are their distinct values."""
        self.eps_axis_rad = np.unique([r[1] for r in runs]) if runs else np.zeros(0)
        self.phase_axis_rad = np.unique([r[2] for r in runs]) if runs else np.zeros(0)
        self.cells = {rid: (int(np.searchsorted(self.phase_axis_rad, ph)), int(np.searchsorted(self.eps_axis_rad, eps)))
                      for rid, eps, ph in runs}
        self.values = np.full((self.phase_axis_rad.size, self.eps_axis_rad.size), np.nan)

    def set_value(self, run_id: str, amplitude_rad: float) -> bool:
        """Set the cell of run ``run_id``; returns False for a run not in the plan."""
        cell = self.cells.get(run_id)
        if cell is None:
            return False
        self.values[cell] = amplitude_rad
        return True

    def image(self) -> MapImage:
        """The map as RGB: eps increasing to the right, phase increasing upwards."""
        if self.values.size == 0:
            return MapImage(self.cell_px, self.cell_px, bytes(_EMPTY_RGB) * self.cell_px * self.cell_px)
        rgb = colour_map_rgb(self.values[::-1], self.backlash_rad)
        rgb = np.repeat(np.repeat(rgb, self.cell_px, axis=0), self.cell_px, axis=1)
        return MapImage(rgb.shape[1], rgb.shape[0], np.ascontiguousarray(rgb).tobytes())


class StatusBoard:
    """Latest RigStatus of every reporting node."""

    def __init__(self) -> None:
        self.nodes: dict[str, dict[str, Any]] = {}

    def update(self, node: str, level: int, faults: list[str], detail: str) -> bool:
        """Record a status; returns whether the node's level or faults changed."""
        entry = {"node": node, "level": int(level), "faults": [str(f) for f in faults], "detail": str(detail)}
        old = self.nodes.get(node)
        self.nodes[node] = entry
        return old is None or (old["level"], old["faults"]) != (entry["level"], entry["faults"])

    def message(self) -> dict[str, Any]:
        """The payload of :data:`STATUS_TOPIC`."""
        nodes = [self.nodes[k] for k in sorted(self.nodes)]
        return {"worst_level": max((n["level"] for n in nodes), default=0), "nodes": nodes}


class SweepView:
    """All derived channels, fed with decoded messages.

    Parameters
    ----------
    backlash_rad : float
        The rig's backlash (top of the map's colour scale).
    dte_window_samples, dte_every : int
        See :class:`DteTrace`.
    transient_periods : int
        See :class:`PeriodTable`.
    dte_interval_ns : int
        Least log time between two published DTE traces (0.1 s: 10 Hz; 0 = every sample message).
    """

    def __init__(self, backlash_rad: float, dte_window_samples: int = 1000, dte_every: int = 4,
                 transient_periods: int = dte.DEFAULT_TRANSIENT_PERIODS, dte_interval_ns: int = 100_000_000) -> None:
        self.trace = DteTrace(dte_window_samples, dte_every)
        self.dte_interval_ns = int(dte_interval_ns)
        self._last_dte_ns: int | None = None
        self.table = PeriodTable(transient_periods)
        self.map = SweepMap(backlash_rad)
        self.status = StatusBoard()
        self.status_changes: list[dict[str, Any]] = []
        self.plan_id = ""

    def on_plan(self, plan_json: str, at_ns: int) -> list[ViewOutput]:
        """A ``/forcing/plan`` JSON text; a new plan resets the table and the map."""
        plan = ForcingPlan.from_json(plan_json)
        key = f"{plan.plan_id}@{plan.start_time_ns}"
        if key == self.plan_id:
            return []
        self.plan_id = key
        runs = [(r.run_id, float(r.eps_rad), float(r.phase_rad)) for r in plan.runs[:plan.active_runs]]
        self.table.set_runs(runs)
        self.map.set_runs(runs)
        return [ViewOutput(RUNS_TOPIC, at_ns, self.table.runs_message()), ViewOutput(MAP_TOPIC, at_ns, self.map.image())]

    def on_fit(self, msg: Any) -> list[ViewOutput]:
        """An EccentricityFit message: the DTE trace uses it from now on."""
        fit = dte.EccentricityFit(float(msg.amplitude_rad), float(msg.phase_rad), float(msg.offset_rad),
                                  float(msg.residual_rms_rad), int(msg.n_samples), float(msg.time_phase_rad),
                                  float(msg.rotation_hz))
        self.trace.set_fit(str(msg.run_id), fit)
        return []

    def on_samples(self, drive_angle_rad: Any, driven_angle_rad: Any, at_ns: int) -> list[ViewOutput]:
        """Encoder samples (one or a batch): the DTE trace, once a fit is known, at most once per
        ``dte_interval_ns`` of log time."""
        if not self.trace.push(np.asarray(drive_angle_rad), np.asarray(driven_angle_rad)):
            return []
        if self._last_dte_ns is not None and 0 <= at_ns - self._last_dte_ns < self.dte_interval_ns:
            return []
        self._last_dte_ns = at_ns
        return [ViewOutput(DTE_TOPIC, at_ns, self.trace.message(at_ns))]

    def on_measurement(self, msg: Any) -> list[ViewOutput]:
        """A DisconnectionMeasurement: the period's row, the runs table and the map cell."""
        at = stamp_ns(msg.period_start_time)
        row = self.table.add_measurement(str(msg.run_id), int(msg.period_index), float(msg.amplitude_rad),
                                         float(msg.eps_rad), float(msg.phase_rel_rad), bool(msg.far_flank_hit))
        out = [ViewOutput(PERIODS_TOPIC, at, row), ViewOutput(RUNS_TOPIC, at, self.table.runs_message())]
        mean, n = self.table.steady_mean(str(msg.run_id))
        if n and self.map.set_value(str(msg.run_id), mean):
            out.append(ViewOutput(MAP_TOPIC, at, self.map.image()))
        return out

    def on_prediction(self, msg: Any) -> list[ViewOutput]:
        """A Prediction: the run's predicted amplitude."""
        self.table.set_prediction(str(msg.run_id), float(msg.predicted_amplitude_rad))
        return [ViewOutput(RUNS_TOPIC, stamp_ns(msg.header.stamp), self.table.runs_message())]

    def on_status(self, msg: Any) -> tuple[list[ViewOutput], bool]:
        """A RigStatus: the board, and whether the node's level or faults changed."""
        changed = self.status.update(str(msg.node), int(msg.level), list(msg.faults), str(msg.detail))
        return [ViewOutput(STATUS_TOPIC, stamp_ns(msg.header.stamp), self.status.message())], changed

    def on_message(self, topic: str, msg: Any, at_ns: int) -> list[ViewOutput]:
        """Dispatch one decoded message of a :data:`DECODED_TOPICS` topic (others give nothing).

        Parameters
        ----------
        topic : str
            The topic it came on.
        msg : object
            The decoded message (fields of its definition).
        at_ns : int
            Its log time [ns] (the time of the derived messages that carry no stamp of their own).

        Returns
        -------
        list of ViewOutput
            The derived messages to publish; status changes are also in :attr:`status_changes`.
        """
        if topic == suite_topics.FORCING_PLAN.name:
            return self.on_plan(str(msg.data), at_ns)
        if topic == suite_topics.ANALYSIS_ECCENTRICITY.name:
            return self.on_fit(msg)
        if topic == suite_topics.ANALYSIS_MEASUREMENT.name:
            return self.on_measurement(msg)
        if topic == suite_topics.ANALYSIS_PREDICTION.name:
            return self.on_prediction(msg)
        if topic in (suite_topics.ENCODER_SAMPLE.name, suite_topics.ENCODER_SAMPLES.name):
            drive, driven = np.atleast_1d(msg.drive_angle_rad), np.atleast_1d(msg.driven_angle_rad)
            return self.on_samples(drive, driven, at_ns)
        if topic in (suite_topics.ENCODER_STATUS.name, suite_topics.SERVO_STATUS.name,
                     suite_topics.RECORDER_STATUS.name):
            out, changed = self.on_status(msg)
            if changed:
                self.status_changes.append(dict(self.status.nodes[str(msg.node)]))
            return out
        return []
