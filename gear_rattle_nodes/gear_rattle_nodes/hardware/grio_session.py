"""The two ends of a GRIO session: keys, nonces and the sequence rules (no I/O, no ROS).

:class:`PcEndpoint` is the rig PC's side (used by :class:`~.udp_driver.UdpRigDriver` and the
launcher's safe stop), :class:`ControllerEndpoint` the I/O controller's (used by
:mod:`~.sim_controller`; the rig's firmware implements the same rules).  Both seal what they send
with the right key and open what they receive through :func:`~gear_rattle_nodes.protocol.decode`
with their key table, then apply the receiver rules of docs/protocol.md, section 3.2:

* PC: a SESSION datagram is taken only if it answers the pending HELLO (its nonce, single use);
  a STATUS only if its sequence is newer than the last accepted STATUS (``REPLAYED``).  Samples
  are policed by :class:`~.encoder_tracker.EncoderTracker`.
* controller: a HELLO whose nonce was seen before is ``REPLAYED``, and so is, while the session is
  live (an authentic PC datagram within ``session_idle_s``), a HELLO not newer than the session's
  last accepted PC datagram (a HELLO captured earlier and replayed cannot end a live session); a
  TORQUE_COMMAND or RESET is
  accepted only if its sequence is newer than the last accepted PC datagram of the session and at
  most :data:`~gear_rattle_nodes.protocol.SEQUENCE_WINDOW` ahead (``REPLAYED`` / ``FAR_AHEAD``,
  never adopted).  The window of a session starts at the HELLO's sequence.

Every refusal is a :class:`~gear_rattle_nodes.protocol.ProtocolError` whose reason names the
receiver's counter.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable

from ..protocol import (
    NONCE_SIZE_BYTES,
    SEQUENCE_WINDOW,
    Datagram,
    HeaderFlags,
    HelloDatagram,
    KeySchedule,
    ProtocolError,
    Reason,
    ResetDatagram,
    SessionDatagram,
    SessionKeys,
    StatusDatagram,
    TorqueCommandDatagram,
    controller_receive_keys,
    decode,
    encode,
    pc_receive_keys,
    sequence_delta,
    sequence_verdict,
)

__all__ = ["ControllerEndpoint", "PcEndpoint"]

NonceSource = Callable[[int], bytes]


class PcEndpoint:
    """The PC's side of GRIO sessions.

    Parameters
    ----------
    schedule : KeySchedule
        Keys derived from the shared key.
    nonce_source : callable
        ``nonce_source(n)`` returns ``n`` random bytes (``os.urandom``).
    """

    def __init__(self, schedule: KeySchedule, nonce_source: NonceSource = os.urandom) -> None:
        self.schedule = schedule
        self._nonce_source = nonce_source
        self.session: SessionKeys | None = None
        self.pending_nonce: bytes | None = None
        """Nonce of the last HELLO not answered yet (``None``: none pending)."""
        self.receive_keys = pc_receive_keys(schedule, None)
        self.sessions_started = 0
        self._last_status_sequence: int | None = None

    @property
    def has_session(self) -> bool:
        return self.session is not None

    def hello(self, sequence: int, stamp_ns: int) -> bytes:
        """A sealed HELLO with a fresh nonce (which becomes the pending one)."""
        nonce = self._nonce_source(NONCE_SIZE_BYTES)
        self.pending_nonce = nonce
        return encode(HelloDatagram(sequence, stamp_ns, nonce), self.schedule.hello)

    def seal(self, message: TorqueCommandDatagram | ResetDatagram) -> bytes:
        """Seal a TORQUE_COMMAND or RESET with the session key.

        Raises
        ------
        ProtocolError
            ``NO_SESSION`` before the first SESSION was taken.
        """
        if self.session is None:
            raise ProtocolError(Reason.NO_SESSION, "no session yet: HELLO not answered")
        return encode(message, self.session.pc_to_controller)

    def open(self, data: bytes | bytearray | memoryview) -> Datagram:
        """Decode and authenticate a controller datagram; a SESSION answering the pending HELLO
        switches to the new session's keys.

        Raises
        ------
        ProtocolError
            ``decode``'s reasons, ``UNSOLICITED`` (SESSION), ``REPLAYED`` (STATUS).
        """
        msg = decode(data, self.receive_keys)
        if type(msg) is StatusDatagram:
            last = self._last_status_sequence
            if last is not None and sequence_delta(msg.sequence, last) <= 0:
                raise ProtocolError(Reason.REPLAYED, f"STATUS sequence {msg.sequence} not newer than {last}")
            self._last_status_sequence = msg.sequence
        elif type(msg) is SessionDatagram:
            if self.pending_nonce is None or msg.pc_nonce != self.pending_nonce:
                raise ProtocolError(Reason.UNSOLICITED, "SESSION does not answer the pending HELLO")
            self.session = self.schedule.session(msg.pc_nonce, msg.controller_nonce)
            self.receive_keys = pc_receive_keys(self.schedule, self.session)
            self.pending_nonce = None
            self._last_status_sequence = msg.sequence
            self.sessions_started += 1
        return msg


class ControllerEndpoint:
    """The I/O controller's side of GRIO sessions (one session at a time, the newest HELLO's).

    Parameters
    ----------
    schedule : KeySchedule
        Keys derived from the shared key.
    nonce_source : callable
        ``nonce_source(n)`` returns ``n`` random bytes (``os.urandom``).
    window : int
        Largest forward step of the PC's sequence accepted (:data:`SEQUENCE_WINDOW`).
    remembered_hellos : int
        How many HELLO nonces are remembered to refuse replayed HELLOs.
    session_idle_s : float
        A session without an authentic PC datagram for this long [s] takes any fresh HELLO (a
        restarted PC starts its sequence anew).
    """

    def __init__(
        self,
        schedule: KeySchedule,
        nonce_source: NonceSource = os.urandom,
        *,
        window: int = SEQUENCE_WINDOW,
        remembered_hellos: int = 256,
        session_idle_s: float = 0.5,
    ) -> None:
        self.schedule = schedule
        self._nonce_source = nonce_source
        self.window = window
        self.session: SessionKeys | None = None
        self.receive_keys = controller_receive_keys(schedule, None)
        self.last_pc_sequence = 0
        self._seen: deque[bytes] = deque(maxlen=remembered_hellos)
        self._seen_set: set[bytes] = set()
        self.sessions_started = 0
        self._idle_ns = round(session_idle_s * 1e9)
        self._last_authentic_ns: int | None = None

    @property
    def has_session(self) -> bool:
        return self.session is not None

    def open(self, data: bytes | bytearray | memoryview, now_ns: int = 0) -> Datagram:
        """Decode and authenticate a PC datagram and apply the replay and window rules.

        A TORQUE_COMMAND or RESET that passes moves the session's last accepted sequence.

        Parameters
        ----------
        data : bytes-like
            The datagram.
        now_ns : int
            Controller clock at receipt [ns] (for the session's idle time).

        Raises
        ------
        ProtocolError
            ``decode``'s reasons, ``REPLAYED`` (sequence not newer, a HELLO nonce seen before,
            or a HELLO not newer than a live session's last PC datagram), ``FAR_AHEAD`` (more
            than ``window`` ahead).
        """
        msg = decode(data, self.receive_keys)
        if type(msg) is HelloDatagram:
            if msg.pc_nonce in self._seen_set:
                raise ProtocolError(Reason.REPLAYED, "HELLO nonce seen before")
            live = self._last_authentic_ns is not None and now_ns - self._last_authentic_ns < self._idle_ns
            if self.session is not None and live and sequence_delta(msg.sequence, self.last_pc_sequence) <= 0:
                raise ProtocolError(
                    Reason.REPLAYED, f"HELLO sequence {msg.sequence} not newer than the live session's {self.last_pc_sequence}"
                )
            if len(self._seen) == self._seen.maxlen:
                self._seen_set.discard(self._seen[0])
            self._seen.append(msg.pc_nonce)
            self._seen_set.add(msg.pc_nonce)
            self._last_authentic_ns = now_ns
            return msg
        verdict = sequence_verdict(msg.sequence, self.last_pc_sequence, self.window)
        if verdict is not None:
            raise ProtocolError(verdict, f"PC sequence {msg.sequence}, last accepted {self.last_pc_sequence}")
        self.last_pc_sequence = msg.sequence
        self._last_authentic_ns = now_ns
        return msg

    def start_session(self, hello: HelloDatagram, sequence: int, stamp_ns: int, flags: HeaderFlags) -> bytes:
        """Start the session a HELLO asks for; return the sealed SESSION datagram answering it."""
        nonce = self._nonce_source(NONCE_SIZE_BYTES)
        self.session = self.schedule.session(hello.pc_nonce, nonce)
        self.receive_keys = controller_receive_keys(self.schedule, self.session)
        self.last_pc_sequence = hello.sequence
        self.sessions_started += 1
        return encode(SessionDatagram(sequence, stamp_ns, hello.pc_nonce, nonce, flags), self.schedule.session_offer)

    def seal(self, message: Datagram) -> bytes | None:
        """Seal a sample or STATUS with the session key; ``None`` while there is no session."""
        if self.session is None:
            return None
        return encode(message, self.session.controller_to_pc)
