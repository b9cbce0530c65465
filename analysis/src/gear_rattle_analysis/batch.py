"""``./rattle analyse`` on many inputs: one report per input and an index table.

Inputs are run-set directories (or their ``runset.json``), bag directories or ``.mcap`` files,
and glob patterns of them (expanded here when the shell did not).  Each input is analysed by the
same code as a single ``./rattle analyse INPUT`` (:func:`gear_rattle_analysis.commands.cmd_analyse`),
its report written into ``OUT/<input name>/``; ``OUT/index.csv`` and ``OUT/index.md`` list every
input with its status, named cause, gain and time.  An input the analysis refuses is listed as
failed with its one-line error; the others go on.

Without ``--scheduler`` / ``--workers`` the inputs are analysed one after the other in this
process; with either, on a Dask cluster (:mod:`gear_rattle_analysis.campaign.engine`), whose
workers must be able to read the inputs (same paths).  Dask is imported only then: this module
imports nothing heavy at import time, so a plain single analysis never loads it.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import sys
import tempfile
import time
from pathlib import Path

from .errors import BadInputError, value_text

__all__ = ["BatchInputError", "is_plain_single", "expand_inputs", "analyse_to_files", "analyse_many",
           "write_files_atomically"]

_GLOB_CHARS = "*?["


class BatchInputError(BadInputError, ValueError):
    """An input argument names nothing: ``"input = <value>: <reason>"``."""

    def __init__(self, value: object, reason: str) -> None:
        super().__init__("input", "input", value, reason, message=f"input = {value_text(value)}: {reason}")


def is_plain_single(args: argparse.Namespace) -> bool:
    """True for one existing input and neither ``--scheduler`` nor ``--workers``: the single-report path."""
    inputs = list(args.input)
    if len(inputs) != 1 or getattr(args, "scheduler", None) or getattr(args, "workers", None) is not None:
        return False
    return Path(inputs[0]).exists() or not any(c in inputs[0] for c in _GLOB_CHARS)


def expand_inputs(patterns: list[str]) -> list[tuple[str, Path]]:
    """(output name, path) per input, globs expanded, in the given order; names made distinct."""
    import glob

    paths: list[Path] = []
    for pattern in patterns:
        if Path(pattern).exists():
            paths.append(Path(pattern))
            continue
        matches = sorted(glob.glob(pattern)) if any(c in pattern for c in _GLOB_CHARS) else []
        if not matches:
            raise BatchInputError(pattern, "no such file or directory" + (" (the pattern matches nothing)"
                                                                                  if any(c in pattern for c in _GLOB_CHARS) else ""))
        paths += [Path(m) for m in matches]
    named: list[tuple[str, Path]] = []
    seen: dict[str, int] = {}
    for path in paths:
        base = path.parent.name if path.name == "runset.json" else (path.stem if path.suffix == ".mcap" else path.name)
        base = base or "input"
        seen[base] = seen.get(base, 0) + 1
        named.append((base if seen[base] == 1 else f"{base}_{seen[base]}", path))
    return named


def analyse_to_files(input_path: str | Path, out_dir: str | Path, *, rig: str | None = None,
                     model_periods: int = 30) -> dict:
    """Analyse one input into ``out_dir`` as ``./rattle analyse`` does; return the report and its files.

    Returns
    -------
    dict
        ``report`` (the report.json mapping, or None), ``files`` (file name -> bytes, every file the
        report writer wrote), ``log`` (what the analysis printed), ``error`` (the one-line message
        when the analysis refused the input, else None).  Unexpected exceptions propagate (a cluster
        retries them).
    """
    from .commands import cmd_analyse

    out_dir = Path(out_dir)
    args = argparse.Namespace(input=str(input_path), out=str(out_dir), rig=rig, model_periods=model_periods, quiet=True)
    log = io.StringIO()
    error = None
    with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        try:
            cmd_analyse(args)
        except BadInputError as exc:
            error = exc.one_line()
    files = {p.name: p.read_bytes() for p in sorted(out_dir.iterdir()) if p.is_file()} if out_dir.is_dir() else {}
    report = json.loads(files["report.json"]) if error is None and "report.json" in files else None
    return {"report": report, "files": files, "log": log.getvalue(), "error": error}


def write_files_atomically(final_dir: Path, files: dict[str, bytes]) -> None:
    """Write ``files`` into a fresh sibling directory, then rename it to ``final_dir`` (replacing it)."""
    import os
    import shutil

    final_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.partial-", dir=final_dir.parent))
    try:
        for name, data in files.items():
            target = tmp / name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        if final_dir.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.old-", dir=final_dir.parent))
            os.replace(final_dir, old / "x")
            shutil.rmtree(old, ignore_errors=True)
        os.replace(tmp, final_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _analyse_input_task(name: str, path: str, rig: str | None, model_periods: int) -> dict:
    """Worker side of one batch input: analyse into a local temporary directory, return the files."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rattle-batch-") as tmp:
        result = analyse_to_files(path, Path(tmp) / "report", rig=rig, model_periods=model_periods)
    result.update(name=name, seconds=time.perf_counter() - t0)
    return result


def _index_row(name: str, path: Path, result: dict | None, failure: str | None) -> dict:
    rep = (result or {}).get("report") or {}
    error = failure or (result or {}).get("error")
    causes = rep.get("causes", [rep["cause"]] if rep.get("cause") not in (None, "none") else [])
    return {"name": name, "input": str(path), "status": "failed" if error else "ok", "cause": rep.get("cause", ""),
            "causes": "+".join(causes), "gain": rep.get("gain", ""),
            "error_baseline_rad": rep.get("error_baseline_rad", ""), "error_extended_rad": rep.get("error_extended_rad", ""),
            "runs": len(rep.get("runs", [])) if rep else "", "seconds": round((result or {}).get("seconds", 0.0), 2),
            "error": error or ""}


def _write_index(out: Path, rows: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    fields = list(rows[0]) if rows else ["name"]
    with open(out / "index.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    lines = ["# Batch analysis", "", f"{len(rows)} inputs, {sum(r['status'] == 'ok' for r in rows)} analysed.", "",
             "| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    for r in rows:
        cells = [f"{v:.4g}" if isinstance(v, float) else str(v) for v in r.values()]
        cells[0] = f"[{r['name']}]({r['name']}/report.md)" if r["status"] == "ok" else r["name"]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    (out / "index.md").write_text("\n".join(lines) + "\n")


def analyse_many(args: argparse.Namespace) -> int:
    """The many-inputs ``./rattle analyse``: reports under ``args.out``, the index; exit status.

    Raises
    ------
    BadInputError
        An input names nothing, ``--out`` is a file, a cluster option is wrong or its scheduler
        cannot be reached (before any input is analysed).
    """
    from .commands import output_dir

    inputs = expand_inputs(list(args.input))
    out = output_dir(args.out, "--out")
    results: dict[str, dict] = {}
    failures: dict[str, str] = {}
    try:
        if args.scheduler or args.workers is not None:
            _run_on_cluster(args, inputs, out, results, failures)
        else:
            _run_here(args, inputs, out, results)
    except KeyboardInterrupt:
        print("rattle analyse: interrupted; the index lists what finished", file=sys.stderr)
        _write_index(out, [_index_row(n, p, results.get(n), failures.get(n, "interrupted")) for n, p in inputs])
        return 130
    rows = [_index_row(n, p, results.get(n), failures.get(n)) for n, p in inputs]
    _write_index(out, rows)
    failed = [r for r in rows if r["status"] == "failed"]
    for r in failed:
        print(f"rattle analyse: {r['name']} ({r['input']}): {r['error']}", file=sys.stderr)
    print(f"rattle analyse: {len(rows) - len(failed)} of {len(rows)} inputs analysed; index: {out / 'index.md'}",
          file=sys.stderr)
    print(out / "index.csv")
    print(out / "index.md")
    return 2 if failed else 0


def _progress(total: int, quiet: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="input", file=sys.stderr, disable=quiet, dynamic_ncols=True)


def _run_here(args: argparse.Namespace, inputs: list[tuple[str, Path]], out: Path, results: dict) -> None:
    with _progress(len(inputs), args.quiet, "analyse") as bar:
        for name, path in inputs:
            t0 = time.perf_counter()
            result = analyse_to_files(path, out / name, rig=args.rig, model_periods=args.model_periods)
            result["seconds"] = time.perf_counter() - t0
            results[name] = result
            bar.update(1)


def _run_on_cluster(args: argparse.Namespace, inputs: list[tuple[str, Path]], out: Path, results: dict,
                    failures: dict) -> None:
    from .campaign.engine import open_engine, run_all

    def done(name: str, result: dict) -> None:
        if result.get("files") and result.get("error") is None:
            write_files_atomically(out / name, result["files"])
        result.pop("files", None)
        results[name] = result

    def failed(name: str, error: str) -> None:
        failures[name] = error

    calls = [(name, _analyse_input_task, (name, str(path.resolve()), args.rig, args.model_periods))
             for name, path in inputs]
    with open_engine(args.scheduler, args.workers) as engine, _progress(len(inputs), args.quiet, "analyse") as bar:
        engine.announce(sys.stderr)
        run_all(engine, calls, retries=1, on_done=done, on_failed=failed, on_each=lambda: bar.update(1))
