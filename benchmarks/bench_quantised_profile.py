#!/usr/bin/env python3
"""How the encoders' quantisation distorts a baseline's measured STE profile (seed case C).

Simulates one unforced baseline of the seed's case C with tooth errors (the set-up of
``benchmarks/seed_case.py``: Psi = pi, 1.2e-4 rad RMS, tooth seed 7; torque noise off), and fits
the profile beyond the eccentricity sinusoid (``identify.tooth_error_profile``) from four pairs of
angles: both true (unquantised), only the drive quantised, only the driven quantised, and both
quantised as a run-set has them.  Prints, per harmonic, the measured amplitude over the true
profile's and the phase difference.  The truth is the simulator's own profile
(``rig_sim.tooth_error_profile``); this is a benchmark, not a test, and nothing here feeds the
analysis.

At 40,000 counts per revolution, 1 Hz and 1 kHz the drive advances exactly 40 counts per sample,
so its reading does not dither: the drive's yield to the mesh (0.17 counts at 18 per revolution)
is read by what amounts to a one-bit quantiser around a grid phase set by its static lag, the same
in every run.  The driven encoder sweeps slowly through the counts with the eccentricity sinusoid,
so its error repeats every revolution too.  Neither averages out over revolutions or runs.

    .venv/bin/python benchmarks/bench_quantised_profile.py [--harmonics 4,5,18,36,54] [--baseline-s 20] [--counts N]
        [--forced-runs 8]
    .venv/bin/python benchmarks/bench_quantised_profile.py --runset OUT/runset   # seed_case.py --keep-runset --out OUT

``--forced-runs N`` adds the session-10 comparison: N forced runs of the same set-up analysed as a
run-set would be (``discrepancy.analyse_run``), and the boundary measured in the baselines and in the
forced runs' contact phases (``compliant_drive.boundary_from_forced_contact``) compared with the truth.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from gear_rattle_analysis import dte, identify
from gear_rattle_analysis.motion import SweepSchedule
from gear_rattle_analysis.params import RigConfig, SimulatedEffects
from gear_rattle_analysis.rig_sim import simulate_run, tooth_error_profile


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--harmonics", default="4,5,18,36,54", help="harmonics per revolution to print")
    p.add_argument("--baseline-s", type=float, default=20.0, help="baseline length [s] (first 5 s skipped)")
    p.add_argument("--tooth-rms-rad", type=float, default=1.2e-4)
    p.add_argument("--counts", type=int, default=None,
                   help="encoder counts per revolution instead of the seed rig's 40,000 (e.g. 40960: 40.96 per sample)")
    p.add_argument("--forced-runs", type=int, default=0, metavar="N",
                   help="also simulate N forced runs (eps 0.40 / 0.42, phases spread; 10 s baseline, 20 s forcing) and "
                        "compare the analysis' two boundaries, the baselines' and the forced runs' contact phases', "
                        "with the true profile")
    p.add_argument("--runset", metavar="DIR", default=None,
                   help="instead: compare the two boundaries on this run-set of the project's simulated rig with tooth "
                        "errors of --tooth-rms-rad and --tooth-seed (e.g. benchmarks/seed_case.py --keep-runset's "
                        "OUT/runset)")
    p.add_argument("--tooth-seed", type=int, default=7, help="the simulator's tooth-error seed (with --runset)")
    args = p.parse_args(argv)
    if args.runset is not None:
        from gear_rattle_analysis.inputs import InputError, runs_from_runset

        try:
            data = runs_from_runset(Path(args.runset))
        except (InputError, OSError, ValueError) as exc:
            p.error(f"--runset {args.runset}: {exc}")
        try:
            ks = [int(k) for k in args.harmonics.split(",")]
        except ValueError:
            p.error(f"--harmonics: expected comma-separated integers, got {args.harmonics!r}")
        _compare_boundaries(data.runs, data.rig, args.tooth_rms_rad, args.tooth_seed, ks, True)
        return 0
    if args.forced_runs < 0 or args.forced_runs == 1:
        p.error(f"--forced-runs: 0 (off) or at least 2 runs; got {args.forced_runs}")
    try:
        ks = [int(k) for k in args.harmonics.split(",")]
    except ValueError:
        p.error(f"--harmonics: expected comma-separated integers, got {args.harmonics!r}")
    if not args.baseline_s > 6.0:
        p.error(f"--baseline-s: the first 5 s are skipped, so it must exceed 6 s; got {args.baseline_s:g}")
    base = RigConfig()
    cfg = dataclasses.replace(base, rig=dataclasses.replace(base.rig, alignment_rad=math.pi),
                              effects=SimulatedEffects(tooth_error_rms_rad=args.tooth_rms_rad, tooth_error_seed=7),
                              noise=dataclasses.replace(base.noise, torque_noise_nm=0.0))
    if args.counts is not None:
        cfg = dataclasses.replace(cfg, rig=dataclasses.replace(cfg.rig, encoder_counts_per_rev=args.counts))
    rig = cfg.rig
    t0 = time.perf_counter()
    rec = simulate_run(cfg, SweepSchedule([0.39], [0.0], 1.0, args.baseline_s, 1.0, 1.0)[0], seed=1)
    t_sim = time.perf_counter() - t0
    t = rec.time_s
    sel = (t > 5.0) & (t < args.baseline_s)
    true_cos, true_sin = tooth_error_profile(rig.teeth, args.tooth_rms_rad, 7, "pos")
    print(f"case C baseline, {sel.sum()} samples ({t_sim:.1f} s to simulate); "
          f"{rig.encoder_counts_per_rev} counts/rev at {rig.sample_rate_hz:g} Hz and 1 Hz: "
          f"{rig.encoder_counts_per_rev / rig.sample_rate_hz:g} counts per sample")
    q1_err = (rec.drive_angle_rad - rec.true_drive_angle_rad)[sel] / rig.encoder_resolution_rad
    print(f"drive reading's quantisation error: mean {q1_err.mean():+.3f}, std {q1_err.std():.3f} counts "
          f"(uniform: std {1 / math.sqrt(12):.3f})")
    pairs = [("true angles", rec.true_drive_angle_rad, rec.true_driven_angle_rad),
             ("drive quantised", rec.drive_angle_rad, rec.true_driven_angle_rad),
             ("driven quantised", rec.true_drive_angle_rad, rec.driven_angle_rad),
             ("both quantised", rec.drive_angle_rad, rec.driven_angle_rad)]
    print(f"{'angles':>18} " + " ".join(f"{'k=' + str(k) + ' ratio':>11} {'dphase':>7}" for k in ks))
    for label, th1, th2 in pairs:
        fit = dte.fit_eccentricity(th1[sel], (th1 - th2)[sel], t[sel], 1.0)
        x = dte.dynamic_transmission_error(fit, th1, th2)[sel]
        prof = identify.tooth_error_profile(th1[sel], x - x.mean(), rig.teeth)
        cells = []
        for k in ks:
            i = np.nonzero(prof.harmonics == k)[0]
            if not i.size or k >= true_cos.size:
                cells.append(f"{'n/a':>11} {'':>7}")
                continue
            zm = complex(prof.cos[i[0]], -prof.sin[i[0]])
            zt = complex(true_cos[k], -true_sin[k])
            cells.append(f"{abs(zm) / abs(zt):>11.3f} {np.angle(zm / zt):>+7.3f}")
        print(f"{label:>18} " + " ".join(cells))
    print("(the true angles' deviation from 1 is the contact's and the drive's dynamic deflection, which the "
          "analysis' boundary correction removes; what quantisation adds, it cannot)")
    if args.forced_runs:
        _compare_boundaries(_simulated_runs(cfg, args.forced_runs), cfg.rig, args.tooth_rms_rad, 7, ks, False)
    return 0


def _simulated_runs(cfg, n_runs: int) -> list:
    """N forced runs of the seed case's set-up (eps 0.40 / 0.42, phases spread; 10 s baseline, 20 s forcing)."""
    from gear_rattle_analysis import discrepancy

    runs = []
    for i in range(n_runs):
        eps, ph = (0.40, 0.42)[i % 2], 2.0 * math.pi * (i // 2) / max(n_runs // 2, 1)
        rec = simulate_run(cfg, SweepSchedule([eps], [ph], 1.0, 10.0, 2.0, 20.0)[0], seed=3 + i)
        runs.append(discrepancy.MeasuredRun(f"r{i}", eps, ph, 1.0, 10.0, 2.0, 20.0, rec.time_s, rec.drive_angle_rad,
                                            rec.driven_angle_rad))
    return runs


def _compare_boundaries(runs, rig, tooth_rms_rad: float, tooth_seed: int, ks, find_frame: bool) -> None:
    """The analysis' boundary from the baselines and from the forced runs' contact phases, against the truth.

    ``find_frame``: the runs' angles have arbitrary zeros (a run-set), so the truth is rotated into the
    first run's frame by the shift that correlates it best with the *baselines'* boundary (which can
    only favour that one)."""
    from gear_rattle_analysis import discrepancy
    from gear_rattle_analysis.discrepancy import tooth_boundaries
    from gear_rattle_analysis.predict import ModelChoices

    t0 = time.perf_counter()
    analyses = [discrepancy.analyse_run(r, rig) for r in runs]
    bp = tooth_boundaries.baseline_profiles(analyses, rig)
    choices = ModelChoices()
    compliance = {a.run.id: bp.compliance.get(round(a.run.rotation_hz, 6)) for a in analyses}
    a0 = analyses[0]
    compliant = all(c is not None for c in compliance.values())
    base = tooth_boundaries.contact_boundary(bp.relative[a0.run.id], bp.drive[a0.run.id], a0.run.rotation_hz, rig,
                                             choices, compliant)
    t1 = time.perf_counter()
    fc = tooth_boundaries.forced_contact_boundary(analyses, rig, choices, base.harmonics,
                                                  compliance[a0.run.id] if compliant else None)
    t_fc = time.perf_counter() - t1
    print(f"\n{len(runs)} forced runs (identified in {t1 - t0:.1f} s, forced-contact fit {t_fc:.1f} s); boundaries in "
          f"run {a0.run.id}'s drive angle against the true profile (drive compliance "
          f"{'identified' if compliant else 'not identified'}):")
    tc, ts = tooth_error_profile(rig.teeth, tooth_rms_rad, tooth_seed, "pos")
    h = base.harmonics
    zt = np.array([complex(tc[k], -ts[k]) if k < tc.size else 0j for k in h])
    if find_frame:
        truth = identify.ToothErrorProfile(h, zt.real, -zt.imag, 0.0, 0.0, 0.0, 1, 0.0, 0.0, 0)
        shifts = np.linspace(-math.pi, math.pi, 8001)
        best = max(shifts, key=lambda x: identify.profile_correlation(identify.rotated_profile(truth, x), base))
        fine = np.linspace(best - 1e-3, best + 1e-3, 201)
        best = max(fine, key=lambda x: identify.profile_correlation(identify.rotated_profile(truth, x), base))
        rt = identify.rotated_profile(truth, best)
        zt = rt.cos - 1j * rt.sin
    rows = [("baselines", base)]
    if fc is not None:
        rows.append(("forced contact", identify.rotated_profile(fc.profile, a0.fit.phase_rad)))
        print(f"forced contact: {fc.n_samples} samples in the fit, {fc.contact_share:.0%} of the forced samples in "
              f"contact, residual {fc.residual_rms_rad / rig.encoder_resolution_rad:.3f} counts")
    else:
        print("forced contact: not determined (too few contact samples or part of the revolution never in contact)")
    print(f"{'boundary':>18} " + " ".join(f"{'k=' + str(k) + ' ratio':>11} {'dphase':>7}" for k in ks)
          + f" {'RMS error':>10} {'correlation':>11}")
    for label, prof in rows:
        z = prof.cos - 1j * prof.sin
        cells = []
        for k in ks:
            i = np.nonzero(h == k)[0]
            if not i.size or abs(zt[i[0]]) == 0:
                cells.append(f"{'n/a':>11} {'':>7}")
                continue
            cells.append(f"{abs(z[i[0]]) / abs(zt[i[0]]):>11.3f} {np.angle(z[i[0]] / zt[i[0]]):>+7.3f}")
        rel = float(np.sqrt(np.sum(np.abs(z - zt) ** 2) / np.sum(np.abs(zt) ** 2)))
        corr = float(np.real(np.sum(z * np.conj(zt))) / math.sqrt(float(np.sum(np.abs(z) ** 2) * np.sum(np.abs(zt) ** 2))))
        print(f"{label:>18} " + " ".join(cells) + f" {rel:>10.3f} {corr:>11.4f}")


if __name__ == "__main__":
    raise SystemExit(main())
