#!/usr/bin/env python3
"""Blind hidden-effect benchmark: many seeds per effect, the confusion matrix and the gains.

For each effect of :data:`gear_rattle_analysis.hidden.EFFECTS` (``none`` included) and each seed,
a run-set is simulated with that effect hidden at a magnitude drawn from the documented range,
the analysis is run on the run-set alone (``rattle analyse``), and the named cause, the gain and
the identified parameter are compared with the truth the benchmark kept.

Usage: ``./rattle bench-hidden`` is not a command; run
``.venv/bin/python benchmarks/bench_hidden_effects.py --seeds 5 [--out DIR]``.
Prints the confusion matrix (rows: hidden, columns: named), per-effect gains (median, min) and
parameter errors, and the wall time per scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gear_rattle_analysis import cli, hidden
from gear_rattle_analysis.hidden import EFFECTS, draw_scenario, make_scenario_runset
from gear_rattle_analysis.params import RigConfig

#: --rig: (config, make_scenario_runset keywords); "other" as in tests/analysis/test_hidden_effects.py
RIGS = {
    "seed": (RigConfig, {}),
    "other": (hidden.other_rig_config, {"baseline_s": 6.0, "ramp_s": 1.5, "forcing_s": 16.0,
                                        "eps_values": hidden.OTHER_RIG_EPS_RAD,
                                        "rotation_hz": hidden.OTHER_RIG_ROTATION_HZ, "alignment_in_runset": False}),
    "third": (hidden.third_rig_config, {"baseline_s": 6.0, "ramp_s": 1.5, "forcing_s": 16.0,
                                        "eps_values": hidden.THIRD_RIG_EPS_RAD,
                                        "rotation_hz": hidden.THIRD_RIG_ROTATION_HZ}),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5, help="seeds per effect (default 5)")
    p.add_argument("--first-seed", type=int, default=100, help="first seed (default 100)")
    p.add_argument("--out", default=None, help="keep run-sets and reports here (default: a temporary directory)")
    p.add_argument("--effects", default=",".join(EFFECTS), help="comma-separated subset of effects")
    p.add_argument("--rig", choices=sorted(RIGS), default="seed",
                   help="simulated rig: seed (default, 20 runs), other (24 teeth, 1.5 Hz, alignment not given, "
                   "16 runs) or third (30 teeth, 0.8 Hz, 16 runs; alignment given for even seeds)")
    args = p.parse_args(argv)
    make_config, run_kw = RIGS[args.rig]
    config = make_config()
    effects = [e for e in args.effects.split(",") if e]
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_hidden_"))
    confusion = {h: {n: 0 for n in EFFECTS} for h in effects}
    gains: dict[str, list[float]] = {e: [] for e in effects}
    perr: dict[str, list[float]] = {e: [] for e in effects}
    times = []
    rows = []
    for effect in effects:
        for k in range(args.seeds):
            seed = args.first_seed + k
            sc = draw_scenario(effect, seed, config)
            t0 = time.perf_counter()
            kw = dict(run_kw)
            if args.rig == "third":
                kw["alignment_in_runset"] = seed % 2 == 0
            data = make_scenario_runset(sc, base / f"{effect}_{seed}" / "runset", config, **kw)
            out = base / f"{effect}_{seed}" / "report"
            rc = cli.main(["analyse", str(data), "--out", str(out), "--quiet"])
            dt = time.perf_counter() - t0
            times.append(dt)
            if rc != 0:
                print(f"{effect} seed {seed}: analyse exited {rc}", file=sys.stderr)
                continue
            rep = json.loads((out / "report.json").read_text())
            named = rep["cause"]
            confusion[effect][named] += 1
            gains[effect].append(rep["gain"])
            exp = sc.expected_parameter(config, run_kw.get("rotation_hz", 1.0))
            err = float("nan")
            if exp is not None and named == effect and exp[0] in rep["parameters"]:
                got = rep["parameters"][exp[0]]
                err = abs(got - exp[1]) if effect == "servo_tracking" else abs(got / exp[1] - 1.0)
                perr[effect].append(err)
            rows.append((effect, seed, sc.magnitude, named, rep["gain"], err, dt))
            print(f"{effect:17s} seed {seed}: magnitude {sc.magnitude:.4g} -> named {named:17s} gain {rep['gain']:+.3f} "
                  f"parameter error {err:.3f}  ({dt:.1f} s)", flush=True)
    print("\nconfusion matrix (rows hidden, columns named):")
    print(" " * 18 + "".join(f"{n[:12]:>13s}" for n in EFFECTS))
    for h in effects:
        print(f"{h:18s}" + "".join(f"{confusion[h][n]:13d}" for n in EFFECTS))
    print("\ngain (1 - error_extended / error_baseline on held-out runs):")
    for e in effects:
        g = np.array(gains[e])
        if g.size:
            print(f"  {e:17s} median {np.median(g):+.3f}  min {g.min():+.3f}  max {g.max():+.3f}  (n={g.size})")
    print("\nidentified parameter error (relative; servo: absolute error of the tracking gain):")
    for e in effects:
        v = np.array(perr[e])
        if v.size:
            print(f"  {e:17s} median {np.median(v):.3f}  max {v.max():.3f}")
    correct = sum(confusion[e][e] for e in effects)
    total = sum(sum(confusion[e].values()) for e in effects)
    print(f"\naccuracy {correct}/{total}; wall time per scenario median {np.median(times):.1f} s; outputs in {base}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
