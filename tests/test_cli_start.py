"""How `robotctl` starts: a command imports only its own module, and every command is found."""

from __future__ import annotations

import argparse
import subprocess
import sys

from robot_ctl.cli import COMMAND_MODULES, build_parser


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(actions) == 1
    return dict(actions[0].choices)


def test_every_registered_command_is_in_the_table_and_parses_alone_as_in_the_full_parser() -> None:
    full = _subcommands(build_parser())
    assert sorted(full) == sorted(COMMAND_MODULES)
    for name, sub in full.items():
        alone = _subcommands(build_parser(name))
        assert name in alone, name
        assert alone[name].format_help() == sub.format_help(), name


def test_an_unknown_or_missing_command_gets_the_full_parser() -> None:
    assert sorted(_subcommands(build_parser("bogus"))) == sorted(COMMAND_MODULES)
    assert sorted(_subcommands(build_parser(None))) == sorted(COMMAND_MODULES)


PROBE = """
import sys
import robot_ctl.cli as cli
try:
    cli.main(sys.argv[1:])
except SystemExit:
    pass
HEAVY = ("robot_ctl.model.dynamic", "robot_ctl.mocap.client", "zenoh")
heavy = [m for m in HEAVY if m in sys.modules]
print("heavy:" + ",".join(heavy))
"""


def test_analyze_and_gait_start_without_importing_zenoh_the_model_or_the_mocap_client() -> None:
    """`robotctl analyze --help` had imported every command (zenoh, the dynamic model, the
    mocap stack): half a second of each start of each command."""
    for argv in (["analyze", "--help"], ["gait", "list"]):
        result = subprocess.run(
            [sys.executable, "-c", PROBE, *argv],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
        assert result.stdout.splitlines()[-1] == "heavy:", (argv, result.stdout[-300:])
