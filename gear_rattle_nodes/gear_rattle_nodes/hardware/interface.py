"""The hardware boundary of the rig suite: the :class:`RigDriver` interface (no ROS).

Modelled on ros2_control's hardware components: the node that owns the driver (the encoder
bridge) runs a read - update - write loop and never knows which driver it talks to::

    driver = make_driver(config["kind"], **config["params"])
    driver.open()
    try:
        while running:
            reading = driver.read(timeout_s=0.01)     # EncoderReading or None
            if reading is None:
                continue                              # timeout: the servo goes safe
            torque_nm = controller.update(reading)
            driver.write(torque_nm, enable=True, answers_sequence=reading.sequence)
    finally:
        driver.close()

Drivers are chosen by configuration through :func:`make_driver`; ``"udp"`` (the GRIO protocol of
``docs/protocol.md``, served by the rig's I/O controller or by ``sim_controller``) is the only
kind shipped; :func:`register_driver` leaves room for others (a CAN or EtherCAT driver, an
in-process fake).  This module is the bottom of the hardware package: it imports no driver; the
package (``hardware/__init__.py``) registers ``"udp"`` when it is imported.
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self

from ..protocol import StatusBits

_LATCHED_BITS = int(StatusBits.CONTROLLER_FAULT | StatusBits.WATCHDOG_TRIPPED)

__all__ = [
    "DriverConfigError",
    "DriverError",
    "EncoderReading",
    "RigDriver",
    "driver_kinds",
    "make_driver",
    "register_driver",
]


class DriverError(RuntimeError):
    """A driver is used wrongly (read before open) or its I/O failed (socket cannot bind)."""


class DriverConfigError(DriverError, ValueError):
    """A driver configuration is invalid: unknown kind, unknown or bad parameter."""


@dataclass(frozen=True, slots=True)
class EncoderReading:
    """One accepted encoder sample, as the driver hands it to the loop.

    Attributes
    ----------
    hardware_stamp_ns : int
        Controller clock at the sampling instant [ns since controller start].
    sequence : int
        Sample sequence number [1] (uint32, wraps at 2**32).
    raw_counts_drive, raw_counts_driven : int
        The int32 hardware counters as received [counts].
    counts_drive, counts_driven : int
        Unwrapped counts (int64 range, continuous across int32 wrap-around) [counts].
    drive_angle_rad, driven_angle_rad : float
        ``2 pi counts / counts_per_rev`` [rad].
    counts_per_rev : int
        Encoder resolution used for the angles [counts/rev].
    status : StatusBits
        Controller status word of the sample.
    applied_torque_nm : float
        Torque the amplifier applied during the period ending at this sample [N m].
    command_answers_sequence : int
        Which sample the applied torque command answered (loop delay = sequence - this) [1].
    missing_before : int
        Samples missing between the previous accepted sample and this one (0 when contiguous) [1].
    resynced : bool
        The tracker restarted its sequence and unwrapping state at this sample (controller
        restart); the angle origin may have jumped.
    receive_time_ns : int
        PC monotonic clock when the datagram was received (``time.monotonic_ns``) [ns].
    """

    hardware_stamp_ns: int
    sequence: int
    raw_counts_drive: int
    raw_counts_driven: int
    counts_drive: int
    counts_driven: int
    drive_angle_rad: float
    driven_angle_rad: float
    counts_per_rev: int
    status: StatusBits = StatusBits.NONE
    applied_torque_nm: float = 0.0
    command_answers_sequence: int = 0
    missing_before: int = 0
    resynced: bool = False
    receive_time_ns: int = 0

    @property
    def hardware_time_s(self) -> float:
        """Hardware stamp in seconds [s]."""
        return self.hardware_stamp_ns * 1e-9

    @property
    def relative_angle_rad(self) -> float:
        """Drive minus driven angle [rad] (nearly constant in mesh; both angles positive in the direction of gross rotation)."""
        return self.drive_angle_rad - self.driven_angle_rad

    @property
    def motor_enabled(self) -> bool:
        return bool(self.status & StatusBits.MOTOR_ENABLED)

    @property
    def faulted(self) -> bool:
        """Controller fault or watchdog trip latched (the controller applies no torque until RESET).

        Read per sample on the 1 kHz path: ``int & int`` (~0.2 us) instead of an IntFlag operation (~2 us)."""
        return bool(int(self.status) & _LATCHED_BITS)


class RigDriver(abc.ABC):
    """Abstract rig driver: read encoder counts, write motor torque (ros2_control-like).

    Lifecycle: construct (no I/O) -> :meth:`open` -> any number of :meth:`read` / :meth:`write`
    -> :meth:`close`.  A driver is also a context manager (``with driver: ...``).
    Implementations never raise from :meth:`read` or :meth:`write` because of what the
    hardware sent; malformed input is dropped and counted in :attr:`counters`.
    """

    #: Short name of the driver kind, e.g. ``"udp"``.
    driver_name: str = "abstract"

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire the hardware (bind sockets, say HELLO).  Raises :class:`DriverError`."""

    @abc.abstractmethod
    def read(self, timeout_s: float) -> EncoderReading | None:
        """Wait up to ``timeout_s`` [s] for the next accepted sample; ``None`` on timeout."""

    @abc.abstractmethod
    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        """Send a torque demand [N m] answering sample ``answers_sequence``; True if sent.

        A non-finite ``torque_nm`` is never sent: the driver sends zero torque with
        ``enable=False`` instead and counts it.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Release the hardware; idempotent.  Drivers disable the motor first when they can."""

    def reset_faults(self) -> bool:
        """Ask the hardware to clear latched faults; True if the request was sent."""
        return False

    @property
    @abc.abstractmethod
    def counters(self) -> dict[str, int]:
        """Monotonic event counters since :meth:`open` (names documented per driver)."""

    @property
    def is_open(self) -> bool:
        return False

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_REGISTRY: dict[str, Callable[..., RigDriver]] = {}


def register_driver(kind: str, factory: Callable[..., RigDriver]) -> None:
    """Make ``factory`` available to :func:`make_driver` as ``kind``.

    Parameters
    ----------
    kind : str
        Configuration name of the driver (``"udp"``, ...).
    factory : callable
        Called with the configuration parameters as keyword arguments.
    """
    if not kind or not isinstance(kind, str):
        raise DriverConfigError(f"driver kind must be a non-empty string, got {kind!r}")
    _REGISTRY[kind] = factory


def driver_kinds() -> list[str]:
    """Names accepted by :func:`make_driver`."""
    return sorted(_REGISTRY)


def make_driver(kind: str, **params: Any) -> RigDriver:
    """Build a driver from configuration.

    Parameters
    ----------
    kind : str
        Driver kind, one of :func:`driver_kinds` (``"udp"``).
    **params
        Keyword arguments of that driver's constructor, e.g. for ``"udp"``:
        ``controller_host``, ``controller_port``, ``local_host``, ``local_port``, ``counts_per_rev``,
        ``key_file``, ``allow_any_interface``.

    Returns
    -------
    RigDriver
        The driver, not yet opened.

    Raises
    ------
    DriverConfigError
        Unknown kind, unknown parameter, or a parameter the driver rejects.
    """
    factory = _REGISTRY.get(kind)
    if factory is None:
        raise DriverConfigError(f"unknown driver kind {kind!r} (known: {', '.join(sorted(_REGISTRY))})")
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):  # builtins without a signature: let the call decide
        sig = None
    if sig is not None and not any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        unknown = sorted(set(params) - set(sig.parameters))
        if unknown:
            raise DriverConfigError(
                f"driver {kind!r}: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sig.parameters)})"
            )
    try:
        return factory(**params)
    except DriverConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise DriverConfigError(f"driver {kind!r}: {exc}") from exc


def angle_rad(counts: int, counts_per_rev: int) -> float:
    """Angle of ``counts`` encoder counts [rad]."""
    return 2.0 * math.pi * counts / counts_per_rev
