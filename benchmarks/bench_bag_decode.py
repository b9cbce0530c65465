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

``--compare REV --bag BAG`` instead times the loading of a bag recorded by the suite (e.g. the hour
of ``bench_analysis_throughput.py --keep DIR``: ``DIR/hour``) by the code of git revision ``REV``
(extracted with ``git archive``, as ``bench_analysis_cost.py`` does) and by this tree side by side,
each round in a process of its own, the two alternating: ``inputs.load_measurements`` (decoding and
splitting into runs; the first of the process, with numba's start, as one ``rattle analyse`` pays it,
and a second one) and the decoding alone (``BagReader`` + the one-pass read-ahead of the encoder
and setpoint topics), wall and CPU seconds, samples per second and the ratio::

    ./rattle exec python benchmarks/bench_bag_decode.py --compare main --bag /tmp/tp/hour [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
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

# run in a child process with the tree under test first on sys.path: the first load (numba's start and
# cache, the type registration: what one `rattle analyse` pays), then a second load and the decoding
# alone; prints one JSON line
_TIMED_LOAD = """
import json, resource, sys, time
from pathlib import Path
import gear_rattle_analysis as package
from gear_rattle_analysis import inputs
from gear_rattle_analysis.bag.reader import BagReader
assert package.__file__.startswith(sys.argv[1]), package.__file__
bag = Path(sys.argv[2])
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
c0, t0 = cpu(), time.perf_counter()
inputs.load_measurements(bag)
first_s, first_cpu_s = time.perf_counter() - t0, cpu() - c0
c0, t0 = cpu(), time.perf_counter()
data = inputs.load_measurements(bag)
load_s, load_cpu_s = time.perf_counter() - t0, cpu() - c0
samples = sum(run.time_s.size for run in data.runs)
import hashlib
digest = hashlib.sha256(repr([(r.id, r.eps_rad, r.phase_rad, r.rotation_hz, r.baseline_s, r.ramp_s, r.forcing_s)
                              for r in data.runs]).encode())
for r in data.runs:
    for a in (r.time_s, r.drive_angle_rad, r.driven_angle_rad):
        digest.update(a.dtype.str.encode() + a.tobytes())
del data
c0, t0 = cpu(), time.perf_counter()
reader = BagReader(bag)
inputs._preload_streams(reader)
decode_s, decode_cpu_s = time.perf_counter() - t0, cpu() - c0
print(json.dumps({"first_s": first_s, "first_cpu_s": first_cpu_s, "load_s": load_s, "load_cpu_s": load_cpu_s, "decode_s": decode_s, "decode_cpu_s": decode_cpu_s,
                  "samples": samples, "digest": digest.hexdigest(), "messages": reader.topics["/encoder/sample"].message_count}))
"""


def _registry(tmp: Path) -> TypeRegistry:
    prefix = tmp / "prefix"
    dst = prefix / "share" / "gear_rattle_msgs" / "msg"
    dst.mkdir(parents=True)
    for f in (REPO / "gear_rattle_msgs" / "msg").glob("*.msg"):
        shutil.copy(f, dst / f.name)
    env = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return TypeRegistry(prefixes=[prefix, *env])


def _timed_load(src: Path, bag: Path) -> dict[str, float]:
    """One child process loading ``bag`` with the package of ``src``: its timings (:data:`_TIMED_LOAD`)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _TIMED_LOAD, str(src), str(bag)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def compare(reference: str, bag: Path, rounds: int) -> int:
    """Time the loading of ``bag`` by the code of git revision ``reference`` and by this tree.

    Parameters
    ----------
    reference : str
        Git revision of the reference code.
    bag : pathlib.Path
        A bag of the suite's encoder and setpoint topics.
    rounds : int
        Loads per code (alternating which goes first); the median and the fastest are printed.

    Returns
    -------
    int
        0.
    """
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_analysis_cost import reference_tree

    work = Path(tempfile.mkdtemp(prefix="bench_bag_compare_"))
    try:
        codes = {reference: reference_tree(reference, work / "reference"), "this tree": REPO / "analysis" / "src"}
        names = list(codes)
        runs: dict[str, list[dict[str, float]]] = {name: [] for name in names}
        for name in names:  # untimed: fills each tree's numba cache (the reference's is new)
            _timed_load(codes[name], bag)
        for r in range(rounds):
            for name in names if r % 2 == 0 else names[::-1]:
                runs[name].append(_timed_load(codes[name], bag))
        n = runs[names[1]][0]["messages"]
        print(f"bag {bag}: {n} encoder samples; {rounds} rounds; cores usable: {len(os.sched_getaffinity(0))}; "
              f"load average {os.getloadavg()[0]:.1f} (wall times include waiting for a core)")
        print(f"{'':<42}{'median s':>10}{'best s':>9}{'CPU s':>8}{'samples/s':>13}")
        medians = {}
        for what, key in (("first load of the process", "first_s"), ("load_measurements", "load_s"),
                          ("decode (read-ahead)", "decode_s")):
            for name in names:
                values = sorted(run[key] for run in runs[name])
                cpu = sorted(run[key.replace("_s", "_cpu_s")] for run in runs[name])
                medians[what, name] = med = values[len(values) // 2]
                print(f"{what + ', ' + name:<42}{med:10.3f}{values[0]:9.3f}{cpu[len(cpu) // 2]:8.2f}{n / med:13,.0f}")
            print(f"  {what}: reference / this tree {medians[what, names[0]] / medians[what, names[1]]:.2f} x (medians)")
        same = len({run["digest"] for name in names for run in runs[name]}) == 1
        print(f"runs loaded: {runs[names[1]][0]['samples']} samples, arrays {'identical' if same else 'DIFFERENT'} "
              f"(sha256 of ids, parameters and arrays)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    Parameters
    ----------
    argv : list of str, optional
        ``--samples N``, or ``--compare REV --bag BAG [--rounds N]``.

    Returns
    -------
    int
        0.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=60_000)
    ap.add_argument("--compare", metavar="REV", default=None,
                    help="time loading --bag by the code of git revision REV and by this tree, side by side")
    ap.add_argument("--bag", type=Path, default=None, help="the bag of --compare")
    ap.add_argument("--rounds", type=int, default=3, help="loads per code with --compare (default: %(default)s)")
    args = ap.parse_args(argv)
    if args.compare is not None:
        if args.bag is None:
            ap.error("--compare needs --bag")
        return compare(args.compare, args.bag, args.rounds)
    n = args.samples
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
