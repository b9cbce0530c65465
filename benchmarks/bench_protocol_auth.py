"""Cost of GRIO authentication on the 1 kHz path, and a forging run against the simulated controller.

Prints one JSON object (also written to ``--out``)::

    ./rattle exec python benchmarks/bench_protocol_auth.py [--steps 3000] [--forge-steps 1500]

* ``codec``: ``encode`` + ``decode`` of an ENCODER_SAMPLE and of a TORQUE_COMMAND per datagram [us],
  with the HMAC-SHA256-128 MAC and with a null MAC (same code path and layout, the tag not
  computed), side by side with their ratio;
* ``round_trip``: lockstep round trip (driver ``write`` -> next sample ``read``) between the
  production driver and the simulated controller (child process, fake physics), p50 / p99 [us],
  with and without the MAC, the two runs interleaved in blocks so that machine load hits both;
* ``forging``: the real simulated controller (``python -m ...sim_controller --key-file``) driven by
  the production driver while forged datagrams are sent from the driver's own address (a spoofed
  source): a wrong key, no MAC, bit flips of genuine commands, replays of genuine commands and of the
  driver's HELLOs, far-ahead sequences, another session's datagrams.  ``forged_accepted`` must be 0 and
  every sample's applied torque the genuine one.

The null MAC exists only in this script: the suite itself has no unauthenticated mode.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

from gear_rattle_nodes.hardware import UdpRigDriver
from gear_rattle_nodes.hardware.keyfile import create_key_file
from gear_rattle_nodes.protocol import (
    EncoderSampleDatagram,
    KeySchedule,
    MacKey,
    SessionKeys,
    StatusBits,
    TorqueCommandDatagram,
    controller_receive_keys,
    decode,
    encode,
    pc_receive_keys,
)

REPO = Path(__file__).resolve().parents[1]
GENUINE_TORQUE_NM = 0.25
FORGED_TORQUE_NM = 4.0


class _NullMac(MacKey):
    """A MacKey whose tag is 16 zero bytes: the v2 code path without the HMAC computation."""

    __slots__ = ()

    def __init__(self) -> None:  # no key
        pass

    def tag(self, data) -> bytes:
        return bytes(16)


class _NullSchedule(KeySchedule):
    """A KeySchedule handing out null MACs (benchmark baseline only)."""

    __slots__ = ()

    def __init__(self) -> None:
        self.hello = _NullMac()
        self.session_offer = _NullMac()

    def session(self, pc_nonce: bytes, controller_nonce: bytes) -> SessionKeys:
        return SessionKeys(_NullMac(), _NullMac())


def _schedule(kind: str) -> KeySchedule:
    return KeySchedule(bytes(range(32))) if kind == "mac" else _NullSchedule()


def _percentiles(values: list[float]) -> dict[str, float]:
    v = sorted(values)
    return {"n": len(v), "p50": v[len(v) // 2], "p99": v[min(len(v) - 1, int(0.99 * len(v)))]}


def _codec_calls(kind: str) -> dict[str, object]:
    """The four timed calls of one MAC kind (encode + decode, decode only; a sample and a command)."""
    sched = _schedule(kind)
    keys = sched.session(bytes(16), bytes(16))
    pc_table, ctl_table = pc_receive_keys(sched, keys), controller_receive_keys(sched, keys)
    sample = EncoderSampleDatagram(7, 7_000_000, 123, -456, StatusBits.MOTOR_ENABLED, 6, 0.5)
    command = TorqueCommandDatagram(9, 1, 0.5, True, 7)
    s_bytes, c_bytes = encode(sample, keys.controller_to_pc), encode(command, keys.pc_to_controller)
    return {
        "sample_encode_decode_us": lambda: decode(encode(sample, keys.controller_to_pc), pc_table),
        "command_encode_decode_us": lambda: decode(encode(command, keys.pc_to_controller), ctl_table),
        "sample_decode_us": lambda: decode(s_bytes, pc_table),
        "command_decode_us": lambda: decode(c_bytes, ctl_table),
    }


def bench_codec(n: int = 5000, repeats: int = 20) -> dict:
    """Per call [us]: the best of ``repeats`` runs of ``n`` calls, the two kinds interleaved run by
    run so that the machine's load falls on both alike."""
    calls = {kind: _codec_calls(kind) for kind in ("mac", "null")}
    best = {kind: dict.fromkeys(calls[kind], float("inf")) for kind in calls}
    for _ in range(repeats):
        for kind, fns in calls.items():
            for name, fn in fns.items():
                best[kind][name] = min(best[kind][name], timeit.timeit(fn, number=n) / n * 1e6)
    out: dict = dict(best)
    out["ratio_mac_over_null"] = {k: best["mac"][k] / best["null"][k] for k in best["mac"]}
    out["mac_cost_us"] = {k: best["mac"][k] - best["null"][k] for k in best["mac"]}
    return out


# ------------------------------------------------------------------------------- round trip


class _FakePhysics:
    def __init__(self) -> None:
        self.k = 0

    def _reading(self):
        from types import SimpleNamespace

        return SimpleNamespace(time_s=self.k * 1e-3, counts_drive=self.k, counts_driven=-self.k,
                               hardware_stamp_ns=self.k * 1_000_000)

    def reset(self):
        self.k = 0
        return self._reading()

    def step(self, torque_nm: float):
        self.k += 1
        return self._reading()


def serve(port: int, peer_port: int, kind: str) -> int:
    """Child: the simulated controller in lockstep with fake physics and the given MAC kind."""
    from gear_rattle_analysis.params import RigConfig
    from gear_rattle_nodes.hardware.sim_controller import SimController, SimControllerConfig

    settings = SimControllerConfig(listen=("127.0.0.1", port), peer=("127.0.0.1", peer_port), status_period_s=0.0)
    ctl = SimController(RigConfig(), settings, physics=_FakePhysics(), key_schedule=_schedule(kind))
    ctl.install_signal_handlers()
    try:
        ctl.run()
    finally:
        ctl.shutdown()
    return 0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _open_pair(kind: str) -> tuple[subprocess.Popen, UdpRigDriver]:
    port = _free_port()
    drv = UdpRigDriver("127.0.0.1", port, "127.0.0.1", 0, 40000, key_schedule=_schedule(kind))
    drv.open()
    proc = subprocess.Popen([sys.executable, __file__, "--serve", str(port), str(drv.local_address[1]), kind],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return proc, drv


def bench_round_trip(steps: int, block: int = 250) -> dict:
    pairs = {kind: _open_pair(kind) for kind in ("mac", "null")}
    times: dict[str, list[float]] = {"mac": [], "null": []}
    try:
        last = {}
        for kind, (_, drv) in pairs.items():
            r = drv.read(60.0)
            if r is None:
                raise RuntimeError(f"no first sample from the {kind} controller")
            last[kind] = r
        done = 0
        while done < steps:  # blocks alternate: load spikes fall on both
            for kind, (_, drv) in pairs.items():
                r = last[kind]
                for _ in range(block):
                    t0 = time.perf_counter_ns()
                    drv.write(0.0, True, r.sequence)
                    r = drv.read(5.0)
                    times[kind].append((time.perf_counter_ns() - t0) / 1e3)
                    if r is None:
                        raise RuntimeError("lockstep reply missing")
                last[kind] = r
            done += block
    finally:
        for proc, drv in pairs.values():
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=20)
            drv.close()
    out = {kind: _percentiles(v[50:]) for kind, v in times.items()}
    out["ratio_mac_over_null"] = {q: out["mac"][q] / out["null"][q] for q in ("p50", "p99")}
    return out


# ------------------------------------------------------------------------------- forging


def _forgeries(rng: random.Random, genuine: list[bytes], hello: bytes, tx_sequence: int) -> list[bytes]:
    alien = KeySchedule(bytes(range(50, 82)))
    alien_keys = alien.session(bytes(16), bytes(16))
    other_session = KeySchedule(bytes(range(32))).session(bytes(16), bytes(16))  # the real key, another session
    big = TorqueCommandDatagram((tx_sequence + 1) & 0xFFFFFFFF, 0, FORGED_TORQUE_NM, True, 0)
    far = TorqueCommandDatagram((tx_sequence + 100_000) & 0xFFFFFFFF, 0, FORGED_TORQUE_NM, True, 0)
    out = [
        encode(big, alien_keys.pc_to_controller),
        encode(far, alien_keys.pc_to_controller),
        encode(big, other_session.pc_to_controller),
        encode(big, other_session.pc_to_controller)[:-16] + bytes(16),
        hello,  # a replayed HELLO (answered: nonce seen; or lost: older than the live session)
    ]
    if genuine:
        g = bytearray(rng.choice(genuine[-50:]))
        g[20 + rng.randrange(8)] ^= 1 << rng.randrange(8)  # flip a torque bit of a genuine command
        out.append(bytes(g))
        out.append(rng.choice(genuine[-50:]))  # replay
    return out


def bench_forging(steps: int) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-grio-"))
    key = create_key_file(tmp / "grio.key")
    port = _free_port()
    drv = UdpRigDriver("127.0.0.1", port, "127.0.0.1", 0, 40000, str(key))
    sent: list[bytes] = []
    send = drv._send

    def recording_send(payload: bytes) -> bool:  # keep the genuine datagrams for the replays
        sent.append(payload)
        return send(payload)

    drv._send = recording_send
    drv.open()
    rig = str(REPO / "rigs" / "seed_rig.yaml")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gear_rattle_nodes.hardware.sim_controller", "--rig", rig, "--listen",
         f"127.0.0.1:{port}", "--peer", f"127.0.0.1:{drv.local_address[1]}", "--key-file", str(key),
         "--clock-mode", "lockstep", "--status-period-s", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    rng = random.Random(1)
    forged = genuine_commands = 0
    torques: set[float] = set()
    try:
        r = drv.read(60.0)
        if r is None:
            raise RuntimeError("no first sample from sim_controller")
        hellos = [d for d in sent if d[5] == 4]  # every HELLO of the driver: answered, or lost while the controller started
        for _ in range(steps):
            drv.write(GENUINE_TORQUE_NM, True, r.sequence)
            genuine_commands += 1
            commands = [d for d in sent[-60:] if d[5] == 2]  # genuine TORQUE_COMMANDs, for flips and replays
            for data in _forgeries(rng, commands, rng.choice(hellos), drv._tx_sequence):
                drv._sock.sendto(data, drv.controller_address)  # from the PC's own address: spoofed
                forged += 1
            r = drv.read(5.0)
            if r is None:
                raise RuntimeError("lockstep reply missing")
            torques.add(r.applied_torque_nm)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=20)
        summary = json.loads(out.strip().splitlines()[-1])
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        drv.close()
        key.unlink()
        tmp.rmdir()
    refused = sum(summary[k] for k in ("commands_unauthenticated", "commands_replayed", "commands_far_ahead"))
    return {
        "steps": steps,
        "forged_sent": forged,
        "forged_accepted": summary["commands_accepted"] - genuine_commands,
        "forged_refused_by_controller": refused,
        "controller_counters": {k: summary[k] for k in (
            "commands_accepted", "commands_unauthenticated", "commands_replayed", "commands_far_ahead",
            "commands_stale", "commands_malformed", "hellos")},
        "applied_torques_seen_nm": sorted(torques),
        "pc_sessions": drv.counters["sessions_started"],
    }


def main() -> int:
    if len(sys.argv) == 5 and sys.argv[1] == "--serve":
        return serve(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="round trips per MAC kind")
    ap.add_argument("--forge-steps", type=int, default=1500, help="lockstep steps of the forging run")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    result = {"cpus": os.cpu_count(), "loadavg_1min_at_start": os.getloadavg()[0], "codec": bench_codec()}
    result["round_trip_us"] = bench_round_trip(args.steps)
    result.update(forging=bench_forging(args.forge_steps), loadavg_1min_at_end=os.getloadavg()[0])
    print(json.dumps(result, indent=2))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
