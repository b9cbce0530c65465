"""Bag to runs without ROS: a bag written by the ROS-free BagWriter (message definitions from the
repository's ``gear_rattle_msgs/msg/*.msg``) with encoder samples, setpoints and a forcing plan,
read by :func:`gear_rattle_analysis.inputs.load_measurements` into the runs it holds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gear_rattle_analysis import topics
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry
from gear_rattle_analysis.inputs import load_measurements
from gear_rattle_analysis.motion import RunSchedule
from gear_rattle_analysis.plan import ForcingPlan

REPO_ROOT = Path(__file__).resolve().parents[2]
START_NS = 100_000_000_000  # the plan's t = 0 (sim time)
PERIOD_NS = 1_000_000  # 1 kHz
RUNS = (RunSchedule(0.02, 0.0, 1.0, 1.0, 0.5, 2.0, "r000"), RunSchedule(0.04, 1.5, 1.0, 1.0, 0.5, 2.0, "r001"))
PLAN = ForcingPlan("p1", START_NS, RUNS, spinup_s=0.5, rampdown_s=0.5)


def _registry() -> TypeRegistry:
    """The repository's message definitions, nothing installed needed."""
    return TypeRegistry(prefixes=[], source_dirs=[REPO_ROOT])


def _message(reg: TypeRegistry, msgtype: str, **values):
    """A rosbags message of ``msgtype`` with ``values`` set (dotted names for nested fields), the rest zero."""
    from rosbags.interfaces import Nodetype

    reg.ensure(msgtype)
    store = reg.typestore

    def build(typ: str, prefix: str):
        kwargs = {}
        for name, (kind, detail) in store.fielddefs[typ][1]:
            key = prefix + name
            if kind == Nodetype.NAME:
                kwargs[name] = build(detail, key + ".")
            elif key in values:
                kwargs[name] = values[key]
            elif kind == Nodetype.BASE:
                kwargs[name] = "" if detail[0] == "string" else (False if detail[0] == "bool" else 0)
            else:
                kwargs[name] = np.zeros(0)
        return store.types[typ](**kwargs)

    return build(msgtype, "")


def _stamp(ns: int) -> dict[str, int]:
    sec, nanosec = divmod(ns, 1_000_000_000)
    return {"header.stamp.sec": sec, "header.stamp.nanosec": nanosec}


def _write_sweep_bag(path: Path, *, with_plan: bool) -> None:
    reg = _registry()
    stamps_ns = START_NS + PERIOD_NS * np.arange(int(round(PLAN.end_s * 1e3)) + 1)
    t_s = (stamps_ns - START_NS) * 1e-9
    angle, _vel, _acc, eps_now, segment = PLAN.setpoints(t_s)
    with BagWriter(path, registry=reg, max_chunk_interval_s=None, fsync=False) as bag:
        enc = bag.add_topic(topics.ENCODER_SAMPLE.name, topics.ENCODER_SAMPLE.msgtype)
        sp = bag.add_topic(topics.SERVO_SETPOINT.name, topics.SERVO_SETPOINT.msgtype)
        if with_plan:
            plan = bag.add_topic(topics.FORCING_PLAN.name, topics.FORCING_PLAN.msgtype)
            text = reg.serialize(_message(reg, topics.FORCING_PLAN.msgtype, data=PLAN.to_json()), topics.FORCING_PLAN.msgtype)
            bag.write(plan, START_NS - 10 * PERIOD_NS, text)
        for i, ns in enumerate(stamps_ns.tolist()):
            sample = _message(reg, topics.ENCODER_SAMPLE.msgtype, **_stamp(ns), sequence=i, hardware_stamp_ns=ns,
                              drive_angle_rad=float(angle[i]), driven_angle_rad=float(angle[i]) - 1e-4)
            bag.write(enc, ns, reg.serialize(sample, topics.ENCODER_SAMPLE.msgtype))
            _seg, k, _ = PLAN.locate(float(t_s[i]))
            in_run = k >= 0 and int(segment[i]) in (1, 2, 3)
            run = RUNS[k] if in_run else None
            setpoint = _message(reg, topics.SERVO_SETPOINT.msgtype, **_stamp(ns), drive_angle_rad=float(angle[i]),
                                eps_rad=float(eps_now[i]) if run else 0.0, phase_rad=run.phase_rad if run else 0.0,
                                rotation_hz=PLAN.rotation_hz, segment=int(segment[i]) if run else 0,
                                run_id=run.run_id if run else "")
            bag.write(sp, ns, reg.serialize(setpoint, topics.SERVO_SETPOINT.msgtype))


@pytest.fixture(scope="module")
def sweep_bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    _write_sweep_bag(tmp / "planned", with_plan=True)
    _write_sweep_bag(tmp / "setpoints", with_plan=False)
    return tmp


def test_registry_takes_the_repository_msg_files():
    reg = _registry()
    assert reg.find_msg_file(topics.ENCODER_SAMPLE.msgtype) == REPO_ROOT / "gear_rattle_msgs" / "msg" / "EncoderSample.msg"
    assert reg.definition(topics.ENCODER_SAMPLE.msgtype).startswith("std_msgs/Header header")


def test_runs_from_the_plan(sweep_bags):
    m = load_measurements(sweep_bags / "planned")
    assert [r.id for r in m.runs] == ["r000", "r001"]
    for run, planned in zip(m.runs, RUNS, strict=True):
        assert (run.eps_rad, run.phase_rad, run.rotation_hz) == (planned.eps_rad, planned.phase_rad, 1.0)
        assert (run.baseline_s, run.ramp_s, run.forcing_s) == (1.0, 0.5, 2.0)
        assert run.time_s.size == 3501  # 1 kHz over the closed window of 3.5 s
        assert run.time_s[0] == pytest.approx(0.0, abs=1e-9) and run.time_s[-1] == pytest.approx(3.5, abs=1e-9)
    second = m.runs[1]
    t0 = PLAN.run_start_s(1)
    expected_drive = PLAN.setpoints(second.time_s + t0)[0]
    np.testing.assert_allclose(second.drive_angle_rad, expected_drive, atol=1e-12)
    np.testing.assert_allclose(second.driven_angle_rad, expected_drive - 1e-4, atol=1e-12)


def test_runs_from_the_setpoints_when_no_plan_was_recorded(sweep_bags):
    m = load_measurements(sweep_bags / "setpoints")
    assert [r.id for r in m.runs] == ["r000", "r001"]
    for run, planned in zip(m.runs, RUNS, strict=True):
        assert run.eps_rad == planned.eps_rad and run.phase_rad == planned.phase_rad
        assert run.baseline_s == pytest.approx(1.0, abs=1e-9) and run.ramp_s == pytest.approx(0.5, abs=1e-9)
        # the run ends at its last forcing setpoint, one period before the planned end
        assert run.forcing_s == pytest.approx(2.0 - 1e-3, abs=1e-9)
        # samples in [first baseline setpoint, last forcing setpoint): the window is half-open here,
        # where the plan's is closed (3501 samples above)
        assert run.time_s.size == 3499
        assert math.isclose(run.time_s[0], 0.0, abs_tol=1e-9)
