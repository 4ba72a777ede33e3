"""tools/stall_injector.py: refuses bad ranges by name, and leaves nothing running when done."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "stall_injector.py"
sys.path.insert(0, str(TOOL.parent))
import stall_injector  # noqa: E402


@pytest.mark.parametrize("text", ["5", "a:b", "9:2", "-1:3"])
def test_a_bad_range_is_refused_with_the_expected_form(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as err:
        stall_injector.parse_range(text)
    assert text in str(err.value)


def test_it_stalls_for_its_time_and_leaves_no_child_behind() -> None:
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, str(TOOL), "--seconds", "0.3", "--pause", "20:20", "--spin", "0.1:0.1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if proc.returncode == 2:
        assert "run as root" in proc.stderr
        return
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - start >= 0.3
    assert "stalling CPUs" in proc.stdout
    # Its children are forks with its command line: none may outlive it.
    left = [p for p in Path("/proc").iterdir() if p.name.isdigit() and _is_this_run(p)]
    assert not left, f"stall children still running: {[p.name for p in left]}"


def _is_this_run(proc_dir: Path) -> bool:
    try:
        cmdline = (proc_dir / "cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return str(TOOL).encode() in cmdline and b"0.1:0.1" in cmdline
