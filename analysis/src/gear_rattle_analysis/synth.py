"""Synthesize "measured" run-sets from the simulated rig (hidden effects stay hidden).

Every run of an eps x phase sweep is simulated by :func:`rig_sim.simulate_run` (PD servo,
plant, encoders in compiled code; the kernels release the GIL, so two threads use both
cores) and written as a ``gear-rattle-runset/1`` directory by :func:`runset.write_runset`.

What the written run-set carries, and what it does not:

* ``rig`` block: the *nominal* :class:`params.GearRig` of the rig file only.  The hidden
  effects (``config.effects``: tooth errors, friction, actual damping, servo bandwidth) and
  the model choices (stiffness, contact damping) are never written; e.g.
  ``damping_nms_per_rad`` stays the rig file's value when an actual damping is hidden.
* angles: encoder counts times the resolution (quantised, unwrapped) plus a seeded,
  arbitrary constant offset per shaft per run (encoder zeros), written in fixed point with
  12 decimals (1e-12 rad, against a 1.6e-4 rad count), so the absolute level of
  the positive-drive flank is unknown to the analysis, as on a real rig.
* ``phase_rad``: the commanded phi of Eq. 1, absolute (relative to time 0 of the CSV,
  where the true drive angle is 0), not relative to the eccentricity sinusoid.
* each run starts in steady rotation on the positive-drive flank (no spin-up), time from 0.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .errors import BadInputError
from .motion import SweepSchedule
from .params import RigConfig
from .rig_sim import RunRecord, simulate_run
from .runset import write_runset

__all__ = ["SynthError", "synthesize_runset", "run_seeds"]


class SynthError(BadInputError, ValueError):
    """Invalid synthesis request: names the field and the value."""

    def __init__(self, field_name: str, value: object, reason: str) -> None:
        super().__init__("synthesize_runset", field_name, value, reason)


def run_seeds(seed: int, index: int) -> tuple[int, float, float]:
    """Per-run (noise seed, drive offset [rad], driven offset [rad]) from the set's seed."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0x5157]))
    noise_seed = int(rng.integers(0, 2**31 - 1))
    off = rng.uniform(-math.pi, math.pi, 2)
    return noise_seed, float(off[0]), float(off[1])


def synthesize_runset(
    config: RigConfig,
    eps_values: Sequence[float],
    phase_values: Sequence[float],
    rotation_hz: float = 1.0,
    baseline_s: float = 20.0,
    ramp_s: float = 2.0,
    forcing_s: float = 40.0,
    out_dir: str | os.PathLike = "runset",
    seed: int = 0,
    description: str | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    *,
    workers: int = 2,
    substeps: int = 10,
) -> Path:
    """Simulate an eps x phase sweep on the simulated rig and write it as a run-set.

    Parameters
    ----------
    config : RigConfig
        Rig file including the hidden effects (``config.effects``) and noise.
    eps_values, phase_values : sequence of float
        Forcing amplitudes and commanded phases phi of Eq. 1 [rad]; runs are ordered
        eps-major with ids like ``e0.430_p1.950``.
    rotation_hz : float
        Omega [Hz].
    baseline_s, ramp_s, forcing_s : float
        Durations [s] of the unforced baseline, the linear ramp of eps, the forcing.
    out_dir : path-like
        Directory to write (created).
    seed : int
        Seed of everything random in the set (torque noise, encoder offsets); the same seed
        gives identical files.
    description : str, optional
        Free text for ``runset.json`` (default names the rig, never the effects).
    progress : callable, optional
        ``progress(done, total, run_id)`` after each run is simulated.
    workers : int
        Threads (the compiled kernels release the GIL); default 2 = both cores.
    substeps : int
        RK4 substeps per control period.

    Returns
    -------
    Path
        The run-set directory.

    Raises
    ------
    SynthError
        The encoder sample rate is not an integer divisor of the control rate.
    MotionError
        Invalid eps, phase or durations.
    """
    sweep = SweepSchedule(eps_values, phase_values, rotation_hz, baseline_s, ramp_s, forcing_s)
    rig = config.rig
    ratio = config.drive.control_rate_hz / rig.sample_rate_hz
    decim = int(round(ratio))
    if decim < 1 or abs(ratio - decim) > 1e-9:
        raise SynthError(
            "rig.sample_rate_hz",
            rig.sample_rate_hz,
            f"must divide drive.control_rate_hz = {config.drive.control_rate_hz:g} Hz",
        )
    res = rig.encoder_resolution_rad
    total = len(sweep)
    seeds = [run_seeds(seed, i) for i in range(total)]

    def one(i: int) -> RunRecord:
        return simulate_run(config, sweep[i], seed=seeds[i][0], substeps=substeps)

    done = 0
    records: list[RunRecord | None] = [None] * total
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as pool:
        futures = {pool.submit(one, i): i for i in range(total)}
        for fut in futures:  # in submission order: deterministic
            i = futures[fut]
            records[i] = fut.result()
            done += 1
            if progress is not None:
                progress(done, total, sweep[i].run_id)

    entries = []
    for i, rec in enumerate(records):
        assert rec is not None
        _, off1, off2 = seeds[i]
        sel = slice(None, None, decim)
        arrays = {
            "time_s": rec.time_s[sel],
            "drive_angle_rad": rec.counts_drive[sel] * res + off1,
            "driven_angle_rad": rec.counts_driven[sel] * res + off2,
        }
        s = sweep[i]
        meta = {
            "id": s.run_id,
            "file": f"{s.run_id}.csv",
            "epsilon_rad": s.eps_rad,
            "phase_rad": s.phase_rad,
            "rotation_hz": s.rotation_hz,
            "baseline_s": s.baseline_s,
            "ramp_s": s.ramp_s,
            "forcing_s": s.forcing_s,
        }
        entries.append((meta, arrays))
    if description is None:
        description = (
            f"synthesized by gear_rattle_analysis.synth from rig '{config.name}': {len(sweep.eps_values_rad)} eps x "
            f"{len(sweep.phase_values_rad)} phases at {rotation_hz:g} Hz, seed {seed}"
        )
    return write_runset(out_dir, rig, entries, description, float_decimals=12)
