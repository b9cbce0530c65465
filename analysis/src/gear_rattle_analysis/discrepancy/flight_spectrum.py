"""The driven gear's free flights fitted with one harmonic order at a time (the flight spectrum) and
its strongest order from 2 up: a torque on the driven shaft that no candidate models.

The flights of all runs, on the angle registered to their common zero, are fitted with the drags,
gravity and one order ``k`` of the shaft's rotation (:mod:`.flight_orders`), for ``k`` up to
``RESIDUAL_MAX_ORDER``; each order's amplitude over its standard error.  Order 1 is the driven gear's
gravity, which the models carry; a significant order from 2 up (:class:`ResidualStructure`) is a
torque no candidate models (:func:`.decision.decide` weighs it; the unexplained report gives the
drags fitted with it alongside, :func:`.unexplained.drags_with_torque`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..params import GearRig
from .flight_orders import order_fits
from .thresholds import RESIDUAL_MAX_ORDER, RESIDUAL_STRUCTURE_MIN_SHARE, RESIDUAL_STRUCTURE_SIGMA

__all__ = ["ResidualStructure", "free_flight_spectrum", "residual_structure", "structure_floor_rad_per_s2"]


@dataclass(frozen=True)
class ResidualStructure:
    """The free-flight residual's strongest order (2 and up) of the driven angle: ``statistic`` its
    amplitude over its standard error; significant beyond ``threshold`` and where the amplitude is at
    least ``min_amplitude_rad_per_s2`` (a share of the viscous deceleration at the gross speed: the
    standard errors assume uncorrelated residuals, so over many flights a negligible structure can
    pass the statistic alone)."""

    order: int
    statistic: float
    threshold: float
    amplitude_rad_per_s2: float
    min_amplitude_rad_per_s2: float = 0.0

    @property
    def significant(self) -> bool:
        return self.statistic > self.threshold and self.amplitude_rad_per_s2 > self.min_amplitude_rad_per_s2


def free_flight_spectrum(analyses: Sequence, shaft: str = "driven", max_order: int = RESIDUAL_MAX_ORDER) -> dict:
    """Per order 1..max_order of ``shaft``'s angle (``"driven"`` or ``"drive"``, both registered to the
    zero common to all runs): the amplitude over its standard error of that order fitted with the
    drags and gravity to all runs' flights (``analyses``: the runs' :class:`.run_analysis.RunAnalysis`),
    and the amplitude [rad/s^2]."""
    segs = []
    for a in analyses:
        for seg in a.flights:
            if shaft == "drive":
                ang = np.interp(seg[0], a.run.time_s, a.run.drive_angle_rad) + a.fit.phase_rad
            else:
                ang = seg[-1]
            segs.append((seg[0], seg[1], ang))
    fits = order_fits(segs, max_order)
    if fits is None or any(f is None for f in fits):
        return {"shaft": shaft, "n_segments": len(segs), "orders": [], "amplitude_over_sigma": [],
                "amplitude_rad_per_s2": []}
    return {"shaft": shaft, "n_segments": len(segs), "orders": list(range(1, max_order + 1)),
            "amplitude_over_sigma": [f[0] for f in fits], "amplitude_rad_per_s2": [f[1] for f in fits]}


def residual_structure(spectrum: Mapping, min_amplitude_rad_per_s2: float = 0.0,
                       threshold: float = RESIDUAL_STRUCTURE_SIGMA) -> ResidualStructure | None:
    """The strongest order from 2 up of a free-flight spectrum (None without flights)."""
    z = spectrum["amplitude_over_sigma"][1:]
    if not z:
        return None
    k = int(np.argmax(z))
    return ResidualStructure(k + 2, float(z[k]), threshold, float(spectrum["amplitude_rad_per_s2"][k + 1]),
                             min_amplitude_rad_per_s2)


def structure_floor_rad_per_s2(rig: GearRig, rotation_hz: float) -> float:
    """``RESIDUAL_STRUCTURE_MIN_SHARE`` of the rig file's viscous deceleration at the rotation rate."""
    return RESIDUAL_STRUCTURE_MIN_SHARE * rig.damping_nms_per_rad / rig.driven_inertia_kgm2 * 2.0 * math.pi * rotation_hz
