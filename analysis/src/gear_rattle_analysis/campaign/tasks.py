"""One campaign task, as it runs on a worker: generate a run-set from its seed, analyse it.

:func:`run_set` is the function the cluster runs.  It takes a task as plain JSON data
(:meth:`gear_rattle_analysis.campaign.spec.SetTask.to_json`), simulates the run-set into a
worker-local temporary directory (:func:`generate_runset`), analyses it through the same path as
``./rattle analyse`` (:func:`gear_rattle_analysis.batch.analyse_to_files`) and returns the
report's files, the log and the timing to the client, which stores them: workers need no shared
file system.  The run-set itself is not returned (it is regenerated identically from the task).
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["generate_runset", "run_set", "truth_of"]


def truth_of(task: dict) -> dict:
    """The hidden truth of a task: simulator, rig, causes and their magnitudes (units in docs/campaigns.md),
    and the effects' settings (``options``) when it has any."""
    truth = {"simulator": task["simulator"]["name"], "rig": task["rig_name"], "causes": list(task["causes"]),
             "label": "+".join(task["causes"]) or "none", "magnitudes": dict(task["magnitudes"]),
             "rotation_hz": task["rotation_hz"], "alignment_known": task["alignment_known"]}
    if task.get("options"):
        truth["options"] = dict(task["options"])
    return truth


def generate_runset(task: dict, out_dir: str | Path) -> Path:
    """Simulate the task's run-set (deterministic from its seed) into ``out_dir``; return the directory."""
    if task["simulator"]["name"] == "foreign_rig":
        return _foreign_runset(task, Path(out_dir))
    return _simulated_rig_runset(task, Path(out_dir))


def _simulated_rig_runset(task: dict, out_dir: Path) -> Path:
    from ..hidden import Scenario, make_scenario_runset
    from ..params import SimulatedEffects, rig_from_mapping

    config = rig_from_mapping(task["rig_config"], task["rig_name"])
    m, options = task["magnitudes"], task.get("options", {})
    if "drive_harmonic" in m:
        raise ValueError("the simulated rig cannot make drive_harmonic (its drive distortion is drive_cogging)")
    effects = SimulatedEffects(
        tooth_error_rms_rad=m.get("tooth_errors", 0.0), tooth_error_seed=task["tooth_error_seed"],
        coulomb_friction_nm=m.get("coulomb_friction", 0.0),
        actual_damping_nms_per_rad=m["damping"] * config.rig.damping_nms_per_rad if "damping" in m else None,
        servo_bandwidth_hz=m.get("servo_tracking"),
        actual_backlash_rad=m["backlash"] * config.rig.backlash_rad if "backlash" in m else None,
        servo_delay_s=m.get("servo_delay", 0.0),
        drive_cogging_torque_nm=m.get("drive_cogging", 0.0), drive_cogging_order=options.get("cogging_order", 2),
        driven_torque_ripple_nm=m.get("driven_torque_ripple", 0.0),
        driven_torque_ripple_order=options.get("ripple_order", 3))
    label = "+".join(task["causes"]) or "none"
    scenario = Scenario(label, float(next(iter(m.values()), 0.0)), effects, task["seed"])
    grid = task["grid"]
    return Path(make_scenario_runset(scenario, out_dir, config, grid["baseline_s"], grid["ramp_s"], grid["forcing_s"],
                                     grid["eps_rad"], grid["phase_rad"], task["rotation_hz"], task["alignment_known"]))


def _foreign_runset(task: dict, out_dir: Path) -> Path:
    import json

    from ..params import rig_from_mapping
    from ..simulators import foreign_rig as fr

    config = rig_from_mapping(task["rig_config"], task["rig_name"])
    rig = fr.Rig(**{f.name: getattr(config.rig, f.name) for f in dataclasses.fields(fr.Rig)})
    options = task["simulator"]
    phys = fr.Physics(ste_model=options.get("ste_model", "paper"),
                      random_start_angle=options.get("random_start_angle", False))
    m, options = task["magnitudes"], task.get("options", {})
    if "drive_cogging" in m:
        raise ValueError("the foreign rig cannot make drive_cogging (a displacement drive: its distortion is "
                         "drive_harmonic)")
    hidden = fr.Hidden(effect="+".join(task["causes"]) or "none", tooth_error_rms_rad=m.get("tooth_errors", 0.0),
                       servo_bandwidth_hz=m.get("servo_tracking", 0.0), friction_torque_nm=m.get("coulomb_friction", 0.0),
                       damping_factor=m.get("damping", 1.0), tooth_seed=task["tooth_error_seed"],
                       backlash_rad=m["backlash"] * rig.backlash_rad if "backlash" in m else 0.0,
                       drive_delay_s=m.get("servo_delay", 0.0), drive_harmonic2_fraction=m.get("drive_harmonic", 0.0),
                       driven_torque_ripple_nm=m.get("driven_torque_ripple", 0.0),
                       driven_torque_ripple_order=options.get("ripple_order", 3))
    sim = fr.ForeignRig(rig, hidden, phys)
    grid = task["grid"]
    runs, arrays = [], []
    for i, (eps, phase) in enumerate((e, p) for e in grid["eps_rad"] for p in grid["phase_rad"]):
        run = fr.RunSpec(f"r{i:02d}", eps, phase % (2 * math.pi), task["rotation_hz"], grid["baseline_s"],
                         grid["ramp_s"], grid["forcing_s"])
        rng = np.random.default_rng([task["seed"], i, 104729])
        start = float(rng.uniform(0, 2 * math.pi)) if phys.random_start_angle else 0.0
        t, th1, th2 = sim.simulate_true(run, start_angle_rad=start)
        arrays.append((t, sim.encoder(th1, rng), sim.encoder(th2, rng)))
        runs.append(run)
    fr.write_runset(out_dir, rig, runs, arrays, description=f"campaign run-set, {len(runs)} runs (truth withheld)")
    if not task["alignment_known"]:
        path = out_dir / "runset.json"
        doc = json.loads(path.read_text())
        doc["rig"]["alignment_rad"] = None
        path.write_text(json.dumps(doc, indent=1))
    return out_dir


def run_set(task: dict) -> dict:
    """Generate and analyse one run-set; return its report files, log and timing (runs on a worker).

    Returns
    -------
    dict
        ``id``, ``seconds`` (``generate_s``, ``analyse_s``, ``total_s``), ``worker`` (host:pid),
        ``files`` (report file name -> bytes), ``log`` (what the analysis printed), ``error``
        (one line when the analysis refused the input, else None).
    """
    from ..batch import analyse_to_files

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"rattle-set-{task['set_id']}-") as tmp:
        runset = generate_runset(task, Path(tmp) / "runset")
        t1 = time.perf_counter()
        result = analyse_to_files(runset, Path(tmp) / "report", model_periods=task["analysis"].get("model_periods", 30))
    t2 = time.perf_counter()
    result.update(id=task["set_id"], worker=f"{socket.gethostname()}:{os.getpid()}",
                  seconds={"generate_s": t1 - t0, "analyse_s": t2 - t1, "total_s": t2 - t0})
    return result
