"""The value bounds of the `/cmd` and `/state` decoders were applied by the JSON path only.
decode.py's contract is that the fast path is checked against `json.loads` and gives the same
arrays (the JSON path is "the reference for the fast path"); a contact of −1 or 2 was kept by
the fast path but made the JSON path drop the message as bad, and a `/state` position_ticks
of −5 likewise (the fast path checked only the upper bound 1023). So the same trial decoded
to different rows depending on which path a batch took."""

from __future__ import annotations

import numpy as np
import pytest

from robot_ctl.analysis import decode
from robot_ctl.analysis.mcapscan import TopicPayloads
from robot_ctl.messages import CmdEncoder, encode

K = 40
TIMES = np.arange(1_000, 1_000 + 10 * K, 10, dtype=np.int64)


@pytest.mark.parametrize("contact", [-1, 2])
def test_cmd_fast_and_json_paths_agree_on_an_out_of_range_contact(contact: int) -> None:
    enc = CmdEncoder([2, 3, 4, 5, 6])
    payloads = [
        enc.encode(int(t), k, "gait", 0.1 * k, [0.1] * 5, [512] * 5, [contact, 0], [0, 1])
        for k, t in enumerate(TIMES)
    ]
    messages = TopicPayloads("/cmd", TIMES, payloads)
    fast = decode.decode_cmd(messages)
    reference = decode._decode_cmd_json(messages)
    assert (len(fast), fast.bad) == (len(reference), reference.bad), (
        f"fast path: {len(fast)} rows, {fast.bad} bad; JSON path: {len(reference)} rows, "
        f"{reference.bad} bad ({reference.bad_reason})"
    )


def test_state_fast_and_json_paths_agree_on_a_negative_position() -> None:
    payloads = [
        encode(
            "state",
            {
                "tick": k,
                "mode": "gait",
                "read_from_ns": int(t) - 5,
                "servos": [{"id": 2, "position_rad": 0.0, "position_ticks": -5}],
            },
            t_ns=int(t),
        )
        for k, t in enumerate(TIMES)
    ]
    messages = TopicPayloads("/state", TIMES, payloads)
    fast = decode.decode_state(messages)
    reference = decode._decode_state_json(messages)
    assert (len(fast.ids), fast.bad) == (len(reference.ids), reference.bad), (
        f"fast path: {len(fast.ids)} readings, {fast.bad} bad; "
        f"JSON path: {len(reference.ids)} readings, {reference.bad} bad"
    )
