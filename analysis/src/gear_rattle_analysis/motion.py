"""The commanded drive motion (Eq. 1 of the seed) and the run / sweep schedules.

One run of the seed's test protocol (Section 2.3 and Section 6) is, in time order,

``SPINUP``   (optional) a smooth acceleration from rest to the gross rate ``2 pi Omega``;
``BASELINE`` constant rotation, no forcing (the eccentricity sinusoid is fitted here);
``RAMP``     the forcing amplitude rises linearly from 0 to ``eps`` over ``ramp_s``;
``FORCING``  Eq. 1 with constant ``eps`` for ``forcing_s``;
``DONE``     after the end: the forcing motion continues unchanged (no jump); the caller
             decides what comes next.

The commanded angle is

.. math::

    \\theta_1(t) = \\theta_g(t) + \\varepsilon(t) \\cos(\\theta_g(t) + \\phi)      \\qquad (1)

with the gross angle :math:`\\theta_g = 2 \\pi \\Omega t` once spun up (with no spin-up this
is exactly the seed's Eq. 1; with spin-up the forcing stays tied to the gross angle, so
``phi`` keeps its meaning "which teeth mesh at the forcing maximum").  Velocity and
acceleration are the exact derivatives, including the ``eps'(t)`` terms of the ramp.

Segment codes match the ``gear_rattle_msgs`` constants: IDLE=0, BASELINE=1, RAMP=2,
FORCING=3, SPINUP=4, DONE=5.  This exact profile is also the ``gear-rattle-runset/1`` run
definition (``baseline_s``, ``ramp_s``, ``forcing_s``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .errors import BadInputError

__all__ = [
    "MotionError",
    "IDLE",
    "BASELINE",
    "RAMP",
    "FORCING",
    "SPINUP",
    "DONE",
    "SEGMENT_NAMES",
    "Setpoint",
    "RunSchedule",
    "SweepSchedule",
    "run_id_for",
    "peak_acceleration_rad_per_s2",
    "validate_limits",
]

IDLE = 0
BASELINE = 1
RAMP = 2
FORCING = 3
SPINUP = 4
DONE = 5
SEGMENT_NAMES = {IDLE: "IDLE", BASELINE: "BASELINE", RAMP: "RAMP", FORCING: "FORCING", SPINUP: "SPINUP", DONE: "DONE"}

_MAX_DURATION_S = 1.0e6
_MAX_EPS_RAD = 3.0
_MAX_ROTATION_HZ = 100.0


class MotionError(BadInputError, ValueError):
    """An invalid schedule parameter: names the field and the value."""

    def __init__(self, field_name: str, value: Any, reason: str) -> None:
        super().__init__("motion schedule", field_name, value, reason)


def run_id_for(eps_rad: float, phase_rad: float) -> str:
    """The run id of a sweep point, e.g. ``"e0.430_p1.950"``."""
    return f"e{eps_rad:.3f}_p{phase_rad:.3f}"


def _check_number(name: str, value: Any, low: float, high: float, *, low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise MotionError(name, value, "expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise MotionError(name, value, "must be finite")
    if (v <= low if low_open else v < low) or v > high:
        bracket = "(" if low_open else "["
        raise MotionError(name, value, f"outside the range {bracket}{low:g}, {high:g}]")
    return v


class Setpoint(NamedTuple):
    """Vectorised setpoint: arrays of the shape of the time argument (0-d for a scalar).

    A named tuple: ``angle, vel, acc, eps, seg = schedule.setpoint(t)`` or attribute access.
    """

    angle_rad: np.ndarray
    velocity_rad_per_s: np.ndarray
    acceleration_rad_per_s2: np.ndarray
    eps_now_rad: np.ndarray
    segment: np.ndarray


@dataclass(frozen=True)
class RunSchedule:
    """One run: optional spin-up, unforced baseline, linear ramp of eps, constant forcing.

    Parameters
    ----------
    eps_rad : float
        Forcing amplitude epsilon of Eq. 1 [rad], 0 <= eps <= 3.
    phase_rad : float
        Forcing phase phi of Eq. 1 [rad] (absolute, relative to the gross angle), finite.
    rotation_hz : float
        Gross rotation rate Omega [Hz], 0 < Omega <= 100.
    baseline_s, ramp_s, forcing_s : float
        Segment durations [s], each in [0, 1e6].  ``ramp_s = 0`` is a step in eps.
    run_id : str
        Non-empty identifier (see :func:`run_id_for`).
    spinup_s : float, optional
        Duration [s] of a cosine-smoothed spin-up from rest before the baseline (0: start
        in steady rotation).  Peak acceleration ``pi^2 Omega / spinup_s`` [rad/s^2].

    Raises
    ------
    MotionError
        A field is non-numeric, non-finite or out of range.
    """

    eps_rad: float
    phase_rad: float
    rotation_hz: float
    baseline_s: float
    ramp_s: float
    forcing_s: float
    run_id: str = "run"
    spinup_s: float = 0.0

    def __post_init__(self) -> None:
        _check_number("eps_rad", self.eps_rad, 0.0, _MAX_EPS_RAD)
        _check_number("phase_rad", self.phase_rad, -1e3, 1e3)
        _check_number("rotation_hz", self.rotation_hz, 0.0, _MAX_ROTATION_HZ, low_open=True)
        for name in ("baseline_s", "ramp_s", "forcing_s", "spinup_s"):
            _check_number(name, getattr(self, name), 0.0, _MAX_DURATION_S)
        if not isinstance(self.run_id, str) or not self.run_id.strip():
            raise MotionError("run_id", self.run_id, "expected a non-empty string")
        for name in ("eps_rad", "phase_rad", "rotation_hz", "baseline_s", "ramp_s", "forcing_s", "spinup_s"):
            object.__setattr__(self, name, float(getattr(self, name)))

    # --- segment boundaries [s] ----------------------------------------------------------
    @property
    def omega_rad_per_s(self) -> float:
        """Gross angular velocity 2 pi Omega [rad/s]."""
        return 2.0 * math.pi * self.rotation_hz

    @property
    def baseline_start_s(self) -> float:
        return self.spinup_s

    @property
    def ramp_start_s(self) -> float:
        return self.spinup_s + self.baseline_s

    @property
    def forcing_start_s(self) -> float:
        return self.spinup_s + self.baseline_s + self.ramp_s

    @property
    def end_s(self) -> float:
        """Total duration [s] of the run (spin-up + baseline + ramp + forcing)."""
        return self.spinup_s + self.baseline_s + self.ramp_s + self.forcing_s

    @property
    def spinup_angle_rad(self) -> float:
        """Gross angle [rad] covered during the spin-up, ``omega T_s / 2``."""
        return 0.5 * self.omega_rad_per_s * self.spinup_s

    def gross_angle_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """The gross angle theta_g(t) [rad] (without the forcing term)."""
        return self._gross(np.asarray(t_s, dtype=float))[0]

    def _gross(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w0 = self.omega_rad_per_s
        ts = self.spinup_s
        tc = np.maximum(t, 0.0)
        if ts > 0.0:
            # cosine-smoothed spin-up: omega = w0 (1 - cos(pi t / Ts)) / 2, alpha continuous (0 at both ends)
            x = np.minimum(tc, ts)
            arg = math.pi * x / ts
            ang_s = 0.5 * w0 * (x - ts / math.pi * np.sin(arg))
            vel_s = 0.5 * w0 * (1.0 - np.cos(arg))
            acc_s = 0.5 * w0 * math.pi / ts * np.sin(arg)
            inside = tc < ts
            ang = np.where(inside, ang_s, 0.5 * w0 * ts + w0 * (tc - ts))
            vel = np.where(inside, vel_s, w0)
            acc = np.where(inside, acc_s, 0.0)
        else:
            ang = w0 * tc
            vel = np.full_like(tc, w0)
            acc = np.zeros_like(tc)
        before = t < 0.0
        vel = np.where(before, 0.0, vel)
        acc = np.where(before, 0.0, acc)
        return ang, vel, acc

    def _eps(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """eps(t) [rad] and eps'(t) [rad/s] (eps'' = 0 except at the ramp ends)."""
        t0 = self.ramp_start_s
        if self.ramp_s > 0.0:
            frac = np.clip((t - t0) / self.ramp_s, 0.0, 1.0)
            in_ramp = (t >= t0) & (t < t0 + self.ramp_s)
            deps = np.where(in_ramp, self.eps_rad / self.ramp_s, 0.0)
        else:
            frac = (t >= t0).astype(float)
            deps = np.zeros_like(t)
        return self.eps_rad * frac, deps

    def segment_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """Segment code(s) at time(s) t_s [s] (IDLE before 0, DONE from :attr:`end_s`)."""
        t = np.asarray(t_s, dtype=float)
        seg = np.full(t.shape, DONE, dtype=np.int64)
        seg = np.where(t < self.forcing_start_s + self.forcing_s, FORCING, seg)
        seg = np.where(t < self.forcing_start_s, RAMP, seg)
        seg = np.where(t < self.ramp_start_s, BASELINE, seg)
        seg = np.where(t < self.baseline_start_s, SPINUP, seg)
        seg = np.where(t < 0.0, IDLE, seg)
        return seg.astype(np.int64)

    def setpoint(self, t_s: np.ndarray | float) -> Setpoint:
        """The commanded motion at time(s) t_s [s], Eq. 1 with exact derivatives.

        Returns
        -------
        Setpoint
            ``angle_rad`` theta_1 [rad], ``velocity_rad_per_s`` [rad/s],
            ``acceleration_rad_per_s2`` [rad/s^2], ``eps_now_rad`` eps(t) [rad] and
            ``segment`` (int64 codes), each of the shape of ``t_s``.  Unpacks as a tuple.
        """
        t = np.asarray(t_s, dtype=float)
        if not np.all(np.isfinite(t)):
            raise MotionError("t_s", t_s, "time must be finite")
        g, gd, gdd = self._gross(t)
        e, ed = self._eps(t)
        c = np.cos(g + self.phase_rad)
        s = np.sin(g + self.phase_rad)
        angle = g + e * c
        vel = gd + ed * c - e * s * gd
        acc = gdd - 2.0 * ed * s * gd - e * (c * gd * gd + s * gdd)
        return Setpoint(angle, vel, acc, e, self.segment_at(t))

    def with_id(self, run_id: str) -> RunSchedule:
        return RunSchedule(
            self.eps_rad,
            self.phase_rad,
            self.rotation_hz,
            self.baseline_s,
            self.ramp_s,
            self.forcing_s,
            run_id,
            self.spinup_s,
        )


@dataclass(frozen=True)
class SweepSchedule:
    """An eps x phase grid of runs sharing rate and durations (the seed's Section 2.3 sweep).

    Runs are ordered eps-major (all phases of the first eps, then the next eps).

    Parameters
    ----------
    eps_values_rad, phase_values_rad : sequence of float
        Grid axes [rad]; each non-empty.
    rotation_hz, baseline_s, ramp_s, forcing_s, spinup_s : float
        As for :class:`RunSchedule`.
    """

    eps_values_rad: Sequence[float]
    phase_values_rad: Sequence[float]
    rotation_hz: float = 1.0
    baseline_s: float = 20.0
    ramp_s: float = 2.0
    forcing_s: float = 60.0
    spinup_s: float = 0.0
    runs: list[RunSchedule] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        eps = _as_float_tuple("eps_values_rad", self.eps_values_rad)
        phases = _as_float_tuple("phase_values_rad", self.phase_values_rad)
        object.__setattr__(self, "eps_values_rad", eps)
        object.__setattr__(self, "phase_values_rad", phases)
        runs = [
            RunSchedule(
                e, p, self.rotation_hz, self.baseline_s, self.ramp_s, self.forcing_s, run_id_for(e, p), self.spinup_s
            )
            for e in eps
            for p in phases
        ]
        ids = [r.run_id for r in runs]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise MotionError("run_id", dup, "duplicate grid point (ids are rounded to 1e-3 rad)")
        object.__setattr__(self, "runs", runs)

    def __iter__(self) -> Iterator[RunSchedule]:
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def __getitem__(self, i: int) -> RunSchedule:
        return self.runs[i]


def _as_float_tuple(name: str, values: Iterable[float]) -> tuple[float, ...]:
    try:
        vals = tuple(values)
    except TypeError:
        raise MotionError(name, values, "expected a sequence of numbers") from None
    if not vals:
        raise MotionError(name, values, "must not be empty")
    return tuple(_check_number(name, v, -1e3, 1e3) for v in vals)


def peak_acceleration_rad_per_s2(schedule: RunSchedule) -> float:
    """An upper bound [rad/s^2] of the commanded acceleration over the whole run.

    Spin-up ``pi w0 / (2 Ts)``; forcing ``eps w0^2`` (exact); ramp
    ``sqrt((2 eps w0 / T_r)^2 + (eps w0^2)^2)`` (bound of the two ramp terms of Eq. 1's
    second derivative).
    """
    w0 = schedule.omega_rad_per_s
    peak = 0.0
    if schedule.spinup_s > 0.0:
        peak = max(peak, 0.5 * math.pi * w0 / schedule.spinup_s)
    if schedule.eps_rad > 0.0:
        peak = max(peak, schedule.eps_rad * w0 * w0)
        if schedule.ramp_s > 0.0:
            peak = max(peak, math.hypot(2.0 * schedule.eps_rad * w0 / schedule.ramp_s, schedule.eps_rad * w0 * w0))
    return peak


def validate_limits(
    schedule: RunSchedule | SweepSchedule,
    max_eps_rad: float,
    max_rotation_hz: float,
    max_acceleration_rad_per_s2: float,
) -> str | None:
    """Check a schedule against the drive's limits (``params.DriveParameters``).

    Parameters
    ----------
    schedule : RunSchedule or SweepSchedule
        A run, or a sweep (every run is checked).
    max_eps_rad, max_rotation_hz, max_acceleration_rad_per_s2 : float
        Limits [rad], [Hz], [rad/s^2].

    Returns
    -------
    str or None
        None if acceptable, otherwise one line naming the run, the quantity and the limit.
    """
    runs = schedule.runs if isinstance(schedule, SweepSchedule) else [schedule]
    for run in runs:
        if run.eps_rad > max_eps_rad:
            return f"run {run.run_id}: eps_rad = {run.eps_rad:g} exceeds the limit max_eps_rad = {max_eps_rad:g}"
        if run.rotation_hz > max_rotation_hz:
            return (
                f"run {run.run_id}: rotation_hz = {run.rotation_hz:g} exceeds the limit "
                f"max_rotation_hz = {max_rotation_hz:g}"
            )
        if run.ramp_s == 0.0 and run.eps_rad > 0.0:
            return f"run {run.run_id}: ramp_s = 0 steps eps to {run.eps_rad:g} rad (unbounded acceleration)"
        acc = peak_acceleration_rad_per_s2(run)
        if acc > max_acceleration_rad_per_s2:
            return (
                f"run {run.run_id}: peak acceleration {acc:.4g} rad/s^2 exceeds the limit "
                f"max_acceleration_rad_per_s2 = {max_acceleration_rad_per_s2:g}"
            )
    return None
