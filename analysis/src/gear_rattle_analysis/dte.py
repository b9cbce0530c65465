"""Measured dynamic transmission error and per-period disconnection amplitudes (Sections 2, 6).

One definition serves the online analyser node, the offline analysis of bags and run-sets,
and the model's own trajectories, so that live, offline and predicted amplitudes are
comparable by construction:

1. ``fit_eccentricity``: over the unforced baseline the relative angle ``q = theta1 - theta2``
   is fitted by ``q = offset + a sin(theta1 + d)`` (linear least squares in
   ``1, sin theta1, cos theta1``), the "eccentricity sinusoid" of Section 6; ``offset`` is the
   positive-drive flank level (it absorbs the encoders' arbitrary zeros and the static
   deflection at the baseline speed).  ``time_phase_rad`` is the same sinusoid's phase in
   time, ``a sin(2 pi Omega t + time_phase)``, using the drive's mean offset from ``2 pi Omega t``.
2. ``dynamic_transmission_error``: ``x = q - offset - a sin(theta1 + d)``; 0 on the flank,
   negative in the gap (Eq. 30 relative to the flank, as in Figs. 3-5 and 14).
3. The measured ``x`` is smoothed by the paper's 12-sample (0.012 s) moving average.
4. ``per_period_amplitudes``: forcing period k runs between consecutive times at which the
   forcing phase ``2 pi Omega t + phi`` equals ``boundary_phase_rad`` (default -2.0 rad,
   115 deg before the drive's peak deceleration at phase 0, where the gears are in contact
   in the regimes of interest, so that one disconnection is not split over two periods).
   The amplitude of a period is the largest excursion ``max(-x)`` away from the positive
   flank, clipped to ``[0, backlash]``; ``far_flank_hit`` when it comes within
   ``far_flank_margin_rad`` of the full backlash.
5. A run's amplitude is the mean over its steady-state periods: those that start at least
   ``transient_periods`` (default 3) periods after the end of the ramp (the free-flight
   time constant is ``1/delta = 0.37`` period at the seed's damping).

Phase relative to the eccentricity sinusoid: ``phi_rel = wrap(phi - time_phase)``; with it the
interface forcing magnitude is ``|eps e^{i phi_rel} + i a|`` times a constant
(see :mod:`gear_rattle_analysis.geometry`), largest at ``phi_rel = pi/2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "EccentricityFit",
    "PeriodMeasurement",
    "fit_eccentricity",
    "dynamic_transmission_error",
    "moving_average",
    "per_period_amplitudes",
    "period_grid",
    "period_peaks",
    "steady_state_mean",
    "relative_phase",
    "wrap_angle",
    "OnlineDisconnectionTracker",
    "DEFAULT_BOUNDARY_PHASE_RAD",
    "DEFAULT_TRANSIENT_PERIODS",
    "SMOOTHING_SAMPLES",
    "SMOOTHING_WINDOW_S",
    "smoothing_samples",
]

TWO_PI = 2.0 * math.pi
DEFAULT_BOUNDARY_PHASE_RAD = -2.0
DEFAULT_TRANSIENT_PERIODS = 3
SMOOTHING_SAMPLES = 12
SMOOTHING_WINDOW_S = 0.012


def smoothing_samples(sample_rate_hz: float) -> int:
    """Samples in the paper's 0.012 s moving-average window (12 at 1 kHz)."""
    return max(1, int(round(SMOOTHING_WINDOW_S * sample_rate_hz)))


def wrap_angle(angle_rad):
    """Wrap to ``[-pi, pi)``."""
    return (np.asarray(angle_rad) + math.pi) % TWO_PI - math.pi


@dataclass(frozen=True)
class EccentricityFit:
    """The eccentricity sinusoid ``q = offset + amplitude sin(theta1 + phase)`` fitted over a baseline."""

    amplitude_rad: float
    phase_rad: float
    offset_rad: float
    residual_rms_rad: float
    n_samples: int
    time_phase_rad: float = float("nan")
    rotation_hz: float = float("nan")

    def ste(self, drive_angle_rad):
        """The fitted sinusoid at drive angles (without the offset)."""
        return self.amplitude_rad * np.sin(np.asarray(drive_angle_rad) + self.phase_rad)


def _fit_from_sums(ata: np.ndarray, atb: np.ndarray, btb: float, n: int) -> tuple[np.ndarray, float]:
    coef = np.linalg.solve(ata, atb)
    sse = max(btb - 2.0 * coef @ atb + coef @ ata @ coef, 0.0)
    return coef, math.sqrt(sse / max(n - 3, 1))


def _fit_result(coef, rms, n, time_phase_offset, rotation_hz) -> EccentricityFit:
    c0, cs, cc = coef
    amplitude = math.hypot(cs, cc)
    phase = math.atan2(cc, cs)  # cs sin + cc cos = A sin(theta + phase)
    tp = float(wrap_angle(phase + time_phase_offset)) if math.isfinite(time_phase_offset) else float("nan")
    return EccentricityFit(amplitude, phase, float(c0), rms, int(n), tp, rotation_hz)


def fit_eccentricity(
    drive_angle_rad: np.ndarray,
    relative_angle_rad: np.ndarray,
    time_s: np.ndarray | None = None,
    rotation_hz: float | None = None,
) -> EccentricityFit:
    """Least-squares fit of the eccentricity sinusoid over baseline samples (Section 6).

    Parameters
    ----------
    drive_angle_rad, relative_angle_rad : array
        Drive angle ``theta1`` and ``theta1 - theta2`` over the unforced baseline (rad).
    time_s, rotation_hz : array, float, optional
        When given, ``time_phase_rad`` is the phase of the sinusoid in time, using the mean of
        ``theta1 - 2 pi Omega t`` (the drive encoder's zero) over the same samples.
    """
    th = np.asarray(drive_angle_rad, dtype=float)
    q = np.asarray(relative_angle_rad, dtype=float)
    if th.shape != q.shape or th.ndim != 1 or th.size < 4:
        raise ValueError("fit_eccentricity needs two equal 1-D arrays of at least 4 samples")
    a = np.column_stack([np.ones_like(th), np.sin(th), np.cos(th)])
    coef, rms = _fit_from_sums(a.T @ a, a.T @ q, float(q @ q), th.size)
    offset = float("nan")
    if time_s is not None and rotation_hz is not None:
        offset = float(np.mean(th - TWO_PI * rotation_hz * np.asarray(time_s, dtype=float)))
    return _fit_result(coef, rms, th.size, offset, float(rotation_hz) if rotation_hz else float("nan"))


def dynamic_transmission_error(fit: EccentricityFit, drive_angle_rad, driven_angle_rad) -> np.ndarray:
    """``x = theta1 - theta2 - offset - a sin(theta1 + d)``: 0 on the positive flank, < 0 in the gap."""
    th1 = np.asarray(drive_angle_rad, dtype=float)
    return th1 - np.asarray(driven_angle_rad, dtype=float) - fit.offset_rad - fit.ste(th1)


def moving_average(x: np.ndarray, n: int = SMOOTHING_SAMPLES) -> np.ndarray:
    """Trailing moving average over ``n`` samples (the paper's 12-point, 0.012 s window).

    The first ``n - 1`` outputs average over the samples available so far, so the output has
    the input's length and equals what a streaming filter produces.  A 2-D ``x`` is averaged
    along its last axis, each row as alone (running sums are sequential).
    """
    x = np.asarray(x, dtype=float)
    if n <= 1 or x.size == 0:
        return x.copy()
    m = x.shape[-1]
    c = np.cumsum(np.concatenate([np.zeros(x.shape[:-1] + (1,)), x], axis=-1), axis=-1)
    out = np.empty_like(x)
    head = min(n - 1, m)  # outputs over the samples available so far
    out[..., :head] = c[..., 1:head + 1] / np.arange(1, head + 1)
    out[..., head:] = (c[..., n:] - c[..., :m - n + 1]) / n
    return out


@dataclass(frozen=True)
class PeriodMeasurement:
    """One forcing period's disconnection measurement."""

    period_index: int
    start_time_s: float
    amplitude_rad: float
    far_flank_hit: bool


def _first_boundary_time(start_s: float, rotation_hz: float, phase_rad: float, boundary_phase_rad: float) -> float:
    """First t >= start_s with 2 pi Omega t + phi = boundary (mod 2 pi)."""
    period = 1.0 / rotation_hz
    t0 = (boundary_phase_rad - phase_rad) / (TWO_PI * rotation_hz)
    k = math.ceil((start_s - t0) / period - 1e-12)
    return t0 + k * period


def per_period_amplitudes(
    time_s: np.ndarray,
    excursion_rad: np.ndarray,
    forcing_start_s: float,
    rotation_hz: float,
    phase_rad: float,
    backlash_rad: float,
    end_s: float | None = None,
    boundary_phase_rad: float = DEFAULT_BOUNDARY_PHASE_RAD,
    far_flank_margin_rad: float | None = None,
) -> list[PeriodMeasurement]:
    """Per-period disconnection amplitudes from an excursion signal ``-x`` (already smoothed).

    Only complete periods inside ``[forcing_start_s, end_s]`` are returned; period 0 is the
    first complete one after ``forcing_start_s`` (for a run-set, the end of the ramp).
    """
    grid = period_grid(time_s, forcing_start_s, rotation_hz, phase_rad, end_s, boundary_phase_rad)
    amps = period_peaks(excursion_rad, grid, backlash_rad)
    margin = far_flank_margin_rad if far_flank_margin_rad is not None else 0.05 * backlash_rad
    return [PeriodMeasurement(int(k), grid[1][k], float(a), bool(a >= backlash_rad - margin))
            for k, a in zip(grid[0], amps)]


def period_grid(time_s: np.ndarray, forcing_start_s: float, rotation_hz: float, phase_rad: float,
                end_s: float | None = None,
                boundary_phase_rad: float = DEFAULT_BOUNDARY_PHASE_RAD) -> tuple[np.ndarray, list[float], np.ndarray]:
    """The complete periods of :func:`per_period_amplitudes` on ``time_s``: the indices of those with
    samples, every period's start time, and the samples where each of those starts followed by
    where the last ends."""
    t = np.asarray(time_s, dtype=float)
    if end_s is None:
        end_s = float(t[-1]) if t.size else forcing_start_s
    period = 1.0 / rotation_hz
    start = _first_boundary_time(forcing_start_s, rotation_hz, phase_rad, boundary_phase_rad)
    starts = []
    while start + period <= end_s + 1e-9:
        starts.append(start)
        start += period
    if not starts:
        return np.zeros(0, dtype=np.int64), starts, np.zeros(0, dtype=np.int64)
    bounds = np.searchsorted(t, np.append(starts, start), side="left")  # period k: [bounds[k], bounds[k + 1])
    full = np.flatnonzero(bounds[1:] > bounds[:-1])
    return full, starts, (np.append(bounds[full], bounds[full[-1] + 1]) if full.size else full)


def period_peaks(excursion_rad: np.ndarray, grid: tuple[np.ndarray, list[float], np.ndarray],
                 backlash_rad: float) -> np.ndarray:
    """The amplitude (peak clipped to ``[0, backlash]``) of each period of ``grid`` (:func:`period_grid`)
    with samples; a 2-D ``excursion_rad`` (rows over the grid's samples) gives a row per row."""
    e = np.asarray(excursion_rad, dtype=float)
    full, _, edges = grid
    if full.size == 0:
        return np.zeros(e.shape[:-1] + (0,))
    # the periods tile the samples, so the non-empty ones are consecutive slices of e[:last end]
    return np.clip(np.maximum.reduceat(e[..., : edges[-1]], edges[:-1], axis=-1), 0.0, backlash_rad)


def steady_state_mean(
    periods: list[PeriodMeasurement], transient_periods: int = DEFAULT_TRANSIENT_PERIODS
) -> tuple[float, float, int]:
    """Mean and standard error of the amplitudes of the steady-state periods.

    Returns ``(mean_rad, standard_error_rad, n_periods)``; NaNs when none remain.
    """
    amps = np.array([p.amplitude_rad for p in periods if p.period_index >= transient_periods])
    if amps.size == 0:
        return float("nan"), float("nan"), 0
    se = float(np.std(amps, ddof=1) / math.sqrt(amps.size)) if amps.size > 1 else float("nan")
    return float(np.mean(amps)), se, int(amps.size)


def relative_phase(phase_rad: float, fit: EccentricityFit) -> float:
    """Forcing phase relative to the eccentricity sinusoid, ``wrap(phi - time_phase)``."""
    return float(wrap_angle(phase_rad - fit.time_phase_rad))


@dataclass
class OnlineDisconnectionTracker:
    """Streaming twin of the batch functions above, for the analyser node.

    Call :meth:`start_run` when a run begins, then :meth:`push` for every encoder sample.
    ``push`` returns the events completed by that sample: an :class:`EccentricityFit` at the
    end of the baseline and one :class:`PeriodMeasurement` per completed forcing period.
    Times are the run's own clock (seconds since the run's ``t = 0`` of Eq. 1).
    """

    backlash_rad: float
    boundary_phase_rad: float = DEFAULT_BOUNDARY_PHASE_RAD
    smoothing_samples: int = SMOOTHING_SAMPLES
    far_flank_margin_rad: float | None = None
    fit: EccentricityFit | None = field(default=None, init=False)
    _ata: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)), init=False)
    _atb: np.ndarray = field(default_factory=lambda: np.zeros(3), init=False)
    _btb: float = field(default=0.0, init=False)
    _n: int = field(default=0, init=False)
    _offset_sum: float = field(default=0.0, init=False)
    _window: list = field(default_factory=list, init=False)
    _window_sum: float = field(default=0.0, init=False)
    _period_start: float = field(default=float("nan"), init=False)
    _period_max: float = field(default=0.0, init=False)
    _period_index: int = field(default=0, init=False)
    _seen_in_period: bool = field(default=False, init=False)

    def start_run(
        self, eps_rad: float, phase_rad: float, rotation_hz: float, baseline_start_s: float, baseline_end_s: float,
        forcing_start_s: float,
    ) -> None:
        self.eps_rad, self.phase_rad, self.rotation_hz = eps_rad, phase_rad, rotation_hz
        self.baseline_start_s, self.baseline_end_s, self.forcing_start_s = baseline_start_s, baseline_end_s, forcing_start_s
        self.fit = None
        self._ata[:] = 0.0
        self._atb[:] = 0.0
        self._btb = 0.0
        self._n = 0
        self._offset_sum = 0.0
        self._window = []
        self._window_sum = 0.0
        self._period_start = _first_boundary_time(forcing_start_s, rotation_hz, phase_rad, self.boundary_phase_rad)
        self._period_max = 0.0
        self._period_index = 0
        self._seen_in_period = False

    def _finish_fit(self) -> EccentricityFit:
        coef, rms = _fit_from_sums(self._ata, self._atb, self._btb, self._n)
        self.fit = _fit_result(coef, rms, self._n, self._offset_sum / self._n, self.rotation_hz)
        return self.fit

    def push(self, time_s: float, drive_angle_rad: float, driven_angle_rad: float) -> list:
        events: list = []
        q = drive_angle_rad - driven_angle_rad
        if self.fit is None:
            if self.baseline_start_s <= time_s < self.baseline_end_s:
                row = np.array([1.0, math.sin(drive_angle_rad), math.cos(drive_angle_rad)])
                self._ata += np.outer(row, row)
                self._atb += row * q
                self._btb += q * q
                self._n += 1
                self._offset_sum += drive_angle_rad - TWO_PI * self.rotation_hz * time_s
                return events
            if time_s >= self.baseline_end_s and self._n >= 4:
                events.append(self._finish_fit())
            else:
                return events
        fit = self.fit
        x = q - fit.offset_rad - fit.amplitude_rad * math.sin(drive_angle_rad + fit.phase_rad)
        self._window.append(-x)
        self._window_sum += -x
        if len(self._window) > self.smoothing_samples:
            self._window_sum -= self._window.pop(0)
        smoothed = self._window_sum / len(self._window)
        period = 1.0 / self.rotation_hz
        while time_s >= self._period_start + period - 1e-12:
            if self._seen_in_period:
                amp = min(max(self._period_max, 0.0), self.backlash_rad)
                margin = self.far_flank_margin_rad if self.far_flank_margin_rad is not None else 0.05 * self.backlash_rad
                events.append(PeriodMeasurement(self._period_index, self._period_start, amp, amp >= self.backlash_rad - margin))
            self._period_index += 1
            self._period_start += period
            self._period_max = 0.0
            self._seen_in_period = False
        if time_s >= self._period_start:
            self._period_max = max(self._period_max, smoothed) if self._seen_in_period else smoothed
            self._seen_in_period = True
        return events
