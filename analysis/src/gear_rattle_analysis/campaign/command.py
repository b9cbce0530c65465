"""``./rattle campaign SPEC.yaml --out DIR [--scheduler ADDRESS] [--workers N]``.

Layout of DIR (docs/campaigns.md): ``spec.yaml`` (a copy of the SPEC), ``sets/<id>/`` per
finished set (``set.json``: task, truth, named causes, gain, timing; ``report/``: the analysis'
report files; ``analyse.log``), ``failed/<id>.json`` per set that failed on every try, and the
summary (``summary.json``, CSV tables, PNG plots).  A set directory is written under a temporary
name and renamed when complete, so a set is done exactly when ``sets/<id>/`` exists with the
spec's task in its ``set.json``; a rerun skips those.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from .spec import SetTask, expand_tasks, load_spec

__all__ = ["add_parser", "cmd_campaign", "run_campaign", "finished_sets", "write_summary"]

SET_FORMAT = "gear-rattle-campaign-set/1"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add the ``campaign`` subcommand to the analysis CLI."""
    c = sub.add_parser("campaign", help="validation campaign: many simulated run-sets analysed on a Dask cluster",
                       description="Generate the run-sets of a campaign SPEC (gear-rattle-campaign/1, see "
                       "docs/campaigns.md), analyse each as `rattle analyse` does, store truth, report and timing "
                       "under DIR/sets/<id>/ and write DIR/summary.json with CSV and PNG figures. Resumable: a rerun "
                       "skips the finished sets. Default: an embedded LocalCluster of N worker processes.")
    c.add_argument("spec", help="campaign SPEC (YAML), e.g. campaigns/quick.yaml")
    c.add_argument("--out", required=True, help="campaign directory (created; reused on a rerun)")
    c.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://host:8786")
    c.add_argument("--workers", type=int, default=None, help="worker processes of the embedded cluster (default: cores)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_campaign)


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run the command (a bad SPEC or option raises a BadInputError: one line, exit 2, from the CLI)."""
    from ..commands import output_dir

    return run_campaign(Path(args.spec), output_dir(args.out, "--out"), args.scheduler, args.workers, args.quiet)


def _write_json_atomically(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=1)
    os.replace(tmp, path)


def finished_sets(out: Path, tasks: list[SetTask]) -> dict[str, dict]:
    """The stored ``set.json`` of every task already done (its task equal to the spec's)."""
    done = {}
    for task in tasks:
        path = out / "sets" / task.set_id / "set.json"
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if record.get("format") == SET_FORMAT and record.get("task") == task.to_json():
            done[task.set_id] = record
    return done


def _failures(out: Path, tasks: list[SetTask], done: dict) -> list[dict]:
    failed = []
    for task in tasks:
        path = out / "failed" / f"{task.set_id}.json"
        if task.set_id in done or not path.exists():
            continue
        record = json.loads(path.read_text())
        if record.get("task") == task.to_json():
            failed.append(record)
    return failed


def _store_set(out: Path, task: SetTask, result: dict) -> dict:
    from ..batch import write_files_atomically
    from .summary import named_causes
    from .tasks import truth_of

    report = result["report"]
    task_json = task.to_json()
    record = {"format": SET_FORMAT, "id": task.set_id, "seed": task.seed, "task": task_json, "truth": truth_of(task_json),
              "named": named_causes(report), "cause": report.get("cause"), "gain": report.get("gain"),
              "error_baseline_rad": report.get("error_baseline_rad"), "error_extended_rad": report.get("error_extended_rad"),
              "candidates": {c: {k: v.get(k) for k in ("score", "significant") if k in v}
                             for c, v in (report.get("candidates") or {}).items() if isinstance(v, dict)},
              "parameters": report.get("parameters"), "seconds": result["seconds"], "worker": result["worker"]}
    files = {f"report/{name}": data for name, data in result["files"].items()}
    files["analyse.log"] = result["log"].encode()
    files["set.json"] = json.dumps(record, indent=1).encode()
    write_files_atomically(out / "sets" / task.set_id, files)
    (out / "failed" / f"{task.set_id}.json").unlink(missing_ok=True)
    return record


def _record_failure(out: Path, task: SetTask, error: str) -> None:
    from .tasks import truth_of

    task_json = task.to_json()
    _write_json_atomically(out / "failed" / f"{task.set_id}.json",
                           {"id": task.set_id, "seed": task.seed, "task": task_json, "truth": truth_of(task_json),
                            "error": error})


def _prepare_dir(spec_path: Path, out: Path) -> None:
    (out / "sets").mkdir(parents=True, exist_ok=True)
    for stale in (out / "sets").glob(".*.partial-*"):  # a client stopped mid-write
        shutil.rmtree(stale, ignore_errors=True)
    shutil.copyfile(spec_path, out / ".spec.yaml.tmp")
    os.replace(out / ".spec.yaml.tmp", out / "spec.yaml")


def run_campaign(spec_path: Path, out: Path, scheduler: str | None = None, workers: int | None = None,
                 quiet: bool = False) -> int:
    """Validate, run what is missing, write the summary; exit status (0, 1 if any set failed, 130 on Ctrl-C).

    The SPEC and the cluster are checked before anything is written: a bad SPEC, a bad option or
    an unreachable scheduler raise before ``out`` is touched.
    """
    from .engine import MAX_WORKERS, EngineError, open_engine

    spec = load_spec(spec_path)
    if workers is not None and not 1 <= workers <= MAX_WORKERS:
        raise EngineError("--workers", workers, f"expected a whole number in [1, {MAX_WORKERS}]")
    tasks = expand_tasks(spec)
    done = finished_sets(out, tasks)
    todo = [t for t in tasks if t.set_id not in done]
    t0 = time.perf_counter()
    interrupted = False
    engine_address = None
    with contextlib.ExitStack() as stack:
        engine = stack.enter_context(open_engine(scheduler, workers)) if todo else None
        _prepare_dir(spec_path, out)
        print(f"rattle campaign: {spec.name}: {len(tasks)} sets, {len(done)} already done, {len(todo)} to run",
              file=sys.stderr, flush=True)
        if engine is not None:
            engine_address = engine.address
            engine.announce(sys.stderr)
            try:
                _run_sets(engine, out, todo, spec.retries, done, quiet)
            except KeyboardInterrupt:
                interrupted = True
                print("rattle campaign: interrupted; every finished set is kept, the summary describes them",
                      file=sys.stderr, flush=True)
    meta = {"format": "gear-rattle-campaign-summary/1", "name": spec.name, "spec": str(spec_path),
            "engine": {"scheduler": engine_address, "embedded": scheduler is None, "workers": workers},
            "this_run": {"ran": len(todo), "wall_s": time.perf_counter() - t0, "interrupted": interrupted}}
    summary = write_summary(out, tasks, meta)
    counts = summary["counts"]
    print(f"rattle campaign: {counts['finished']} of {counts['expected']} sets finished, {counts['failed']} failed, "
          f"{counts['missing']} missing ({meta['this_run']['wall_s']:.1f} s)", file=sys.stderr)
    for f in summary["failed"]:
        print(f"rattle campaign: set {f['id']} failed: {f['error']}", file=sys.stderr)
    print(out / "summary.json")
    if interrupted:
        return 130
    return 1 if counts["failed"] else 0


def _run_sets(engine, out: Path, todo: list[SetTask], retries: int, done: dict, quiet: bool) -> None:
    """Submit the sets, store each as it finishes (a progress bar with the time left)."""
    from tqdm import tqdm

    from .engine import run_all
    from .tasks import run_set

    by_id = {t.set_id: t for t in todo}

    def on_done(set_id: str, result: dict) -> None:
        if result.get("error"):
            _record_failure(out, by_id[set_id], f"analysis refused the run-set: {result['error']}")
            return
        done[set_id] = _store_set(out, by_id[set_id], result)

    def on_failed(set_id: str, error: str) -> None:
        _record_failure(out, by_id[set_id], error)

    with tqdm(total=len(todo), desc="campaign", unit="set", file=sys.stderr, disable=quiet, dynamic_ncols=True) as bar:
        run_all(engine, [(t.set_id, run_set, (t.to_json(),)) for t in todo], retries=retries,
                on_done=on_done, on_failed=on_failed, on_each=lambda: bar.update(1))


def write_summary(out: Path, tasks: list[SetTask], meta: dict) -> dict:
    """summary.json, the CSV tables and the PNG plots of what exists under ``out``."""
    from .summary import build_summary, write_plots, write_tables

    done = finished_sets(out, tasks)
    summary = build_summary(meta, list(done.values()), _failures(out, tasks, done), [t.set_id for t in tasks])
    write_tables(out, summary)
    write_plots(out, summary)
    _write_json_atomically(out / "summary.json", summary)
    return summary
