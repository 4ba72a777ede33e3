"""Input_files.special_file_kind now refuses every FIFO at once, also one with a
writer, i.e. the shell's process substitution: `robotctl gait show <(printf 'body_deg: 30')
--modules 4` and `robotctl model step --gait body30 --robot <(cat robot_n4.yaml)` worked at
f49cb69 and are now exit 3 ("/dev/fd/63: is a FIFO (named pipe), not a gait file"). Only a FIFO
nobody writes to blocks for ever; one whose writer is there (or a non-blocking open that finds
no writer) can be read as before."""

from __future__ import annotations

import math
import os
import threading
from pathlib import Path

import pytest

from robot_ctl.gait.names import load_gait_file

pytestmark = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")


def test_a_gait_file_given_through_a_fifo_with_a_writer_still_loads(tmp_path: Path) -> None:
    fifo = tmp_path / "gait.yaml"
    os.mkfifo(fifo)

    def write() -> None:
        with open(fifo, "w", encoding="utf-8") as out:  # blocks until a reader opens it
            out.write("body_deg: 30\nleg_deg: 10\n")

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    try:
        gait = load_gait_file(fifo)
        assert (gait.body_amp, gait.leg_amp) == pytest.approx((math.radians(30), math.radians(10)))
    finally:
        # Release the writer if the loader never opened the FIFO.
        fd = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
        writer.join(2)
        os.close(fd)
