#!/usr/bin/env python3
"""Campaign throughput on this machine: sets per hour on 1 and on 2 workers, the engine's overhead
per task, and what a 1,000-set calibration campaign takes on N workers.

In one run, side by side: the same sets (the seed rig's simulated rig, ``none`` and damping,
``--runs`` runs of ``--forcing-s`` s forcing each) on an embedded LocalCluster of 1 and then 2
worker processes, through the campaign's own task function
(:func:`gear_rattle_analysis.campaign.tasks.run_set`) and engine.  Cluster start-up and each
worker's first imports are measured apart from the sets (a warm-up task per worker).  The
engine's overhead is the round trip (submit to result) of a trivial task, against the median
time of a set on its worker.

    ./rattle exec nice -n 5 python benchmarks/bench_campaign.py [--sets 4] [--runs 8] [--forcing-s 8]
    ./rattle exec nice -n 5 python benchmarks/bench_campaign.py --sets 2 --runs 40 --forcing-s 56   # calibration-size sets
    ./rattle exec nice -n 5 python benchmarks/bench_campaign.py --map 256 [--map-method simulation]  # a map in tiles
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

from gear_rattle_analysis.campaign.engine import open_engine, run_all
from gear_rattle_analysis.campaign.spec import expand_tasks, parse_spec
from gear_rattle_analysis.campaign.tasks import run_set

EPS_RAD = (0.41, 0.43, 0.45, 0.48, 0.51)
PHASE_RAD = (0.3, 1.9, 3.5, 5.1, 1.1, 2.7, 4.3, 5.9)


def _warm_up() -> str:
    import gear_rattle_analysis.batch  # noqa: F401
    import gear_rattle_analysis.discrepancy  # noqa: F401
    import gear_rattle_analysis.report  # noqa: F401

    return "ok"


def _trivial(x: int) -> int:
    return x + 1


def _tasks(n_sets: int, n_runs: int, forcing_s: float) -> list[dict]:
    phases = list(PHASE_RAD[: max(1, math.ceil(n_runs / len(EPS_RAD)))])
    eps = list(EPS_RAD[: max(1, math.ceil(n_runs / len(phases)))])
    doc = {"name": "bench", "seed": 500, "rigs": [{"name": "seed"}], "simulators": ["simulated_rig"],
           "effects": [{"cause": "none", "count": (n_sets + 1) // 2},
                       {"cause": "damping", "magnitude": {"values": [0.8, 1.2]}, "count": n_sets // 2}],
           "grid": {"eps_rad": eps, "phase_rad": phases, "baseline_s": 3.0, "ramp_s": 1.0, "forcing_s": forcing_s}}
    return [t.to_json() for t in expand_tasks(parse_spec(doc, "<bench>"))]


def _measure(workers: int, tasks: list[dict]) -> dict:
    t0 = time.perf_counter()
    with open_engine(None, workers) as engine:
        engine.client.wait_for_workers(workers)
        start_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        engine.client.run(_warm_up)
        warm_s = time.perf_counter() - t1
        per_set: list[float] = []
        t2 = time.perf_counter()
        run_all(engine, [(t["set_id"], run_set, (t,)) for t in tasks], retries=0,
                on_done=lambda key, r: per_set.append(r["seconds"]["total_s"]),
                on_failed=lambda key, e: print(f"  set {key} failed: {e}", file=sys.stderr))
        wall_s = time.perf_counter() - t2
        roundtrips = []
        for i in range(30):
            t3 = time.perf_counter()
            engine.client.submit(_trivial, i, pure=False).result()
            roundtrips.append(time.perf_counter() - t3)
    return {"workers": workers, "start_s": start_s, "warm_s": warm_s, "wall_s": wall_s, "per_set": per_set,
            "roundtrip_s": statistics.median(roundtrips)}


def _bench_map(n: int, method: str, periods: int) -> None:
    """An n x n map computed at once in this process and in 32 x 32 tiles on 2 workers."""
    import numpy as np

    from gear_rattle_analysis.map_tiles import map_computer
    from gear_rattle_analysis.params import RigConfig

    config = RigConfig()
    eps = np.linspace(0.39, 0.46, n)
    phase = np.linspace(0.0, 2 * np.pi, n)
    args = (config.model, eps, phase, 1.0, method, "ste", None, periods)
    t0 = time.perf_counter()
    with map_computer(None, None, 32) as here:
        plain = here.maps([(config.rig, np.pi)], *args)[0]
    plain_s = time.perf_counter() - t0
    with map_computer(None, 2, 32) as cluster:
        t1 = time.perf_counter()
        tiled = cluster.maps([(config.rig, np.pi)], *args)[0]
        tiled_s = time.perf_counter() - t1
    same = np.array_equal(plain.amplitude_rad, tiled.amplitude_rad, equal_nan=True)
    print(f"\n{n} x {n} {method} map ({periods} periods): at once {plain_s:.1f} s, in 32 x 32 tiles on 2 workers "
          f"{tiled_s:.1f} s (cluster start not included); identical: {same}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", type=int, default=4, help="sets per configuration (default 4)")
    p.add_argument("--runs", type=int, default=8, help="runs per set, at most 40 (default 8; a calibration set: 40)")
    p.add_argument("--forcing-s", type=float, default=8.0, help="forcing seconds per run (default 8)")
    p.add_argument("--map", type=int, default=0, help="also time an N x N map at once and in tiles (e.g. 256)")
    p.add_argument("--map-method", default="closed_form", choices=["closed_form", "simulation"])
    p.add_argument("--map-periods", type=int, default=60, help="periods per simulated map point (default 60)")
    args = p.parse_args(argv)
    if args.map:
        _bench_map(args.map, args.map_method, args.map_periods)
        return 0
    tasks = _tasks(args.sets, min(args.runs, 40), args.forcing_s)
    n_runs = len(tasks[0]["grid"]["eps_rad"]) * len(tasks[0]["grid"]["phase_rad"])
    print(f"{len(tasks)} sets of {n_runs} runs x {3 + 1 + args.forcing_s:g} s, seed rig, none and damping")
    results = [_measure(w, tasks) for w in (1, 2)]
    print(f"\n{'workers':>7} {'start s':>8} {'warm-up s':>9} {'wall s':>8} {'sets/h':>8} {'median set s':>12} "
          f"{'round trip ms':>13} {'overhead':>9}")
    for r in results:
        median_set = statistics.median(r["per_set"]) if r["per_set"] else float("nan")
        rate = 3600.0 * len(r["per_set"]) / r["wall_s"]
        print(f"{r['workers']:>7d} {r['start_s']:>8.1f} {r['warm_s']:>9.1f} {r['wall_s']:>8.1f} {rate:>8.0f} "
              f"{median_set:>12.2f} {1e3 * r['roundtrip_s']:>13.1f} {100 * r['roundtrip_s'] / median_set:>8.3f}%")
    one, two = results
    print(f"\nspeed-up 1 -> 2 workers: {one['wall_s'] / two['wall_s']:.2f} on {os.cpu_count()} cores (load average "
          f"{os.getloadavg()[0]:.1f}; one worker's kernels already run on several threads)")
    cost_s = statistics.median(one["per_set"])
    print(f"\n1,000 sets like these ({cost_s:.1f} s each on one worker process, engine round trip "
          f"{1e3 * one['roundtrip_s']:.0f} ms), cluster start {one['start_s']:.0f} s:")
    for n in (1, 2, 8, 32, 128):
        hours = (math.ceil(1000 / n) * (cost_s + one["roundtrip_s"]) + one["start_s"] + one["warm_s"]) / 3600.0
        print(f"  {n:>4d} workers: {hours:7.2f} h")
    return 0


if __name__ == "__main__":
    sys.exit(main())
