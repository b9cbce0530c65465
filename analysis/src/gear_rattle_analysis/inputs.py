"""Measured data for the analysis: a gear-rattle-runset/1 directory or a bag recorded by the suite.

Both become a list of :class:`~gear_rattle_analysis.discrepancy.MeasuredRun` plus the rig's
:class:`~gear_rattle_analysis.params.GearRig`.  Problems in the input raise one
:class:`InputError` (or :class:`~gear_rattle_analysis.runset.RunsetError`) whose message names
the file, the field and the value.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .discrepancy import MeasuredRun
from .params import GearRig, RigFileError, gear_rig_from_mapping

__all__ = ["InputError", "Measurements", "load_measurements", "runs_from_runset", "runs_from_bag"]

TWO_PI = 2.0 * math.pi

# topics written by the node suite (gear_rattle_nodes): encoder samples and the 1 kHz setpoints
ENCODER_TOPIC = "/encoder/sample"
SETPOINT_TOPICS = ("/servo/setpoint", "/forcing/setpoint")
RIG_TOPIC = "/rig/description"


class InputError(ValueError):
    """Malformed measured input: ``"<file>: field '<field>' = <value>: <reason>"``."""

    def __init__(self, source: str, field_name: str, value, reason: str) -> None:
        super().__init__(f"{source}: field '{field_name}' = {value!r}: {reason}")


@dataclass
class Measurements:
    rig: GearRig
    runs: list[MeasuredRun]
    source: str
    description: str = ""


def runs_from_runset(path: Path) -> Measurements:
    """Load a gear-rattle-runset/1 directory (validated by :mod:`gear_rattle_analysis.runset`)."""
    from .runset import load_runset

    rs = load_runset(path)
    runs = []
    for r in rs.runs:
        runs.append(MeasuredRun(
            id=r.id, eps_rad=r.epsilon_rad, phase_rad=r.phase_rad, rotation_hz=r.rotation_hz,
            baseline_s=r.baseline_s, ramp_s=r.ramp_s, forcing_s=r.forcing_s,
            time_s=np.asarray(r.time_s, dtype=float), drive_angle_rad=np.asarray(r.drive_angle_rad, dtype=float),
            driven_angle_rad=np.asarray(r.driven_angle_rad, dtype=float),
        ))
    return Measurements(rs.rig, runs, str(path), getattr(rs, "description", ""))


def _segments_from_setpoints(stamps_s: np.ndarray, segment: np.ndarray, run_ids: list[str]):
    """Per run id: first time of each segment (1 baseline, 2 ramp, 3 forcing) and the run's end."""
    out: dict[str, dict] = {}
    for t, seg, rid in zip(stamps_s, segment, run_ids, strict=True):
        if not rid:
            continue
        d = out.setdefault(rid, {"start": {}, "end": t})
        d["start"].setdefault(int(seg), t)
        d["end"] = t
    return out


def runs_from_bag(path: Path, rig: GearRig | None = None) -> Measurements:
    """Runs recorded by the suite: encoder samples + setpoints, grouped by run id.

    The run's clock ``t = 0`` is the start of its baseline segment, as for a run-set; the
    commanded phase is the setpoint's ``phase_rad`` (Eq. 1 relative to that clock).  The rig
    description comes from the bag's ``/rig/description`` topic (a std_msgs/String with the
    rig block as JSON, written by the launcher) unless ``rig`` is given.
    """
    try:
        from gear_rattle_nodes.bag.reader import BagError, read_topic_arrays
    except ImportError as exc:  # analysis must import without ROS; bags need the node package's reader
        raise InputError(str(path), "<bag>", path.name, f"reading bags needs gear_rattle_nodes ({exc})") from None
    try:
        enc = read_topic_arrays(path, ENCODER_TOPIC)
        sp = None
        for topic in SETPOINT_TOPICS:
            try:
                sp = read_topic_arrays(path, topic)
                break
            except BagError:
                continue
        if sp is None:
            raise InputError(str(path), "topic", SETPOINT_TOPICS[0], "the bag has no forcing setpoints")
        if rig is None:
            try:
                desc = read_topic_arrays(path, RIG_TOPIC)
                rig = gear_rig_from_mapping(json.loads(desc["data"][-1]), f"{path}:{RIG_TOPIC}")
            except BagError:
                rig = GearRig()
    except BagError as exc:
        raise InputError(str(path), "<bag>", path.name, str(exc)) from None
    except (RigFileError, json.JSONDecodeError) as exc:
        raise InputError(str(path), RIG_TOPIC, "rig", str(exc)) from None
    t_enc = np.asarray(enc["stamp_s"], dtype=float)
    th1 = np.asarray(enc["drive_angle_rad"], dtype=float)
    th2 = np.asarray(enc["driven_angle_rad"], dtype=float)
    t_sp = np.asarray(sp["stamp_s"], dtype=float)
    segs = _segments_from_setpoints(t_sp, np.asarray(sp["segment"]), list(sp["run_id"]))
    runs = []
    for rid, d in segs.items():
        starts = d["start"]
        if 1 not in starts or 3 not in starts:
            continue
        t0 = starts[1]
        ramp0 = starts.get(2, starts[3])
        i = int(np.searchsorted(t_sp, starts[3]))
        eps, phase, rot = float(sp["eps_rad"][i]), float(sp["phase_rad"][i]), float(sp["rotation_hz"][i])
        sel = (t_enc >= t0) & (t_enc <= d["end"])
        if sel.sum() < 100:
            continue
        runs.append(MeasuredRun(rid, eps, phase, rot, ramp0 - t0, starts[3] - ramp0, d["end"] - starts[3],
                                t_enc[sel] - t0, th1[sel], th2[sel]))
    if not runs:
        raise InputError(str(path), "topic", ENCODER_TOPIC, "no complete run (baseline and forcing) in the bag")
    return Measurements(rig, runs, str(path))


def load_measurements(path: Path) -> Measurements:
    """A run-set directory (or its runset.json), or a bag (rosbag2 directory with metadata.yaml, or .mcap)."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "<input>", str(path), "no such file or directory")
    if path.name == "runset.json":
        return runs_from_runset(path.parent)
    if path.is_dir() and (path / "runset.json").exists():
        return runs_from_runset(path)
    if path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").exists()):
        return runs_from_bag(path)
    raise InputError(str(path), "<input>", path.name,
                     "neither a run-set (directory with runset.json) nor a bag (metadata.yaml or .mcap)")
