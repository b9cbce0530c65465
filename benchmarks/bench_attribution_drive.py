#!/usr/bin/env python3
"""Benchmark: the drive and backlash effects on both simulators, before and after a change.

Builds run-sets with a drive cogging torque (harmonic distortion), a pure lag of the drive, a backlash
other than the rig file's, the drive's bandwidth (the existing servo sets) and no effect, on the
simulated rig (seed and other rig) and on the independent simulator (``foreign_rig.py``: a second
harmonic of the drive fluctuation, a lag, a backlash), analyses each with this checkout and, with
``--before-src DIR``, with the analysis package of another checkout (``DIR`` = its ``analysis/src``),
on the same run-sets in one run, and prints per set the named cause and held-out gain of both.

    ./rattle exec python benchmarks/bench_attribution_drive.py --out /tmp/attr_drive --before-src ../main/analysis/src
    ./rattle exec python benchmarks/bench_attribution_drive.py --sets seed_cogging,foreign_backlash_low

Run-sets are kept under ``--out`` and reused when present.  The truth stays in this process.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gear_rattle_analysis.simulators import foreign_rig as fr  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FOREIGN_EPS_FACTORS = (0.8, 0.95, 1.05, 1.12, 1.22, 1.32)  # multiples of eps_c (the foreign tests' wide sweep)
FOREIGN_DURATIONS_S = (6.0, 1.0, 20.0)
FOREIGN_PHASE0 = 0.3654


def foreign_set(hidden: fr.Hidden, out: Path, seed: int, eps_factors=FOREIGN_EPS_FACTORS,
                durations=FOREIGN_DURATIONS_S, phases: int = 4) -> Path:
    """An eps x phase sweep of the independent simulator's seed rig with ``hidden``, written as a run-set."""
    rig, phys, rot = fr.Rig(), fr.Physics(), 1.0
    sim = fr.ForeignRig(rig, hidden, phys)
    eps_c = fr.critical_eps(rig, rot)
    runs, arrays = [], []
    for i, fe in enumerate(eps_factors):
        for kp in range(phases):
            idx = i * phases + kp
            phase = (FOREIGN_PHASE0 + kp * 2 * math.pi / phases) % (2 * math.pi)
            run = fr.RunSpec(f"r{idx:02d}", round(fe * eps_c, 4), round(phase, 4), rot, *durations)
            rng = np.random.default_rng([seed, idx, 104729])
            t, th1, th2 = sim.simulate_true(run)
            arrays.append((t, sim.encoder(th1, rng), sim.encoder(th2, rng)))
            runs.append(run)
    path = out / "runset"
    fr.write_runset(path, rig, runs, arrays, description=f"foreign-rig run-set, {len(runs)} runs (truth withheld)")
    return path


def own_set(kind: str, magnitude: float, seed: int, out: Path, rig: str = "seed") -> Path:
    """A run-set of the project's simulated rig with one drive or backlash effect (or a drawn scenario)."""
    from gear_rattle_analysis import hidden
    from gear_rattle_analysis.params import RigConfig

    config = RigConfig() if rig == "seed" else hidden.other_rig_config()
    kw = {} if rig == "seed" else dict(baseline_s=6.0, ramp_s=1.5, forcing_s=16.0, eps_values=hidden.OTHER_RIG_EPS_RAD,
                                       rotation_hz=hidden.OTHER_RIG_ROTATION_HZ, alignment_in_runset=False)
    if kind in hidden.DRIVE_BACKLASH_KINDS:
        sc = hidden.drive_backlash_scenario(kind, magnitude, seed, config)
    else:
        sc = hidden.draw_scenario(kind, seed, config)
    return hidden.make_scenario_runset(sc, out / "runset", config, **kw)


#: name -> (expected cause, builder(out) -> run-set path)
SETS = {
    "seed_cogging": ("servo_tracking", lambda o: own_set("cogging", 0.5, 11, o)),
    "seed_cogging_small": ("servo_tracking", lambda o: own_set("cogging", 0.15, 14, o)),
    "seed_cogging_below": ("none", lambda o: own_set("cogging", 0.03, 15, o)),
    "seed_lag": ("servo_tracking", lambda o: own_set("lag", 0.05, 13, o)),
    "seed_backlash_low": ("backlash", lambda o: own_set("backlash", 0.9, 11, o)),
    "seed_backlash_high": ("backlash", lambda o: own_set("backlash", 1.1, 12, o)),
    "seed_backlash_low3": ("backlash", lambda o: own_set("backlash", 0.97, 16, o)),
    "seed_backlash_high3": ("backlash", lambda o: own_set("backlash", 1.03, 17, o)),
    "seed_servo_11": ("servo_tracking", lambda o: own_set("servo_tracking", 0.0, 11, o)),
    "seed_servo_12": ("servo_tracking", lambda o: own_set("servo_tracking", 0.0, 12, o)),
    "seed_tooth_11": ("tooth_errors", lambda o: own_set("tooth_errors", 0.0, 11, o)),
    "seed_damping_11": ("damping", lambda o: own_set("damping", 0.0, 11, o)),
    "seed_friction_11": ("coulomb_friction", lambda o: own_set("coulomb_friction", 0.0, 11, o)),
    "seed_none_11": ("none", lambda o: own_set("none", 0.0, 11, o)),
    "seed_none_12": ("none", lambda o: own_set("none", 0.0, 12, o)),
    "other_backlash_low": ("backlash", lambda o: own_set("backlash", 0.9, 21, o, "other")),
    "other_cogging": ("servo_tracking", lambda o: own_set("cogging", 0.5, 21, o, "other")),
    "foreign_harmonic": ("servo_tracking", lambda o: foreign_set(
        fr.Hidden(effect="servo_tracking", drive_harmonic2_fraction=0.03, drive_harmonic2_phase_rad=0.7), o, 1)),
    "foreign_lag": ("servo_tracking", lambda o: foreign_set(fr.Hidden(effect="servo_tracking", drive_delay_s=0.05), o, 2)),
    "foreign_backlash_low": ("backlash", lambda o: foreign_set(fr.Hidden(effect="backlash", backlash_rad=0.027), o, 3)),
    "foreign_backlash_high": ("backlash", lambda o: foreign_set(fr.Hidden(effect="backlash", backlash_rad=0.033), o, 4)),
    "foreign_none": ("none", lambda o: foreign_set(fr.Hidden(), o, 5)),
}


def analyse(runset: Path, out: Path, src: str | None) -> dict:
    """``rattle analyse`` in a subprocess, with this checkout's package or the one under ``src``."""
    env = dict(os.environ)
    if src:
        env.update(PYTHONPATH=str(Path(src).resolve()), PYTHONDONTWRITEBYTECODE="1",
                   NUMBA_CACHE_DIR=str(out.parent / "numba_cache_before"))
    cmd = [sys.executable, "-m", "gear_rattle_analysis.cli", "analyse", str(runset), "--out", str(out), "--quiet"]
    proc = subprocess.run(["nice", "-n", "5", *cmd], capture_output=True, text=True, env=env, cwd=ROOT)
    path = out / "report.json"
    if proc.returncode != 0 or not path.exists():
        return {"cause": "FAILED", "gain": float("nan"), "stderr": proc.stderr[-800:]}
    return json.loads(path.read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/bench_attribution_drive")
    ap.add_argument("--sets", default=",".join(SETS), help="comma-separated subset of: " + ", ".join(SETS))
    ap.add_argument("--before-src", default=None, help="another checkout's analysis/src to compare with")
    args = ap.parse_args(argv)
    base = Path(args.out)
    names = [s for s in args.sets.split(",") if s]
    unknown = [s for s in names if s not in SETS]
    if unknown:
        print(f"bench_attribution_drive: --sets: unknown {', '.join(unknown)}", file=sys.stderr)
        return 2
    rows = []
    for name in names:
        expected, build = SETS[name]
        d = base / name
        runset = d / "runset"
        t0 = time.perf_counter()
        if not (runset / "runset.json").exists():
            runset = build(d)
        t_sim = time.perf_counter() - t0
        after = analyse(runset, d / "report_after", None)
        before = analyse(runset, d / "report_before", args.before_src) if args.before_src else None
        row = (name, expected, before, after)
        rows.append(row)
        print(_line(row) + f"  ({t_sim:.0f} s simulation, {time.perf_counter() - t0 - t_sim:.0f} s analyses)", flush=True)
    print("\nset                     expected        before: cause     gain    after: cause      gain  right")
    for row in rows:
        print(_line(row))
    right = sum(1 for r in rows if r[3].get("cause") == r[1])
    print(f"named right after: {right}/{len(rows)}" + (
        f"; before: {sum(1 for r in rows if r[2].get('cause') == r[1])}/{len(rows)}" if args.before_src else ""))
    return 0


def _line(row) -> str:
    name, expected, before, after = row
    b = f"{before.get('cause', ''):16s} {before.get('gain', float('nan')):+.3f}" if before else f"{'-':16s} {'':6s}"
    return (f"{name:23s} {expected:15s} {b}   {after.get('cause', ''):16s} {after.get('gain', float('nan')):+.3f}  "
            f"{'yes' if after.get('cause') == expected else 'NO'}")


if __name__ == "__main__":
    sys.exit(main())
