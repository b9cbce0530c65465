"""Benchmark of the exact event-driven solver (``gear_rattle_analysis.solver``) against scipy solve_ivp.

Map: 64 x 64 points over (eps, phase), 60 forcing periods each, stiff contact kappa = 1e5,
delta = 2.7, beta = 0.015 rad.  H and J from a stand-in for the geometry module (Eqs. 38-41
with the eccentricity sinusoid reduced to one complex amplitude)::

    H = 2 pi sqrt(4 pi^2 + delta^2) |eps e^{i phi} + i a e^{i d}|,
    J = arg(eps e^{i phi} + i a e^{i d}) + arg(-2 pi + i delta),   a = 2e-3 rad, d = 0.

Reference: ``solve_ivp`` RK45 (rtol 1e-9, atol 1e-12) with terminal region events and restarts
(``solver.simulate_reference``) on 3 points of the map: CPU time per point (process time, less
sensitive than wall time to other jobs on a shared machine), speed ratio, max |dx|
over the first two periods, and agreement of the mean amplitude over the last 20 periods
within its standard error.

Usage::

    python benchmarks/bench_solver.py           # full run (~several minutes, RK45 dominates)
    python benchmarks/bench_solver.py --quick   # 16 x 16 map, 20 periods, 2 reference points
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

try:
    from gear_rattle_analysis import solver
except ImportError:  # running from a checkout without an installed package
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "analysis", "src"))
    from gear_rattle_analysis import solver

DELTA = 2.7
BETA_RAD = 0.015
KAPPA = 1e5
A_RAD = 2e-3
D_RAD = 0.0


def forcing_from_eps(eps_rad: np.ndarray, phase_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stand-in for the geometry module: H, J (Eqs. 38-41 form) from drive amplitude and phase."""
    z = eps_rad * np.exp(1j * phase_rad) + 1j * A_RAD * np.exp(1j * D_RAD)
    H = 2.0 * np.pi * math.sqrt(4.0 * np.pi**2 + DELTA**2) * np.abs(z)
    J = np.angle(z) + np.angle(-2.0 * np.pi + 1j * DELTA)
    return H, J


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="16 x 16 map, 20 periods, 2 reference points")
    ap.add_argument("--n-ref", type=int, default=None, help="number of solve_ivp reference points")
    args = ap.parse_args(argv)
    n_grid = 16 if args.quick else 64
    n_periods = 20 if args.quick else 60
    n_ref = args.n_ref if args.n_ref is not None else (2 if args.quick else 3)
    n_last = min(20, n_periods // 2)

    eps = np.linspace(0.39, 0.46, n_grid)
    phase = np.linspace(0.0, 2.0 * np.pi, n_grid)
    E, P = np.meshgrid(eps, phase, indexing="ij")
    H, J = forcing_from_eps(E.ravel(), P.ravel())
    base = solver.ModelSpec(DELTA, BETA_RAD, solver.paper_forcing(DELTA, 1.0, 0.0), "stiff", kappa=KAPPA)
    hc = solver.critical_forcing(DELTA)

    t = time.perf_counter()
    solver.simulate_batch(base, 2, H=H[:2], J_rad=J[:2])
    solver.simulate(solver.ModelSpec(DELTA, BETA_RAD, solver.paper_forcing(DELTA, H[0], J[0]), "stiff"), 1)
    t_compile = time.perf_counter() - t

    t = time.perf_counter()
    c = time.process_time()
    amps = solver.simulate_batch(base, n_periods, H=H, J_rad=J)
    t_map = time.perf_counter() - t
    c_map = time.process_time() - c  # CPU seconds of this process (all threads)
    n_pts = H.size
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} (shared machine)")
    print(f"H / H_crit over the map: {H.min() / hc:.4f} .. {H.max() / hc:.4f}")
    print(f"JIT compile (or cache load) time: {t_compile:.2f} s")
    print(
        f"map {n_grid} x {n_grid} x {n_periods} periods: {t_map:.3f} s wall  "
        f"({t_map / n_pts * 1e3:.3f} ms per point, {t_map / (n_pts * n_periods) * 1e6:.1f} us per period)"
    )
    print(
        f"  CPU time of the map: {c_map:.3f} s (all threads) -> {c_map / 2:.3f} s wall on 2 free cores; "
        f"{c_map / n_pts * 1e3:.3f} ms CPU per point"
    )
    print(
        f"  NaN points: {int(np.isnan(amps).any(axis=1).sum())}, mean amplitude (last {n_last}): "
        f"{np.nanmean(amps[:, -n_last:]):.5f} rad"
    )

    # reference points: the paper's quoted trajectories sit at eps = 0.43 with phases 0.3654, 1.9503, 4.3072
    ref_eps = 0.43
    ref_phases = [0.3654, 1.9503, 4.3072][:n_ref]
    rows = []
    work = []
    ts = np.linspace(0.0, 2.0, 2001)
    for ph in ref_phases:
        h, j = forcing_from_eps(np.array([ref_eps]), np.array([ph]))
        spec = solver.ModelSpec(DELTA, BETA_RAD, solver.paper_forcing(DELTA, float(h[0]), float(j[0])), "stiff")
        reps = 20
        t = time.process_time()
        for _ in range(reps):
            r = solver.simulate(spec, n_periods, sample_tau=ts)
        t_ev = (time.process_time() - t) / reps
        t = time.process_time()
        rr = solver.simulate_reference(spec, n_periods, method="RK45", rtol=1e-9, atol=1e-12, sample_tau=ts)
        t_ivp = time.process_time() - t
        dx = float(np.nanmax(np.abs(r.samples_x - rr.samples_x)))
        a1 = r.amplitudes_rad[-n_last:]
        a2 = rr.amplitudes_rad[-n_last:]
        se = math.sqrt(a1.var(ddof=1) / n_last + a2.var(ddof=1) / n_last)
        diff = abs(a1.mean() - a2.mean())
        rows.append((ph, float(h[0]) / hc, t_ev, t_ivp, t_ivp / t_ev, dx, a1.mean(), a2.mean(), se, diff))
        work.append(r.n_evaluations / max(1, r.n_events))

    print()
    print(f"reference: solve_ivp RK45 rtol 1e-9 atol 1e-12, events + restart, eps = {ref_eps}, {n_periods} periods")
    hdr = (
        f"{'phase':>7} {'H/Hc':>7} {'exact CPU s':>11} {'RK45 CPU s':>10} {'ratio':>8} {'max|dx| 0-2':>12} "
        f"{'<a> exact':>10} {'<a> RK45':>10} {'SE':>9} {'|diff|/SE':>9}"
    )
    print(hdr)
    print("-" * len(hdr))
    for ph, hh, te, ti, ratio, dx, m1, m2, se, diff in rows:
        z = diff / se if se > 0 else (0.0 if diff == 0 else math.inf)
        print(
            f"{ph:7.4f} {hh:7.4f} {te:11.5f} {ti:10.2f} {ratio:8.0f} {dx:12.2e} {m1:10.6f} {m2:10.6f} {se:9.2e} {z:9.2f}"
        )
    ratios = [r[4] for r in rows]
    print()
    print("SUMMARY")
    print(f"  map wall time            : {t_map:.3f} s   (target < 5 s; machine load shared)")
    print(f"  map CPU time / 2 cores   : {c_map / 2:.3f} s")
    print(f"  JIT compile              : {t_compile:.2f} s (excluded)")
    print(
        f"  speed-up vs RK45 / point : min {min(ratios):.0f}x, median {float(np.median(ratios)):.0f}x (target >= 1000x)"
    )
    print(f"  max |dx| first 2 periods : {max(r[5] for r in rows):.2e} rad")
    print(f"  mean-amplitude agreement : max |diff|/SE = {max(r[9] / r[8] if r[8] > 0 else 0.0 for r in rows):.2f}")
    print(f"  closed-form evaluations  : {min(work):.1f} .. {max(work):.1f} per event (reference points)")
    print(f"  load average at the end  : {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
