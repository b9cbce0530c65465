"""Measured data for the analysis: a gear-rattle-runset/1 directory or a bag recorded by the suite.

Both become a list of :class:`~gear_rattle_analysis.discrepancy.MeasuredRun` plus the rig's
:class:`~gear_rattle_analysis.params.GearRig`.  Problems in the input raise one
:class:`InputError` (or :class:`~gear_rattle_analysis.runset.RunsetError`) whose message names
the file, the field and the value.

A run whose encoder samples hold a gap of more than :data:`MAX_GAP_SAMPLE_PERIODS` sample
periods (a recovered bag with a dropped chunk, a CSV with missing rows) is skipped, with a note
naming the run and the gap; when no run is left the input is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import topics as suite_topics
from .discrepancy import MeasuredRun
from .errors import BadInputError
from .params import GearRig

__all__ = ["InputError", "Measurements", "load_measurements", "runs_from_runset", "runs_from_bag",
           "MAX_GAP_SAMPLE_PERIODS"]

TWO_PI = 2.0 * math.pi

# topics written by the node suite: encoder samples (one per message, or batched
# on /encoder/samples: BagReader.encoder_samples reads both) and the 1 kHz setpoints
ENCODER_TOPIC = suite_topics.ENCODER_SAMPLE.name
SETPOINT_TOPICS = (suite_topics.SERVO_SETPOINT.name, suite_topics.FORCING_SETPOINT.name)
PLAN_TOPIC = suite_topics.FORCING_PLAN.name
SETPOINT_TYPE = suite_topics.SERVO_SETPOINT.msgtype
# the fields read (the rest are stepped over by the decoder: memory and time on long bags)
ENCODER_FIELDS = ("drive_angle_rad", "driven_angle_rad")
SETPOINT_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "segment", "run_id", "eps_rad", "phase_rad",
                   "rotation_hz")


class InputError(BadInputError, ValueError):
    """Malformed measured input: ``"<file>: field '<field>' = <value>: <reason>"``."""

    def __init__(self, source: str, field_name: str, value, reason: str) -> None:
        super().__init__(source, field_name, value, reason)


@dataclass
class Measurements:
    rig: GearRig
    runs: list[MeasuredRun]
    source: str
    description: str = ""
    notes: list[str] = field(default_factory=list)  # what loading noticed or corrected (into the report)


# a run-set's rotation_hz is replaced by the rate its baseline measures where they differ by more than
# this (the phase of the forcing against the eccentricity sinusoid drifts by 2 pi Omega T times the
# difference: 0.02 rad over a minute at 1 Hz here); runset.ROTATION_RATE_TOLERANCE rejects larger ones
ROTATION_CORRECTION_THRESHOLD = 5e-5
# longest step between two encoder samples a run may hold, in sample periods: longer ones are gaps (lost
# samples) that the fits of free flight, baseline and eccentricity would bridge with a straight line
MAX_GAP_SAMPLE_PERIODS = 5.0


def _without_gaps(data: Measurements, sample_rate_hz: float) -> Measurements:
    """``data`` without the runs whose samples have a gap; a note names each run skipped and its gap.

    Raises
    ------
    InputError
        No run is left.
    """
    limit_s = MAX_GAP_SAMPLE_PERIODS / sample_rate_hz
    kept, skipped = [], []
    for run in data.runs:
        steps = np.diff(run.time_s)
        worst = int(np.argmax(steps)) if steps.size else 0
        if steps.size and steps[worst] > limit_s:
            skipped.append(f"{run.id} ({steps[worst]:.4g} s without samples from t = {run.time_s[worst]:.4g} s)")
        else:
            kept.append(run)
    if not skipped:
        return data
    if not kept:
        raise InputError(data.source, "runs", f"<{len(skipped)} runs>",
                         f"every run has a gap of more than {MAX_GAP_SAMPLE_PERIODS:g} sample periods in its samples "
                         f"(first: {skipped[0]})")
    data.notes.append(f"{len(skipped)} run(s) skipped: their encoder samples have a gap longer than "
                      f"{MAX_GAP_SAMPLE_PERIODS:g} sample periods ({1e3 * limit_s:.3g} ms): "
                      f"{'; '.join(skipped[:6])}{' ...' if len(skipped) > 6 else ''}")
    data.runs = kept
    return data


def runs_from_runset(path: Path) -> Measurements:
    """Load a gear-rattle-runset/1 directory (validated by :mod:`gear_rattle_analysis.runset`)."""
    from .runset import baseline_rotation_hz, load_runset

    rs = load_runset(path)
    runs = []
    notes = []
    if rs.ignored_rig_keys:
        notes.append(f"rig block keys this format does not define were ignored: {', '.join(rs.ignored_rig_keys)}")
    corrected = []
    for r in rs.runs:
        t = np.asarray(r.time_s, dtype=float)
        drive = np.asarray(r.drive_angle_rad, dtype=float)
        rotation_hz = r.rotation_hz
        measured_hz = baseline_rotation_hz(t, drive, r.baseline_s)
        if measured_hz is not None and abs(measured_hz / rotation_hz - 1.0) > ROTATION_CORRECTION_THRESHOLD:
            corrected.append(f"{r.id} {rotation_hz:g} -> {measured_hz:.7g}")
            rotation_hz = measured_hz
        runs.append(MeasuredRun(
            id=r.id, eps_rad=r.epsilon_rad, phase_rad=r.phase_rad, rotation_hz=rotation_hz,
            baseline_s=r.baseline_s, ramp_s=r.ramp_s, forcing_s=r.forcing_s,
            time_s=t, drive_angle_rad=drive, driven_angle_rad=np.asarray(r.driven_angle_rad, dtype=float),
        ))
    if corrected:
        notes.append(f"rotation_hz replaced by the rate the drive encoder measures over the baseline, where they "
                     f"differ by more than {ROTATION_CORRECTION_THRESHOLD:.0e} (a scaled time axis or a rounded "
                     f"rate; the forcing phase would drift against the eccentricity sinusoid): "
                     f"{'; '.join(corrected[:6])}{' ...' if len(corrected) > 6 else ''} Hz")
    return _without_gaps(Measurements(rs.rig, runs, str(path), getattr(rs, "description", ""), notes),
                         rs.rig.sample_rate_hz)


def _segments_from_setpoints(stamps_s: np.ndarray, segment: np.ndarray, run_ids: np.ndarray) -> dict[str, dict]:
    """Per run id: first time of each segment (1 baseline, 2 ramp, 3 forcing) and the run's last time.

    Vectorised over the (1 kHz) setpoint stream: runs are contiguous blocks of equal run id.
    """
    out: dict[str, dict] = {}
    if stamps_s.size == 0:
        return out
    change = np.nonzero(run_ids[1:] != run_ids[:-1])[0] + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [stamps_s.size]])
    for i0, i1 in zip(starts, ends, strict=True):
        rid = str(run_ids[i0])
        if not rid:
            continue
        seg = segment[i0:i1]
        d = out.setdefault(rid, {"start": {}, "end": float(stamps_s[i1 - 1])})
        d["end"] = float(stamps_s[i1 - 1])
        for code in (1, 2, 3):
            hit = np.nonzero(seg == code)[0]
            if hit.size:
                d["start"].setdefault(code, float(stamps_s[i0 + hit[0]]))
    return out


def _runs_from_plans(texts, source: str) -> list[dict]:
    """Run windows from the forcing generator's plans (:class:`~gear_rattle_analysis.plan.ForcingPlan`).

    A plan's t = 0 is ``start_time_ns`` (ROS time); a spin-up of ``spinup_s`` comes first, then each
    run (its own Eq. 1 clock starts at its baseline) followed by a ramp-down of ``rampdown_s``.
    The last version of each plan id counts (a cancelled sweep drops its later runs).  Messages on
    the topic that are not plans of this format are skipped.
    """
    import json

    from .motion import MotionError
    from .plan import PLAN_FORMAT, ForcingPlan

    plans: dict[str, ForcingPlan] = {}
    for text in texts:
        text = str(text)
        try:
            d = json.loads(text)
        except json.JSONDecodeError:
            raise InputError(source, PLAN_TOPIC, text[:40], "not a JSON plan") from None
        if not isinstance(d, dict) or d.get("format") != PLAN_FORMAT:
            continue
        try:
            plans[str(d.get("plan_id"))] = ForcingPlan.from_json(text)
        except (KeyError, TypeError, ValueError, MotionError) as exc:
            raise InputError(source, PLAN_TOPIC, d.get("plan_id"), f"malformed plan ({exc})") from None
    out = []
    for plan in plans.values():
        t0_s = plan.start_time_ns * 1e-9
        for k in range(plan.active_runs):
            r = plan.runs[k]
            out.append({"id": str(r.run_id), "start_s": t0_s + plan.run_start_s(k), "eps_rad": float(r.eps_rad),
                        "phase_rad": float(r.phase_rad), "rotation_hz": float(r.rotation_hz),
                        "baseline_s": float(r.baseline_s), "ramp_s": float(r.ramp_s), "forcing_s": float(r.forcing_s)})
    return out


def runs_from_bag(path: Path, rig: GearRig | None = None) -> Measurements:
    """Runs recorded by the suite: encoder samples + setpoints, grouped by run id.

    The run's clock ``t = 0`` is the start of its baseline segment, as for a run-set; the
    commanded phase is the setpoint's ``phase_rad``.  ``rig`` (the rig file the suite ran with)
    defaults to the seed rig.  Times are the messages' header stamps (sim time in lockstep).
    """
    from .bag import BagError
    from .bag.reader import BagReader

    rig = rig if rig is not None else GearRig()
    try:
        reader = BagReader(path)
        _preload_streams(reader)
        # /encoder/sample and/or the batched /encoder/samples, per sample; only the fields used here
        t_enc, th1, th2 = _time_sorted_samples(reader.encoder_samples(fields=ENCODER_FIELDS))
        plan_runs = []
        try:
            plan_runs = _runs_from_plans(reader.topic_arrays(PLAN_TOPIC, "std_msgs/msg/String")["data"], str(path))
        except BagError:
            plan_runs = []
        if plan_runs:
            return _measurements_from_plan(path, rig, t_enc, th1, th2, plan_runs)
        sp = None
        errors = []
        for topic in SETPOINT_TOPICS:
            try:
                sp = reader.topic_arrays(topic, SETPOINT_TYPE, fields=SETPOINT_FIELDS)
                break
            except BagError as exc:
                errors.append(str(exc))
        if sp is None:
            raise InputError(str(path), "topic", SETPOINT_TOPICS[0], "the bag has no forcing setpoints")
    except BagError as exc:
        raise InputError(str(path), "<bag>", path.name, str(exc).splitlines()[0]) from None

    t_sp, seg, rids, eps_all, phase_all, rot_all = _time_sorted(
        sp, ("segment", "run_id", "eps_rad", "phase_rad", "rotation_hz"))
    del sp
    segs = _segments_from_setpoints(t_sp, seg, rids)
    runs = []
    for rid, d in segs.items():
        starts = d["start"]
        if 1 not in starts or 3 not in starts:
            continue
        t0 = starts[1]
        ramp0 = starts.get(2, starts[3])
        i = min(int(np.searchsorted(t_sp, starts[3])), t_sp.size - 1)
        eps, phase, rot = float(eps_all[i]), float(phase_all[i]), float(rot_all[i])
        j0, j1 = np.searchsorted(t_enc, [t0, d["end"]], side="left")
        if j1 - j0 < 100:
            continue
        runs.append(MeasuredRun(rid, eps, phase, rot, ramp0 - t0, starts[3] - ramp0, d["end"] - starts[3],
                                t_enc[j0:j1] - t0, th1[j0:j1], th2[j0:j1]))
    if not runs:
        raise InputError(str(path), "topic", ENCODER_TOPIC, "no complete run (baseline and forcing) in the bag")
    return _without_gaps(Measurements(rig, runs, str(path)), rig.sample_rate_hz)


def _preload_streams(reader) -> None:
    """Decode the per-sample encoder topic and the first setpoint topic of the bag in one pass over its
    chunks (the calls of :func:`runs_from_bag` then take them as they are); nothing when the bag has a
    plan topic (the setpoints may not be needed), lacks one of the two, or holds something the one-pass
    decoder leaves to the general one (which then names any fault)."""
    from .bag import BagError
    from .bag.streams import ENCODER_TYPE, per_sample_request

    if PLAN_TOPIC in reader.topics:
        return
    requests = {}
    if ENCODER_TOPIC in reader.topics and reader.topics[ENCODER_TOPIC].msgtype == ENCODER_TYPE:
        requests[ENCODER_TOPIC] = (ENCODER_TYPE, per_sample_request(ENCODER_FIELDS))
    for topic in SETPOINT_TOPICS:
        if topic in reader.topics and reader.topics[topic].msgtype == SETPOINT_TYPE:
            requests[topic] = (SETPOINT_TYPE, SETPOINT_FIELDS)
            break
    if len(requests) == 2:
        try:
            reader.preload_topics(requests)
        except BagError:
            pass


def _time_sorted(arrays: dict[str, np.ndarray], names: tuple[str, ...]) -> list[np.ndarray]:
    """The header stamps [s] and the named columns, sorted by stamp (stable; no copy where in order
    already); each column is taken out of ``arrays`` as it is used, so a long bag is not held twice."""
    t = arrays.pop("header.stamp.sec").astype(float)
    t += np.multiply(arrays.pop("header.stamp.nanosec"), 1e-9)  # = sec + 1e-9 nanosec, one temporary
    order = None if np.all(t[1:] >= t[:-1]) else np.argsort(t, kind="stable")
    out = [t if order is None else t[order]]
    for name in names:
        column = arrays.pop(name)
        out.append(column if order is None else column[order])
    return out


def _time_sorted_samples(enc: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t, th1, th2 = _time_sorted(enc, ENCODER_FIELDS)
    return t, th1.astype(float, copy=False), th2.astype(float, copy=False)


def _measurements_from_plan(path: Path, rig: GearRig, t_enc: np.ndarray, th1: np.ndarray, th2: np.ndarray,
                            plan_runs: list[dict]) -> Measurements:
    runs = []
    for r in plan_runs:
        t0 = r["start_s"]
        end = t0 + r["baseline_s"] + r["ramp_s"] + r["forcing_s"]
        j0, j1 = np.searchsorted(t_enc, [t0, end + 1e-9], side="left")
        if j1 - j0 < 100 or t_enc[j1 - 1] < end - 1.0 / r["rotation_hz"]:
            continue  # run not (completely) recorded
        runs.append(MeasuredRun(r["id"], r["eps_rad"], r["phase_rad"], r["rotation_hz"], r["baseline_s"], r["ramp_s"],
                                r["forcing_s"], t_enc[j0:j1] - t0, th1[j0:j1], th2[j0:j1]))
    if not runs:
        raise InputError(str(path), "topic", ENCODER_TOPIC, "no planned run is completely recorded in the bag")
    return _without_gaps(Measurements(rig, runs, str(path)), rig.sample_rate_hz)


def load_measurements(path: Path, rig: GearRig | None = None) -> Measurements:
    """A run-set directory (or its runset.json), or a bag (rosbag2 directory with metadata.yaml, or .mcap)."""
    path = Path(path)
    if not path.exists():
        raise InputError(str(path), "<input>", str(path), "no such file or directory")
    if not (path.is_dir() or path.is_file()):
        raise InputError(str(path), "<input>", str(path), "not a regular file or a directory")
    if path.name == "runset.json":
        return runs_from_runset(path.parent)
    if path.is_dir() and (path / "runset.json").exists():
        return runs_from_runset(path)
    if path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").exists()):
        return runs_from_bag(path, rig)
    raise InputError(str(path), "<input>", path.name,
                     "neither a run-set (directory with runset.json) nor a bag (metadata.yaml or .mcap)")
