"""Command-line values that cannot be meant: empty, blank, with a line break, an unexpanded `~`.

review28S: an empty value from an unset shell variable had been taken as "not given" wherever
the code tested the flag for truth (`run --sim --start ''` ran from the default pose, `--field ''`
walked the world file's field, `--robot ''` ran the default robot, `--mocap ''` recorded without
mocap), and as the current directory by paths (`info ''`: ". is a directory").
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from robot_ctl.cli import build_parser, main
from robot_ctl.errors import ExitCode


def _valued_actions() -> list[tuple[list[str], argparse.Action]]:
    """(words before the value, action) for every flag and argument that takes a value: the
    sub-command's words, and for a positional a plain word for each positional before it."""
    found: list[tuple[list[str], argparse.Action]] = []

    def walk(parser: argparse.ArgumentParser, words: list[str]) -> None:
        before: list[str] = []
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, [*words, name])
            elif action.nargs != 0 and not isinstance(
                action, argparse._HelpAction | argparse._VersionAction
            ):
                found.append(([*words, *before], action))
                if not action.option_strings:
                    before.append("word")

    walk(build_parser(), [])
    return found


VALUED = _valued_actions()


def _parse_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as stopped:
        build_parser(argv[0]).parse_args(argv)
    assert stopped.value.code == ExitCode.USAGE
    return capsys.readouterr().err


@pytest.mark.parametrize("value", ["", "  ", "x\n", "~/trials"])
def test_every_flag_and_argument_refuses_a_value_that_cannot_be_meant(
    value: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert len(VALUED) > 90  # every sub-command's flags were found
    for words, action in VALUED:
        if action.option_strings:
            flag = action.option_strings[0]
            err = _parse_error([*words, flag, value], capsys)
            assert f"argument {'/'.join(action.option_strings)}: " in err, (words, flag, err)
        else:
            err = _parse_error([*words, value], capsys)
            assert f"argument {action.metavar or action.dest}: " in err, (words, action.dest, err)
        assert repr(value) in err or "is empty ('')" in err, (words, action.dest, err)


def test_the_messages_say_what_is_wrong_and_what_to_do(capsys: pytest.CaptureFixture[str]) -> None:
    run = ["run", "--sim", "--gait", "body15"]
    err = _parse_error([*run, "--start", ""], capsys)
    assert "argument --start: is empty (''): give a value, or leave the flag out" in err
    err = _parse_error([*run, "--surface", " "], capsys)
    assert "argument --surface: is blank (' '): give a value, or leave the flag out" in err
    err = _parse_error([*run, "--mocap", "10.0.0.5\n"], capsys)
    assert "argument --mocap: '10.0.0.5\\n' holds a line break: give the value without it" in err
    err = _parse_error(["analyze", "t.mcap", "--out", "~/x"], capsys)
    assert "starts with a ~ the shell did not expand (it was quoted): write $HOME/x" in err
    err = _parse_error(["info", ""], capsys)
    assert "argument TRIAL.mcap: is empty (''): give a value\n" in err


def test_values_that_look_odd_but_are_meant_still_pass(tmp_path: Path) -> None:
    args = build_parser("analyze").parse_args(
        ["analyze", str(tmp_path / "a trial ßü.mcap"), "--out=-x", "--markers", " 1,2"]
    )
    assert args.out == "-x" and Path(args.trials[0]).name == "a trial ßü.mcap"
    args = build_parser("run").parse_args(["run", "--sim", "--gait", "body15", "--start", "~1,0,0"])
    assert args.start == "~1,0,0"  # only a ~ that a shell would expand is refused


def test_an_empty_start_stops_the_run_before_any_motion() -> None:
    """The installed command: exit 2 naming the flag, and no trial started (no summary)."""
    exe = Path(sys.executable).with_name("robotctl")
    argv = [exe, "run", "--sim", "--gait", "body15", "--hz", "50", "--cycles", "0.2"]
    done = subprocess.run(
        [*argv, "--no-telemetry", "--start", ""], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == ExitCode.USAGE, done.stderr
    assert "argument --start: is empty" in done.stderr
    assert "ticks" not in done.stdout and "stopped:" not in done.stdout


def test_printed_recover_commands_quote_a_path_with_spaces(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review28S 11: `info "cut trial.mcap"` told to run `robotctl recover cut trial.mcap cut
    trial.recovered.mcap`, which the shell splits into four words."""
    from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

    whole = tmp_path / "whole.mcap"
    write_synthetic_trial(whole, SyntheticSpec(cycles=2.0, chunk_size=1 << 14))
    cut = tmp_path / "cut trial.mcap"  # chunks that recover can copy, and no footer
    cut.write_bytes(whole.read_bytes()[: int(whole.stat().st_size * 0.8)])
    assert main(["info", str(cut)]) == ExitCode.DATA
    err = capsys.readouterr().err
    fixed = tmp_path / "cut trial.recovered.mcap"
    assert f"`robotctl recover {shlex.quote(str(cut))} {shlex.quote(str(fixed))}`" in err, err


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["run", "--sim", "--gait", "body15", "--cycls", "1"],
         "robotctl run: error: unrecognized arguments: --cycls 1; did you mean --cycles? "
         "(see robotctl run --help)"),
        (["info", "x.mcap", "--jsn"], "robotctl info: error: unrecognized arguments: --jsn; "
         "did you mean --json?"),
        (["sim", "bus", "--idz", "1-3"], "robotctl sim bus: error: unrecognized arguments: "
         "--idz 1-3; did you mean --ids?"),
        (["model", "step", "--gait", "body60", "--freqq=1"], "did you mean --freq?"),
        (["gait", "list", "--zzzz"], "robotctl gait list: error: unrecognized arguments: --zzzz "
         "(see robotctl gait list --help)"),
        # No flag is hinted for "--" or what follows it ("did you mean --mu?": review29Q 7).
        (["run", "--sim", "--gait", "body15", "--", "--cycles"], "unrecognized arguments: -- "
         "--cycles (see robotctl run --help)"),
    ],
)  # fmt: skip
def test_a_mistyped_flag_gets_its_commands_usage_and_the_flag_meant(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """It had got robotctl's top-level usage and no hint ("robotctl: error: unrecognized
    arguments: --cycls 1"), in every sub-command."""
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert (
        f"usage: robotctl {' '.join(argv[: 2 if argv[0] in ('sim', 'model', 'gait') else 1])}"
        in err
    )
