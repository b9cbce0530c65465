"""Contour maps of disconnection amplitude over forcing amplitude and phase (Figs. 10, 11, 13, 16).

Two theoretical maps for a rig file and an alignment:

* ``closed_form``: Section 5 - loss of contact at Eq. 61, free flight Eq. 62 (corrected) from
  Eq. 63 or the perturbed Eq. 67, amplitude Eq. 66 (:func:`gear_rattle_analysis.theory.closed_form_amplitudes`);
* ``simulation``: the exact event-driven solution of Eq. 43 (stiff contact) over
  ``n_periods`` forcing periods, amplitude = mean over the steady periods.

The phase axis is the forcing phase relative to the eccentricity sinusoid,
``phi_rel = phi - d`` with the sinusoid written ``a sin(2 pi Omega t + d)`` (Eq. 7 with
theta1 = 2 pi Omega t), the convention of :mod:`gear_rattle_analysis.dte` for measured data.
The interface forcing uses the phasor form checked in :mod:`gear_rattle_analysis.geometry`
(``interface="ste"``) or the seed's Eqs. 38-41 with the Eq. 23-24 runout terms
(``interface="paper"``).  Each map is drawn with the line H = H_crit (Eq. 48) as in Fig. 10.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry, theory
from .errors import BadInputError, value_text
from .params import GearRig, ModelChoices

__all__ = ["MapError", "AmplitudeMap", "theory_map", "parse_range", "check_grid_size", "ALIGNMENTS", "plot_map",
           "write_map", "scattered_map_grid", "MAX_AXIS_POINTS", "MAX_GRID_POINTS", "MIN_MAP_PERIODS"]

TWO_PI = 2.0 * math.pi
ALIGNMENTS = {"A": 0.0, "B": math.pi / 2, "C": math.pi}
# grid bounds: a map holds a few arrays of eps x phase floats and the closed form visits every point in
# Python; 2,000 points per axis and 250,000 in all (a 500 x 500 map) keep a map within minutes and megabytes
MAX_AXIS_POINTS = 2000
MAX_GRID_POINTS = 250_000
# simulated maps drop TRANSIENT_PERIODS forcing periods and average at least MIN_STEADY_PERIODS more
TRANSIENT_PERIODS = 20
MIN_STEADY_PERIODS = 10
MIN_MAP_PERIODS = TRANSIENT_PERIODS + MIN_STEADY_PERIODS


class MapError(BadInputError, ValueError):
    """Bad map arguments: ``"option <--name> = <value>: <reason>"``."""

    def __init__(self, option: str, value: object, reason: str) -> None:
        super().__init__(f"option {option}", option, value, reason,
                         message=f"option {option} = {value_text(value)}: {reason}")


def _range_parts(text: str, option: str) -> list[float]:
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise MapError(option, text, "expected START:STOP:N of numbers") from None
    if not all(map(math.isfinite, parts)):
        raise MapError(option, text, "expected finite numbers")
    if len(parts) == 1:
        return parts
    if len(parts) != 3 or parts[2] < 2 or parts[2] != int(parts[2]):
        raise MapError(option, text, "expected START:STOP:N with a whole N >= 2")
    if parts[2] > MAX_AXIS_POINTS:
        raise MapError(option, text, f"at most {MAX_AXIS_POINTS} points per axis")
    return parts


def parse_range(text: str, option: str) -> np.ndarray:
    """``START:STOP:N`` -> ``linspace(START, STOP, N)`` (2 <= N <= MAX_AXIS_POINTS), or a single finite value."""
    parts = _range_parts(text, option)
    if len(parts) == 1:
        return np.array(parts)
    return np.linspace(parts[0], parts[1], int(parts[2]))


def check_grid_size(eps_text: str, eps_option: str, phase_text: str, phase_option: str) -> None:
    """Refuse (MapError) an eps x phase grid of more than MAX_GRID_POINTS points, before any is made."""
    sizes = [1 if len(p) == 1 else int(p[2]) for p in
             (_range_parts(eps_text, eps_option), _range_parts(phase_text, phase_option))]
    if sizes[0] * sizes[1] > MAX_GRID_POINTS:
        raise MapError(f"{eps_option} x {phase_option}", f"{eps_text} x {phase_text}",
                       f"{sizes[0]} x {sizes[1]} points: at most {MAX_GRID_POINTS} in all")


@dataclass
class AmplitudeMap:
    """A map: ``amplitude_rad[i_eps, i_phase]`` and ``h_ratio = H / H_crit`` on the same grid."""

    eps_rad: np.ndarray
    phase_rel_rad: np.ndarray
    amplitude_rad: np.ndarray
    h_ratio: np.ndarray
    method: str
    title: str
    backlash_rad: float


def theory_map(
    rig: GearRig,
    choices: ModelChoices,
    alignment_rad: float,
    eps_rad: np.ndarray,
    phase_rel_rad: np.ndarray,
    rotation_hz: float = 1.0,
    method: str = "closed_form",
    interface: str = "ste",
    loss_perturbation: tuple[float, float] | None = None,
    n_periods: int = 60,
    transient_periods: int = TRANSIENT_PERIODS,
    progress: Callable[[int, int], None] | None = None,
) -> AmplitudeMap:
    """Closed-form (Section 5) or full-simulation (Eq. 43) map for one alignment Psi.

    ``loss_perturbation = (S_rad, V_rad_per_s)`` applies Eq. 67 (closed form only).
    """
    if method not in ("closed_form", "simulation"):
        raise MapError("--method", method, "expected closed_form or simulation")
    if method == "simulation" and n_periods < transient_periods + MIN_STEADY_PERIODS:
        raise MapError("--periods", n_periods, f"at least {transient_periods} transient + {MIN_STEADY_PERIODS} "
                       "steady periods per simulated point")
    if not (math.isfinite(rotation_hz) and rotation_hz > 0.0):
        raise MapError("--rotation-hz", rotation_hz, "expected a finite rotation rate > 0 Hz")
    delta = rig.delta(rotation_hz)
    amp_ste, d = geometry.eccentricity_ste(rig, alignment_rad)
    h = np.zeros((eps_rad.size, phase_rel_rad.size))
    j = np.zeros_like(h)
    for i, eps in enumerate(eps_rad):
        for k, pr in enumerate(phase_rel_rad):
            phi = float(pr) + d
            if interface == "paper":
                f = geometry.paper_interface_forcing(rig, float(eps), phi, rotation_hz, alignment_rad)
            else:
                f = geometry.interface_forcing(float(eps), phi, amp_ste, d, delta)
            h[i, k], j[i, k] = f.h, f.j_rad
    amp = np.zeros_like(h)
    beta = rig.half_backlash_rad
    if method == "closed_form":
        lp = None
        if loss_perturbation is not None:
            lp = (loss_perturbation[0], loss_perturbation[1] / rotation_hz)
        for i in range(eps_rad.size):
            amp[i] = theory.closed_form_amplitudes(h[i], j[i], delta, beta, lp)
            if progress:
                progress(i + 1, eps_rad.size)
    else:
        from .solver import ModelSpec, paper_forcing, simulate_batch

        kappa = choices.contact_stiffness_nm_per_rad / (rig.driven_inertia_kgm2 * rotation_hz**2)
        dc = choices.contact_damping_nms_per_rad / (rig.driven_inertia_kgm2 * rotation_hz)
        base = ModelSpec(delta, beta, paper_forcing(delta, 1.0, 0.0), "stiff", kappa, dc, choices.restitution)
        # the forcing is a single harmonic and nothing else depends on time, so J only shifts the
        # trajectory in time; one fixed J puts the period boundary where the gears are in contact
        j_fixed = -2.0 + math.pi - math.atan(delta / TWO_PI)
        for i in range(eps_rad.size):
            row = simulate_batch(base, n_periods, H=h[i], J_rad=np.full(phase_rel_rad.size, j_fixed))
            # stiff contact lets x pass the far flank by the contact deflection; report at most 2 beta
            amp[i] = np.nanmean(np.minimum(row[:, transient_periods:], 2 * beta), axis=1)
            if progress:
                progress(i + 1, eps_rad.size)
    label = {"closed_form": "closed form (Eqs. 61-66)", "simulation": f"simulation of Eq. 43, {n_periods} periods"}
    title = f"{label[method]}, Psi = {alignment_rad:.4f} rad"
    if loss_perturbation is not None:
        title += f", S = {loss_perturbation[0]:g} rad, V = {loss_perturbation[1]:+g} rad/s (Eq. 67)"
    return AmplitudeMap(eps_rad, phase_rel_rad, amp, h / (TWO_PI * delta), method, title, rig.backlash_rad)


def scattered_map_grid(eps: np.ndarray, phase_rel: np.ndarray, values: np.ndarray, n_phase: int = 73):
    """Put scattered run values on an (eps level, phase) grid, interpolating periodically in phase.

    Runs of a sweep share a few eps levels but their phases relative to the eccentricity sinusoid
    differ run by run; for each eps level the values are interpolated over phase with period 2 pi.
    Returns ``(eps_levels, phase_grid, grid[n_eps, n_phase])``.
    """
    eps = np.asarray(eps, dtype=float)
    levels = np.unique(np.round(eps, 6))
    grid_phase = np.linspace(0.0, TWO_PI, n_phase)
    out = np.full((levels.size, n_phase), np.nan)
    for i, lev in enumerate(levels):
        sel = np.isclose(np.round(eps, 6), lev) & np.isfinite(values)
        if sel.sum() == 0:
            continue
        p = np.mod(np.asarray(phase_rel)[sel], TWO_PI)
        v = np.asarray(values)[sel]
        order = np.argsort(p)
        p, v = p[order], v[order]
        if p.size == 1:
            out[i] = v[0]
            continue
        out[i] = np.interp(grid_phase, p, v, period=TWO_PI)
    return levels, grid_phase, out


def plot_map(ax, m: AmplitudeMap, vmax: float | None = None, show_hcrit: bool = True):
    """Filled contours (mrad) with a colour bar and the dashed H = H_crit line (Fig. 10 style)."""
    vmax = vmax if vmax is not None else max(float(np.nanmax(m.amplitude_rad)), 1e-6)
    levels = np.linspace(0.0, vmax * 1e3, 21)
    if m.eps_rad.size >= 2 and m.phase_rel_rad.size >= 2:
        cs = ax.contourf(m.phase_rel_rad, m.eps_rad, m.amplitude_rad * 1e3, levels=levels, cmap="viridis",
                         extend="max")
        if show_hcrit and np.nanmin(m.h_ratio) < 1.0 < np.nanmax(m.h_ratio):
            ax.contour(m.phase_rel_rad, m.eps_rad, m.h_ratio, levels=[1.0], colors="w", linestyles="--",
                       linewidths=1.2)
        ax.get_figure(root=False).colorbar(cs, ax=ax, label="disconnection amplitude (mrad)")
    ax.set_xlabel("forcing phase relative to eccentricity sinusoid (rad)")
    ax.set_ylabel("forcing amplitude eps (rad)")
    ax.set_title(m.title, fontsize=9)


def write_map(m: AmplitudeMap, out_dir: Path, stem: str) -> list[Path]:
    """Write ``stem.npz``, ``stem.csv`` (long format) and ``stem.png``; returns the paths.

    The three are written under temporary names first and renamed only when all are written: a
    failure leaves none of them.
    """
    import os

    out_dir.mkdir(parents=True, exist_ok=True)
    final = [out_dir / f"{stem}.npz", out_dir / f"{stem}.csv", out_dir / f"{stem}.png"]
    partial = [p.with_name(f".{p.stem}.partial{p.suffix}") for p in final]
    try:
        _write_map_files(m, *partial)
        for tmp, path in zip(partial, final, strict=True):
            os.replace(tmp, path)
    finally:
        for tmp in partial:
            tmp.unlink(missing_ok=True)
    return final


def _write_map_files(m: AmplitudeMap, npz: Path, csv_path: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with npz.open("wb") as fh:
        np.savez(fh, eps_rad=m.eps_rad, phase_rel_rad=m.phase_rel_rad, amplitude_rad=m.amplitude_rad,
                 h_over_h_crit=m.h_ratio, method=m.method, title=m.title)
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["eps_rad", "phase_rel_rad", "amplitude_rad", "h_over_h_crit"])
        for i, e in enumerate(m.eps_rad):
            for k, p in enumerate(m.phase_rel_rad):
                w.writerow([f"{e:.6f}", f"{p:.6f}", f"{m.amplitude_rad[i, k]:.6e}", f"{m.h_ratio[i, k]:.6f}"])
    fig, ax = plt.subplots(figsize=(7, 5))
    try:
        plot_map(ax, m)
        fig.tight_layout()
        fig.savefig(png, dpi=110, format="png")
    finally:
        plt.close(fig)
