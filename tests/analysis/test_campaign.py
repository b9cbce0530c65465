"""``./rattle campaign`` and the many-inputs ``./rattle analyse``: SPEC validation, the campaign on an
embedded LocalCluster and on a real ``dask scheduler`` with a worker killed, resume after Ctrl-C,
batch reports equal to single ones, and no Dask on the path of a plain single analysis.

Run-sets are tiny (4 runs of 10 s) so that a set analyses in a few seconds; the campaigns'
effects are strong (damping 0.7 or 1.3 times the rig file's) so that the confusion matrix is
diagonal.  Clusters listen on 127.0.0.1 only.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from gear_rattle_analysis import cli
from gear_rattle_analysis.campaign.spec import expand_tasks, load_spec
from gear_rattle_analysis.campaign.summary import wilson_interval

TINY_GRID = {"eps_rad": [0.43, 0.48], "phase_rad": [0.3, 3.5], "baseline_s": 3.0, "ramp_s": 1.0, "forcing_s": 6.0}
NONE_AND_DAMPING = [{"cause": "none", "count": 3}, {"cause": "damping", "magnitude": {"values": [0.7, 1.3]}, "count": 3}]
SUMMARY_FILES = ["summary.json", "sets.csv", "confusion_matrix.csv", "false_alarm_rate.csv", "detection_power.csv",
                 "gain.csv", "confusion_matrix.png", "false_alarm_rate.png", "detection_power.png", "gain.png",
                 "time_per_set.png"]


def _write_spec(path: Path, effects=None, **changes) -> Path:
    doc = {"format": "gear-rattle-campaign/1", "name": "test", "seed": 10, "retries": 1,
           "rigs": [{"name": "seed", "builtin": "seed"}], "simulators": ["simulated_rig"],
           "effects": effects or NONE_AND_DAMPING, "grid": dict(TINY_GRID), "analysis": {"model_periods": 30}}
    doc.update(changes)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "gear_rattle_analysis.cli", *args]


def _finished(out: Path) -> list[Path]:
    return sorted(p for p in (out / "sets").glob("*/set.json")) if (out / "sets").is_dir() else []


def _wait_for(predicate, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited ({proc.returncode}) while waiting for {what}")
        time.sleep(0.2)
    raise AssertionError(f"no {what} within {timeout_s} s (a hang guard, not a speed bound)")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _check_complete_summary(out: Path, n_sets: int) -> dict:
    for name in SUMMARY_FILES:
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == {"expected": n_sets, "finished": n_sets, "failed": 0, "missing": 0}
    assert len(summary["sets"]) == n_sets
    for entry in summary["sets"]:
        assert {"seed", "truth", "named_causes", "gain", "seconds"} <= set(entry)
        set_dir = out / "sets" / entry["id"]
        assert (set_dir / "report" / "report.json").is_file() and (set_dir / "report" / "report.md").is_file()
        report = json.loads((set_dir / "report" / "report.json").read_text())
        assert entry["cause"] == report["cause"] and entry["gain"] == report["gain"]
    return summary


# ----------------------------------------------------------------------------- SPEC and statistics
BAD_SPECS = [
    ("unknown effect", {"effects": [{"cause": "gremlins", "count": 1}]}, "effects[0].cause", "gremlins"),
    ("magnitude out of bounds", {"effects": [{"cause": "damping", "magnitude": {"uniform": [0.5, 40.0]}, "count": 1}]},
     "effects[0].magnitude.uniform[1]", "40.0"),
    ("missing key", {"grid": {k: v for k, v in TINY_GRID.items() if k != "forcing_s"}}, "grid.forcing_s", "None"),
    ("unknown key", {"grid": {**TINY_GRID, "forcing_seconds": 6}}, "grid.forcing_seconds", "6"),
    ("rig variation out of range", {"rigs": [{"name": "seed", "vary": {"teeth": [18, 2]}}]}, "rigs[0].vary.teeth", "2"),
    ("eps above the drive's limit", {"grid": {**TINY_GRID, "eps_rad": [0.43, 0.95]}}, "grid.eps_rad", "0.95"),
    ("unknown simulator", {"simulators": ["wind_tunnel"]}, "simulators[0].name", "wind_tunnel"),
    ("too few runs", {"grid": {**TINY_GRID, "eps_rad": [0.43], "phase_rad": [0.3, 3.5]}}, "grid.phase_rad", "3.5"),
    ("sample rate the simulated rig cannot make", {"rigs": [{"name": "odd", "rig": {"sample_rate_hz": 300}}]},
     "rigs[0].rig.sample_rate_hz", "300"),
    ("compound with none", {"effects": [{"cause": ["none", "damping"], "count": 1}]}, "effects[0].cause", "none"),
    ("not YAML", None, "<file>", "not valid YAML"),
]


@pytest.mark.parametrize("case,changes,field,value", BAD_SPECS, ids=[c[0] for c in BAD_SPECS])
def test_a_bad_spec_is_one_line_naming_file_field_and_value(case, changes, field, value, tmp_path, capsys):
    spec = _write_spec(tmp_path / "bad.yaml", **changes) if changes else tmp_path / "bad.yaml"
    if changes is None:
        spec.write_text("name: [unclosed\n")
    out = tmp_path / "out"
    assert cli.main(["campaign", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(spec) in err and f"'{field}'" in err and value in err, err
    assert not out.exists()  # refused before any work


def test_a_spec_expands_into_deterministic_distinct_tasks(tmp_path):
    effects = [{"cause": "none", "count": 2},
               {"cause": ["damping", "coulomb_friction"], "count": 3,
                "magnitude": {"damping": {"bands": [[0.8, 0.9], [1.1, 1.2]]}, "coulomb_friction": {"uniform": [3e-3, 4e-3]}}}]
    rigs = [{"name": "seed", "builtin": "seed", "vary": {"rotation_hz": [1.0, 1.5], "driven_inertia_kgm2": [2.5e-3, 4e-3]}}]
    grid = {**TINY_GRID, "eps_factor": [1.05, 1.2]}
    del grid["eps_rad"]
    spec = load_spec(_write_spec(tmp_path / "s.yaml", effects, rigs=rigs, grid=grid,
                                 simulators=["simulated_rig", {"name": "foreign_rig", "ste_model": "involute"}]))
    tasks = expand_tasks(spec)
    assert len(tasks) == 4 * 2 * 5
    assert [t.to_json() for t in tasks] == [t.to_json() for t in expand_tasks(load_spec(tmp_path / "s.yaml"))]
    assert len({t.set_id for t in tasks}) == len(tasks) and len({t.seed for t in tasks}) == len(tasks)
    compound = [t for t in tasks if t.causes]
    assert all(set(t.magnitudes) == {"damping", "coulomb_friction"} for t in compound)
    assert all(0.8 <= t.magnitudes["damping"] <= 0.9 or 1.1 <= t.magnitudes["damping"] <= 1.2 for t in compound)
    assert len({round(t.magnitudes["coulomb_friction"], 9) for t in compound}) == len(compound)
    assert {(t.rotation_hz, t.rig_config["rig"]["driven_inertia_kgm2"]) for t in tasks} == {
        (1.0, 2.5e-3), (1.0, 4e-3), (1.5, 2.5e-3), (1.5, 4e-3)}
    # eps as multiples of each rig's critical amplitude: a heavier driven gear needs less
    eps = {(t.rotation_hz, t.rig_config["rig"]["driven_inertia_kgm2"]): t.grid["eps_rad"][0] for t in tasks}
    assert eps[(1.0, 4e-3)] < eps[(1.0, 2.5e-3)]


def test_a_list_of_variations_gives_one_rig_each(tmp_path):
    variants = [{"teeth": 24, "module_m": 0.005, "centre_distance_m": 0.1225}, {"encoder_counts_per_rev": 16384}]
    spec = load_spec(_write_spec(tmp_path / "s.yaml", [{"cause": "none", "count": 1}],
                                 rigs=[{"name": "seed", "vary": variants}]))
    rigs = {t.rig_name: t.rig_config["rig"] for t in expand_tasks(spec)}
    assert sorted(rigs) == ["seed.v00", "seed.v01"]
    assert (rigs["seed.v00"]["teeth"], rigs["seed.v00"]["encoder_counts_per_rev"]) == (24, 40000)
    assert (rigs["seed.v01"]["teeth"], rigs["seed.v01"]["encoder_counts_per_rev"]) == (18, 16384)


def test_wilson_interval():
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(0.1611, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2366, abs=1e-4)
    assert wilson_interval(7, 7)[1] == 1.0


@pytest.fixture(scope="module")
def tiny_runsets(tmp_path_factory) -> list[Path]:
    from gear_rattle_analysis.hidden import draw_scenario, make_scenario_runset

    base = tmp_path_factory.mktemp("runsets")
    return [make_scenario_runset(draw_scenario(effect, seed), base / name, baseline_s=3.0, ramp_s=1.0, forcing_s=6.0,
                                 eps_values=TINY_GRID["eps_rad"], phase_values=TINY_GRID["phase_rad"])
            for name, effect, seed in (("quiet", "none", 3), ("damped", "damping", 4))]


def test_a_plain_single_analysis_does_not_import_dask(tiny_runsets, tmp_path):
    code = ("import sys; from gear_rattle_analysis import cli; "
            f"rc = cli.main(['analyse', {str(tiny_runsets[0])!r}, '--out', {str(tmp_path / 'r')!r}, '--quiet']); "
            "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.stdout.strip().splitlines()[-1] == "0 []", proc.stdout + proc.stderr
    assert (tmp_path / "r" / "report.json").is_file()


@pytest.mark.slow
def test_analyse_on_several_inputs_gives_the_reports_of_one_by_one(tiny_runsets, tmp_path, capsys):
    single = {}
    for rs in tiny_runsets:
        assert cli.main(["analyse", str(rs), "--out", str(tmp_path / "one" / rs.name), "--quiet"]) == 0
        single[rs.name] = json.loads((tmp_path / "one" / rs.name / "report.json").read_text())
    pattern = str(tiny_runsets[0].parent / "*")
    for out, extra in ((tmp_path / "here", [pattern]), (tmp_path / "cluster", [*map(str, tiny_runsets), "--workers", "2"])):
        assert cli.main(["analyse", *extra, "--out", str(out), "--quiet"]) == 0
        index = (out / "index.csv").read_text().splitlines()
        assert len(index) == 1 + len(tiny_runsets) and all(",ok," in row for row in index[1:]), index
        assert (out / "index.md").is_file()
        for name, report in single.items():
            batch = json.loads((out / name / "report.json").read_text())
            assert {k: v for k, v in batch.items() if k != "input"} == {k: v for k, v in report.items() if k != "input"}
    capsys.readouterr()


@pytest.mark.parametrize("extra,named", [(["{missing}"], "nowhere*"), (["--workers", "0"], "--workers")])
def test_analyse_many_refuses_a_missing_input_or_a_bad_option(extra, named, tiny_runsets, tmp_path, capsys):
    extra = [e.format(missing=tmp_path / "nowhere*") for e in extra]
    assert cli.main(["analyse", str(tiny_runsets[0]), *extra, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("option,value", [("--workers", "0"), ("--out", "a_file")])
def test_campaign_refuses_a_bad_option(option, value, tmp_path, capsys):
    spec = _write_spec(tmp_path / "s.yaml")
    (tmp_path / "a_file").write_text("")
    args = {"--workers": "2", "--out": str(tmp_path / "o")}
    args[option] = str(tmp_path / value) if option == "--out" else value
    assert cli.main(["campaign", str(spec), *[x for kv in args.items() for x in kv]]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"option {option} = " in err, err
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- campaigns
@pytest.mark.slow
def test_a_small_campaign_on_a_local_cluster_of_two_workers(tmp_path, capsys):
    spec = _write_spec(tmp_path / "small.yaml")
    out = tmp_path / "campaign"
    assert cli.main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "embedded LocalCluster" in err and "2 workers" in err, err
    summary = _check_complete_summary(out, 6)
    assert summary["confusion_matrix"]["matrix"] == {"damping": {"damping": 3, "none": 0},
                                                     "none": {"damping": 0, "none": 3}}
    fa = summary["false_alarm_rate"]["candidates"]
    assert fa["damping"]["sets"] == 3 and fa["damping"]["count"] == 0 and fa["tooth_errors"]["sets"] == 6
    assert fa["damping"]["ci95"][0] == 0.0 and 0.0 < fa["damping"]["ci95"][1] < 1.0
    assert summary["detection_power"]["causes"]["damping"]["overall"]["count"] == 3
    assert len({s["seed"] for s in summary["sets"]}) == 6
    assert sorted(s["truth"]["magnitudes"].get("damping", 0.0) for s in summary["sets"])[3:] in (
        [0.7, 0.7, 1.3], [0.7, 1.3, 1.3], [0.7] * 3, [1.3] * 3)
    rows = (out / "confusion_matrix.csv").read_text().splitlines()
    assert rows[0] == "hidden \\ named,damping,none" and rows[1:] == ["damping,3,0", "none,0,3"]
    # a second run finds everything done and runs nothing
    assert cli.main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    assert "6 already done, 0 to run" in capsys.readouterr().err


@pytest.mark.slow
def test_a_resumed_campaign_runs_only_the_sets_an_interrupt_left(tmp_path, capsys):
    effects = [{"cause": "none", "count": 4}, {"cause": "damping", "magnitude": 0.7, "count": 4}]
    spec = _write_spec(tmp_path / "resume.yaml", effects)
    out = tmp_path / "campaign"
    proc = subprocess.Popen(_cli_command("campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: len(_finished(out)) >= 2, 300, "two finished sets", proc)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        _stop(proc)
    assert proc.returncode == 130, err
    kept = {p.parent.name: p.stat().st_mtime_ns for p in _finished(out)}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["this_run"]["interrupted"] is True
    assert sorted(s["id"] for s in summary["sets"]) == sorted(kept)
    assert 2 <= len(kept) < 8 and summary["counts"]["missing"] == 8 - len(kept)
    assert cli.main(["campaign", str(spec), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    assert f"{len(kept)} already done, {8 - len(kept)} to run" in capsys.readouterr().err
    assert {p.parent.name: p.stat().st_mtime_ns for p in _finished(out) if p.parent.name in kept} == kept
    assert not list((out / "sets").glob(".*"))
    _check_complete_summary(out, 8)


@pytest.mark.slow
def test_a_campaign_on_a_dask_scheduler_survives_a_killed_worker(tmp_path):
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    logs = [open(tmp_path / f"{n}.log", "w") for n in ("scheduler", "worker1", "worker2")]
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=logs[0], stderr=subprocess.STDOUT)]
    campaign = None
    try:
        for k in (1, 2):
            procs.append(subprocess.Popen([dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                           "--no-nanny", "--no-dashboard", "--name", f"w{k}"],
                                          stdout=logs[k], stderr=subprocess.STDOUT))
        _wait_for(lambda: (tmp_path / "worker2.log").read_text().count("Registered to") + (
            tmp_path / "worker1.log").read_text().count("Registered to") >= 2, 120, "two registered workers")
        spec = _write_spec(tmp_path / "cluster.yaml")
        out = tmp_path / "campaign"
        campaign = subprocess.Popen(_cli_command("campaign", str(spec), "--out", str(out), "--scheduler", address,
                                                 "--quiet"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for(lambda: len(_finished(out)) >= 1, 300, "a finished set", campaign)
        os.kill(procs[1].pid, signal.SIGKILL)  # worker w1, mid-task: both workers are busy while sets remain
        _, err = campaign.communicate(timeout=600)
        assert campaign.returncode == 0, err
        assert f"scheduler at {address}, 2 workers" in err, err
        summary = _check_complete_summary(out, 6)
        assert summary["failed"] == []
        assert summary["confusion_matrix"]["matrix"]["none"]["none"] == 3
    finally:
        for p in ([campaign] if campaign else []) + procs[::-1]:
            _stop(p)
        for f in logs:
            f.close()


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    spec = _write_spec(tmp_path / "s.yaml")
    address = f"tcp://127.0.0.1:{_free_port()}"
    proc = subprocess.run(_cli_command("campaign", str(spec), "--out", str(tmp_path / "o"), "--scheduler", address),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("rattle campaign: error: option --scheduler = ") and address in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_a_task_that_raises_is_retried_then_reported_failed(tmp_path):
    from gear_rattle_analysis.campaign.engine import open_engine, run_all

    marker = str(tmp_path / "tries")

    def flaky(path: str) -> str:  # fails on its first try only
        import os

        tries = len(os.listdir(path)) if os.path.isdir(path) else 0
        os.makedirs(path, exist_ok=True)
        open(os.path.join(path, f"try{tries}"), "w").close()
        if tries == 0:
            raise RuntimeError("first try fails")
        return "ok"

    def broken(path: str) -> str:
        raise ValueError(f"always fails ({path})")

    done, failed = {}, {}
    with open_engine(None, 1) as engine:
        run_all(engine, [("flaky", flaky, (marker + "_f",)), ("broken", broken, (marker + "_b",))], retries=2,
                on_done=done.__setitem__, on_failed=failed.__setitem__)
    assert done == {"flaky": "ok"} and len(os.listdir(marker + "_f")) == 2
    assert failed == {"broken": f"ValueError: always fails ({marker}_b)"}


def test_a_failed_set_is_in_the_summary_and_run_again_on_resume(tmp_path):
    from gear_rattle_analysis.campaign import command

    spec_path = _write_spec(tmp_path / "s.yaml")
    tasks = expand_tasks(load_spec(spec_path))
    out = tmp_path / "campaign"
    command._record_failure(out, tasks[4], "KilledWorker: lost its worker 4 times")
    summary = command.write_summary(out, tasks, {"name": "test"})
    assert summary["counts"] == {"expected": 6, "finished": 0, "failed": 1, "missing": 5}
    assert summary["failed"] == [{"id": tasks[4].set_id, "seed": tasks[4].seed, "truth": {"causes": ["damping"]},
                                  "error": "KilledWorker: lost its worker 4 times"}]
    assert summary["confusion_matrix"]["matrix"] == {"damping": {"failed": 1}}
    assert command.finished_sets(out, tasks) == {}  # not done: a rerun tries it again
