"""The forcing plan: a timeline of runs in ROS time and its JSON form ``gear-rattle-plan/1``.

The forcing generator node publishes one :class:`ForcingPlan` per run or sweep on
``/forcing/plan`` (reliable, transient local)::

    [spin-up] run 0 (baseline, ramp, forcing) [ramp-down] run 1 ... [ramp-down] [spin-down] idle

The servo evaluates it locally at each encoder sample's time (:class:`SetpointCache`), and the
analysis reads the run windows of a bag from it (:func:`ForcingPlan.from_json`).  Run k follows
Eq. 1 in its own clock ``tau = t - T_k``:
``theta1 = Theta_k + 2 pi Omega tau + eps(tau) cos(2 pi Omega tau + phi_k)``
(:class:`gear_rattle_analysis.motion.RunSchedule`); the offsets ``Theta_k`` keep the gross rotation
continuous, the ramp-down (eps back to 0 over ``rampdown_s``) keeps the angle continuous between
runs, the spin-up / spin-down are the cosine-smoothed profile of ``RunSchedule.spinup_s``.

No ROS here: the forcing generator node and the analysis both import it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from .motion import (
    BASELINE,
    DONE,
    FORCING,
    IDLE,
    RAMP,
    SPINUP,
    MotionError,
    RunSchedule,
    SweepSchedule,
    run_id_for,
    validate_limits,
)

__all__ = [
    "PLAN_FORMAT",
    "SEGMENT_TEXT",
    "ForcingPlan",
    "PlanSetpoint",
    "SetpointCache",
    "build_sweep",
    "check_plan_limits",
]

PLAN_FORMAT = "gear-rattle-plan/1"
"""The ``format`` field of a plan's JSON."""

SEGMENT_TEXT = {IDLE: "idle", BASELINE: "baseline", RAMP: "ramp", FORCING: "forcing", SPINUP: "spinup", DONE: "done"}
"""Segment names as in the RunSweep feedback (spin-up / ramp-down / spin-down report 'spinup' / 'done')."""

TWO_PI = 2.0 * math.pi

@dataclass(frozen=True)
class PlanSetpoint:
    """The commanded motion at one time, relative to the plan's angle origin ``theta0``."""

    angle_rad: float
    velocity_rad_per_s: float
    acceleration_rad_per_s2: float
    eps_now_rad: float
    segment: int
    run_index: int  # -1 outside runs
    segment_time_s: float


@dataclass(frozen=True)
class ForcingPlan:
    """A timeline of runs in ROS time; see the module docstring.

    ``start_time_ns`` is the ROS time of the plan's t = 0 (beginning of the spin-up).
    """

    plan_id: str
    start_time_ns: int
    runs: tuple[RunSchedule, ...]
    spinup_s: float = 2.0
    rampdown_s: float = 2.0
    cancel_after_run: int | None = None  # runs after this index are dropped (cancel)
    _starts: tuple[float, ...] = field(init=False, repr=False, default=())
    _theta: tuple[float, ...] = field(init=False, repr=False, default=())

    def __post_init__(self) -> None:
        if not self.runs:
            raise MotionError("runs", [], "a plan needs at least one run")
        rates = {r.rotation_hz for r in self.runs}
        if len(rates) != 1:
            raise MotionError("rotation_hz", sorted(rates), "all runs of a plan share one rotation rate")
        for r in self.runs:
            if r.spinup_s != 0.0:
                raise MotionError("spinup_s", r.spinup_s, "runs of a plan have no spin-up of their own")
        for name in ("spinup_s", "rampdown_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1e4):
                raise MotionError(name, v, "expected a duration in [0, 1e4] s")
        w = self.omega_rad_per_s
        starts, theta = [], []
        t, th = float(self.spinup_s), 0.5 * w * self.spinup_s
        for r in self.runs:
            starts.append(t)
            theta.append(th)
            t += r.end_s + self.rampdown_s
            th += w * (r.end_s + self.rampdown_s)
        object.__setattr__(self, "_starts", tuple(starts))
        object.__setattr__(self, "_theta", tuple(theta))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_sweep(cls, plan_id: str, start_time_ns: int, sweep: SweepSchedule, rampdown_s: float) -> ForcingPlan:
        return cls(plan_id, int(start_time_ns), tuple(sweep.runs), float(sweep.spinup_s), float(rampdown_s))

    def to_json(self) -> str:
        return json.dumps(
            {
                "format": PLAN_FORMAT,
                "plan_id": self.plan_id,
                "start_time_ns": int(self.start_time_ns),
                "spinup_s": self.spinup_s,
                "rampdown_s": self.rampdown_s,
                "cancel_after_run": self.cancel_after_run,
                "runs": [
                    {
                        "run_id": r.run_id,
                        "eps_rad": r.eps_rad,
                        "phase_rad": r.phase_rad,
                        "rotation_hz": r.rotation_hz,
                        "baseline_s": r.baseline_s,
                        "ramp_s": r.ramp_s,
                        "forcing_s": r.forcing_s,
                    }
                    for r in self.runs
                ],
            }
        )

    @classmethod
    def from_json(cls, text: str) -> ForcingPlan:
        d = json.loads(text)
        if d.get("format") != PLAN_FORMAT:
            raise MotionError("format", d.get("format"), f"expected {PLAN_FORMAT!r}")
        runs = tuple(
            RunSchedule(
                r["eps_rad"], r["phase_rad"], r["rotation_hz"], r["baseline_s"], r["ramp_s"], r["forcing_s"], r["run_id"]
            )
            for r in d["runs"]
        )
        return cls(d["plan_id"], int(d["start_time_ns"]), runs, d["spinup_s"], d["rampdown_s"], d.get("cancel_after_run"))

    def cancelled(self, after_run: int) -> ForcingPlan:
        """The same plan ending after run ``after_run`` (its ramp-down, then the spin-down)."""
        after_run = max(0, min(after_run, len(self.runs) - 1))
        return ForcingPlan(self.plan_id, self.start_time_ns, self.runs, self.spinup_s, self.rampdown_s, after_run)

    # ------------------------------------------------------------------ timeline [s since start]
    @property
    def omega_rad_per_s(self) -> float:
        return TWO_PI * self.runs[0].rotation_hz

    @property
    def rotation_hz(self) -> float:
        return self.runs[0].rotation_hz

    @property
    def active_runs(self) -> int:
        return len(self.runs) if self.cancel_after_run is None else self.cancel_after_run + 1

    def run_start_s(self, k: int) -> float:
        """Start of run k (its Eq. 1 clock's tau = 0) [s since plan start]."""
        return self._starts[k]

    def run_start_ns(self, k: int) -> int:
        return self.start_time_ns + int(round(self._starts[k] * 1e9))

    @property
    def spindown_start_s(self) -> float:
        k = self.active_runs - 1
        return self._starts[k] + self.runs[k].end_s + self.rampdown_s

    @property
    def end_s(self) -> float:
        return self.spindown_start_s + self.spinup_s

    @property
    def end_time_ns(self) -> int:
        return self.start_time_ns + int(round(self.end_s * 1e9))

    def locate(self, t_s: float) -> tuple[int, int, float]:
        """(segment, run index or -1, time in segment [s]) at ``t_s`` [s since plan start]."""
        if t_s < 0.0:
            return IDLE, -1, 0.0
        if t_s < self.spinup_s:
            return SPINUP, -1, t_s
        if t_s >= self.spindown_start_s:
            if t_s < self.end_s:
                return DONE, -1, t_s - self.spindown_start_s
            return IDLE, -1, t_s - self.end_s
        k = int(np.searchsorted(self._starts[: self.active_runs], t_s, side="right")) - 1
        k = max(k, 0)
        r = self.runs[k]
        tau = t_s - self._starts[k]
        seg = int(r.segment_at(tau))
        bounds = {BASELINE: 0.0, RAMP: r.ramp_start_s, FORCING: r.forcing_start_s, DONE: r.end_s}
        return seg, k, tau - bounds.get(seg, 0.0)

    def setpoints(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised (angle, velocity, acceleration, eps_now, segment) at times ``t_s`` [s since plan start].

        Angles are relative to the plan's angle origin (the drive angle at the plan's start).
        """
        t = np.asarray(t_s, dtype=float)
        ang = np.zeros_like(t)
        vel = np.zeros_like(t)
        acc = np.zeros_like(t)
        eps = np.zeros_like(t)
        seg = np.full(t.shape, IDLE, dtype=np.int64)
        w = self.omega_rad_per_s
        ts = self.spinup_s
        # spin-up and spin-down (the RunSchedule spin-up profile, mirrored for the spin-down)
        spin = RunSchedule(0.0, 0.0, self.rotation_hz, 0.0, 0.0, 0.0, "spin", ts) if ts > 0.0 else None
        t_lo, t_hi = (float(t.min()), float(t.max())) if t.size else (0.0, -1.0)
        m = (t >= 0.0) & (t < ts)
        if spin is not None and t_lo < ts and m.any():
            a, v, ac, _, _ = spin.setpoint(t[m])
            ang[m], vel[m], acc[m], seg[m] = a, v, ac, SPINUP
        t_sd = self.spindown_start_s
        theta_sd = self._theta[self.active_runs - 1] + w * (self.runs[self.active_runs - 1].end_s + self.rampdown_s)
        m = t >= t_sd
        if t_hi >= t_sd and m.any():
            u = np.minimum(t[m] - t_sd, ts)
            if spin is not None:
                a, v, ac, _, _ = spin.setpoint(u)
                ang[m] = theta_sd + w * u - a
                vel[m] = w - v
                acc[m] = -ac
            else:
                ang[m] = theta_sd
            seg[m] = np.where(t[m] < t_sd + ts, DONE, IDLE)
            vel[m] = np.where(t[m] < t_sd + ts, vel[m], 0.0)
            acc[m] = np.where(t[m] < t_sd + ts, acc[m], 0.0)
        for k in range(self.active_runs):
            r = self.runs[k]
            t0 = self._starts[k]
            t_end = t0 + r.end_s
            if t_hi < t0 or t_lo >= t_end + self.rampdown_s:
                continue
            m = (t >= t0) & (t < t_end + self.rampdown_s) & (t < t_sd)
            if not m.any():
                continue
            tau = t[m] - t0
            a, v, ac, e, s = r.setpoint(np.minimum(tau, r.end_s))
            a, v, ac, e, s = (np.array(x, dtype=float if i < 4 else np.int64) for i, x in enumerate((a, v, ac, e, s)))
            down = tau >= r.end_s
            if down.any() and self.rampdown_s > 0.0:
                # ramp-down: eps(tau) falls linearly to 0; theta = Theta_k + w tau + eps(tau) cos(w tau + phi)
                # = Theta_k + [full forcing] - [ramp-up of the same slope] + w tau (RunSchedule twice)
                td = tau[down]
                full = RunSchedule(r.eps_rad, r.phase_rad, r.rotation_hz, 0.0, 0.0, 1e6, "full")
                up = RunSchedule(r.eps_rad, r.phase_rad, r.rotation_hz, r.end_s, self.rampdown_s, 1e6, "up")
                fa, fv, fac, _, _ = full.setpoint(td)
                ua, uv, uac, ue, _ = up.setpoint(td)
                a[down] = fa - ua + w * td
                v[down] = fv - uv + w
                ac[down] = fac - uac
                e[down] = r.eps_rad - ue
                s[down] = DONE
            ang[m] = self._theta[k] + a
            vel[m], acc[m], eps[m], seg[m] = v, ac, e, s
        return ang, vel, acc, eps, seg


class SetpointCache:
    """Plan setpoints on a regular time grid, evaluated in blocks (one numpy call per block).

    A scalar ``RunSchedule.setpoint`` costs ~80 us in numpy; a block of 250 costs ~0.5 us per
    sample.  A query between grid points is corrected by the second-order Taylor term from
    the nearest grid point (error < jerk dt^3/48 ~ 3e-9 rad at the seed's forcing).
    """

    def __init__(self, plan: ForcingPlan, period_s: float = 1e-3, block: int = 250) -> None:
        self.plan = plan
        self.period_s = float(period_s)
        self.block = int(block)
        self._k0: int | None = None
        self._rows: list[tuple] = []
        self._next_k0: int | None = None
        self._next_rows: list[tuple] = []

    def _compute(self, k0: int) -> list[tuple]:
        grid = (k0 + np.arange(self.block)) * self.period_s
        a, v, ac, e, s = self.plan.setpoints(grid)
        return list(zip(a.tolist(), v.tolist(), ac.tolist(), e.tolist(), s.tolist(), strict=True))

    def prefetch(self) -> None:
        """Compute the block after the current one if not done yet (call off the latency path)."""
        if self._k0 is not None and self._next_k0 != self._k0 + self.block:
            self._next_k0 = self._k0 + self.block
            self._next_rows = self._compute(self._next_k0)

    def at(self, t_s: float) -> tuple[float, float, float, float, int]:
        """(angle, velocity, acceleration, eps_now, segment) at ``t_s`` [s since plan start]."""
        k = int(round(t_s / self.period_s))
        k0 = self._k0
        if k0 is None or not (k0 <= k < k0 + self.block):
            if self._next_k0 is not None and self._next_k0 <= k < self._next_k0 + self.block:
                self._k0, self._rows = self._next_k0, self._next_rows
            else:
                self._k0, self._rows = k, self._compute(k)
            k0 = self._k0
        a, v, ac, e, s = self._rows[k - k0]
        d = t_s - k * self.period_s
        if d != 0.0:
            a = a + v * d + 0.5 * ac * d * d
            v = v + ac * d
        return a, v, ac, e, s


def build_sweep(
    eps_values: list[float], phase_values: list[float], rotation_hz: float, baseline_s: float, ramp_s: float,
    forcing_s: float, spinup_s: float, run_prefix: str = "",
) -> SweepSchedule:
    sweep = SweepSchedule(list(eps_values), list(phase_values), rotation_hz, baseline_s, ramp_s, forcing_s, 0.0)
    if run_prefix:
        runs = [r.with_id(f"{run_prefix}{i:03d}_{run_id_for(r.eps_rad, r.phase_rad)}") for i, r in enumerate(sweep)]
        object.__setattr__(sweep, "runs", runs)
    object.__setattr__(sweep, "spinup_s", float(spinup_s))
    return sweep


def check_plan_limits(
    sweep: SweepSchedule, spinup_s: float, rampdown_s: float, max_eps: float, max_rate: float, max_acc: float
) -> str | None:
    """All limits of a plan: the runs (``validate_limits``), the spin-up and the ramp-down."""
    reason = validate_limits(sweep, max_eps, max_rate, max_acc)
    if reason:
        return reason
    if spinup_s > 0.0:
        spin = RunSchedule(0.0, 0.0, sweep.rotation_hz, 0.0, 0.0, 0.0, "spinup", spinup_s)
        reason = validate_limits(spin, max_eps, max_rate, max_acc)
        if reason:
            return reason.replace("run spinup", "spin-up") + " (lengthen spinup_s)"
    elif spinup_s == 0.0:
        return "spinup_s = 0 starts the drive from rest with a velocity step (unbounded acceleration)"
    for r in sweep:
        down = RunSchedule(r.eps_rad, r.phase_rad, r.rotation_hz, 0.0, rampdown_s, 0.0, r.run_id)
        reason = validate_limits(down, max_eps, max_rate, max_acc)
        if reason:
            return reason.replace("ramp_s", "rampdown_s") + " (ramp-down)"
    return None
