"""The PD position servo of the drive gear (Section 2.1 of the seed: PD control in dSpace).

One law serves the ``pd_servo`` ROS node and the offline simulated rig: the arithmetic is
the plain function :func:`pd_step`; :class:`PDServo` wraps it with the safety logic for
the node, and :mod:`gear_rattle_analysis.rig_sim` compiles the very same function with
numba (``pd_step_compiled``) for its batch path.

Law, per sample k (control period dt_k = t_k - t_{k-1}):

.. math::

    v_{raw} = (\\theta_k - \\theta_{k-1}) / dt_k,\\qquad
    v_f \\leftarrow v_f + (1 - e^{-2\\pi f_v dt_k})(v_{raw} - v_f)

    u = K_p (\\theta_{cmd} - \\theta_k) + K_d (\\dot\\theta_{cmd} - v_f)
        + J_{ff} \\ddot\\theta_{cmd} + c_{ff} \\dot\\theta_{cmd},\\qquad
    \\tau = \\mathrm{clip}(u, -\\tau_{max}, \\tau_{max})

``theta_k`` is the (quantised) encoder angle, ``f_v = drive.velocity_filter_hz`` (a
first-order low-pass, exact for a piecewise constant input).  The first sample has no
difference: the filter starts at the commanded velocity (bumpless start; from rest it is 0).

Safety (latched until :meth:`PDServo.reset`): any non-finite input or time, time not
increasing, a gap longer than the watchdog timeout between samples, or
:meth:`PDServo.check_watchdog` finding no fresh sample within ``watchdog_timeout_s`` ->
zero torque, state FAULT, a one-line ``fault_reason``.  Torque is never NaN and always
within +-torque_limit.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .errors import BadInputError
from .params import DriveParameters, RigConfig

__all__ = ["ServoError", "ServoState", "ServoOutput", "PDServo", "pd_step", "filter_alpha", "nominal_feedforward"]


class ServoError(BadInputError, ValueError):
    """Invalid servo construction parameter: names the field and the value."""

    def __init__(self, field_name: str, value: object, reason: str) -> None:
        super().__init__("PD servo", field_name, value, reason)


class ServoState(enum.IntEnum):
    READY = 0  # constructed or reset, no sample yet
    RUNNING = 1
    FAULT = 2  # latched: zero torque until reset()


@dataclass(frozen=True)
class ServoOutput:
    """One servo output.

    Attributes
    ----------
    torque_nm : float
        Torque command [N m], within +-torque_limit, 0 in FAULT or READY.
    unsaturated_torque_nm : float
        The PD + feedforward torque before clipping [N m] (0 in FAULT).
    tracking_error_rad : float
        Commanded minus encoder angle [rad] (0 if unknown).
    saturated : bool
        The clip was active.
    state : ServoState
    fault_reason : str
        Empty unless ``state`` is FAULT.
    """

    torque_nm: float
    unsaturated_torque_nm: float
    tracking_error_rad: float
    saturated: bool
    state: ServoState
    fault_reason: str = ""


def filter_alpha(velocity_filter_hz: float, dt_s: float) -> float:
    """Gain of the first-order velocity filter for a step dt_s [s]: 1 - exp(-2 pi f dt)."""
    return 1.0 - math.exp(-2.0 * math.pi * velocity_filter_hz * dt_s)


def pd_step(
    prev_angle_rad: float,
    v_filt_rad_per_s: float,
    first: bool,
    angle_rad: float,
    sp_angle_rad: float,
    sp_velocity_rad_per_s: float,
    sp_acceleration_rad_per_s2: float,
    dt_s: float,
    kp_nm_per_rad: float,
    kd_nms_per_rad: float,
    jff_kgm2: float,
    cff_nms_per_rad: float,
    torque_limit_nm: float,
    velocity_filter_hz: float,
) -> tuple[float, float, float, float, bool]:
    """The PD law for one sample (pure arithmetic, numba-compilable; no safety checks).

    Returns
    -------
    (torque_nm, unsaturated_torque_nm, tracking_error_rad, new_v_filt_rad_per_s, saturated)
    """
    if first:
        v_f = sp_velocity_rad_per_s
    else:
        raw = (angle_rad - prev_angle_rad) / dt_s
        alpha = 1.0 - math.exp(-2.0 * math.pi * velocity_filter_hz * dt_s)
        v_f = v_filt_rad_per_s + alpha * (raw - v_filt_rad_per_s)
    err = sp_angle_rad - angle_rad
    u = (
        kp_nm_per_rad * err
        + kd_nms_per_rad * (sp_velocity_rad_per_s - v_f)
        + jff_kgm2 * sp_acceleration_rad_per_s2
        + cff_nms_per_rad * sp_velocity_rad_per_s
    )
    saturated = False
    tq = u
    if u > torque_limit_nm:
        tq = torque_limit_nm
        saturated = True
    elif u < -torque_limit_nm:
        tq = -torque_limit_nm
        saturated = True
    return tq, u, err, v_f, saturated


def nominal_feedforward(config: RigConfig) -> tuple[float, float]:
    """The default feedforward of the seed rig's servo from the *nominal* rig file.

    Returns
    -------
    (feedforward_inertia_kgm2, feedforward_damping_nms_per_rad)
        ``J_ff = drive.drive_inertia_kgm2 + rig.driven_inertia_kgm2`` (the driven gear is
        carried through the mesh in permanent contact) and ``c_ff = rig.damping_nms_per_rad``
        (its viscous load).  Hidden effects never enter: the servo only knows the rig file.
    """
    return (
        config.drive.drive_inertia_kgm2 + config.rig.driven_inertia_kgm2,
        config.rig.damping_nms_per_rad,
    )


def _finite(x: object) -> bool:
    try:
        return math.isfinite(x)  # type: ignore[arg-type]
    except TypeError:
        return False


class PDServo:
    """PD position servo with feedforward, saturation, fault latch and watchdog.

    Parameters
    ----------
    drive : DriveParameters
        Gains ``servo_kp_nm_per_rad``, ``servo_kd_nms_per_rad``, ``torque_limit_nm``,
        ``velocity_filter_hz``.
    feedforward_inertia_kgm2 : float
        J_ff [kg m^2] multiplying the commanded acceleration (the nominal drive inertia,
        plus the driven inertia carried in mesh, if wanted).  >= 0, finite.
    feedforward_damping_nms_per_rad : float
        c_ff [N m s/rad] multiplying the commanded velocity (nominal viscous load). >= 0.
    watchdog_timeout_s : float, optional
        Longest allowed age [s] of the last encoder sample (default 0.005 s = 5 periods).
    """

    def __init__(
        self,
        drive: DriveParameters,
        feedforward_inertia_kgm2: float,
        feedforward_damping_nms_per_rad: float,
        watchdog_timeout_s: float = 0.005,
    ) -> None:
        for name, value in (
            ("feedforward_inertia_kgm2", feedforward_inertia_kgm2),
            ("feedforward_damping_nms_per_rad", feedforward_damping_nms_per_rad),
            ("watchdog_timeout_s", watchdog_timeout_s),
        ):
            if not _finite(value) or value < 0.0:
                raise ServoError(name, value, "must be a finite number >= 0")
        if watchdog_timeout_s <= 0.0:
            raise ServoError("watchdog_timeout_s", watchdog_timeout_s, "must be > 0")
        self.drive = drive
        self.kp_nm_per_rad = float(drive.servo_kp_nm_per_rad)
        self.kd_nms_per_rad = float(drive.servo_kd_nms_per_rad)
        self.torque_limit_nm = float(drive.torque_limit_nm)
        self.velocity_filter_hz = float(drive.velocity_filter_hz)
        self.feedforward_inertia_kgm2 = float(feedforward_inertia_kgm2)
        self.feedforward_damping_nms_per_rad = float(feedforward_damping_nms_per_rad)
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Clear the fault latch and the filter state (the only way out of FAULT)."""
        self.state = ServoState.READY
        self.fault_reason = ""
        self._last_t_s: float | None = None
        self._last_angle_rad = 0.0
        self.velocity_estimate_rad_per_s = 0.0

    @property
    def faulted(self) -> bool:
        return self.state == ServoState.FAULT

    def latch_fault(self, reason: str) -> ServoOutput:
        """Latch FAULT from outside (e.g. a node's own watchdog or an operator stop).

        Zero torque until :meth:`reset`; a fault already latched keeps its first reason.
        """
        return self._fault(str(reason) or "fault latched externally")

    def _fault(self, reason: str, err: float = 0.0) -> ServoOutput:
        if self.state != ServoState.FAULT:
            self.state = ServoState.FAULT
            self.fault_reason = reason
        return ServoOutput(0.0, 0.0, err if _finite(err) else 0.0, False, ServoState.FAULT, self.fault_reason)

    # --- the loop ------------------------------------------------------------------------
    def update(
        self,
        t_s: float,
        encoder_angle_rad: float,
        setpoint_angle: float,
        setpoint_velocity: float,
        setpoint_acceleration: float,
    ) -> ServoOutput:
        """One control step on a fresh encoder sample.

        Parameters
        ----------
        t_s : float
            Sample time [s] (hardware stamp), strictly increasing.
        encoder_angle_rad : float
            Drive shaft encoder angle [rad] (quantised, unwrapped).
        setpoint_angle, setpoint_velocity, setpoint_acceleration : float
            Commanded angle [rad], velocity [rad/s], acceleration [rad/s^2] (Eq. 1).

        Returns
        -------
        ServoOutput
        """
        if self.state == ServoState.FAULT:
            return self._fault(self.fault_reason)
        for name, value in (
            ("t_s", t_s),
            ("encoder_angle_rad", encoder_angle_rad),
            ("setpoint_angle", setpoint_angle),
            ("setpoint_velocity", setpoint_velocity),
            ("setpoint_acceleration", setpoint_acceleration),
        ):
            if not _finite(value):
                return self._fault(f"non-finite input {name} = {value!r}")
        first = self._last_t_s is None
        dt = 0.0 if first else t_s - self._last_t_s
        if not first:
            if dt <= 0.0:
                return self._fault(f"sample time not increasing: t_s = {t_s!r} after {self._last_t_s!r}")
            if dt > self.watchdog_timeout_s:
                return self._fault(f"watchdog: sample gap {dt:.6g} s > {self.watchdog_timeout_s:g} s")
        tq, u, err, v_f, sat = pd_step(
            self._last_angle_rad,
            self.velocity_estimate_rad_per_s,
            first,
            float(encoder_angle_rad),
            float(setpoint_angle),
            float(setpoint_velocity),
            float(setpoint_acceleration),
            dt,
            self.kp_nm_per_rad,
            self.kd_nms_per_rad,
            self.feedforward_inertia_kgm2,
            self.feedforward_damping_nms_per_rad,
            self.torque_limit_nm,
            self.velocity_filter_hz,
        )
        if not (_finite(u) and _finite(v_f)):
            return self._fault(f"non-finite torque from finite inputs (u = {u!r}, v_filt = {v_f!r})", err)
        self._last_t_s = float(t_s)
        self._last_angle_rad = float(encoder_angle_rad)
        self.velocity_estimate_rad_per_s = v_f
        self.state = ServoState.RUNNING
        return ServoOutput(tq, u, err, sat, ServoState.RUNNING, "")

    def check_watchdog(self, now_s: float) -> ServoOutput:
        """Check the age of the last sample at time now_s [s] (call from a timer).

        Returns
        -------
        ServoOutput
            FAULT with zero torque if the last sample is older than ``watchdog_timeout_s``
            (latched), or if ``now_s`` is not finite; otherwise the current state with
            zero torque fields (the torque to apply is the last :meth:`update`'s).
            Before the first sample the watchdog is not armed (READY).
        """
        if self.state == ServoState.FAULT:
            return self._fault(self.fault_reason)
        if not _finite(now_s):
            return self._fault(f"non-finite input now_s = {now_s!r}")
        if self._last_t_s is not None and now_s - self._last_t_s > self.watchdog_timeout_s:
            return self._fault(
                f"watchdog: no encoder sample for {now_s - self._last_t_s:.6g} s > {self.watchdog_timeout_s:g} s"
            )
        return ServoOutput(0.0, 0.0, 0.0, False, self.state, "")
