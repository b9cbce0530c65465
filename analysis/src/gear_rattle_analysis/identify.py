"""Identification from measured data alone (step 1 of the science loop).

Everything here reads only what a rig records (time, both shaft angles, the commanded forcing
and the rig file); nothing reads a simulated rig's hidden settings.

* :func:`tooth_error_profile` - the static transmission error left on the positive flank after
  removing the eccentricity sinusoid, over the unforced baseline, as a Fourier series in the
  drive angle (harmonics 2..K), with a chi-square test against measurement noise (Figs. 2, 12).
* :func:`pooled_tooth_error_profile` - the same profile from the baselines of many runs at once,
  each run's drive angle registered by its own eccentricity phase (a 1:1 pair always meshes the
  same teeth, so the profile is one function of the gear angle; the encoder zero is arbitrary per
  run), with :func:`profile_consistency_sigma` testing that the runs agree.
* :func:`contact_boundary_profile` - the contact-boundary profile that the model's own compliant
  contact must be given so that, in steady contact at constant speed, it reproduces the measured
  profile (the measurement includes the contact's dynamic deflection).
* :func:`drive_tracking` - the drive motion actually achieved during forcing: harmonics of
  ``theta1 - 2 pi Omega t`` and the complex ratio of its fundamental to the commanded Eq. 1.
* :func:`far_flank_impacts` - the peaks of the excursion where the driven gear strikes the back
  flank (the full backlash plus the impact's penetration) and the speed it arrives at.
* :func:`free_flight_segments`, :func:`identify_free_flight` - during disconnections the driven
  gear flies freely, ``I theta2'' = -c theta2' - T_f + m g E2 cos(theta2 + psi_g)`` (Eq. 25 with
  b = 0 and a Coulomb term).  Integrating twice over each segment gives a model that is linear
  in the unknowns: per segment a start angle and speed, globally ``a = c/I``, ``b = T_f/I`` and
  the two gravity components.  Per-segment unknowns are projected out; the global ones are
  solved by least squares with standard errors from a bootstrap over segments.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .flight_sums import flight_sums
from .fourier_sums import fourier_normal_equations, harmonic_columns, harmonic_series
from .trig_tables import fourier_design

__all__ = [
    "ToothErrorProfile",
    "tooth_error_profile",
    "tooth_error_profiles",
    "contact_boundary_profile",
    "scaled_profile",
    "boundary_noise_power",
    "denoised_profile",
    "pooled_noise_power",
    "rotated_profile",
    "pooled_tooth_error_profile",
    "pooled_tooth_error_profiles",
    "profile_consistency_sigma",
    "profile_correlation",
    "DriveTracking",
    "drive_tracking",
    "far_flank_impacts",
    "FreeFlightFit",
    "DragHypotheses",
    "ContactStiffnessFit",
    "contact_stiffness_from_forced_contact",
    "compare_drag_hypotheses",
    "friction_at_fixed_damping",
    "free_flight_segments",
    "identify_free_flight",
]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class ToothErrorProfile:
    """STE beyond the eccentricity sinusoid, ``g(theta1) = sum_k c_k cos(k theta1) + s_k sin(k theta1)``.

    Attributes
    ----------
    harmonics : ndarray of int
        k = 2..K (per revolution of the drive).
    cos, sin : ndarray
        Coefficients, rad.
    noise_rms_rad : float
        RMS of what is left after the fit (measurement noise).
    coefficient_sigma_rad : float
        Standard error of one coefficient under white noise.
    chi2, dof : float, int
        ``sum (c^2 + s^2) / sigma^2`` and its degrees of freedom under the no-profile hypothesis.
    rms_rad : float
        RMS of the fitted profile over a revolution.
    rms_debiased_rad : float
        The same with the expected noise contribution removed (0 if it is all noise).
    n_samples : int
    """

    harmonics: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    noise_rms_rad: float
    coefficient_sigma_rad: float
    chi2: float
    dof: int
    rms_rad: float
    rms_debiased_rad: float
    n_samples: int

    @property
    def significance_sigma(self) -> float:
        """How many standard deviations the chi-square lies above its expectation."""
        return (self.chi2 - self.dof) / math.sqrt(2.0 * self.dof)

    def __call__(self, drive_angle_rad) -> np.ndarray:
        """The profile at ``drive_angle_rad`` (any shape), rad
        (:func:`gear_rattle_analysis.fourier_sums.harmonic_series`)."""
        return harmonic_series(drive_angle_rad, self.harmonics, self.cos, self.sin)

    def amplitude_spectrum(self) -> np.ndarray:
        return np.hypot(self.cos, self.sin)


# Samples up to which a profile fit whose normal matrix is ill-conditioned (too little of a revolution
# covered) is solved from its design by lstsq; beyond, from the normal equations by lstsq.
FOURIER_CHUNK_SAMPLES = 32768


def _least_squares(design: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Normal equations (fast for the well-conditioned Fourier designs here), lstsq if ill-conditioned."""
    ata = design.T @ design
    if np.linalg.cond(ata) < 1e10:
        return np.linalg.solve(ata, design.T @ y)
    return np.linalg.lstsq(design, y, rcond=None)[0]


def tooth_error_profile(
    drive_angle_rad: np.ndarray, residual_rad: np.ndarray, teeth: int, max_harmonic: int | None = None
) -> ToothErrorProfile:
    """Least-squares Fourier profile of the baseline STE residual in the drive angle.

    Parameters
    ----------
    drive_angle_rad, residual_rad : array
        Baseline samples: drive angle and ``theta1 - theta2 - (offset + a sin(theta1 + d))``.
    teeth : int
        Teeth per gear; harmonics up to ``4 teeth + teeth // 2`` by default (profile errors at
        the mesh frequency and two of its harmonics with their sidebands, pitch errors below it).

    A fit of the same samples made recently (:func:`tooth_error_profiles`) is reused.
    """
    return tooth_error_profiles(drive_angle_rad, [residual_rad], teeth, max_harmonic)[0]


# The profiles of recent fits, by a digest of their samples and harmonics (equal bytes, the same
# deterministic fit): a run's baseline is fitted for its STE and its drive motion in one design
# (tooth_error_profiles), and the tooth-error candidate's stages ask for those fits again.
PROFILE_FIT_ENTRIES = 256  # ~4 kB each
_PROFILE_FITS: dict[bytes, ToothErrorProfile] = {}
_PROFILE_FITS_LOCK = threading.Lock()


def _fit_key(th: np.ndarray, r: np.ndarray, ks: np.ndarray) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for a in (np.array([th.size, r.size, ks.size]), ks, th, r):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.digest()


def tooth_error_profiles(drive_angle_rad: np.ndarray, residuals_rad: Sequence[np.ndarray], teeth: int,
                         max_harmonic: int | None = None) -> list[ToothErrorProfile]:
    """:func:`tooth_error_profile` of each of several residuals on the same drive angles, from one
    design (the harmonics' cosines and sines at every angle) and its normal matrix; each fit is
    kept while among the last :data:`PROFILE_FIT_ENTRIES` (the same values as fitted alone)."""
    th = np.asarray(drive_angle_rad, dtype=float)
    rs = [np.asarray(r, dtype=float) for r in residuals_rad]
    kmax = max_harmonic if max_harmonic is not None else 4 * teeth + teeth // 2
    # need several samples per period of the highest harmonic and more samples than unknowns
    kmax = int(max(2, min(kmax, th.size // 8)))
    ks = np.arange(2, kmax + 1)
    keys = [_fit_key(th, r, ks) for r in rs]
    with _PROFILE_FITS_LOCK:
        out = [_PROFILE_FITS.get(k) for k in keys]
    todo = [i for i, prof in enumerate(out) if prof is None]
    if todo:
        fitted = _fitted_profiles(th, [rs[i] for i in todo], ks)
        with _PROFILE_FITS_LOCK:
            for i, prof in zip(todo, fitted, strict=True):
                out[i] = prof
                _PROFILE_FITS.pop(keys[i], None)
                while len(_PROFILE_FITS) >= PROFILE_FIT_ENTRIES:
                    _PROFILE_FITS.pop(next(iter(_PROFILE_FITS)))
                _PROFILE_FITS[keys[i]] = prof
    return out


def _fitted_profiles(th: np.ndarray, rs: list[np.ndarray], ks: np.ndarray) -> list[ToothErrorProfile]:
    """The least-squares fits of :func:`tooth_error_profiles` computed: the normal equations of the
    design ``[1, cos(k theta)..., sin(k theta)...]`` formed without the design
    (:func:`gear_rattle_analysis.fourier_sums.fourier_normal_equations`, O(samples x K)), one for
    all residuals; each residual's sum of squares from its fitted profile evaluated at every sample.
    An ill-conditioned normal matrix (a fraction of a revolution) falls back to a least-squares
    solution: of the design itself up to :data:`FOURIER_CHUNK_SAMPLES` samples, else of the normal
    equations."""
    n_cols = 1 + 2 * ks.size
    ata, atbs = fourier_normal_equations(th, rs, ks)
    well_conditioned = np.linalg.cond(ata) < 1e10
    design = None if well_conditioned or th.size > FOURIER_CHUNK_SAMPLES else fourier_design(th, ks.astype(float))
    fits = []
    for r, atb in zip(rs, atbs, strict=True):
        if well_conditioned:
            coef = np.linalg.solve(ata, atb)
        elif design is not None:
            coef = np.linalg.lstsq(design, r, rcond=None)[0]
        else:
            coef = np.linalg.lstsq(ata, atb, rcond=None)[0]
        left = r - coef[0] - harmonic_series(th, ks, coef[1 : 1 + ks.size], coef[1 + ks.size :])
        fits.append((coef, float(left @ left)))
    return [_profile_from_fit(coef, resid_ss, ks, th.size, n_cols) for coef, resid_ss in fits]


def _profile_from_fit(coef: np.ndarray, resid_ss: float, ks: np.ndarray, n_samples: int,
                      n_cols: int) -> ToothErrorProfile:
    """A fit's coefficients and residual sum of squares as a :class:`ToothErrorProfile`."""
    dof_noise = max(n_samples - n_cols, 1)
    sigma = float(math.sqrt(resid_ss / dof_noise))
    c = coef[1 : 1 + ks.size]
    s = coef[1 + ks.size :]
    # coefficient standard error for (nearly) uniformly covered angles: sigma sqrt(2/N)
    coef_sigma = sigma * math.sqrt(2.0 / max(n_samples, 1))
    chi2 = float(np.sum(c * c + s * s) / coef_sigma**2) if coef_sigma > 0 else float("inf")
    dof = 2 * ks.size
    power = 0.5 * float(np.sum(c * c + s * s))
    noise_power = 0.5 * dof * coef_sigma**2
    return ToothErrorProfile(ks, c, s, sigma, coef_sigma, chi2, dof, math.sqrt(power),
                             math.sqrt(max(power - noise_power, 0.0)), int(n_samples))


def rotated_profile(profile: ToothErrorProfile, shift_rad: float) -> ToothErrorProfile:
    """``h(theta) = g(theta + shift)``: the profile in a frame whose angle lags by ``shift_rad``.

    ``cos k(theta + s) = cos ks cos k theta - sin ks sin k theta`` (and the sine likewise), so
    ``c'_k = c_k cos ks + s_k sin ks`` and ``s'_k = s_k cos ks - c_k sin ks``.  Checked in
    ``test_identify.py`` by evaluating both sides at random angles (round-off).
    """
    ks = profile.harmonics.astype(float) * float(shift_rad)
    cs, sn = np.cos(ks), np.sin(ks)
    c = profile.cos * cs + profile.sin * sn
    s = profile.sin * cs - profile.cos * sn
    return ToothErrorProfile(profile.harmonics, c, s, profile.noise_rms_rad, profile.coefficient_sigma_rad,
                             profile.chi2, profile.dof, profile.rms_rad, profile.rms_debiased_rad, profile.n_samples)


def pooled_tooth_error_profile(
    drive_angles_rad: list[np.ndarray], residuals_rad: list[np.ndarray], registration_rad: list[float], teeth: int,
    max_harmonic: int | None = None,
) -> ToothErrorProfile:
    """One STE profile from the baselines of several runs, in the registered angle ``psi``.

    A 1:1 pair meshes the same tooth pairs in every revolution and every run, so the STE beyond
    the eccentricity sinusoid is one periodic function of the gear angle; what differs between
    runs is the encoder's arbitrary zero.  Each run's eccentricity fit ``a sin(theta1 + d_j)``
    fixes it: in ``psi = theta1 + d_j`` the sinusoid is ``a sin(psi)`` in every run.  The profile is
    fitted (as :func:`tooth_error_profile`) to all runs' residuals in ``psi``; run j's own profile
    is then ``rotated_profile(pooled, d_j)``.  With N runs the coefficient noise falls by ``sqrt(N)``
    against one run's baseline (a few revolutions, encoder quantisation of the same order as the
    profile itself); :func:`profile_consistency_sigma` tells whether the runs agree at all.

    Parameters
    ----------
    drive_angles_rad, residuals_rad : list of array
        Per run: baseline drive angles and the STE residual (each run's own mean removed here).
    registration_rad : list of float
        Per run: the eccentricity fit's phase ``d_j`` (``EccentricityFit.phase_rad``).
    teeth, max_harmonic : int
        As :func:`tooth_error_profile`.
    """
    return pooled_tooth_error_profiles(drive_angles_rad, [residuals_rad], registration_rad, teeth, max_harmonic)[0]


def pooled_tooth_error_profiles(
    drive_angles_rad: list[np.ndarray], residual_sets_rad: Sequence[list[np.ndarray]], registration_rad: list[float],
    teeth: int, max_harmonic: int | None = None,
) -> list[ToothErrorProfile]:
    """:func:`pooled_tooth_error_profile` of each of several sets of per-run residuals on the same runs'
    drive angles, from one design (:func:`tooth_error_profiles`: the same values as fitted alone)."""
    for residuals_rad in residual_sets_rad:
        if not (len(drive_angles_rad) == len(residuals_rad) == len(registration_rad)) or not drive_angles_rad:
            raise ValueError("pooled_tooth_error_profile needs equal, non-empty lists of runs")
    th = np.concatenate([np.asarray(t, dtype=float) + float(d) for t, d in zip(drive_angles_rad, registration_rad)])
    rs = [np.concatenate([np.asarray(x, dtype=float) - float(np.mean(x)) for x in residuals_rad])
          for residuals_rad in residual_sets_rad]
    return tooth_error_profiles(th, rs, teeth, max_harmonic)


def profile_consistency_sigma(own: ToothErrorProfile, pooled_in_own_frame: ToothErrorProfile) -> float:
    """How many standard deviations a run's own profile lies from the pooled one (chi-square test).

    ``chi2 = sum |z_own - z_pooled|^2 / sigma_own^2`` over the common harmonics, against its
    expectation ``2 K`` under "the same profile plus the run's noise": ``(chi2 - 2K) / sqrt(4K)``.
    Near 0 (within a few units) when the runs share one profile; large when a run differs (gears
    remounted, a different mesh).  The pooled profile's own noise is neglected (N runs: 1/N of it).
    """
    n = min(own.harmonics.size, pooled_in_own_frame.harmonics.size)
    if n == 0 or not own.coefficient_sigma_rad > 0:
        return 0.0
    d = (own.cos[:n] - pooled_in_own_frame.cos[:n]) ** 2 + (own.sin[:n] - pooled_in_own_frame.sin[:n]) ** 2
    chi2 = float(np.sum(d)) / own.coefficient_sigma_rad**2
    return (chi2 - 2 * n) / math.sqrt(4.0 * n)


def profile_correlation(a: ToothErrorProfile, b: ToothErrorProfile) -> float:
    """Normalised correlation of two profiles over a revolution (1: the same shape, 0: unrelated).

    ``sum(c_a c_b + s_a s_b) / sqrt(sum(c_a^2 + s_a^2) sum(c_b^2 + s_b^2))`` over the common
    harmonics.  Unlike :func:`profile_consistency_sigma` it does not grow with the profile's
    strength: a registration jitter of 1e-3 rad moves harmonic 54 by 5 %, many standard errors of a
    strong profile, but leaves the correlation near 1; a remounted gear pair gives about 0.
    """
    n = min(a.harmonics.size, b.harmonics.size)
    num = float(np.sum(a.cos[:n] * b.cos[:n] + a.sin[:n] * b.sin[:n]))
    den = math.sqrt(float(np.sum(a.cos[:n] ** 2 + a.sin[:n] ** 2)) * float(np.sum(b.cos[:n] ** 2 + b.sin[:n] ** 2)))
    return num / den if den > 0 else 0.0


def contact_boundary_profile(
    measured: ToothErrorProfile,
    rotation_hz: float,
    driven_inertia_kgm2: float,
    damping_nms_per_rad: float,
    contact_stiffness_nm_per_rad: float | None,
    contact_damping_nms_per_rad: float = 0.0,
) -> ToothErrorProfile:
    """The boundary profile ``g`` that makes the model's contact reproduce a measured in-contact STE.

    What a rig measures in the unforced baseline is the relative displacement *in contact*, which
    is the static transmission error profile ``g`` plus the contact's dynamic deflection: the
    driven gear has to follow ``g`` with its inertia, through the contact spring.  Feeding the
    measured profile straight into a model with the same compliant contact counts that deflection
    twice (near the contact mode the measured profile is already amplified, and the model
    amplifies it again).  This returns the ``g`` for which the model's own contact law gives back
    the measurement.

    Derivation (Eq. 43 in positive contact, drive at constant speed ``theta1 = 2 pi Omega t``,
    ``y = theta1 - theta2``, contact torque ``k (y - g) + c_c (y' - g')`` on the driven gear)::

        I theta2'' = k (y - g) + c_c (y' - g') - c theta2',    theta2 = 2 pi Omega t - y
        harmonic h (omega = 2 pi h Omega):  Y (k + i omega (c_c + c) - I omega^2) = G (k + i omega c_c)
        =>  G_h = Y_h (k + i omega (c_c + c) - I omega^2) / (k + i omega c_c)

    so ``G = Y`` in the rigid limit ``k -> inf`` (impact law: pass ``contact_stiffness_nm_per_rad``
    None) and the correction grows as ``(omega / omega_contact)^2``.  Checked against the
    event-driven solver: a known profile simulated at constant speed, measured with
    :func:`tooth_error_profile` and corrected here, is recovered to 2 % of its RMS (``test_identify.py``).

    Parameters
    ----------
    measured : ToothErrorProfile
        Baseline profile in the drive angle (harmonic ``h`` per revolution).
    rotation_hz : float
        Gross rotation rate Omega of the baseline [Hz].
    driven_inertia_kgm2, damping_nms_per_rad : float
        Driven gear inertia I [kg m^2] and viscous damping c [N m s/rad].
    contact_stiffness_nm_per_rad : float or None
        The model's contact stiffness k [N m/rad]; None for a rigid contact (no correction).
    contact_damping_nms_per_rad : float
        The model's contact damping c_c [N m s/rad].

    Returns
    -------
    ToothErrorProfile
        The same fit statistics with the coefficients corrected.
    """
    if contact_stiffness_nm_per_rad is None or not math.isfinite(contact_stiffness_nm_per_rad):
        return measured
    k, cc, c, inertia = contact_stiffness_nm_per_rad, contact_damping_nms_per_rad, damping_nms_per_rad, driven_inertia_kgm2
    w = measured.harmonics.astype(float) * TWO_PI * rotation_hz
    factor = (k + 1j * w * (cc + c) - inertia * w**2) / (k + 1j * w * cc)
    z = (measured.cos - 1j * measured.sin) * factor  # g = Re{(cos - i sin) e^{i h theta}}
    return ToothErrorProfile(measured.harmonics, z.real, -z.imag, measured.noise_rms_rad,
                             measured.coefficient_sigma_rad, measured.chi2, measured.dof,
                             math.sqrt(0.5 * float(np.sum(np.abs(z) ** 2))), measured.rms_debiased_rad,
                             measured.n_samples)


# A harmonic of the boundary is kept when its power exceeds the noise's expected power (its estimated
# signal power P - N is positive) and shrunk by 1 - N / P (power subtraction).  Held-out
# tooth-error gains over 13 run-sets of four simulated rigs (docs/discrepancy.md): mean 0.530, min
# 0.361 with this ratio 1; 0.526, min 0.277 with a stricter 4 (a noise-only harmonic passing with
# probability e^-4 instead of e^-1).
BOUNDARY_DETECTION_POWER_RATIO = 1.0


def boundary_noise_power(
    relative_profile: ToothErrorProfile,
    rotation_hz: float,
    driven_inertia_kgm2: float,
    damping_nms_per_rad: float,
    contact_stiffness_nm_per_rad: float | None,
    contact_damping_nms_per_rad: float = 0.0,
    drive_measured: bool = True,
) -> np.ndarray:
    """Expected noise power ``E|n_h|^2`` [rad^2] of each harmonic of a contact boundary from a baseline.

    The boundary is ``G = Y - H Theta2`` with ``H = (-I w^2 + i w c) / (k + i w c_c)``
    (:func:`gear_rattle_analysis.compliant_drive.boundary_from_baseline`; with the drive taken as
    ideal, ``Theta2 = -Y`` and ``G = (1 + H) Y``, :func:`contact_boundary_profile`).  The encoders'
    noise ``n1``, ``n2`` (independent, equal power, non-periodic) reaches ``Y = Theta1 - Theta2`` as
    ``n1 - n2`` with power ``2 sigma^2`` per complex coefficient, ``sigma`` the relative profile's
    ``coefficient_sigma_rad``; so each encoder's is ``sigma^2`` and::

        drive measured:  n_G = n1 - (1 + H) n2           E|n_G|^2 = sigma^2 (1 + |1 + H|^2)
        drive ideal:     n_G = (1 + H) (n1 - n2)         E|n_G|^2 = 2 sigma^2 |1 + H|^2

    ``|H|`` grows as ``I w^2 / k``: the correction multiplies the driven encoder's noise by it.  On
    the project's second simulated rig (24 teeth at 1.5 Hz, 2x the inertia, 16384 counts) it is
    18 at 150 Hz, and the boundary's harmonics above the true profile's (about 110 Hz) read
    4e-6..2e-5 rad each from the noise alone, against 1e-6..3e-6 in ``Y``.
    """
    sigma2 = float(relative_profile.coefficient_sigma_rad) ** 2
    h = np.asarray(relative_profile.harmonics, dtype=float)
    if contact_stiffness_nm_per_rad is None or not math.isfinite(contact_stiffness_nm_per_rad):
        one_plus_h = np.ones(h.size, dtype=complex)
    else:
        w = h * TWO_PI * rotation_hz
        one_plus_h = 1.0 + (-driven_inertia_kgm2 * w**2 + 1j * w * damping_nms_per_rad) / (
            contact_stiffness_nm_per_rad + 1j * w * contact_damping_nms_per_rad)
    if drive_measured:
        return sigma2 * (1.0 + np.abs(one_plus_h) ** 2)
    return 2.0 * sigma2 * np.abs(one_plus_h) ** 2


def pooled_noise_power(own: list[ToothErrorProfile], pooled_in_own_frame: list[ToothErrorProfile]) -> np.ndarray:
    """Noise power ``E|n_h|^2`` of a pooled profile's harmonics, measured from the runs' scatter.

    With ``n`` runs whose own profiles ``Z_j`` carry independent noise of power ``N`` each and the
    pooled profile their mean (``N / n``): ``E|Z_j - Z_pooled|^2 = N (1 - 1/n)``, so the pooled
    profile's noise power is ``mean_j |Z_j - Z_pooled|^2 / (n - 1)``.  Unlike
    :func:`boundary_noise_power` it holds whatever the noise is (quantisation that is not white,
    torque noise, registration jitter); with ``n`` runs it has ``2 (n - 1)`` degrees of freedom per
    harmonic.  Frames: each run's own profile against the pooled one rotated into the run's frame
    (:func:`rotated_profile`); differences of magnitudes do not depend on the frame.
    """
    if len(own) != len(pooled_in_own_frame) or len(own) < 2:
        raise ValueError("pooled_noise_power needs two or more runs, each with the pooled profile in its frame")
    n_h = min(min(p.harmonics.size for p in own), min(p.harmonics.size for p in pooled_in_own_frame))
    acc = np.zeros(n_h)
    for a, b in zip(own, pooled_in_own_frame, strict=True):
        acc += (a.cos[:n_h] - b.cos[:n_h]) ** 2 + (a.sin[:n_h] - b.sin[:n_h]) ** 2
    return acc / (len(own) * (len(own) - 1))


def denoised_profile(profile: ToothErrorProfile, noise_power_rad2: np.ndarray,
                     detection_ratio: float = BOUNDARY_DETECTION_POWER_RATIO) -> ToothErrorProfile:
    """The profile with the harmonics its noise cannot tell from zero removed and the rest debiased.

    Harmonic ``h`` with power ``P = |Z_h|^2`` and expected noise power ``N_h`` is kept when
    ``P > detection_ratio N_h``, scaled by ``1 - N_h / P`` (power subtraction: the kept harmonic's
    expected signal power is ``P - N_h``, approximately), else set to 0.  For a noise-only harmonic
    ``P / N`` is exponentially distributed: with the default ratio 1, 37 % pass (``e^-1``) and of the
    noise power of a boundary made of noise 21.9 % is left (``int_1^inf (x-1)^2/x e^-x dx = E1(1)``;
    with ratio 4, ``e^-4`` and 5.9 %, by quadrature); a harmonic of a true profile 3x the noise in
    amplitude passes scaled by 0.89.

    Why: the model takes every harmonic of the boundary as real.  Where the boundary's correction
    amplifies the driven encoder's noise (:func:`boundary_noise_power`), dozens of noise harmonics
    above the true profile add a boundary acceleration comparable to the forcing's and the model
    predicts separations the rig does not make: on the project's second simulated rig (seed 21)
    the tooth-error extension's held-out gain was -0.06 with them, 0.37 with the boundary cut at
    the true profile's last harmonic (checked by truncation before this was written) and 0.33 /
    0.38 denoised with ratio 4 / 1.
    """
    z = np.asarray(profile.cos, dtype=float) - 1j * np.asarray(profile.sin, dtype=float)
    noise = np.broadcast_to(np.asarray(noise_power_rad2, dtype=float), z.shape)
    power = np.abs(z) ** 2
    keep = power > float(detection_ratio) * noise
    factor = np.where(keep, 1.0 - noise / np.where(power > 0, power, 1.0), 0.0)
    zs = z * factor
    return ToothErrorProfile(profile.harmonics, zs.real, -zs.imag, profile.noise_rms_rad, profile.coefficient_sigma_rad,
                             profile.chi2, profile.dof, math.sqrt(0.5 * float(np.sum(np.abs(zs) ** 2))),
                             profile.rms_debiased_rad, profile.n_samples)


def scaled_profile(profile: ToothErrorProfile, factor: float) -> ToothErrorProfile:
    """``factor * g`` (the fit statistics kept)."""
    return ToothErrorProfile(profile.harmonics, factor * profile.cos, factor * profile.sin, profile.noise_rms_rad,
                             profile.coefficient_sigma_rad, profile.chi2, profile.dof, abs(factor) * profile.rms_rad,
                             abs(factor) * profile.rms_debiased_rad, profile.n_samples)


@dataclass(frozen=True)
class DriveTracking:
    """Achieved drive fluctuation of one run and its ratio to the command.

    ``phasors[k-1]`` is harmonic k of ``theta1 - 2 pi Omega t - theta0`` in the cosine
    convention (see :class:`gear_rattle_analysis.predict.DriveMotion`); ``ratio`` is
    ``phasors[0] / (eps e^{i phi})``: 1 for perfect tracking.  ``phasor_sigma_rad[k-1]``: the
    standard error of each of harmonic k's two components (cosine, sine) from the fit residual,
    ``sigma sqrt(2 / N_eff)`` with the residual's RMS ``sigma`` and ``N_eff = N (1 - r) / (1 + r)``
    samples (``r`` its lag-one autocorrelation: the residual of encoder counts is not white).
    """

    phasors: np.ndarray
    ratio: complex
    residual_rms_rad: float
    rate_error_rad_per_s: float
    n_samples: int
    phasor_sigma_rad: np.ndarray | None = None

    @property
    def gain(self) -> float:
        return float(abs(self.ratio))

    @property
    def lag_rad(self) -> float:
        return float(-np.angle(self.ratio))


def _fourier_phasors(t: np.ndarray, y: np.ndarray, rotation_hz: float, n_harmonics: int, trend: bool = False):
    """Least squares ``y ~ c0 [+ c1 (t - mean t)] + sum_k Re(Y_k e^{2 pi i k Omega t})``, k = 1..n.

    Returns ``(Y, coef, residual)``; ``coef`` starts with ``c0`` (and ``c1`` with ``trend``).
    """
    ks = np.arange(1, n_harmonics + 1)
    cos_m, sin_m = harmonic_columns(TWO_PI * rotation_hz * t, n_harmonics)
    cols = [np.ones((t.size, 1))] + ([(t - t.mean())[:, None]] if trend else []) + [cos_m, sin_m]
    design = np.hstack(cols)
    coef = _least_squares(design, y)
    resid = y - design @ coef
    n0 = 2 if trend else 1
    return coef[n0 : n0 + ks.size] - 1j * coef[n0 + ks.size :], coef, resid


def drive_tracking(
    time_s: np.ndarray, drive_angle_rad: np.ndarray, rotation_hz: float, eps_rad: float, phase_rad: float,
    n_harmonics: int = 5,
) -> DriveTracking:
    """Fit ``theta1 = theta0 + w t + sum_k Re(Y_k e^{2 pi i k Omega t})`` over a forcing window."""
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(drive_angle_rad, dtype=float) - TWO_PI * rotation_hz * t
    phasors, coef, resid = _fourier_phasors(t, y, rotation_hz, n_harmonics, trend=True)
    command = eps_rad * np.exp(1j * phase_rad)
    ratio = complex(phasors[0] / command) if abs(command) > 0 else complex("nan")
    rms = float(np.sqrt(np.mean(resid**2)))
    sigma = np.full(phasors.size, _harmonic_sigma_rad(resid, rms, 2 * n_harmonics + 2))
    return DriveTracking(phasors, ratio, rms, float(coef[1]), int(t.size), sigma)


def _harmonic_sigma_rad(resid: np.ndarray, rms: float, n_parameters: int) -> float:
    """Standard error of one Fourier component fitted over many periods: ``rms sqrt(2 / N_eff)``,
    with the effective sample count of an AR(1) residual (lag-one autocorrelation ``r``)."""
    n = resid.size
    if n <= n_parameters + 2 or not rms > 0.0:
        return float("nan") if n <= n_parameters + 2 else 0.0
    r = float(np.dot(resid[1:], resid[:-1]) / max(float(np.dot(resid, resid)), 1e-300))
    r = min(max(r, 0.0), 0.999)
    n_eff = max((n - n_parameters) * (1.0 - r) / (1.0 + r), 1.0)
    return float(rms * math.sqrt(2.0 / n_eff))


def far_flank_impacts(
    excursion_rad: np.ndarray, period_slices, sample_rate_hz: float, near_rad: float, quarter_samples: int,
    window_samples: int, min_asymmetry_rad_per_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The back-flank impacts of one trajectory: per period its largest excursion and its arrival speed.

    ``excursion_rad`` is ``-x`` (0 on the positive flank, the full backlash at the back flank), raw (not
    smoothed: the average flattens the impact's peak).  In each of ``period_slices`` the largest
    excursion is an impact when it reaches ``near_rad`` and the gear's speed is not symmetric about it:
    the mean speeds over ``window_samples`` ending ``quarter_samples`` (the contact's rise time) before
    the peak and starting as long after it, ``v_in + v_out``, at least ``min_asymmetry_rad_per_s``.  A free
    flight turns smoothly (``v_out = -v_in`` but for the drive's jerk); an impact stops the gear within the
    contact's rise time and the drive carries it back slowly.  Returns ``(peak_rad, v_in_rad_per_s)``.
    """
    e = np.asarray(excursion_rad, dtype=float)
    q, w = quarter_samples, window_samples
    peaks, speeds = [], []
    for sl in period_slices:
        idx = np.arange(*sl.indices(e.size)) if isinstance(sl, slice) else np.arange(e.size)[sl]
        if idx.size < 3:
            continue
        i = int(idx[np.argmax(e[idx])])
        if e[i] < near_rad or i - q - w < 0 or i + q + w >= e.size:
            continue
        v_in = (e[i - q] - e[i - q - w]) * sample_rate_hz / w
        v_out = (e[i + q + w] - e[i + q]) * sample_rate_hz / w
        if v_in + v_out >= min_asymmetry_rad_per_s:
            peaks.append(float(e[i]))
            speeds.append(float(v_in))
    return np.array(peaks), np.array(speeds)


@dataclass(frozen=True)
class FreeFlightFit:
    """Driven-shaft free flight: ``theta2'' = -a theta2' - b + g_c cos theta2 + g_s sin theta2``.

    ``a = c / I`` (1/s), ``b = T_f / I`` (rad/s^2); ``*_sigma`` are bootstrap standard errors
    over segments.  ``speed_range_rad_per_s`` is the spread of driven speeds covered, which is
    what separates viscous from dry friction.
    """

    a_per_s: float
    b_rad_per_s2: float
    gravity_cos_rad_per_s2: float
    gravity_sin_rad_per_s2: float
    a_sigma: float
    b_sigma: float
    n_segments: int
    n_samples: int
    speed_range_rad_per_s: tuple[float, float]
    residual_rms_rad: float
    gravity_cos_sigma: float = float("nan")
    gravity_sin_sigma: float = float("nan")
    gravity_held: bool = False  # g_c, g_s held at given values (``gravity_fixed``), not measured
    # the harmonic torque fitted alongside (``torque_order`` of the gravity angle, from 2 up; None: none)
    # and its amplitude [rad/s^2]
    torque_order: int | None = None
    torque_amplitude_rad_per_s2: float = 0.0

    def gravity_phasor(self) -> tuple[float, float, float, float]:
        """``(amplitude, phase, amplitude_sigma, phase_sigma)`` of ``g_c cos + g_s sin = g cos(theta - phase)``.

        Amplitude in rad/s^2 (``m g E2 / I`` for the eccentric driven gear of Eq. 25), phase in rad;
        the standard errors by first-order propagation of the bootstrap errors of ``g_c, g_s``
        (their covariance neglected).
        """
        gc, gs = self.gravity_cos_rad_per_s2, self.gravity_sin_rad_per_s2
        g = math.hypot(gc, gs)
        if not g > 0.0:
            return 0.0, 0.0, float("nan"), float("nan")
        sc, ss = self.gravity_cos_sigma, self.gravity_sin_sigma
        g_sigma = math.sqrt((gc * sc) ** 2 + (gs * ss) ** 2) / g
        phase_sigma = math.sqrt((gs * sc) ** 2 + (gc * ss) ** 2) / g**2
        return g, math.atan2(gs, gc), g_sigma, phase_sigma

    def damping_nms_per_rad(self, inertia_kgm2: float) -> float:
        return self.a_per_s * inertia_kgm2

    def friction_nm(self, inertia_kgm2: float) -> float:
        return self.b_rad_per_s2 * inertia_kgm2


def free_flight_segments(
    time_s: np.ndarray,
    excursion_rad: np.ndarray,
    backlash_rad: float,
    contact_margin_rad: float,
    trim_samples: int = 10,
    min_samples: int = 20,
    raw_excursion_rad: np.ndarray | None = None,
) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` where the gears are clearly apart (free flight).

    ``excursion_rad`` is the smoothed ``-x``.  A sample is in free flight when it is more than
    ``contact_margin_rad`` away from both flanks; segments are trimmed by ``trim_samples`` at
    each end (contact transients and the smoothing window) and kept if at least ``min_samples``
    long (20: a flight across a small backlash at a higher rotation rate lasts only ~50 samples
    at 1 kHz; 40 discarded every flight of a 0.02 rad, 1.5 Hz rig, leaving damping and friction
    to the weaker amplitude fit).

    ``raw_excursion_rad`` (the unsmoothed ``-x``), when given, must be clear of both flanks too (by
    half the margin): a
    stiff contact's re-mesh bounce lasts 1-2 ms, which the moving average hides (on a rig with a
    312 Hz contact mode 20 % of the flights so found touched a flank and biased the free-flight fit).
    """
    e = np.asarray(excursion_rad, dtype=float)
    mask = (e > contact_margin_rad) & (e < backlash_rad - contact_margin_rad)
    if raw_excursion_rad is not None:
        # half the margin: a contact reaches the flank, while encoder noise near the band's edge
        # should not chop flights (with the full margin 10 % of the samples were lost, and with them
        # the dry-friction estimate of a 16384-count rig moved by 1 sigma)
        r = np.asarray(raw_excursion_rad, dtype=float)
        mask &= (r > 0.5 * contact_margin_rad) & (r < backlash_rad - 0.5 * contact_margin_rad)
    if not mask.any():
        return []
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.nonzero(edges == 1)[0]
    stops = np.nonzero(edges == -1)[0]
    out = []
    for s, e_ in zip(starts, stops, strict=True):
        s2, e2 = s + trim_samples, e_ - trim_samples
        if e2 - s2 >= min_samples:
            out.append((int(s2), int(e2)))
    del time_s
    return out


def _free_flight_normal_equations(segments, fit_gravity: bool = True, torque_order: int | None = None):
    """Per segment ``(G^T G, G^T y, y^T y)`` of :func:`identify_free_flight`'s regression (the
    per-segment start angle and speed projected out; :func:`gear_rattle_analysis.flight_sums.flight_sums`),
    with the sample count and the speeds covered (each segment's start and end speed); ``torque_order``
    adds the cos and sin of that order of the gravity angle as the last two regressors."""
    used = []
    for seg in segments:
        t = np.asarray(seg[0], dtype=float)
        if t.size < 8:
            continue
        th = np.asarray(seg[1], dtype=float)
        used.append((t, th, np.asarray(seg[2], dtype=float) if len(seg) > 2 else th))
    sums = flight_sums(used, fit_gravity, torque_order)
    mats = [(sums.gtg[i], sums.gty[i], float(sums.yty[i])) for i in range(len(used))]
    return mats, sum(t.size for t, _, _ in used), sums.end_speeds_rad_per_s.ravel().tolist()


def identify_free_flight(
    segments: list[tuple[np.ndarray, np.ndarray]],
    n_bootstrap: int = 200,
    seed: int = 0,
    fit_gravity: bool = True,
    gravity_fixed: tuple[float, float] | None = None,
    torque_order: int | None = None,
) -> FreeFlightFit | None:
    """Least-squares identification of ``a, b`` (and gravity) from free-flight segments.

    Parameters
    ----------
    segments : list of (time_s, driven_angle_rad) or (time_s, driven_angle_rad, gravity_angle_rad)
        Free-flight pieces of the driven shaft's angle (raw, quantised).  The optional third array is
        the angle to evaluate the gravity regressors at (the driven angle registered to a common
        zero across runs, since each run's encoder zero is arbitrary).
    gravity_fixed : (g_c, g_s), optional
        Hold the gravity terms at these values [rad/s^2] instead of fitting them: where the flights
        cover a narrow range of angles (one forcing phase) the constant ``b`` and the gravity terms
        are nearly collinear and a free fit trades them (0.90 +- 0.13 rad/s^2 of "friction" on
        friction-free data).
    torque_order : int, optional
        Fit a torque at this order (2 and up) of the gravity angle alongside, ``h_c IIcos(k psi) +
        h_s IIsin(k psi)``: a harmonic torque on the driven shaft that the flights show (the
        free-flight spectrum's significant order) would otherwise be absorbed by the drags and
        gravity (an order-4 ripple of 4.6 rad/s^2 on the independent simulator's flights: c/I at
        -1.02 x the rig file's without it, 0.98 with it).

    Returns
    -------
    FreeFlightFit or None when fewer than two usable segments exist.

    Notes
    -----
    Over a segment starting at ``t0`` (``s = t - t0``), twice integrating the equation gives
    ``theta2(s) = p0 + v0 s - a Int_0^s (theta2 - theta2(0)) - b s^2/2 + g_c IIcos + g_s IIsin``;
    ``p0, v0`` are projected out per segment (their absorption of ``a (theta2(0) - p0) s`` makes the
    noisy start angle harmless).  Checked in the tests on synthetic flights with known a, b.
    """
    n_glob = (4 if fit_gravity else 2) + (2 if torque_order is not None else 0)
    mats, samples, speeds = _free_flight_normal_equations(segments, fit_gravity, torque_order)
    resid_ss = 0.0
    if len(mats) < 2:
        return None
    mat_a = np.array([m[0] for m in mats])
    mat_b = np.array([m[1] for m in mats])
    mat_c = np.array([m[2] for m in mats])
    ata = mat_a.sum(axis=0)
    atb = mat_b.sum(axis=0)
    held = _gravity_held(fit_gravity, gravity_fixed)

    def solve(m_a: np.ndarray, m_b: np.ndarray) -> np.ndarray:
        return _solve_with_fixed(m_a, m_b, held) if held else np.linalg.solve(m_a, m_b)

    try:
        sol = solve(ata, atb)
    except np.linalg.LinAlgError:
        return None
    resid_ss = float(mat_c.sum() - 2 * sol @ atb + sol @ ata @ sol)
    n = len(mats)
    boots = _segment_bootstrap(mat_a, mat_b, solve, n_bootstrap, seed)
    boots = np.array(boots) if boots else np.full((1, n_glob), np.nan)
    sd = np.std(boots, axis=0, ddof=1) if len(boots) > 2 else np.full(n_glob, np.nan)
    gc, gs = (float(sol[2]), float(sol[3])) if fit_gravity else (0.0, 0.0)
    sgc, sgs = (float(sd[2]), float(sd[3])) if fit_gravity and not held else (float("nan"), float("nan"))
    torque = float(np.hypot(sol[-2], sol[-1])) if torque_order is not None else 0.0
    return FreeFlightFit(
        float(sol[0]), float(sol[1]), gc, gs, float(sd[0]), float(sd[1]), n, samples,
        (float(np.min(speeds)), float(np.max(speeds))), float(math.sqrt(max(resid_ss, 0.0) / max(samples, 1))),
        sgc, sgs, bool(held), torque_order, torque,
    )


def _gravity_held(fit_gravity: bool, gravity_fixed: tuple[float, float] | None) -> dict[int, float]:
    """The gravity parameters' indices held at ``gravity_fixed`` (none if not given or not fitted)."""
    if not fit_gravity or gravity_fixed is None:
        return {}
    return {2: float(gravity_fixed[0]), 3: float(gravity_fixed[1])}


def flight_angle_concentration(segments) -> float:
    """Mean resultant length ``|mean exp(i angle)|`` of the flights' gravity angles (third arrays):
    0 for flights spread evenly over the revolution, 1 for flights all at one angle (where gravity's
    terms cannot be told from a constant deceleration).  1.0 when there are no samples."""
    angles = [np.asarray(seg[2], dtype=float) for seg in segments if len(seg) > 2 and len(seg[2])]
    if not angles:
        return 1.0
    a = np.concatenate(angles)
    return float(abs(np.mean(np.exp(1j * a))))


@dataclass(frozen=True)
class DragHypotheses:
    """Free flight explained by one drag at a time: which of the two does the data prefer?

    ``a_damping_only_per_s``: ``a`` fitted with ``b = 0``; ``b_friction_only_rad_per_s2``: ``b``
    fitted with ``a`` held at the rig file's value.  ``delta_chi2``: residual sum of squares of the
    damping-only fit minus the friction-only fit, in units of the full fit's residual variance
    (> 0: friction explains the flights better); ``segment_delta_chi2`` the same per segment
    (``segments_favouring_friction`` of ``n_segments`` are > 0).
    """

    a_damping_only_per_s: float
    b_friction_only_rad_per_s2: float
    delta_chi2: float
    segments_favouring_friction: int
    n_segments: int
    segment_delta_chi2: tuple = ()
    bootstrap_share: float = 0.0  # resamples of the segments keeping the total's sign (_bootstrap_sign_share)

    def preferred(self, min_delta_chi2: float = 4.0, min_bootstrap_share: float = 0.75) -> str | None:
        """``"coulomb_friction"``, ``"damping"`` or None (undecided).

        Decided when the total difference exceeds ``min_delta_chi2`` (2 sigma for one parameter)
        and keeps its sign in at least ``min_bootstrap_share`` of bootstrap resamples of the
        segments (a few segments must not carry it alone; a sign count per segment was tried first
        and failed where 122 short, noisy flights split 70 : 52 against a chi-square of -35).  Used
        only where the amplitudes cannot tell the two apart (scores within 0.05, or both fitted to
        amplitudes), so a weak preference is better than that coin toss; the caller notes it as
        weak.  Measured: shares 0.77-1.0 on seven such sets, all of the right sign.
        """
        if self.n_segments < 2 or not math.isfinite(self.delta_chi2) or abs(self.delta_chi2) < min_delta_chi2:
            return None
        if self.bootstrap_share < min_bootstrap_share:
            return None
        return "coulomb_friction" if self.delta_chi2 > 0 else "damping"


def _segment_bootstrap(mat_a: np.ndarray, mat_b: np.ndarray, solve, n_bootstrap: int, seed: int) -> list[np.ndarray]:
    """Solutions of the free-flight normal equations over bootstrap resamples of the segments.

    ``mat_a[i], mat_b[i]``: segment ``i``'s ``G^T G`` and ``G^T y``; each resample weights the
    segments by how often they are drawn; ``solve(ata, atb)`` gives the parameters (a singular
    resample is skipped)."""
    rng = np.random.default_rng(seed)
    n = len(mat_a)
    boots = []
    for _ in range(n_bootstrap):
        w = np.bincount(rng.integers(0, n, n), minlength=n).astype(float)
        try:
            boots.append(solve(np.einsum("i,ijk->jk", w, mat_a), w @ mat_b))
        except np.linalg.LinAlgError:
            continue
    return boots


def _solve_with_fixed(ata: np.ndarray, atb: np.ndarray, fixed: dict[int, float]) -> np.ndarray:
    """Least squares from the normal equations with some parameters held at given values."""
    n = ata.shape[0]
    free = [i for i in range(n) if i not in fixed]
    p = np.zeros(n)
    for i, v in fixed.items():
        p[i] = v
    rhs = atb[free] - ata[np.ix_(free, list(fixed))] @ np.array(list(fixed.values()), dtype=float)
    p[free] = np.linalg.solve(ata[np.ix_(free, free)], rhs)
    return p


def friction_at_fixed_damping(segments, a_per_s: float, n_bootstrap: int = 200, seed: int = 0,
                              fit_gravity: bool = True,
                              gravity_fixed: tuple[float, float] | None = None,
                              torque_order: int | None = None) -> tuple[float, float] | None:
    """``(b, b_sigma)`` [rad/s^2]: the free flights' dry deceleration with ``a = c / I`` held at ``a_per_s``.

    The regression of :func:`identify_free_flight` with ``a`` fixed (gravity free); ``b_sigma`` by
    bootstrap over segments as there.  Why: over the narrow range of driven speeds of short flights
    (e.g. 5.4-8.9 rad/s) the joint fit trades ``a`` against ``b`` (a 1 % low ``a`` reads as
    ``0.01 a v`` more ``b``); where the flights do not contradict the rig file's damping, the
    friction hypothesis ("dry friction, damping as in the rig file") is this fit, and it is what the
    model that uses the rig file's damping needs.  Measured: foreign variant T_f/I
    2.11 / 2.23 jointly (c/I 1.6 / 1.1 % low) against the true 1.71 / 1.97.  None with fewer than two
    segments.  ``torque_order`` as in :func:`identify_free_flight`.
    """
    mats, _, _ = _free_flight_normal_equations(segments, fit_gravity, torque_order)
    if len(mats) < 2:
        return None
    mat_a = np.array([m[0] for m in mats])
    mat_b = np.array([m[1] for m in mats])
    fixed = {0: float(a_per_s), **_gravity_held(fit_gravity, gravity_fixed)}
    try:
        b = float(_solve_with_fixed(mat_a.sum(axis=0), mat_b.sum(axis=0), fixed)[1])
    except np.linalg.LinAlgError:
        return None
    boots = [p[1] for p in _segment_bootstrap(
        mat_a, mat_b, lambda ata, atb: _solve_with_fixed(ata, atb, fixed), n_bootstrap, seed)]
    b_sigma = float(np.std(boots, ddof=1)) if len(boots) > 2 else float("nan")
    return b, b_sigma


def compare_drag_hypotheses(segments, a_nominal_per_s: float, fit_gravity: bool = True,
                            gravity_fixed: tuple[float, float] | None = None,
                            torque_order: int | None = None) -> DragHypotheses | None:
    """Fit the free flights twice, damping only (``b = 0``) and friction only (``a = a_nominal``).

    For flights too few or too short to separate ``a`` and ``b`` jointly (their regressors are
    nearly collinear over a narrow speed range, so the joint fit's standard errors are large),
    the two one-parameter hypotheses can still be told apart: a viscous change scales the
    deceleration with the speed, a dry torque offsets it.  Same regression as
    :func:`identify_free_flight` (gravity terms free in both); the residual difference is
    measured in units of the full fit's residual variance, per segment and in total.  Checked in
    ``tests/analysis/test_identify.py`` on synthetic flights (friction only, damping only,
    neither).  Returns None with fewer than two segments.  ``torque_order`` as in
    :func:`identify_free_flight` (fitted in both).
    """
    mats, samples, _ = _free_flight_normal_equations(segments, fit_gravity, torque_order)
    if len(mats) < 2:
        return None
    held = _gravity_held(fit_gravity, gravity_fixed)
    n_glob = (4 if fit_gravity else 2) + (2 if torque_order is not None else 0) - len(held)
    ata = sum(m[0] for m in mats)
    atb = sum(m[1] for m in mats)

    def solve(fixed: dict[int, float]) -> np.ndarray:
        return _solve_with_fixed(ata, atb, {**fixed, **held})

    def rss(p: np.ndarray, m) -> float:
        return float(m[2] - 2.0 * p @ m[1] + p @ m[0] @ p)

    try:
        full = solve({}) if held else np.linalg.solve(ata, atb)
        p_d = solve({1: 0.0})
        p_f = solve({0: float(a_nominal_per_s)})
    except np.linalg.LinAlgError:
        return None
    dof = max(samples - n_glob - 2 * len(mats), 1)
    sigma2 = sum(rss(full, m) for m in mats) / dof
    if not sigma2 > 0.0:
        return None
    diff = np.array([rss(p_d, m) - rss(p_f, m) for m in mats]) / sigma2
    total = float(diff.sum())
    return DragHypotheses(float(p_d[0]), float(p_f[1]), total, int(np.count_nonzero(diff > 0)),
                          len(mats), tuple(float(v) for v in diff), _bootstrap_sign_share(diff, total))


def _bootstrap_sign_share(diff: np.ndarray, total: float, n_boot: int = 2000, seed: int = 0) -> float:
    """Share of bootstrap resamples of the segments whose summed difference has the sign of ``total``."""
    if diff.size < 2 or total == 0.0:
        return 0.0
    rng = np.random.default_rng(seed)
    sums = diff[rng.integers(0, diff.size, (n_boot, diff.size))].sum(axis=1)
    return float(np.mean(np.sign(sums) == np.sign(total)))


def separation_excess_rad(
    baseline_residual_rad: np.ndarray,
    forced_time_s: np.ndarray,
    forced_residual_rad: np.ndarray,
    rotation_hz: float,
    quantile: float = 99.9,
) -> float:
    """How far a forced run's excursions off the flank exceed the unforced baseline's [rad].

    Both residuals are the dynamic transmission error with the run's STE profile removed, signed
    positive *away* from the positive-drive flank.  In permanent contact the forced residual holds
    only noise and the contact's deflection at the forcing frequency (removed here by a least
    squares sinusoid at ``Omega``); a gear that leaves the flank for a few milliseconds per period
    (a micro-separation, under any amplitude threshold: the tooth errors' accelerations add to the
    forcing's near the rattle onset) adds one-sided excursions.  Returns the forced residual's
    upper ``quantile`` (per cent) minus the baseline residual's.  Measured on the foreign simulator
    (stiff contact, 40,000 counts/rev): 0.6-0.7 counts without tooth errors (the forced run's
    quantisation decorrelates the two encoders; the unforced one repeats every sample), 0.6-0.7
    with tooth errors at 0.85 eps_c, 3.6-4.3 counts at 0.96 eps_c, where those runs had measured a
    stiffness 10-25x too low.
    """
    t = np.asarray(forced_time_s, dtype=float)
    r = np.asarray(forced_residual_rad, dtype=float)
    _, _, resid = _fourier_phasors(t, r, rotation_hz, 1)
    base = np.asarray(baseline_residual_rad, dtype=float)
    return float(np.percentile(resid, quantile) - np.percentile(base - base.mean(), quantile))


@dataclass(frozen=True)
class ContactStiffnessFit:
    """The mesh's compliance measured in forced runs that stay in contact.

    ``compliance_rad_per_nm``: real part of ``X / T`` at the forcing frequency (contact deflection
    per mesh torque); ``compliance_sigma_rad_per_nm`` its standard error; ``stiffness_nm_per_rad``
    ``1 / compliance`` when the compliance is measured (> 3 sigma), else None with
    ``stiffness_lower_bound_nm_per_rad`` ``1 / (compliance + 3 sigma)``.
    """

    compliance_rad_per_nm: float
    compliance_sigma_rad_per_nm: float
    stiffness_nm_per_rad: float | None
    stiffness_lower_bound_nm_per_rad: float
    n_runs: int
    n_samples: int


def contact_stiffness_from_forced_contact(
    windows: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    rotation_hz: float,
    driven_inertia_kgm2: float,
    damping_nms_per_rad: float,
) -> ContactStiffnessFit | None:
    """The contact's stiffness from forced runs in permanent contact (no disconnection).

    Each window is ``(time_s, drive_angle_rad, x_rad)`` of a run's steady forced part in contact,
    ``x`` the dynamic transmission error (:func:`gear_rattle_analysis.dte.dynamic_transmission_error`,
    0 on the positive flank, larger when the flank is pressed harder).  At the forcing frequency
    ``w = 2 pi Omega`` the drive moves by the phasor ``E`` (drive encoder, gross rotation removed),
    the driven gear by ``E - X``, so the mesh carries ``T = (-I w^2 + i w c)(E - X)`` and deflects by
    ``X = T / (k + i w c_c)``; pooled over the windows by least squares, ``Re(X / T)`` is the
    compliance ``1/k`` (``w c_c`` is 1e-3 of ``k`` here).  Everything the baseline's eccentricity
    fit already holds (its sinusoid in theta1, gravity, the 1/rev torques at constant speed) is
    removed in ``x``; what the forcing adds at ``w`` is the mesh torque of the forced motion.  The
    signal is 1.7e-4 rad for the seed's 259 N m/rad and eps = 0.43 (about a count), 4e-6 rad for
    1e4 N m/rad: a stiff contact gives a lower bound.  The standard error is the larger of the
    white-noise one and, with 3 or more windows, the weighted scatter of the windows' own
    compliances about the pooled one (measured on the foreign simulator's stiff contact without
    tooth errors: per-run values from negative to 3e4 N m/rad, the white-noise error 1.5x too
    small).  Checked in ``tests/analysis/test_identify.py`` on a synthetic linear contact and
    against the simulated rig's stiffness.
    """
    w = TWO_PI * rotation_hz
    num = 0.0 + 0.0j
    den = 0.0
    var = 0.0
    n_used = samples = 0
    per_run = []  # (compliance, weight |T|^2) of each window, for the between-run scatter
    for t, th1, x in windows:
        t = np.asarray(t, dtype=float)
        if t.size < 200:
            continue
        u1 = np.asarray(th1, dtype=float) - w * t
        e = complex(_fourier_phasors(t, u1, rotation_hz, 1)[0][0])
        xph, _, x_res = _fourier_phasors(t, np.asarray(x, dtype=float), rotation_hz, 1)
        xp, x_rms = complex(xph[0]), float(np.sqrt(np.mean(x_res**2)))
        torque = (-driven_inertia_kgm2 * w * w + 1j * w * damping_nms_per_rad) * (e - xp)
        num += np.conj(torque) * xp
        den += abs(torque) ** 2
        var += abs(torque) ** 2 * x_rms**2 * 2.0 / t.size  # SE of X: rms sqrt(2/N) per component
        if abs(torque) > 0.0:
            per_run.append(((np.conj(torque) * xp).real / abs(torque) ** 2, abs(torque) ** 2))
        n_used += 1
        samples += t.size
    if n_used == 0 or den <= 0.0:
        return None
    compliance = float((num / den).real)
    sigma = float(math.sqrt(var) / den) / math.sqrt(2.0)  # the real part's share
    if len(per_run) >= 3:
        # the white-noise error above misses what repeats within a run (quantisation patterns, a
        # tooth-error residual modulated by the forcing): the scatter between runs, when larger,
        # is the error of the weighted mean
        c_run, wt = np.array(per_run).T
        scatter = float(np.sqrt(np.sum(wt * (c_run - compliance) ** 2) / np.sum(wt) / (c_run.size - 1)))
        sigma = max(sigma, scatter)
    stiff = 1.0 / compliance if compliance > 3.0 * sigma else None
    lower = 1.0 / max(compliance + 3.0 * sigma, 1e-30)
    return ContactStiffnessFit(compliance, sigma, stiff, lower, n_used, samples)


@dataclass(frozen=True)
class ImpactPeaks:
    """Re-mesh impacts on the positive-drive flank (:func:`impact_peaks`), one entry per impact.

    ``speeds_rad_per_s``: approach speed; ``peaks_rad``: peak penetration; ``relative_yield_rad``:
    how far the relative angle at the peak falls short of its free path (approach speed times the
    time since contact); ``drive_yield_rad``: how far the drive angle at the same sample falls
    behind its own path extrapolated from before the impact (NaN without a drive angle).
    """

    speeds_rad_per_s: np.ndarray
    peaks_rad: np.ndarray
    relative_yield_rad: np.ndarray
    drive_yield_rad: np.ndarray

    @staticmethod
    def concatenate(items: list[ImpactPeaks]) -> ImpactPeaks:
        cat = [np.concatenate([getattr(i, f) for i in items]) if items else np.zeros(0)
               for f in ("speeds_rad_per_s", "peaks_rad", "relative_yield_rad", "drive_yield_rad")]
        return ImpactPeaks(*cat)


def _quadratic_fits(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares quadratics ``c0 u^2 + c1 u + c2`` of each row of ``y`` over the same row of
    ``u`` (rows x 3, highest power first), as ``np.polyfit(u_row, y_row, 2)`` forms them: the
    Vandermonde columns scaled to unit norm, then solved by QR where polyfit uses the SVD (the same
    coefficients to round-off at the conditions met here; ``tests/analysis/test_identify.py``
    checks them against polyfit)."""
    van = np.stack([u * u, u, np.ones_like(u)], axis=-1)
    scale = np.sqrt(np.einsum("mnk,mnk->mk", van, van))
    q, r = np.linalg.qr(van / scale[:, None, :])
    qty = np.einsum("mnk,mn->mk", q, y)
    return np.linalg.solve(r, qty[..., None])[..., 0] / scale


def _nearest_real_root(c: np.ndarray) -> np.ndarray:
    """Per row of quadratic coefficients ``c`` (highest power first): the real root nearest to 0, or 0
    where there is none, as from ``np.roots`` (a complex pair whose imaginary part is under 1e-12
    counts as a double real root; a zero leading coefficient leaves the linear root).  The roots of
    a real pair come from the cancellation-free ``q = -(c1 + sign(c1) sqrt(c1^2 - 4 c0 c2)) / 2``:
    ``q / c0`` and ``c2 / q``."""
    c0, c1, c2 = c[:, 0], c[:, 1], c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c0 * c2
        sq = np.sqrt(np.abs(disc))
        q = -0.5 * (c1 + np.copysign(sq, c1))
        r1, r2 = q / c0, c2 / q
        pair = np.where(q == 0.0, r1, np.where(np.abs(r1) <= np.abs(r2), r1, r2))
        root = np.where(disc >= 0.0, pair, -0.5 * c1 / c0)
        real = (disc >= 0.0) | (sq / (2.0 * np.abs(c0)) < 1e-12)
        linear = c0 == 0.0
        root = np.where(linear, -c2 / c1, root)
        real = np.where(linear, c1 != 0.0, real) & np.isfinite(root)
    return np.where(real, root, 0.0)


def impact_peaks(
    time_s: np.ndarray,
    x_rad: np.ndarray,
    flight_depth_rad: float,
    drive_angle_rad: np.ndarray | None = None,
    flight_samples: int = 6,
    drive_fit_samples: int = 20,
    window_s: float = 0.025,
) -> ImpactPeaks:
    """Approach speed and peak penetration of every re-mesh impact on the positive-drive flank.

    ``x_rad`` is the dynamic transmission error with the STE profile removed (0 in contact, larger
    when the flank is pressed harder, negative in flight).  An impact is a sample ``i`` with
    ``x >= 0`` after ``flight_samples`` samples all below 0, the first of them below
    ``-flight_depth_rad`` (a real flight, not noise at the flank).  Its approach speed ``v``
    [rad/s] is the slope at the zero crossing of a quadratic through those flight samples; its
    peak is the largest ``x`` before the gear leaves again (``x < -flight_depth_rad``) or
    ``window_s`` has passed.  With ``drive_angle_rad``, the drive's yield at the peak is measured
    against a quadratic through its ``drive_fit_samples`` samples before the impact.  Impacts
    with ``v <= 0`` are dropped.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x_rad, dtype=float)
    th1 = None if drive_angle_rad is None else np.asarray(drive_angle_rad, dtype=float)
    empty = np.zeros(0)
    if t.size < 2:
        return ImpactPeaks(empty, empty, empty, empty)
    dt = float(np.median(np.diff(t)))
    nw = max(int(round(window_s / dt)), 2)
    nf = int(flight_samples)
    nd = max(int(drive_fit_samples), 3)
    deep = x < -flight_depth_rad
    # candidates: x[i] >= 0 after nf samples all below 0, the first below -depth
    landed = np.concatenate([[0], np.cumsum(~(x < 0.0))])  # landed[j] = samples >= 0 before j
    idx = np.arange(max(nf, nd), x.size - 1)
    cand = idx[(x[idx] >= 0.0) & deep[idx - nf] & (landed[idx] - landed[idx - nf] == 0)]
    # each candidate's window: up to nw samples from it, cut before the first deep one (never the
    # candidate itself, which is >= 0); its peak is the window's first largest sample
    pos = cand[:, None] + np.arange(nw)
    inside = pos < x.size
    win = np.where(inside, x[np.minimum(pos, x.size - 1)], -np.inf)
    leaving = win < -flight_depth_rad
    size = np.where(leaving.any(axis=1), np.argmax(leaving, axis=1), inside.sum(axis=1))
    win[np.arange(nw) >= size[:, None]] = -np.inf
    peak_at = np.argmax(win, axis=1)
    # an impact starts after the previous one's window
    kept, next_free = [], 0
    for k, (i, n_win) in enumerate(zip(cand.tolist(), size.tolist())):
        if i >= next_free:
            kept.append(k)
            next_free = i + n_win
    i, j = cand[kept], cand[kept] + peak_at[kept]
    peak = win[kept, peak_at[kept]]
    # approach speed: the slope at the zero crossing of the quadratic through the flight samples
    back = i[:, None] + np.arange(-nf, 0)
    c = _quadratic_fits(t[back] - t[i, None], x[back])
    tc = _nearest_real_root(c)
    v = 2.0 * c[:, 0] * tc + c[:, 1]
    hit = v > 0.0
    i, j, v, tc, peak = i[hit], j[hit], v[hit], tc[hit], peak[hit]
    rel = v * (t[j] - t[i] - tc) - x[j]
    drv = np.full(i.size, np.nan)
    if th1 is not None and i.size:
        # the drive's yield at the peak against its quadratic path through the nd samples before
        back = i[:, None] + np.arange(-nd, 0)
        # (angles taken from the impact's own, so the fit does not lose digits to a large angle)
        cd = _quadratic_fits(t[back] - t[i, None], th1[back] - th1[i, None])
        u = t[j] - t[i]
        drv = (cd[:, 0] * u + cd[:, 1]) * u + cd[:, 2] - (th1[j] - th1[i])
    return ImpactPeaks(v, peak, rel, drv)


@dataclass(frozen=True)
class ImpactStiffnessFit:
    """The contact's stiffness from the peak penetration of re-mesh impacts.

    ``stiffness_nm_per_rad`` is the estimate, a lower bound when ``resolution_limited`` (the mean
    peak is under 2 encoder counts: the penetration is not resolved, the true peak may be smaller).
    ``seconds_per_rad_per_s`` is the ratio of summed peaks to summed approach speeds;
    ``drive_share`` the drive's measured share of the yield within the impacts (0: it does not
    yield).
    """

    stiffness_nm_per_rad: float
    resolution_limited: bool
    seconds_per_rad_per_s: float
    mean_peak_counts: float
    mean_speed_rad_per_s: float
    n_impacts: int
    drive_share: float = 0.0


def contact_stiffness_from_impacts(
    impacts: ImpactPeaks,
    driven_inertia_kgm2: float,
    contact_damping_ratio: float,
    resolution_rad: float,
    min_impacts: int = 30,
) -> ImpactStiffnessFit | None:
    """``k`` from impacts: the peak penetration of a damped contact met at speed ``v``.

    A driven gear of inertia ``I`` meeting a flank of stiffness ``k`` and damping ratio ``zeta``
    at relative speed ``v`` (a drive that does not yield within the impact, the mesh torque far
    above drag and forcing) follows ``x'' + 2 zeta w x' + w^2 x = 0``, ``x(0) = 0``, ``x'(0) = v``,
    ``w = sqrt(k / I)``; its peak is ``v / w * exp(-zeta / sqrt(1 - zeta^2) * atan(sqrt(1 - zeta^2) / zeta))``
    (the first zero of ``x'``).  So ``k = I (f / r)^2`` with ``r`` = sum of peaks / sum of speeds and
    ``f`` that exponential.  ``zeta`` is the model's own contact damping ratio (the estimate is the
    stiffness for which the model's impacts penetrate as the measured ones do).  Checked against
    the foreign simulator's ideal drive (``docs/discrepancy.md``): 259.3 N m/rad measured as 268
    from 662 impacts (binned by speed, the ratios are 2.3-3.4e-3 s against the formula's 2.72e-3);
    1e4 as resolution-limited bounds of 9.6e3 (40,000 counts) and 5.6e3 (20,000 counts).  A drive
    that yields within the impact shares the penetration (the project's simulated rigs: 527 and 388
    for 259.3).  The peak formula is checked against numerical integration, the estimator on a
    synthetic quantised impact train (``tests/analysis/test_identify.py``).  None with fewer than
    ``min_impacts`` impacts faster than 0.05 rad/s.
    """
    v, p = impacts.speeds_rad_per_s, impacts.peaks_rad
    ok = np.isfinite(v) & np.isfinite(p) & (v > 0.05)
    if ok.sum() < min_impacts:
        return None
    mean_peak = float(np.mean(p[ok]))
    limited = mean_peak < 2.0 * resolution_rad
    ratio = max(mean_peak, resolution_rad if limited else 0.0) / float(np.mean(v[ok]))
    z = min(max(float(contact_damping_ratio), 0.0), 0.99)
    f = math.exp(-z / math.sqrt(1.0 - z * z) * math.atan2(math.sqrt(1.0 - z * z), z)) if z > 0 else 1.0
    # the drive's share of the yield: rho = I2 / (I1 + I2) for a drive free within the impact, so
    # the impact's inertia is I2 (1 - rho) = I1 I2 / (I1 + I2)
    drv, rel = impacts.drive_yield_rad[ok], impacts.relative_yield_rad[ok]
    both = np.isfinite(drv) & np.isfinite(rel)
    share = float(np.sum(drv[both]) / np.sum(rel[both])) if both.any() and np.sum(rel[both]) > 0 else 0.0
    share = min(max(share, 0.0), 0.9)
    inertia = driven_inertia_kgm2 * (1.0 - share)
    k = inertia * (f / ratio) ** 2 if ratio > 0 else float("inf")
    return ImpactStiffnessFit(float(k), bool(limited), float(ratio), mean_peak / resolution_rad,
                              float(np.mean(v[ok])), int(ok.sum()), share)
