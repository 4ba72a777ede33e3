"""A half-duplex adapter that echoes each instruction packet back to the host (review24b).

A U2D2 drives the bus half-duplex and never hands the host its own transmission back, but many
half-duplex Dynamixel adapters do (a USB-serial cable with TX and RX tied through a buffer, the
classic DIY AX-12 hookup). The echo of a Protocol 1.0 instruction is shaped like a status packet
of the addressed id, checksum and all: FF FF id len inst params chk reads as a status with error
byte `inst`. dynamixel_sdk accepts it, so `robotctl scan` listed a "model 512" servo at every id
it probed, including ids with no servo at all, and exited 0. The port is now refused at open.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from collections.abc import Iterator

import pytest

from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from sim_backend.virtual_u2d2 import VirtualU2D2


class EchoingAdapter(VirtualU2D2):
    """The virtual U2D2 behind an adapter that echoes each instruction to the host before the
    servo's reply (the echo is on the host's RX line as the instruction goes out)."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        handle = self.server.handle

        def echoing(packet):  # type: ignore[no-untyped-def]
            with contextlib.suppress(OSError):
                os.write(self._master, packet.raw)
            return handle(packet)

        self.server.handle = echoing  # type: ignore[method-assign]


@pytest.fixture
def adapter() -> Iterator[EchoingAdapter]:
    with EchoingAdapter(ids=[2, 3]) as dev:  # no servo at id 1
        yield dev


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_scan_behind_an_echoing_adapter_lists_no_servo_where_there_is_none(
    adapter: EchoingAdapter,
) -> None:
    rc, out, err = _cli(["scan", "--port", adapter.port_path, "--ids", "1-3", "--json"])
    listed = [row["id"] for row in json.loads(out or "[]")]
    # It was rc 0 and [1, 2, 3], each "model 512" (the echo of READ model number: address 0,
    # length 2), id 1 being the echo of its own PING.
    assert 1 not in listed, f"a servo invented at id 1 from the echo: {out}"
    assert rc == ExitCode.BUS, (rc, out, err)
    assert "echo" in err.lower(), err


def test_set_id_behind_an_echoing_adapter_names_the_echo_not_a_taken_id(
    adapter: EchoingAdapter,
) -> None:
    rc, _out, err = _cli(
        ["firmware", "set-id", "--port", adapter.port_path, "--from", "2", "--to", "19"]
    )
    # It was exit 3, "id 19 is already taken by a servo on the bus (model 512)".
    assert rc == ExitCode.BUS, (rc, err)
    assert "echo" in err.lower(), err
