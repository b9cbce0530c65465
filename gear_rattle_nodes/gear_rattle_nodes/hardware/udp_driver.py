"""UDP driver of the rig's embedded I/O controller (GRIO protocol, ``docs/protocol.md``).

:class:`UdpRigDriver` binds one UDP socket on the rig PC (``local_host:local_port``, an explicit
interface address), receives ENCODER_SAMPLE, STATUS and SESSION datagrams from the controller and
sends TORQUE_COMMAND, HELLO and RESET datagrams to it (``controller_host:controller_port``).  The
same class talks to the real controller and to :mod:`gear_rattle_nodes.hardware.sim_controller`.
Every datagram is authenticated with keys derived from the shared key in ``key_file``
(:mod:`.keyfile`) and the session's nonces (:class:`~.grio_session.PcEndpoint`).

Every received datagram ends in exactly one of these counters, so that they always add up::

    datagrams_received == samples_accepted + status_received + session_received + dropped_wrong_source
                          + sum(rejected_<reason> for each Reason a PC receiver gives)
                          + rejected_duplicate + rejected_stale + rejected_far_ahead

(:meth:`UdpRigDriver.unaccounted` returns the difference, always 0).  Informational counters:
``sequence_gaps``, ``samples_missing``, ``resyncs``, ``repeats`` (the current sample re-sent when a
new session starts, accepted again), ``stamp_regressions`` (from the tracker),
``commands_sent``, ``commands_non_finite`` (a NaN/inf torque replaced by zero torque with the
motor disabled), ``commands_no_session`` (not sent: no session yet), ``send_errors``,
``socket_errors`` (receive errors, not datagrams), ``hellos_sent``, ``resets_sent``, ``sessions_started``.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Callable

from ..protocol import (
    EncoderSampleDatagram,
    KeySchedule,
    ProtocolError,
    Reason,
    ResetDatagram,
    SessionDatagram,
    StatusBits,
    StatusDatagram,
    TorqueCommandDatagram,
    wrap_uint32,
)
from .encoder_tracker import TRACKER_REJECTIONS, EncoderTracker
from .grio_session import PcEndpoint
from .interface import DriverConfigError, DriverError, EncoderReading, RigDriver
from .keyfile import KEY_FILE_ENV, KeyFileError, load_key_file

__all__ = ["DRIVER_REJECTIONS", "RECEIVE_BUFFER_BYTES", "UdpRigDriver", "check_bind_address"]

#: ``SO_TIMESTAMPNS`` (Linux, not exported by Python's socket module): the kernel stamps each
#: datagram on arrival (CLOCK_REALTIME) and hands the stamp over as ancillary data
_SO_TIMESTAMPNS = 35 if sys.platform.startswith("linux") else None
_CMSG_SPACE = socket.CMSG_SPACE(16) if hasattr(socket, "CMSG_SPACE") else 0

RECEIVE_BUFFER_BYTES = 2048
"""Receive buffer per datagram [bytes]; anything longer than the largest GRIO datagram
(68 bytes) is rejected as ``LONG`` whether or not the kernel truncated it."""

DRIVER_REJECTIONS = (
    tuple(f"rejected_{r.value}" for r in Reason if r not in (Reason.OUT_OF_RANGE, Reason.FAR_AHEAD))
    + TRACKER_REJECTIONS
)
"""Names of the rejection counters; with ``samples_accepted``, ``status_received``,
``session_received`` and ``dropped_wrong_source`` they add up to ``datagrams_received``."""

_ANY_INTERFACE = "0.0.0.0"

_TRACKER_INFO = ("sequence_gaps", "samples_missing", "resyncs", "repeats", "stamp_regressions")


def _resolve_ipv4(host: str, what: str) -> str:
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise DriverConfigError(f"{what} {host!r} does not resolve to an IPv4 address: {exc}") from None
    return infos[0][4][0]


def check_bind_address(host: str, what: str, allow_any_interface: bool) -> str:
    """Resolve the local address to bind; refuse an empty one, and ``0.0.0.0`` (every interface)
    unless ``allow_any_interface`` says so.

    Raises
    ------
    DriverConfigError
        One line naming the setting and the value.
    """
    if not isinstance(host, str) or not host.strip():
        raise DriverConfigError(f"{what} is empty: give the address of the interface the controller is on")
    address = _resolve_ipv4(host, what)
    if address == _ANY_INTERFACE and not allow_any_interface:
        raise DriverConfigError(
            f"{what} {host!r} binds every interface: give the address of the rig network interface "
            "(or set allow_any_interface to accept datagrams on all of them)"
        )
    return address


def _load_schedule(key_file: str) -> KeySchedule:
    path = key_file or os.environ.get(KEY_FILE_ENV, "")
    if not path:
        raise DriverConfigError(f"no key file: set key_file (or {KEY_FILE_ENV}) to the shared GRIO key file")
    try:
        return KeySchedule(load_key_file(path))
    except KeyFileError as exc:
        raise DriverConfigError(str(exc)) from None


def _check_port(port: int, what: str, allow_zero: bool) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not (0 if allow_zero else 1) <= port <= 65535:
        raise DriverConfigError(f"{what} must be an integer port in [{0 if allow_zero else 1}, 65535], got {port!r}")
    return port


class UdpRigDriver(RigDriver):
    """GRIO-over-UDP rig driver.

    Parameters
    ----------
    controller_host : str
        Address of the I/O controller (resolved once, IPv4).  Datagrams from any other address
        or port are dropped and counted (``dropped_wrong_source``).
    controller_port : int
        UDP port of the controller (it sends from and listens on this port).
    local_host : str
        Local address to bind (``"127.0.0.1"`` in tests; the rig network interface on the rig).
        ``"0.0.0.0"`` is refused unless ``allow_any_interface``.
    local_port : int
        Local port to bind; 0 picks a free one (see :attr:`local_address` after :meth:`open`).
    counts_per_rev : int
        Encoder resolution [counts/rev] (40000 on the seed rig).
    key_file : str
        The shared key file (owner-only, :func:`~.keyfile.load_key_file`); empty: the file named
        by the environment variable ``GRIO_KEY_FILE``.  Without a key the driver is not built.
    allow_any_interface : bool
        Accept ``local_host = "0.0.0.0"`` (bind every interface).
    key_schedule : KeySchedule or None
        Keys given directly instead of ``key_file`` (in-process tests and benchmarks).
    send_hello : bool
        Say HELLO on :meth:`open` (starts a session), again every ``hello_retry_s`` until the
        controller answers, and whenever no authenticated datagram arrived for
        ``session_timeout_s`` (the controller restarted or lost the session).  ``False``: only
        :meth:`hello` does.
    hello_retry_s, session_timeout_s : float
        See ``send_hello`` [s].
    receive_buffer_bytes : int or None
        ``SO_RCVBUF`` to request; ``None`` keeps the system default.
    clock_ns : callable
        Monotonic clock for receive stamps and command stamps [ns].
    kernel_timestamps : bool
        Ask the kernel to stamp each datagram on arrival (``SO_TIMESTAMPNS``, Linux); then
        :attr:`last_socket_delay_ns` is how long the last accepted sample waited in the socket
        before :meth:`read` picked it up (the loop's wake-up / scheduling delay).  Elsewhere, or
        when the option is refused, it stays 0.  Linux turns its arrival stamping on
        asynchronously: the first datagrams after :meth:`open` may be stamped when read and then
        report ~0.
    """

    driver_name = "udp"

    def __init__(
        self,
        controller_host: str = "127.0.0.1",
        controller_port: int = 17400,
        local_host: str = "127.0.0.1",
        local_port: int = 0,
        counts_per_rev: int = 40000,
        key_file: str = "",
        allow_any_interface: bool = False,
        *,
        key_schedule: KeySchedule | None = None,
        send_hello: bool = True,
        hello_retry_s: float = 0.25,
        session_timeout_s: float = 1.0,
        receive_buffer_bytes: int | None = 1 << 20,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        kernel_timestamps: bool = True,
    ) -> None:
        self._controller = (
            _resolve_ipv4(controller_host, "controller_host"),
            _check_port(controller_port, "controller_port", False),
        )
        self._local_request = (
            check_bind_address(local_host, "local_host", bool(allow_any_interface)),
            _check_port(local_port, "local_port", True),
        )
        if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, int) or counts_per_rev <= 0:
            raise DriverConfigError(f"counts_per_rev must be a positive integer, got {counts_per_rev!r}")
        self.counts_per_rev = counts_per_rev
        self._send_hello = bool(send_hello)
        for name, value in (("hello_retry_s", hello_retry_s), ("session_timeout_s", session_timeout_s)):
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise DriverConfigError(f"{name} must be a finite number > 0, got {value!r}")
        self._hello_retry_ns = round(hello_retry_s * 1e9)
        self._session_timeout_ns = round(session_timeout_s * 1e9)
        self._endpoint = PcEndpoint(key_schedule if key_schedule is not None else _load_schedule(key_file))
        self._last_authentic_ns = 0
        self._next_hello_ns = 0
        self._rcvbuf = receive_buffer_bytes
        self._clock_ns = clock_ns
        self._sock: socket.socket | None = None
        self._buffer = bytearray(RECEIVE_BUFFER_BYTES)
        self._tracker = EncoderTracker(counts_per_rev)
        self._counters: dict[str, int] = {}
        self._tx_sequence = 0
        self.last_status: StatusDatagram | None = None
        self.last_reading: EncoderReading | None = None
        self.last_rejection: Reason | str | None = None
        self._status_callback: Callable[[StatusDatagram], None] | None = None
        self._kernel_timestamps = bool(kernel_timestamps) and _SO_TIMESTAMPNS is not None and _CMSG_SPACE > 0
        self._stamped = False  # SO_TIMESTAMPNS accepted on the open socket
        self.last_socket_delay_ns = 0
        """Kernel arrival -> picked up by :meth:`read` of the last accepted sample [ns] (0: not known)."""
        self._reset_counters()

    # ------------------------------------------------------------------ configuration / state
    def _reset_counters(self) -> None:
        self._tracker.reset()
        self._counters = {
            "datagrams_received": 0,
            "samples_accepted": 0,
            "status_received": 0,
            "session_received": 0,
            "dropped_wrong_source": 0,
            **{name: 0 for name in DRIVER_REJECTIONS if name not in TRACKER_REJECTIONS},
            "commands_sent": 0,
            "commands_non_finite": 0,
            "commands_no_session": 0,
            "send_errors": 0,
            "socket_errors": 0,
            "hellos_sent": 0,
            "resets_sent": 0,
        }

    @property
    def controller_address(self) -> tuple[str, int]:
        """(IPv4, port) datagrams are accepted from and sent to."""
        return self._controller

    @property
    def local_address(self) -> tuple[str, int]:
        """Bound (IPv4, port); the requested one before :meth:`open`."""
        if self._sock is not None:
            return self._sock.getsockname()[:2]
        return self._local_request

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def on_status(self, callback: Callable[[StatusDatagram], None] | None) -> None:
        """Call ``callback(status)`` for every accepted STATUS datagram (``None`` removes it)."""
        self._status_callback = callback

    @property
    def counters(self) -> dict[str, int]:
        """All counters (see the module docstring); a fresh dict on each access."""
        out = dict(self._counters)
        t = self._tracker.counters
        out["samples_accepted"] = t["accepted"]
        for name in TRACKER_REJECTIONS + _TRACKER_INFO:
            out[name] = t[name]
        out["datagrams_rejected"] = sum(out[name] for name in DRIVER_REJECTIONS)
        out["sessions_started"] = self._endpoint.sessions_started
        return out

    @property
    def has_session(self) -> bool:
        """A SESSION answered one of this driver's HELLOs (commands can be sent)."""
        return self._endpoint.has_session

    @property
    def pending_hello_nonce(self) -> bytes | None:
        """Nonce of the last HELLO not answered yet (``None`` when none is pending)."""
        return self._endpoint.pending_nonce

    def unaccounted(self) -> int:
        """``datagrams_received`` minus the sum of all outcome counters; 0 unless there is a bug."""
        c = self.counters
        return c["datagrams_received"] - (
            c["samples_accepted"]
            + c["status_received"]
            + c["session_received"]
            + c["dropped_wrong_source"]
            + c["datagrams_rejected"]
        )

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Bind the socket (non-blocking) and, if configured, say HELLO.

        Raises
        ------
        DriverError
            The socket cannot be created or bound.
        """
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self._rcvbuf:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(self._rcvbuf))
            sock.bind(self._local_request)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise DriverError(f"cannot bind UDP {self._local_request[0]}:{self._local_request[1]}: {exc}") from exc
        self._stamped = False
        if self._kernel_timestamps:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamped = True
            except OSError:
                pass
        self.last_socket_delay_ns = 0
        self._sock = sock
        self._reset_counters()
        if self._send_hello:
            self.hello()

    def close(self) -> None:
        """Send one last zero-torque, motor-disabled command (best effort, needs the session) and
        close the socket."""
        if self._sock is None:
            return
        last = self._tracker.last_sequence
        try:
            if self._endpoint.has_session:
                self.write(0.0, False, last if last is not None else 0)
        finally:
            self._sock.close()
            self._sock = None

    def _require_open(self) -> socket.socket:
        if self._sock is None:
            raise DriverError("UdpRigDriver is not open (call open() first)")
        return self._sock

    # ------------------------------------------------------------------ receive path
    def handle_datagram(self, data: bytes | bytearray | memoryview, source: tuple[str, int]) -> EncoderReading | None:
        """Account for one received datagram; return a reading only for an accepted sample.

        This is the whole receive logic without the socket (the fuzz tests drive it directly).

        Parameters
        ----------
        data : bytes-like
            The datagram as received.
        source : tuple
            ``(host, port)`` it came from.

        Returns
        -------
        EncoderReading or None
            The reading of an authentic, in-sequence ENCODER_SAMPLE from the controller, else ``None``.
        """
        c = self._counters
        c["datagrams_received"] += 1
        if source[0] != self._controller[0] or source[1] != self._controller[1]:
            c["dropped_wrong_source"] += 1
            self.last_rejection = "wrong_source"
            return None
        try:
            msg = self._endpoint.open(data)
        except ProtocolError as exc:
            c["rejected_" + exc.reason.value] += 1
            self.last_rejection = exc.reason
            return None
        now_ns = self._clock_ns()
        self._last_authentic_ns = now_ns
        if type(msg) is EncoderSampleDatagram:
            reading = self._tracker.update(msg, now_ns)
            if reading is None:
                self.last_rejection = "sequence"
            else:
                self.last_reading = reading
            return reading
        if type(msg) is StatusDatagram:
            c["status_received"] += 1
            self.last_status = msg
            if self._status_callback is not None:
                self._status_callback(msg)
            return None
        assert type(msg) is SessionDatagram  # the endpoint's key table admits nothing else
        c["session_received"] += 1
        self._tracker.allow_one_repeat()  # the new session's re-sent current sample is answered again
        return None

    def _hello_due(self, now_ns: int) -> bool:
        """Automatic HELLO: no session yet, or silence longer than the session timeout."""
        if not self._send_hello or now_ns < self._next_hello_ns:
            return False
        return not self._endpoint.has_session or now_ns - self._last_authentic_ns > self._session_timeout_ns

    def poll(self) -> list[EncoderReading]:
        """Handle every datagram already waiting in the socket, without blocking."""
        sock = self._require_open()
        out = []
        buf = self._buffer
        while True:
            try:
                n, source = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # e.g. ICMP errors reported on the socket: not a datagram
                self._counters["socket_errors"] += 1
                return out
            reading = self.handle_datagram(memoryview(buf)[:n], source)
            if reading is not None:
                out.append(reading)

    def read(self, timeout_s: float) -> EncoderReading | None:
        """Wait up to ``timeout_s`` [s] for the next accepted ENCODER_SAMPLE.

        Rejected datagrams and STATUS datagrams are handled (counted, ``last_status``) while
        waiting; the first accepted sample is returned at once, later ones stay queued.

        Parameters
        ----------
        timeout_s : float
            Longest wait [s]; 0 only looks at what is already queued.

        Returns
        -------
        EncoderReading or None
            ``None`` on timeout.
        """
        sock = self._require_open()
        if not math.isfinite(timeout_s) or timeout_s < 0:
            raise ValueError(f"timeout_s must be finite and >= 0, got {timeout_s!r}")
        deadline = time.monotonic() + timeout_s
        buf = self._buffer
        stamped = self._stamped
        bufs = [buf]
        while True:
            try:
                if stamped:
                    n, ancdata, _flags, source = sock.recvmsg_into(bufs, _CMSG_SPACE)
                    now_rt = time.time_ns()
                else:
                    n, source = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                remaining = deadline - time.monotonic()
                if self._send_hello:  # nothing queued: is the session missing or silent?
                    now_ns = self._clock_ns()
                    if self._hello_due(now_ns):
                        self.hello()
                    remaining = min(remaining, max((self._next_hello_ns - now_ns) * 1e-9, 0.001))
                if remaining <= 0:
                    return None
                select.select([sock], [], [], remaining)
                continue
            except OSError:
                self._counters["socket_errors"] += 1
                if time.monotonic() >= deadline:
                    return None
                continue
            reading = self.handle_datagram(memoryview(buf)[:n], source)
            if reading is not None:
                if stamped:
                    self.last_socket_delay_ns = self._socket_delay(ancdata, now_rt)
                return reading
            if time.monotonic() >= deadline:  # a flood of rejected datagrams must not hold the caller
                return None

    @staticmethod
    def _socket_delay(ancdata, now_realtime_ns: int) -> int:
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack_from("qq", data)
                return max(now_realtime_ns - (sec * 1_000_000_000 + nsec), 0)
        return 0

    # ------------------------------------------------------------------ send path
    def _next_tx_sequence(self) -> int:
        seq = self._tx_sequence
        self._tx_sequence = wrap_uint32(seq + 1)
        return seq

    def _stamp_ns(self) -> int:
        return self._clock_ns() & 0xFFFFFFFFFFFFFFFF

    def _send(self, payload: bytes) -> bool:
        sock = self._require_open()
        try:
            sock.sendto(payload, self._controller)
        except OSError:
            self._counters["send_errors"] += 1
            return False
        return True

    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        """Send one TORQUE_COMMAND.

        Parameters
        ----------
        torque_nm : float
            Motor torque demand [N m].  NaN or infinite: zero torque with ``enable=False`` is
            sent instead and ``commands_non_finite`` is counted.
        enable : bool
            Amplifier enable.
        answers_sequence : int
            Sequence of the sample this command answers (uint32).

        Returns
        -------
        bool
            True if the datagram was handed to the kernel; False without a session
            (``commands_no_session``) or on a send error.
        """
        if isinstance(answers_sequence, bool) or not isinstance(answers_sequence, int):
            raise TypeError(f"answers_sequence must be an int, got {answers_sequence!r}")
        if not 0 <= answers_sequence <= 0xFFFFFFFF:
            raise ValueError(f"answers_sequence must be a uint32, got {answers_sequence}")
        try:
            torque = float(torque_nm)
        except (TypeError, ValueError):
            torque = math.nan
        if not math.isfinite(torque):
            self._counters["commands_non_finite"] += 1
            torque, enable = 0.0, False
        if not enable:
            torque = 0.0
        if not self._endpoint.has_session:
            self._counters["commands_no_session"] += 1
            return False
        msg = TorqueCommandDatagram(self._next_tx_sequence(), self._stamp_ns(), torque, bool(enable), answers_sequence)
        ok = self._send(self._endpoint.seal(msg))
        if ok:
            self._counters["commands_sent"] += 1
        return ok

    def hello(self) -> bool:
        """Send HELLO with a fresh nonce: the controller answers SESSION (the new session's keys),
        STATUS(HELLO_ACK) and its current sample."""
        self._next_hello_ns = self._clock_ns() + self._hello_retry_ns
        ok = self._send(self._endpoint.hello(self._next_tx_sequence(), self._stamp_ns()))
        if ok:
            self._counters["hellos_sent"] += 1
        return ok

    def reset_faults(self, clear_mask: StatusBits = StatusBits.NONE) -> bool:
        """Send RESET to clear latched faults (all of them for ``StatusBits.NONE``); False without
        a session.  The controller answers STATUS(RESET_DONE) and applies no torque until the
        next command."""
        if not self._endpoint.has_session:
            return False
        msg = ResetDatagram(self._next_tx_sequence(), self._stamp_ns(), clear_mask)
        ok = self._send(self._endpoint.seal(msg))
        if ok:
            self._counters["resets_sent"] += 1
        return ok
