"""Benchmark: the 1 kHz servo path with the Foxglove view running and a client subscribed to
everything, beside the same without the view, in one run.

The servo path is that of ``bench_servo_loop.py`` (this script plays the rig's I/O controller over
UDP with GRIO datagrams; the production servo process answers each sample; latency = kernel
arrival of the command minus the send of its sample; *missed* = no command one period after the
sample). Rounds alternate between the conditions (``--conditions``): without the view; with the
view process (``python -m gear_rattle_nodes.view``, loopback) and a Foxglove protocol client in its
own process subscribed to every advertised channel (it counts the messages and bytes it receives),
both at a lower nice level or both under SCHED_IDLE; the view alone under SCHED_IDLE. The order of
the conditions rotates from round to round, so that a load drifting over the run favours none. The load average is printed with the
figures (the machine is shared).

    ./rattle exec python benchmarks/bench_view.py [--duration 20] [--rounds 2] [--batch-size 20]
        [--conditions none nice idle idle-noclient] [--json out.json]
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_servo_loop", Path(__file__).with_name("bench_servo_loop.py"))
servo_bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(servo_bench)


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _client(port: int, seconds: float) -> dict:
    """Subscribe to every channel the view advertises; count messages and bytes per topic."""
    import websockets

    for _ in range(100):
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1",
                                                                                  "foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.2)
    else:
        return {"error": f"no view on port {port}"}
    topics: dict[int, str] = {}
    counts: dict[str, list[int]] = {}
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGINT, stop.set)  # the benchmark ends the client with SIGINT
    end = loop.time() + seconds
    async with ws:
        while loop.time() < end and not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, min(0.2, end - loop.time())))
            except TimeoutError:
                continue
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        topics[ch["id"]] = ch["topic"]
                        subs.append({"id": ch["id"], "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif raw[0] == 1:
                topic = topics.get(struct.unpack_from("<I", raw, 1)[0], "?")
                c = counts.setdefault(topic, [0, 0])
                c[0] += 1
                c[1] += len(raw)
    return {"messages": sum(c[0] for c in counts.values()), "bytes": sum(c[1] for c in counts.values()),
            "per_topic_messages": {t: c[0] for t, c in sorted(counts.items())}}


def _start_view(port: int, nice: int, sched_idle: bool) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "gear_rattle_nodes.view", "--host", "127.0.0.1", "--port", str(port),
                             "--nice", str(nice), *(["--sched-idle"] if sched_idle else [])],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _cpu_s(proc: subprocess.Popen) -> float:
    import psutil

    try:
        t = psutil.Process(proc.pid).cpu_times()
        return round(t.user + t.system, 2)
    except psutil.Error:
        return float("nan")


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.communicate(timeout=20)[0] or ""
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()[0] or ""


CONDITIONS = {
    "none": "without the view",
    "nice": "view + client at nice --view-nice / --client-nice",
    "idle": "view + client under SCHED_IDLE",
    "idle-noclient": "view under SCHED_IDLE, no client connected",
}


def run_round(condition: str, duration_s: float, batch_size: int, rig: Path, view_nice: int = 5,
              client_nice: int = 5) -> dict:
    """One servo-path measurement in one of :data:`CONDITIONS`."""
    view = client = None
    with_view, sched_idle = condition != "none", condition.startswith("idle")
    if with_view:
        port = _free_tcp_port()
        view = _start_view(port, view_nice, sched_idle)
        lower = ["chrt", "-i", "0"] if sched_idle else ["nice", "-n", str(client_nice)]
        if condition != "idle-noclient":
            client = subprocess.Popen([*lower, sys.executable, __file__, "--client", str(port), str(duration_s + 40.0)],
                                      start_new_session=True, stdout=subprocess.PIPE, text=True)
        time.sleep(3.0)  # the view subscribes and the client connects
    try:
        res = servo_bench.bench_servo(duration_s, rig, 0, batch_size, stall_probe=False)
    finally:
        if with_view:  # CPU seconds the view and the client took over the whole round
            res["cpu_s"] = {name: _cpu_s(proc) for name, proc in (("view", view), ("client", client)) if proc}
        if client is not None:
            client_out = _stop(client)
            res["client"] = json.loads(client_out.strip().splitlines()[-1]) if client_out.strip() else {}
        if view is not None:
            res["view_log_tail"] = _stop(view).strip().splitlines()[-2:]
    keep = ("samples", "answered", "p50_ms", "p99_ms", "max_ms", "missed_cycles", "missed_fraction", "missed_events",
            "unanswered", "servo_running_fraction", "controller_slots_skipped")
    out = {k: res.get(k) for k in keep}
    out["with_view"], out["condition"] = with_view, condition
    loop = res.get("servo_process_loop") or {}  # the servo process's own figures: wake-up, compute, publishing
    out["servo_loop"] = {"socket_p99_ms": loop.get("socket", {}).get("p99_ms"),
                         "compute_p99_ms": loop.get("compute", {}).get("p99_ms"),
                         "after_write_mean_ms": loop.get("after_write", {}).get("mean_ms"),
                         "publish_max_ms": loop.get("after_write", {}).get("publish_max_ms")}
    if with_view:
        out["view_nice"], out["client_nice"], out["sched_idle"] = view_nice, client_nice, sched_idle
        out["cpu_s"] = res.get("cpu_s", {})
        out["client"] = res.get("client", {})
        out["view_log_tail"] = res.get("view_log_tail", [])
    out["load_average"] = os.getloadavg()
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--client"]:
        print(json.dumps(asyncio.run(_client(int(argv[1]), float(argv[2])))), flush=True)
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds per round (default 20)")
    p.add_argument("--rounds", type=int, default=2, help="pairs of rounds, without then with the view (default 2)")
    p.add_argument("--batch-size", type=int, default=20, help="servo observer batches (real_rig.yaml: 20)")
    p.add_argument("--rig", type=Path, default=REPO / "rigs" / "seed_rig.yaml")
    p.add_argument("--view-nice", type=int, default=5, help="the view's --nice (the configs' observer_nice: 5)")
    p.add_argument("--client-nice", type=int, default=5, help="nice of the Foxglove client process")
    p.add_argument("--conditions", nargs="+", default=["none", "nice", "idle"], choices=list(CONDITIONS),
                   help="conditions of each round, in order: " + "; ".join(f"{k}: {v}" for k, v in CONDITIONS.items()))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", "59")
    rounds = []
    for i in range(args.rounds):  # the order rotates from round to round: a drifting load favours no condition
        k = i % len(args.conditions)
        for condition in args.conditions[k:] + args.conditions[:k]:
            r = run_round(condition, args.duration, args.batch_size, args.rig, args.view_nice, args.client_nice)
            rounds.append(r)
            print(json.dumps(r), flush=True)
    print(f"\n{'condition':>24} | {'p50 ms':>7} | {'p99 ms':>7} | {'max ms':>7} | {'missed':>6} | {'client msgs':>11} | load")
    for r in rounds:
        c = r.get("client", {})
        print(f"{r['condition']:>24} | {r['p50_ms']:7.3f} | {r['p99_ms']:7.3f} | {r['max_ms']:7.3f} | "
              f"{r['missed_cycles']:6d} | {c.get('messages', '-')!s:>11} | {r['load_average'][0]:.2f}")
    import numpy as np

    for condition in dict.fromkeys(r["condition"] for r in rounds):
        sel = [r for r in rounds if r["condition"] == condition]
        print(f"median over {len(sel)} rounds, {condition}: p99 "
              f"{np.median([r['p99_ms'] for r in sel]):.3f} ms, missed {np.median([r['missed_cycles'] for r in sel]):.0f}"
              f" of {sel[0]['samples']}, load {np.mean([r['load_average'][0] for r in sel]):.2f}")
    for r in rounds:
        if r["with_view"]:
            print(f"CPU seconds, {r['condition']}: {r['cpu_s']} (round of {r['samples'] / 1000:.0f} s + start-up)")
    if args.json:
        args.json.write_text(json.dumps(rounds, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
