#!/usr/bin/env python3
"""Peak memory and time of reading a long bag for the analysis, this tree against another revision.

Writes a bag of the suite's own 1 kHz topics (``/encoder/sample`` EncoderSample and
``/servo/setpoint`` ForcingSetpoint, the sweep of ``bench_analysis_throughput.py``; default 20
minutes), then reads it with ``gear_rattle_analysis.inputs.runs_from_bag`` in a fresh
interpreter per code version, one after the other in this run: the working tree, and the
revision given by ``--against`` (default ``58d11dc``, the reader before the streaming decoder),
unpacked with ``git archive``.  Each child resets its peak-RSS mark (Linux ``VmHWM``) after the
imports, so the figure is what reading the bag adds.  Prints per version the peak, the bytes per
sample, the seconds, the ratios, and whether the decoded runs are identical (SHA-1 over every
run's id, times and angles).

    .venv/bin/python benchmarks/bench_bag_memory.py [--minutes 20] [--against REV] [--bag DIR]

``--bag`` reads an existing bag (kept between runs) instead of writing one. Needs no ROS.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHILD = r"""
import hashlib, json, sys, time
from pathlib import Path
src = sys.argv[1]
sys.path[:0] = [src + "/analysis/src", src + "/gear_rattle_nodes"]
from gear_rattle_analysis import inputs
try:
    import gear_rattle_analysis.bag.reader as reader
except ImportError:  # revisions where the bag package lived in gear_rattle_nodes
    import gear_rattle_nodes.bag.reader as reader
assert reader.__file__.startswith(src), (reader.__file__, src)
import numpy as np  # noqa: F401  (imports done before the peak is reset)
from rosbags.typesys import get_typestore  # noqa: F401

def rss_kb(key):
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])

Path("/proc/self/clear_refs").write_text("5")
before = rss_kb("VmRSS")
t0 = time.perf_counter()
data = inputs.runs_from_bag(Path(sys.argv[2]))
seconds = time.perf_counter() - t0
peak = rss_kb("VmHWM")
h = hashlib.sha1()
samples = 0
for run in data.runs:
    h.update(run.id.encode())
    for a in (run.time_s, run.drive_angle_rad, run.driven_angle_rad):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    samples += run.time_s.size
print(json.dumps({"before_kb": before, "peak_kb": peak, "seconds": seconds, "sha1": h.hexdigest(),
                  "runs": len(data.runs), "run_samples": samples, "reader": reader.__file__}))
"""


def _unpack(rev: str, dest: Path) -> Path:
    """The analysis and node packages' sources of ``rev`` under ``dest``."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "analysis/src", "gear_rattle_nodes"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _read(src: Path, bag: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(src), str(bag)], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"reading with {src} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=20.0, help="length of the bag written (default 20)")
    ap.add_argument("--against", default="58d11dc", help="git revision to compare with (default 58d11dc)")
    ap.add_argument("--bag", default=None, help="read this bag (written there first if it does not exist)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_analysis_throughput import write_bag

    tmp = Path(tempfile.mkdtemp(prefix="bench_bag_memory_"))
    try:
        bag = Path(args.bag) if args.bag else tmp / "bag"
        if not bag.exists():
            t0 = time.perf_counter()
            run_s = 100.0
            n_runs = max(1, round(args.minutes * 60 / run_s))
            n = write_bag(bag, n_runs, run_s, tmp)
            print(f"wrote {n} encoder samples ({n / 60000:.1f} min at 1 kHz) in {time.perf_counter() - t0:.0f} s: {bag}")
        versions = [("working tree", REPO), (args.against, _unpack(args.against, tmp / "against"))]
        results = []
        for name, src in versions:
            res = _read(src, bag)
            results.append((name, res))
            print(f"read with {name}: {res['runs']} runs, {res['run_samples']} samples in runs")
        n = results[0][1]["run_samples"]
        print(f"\n{'version':>14} {'peak added (MiB)':>17} {'bytes/sample':>13} {'seconds':>8}")
        for name, r in results:
            added = (r["peak_kb"] - r["before_kb"]) * 1024
            print(f"{name:>14} {added / 2**20:17.0f} {added / n:13.0f} {r['seconds']:8.2f}")
        (_, new), (_, old) = results
        ratio_mem = (new["peak_kb"] - new["before_kb"]) / max(1, old["peak_kb"] - old["before_kb"])
        print(f"\nratio working tree / {args.against}: memory {ratio_mem:.2f}, time {new['seconds'] / old['seconds']:.2f}")
        print(f"decoded runs identical (SHA-1): {'yes' if new['sha1'] == old['sha1'] else 'NO'}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
