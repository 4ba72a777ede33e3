"""The message encoders: the control loop's fast `cmd` encoder against the generic one."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_ctl import messages


@given(
    st.integers(min_value=0, max_value=2**62),
    st.integers(min_value=0, max_value=10**9),
    st.sampled_from(["ramp_in", "gait", "ramp_out"]),
    st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
    st.lists(st.floats(min_value=-4, max_value=4, allow_nan=False), min_size=1, max_size=23),
    st.booleans(),
)
@settings(max_examples=200, deadline=None)
def test_cmd_encoder_gives_the_bytes_of_the_generic_encoder(t_ns, tick, mode, phase, rad, contacts):
    ids = list(range(2, 2 + len(rad)))
    ticks = [512 + round(200 * v) for v in rad]
    body = {"tick": tick, "mode": mode, "phase": phase, "cycle": phase / (2 * math.pi)}
    body |= {"ids": ids, "goal_rad": rad, "goal_ticks": ticks}
    feet = ([1, 0] * 12)[: len(rad)] if contacts else None
    if feet is not None:
        body |= {"contact_l": feet, "contact_r": [1 - f for f in feet]}
    fast = messages.CmdEncoder(ids).encode(
        t_ns, tick, mode, phase, rad, ticks, feet, [1 - f for f in feet] if feet else None
    )
    generic = messages.encode("cmd", body, t_ns)
    wall = re.compile(rb'"wall_ns":\d+')
    assert wall.sub(b"W", fast) == wall.sub(b"W", generic)


def test_cmd_encoder_refuses_values_json_cannot_carry():
    with pytest.raises(ValueError, match="finite"):
        messages.CmdEncoder([1]).encode(0, 0, "gait", 0.0, [float("nan")], [512])
