"""The drive as an inertia on its servo: the two-degree-of-freedom extension for tooth errors.

The paper's model (Eq. 43) treats the drive gear as a displacement source: it follows Eq. 1
exactly whatever the mesh does.  A real drive is an inertia ``J1`` held on its command by a
servo.  At the once-per-revolution forcing that is a fine approximation (the loop is some 30x
faster), but the tooth errors excite the mesh at 18-60 harmonics of the rotation, near and
above the servo bandwidth, where the drive yields to the mesh torque.  Measured on the
simulated rig (docs/discrepancy.md): a one-degree-of-freedom model fed the *true* tooth profile
mispredicts the amplitudes as badly as the model without it (2.6 mrad RMS against 2.6); the
same profile in a model whose drive yields predicts them to 0.17 mrad.

Model (non-dimensional as :mod:`gear_rattle_analysis.solver`, ``tau = Omega t``, ``' = d/dtau``)::

    drive deviation from its command e:   e'' = -d1 e' - k1 e - mu C
    relative displacement x:              x'' + delta x' = f(tau) - (1 + mu) C - (d1 - delta) e' - k1 e
    contact (stiff law of Eq. 43):        C = kappa (x - b_pos) + delta_c (x' - b_pos')   for x > b_pos,
                                          the same with b_neg for x < b_neg, else 0

with ``mu = I / J1``, ``k1 = Kp / (J1 Omega^2)``, ``d1 = Kd / (J1 Omega)`` and ``f``, ``b_pos`` of
:func:`gear_rattle_analysis.predict.build_model_spec`.  Derivation: with ``theta1 = theta1_cmd + e``
and ``x = theta1 - theta2`` (less the eccentricity sinusoid, moved into ``f`` as in the 1-DOF
model), the driven gear obeys ``theta2'' + delta theta2' = C`` and the drive deviation
``J1 e'' + Kd e' + Kp e = -I Omega^2 C`` (the servo's feedforward makes the commanded motion
exact without mesh torque); eliminating ``theta2`` gives the two lines above.  ``mu -> 0`` (an
infinitely stiff or heavy drive) is the 1-DOF model exactly: checked against the event-driven
solver in ``tests/analysis/test_compliant_drive.py``.

Identification from the unforced baseline (:func:`identify_drive_compliance`): at constant
speed in contact, every tooth harmonic ``h`` (``w = 2 pi h Omega``) of the drive's deviation
``Theta1`` and of the relative displacement ``Y`` is measured (drive encoder, both encoders);
the driven gear moves by ``Theta2 = Theta1 - Y`` and so carries the mesh torque
``T = (-I w^2 + i w c) Theta2``; the drive's dynamic stiffness is ``D1 = -T / Theta1 = Kp - J1 w^2
+ i w Kd`` - linear in (Kp, J1, Kd), fitted by weighted least squares over the harmonics where
the drive's motion is measured above its noise.  The contact boundary follows from the same
torque: ``T = Kc (Y - G)`` with ``Kc = k + i w c_c`` gives ``G = Y - T / Kc``
(:func:`boundary_from_baseline`; with ``Theta1 = 0`` this is
:func:`gear_rattle_analysis.identify.contact_boundary_profile`).  On the simulated rig the pooled
boundary correlates 0.99 with the true profile and has its RMS to 0.5 %.

The integrator is classical RK4 at a fixed step (default 4000 steps per forcing period: about
60 per period of the contact mode), with the contact switch evaluated at every stage like the
simulated rig's own integrator; the forcing and boundary are tabulated at half steps once per
run.  It is not event-exact like :mod:`gear_rattle_analysis.solver`; its agreement with it in
the 1-DOF limit is the stated check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .solver import FourierSeries, ModelSpec
from .threads import map_in_threads

__all__ = [
    "DriveCompliance",
    "identify_drive_compliance",
    "boundary_from_baseline",
    "boundary_from_forced_contact",
    "ForcedContactBoundary",
    "ForcedRunSamples",
    "mesh_transfer",
    "simulate_compliant",
    "CompliantResult",
    "predict_run_compliant_ensemble",
]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class DriveCompliance:
    """The drive as ``J1 e'' + Kd e' + Kp e = -T`` (T the mesh torque on the driven gear).

    Attributes
    ----------
    inertia_kgm2, stiffness_nm_per_rad, damping_nms_per_rad : float
        J1 [kg m^2], Kp [N m/rad], Kd [N m s/rad] of the fit.
    n_harmonics : int
        Harmonics used in the fit.
    relative_residual : float
        Weighted RMS of the fit's residual over that of the fitted dynamic stiffness (0 = exact).
    inertia_sigma_kgm2 : float
        Standard error of J1 from the fit's residual.
    """

    inertia_kgm2: float
    stiffness_nm_per_rad: float
    damping_nms_per_rad: float
    n_harmonics: int = 0
    relative_residual: float = 0.0
    inertia_sigma_kgm2: float = float("nan")

    def nondimensional(self, driven_inertia_kgm2: float, rotation_hz: float) -> tuple[float, float, float]:
        """(mu, d1, k1) of the model at the rotation rate Omega [Hz] (tau = Omega t)."""
        j1 = self.inertia_kgm2
        return (driven_inertia_kgm2 / j1, self.damping_nms_per_rad / (j1 * rotation_hz),
                self.stiffness_nm_per_rad / (j1 * rotation_hz**2))


def _complex(profile) -> np.ndarray:
    """Profile coefficients as ``Z_h = cos_h - i sin_h`` (``g = Re{Z e^{i h theta}}``)."""
    return np.asarray(profile.cos, dtype=float) - 1j * np.asarray(profile.sin, dtype=float)


def identify_drive_compliance(
    relative_profile, drive_profile, rotation_hz: float, driven_inertia_kgm2: float, damping_nms_per_rad: float,
    min_snr: float = 4.0, strong_fraction: float = 0.1,
) -> DriveCompliance | None:
    """Fit the drive's dynamic stiffness ``D1 = Kp - J1 w^2 + i w Kd`` to the baseline's tooth harmonics.

    Parameters
    ----------
    relative_profile, drive_profile : ToothErrorProfile
        Baseline Fourier profiles (same harmonics, same angle frame) of the relative displacement
        ``Y`` (the STE residual) and of the drive's deviation from uniform rotation ``Theta1``.
    rotation_hz : float
        Omega of the baseline [Hz].
    driven_inertia_kgm2, damping_nms_per_rad : float
        I and c of the driven gear (rig file).
    min_snr : float
        A harmonic enters the fit when ``|Theta1_h|`` exceeds ``min_snr`` coefficient standard errors
    strong_fraction : float
        ... and ``|Y_h|`` is at least this fraction of the strongest harmonic of ``Y``.

    Returns
    -------
    DriveCompliance or None
        None when fewer than 3 harmonics qualify or the fit is unphysical (J1 <= 0).
    """
    zy, z1 = _complex(relative_profile), _complex(drive_profile)
    h = np.asarray(relative_profile.harmonics, dtype=float)
    n = min(zy.size, z1.size)
    zy, z1, h = zy[:n], z1[:n], h[:n]
    w = TWO_PI * rotation_hz * h
    z2 = z1 - zy  # the driven gear's motion
    torque = (-driven_inertia_kgm2 * w**2 + 1j * w * damping_nms_per_rad) * z2
    sigma1 = max(float(drive_profile.coefficient_sigma_rad), 1e-300)
    # harmonics where the mesh drives the drive: a strong relative profile (the drive also moves by
    # itself - torque noise, the servo acting on a quantised encoder - at a floor of a few 1e-6 rad
    # per harmonic, which dominates where the profile is weak) and the drive's motion measured
    mag_y = np.abs(zy)
    use = (np.abs(z1) > min_snr * sigma1 * math.sqrt(2.0)) & (mag_y >= strong_fraction * (mag_y.max() if mag_y.size else 0.0))
    if int(use.sum()) < 3:
        return None
    d1 = -torque[use] / z1[use]
    ww = w[use]
    # weights: the mesh-driven part of Theta1 grows with the mesh torque, i.e. with |Y|
    wt = mag_y[use] / max(float(mag_y[use].max()), 1e-300)
    # real part: Kp - J1 w^2 ; imaginary part: Kd w
    a_re = np.column_stack([np.ones_like(ww), -ww**2]) * wt[:, None]
    coef_re, *_ = np.linalg.lstsq(a_re, d1.real * wt, rcond=None)
    a_im = (ww * wt)[:, None]
    coef_im, *_ = np.linalg.lstsq(a_im, d1.imag * wt, rcond=None)
    kp, j1 = float(coef_re[0]), float(coef_re[1])
    kd = float(coef_im[0])
    if not (j1 > 0.0 and math.isfinite(j1)):
        return None
    fitted = kp - j1 * ww**2 + 1j * ww * kd
    resid = (d1 - fitted) * wt
    rel = float(np.sqrt(np.sum(np.abs(resid) ** 2)) / max(np.sqrt(np.sum(np.abs(fitted * wt) ** 2)), 1e-300))
    # J1's standard error from the weighted residual of the real part
    r_re = a_re @ coef_re - d1.real * wt
    dof = max(a_re.shape[0] - 2, 1)
    s2 = float(r_re @ r_re) / dof
    try:
        cov = s2 * np.linalg.inv(a_re.T @ a_re)
        j_sigma = float(math.sqrt(max(cov[1, 1], 0.0)))
    except np.linalg.LinAlgError:
        j_sigma = float("nan")
    return DriveCompliance(j1, max(kp, 0.0), max(kd, 0.0), int(use.sum()), rel, j_sigma)


def boundary_from_baseline(
    relative_profile, drive_profile, rotation_hz: float, driven_inertia_kgm2: float, damping_nms_per_rad: float,
    contact_stiffness_nm_per_rad: float, contact_damping_nms_per_rad: float,
):
    """The contact-boundary profile G for which the model's contact carries the measured mesh torque.

    ``G = Y - T / Kc`` per harmonic with ``T = (-I w^2 + i w c)(Theta1 - Y)`` and ``Kc = k + i w c_c``
    (module docstring).  Returns a :class:`~gear_rattle_analysis.identify.ToothErrorProfile` with the
    relative profile's statistics.
    """
    from .identify import ToothErrorProfile

    zy, z1 = _complex(relative_profile), _complex(drive_profile)
    n = min(zy.size, z1.size)
    h = np.asarray(relative_profile.harmonics[:n], dtype=float)
    w = TWO_PI * rotation_hz * h
    torque = (-driven_inertia_kgm2 * w**2 + 1j * w * damping_nms_per_rad) * (z1[:n] - zy[:n])
    zg = zy[:n] - torque / (contact_stiffness_nm_per_rad + 1j * w * contact_damping_nms_per_rad)
    rp = relative_profile
    return ToothErrorProfile(rp.harmonics[:n], zg.real, -zg.imag, rp.noise_rms_rad, rp.coefficient_sigma_rad,
                             rp.chi2, rp.dof, math.sqrt(0.5 * float(np.sum(np.abs(zg) ** 2))), rp.rms_debiased_rad,
                             rp.n_samples)


def mesh_transfer(w_rad_per_s, drive: DriveCompliance | None, driven_inertia_kgm2: float, damping_nms_per_rad: float,
                  contact_stiffness_nm_per_rad: float | None, contact_damping_nms_per_rad: float) -> np.ndarray:
    """``F(w) = Y / G``: the relative displacement in contact per unit of the contact boundary at frequency w.

    From the module's equations at one frequency (contact torque on the driven gear
    ``T = Kc (Y - G)``, ``Kc = k + i w c_c``; driven gear ``T = (-I w^2 + i w c) Theta2``; drive
    ``D1 Theta1 = -T``; ``Y = Theta1 - Theta2``)::

        Y = -T P,  P = 1 / D1 + 1 / (-I w^2 + i w c)   =>   F = Kc P / (1 + Kc P)

    ``drive`` None is the ideal drive (``1 / D1 = 0``), where ``1 / F`` is
    :func:`gear_rattle_analysis.identify.contact_boundary_profile`'s factor; a rigid contact
    (``contact_stiffness_nm_per_rad`` None) gives ``F = 1``.  Checked in ``test_compliant_drive.py``:
    ``Y = F G`` and the drive's ``Theta1 = -T / D1`` fed to :func:`boundary_from_baseline` give back G.
    """
    w = np.asarray(w_rad_per_s, dtype=float)
    if contact_stiffness_nm_per_rad is None or not math.isfinite(contact_stiffness_nm_per_rad):
        return np.ones(w.shape, dtype=complex)
    p = 1.0 / (-driven_inertia_kgm2 * w**2 + 1j * w * damping_nms_per_rad)
    if drive is not None:
        p = p + 1.0 / (drive.stiffness_nm_per_rad - drive.inertia_kgm2 * w**2 + 1j * w * drive.damping_nms_per_rad)
    kc = contact_stiffness_nm_per_rad + 1j * w * contact_damping_nms_per_rad
    return kc * p / (1.0 + kc * p)


@dataclass(frozen=True)
class ForcedRunSamples:
    """What :func:`boundary_from_forced_contact` needs of one forced run.

    Attributes
    ----------
    time_s, drive_angle_rad : ndarray
        The forced run's samples (steady part; eps constant).
    relative_rad : ndarray
        Its relative displacement from the positive flank, eccentricity sinusoid removed
        (:func:`gear_rattle_analysis.dte.dynamic_transmission_error`: 0 on the flank, < 0 in the gap).
    registration_rad : float
        The run's eccentricity phase ``d`` (``psi = theta1 + d`` is common to all runs).
    rotation_hz, eps_rad : float
        Omega [Hz] and the forcing amplitude [rad].
    """

    time_s: np.ndarray
    drive_angle_rad: np.ndarray
    relative_rad: np.ndarray
    registration_rad: float
    rotation_hz: float
    eps_rad: float


@dataclass(frozen=True)
class ForcedContactBoundary:
    """The contact boundary measured in the forced runs' contact phases (:func:`boundary_from_forced_contact`).

    Attributes
    ----------
    profile : ToothErrorProfile
        ``G`` in the registered angle ``psi`` (rotate by a run's ``d`` for its own frame).
    noise_power_rad2 : ndarray
        Per harmonic, the expected noise power ``E|n_h|^2`` of ``Z_h = cos_h - i sin_h`` (white
        residual), for :func:`gear_rattle_analysis.identify.denoised_profile`.
    n_samples, n_runs : int
        Contact samples in the final fit (every ``FORCED_CONTACT_FIT_STEP``-th) and the runs they came from.
    contact_share : float
        The share of the forced runs' samples found in contact.
    residual_rms_rad : float
        RMS of what the fit leaves (the encoders' dithered quantisation, ~0.41 counts, if the model holds).
    condition : float
        Condition number of the normal equations (large: the contact phases miss part of the revolution).
    """

    profile: object
    noise_power_rad2: np.ndarray
    n_samples: int
    n_runs: int
    contact_share: float
    residual_rms_rad: float
    condition: float


FORCED_CONTACT_MARGIN_COUNTS = 3.0  # a sample is in contact within this many counts of the flank (+ the forcing deflection)
FORCED_CONTACT_EXIT_GUARD_S = 0.015  # dropped before a contact phase ends: the separation's first counts
FORCED_CONTACT_DECAY_TIMES = 4.0  # dropped after one starts, in decay times of the contact mode (the re-mesh ringing)
FORCED_CONTACT_PASSES = 3  # fits: the flank threshold's contact, then twice the contact the previous fit explains
FOURIER_BLOCK_ROWS = 32768  # rows of the design built at once
_EMPTY = np.empty(0)
_EMPTY_2D = np.empty((0, 0))
FORCED_CONTACT_MASK_PASS_STEP = 4  # the passes that only find the contact fit every 4th sample of it
FORCED_CONTACT_FIT_STEP = 2  # the last pass every 2nd: its noise is some 100x below a seed-size profile's harmonics


def _contact_mask(inc: np.ndarray, fs_hz: float, entry_guard_s: float) -> np.ndarray:
    """The samples of ``inc`` less the exit and entry guards of each of its phases (runs of True)."""
    inc = np.asarray(inc, dtype=bool)
    n = inc.size
    out = inc.copy()
    edges = np.diff(inc.astype(np.int8))
    pre = int(math.ceil(FORCED_CONTACT_EXIT_GUARD_S * fs_hz))
    post = int(math.ceil(entry_guard_s * fs_hz))
    for i in np.nonzero(edges == -1)[0]:  # last contact sample i
        out[max(0, i + 1 - pre):i + 1] = False
    for i in np.nonzero(edges == 1)[0]:  # first contact sample i + 1
        out[i + 1:min(n, i + 1 + post)] = False
    if n and inc[0]:  # a phase under way at the start: its entry is not seen
        out[:post] = False
    return out


def boundary_from_forced_contact(
    runs, harmonics, drive: DriveCompliance | None, driven_inertia_kgm2: float, damping_nms_per_rad: float,
    contact_stiffness_nm_per_rad: float | None, contact_damping_nms_per_rad: float, resolution_rad: float,
) -> ForcedContactBoundary | None:
    """The contact boundary from the forced runs' contact phases, where both encoders dither.

    Why: an unforced baseline at a whole number of encoder counts per sample reads the mesh through
    quantisers that do not dither (the drive advances the same counts every sample; the driven one
    creeps through them with the eccentricity sinusoid), and the pattern repeats every revolution and
    every run, so no pooling removes it (``benchmarks/bench_quantised_profile.py``).  In a forced run
    the drive sweeps through the counts at a varying speed; while the gears stay in contact the
    relative displacement is the boundary seen through the mesh's dynamics, read through dithered
    encoders (dithered, not white: wherever the counts per sample pass a whole number the encoders
    stall on a grid phase for a while).

    Model (quasi-static in the speed: the forcing changes the speed ``theta1'`` slowly against the
    decay of the contact and drive responses)::

        x(t) = Re sum_h F(h theta1'(t)) Z_h e^{i h psi(t)} + a_j + b_j cos(2 pi Omega t) + c_j sin(2 pi Omega t)

    with ``F`` from :func:`mesh_transfer`, ``psi = theta1 + d_j`` and, per run j, a level and the
    contact's deflection under the forcing's once-per-revolution torque (nuisance, projected out).
    The ``Z_h`` are fitted by least squares, pooled over runs, on the samples in contact: within
    ``FORCED_CONTACT_MARGIN_COUNTS`` counts of the flank (plus twice the forcing's deflection
    ``I eps (2 pi Omega)^2 / k``), less ``FORCED_CONTACT_EXIT_GUARD_S`` before each separation and
    ``FORCED_CONTACT_DECAY_TIMES`` decay times ``2 I / (c + c_c)`` of the contact mode after each
    re-mesh.  ``FORCED_CONTACT_PASSES - 1`` further passes take as contact what the previous fit
    explains (a 5 ms mean of the residual above -4 of its standard errors), whatever the threshold
    said, with the same guards.  ``theta1'`` is the derivative of the drive angle's fit by the
    rotation's first 3 harmonics and a trend (the measured motion, servo errors included).  The noise
    power per harmonic is the larger of the white-residual formula and the scatter between two
    halves of the runs (alternate runs; ``FORCED_CONTACT_NOISE_BAND`` harmonics per band).

    Checked on the seed case C run-set (64 runs, tooth errors of 1.2e-4 rad RMS; the truth in the
    simulator, not read here; ``benchmarks/bench_quantised_profile.py --runset``): correlation 0.9988
    with the true profile and 5.1 % RMS error, against 0.9812 and 19.4 % for the baselines' boundary;
    harmonic 18 within 0.15 rad in phase against 1.15.
    Tested in ``tests/analysis/test_compliant_drive.py`` on synthetic contact phases read through
    whole-count encoders and on 8 runs of the simulated rig.

    Parameters
    ----------
    runs : sequence of ForcedRunSamples
    harmonics : array of int
        Harmonics per revolution to fit (the baseline profile's).
    drive : DriveCompliance or None
        The drive's dynamic stiffness (None: an ideal drive).
    driven_inertia_kgm2, damping_nms_per_rad, contact_stiffness_nm_per_rad, contact_damping_nms_per_rad : float
        I, c, k (None: rigid), c_c of the model.
    resolution_rad : float
        One encoder count [rad].

    Returns
    -------
    ForcedContactBoundary or None
        None when fewer than 10 samples per unknown are in contact or the normal equations are singular.
    """
    hs = np.asarray(harmonics, dtype=np.int64)
    n_cols = 2 * hs.size
    if n_cols == 0:
        return None
    k, cc = contact_stiffness_nm_per_rad, contact_damping_nms_per_rad
    decay_s = 2.0 * driven_inertia_kgm2 / max(damping_nms_per_rad + cc, 1e-12)
    if drive is not None and drive.damping_nms_per_rad > 0:
        decay_s = max(decay_s, 2.0 * drive.inertia_kgm2 / drive.damping_nms_per_rad)
    entry_guard_s = min(max(FORCED_CONTACT_DECAY_TIMES * decay_s, 0.02), 0.5)

    def transfer(w):
        return mesh_transfer(w, drive, driven_inertia_kgm2, damping_nms_per_rad, k, cc)

    cr = _contact_runs(runs, hs, transfer, driven_inertia_kgm2, k, resolution_rad, entry_guard_s)
    coef = np.zeros(n_cols)
    for _pass in range(FORCED_CONTACT_PASSES):
        last = _pass + 1 == FORCED_CONTACT_PASSES
        fit = _accumulate(cr, hs, coef, FORCED_CONTACT_FIT_STEP if last else FORCED_CONTACT_MASK_PASS_STEP)
        if fit.n_used < 10 * n_cols:
            return None
        cond = float(np.linalg.cond(fit.ata))
        if not math.isfinite(cond) or cond > 1e8:
            return None
        coef = np.linalg.solve(fit.ata, fit.atb)
        sigma = math.sqrt(max(fit.yy - 2.0 * coef @ fit.atb + coef @ fit.ata @ coef, 0.0) / max(fit.n_used - n_cols, 1))
        if last:
            break
        _refine_masks(cr, hs, coef, sigma, entry_guard_s)
    cov = np.linalg.inv(fit.ata) * sigma**2
    var = np.diag(cov)
    noise_power = _halves_noise_power(var[0::2] + var[1::2], fit)
    prof = _fitted_profile(hs, coef, var, noise_power, sigma, n_cols, fit.n_used)
    share = sum(int(m.sum()) for m in cr.masks) / max(cr.n_total, 1)
    return ForcedContactBoundary(prof, noise_power, fit.n_used, fit.n_runs, share, sigma, cond)


@dataclass
class _ContactRuns:
    """Per forced run: the drive speed, registered angle, relative angle, nuisance columns, sample rate,
    contact mask and transfer table of :func:`boundary_from_forced_contact`."""

    speeds: list
    psis: list
    xs: list
    nuis: list
    rates: list
    masks: list
    tables: list
    n_total: int


def _contact_runs(runs, hs: np.ndarray, transfer, driven_inertia_kgm2: float, k: float | None,
                  resolution_rad: float, entry_guard_s: float) -> _ContactRuns:
    """The runs' samples, their first contact masks (the flank threshold) and transfer tables."""
    rigid = k is None or not math.isfinite(k)

    def one_run(r) -> tuple:  # the runs are independent: side by side in threads
        t = np.asarray(r.time_s, dtype=float)
        fs = (t.size - 1) / max(float(t[-1] - t[0]), 1e-12)
        x = np.asarray(r.relative_rad, dtype=float)
        deflection = 0.0 if rigid else driven_inertia_kgm2 * abs(r.eps_rad) * (TWO_PI * r.rotation_hz) ** 2 / k
        thr = FORCED_CONTACT_MARGIN_COUNTS * resolution_rad + 2.0 * deflection
        w_rot = TWO_PI * r.rotation_hz
        speed = _drive_speed(t, r.drive_angle_rad, r.rotation_hz)
        return (speed, np.asarray(r.drive_angle_rad, dtype=float) + r.registration_rad, x,
                np.column_stack([np.ones_like(t), np.cos(w_rot * t), np.sin(w_rot * t)]), fs,
                _contact_mask(x > -thr, fs, entry_guard_s), _transfer_table(speed, hs, transfer), t.size)

    cr = _ContactRuns([], [], [], [], [], [], [], 0)
    for speed, psi, x, nuis, fs, mask, table, n in map_in_threads(one_run, runs):
        cr.speeds.append(speed)
        cr.psis.append(psi)
        cr.xs.append(x)
        cr.nuis.append(nuis)
        cr.rates.append(fs)
        cr.masks.append(mask)
        cr.tables.append(table)
        cr.n_total += n
    return cr


@dataclass
class _NormalEquations:
    """The pooled normal equations of one pass, those of two halves of the runs (alternate runs, for
    the noise from their scatter), ``y'y``, the samples and the runs used."""

    ata: np.ndarray
    atb: np.ndarray
    half_ata: list
    half_atb: list
    yy: float
    n_used: int
    n_runs: int


def _accumulate(cr: _ContactRuns, hs: np.ndarray, coef: np.ndarray, step: int) -> _NormalEquations:
    """The normal equations over every ``step``-th contact sample, each run's nuisance projected out."""
    n_cols = 2 * hs.size
    ne = _NormalEquations(np.zeros((n_cols, n_cols)), np.zeros(n_cols),
                          [np.zeros((n_cols, n_cols)), np.zeros((n_cols, n_cols))], [np.zeros(n_cols), np.zeros(n_cols)],
                          0.0, 0, 0)
    def one_run(i: int) -> tuple | None:  # the runs' parts are independent: side by side in threads
        idx = np.nonzero(cr.masks[i])[0][::step]
        if idx.size < 8:
            return None
        # the normal equations with the run's nuisance projected out, in blocks of bounded memory (an
        # hour-long run would be 1e6 rows x 2 harmonics): with Q the nuisance's orthonormal basis,
        # A'(1 - QQ')A = A'A - (A'Q)(Q'A) and likewise for A'y and y'y
        tab, s0, ds = cr.tables[i]
        q, _ = np.linalg.qr(cr.nuis[i][idx])
        y_run = cr.xs[i][idx]
        ata_i, atb_i, aq = np.zeros((n_cols, n_cols)), np.zeros(n_cols), np.zeros((n_cols, q.shape[1]))
        for j0 in range(0, idx.size, FOURIER_BLOCK_ROWS):
            blk = idx[j0:j0 + FOURIER_BLOCK_ROWS]
            cols = np.empty((blk.size, n_cols))
            _forced_contact_design(cr.speeds[i][blk], cr.psis[i][blk], hs, tab, s0, ds, coef, cols, _EMPTY)
            ata_i += cols.T @ cols
            atb_i += cols.T @ y_run[j0:j0 + FOURIER_BLOCK_ROWS]
            aq += cols.T @ q[j0:j0 + FOURIER_BLOCK_ROWS]
        qy = q.T @ y_run
        ata_i -= aq @ aq.T
        atb_i -= aq @ qy
        return ata_i, atb_i, float(y_run @ y_run) - float(qy @ qy), idx.size

    for part in map_in_threads(one_run, range(len(cr.xs))):  # summed in the runs' order
        if part is None:
            continue
        ata_i, atb_i, y_sq, n_used = part
        ne.ata += ata_i
        ne.atb += atb_i
        ne.half_ata[ne.n_runs % 2] += ata_i
        ne.half_atb[ne.n_runs % 2] += atb_i
        ne.yy += y_sq
        ne.n_used += n_used
        ne.n_runs += 1
    return ne


def _refine_masks(cr: _ContactRuns, hs: np.ndarray, coef: np.ndarray, sigma: float, entry_guard_s: float) -> None:
    """The next pass's contact: where the fitted contact trajectory explains the sample (a 5 ms mean of
    the residual above -4 of its standard errors), whatever the flank threshold said."""
    def refined(i: int) -> np.ndarray:  # the runs are independent: side by side in threads
        m = cr.masks[i]
        if int(m.sum()) < 8:
            return m
        pred = np.empty(cr.xs[i].size)
        tab, s0, ds = cr.tables[i]
        _forced_contact_design(cr.speeds[i], cr.psis[i], hs, tab, s0, ds, coef, _EMPTY_2D, pred)
        raw = cr.xs[i] - pred
        b = np.linalg.lstsq(cr.nuis[i][m], raw[m], rcond=None)[0]
        res = raw - cr.nuis[i] @ b
        nwin = max(int(round(0.005 * cr.rates[i])), 1)
        smooth = np.convolve(res, np.ones(nwin) / nwin, mode="same")
        return _contact_mask(smooth > -4.0 * sigma / math.sqrt(nwin), cr.rates[i], entry_guard_s)

    cr.masks[:] = map_in_threads(refined, range(len(cr.xs)))


def _halves_noise_power(noise_power: np.ndarray, ne: _NormalEquations) -> np.ndarray:
    """The larger of the white-residual noise power and the two halves' scatter.

    The quantisation is not white: where the drive's counts per sample pass a whole number the
    encoders stall on a grid phase for a while.  The two halves' difference measures the noise as it
    is: E|Z_a - Z_b|^2 / 4 is the pooled fit's noise power (halves of equal weight), averaged over
    bands of FORCED_CONTACT_NOISE_BAND harmonics."""
    try:
        za = np.linalg.solve(ne.half_ata[0], ne.half_atb[0])
        zb = np.linalg.solve(ne.half_ata[1], ne.half_atb[1])
    except np.linalg.LinAlgError:
        za = zb = None
    if za is not None and ne.n_runs >= 2 and np.all(np.isfinite(za)) and np.all(np.isfinite(zb)):
        d2 = (za[0::2] - zb[0::2]) ** 2 + (za[1::2] - zb[1::2]) ** 2
        band = np.empty(d2.size)
        for j0 in range(0, d2.size, FORCED_CONTACT_NOISE_BAND):
            band[j0:j0 + FORCED_CONTACT_NOISE_BAND] = float(np.mean(d2[j0:j0 + FORCED_CONTACT_NOISE_BAND])) / 4.0
        noise_power = np.maximum(noise_power, band)
    return noise_power


def _fitted_profile(hs: np.ndarray, coef: np.ndarray, var: np.ndarray, noise_power: np.ndarray, sigma: float,
                    n_cols: int, n_used: int):
    """The fit's coefficients as a ToothErrorProfile (``E|Z_h - Z_h_true|^2 = var_c + var_s`` for white
    residuals, Z = cos - i sin)."""
    from .identify import ToothErrorProfile

    c, s = coef[0::2], coef[1::2]
    # columns are Re{F e^{i h psi}} and Im{F e^{i h psi}}: x = c Re{..} + s Im{..} = Re{(c - i s) F e^{i h psi}}
    coef_sigma = float(math.sqrt(np.mean(var))) if var.size else 0.0
    chi2 = float(np.sum((c * c + s * s) / np.maximum(var[0::2] + var[1::2], 1e-300) * 2.0))
    rms = math.sqrt(0.5 * float(np.sum(c * c + s * s)))
    debiased = math.sqrt(max(0.5 * float(np.sum(c * c + s * s - noise_power)), 0.0))
    return ToothErrorProfile(hs, c, s, sigma, coef_sigma, chi2, n_cols, rms, debiased, n_used)


FORCED_CONTACT_NOISE_BAND = 8  # harmonics per band of the halves' noise estimate
FORCED_CONTACT_TABLE_NODES = 257  # speeds at which F is tabulated per run (linear interpolation between them)


def _transfer_table(speed: np.ndarray, hs: np.ndarray, transfer) -> tuple[np.ndarray, float, float]:
    """``F(h s)`` at ``FORCED_CONTACT_TABLE_NODES`` speeds s spanning the run's (harmonics x nodes), s0, ds."""
    s0, s1 = float(np.min(speed)), float(np.max(speed))
    ds = max(s1 - s0, 1e-9 * max(abs(s1), 1.0)) / (FORCED_CONTACT_TABLE_NODES - 1)
    nodes = s0 + ds * np.arange(FORCED_CONTACT_TABLE_NODES)
    return transfer(np.multiply.outer(hs.astype(float), nodes)), s0, ds


@numba.njit(cache=True, nogil=True)
def _forced_contact_design(speed, psi, hs, tab, s0, ds, coef, cols, pred):
    """The fit's design ``F(h_j speed_n) e^{i h_j psi_n}`` (Re into ``cols[n, 2 j]``, Im into
    ``cols[n, 2 j + 1]``) when ``cols`` has rows, and ``pred[n] = sum_j coef . (Re, Im)`` when
    ``pred`` has; F linearly interpolated in the run's table (:func:`_transfer_table`)."""
    n_nodes = tab.shape[1]
    fill, predict = cols.shape[0] > 0, pred.shape[0] > 0
    for n in range(speed.size):
        u = (speed[n] - s0) / ds
        i0 = min(max(int(u), 0), n_nodes - 2)
        fr = u - i0
        e1 = complex(math.cos(psi[n]), math.sin(psi[n]))
        eh = complex(math.cos(hs[0] * psi[n]), math.sin(hs[0] * psi[n]))
        acc = 0.0
        for j in range(hs.size):
            h = hs[j]
            if j > 0:  # e^{i h psi} by recurrence over consecutive harmonics
                eh = eh * e1 if h == hs[j - 1] + 1 else complex(math.cos(h * psi[n]), math.sin(h * psi[n]))
            z = (tab[j, i0] * (1.0 - fr) + tab[j, i0 + 1] * fr) * eh
            if fill:
                cols[n, 2 * j] = z.real
                cols[n, 2 * j + 1] = z.imag
            if predict:
                acc += coef[2 * j] * z.real + coef[2 * j + 1] * z.imag
        if predict:
            pred[n] = acc


def _drive_speed(time_s: np.ndarray, drive_angle_rad: np.ndarray, rotation_hz: float, n_harmonics: int = 3) -> np.ndarray:
    """``theta1'`` [rad/s] from a least-squares fit of the drive angle by a trend and the rotation's harmonics."""
    t = np.asarray(time_s, dtype=float)
    tc = t - t.mean() if t.size else t
    w = TWO_PI * rotation_hz
    cols = [np.ones_like(tc), tc]
    for kk in range(1, n_harmonics + 1):
        cols += [np.cos(kk * w * t), np.sin(kk * w * t)]
    a = np.column_stack(cols)
    coef = np.linalg.lstsq(a, np.asarray(drive_angle_rad, dtype=float), rcond=None)[0]
    speed = np.full(t.size, coef[1])
    for kk in range(1, n_harmonics + 1):
        ck, sk = coef[2 * kk], coef[2 * kk + 1]
        speed += kk * w * (-ck * np.sin(kk * w * t) + sk * np.cos(kk * w * t))
    return speed


# ----------------------------------------------------------------------------------------------
# integrator
# ----------------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _contact(x, v, bp, dbp, bn, dbn, kappa, dc):
    if x > bp:
        return kappa * (x - bp) + dc * (v - dbp)
    if x < bn:
        return kappa * (x - bn) + dc * (v - dbn)
    return 0.0


@numba.njit(cache=True, nogil=True)
def _deriv(x, v, e, w, f, bp, dbp, bn, dbn, delta, kappa, dc, mu, d1, k1):
    c = _contact(x, v, bp, dbp, bn, dbn, kappa, dc)
    de = -d1 * w - k1 * e - mu * c
    dv = f - delta * v - (1.0 + mu) * c - (d1 - delta) * w - k1 * e
    return v, dv, w, de


@numba.njit(cache=True, nogil=True)
def _run(state, n_steps_total, steps_per_period, h, f_tab, bp_tab, dbp_tab, bn_tab, dbn_tab,
         delta, kappa, dc, mu, d1, k1, sample_every, out_x, out_e):
    x, v, e, w = state[0], state[1], state[2], state[3]
    n_out = 0
    for n in range(n_steps_total):
        if n % sample_every == 0:
            out_x[n_out] = x
            out_e[n_out] = e
            n_out += 1
        j = 2 * (n % steps_per_period)
        f0, f1, f2 = f_tab[j], f_tab[j + 1], f_tab[j + 2]
        b0, b1, b2 = bp_tab[j], bp_tab[j + 1], bp_tab[j + 2]
        db0, db1, db2 = dbp_tab[j], dbp_tab[j + 1], dbp_tab[j + 2]
        n0, n1, n2 = bn_tab[j], bn_tab[j + 1], bn_tab[j + 2]
        dn0, dn1, dn2 = dbn_tab[j], dbn_tab[j + 1], dbn_tab[j + 2]
        k1x, k1v, k1e, k1w = _deriv(x, v, e, w, f0, b0, db0, n0, dn0, delta, kappa, dc, mu, d1, k1)
        k2x, k2v, k2e, k2w = _deriv(x + 0.5 * h * k1x, v + 0.5 * h * k1v, e + 0.5 * h * k1e, w + 0.5 * h * k1w,
                                    f1, b1, db1, n1, dn1, delta, kappa, dc, mu, d1, k1)
        k3x, k3v, k3e, k3w = _deriv(x + 0.5 * h * k2x, v + 0.5 * h * k2v, e + 0.5 * h * k2e, w + 0.5 * h * k2w,
                                    f1, b1, db1, n1, dn1, delta, kappa, dc, mu, d1, k1)
        k4x, k4v, k4e, k4w = _deriv(x + h * k3x, v + h * k3v, e + h * k3e, w + h * k3w,
                                    f2, b2, db2, n2, dn2, delta, kappa, dc, mu, d1, k1)
        x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        e += h / 6.0 * (k1e + 2.0 * k2e + 2.0 * k3e + k4e)
        w += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
    state[0], state[1], state[2], state[3] = x, v, e, w
    return n_out


@dataclass(frozen=True)
class CompliantResult:
    """Samples of one simulation: ``x`` (relative displacement) and ``e`` (drive deviation), rad."""

    sample_tau: np.ndarray
    x_rad: np.ndarray
    drive_deviation_rad: np.ndarray


def _synthesised_on_grid(series: FourierSeries, n_half: int) -> np.ndarray:
    """``series(tau)`` on ``tau = j / n_half``, j = 0..n_half (one period, both ends), by an inverse
    real FFT of length ``n_half``: ``y_j = mean + sum_k Re((c_k - i s_k) exp(2 pi i k j / n_half))``.

    The same values as the series summed at each point (:meth:`FourierSeries.__call__`) to
    round-off, ~1e-15 of the coefficients' sum (checked in ``tests/analysis/test_fast_paths.py``),
    for O(n log n) instead of O(n K) work: a tooth-error boundary carries up to 400 harmonics and
    every simulation of a boundary ensemble tabulates its own.  Series with harmonics at or above
    ``n_half / 2`` (not met: the grid has 8 points per integrator step) are summed directly.
    """
    k_count = series.n_harmonics
    if k_count >= n_half // 2:
        return np.asarray(series(np.arange(n_half + 1) / n_half), dtype=float)
    spectrum = np.zeros(n_half // 2 + 1, dtype=complex)
    spectrum[1 : k_count + 1] = (0.5 * n_half) * (np.asarray(series.cos) - 1j * np.asarray(series.sin))
    values = np.empty(n_half + 1)
    values[:n_half] = series.mean + np.fft.irfft(spectrum, n_half)
    values[n_half] = values[0]
    return values


def _series_on_grid(series: FourierSeries, n_half: int, derivative: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """``series(tau)`` (and ``series.derivative(1)(tau)``) on ``tau = j / n_half``
    (:func:`_synthesised_on_grid`)."""
    values = _synthesised_on_grid(series, n_half)
    if not derivative:
        return values, None
    return values, _synthesised_on_grid(series.derivative(1), n_half)


def _table(series: FourierSeries | None, n_half: int, constant: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Values and tau-derivatives of a series at tau = j / n_half, j = 0..n_half (one period)."""
    if series is None:
        return np.full(n_half + 1, constant), np.zeros(n_half + 1)
    values, deriv = _series_on_grid(series, n_half, derivative=True)
    return constant + values, deriv


def simulate_compliant(
    spec: ModelSpec, mu: float, d1: float, k1: float, n_periods: int, samples_per_period: int,
    steps_per_sample: int = 4,
) -> CompliantResult:
    """Integrate the 2-DOF model from rest on the positive flank (drive on its command).

    Parameters
    ----------
    spec : ModelSpec
        The 1-DOF model of the run (stiff contact law; ``build_model_spec``): delta, beta,
        forcing, kappa, contact damping, boundary profiles.
    mu, d1, k1 : float
        ``I / J1``, ``Kd / (J1 Omega)``, ``Kp / (J1 Omega^2)`` (:meth:`DriveCompliance.nondimensional`).
    n_periods, samples_per_period : int
        Length of the run and the output sampling (samples at ``tau = i / samples_per_period``).
    steps_per_sample : int
        RK4 steps per output sample (default 4: 4000 steps per period at 1000 samples).
    """
    if spec.contact_law != "stiff":
        raise ValueError("the compliant-drive model uses the stiff contact law")
    if not (mu >= 0.0 and math.isfinite(mu) and math.isfinite(d1) and math.isfinite(k1)):
        raise ValueError(f"drive parameters must be finite and mu >= 0, got mu={mu!r}, d1={d1!r}, k1={k1!r}")
    steps = int(samples_per_period) * int(steps_per_sample)
    h = 1.0 / steps
    n_half = 2 * steps
    f_tab, _ = _series_on_grid(spec.forcing, n_half, derivative=False)
    beta = spec.half_backlash_rad
    bp, dbp = _table(spec.boundary_pos, n_half, beta)
    bn, dbn = _table(spec.boundary_neg, n_half, -beta)
    x0 = beta + spec.forcing.mean / spec.kappa  # static contact on the positive flank
    state = np.array([x0, 0.0, 0.0, 0.0])
    n_total = int(n_periods) * steps
    n_out = n_total // int(steps_per_sample)
    out_x = np.empty(n_out)
    out_e = np.empty(n_out)
    _run(state, n_total, steps, h, f_tab, bp, dbp, bn, dbn, spec.delta, spec.kappa, spec.contact_damping,
         float(mu), float(d1), float(k1), int(steps_per_sample), out_x, out_e)
    return CompliantResult(np.arange(n_out) / samples_per_period, out_x, out_e)


def predict_run_compliant(inp, drive: DriveCompliance, n_steady_periods: int = 40, transient_periods: int | None = None,
                          boundary_phase_rad: float | None = None):
    """:func:`gear_rattle_analysis.predict.predict_run` with the compliant drive (the same processing).

    The run's :class:`~gear_rattle_analysis.predict.RunModelInputs` give the 1-DOF model
    (forcing, eccentricity, tooth profile as the positive-flank boundary); ``drive`` adds the
    drive's yield.  Sampled at the rig's encoder rate, smoothed and cut into periods exactly as
    a measurement (and as ``predict_run``).
    """
    from . import dte
    from .predict import RunPrediction, build_model_spec

    tp = dte.DEFAULT_TRANSIENT_PERIODS if transient_periods is None else int(transient_periods)
    bp = dte.DEFAULT_BOUNDARY_PHASE_RAD if boundary_phase_rad is None else float(boundary_phase_rad)
    if inp.contact_law != "stiff":
        raise ValueError("the compliant-drive model uses the stiff contact law")
    spec = build_model_spec(inp, bp)
    n_periods = tp + int(n_steady_periods)
    fs = inp.rig.sample_rate_hz
    per_period = max(int(round(fs / inp.rotation_hz)), 16)
    mu, d1, k1 = drive.nondimensional(inp.rig.driven_inertia_kgm2, inp.rotation_hz)
    res = simulate_compliant(spec, mu, d1, k1, n_periods, per_period)
    x_eq = spec.half_backlash_rad + spec.forcing.mean / spec.kappa
    if inp.tooth_profile is not None:  # measured from the model's own flank (predict.model_flank_rad)
        from .predict import model_flank_rad

        def still_x(i, n: int) -> np.ndarray:
            return simulate_compliant(build_model_spec(i, bp), mu, d1, k1, n, per_period).x_rad

        dte_rad = res.x_rad - model_flank_rad(inp, res.sample_tau, per_period, still_x, bp)
    else:
        dte_rad = res.x_rad - x_eq
    from .predict import periods_through_encoders

    t = res.sample_tau / inp.rotation_hz
    periods = periods_through_encoders(inp, t, res.sample_tau, dte_rad, dte.smoothing_samples(fs), n_periods, bp)
    mean, se, _ = dte.steady_state_mean(periods, tp)
    return RunPrediction(mean, se, periods, t, dte_rad, 0)



def predict_run_compliant_ensemble(inp, drive: DriveCompliance, n_steady_periods: int = 40,
                                   n_pairs: int | None = None, relative_sigma: float | None = None, seed: int = 0):
    """:func:`predict_run_compliant` averaged over the identified boundary's uncertainty
    (:func:`gear_rattle_analysis.predict.mean_over_boundary_uncertainty`, which says why and what
    it gained)."""
    from .predict import mean_over_boundary_uncertainty

    return mean_over_boundary_uncertainty(
        lambda i: predict_run_compliant(i, drive, n_steady_periods=n_steady_periods), inp, n_pairs, relative_sigma, seed)
