"""Fuzzing the UDP driver's receive path with seeded random and mutated datagrams.

Each generated datagram comes with the one outcome counter it must land in (or the set of
protocol rejections a random corruption may cause).  Only fresh, authentic ENCODER_SAMPLEs of the
session from the controller's address may come back as readings; they carry a marker in the hardware stamp
(``stamp % 1000 == 777``) and counts derived from their sequence, so a reading made from anything
else would be caught.  The counters must add up after every datagram.

* 100,000 datagrams straight through ``UdpRigDriver.handle_datagram``;
* 3,000 datagrams through a real loopback socket (``read``), from the controller's socket and from
  wrong-source sockets (another port on 127.0.0.1, and 127.0.0.2).
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time

from grio_support import OTHER_SCHEDULE, SCHEDULE, answer_hello

from gear_rattle_nodes.hardware import DRIVER_REJECTIONS, UdpRigDriver
from gear_rattle_nodes.protocol import (
    EncoderSampleDatagram,
    HelloDatagram,
    ResetDatagram,
    SessionDatagram,
    SessionKeys,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    encode,
    wrap_int32,
    wrap_uint32,
)

OUTCOMES = ("samples_accepted", "status_received", "session_received", "dropped_wrong_source", *DRIVER_REJECTIONS)
PROTOCOL_REJECTIONS = frozenset(
    f"rejected_{r}" for r in ("short", "long", "bad_magic", "bad_version", "bad_type", "bad_mac", "wrong_direction")
)
NEVER_AT_A_PC_IN_SESSION = frozenset({"rejected_bad_field", "rejected_no_session"})  # PC messages only / no session
CONTROLLER = ("127.0.0.1", 40001)
MARKER = 777
COUNTS0_DRIVE = 2**31 - 300_000  # both counters wrap during the run
COUNTS0_DRIVEN = -(2**31) + 200_000
SEQ0 = 2**32 - 20_000  # the sequence wraps during the run


class Fuzzer:
    """Seeded generator of (datagram, source, expected outcome(s), expected reading) for a driver
    in the session ``keys``."""

    def __init__(self, seed: int, keys: SessionKeys) -> None:
        self.rng = random.Random(seed)
        self.key = keys.controller_to_pc
        self.next_k = 0  # unwrapped index of the next fresh sample (sequence SEQ0 + k)
        self.sent_valid: list[bytes] = []  # accepted samples (for duplicates / stale replays)
        self._fresh: dict[int, bytes] = {}
        r = self.rng
        self.status_sequence = 1000
        self.statuses = [self._status(e) for e in (*StatusEvent, 200) for _ in range(8)]
        self.commands = [
            encode(TorqueCommandDatagram(r.getrandbits(32), r.getrandbits(64), r.uniform(-5, 5), True, 3), keys.pc_to_controller)
            for _ in range(50)
        ]
        alien = OTHER_SCHEDULE.session(bytes(16), bytes(16)).controller_to_pc
        self.forged = [  # valid datagrams sealed with a key the rig does not share, or with none
            encode(EncoderSampleDatagram(wrap_uint32(SEQ0 + 10**6), MARKER, 1, 2), alien),
            encode(StatusDatagram(2**31, 0, StatusBits.CONTROLLER_FAULT, StatusEvent.FAULT), alien),
            encode(SessionDatagram(0, 0, bytes(16), bytes(16)), OTHER_SCHEDULE.session_offer),
        ]

    def _status(self, event) -> bytes:
        self.status_sequence += 1
        r = self.rng
        return encode(StatusDatagram(self.status_sequence, r.getrandbits(64), StatusBits(r.getrandbits(7)), event), self.key)

    def reseal(self, data: bytes | bytearray) -> bytes:
        body = bytes(data[:-16])
        return body + self.key.tag(body)

    def fresh(self, k: int) -> bytes:
        data = self._fresh.get(k)
        if data is None:
            if len(self._fresh) > 64:
                self._fresh.clear()
            data = self._fresh[k] = self._encode_fresh(k)
        return data

    def _encode_fresh(self, k: int) -> bytes:
        return encode(
            EncoderSampleDatagram(
                sequence=wrap_uint32(SEQ0 + k),
                hardware_stamp_ns=k * 1000 + MARKER,
                counts_drive=wrap_int32(COUNTS0_DRIVE + 97 * k),
                counts_driven=wrap_int32(COUNTS0_DRIVEN - 61 * k),
                status=StatusBits.MOTOR_ENABLED,
                command_answers_sequence=wrap_uint32(SEQ0 + k - 1),
                applied_torque_nm=0.5,
            ),
            self.key,
        )

    def any_valid(self) -> bytes:
        r = self.rng
        kind = r.randrange(3)
        if kind == 0:
            return self.fresh(self.next_k + r.randrange(3))
        if kind == 1:
            return r.choice(self.statuses)
        return r.choice(self.commands)

    def next(self) -> tuple[bytes, tuple[str, int], frozenset[str], int | None]:
        """One datagram; the last item is the k of the reading it must produce (else None)."""
        r = self.rng
        x = r.random()
        if x < 0.30 or not self.sent_valid:  # fresh valid sample, sometimes after a gap
            self.next_k += 1 if r.random() < 0.9 else r.randrange(2, 6)
            k = self.next_k
            self.next_k += 1
            data = self.fresh(k)
            self.sent_valid.append(data)
            if len(self.sent_valid) > 200:
                del self.sent_valid[:100]
            return data, CONTROLLER, frozenset({"samples_accepted"}), k
        if x < 0.45:  # 1..8 random bit flips of a valid datagram
            original = self.any_valid()
            data = bytearray(original)
            for _ in range(r.randrange(1, 9)):
                data[r.randrange(len(data))] ^= 1 << r.randrange(8)
            if data == original:  # flips cancelled out: flip one more
                data[r.randrange(len(data))] ^= 1 << r.randrange(8)
            return bytes(data), CONTROLLER, PROTOCOL_REJECTIONS, None
        if x < 0.52:  # truncation
            data = self.any_valid()
            return data[: r.randrange(len(data))], CONTROLLER, frozenset({"rejected_short"}), None
        if x < 0.58:  # extension
            data = self.any_valid() + r.randbytes(r.randrange(1, 200))
            return data, CONTROLLER, frozenset({"rejected_long"}), None
        if x < 0.64:  # random bytes of a random length
            return r.randbytes(r.randrange(0, 80)), CONTROLLER, PROTOCOL_REJECTIONS, None
        if x < 0.68:  # random burst overwrite inside a valid datagram
            data = bytearray(self.any_valid())
            i = r.randrange(len(data))
            for j in range(i, min(len(data), i + r.randrange(1, 9))):
                data[j] ^= r.randrange(1, 256)  # non-zero: every byte of the burst changes
            return bytes(data), CONTROLLER, PROTOCOL_REJECTIONS, None
        if x < 0.74:  # a valid next sample from a wrong source (address or port)
            data = self.fresh(self.next_k)
            src = ("127.0.0.2", CONTROLLER[1]) if r.random() < 0.5 else (CONTROLLER[0], CONTROLLER[1] + 1)
            return data, src, frozenset({"dropped_wrong_source"}), None
        if x < 0.80:  # replay of an accepted sample (duplicate or stale)
            data = r.choice(self.sent_valid[-100:])
            return data, CONTROLLER, frozenset({"rejected_duplicate", "rejected_stale"}), None
        if x < 0.82:  # an authentic sample far ahead of the stream (never adopted)
            data = self._encode_fresh(self.next_k + r.randrange(1001, 2**30))
            return data, CONTROLLER, frozenset({"rejected_far_ahead"}), None
        if x < 0.85:  # authentic but NaN / inf in a float field
            data = bytearray(self.fresh(self.next_k))
            data[36:44] = struct.pack(">d", r.choice((math.nan, math.inf, -math.inf)))
            return self.reseal(data), CONTROLLER, frozenset({"rejected_non_finite"}), None
        if x < 0.88:  # sealed, unknown version or type
            data = bytearray(self.fresh(self.next_k))
            if r.random() < 0.5:
                data[4] = r.choice([v for v in range(256) if v != 2])
                return self.reseal(data), CONTROLLER, frozenset({"rejected_bad_version"}), None
            data[5] = r.choice((0, *range(7, 256)))
            return self.reseal(data), CONTROLLER, frozenset({"rejected_bad_type"}), None
        if x < 0.90:  # forged: another key, or no MAC at all
            if r.random() < 0.5:
                return r.choice(self.forged), CONTROLLER, frozenset({"rejected_bad_mac"}), None
            data = self.fresh(self.next_k)
            return data[:-16] + r.choice((bytes(16), r.randbytes(16))), CONTROLLER, frozenset({"rejected_bad_mac"}), None
        if x < 0.92:  # PC -> controller messages sent to the PC
            msg = r.choice((TorqueCommandDatagram(1, 2, 0.5, True, 3), HelloDatagram(4, 5), ResetDatagram(7, 8)))
            return encode(msg, self.key), CONTROLLER, frozenset({"rejected_wrong_direction"}), None
        if x < 0.93:  # a SESSION that answers no pending HELLO
            data = encode(SessionDatagram(0, 0, r.randbytes(16), r.randbytes(16)), SCHEDULE.session_offer)
            return data, CONTROLLER, frozenset({"rejected_unsolicited"}), None
        if x < 0.95:  # a replayed STATUS
            return r.choice(self.statuses), CONTROLLER, frozenset({"rejected_replayed"}), None
        return self._status(StatusEvent.PERIODIC), CONTROLLER, frozenset({"status_received"}), None


def _outcomes(drv: UdpRigDriver) -> dict[str, int]:
    c = drv.counters
    return {name: c[name] for name in OUTCOMES}


def _check_reading(reading, k: int) -> None:
    assert reading.hardware_stamp_ns == k * 1000 + MARKER
    assert reading.sequence == wrap_uint32(SEQ0 + k)


def test_fuzz_handle_datagram_100k():
    drv = UdpRigDriver(*CONTROLLER, "127.0.0.1", 0, 40000, key_schedule=SCHEDULE, send_hello=False)
    drv.open()
    drv.hello()
    fz = Fuzzer(seed=20260, keys=answer_hello(drv, CONTROLLER))
    drv.close()  # handle_datagram needs no socket
    before = _outcomes(drv)
    first_k = None
    first_counts = None
    n = 100_000
    for i in range(n):
        data, source, allowed, k = fz.next()
        reading = drv.handle_datagram(data, source)
        after = _outcomes(drv)
        changed = {name for name in OUTCOMES if after[name] != before[name]}
        assert len(changed) == 1 and after[next(iter(changed))] == before[next(iter(changed))] + 1, (i, changed)
        assert changed <= allowed, (i, changed, allowed, data.hex())
        if k is None:
            assert reading is None, (i, data.hex())
        else:
            assert reading is not None, i
            _check_reading(reading, k)
            if first_k is None:
                first_k, first_counts = k, (reading.counts_drive, reading.counts_driven)
            assert reading.counts_drive - first_counts[0] == 97 * (k - first_k)  # unwrapped exactly
            assert reading.counts_driven - first_counts[1] == -61 * (k - first_k)
        before = after
    c = drv.counters
    assert c["datagrams_received"] == n + 1 and drv.unaccounted() == 0  # + the SESSION
    assert c["resyncs"] == 0 and c["sessions_started"] == 1
    # Every class was exercised, and the counters wrapped both ways.
    for name in OUTCOMES:
        if name not in NEVER_AT_A_PC_IN_SESSION and name != "session_received":
            assert c[name] > 100, name
    assert c["sequence_gaps"] > 100 and c["samples_missing"] >= c["sequence_gaps"]
    last = drv.last_reading
    assert last.raw_counts_drive < 0 < last.counts_drive - first_counts[0]  # drive counter wrapped
    assert last.sequence < SEQ0  # sequence wrapped


def test_fuzz_over_loopback_socket_3000():
    ctl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctl.bind(("127.0.0.1", 0))
    wrong = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wrong.bind(("127.0.0.1", 0))  # right host, wrong port
    wrong_host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wrong_host.bind(("127.0.0.2", 0))  # wrong host (Linux routes all of 127/8 to loopback)
    except OSError:  # pragma: no cover - then the wrong-port socket stands in
        wrong_host.close()
        wrong_host = wrong
    drv = UdpRigDriver(
        "127.0.0.1", ctl.getsockname()[1], "127.0.0.1", 0, 40000, key_schedule=SCHEDULE, send_hello=False
    )
    drv.open()
    drv.hello()
    fz = Fuzzer(seed=7, keys=answer_hello(drv, ctl.getsockname()))
    sent = drv.counters["datagrams_received"]  # the SESSION
    expected: list[int] = []
    got = []
    t0 = time.monotonic()
    try:
        for _batch in range(60):
            for j in range(50):
                if j == 49:  # end each batch with a fresh sample so read() returns promptly
                    fz.next_k += 1
                    k = fz.next_k
                    fz.next_k += 1
                    data, source, k_expected = fz.fresh(k), CONTROLLER, k
                    fz.sent_valid.append(data)
                else:
                    data, source, _allowed, k_expected = fz.next()
                sock = ctl if source == CONTROLLER else wrong_host if source[0] != CONTROLLER[0] else wrong
                sock.sendto(data, drv.local_address)
                sent += 1
                if k_expected is not None and source == CONTROLLER:
                    expected.append(k_expected)
            deadline = time.monotonic() + 5.0
            while drv.counters["datagrams_received"] < sent and time.monotonic() < deadline:
                r = drv.read(0.2)
                if r is not None:
                    got.append(r)
        assert drv.counters["datagrams_received"] == sent == 3001
        while (r := drv.read(0.0)) is not None:  # pragma: no cover - nothing may be left
            got.append(r)
        assert [r.hardware_stamp_ns for r in got] == [k * 1000 + MARKER for k in expected]
        c = drv.counters
        assert drv.unaccounted() == 0
        assert c["dropped_wrong_source"] > 50
        assert c["samples_accepted"] == len(expected)
        assert time.monotonic() - t0 < 30
    finally:
        drv.close()
        ctl.close()
        wrong.close()
        wrong_host.close()
