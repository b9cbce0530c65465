"""The interface files document every field and constant (meaning and unit in a comment)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from foundation_support import MSGS_DIR

FILES = sorted(p for sub in ("msg", "srv", "action") for p in (MSGS_DIR / sub).glob("*.*"))
UNIT = re.compile(r"\[[^\]]+\]")  # e.g. [rad], [N m], [1], [enum], [text], [s, ns]


def test_all_interfaces_present():
    names = {p.relative_to(MSGS_DIR).as_posix() for p in FILES}
    assert {
        "msg/EncoderSample.msg", "msg/ForcingSetpoint.msg", "msg/ServoCommand.msg",
        "msg/DisconnectionMeasurement.msg", "msg/Prediction.msg", "msg/EccentricityFit.msg",
        "msg/RigStatus.msg", "msg/EncoderSampleBatch.msg", "msg/ServoCommandBatch.msg", "srv/SetForcing.srv",
        "action/RunSweep.action",
    } <= names
    cmake = (MSGS_DIR / "CMakeLists.txt").read_text()
    for name in names:
        assert f'"{name}"' in cmake, f"{name} not listed in rosidl_generate_interfaces"


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_every_field_has_a_documented_unit(path: Path):
    lines = path.read_text().splitlines()
    problems = []
    for i, line in enumerate(lines):
        code, _, trailing = line.partition("#")
        if not code.strip() or code.strip() == "---":
            continue
        # the comment: trailing on the line, or the comment block right above it
        above = []
        j = i - 1
        while j >= 0 and lines[j].lstrip().startswith("#"):
            above.insert(0, lines[j])
            j -= 1
        comment = trailing + " ".join(above)
        is_constant = "=" in code
        if not comment.strip():
            problems.append(f"line {i + 1} undocumented: {line!r}")
        elif not is_constant and not UNIT.search(comment):
            problems.append(f"line {i + 1} has no [unit] in its comment: {line!r}")
    assert not problems, "\n".join(problems)
