"""The environments a lab PC and its users have (review28E): encodings, closed streams, a deleted
working directory, a user's matplotlib settings, memory limits, narrow and dumb terminals."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.cli.terminal import rewritten_line
from robot_ctl.errors import ExitCode
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

ROBOTCTL = str(Path(sys.executable).with_name("robotctl"))
SHORT_RUN = ["run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.2", "--no-telemetry"]


def _shell(command: str, cwd: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "-c", command],
        cwd=cwd,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        errors="replace",  # a latin-1 terminal's bytes
        timeout=120,
    )


@pytest.mark.parametrize(
    "env",
    [{"PYTHONIOENCODING": "ascii"}, {"PYTHONIOENCODING": "latin-1"},
     {"PYTHONUTF8": "0", "LC_ALL": "C", "PYTHONCOERCECLOCALE": "0"}],
)  # fmt: skip
def test_text_the_terminal_cannot_encode_is_escaped_not_a_traceback(
    env: dict[str, str], tmp_path: Path
) -> None:
    """`gait list` (ξ, Θ) and `model step` (·) had died with UnicodeEncodeError, exit 1."""
    for command in (f"{ROBOTCTL} gait list", f"{ROBOTCTL} model step --gait body60 --modules 6"):
        done = _shell(command, tmp_path, **env)
        assert done.returncode == 0, (command, done.stderr[-600:])
        assert "Traceback" not in done.stderr
    assert "\\u03be" in _shell(f"{ROBOTCTL} gait list", tmp_path, **env).stdout


def test_a_run_on_an_ascii_terminal_prints_its_whole_summary(tmp_path: Path) -> None:
    """The trial ran, then the summary died on "µs" after four lines (exit 1), before "trial
    recorded to" and the world's step length."""
    words = " ".join([ROBOTCTL, *SHORT_RUN, "--record", str(tmp_path / "t")])
    done = _shell(words, tmp_path, PYTHONIOENCODING="ascii")
    assert done.returncode == 0, done.stderr[-800:]
    assert "\\xb5s" in done.stdout and "trial recorded to" in done.stdout
    assert "sim world (quasistatic" in done.stdout


def test_a_closed_stdout_is_not_a_traceback(tmp_path: Path) -> None:
    """`>&-`: sys.stdout is None, and the wrapper (then run's status line) called it."""
    for command in (f"{ROBOTCTL} gait list", " ".join([ROBOTCTL, *SHORT_RUN])):
        done = _shell(command + " >&-", tmp_path)
        assert done.returncode == 0, (command, done.stderr[-600:])
        assert "Traceback" not in done.stderr


def test_a_deleted_working_directory_is_told_before_anything_starts(tmp_path: Path) -> None:
    """`run --sim` had died in multiprocessing's os.getcwd() (exit 1); relative outputs had got
    "No such file or directory: pass a writable directory"."""
    done = _shell(f"mkdir gone && cd gone && rmdir ../gone && {' '.join([ROBOTCTL, *SHORT_RUN])}",
                  tmp_path)  # fmt: skip
    assert done.returncode == ExitCode.USAGE, done.stderr
    assert "the working directory no longer exists" in done.stderr
    assert "fix: cd to an existing directory" in done.stderr
    assert "ticks" not in done.stdout


def test_a_users_matplotlib_settings_do_not_break_the_figures(tmp_path: Path) -> None:
    """A matplotlibrc with text.usetex (no LaTeX here) had failed every figure, and with them the
    sweep's outputs; an MPLBACKEND naming no backend had failed matplotlib's import."""
    (tmp_path / "matplotlibrc").write_text("text.usetex: True\nlines.linewidth: 9\n")
    sweep = f"{ROBOTCTL} model sweep --modules 4 --body 0:60:60 --leg 0:30:30 --out sw"
    done = _shell(sweep, tmp_path)
    assert done.returncode == 0, done.stderr[-800:]
    assert (tmp_path / "sw" / "heatmap.png").stat().st_size > 10_000
    done = _shell(sweep.replace("--out sw", "--out sw2"), tmp_path, MPLBACKEND="nonesuch")
    assert done.returncode == 0, done.stderr[-800:]


def test_running_out_of_memory_is_not_called_damage_of_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Under `ulimit -v` an intact trial was "corrupt: run robotctl recover" (exit 8). The
    allocation failure is stood in for by the chunk check's, where a tight limit met it."""
    from robot_ctl.analysis import mcapscan

    path = tmp_path / "t.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60"))

    class OutOfMemory:
        @staticmethod
        def crc32(data: bytes) -> int:
            raise MemoryError

    monkeypatch.setattr(mcapscan, "zlib", OutOfMemory)
    code = main(["analyze", str(path), "--no-plots", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == ExitCode.INTERNAL, err
    assert "error: out of memory" in err and "--no-plots needs less" in err, err
    assert "corrupt" not in err and "recover" not in err, err


def test_a_trial_name_too_long_for_its_report_says_to_rename_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / ("x" * 246 + ".mcap")
    write_synthetic_trial(path, SyntheticSpec(gait="body60"))
    assert main(["analyze", str(path), "--no-plots"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "fix: copy or rename the trial to a shorter name (its 246 characters)" in err, err


def test_rewritten_lines_fit_the_terminal_and_a_dumb_one_gets_no_escape_codes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """On 20 columns the sweep's 59-character bar wrapped and each refresh left rows behind;
    TERM=dumb showed ^[[K."""
    text = "[##########----------] 5/70 gaits, 3 s, ~40 s left"
    monkeypatch.setenv("COLUMNS", "20")
    monkeypatch.setenv("TERM", "xterm")
    assert rewritten_line(text) == "\r\x1b[2K" + text[:19]
    monkeypatch.setenv("TERM", "dumb")
    assert rewritten_line("short") == "\r" + "short".ljust(19)
    assert rewritten_line(text) == "\r" + text[:19]


def _monitor_screen(term: str) -> str:
    """What `robotctl monitor` draws on a terminal with TERM=`term` in about a second."""
    import pty
    import threading

    from ports import free_port
    from test_cli_router_monitor import read_all

    master, child = pty.openpty()
    nobody = f"tcp/127.0.0.1:{free_port()}"
    monitor = subprocess.Popen(
        [ROBOTCTL, "monitor", "--zenoh-connect", nobody, "--duration", "1"],
        stdout=child,
        stderr=subprocess.PIPE,
        env={**os.environ, "TERM": term},
    )
    os.close(child)
    screen: list[bytes] = []
    reader = threading.Thread(target=read_all, args=(master, screen), daemon=True)
    reader.start()
    assert monitor.wait(30) == 0, monitor.stderr.read() if monitor.stderr else ""
    reader.join(10)
    os.close(master)
    return b"".join(screen).decode("utf-8", "replace")


def test_monitor_on_a_dumb_terminal_prints_lines_not_escape_codes() -> None:
    """On TERM=dumb (Emacs' shell) the monitor drew its screen with ANSI codes shown as they
    are (^[[H^[[K after every line); it now prints status lines as it does into a pipe."""
    assert "\x1b[H" in _monitor_screen("xterm")
    dumb = _monitor_screen("dumb")
    assert "\x1b" not in dumb, repr(dumb[:300])
    assert "waiting for" in dumb, dumb
