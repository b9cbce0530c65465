#!/usr/bin/env python3
"""Throughput of the discrepancy analysis on one hour of 1 kHz two-shaft data from a bag.

Simulates a sweep on the simulated rig (default 36 runs of 100 s: 20 s baseline, 2 s ramp, 78 s
forcing = 1 hour), writes it as a bag of the suite's own topics (``/encoder/sample``
EncoderSample and ``/servo/setpoint`` ForcingSetpoint, both at 1 kHz, as the node suite records
them), then times ``rattle analyse`` on the bag end to end, and separately the bag decoding
(``inputs.runs_from_bag``) with the reader's one-pass flat decoder and, side by side, with the
field-by-field decoder (``bag.reader.FLAT_DECODING = False``: each topic read on its own), and
prints samples per second, the share spent decoding, what is left for the analysis proper, and
the peak resident memory during the analysis (Linux ``VmHWM`` after resetting it).

    .venv/bin/python benchmarks/bench_analysis_throughput.py [--runs 36] [--run-s 100] [--keep DIR]
    .venv/bin/python benchmarks/bench_analysis_throughput.py --bag DIR/hour   # a bag --keep left

Needs no ROS (the bag is written with the suite's own writer and rosbags' CDR serialiser).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ENCODER = "gear_rattle_msgs/msg/EncoderSample"
SETPOINT = "gear_rattle_msgs/msg/ForcingSetpoint"


def _registry(tmp: Path):
    """The gear_rattle_msgs types for the writer (same set-up as benchmarks/bench_bag_decode.py)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_bag_decode import _registry as registry

    return registry(tmp)


def write_bag(bag: Path, n_runs: int, run_s: float, tmp: Path) -> int:
    """Simulate the sweep and write it; returns the number of encoder samples."""
    from gear_rattle_analysis.bag.writer import BagWriter
    from gear_rattle_analysis.motion import RunSchedule
    from gear_rattle_analysis.params import RigConfig
    from gear_rattle_analysis.rig_sim import simulate_run

    reg = _registry(tmp)
    reg.ensure(ENCODER)
    reg.ensure(SETPOINT)
    ts = reg.typestore
    enc_t, sp_t = ts.types[ENCODER], ts.types[SETPOINT]
    header_t, time_t = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    cfg = RigConfig()
    eps_levels = np.linspace(0.40, 0.46, 6)
    phases = np.linspace(0.0, 2 * np.pi, 6, endpoint=False)
    w = BagWriter(bag, registry=reg, fsync=False)
    w.open()
    c_enc = w.add_topic("/encoder/sample", ENCODER)
    c_sp = w.add_topic("/servo/setpoint", SETPOINT)
    t_offset = 0.0
    n_samples = 0
    seq = 0
    for k in range(n_runs):
        eps = float(eps_levels[k % eps_levels.size])
        phi = float(phases[(k // eps_levels.size) % phases.size])
        base_s, ramp_s = 20.0, 2.0
        sched = RunSchedule(eps, phi, 1.0, base_s, ramp_s, run_s - base_s - ramp_s, f"run{k:02d}")
        rec = simulate_run(cfg, sched, seed=k)
        sp = sched.setpoint(rec.time_s)
        for i in range(rec.time_s.size):
            t = t_offset + float(rec.time_s[i])
            sec, nsec = int(t), int(round((t - int(t)) * 1e9)) % 10**9
            stamp = time_t(sec=sec, nanosec=nsec)
            enc = enc_t(header=header_t(stamp=stamp, frame_id="sim"), hardware_stamp_ns=int(t * 1e9), sequence=seq % 2**32,
                        counts_drive=int(rec.counts_drive[i]), counts_driven=int(rec.counts_driven[i]),
                        counts_per_rev=cfg.rig.encoder_counts_per_rev, drive_angle_rad=float(rec.drive_angle_rad[i]),
                        driven_angle_rad=float(rec.driven_angle_rad[i]))
            spm = sp_t(header=header_t(stamp=stamp, frame_id=""), drive_angle_rad=float(sp.angle_rad[i]),
                       drive_velocity_rad_per_s=float(sp.velocity_rad_per_s[i]),
                       drive_acceleration_rad_per_s2=float(sp.acceleration_rad_per_s2[i]), eps_rad=eps,
                       phase_rad=phi, rotation_hz=1.0, segment=int(sp.segment[i]), run_id=sched.run_id,
                       segment_time_s=0.0)
            log = int(t * 1e9)
            w.write(c_enc, log, reg.serialize(enc, ENCODER))
            w.write(c_sp, log, reg.serialize(spm, SETPOINT))
            seq += 1
        n_samples += rec.time_s.size
        t_offset += run_s + 1.0
        print(f"  wrote run {k + 1}/{n_runs}", file=sys.stderr, end="\r")
    w.close()
    print(file=sys.stderr)
    return n_samples


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS mark of this process (Linux: ``echo 5 > /proc/self/clear_refs``)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_kb() -> int | None:
    """``VmHWM`` of ``/proc/self/status`` (kB): the peak resident set since start or the last reset."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=36)
    ap.add_argument("--run-s", type=float, default=100.0)
    ap.add_argument("--keep", default=None, help="keep the bag and report in this directory")
    ap.add_argument("--bag", default=None, help="time this bag (one --keep left) instead of writing one")
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from gear_rattle_analysis import cli, inputs
    from gear_rattle_analysis.bag import reader as bag_reader

    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_throughput_"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        if args.bag:
            bag = Path(args.bag)
            n = bag_reader.BagReader(bag).topics["/encoder/sample"].message_count
            print(f"bag {bag}: {n} encoder samples ({n / 1000 / 3600:.2f} h at 1 kHz)")
        else:
            bag = tmp / "hour"
            t0 = time.perf_counter()
            n = write_bag(bag, args.runs, args.run_s, tmp)
            print(f"simulated and wrote {n} samples ({n / 1000 / 3600:.2f} h at 1 kHz) in "
                  f"{time.perf_counter() - t0:.1f} s")
        inputs.runs_from_bag(bag)  # the compiled walks are cached on disk: load them before timing
        decode_s = {}
        with threadpool_limits(limits=1, user_api="blas"):
            for flat in (False, True):
                bag_reader.FLAT_DECODING = flat
                t0 = time.perf_counter()
                data = inputs.runs_from_bag(bag)
                decode_s[flat] = time.perf_counter() - t0
                del data
        t_decode = decode_s[True]
        peak_reset = _reset_peak_rss()
        t0 = time.perf_counter()
        rc = cli.main(["analyse", str(bag), "--out", str(tmp / "report"), "--quiet"])
        t_total = time.perf_counter() - t0
        if rc:
            return rc
        peak_kb = _peak_rss_kb()
        print(f"\nbag decoding (runs_from_bag), field by field: {decode_s[False]:7.2f} s  "
              f"{n / decode_s[False]:12.0f} samples/s")
        print(f"bag decoding (runs_from_bag), one-pass flat: {t_decode:7.2f} s  {n / t_decode:12.0f} samples/s  "
              f"({decode_s[False] / t_decode:.1f} x)")
        print(f"analyse end to end (flat decoder):           {t_total:7.2f} s  {n / t_total:12.0f} samples/s")
        print(f"share spent decoding the bag:                {t_decode / t_total:.1%}")
        print(f"left for the analysis proper:                {t_total - t_decode:7.2f} s  "
              f"{n / max(t_total - t_decode, 1e-9):12.0f} samples/s")
        if peak_kb is not None:
            what = "during the analysis" if peak_reset else "of the whole process (peak reset unavailable)"
            print(f"peak resident memory {what}: {peak_kb / 1024:.0f} MiB")
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
