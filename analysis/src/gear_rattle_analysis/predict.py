"""From measured quantities to the model and its predicted disconnection amplitude.

This is where a run's physical description (rig file values, the eccentricity sinusoid
identified from its baseline, the commanded or achieved drive motion, and the optional
extensions) becomes the non-dimensional :class:`~gear_rattle_analysis.solver.ModelSpec` of
Eq. 43, and where the model's trajectory is turned into per-period amplitudes **with the same
code that processes measurements** (:mod:`gear_rattle_analysis.dte`), so that measured and
predicted amplitudes mean the same thing.

Time origin: the model's ``tau = 0`` is placed on a period boundary of
:func:`gear_rattle_analysis.dte.per_period_amplitudes` (forcing phase
``2 pi Omega t + phi = boundary``), so model period k is measured period k.  All time
functions (drive fluctuation, STE, tooth-error boundary) are sampled over one period in that
frame and converted to Fourier series by FFT, which keeps the frequency modulation of a
tooth-error profile by the drive fluctuation exact (``g(theta1(tau))`` with
``theta1 = 2 pi tau + eps cos(...)``: harmonic 18 of theta1 spreads over harmonics ~10-30 of tau).
"""

from __future__ import annotations

import hashlib
import math
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from . import dte
from .params import GearRig, ModelChoices
from .solver import FourierSeries, ModelSpec, simulate
from .threads import RecentResults, map_in_threads

__all__ = [
    "DriveMotion",
    "RunModelInputs",
    "RunPrediction",
    "PredictionResult",
    "build_model_spec",
    "gravity_angle_offset",
    "gravity_phase_from_geometry",
    "predict_run",
    "predict_mean_fast",
    "predict_amplitude",
    "fourier_from_samples",
    "BOUNDARY_RELATIVE_UNCERTAINTY",
    "BOUNDARY_ENSEMBLE_PAIRS",
    "boundary_ensemble_factors",
    "perturbed_profile",
    "mean_over_boundary_uncertainty",
]

TWO_PI = 2.0 * math.pi
_N_FFT = 4096


@dataclass(frozen=True)
class DriveMotion:
    """Periodic drive fluctuation ``theta1 - 2 pi Omega t - theta0`` as harmonics of the rotation.

    ``phasors[k-1]`` is the complex amplitude ``Y_k`` of harmonic k in the cosine convention,
    ``fluct(t) = sum_k Re(Y_k exp(i 2 pi k Omega t))``.  Eq. 1 is ``Y_1 = eps e^{i phi}``.
    """

    phasors: tuple[complex, ...]

    @classmethod
    def commanded(cls, eps_rad: float, phase_rad: float) -> DriveMotion:
        return cls((complex(eps_rad * np.exp(1j * phase_rad)),))

    def __call__(self, time_s: np.ndarray, rotation_hz: float) -> np.ndarray:
        t = np.asarray(time_s, dtype=float)
        out = np.zeros_like(t)
        for k, y in enumerate(self.phasors, start=1):
            out += (y * np.exp(1j * TWO_PI * k * rotation_hz * t)).real
        return out


@dataclass(frozen=True)
class EncoderGrid:
    """A measured run's two encoders, to read a prediction through encoders like them.

    The analysis measures ``x = theta1 - theta2 - offset - a sin(theta1 + d)`` from quantised angles;
    in contact and in short disconnections the largest smoothed quantisation excursion of a period
    (~0.7 counts where the forcing makes the two shafts' counts change apart) is most of a measured
    amplitude, and an unquantised model reads ~0 there (the foreign simulator's seed rig without an
    effect: runs below the onset measured 0.03-0.16 mrad against the model's 0.003).  The run's own
    count grids cannot be recovered in general (at a whole number of counts per sample the baseline
    shows no fraction of a count), so a prediction is read through ``ENCODER_READINGS`` encoder pairs
    whose grid phases are spread over a count (:func:`encoder_readings`) and its amplitudes are the
    mean over them: the expected reading of the run's encoders.

    Attributes: ``resolution_rad`` (one count), ``flank_offset_rad`` (the baseline's level of
    ``theta1 - theta2``), ``ste_amplitude_rad`` and ``ste_angle_phase_rad`` (``a, d`` of the fitted
    sinusoid in the drive angle).
    """

    resolution_rad: float
    flank_offset_rad: float
    ste_amplitude_rad: float
    ste_angle_phase_rad: float


# encoder pairs a prediction is read through (EncoderGrid): their relative grid phase, which sets the
# pattern, at (k + 1/2) / K of a count, the drive's spread by the golden ratio
ENCODER_READINGS = 8


@dataclass(frozen=True)
class RunModelInputs:
    """Everything the model needs to predict one run (dimensional, SI).

    Attributes
    ----------
    rig, choices : GearRig, ModelChoices
        Rig-file values and the model's chosen contact parameters.
    rotation_hz, eps_rad, phase_rad : float
        The run's commanded forcing (Eq. 1).
    ste_amplitude_rad, ste_time_phase_rad : float
        Eccentricity sinusoid ``a sin(2 pi Omega t + d_t)`` identified from the baseline.
    drive : DriveMotion or None
        Achieved drive fluctuation (``servo_tracking``); None means the commanded Eq. 1.
    damping_nms_per_rad : float or None
        Viscous damping to use instead of the rig file's (``damping``).
    friction_nm : float
        Coulomb friction torque on the driven shaft (``coulomb_friction``); the driven shaft
        turns forwards throughout (checked on the data), so it is a constant drag.
    tooth_profile : callable or None
        ``g(theta1_rad)``: static transmission error beyond the sinusoid on the positive
        flank, as a function of the drive angle (``tooth_errors``).
    drive_zero_rad : float
        ``theta0``: the drive encoder's zero, theta1 = 2 pi Omega t + theta0 + fluctuation.
    loss_perturbation : (S_rad, V_rad_per_s) or None
        Eq. 67 perturbation (impact law only).
    contact_law : "stiff" | "impact"
    gravity_angle_offset_rad : float or None
        The eta term of Eq. 37: the driven gear carries ``m g E2 cos(theta1(t) + offset)`` with
        ``theta1(t) = 2 pi Omega t + fluctuation`` (see :func:`gravity_angle_offset`); None drops it (Eq. 43).
    encoder_grid : EncoderGrid or None
        The measured run's encoders: the prediction's amplitudes are read through them
        (:func:`encoder_readings`); None reads the exact trajectory.
    ste_linearised : bool
        Evaluate the eccentricity sinusoid at ``2 pi Omega t`` as the seed does (Eq. 34: ``e(t) = U
        sin(2 pi Omega t + d)``) instead of at the drive angle ``theta1(t)`` it is a function of.  The
        seed's linearisation drops ``O(eps a)`` terms; at eps = 0.43 their mean part shifts the
        contact-loss threshold by about half as much as the eccentricity term itself, with the
        opposite phase dependence (found on the simulated rig, see docs/discrepancy.md), so the
        default evaluates ``a sin(theta1(t) + d)`` exactly.
    backlash_variation : (amplitude_rad, time_phase_rad) or None
        The full backlash ``2 beta + amplitude sin(2 pi Omega t + fluctuation + time_phase)``: the
        back flank follows the positive one less this change (the centre distance's, Eq. 6,
        :func:`gear_rattle_analysis.geometry.backlash_variation`); None keeps the seed's band of
        constant width (Eqs. 29-30).
    backlash_rad : float or None
        The model's full backlash in place of the rig file's (``backlash``); the amplitudes are still
        read against the rig file's backlash, as a measurement's are.
    """

    rig: GearRig
    choices: ModelChoices
    rotation_hz: float
    eps_rad: float
    phase_rad: float
    ste_amplitude_rad: float = 0.0
    ste_time_phase_rad: float = 0.0
    drive: DriveMotion | None = None
    damping_nms_per_rad: float | None = None
    friction_nm: float = 0.0
    tooth_profile: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)
    drive_zero_rad: float = 0.0
    loss_perturbation: tuple[float, float] | None = None
    contact_law: str = "stiff"
    gravity_angle_offset_rad: float | None = None
    ste_linearised: bool = False
    encoder_grid: EncoderGrid | None = None
    backlash_variation: tuple[float, float] | None = None
    backlash_rad: float | None = None

    @property
    def damping(self) -> float:
        return self.rig.damping_nms_per_rad if self.damping_nms_per_rad is None else self.damping_nms_per_rad

    @property
    def delta(self) -> float:
        """Eq. 36 with the damping in use."""
        return self.damping / (self.rig.driven_inertia_kgm2 * self.rotation_hz)

    def boundary_time_s(self, boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD) -> float:
        """A run time at which the forcing phase equals the period boundary (the model's tau = 0)."""
        return (boundary_phase_rad - self.phase_rad) / (TWO_PI * self.rotation_hz)


def fourier_from_samples(values: np.ndarray, max_harmonics: int, rel_tol: float = 1e-9) -> FourierSeries:
    """Fourier series (fundamental 1) of one period sampled at ``N`` equispaced points.

    Harmonics above the last one whose magnitude exceeds ``rel_tol`` times the largest are
    dropped (at most ``max_harmonics``).
    """
    v = np.asarray(values, dtype=float)
    n = v.size
    spec = np.fft.rfft(v) / n
    mean = float(spec[0].real)
    y = 2.0 * spec[1 : max_harmonics + 1]  # Y_k = cos_k - i sin_k
    mag = np.abs(y)
    if mag.size == 0 or mag.max() == 0.0:
        return FourierSeries(mean)
    keep = int(np.nonzero(mag > rel_tol * mag.max())[0][-1]) + 1
    y = y[:keep]
    return FourierSeries(mean, y.real, -y.imag)


def build_model_spec(inp: RunModelInputs, boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD) -> ModelSpec:
    """The :class:`ModelSpec` of Eq. 43 for one run, with tau = 0 on a period boundary.

    Forcing ``f = (theta1 - s)'' + delta (theta1 - s)' + friction / (I Omega^2)`` (derivation in
    :mod:`gear_rattle_analysis.geometry`), where ``theta1`` is the commanded or achieved drive
    motion and ``s = a sin(2 pi Omega t + d_t)`` the eccentricity sinusoid (the paper's
    linearisation, kept in every variant so that only the named effect differs).
    """
    parts = _spec_parts(inp, boundary_phase_rad)
    if inp.tooth_profile is None:
        return parts.spec
    g = np.asarray(inp.tooth_profile(parts.drive_angle_rad), dtype=float)
    gf = fourier_from_samples(g - g.mean(), max_harmonics=400, rel_tol=1e-4)
    return replace(parts.spec, boundary_pos=FourierSeries(0.0, gf.cos, gf.sin))


@dataclass(frozen=True)
class _SpecParts:
    """What :func:`build_model_spec` makes of a run's inputs besides the tooth-error boundary: the spec
    without it and the drive angle on the period's samples (the boundary profile's argument)."""

    spec: ModelSpec
    drive_angle_rad: np.ndarray


# The members of a boundary ensemble, a run's predictions under other boundaries or scales and their
# flanks differ in the tooth-error boundary alone: the rest of their spec is made once while among
# the last SPEC_PARTS_ENTRIES inputs (keyed by the inputs, which compare without their profile).
SPEC_PARTS_ENTRIES = 128  # ~40 kB each
_SPEC_PARTS: RecentResults[tuple, _SpecParts] = RecentResults(SPEC_PARTS_ENTRIES)


def _spec_parts(inp: RunModelInputs, boundary_phase_rad: float) -> _SpecParts:
    """The :class:`_SpecParts` of ``inp``, kept for the last few."""
    return _SPEC_PARTS.get((inp, float(boundary_phase_rad)), lambda: _computed_spec_parts(inp, boundary_phase_rad))


def _computed_spec_parts(inp: RunModelInputs, boundary_phase_rad: float) -> _SpecParts:
    """:func:`_spec_parts` computed."""
    rig, ch = inp.rig, inp.choices
    omega = inp.rotation_hz
    inertia = rig.driven_inertia_kgm2
    delta = inp.delta
    t_b = inp.boundary_time_s(boundary_phase_rad)
    tau = np.arange(_N_FFT) / _N_FFT
    t = t_b + tau / omega
    drive = inp.drive if inp.drive is not None else DriveMotion.commanded(inp.eps_rad, inp.phase_rad)
    fluct = drive(t, omega)  # the drive fluctuation on the period's samples, for every term below
    ste_arg = TWO_PI * omega * t + inp.ste_time_phase_rad + (0.0 if inp.ste_linearised else fluct)
    z = fluct - inp.ste_amplitude_rad * np.sin(ste_arg)
    zf = fourier_from_samples(z, max_harmonics=64)
    f_fluct = zf.derivative(2) + FourierSeries(0.0, delta * zf.derivative(1).cos, delta * zf.derivative(1).sin)
    mean = TWO_PI * delta + inp.friction_nm / (inertia * omega**2)
    forcing = FourierSeries(mean, f_fluct.cos, f_fluct.sin)
    if inp.gravity_angle_offset_rad is not None and rig.driven_mass_kg > 0 and rig.eccentricity_driven_m > 0:
        # Eq. 37's eta cos(theta2) term moved to the right-hand side: f -= eta cos(theta2(t)), with
        # theta2 following the drive (theta2 ~ theta1 - beta + const); sampled with the drive fluctuation
        eta = rig.driven_mass_kg * ch.gravity_m_per_s2 * rig.eccentricity_driven_m / (inertia * omega**2)
        grav = -eta * np.cos(TWO_PI * omega * t + fluct + inp.gravity_angle_offset_rad)
        forcing = forcing + fourier_from_samples(grav, max_harmonics=16)
    back = None
    if inp.backlash_variation is not None:
        # the back flank at x = -beta - w(t): the band is wider by w where the centre distance is larger
        amp, time_phase = inp.backlash_variation
        w = amp * np.sin(TWO_PI * omega * t + fluct + time_phase)
        wf = fourier_from_samples(-(w - w.mean()), max_harmonics=64)
        back = FourierSeries(0.0, wf.cos, wf.sin)
    kappa = ch.contact_stiffness_nm_per_rad / (inertia * omega**2)
    contact_damping = ch.contact_damping_nms_per_rad / (inertia * omega)
    lp = None
    if inp.loss_perturbation is not None:
        s_rad, v_rad_per_s = inp.loss_perturbation
        lp = (s_rad, v_rad_per_s / omega)
    spec = ModelSpec(
        delta=delta,
        half_backlash_rad=rig.half_backlash_rad if inp.backlash_rad is None else 0.5 * inp.backlash_rad,
        forcing=forcing,
        contact_law=inp.contact_law,  # type: ignore[arg-type]
        kappa=kappa,
        contact_damping=contact_damping,
        restitution=ch.restitution,
        boundary_neg=back,
        loss_perturbation=lp,
    )
    theta1 = TWO_PI * omega * t + inp.drive_zero_rad + fluct
    for a in (spec.forcing.cos, spec.forcing.sin, theta1, *(() if back is None else (back.cos, back.sin))):
        a.flags.writeable = False  # shared by every spec of the run
    return _SpecParts(spec, theta1)


def _run_time_and_fluctuation(inp: RunModelInputs, sample_tau: np.ndarray,
                              boundary_phase_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The run time [s] of a prediction's samples (tau = 0 on the period boundary, as
    :func:`build_model_spec` places it) and the drive fluctuation there [rad]."""
    frame = _sample_frame(inp, sample_tau, boundary_phase_rad)
    return frame.time_s, frame.fluctuation_rad


@dataclass(frozen=True)
class _SampleFrame:
    """A prediction's samples in its run's frame, whatever the trajectory: the run time [s] and the drive
    fluctuation [rad] there and, for a run with an :class:`EncoderGrid`, the drive's part of every
    reading of :func:`encoder_readings`: ``theta1 - offset - a sin(theta1 + d)`` (the driven angle in
    contact) and per reading (rows) the driven encoder's grid phase ``c2``, ``theta1`` quantised by
    the drive encoder and ``a sin`` of that + ``d``."""

    sample_tau: np.ndarray
    time_s: np.ndarray
    fluctuation_rad: np.ndarray
    driven_in_contact_rad: np.ndarray | None = None
    driven_grid_phase_rad: np.ndarray | None = None
    drive_quantised_rad: np.ndarray | None = None
    drive_quantised_ste_rad: np.ndarray | None = None


# The members of a boundary ensemble, a run's predictions under other boundaries and the flank of each
# share the run's samples: their frame is computed once while among the last SAMPLE_FRAME_ENTRIES
# (~5 MB each at 33 periods of 1000 samples: at most ~500 MB). The stages predict every run in turn
# and a run has two sample counts (the steady periods and the tooth-error source selection's
# shorter ones): 96 keep a 48-run set's frames from one stage to the next (a 40-run tooth-error set
# computes 80 frames instead of 344, 3.6 -> 0.4 s summed over its threads; peak memory 0.97 -> 1.04 GB).
SAMPLE_FRAME_ENTRIES = 96
_SAMPLE_FRAMES: RecentResults[tuple, _SampleFrame] = RecentResults(SAMPLE_FRAME_ENTRIES)


def _sample_frame(inp: RunModelInputs, sample_tau: np.ndarray, boundary_phase_rad: float) -> _SampleFrame:
    """The :class:`_SampleFrame` of ``inp``'s run at ``sample_tau``, kept for the last few (keyed by
    what sets it and the number of samples; other samples of that number are computed afresh)."""
    tau = np.asarray(sample_tau, dtype=float)
    key = (inp.rotation_hz, inp.eps_rad, inp.phase_rad, inp.drive, inp.drive_zero_rad, inp.encoder_grid,
           float(boundary_phase_rad), tau.size)
    frame = _SAMPLE_FRAMES.get(key, lambda: _computed_frame(inp, tau, boundary_phase_rad))
    return frame if np.array_equal(frame.sample_tau, tau) else _computed_frame(inp, tau, boundary_phase_rad)


def _computed_frame(inp: RunModelInputs, sample_tau: np.ndarray, boundary_phase_rad: float) -> _SampleFrame:
    """:func:`_sample_frame` computed."""
    drive = inp.drive if inp.drive is not None else DriveMotion.commanded(inp.eps_rad, inp.phase_rad)
    t = inp.boundary_time_s(boundary_phase_rad) + sample_tau / inp.rotation_hz
    fluct = drive(t, inp.rotation_hz)
    g = inp.encoder_grid
    if g is None:
        return _read_only(_SampleFrame(sample_tau.copy(), t, fluct))
    q = g.resolution_rad
    th1 = TWO_PI * inp.rotation_hz * t + inp.drive_zero_rad + fluct
    in_contact = th1 - g.flank_offset_rad - g.ste_amplitude_rad * np.sin(th1 + g.ste_angle_phase_rad)
    c2 = np.empty((ENCODER_READINGS, 1))
    th1q = np.empty((ENCODER_READINGS, th1.size))
    for k in range(ENCODER_READINGS):
        c1 = ((0.5 + k) * 0.6180339887498949 % 1.0) * q
        c2[k] = c1 + (k + 0.5) / ENCODER_READINGS * q
        th1q[k] = np.floor((th1 + c1) / q) * q - c1
    ste_q = g.ste_amplitude_rad * np.sin(th1q + g.ste_angle_phase_rad)
    return _read_only(_SampleFrame(sample_tau.copy(), t, fluct, in_contact, c2, th1q, ste_q))


def _read_only(frame: _SampleFrame) -> _SampleFrame:
    """``frame`` with its arrays read-only (it is shared by every prediction of its run)."""
    for a in (frame.sample_tau, frame.time_s, frame.fluctuation_rad, frame.driven_in_contact_rad,
              frame.driven_grid_phase_rad, frame.drive_quantised_rad, frame.drive_quantised_ste_rad):
        if a is not None:
            a.flags.writeable = False
    return frame


def encoder_readings(inp: RunModelInputs, sample_tau: np.ndarray, dte_rad: np.ndarray,
                     boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD) -> list[np.ndarray]:
    """A prediction's ``x`` as ``ENCODER_READINGS`` encoder pairs like the run's would report it.

    The shaft angles are rebuilt in the run's frame, ``theta1 = 2 pi Omega t + theta0 + fluctuation``
    (``t`` the run time of each sample) and ``theta2 = theta1 - offset - a sin(theta1 + d) - x``,
    quantised with grid phases ``c1, c2`` (``floor((theta + c) / q) q``), and ``x`` formed from them
    as the analysis forms it from data (the mean quantisation error, the same for both shafts,
    cancels as the baseline's flank level absorbs it).  ``[dte_rad]`` when the run has no
    :class:`EncoderGrid`.  The drive's part, the same for every trajectory of the run, is its
    :class:`_SampleFrame`'s.  Checked in ``tests/analysis/test_compliant_drive.py``: over encoder
    offsets, a trajectory in contact reads the mean amplitude quantised data of it read.
    """
    return list(_reading_rows(inp, sample_tau, dte_rad, boundary_phase_rad))


def _reading_rows(inp: RunModelInputs, sample_tau: np.ndarray, dte_rad: np.ndarray,
                  boundary_phase_rad: float) -> np.ndarray:
    """:func:`encoder_readings` as the rows of one array (each element computed as there)."""
    g = inp.encoder_grid
    if g is None:
        return np.asarray(dte_rad, dtype=float)[None, :]
    q = g.resolution_rad
    frame = _sample_frame(inp, sample_tau, boundary_phase_rad)
    th2 = frame.driven_in_contact_rad - dte_rad
    c2 = frame.driven_grid_phase_rad
    th2q = np.floor((th2 + c2) / q) * q - c2
    return frame.drive_quantised_rad - th2q - g.flank_offset_rad - frame.drive_quantised_ste_rad


def periods_through_encoders(inp: RunModelInputs, t_s: np.ndarray, sample_tau: np.ndarray, dte_rad: np.ndarray,
                             n_smooth: int, n_periods: int, boundary_phase_rad: float) -> list[dte.PeriodMeasurement]:
    """Per-period amplitudes of a prediction measured like data: smoothed, cut into the periods, and
    averaged over the encoder readings (:func:`encoder_readings`; one when the run has no grid)."""
    backlash = inp.rig.backlash_rad
    # every reading smoothed and cut as dte.per_period_amplitudes does, all at once
    grid = dte.period_grid(t_s, 0.0, inp.rotation_hz, boundary_phase_rad, n_periods / inp.rotation_hz,
                           boundary_phase_rad)
    amps = dte.period_peaks(_smoothed_excursions(inp, sample_tau, dte_rad, boundary_phase_rad, n_smooth), grid,
                            backlash)
    index, starts = grid[0], grid[1]
    hits = amps >= backlash - 0.05 * backlash  # per_period_amplitudes' far-flank margin
    if amps.shape[0] > 1:  # per period the mean over the readings, each period's as np.mean of its readings
        amps = np.mean(np.ascontiguousarray(amps.T), axis=1)[None, :]
        hits = (np.mean(np.ascontiguousarray(hits.T), axis=1) >= 0.5)[None, :]
    return [dte.PeriodMeasurement(int(k), starts[k], float(a), bool(h)) for k, a, h in zip(index, amps[0], hits[0])]


def _smoothed_excursions(inp: RunModelInputs, sample_tau: np.ndarray, dte_rad: np.ndarray, boundary_phase_rad: float,
                         n_smooth: int) -> np.ndarray:
    """``dte.moving_average(-readings, n_smooth)`` of the encoder readings (rows, :func:`_reading_rows`),
    with a run's encoder grid in one compiled pass (the same operations in the same order)."""
    g = inp.encoder_grid
    x = np.ascontiguousarray(dte_rad, dtype=float)
    if g is None or n_smooth <= 1 or x.size == 0 or numba.config.USING_SVML:
        return dte.moving_average(-_reading_rows(inp, sample_tau, x, boundary_phase_rad), n_smooth)
    frame = _sample_frame(inp, sample_tau, boundary_phase_rad)
    out = np.empty(frame.drive_quantised_rad.shape)
    _smooth_readings(frame.driven_in_contact_rad, x, np.ascontiguousarray(frame.driven_grid_phase_rad[:, 0]),
                     g.resolution_rad, frame.drive_quantised_rad, g.flank_offset_rad, frame.drive_quantised_ste_rad,
                     int(n_smooth), out)
    return out


@numba.njit(cache=True, nogil=True)
def _smooth_readings(in_contact, x, c2, q, th1q, flank, ste_q, n, out):
    # per reading: e = -(th1q - floor((in_contact - x + c2) / q) q + c2 - flank - ste_q), then
    # dte.moving_average's running sums and divisions, term by term as numpy forms them
    n_rows, m = th1q.shape
    csum = np.empty(m + 1)
    head = min(n - 1, m)
    for r in range(n_rows):
        csum[0] = 0.0
        acc = 0.0
        for i in range(m):
            th2 = in_contact[i] - x[i]
            th2q = np.floor((th2 + c2[r]) / q) * q - c2[r]
            acc = acc + -(th1q[r, i] - th2q - flank - ste_q[r, i])
            csum[i + 1] = acc
        for i in range(head):
            out[r, i] = csum[i + 1] / (i + 1)
        for i in range(head, m):
            out[r, i] = (csum[i + 1] - csum[i + 1 - n]) / n


# zero-forcing periods simulated for the flank of a model with a tooth-error boundary (model_flank_rad):
# the contact settles within the first few (its ~50-300 Hz mode is damped within ~0.2 s); the last two
# are averaged
FLANK_PERIODS = 6


def model_flank_rad(inp: RunModelInputs, sample_tau: np.ndarray, per_period: int,
                    simulate_x: Callable[[RunModelInputs, int], np.ndarray],
                    boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD) -> np.ndarray:
    """The positive flank a model with a tooth-error boundary sees, along the run's drive angle.

    The disconnection amplitude is the excursion away from the positive-drive flank, 0 in permanent
    contact (the report's definition).  With tooth errors that flank is not the eccentricity sinusoid:
    a measurement takes it as the run's own baseline, the relative angle in contact with no forcing
    (``discrepancy.analyse_run``); a model with the measured profile as its boundary is measured the
    same way, from its own contact trajectory with no forcing (``eps = 0``, the run's drive zero and
    time origin), which includes the contact's and the drive's deflection as the baseline does.  That
    trajectory is periodic in the drive angle (``FLANK_PERIODS`` simulated, the last two averaged);
    at each sample it is read at the drive angle reached, ``tau + fluctuation / (2 pi)``.

    ``simulate_x(inputs, n_periods)`` integrates the model and returns its relative angle at
    ``per_period`` samples per period.  Checked in ``tests/analysis/test_compliant_drive.py`` (eps
    0.2, in contact, a profile of 7.4e-5 rad RMS): with a 1e4 N m/rad contact 2.5e-6 rad, where the
    sinusoid as the flank read 1.3e-4; with the seed's 259 N m/rad (a 50 Hz mode near the mesh
    harmonics) 1.5e-4 against 2.6e-4: the forcing changes the drive speed and with it the mesh's
    dynamic deflection, which is motion of the relative angle in contact and is measured so on a rig
    as well.
    """
    still = replace(inp, eps_rad=0.0, drive=None)
    x0 = np.asarray(simulate_x(still, FLANK_PERIODS), dtype=float)[: FLANK_PERIODS * per_period]
    x0 = np.nan_to_num(x0.reshape(FLANK_PERIODS, per_period)[-2:].mean(axis=0), nan=inp.rig.half_backlash_rad)
    _, fluct = _run_time_and_fluctuation(inp, sample_tau, boundary_phase_rad)
    angle_tau = np.asarray(sample_tau, dtype=float) + fluct / TWO_PI
    return np.interp(np.mod(angle_tau, 1.0), np.arange(per_period) / per_period, x0, period=1.0)


@dataclass(frozen=True)
class RunPrediction:
    """The model's prediction for one run, processed like a measurement."""

    mean_amplitude_rad: float
    standard_error_rad: float
    periods: list[dte.PeriodMeasurement]
    time_s: np.ndarray
    dte_rad: np.ndarray
    status: int

    @property
    def amplitudes_rad(self) -> np.ndarray:
        return np.array([p.amplitude_rad for p in self.periods])


# The loop's stages predict the same run with the same inputs more than once (the model of the
# context again in the back-flank test, a candidate's unchanged runs): each distinct set of inputs
# and options is simulated once while it is among the last PREDICTION_MEMO_ENTRIES (keyed by a
# digest of their pickle: equal bytes, equal inputs, the same deterministic computation).
PREDICTION_MEMO_ENTRIES = 160  # ~0.5 MB each (two 1 kHz traces of 34 periods): ~80 MB at most
_PREDICTION_MEMO: RecentResults[bytes, RunPrediction] = RecentResults(PREDICTION_MEMO_ENTRIES)


def _memo_key(*parts: object) -> bytes | None:
    """A digest of ``parts``' pickle; None when they do not pickle."""
    try:
        return hashlib.blake2b(pickle.dumps(parts, protocol=pickle.HIGHEST_PROTOCOL), digest_size=20).digest()
    except (pickle.PicklingError, TypeError, AttributeError):
        return None


def _fresh(pred: RunPrediction) -> RunPrediction:
    """A kept prediction with its own containers (a caller may modify what it gets)."""
    return replace(pred, periods=list(pred.periods), time_s=pred.time_s.copy(), dte_rad=pred.dte_rad.copy())


def predict_run(
    inp: RunModelInputs,
    n_steady_periods: int = 40,
    transient_periods: int = dte.DEFAULT_TRANSIENT_PERIODS,
    sample_rate_hz: float | None = None,
    boundary_phase_rad: float = dte.DEFAULT_BOUNDARY_PHASE_RAD,
    smoothing_samples: int | None = None,
) -> RunPrediction:
    """Simulate the model for one run and measure it with :mod:`gear_rattle_analysis.dte`.

    The model starts at rest on the positive flank; the first ``transient_periods`` periods are
    dropped as for measurements.  The trajectory is sampled at the rig's encoder rate and
    smoothed by the same moving average as measured data.  Returned times are seconds from
    the model's period-0 boundary.  A prediction of the same inputs and options made recently
    is reused (:data:`PREDICTION_MEMO_ENTRIES`).
    """
    key = _memo_key(inp, n_steady_periods, transient_periods, sample_rate_hz, boundary_phase_rad, smoothing_samples)

    def computed() -> RunPrediction:
        return _simulated_prediction(inp, n_steady_periods, transient_periods, sample_rate_hz, boundary_phase_rad,
                                     smoothing_samples)

    return computed() if key is None else _fresh(_PREDICTION_MEMO.get(key, computed))


def _simulated_prediction(inp: RunModelInputs, n_steady_periods: int, transient_periods: int,
                          sample_rate_hz: float | None, boundary_phase_rad: float,
                          smoothing_samples: int | None) -> RunPrediction:
    """:func:`predict_run` computed."""
    spec = build_model_spec(inp, boundary_phase_rad)
    n_periods = transient_periods + n_steady_periods
    fs = sample_rate_hz if sample_rate_hz is not None else inp.rig.sample_rate_hz
    per_period = max(int(round(fs / inp.rotation_hz)), 16)
    sample_tau = np.arange(n_periods * per_period) / per_period
    res = simulate(spec, n_periods, sample_tau=sample_tau)
    x_eq = spec.half_backlash_rad + spec.forcing.mean / spec.kappa if spec.contact_law == "stiff" else spec.half_backlash_rad
    x = np.nan_to_num(res.samples_x, nan=x_eq)
    if inp.tooth_profile is not None:  # the flank is the model's own contact trajectory, not the sinusoid
        def still_x(i: RunModelInputs, n: int) -> np.ndarray:
            tau = np.arange(n * per_period) / per_period
            return simulate(build_model_spec(i, boundary_phase_rad), n, sample_tau=tau).samples_x

        dte_rad = x - model_flank_rad(inp, sample_tau, per_period, still_x, boundary_phase_rad)
    else:
        dte_rad = x - x_eq
    n_smooth = smoothing_samples if smoothing_samples is not None else dte.smoothing_samples(fs)
    t = sample_tau / inp.rotation_hz
    periods = periods_through_encoders(inp, t, sample_tau, dte_rad, n_smooth, n_periods, boundary_phase_rad)
    mean, se, _ = dte.steady_state_mean(periods, transient_periods)
    return RunPrediction(mean, se, periods, t, dte_rad, res.status)


def predict_mean_fast(inp: RunModelInputs, n_steady_periods: int = 12,
                      transient_periods: int = dte.DEFAULT_TRANSIENT_PERIODS) -> float:
    """Mean steady amplitude from the solver's exact per-period minima, without dense output.

    The solver's periods start at tau = 0, which :func:`build_model_spec` puts on the period
    boundary, so these are the same periods as :func:`predict_run`'s (without the 12-sample
    smoothing, which lowers sharp peaks by less than 1e-4 rad here).  Used for parameter searches.
    A model with a tooth-error boundary is measured from its own flank (:func:`model_flank_rad`),
    which needs the dense trajectory: :func:`predict_run` then.
    """
    if inp.tooth_profile is not None:
        return predict_run(inp, n_steady_periods, transient_periods).mean_amplitude_rad
    spec = build_model_spec(inp)
    res = simulate(spec, transient_periods + n_steady_periods)
    amps = np.minimum(res.amplitudes_rad[transient_periods:], inp.rig.backlash_rad)
    return float(np.mean(amps))


@dataclass(frozen=True)
class PredictionResult:
    """What the predictor node publishes."""

    amplitude_rad: float
    standard_error_rad: float
    h: float
    h_crit: float
    j_rad: float
    model_name: str


def gravity_phase_from_geometry(rig: GearRig) -> float | None:
    """``d - Psi + beta`` [rad]: where the seed's geometry puts the driven mass's gravity relative to the STE.

    In the seed's geometry (Section 3) the STE is ``a sin(theta1 + d)`` with ``d`` of Eq. 3 and the
    driven gear's eccentricity points at ``theta2 = theta1 + Psi`` (Eq. 26), gravity acting as
    ``m g E2 cos(theta2)`` (Eq. 25).  In the angle ``psi = theta1 + d`` (the STE's own phase) and with
    ``theta2 = theta1 - beta`` in contact, gravity is ``m g E2 cos(psi - (d - Psi + beta))``.  This is
    the phase the free-flight fit measures (``discrepancy.gravity.gravity_registration``, which checks it).
    None when the alignment is unknown.
    """
    if rig.alignment_rad is None:
        return None
    from .geometry import eccentricity_ste

    _, d_geo = eccentricity_ste(rig)
    return float(math.remainder(d_geo - rig.alignment_rad + rig.half_backlash_rad, TWO_PI))


def gravity_angle_offset(rig: GearRig, ste_time_phase_rad: float,
                         gravity_phase_rad: float | None = None) -> float | None:
    """Phase of the driven gear's eccentric mass in time: ``d_t - phase``.

    A measured STE phase in time ``d_t`` fixes the drive's geometric angle ``theta1 = 2 pi Omega t +
    d_t - d``, so gravity ``m g E2 cos(theta2)`` is ``cos(2 pi Omega t + d_t - phase)`` with ``phase``
    of :func:`gravity_phase_from_geometry` (``d - Psi + beta``) unless a measured ``gravity_phase_rad``
    is given.  None when neither is known.
    """
    phase = gravity_phase_from_geometry(rig) if gravity_phase_rad is None else float(gravity_phase_rad)
    if phase is None:
        return None
    return ste_time_phase_rad - phase


def predict_amplitude(
    rig: GearRig,
    model: ModelChoices,
    ste_amplitude_rad: float,
    ste_phase_rad: float,
    eps_rad: float,
    phase_rad: float,
    rotation_hz: float,
    n_steady_periods: int = 30,
) -> PredictionResult:
    """The paper's model (Eq. 43, stiff contact) for a forcing setpoint and an eccentricity fit.

    ``ste_phase_rad`` is the fit's phase in time (``EccentricityFit.time_phase_rad``).
    """
    from .geometry import interface_forcing

    inp = RunModelInputs(rig, model, rotation_hz, eps_rad, phase_rad, ste_amplitude_rad, ste_phase_rad,
                         gravity_angle_offset_rad=gravity_angle_offset(rig, ste_phase_rad))
    pred = predict_run(inp, n_steady_periods=n_steady_periods)
    hj = interface_forcing(eps_rad, phase_rad, ste_amplitude_rad, ste_phase_rad, inp.delta)
    return PredictionResult(pred.mean_amplitude_rad, pred.standard_error_rad, hj.h, hj.h_crit, hj.j_rad,
                            "eq37_stiff_eccentricity_gravity")


# The identified boundary's uncertainty (mean_over_boundary_uncertainty): per harmonic, a complex
# relative error of this RMS.  Measured on the simulated rig, identified G against the true profile
# (power-weighted relative error, seeds 100-107): 0.17-0.26, median 0.20.
BOUNDARY_RELATIVE_UNCERTAINTY = 0.2
BOUNDARY_ENSEMBLE_PAIRS = 4  # antithetic pairs (1 + d, 1 - d) besides the identified boundary itself

def boundary_ensemble_factors(n_harmonics: int, n_pairs: int = BOUNDARY_ENSEMBLE_PAIRS,
                              relative_sigma: float = BOUNDARY_RELATIVE_UNCERTAINTY, seed: int = 0) -> np.ndarray:
    """Complex per-harmonic factors ``1 +- d_j`` of the boundary ensemble, shape ``(2 n_pairs, n_harmonics)``.

    ``d_j`` is circular complex Gaussian with RMS ``relative_sigma`` (real and imaginary parts each
    ``relative_sigma / sqrt(2)``), drawn from ``seed``; the pairs are antithetic, so the ensemble's
    first-order (linear) response to the perturbation cancels exactly and only the curvature of the
    amplitude over the boundary - what makes one identified boundary a biased predictor - is left.
    The same seed gives every run the same factors: the members are alternative boundaries of the
    one gear pair, applied consistently to all runs.
    """
    if n_pairs < 0 or not (math.isfinite(relative_sigma) and relative_sigma >= 0.0):
        raise ValueError(f"boundary ensemble: n_pairs {n_pairs!r}, relative_sigma {relative_sigma!r}")
    rng = np.random.default_rng(seed)
    d = relative_sigma * (rng.standard_normal((n_pairs, n_harmonics))
                          + 1j * rng.standard_normal((n_pairs, n_harmonics))) / math.sqrt(2.0)
    return np.concatenate([1.0 + d, 1.0 - d])


def perturbed_profile(profile, factor: np.ndarray):
    """The profile with each harmonic's complex amplitude ``c - i s`` multiplied by ``factor``."""
    z = (np.asarray(profile.cos) - 1j * np.asarray(profile.sin)) * np.asarray(factor)
    return replace(profile, cos=z.real.copy(), sin=(-z.imag).copy(),
                   rms_rad=math.sqrt(0.5 * float(np.sum(np.abs(z) ** 2))))


def mean_over_boundary_uncertainty(predict: Callable[[RunModelInputs], RunPrediction], inp: RunModelInputs,
                                   n_pairs: int | None = None, relative_sigma: float | None = None,
                                   seed: int = 0) -> RunPrediction:
    """A prediction averaged over the uncertainty of the run's contact boundary (``inp.tooth_profile``).

    ``predict`` is the model (the compliant-drive extension's, or :func:`predict_run` for the 1-DOF
    one); defaults: :data:`BOUNDARY_ENSEMBLE_PAIRS`, :data:`BOUNDARY_RELATIVE_UNCERTAINTY`.

    Why: in the rattle regime near and above the onset, the mean amplitude is a steep and
    irregular function of the contact boundary (chaotic and coexisting motions).  The boundary
    identified from the baselines carries an error no longer run removes (encoder quantisation of
    sub-count harmonics, the linear contact and drive corrections of
    :func:`gear_rattle_analysis.compliant_drive.boundary_from_baseline`):
    on the simulated rig 0.17-0.26 of its power-weighted RMS against the true profile (seeds
    100-107, median 0.20, hence :data:`BOUNDARY_RELATIVE_UNCERTAINTY`).  One simulation with that
    boundary is then one draw of an irregular function; the mean over boundaries within the
    uncertainty is its expectation, the prediction of least expected squared error.  Measured on
    seeds 100-107 (held-out gain): one boundary median 0.527, min 0.142; this ensemble (4 pairs,
    0.2) median 0.585, min 0.345; with 0.1 (8 random members) median 0.56, min 0.24; in the 1-DOF
    extension on a foreign simulator with an ideal drive (gear_rattle_analysis.simulators.foreign_rig) two sets
    gained 0.05 and 0.07 with it (-0.03 against -0.08, 0.21 against 0.14).

    Returns the identified boundary's :class:`RunPrediction`
    (trajectory and per-period amplitudes: that member) with ``mean_amplitude_rad`` the mean over
    it and the ``2 n_pairs`` perturbed members, and ``standard_error_rad`` its own combined with
    the ensemble's (standard deviation over the members / sqrt(members)).
    """
    n_pairs = BOUNDARY_ENSEMBLE_PAIRS if n_pairs is None else int(n_pairs)
    relative_sigma = BOUNDARY_RELATIVE_UNCERTAINTY if relative_sigma is None else float(relative_sigma)
    profile = inp.tooth_profile
    if profile is None or n_pairs == 0 or relative_sigma == 0.0:
        return predict(inp)
    factors = boundary_ensemble_factors(len(profile.cos), n_pairs, relative_sigma, seed)
    members = [replace(inp, tooth_profile=perturbed_profile(profile, f)) for f in factors]
    # the identified boundary and the members are independent: predicted side by side in threads
    # (the compiled integrators release the GIL)
    predictions = map_in_threads(predict, [inp, *members])
    nominal = predictions[0]
    m = np.asarray([p.mean_amplitude_rad for p in predictions], dtype=float)
    spread = float(np.std(m, ddof=1) / math.sqrt(m.size)) if m.size > 1 else 0.0
    return replace(nominal, mean_amplitude_rad=float(np.mean(m)),
                   standard_error_rad=math.hypot(nominal.standard_error_rad, spread))
