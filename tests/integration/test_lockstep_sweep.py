"""A lockstep sweep on the simulated rig, end to end through the production UDP driver.

One graph (``config/sim_rig.yaml``: sim_controller in lockstep publishing /clock, the servo
process, forcing generator, analyser, predictor, recorder) runs a 2-run sweep once per module;
the tests then check the drive tracking, one measurement per forcing period, one prediction per
setpoint, live == offline from the bag, the replay through the player into a fresh analyser,
and the agreement of measurement and model on a rig without hidden effects.

The config batches the 1 kHz streams in lockstep (``batch_size``: EncoderSampleBatch on
``/encoder/samples``, ServoCommandBatch on ``/servo/commands``).  The same bag rewritten in the
per-sample form of older bags (EncoderSample on ``/encoder/sample``, ServoCommand on
``/servo/command``) must give the same offline results and the same replayed measurements.
"""

from __future__ import annotations

import math

import it_support as support
import numpy as np
import pytest

pytestmark = pytest.mark.ros

EPS = [0.43]
PHASES = [0.5, 3.6]
BASELINE_S, RAMP_S, FORCING_S = 3.0, 1.0, 8.0
TRANSIENT_PERIODS = 3
# stated bounds
TRACKING_MAX_RAD = 5e-3  # |setpoint - encoder| during the forcing segments (PD 30 Hz + feedforward)
TRACKING_RMS_RAD = 1.5e-3
PREDICTION_TOL_REL, PREDICTION_TOL_ABS_RAD = 0.35, 1.5e-3  # |measured mean - predicted| <= rel * pred + abs


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, it_domains):
    from gear_rattle_nodes.sweep import SweepClient

    out = tmp_path_factory.mktemp("lockstep_sweep")
    domain = it_domains()
    bag = out / "bag"
    run = support.GraphRun(
        support.SIM_CONFIG,
        {"bag": str(bag), "baseline_s": str(BASELINE_S), "ramp_s": str(RAMP_S), "forcing_s": str(FORCING_S)},
        domain, out / "launch.log",
    ).start()
    result = None
    with support.ros_context(domain) as ctx:
        client = SweepClient("it_sweep", context=ctx)
        try:
            assert client.wait_for_server(90.0), support.tail(run.log_path)
            # the recorder (and the analyser) subscribe to the 1 kHz stream before the sweep starts
            from gear_rattle_nodes.demo import client_sees_observers

            for _ in range(300):
                if client_sees_observers(client.node):
                    break
                client.spin_for(0.2)
            client.spin_for(1.0)
            accepted, result = client.run(EPS, PHASES, 1.0, BASELINE_S, RAMP_S, FORCING_S, "", 600.0)
            assert accepted
            n_runs = len(EPS) * len(PHASES)
            for _ in range(600):
                if len(client.predictions) >= n_runs:
                    break
                client.spin_for(0.2)
            client.spin_for(0.5)
            measurements = {k: list(v) for k, v in client.measurements.items()}
            predictions = dict(client.predictions)
        finally:
            client.close()
    rc = run.stop()
    run.close()
    from gear_rattle_analysis.params import load_rig
    from gear_rattle_nodes.demo import analyse_bag

    rig = load_rig(support.SEED_RIG)
    res = analyse_bag(bag, rig.rig.backlash_rad)
    return {"result": result, "rc": rc, "bag": bag, "out": out, "domain": domain, "measurements": measurements,
            "predictions": predictions, "analysis": res, "rig": rig, "log": run.log_path}


def test_sweep_completes_and_the_graph_stops_cleanly(sweep):
    assert sweep["result"] is not None and sweep["result"].success, support.tail(sweep["log"])
    assert sweep["result"].runs_completed == len(EPS) * len(PHASES)
    assert sweep["rc"] == 0, support.tail(sweep["log"])
    text = sweep["log"].read_text()
    assert "motor stopped: confirmed by the rig controller" in text
    assert "complete" in text  # the recorder closed its bag


def test_recorder_lost_no_encoder_sample(sweep):
    from gear_rattle_analysis.bag.reader import BagReader

    reader = BagReader(sweep["bag"])
    # lockstep config: batched streams only
    assert {"/encoder/samples", "/servo/commands"} <= set(reader.topics), sorted(reader.topics)
    assert not {"/encoder/sample", "/servo/command"} & set(reader.topics), sorted(reader.topics)
    seq = reader.encoder_samples()["sequence"].astype(np.int64)
    seq.sort()
    assert seq.size > 20000
    assert np.all(np.diff(seq) == 1), f"gaps in the recorded encoder sequence: {np.unique(np.diff(seq))}"
    # every sample has its command (from the first recorded command on: the recorder may subscribe
    # to the two topics a moment apart at start-up, before the sweep)
    cmd_seq = np.sort(reader.servo_commands()["encoder_sequence"].astype(np.int64))
    assert set(seq[seq >= cmd_seq[0]].tolist()) <= set(cmd_seq.tolist())
    text = sweep["log"].read_text()
    for topic in ("/encoder/samples", "/servo/commands"):
        line = next(ln for ln in text.splitlines() if f"[recorder]   {topic} [" in ln)
        assert "0 dropped (queue full), 0 lost (fault), 0 missing (sequence gaps)" in line, line


def test_the_plan_starts_in_the_rigs_future_and_the_servo_engages_at_its_start(sweep):
    """A plan made before the generator had /clock started at t = 0.2 s, seconds in the rig's past (a CI
    failure: the servo engaged half-way through run 0, whose fit and measurements were then wrong)."""
    from gear_rattle_analysis.bag.reader import BagReader

    plan = sweep["analysis"]["plan"]
    reader = BagReader(sweep["bag"])
    first_sample_ns = int(reader.encoder_samples()["stamp_ns"].min())
    assert plan.start_time_ns > first_sample_ns, (plan.start_time_ns, first_sample_ns)
    cmd = reader.servo_commands()
    running = cmd["state"] == 1  # ServoCommand.STATE_RUNNING
    assert running.any()
    late_s = (int(cmd["stamp_ns"][running].min()) - plan.start_time_ns) * 1e-9
    assert 0.0 <= late_s <= 0.002, f"the servo engaged {late_s:.3f} s after the plan's start"


def test_drive_tracks_the_forcing(sweep):
    from gear_rattle_analysis.bag.reader import BagReader

    plan = sweep["analysis"]["plan"]
    cmd = BagReader(sweep["bag"]).servo_commands()
    stamp = cmd["stamp_ns"]
    err = cmd["tracking_error_rad"]
    forcing = np.zeros(stamp.size, dtype=bool)
    for k in range(plan.active_runs):
        r = plan.runs[k]
        tau = (stamp - plan.run_start_ns(k)) * 1e-9
        forcing |= (tau >= r.forcing_start_s) & (tau < r.end_s)
    assert forcing.sum() > 0.9 * FORCING_S * 1000 * plan.active_runs
    e = err[forcing]
    max_e, rms_e = float(np.max(np.abs(e))), float(np.sqrt(np.mean(e * e)))
    print(f"tracking error during forcing: max {max_e:.3e} rad, rms {rms_e:.3e} rad; "
          f"saturated {int(cmd['saturated'][forcing].sum())} of {int(forcing.sum())} samples")
    assert max_e < TRACKING_MAX_RAD
    assert rms_e < TRACKING_RMS_RAD
    assert np.all(np.abs(cmd["torque_nm"]) <= sweep["rig"].drive.torque_limit_nm)
    assert np.all(np.isfinite(cmd["torque_nm"]))


def test_one_measurement_per_forcing_period(sweep):
    plan = sweep["analysis"]["plan"]
    for k in range(plan.active_runs):
        r = plan.runs[k]
        live = sorted(m.period_index for m in sweep["measurements"][r.run_id])
        # complete periods between the end of the ramp and the end of the run (dte period boundaries)
        assert len(live) in (int(FORCING_S) - 1, int(FORCING_S)), live
        assert live == list(range(len(live))), live
        offline = sweep["analysis"]["offline"][r.run_id][1]
        assert len(offline) == len(live)


def test_one_prediction_per_setpoint(sweep):
    plan = sweep["analysis"]["plan"]
    assert sorted(sweep["predictions"]) == sorted(r.run_id for r in plan.runs)
    for r in plan.runs:
        p = sweep["predictions"][r.run_id]
        assert p.eps_rad == pytest.approx(r.eps_rad)
        assert math.isfinite(p.predicted_amplitude_rad) and p.predicted_amplitude_rad >= 0.0


def test_live_amplitudes_equal_offline_from_the_bag(sweep):
    for run_id, (_fit, periods) in sweep["analysis"]["offline"].items():
        live = {m.period_index: m.amplitude_rad for m in sweep["measurements"][run_id]}
        assert len(live) == len(periods)
        for p in periods:
            assert live[p.period_index] == pytest.approx(p.amplitude_rad, abs=1e-9)
    # the recorded live topic is the same as what the listener saw
    for run_id, rows in sweep["analysis"]["live"].items():
        listened = {m.period_index: m.amplitude_rad for m in sweep["measurements"][run_id]}
        assert {k: a for k, a, _ in rows} == listened


def _per_sample_copy(bag, out):
    """The bag in the form of bags recorded before batching: every EncoderSampleBatch and
    ServoCommandBatch written as one EncoderSample / ServoCommand per sample, logged at the
    sample's own stamp (sim time: what a recorder on a /clock of every step would log; the
    batches' log times are /clock's, 0.1 s apart, and a per-sample replay must not come in
    bursts of a hundred), every other message copied unchanged."""
    import yaml
    from rclpy.serialization import serialize_message

    from gear_rattle_analysis.bag.reader import BagReader
    from gear_rattle_analysis.bag.writer import BagWriter
    from gear_rattle_msgs.msg import EncoderSample, ServoCommand

    reader = BagReader(bag)
    renamed = {"/encoder/samples": ("/encoder/sample", "gear_rattle_msgs/msg/EncoderSample"),
               "/servo/commands": ("/servo/command", "gear_rattle_msgs/msg/ServoCommand")}

    def qos(info):
        parsed = yaml.safe_load(info.offered_qos_profiles) if info.offered_qos_profiles else []
        parsed = yaml.safe_load(parsed) if isinstance(parsed, str) else parsed
        return parsed if isinstance(parsed, list) else []

    def samples(msgtype, batch):  # (stamp, CDR) per sample
        from rclpy.serialization import deserialize_message

        from gear_rattle_msgs.msg import EncoderSampleBatch, ServoCommandBatch

        if msgtype.endswith("EncoderSampleBatch"):
            b = deserialize_message(batch, EncoderSampleBatch)
            for i, stamp in enumerate(b.stamp_ns):
                m = EncoderSample()
                m.header.frame_id, m.counts_per_rev = b.header.frame_id, b.counts_per_rev
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                m.hardware_stamp_ns, m.sequence = b.hardware_stamp_ns[i], b.sequence[i]
                m.counts_drive, m.counts_driven = b.counts_drive[i], b.counts_driven[i]
                m.drive_angle_rad, m.driven_angle_rad = b.drive_angle_rad[i], b.driven_angle_rad[i]
                yield stamp, serialize_message(m)
        else:
            b = deserialize_message(batch, ServoCommandBatch)
            for i, stamp in enumerate(b.stamp_ns):
                m = ServoCommand()
                m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
                m.torque_nm, m.unsaturated_torque_nm = b.torque_nm[i], b.unsaturated_torque_nm[i]
                m.tracking_error_rad, m.saturated, m.state = b.tracking_error_rad[i], b.saturated[i], b.state[i]
                m.fault_reason = b.fault_reason if m.state == ServoCommand.STATE_FAULT else ""
                m.encoder_sequence = b.encoder_sequence[i]
                yield stamp, serialize_message(m)

    with BagWriter(out) as w:
        cids = {}
        for name, info in reader.topics.items():
            topic, msgtype = renamed.get(name, (name, info.msgtype))
            offered = qos(info)
            if name in renamed:  # the per-sample publishers offered a history of stream_depth (20000) samples
                offered = [dict(q, depth=20000) for q in offered]  # (the player's history follows it)
            cids[name] = w.add_topic(topic, msgtype, qos=offered)
        for m in reader.raw_messages():
            if m.topic in renamed:
                for stamp, data in samples(m.msgtype, m.data):
                    w.write(cids[m.topic], max(stamp, 0), data, m.publish_time_ns)
            else:
                w.write(cids[m.topic], m.log_time_ns, m.data, m.publish_time_ns, m.sequence)
    return out


@pytest.fixture(scope="module")
def per_sample_bag(sweep):
    return _per_sample_copy(sweep["bag"], sweep["out"] / "bag_per_sample")


def test_a_per_sample_bag_gives_the_same_offline_results(sweep, per_sample_bag):
    from gear_rattle_analysis.bag.reader import BagReader
    from gear_rattle_analysis.inputs import runs_from_bag
    from gear_rattle_nodes.demo import analyse_bag

    old = BagReader(per_sample_bag)
    assert {"/encoder/sample", "/servo/command"} <= set(old.topics)
    assert not {"/encoder/samples", "/servo/commands"} & set(old.topics)
    res = analyse_bag(per_sample_bag, sweep["rig"].rig.backlash_rad)
    assert repr(res["rows"]) == repr(sweep["analysis"]["rows"])  # (repr: NaN where nothing was predicted)
    for run_id, (fit, periods) in sweep["analysis"]["offline"].items():
        fit2, periods2 = res["offline"][run_id]
        assert fit2 == fit and periods2 == periods
    a, b = runs_from_bag(sweep["bag"]), runs_from_bag(per_sample_bag)
    assert [r.id for r in a.runs] == [r.id for r in b.runs] and a.runs
    for ra, rb in zip(a.runs, b.runs):
        for f in ("time_s", "drive_angle_rad", "driven_angle_rad"):
            assert np.array_equal(getattr(ra, f), getattr(rb, f)), (ra.id, f)
    enc_a, enc_b = BagReader(sweep["bag"]).encoder_samples(), old.encoder_samples()
    ia, ib = np.argsort(enc_a["stamp_ns"], kind="stable"), np.argsort(enc_b["stamp_ns"], kind="stable")
    for key in ("stamp_ns", "sequence", "hardware_stamp_ns", "drive_angle_rad", "driven_angle_rad"):
        assert np.array_equal(enc_a[key][ia], enc_b[key][ib]), key


@pytest.mark.parametrize("form", ["batched", "per_sample"])
def test_replay_through_player_into_fresh_analyser(sweep, per_sample_bag, form, tmp_path, it_domains):
    from gear_rattle_msgs.msg import DisconnectionMeasurement

    bag, stream = (sweep["bag"], "/encoder/samples") if form == "batched" else (per_sample_bag, "/encoder/sample")

    domain = it_domains()
    analyser = support.start_module(
        "gear_rattle_nodes.analyser", [], domain, tmp_path / "analyser.log",
        {"analyser": {"rig_file": str(support.SEED_RIG), "use_sim_time": False, "stream_depth": 50000}}, ["analyser"],
    )
    try:
        with support.ros_context(domain) as ctx:
            listener = support.Listener(ctx, {"/analysis/measurement": (DisconnectionMeasurement,
                                                                        support.reliable_qos(5000))})
            try:
                import time

                from gear_rattle_analysis.bag.reader import BagReader

                time.sleep(3.0)  # the fresh analyser starts and discovers
                # the plan's span (and 3 s): the graph runs on, idle, until the predictor is done, which on a
                # loaded machine left 370 s of bag, longer to replay at 1.5x than the timeout
                plan_end_s = (sweep["analysis"]["plan"].end_time_ns - BagReader(bag).start_ns) * 1e-9
                player = support.start_module(
                    "gear_rattle_nodes.player",
                    [str(bag), "--rate", "1.5", "--no-clock", "--topics", "/forcing/plan", stream, "--delay-s", "1.5",
                     "--duration-s", f"{plan_end_s + 3.0:.3f}"],
                    domain, tmp_path / "player.log",
                )
                n_expected = sum(len(v) for v in sweep["measurements"].values())
                rc = player.wait(timeout=240)
                assert rc == 0, support.tail(tmp_path / "player.log")
                assert listener.wait_for(lambda m: len(m["/analysis/measurement"]) >= n_expected, 30.0), (
                    support.tail(tmp_path / "analyser.log"))
                replayed = {(m.run_id, m.period_index): m.amplitude_rad for m in listener.msgs["/analysis/measurement"]}
            finally:
                listener.close()
    finally:
        support.stop_process(analyser)
    live = {(m.run_id, m.period_index): m.amplitude_rad for v in sweep["measurements"].values() for m in v}
    assert set(replayed) == set(live)
    for key, amp in live.items():
        assert replayed[key] == pytest.approx(amp, abs=1e-12)


def test_effects_off_measurement_agrees_with_the_predictor(sweep):
    rows = sweep["analysis"]["rows"]
    assert rows
    for r in rows:
        meas, pred = r["mean_amplitude_rad"], r["predicted_amplitude_rad"]
        print(f"{r['run_id']}: phase_rel {r['phase_rel_rad']:.3f}: measured {meas:.4e} rad over {r['n_periods']} "
              f"periods, predicted {pred:.4e} rad")
        assert math.isfinite(meas) and math.isfinite(pred)
        assert abs(meas - pred) <= PREDICTION_TOL_REL * pred + PREDICTION_TOL_ABS_RAD
