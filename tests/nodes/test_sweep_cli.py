"""``./rattle sweep`` options: a bad number is refused in one line with status 2, before any ROS work."""

from __future__ import annotations

import pytest

from gear_rattle_nodes import sweep


@pytest.mark.parametrize("option", ["--dead-after-s", "--server-timeout-s", "--timeout-s"])
@pytest.mark.parametrize("value", ["nan", "0", "-1", "inf"])
def test_a_bad_time_option_is_refused_in_one_line(option, value, capsys):
    assert sweep.main([option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rattle sweep: {option} must be a finite number > 0, got {float(value)}"]
