#!/usr/bin/env python3
"""Per-candidate false alarms and statistic distribution of a campaign's ``none`` sets.

Reads a campaign directory written by ``./rattle campaign`` (``summary.json`` and every
``sets/<id>/report/report.json``) and prints, per candidate, overall and per simulator and rig:
the sets, how many the report marks the candidate significant in (the false alarms, since a
``none`` set hides no effect) with the 95 % Wilson interval of that rate, how many exceed the
statistic's threshold (a candidate can need a further condition to be significant: the tooth
errors' median STE RMS above the rig's quantisation floor, given as a row of its own), the median,
95th percentile and maximum of the statistic against its threshold, and the 95th percentile of
``statistic / threshold``: the factor by which the threshold would have to change for 5 % of the
sets to exceed it (below 1: the threshold is stricter than the 95th percentile needs).  With
``--figures DIR`` it writes one small PNG per candidate: ``statistic / threshold`` of every set,
by rig and simulator, on a log scale with the threshold at 1 (values below 1e-4, negative ones
included, drawn at 1e-4: every test is one-sided).

    ./rattle exec python benchmarks/calibration_table.py CAMPAIGN_DIR [--figures docs/figures/calibration]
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

from gear_rattle_analysis.campaign.summary import wilson_interval
from gear_rattle_analysis.discrepancy.run_analysis import tooth_error_floor_rad
from gear_rattle_analysis.params import rig_from_mapping

RATIO_FLOOR = 1e-4  # statistic / threshold drawn here when smaller (or negative: every test is one-sided)
SIMULATOR_SHORT = {"simulated_rig": "sim", "foreign_rig": "foreign"}


def load_rows(campaign_dir: Path) -> list[dict]:
    """One row per (``none`` set, candidate): simulator, rig, statistic, threshold, significant."""
    summary = json.loads((campaign_dir / "summary.json").read_text())
    rows = []
    for entry in summary["sets"]:
        if entry["truth"]["causes"]:
            continue
        set_dir = campaign_dir / "sets" / entry["id"]
        report = json.loads((set_dir / "report" / "report.json").read_text())
        rows.append(_tooth_floor_row(entry, report, json.loads((set_dir / "set.json").read_text())["task"]))
        for name, cand in report["candidates"].items():
            if "statistic" not in cand:
                continue  # the baseline ``none`` entry has no statistic
            rows.append({"candidate": name, "simulator": SIMULATOR_SHORT.get(entry["simulator"], entry["simulator"]),
                         "rig": entry["rig"], "statistic": cand["statistic"], "threshold": cand["threshold"],
                         "significant": bool(cand["significant"])})
    return rows


def _tooth_floor_row(entry: dict, report: dict, task: dict) -> dict:
    """The tooth-error candidate's second condition as a row of its own: the median debiased STE RMS
    against the rig's quantisation floor (``tooth_error_floor_rad``); significant needs both."""
    floor_rad = tooth_error_floor_rad(rig_from_mapping(task["rig_config"], task["rig_name"]).rig)
    cand = report["candidates"]["tooth_errors"]
    return {"candidate": "tooth_errors (RMS vs floor)",
            "simulator": SIMULATOR_SHORT.get(entry["simulator"], entry["simulator"]), "rig": entry["rig"],
            "statistic": cand["parameters"]["tooth_error_rms_rad"], "threshold": floor_rad,
            "significant": bool(cand["significant"])}


def _finite(values: list) -> np.ndarray:
    arr = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    return arr[np.isfinite(arr)]


def _quantile(values: np.ndarray, percent: float) -> float:
    return float(np.percentile(values, percent)) if values.size else float("nan")


def _fmt(value: float) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.3g}"


def cell_figures(rows: list[dict]) -> dict:
    """The figures of one group of rows: counts, Wilson interval, statistic quantiles, ratio quantile."""
    n = len(rows)
    k = sum(r["significant"] for r in rows)
    lo, hi = wilson_interval(k, n)
    stat = _finite([r["statistic"] for r in rows])
    thr = _finite([r["threshold"] for r in rows])
    ratio = _finite([None if r["statistic"] is None or r["threshold"] in (None, 0) else r["statistic"] / r["threshold"]
                     for r in rows])
    above = int(np.sum(ratio > 1.0))
    return {"sets": n, "measured": int(stat.size), "false_alarms": k, "rate": k / n if n else float("nan"),
            "ci95": (lo, hi), "above_threshold": above, "median": _quantile(stat, 50), "p95": _quantile(stat, 95),
            "max": float(stat.max()) if stat.size else float("nan"), "threshold_min": _quantile(thr, 0),
            "threshold_max": _quantile(thr, 100), "ratio_p95": _quantile(ratio, 95)}


def _threshold_text(f: dict) -> str:
    if not math.isfinite(f["threshold_min"]):
        return "-"
    if math.isclose(f["threshold_min"], f["threshold_max"], rel_tol=1e-6):
        return _fmt(f["threshold_min"])
    return f"{_fmt(f['threshold_min'])}..{_fmt(f['threshold_max'])}"


GROUPINGS = {"all": ("candidate",), "simulator": ("candidate", "simulator"),
             "cell": ("candidate", "simulator", "rig")}


def table(rows: list[dict], grouping: str) -> list[str]:
    """Markdown table per candidate, pooled (``all``), per simulator, or per simulator and rig (``cell``)."""
    fields = GROUPINGS[grouping]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[tuple(r[f] for f in fields)].append(r)
    lines = ["| " + " | ".join(fields) + " | sets (measured) | significant | rate [Wilson 95 %] | stat > thr | median "
             "| p95 | max | threshold | p95 / threshold |",
             "|" + " --- |" * (len(fields) + 10)]
    for key in sorted(groups):
        f = cell_figures(groups[key])
        lines.append("| " + " | ".join(f"`{k}`" if i == 0 else k for i, k in enumerate(key))
                     + f" | {f['sets']} ({f['measured']}) | {f['false_alarms']} | {f['rate']:.3f} "
                     f"[{f['ci95'][0]:.3f}, {f['ci95'][1]:.3f}] | {f['above_threshold']} | {_fmt(f['median'])} "
                     f"| {_fmt(f['p95'])} | {_fmt(f['max'])} | {_threshold_text(f)} | {_fmt(f['ratio_p95'])} |")
    return lines


def ratio_matrix(rows: list[dict]) -> list[str]:
    """Markdown matrix: 95th percentile of statistic / threshold, simulator and rig x candidate."""
    candidates = sorted({r["candidate"] for r in rows})
    cells = sorted({(r["simulator"], r["rig"]) for r in rows})
    lines = ["| simulator | rig | " + " | ".join(f"`{c}`" for c in candidates) + " |",
             "|" + " --- |" * (len(candidates) + 2)]
    for sim, rig in cells:
        values = [cell_figures([r for r in rows if (r["candidate"], r["simulator"], r["rig"]) == (c, sim, rig)])
                  for c in candidates]
        lines.append(f"| {sim} | {rig} | " + " | ".join(_fmt(v["ratio_p95"]) for v in values) + " |")
    return lines


def plot(rows: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per candidate: statistic / threshold per set, by rig and simulator (log scale)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in sorted({r["candidate"] for r in rows}):
        mine = [r for r in rows if r["candidate"] == name]
        cells = sorted({(r["rig"], r["simulator"]) for r in mine})
        fig, ax = plt.subplots(figsize=(6.4, 3.0), dpi=80)
        for x, (rig, sim) in enumerate(cells):
            ratio = _finite([None if r["statistic"] is None or not r["threshold"] else r["statistic"] / r["threshold"]
                             for r in mine if (r["rig"], r["simulator"]) == (rig, sim)])
            ratio = np.maximum(ratio, RATIO_FLOOR)
            ax.plot(np.full(ratio.size, x), ratio, "o", ms=3, alpha=0.6, color="C0" if sim == "sim" else "C1")
        ax.axhline(1.0, color="k", lw=1)
        ax.set_yscale("log")
        ax.set_xticks(range(len(cells)), [f"{rig}\n{sim}" for rig, sim in cells], fontsize=6)
        ax.set_ylabel("statistic / threshold")
        ax.set_title(f"{name} on none sets (blue: simulated rig, orange: foreign rig)", fontsize=8)
        fig.tight_layout()
        path = out_dir / (re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_") + ".png")
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign_dir", type=Path)
    parser.add_argument("--figures", type=Path, default=None, help="write one PNG per candidate here")
    args = parser.parse_args(argv)
    if not (args.campaign_dir / "summary.json").is_file():
        print(f"calibration_table: {args.campaign_dir}/summary.json: no such file", file=sys.stderr)
        return 2
    rows = load_rows(args.campaign_dir)
    for grouping in GROUPINGS:
        print("\n".join(table(rows, grouping)), end="\n\n")
    print("\n".join(ratio_matrix(rows)))
    if args.figures is not None:
        for path in plot(rows, args.figures):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
