"""Benchmark: run ``./rattle analyse`` on run-sets from the independent simulator (foreign_rig.py).

For each hidden effect and seed: an eps x phase sweep (eps relative to the critical amplitude of
the linear theory, eps_c = delta / sqrt(4 pi^2 + delta^2), so that some runs rattle and some do
not), simulated by ``foreign_rig``, written as a gear-rattle-runset/1 directory, analysed by the
project's CLI in a subprocess.  The hidden truth lives only in this process (and in the summary
JSON written next to, not inside, the run-set).  Prints a confusion matrix (hidden vs named), the
gain per scenario, the identified parameter against the hidden value, and wall times.

    ./rattle exec python benchmarks/bench_foreign_runsets.py --seeds 2 --out /tmp/foreign/default
    ./rattle exec python benchmarks/bench_foreign_runsets.py --seeds 1 --long --out /tmp/foreign/long
    ./rattle exec python benchmarks/bench_foreign_runsets.py --convergence
    ./rattle exec python benchmarks/bench_foreign_runsets.py --reanalyse /tmp/foreign/wide

``--reanalyse DIR`` runs the current analysis again on the run-sets stored under DIR (its
summary.json holds the hidden truth) and prints the same tables: the way to measure a change of
the analysis on the same data.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from gear_rattle_analysis.simulators import foreign_rig as fr

ROOT = Path(__file__).resolve().parent.parent
EFFECTS = ("none", "tooth_errors", "servo_tracking", "coulomb_friction", "damping")
PARAM_KEY = {"tooth_errors": "tooth_error_rms_rad", "servo_tracking": "drive_tracking_gain",
             "coulomb_friction": "friction_torque_nm", "damping": "damping_nms_per_rad"}
EPS_FACTORS = (0.85, 0.96, 1.02, 1.07, 1.15)
PHASE0 = 0.3654


def rig_and_physics(name: str) -> tuple[fr.Rig, fr.Physics, float]:
    if name == "seed":
        return fr.Rig(), fr.Physics(), 1.0
    if name == "variant":
        rig = fr.Rig(teeth=24, module_m=0.005, pressure_angle_rad=0.3490658504, centre_distance_m=0.1225,
                     backlash_rad=0.02, eccentricity_drive_m=3.0e-5, eccentricity_driven_m=6.0e-5,
                     alignment_rad=1.2, damping_nms_per_rad=0.012, driven_inertia_kgm2=4.0e-3,
                     driven_mass_kg=0.8, encoder_counts_per_rev=20000, sample_rate_hz=1000.0)
        return rig, fr.Physics(ste_model="involute", random_start_angle=True), 1.5
    raise ValueError(name)


def draw_hidden(effect: str, seed: int, nominal_c: float) -> tuple[fr.Hidden, float | None]:
    """Hidden truth of a scenario and the value the analysis should identify (if any)."""
    rng = np.random.default_rng([seed, EFFECTS.index(effect), 7919])
    h = fr.Hidden(effect=effect, tooth_seed=int(rng.integers(0, 2 ** 31)))
    truth = None
    if effect == "tooth_errors":
        h.tooth_error_rms_rad = float(rng.uniform(1.0e-4, 1.5e-4))
        truth = h.tooth_error_rms_rad
    elif effect == "servo_tracking":
        h.servo_bandwidth_hz = float(rng.uniform(4.0, 8.0))
        truth = None  # gain at the forcing frequency is filled in by the caller
    elif effect == "coulomb_friction":
        h.friction_torque_nm = float(rng.uniform(3e-3, 8e-3))
        truth = h.friction_torque_nm
    elif effect == "damping":
        lo = (seed % 2 == 0)
        h.damping_factor = float(rng.uniform(0.75, 0.88) if lo else rng.uniform(1.12, 1.3))
        truth = nominal_c * h.damping_factor
    return h, truth


def lowpass_response(f_hz: float, fb_hz: float, zeta: float) -> complex:
    r = f_hz / fb_hz
    return 1.0 / complex(1.0 - r * r, 2.0 * zeta * r)


def build_scenario(effect: str, seed: int, rigname: str, durations: tuple[float, float, float],
                   out: Path, contact_stiffness: float | None = None,
                   eps_factors: tuple[float, ...] = EPS_FACTORS) -> dict:
    rig, phys, rot = rig_and_physics(rigname)
    if contact_stiffness:
        phys.contact_stiffness_nm_per_rad = contact_stiffness
    hidden, truth = draw_hidden(effect, seed, rig.damping_nms_per_rad)
    if effect == "servo_tracking":
        hresp = lowpass_response(rot, hidden.servo_bandwidth_hz, hidden.servo_damping_ratio)
        truth = abs(hresp)
    sim = fr.ForeignRig(rig, hidden, phys)
    eps_c = fr.critical_eps(rig, rot)
    runs, arrays = [], []
    base, ramp, forcing = durations
    t0 = time.perf_counter()
    idx = 0
    for fe in eps_factors:
        for kp in range(4):
            phase = (PHASE0 + kp * math.pi / 2) % (2 * math.pi)
            run = fr.RunSpec(f"r{idx:02d}", round(fe * eps_c, 4), round(phase, 4), rot, base, ramp, forcing)
            rng = np.random.default_rng([seed, EFFECTS.index(effect), idx, 104729])
            start = float(rng.uniform(0, 2 * math.pi)) if phys.random_start_angle else 0.0
            t, th1, th2 = sim.simulate_true(run, start_angle_rad=start)
            arrays.append((t, sim.encoder(th1, rng), sim.encoder(th2, rng)))
            runs.append(run)
            idx += 1
    t_sim = time.perf_counter() - t0
    rs_dir = out / "runset"
    t0 = time.perf_counter()
    fr.write_runset(rs_dir, rig, runs, arrays,
                    description=f"foreign-rig benchmark run-set ({rigname} rig), {len(runs)} runs, eps x phase sweep")
    t_write = time.perf_counter() - t0
    info = {"effect": effect, "seed": seed, "rig": rigname, "hidden": asdict(hidden), "truth_param": truth,
            "eps_c": eps_c, "eps": sorted({r.epsilon_rad for r in runs}), "durations": durations,
            "sim_s": t_sim, "write_s": t_write, "n_runs": len(runs), "runset": str(rs_dir)}
    if effect == "servo_tracking":
        info["servo_phase_lag_rad"] = -math.atan2(hresp.imag, hresp.real)
    if effect == "tooth_errors":
        info["tooth_rms_pos_flank"] = float(np.sqrt(np.mean(sim.tooth_pos ** 2)))
    return info


def run_analysis(info: dict, out: Path) -> dict:
    rep_dir = out / "report"
    cmd = [str(ROOT / "rattle"), "analyse", info["runset"], "--out", str(rep_dir), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.run(["nice", "-n", "10", *cmd], capture_output=True, text=True, cwd=ROOT)
    info["analyse_s"] = time.perf_counter() - t0
    info["returncode"] = proc.returncode
    info["stderr_tail"] = proc.stderr[-3000:]
    rp = rep_dir / "report.json"
    if proc.returncode != 0 or not rp.exists():
        info["named"] = "FAILED"
        return info
    rep = json.loads(rp.read_text())
    info["named"] = rep.get("cause")
    info["gain"] = rep.get("gain")
    info["error_baseline_rad"] = rep.get("error_baseline_rad")
    info["error_extended_rad"] = rep.get("error_extended_rad")
    info["notes"] = rep.get("notes")
    cands = rep.get("candidates") or {}
    info["candidates"] = {k: {kk: v.get(kk) for kk in ("score", "significant", "evidence", "parameters", "error_rad")
                              if kk in v} if isinstance(v, dict) else v for k, v in cands.items()}
    eff = info["effect"]
    key = PARAM_KEY.get(eff)
    if key and isinstance(cands.get(eff), dict):
        info["identified_param"] = (cands[eff].get("parameters") or {}).get(key)
    return info


def fmt(v, f="{:.4g}"):
    return "n/a" if v is None else (f.format(v) if isinstance(v, (int, float)) else str(v))


def print_summary(results: list[dict]) -> None:
    names = list(EFFECTS) + ["FAILED"]
    print("\n=== confusion matrix (rows hidden, columns named) ===")
    print(f"{'hidden':>18} " + " ".join(f"{n[:10]:>10}" for n in names))
    for h in EFFECTS:
        row = [sum(1 for r in results if r["effect"] == h and r.get("named") == n) for n in names]
        if sum(row) == 0:
            continue
        other = sum(1 for r in results if r["effect"] == h and r.get("named") not in names)
        print(f"{h:>18} " + " ".join(f"{c:>10d}" for c in row) + (f"  (other: {other})" if other else ""))
    ok = sum(1 for r in results if r.get("named") == r["effect"])
    print(f"correct: {ok}/{len(results)}")
    print("\n=== per scenario ===")
    print(f"{'effect':>16} {'seed':>4} {'rig':>7} {'named':>16} {'gain':>7} {'err_base':>9} {'err_ext':>9} "
          f"{'param key':>20} {'hidden':>10} {'identified':>10} {'rel.err':>8} {'sim s':>6} {'ana s':>6}")
    for r in results:
        key = PARAM_KEY.get(r["effect"], "-")
        tv, iv = r.get("truth_param"), r.get("identified_param")
        rel = (iv - tv) / tv if isinstance(tv, (int, float)) and isinstance(iv, (int, float)) and tv else None
        print(f"{r['effect']:>16} {r['seed']:>4} {r['rig']:>7} {str(r.get('named')):>16} {fmt(r.get('gain'), '{:.3f}'):>7} "
              f"{fmt(r.get('error_baseline_rad'), '{:.2e}'):>9} {fmt(r.get('error_extended_rad'), '{:.2e}'):>9} "
              f"{key:>20} {fmt(tv):>10} {fmt(iv):>10} {fmt(rel, '{:+.1%}'):>8} {r['sim_s']:>6.1f} "
              f"{r.get('analyse_s', float('nan')):>6.1f}")


def convergence(out: Path) -> None:
    """Step-size convergence of the foreign rig on rattling runs (vs n_sub = 320)."""
    rig, phys, rot = rig_and_physics("seed")
    cases = [("none", fr.Hidden(), 0.45), ("tooth_errors", fr.Hidden(effect="tooth_errors",
             tooth_error_rms_rad=1.25e-4, tooth_seed=5), 0.41)]
    for name, hid, eps in cases:
        sim = fr.ForeignRig(rig, hid, phys)
        run = fr.RunSpec("c", eps, 1.9503, rot, 6.0, 1.0, 20.0)
        _, a_ref, b_ref = sim.simulate_true(run, substeps=320)
        tab = np.linspace(0, 2 * np.pi, sim.n, endpoint=False)
        spf = lambda th, tab=tab, spos=sim.spos: np.interp(th % (2 * np.pi), tab, spos)  # noqa: E731
        t = np.arange(len(a_ref)) / rig.sample_rate_hz
        amp_ref = fr.disconnection_amplitudes(t, a_ref, b_ref, rig, spf, run)
        print(f"convergence {name} eps={eps}: reference n_sub=320 (h=3.1 us), mean amplitude {amp_ref.mean():.5f} rad")
        for ns in (5, 10, 20, 40, 80, 160):
            t0 = time.perf_counter()
            _, a, b = sim.simulate_true(run, substeps=ns)
            dt = time.perf_counter() - t0
            amp = fr.disconnection_amplitudes(t, a, b, rig, spf, run)
            dx = np.abs((a - b) - (a_ref - b_ref))
            first = t < run.baseline_s + run.ramp_s + 5.0
            print(f"  n_sub={ns:4d} h={1e6 / (rig.sample_rate_hz * ns):6.1f} us  max|dx| all {dx.max():.2e} rad, "
                  f"first 5 s forced {dx[first].max():.2e} rad, max |d amplitude| {np.abs(amp - amp_ref).max():.2e} rad"
                  f"  ({dt:.2f} s)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--out", default="/tmp/foreign/default")
    ap.add_argument("--effects", default=",".join(EFFECTS))
    ap.add_argument("--long", action="store_true", help="baseline 20 s, ramp 2 s, forcing 40 s")
    ap.add_argument("--rig", default="seed", choices=["seed", "variant"])
    ap.add_argument("--convergence", action="store_true", help="only the step-size convergence check")
    ap.add_argument("--reanalyse", metavar="DIR", default=None,
                    help="analyse again the run-sets of an earlier --out DIR (nothing simulated; summary "
                         "written to DIR/summary_reanalysed.json)")
    ap.add_argument("--eps-factors", default=",".join(str(f) for f in EPS_FACTORS),
                    help="eps levels as multiples of the nominal critical eps_c (default %(default)s)")
    ap.add_argument("--contact-stiffness", type=float, default=None,
                    help="ablation: override the foreign rig's contact stiffness, N m/rad (default 1e4)")
    args = ap.parse_args()
    out = Path(args.out)
    if args.convergence:
        convergence(out)
        return 0
    if args.reanalyse:
        base = Path(args.reanalyse)
        if not (base / "summary.json").is_file():
            print(f"bench_foreign_runsets: --reanalyse {base}: no summary.json there (an earlier --out DIR "
                  "holds one)", file=sys.stderr)
            return 2
        stored = json.loads((base / "summary.json").read_text())
        results = []
        t_all = time.perf_counter()
        for info in stored:
            sdir = Path(info["runset"]).parent
            fresh = {k: v for k, v in info.items() if k in ("effect", "seed", "rig", "hidden", "truth_param", "eps_c",
                                                            "eps", "durations", "sim_s", "write_s", "n_runs", "runset")}
            fresh = run_analysis(fresh, sdir.parent / (sdir.name + "_reanalysed"))
            results.append(fresh)
            print(f"[{time.strftime('%H:%M:%S')}] {fresh['effect']:>16} seed {fresh['seed']} {fresh['rig']}: named "
                  f"{fresh.get('named')} (was {info.get('named')}), gain {fmt(fresh.get('gain'), '{:.3f}')} (was "
                  f"{fmt(info.get('gain'), '{:.3f}')}), param {fmt(fresh.get('identified_param'))} vs hidden "
                  f"{fmt(fresh.get('truth_param'))}", flush=True)
        (base / "summary_reanalysed.json").write_text(json.dumps(results, indent=1, default=str))
        print_summary(results)
        print(f"\nwall time: {time.perf_counter() - t_all:.1f} s")
        return 0
    durations = (20.0, 2.0, 40.0) if args.long else (6.0, 1.0, 20.0)
    effects = [e.strip() for e in args.effects.split(",") if e.strip()]
    results = []
    summary_path = out / "summary.json"
    if summary_path.exists():
        results = json.loads(summary_path.read_text())
    done = {(r["effect"], r["seed"], r["rig"]) for r in results}
    t_all = time.perf_counter()
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for eff in effects:
            if (eff, seed, args.rig) in done:
                continue
            sdir = out / f"{args.rig}_{eff}_s{seed}"
            info = build_scenario(eff, seed, args.rig, durations, sdir, args.contact_stiffness,
                                  tuple(float(f) for f in args.eps_factors.split(",")))
            info["contact_stiffness_nm_per_rad"] = args.contact_stiffness or fr.Physics().contact_stiffness_nm_per_rad
            info = run_analysis(info, sdir)
            results.append(info)
            print(f"[{time.strftime('%H:%M:%S')}] {eff:>16} seed {seed} {args.rig}: named {info.get('named')}, "
                  f"gain {fmt(info.get('gain'), '{:.3f}')}, param {fmt(info.get('identified_param'))} vs hidden "
                  f"{fmt(info.get('truth_param'))}; sim {info['sim_s']:.1f} s, analyse {info['analyse_s']:.1f} s",
                  flush=True)
            out.mkdir(parents=True, exist_ok=True)
            summary_path.write_text(json.dumps(results, indent=1, default=str))
    print_summary(results)
    print(f"\nwall time this invocation: {time.perf_counter() - t_all:.1f} s; summary: {summary_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
