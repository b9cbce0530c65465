"""``./rattle sweep``: run an amplitude x phase sweep on a running graph (RunSweep action client).

By default the sweep is also recorded: a recorder process (``gear_rattle_nodes.recorder``) is
started for the suite topics before the goal is sent and stopped (bag closed) after the result.
While it runs, the action feedback is shown as a progress line, and at the end of every run the
live measured mean disconnection amplitude is printed beside the predictor's value.

A dead graph (the action server gone from the graph, or no feedback for ``--dead-after-s``) ends
the client with one line and status 3; Ctrl-C (SIGTERM, SIGHUP) cancels the goal and exits with one
line and status 130.

Example::

    ./rattle launch gear_rattle_nodes/config/sim_rig.yaml &      # the graph
    ./rattle sweep --eps 0.40 0.43 0.46 --phases 0 1.5708 3.1416 4.7124 --forcing-s 20 -o bags/my_sweep
"""

from __future__ import annotations

import argparse
import datetime
import math
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from gear_rattle_analysis import topics as suite_topics

__all__ = ["SweepClient", "SweepInterrupted", "GraphGone", "RECORDED_TOPICS", "start_recorder", "stop_recorder", "main",
           "EXIT_GRAPH_GONE", "EXIT_INTERRUPTED"]

EXIT_GRAPH_GONE = 3
EXIT_INTERRUPTED = 130

RECORDED_TOPICS = tuple(t.name for t in suite_topics.SUITE_TOPICS)
ACTION = suite_topics.RUN_SWEEP_ACTION


def start_recorder(bag: Path, use_sim_time: bool = True, env: dict | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "gear_rattle_nodes.recorder", "-o", str(bag), "--qos-depth", "20000",
           "--topics", *RECORDED_TOPICS]
    if use_sim_time:
        cmd.append("--use-sim-time")
    return subprocess.Popen(cmd, env=env, start_new_session=True)


def stop_recorder(proc: subprocess.Popen, timeout_s: float = 20.0) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait()


class SweepInterrupted(Exception):
    """The user stopped the sweep (Ctrl-C, SIGTERM, SIGHUP); raised by the client's own loops."""


class GraphGone(RuntimeError):
    """The graph running the sweep is gone: the action server left the graph or fell silent
    (raised inside :meth:`SweepClient.run`, which ends with ``gone_reason`` set)."""


#: before its first feedback the generator may wait this long for /clock (its ``clock_wait_s``)
FIRST_FEEDBACK_GRACE_S = 5.0


class SweepClient:
    """A small node: the RunSweep action client plus the live measurement / prediction listener.

    Its loops spin the node's executor in steps of 50 ms and check, at each step, whether a stop
    was requested (:meth:`request_stop`, from a signal handler: raises :class:`SweepInterrupted`)
    and, while a goal runs, whether the graph is still there (:class:`GraphGone`): the action
    server gone from the graph for ``dead_after_s``, no answer to the goal for ``dead_after_s``, or
    no feedback for ``dead_after_s`` (plus :data:`FIRST_FEEDBACK_GRACE_S` before the first one; the
    generator sends feedback at 4 Hz).
    """

    def __init__(self, node_name: str = "rattle_sweep", context=None, dead_after_s: float = 3.0) -> None:
        import rclpy
        from rclpy.action import ActionClient
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from gear_rattle_msgs.action import RunSweep
        from gear_rattle_msgs.msg import DisconnectionMeasurement, Prediction

        self.rclpy = rclpy
        self.RunSweep = RunSweep
        self.context = context
        self.dead_after_s = float(dead_after_s)
        self.node = rclpy.create_node(node_name, context=context)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.client = ActionClient(self.node, RunSweep, ACTION)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.measurements: dict[str, list] = defaultdict(list)
        self.predictions: dict[str, object] = {}
        self.node.create_subscription(DisconnectionMeasurement, suite_topics.ANALYSIS_MEASUREMENT.name,
                                      lambda m: self.measurements[m.run_id].append(m), qos)
        self.node.create_subscription(Prediction, suite_topics.ANALYSIS_PREDICTION.name,
                                      lambda m: self.predictions.__setitem__(m.run_id, m), qos)
        self.feedback = None
        self.goal_handle = None  # the accepted goal while it runs
        self.stop_requests = 0
        self.gone_reason = ""  # why the last run ended without a result on a dead graph ("" otherwise)
        self._last_feedback_mono: float | None = None

    def request_stop(self) -> None:
        """Ask the client's loops to stop (safe from a signal handler: sets a counter only)."""
        self.stop_requests += 1

    def _spin_once(self, timeout_s: float = 0.05) -> None:
        if self.stop_requests:
            raise SweepInterrupted()
        self.executor.spin_once(timeout_sec=timeout_s)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._spin_once(min(0.05, max(end - time.monotonic(), 0.0)))

    def wait_for_server(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.stop_requests:
                raise SweepInterrupted()
            if self.client.wait_for_server(timeout_sec=0.2):
                return True
            self._spin_once()
        return False

    def _check_graph(self, state: dict) -> None:
        """Raise :class:`GraphGone` when the action server is gone or silent (see the class docstring)."""
        now = time.monotonic()
        if self.client.server_is_ready():
            state["server_seen"] = now
        elif now - state["server_seen"] > self.dead_after_s:
            raise GraphGone(f"the action server {ACTION} left the graph {now - state['server_seen']:.1f} s ago")
        if state["accepted"] is None:  # the goal's answer (the generator accepts at once)
            if now - state["sent"] > self.dead_after_s:
                raise GraphGone(f"no answer to the goal from {ACTION} for {now - state['sent']:.1f} s")
            return
        if self._last_feedback_mono is None:
            limit, since = self.dead_after_s + FIRST_FEEDBACK_GRACE_S, state["accepted"]
        else:
            limit, since = self.dead_after_s, self._last_feedback_mono
        if now - since > limit:
            raise GraphGone(f"no feedback from {ACTION} for {now - since:.1f} s")

    def run(self, eps, phases, rotation_hz, baseline_s, ramp_s, forcing_s, prefix="", timeout_s=3600.0,
            progress=None, transient_periods: int = 3):
        """Send the goal, spin until the result; returns (accepted, result).

        A result of None: timed out (the goal is cancelled), or the graph is gone (then
        :attr:`gone_reason` says why; the action server left the graph or sent no feedback for
        ``dead_after_s``).

        Raises
        ------
        SweepInterrupted
            A stop was requested (the goal, if accepted, is in :attr:`goal_handle`: cancel it).
        """
        goal = self.RunSweep.Goal()
        goal.eps_values_rad = [float(e) for e in eps]
        goal.phase_values_rad = [float(p) for p in phases]
        goal.rotation_hz, goal.baseline_s, goal.ramp_s, goal.forcing_s = rotation_hz, baseline_s, ramp_s, forcing_s
        goal.run_prefix = prefix

        def on_feedback(fb):
            self.feedback = fb.feedback
            self._last_feedback_mono = time.monotonic()
            if progress is not None:
                progress(fb.feedback, self)

        state = {"server_seen": time.monotonic(), "sent": time.monotonic(), "accepted": None}
        self.gone_reason = ""
        self._last_feedback_mono = None
        fut = self.client.send_goal_async(goal, feedback_callback=on_feedback)
        end = time.monotonic() + timeout_s
        try:
            while not fut.done() and time.monotonic() < end:
                self._spin_once()
                self._check_graph(state)
            handle = fut.result() if fut.done() else None
            if handle is None or not handle.accepted:
                return False, None
            self.goal_handle = handle
            state["accepted"] = time.monotonic()
            rfut = handle.get_result_async()
            while not rfut.done() and time.monotonic() < end:
                self._spin_once()
                self._check_graph(state)
        except GraphGone as exc:
            self.gone_reason = str(exc)
            self.goal_handle = None
            return state["accepted"] is not None, None
        if not rfut.done():
            self.cancel_goal()
            return True, None
        self.goal_handle = None
        return True, rfut.result().result

    def cancel_goal(self, timeout_s: float = 3.0) -> bool:
        """Cancel the running goal; True when the action server accepted the cancel within ``timeout_s``.

        Spins without looking at stop requests (a second Ctrl-C ends the wait only through its
        count: two or more requests return at once).
        """
        handle, self.goal_handle = self.goal_handle, None
        if handle is None:
            return False
        fut = handle.cancel_goal_async()
        end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < end and self.stop_requests < 2:
            self.executor.spin_once(timeout_sec=0.05)
        return bool(fut.done() and fut.result() is not None and fut.result().goals_canceling)

    def summary(self, transient_periods: int = 3) -> list[tuple[str, float, float, int, float]]:
        """(run id, eps, phase_rel, n steady periods, mean measured, predicted) per run seen."""
        rows = []
        for run_id, ms in self.measurements.items():
            steady = [m.amplitude_rad for m in ms if m.period_index >= transient_periods]
            mean = sum(steady) / len(steady) if steady else math.nan
            p = self.predictions.get(run_id)
            rows.append((run_id, ms[0].eps_rad, ms[0].phase_rel_rad, len(steady), mean,
                         p.predicted_amplitude_rad if p is not None else math.nan))
        return rows

    def close(self) -> None:
        self.client.destroy()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def progress_printer(stream=sys.stdout):
    state = {"last": None, "t": 0.0}

    def show(fb, client) -> None:
        key = (fb.run_index, fb.segment)
        now = time.monotonic()
        if key == state["last"] and now - state["t"] < 2.0:
            return
        state["last"], state["t"] = key, now
        bar = "#" * int(30 * fb.fraction_done)
        n_meas = sum(len(v) for v in client.measurements.values())
        stream.write(
            f"[sweep] [{bar:<30}] {100 * fb.fraction_done:5.1f}%  run {fb.run_index + 1}/{fb.runs_total} "
            f"eps {fb.eps_rad:.3f} phi {fb.phase_rad:.3f} {fb.segment:<8}  {n_meas} periods measured, "
            f"{len(client.predictions)} predictions\n"
        )
        stream.flush()

    return show


def parse_args(argv):
    p = argparse.ArgumentParser(prog="rattle sweep", description=__doc__.splitlines()[0])
    p.add_argument("--eps", type=float, nargs="+", default=[], help="forcing amplitudes [rad] (default: node parameter)")
    p.add_argument("--phases", type=float, nargs="+", default=[], help="forcing phases [rad] (default: node parameter)")
    p.add_argument("--rotation-hz", type=float, default=0.0, help="0: node parameter")
    p.add_argument("--baseline-s", type=float, default=0.0, help="0: node parameter")
    p.add_argument("--ramp-s", type=float, default=0.0, help="0: node parameter")
    p.add_argument("--forcing-s", type=float, default=0.0, help="0: node parameter")
    p.add_argument("--prefix", default="", help="run id prefix")
    p.add_argument("-o", "--output", default=None, help="bag to record (default bags/sweep_<UTC time>)")
    p.add_argument("--no-record", action="store_true", help="do not start a recorder")
    p.add_argument("--wall-clock", action="store_true", help="record with wall-clock stamps (graph not on sim time)")
    p.add_argument("--server-timeout-s", type=float, default=30.0)
    p.add_argument("--timeout-s", type=float, default=7200.0)
    p.add_argument("--dead-after-s", type=float, default=3.0,
                   help="the graph counts as gone when the action server left it, or sent no feedback, this long [s]")
    return p.parse_args(argv)


def _sweep(args, client: SweepClient, recording: dict) -> int:
    """The sweep itself (``recording`` receives the recorder process and the bag path)."""
    if not client.wait_for_server(args.server_timeout_s):
        print(f"rattle sweep: no action server {ACTION} (is the graph running? ./rattle launch ...)",
              file=sys.stderr)
        return 2
    if not args.no_record:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
        bag = Path(args.output or f"bags/sweep_{stamp}")
        bag.parent.mkdir(parents=True, exist_ok=True)
        recording["bag"] = bag
        recording["proc"] = start_recorder(bag, use_sim_time=not args.wall_clock)
        client.spin_for(2.5)  # the recorder discovers the topics (polls the graph every 0.5 s)
    accepted, result = client.run(args.eps, args.phases, args.rotation_hz, args.baseline_s, args.ramp_s,
                                  args.forcing_s, args.prefix, args.timeout_s, progress_printer())
    if client.gone_reason:
        print(f"rattle sweep: the graph is gone ({client.gone_reason}): the sweep did not finish", file=sys.stderr)
        return EXIT_GRAPH_GONE
    if not accepted:
        print("rattle sweep: goal not accepted", file=sys.stderr)
        return 1
    if result is None:
        print("rattle sweep: timed out; goal cancelled", file=sys.stderr)
        return 1
    client.spin_for(1.0)
    print(f"[sweep] result: success={result.success} runs={result.runs_completed}: {result.message}")
    for run_id, eps, phase_rel, n, mean, pred in client.summary():
        print(f"[sweep]   {run_id}: eps {eps:.3f} phase_rel {phase_rel:.3f}: measured {mean:.4e} rad "
              f"({n} periods), predicted {pred:.4e} rad")
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    """``./rattle sweep``: 0 done, 1 failed or not accepted, 2 no graph, 3 the graph died, 130 stopped by the user."""
    args = parse_args(argv)
    for name in ("dead_after_s", "server_timeout_s", "timeout_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            print(f"rattle sweep: --{name.replace('_', '-')} must be a finite number > 0, got {value}", file=sys.stderr)
            return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # our handler: a stop is a cancel, not a traceback
    client = SweepClient(dead_after_s=args.dead_after_s)
    signals = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    seen: list[int] = []

    def on_signal(signum, _frame) -> None:
        seen.append(signum)
        client.request_stop()

    previous = {signum: signal.signal(signum, on_signal) for signum in signals}
    recording: dict = {}
    try:
        return _sweep(args, client, recording)
    except SweepInterrupted:
        what = "Ctrl-C" if seen and seen[0] == signal.SIGINT else signal.Signals(seen[0]).name if seen else "stop"
        if client.goal_handle is None:
            print(f"rattle sweep: stopped ({what}) before a sweep was running", file=sys.stderr)
        elif client.cancel_goal():
            print(f"rattle sweep: stopped ({what}): sweep cancelled (the current run ramps down, the drive spins "
                  "down)", file=sys.stderr)
        else:
            print(f"rattle sweep: stopped ({what}): the cancel of the sweep was NOT confirmed by {ACTION}",
                  file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        rec, bag = recording.get("proc"), recording.get("bag")
        if rec is not None:
            rc = stop_recorder(rec)
            print(f"[sweep] bag: {bag} (recorder exit {rc})")
        client.close()
        rclpy.try_shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


if __name__ == "__main__":
    sys.exit(main())
