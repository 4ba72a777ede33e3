"""A one-servo `/cmd` message for tests that need trial files of commands, not of a robot."""

from __future__ import annotations

from robot_ctl import messages


def one_servo_cmd(tick: int, t_ns: int, **extra: object) -> bytes:
    """The encoded `/cmd` of tick `tick` at `t_ns` (ns) for servo 1 held at its centre (0 rad,
    512 ticks); `extra` adds fields (e.g. mode="gait")."""
    body = {
        "tick": tick,
        "phase": 0.0,
        "cycle": 0.0,
        "ids": [1],
        "goal_rad": [0.0],
        "goal_ticks": [512],
        **extra,
    }
    return messages.encode("cmd", body, t_ns)
