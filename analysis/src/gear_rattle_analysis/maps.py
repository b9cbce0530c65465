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
from .params import GearRig, ModelChoices

__all__ = ["MapError", "AmplitudeMap", "theory_map", "parse_range", "ALIGNMENTS", "plot_map", "write_map", "scattered_map_grid"]

TWO_PI = 2.0 * math.pi
ALIGNMENTS = {"A": 0.0, "B": math.pi / 2, "C": math.pi}


class MapError(ValueError):
    """Bad map arguments (names the option and the value)."""


def parse_range(text: str, option: str) -> np.ndarray:
    """``START:STOP:N`` -> ``linspace(START, STOP, N)`` (N >= 2), or a single value."""
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise MapError(f"option {option} = {text!r}: expected START:STOP:N of numbers") from None
    if len(parts) == 1:
        return np.array(parts)
    if len(parts) != 3 or parts[2] < 2 or parts[2] != int(parts[2]) or not all(map(math.isfinite, parts)):
        raise MapError(f"option {option} = {text!r}: expected START:STOP:N with a whole N >= 2")
    return np.linspace(parts[0], parts[1], int(parts[2]))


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
    transient_periods: int = 20,
    progress: Callable[[int, int], None] | None = None,
) -> AmplitudeMap:
    """Closed-form (Section 5) or full-simulation (Eq. 43) map for one alignment Psi.

    ``loss_perturbation = (S_rad, V_rad_per_s)`` applies Eq. 67 (closed form only).
    """
    if method not in ("closed_form", "simulation"):
        raise MapError(f"option --method = {method!r}: expected closed_form or simulation")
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
    import matplotlib.pyplot as plt

    vmax = vmax if vmax is not None else max(float(np.nanmax(m.amplitude_rad)), 1e-6)
    levels = np.linspace(0.0, vmax * 1e3, 21)
    if m.eps_rad.size >= 2 and m.phase_rel_rad.size >= 2:
        cs = ax.contourf(m.phase_rel_rad, m.eps_rad, m.amplitude_rad * 1e3, levels=levels, cmap="viridis",
                         extend="max")
        if show_hcrit and np.nanmin(m.h_ratio) < 1.0 < np.nanmax(m.h_ratio):
            ax.contour(m.phase_rel_rad, m.eps_rad, m.h_ratio, levels=[1.0], colors="w", linestyles="--",
                       linewidths=1.2)
        plt.colorbar(cs, ax=ax, label="disconnection amplitude (mrad)")
    ax.set_xlabel("forcing phase relative to eccentricity sinusoid (rad)")
    ax.set_ylabel("forcing amplitude eps (rad)")
    ax.set_title(m.title, fontsize=9)


def write_map(m: AmplitudeMap, out_dir: Path, stem: str) -> list[Path]:
    """Write ``stem.npz``, ``stem.csv`` (long format) and ``stem.png``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    npz = out_dir / f"{stem}.npz"
    np.savez(npz, eps_rad=m.eps_rad, phase_rel_rad=m.phase_rel_rad, amplitude_rad=m.amplitude_rad,
             h_over_h_crit=m.h_ratio, method=m.method, title=m.title)
    csv_path = out_dir / f"{stem}.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["eps_rad", "phase_rel_rad", "amplitude_rad", "h_over_h_crit"])
        for i, e in enumerate(m.eps_rad):
            for k, p in enumerate(m.phase_rel_rad):
                w.writerow([f"{e:.6f}", f"{p:.6f}", f"{m.amplitude_rad[i, k]:.6e}", f"{m.h_ratio[i, k]:.6f}"])
    fig, ax = plt.subplots(figsize=(7, 5))
    plot_map(ax, m)
    fig.tight_layout()
    png = out_dir / f"{stem}.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return [npz, csv_path, png]
