"""Eccentricity geometry and interface forcing: Eqs. 2-7, 23-24, 32-33, 36, 38-42 of the seed.

Conventions (``docs/model.md``): both shaft angles positive in the direction of gross
rotation; ``x = theta1 - theta2 - s(theta1)`` is the dynamic transmission error as a
relative shaft angle (Eq. 30 divided by ``r_b``), ``x = +beta`` is the positive-drive
flank, ``beta`` the half backlash.  Non-dimensional time ``tau = Omega t`` with Omega in
Hz, so one revolution and one forcing period is ``tau in [k, k+1)``.

Derivation of the interface forcing used by the solver (checked numerically in
``tests/analysis/test_geometry.py``): with ``theta1 = 2 pi tau + eps cos(2 pi tau + phi)``
(Eq. 1) and a static transmission error ``s = a sin(2 pi tau + d)`` the driven gear obeys
``I theta2'' + c theta2' = k B(x)``; substituting ``theta2 = theta1 - x - s`` and dividing by
``I Omega^2`` gives Eq. 43, ``x'' + delta x' + kappa B(x) = f(tau)`` with
``f = (theta1 - s)'' + delta (theta1 - s)'``.  Its fluctuating part is
``Re{Z 2 pi (-2 pi + i delta) exp(2 pi i tau)}`` with the phasor ``Z = eps e^{i phi} + i a e^{i d}``,
so ``H = 2 pi sqrt(4 pi^2 + delta^2) |Z|`` and ``J = arg Z + arg(-2 pi + i delta)``; for
``a = 0`` this is exactly Eq. 42.

OCR/sign errors found while checking the seed against its own Eq. 34 (by evaluating the
Eq. 34 right-hand side on a time grid and fitting the sinusoid):

* Eq. 40 and Eq. 41 carry the static-transmission-error term with the opposite sign to
  Eq. 34: from Eq. 34 the cross term is ``+4 pi U Gamma sin(d - q)`` and the second angle
  in Eq. 41 is ``d - pi/2 - arctan(delta / 2 pi)``; :func:`paper_interface_forcing`
  follows Eq. 34.
* Eq. 39 is inconsistent with Eq. 38: the E2 term of Eq. 34,
  ``-4 pi^2 (E2/R) sin(2 pi tau + Psi)``, has the phasor ``4 pi^2 (E2/R) e^{i(Psi + pi/2)}``,
  which reproduces Eq. 38 and gives ``J = atan2(F sin G + 4 pi^2 (E2/R) cos Psi,
  F cos G - 4 pi^2 (E2/R) sin Psi)``.
* Arctangents are evaluated with ``atan2`` (the quadrant is lost in the printed ratios).

Which static transmission error the simulated rig carries: the paper validates Eq. 7
alone against its measured Fig. 7 (the minimum where the eccentricities cancel, Psi = 0).
Adding the runout velocity-ratio terms of Eqs. 23-24 to the contact boundary would add
``(E1 + E2)/R ~ 1.9e-3 rad`` at Psi = 0 and move that minimum, contradicting Fig. 7, so
:func:`eccentricity_ste` (used by the simulated rig) is Eq. 7 divided by ``r_b``.  The
Eqs. 23-24 terms appear where the paper puts them: in Gamma (Eqs. 32-33) and in the E2
term of H (Eq. 38), i.e. in :func:`paper_interface_forcing`, the theory map's forcing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import GearRig

__all__ = [
    "EccentricityGeometry",
    "InterfaceForcing",
    "eccentricity_geometry",
    "eccentricity_ste",
    "ste_amplitude_over_alignments",
    "backlash_variation",
    "drive_forcing_gamma",
    "paper_interface_forcing",
    "interface_forcing",
    "interface_forcing_phasor",
    "eps_for_interface_forcing",
    "nondimensional_groups",
]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class EccentricityGeometry:
    """Eqs. 2-7: the effective pitch radius and the static transmission error.

    Attributes
    ----------
    centre_distance_amplitude_m : float
        ``A`` of Eq. 3: amplitude of the fluctuation of the effective pitch radius.
    centre_distance_phase_rad : float
        ``d`` of Eq. 3.
    ste_amplitude_m : float
        ``U`` of Eq. 7 (linear, along the line of action).
    ste_amplitude_rad : float
        ``U / r_b``: the sinusoid as a relative shaft angle (how Fig. 7 plots it).
    base_radius_m, half_centre_distance_m : float
        ``r_b`` and ``R``.
    """

    centre_distance_amplitude_m: float
    centre_distance_phase_rad: float
    ste_amplitude_m: float
    ste_amplitude_rad: float
    base_radius_m: float
    half_centre_distance_m: float


def eccentricity_geometry(rig: GearRig, alignment_rad: float | None = None) -> EccentricityGeometry:
    """Eqs. 2, 3, 6, 7 for a rig.

    ``A = 0.5 sqrt(E1^2 + E2^2 - 2 E1 E2 cos Psi)``, ``d = atan2(E2 cos Psi - E1, -E2 sin Psi)``
    (Eq. 3), ``U = (r_b^2 / R^2) A R / sqrt(R^2 - r_b^2)`` (Eq. 7).  Eq. 6 follows from Eq. 4
    with Eq. 5 to first order in ``A``; checked in the tests by differencing the exact
    involute relation of Eq. 4 (``inv(arccos(r_b/R_bar))``) numerically.
    """
    psi = rig.alignment_rad if alignment_rad is None else alignment_rad
    if psi is None:
        raise ValueError("alignment_rad is unknown (null): pass alignment_rad explicitly")
    e1, e2 = rig.eccentricity_drive_m, rig.eccentricity_driven_m
    a = 0.5 * math.sqrt(max(e1 * e1 + e2 * e2 - 2.0 * e1 * e2 * math.cos(psi), 0.0))
    d = math.atan2(e2 * math.cos(psi) - e1, -e2 * math.sin(psi))
    rb = rig.base_radius_m
    r = rig.half_centre_distance_m
    if r <= rb:
        raise ValueError(f"half centre distance {r} m must exceed the base radius {rb} m")
    u = (rb * rb / (r * r)) * a * r / math.sqrt(r * r - rb * rb)
    return EccentricityGeometry(a, d, u, u / rb, rb, r)


def eccentricity_ste(rig: GearRig, alignment_rad: float | None = None) -> tuple[float, float]:
    """Static transmission error sinusoid due to eccentricity, as a relative shaft angle.

    Returns ``(amplitude_rad, phase_rad)`` such that in steady permanent contact on the
    positive-drive flank ``theta1 - theta2 = beta + amplitude sin(theta1 + phase)``
    (plus the static deflection).  This is Eq. 7 divided by ``r_b`` (see the module notes
    on why the Eqs. 23-24 runout terms are not added to the boundary).
    """
    g = eccentricity_geometry(rig, alignment_rad)
    return g.ste_amplitude_rad, g.centre_distance_phase_rad


def backlash_variation(rig: GearRig, alignment_rad: float | None = None) -> tuple[float, float]:
    """How the full backlash changes with the centre distance over a revolution (Eqs. 2, 4-6).

    Returns ``(amplitude_rad, phase_rad)`` such that the full backlash, as a relative shaft angle,
    is ``2 beta + amplitude sin(theta1 + phase)``: ``phase`` is ``d`` of Eq. 3 (the effective pitch
    radius of Eq. 2 is ``R + A sin(theta1 + d)``) and ``amplitude = 4 A tan(xi) / R``, four times
    the coefficient of Eq. 6 (each gear's half tooth thickness at the operating pitch circle, as an
    angle, changes by Eq. 6; its full thickness by twice that; two gears).  Eq. 6's right-hand side
    ``(1/r_b)(1 - r_b^2/R^2) A R / sqrt(R^2 - r_b^2)`` is ``A tan(xi) / R`` with ``cos xi = r_b / R``.

    Sign: a larger centre distance thins the teeth at the operating pitch circle (the involute
    relation ``T_r / 2r = T_R / 2R + inv(xi_R) - inv(xi_r)``), so the backlash grows with it, as the
    seed's Section 2.1 uses it (3.5 mm more centre distance for 3e-2 rad of backlash); the printed
    Eq. 4 has the difference the other way round and is used for its magnitude only.

    In the seed's model (Eqs. 29-30) the whole band shifts with Eq. 7 and keeps its width; the seed
    itself says that strictly the negative-drive boundary is a periodic function of the eccentricity
    (Section 6, Fig. 14).  Checked against the exact involute relation: the backlash
    ``2 pi / z - 4 T_Rbar / 2Rbar`` over a revolution of ``R_bar = R + A sin(theta1 + d)``, fitted with a
    sinusoid, has this amplitude within 0.2 % and this phase within 1e-3 rad at three alignments
    (``tests/analysis/test_geometry_theory.py``); and against the band of the independent simulator's
    involute kinematics, ``s_pos - s_neg`` of ``simulators/foreign_rig.py``, within 0.1 %
    (``tests/analysis/test_foreign_rig.py``).
    """
    g = eccentricity_geometry(rig, alignment_rad)
    r, rb = g.half_centre_distance_m, g.base_radius_m
    tan_xi = math.sqrt(r * r - rb * rb) / rb
    return 4.0 * g.centre_distance_amplitude_m * tan_xi / r, g.centre_distance_phase_rad


def ste_amplitude_over_alignments(rig: GearRig) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 7 amplitude ``U / r_b`` over the ``teeth`` possible tooth alignments (Fig. 7).

    Returns ``(alignment_rad[teeth], amplitude_rad[teeth])`` with ``Psi_j = 2 pi j / teeth``.
    """
    psi = TWO_PI * np.arange(rig.teeth) / rig.teeth
    amp = np.array([eccentricity_ste(rig, float(p))[0] for p in psi])
    return psi, amp


def nondimensional_groups(
    rig: GearRig, rotation_hz: float, contact_stiffness_nm_per_rad: float, gravity_m_per_s2: float = 9.81
) -> dict[str, float]:
    """Eq. 36: ``delta = c/(I Omega)``, ``kappa = k/(I Omega^2)``, ``eta = m g E2/(I Omega^2)``.

    ``k`` here is the torsional mesh stiffness (N m/rad), i.e. the paper's ``r_b k`` with its
    linear ``k`` and the ``r_b`` of the moment arm folded in, so that ``kappa B(x)`` acts on ``x``
    in radians.  Omega is in Hz (the paper's convention, ``tau = Omega t``).
    """
    inertia = rig.driven_inertia_kgm2
    return {
        "delta": rig.damping_nms_per_rad / (inertia * rotation_hz),
        "kappa": contact_stiffness_nm_per_rad / (inertia * rotation_hz**2),
        "eta": rig.driven_mass_kg * gravity_m_per_s2 * rig.eccentricity_driven_m / (inertia * rotation_hz**2),
    }


def drive_forcing_gamma(rig: GearRig, eps_rad: float, phase_rad: float) -> tuple[float, float]:
    """Eq. 33: ``Gamma`` (m) and ``q`` (rad) of the drive gear's line-of-action velocity, Eq. 32.

    ``u1' = 2 pi Omega r_b + Omega Gamma sin(2 pi Omega t + q)`` from Eq. 23 with Eq. 1, to first
    order in ``eps`` and ``E1/R``; ``Gamma = 2 pi r_b sqrt(E1^2/R^2 + eps^2 - 2 E1 eps sin(phi)/R)``,
    ``q = atan2(E1/R - eps sin phi, -eps cos phi)``.  Checked against a numerical derivative of
    Eq. 23 in the tests.
    """
    rb, r, e1 = rig.base_radius_m, rig.half_centre_distance_m, rig.eccentricity_drive_m
    s = e1 / r - eps_rad * math.sin(phase_rad)
    c = -eps_rad * math.cos(phase_rad)
    return TWO_PI * rb * math.hypot(s, c), math.atan2(s, c)


@dataclass(frozen=True)
class InterfaceForcing:
    """``H`` and ``J`` of Eq. 43: the forcing is ``2 pi delta + H cos(2 pi tau + J)``.

    ``h_crit = 2 pi delta`` (Eq. 48).  ``f`` and ``g`` are the paper's F and G (Eqs. 40-41)
    where computed by :func:`paper_interface_forcing`, else NaN.
    """

    h: float
    j_rad: float
    delta: float
    f: float = float("nan")
    g_rad: float = float("nan")

    @property
    def h_crit(self) -> float:
        return TWO_PI * self.delta

    @property
    def h_ratio(self) -> float:
        return self.h / self.h_crit


def paper_interface_forcing(
    rig: GearRig, eps_rad: float, phase_rad: float, rotation_hz: float = 1.0, alignment_rad: float | None = None
) -> InterfaceForcing:
    """Eqs. 38-41 (with the sign corrections of the module notes): the paper's H and J.

    Combines the drive fluctuation with the Eq. 23 runout term (Gamma, q of Eq. 33), the
    static transmission error of Eq. 7 (U, d) and the Eq. 24 runout of the driven gear
    (the ``4 pi^2 E2/R`` term), all in the phasor form of the right-hand side of Eq. 34.
    With ``E1 = E2 = 0`` it reduces to Eq. 42 exactly (tested).
    """
    psi = rig.alignment_rad if alignment_rad is None else alignment_rad
    if psi is None:
        raise ValueError("alignment_rad is unknown (null): pass alignment_rad explicitly")
    delta = rig.delta(rotation_hz)
    geo = eccentricity_geometry(rig, psi)
    rb, r = rig.base_radius_m, rig.half_centre_distance_m
    gamma, q = drive_forcing_gamma(rig, eps_rad, phase_rad)
    root = math.sqrt(TWO_PI**2 + delta**2)
    lag = math.atan(delta / TWO_PI)
    # Eq. 40/41 from Eq. 34: (Gamma/r_b) root e^{i(q - lag)} + (2 pi U/r_b) root e^{i(d - lag - pi/2)}
    fg = (root / rb) * (
        gamma * np.exp(1j * (q - lag)) + TWO_PI * geo.ste_amplitude_m * np.exp(1j * (geo.centre_distance_phase_rad - lag - math.pi / 2))
    )
    # Eq. 38/39: + 4 pi^2 (E2/R) e^{i(Psi + pi/2)}
    hj = fg + 4.0 * math.pi**2 * (rig.eccentricity_driven_m / r) * np.exp(1j * (psi + math.pi / 2))
    return InterfaceForcing(float(abs(hj)), float(np.angle(hj)), delta, float(abs(fg)), float(np.angle(fg)))


def interface_forcing_phasor(
    eps_rad: float, phase_rad: float, ste_amplitude_rad: float, ste_phase_rad: float, delta: float
) -> complex:
    """``H e^{iJ}`` for a drive fluctuation ``eps cos(2 pi tau + phi)`` and an STE ``a sin(2 pi tau + d)``.

    See the module docstring for the derivation; ``ste_phase_rad`` is the phase in time
    (``2 pi Omega t + d``), not relative to an encoder zero.
    """
    z = eps_rad * np.exp(1j * phase_rad) + 1j * ste_amplitude_rad * np.exp(1j * ste_phase_rad)
    return complex(z * TWO_PI * (-TWO_PI + 1j * delta))


def interface_forcing(
    eps_rad: float, phase_rad: float, ste_amplitude_rad: float, ste_phase_rad: float, delta: float
) -> InterfaceForcing:
    """H and J of Eq. 43 from a drive fluctuation and a measured STE sinusoid (phasor form)."""
    hj = interface_forcing_phasor(eps_rad, phase_rad, ste_amplitude_rad, ste_phase_rad, delta)
    return InterfaceForcing(float(abs(hj)), float(np.angle(hj)), delta)


def eps_for_interface_forcing(h: float, delta: float) -> float:
    """The drive amplitude that gives interface forcing ``h`` with no eccentricity (inverse of Eq. 42)."""
    return h / (TWO_PI * math.sqrt(TWO_PI**2 + delta**2))
