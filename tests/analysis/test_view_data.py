"""The live view's derived values (``gear_rattle_analysis.view_data``), without ROS or Foxglove."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from gear_rattle_analysis import dte
from gear_rattle_analysis import view_data as vd
from gear_rattle_analysis.motion import RunSchedule
from gear_rattle_analysis.plan import ForcingPlan

BACKLASH_RAD = 0.01
RUNS = (RunSchedule(0.40, 0.0, 1.0, 1.0, 0.5, 6.0, "r000"), RunSchedule(0.45, 0.0, 1.0, 1.0, 0.5, 6.0, "r001"),
        RunSchedule(0.40, 1.5, 1.0, 1.0, 0.5, 6.0, "r002"))
PLAN = ForcingPlan("p1", 10_000_000_000, RUNS, spinup_s=0.5, rampdown_s=0.5)


def _stamp(ns: int) -> NS:
    return NS(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _fit_msg(run_id: str = "r000", amplitude: float = 1e-3, phase: float = 0.3, offset: float = 0.002) -> NS:
    return NS(run_id=run_id, amplitude_rad=amplitude, phase_rad=phase, offset_rad=offset, residual_rms_rad=1e-5,
              n_samples=1000, time_phase_rad=0.1, rotation_hz=1.0)


def _measurement(run_id: str, k: int, amp: float) -> NS:
    return NS(run_id=run_id, period_index=k, period_start_time=_stamp(20_000_000_000 + k * 1_000_000_000),
              amplitude_rad=amp, eps_rad=0.4, phase_rel_rad=1.0, far_flank_hit=False)


def test_the_dte_trace_is_the_analysis_dte_against_the_wrapped_drive_angle():
    view = vd.SweepView(BACKLASH_RAD, dte_window_samples=100, dte_every=1, dte_interval_ns=0)
    drive = np.linspace(0.0, 20.0, 300)
    driven = drive - 0.002 - 0.0005 * np.sin(3 * drive)
    assert view.on_samples(drive, driven, 5) == []  # no fit yet: nothing to show
    view.on_fit(_fit_msg())
    (out,) = view.on_samples(drive, driven, 7)
    assert out.topic == vd.DTE_TOPIC and out.log_time_ns == 7
    fit = dte.EccentricityFit(1e-3, 0.3, 0.002, 1e-5, 1000, 0.1, 1.0)
    expected = dte.dynamic_transmission_error(fit, drive[-100:], driven[-100:])
    np.testing.assert_allclose(out.payload["dte_rad"], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(out.payload["drive_angle_rad"], np.mod(drive[-100:], 2 * math.pi))
    assert out.payload["run_id"] == "r000"
    assert out.payload["latest_dte_rad"] == pytest.approx(expected[-1])


def test_the_dte_trace_decimates_across_batches_as_over_one_stream():
    drive = np.linspace(0.0, 6.0, 103)
    driven = drive - 0.001
    whole, split = vd.DteTrace(1000, every=4), vd.DteTrace(1000, every=4)
    fit = dte.EccentricityFit(1e-3, 0.3, 0.0, 0.0, 10)
    whole.set_fit("r", fit)
    split.set_fit("r", fit)
    whole.push(drive, driven)
    for a in range(0, 103, 10):
        split.push(drive[a:a + 10], driven[a:a + 10])
    assert whole.message(0)["dte_rad"] == split.message(0)["dte_rad"]
    assert len(whole.message(0)["dte_rad"]) == len(range(0, 103, 4))


def test_periods_carry_the_prediction_of_their_run_and_runs_the_steady_state_mean():
    view = vd.SweepView(BACKLASH_RAD, transient_periods=2)
    view.on_plan(PLAN.to_json(), 1)
    (first, _) = view.on_measurement(_measurement("r000", 0, 0.004))
    assert first.payload["predicted_amplitude_rad"] != first.payload["predicted_amplitude_rad"]  # NaN: none yet
    assert json.loads(first.json_bytes())["predicted_amplitude_rad"] is None
    view.on_prediction(NS(run_id="r000", predicted_amplitude_rad=0.003, header=NS(stamp=_stamp(3))))
    amps = [0.004, 0.0031, 0.0029, 0.0033]
    outs = [view.on_measurement(_measurement("r000", k, a)) for k, a in enumerate(amps[1:], start=1)]
    period = outs[-1][0].payload
    assert period == {"run_id": "r000", "period_index": 3, "measured_amplitude_rad": 0.0033,
                      "predicted_amplitude_rad": 0.003, "eps_rad": 0.4, "phase_rel_rad": 1.0, "far_flank_hit": False}
    runs = {r["run_id"]: r for r in outs[-1][1].payload["runs"]}
    assert runs["r000"]["measured_mean_rad"] == pytest.approx(np.mean(amps[2:]))
    assert runs["r000"]["measured_periods"] == 2
    assert math.isnan(runs["r001"]["measured_mean_rad"]) and runs["r001"]["eps_rad"] == 0.45


def test_the_map_fills_the_cell_of_each_measured_run_only():
    view = vd.SweepView(BACKLASH_RAD, transient_periods=0)
    outs = view.on_plan(PLAN.to_json(), 1)
    image = outs[-1].payload
    cell = view.map.cell_px
    assert (image.width_px, image.height_px) == (2 * cell, 2 * cell)  # eps {0.40, 0.45} x phase {0, 1.5}
    assert image.rgb == bytes([40, 40, 40]) * (4 * cell * cell)  # nothing measured yet
    outs = view.on_measurement(_measurement("r002", 0, BACKLASH_RAD))  # eps 0.40, phase 1.5: top left
    image = outs[-1].payload
    assert outs[-1].topic == vd.MAP_TOPIC
    px = np.frombuffer(image.rgb, dtype=np.uint8).reshape(image.height_px, image.width_px, 3)
    assert tuple(px[0, 0]) == (253, 231, 37)  # the top of the scale
    assert tuple(px[-1, 0]) == tuple(px[0, -1]) == tuple(px[-1, -1]) == (40, 40, 40)
    assert view.on_plan(PLAN.to_json(), 2) == []  # the same plan re-published: nothing new


def test_status_reports_the_worst_level_and_changes_only():
    view = vd.SweepView(BACKLASH_RAD)
    ok = NS(node="pd_servo", level=0, faults=[], detail="", header=NS(stamp=_stamp(1)))
    (out,), changed = view.on_status(ok)
    assert changed and out.payload["worst_level"] == 0
    assert view.on_status(ok)[1] is False
    fault = NS(node="pd_servo", level=2, faults=["watchdog"], detail="no sample", header=NS(stamp=_stamp(2)))
    (out,), changed = view.on_status(fault)
    assert changed and out.payload["worst_level"] == 2 and out.payload["nodes"][0]["faults"] == ["watchdog"]


@pytest.mark.parametrize("vmax", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_colour_scale_is_refused(vmax):
    with pytest.raises(vd.ViewDataError, match="vmax"):
        vd.colour_map_rgb(np.zeros(2), vmax)


def test_colour_map_ends_and_missing_cells():
    rgb = vd.colour_map_rgb(np.array([0.0, 1.0, 2.0, np.nan]), 1.0)
    assert rgb.tolist() == [[68, 1, 84], [253, 231, 37], [253, 231, 37], [40, 40, 40]]


def test_on_message_dispatches_by_topic_and_collects_status_changes():
    view = vd.SweepView(BACKLASH_RAD, dte_window_samples=10, dte_every=1, dte_interval_ns=0)
    assert view.on_message("/forcing/setpoint", NS(), 1) == []
    assert [o.topic for o in view.on_message("/forcing/plan", NS(data=PLAN.to_json()), 1)] == [vd.RUNS_TOPIC,
                                                                                              vd.MAP_TOPIC]
    view.on_message("/analysis/eccentricity", _fit_msg(), 2)
    batch = NS(drive_angle_rad=np.array([0.1, 0.2]), driven_angle_rad=np.array([0.1, 0.2]))
    assert view.on_message("/encoder/samples", batch, 3)[0].payload["drive_angle_rad"] == [0.1, 0.2]
    single = NS(drive_angle_rad=0.3, driven_angle_rad=0.3)
    assert view.on_message("/encoder/sample", single, 4)[0].payload["drive_angle_rad"][-1] == 0.3
    view.on_message("/servo/status", NS(node="pd_servo", level=2, faults=["f"], detail="", header=NS(stamp=_stamp(5))), 5)
    assert view.status_changes == [{"node": "pd_servo", "level": 2, "faults": ["f"], "detail": ""}]


def test_the_dte_trace_goes_out_at_most_once_per_interval_of_log_time():
    view = vd.SweepView(BACKLASH_RAD, dte_window_samples=10, dte_every=1, dte_interval_ns=100)
    view.on_fit(_fit_msg())
    sent = [t for t in range(0, 400, 20) if view.on_samples(np.array([0.1]), np.array([0.1]), t)]
    assert sent == [0, 100, 200, 300]
