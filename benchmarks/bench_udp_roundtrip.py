"""Benchmark of the GRIO hardware path: codec cost, lockstep round trip, realtime timing, /clock cost.

Runs the simulated controller as a child process on loopback, exactly as the integration tests do,
and prints one JSON object (also written to ``--out`` if given)::

    PYTHONPATH=gear_rattle_nodes:analysis/src .venv/bin/python benchmarks/bench_udp_roundtrip.py \\
        [--steps 3000] [--realtime-s 2] [--clock] [--out out/bench_udp.json]

* ``codec``: ``encode`` / ``decode`` / ``UdpRigDriver.handle_datagram`` per datagram [us];
* ``lockstep``: PC-side round trip per step (write command -> next sample read) [us], percentiles;
* ``lockstep_clock`` (``--clock``): the same with ``--publish-clock --clock-every 1`` and the
  controller's own measure of each ``/clock`` publish;
* ``realtime``: samples received per wall second, loop delay in periods (sequence minus the
  sequence the applied command answered), and the controller's deadline lateness.

Set ``ROS_DOMAIN_ID`` (20-29 for this helper's runs) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
before running with ``--clock``; the script sets LOCALHOST itself if it is unset.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

from gear_rattle_nodes.hardware import UdpRigDriver
from gear_rattle_nodes.hardware.keyfile import create_temporary_key_file
from gear_rattle_nodes.protocol import (
    EncoderSampleDatagram,
    KeySchedule,
    SessionDatagram,
    StatusBits,
    StatusEvent,
    decode,
    encode,
    pc_receive_keys,
)

_KEY_FILE = None


def _key_file() -> str:
    """One fresh owner-only key file for this run's driver / controller pairs."""
    global _KEY_FILE
    if _KEY_FILE is None:
        _KEY_FILE = str(create_temporary_key_file())
    return _KEY_FILE


def _percentiles(values_us: list[float]) -> dict[str, float]:
    v = sorted(values_us)
    if not v:
        return {}

    def q(p: float) -> float:
        return v[min(len(v) - 1, int(p * (len(v) - 1) + 0.5))]

    return {"n": len(v), "mean_us": sum(v) / len(v), "p50_us": q(0.5), "p99_us": q(0.99), "max_us": v[-1]}


def bench_codec() -> dict[str, float]:
    schedule = KeySchedule(bytes(range(32)))
    drv = UdpRigDriver("127.0.0.1", 9, "127.0.0.1", 0, key_schedule=schedule, send_hello=False)
    drv.open()
    drv.hello()
    ctl_nonce = bytes(16)
    offer = SessionDatagram(0, 0, drv.pending_hello_nonce, ctl_nonce)
    keys = schedule.session(drv.pending_hello_nonce, ctl_nonce)
    drv.handle_datagram(encode(offer, schedule.session_offer), ("127.0.0.1", 9))
    drv.close()
    key, table = keys.controller_to_pc, pc_receive_keys(schedule, keys)
    msg = EncoderSampleDatagram(123, 456, -7, 8, StatusBits.MOTOR_ENABLED, 122, 0.5)
    data = encode(msg, key)
    n = 50_000
    seq = iter(range(1, 10**9))
    frames = [encode(EncoderSampleDatagram(next(seq), 0, 0, 0), key) for _ in range(n)]
    it = iter(frames)
    t_handle = timeit.timeit(lambda: drv.handle_datagram(next(it), ("127.0.0.1", 9)), number=n) / n
    return {
        "encode_us": timeit.timeit(lambda: encode(msg, key), number=n) / n * 1e6,
        "decode_us": timeit.timeit(lambda: decode(data, table), number=n) / n * 1e6,
        "handle_datagram_us": t_handle * 1e6,
    }


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _start(rig: str, *args: str) -> tuple[subprocess.Popen, UdpRigDriver]:
    port = _free_port()
    drv = UdpRigDriver("127.0.0.1", port, "127.0.0.1", 0, 40000, _key_file())
    drv.open()
    cmd = [sys.executable, "-m", "gear_rattle_nodes.hardware.sim_controller", "--rig", rig, "--key-file", _key_file()]
    cmd += ["--listen", f"127.0.0.1:{port}", "--peer", f"127.0.0.1:{drv.local_address[1]}", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    return proc, drv


def _stop(proc: subprocess.Popen, drv: UdpRigDriver) -> dict:
    try:
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (
            drv.last_status is not None and drv.last_status.event == StatusEvent.SHUTDOWN
        ):
            drv.read(0.05)
        out, _ = proc.communicate(timeout=20)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        drv.close()


def bench_lockstep(rig: str, steps: int, *extra: str) -> dict:
    proc, drv = _start(rig, "--clock-mode", "lockstep", *extra)
    try:
        r = drv.read(60.0)
        if r is None:
            raise RuntimeError("no first sample from sim_controller")
        times = []
        for _ in range(steps):
            t0 = time.perf_counter_ns()
            drv.write(0.0, False, r.sequence)
            r = drv.read(5.0)
            times.append((time.perf_counter_ns() - t0) / 1e3)
            if r is None:
                raise RuntimeError("lockstep reply missing")
    finally:
        summary = _stop(proc, drv)
    out = {"round_trip": _percentiles(times[50:]), "steps_per_s": 1e6 / (sum(times) / len(times))}
    out.update({k: v for k, v in summary.items() if k.startswith("clock_publ")})
    return out


def bench_realtime(rig: str, seconds: float) -> dict:
    proc, drv = _start(rig, "--clock-mode", "realtime")
    try:
        r = drv.read(60.0)
        n, delays = 0, []
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            r = drv.read(0.1)
            if r is None:
                continue
            n += 1
            if r.status & StatusBits.COMMAND_RECEIVED:
                delays.append((r.sequence - r.command_answers_sequence) % 2**32)
            drv.write(0.0, True, r.sequence)
        counters = drv.counters
    finally:
        summary = _stop(proc, drv)
    hist: dict[int, int] = {}
    for d in delays:
        hist[d] = hist.get(d, 0) + 1
    return {
        "samples_per_wall_s": n / seconds,
        "loop_delay_periods_histogram": dict(sorted(hist.items())[:12]),
        "samples_missing": counters["samples_missing"],
        "deadline_lateness_mean_us": summary.get("deadline_lateness_mean_us"),
        "deadline_lateness_max_us": summary.get("deadline_lateness_max_us"),
        "deadline_overruns": summary.get("deadline_overruns"),
        "deadline_resets": summary.get("deadline_resets"),
        "watchdog_trips": summary.get("watchdog_trips"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=None, help="rig file (default rigs/seed_rig.yaml, else built-in defaults)")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--realtime-s", type=float, default=2.0)
    ap.add_argument("--clock", action="store_true", help="also measure lockstep with /clock published every step")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rig = args.rig
    if rig is None:
        seed = Path(__file__).resolve().parents[1] / "rigs" / "seed_rig.yaml"
        if seed.exists():
            rig = str(seed)
        else:
            from gear_rattle_analysis.params import RigConfig

            tmp = tempfile.NamedTemporaryFile("w", suffix=".json", delete=False)
            json.dump(RigConfig().to_mapping(), tmp)
            tmp.close()
            rig = tmp.name
    load = os.getloadavg()
    result: dict = {"cpus": os.cpu_count(), "loadavg_1min_at_start": load[0], "codec": bench_codec()}
    result["lockstep"] = bench_lockstep(rig, args.steps)
    if args.clock:
        result["lockstep_clock"] = bench_lockstep(rig, args.steps, "--publish-clock", "--clock-every", "1")
    result["realtime"] = bench_realtime(rig, args.realtime_s)
    result["loadavg_1min_at_end"] = os.getloadavg()[0]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
