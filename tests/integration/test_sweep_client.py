"""``./rattle sweep`` on a graph that dies, and stopped with Ctrl-C.

The sweep client runs as its own process (``python -m gear_rattle_nodes.sweep --no-record``)
against the minimal graph (simulated rig in lockstep, servo, forcing generator). Once its progress
line shows the sweep running:

* the graph goes: the forcing generator killed (SIGKILL: its action server stays in the DDS graph
  until its lease ends, but its feedback stops) or the whole graph stopped in order (the action
  server leaves the graph). The client exits with status 3 and one line saying the graph is gone,
  long before its two-hour default timeout;
* Ctrl-C (SIGINT to the client): the goal is cancelled (the generator confirms it), status 130,
  one line, no traceback.

The bound on the client's exit only catches a hang; how fast it notices is printed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import it_support as support
import pytest

pytestmark = pytest.mark.ros

HANG_CATCHER_S = 60.0
DEAD_AFTER_S = 3.0


class SweepProcess:
    def __init__(self, domain: int) -> None:
        cmd = [sys.executable, "-m", "gear_rattle_nodes.sweep", "--no-record", "--eps", "0.43", "--phases", "0",
               "--baseline-s", "60", "--ramp-s", "2", "--forcing-s", "60", "--dead-after-s", str(DEAD_AFTER_S)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=support.ros_env(domain), start_new_session=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(s, b), daemon=True)
                         for s, b in ((self.proc.stdout, self.out), (self.proc.stderr, self.err))]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, buf: list[str]) -> None:
        for line in stream:
            buf.append(line.rstrip("\n"))

    def wait_running(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and self.proc.poll() is None:
            if any(line.startswith("[sweep] [") for line in self.out):
                return True
            time.sleep(0.05)
        return False

    def wait(self, timeout_s: float) -> int:
        rc = self.proc.wait(timeout=timeout_s)
        for t in self._threads:
            t.join(timeout=5.0)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def report(self) -> str:
        return "stdout:\n" + "\n".join(self.out[-20:]) + "\nstderr:\n" + "\n".join(self.err[-20:])


def _one_line(sweep: SweepProcess) -> str:
    text = "\n".join(sweep.out + sweep.err)
    assert "Traceback" not in text, sweep.report()
    lines = [line for line in sweep.err if line.startswith("rattle sweep:")]
    assert len(lines) == 1, sweep.report()
    return lines[0]


@contextmanager
def _graph_with_a_running_sweep(tmp_path, it_domains):
    """(graph, sweep client process) once the client's progress line shows the sweep running."""
    domain = it_domains()
    run = support.GraphRun(support.MINIMAL_CONFIG, {}, domain, tmp_path / "launch.log").start()
    sweep = None
    try:
        run.wait_started()
        sweep = SweepProcess(domain)
        assert sweep.wait_running(90.0), sweep.report() + support.tail(run.log_path)
        yield run, sweep
    finally:
        if sweep is not None:
            sweep.kill()
        run.close()


@pytest.mark.parametrize("how", ["forcing_killed", "graph_stopped"])
def test_the_sweep_client_leaves_a_dead_graph_with_one_line(how, tmp_path, it_domains):
    with _graph_with_a_running_sweep(tmp_path, it_domains) as (run, sweep):
        t0 = time.monotonic()
        if how == "forcing_killed":
            os.kill(run.child("forcing").popen.pid, signal.SIGKILL)
        else:
            run.stop(60.0)
        rc = sweep.wait(HANG_CATCHER_S)
        print(f"{how}: the sweep client exited {time.monotonic() - t0:.1f} s after the graph went")
    assert rc == 3, sweep.report()
    line = _one_line(sweep)
    assert line.startswith("rattle sweep: the graph is gone (") and "the sweep did not finish" in line


def test_ctrl_c_cancels_the_sweep_and_exits_with_one_line(tmp_path, it_domains):
    with _graph_with_a_running_sweep(tmp_path, it_domains) as (run, sweep):
        sweep.proc.send_signal(signal.SIGINT)
        rc = sweep.wait(HANG_CATCHER_S)
        time.sleep(0.5)
        log = run.log_text()
    assert rc == 130, sweep.report()
    assert _one_line(sweep) == ("rattle sweep: stopped (Ctrl-C): sweep cancelled (the current run ramps down, the drive "
                                "spins down)")
    assert log.count("plan plan1:") >= 2, log[-3000:]  # the generator re-planned: the cancelled plan went out
