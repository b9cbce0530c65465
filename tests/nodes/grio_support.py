"""Helpers of the GRIO tests: a test key, key files, and the controller's side of a session."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from gear_rattle_nodes.hardware.grio_session import ControllerEndpoint
from gear_rattle_nodes.protocol import (
    HeaderFlags,
    HelloDatagram,
    KeySchedule,
    SessionDatagram,
    SessionKeys,
    decode,
    encode,
    pc_receive_keys,
)

TEST_KEY = bytes(range(32))
SCHEDULE = KeySchedule(TEST_KEY)
OTHER_SCHEDULE = KeySchedule(bytes(range(100, 132)))  # a key the rig does not share


def write_key_file(directory: Path, key: bytes = TEST_KEY, mode: int = 0o600, name: str = "grio.key") -> Path:
    """A key file holding ``key`` in hex, with permissions ``mode``."""
    path = directory / name
    path.write_text(key.hex() + "\n")
    os.chmod(path, mode)
    return path


def answer_hello(drv, source: tuple[str, int], controller_nonce: bytes = b"\x11" * 16) -> SessionKeys:
    """Feed the driver (``handle_datagram``) the SESSION answering its pending HELLO; the keys."""
    nonce = drv.pending_hello_nonce
    assert nonce is not None, "the driver has no HELLO pending"
    drv.handle_datagram(encode(SessionDatagram(0, 0, nonce, controller_nonce), SCHEDULE.session_offer), source)
    assert drv.has_session
    return SCHEDULE.session(nonce, controller_nonce)


class FakeController:
    """A controller socket on loopback that speaks the session part of GRIO with the test key.

    :meth:`accept_hello` takes the driver's HELLO and answers SESSION; :meth:`send` seals samples
    and STATUS with the session key; :meth:`recv` opens what the PC sent (commands, RESET, HELLO).
    """

    def __init__(self, schedule: KeySchedule = SCHEDULE) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.endpoint = ControllerEndpoint(schedule)
        self.peer: tuple[str, int] | None = None
        self._status_sequence = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def accept_hello(self) -> HelloDatagram:
        data, self.peer = self.sock.recvfrom(2048)
        hello = self.endpoint.open(data)
        assert isinstance(hello, HelloDatagram)
        self.sock.sendto(self.endpoint.start_session(hello, self._status_sequence, 0, HeaderFlags.NONE), self.peer)
        self._status_sequence += 1
        return hello

    def recv(self):
        """The next PC datagram, authenticated and sequence-checked by the controller's rules."""
        return self.endpoint.open(self.sock.recv(2048))

    def recv_raw(self) -> bytes:
        return self.sock.recv(2048)

    def seal(self, msg) -> bytes:
        return self.endpoint.seal(msg)

    def send(self, msg, to: tuple[str, int] | None = None) -> None:
        self.sock.sendto(self.seal(msg), to or self.peer)

    def send_raw(self, data: bytes, to: tuple[str, int] | None = None) -> None:
        self.sock.sendto(data, to or self.peer)

    def close(self) -> None:
        self.sock.close()


def open_as_pc(data: bytes, keys: SessionKeys):
    """Decode a controller datagram as the PC of the session ``keys`` would."""
    return decode(data, pc_receive_keys(SCHEDULE, keys))
