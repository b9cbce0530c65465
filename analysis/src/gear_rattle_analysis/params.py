"""Rig parameters: schema with units and ranges, YAML loading, validation.

One schema serves the rig YAML files (``rigs/*.yaml``), the ``rig`` block of a
``gear-rattle-runset/1`` run-set and the simulated rig.  Every key carries its unit
in its name (``backlash_rad``), every value is checked against a physical range, and
any problem is one :class:`RigFileError` naming the file, the field and the value.

Values the seed paper (Ottewill, Neild, Wilson 2009) states are the defaults; the
values it leaves out are chosen here and justified next to each field:

* pressure angle 20 deg: the standard for module-6 spur gears (BS436);
* driven inertia ``I = c / (delta * Omega) = 0.007 / 2.7 = 2.593e-3 kg m^2``
  (Eq. 36 with the run-down damping and the quoted delta = 2.7 at Omega = 1 Hz);
* contact (mesh) torsional stiffness 259.3 N m/rad, i.e. kappa = k / (I Omega^2) = 1e5
  (Eq. 36): the paper's k is "the lumped torsional rigidity of the shaft assemblies";
  1e5 keeps kappa >> 4 pi^2 (the regime of Eqs. 47-48) and the 50 Hz contact mode is
  resolved by the 1 kHz encoders.  A stiffer, shaft-like 1e4 N m/rad (310 Hz) was tried:
  the simulated rig's fixed-step RK4 across contact switches is then only first-order
  accurate (1.3e-3 rad after 1 s with 10 substeps against 80), and event-located
  integration in the rig simulator is left open.  With 1e5 the contact mode sits among the
  mesh harmonics (18-72 Hz at 1 Hz), so tooth errors excite it: part of this rig's truth;
* contact damping 0.185 N m s/rad: a coefficient of restitution of about 0.7 for a
  dry steel tooth impact (zeta = 0.113 of the contact mode);
* restitution 0.7 for the impact law (Eqs. 49-50);
* drive side (motor rotor + shaft + gear) inertia 4e-3 kg m^2 and a PD servo of about
  30 Hz bandwidth (Kp = 142 N m/rad, Kd = 1.06 N m s/rad), torque limit 5.5 N m.

Required keys of a rig file (:data:`REQUIRED_SECTIONS`): ``format``; every key of ``rig:`` (the
measured gear pair; ``alignment_rad`` may be null) and of ``drive:`` (the servomotor, its gains
and the accepted forcing limits: a torque limit nobody wrote is a safety value, never a default).
``name`` and the sections ``model:`` (the modelling choices above), ``effects:`` (a simulated
rig's hidden truth, all off) and ``noise:`` are optional, key by key; a missing one takes the
value listed here.  The gear pair must mesh: the centre distance lies between the standard one
(pitch circles touching, ``module * teeth``) and the tip circles touching (``module * (teeth + 2)``).
A rig file is a regular file of at most :data:`MAX_RIG_FILE_BYTES` bytes of UTF-8 text.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import BadInputError, read_input_text

__all__ = [
    "RigFileError",
    "GearRig",
    "ModelChoices",
    "DriveParameters",
    "SimulatedEffects",
    "NoiseParameters",
    "RigConfig",
    "load_rig",
    "rig_from_mapping",
    "gear_rig_from_mapping",
    "REQUIRED_SECTIONS",
    "MAX_RIG_FILE_BYTES",
]

# sections of a rig file whose every key must be written (the others default key by key)
REQUIRED_SECTIONS = ("rig", "drive")
# largest rig file read (the seed rig's is 5 kB)
MAX_RIG_FILE_BYTES = 1 << 20


class RigFileError(BadInputError, ValueError):
    """A rig file or rig block is malformed: names the file, the field and the value."""

    def __init__(self, source: str, field_name: str, value: Any, reason: str) -> None:
        super().__init__(source, field_name, value, reason)


@dataclass(frozen=True)
class _Spec:
    unit: str
    low: float
    high: float
    doc: str
    integer: bool = False
    nullable: bool = False


def _spec(unit: str, low: float, high: float, doc: str, integer: bool = False, nullable: bool = False) -> dict:
    return {"spec": _Spec(unit, low, high, doc, integer, nullable)}


@dataclass(frozen=True)
class GearRig:
    """The measured gear pair: the keys of a run-set's ``rig`` block."""

    teeth: int = field(default=18, metadata=_spec("1", 6, 400, "teeth on each gear (1:1 pair)", True))
    module_m: float = field(default=0.006, metadata=_spec("m", 1e-4, 0.1, "gear module"))
    pressure_angle_rad: float = field(
        default=math.radians(20.0), metadata=_spec("rad", math.radians(10), math.radians(35), "standard pressure angle")
    )
    centre_distance_m: float = field(
        default=0.1115, metadata=_spec("m", 1e-3, 2.0, "actual centre distance (standard 0.108 + 3.5 mm)")
    )
    backlash_rad: float = field(
        default=0.03, metadata=_spec("rad", 1e-4, 0.5, "full backlash as a relative shaft angle (half = 0.015)")
    )
    eccentricity_drive_m: float = field(default=4.826e-5, metadata=_spec("m", 0.0, 1e-2, "drive gear eccentricity E1"))
    eccentricity_driven_m: float = field(
        default=5.588e-5, metadata=_spec("m", 0.0, 1e-2, "driven gear eccentricity E2")
    )
    alignment_rad: float | None = field(
        default=math.pi,
        metadata=_spec("rad", -2 * math.pi, 2 * math.pi, "alignment Psi of the eccentricities (null: unknown)", nullable=True),
    )
    damping_nms_per_rad: float = field(
        default=0.007, metadata=_spec("N m s/rad", 1e-6, 10.0, "viscous damping c of the driven shaft (run-down)")
    )
    driven_inertia_kgm2: float = field(
        default=2.593e-3, metadata=_spec("kg m^2", 1e-6, 10.0, "driven shaft + gear inertia I")
    )
    driven_mass_kg: float = field(default=0.54, metadata=_spec("kg", 0.0, 1e3, "driven gear mass m (gravity term)"))
    encoder_counts_per_rev: int = field(
        default=40000, metadata=_spec("counts/rev", 100, 1 << 30, "encoder counts per revolution", True)
    )
    sample_rate_hz: float = field(default=1000.0, metadata=_spec("Hz", 10.0, 1e6, "encoder sample rate"))

    # --- derived geometry (Section 3) -------------------------------------------------
    @property
    def half_backlash_rad(self) -> float:
        return 0.5 * self.backlash_rad

    @property
    def pitch_radius_m(self) -> float:
        """Standard pitch radius m z / 2 (0.054 m for the seed's gears)."""
        return 0.5 * self.module_m * self.teeth

    @property
    def base_radius_m(self) -> float:
        """Base circle radius r_b = r_pitch cos(xi) (0.05074 m for the seed's gears)."""
        return self.pitch_radius_m * math.cos(self.pressure_angle_rad)

    @property
    def half_centre_distance_m(self) -> float:
        """The paper's R: half the actual distance between the shaft centres."""
        return 0.5 * self.centre_distance_m

    @property
    def encoder_resolution_rad(self) -> float:
        return 2.0 * math.pi / self.encoder_counts_per_rev

    def delta(self, rotation_hz: float) -> float:
        """Non-dimensional damping delta = c / (I Omega), Eq. 36 (Omega in Hz)."""
        return self.damping_nms_per_rad / (self.driven_inertia_kgm2 * rotation_hz)


@dataclass(frozen=True)
class ModelChoices:
    """Values the seed leaves out, used by the model and by the simulated rig."""

    contact_stiffness_nm_per_rad: float = field(
        default=259.3, metadata=_spec("N m/rad", 1.0, 1e9, "lumped mesh torsional stiffness k (kappa = 1e5 at 1 Hz)")
    )
    contact_damping_nms_per_rad: float = field(
        default=0.185, metadata=_spec("N m s/rad", 0.0, 1e3, "mesh contact damping (restitution ~0.7)")
    )
    restitution: float = field(default=0.7, metadata=_spec("1", 0.0, 1.0, "coefficient of restitution (Eq. 50)"))
    gravity_m_per_s2: float = field(default=9.81, metadata=_spec("m/s^2", 0.0, 30.0, "gravity g (eta term)"))

    def with_contact_stiffness(self, stiffness_nm_per_rad: float) -> ModelChoices:
        """The same contact with stiffness ``k`` and the same damping ratio (restitution): ``c_c`` scales
        with ``sqrt(k)`` (the contact mode's damping ratio is ``c_c / (2 sqrt(k I))``)."""
        k = float(stiffness_nm_per_rad)
        scale = math.sqrt(k / self.contact_stiffness_nm_per_rad)
        return dataclasses.replace(self, contact_stiffness_nm_per_rad=k,
                                   contact_damping_nms_per_rad=self.contact_damping_nms_per_rad * scale)


@dataclass(frozen=True)
class DriveParameters:
    """Servomotor, drive-side inertia and the PD servo (Section 2.1)."""

    drive_inertia_kgm2: float = field(
        default=4.0e-3, metadata=_spec("kg m^2", 1e-6, 10.0, "motor rotor + drive shaft + drive gear inertia")
    )
    torque_limit_nm: float = field(default=5.5, metadata=_spec("N m", 0.01, 1e3, "servomotor torque limit"))
    servo_kp_nm_per_rad: float = field(default=142.0, metadata=_spec("N m/rad", 0.0, 1e6, "PD proportional gain"))
    servo_kd_nms_per_rad: float = field(default=1.06, metadata=_spec("N m s/rad", 0.0, 1e4, "PD derivative gain"))
    velocity_filter_hz: float = field(
        default=200.0, metadata=_spec("Hz", 1.0, 1e5, "first-order filter on the differentiated encoder angle")
    )
    control_rate_hz: float = field(default=1000.0, metadata=_spec("Hz", 10.0, 1e5, "servo loop rate"))
    max_eps_rad: float = field(default=0.8, metadata=_spec("rad", 0.0, 3.0, "largest forcing amplitude accepted"))
    max_rotation_hz: float = field(default=5.0, metadata=_spec("Hz", 0.0, 100.0, "largest rotation rate accepted"))
    max_acceleration_rad_per_s2: float = field(
        default=200.0, metadata=_spec("rad/s^2", 0.0, 1e6, "largest setpoint acceleration accepted")
    )


@dataclass(frozen=True)
class SimulatedEffects:
    """Effects the simulated rig can carry, each off by default.

    These are the *hidden truth* of a simulated rig.  The analysis never reads them.
    """

    tooth_error_rms_rad: float = field(
        default=0.0,
        metadata=_spec("rad", 0.0, 5e-3, "RMS of the static transmission error beyond the eccentricity sinusoid"),
    )
    tooth_error_seed: int = field(default=1, metadata=_spec("1", 0, 2**31 - 1, "seed of the tooth error profile", True))
    coulomb_friction_nm: float = field(
        default=0.0, metadata=_spec("N m", 0.0, 1.0, "dry friction torque on the driven shaft")
    )
    actual_damping_nms_per_rad: float | None = field(
        default=None, metadata=_spec("N m s/rad", 1e-6, 10.0, "true viscous damping if it differs from the rig file")
    )
    servo_bandwidth_hz: float | None = field(
        default=None,
        metadata=_spec("Hz", 0.05, 1e4, "second-order bandwidth limiting how the drive gear follows its command"),
    )
    drive_cogging_torque_nm: float = field(
        default=0.0, metadata=_spec("N m", 0.0, 5.0, "cogging torque amplitude on the drive motor (harmonic distortion)")
    )
    drive_cogging_order: int = field(
        default=2, metadata=_spec("1", 1, 400, "cycles of the cogging torque per drive revolution", True)
    )
    servo_delay_s: float = field(
        default=0.0, metadata=_spec("s", 0.0, 0.5, "pure delay of the drive's fluctuation behind its command")
    )
    actual_backlash_rad: float | None = field(
        default=None, metadata=_spec("rad", 1e-4, 0.5, "true full backlash if it differs from the rig file")
    )
    # an effect no candidate models (the analysis must call it unexplained, not name a cause)
    driven_torque_ripple_nm: float = field(
        default=0.0, metadata=_spec("N m", 0.0, 1.0, "torque ripple R sin(n theta2) on the driven shaft")
    )
    driven_torque_ripple_order: int = field(
        default=3, metadata=_spec("1", 2, 60, "order n of the driven shaft's torque ripple (per revolution)", True)
    )


@dataclass(frozen=True)
class NoiseParameters:
    seed: int = field(default=0, metadata=_spec("1", 0, 2**31 - 1, "seed of all simulated noise", True))
    torque_noise_nm: float = field(default=2e-3, metadata=_spec("N m", 0.0, 1.0, "white torque noise on the motor"))


@dataclass(frozen=True)
class RigConfig:
    """A whole rig file: the gear pair, model choices, drive, simulated effects, noise."""

    rig: GearRig = field(default_factory=GearRig)
    model: ModelChoices = field(default_factory=ModelChoices)
    drive: DriveParameters = field(default_factory=DriveParameters)
    effects: SimulatedEffects = field(default_factory=SimulatedEffects)
    noise: NoiseParameters = field(default_factory=NoiseParameters)
    name: str = "seed rig"

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format": "gear-rattle-rig/1", "name": self.name}
        for section in ("rig", "model", "drive", "effects", "noise"):
            out[section] = dataclasses.asdict(getattr(self, section))
        return out


_SECTIONS = {
    "rig": GearRig,
    "model": ModelChoices,
    "drive": DriveParameters,
    "effects": SimulatedEffects,
    "noise": NoiseParameters,
}


def _convert(cls: type, data: Mapping[str, Any], source: str, prefix: str) -> Any:
    if not isinstance(data, Mapping):
        raise RigFileError(source, prefix.rstrip("."), data, "expected a mapping of key: value")
    known = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in known:
            raise RigFileError(source, prefix + str(key), data[key], f"unknown key (known: {', '.join(known)})")
    values: dict[str, Any] = {}
    for name, fld in known.items():
        if name not in data:
            continue
        raw = data[name]
        spec = fld.metadata["spec"]
        optional = fld.default is None or spec.nullable
        if raw is None:
            if optional:
                values[name] = None
                continue
            raise RigFileError(source, prefix + name, raw, f"a value in {spec.unit} is required")
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise RigFileError(source, prefix + name, raw, "expected a number" + (
                f" in {spec.unit}" if spec.unit not in ("1", "") else " (dimensionless)"))
        try:
            value = float(raw)
        except OverflowError:  # an int beyond the float range
            value = math.inf
        if not math.isfinite(value):
            raise RigFileError(source, prefix + name, raw, "must be finite")
        if spec.integer:
            if value != int(value):
                raise RigFileError(source, prefix + name, raw, "must be a whole number")
            value = int(value)
        if not (spec.low <= value <= spec.high):
            raise RigFileError(
                source, prefix + name, raw, f"outside the physical range [{spec.low:g}, {spec.high:g}] {spec.unit}"
            )
        values[name] = value
    return cls(**values)


def _require_keys(cls: type, data: Mapping[str, Any], source: str, prefix: str) -> None:
    for fld in dataclasses.fields(cls):
        if fld.name not in data:
            raise RigFileError(source, prefix + fld.name, None, "missing key")


def _check_gear_pair(rig: GearRig, source: str) -> GearRig:
    """The teeth must mesh: standard centre distance <= centre distance <= tip circles touching."""
    low, high = rig.module_m * rig.teeth, rig.module_m * (rig.teeth + 2)
    if rig.centre_distance_m < low * (1.0 - 1e-12):
        raise RigFileError(source, "rig.centre_distance_m", rig.centre_distance_m,
                           f"below the standard centre distance module * teeth = {low:.6g} m (the pitch circles overlap)")
    if rig.centre_distance_m > high:
        raise RigFileError(source, "rig.centre_distance_m", rig.centre_distance_m,
                           f"above module * (teeth + 2) = {high:.6g} m (the tip circles do not reach: no mesh)")
    return rig


def gear_rig_from_mapping(data: Mapping[str, Any], source: str = "<rig>", *, required: bool = False) -> GearRig:
    """Build a :class:`GearRig` from a run-set ``rig`` block (all keys required if ``required``).

    Values are checked first (range, type), then missing keys, then that the gear pair meshes.
    """
    rig = _convert(GearRig, data, source, "rig.")
    if required:
        _require_keys(GearRig, data, source, "rig.")
    return _check_gear_pair(rig, source)


def rig_from_mapping(data: Mapping[str, Any], source: str = "<rig>") -> RigConfig:
    """Build a :class:`RigConfig` from the parsed contents of a rig file."""
    if not isinstance(data, Mapping):
        raise RigFileError(source, "<top>", type(data).__name__, "a rig file must be a mapping")
    if "format" not in data:
        raise RigFileError(source, "format", None, "missing key (expected 'gear-rattle-rig/1')")
    fmt = data["format"]
    if fmt != "gear-rattle-rig/1":
        raise RigFileError(source, "format", fmt, "expected 'gear-rattle-rig/1'")
    sections: dict[str, Any] = {}
    for key, value in data.items():
        if key in ("format", "name"):
            continue
        if key not in _SECTIONS:
            raise RigFileError(source, str(key), value, f"unknown section (known: {', '.join(_SECTIONS)})")
        sections[key] = _convert(_SECTIONS[key], {} if value is None else value, source, f"{key}.")
    for key in REQUIRED_SECTIONS:
        if key not in data:
            raise RigFileError(source, key, None, "missing section (every key of it is required)")
        _require_keys(_SECTIONS[key], data[key] or {}, source, f"{key}.")
    name = data.get("name", "unnamed rig")
    if not isinstance(name, str):
        raise RigFileError(source, "name", name, "expected a string")
    _check_gear_pair(sections["rig"], source)
    return RigConfig(name=name, **sections)


def load_rig(path: str | Path) -> RigConfig:
    """Load and validate a rig file (YAML, or JSON by suffix).

    Raises
    ------
    RigFileError
        The file is missing, unreadable, not YAML, or a field is unknown, missing,
        non-numeric, non-finite or outside its physical range.
    """
    path = Path(path)
    source = str(path)
    text = read_input_text(path, MAX_RIG_FILE_BYTES, lambda *fact: RigFileError(source, *fact))
    try:
        if path.suffix == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parser error becomes one clear line
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise RigFileError(source, "<file>", path.name, f"not valid YAML/JSON{where}") from None
    if data is None:
        raise RigFileError(source, "<file>", path.name, "the file is empty")
    return rig_from_mapping(data, source)
