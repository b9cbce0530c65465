"""The node suite's topic names and message types, in one place.

Nodes, bag tools, the analysis and the tests import these names instead of writing the strings
out; a renamed topic is changed here only.  Each :class:`Topic` is a name and its ROS message
type (``package/msg/Type``), as written in a bag's channel and schema.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = [
    "Topic",
    "ENCODER_SAMPLE",
    "ENCODER_SAMPLES",
    "ENCODER_STATUS",
    "SERVO_COMMAND",
    "SERVO_COMMANDS",
    "SERVO_SETPOINT",
    "SERVO_STATUS",
    "FORCING_PLAN",
    "FORCING_SETPOINT",
    "ANALYSIS_ECCENTRICITY",
    "ANALYSIS_MEASUREMENT",
    "ANALYSIS_PREDICTION",
    "RECORDER_STATUS",
    "CLOCK",
    "RUN_SWEEP_ACTION",
    "SUITE_TOPICS",
]


class Topic(NamedTuple):
    """A topic of the suite: its name and message type."""

    name: str
    msgtype: str


ENCODER_SAMPLE = Topic("/encoder/sample", "gear_rattle_msgs/msg/EncoderSample")
"""One encoder sample per control period (batch size 0 or 1)."""
ENCODER_SAMPLES = Topic("/encoder/samples", "gear_rattle_msgs/msg/EncoderSampleBatch")
"""Encoder samples in batches of ``batch_size``."""
ENCODER_STATUS = Topic("/encoder/status", "gear_rattle_msgs/msg/RigStatus")
SERVO_COMMAND = Topic("/servo/command", "gear_rattle_msgs/msg/ServoCommand")
"""One torque command per control period (batch size 0 or 1)."""
SERVO_COMMANDS = Topic("/servo/commands", "gear_rattle_msgs/msg/ServoCommandBatch")
SERVO_SETPOINT = Topic("/servo/setpoint", "gear_rattle_msgs/msg/ForcingSetpoint")
"""The setpoint the servo used for each sample (the plan evaluated at the sample's time)."""
SERVO_STATUS = Topic("/servo/status", "gear_rattle_msgs/msg/RigStatus")
FORCING_PLAN = Topic("/forcing/plan", "std_msgs/msg/String")
"""The forcing plan as JSON (:mod:`gear_rattle_analysis.plan`), reliable and transient local."""
FORCING_SETPOINT = Topic("/forcing/setpoint", "gear_rattle_msgs/msg/ForcingSetpoint")
"""The forcing generator's low-rate setpoint stream (for plotting)."""
ANALYSIS_ECCENTRICITY = Topic("/analysis/eccentricity", "gear_rattle_msgs/msg/EccentricityFit")
ANALYSIS_MEASUREMENT = Topic("/analysis/measurement", "gear_rattle_msgs/msg/DisconnectionMeasurement")
ANALYSIS_PREDICTION = Topic("/analysis/prediction", "gear_rattle_msgs/msg/Prediction")
RECORDER_STATUS = Topic("/recorder/status", "gear_rattle_msgs/msg/RigStatus")
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock")
RUN_SWEEP_ACTION = "/forcing_generator/run_sweep"
"""The forcing generator's RunSweep action."""

SUITE_TOPICS: tuple[Topic, ...] = (
    ENCODER_SAMPLE, SERVO_COMMAND, ENCODER_SAMPLES, SERVO_COMMANDS, SERVO_SETPOINT, FORCING_PLAN, FORCING_SETPOINT,
    ANALYSIS_ECCENTRICITY, ANALYSIS_MEASUREMENT, ANALYSIS_PREDICTION, ENCODER_STATUS, SERVO_STATUS,
)
"""The topics a sweep records by default."""
