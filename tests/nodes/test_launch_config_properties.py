"""Property-based: for arbitrary input the launch-configuration loader either loads or raises LaunchError (a
:class:`~gear_rattle_analysis.errors.BadInputError`) whose message is one line naming the file (or ``option
--set`` for an override); never another exception.  Deterministic (derandomized, no example database)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gear_rattle_analysis.errors import BadInputError
from gear_rattle_nodes.launcher import LaunchConfig, LaunchError, load_config

REPO = Path(__file__).resolve().parents[2]
MINIMAL_TEXT = (REPO / "tests" / "integration" / "minimal_graph.yaml").read_text()
MINIMAL = yaml.safe_load(MINIMAL_TEXT)

PROPERTY = settings(max_examples=120, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
SCALARS = (st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=12) | st.sampled_from(["${controller_port}", "${nowhere}", "${a}", "auto_port", "1e9"]))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)
NASTY = st.sampled_from(["[" * 3000, "1" * 5000, "\x00", "&a [*a, *a]", "!!python/object:os.system", "\t",
                         ": :", "- -", "${", "$${a}", "\ufeff", ".nan", "~"])
TEXT_EDITS = st.tuples(st.floats(0, 1), st.integers(0, 40), st.one_of(st.text(max_size=30), NASTY))


def _load(raw: bytes, overrides: dict | None = None) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "launch.yaml"
        path.write_bytes(raw)
        try:
            cfg = load_config(path, overrides)
        except LaunchError as exc:
            assert isinstance(exc, BadInputError)
            text = str(exc)
            assert text and "\n" not in text and "\r" not in text, text
            assert str(path) in text or text.startswith("option --set"), text
        else:
            assert isinstance(cfg, LaunchConfig) and cfg.processes
            assert all(isinstance(a, str) for p in cfg.processes for a in p.args)


@PROPERTY
@given(st.binary(max_size=300))
def test_launch_loader_on_random_bytes(raw):
    _load(raw)


@PROPERTY
@given(VALUES)
def test_launch_loader_on_random_structures(value):
    _load(yaml.safe_dump(value).encode())


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for key, value in node.items():
            yield prefix + (key,)
            yield from _paths(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield prefix + (i,)
            yield from _paths(value, prefix + (i,))


PATHS = sorted(_paths(MINIMAL), key=repr)


@PROPERTY
@given(st.lists(st.tuples(st.sampled_from(PATHS), VALUES, st.booleans()), min_size=1, max_size=3))
def test_launch_loader_on_random_values_in_a_valid_config(changes):
    data = json.loads(json.dumps(MINIMAL))
    for path, value, delete in changes:
        node = data
        for key in path[:-1]:
            if not isinstance(node, dict | list) or (isinstance(node, list) and not isinstance(key, int)):
                break
            try:
                node = node[key]
            except (KeyError, IndexError, TypeError):
                break
        else:
            if isinstance(node, dict) and delete:
                node.pop(path[-1], None)
            elif isinstance(node, dict) or (isinstance(node, list) and isinstance(path[-1], int)
                                            and path[-1] < len(node)):
                node[path[-1]] = value
    _load(yaml.safe_dump(data).encode())


@PROPERTY
@given(st.dictionaries(st.sampled_from(sorted(MINIMAL["variables"]) + ["bridge_port", "nope", "stamp"]),
                       st.one_of(st.text(max_size=12), st.integers(), st.floats(), st.booleans()), max_size=3))
def test_launch_loader_on_random_overrides(overrides):
    _load(MINIMAL_TEXT.encode(), overrides)


@PROPERTY
@given(st.lists(TEXT_EDITS, min_size=1, max_size=3))
def test_launch_loader_on_edited_config_text(edits):
    text = MINIMAL_TEXT
    for where, length, insert in edits:
        i = int(where * len(text))
        text = text[:i] + insert + text[i + length:]
    _load(text.encode("utf-8", "surrogatepass"))
