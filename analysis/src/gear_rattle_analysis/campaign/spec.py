"""The campaign SPEC (``gear-rattle-campaign/1``, YAML): schema, validation and expansion into tasks.

The schema is documented in ``docs/campaigns.md``.  :func:`load_spec` validates the whole file
before any work starts: an unknown key or effect, a missing key, a value of the wrong type or out
of its bounds raises :class:`CampaignSpecError`, one line naming the file, the field and the value.
:func:`expand_tasks` turns the spec into one :class:`SetTask` per run-set, in a fixed order
(rigs, then simulators, then effect entries, then the count); set ``i`` gets the seed
``seed + i`` and its effect magnitudes are drawn from that seed here, so that each task (its
truth included) is deterministic from the spec and its seed.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..params import RigFileError

__all__ = ["CampaignSpecError", "CampaignSpec", "SetTask", "CAUSES", "SIMULATORS", "REPORT_CAUSE", "CANDIDATES",
           "SUPPORTED_BY", "EFFECT_OPTIONS", "load_spec", "parse_spec", "expand_tasks", "draw_magnitude",
           "expected_causes"]

#: effects an effect entry may hide (``none``: no effect)
CAUSES = ("none", "tooth_errors", "servo_tracking", "coulomb_friction", "damping", "backlash", "servo_delay",
          "drive_harmonic", "drive_cogging", "driven_torque_ripple")
#: the simulators a spec may name
SIMULATORS = ("simulated_rig", "foreign_rig")
#: per effect: (unit and meaning of the magnitude, lowest, highest, default distribution)
MAGNITUDES: dict[str, tuple[str, float, float, dict]] = {
    "tooth_errors": ("rad, RMS of the tooth-error STE", 1e-6, 5e-3, {"uniform": [1.0e-4, 1.5e-4]}),
    "servo_tracking": ("Hz, drive servo bandwidth", 0.05, 1e4, {"uniform": [4.0, 8.0]}),
    "coulomb_friction": ("N m, dry friction torque", 1e-6, 1.0, {"uniform": [3e-3, 8e-3]}),
    "damping": ("1, true damping / the rig's damping", 0.1, 10.0, {"bands": [[0.75, 0.88], [1.12, 1.3]]}),
    "backlash": ("1, true full backlash / the rig's backlash", 0.5, 2.0, {"bands": [[0.85, 0.95], [1.05, 1.15]]}),
    "servo_delay": ("s, pure delay of the drive's fluctuation", 1e-5, 0.5, {"uniform": [0.02, 0.05]}),
    "drive_harmonic": ("1, second harmonic of the drive's fluctuation, share of eps", 1e-4, 0.5,
                       {"uniform": [0.02, 0.05]}),
    "drive_cogging": ("N m, cogging torque on the drive motor", 1e-4, 5.0, {"uniform": [0.15, 0.5]}),
    "driven_torque_ripple": ("N m, torque ripple on the driven shaft", 1e-6, 1.0, {"uniform": [0.011, 0.018]}),
}
#: the report cause that names each effect (``unexplained``: an effect no candidate models)
REPORT_CAUSE = {"tooth_errors": "tooth_errors", "servo_tracking": "servo_tracking",
                "coulomb_friction": "coulomb_friction", "damping": "damping", "backlash": "backlash",
                "servo_delay": "servo_tracking", "drive_harmonic": "servo_tracking", "drive_cogging": "servo_tracking",
                "driven_torque_ripple": "unexplained"}
#: the report's candidate causes
CANDIDATES = ("tooth_errors", "servo_tracking", "coulomb_friction", "damping", "backlash")
#: effects only one simulator can make (the others: both)
SUPPORTED_BY = {"drive_harmonic": ("foreign_rig",), "drive_cogging": ("simulated_rig",)}
#: optional keys of an effect entry: key -> (the effect it needs, lowest, highest, default)
EFFECT_OPTIONS = {"ripple_order": ("driven_torque_ripple", 2, 60, 3), "cogging_order": ("drive_cogging", 1, 400, 2)}
BUILTIN_RIGS = ("seed", "other", "third")
#: keys a rig entry may vary besides the rig block's own keys
RIG_RUN_KEYS = ("rotation_hz",)
_NAME = re.compile(r"^[A-Za-z0-9_.]+$")
_TOP_KEYS = {"format": False, "name": True, "seed": True, "retries": False, "rigs": True, "simulators": True,
             "effects": True, "grid": True, "analysis": False}
#: largest SPEC file read
MAX_SPEC_BYTES = 1 << 20
_FOREIGN_OPTIONS = {"ste_model": ("paper", "involute"), "random_start_angle": (True, False)}


class CampaignSpecError(RigFileError):
    """A campaign SPEC is malformed: names the file, the field and the value (``source``,
    ``field_name``, ``value``, ``reason``, as for a rig file)."""


@dataclass(frozen=True)
class SetTask:
    """One run-set of a campaign: everything a worker needs, as plain JSON-able data."""

    set_id: str
    seed: int
    rig_name: str
    rig_config: dict
    rotation_hz: float
    alignment_known: bool
    simulator: dict
    causes: tuple[str, ...]
    magnitudes: dict
    tooth_error_seed: int
    grid: dict
    analysis: dict
    #: the effects' further settings (``ripple_order``, ``cogging_order``), only those of its effects
    options: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The task as a JSON mapping (stored with the set, compared on resume; ``options`` only when set)."""
        out = dataclasses.asdict(self)
        out["causes"] = list(self.causes)
        if not self.options:
            del out["options"]
        return out

    @property
    def label(self) -> str:
        """The truth as one label: the causes joined by ``+``, or ``none``."""
        return "+".join(self.causes) or "none"


@dataclass(frozen=True)
class CampaignSpec:
    """A validated SPEC."""

    source: str
    name: str
    seed: int
    retries: int
    rigs: list[dict]
    simulators: list[dict]
    effects: list[dict]
    grid: dict
    analysis: dict = field(default_factory=dict)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a SPEC file (YAML); raise :class:`CampaignSpecError` on any fault."""
    from ..errors import read_input_text

    path = Path(path)
    source = str(path)
    text = read_input_text(path, MAX_SPEC_BYTES, lambda *fact: CampaignSpecError(source, *fact))
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise CampaignSpecError(source, "<file>", source, f"not valid YAML{where}") from None
    return parse_spec(data, source, path.parent)


def parse_spec(data: Any, source: str = "<spec>", base_dir: Path | None = None) -> CampaignSpec:
    """Validate the parsed contents of a SPEC (rig files are resolved against ``base_dir``)."""
    if not isinstance(data, Mapping):
        raise CampaignSpecError(source, "<top>", type(data).__name__, "a campaign spec must be a mapping")
    _check_keys(data, _TOP_KEYS, source, "")
    fmt = data.get("format", "gear-rattle-campaign/1")
    if fmt != "gear-rattle-campaign/1":
        raise CampaignSpecError(source, "format", fmt, "expected 'gear-rattle-campaign/1'")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise CampaignSpecError(source, "name", name, "expected a non-empty string")
    seed = _integer(data["seed"], source, "seed", 0, 2**31 - 1)
    retries = _integer(data.get("retries", 2), source, "retries", 0, 20)
    rigs = _rigs(data["rigs"], source, base_dir or Path.cwd())
    simulators = _simulators(data["simulators"], source)
    effects = _effects(data["effects"], source, [s["name"] for s in simulators])
    grid = _grid(data["grid"], source)
    analysis = _analysis(data.get("analysis") or {}, source)
    spec = CampaignSpec(source, name, seed, retries, rigs, simulators, effects, grid, analysis)
    _check_runs_fit(spec)
    return spec


# ----------------------------------------------------------------------------- field checks
def _check_keys(data: Mapping, keys: Mapping[str, bool], source: str, prefix: str) -> None:
    for key in data:
        if key not in keys:
            raise CampaignSpecError(source, prefix + str(key), data[key], f"unknown key (known: {', '.join(keys)})")
    for key, required in keys.items():
        if required and key not in data:
            raise CampaignSpecError(source, prefix + key, None, "missing key")


def _number(value: Any, source: str, name: str, low: float, high: float, unit: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(float(value)):
        raise CampaignSpecError(source, name, value, "expected a finite number" + (f" in {unit}" if unit else ""))
    if not low <= float(value) <= high:
        raise CampaignSpecError(source, name, value, f"outside [{low:g}, {high:g}]" + (f" {unit}" if unit else ""))
    return float(value)


def _integer(value: Any, source: str, name: str, low: int, high: int) -> int:
    number = _number(value, source, name, low, high)
    if number != int(number):
        raise CampaignSpecError(source, name, value, "must be a whole number")
    return int(number)


def _mapping(value: Any, source: str, name: str) -> Mapping:
    if not isinstance(value, Mapping):
        raise CampaignSpecError(source, name, value, "expected a mapping of key: value")
    return value


def _list(value: Any, source: str, name: str) -> list:
    if not isinstance(value, list) or not value:
        raise CampaignSpecError(source, name, value, "expected a non-empty list")
    return value


def _numbers(value: Any, source: str, name: str, low: float, high: float, unit: str) -> list[float]:
    return [_number(v, source, f"{name}[{i}]", low, high, unit) for i, v in enumerate(_list(value, source, name))]


# ----------------------------------------------------------------------------- rigs
def _rigs(value: Any, source: str, base_dir: Path) -> list[dict]:
    from ..params import RigConfig, SimulatedEffects, load_rig

    rigs: list[dict] = []
    for i, entry in enumerate(_list(value, source, "rigs")):
        where = f"rigs[{i}]"
        entry = _mapping(entry, source, where)
        _check_keys(entry, {"name": True, "file": False, "builtin": False, "rotation_hz": False, "rig": False,
                            "alignment_known": False, "vary": False}, source, where + ".")
        name = entry["name"]
        if not isinstance(name, str) or not _NAME.match(name):
            raise CampaignSpecError(source, where + ".name", name, "expected letters, digits, '_' or '.'")
        if "file" in entry and "builtin" in entry:
            raise CampaignSpecError(source, where + ".file", entry["file"], "give either file or builtin, not both")
        if "file" in entry:
            path = base_dir / str(entry["file"])
            try:
                config = load_rig(path)
            except RigFileError as exc:
                raise CampaignSpecError(source, where + ".file", str(entry["file"]), str(exc)) from None
            if config.effects != SimulatedEffects():
                raise CampaignSpecError(source, where + ".file", str(entry["file"]),
                                        "its effects section must be off (the spec's effects set the hidden truth)")
        else:
            config = _builtin_rig(entry.get("builtin", "seed"), source, where + ".builtin") or RigConfig()
        alignment_known = entry.get("alignment_known", True)
        if not isinstance(alignment_known, bool):
            raise CampaignSpecError(source, where + ".alignment_known", alignment_known, "expected true or false")
        base = {"rotation_hz": entry.get("rotation_hz", _builtin_rotation(entry.get("builtin", "seed"))),
                "rig": dict(_mapping(entry.get("rig") or {}, source, where + ".rig"))}
        for k, combo in enumerate(_variations(entry.get("vary"), source, where + ".vary")):
            rig_name = name if not combo else f"{name}.v{k:02d}"
            overrides = dict(base["rig"])
            overrides.update({key: v for key, v in combo.items() if key not in RIG_RUN_KEYS})
            rotation = combo.get("rotation_hz", base["rotation_hz"])
            rigs.append(_one_rig(config, rig_name, overrides, rotation, alignment_known, combo, source, where))
    names = [r["name"] for r in rigs]
    for n in names:
        if names.count(n) > 1:
            raise CampaignSpecError(source, "rigs", n, "rig names must be distinct")
    return rigs


def _builtin_rig(name: Any, source: str, where: str):
    from .. import hidden

    if name not in BUILTIN_RIGS:
        raise CampaignSpecError(source, where, name, f"unknown built-in rig (known: {', '.join(BUILTIN_RIGS)})")
    return {"seed": None, "other": hidden.other_rig_config(), "third": hidden.third_rig_config()}[name]


def _builtin_rotation(name: Any) -> float:
    from .. import hidden

    return {"other": hidden.OTHER_RIG_ROTATION_HZ, "third": hidden.THIRD_RIG_ROTATION_HZ}.get(name, 1.0)


def _variations(value: Any, source: str, where: str) -> list[dict]:
    if value is None:
        return [{}]
    if isinstance(value, list):  # explicit variations, each a mapping of keys that go together
        return [dict(_mapping(v, source, f"{where}[{i}]")) for i, v in enumerate(_list(value, source, where))]
    value = _mapping(value, source, where)
    keys = list(value)
    lists = [_list(value[k], source, f"{where}.{k}") for k in keys]
    return [dict(zip(keys, combo)) for combo in itertools.product(*lists)]


def _one_rig(config, name: str, overrides: dict, rotation: Any, alignment_known: bool, combo: dict,
             source: str, where: str) -> dict:
    from ..params import rig_from_mapping

    mapping = config.to_mapping()
    mapping["rig"].update(overrides)
    mapping["name"] = name
    try:
        rig_config = rig_from_mapping(mapping, source)
    except RigFileError as exc:
        key = exc.field_name.split(".", 1)[-1]
        field_name = f"{where}.vary.{key}" if key in combo else f"{where}.rig.{key}"
        raise CampaignSpecError(source, field_name, exc.value, exc.reason) from None
    rotation_name = f"{where}.vary.rotation_hz" if "rotation_hz" in combo else f"{where}.rotation_hz"
    rotation_hz = _number(rotation, source, rotation_name, 0.05, rig_config.drive.max_rotation_hz, "Hz")
    return {"name": name, "config": rig_config.to_mapping(), "rotation_hz": rotation_hz,
            "alignment_known": alignment_known, "variation": combo, "where": where}


# ----------------------------------------------------------------------------- simulators, effects
def _simulators(value: Any, source: str) -> list[dict]:
    out = []
    for i, entry in enumerate(_list(value, source, "simulators")):
        where = f"simulators[{i}]"
        entry = {"name": entry} if isinstance(entry, str) else dict(_mapping(entry, source, where))
        if entry.get("name") not in SIMULATORS:
            raise CampaignSpecError(source, where + ".name", entry.get("name"),
                                    f"unknown simulator (known: {', '.join(SIMULATORS)})")
        allowed = {"name": True, **({k: False for k in _FOREIGN_OPTIONS} if entry["name"] == "foreign_rig" else {})}
        _check_keys(entry, allowed, source, where + ".")
        for key, choices in _FOREIGN_OPTIONS.items():
            if key in entry and entry[key] not in choices:
                raise CampaignSpecError(source, f"{where}.{key}", entry[key], f"expected one of {list(choices)}")
        out.append(entry)
    return out


def _effects(value: Any, source: str, simulator_names: list[str]) -> list[dict]:
    out = []
    for i, entry in enumerate(_list(value, source, "effects")):
        where = f"effects[{i}]"
        entry = _mapping(entry, source, where)
        _check_keys(entry, {"cause": True, "count": True, "magnitude": False, "simulators": False,
                            **{k: False for k in EFFECT_OPTIONS}}, source, where + ".")
        causes = entry["cause"] if isinstance(entry["cause"], list) else [entry["cause"]]
        for cause in causes:
            if cause not in CAUSES:
                raise CampaignSpecError(source, where + ".cause", cause, f"unknown effect (known: {', '.join(CAUSES)})")
        if "none" in causes and len(causes) > 1 or len(set(causes)) != len(causes):
            raise CampaignSpecError(source, where + ".cause", entry["cause"], "a compound draw names distinct effects")
        causes = [c for c in causes if c != "none"]
        count = _integer(entry["count"], source, where + ".count", 1, 100000)
        out.append({"causes": causes, "count": count,
                    "simulators": _entry_simulators(entry, causes, simulator_names, source, where),
                    "options": _effect_options(entry, causes, source, where),
                    "distributions": _distributions(entry.get("magnitude"), causes, source, where + ".magnitude")})
    return out


def _entry_simulators(entry: Mapping, causes: list[str], simulator_names: list[str], source: str,
                      where: str) -> list[str]:
    """The simulators an effect entry runs on (its ``simulators`` key, default all); each must make its effects."""
    names = list(dict.fromkeys(simulator_names))
    if "simulators" in entry:
        chosen = _list(entry["simulators"], source, where + ".simulators")
        for k, name in enumerate(chosen):
            if name not in names:
                raise CampaignSpecError(source, f"{where}.simulators[{k}]", name,
                                        f"not a simulator of this spec (its simulators: {', '.join(names)})")
        names = [n for n in names if n in chosen]
    for cause in causes:
        for name in names:
            if name not in SUPPORTED_BY.get(cause, SIMULATORS):
                field_name = where + (".simulators" if "simulators" in entry else ".cause")
                other = {"drive_harmonic": "drive_cogging", "drive_cogging": "drive_harmonic"}.get(cause)
                hint = f"; on the {name} use {other}" if other else ""
                raise CampaignSpecError(source, field_name, entry.get("simulators", cause),
                                        f"the {name} cannot make {cause} (only {', '.join(SUPPORTED_BY[cause])}; "
                                        f"restrict the entry with simulators: [...]{hint})")
    return names


def _effect_options(entry: Mapping, causes: list[str], source: str, where: str) -> dict:
    """The entry's effect settings: each given key (its effect must be drawn), the defaults of the others."""
    options = {}
    for key, (cause, low, high, default) in EFFECT_OPTIONS.items():
        if key in entry and cause not in causes:
            raise CampaignSpecError(source, f"{where}.{key}", entry[key], f"applies to the effect {cause} only")
        if cause in causes:
            options[key] = _integer(entry.get(key, default), source, f"{where}.{key}", low, high)
    return options


def expected_causes(causes: list[str] | tuple[str, ...]) -> list[str]:
    """The report causes that name a truth's effects, sorted (``[]`` for none; ``unexplained`` for an
    effect no candidate models)."""
    return sorted({REPORT_CAUSE[c] for c in causes})


def _distributions(value: Any, causes: list[str], source: str, where: str) -> dict:
    if not causes:
        if value is not None:
            raise CampaignSpecError(source, where, value, "cause 'none' has no magnitude")
        return {}
    if value is None:
        return {c: MAGNITUDES[c][3] for c in causes}
    if len(causes) == 1 and not (isinstance(value, Mapping) and set(value) <= set(CAUSES)):
        return {causes[0]: _distribution(value, causes[0], source, where)}
    value = _mapping(value, source, where)
    _check_keys(value, {c: False for c in causes}, source, where + ".")
    return {c: _distribution(value[c], c, source, f"{where}.{c}") if c in value else MAGNITUDES[c][3] for c in causes}


def _distribution(value: Any, cause: str, source: str, where: str) -> dict:
    unit, low, high, _ = MAGNITUDES[cause]
    if not isinstance(value, Mapping):
        return {"value": _number(value, source, where, low, high, unit)}
    if len(value) != 1:
        raise CampaignSpecError(source, where, dict(value), "expected one of value, values, uniform, loguniform, bands")
    (kind, arg), = value.items()
    name = f"{where}.{kind}"
    if kind == "value":
        return {"value": _number(arg, source, name, low, high, unit)}
    if kind == "values":
        return {"values": _numbers(arg, source, name, low, high, unit)}
    if kind in ("uniform", "loguniform"):
        return {kind: _interval(arg, source, name, low, high, unit)}
    if kind == "bands":
        return {"bands": [_interval(b, source, f"{name}[{i}]", low, high, unit)
                          for i, b in enumerate(_list(arg, source, name))]}
    raise CampaignSpecError(source, where, kind, "unknown distribution (known: value, values, uniform, loguniform, bands)")


def _interval(value: Any, source: str, name: str, low: float, high: float, unit: str) -> list[float]:
    pair = _numbers(value, source, name, low, high, unit)
    if len(pair) != 2 or pair[0] > pair[1]:
        raise CampaignSpecError(source, name, value, "expected [low, high] with low <= high")
    return pair


def draw_magnitude(distribution: Mapping, rng: np.random.Generator) -> float:
    """One magnitude from a validated distribution."""
    if "value" in distribution:
        return float(distribution["value"])
    if "values" in distribution:
        return float(distribution["values"][int(rng.integers(0, len(distribution["values"])))])
    if "uniform" in distribution:
        return float(rng.uniform(*distribution["uniform"]))
    if "loguniform" in distribution:
        lo, hi = distribution["loguniform"]
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    bands = distribution["bands"]
    return float(rng.uniform(*bands[int(rng.integers(0, len(bands)))]))


# ----------------------------------------------------------------------------- grid, analysis
def _grid(value: Any, source: str) -> dict:
    value = _mapping(value, source, "grid")
    _check_keys(value, {"eps_rad": False, "eps_factor": False, "phase_rad": True, "baseline_s": True, "ramp_s": True,
                        "forcing_s": True}, source, "grid.")
    if ("eps_rad" in value) == ("eps_factor" in value):
        raise CampaignSpecError(source, "grid.eps_rad", value.get("eps_rad"), "give exactly one of eps_rad, eps_factor")
    grid: dict[str, Any] = {}
    if "eps_rad" in value:
        grid["eps_rad"] = _numbers(value["eps_rad"], source, "grid.eps_rad", 0.0, 3.0, "rad")
    else:
        grid["eps_factor"] = _numbers(value["eps_factor"], source, "grid.eps_factor", 0.1, 5.0, "x eps_crit")
    grid["phase_rad"] = _numbers(value["phase_rad"], source, "grid.phase_rad", -2 * math.pi, 2 * math.pi, "rad")
    grid["baseline_s"] = _number(value["baseline_s"], source, "grid.baseline_s", 1.0, 600.0, "s")
    grid["ramp_s"] = _number(value["ramp_s"], source, "grid.ramp_s", 0.0, 600.0, "s")
    grid["forcing_s"] = _number(value["forcing_s"], source, "grid.forcing_s", 2.0, 3600.0, "s")
    from ..discrepancy.thresholds import MIN_RUNS

    runs = len(grid.get("eps_rad", grid.get("eps_factor"))) * len(grid["phase_rad"])
    if runs < MIN_RUNS:
        raise CampaignSpecError(source, "grid.phase_rad", value["phase_rad"],
                                f"eps x phase gives {runs} runs; the analysis needs at least {MIN_RUNS}")
    return grid


def _analysis(value: Any, source: str) -> dict:
    value = _mapping(value, source, "analysis")
    _check_keys(value, {"model_periods": False}, source, "analysis.")
    return {"model_periods": _integer(value.get("model_periods", 30), source, "analysis.model_periods", 2, 1000)}


def _check_runs_fit(spec: CampaignSpec) -> None:
    """Every rig accepts the grid (amplitudes, the schedule, its sample rate); the foreign rig needs
    a known true alignment."""
    from ..motion import MotionError, SweepSchedule
    from ..params import rig_from_mapping

    grid_keys = {"eps_values_rad": "grid.eps_rad", "phase_values_rad": "grid.phase_rad", "run_id": "grid.phase_rad"}
    for rig in spec.rigs:
        config = rig_from_mapping(rig["config"], spec.source)
        eps_values = _eps_values(spec.grid, config, rig["rotation_hz"])
        try:
            SweepSchedule(eps_values, spec.grid["phase_rad"], rig["rotation_hz"], spec.grid["baseline_s"],
                          spec.grid["ramp_s"], spec.grid["forcing_s"])
        except MotionError as exc:
            raise CampaignSpecError(spec.source, grid_keys.get(exc.field_name, f"grid.{exc.field_name}"), exc.value,
                                    exc.reason) from None
        ratio = config.drive.control_rate_hz / config.rig.sample_rate_hz
        if any(s["name"] == "simulated_rig" for s in spec.simulators) and (
                ratio < 1 or abs(ratio - round(ratio)) > 1e-9):
            raise CampaignSpecError(spec.source, rig["where"] + ".rig.sample_rate_hz", config.rig.sample_rate_hz,
                                    f"the simulated rig samples at a divisor of drive.control_rate_hz = "
                                    f"{config.drive.control_rate_hz:g} Hz")
        for eps in eps_values:
            if eps > config.drive.max_eps_rad:
                name = "grid.eps_rad" if "eps_rad" in spec.grid else "grid.eps_factor"
                raise CampaignSpecError(spec.source, name, round(eps, 6),
                                        f"above rig {rig['name']}'s drive.max_eps_rad = {config.drive.max_eps_rad:g} rad")
        _check_backlash_fits(spec, config.rig.backlash_rad, rig["name"])
        if config.rig.alignment_rad is None and any(s["name"] == "foreign_rig" for s in spec.simulators):
            raise CampaignSpecError(spec.source, rig["where"] + ".rig.alignment_rad", None,
                                    "the foreign_rig simulator needs the true alignment (alignment_known: false "
                                    "withholds it from the run-set)")


def _distribution_range(distribution: Mapping) -> tuple[float, float]:
    (kind, arg), = distribution.items()
    values = [arg] if kind == "value" else arg if kind == "values" else [x for b in arg for x in b] \
        if kind == "bands" else list(arg)
    return min(values), max(values)


def _check_backlash_fits(spec: CampaignSpec, backlash_rad: float, rig_name: str) -> None:
    """A backlash factor times the rig's backlash is a true backlash both simulators accept."""
    from ..params import SimulatedEffects

    bounds = {f.name: f.metadata["spec"] for f in dataclasses.fields(SimulatedEffects)}["actual_backlash_rad"]
    low, high = bounds.low, bounds.high
    for i, effect in enumerate(spec.effects):
        if "backlash" not in effect["distributions"]:
            continue
        lo, hi = _distribution_range(effect["distributions"]["backlash"])
        for factor in (lo, hi):
            if not low <= factor * backlash_rad <= high:
                raise CampaignSpecError(spec.source, f"effects[{i}].magnitude", factor,
                                        f"gives a backlash of {factor * backlash_rad:g} rad on rig {rig_name} "
                                        f"(backlash {backlash_rad:g} rad), outside [{low:g}, {high:g}] rad")


def _eps_values(grid: Mapping, config, rotation_hz: float) -> list[float]:
    if "eps_rad" in grid:
        return list(grid["eps_rad"])
    from ..theory import eps_crit

    eps_c = eps_crit(config.rig.delta(rotation_hz))
    return [round(f * eps_c, 5) for f in grid["eps_factor"]]


# ----------------------------------------------------------------------------- expansion
def expand_tasks(spec: CampaignSpec) -> list[SetTask]:
    """One task per run-set, in the order rigs x simulators x effect entries (those the simulator runs) x count."""
    from ..params import rig_from_mapping

    tasks: list[SetTask] = []
    for rig in spec.rigs:
        config = rig_from_mapping(rig["config"], spec.source)
        grid = dict(spec.grid)
        grid["eps_rad"] = _eps_values(spec.grid, config, rig["rotation_hz"])
        for sim in spec.simulators:
            short = "sim" if sim["name"] == "simulated_rig" else "foreign"
            per_label: dict[str, int] = {}
            for effect in spec.effects:
                if sim["name"] not in effect["simulators"]:
                    continue
                label = "+".join(effect["causes"]) or "none"
                for _ in range(effect["count"]):
                    k = per_label[label] = per_label.get(label, -1) + 1
                    seed = spec.seed + len(tasks)
                    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6361]))
                    magnitudes = {c: draw_magnitude(effect["distributions"][c], rng) for c in effect["causes"]}
                    tasks.append(SetTask(
                        set_id=f"{rig['name']}-{short}-{label}-{k:03d}", seed=seed, rig_name=rig["name"],
                        rig_config=rig["config"], rotation_hz=rig["rotation_hz"],
                        alignment_known=rig["alignment_known"], simulator=dict(sim), causes=tuple(effect["causes"]),
                        magnitudes=magnitudes, tooth_error_seed=int(rng.integers(1, 2**30)), grid=grid,
                        analysis=dict(spec.analysis), options=dict(effect["options"])))
    return tasks
