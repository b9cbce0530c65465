"""Property-based: for arbitrary input the rig-file and run-set loaders either load or raise their own error class
(a :class:`~gear_rattle_analysis.errors.BadInputError`) whose message is one line naming the file; never another
exception.  Deterministic (derandomized, no example database) and a few seconds each."""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gear_rattle_analysis.errors import BadInputError
from gear_rattle_analysis.params import GearRig, RigConfig, RigFileError, load_rig
from gear_rattle_analysis.runset import RunsetError, load_runset, write_runset

ROOT = Path(__file__).resolve().parents[2]
SEED_RIG_TEXT = (ROOT / "rigs" / "seed_rig.yaml").read_text()
SEED_RIG_DATA = yaml.safe_load(SEED_RIG_TEXT)

PROPERTY = settings(max_examples=120, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

SCALARS = (st.none() | st.booleans() | st.integers() | st.integers(-(10**40), 10**40)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)
# snippets that broke loaders: deep nesting, huge numbers, bytes that are not UTF-8, YAML aliases and tags
NASTY = st.sampled_from(["[" * 3000, "{" * 3000, "1" * 5000, "9e999", "-.inf", ".nan", "\x00", "&a [*a, *a]",
                         "!!python/object:os.system", "\t", ": :", "- -", "\ufeff", '"\\ud800"', "null", "~"])
TEXT_EDITS = st.tuples(st.floats(0, 1), st.integers(0, 40), st.one_of(st.text(max_size=30), NASTY))


def _assert_contract(exc: BaseException, cls: type, names: str) -> None:
    assert isinstance(exc, cls) and isinstance(exc, BadInputError), repr(exc)
    text = str(exc)
    assert text and "\n" not in text and "\r" not in text, text
    assert names in text, (names, text)
    assert exc.source and exc.field_name is not None


def _edit(text: str, edit) -> str:
    where, length, insert = edit
    i = int(where * len(text))
    return text[:i] + insert + text[i + length:]


def _load_rig_bytes(raw: bytes, suffix: str = ".yaml") -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"rig{suffix}"
        path.write_bytes(raw)
        try:
            cfg = load_rig(path)
        except RigFileError as exc:
            _assert_contract(exc, RigFileError, str(path))
        else:
            assert isinstance(cfg, RigConfig)


# ------------------------------------------------------------------ rig files
@PROPERTY
@given(st.binary(max_size=300), st.sampled_from([".yaml", ".json"]))
def test_rig_loader_on_random_bytes(raw, suffix):
    _load_rig_bytes(raw, suffix)


@PROPERTY
@given(VALUES)
def test_rig_loader_on_random_structures(value):
    _load_rig_bytes(json.dumps(value).encode(), ".json")
    _load_rig_bytes(yaml.safe_dump(value).encode())


def _set_path(data: dict, section: str, key: str, value, delete: bool) -> dict:
    data = json.loads(json.dumps(data))
    if section not in data or not isinstance(data[section], dict):
        data[section] = value
    elif delete:
        data[section].pop(key, None)
    else:
        data[section][key] = value
    return data


RIG_KEYS = [(s, k) for s, block in SEED_RIG_DATA.items() if isinstance(block, dict) for k in block]


@PROPERTY
@given(st.lists(st.tuples(st.sampled_from(RIG_KEYS + [("format", ""), ("name", ""), ("extra", "x")]), VALUES,
                          st.booleans()), min_size=1, max_size=3))
def test_rig_loader_on_random_values_in_the_seed_rig(changes):
    data = SEED_RIG_DATA
    for (section, key), value, delete in changes:
        data = _set_path(data, section, key, value, delete)
    _load_rig_bytes(yaml.safe_dump(data).encode())


@PROPERTY
@given(st.lists(TEXT_EDITS, min_size=1, max_size=3))
def test_rig_loader_on_edited_seed_rig_text(edits):
    text = SEED_RIG_TEXT
    for edit in edits:
        text = _edit(text, edit)
    _load_rig_bytes(text.encode("utf-8", "surrogatepass"))


# ------------------------------------------------------------------ run-sets
RIG = GearRig(sample_rate_hz=100.0)


def _arrays(duration_s=25.0, fs=100.0):
    res = RIG.encoder_resolution_rad
    t = np.arange(int(round(duration_s * fs)) + 1) / fs
    drive = np.floor((2 * math.pi * t + np.where(t >= 20.0, 0.3 * np.sin(t), 0.0)) / res) * res
    return {"time_s": t, "drive_angle_rad": drive, "driven_angle_rad": drive - 0.01}


def _meta(i):
    return {"id": f"r{i}", "file": f"r{i}.csv", "epsilon_rad": 0.43, "phase_rad": 1.0 + i, "rotation_hz": 1.0,
            "baseline_s": 20.0, "ramp_s": 2.0, "forcing_s": 3.0}


with tempfile.TemporaryDirectory() as _template:
    write_runset(_template, RIG, [(_meta(0), _arrays()), (_meta(1), _arrays())], "two runs")
    INDEX_TEXT = (Path(_template) / "runset.json").read_text()
    CSV_BYTES = {name: (Path(_template) / name).read_bytes() for name in ("r0.csv", "r1.csv")}
INDEX_DATA = json.loads(INDEX_TEXT)


def _load_runset_with(index: bytes | None = None, csv0: bytes | None = None) -> None:
    with tempfile.TemporaryDirectory() as d:
        base = Path(d)
        for name, raw in CSV_BYTES.items():
            (base / name).write_bytes(raw)
        if csv0 is not None:
            (base / "r0.csv").write_bytes(csv0)
        (base / "runset.json").write_bytes(INDEX_TEXT.encode() if index is None else index)
        try:
            rs = load_runset(base, eager=True)
        except RunsetError as exc:
            _assert_contract(exc, RunsetError, d)
        else:
            assert len(rs.runs) >= 1


@PROPERTY
@given(st.binary(max_size=300))
def test_runset_loader_on_random_bytes(raw):
    _load_runset_with(index=raw)


@PROPERTY
@given(VALUES)
def test_runset_loader_on_random_structures(value):
    _load_runset_with(index=json.dumps(value).encode())


RUNSET_FIELDS = ([("rig", k) for k in INDEX_DATA["rig"]] + [("runs", k) for k in INDEX_DATA["runs"][0]]
                 + [("top", k) for k in ("format", "description", "rig", "runs")])


@PROPERTY
@given(st.lists(st.tuples(st.sampled_from(RUNSET_FIELDS), VALUES, st.booleans(), st.integers(0, 1)),
                min_size=1, max_size=3))
def test_runset_loader_on_random_values_in_a_valid_runset(changes):
    data = json.loads(INDEX_TEXT)
    for (block, key), value, delete, run in changes:
        if block == "top":
            target = data
        elif block == "rig":
            target = data["rig"] if isinstance(data.get("rig"), dict) else data
        else:
            runs = data.get("runs")
            target = runs[run] if isinstance(runs, list) and len(runs) > run and isinstance(runs[run], dict) else data
        if delete:
            target.pop(key, None)
        else:
            target[key] = value
    _load_runset_with(index=json.dumps(data).encode())


@PROPERTY
@given(st.lists(TEXT_EDITS, min_size=1, max_size=3), st.booleans())
def test_runset_loader_on_edited_index_and_csv_text(edits, edit_csv):
    text = INDEX_TEXT if not edit_csv else CSV_BYTES["r0.csv"].decode()
    for edit in edits:
        text = _edit(text, edit)
    raw = text.encode("utf-8", "surrogatepass")
    _load_runset_with(index=None if edit_csv else raw, csv0=raw if edit_csv else None)
