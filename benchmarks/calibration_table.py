#!/usr/bin/env python3
"""Calibration of the candidates' systematic errors, and their false alarms, from ``none`` campaigns.

Reads one or more campaign directories written by ``./rattle campaign`` (every ``sets/<id>/set.json``
and ``sets/<id>/report/report.json``; a campaign still running is read as far as it is) and uses their ``none`` sets only: a set that hides no effect, so
that every candidate marked significant is a false alarm.  Each report gives, per candidate, its
detection (:mod:`gear_rattle_analysis.discrepancy.detection`): the measured departure from the rig
file, its own standard error, and the systematic error it was tested with.  For each set the script
computes the *needed* systematic error: the smallest with which the set's z stays at or under the
threshold (``systematic_reaching``), in the candidate's calibration unit (a share for damping,
friction and the drive; encoder counts for backlash and tooth errors).

Per candidate it prints, pooled, per campaign and simulator, and per campaign, simulator and rig:
the sets (measured), those whose z exceeds the threshold with the calibrated systematic errors (the
false alarms of the detection; Wilson 95 % interval), the median / 95th percentile / maximum of that
z, and the 95th percentile of the needed systematic error.  ``--systematic`` prints the calibration: per candidate the largest over the
cells (campaign x simulator x rig) of the systematic error that lets at most 5 % of the cell's sets
exceed the threshold (``floor(0.05 n)`` of ``n``: none in a cell of under 20), and the false alarms
with it (z recomputed per set), pooled and per campaign: the values and the
``CALIBRATED_FALSE_ALARMS`` of ``discrepancy/thresholds.py``.  ``--figures DIR`` writes one PNG per
candidate: each set's z with the calibrated systematic error, by cell, the threshold drawn.

    ./rattle exec python benchmarks/calibration_table.py CAMPAIGN_DIR [CAMPAIGN_DIR ...] [--systematic]
        [--use thresholds | --use NAME=S,...] [--figures docs/figures/calibration]

``--use thresholds`` takes the systematic errors of ``discrepancy/thresholds.py`` (the calibration rounded
up) instead of calibrating: the false alarms the analysis as it is has on these campaigns (a validation
campaign's figures).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gear_rattle_analysis.discrepancy.detection import Detection, systematic_reaching, wilson_interval
from gear_rattle_analysis.discrepancy.thresholds import DETECTION_Z
from gear_rattle_analysis.params import rig_from_mapping

SIMULATOR_SHORT = {"simulated_rig": "sim", "foreign_rig": "foreign"}
#: candidates whose systematic error is calibrated in encoder counts (the rest: in the detection's own unit)
IN_COUNTS = ("backlash", "tooth_errors")
Z_FLOOR = 1e-2  # z drawn here when smaller (or negative: every test is one-sided)


def _detections(name: str, cand: dict) -> list[dict]:
    """The detections a candidate's significance rests on (the drive: every harmonic's)."""
    if name == "servo_tracking" and cand["parameters"].get("drive_harmonic_detections"):
        return list(cand["parameters"]["drive_harmonic_detections"])
    return [cand["detection"]] if cand.get("detection") else []


def _campaign_name(campaign_dir: Path) -> str:
    spec = campaign_dir / "spec.yaml"
    if spec.is_file():
        for line in spec.read_text().splitlines():
            m = re.match(r"^name:\s*([A-Za-z0-9_.]+)", line)
            if m:
                return m.group(1)
    return campaign_dir.name


def load_rows(campaign_dir: Path) -> list[dict]:
    """One row per (finished ``none`` set, candidate): campaign, simulator, rig, the detections (each set's
    ``set.json`` and ``report/report.json``: a campaign still running or interrupted is read as far as it is)."""
    campaign = _campaign_name(campaign_dir)
    rows = []
    for set_json in sorted((campaign_dir / "sets").glob("*/set.json")):
        entry = json.loads(set_json.read_text())
        report_path = set_json.parent / "report" / "report.json"
        truth = entry.get("truth", {})
        if truth.get("causes") or not report_path.is_file():
            continue
        report = json.loads(report_path.read_text())
        task = entry["task"]
        count_rad = rig_from_mapping(task["rig_config"], task["rig_name"]).rig.encoder_resolution_rad
        for name, cand in report["candidates"].items():
            dets = _detections(name, cand)
            if not dets:
                continue
            unit = count_rad if name in IN_COUNTS else 1.0
            rows.append({"candidate": name, "campaign": campaign,
                         "simulator": SIMULATOR_SHORT.get(truth["simulator"], truth["simulator"]), "rig": truth["rig"],
                         "z": cand["statistic"], "significant": bool(cand["significant"]), "unit": unit,
                         "score": cand.get("score"), "named": name in entry.get("named", []),
                         "detections": [d for d in dets if d.get("effect") is not None and d.get("sigma") is not None]})
    return rows


#: the factors on the candidates' standard errors tried (their standard errors assume uncorrelated residuals)
SIGMA_FACTORS = (1.0, 1.5, 2.0, 3.0)


def needed_systematic(row: dict, z: float = DETECTION_Z, factor: float = 1.0) -> float:
    """The smallest systematic error (calibration unit) keeping every detection of the row at or under ``z``
    with its standard errors ``factor`` times as large."""
    values = [systematic_reaching(d["effect"], factor * d["sigma"], z, d["power"]) for d in row["detections"]]
    return max(values) / row["unit"] if values else float("nan")


def _detection(row: dict, d: dict, systematic: float, factor: float) -> Detection:
    return Detection(d["effect"], d["sigma"], systematic * row["unit"], d["unit"], DETECTION_Z, d["power"], factor)


def z_with(row: dict, systematic: float, factor: float = 1.0) -> float:
    """The row's z (its largest detection's) with ``systematic`` (calibration unit) and ``factor``."""
    zs = [_detection(row, d, systematic, factor).z for d in row["detections"]]
    return max(zs) if zs else float("nan")


def limit_with(row: dict, systematic: float, factor: float = 1.0) -> float:
    """The row's detection limit (its first detection's; calibration unit) with ``systematic`` and ``factor``."""
    return _detection(row, row["detections"][0], systematic, factor).limit / row["unit"]


def _finite(values) -> np.ndarray:
    arr = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def _q(values: np.ndarray, percent: float) -> float:
    return float(np.percentile(values, percent)) if values.size else float("nan")


def _fmt(value: float) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.3g}"


GROUPINGS = {"all": ("candidate",), "simulator": ("candidate", "campaign", "simulator"),
             "cell": ("candidate", "campaign", "simulator", "rig")}


def _groups(rows: list[dict], fields: tuple[str, ...]) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[f] for f in fields)].append(r)
    return groups


def table(rows: list[dict], grouping: str, calibration: dict[str, dict]) -> list[str]:
    """Markdown table, pooled, per campaign and simulator, or per cell: z with the calibrated systematic
    errors (``calibration``), the sets beyond the threshold with them, and the needed systematic error."""
    fields = GROUPINGS[grouping]
    lines = ["| " + " | ".join(fields) + " | sets (measured) | z > threshold | rate [Wilson 95 %] | z median | z p95 "
             "| z max | needed systematic p95 |", "|" + " --- |" * (len(fields) + 7)]
    for key, group in sorted(_groups(rows, fields).items()):
        systematic, factor = calibration[key[0]]["systematic"], calibration[key[0]]["factor"]
        z = _finite([z_with(r, systematic, factor) for r in group])
        k = int(np.sum(z > DETECTION_Z))
        lo, hi = wilson_interval(k, len(group))
        need = _finite([needed_systematic(r, factor=factor) for r in group])
        lines.append("| " + " | ".join(f"`{v}`" if i == 0 else v for i, v in enumerate(key))
                     + f" | {len(group)} ({z.size}) | {k} | {k / len(group):.3f} [{lo:.3f}, {hi:.3f}] | {_fmt(_q(z, 50))} "
                     f"| {_fmt(_q(z, 95))} | {_fmt(float(z.max()) if z.size else float('nan'))} | {_fmt(_q(need, 95))} |")
    return lines


#: the largest share of a cell's ``none`` sets a calibrated systematic error lets exceed the threshold
MAX_FALSE_ALARM_RATE = 0.05


def cell_systematic(needed: np.ndarray, rate: float = MAX_FALSE_ALARM_RATE) -> float:
    """The smallest systematic error with which at most ``floor(rate n)`` of a cell's ``n`` sets exceed the
    threshold: the ``floor(rate n) + 1``-th largest needed value (the largest, in a cell of under 20 sets)."""
    if needed.size == 0:
        return float("nan")
    allowed = int(math.floor(rate * needed.size))
    return float(np.sort(needed)[::-1][allowed])


def calibrate(rows: list[dict]) -> dict[str, dict]:
    """Per candidate and factor of ``SIGMA_FACTORS``: the largest over the cells of :func:`cell_systematic`;
    of these pairs the one with the smallest median detection limit over the sets; its false alarms
    (pooled and per campaign)."""
    out = {}
    for name in sorted({r["candidate"] for r in rows}):
        mine = [r for r in rows if r["candidate"] == name and r["detections"]]
        cells = _groups(mine, ("campaign", "simulator", "rig"))
        pairs = []
        for factor in SIGMA_FACTORS:
            at_rate = {key: cell_systematic(_finite([needed_systematic(r, factor=factor) for r in g]))
                       for key, g in cells.items()}
            worst = max(at_rate, key=lambda key: at_rate[key] if math.isfinite(at_rate[key]) else -1.0)
            median_limit = float(np.median([limit_with(r, at_rate[worst], factor) for r in mine]))
            pairs.append((median_limit, factor, at_rate[worst], worst))
        median_limit, factor, systematic, worst = min(pairs)
        out[name] = recount(rows, name, systematic, {"unit": "counts" if name in IN_COUNTS else "share"}, factor)
        out[name].update(worst_cell=worst, median_limit=median_limit,
                         tried={f"{f:g}": (lim, sys_) for lim, f, sys_, _ in pairs})
    return out


def _chosen_systematic(text: str) -> dict[str, tuple[float, float]]:
    """name -> (systematic, factor): ``thresholds``, those of discrepancy/thresholds.py; else
    ``name=systematic:factor,...``."""
    if text == "thresholds":
        from gear_rattle_analysis.discrepancy.thresholds import CALIBRATED_DETECTION
        return dict(CALIBRATED_DETECTION)
    out = {}
    for item in text.split(","):
        name, value = item.split("=", 1)
        systematic, _, factor = value.partition(":")
        out[name] = (float(systematic), float(factor or 1.0))
    return out


def recount(rows: list[dict], name: str, systematic: float, cal: dict, factor: float) -> dict:
    """A calibration entry with the systematic error and factor given: the false alarms counted with them."""
    measured = [r for r in rows if r["candidate"] == name and r["detections"]]
    alarms = [r for r in measured if z_with(r, systematic, factor) > DETECTION_Z]
    per_campaign = {c: (sum(r in alarms for r in measured if r["campaign"] == c),
                        sum(r["campaign"] == c for r in measured)) for c in sorted({r["campaign"] for r in measured})}
    limits = [limit_with(r, systematic, factor) for r in measured]
    return dict(cal, systematic=systematic, factor=factor, worst_cell=("chosen",), false_alarms=(len(alarms), len(measured)),
                per_campaign=per_campaign, median_limit=float(np.median(limits)) if limits else float("nan"))


def plot(rows: list[dict], calibration: dict[str, dict], out_dir: Path) -> list[Path]:
    """One PNG per candidate: z per set with the calibrated systematic error, by cell (log scale)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, cal in calibration.items():
        mine = [r for r in rows if r["candidate"] == name and r["detections"]]
        cells = sorted({(r["campaign"], r["simulator"], r["rig"]) for r in mine})
        fig, ax = plt.subplots(figsize=(10.0, 3.6), dpi=80)
        for x, cell in enumerate(cells):
            z = np.array([z_with(r, cal["systematic"], cal["factor"]) for r in mine
                          if (r["campaign"], r["simulator"], r["rig"]) == cell])
            ax.plot(np.full(z.size, x), np.maximum(z, Z_FLOOR), "o", ms=3, alpha=0.6,
                    color="C0" if cell[1] == "sim" else "C1")
        ax.axhline(DETECTION_Z, color="k", lw=1)
        ax.set_yscale("log")
        ax.set_xticks(range(len(cells)), [f"{camp.replace('calibration_', '')} {sim} {rig}" for camp, sim, rig in cells],
                      fontsize=6, rotation=90)
        ax.set_ylim(Z_FLOOR / 2, max(2 * DETECTION_Z, ax.get_ylim()[1]))
        ax.set_ylabel("z")
        ax.set_title(f"{name} on none sets, systematic {cal['systematic']:.3g} {cal['unit']}, sigma x {cal['factor']:g} "
                     "(blue: simulated rig, orange: foreign rig)", fontsize=8)
        fig.tight_layout()
        path = out_dir / (re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_") + ".png")
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign_dirs", type=Path, nargs="+")
    parser.add_argument("--systematic", action="store_true", help="print the calibrated systematic errors")
    parser.add_argument("--use", type=str, default=None,
                        help="NAME=S,... systematic errors to use instead of calibrating (e.g. the rounded values of "
                        "thresholds.py: --use thresholds)")
    parser.add_argument("--figures", type=Path, default=None, help="write one PNG per candidate here")
    args = parser.parse_args(argv)
    rows = []
    for d in args.campaign_dirs:
        if not (d / "sets").is_dir():
            print(f"calibration_table: {d}/sets: no such directory (not a campaign directory)", file=sys.stderr)
            return 2
        rows += load_rows(d)
    calibration = calibrate(rows)
    if args.use is not None:
        try:
            chosen = _chosen_systematic(args.use)
        except ValueError:
            print(f"calibration_table: option --use = {args.use!r}: expected 'thresholds' or NAME=S[:FACTOR],...",
                  file=sys.stderr)
            return 2
        for name, (value, factor) in chosen.items():
            if name in calibration:
                calibration[name] = recount(rows, name, value, calibration[name], factor)
    for grouping in GROUPINGS:
        print("\n".join(table(rows, grouping, calibration)), end="\n\n")
    if args.systematic:
        print("| candidate | sigma factor | systematic | unit | worst cell | median limit | false alarms with it "
              "| rate [Wilson 95 %] | per campaign |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for name, cal in calibration.items():
            k, n = cal["false_alarms"]
            lo, hi = wilson_interval(k, n)
            per = ", ".join(f"{c}: {a} of {b}" for c, (a, b) in cal["per_campaign"].items())
            print(f"| `{name}` | {cal['factor']:g} | {cal['systematic']:.4g} | {cal['unit']} | {' / '.join(cal['worst_cell'])} "
                  f"| {cal['median_limit']:.4g} | {k} of {n} | {k / n:.3f} [{lo:.3f}, {hi:.3f}] | {per} |")
        print("\nmedian limit (systematic) per sigma factor tried: " + "; ".join(
            f"{name}: " + ", ".join(f"x{f} {lim:.3g} ({sys_:.3g})" for f, (lim, sys_) in cal.get("tried", {}).items())
            for name, cal in calibration.items()))
        print("\nCALIBRATED_FALSE_ALARMS = {" + ", ".join(
            f'"{name}": ({cal["false_alarms"][0]}, {cal["false_alarms"][1]})' for name, cal in calibration.items()) + "}")
    if args.figures is not None:
        for path in plot(rows, calibration, args.figures):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
