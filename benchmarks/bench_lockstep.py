"""Benchmark (b): lockstep speed of the full graph (simulated rig, servo, forcing generator,
analyser, predictor and recorder), in simulated seconds per wall second.

Launches ``gear_rattle_nodes/config/sim_rig.yaml`` (lockstep, /clock every 20 steps), runs one
sweep of known simulated length through the RunSweep action and divides its simulated duration
by the wall time it took.  Also reports whether the recorder lost any encoder sample (sequence
numbers contiguous in the bag) and the per-process CPU time.

    ./rattle exec python benchmarks/bench_lockstep.py [--forcing-s 20] [--runs 2] [--json out.json]
        [--set batch_size=1]   # per-sample streams (the figures before batching)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline-s", type=float, default=4.0)
    p.add_argument("--ramp-s", type=float, default=1.0)
    p.add_argument("--forcing-s", type=float, default=20.0)
    p.add_argument("--runs", type=int, default=2, help="number of phases at eps 0.43")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="launch config variable")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--config", type=Path, default=REPO / "gear_rattle_nodes" / "config" / "sim_rig.yaml",
                   help="launch config (default: the simulated rig)")
    args = p.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", "59")
    import psutil
    import rclpy

    from gear_rattle_nodes.demo import client_sees_observers
    from gear_rattle_nodes.launcher import Launcher, load_config, parse_overrides
    from gear_rattle_nodes.sweep import SweepClient

    out_dir = Path(tempfile.mkdtemp(prefix="bench_lockstep_"))
    bag = out_dir / "bag"
    overrides = {"bag": str(bag), "baseline_s": str(args.baseline_s), "ramp_s": str(args.ramp_s),
                 "forcing_s": str(args.forcing_s)}
    overrides.update(parse_overrides(args.set))
    cfg = load_config(args.config, overrides)
    log = (out_dir / "launch.log").open("w")
    launcher = Launcher(cfg, out=log)
    stop = threading.Event()
    box = {}
    th = threading.Thread(target=lambda: box.__setitem__("rc", launcher.run(stop)), daemon=True)
    th.start()
    rclpy.init()
    client = SweepClient("bench_lockstep")
    try:
        assert client.wait_for_server(120.0), "no forcing generator"
        while not client_sees_observers(client.node):
            client.spin_for(0.2)
        client.spin_for(1.0)
        phases = list(np.linspace(0.0, 2 * np.pi, args.runs, endpoint=False))
        cpu0 = {c.spec.name: sum(psutil.Process(c.popen.pid).cpu_times()[:2]) for c in launcher.children}
        t0 = time.monotonic()
        ok, result = client.run([0.43], phases, 1.0, args.baseline_s, args.ramp_s, args.forcing_s, "", 3600.0)
        wall = time.monotonic() - t0
        cpu1 = {c.spec.name: sum(psutil.Process(c.popen.pid).cpu_times()[:2]) for c in launcher.children}
    finally:
        client.close()
        rclpy.try_shutdown()
        stop.set()
        th.join(timeout=120)
        log.close()
    from gear_rattle_analysis.bag.reader import BagReader
    from gear_rattle_nodes.demo import analyse_bag

    res = analyse_bag(bag, 0.03)
    plan = res["plan"]
    sim_s = plan.end_s + 0.2  # start delay
    reader = BagReader(bag)
    seq = np.sort(reader.encoder_samples()["sequence"].astype(np.int64))
    streams = {t: reader.topics[t].message_count for t in ("/encoder/sample", "/servo/command", "/encoder/samples",
                                                           "/servo/commands") if t in reader.topics}
    # the recorder's own end-of-recording report (per topic: written, dropped, lost, missing)
    recorder = {}
    for line in (out_dir / "launch.log").read_text(errors="replace").splitlines():
        m = re.search(r"\[recorder\]\s+(/\S+) \[[^]]+\]: (\d+) written, (\d+) dropped \(queue full\), (\d+) lost "
                      r"\(fault\), (\d+) missing", line)
        if m:
            recorder[m.group(1)] = dict(zip(("written", "dropped", "lost", "missing"), map(int, m.groups()[1:])))
    figures = {
        "sim_seconds": sim_s,
        "wall_seconds": wall,
        "sim_per_wall": sim_s / wall,
        "steps_per_wall_second": 1000.0 * sim_s / wall,
        "encoder_samples_recorded": int(seq.size),
        "encoder_sequence_gaps": int(np.count_nonzero(np.diff(seq) != 1)),
        "stream_messages_in_bag": streams,
        "stream_messages_per_wall_second": round(sum(streams.values()) / wall, 1),  # (whole recording / sweep wall)
        "recorder_report": recorder,
        "recorder_lost_or_missing": sum(v["dropped"] + v["lost"] + v["missing"] for v in recorder.values()),
        "cpu_seconds_per_process": {k: round(cpu1[k] - cpu0[k], 2) for k in cpu1},
        "load_average": os.getloadavg(),
        "launcher_rc": box.get("rc"),
        "sweep_success": bool(result and result.success),
    }
    print(json.dumps(figures, indent=1))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
