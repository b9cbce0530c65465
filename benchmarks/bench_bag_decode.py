"""Benchmark of the bag tools: write, vectorised topic decoding vs rosbags, recover.

Usage: ``./rattle exec python benchmarks/bench_bag_decode.py [--samples 60000]``

Writes a bag of EncoderSample at 1 kHz (default 60 s = 60,000 samples, one forced run of the
seed protocol) with a short String topic beside it, then times

- ``BagWriter.write`` (CDR bytes in, MCAP chunks out, 0.5 s chunks, zstd),
- opening the bag with ``BagReader`` (the indexed fast path),
- ``BagReader.topic_arrays`` vectorised (all fields as numpy arrays), with the one-pass flat
  decoder and with the field-by-field one (``bag.reader.FLAT_DECODING = False``),
- the same message by message with rosbags' typestore (``vectorized=False``),
- rosbags' own ``AnyReader`` + ``deserialize`` loop reading one field,
- ``bag recover`` of the file cut in the middle of its last chunk.

Needs no ROS. Prints one line per step (seconds and messages per second).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
try:
    import gear_rattle_analysis.bag  # noqa: F401
except ImportError:
    sys.path.insert(0, str(REPO / "gear_rattle_nodes"))
    for _m in [m for m in sys.modules if m.split(".")[0] == "gear_rattle_nodes"]:
        del sys.modules[_m]

from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402
from gear_rattle_analysis.bag.recover import recover_bag  # noqa: E402
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry  # noqa: E402

ENCODER = "gear_rattle_msgs/msg/EncoderSample"


def _registry(tmp: Path) -> TypeRegistry:
    prefix = tmp / "prefix"
    dst = prefix / "share" / "gear_rattle_msgs" / "msg"
    dst.mkdir(parents=True)
    for f in (REPO / "gear_rattle_msgs" / "msg").glob("*.msg"):
        shutil.copy(f, dst / f.name)
    env = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return TypeRegistry(prefixes=[prefix, *env])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    Parameters
    ----------
    argv : list of str, optional
        ``--samples N``.

    Returns
    -------
    int
        0.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=60_000)
    n = ap.parse_args(argv).samples
    tmp = Path(tempfile.mkdtemp(prefix="bench_bag_"))
    try:
        reg = _registry(tmp)
        ts = reg.typestore
        reg.ensure(ENCODER)
        Enc, Header, Time = ts.types[ENCODER], ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
        datas = [
            reg.serialize(
                Enc(
                    header=Header(stamp=Time(sec=i // 1000, nanosec=(i % 1000) * 10**6), frame_id="sim"),
                    hardware_stamp_ns=i * 10**6,
                    sequence=i,
                    counts_drive=4 * i,
                    counts_driven=4 * i - 3,
                    counts_per_rev=40000,
                    drive_angle_rad=i * 6.283e-3,
                    driven_angle_rad=i * 6.283e-3 - 0.01,
                ),
                ENCODER,
            )
            for i in range(n)
        ]
        bag = tmp / "bench"
        t0 = time.perf_counter()
        w = BagWriter(bag, registry=reg, fsync=False)
        w.open()
        cid = w.add_topic("/encoder/sample", ENCODER)
        base = 1_800_000_000 * 10**9
        for i, d in enumerate(datas):
            w.write(cid, base + i * 10**6, d)
        w.close()
        dt = time.perf_counter() - t0
        size = (bag / "bench_0.mcap").stat().st_size
        print(f"write            {dt:7.3f} s  {n / dt:10.0f} msg/s  ({size / 2**20:.1f} MiB, {w.chunks_written} chunks)")

        t0 = time.perf_counter()
        for _ in range(20):
            r = BagReader(bag)
        dt_open = (time.perf_counter() - t0) / 20
        print(f"open (summary)   {dt_open * 1e3:7.2f} ms  (BagReader: summary, chunk indexes, data-section gaps)")
        chunked = tmp / "chunked"  # the same messages in chunks of 64 KiB (~0.5 s of a recording each)
        with BagWriter(chunked, registry=reg, fsync=False, chunk_size=64 * 2**10, max_chunk_interval_s=None) as wc:
            ccid = wc.add_topic("/encoder/sample", ENCODER)
            for i, d in enumerate(datas):
                wc.write(ccid, base + i * 10**6, d)
        t0 = time.perf_counter()
        for _ in range(20):
            rc = BagReader(chunked)
        dt_open = (time.perf_counter() - t0) / 20
        print(f"open (chunked)   {dt_open * 1e3:7.2f} ms  ({len(rc.chunks)} chunks)")
        rc.topic_arrays("/encoder/sample")
        t0 = time.perf_counter()
        rc.topic_arrays("/encoder/sample", ENCODER)
        dt = time.perf_counter() - t0
        print(f"arrays (chunked) {dt:7.3f} s  {n / dt:10.0f} msg/s")
        r.topic_arrays("/encoder/sample")  # warm up (type registration)
        t0 = time.perf_counter()
        fast = r.topic_arrays("/encoder/sample", ENCODER)
        dt_fast = time.perf_counter() - t0
        print(f"arrays (flat)    {dt_fast:7.3f} s  {n / dt_fast:10.0f} msg/s  ({len(fast)} fields, one-pass flat decoder)")
        from gear_rattle_analysis.bag import reader as reader_module

        reader_module.FLAT_DECODING = False
        t0 = time.perf_counter()
        by_field = r.topic_arrays("/encoder/sample", ENCODER)
        dt_field = time.perf_counter() - t0
        reader_module.FLAT_DECODING = True
        print(f"arrays (fields)  {dt_field:7.3f} s  {n / dt_field:10.0f} msg/s  (field by field, "
              f"x{dt_field / dt_fast:.1f} slower)")
        assert all(by_field[k].dtype == fast[k].dtype and (by_field[k] == fast[k]).all() for k in fast)
        t0 = time.perf_counter()
        slow = r.topic_arrays("/encoder/sample", ENCODER, vectorized=False)
        dt_slow = time.perf_counter() - t0
        print(f"arrays (rosbags) {dt_slow:7.3f} s  {n / dt_slow:10.0f} msg/s  (x{dt_slow / dt_fast:.1f} slower)")
        assert all((fast[k] == slow[k]).all() for k in fast)

        from rosbags.highlevel import AnyReader

        t0 = time.perf_counter()
        with AnyReader([bag], default_typestore=ts) as ar:
            seq = [ar.deserialize(raw, c.msgtype).sequence for c, _, raw in ar.messages()]
        dt_any = time.perf_counter() - t0
        print(f"rosbags AnyReader{dt_any:7.3f} s  {n / dt_any:10.0f} msg/s  (one field, {len(seq)} msgs)")

        cut = tmp / "cut"
        cut.mkdir()
        data = (bag / "bench_0.mcap").read_bytes()
        (cut / "cut_0.mcap").write_bytes(data[: int(len(data) * 0.9)])
        t0 = time.perf_counter()
        rep = recover_bag(cut)
        dt = time.perf_counter() - t0
        print(f"recover (90 %)   {dt:7.3f} s  {rep.messages / dt:10.0f} msg/s  ({rep.messages} of {n} kept)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
