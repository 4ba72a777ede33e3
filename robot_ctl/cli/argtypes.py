"""argparse types shared by the commands and the benchmarks: a bad value is argparse's one line
naming the flag, and exit 2."""

from __future__ import annotations

import argparse
import difflib
import math
from collections.abc import Sequence
from typing import Any


class CommandParser(argparse.ArgumentParser):
    """The parser of `robotctl` and its sub-commands: no value of any flag or argument may be
    empty, blank, hold a line break (an unset shell variable, the output of a command with its
    newline) or start with a `~` the shell left unexpanded. Empty values had been taken as "not
    given" where the code tests a flag for truth (`--start ''` ran from the default pose), and
    as the current directory by paths; a quoted `'~/x'` made a directory named `~`.
    """

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        """As argparse's, but a sub-command refuses words it does not know itself, with its own
        usage and the flag meant: left to the top-level parser they had got robotctl's usage
        and no hint ("robotctl: error: unrecognized arguments: --cycls 1")."""
        parsed, extras = super().parse_known_args(args, namespace)
        if extras and " " in self.prog:  # "robotctl run", "robotctl sim bus"
            self.error(f"unrecognized arguments: {' '.join(extras)}{self._meant(extras)}")
        return parsed, extras

    def _meant(self, words: list[str]) -> str:
        """The hint "; did you mean --cycles?" for the first unknown flag close to one of this
        command's, with a pointer to its help; else the pointer only."""
        flags = [f for f in self._option_string_actions if f.startswith("--")]
        if "--" in words:  # what follows it is not meant as a flag
            words = words[: words.index("--")]
        for word in words:
            if word.startswith("-"):
                close = difflib.get_close_matches(word.split("=", 1)[0], flags, n=1, cutoff=0.6)
                if close:
                    return f"; did you mean {close[0]}? (see {self.prog} --help)"
        return f" (see {self.prog} --help)"

    def _get_value(self, action: argparse.Action, arg_string: str) -> Any:
        # A sub-command's words all pass here; its own parser checks them.
        if not isinstance(action, argparse._SubParsersAction):
            problem = value_problem(arg_string, bool(action.option_strings))
            if problem is not None:
                raise argparse.ArgumentError(action, problem)
        return super()._get_value(action, arg_string)


def value_problem(text: str, optional: bool = True) -> str | None:
    """Why `text` cannot be a command-line value, with the fix; None when it can."""
    leave = ", or leave the flag out" if optional else ""
    if text == "":
        return f"is empty (''): give a value{leave}"
    if not text.strip():
        return f"is blank ({text!r}): give a value{leave}"
    if "\n" in text or "\r" in text:
        return f"{text!r} holds a line break: give the value without it"
    if text == "~" or text.startswith("~/"):
        rest = text[1:]
        return (
            f"{text!r} starts with a ~ the shell did not expand (it was quoted): write "
            f"$HOME{rest} or leave the ~ unquoted"
        )
    return None


def positive_int(text: str) -> int:
    """An argparse type: a whole number ≥ 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1 (e.g. 100), got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0 (seconds, Hz, ...)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"expected a finite number > 0 (e.g. 10 or 2.5), got {text!r}"
        )
    return value
