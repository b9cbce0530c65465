"""The figures of a campaign from the sets on disk: summary.json, CSV tables and PNG plots.

Everything is computed from the stored sets (``sets/<id>/set.json``) and the recorded failures,
so a summary after an interruption describes exactly what exists.  Named causes are read from a
report's ``causes`` list when it has one, else from its ``cause`` (``none`` -> no cause;
``unexplained`` -> ``unexplained``).  Compound labels join the causes in alphabetical order with ``+``.

Each set is scored against the answer its truth expects (:func:`gear_rattle_analysis.campaign.spec.
expected_causes`): every hidden effect's report cause (``servo_delay``, ``drive_harmonic`` and
``drive_cogging`` -> ``servo_tracking``; ``driven_torque_ripple`` -> ``unexplained``; a compound draw
-> the set of its effects' causes).  An effect is detected when its report cause is named; a
candidate is a false alarm when it is named on a set that does not expect it.

Rates carry 95 % Wilson score intervals (:func:`wilson_interval`): for ``k`` of ``n``,
``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)`` with ``z = 1.96``; unlike the normal
approximation it stays inside [0, 1] and is informative at ``k = 0`` (0 of 20 gives [0, 0.161]).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..discrepancy.detection import wilson_interval
from .spec import CANDIDATES, CAUSES, REPORT_CAUSE, expected_causes

__all__ = ["wilson_interval", "named_causes", "label", "effect_size", "build_summary", "write_tables", "write_plots",
           "SIZE_UNITS"]

NO_CAUSE = ("none",)


def named_causes(report: dict) -> list[str]:
    """The causes a report names, strongest first (``[]`` for none; ``unexplained`` is kept)."""
    cause = report.get("cause")
    if isinstance(report.get("causes"), list) and (report["causes"] or cause != "unexplained"):
        return [str(c) for c in report["causes"]]
    return [] if cause in (None, *NO_CAUSE) else [str(cause)]


def label(causes: Sequence[str]) -> str:
    """One label for a list of causes: sorted and joined with ``+``, ``none`` when empty."""
    return "+".join(sorted(causes)) or "none"


#: effects whose magnitude is a factor on the rig file's value (size ``|factor - 1|``)
RELATIVE_EFFECTS = ("damping", "backlash")


def effect_size(cause: str, magnitude: float) -> float:
    """The size of an effect on one axis per effect: the magnitude, for damping and backlash ``|factor - 1|``."""
    return abs(magnitude - 1.0) if cause in RELATIVE_EFFECTS else float(magnitude)


#: unit of :func:`effect_size` per effect (for tables and plots)
SIZE_UNITS = {"tooth_errors": "tooth-error RMS, rad", "servo_tracking": "servo bandwidth, Hz (lower: larger effect)",
              "coulomb_friction": "friction torque, N m", "damping": "|damping factor - 1|",
              "backlash": "|backlash factor - 1|", "servo_delay": "drive delay, s",
              "drive_harmonic": "2nd harmonic, share of eps", "drive_cogging": "cogging torque, N m",
              "driven_torque_ripple": "driven torque ripple, N m"}


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"count": k, "sets": n, "rate": k / n if n else None, "ci95": [lo, hi]}


def _false_alarms(sets: list[dict], candidates: list[str]) -> dict:
    out = {}
    for cand in candidates:
        absent = [s for s in sets if cand not in expected_causes(s["truth"]["causes"])]
        on_none = [s for s in absent if not s["truth"]["causes"]]
        entry = _rate(sum(cand in s["named"] for s in absent), len(absent))
        entry["flagged_significant"] = (None if cand == "unexplained" else
                                        sum(bool(s["candidates"].get(cand, {}).get("significant")) for s in absent))
        entry["on_none_sets"] = _rate(sum(cand in s["named"] for s in on_none), len(on_none))
        out[cand] = entry
    return out


def _power(sets: list[dict]) -> dict:
    out = {}
    for cause in CAUSES[1:]:
        with_it = [s for s in sets if cause in s["truth"]["causes"]]
        if not with_it:
            continue
        named_as = REPORT_CAUSE[cause]
        sizes = np.array([effect_size(cause, s["truth"]["magnitudes"][cause]) for s in with_it])
        nbins = max(1, min(4, len(with_it) // 3))
        edges = np.quantile(sizes, np.linspace(0, 1, nbins + 1))
        bins = []
        for b in range(nbins):
            lo, hi = edges[b], edges[b + 1]
            members = [s for s, x in zip(with_it, sizes) if lo <= x <= hi and (b == nbins - 1 or x < hi)]
            entry = _rate(sum(named_as in s["named"] for s in members), len(members))
            bins.append({"size_low": float(lo), "size_high": float(hi), **entry})
        out[cause] = {"size": SIZE_UNITS[cause], "detected_as": named_as,
                      "overall": _rate(sum(named_as in s["named"] for s in with_it), len(with_it)), "bins": bins}
    return out


def _gains(sets: list[dict]) -> dict:
    out = {}
    for lab in sorted({s["truth"]["label"] for s in sets}):
        g = np.array([s["gain"] for s in sets if s["truth"]["label"] == lab and s["gain"] is not None], float)
        if g.size:
            q25, med, q75 = np.quantile(g, [0.25, 0.5, 0.75])
            out[lab] = {"sets": int(g.size), "median": float(med), "q25": float(q25), "q75": float(q75),
                        "min": float(g.min()), "max": float(g.max())}
    return out


def _times(sets: list[dict]) -> dict:
    out = {}
    for key in ("total_s", "generate_s", "analyse_s"):
        t = np.array([s["seconds"][key] for s in sets], float)
        if t.size:
            out[key] = {"median": float(np.median(t)), "mean": float(t.mean()), "max": float(t.max()),
                        "sum": float(t.sum())}
    return out


def build_summary(meta: dict, sets: list[dict], failed: list[dict], expected: list[str]) -> dict:
    """summary.json from the finished sets, the failures and the ids the spec expands to."""
    # a set stored with an empty ``named`` and the cause ``unexplained`` names ``unexplained``
    sets = sorted(({**s, "named": named_causes({"causes": s["named"], "cause": s.get("cause")})} for s in sets),
                  key=lambda s: s["id"])
    rows = sorted({s["truth"]["label"] for s in sets} | {f["truth"]["label"] for f in failed})
    cols = sorted({label(s["named"]) for s in sets}) + (["failed"] if failed else [])
    matrix = {r: {c: 0 for c in cols} for r in rows}
    for s in sets:
        matrix[s["truth"]["label"]][label(s["named"])] += 1
    for f in failed:
        matrix[f["truth"]["label"]]["failed"] += 1
    answers = {s["truth"]["label"]: label(expected_causes(s["truth"]["causes"])) for s in [*sets, *failed]}
    right = sum(label(s["named"]) == answers[s["truth"]["label"]] for s in sets)
    candidates = [*CANDIDATES, "unexplained",
                  *sorted({c for s in sets for c in s["named"]} - set(CANDIDATES) - {"unexplained"})]
    done = {s["id"] for s in sets} | {f["id"] for f in failed}
    return {
        **meta,
        "counts": {"expected": len(expected), "finished": len(sets), "failed": len(failed),
                   "missing": len([i for i in expected if i not in done])},
        "confusion_matrix": {"rows": "hidden (truth)", "columns": "named by the analysis", "matrix": matrix,
                             "expected": dict(sorted(answers.items())), "named_as_expected": _rate(right, len(sets))},
        "false_alarm_rate": {"interval": "Wilson score, 95 %", "definition": "sets naming the candidate among the "
                             "sets whose truth does not expect it", "candidates": _false_alarms(sets, candidates)},
        "detection_power": {"interval": "Wilson score, 95 %", "definition": "sets naming the effect's report cause "
                            "(detected_as) among the sets that hide it", "causes": _power(sets)},
        "gain": _gains(sets),
        "time_per_set_s": _times(sets),
        "sets": [{"id": s["id"], "seed": s["seed"], "simulator": s["truth"]["simulator"], "rig": s["truth"]["rig"],
                  "truth": {"causes": s["truth"]["causes"], "magnitudes": s["truth"]["magnitudes"]},
                  "expected_causes": expected_causes(s["truth"]["causes"]), "named_causes": s["named"],
                  "cause": s["cause"], "gain": s["gain"], "seconds": s["seconds"]["total_s"],
                  "worker": s.get("worker")} for s in sets],
        "failed": [{"id": f["id"], "seed": f["seed"], "truth": {"causes": f["truth"]["causes"]}, "error": f["error"]}
                   for f in failed],
    }


def _write_csv(path: Path, header: list[str], rows: list[list]) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def write_tables(out: Path, summary: dict) -> list[Path]:
    """sets.csv, confusion_matrix.csv, false_alarm_rate.csv, detection_power.csv, gain.csv."""
    written = [_write_csv(out / "sets.csv", ["id", "seed", "simulator", "rig", "truth", "magnitudes", "named", "cause",
                                             "gain", "seconds", "expected"],
                          [[s["id"], s["seed"], s["simulator"], s["rig"], label(s["truth"]["causes"]),
                            ";".join(f"{k}={v:.6g}" for k, v in s["truth"]["magnitudes"].items()),
                            label(s["named_causes"]), s["cause"], s["gain"], round(s["seconds"], 3),
                            label(s["expected_causes"])]
                           for s in summary["sets"]])]
    matrix = summary["confusion_matrix"]["matrix"]
    cols = list(next(iter(matrix.values()), {}))
    written.append(_write_csv(out / "confusion_matrix.csv", ["hidden \\ named", *cols],
                              [[r, *[matrix[r][c] for c in cols]] for r in matrix]))
    fa = summary["false_alarm_rate"]["candidates"]
    written.append(_write_csv(out / "false_alarm_rate.csv",
                              ["candidate", "named", "sets", "rate", "ci95_low", "ci95_high", "flagged_significant",
                               "named_on_none_sets", "none_sets"],
                              [[c, e["count"], e["sets"], e["rate"], *e["ci95"], e["flagged_significant"],
                                e["on_none_sets"]["count"], e["on_none_sets"]["sets"]] for c, e in fa.items()]))
    power = summary["detection_power"]["causes"]
    written.append(_write_csv(out / "detection_power.csv",
                              ["cause", "size", "size_low", "size_high", "detected", "sets", "power", "ci95_low", "ci95_high",
                               "detected_as"],
                              [[c, p["size"], b["size_low"], b["size_high"], b["count"], b["sets"], b["rate"], *b["ci95"],
                                p["detected_as"]] for c, p in power.items() for b in p["bins"]]))
    written.append(_write_csv(out / "gain.csv", ["hidden", "sets", "median", "q25", "q75", "min", "max"],
                              [[k, g["sets"], g["median"], g["q25"], g["q75"], g["min"], g["max"]]
                               for k, g in summary["gain"].items()]))
    return written


def write_plots(out: Path, summary: dict) -> list[Path]:
    """confusion_matrix.png, false_alarm_rate.png, detection_power.png, gain.png, time_per_set.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for name, draw in (("confusion_matrix", _plot_matrix), ("false_alarm_rate", _plot_false_alarms),
                       ("detection_power", _plot_power), ("gain", _plot_gains), ("time_per_set", _plot_times)):
        fig = draw(plt, summary)
        if fig is not None:
            fig.tight_layout()
            fig.savefig(out / f"{name}.png", dpi=90)
            plt.close(fig)
            written.append(out / f"{name}.png")
    return written


def _plot_matrix(plt, summary):
    matrix = summary["confusion_matrix"]["matrix"]
    if not matrix:
        return None
    rows, cols = list(matrix), list(next(iter(matrix.values())))
    values = np.array([[matrix[r][c] for c in cols] for r in rows])
    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(cols), 1.2 + 0.5 * len(rows)))
    ax.imshow(values, cmap="Blues")
    for (i, j), v in np.ndenumerate(values):
        ax.text(j, i, str(v), ha="center", va="center")
    ax.set_xticks(range(len(cols)), cols, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(rows)), rows, fontsize=8)
    ax.set_xlabel("named")
    ax.set_ylabel("hidden")
    return fig


def _plot_false_alarms(plt, summary):
    fa = summary["false_alarm_rate"]["candidates"]
    names = [c for c, e in fa.items() if e["sets"]]
    if not names:
        return None
    rate = np.array([fa[c]["rate"] for c in names])
    lo = np.maximum(0.0, rate - np.array([fa[c]["ci95"][0] for c in names]))
    hi = np.maximum(0.0, np.array([fa[c]["ci95"][1] for c in names]) - rate)
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.errorbar(range(len(names)), rate, yerr=[lo, hi], fmt="o", capsize=4)
    ax.axhline(0.05, color="grey", ls="--", lw=0.8)
    ax.set_xticks(range(len(names)), names, rotation=20, fontsize=8)
    ax.set_ylabel("false-alarm rate (95 % Wilson)")
    ax.set_ylim(0, 1)
    return fig


def _plot_power(plt, summary):
    power = summary["detection_power"]["causes"]
    if not power:
        return None
    ncols = min(5, len(power))
    nrows = -(-len(power) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.2 * ncols, 3 * nrows), squeeze=False)
    for ax in axes.flat[len(power):]:
        ax.set_visible(False)
    for ax, (cause, p) in zip(axes.flat, power.items()):
        x = [0.5 * (b["size_low"] + b["size_high"]) for b in p["bins"]]
        y = np.array([b["rate"] for b in p["bins"]], float)
        lo = np.maximum(0.0, y - np.array([b["ci95"][0] for b in p["bins"]]))
        hi = np.maximum(0.0, np.array([b["ci95"][1] for b in p["bins"]]) - y)
        ax.errorbar(x, y, yerr=[lo, hi], fmt="o-", capsize=3)
        ax.set_title(cause if p["detected_as"] == cause else f"{cause} (as {p['detected_as']})", fontsize=9)
        ax.set_xlabel(p["size"], fontsize=8)
        ax.set_ylim(0, 1.05)
    for row in axes:
        row[0].set_ylabel("detection power")
    return fig


def _plot_gains(plt, summary):
    sets = summary["sets"]
    labels = sorted({label(s["truth"]["causes"]) for s in sets})
    data = [[s["gain"] for s in sets if label(s["truth"]["causes"]) == lab and s["gain"] is not None] for lab in labels]
    if not any(data):
        return None
    fig, ax = plt.subplots(figsize=(1.5 + 1.2 * len(labels), 3))
    ax.boxplot(data)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=20, fontsize=8)
    ax.set_ylabel("held-out gain")
    return fig


def _plot_times(plt, summary):
    t = [s["seconds"] for s in summary["sets"]]
    if not t:
        return None
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.hist(t, bins=min(30, max(5, len(t) // 2)))
    ax.set_xlabel("seconds per set (generate + analyse, on its worker)")
    ax.set_ylabel("sets")
    return fig
