"""The outputs of ``./rattle analyse``: report.json, report.md with figures, and the data behind them.

Figures (the seed's figure numbers in brackets):

* ``maps.png`` - measured, baseline-model and extended-model amplitude over eps and phase
  relative to the eccentricity sinusoid, and the residual map (Figs. 10, 11, 16);
* ``period_distributions.png`` - per-period amplitudes of the worst-predicted runs;
* ``trajectories.png`` - DTE over a few forcing periods and the state-space plot (x, x') of the
  worst runs, measured against both models (Figs. 3-5, 14, 15);
* ``ste_spectrum.png`` - spectrum of the static transmission error left after removing the
  eccentricity sinusoid (Figs. 2, 12);
* ``free_flight.png`` - driven-shaft deceleration against speed during disconnections.

Where this process may use two cores or more (:func:`gear_rattle_analysis.threads.worker_threads`),
the figures are drawn by two processes side by side: a forked child draws
:data:`FIGURES_IN_CHILD` while this process draws the others (drawing is Python under the GIL, so
threads would not share it).  The files are the same as when one process draws them all; what the
child cannot draw (an error, a crash, a hang) this process draws afterwards, so an error is raised
here as it would be with one process.

Data: ``maps.npz`` / ``maps.csv`` (per-run values and the gridded maps), ``periods.csv``
(every period of every run), ``ste_profiles.csv``.  Everything is written to a temporary
directory first and moved into place at the end, ``report.json`` last, so an interrupted run
never leaves output that looks complete.
"""

from __future__ import annotations

import contextlib
import csv
import gc
import json
import math
import os
import select
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import dte, threads
from .discrepancy import DiscrepancyResult
from .discrepancy.thresholds import COMBINED_MIN_DROP, COMBINED_TOLERANCE, MIN_GAIN
from .flight_sums import flight_sums
from .maps import AmplitudeMap, plot_map, scattered_map_grid

__all__ = ["write_report", "FIGURES_IN_CHILD"]

TWO_PI = 2.0 * math.pi
FIGURE_DPI = 100
PNG_COMPRESS_LEVEL = 3  # zlib level of the PNGs: the same pixels as the default 6, ~30 % less time, ~3 % larger
FIGURES_IN_CHILD = ("maps.png", "ste_spectrum.png")
"""The figures a forked child draws when two processes draw them (about half of the drawing time)."""
CHILD_TIMEOUT_FACTOR = 10.0
CHILD_TIMEOUT_MIN_S = 60.0
"""A child not done this long after this process' share of the figures (that share's time x the
factor, at least the minimum) is killed and its figures are drawn here."""


def _new_figure(figsize_in: tuple[float, float], nrows: int = 1, ncols: int = 1, **subplots_kw):
    """A figure of ``figsize_in`` inches drawn by its own Agg canvas, and its grid of axes.

    No pyplot: the figure is not registered in pyplot's list of open figures (nothing to close) and
    the process' pyplot backend is left as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize_in)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **subplots_kw)


def _tight_layout(fig) -> None:
    """Move the axes of ``fig`` where ``Figure.tight_layout()`` puts them, measuring each axes once.

    Matplotlib's tight layout measures the extent of every axes (ticks, labels, title) twice, the
    second time to fit them into the whole figure, with nothing moved in between: each axes'
    extent is kept from the first measurement for the second.  The engine is not attached to the
    figure, so ``savefig`` does not lay it out again (``tight_layout`` leaves a placeholder engine
    behind, for which ``savefig`` draws the whole figure once more, invisibly).
    """
    from matplotlib.layout_engine import TightLayoutEngine

    def measured_once(axes):
        extents = {}
        measure = axes.get_tightbbox

        def get_tightbbox(*args, **kwargs):
            key = (args, tuple(sorted(kwargs.items())))
            if key not in extents:
                extents[key] = measure(*args, **kwargs)
            return extents[key]

        return get_tightbbox

    for axes in fig.axes:
        axes.get_tightbbox = measured_once(axes)
    try:
        TightLayoutEngine().execute(fig)
    finally:
        for axes in fig.axes:
            del axes.get_tightbbox


def _save(fig, path: Path) -> None:
    """Lay ``fig`` out (:func:`_tight_layout`) and write it to the PNG ``path`` at :data:`FIGURE_DPI`
    (compressed at :data:`PNG_COMPRESS_LEVEL`)."""
    _tight_layout(fig)
    fig.savefig(path, dpi=FIGURE_DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def _per_run(result: DiscrepancyResult):
    ids = [a.run.id for a in result.analyses]
    eps = np.array([a.run.eps_rad for a in result.analyses])
    ph = np.array([np.mod(a.phase_rel_rad, TWO_PI) for a in result.analyses])
    meas = np.array([a.mean_amplitude_rad for a in result.analyses])
    base = np.array([result.baseline[i].mean_amplitude_rad for i in ids])
    ext = np.array([result.extended[i].mean_amplitude_rad for i in ids])
    return ids, eps, ph, meas, base, ext


def _fig_maps(result: DiscrepancyResult, path: Path, data_dir: Path) -> None:
    ids, eps, ph, meas, base, ext = _per_run(result)
    vmax = float(np.nanmax(np.concatenate([meas, base, ext]))) if len(ids) else 1e-3
    fields = {"measured": meas, "baseline model": base, f"extended model ({result.cause})": ext,
              "residual: measured - baseline": meas - base}
    fig, axes = _new_figure((12, 9), 2, 2)
    grids = {}
    for ax, (name, vals) in zip(axes.ravel(), fields.items(), strict=True):
        levels, grid_phase, grid = scattered_map_grid(eps, ph, vals)
        grids[name] = grid
        if levels.size >= 2:
            if name.startswith("residual"):
                lim = max(float(np.nanmax(np.abs(grid))), 1e-6) * 1e3
                cs = ax.contourf(grid_phase, levels, grid * 1e3, levels=np.linspace(-lim, lim, 21), cmap="RdBu_r")
                fig.colorbar(cs, ax=ax, label="measured - baseline (mrad)")
                ax.set_xlabel("forcing phase relative to eccentricity sinusoid (rad)")
                ax.set_ylabel("forcing amplitude eps (rad)")
                ax.set_title(name, fontsize=9)
            else:
                plot_map(ax, AmplitudeMap(levels, grid_phase, grid, np.ones_like(grid), "runs", name,
                                          result.rig.backlash_rad), vmax=vmax, show_hcrit=False)
        else:
            sc = ax.scatter(ph, eps, c=vals * 1e3, cmap="viridis")
            fig.colorbar(sc, ax=ax, label="amplitude (mrad)")
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("forcing phase relative to eccentricity sinusoid (rad)")
            ax.set_ylabel("forcing amplitude eps (rad)")
        ax.plot(ph, eps, "k.", ms=3)
    fig.suptitle("Disconnection amplitude: data vs models (dots: runs)")
    _save(fig, path)
    levels, grid_phase, _ = scattered_map_grid(eps, ph, meas)
    np.savez(data_dir / "maps.npz", run_id=np.array(ids), eps_rad=eps, phase_rel_rad=ph, measured_rad=meas,
             baseline_rad=base, extended_rad=ext, grid_eps_rad=levels, grid_phase_rel_rad=grid_phase,
             **{f"grid_{k.split(' ')[0].replace(':', '')}_rad": v for k, v in grids.items()})
    with (data_dir / "maps.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run_id", "eps_rad", "phase_rel_rad", "measured_rad", "baseline_rad", "extended_rad"])
        for row in zip(ids, eps, ph, meas, base, ext, strict=True):
            w.writerow([row[0]] + [f"{v:.6e}" for v in row[1:]])


def _worst(result: DiscrepancyResult, n: int = 3) -> list[int]:
    _, _, _, meas, base, _ = _per_run(result)
    err = np.abs(np.nan_to_num(base - meas))
    return [int(i) for i in np.argsort(-err)[:n]]


def _fig_periods(result: DiscrepancyResult, path: Path) -> None:
    worst = _worst(result, 4)
    fig, axes = _new_figure((4 * max(len(worst), 1), 4), 1, max(len(worst), 1), squeeze=False)
    for ax, i in zip(axes[0], worst, strict=False):
        a = result.analyses[i]
        data = [a.amplitudes_rad * 1e3, result.baseline[a.run.id].amplitudes_rad[dte.DEFAULT_TRANSIENT_PERIODS:] * 1e3,
                result.extended[a.run.id].amplitudes_rad[dte.DEFAULT_TRANSIENT_PERIODS:] * 1e3]
        ax.boxplot(data, tick_labels=["measured", "baseline", "extended"])
        for k, d in enumerate(data, start=1):
            ax.plot(np.full(d.size, k) + np.random.default_rng(k).uniform(-0.1, 0.1, d.size), d, ".", ms=3, alpha=0.6)
        ax.set_ylabel("per-period amplitude (mrad)")
        ax.set_title(f"{a.run.id}: eps {a.run.eps_rad:.3f}, phase_rel {a.phase_rel_rad:.2f}", fontsize=9)
    _save(fig, path)


def _fig_trajectories(result: DiscrepancyResult, path: Path) -> None:
    worst = _worst(result, 3)
    fig, axes = _new_figure((12, 3.2 * max(len(worst), 1)), len(worst) or 1, 2, squeeze=False)
    for row, i in enumerate(worst):
        a = result.analyses[i]
        r = a.run
        first = next((p for p in a.periods if p.period_index == dte.DEFAULT_TRANSIENT_PERIODS), None)
        if first is None:
            continue
        span = 3.0 / r.rotation_hz
        sel = (r.time_s >= first.start_time_s) & (r.time_s < first.start_time_s + span)
        tm = r.time_s[sel] - first.start_time_s
        xm = dte.moving_average(a.dte_rad)[sel]
        ax, ax2 = axes[row]
        ax.plot(tm, xm * 1e3, "k-", lw=1, label="measured")
        dt = np.gradient(r.time_s[sel]) if sel.sum() > 2 else np.ones(1)
        ax2.plot(xm * 1e3, np.gradient(xm) / dt, "k-", lw=0.8, label="measured")
        for name, pred, style in (("baseline", result.baseline[r.id], "C0--"), ("extended", result.extended[r.id], "C3-")):
            t0 = dte.DEFAULT_TRANSIENT_PERIODS / r.rotation_hz
            ps = (pred.time_s >= t0) & (pred.time_s < t0 + span)
            xp = pred.dte_rad[ps]
            ax.plot(pred.time_s[ps] - t0, xp * 1e3, style, lw=1, label=name)
            ax2.plot(xp * 1e3, np.gradient(xp) / np.gradient(pred.time_s[ps]), style, lw=0.8, label=name)
        ax.axhline(0, color="grey", lw=0.5)
        ax.axhline(-r_backlash(result) * 1e3, color="grey", lw=0.5, ls=":")
        ax.set_xlabel("time in steady state (s)")
        ax.set_ylabel("DTE x rel. positive flank (mrad)")
        ax.set_title(f"{r.id}: eps {r.eps_rad:.3f} rad, phase_rel {a.phase_rel_rad:.2f} rad", fontsize=9)
        ax.legend(fontsize=7)
        ax2.set_xlabel("x (mrad)")
        ax2.set_ylabel("x' (rad/s)")
        ax2.set_title("state space (eccentricity sinusoid removed)", fontsize=9)
    _save(fig, path)


def r_backlash(result: DiscrepancyResult) -> float:
    return result.rig.backlash_rad


def _fig_ste(result: DiscrepancyResult, path: Path, data_dir: Path) -> None:
    fig, (ax, ax2) = _new_figure((12, 4), 1, 2)
    specs = np.array([a.tooth.amplitude_spectrum() for a in result.analyses if a.tooth.cos.size])
    if specs.size:
        k = result.analyses[0].tooth.harmonics
        ax.semilogy(k, np.median(specs, axis=0) * 1e6, "k.-", label="median over runs")
        noise = np.median([a.tooth.coefficient_sigma_rad for a in result.analyses]) * 1e6
        ax.axhline(2 * noise, color="r", ls="--", label="2 sigma noise per harmonic")
        ax.axvline(result.rig.teeth, color="grey", ls=":", label="mesh frequency")
        ax.set_xlabel("harmonic of the rotation (per revolution)")
        ax.set_ylabel("STE amplitude beyond eccentricity (urad)")
        ax.legend(fontsize=8)
        ax.set_title("static transmission error spectrum, unforced baselines", fontsize=9)
        a = result.analyses[0]
        base = a.run.time_s < a.run.baseline_s
        th = a.run.drive_angle_rad[base]
        rev = (th - th[0]) / TWO_PI
        one = rev < 2.0
        ax2.plot(rev[one], dte.moving_average(a.dte_rad[base])[one] * 1e6, "k-", lw=0.7, label="measured (12-pt avg)")
        ax2.plot(rev[one], a.tooth(th[one]) * 1e6, "C3-", lw=1, label="fitted profile")
        ax2.set_xlabel("drive revolutions")
        ax2.set_ylabel("STE residual (urad)")
        ax2.set_title(f"{a.run.id}: baseline STE after removing the eccentricity sinusoid", fontsize=9)
        ax2.legend(fontsize=8)
        with (data_dir / "ste_profiles.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["run_id", "harmonic", "cos_rad", "sin_rad", "coefficient_sigma_rad"])
            for an in result.analyses:
                for kk, c, s in zip(an.tooth.harmonics, an.tooth.cos, an.tooth.sin, strict=True):
                    w.writerow([an.run.id, int(kk), f"{c:.6e}", f"{s:.6e}", f"{an.tooth.coefficient_sigma_rad:.3e}"])
    _save(fig, path)


def _flight_quadratic_fits(flights) -> tuple[np.ndarray, np.ndarray]:
    """Speed [rad/s] at mid-flight and deceleration [rad/s^2] of each free flight ``(t_s, angle_rad, ...)``.

    Both from the least-squares quadratic in time of the flight's angle (its end speeds from
    :func:`gear_rattle_analysis.flight_sums.flight_sums`: the speed is linear in time, so at
    mid-flight it is the mean of the ends' and the deceleration their difference over the
    duration).  A flight with fewer than 3 samples or no duration is left to ``np.polyfit``.
    """
    speed, decel = np.empty(len(flights)), np.empty(len(flights))
    arrays = [(np.asarray(f[0], dtype=float), np.asarray(f[1], dtype=float)) for f in flights]
    fitted = [i for i, (t, _) in enumerate(arrays) if t.size >= 3 and t[-1] > t[0]]
    ends = flight_sums([(*arrays[i], arrays[i][1]) for i in fitted], fit_gravity=False).end_speeds_rad_per_s
    for i, (v_start, v_end) in zip(fitted, ends, strict=True):
        t = arrays[i][0]
        speed[i], decel[i] = 0.5 * (v_start + v_end), (v_start - v_end) / (t[-1] - t[0])
    for i in sorted(set(range(len(flights))) - set(fitted)):
        t, th = arrays[i]
        c = np.polyfit(t - t[0], th, 2)
        speed[i], decel[i] = c[1] + c[0] * (t[-1] - t[0]), -2.0 * c[0]
    return speed, decel


def _fig_free_flight(result: DiscrepancyResult, path: Path) -> None:
    fig, ax = _new_figure((6, 4))
    speed, decel = _flight_quadratic_fits([f for a in result.analyses for f in a.flights])
    v_all, d_all = speed.tolist(), decel.tolist()
    if v_all:
        ax.plot(v_all, d_all, ".", ms=4, label="free-flight segments (quadratic fit)")
        v = np.linspace(min(v_all), max(v_all), 10)
        a_nom = result.rig.damping_nms_per_rad / result.rig.driven_inertia_kgm2
        ax.plot(v, a_nom * v, "k--", label="rig file damping, no friction")
        ff = result.free_flight
        if ff is not None:
            ax.plot(v, ff.a_per_s * v + ff.b_rad_per_s2, "C3-", label="identified c/I v + T_f/I")
        ax.legend(fontsize=8)
    ax.set_xlabel("driven shaft speed (rad/s)")
    ax.set_ylabel("deceleration (rad/s^2)")
    ax.set_title("driven gear free flight during disconnections", fontsize=9)
    _save(fig, path)


def _periods_csv(result: DiscrepancyResult, path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run_id", "source", "period_index", "start_time_s", "amplitude_rad", "far_flank_hit"])
        for a in result.analyses:
            for p in a.periods:
                w.writerow([a.run.id, "measured", p.period_index, f"{p.start_time_s:.4f}", f"{p.amplitude_rad:.6e}",
                            int(p.far_flank_hit)])
            for src, preds in (("baseline", result.baseline), ("extended", result.extended)):
                for p in preds[a.run.id].periods:
                    w.writerow([a.run.id, src, p.period_index, f"{p.start_time_s:.4f}", f"{p.amplitude_rad:.6e}",
                                int(p.far_flank_hit)])


def _headline(result: DiscrepancyResult, js: dict) -> list[str]:
    """The named cause(s) and the held-out errors, in a sentence."""
    errors = (f"held-out RMS error of the run amplitudes: baseline model "
              f"{1e3 * (js['error_baseline_rad'] or float('nan')):.3f} mrad, extended model "
              f"{1e3 * (js['error_extended_rad'] or float('nan')):.3f} mrad, gain {js['gain']:.3f}.")
    if len(result.causes) > 1:
        shares = ", ".join(f"`{c}` {100 * result.contributions[c]:.0f} %" for c in result.causes)
        return [f"**Named causes: {' + '.join(f'`{c}`' for c in result.causes)}** (several at once, modelled "
                f"together; share of the gain: {shares}); {errors}", ""]
    if result.cause == "unexplained":
        return [f"**Cause: `unexplained`**: the model misses the data by more than the measurement noise, and no "
                f"candidate, alone or combined, explains it (see below); {errors}", ""]
    return [f"**Named cause: `{result.cause}`**; {errors}", ""]


def _candidate_table(js: dict) -> list[str]:
    lines = ["| candidate | significant in data | statistic | threshold | limit | false-alarm rate | score (held-out gain) "
             "| error (mrad) | evidence |", "|---|---|---|---|---|---|---|---|---|"]

    def num(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    for name, c in js["candidates"].items():
        far = c.get("false_alarm_rate")
        far_text = ("n/a" if "statistic" not in c else "not calibrated" if far is None else
                    f"{far:.1%} (up to {c['false_alarm_ci95'][1]:.1%}, {c['false_alarm_sets']} sets)")
        det = c.get("detection") or {}
        if det.get("limit") is None:
            limit = "n/a"
        elif det["unit"].startswith("1 ("):  # a share: as a percentage, with what it is a share of
            limit = f"{100 * det['limit']:.3g} % {det['unit'][2:]}"
        else:
            limit = f"{det['limit']:.3g} {det['unit']}"
        lines.append(f"| `{name}` | {'yes' if c['significant'] else 'no'} | {num(c.get('statistic'), '.4g')} | "
                     f"{num(c.get('threshold'), '.4g')} | {limit} | {far_text} | "
                     f"{num(c['score'], '.3f')} | {num(None if c['error_rad'] is None else 1e3 * c['error_rad'], '.3f')} | "
                     f"{c['evidence']} |")
    return lines


def _causes_section(result: DiscrepancyResult, js: dict) -> list[str]:
    """Several causes: what each adds; the combinations tried."""
    d = js.get("discrepancy") or {}
    combos = d.get("combinations") or {}
    if not combos and len(result.causes) < 2:
        return []
    lines = ["", "## Several causes at once", "",
             "The candidates significant in the data were also modelled together: each one's change to the model "
             "(with its parameters from the training fold, as it uses them alone) applied on top of the others', "
             "and the runs predicted held out again. A cause counts only if leaving it out of the combination "
             f"lowers the held-out gain by at least {COMBINED_MIN_DROP:g}, and the combination is reported only if it "
             f"explains at least as much as the best single candidate (less {COMBINED_TOLERANCE:g}). A cause's share "
             "of the gain is how much gain is lost without it, divided by the sum of those losses over the causes.", ""]
    if combos:
        lines += ["| combination | score (held-out gain) | error (mrad) |", "|---|---|---|"]
        lines += [f"| {k} | {v['score']:.3f} | {1e3 * v['error_rad']:.3f} |" for k, v in combos.items()
                  if v["score"] is not None and v["error_rad"] is not None]
    if len(result.causes) > 1:
        lines += [""] + [f"- `{c}`: gain lost when left out {result.drops[c]:.3f}, share {100 * result.contributions[c]:.0f} %"
                         for c in result.causes]
    return lines


def _unexplained_section(result: DiscrepancyResult, js: dict) -> list[str]:
    """What is known about a discrepancy no candidate explains."""
    d = js.get("discrepancy") or {}
    lines = []
    if d:
        lines += ["", "## The discrepancy against the measurement noise", "",
                  f"Measurement noise alone would leave an RMS error of {1e3 * (d['noise_floor_rad'] or float('nan')):.3f} "
                  f"mrad between the measured and predicted amplitudes (from the scatter of each run's periods, measured "
                  f"and predicted); the baseline model misses by {d['error_over_noise'] or float('nan'):.1f}x that. "
                  f"It counts as a discrepancy beyond {d['min_error_over_noise']:g}x the noise and beyond "
                  f"{1e3 * d['practical_floor_rad']:.3f} mrad, {d['practical_floor_source']}: "
                  + ("it is one." if d["significant"] else "it is not.")]
        pk = d.get("free_flight_residual_peak")
        if pk is not None:
            lines += ["", f"The driven gear's free flights, refitted with harmonics of its angle, leave their strongest "
                      f"structure at order {pk['order']} of its rotation, {pk['amplitude_over_sigma']:.1f} standard "
                      f"errors, {pk['amplitude_rad_per_s2']:.3g} rad/s^2 "
                      f"({'significant' if pk['significant'] else 'not significant'}: it counts beyond "
                      f"{pk['threshold_sigma']:g} standard errors and {pk['min_amplitude_rad_per_s2']:.3g} rad/s^2, 2 % of "
                      "the viscous deceleration); a significant order is a torque on the driven shaft no candidate "
                      "models."]
    u = js.get("unexplained")
    if u is None:
        return lines
    lines += ["", "## Unexplained: what is known", "",
              "No candidate, alone or combined, explains the discrepancy; none is named rather than the nearest one.", ""]
    m = u["map"]
    if m["worst_run"] is not None:
        w = m["worst_run"]
        lines.append("- where on the map (measured minus baseline amplitude): by eps "
                     + ", ".join(f"{e} rad {1e3 * v:+.3f} mrad" for e, v in m["by_eps"].items())
                     + "; by phase relative to the sinusoid " + ", ".join(f"{q} {1e3 * v:+.3f} mrad"
                                                                           for q, v in m["by_phase_quadrant"].items())
                     + f"; worst run `{w['id']}` (eps {w['epsilon_rad']:.3f}, phase {w['phase_rel_rad']:.2f} rad) "
                     f"{1e3 * w['residual_rad']:+.3f} mrad")
    fp = u["forcing_period"]
    if fp["worst_bin"] is not None:
        lines.append(f"- in the forcing period: the measured and predicted DTE differ most in eighth {fp['worst_bin'] + 1} "
                     f"of {fp['bins']} from the period boundary ({100 * fp['worst_share']:.0f} % of the squared difference)")
    dw = u.get("free_flight_drags_with_torque")
    if dw is not None:
        lines.append(f"- the drags with the order-{dw['order']} torque fitted alongside ({dw['n_segments']} flights; "
                     f"torque {dw['torque_amplitude_rad_per_s2']:.3g} rad/s^2): c/I {dw['damping_ratio']:.3f} +- "
                     f"{dw['damping_ratio_sigma']:.3f} x the rig file's, dry deceleration {dw['dry_deceleration_share']:.2%} "
                     f"+- {dw['dry_deceleration_share_sigma']:.2%} of the viscous drag at the gross speed")
    for key, label in (("free_flight_spectrum_driven_angle", "driven"), ("free_flight_spectrum_drive_angle", "drive")):
        sp = u[key]
        if sp["orders"]:
            z = sp["amplitude_over_sigma"]
            top = sorted(range(len(z)), key=lambda i: -z[i])[:3]
            lines.append(f"- free-flight residual over the {label} angle ({sp['n_segments']} flights), strongest orders: "
                         + ", ".join(f"{sp['orders'][i]} ({z[i]:.1f} standard errors, {sp['amplitude_rad_per_s2'][i]:.3g} rad/s^2)"
                                     for i in top) + " (order 1: gravity, in the model)")
    return lines


def _markdown(result: DiscrepancyResult, js: dict, source: str) -> str:
    lines = [f"# Gear rattle discrepancy report: {source}", ""]
    lines += _headline(result, js)
    noise = js.get("measurement_noise_rms_rad")
    if noise is not None:
        lines += [f"Measurement noise (RMS standard error of a run's mean amplitude): {1e3 * noise:.3f} mrad.", ""]
    lines += ["## How the cause was chosen", "",
              "Each candidate's evidence comes from a physical measurement that does not look at the amplitudes "
              "(baseline STE spectrum, achieved drive motion, driven-gear free flight); its model parameter is "
              "that measurement where it can be (damping, friction, tracking ratio), else fitted to the training "
              "fold's amplitudes (the tooth-error contact-loss velocity V of Eq. 67; damping and friction when "
              "there is no free flight). The extended model then predicted runs it was not fitted to "
              "(2-fold cross-validation). "
              "A candidate is significant when its statistic, a z (its measured departure from the rig file over its "
              "own standard error and a systematic error, both calibrated on simulated rigs without the effect), "
              "exceeds its threshold; its limit is the smallest departure that would; the false-alarm rate is how "
              "often the calibration's rigs without the effect passed the threshold (with its Wilson 95 % upper limit "
              "and the number of calibration sets). A candidate is named when it is significant and explains at least "
              f"{100 * MIN_GAIN:.0f}% of the baseline model's error; the one explaining most wins, or several "
              "together when each adds to the others (below).", ""]
    lines += _candidate_table(js)
    lines += _causes_section(result, js)
    lines += _unexplained_section(result, js)
    lines += ["", "## Identified parameters of the named effect(s)", ""]
    if js["parameters"]:
        lines += [f"- `{k}` = {v:.6g}" if isinstance(v, float) else f"- `{k}` = {v}" for k, v in js["parameters"].items()]
    else:
        lines += ["- none (the baseline model is kept)"]
    bf = result.back_flank
    if bf is not None:
        lines += ["", "## The models' back flank", "",
                  ("The backlash band's width follows the centre distance (the seed's Eq. 6) in the baseline and "
                   "every extended model: " if bf.used else "The seed's band of constant width (Eqs. 29-30) is kept: ")
                  + bf.reason + "."]
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in result.notes]
    lines += ["", "## Figures", "",
              "Measured, baseline and extended maps over forcing amplitude and phase relative to the eccentricity "
              "sinusoid, and the residual (cf. the seed's Figs. 10, 11, 16):", "", "![maps](maps.png)", "",
              "Per-period amplitude distributions of the worst-predicted runs:", "",
              "![periods](period_distributions.png)", "",
              "Trajectories and state space of the worst runs, measured against both models (cf. Figs. 3-5, 14, 15):",
              "", "![trajectories](trajectories.png)", "",
              "Static transmission error left after removing the eccentricity sinusoid (cf. Figs. 2, 12):", "",
              "![ste](ste_spectrum.png)", "", "Driven-gear free flight during disconnections:", "",
              "![free flight](free_flight.png)", "",
              "## Data", "", "- `report.json`: the machine-readable summary; `maps.npz`, `maps.csv`: the map data;",
              "- `periods.csv`: every period of every run (measured, baseline, extended);",
              "- `ste_profiles.csv`: the fitted STE profiles.", "", f"Metric: {js['metric']}.", ""]
    return "\n".join(lines)


@contextlib.contextmanager
def _existing_objects_left_alone_by_the_collector():
    """Within: Python's cyclic garbage collector scans only the objects made inside (``gc.freeze``).

    Drawing a figure makes hundreds of thousands of short-lived objects, and each of the full
    collections that this triggers would also walk every object of the analysis (~10^5).  The
    figures' own cyclic garbage is still collected.  Where the process has frozen objects itself,
    its choice is left as it is.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _in_forked_child(jobs: list[Callable[[], None]]) -> Callable[[bool, float], bool]:
    """Start ``jobs`` in a forked child process; returns ``finish(ok, timeout_s)``.

    ``finish(True, timeout_s)`` waits up to ``timeout_s`` for the child and returns whether every
    job succeeded there; a child that fails, dies or is not done in time is killed and reaped, and
    ``False`` is returned.  ``finish(False, ...)`` (this process failed meanwhile) kills and reaps
    the child.  The child ends with ``os._exit``: nothing of this process' buffers, ``atexit``
    handlers or temporary files is run or flushed twice.
    """
    read_fd, write_fd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: draw, say "ok" through the pipe, never return
        code = 1
        try:
            os.close(read_fd)
            with contextlib.suppress(ValueError):  # Ctrl-C: the parent cleans up, the child just ends
                signal.signal(signal.SIGINT, signal.SIG_DFL)
            for job in jobs:
                job()
            os.write(write_fd, b"ok")
            code = 0
        except BaseException:  # noqa: BLE001 - the parent draws these figures itself
            pass
        finally:
            os._exit(code)
    os.close(write_fd)

    def finish(ok: bool, timeout_s: float) -> bool:
        done = b""
        if ok and select.select([read_fd], [], [], timeout_s)[0]:
            done = os.read(read_fd, 2)
        os.close(read_fd)
        if done != b"ok":
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        return done == b"ok"

    return finish


def _draw_figures(result: DiscrepancyResult, tmp: Path, processes: int,
                  also: tuple[Callable[[], None], ...] = ()) -> None:
    """Draw the five figures (and their data files) into ``tmp``, in one process or two, and run
    ``also`` in this process meanwhile.

    With two processes, what the child could not draw (an error, a crash, not done
    :data:`CHILD_TIMEOUT_FACTOR` times as long after this process' share as that share took, at
    least :data:`CHILD_TIMEOUT_MIN_S`) is drawn here afterwards: an error of a figure is raised
    from this process, with its traceback, as with one process.
    """
    jobs = {
        "maps.png": lambda: _fig_maps(result, tmp / "maps.png", tmp),
        "period_distributions.png": lambda: _fig_periods(result, tmp / "period_distributions.png"),
        "trajectories.png": lambda: _fig_trajectories(result, tmp / "trajectories.png"),
        "ste_spectrum.png": lambda: _fig_ste(result, tmp / "ste_spectrum.png", tmp),
        "free_flight.png": lambda: _fig_free_flight(result, tmp / "free_flight.png"),
    }
    with _existing_objects_left_alone_by_the_collector():
        if processes < 2:
            for job in (*jobs.values(), *also):
                job()
            return
        sys.stdout.flush()
        sys.stderr.flush()
        in_child = [jobs[name] for name in FIGURES_IN_CHILD]
        finish = _in_forked_child(in_child)
        ok = False
        t0 = time.monotonic()
        try:
            for job in (*(job for name, job in jobs.items() if name not in FIGURES_IN_CHILD), *also):
                job()
            ok = True
        finally:
            timeout_s = max(CHILD_TIMEOUT_MIN_S, CHILD_TIMEOUT_FACTOR * (time.monotonic() - t0))
            drawn = finish(ok, timeout_s)
        if not drawn:
            for job in in_child:
                job()


def write_report(result: DiscrepancyResult, out_dir: str | Path, source: str,
                 figure_processes: int | None = None) -> dict:
    """Write all outputs into ``out_dir`` (atomically per file set) and return the report dict.

    ``figure_processes``: 1 draws the figures in this process, 2 in this one and a forked child
    side by side (default: 2 where :func:`gear_rattle_analysis.threads.worker_threads` gives 2 or
    more and the platform can fork).
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    try:
        js = result.to_json()
        js["input"] = source
        if figure_processes is None:
            figure_processes = 2 if threads.worker_threads() >= 2 and hasattr(os, "fork") else 1
        _draw_figures(result, tmp, figure_processes,
                      also=(lambda: _periods_csv(result, tmp / "periods.csv"),
                            lambda: (tmp / "report.md").write_text(_markdown(result, js, source))))
        (tmp / "report.json.tmp").write_text(json.dumps(js, indent=2))
        out_dir.mkdir(parents=True, exist_ok=True)
        stale = out_dir / "report.json"
        if stale.exists():
            stale.unlink()
        for f in sorted(tmp.iterdir()):
            if f.name == "report.json.tmp":
                continue
            os.replace(f, out_dir / f.name)
        os.replace(tmp / "report.json.tmp", out_dir / "report.json")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return js
