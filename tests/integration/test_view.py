"""The view live: a short lockstep sweep on the simulated rig with the view process, watched by a
Foxglove protocol client (``websockets``, loopback) subscribed to every channel.

The graph is ``config/sim_rig.yaml`` without the recorder and the predictor (rig, servo process,
forcing generator, analyser, view; the lockstep flow gate off as there is no recorder). The client
receives the advertised channels with their ros2msg schemas, decodes the forwarded CDR with those
schemas, and the derived per-period amplitudes equal the analyser's ``/analysis/measurement``.
"""

from __future__ import annotations

import asyncio
import socket
import sys
import threading
from pathlib import Path

import it_support as support
import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "nodes"))
import view_client as vc  # noqa: E402

pytestmark = pytest.mark.ros

EPS, PHASES = [0.43], [0.5]
BASELINE_S, RAMP_S, FORCING_S = 3.0, 1.0, 6.0


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _view_graph(directory: Path) -> Path:
    data = yaml.safe_load(support.SIM_CONFIG.read_text(encoding="utf-8"))
    data["processes"] = [p for p in data["processes"] if p["name"] not in ("recorder", "predictor")]
    data["view"]["enabled"] = True
    # the view forwards best effort and the server drops a slow client's oldest messages: in lockstep
    # the graph outruns both, so here every message of the sweep is buffered for the client
    data["view"]["message_backlog"] = 100_000
    path = directory / "view_graph.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


class _ClientThread:
    """The Foxglove client in its own thread and event loop, until stopped."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.stop = threading.Event()
        self.session: vc.Session | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        async def go():
            for _ in range(120):  # the view process starts with the graph
                try:
                    client = await vc.Client(self.port).__aenter__()
                    break
                except OSError:
                    await asyncio.sleep(0.5)
            else:
                raise RuntimeError(f"no view on port {self.port}")
            try:
                self.session = client.session
                while not self.stop.is_set():
                    await client.run_for(0.5)
            finally:
                await client.__aexit__()

        try:
            asyncio.run(go())
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def close(self) -> vc.Session:
        self.stop.set()
        self.thread.join(timeout=30)
        assert self.error is None, repr(self.error)
        return self.session


@pytest.fixture(scope="module")
def live(tmp_path_factory, it_domains):
    from gear_rattle_nodes.demo import client_sees_observers
    from gear_rattle_nodes.sweep import SweepClient

    out = tmp_path_factory.mktemp("view_live")
    domain = it_domains()
    port = _free_tcp_port()
    # observer_nice 0: at the shipped 5, a view starved by a loaded machine during the fast lockstep sweep
    # can be left with only the last 200 batches of each stream (its best-effort depth), all from after it
    run = support.GraphRun(_view_graph(out), {"view_port": str(port), "flow_control_topic": "", "observer_nice": "0",
                                              "baseline_s": str(BASELINE_S), "ramp_s": str(RAMP_S),
                                              "forcing_s": str(FORCING_S)}, domain, out / "launch.log").start()
    watcher = _ClientThread(port)
    with support.ros_context(domain) as ctx:
        client = SweepClient("it_view_sweep", context=ctx)
        try:
            assert client.wait_for_server(90.0), support.tail(run.log_path)
            for _ in range(300):  # the Foxglove client is connected and subscribed
                if watcher.session is not None and "/encoder/samples" in watcher.session.topics():
                    break
                client.spin_for(0.2)
            for _ in range(300):
                if client_sees_observers(client.node, n=2):  # the analyser and the view on the 1 kHz stream
                    break
                client.spin_for(0.2)
            client.spin_for(1.0)
            accepted, result = client.run(EPS, PHASES, 1.0, BASELINE_S, RAMP_S, FORCING_S, "", 600.0)
            assert accepted and result.success, support.tail(run.log_path)
            client.spin_for(2.0)
            measurements = {k: list(v) for k, v in client.measurements.items()}
        finally:
            client.close()
    session = watcher.close()
    rc = run.stop()
    run.close()
    return {"session": session, "measurements": measurements, "rc": rc, "log": run.log_path}


def test_the_graph_with_the_view_stops_cleanly(live):
    assert live["rc"] == 0, support.tail(live["log"])
    assert "[view] forwarded" in live["log"].read_text()


def test_the_suites_topics_are_advertised_with_their_ros2msg_schemas(live):
    from gear_rattle_analysis import topics
    from gear_rattle_analysis.bag.writer import TypeRegistry

    channels = live["session"].topics()
    reg = TypeRegistry()
    for topic in (topics.ENCODER_SAMPLES, topics.SERVO_COMMANDS, topics.ANALYSIS_MEASUREMENT, topics.FORCING_PLAN,
                  topics.SERVO_STATUS):
        ch = channels[topic.name]
        assert (ch["encoding"], ch["schemaEncoding"], ch["schemaName"]) == ("cdr", "ros2msg", topic.msgtype)
        assert ch["schema"] == reg.definition(topic.msgtype)
    assert live["session"].server_info["capabilities"] == ["time"]


def _decode(session: vc.Session, topic: str) -> list:
    """Decode a forwarded topic's CDR with the schema the server advertised (not the installed one)."""
    from rosbags.typesys import Stores, get_typestore

    from gear_rattle_analysis.bag.writer import TypeRegistry

    ch = session.topics()[topic]
    reg = TypeRegistry(get_typestore(Stores.EMPTY), prefixes=[])
    reg.register_schema(ch["schemaName"], ch["schemaEncoding"], ch["schema"])
    return [reg.typestore.deserialize_cdr(d, ch["schemaName"]) for _, d in session.messages.get(topic, [])]


def test_the_forwarded_streams_decode_to_the_sweeps_samples(live):
    batches = _decode(live["session"], "/encoder/samples")
    assert len(batches) > 50, live["session"].status  # the server's status messages say why a channel is silent
    seq = np.concatenate([b.sequence for b in batches]).astype(np.int64)
    assert np.all(np.diff(seq) > 0)  # in order (best effort: a batch may be missing, none repeated)
    commands = _decode(live["session"], "/servo/commands")
    states = sorted({int(s) for c in commands for s in c.state})
    assert commands and max(states) >= 1, (len(commands), states, len(batches))  # the servo ran


def test_the_derived_periods_equal_the_analysers_measurements(live):
    session = live["session"]
    forwarded = [(m.run_id, m.period_index, m.amplitude_rad) for m in _decode(session, "/analysis/measurement")]
    derived = [(p["run_id"], p["period_index"], p["measured_amplitude_rad"]) for p in session.json_messages("/view/periods")]
    analyser = [(rid, m.period_index, m.amplitude_rad) for rid, ms in live["measurements"].items() for m in ms]
    assert len(analyser) >= FORCING_S - 2
    assert sorted(derived) == sorted(analyser) == sorted(forwarded)
    runs = session.json_messages("/view/runs")[-1]["runs"]
    (rid,) = live["measurements"]
    steady = [a for r, k, a in analyser if r == rid and k >= 3]
    assert runs[0]["run_id"] == rid and runs[0]["measured_mean_rad"] == pytest.approx(np.mean(steady), rel=1e-12)


def test_the_dte_trace_the_map_and_the_status_are_live(live):
    session = live["session"]
    traces = session.json_messages("/view/dte")
    assert traces and traces[-1]["run_id"] == next(iter(live["measurements"]))
    last = traces[-1]
    assert len(last["drive_angle_rad"]) == len(last["dte_rad"]) > 100
    assert all(0.0 <= a < 2 * np.pi for a in last["drive_angle_rad"])
    assert "/view/map" in session.messages
    nodes = {n["node"] for n in session.json_messages("/view/status")[-1]["nodes"]}
    assert {"encoder_bridge", "pd_servo"} <= nodes, nodes
