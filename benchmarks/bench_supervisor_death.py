"""Benchmark: from SIGKILL of the launcher to a stopped motor at the rig controller.

    ./rattle exec python benchmarks/bench_supervisor_death.py [--repeats 3] [--modes realtime lockstep]
        [--domain-id 58] [--settle-s 0.5]

Per repetition and clock mode: the simulated rig controller runs outside the launcher (as a real
rig's does) behind a UDP wire tap (``tests/integration/wire_tap.py``), the launcher (servo process +
forcing generator, ``tests/integration/supervised_graph.yaml``) is its own process; a forcing run is
requested and, once the servo drives the motor and ``--settle-s`` later, the launcher gets SIGKILL.
The children get SIGTERM through ``PR_SET_PDEATHSIG`` and the servo reads EOF on its liveness
pipe.  Measured from the ``kill`` (monotonic clock; the tap stamps datagrams on arrival):

* ``stop_cmd_ms``: the servo's first zero-torque, motor-disabled command on the wire;
* ``ctl_stopped_ms``: the controller's first datagram (sample or STATUS) reporting the motor disabled
  with 0 N m applied, and whether that report carries its watchdog latch (``by_watchdog``: then the
  controller stopped the motor, not the servo; its real-time watchdog here is 200 ms);
* ``all_gone_ms``: the last node process gone (psutil, polled every 10 ms), and each process's time.

The graph is started afresh per repetition.  Loopback only; ``ROS_DOMAIN_ID`` = ``--domain-id``.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "integration"))

import psutil  # noqa: E402
from supervised_rig import SupervisedRig, stop_report  # noqa: E402


def _gone(proc: psutil.Process) -> bool:
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _wait_gone(procs: list[psutil.Process], t0_ns: int, timeout_s: float) -> dict[int, float]:
    """PID -> ms after ``t0_ns`` when the process was seen gone (polled every 10 ms)."""
    out: dict[int, float] = {}
    end = time.monotonic() + timeout_s
    while len(out) < len(procs) and time.monotonic() < end:
        for proc in procs:
            if proc.pid not in out and _gone(proc):
                out[proc.pid] = (time.monotonic_ns() - t0_ns) / 1e6
        time.sleep(0.01)
    return out


def one_trial(mode: str, domain_id: int, settle_s: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-supervisor-") as tmp:
        rig = SupervisedRig(mode, domain_id, Path(tmp))
        try:
            rig.start()
            rig.request_run()
            if not rig.wait_driving():
                raise RuntimeError(f"{mode}: the servo never drove the motor")
            names = {p.pid: next((a.rsplit(".", 1)[-1] for a in p.cmdline() if a.startswith("gear_rattle_nodes.")), "?")
                     for p in rig.children}
            time.sleep(settle_s)
            t_kill = rig.signal_launcher(signal.SIGKILL)
            per_process = _wait_gone(rig.children, t_kill, 30.0)
            alive = [p for p in rig.children if p.pid not in per_process]
            per_process = {names[pid]: ms for pid, ms in per_process.items()}
            time.sleep(0.3)
            records = rig.tap.snapshot()
        finally:
            rig.close()
    report = stop_report(records, t_kill)
    stop_cmds = [r for r in records if r.is_command and r.t_ns >= t_kill and not r.msg.enable]
    return {
        "mode": mode,
        "stop_cmd_ms": (stop_cmds[0].t_ns - t_kill) / 1e6 if stop_cmds else float("nan"),
        "ctl_stopped_ms": (report.first_stopped.t_ns - t_kill) / 1e6 if report.first_stopped else float("nan"),
        "by_watchdog": report.stopped_by_watchdog(),
        "ends_stopped": report.ends_stopped,
        "all_gone_ms": max(per_process.values()) if per_process and not alive else float("nan"),
        "alive": len(alive),
        "per_process_ms": per_process,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--modes", nargs="+", default=["realtime", "lockstep"], choices=["realtime", "lockstep"])
    p.add_argument("--domain-id", type=int, default=58)
    p.add_argument("--settle-s", type=float, default=0.5, help="driving time before the kill [s]")
    args = p.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'mode':<9} {'trial':>5} {'stop cmd ms':>12} {'ctl stopped ms':>15} {'by watchdog':>12} "
          f"{'ends stopped':>13} {'all gone ms':>12} {'alive':>6}  each process gone [ms]")
    rows = []
    for mode in args.modes:
        for k in range(args.repeats):
            r = one_trial(mode, args.domain_id, args.settle_s)
            rows.append(r)
            print(f"{mode:<9} {k:>5} {r['stop_cmd_ms']:>12.2f} {r['ctl_stopped_ms']:>15.2f} {r['by_watchdog']!s:>12} "
                  f"{r['ends_stopped']!s:>13} {r['all_gone_ms']:>12.1f} {r['alive']:>6}  "
                  + ", ".join(f"{n} {t:.0f}" for n, t in sorted(r["per_process_ms"].items())), flush=True)
    print()
    for mode in args.modes:
        sel = [r for r in rows if r["mode"] == mode]
        z = [r["ctl_stopped_ms"] for r in sel]
        g = [r["all_gone_ms"] for r in sel]
        print(f"{mode}: SIGKILL of the launcher -> motor disabled, 0 N m at the controller: median {statistics.median(z):.2f} "
              f"ms, max {max(z):.2f} ms; all node processes gone: median {statistics.median(g):.0f} ms, max {max(g):.0f} ms; "
              f"stopped by the controller's watchdog in {sum(r['by_watchdog'] for r in sel)} of {len(sel)}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
