"""Hidden-effect scenarios: the simulated rig with one effect hidden, for blind tests and benchmarks.

A scenario is drawn from a seed: the effect (one of :data:`EFFECTS`, ``none`` included) and its
magnitude from the documented range below.  :func:`make_scenario_runset` writes the measured
data as a ``gear-rattle-runset/1`` directory whose ``runset.json`` carries only the nominal rig
block; the truth stays in the returned :class:`Scenario`, which the *test* keeps and the
analysis never sees.

Documented ranges (the seed's values where it gives them):

==================  =================================================  ==========================
effect              hidden magnitude                                   identified parameter, tolerance
==================  =================================================  ==========================
tooth_errors        STE RMS 1.0e-4 .. 1.5e-4 rad (the seed's profile   ``tooth_error_rms_rad``, +-30 %
                    error 5.1e-6 m and tooth-to-tooth error 7.6e-6 m
                    over r_b: 1.0e-4 and 1.5e-4 rad)
servo_tracking      servo bandwidth 4 .. 8 Hz (heavier drive side)     ``drive_tracking_gain`` within
                                                                       0.01 of the closed loop's
coulomb_friction    3e-3 .. 8e-3 N m (7-18 % of the viscous drag)       ``friction_torque_nm``, +-25 %
damping             0.75 .. 0.88 or 1.12 .. 1.3 x the rig file's        ``damping_nms_per_rad``, +-8 %
none                -                                                  no cause, abs(gain) < 0.15
==================  =================================================  ==========================

Below the tooth-error range the effect is still detected and named, but the held-out gain of the
Eq. 67 extension falls under 0.3 (measured: 0.26 at 8.9e-5 rad RMS, seed 11), so 1.0e-4 rad is the
lower end at which this analysis meets the blind tests' gain requirement (>= 0.3).

The sweep covers eps 0.41 .. 0.51 rad in five levels at four phases (so that some runs rattle even with the damping or
friction raised 30 %: eps_crit goes from 0.395 to about 0.49).

:func:`drive_backlash_scenario` builds the drive and backlash effects at a magnitude the caller states (the
tests place them on both sides of the detection limits): a cogging torque on the drive motor (harmonic
distortion of the drive motion, named ``servo_tracking``), a pure lag of the drive (``servo_tracking``)
and a true backlash other than the rig file's (``backlash``, identified as ``backlash_rad``).

A second rig, :func:`other_rig_config` (24 teeth, module 4 mm, 0.02 rad backlash, twice the
inertia and three times the damping, 16384 counts per revolution, 1.5 Hz rotation, alignment not
given in the run-set), checks that nothing in the analysis is tuned to the seed rig: its flights
cross the small backlash in ~50 samples, near the free-flight identification's 40-sample minimum
after trimming, and the tests guard that they are found.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .params import RigConfig, SimulatedEffects

__all__ = ["EFFECTS", "Scenario", "draw_scenario", "draw_compound_scenario", "draw_ripple_scenario",
           "RIPPLE_ORDERS", "small_sweep", "make_scenario_runset", "SWEEP_EPS_RAD", "SWEEP_PHASE_RAD",
           "DRIVE_BACKLASH_KINDS", "drive_backlash_scenario",
           "other_rig_config", "OTHER_RIG_ROTATION_HZ", "OTHER_RIG_EPS_RAD", "third_rig_config",
           "THIRD_RIG_ROTATION_HZ", "THIRD_RIG_EPS_RAD"]

EFFECTS = ("none", "tooth_errors", "servo_tracking", "coulomb_friction", "damping")
SWEEP_EPS_RAD = (0.41, 0.43, 0.45, 0.48, 0.51)
SWEEP_PHASE_RAD = (0.3, 1.9, 3.5, 5.1)


@dataclass(frozen=True)
class Scenario:
    """The hidden truth of one generated data set (kept by the test, never given to the analysis)."""

    effect: str
    magnitude: float
    effects: SimulatedEffects
    seed: int

    def expected_parameter(self, config: RigConfig, rotation_hz: float = 1.0) -> tuple[str, float] | None:
        """(report parameter name, value it should be identified as) for the hidden effect.

        ``rotation_hz``: the run-set's rotation rate (the servo's tracking gain is that of the
        closed loop at the forcing frequency, which is the rotation frequency).
        """
        if self.effect == "tooth_errors":
            return "tooth_error_rms_rad", self.magnitude
        if self.effect == "coulomb_friction":
            return "friction_torque_nm", self.magnitude
        if self.effect == "damping":
            return "damping_nms_per_rad", self.magnitude * config.rig.damping_nms_per_rad
        if self.effect == "backlash":
            return "backlash_rad", self.effects.actual_backlash_rad
        if self.effect == "servo_tracking":
            from .rig_sim import closed_loop_response

            cfg = dataclasses.replace(config, effects=self.effects)
            return "drive_tracking_gain", float(abs(closed_loop_response(cfg, rotation_hz)))
        return None


def other_rig_config() -> RigConfig:
    """A second simulated rig, unlike the seed's (see the module docstring); run it at 1.5 Hz."""
    base = RigConfig()
    r = base.rig
    rig = dataclasses.replace(r, teeth=24, module_m=0.004, centre_distance_m=24 * 0.004 + 0.0005, backlash_rad=0.02,
                              driven_inertia_kgm2=2.0 * r.driven_inertia_kgm2, damping_nms_per_rad=3.0 * r.damping_nms_per_rad,
                              encoder_counts_per_rev=16384, alignment_rad=1.0)
    return dataclasses.replace(base, rig=rig)


OTHER_RIG_ROTATION_HZ = 1.5
OTHER_RIG_EPS_RAD = (0.407, 0.422, 0.442, 0.474)  # 1.03 .. 1.2 x eps_crit (delta = 2.7 at 1.5 Hz)


def third_rig_config() -> RigConfig:
    """A third simulated rig for benchmarks (not in the tests): 30 teeth, module 5 mm, 0.04 rad
    backlash, 0.7 x the inertia and 0.6 x the damping of the seed rig, run at 0.8 Hz, where the
    mesh frequency (24 Hz) sits near the drive's servo resonance."""
    base = RigConfig()
    r = base.rig
    rig = dataclasses.replace(r, teeth=30, module_m=0.005, centre_distance_m=30 * 0.005 + 0.0004, backlash_rad=0.04,
                              driven_inertia_kgm2=0.7 * r.driven_inertia_kgm2,
                              damping_nms_per_rad=0.6 * r.damping_nms_per_rad, alignment_rad=2.2)
    return dataclasses.replace(base, rig=rig)


THIRD_RIG_ROTATION_HZ = 0.8
THIRD_RIG_EPS_RAD = (0.4307, 0.4516, 0.4767, 0.5018)  # 1.03 .. 1.2 x eps_crit (delta 2.89 at 0.8 Hz)


#: the drive and backlash effects of :func:`drive_backlash_scenario` and the cause each should be named
DRIVE_BACKLASH_KINDS = {"cogging": "servo_tracking", "lag": "servo_tracking", "backlash": "backlash"}


def drive_backlash_scenario(kind: str, magnitude: float, seed: int, config: RigConfig | None = None,
                            cogging_order: int = 2) -> Scenario:
    """A scenario with one drive or backlash effect of a stated magnitude (the tests choose it).

    ``cogging``: a cogging torque of ``magnitude`` N m at ``cogging_order`` cycles per drive
    revolution on the drive motor (harmonic distortion of the drive motion); ``lag``: the drive's
    fluctuation ``magnitude`` s late (a pure lag); ``backlash``: the true backlash ``magnitude`` times
    the rig file's (``config``'s).  ``Scenario.effect`` is the cause the analysis should name.
    """
    if kind not in DRIVE_BACKLASH_KINDS:
        raise ValueError(f"kind {kind!r} is not one of {tuple(DRIVE_BACKLASH_KINDS)}")
    if kind == "cogging":
        eff = SimulatedEffects(drive_cogging_torque_nm=float(magnitude), drive_cogging_order=int(cogging_order))
    elif kind == "lag":
        eff = SimulatedEffects(servo_delay_s=float(magnitude))
    else:
        eff = SimulatedEffects(actual_backlash_rad=float(magnitude) * (config or RigConfig()).rig.backlash_rad)
    return Scenario(DRIVE_BACKLASH_KINDS[kind], float(magnitude), eff, seed)


def draw_scenario(effect: str, seed: int, config: RigConfig | None = None) -> Scenario:
    """Draw the magnitude of ``effect`` from its documented range with ``seed`` (damping relative to ``config``)."""
    if effect not in EFFECTS:
        raise ValueError(f"effect {effect!r} is not one of {EFFECTS}")
    rng = np.random.default_rng(seed)
    if effect == "none":
        return Scenario(effect, 0.0, SimulatedEffects(), seed)
    if effect == "tooth_errors":
        m = float(rng.uniform(1.0e-4, 1.5e-4))
        return Scenario(effect, m, SimulatedEffects(tooth_error_rms_rad=m, tooth_error_seed=int(rng.integers(1, 2**30))),
                        seed)
    if effect == "servo_tracking":
        m = float(rng.uniform(4.0, 8.0))
        return Scenario(effect, m, SimulatedEffects(servo_bandwidth_hz=m), seed)
    if effect == "coulomb_friction":
        m = float(rng.uniform(3e-3, 8e-3))
        return Scenario(effect, m, SimulatedEffects(coulomb_friction_nm=m), seed)
    low = bool(rng.integers(0, 2))
    m = float(rng.uniform(0.75, 0.88) if low else rng.uniform(1.12, 1.3))
    c_rig = (config or RigConfig()).rig.damping_nms_per_rad
    return Scenario(effect, m, SimulatedEffects(actual_damping_nms_per_rad=m * c_rig), seed)


def draw_compound_scenario(effects: tuple[str, ...], seed: int, config: RigConfig | None = None) -> Scenario:
    """Several effects at once, each drawn from its documented range (seeds ``seed``, ``seed + 1``, ...);
    the scenario's ``effect`` is their names joined by ``+`` in the order given, ``magnitude`` the first's."""
    if len(effects) < 2 or len(set(effects)) != len(effects) or "none" in effects:
        raise ValueError(f"a compound scenario needs two or more distinct effects other than none, got {effects!r}")
    default = SimulatedEffects()
    merged: dict = {}
    parts = [draw_scenario(e, seed + i, config) for i, e in enumerate(effects)]
    for part in parts:
        for f in dataclasses.fields(SimulatedEffects):
            v = getattr(part.effects, f.name)
            if v != getattr(default, f.name):
                merged[f.name] = v
    return Scenario("+".join(effects), parts[0].magnitude, SimulatedEffects(**merged), seed)


#: orders of the driven shaft's torque ripple drawn by :func:`draw_ripple_scenario` (per revolution)
RIPPLE_ORDERS = (3, 4, 5)


def draw_ripple_scenario(seed: int, config: RigConfig | None = None) -> Scenario:
    """A torque ripple ``R sin(n theta2)`` on the driven shaft (an effect no candidate models):
    ``R`` 0.011 .. 0.018 N m (0.25 .. 0.4 x the seed rig's viscous drag torque at 1 Hz), ``n`` one of
    :data:`RIPPLE_ORDERS`.  ``effect`` is ``"driven_torque_ripple"``, ``magnitude`` ``R`` [N m].
    ``config`` is accepted for symmetry with :func:`draw_scenario` (the range is absolute)."""
    rng = np.random.default_rng(seed)
    del config
    m = float(rng.uniform(0.011, 0.018))
    order = int(rng.choice(RIPPLE_ORDERS))
    return Scenario("driven_torque_ripple", m,
                    SimulatedEffects(driven_torque_ripple_nm=m, driven_torque_ripple_order=order), seed)


def small_sweep(other_rig: bool = False) -> dict:
    """:func:`make_scenario_runset` keywords of the small sets of the compound and ripple tests and
    benchmark: 12 runs (three eps levels at four phases), 4 s baseline, 1 s ramp, 10 s forcing; the seed
    rig at 1 Hz, or the other rig at 1.5 Hz, its three lowest eps levels, alignment not given."""
    kw = {"eps_values": (0.42, 0.45, 0.49), "phase_values": SWEEP_PHASE_RAD, "baseline_s": 4.0, "ramp_s": 1.0,
          "forcing_s": 10.0}
    if other_rig:
        kw.update(eps_values=OTHER_RIG_EPS_RAD[:3], rotation_hz=OTHER_RIG_ROTATION_HZ, alignment_in_runset=False,
                  config=other_rig_config())
    return kw


def make_scenario_runset(
    scenario: Scenario,
    out_dir: str | Path,
    config: RigConfig | None = None,
    baseline_s: float = 4.0,
    ramp_s: float = 1.0,
    forcing_s: float = 14.0,
    eps_values=SWEEP_EPS_RAD,
    phase_values=SWEEP_PHASE_RAD,
    rotation_hz: float = 1.0,
    alignment_in_runset: bool = True,
) -> Path:
    """Simulate the scenario's sweep and write it as a run-set (nominal rig block only).

    ``alignment_in_runset=False`` writes ``alignment_rad: null`` (Psi unknown to the analysis).
    """
    import json

    from .synth import synthesize_runset

    base = config or RigConfig()
    cfg = dataclasses.replace(base, effects=scenario.effects,
                              noise=dataclasses.replace(base.noise, seed=scenario.seed))
    out = synthesize_runset(cfg, list(eps_values), list(phase_values), rotation_hz, baseline_s, ramp_s, forcing_s,
                            out_dir, seed=scenario.seed, description="hidden-effect scenario (truth withheld)")
    if not alignment_in_runset:
        path = Path(out) / "runset.json"
        doc = json.loads(path.read_text())
        doc["rig"]["alignment_rad"] = None
        path.write_text(json.dumps(doc, indent=1))
    return out

