#!/usr/bin/env python3
"""The seed's own case: tooth errors of the seed's magnitudes on alignment case C.

Simulates the paper's sweep (eps 0.39..0.46 step 0.01, phase 0..2 pi step 0.7854, Section 2.3)
on the simulated rig with case C (Psi = pi) and tooth errors of the seed's magnitudes (profile
error 5.1e-6 m and tooth-to-tooth error 7.6e-6 m over r_b = 0.0507 m: 1.0e-4 .. 1.5e-4 rad; the
RMS used is 1.2e-4 rad), runs ``rattle analyse`` on it, and reports how much the amplitude varies
with phase at each eps in the data, the baseline model and the extended model (the seed's
Figs. 10 vs 11, and 16).  Figures and data go to ``docs/figures/seed_case`` (or ``--out``).

    .venv/bin/python benchmarks/seed_case.py [--forcing-s 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from gear_rattle_analysis import cli
from gear_rattle_analysis.params import RigConfig, SimulatedEffects
from gear_rattle_analysis.synth import synthesize_runset


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/figures/seed_case")
    p.add_argument("--baseline-s", type=float, default=20.0)
    p.add_argument("--forcing-s", type=float, default=40.0)
    p.add_argument("--tooth-rms-rad", type=float, default=1.2e-4)
    p.add_argument("--keep-runset", action="store_true", help="keep the simulated run-set in OUT/runset")
    args = p.parse_args(argv)
    out = Path(args.out)
    work = out / "runset"
    base = RigConfig()
    cfg = dataclasses.replace(base, rig=dataclasses.replace(base.rig, alignment_rad=math.pi),
                              effects=SimulatedEffects(tooth_error_rms_rad=args.tooth_rms_rad, tooth_error_seed=7))
    eps = np.round(np.arange(0.39, 0.4651, 0.01), 3)
    phase = np.round(np.arange(8) * 0.7854, 4)
    t0 = time.perf_counter()
    synthesize_runset(cfg, eps, phase, 1.0, args.baseline_s, 2.0, args.forcing_s, work, seed=7,
                      description="seed case C with tooth errors of the seed's magnitudes")
    t_sim = time.perf_counter() - t0
    rc = cli.main(["analyse", str(work), "--out", str(out / "report")])
    if rc:
        return rc
    rep = json.loads((out / "report" / "report.json").read_text())
    runs = rep["runs"]
    print(f"\nsimulated {len(runs)} runs in {t_sim:.1f} s; named cause {rep['cause']}, gain {rep['gain']:.3f}")
    print("amplitude range over phase at each eps (max - min, mrad):")
    print(f"{'eps':>6s} {'measured':>9s} {'baseline':>9s} {'extended':>9s}")
    rows = []
    for e in eps:
        sel = [r for r in runs if abs(r["epsilon_rad"] - e) < 1e-6]
        vals = {k: np.array([r[k] for r in sel], dtype=float) for k in
                ("measured_amplitude_rad", "baseline_amplitude_rad", "extended_amplitude_rad")}
        rng = {k: 1e3 * (np.nanmax(v) - np.nanmin(v)) for k, v in vals.items()}
        rows.append((float(e), *rng.values()))
        print(f"{e:6.3f} {rows[-1][1]:9.2f} {rows[-1][2]:9.2f} {rows[-1][3]:9.2f}")
    arr = np.array(rows)
    print(f"mean range: measured {arr[:, 1].mean():.2f}, baseline {arr[:, 2].mean():.2f}, "
          f"extended {arr[:, 3].mean():.2f} mrad")
    (out / "phase_variation.json").write_text(json.dumps({
        "eps_rad": arr[:, 0].tolist(), "measured_range_mrad": arr[:, 1].tolist(),
        "baseline_range_mrad": arr[:, 2].tolist(), "extended_range_mrad": arr[:, 3].tolist(),
        "cause": rep["cause"], "gain": rep["gain"], "tooth_rms_rad": args.tooth_rms_rad}, indent=2))
    if not args.keep_runset:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
