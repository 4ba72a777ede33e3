"""Helpers for loading YAML config files with errors that name file, key path, value and fix.

Every config loader in `robot_ctl.config` goes through `load_yaml_document`, which reads the file,
reports syntax errors and duplicate keys with their line, and returns a `Node`: the parsed value
plus its key path (e.g. `modules[3].lift.servo_id`) and source line. The typed accessors on
`Node` (`int_in`, `number_in`, `mapping`, ...) raise `ConfigError` messages of the form

    robot_n6.yaml:42: modules[3].lift.servo_id = 300: servo ids are 0..253
      fix: give this joint a free id in 0..253 ...

List indices in key paths are 0-based, as in the YAML list; messages about modules also say the
module's 1-based number.
"""

from __future__ import annotations

import difflib
import math
import re
import reprlib
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from robot_ctl.errors import ConfigError
from robot_ctl.input_files import not_utf8_error, read_input_text, unreadable_kind

PathPart = str | int


def format_key_path(parts: Iterable[PathPart]) -> str:
    """`("modules", 3, "lift")` → `modules[3].lift`; the empty path is `<top level>`."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "<top level>"


def closest_key(key: str, valid: Iterable[str]) -> str | None:
    """The valid key most similar to `key` (for "did you mean"), or None if none is close."""
    matches = difflib.get_close_matches(str(key), list(valid), n=1, cutoff=0.5)
    return matches[0] if matches else None


@dataclass(frozen=True)
class Source:
    """Where a config came from: the file path and the line of each key path (1-based)."""

    path: Path
    lines: dict[tuple[PathPart, ...], int]

    def line_of(self, parts: tuple[PathPart, ...]) -> int | None:
        """Line of the deepest known prefix of `parts` (a missing key points at its parent)."""
        for end in range(len(parts), -1, -1):
            line = self.lines.get(parts[:end])
            if line is not None:
                return line
        return None

    def error(
        self, parts: tuple[PathPart, ...], problem: str, fix: str, value: Any = ...
    ) -> ConfigError:
        """A ConfigError `FILE:LINE: key.path = value: problem` with `fix`."""
        line = self.line_of(parts)
        where = f"{self.path}:{line}" if line else f"{self.path}"
        shown = f" = {_short_repr.repr(value)}" if value is not ... else ""
        return ConfigError(f"{where}: {format_key_path(parts)}{shown}: {problem}", fix)


class Node:
    """A parsed YAML value with its key path, for typed access with precise errors."""

    def __init__(self, value: Any, parts: tuple[PathPart, ...], source: Source) -> None:
        self.value = value
        self.parts = parts
        self.source = source

    @property
    def path(self) -> str:
        """This node's key path, e.g. `modules[3].lift`."""
        return format_key_path(self.parts)

    def error(self, problem: str, fix: str, *, show_value: bool = True) -> ConfigError:
        """A ConfigError about this node's value."""
        if show_value:
            return self.source.error(self.parts, problem, fix, self.value)
        return self.source.error(self.parts, problem, fix)

    # -- structure -----------------------------------------------------------------------------
    def mapping(self, required: Iterable[str] = (), optional: Iterable[str] = ()) -> Node:
        """Check this node is a mapping with only the given keys and all `required` ones."""
        required, optional = list(required), list(optional)
        if not isinstance(self.value, dict):
            raise self.error(
                f"expected a mapping of keys ({', '.join(required + optional)}), "
                f"got {type(self.value).__name__}",
                "write it as `key: value` lines indented under this key",
            )
        valid = required + optional
        for key in self.value:
            if key not in valid:
                guess = closest_key(str(key), valid)
                hint = f"did you mean `{guess}`? " if guess else ""
                raise self.source.error(
                    (*self.parts, str(key)),
                    "unknown key",
                    f"{hint}valid keys here: {', '.join(valid)}",
                    self.value[key],
                )
        for key in required:
            if key not in self.value:
                raise self.source.error(
                    self.parts,
                    f"missing key `{key}`",
                    f"add `{key}:` under {self.path} (required keys: {', '.join(required)})",
                )
        return self

    def has(self, key: str) -> bool:
        """Whether this mapping node has `key`."""
        return isinstance(self.value, dict) and key in self.value

    def child(self, key: PathPart) -> Node:
        """The node at `key` (a mapping key or list index) of this node."""
        return Node(self.value[key], (*self.parts, key), self.source)

    def items(self) -> Iterator[Node]:
        """The element nodes of this list node (call `sequence` first)."""
        for index in range(len(self.value)):
            yield self.child(index)

    def sequence(self, fix: str) -> Node:
        """Check this node is a list."""
        if not isinstance(self.value, list):
            raise self.error(f"expected a list, got {type(self.value).__name__}", fix)
        return self

    # -- scalars -------------------------------------------------------------------------------
    def int_in(self, lo: int, hi: int, fix: str) -> int:
        """This node as an integer in lo..hi (bools, floats and strings are errors)."""
        value = self.value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(f"expected an integer in {lo}..{hi}, got {_kind(value, lo, hi)}", fix)
        if not lo <= value <= hi:
            raise self.error(f"must be in {lo}..{hi}", fix)
        return value

    def number_in(self, lo: float, hi: float, fix: str, *, lo_open: bool = False) -> float:
        """This node as a finite number in [lo, hi] (or (lo, hi] with `lo_open`)."""
        value = self.value
        bracket = "(" if lo_open else "["
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(
                f"expected a number in {bracket}{lo}, {hi}], got {_kind(value, lo, hi)}", fix
            )
        if abs(value) > sys.float_info.max or not math.isfinite(value):  # int: no overflow
            raise self.error("must be a finite number", fix)
        if (value <= lo if lo_open else value < lo) or value > hi:
            raise self.error(f"must be in {bracket}{lo}, {hi}]", fix)
        return float(value)

    def string(self, fix: str) -> str:
        """This node as a non-empty string."""
        if not isinstance(self.value, str) or not self.value.strip():
            raise self.error(f"expected a non-empty string, got {_kind(self.value)}", fix)
        return self.value

    def boolean(self, fix: str) -> bool:
        """This node as a YAML boolean (true/false)."""
        if not isinstance(self.value, bool):
            raise self.error(f"expected true or false, got {_kind(self.value)}", fix)
        return self.value


# Values in messages are cut short: a whole module list (or an alias bomb) is no help there.
_short_repr = reprlib.Repr()
_short_repr.maxstring = 60
_short_repr.maxother = 60
_short_repr.maxlist = _short_repr.maxdict = 4
_short_repr.maxlevel = 2


def _kind(value: Any, low: float | None = None, high: float | None = None) -> str:
    """What `value` is, for a message; a string YAML 1.1 took for text gets the number hint
    (`yaml_number_hint`) against the range [low, high] the key takes."""
    if value is None:
        return "nothing (an empty value)"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        hint = yaml_number_hint(value, low, high)
        if hint is not None:
            return f"the string {value!r}{hint}"
        return f"the string {_short_repr.repr(value)}"
    if isinstance(value, int | float):
        return f"the number {value!r}"
    return f"a {type(value).__name__}"


_LOOKS_LIKE_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def yaml_number_for(text: str) -> str | None:
    """`text` written so that YAML reads a number, when it is one YAML 1.1 took for a string
    (1e9: no dot, no exponent sign); else None."""
    if not _LOOKS_LIKE_NUMBER.fullmatch(text.strip()):
        return None
    mantissa, exponent = re.split("[eE]", text.strip())
    if "." not in mantissa:
        mantissa += ".0"
    if exponent[0] not in "+-":
        exponent = "+" + exponent
    return f"{mantissa}e{exponent}"


def yaml_number_hint(text: str, low: float | None = None, high: float | None = None) -> str | None:
    """For a number YAML 1.1 read as text (1e1): how to write it, or, when as a number it would
    be refused anyway (infinite, outside [low, high]), that; None when `text` is no number."""
    number = yaml_number_for(text)
    if number is None:
        return None
    value = float(number)
    if not math.isfinite(value):
        return " (YAML reads it as text; as a number it would be infinite)"
    if (low is not None and value < low) or (high is not None and value > high):
        bounds = (
            f"outside {low:g}..{high:g}"
            if low is not None and high is not None
            else f"below {low:g}"
            if low is not None
            else f"above {high:g}"
        )
        return f" (YAML reads it as text; as a number, {value:g}, it would be {bounds})"
    return f" (YAML reads it as text: write it as {number})"


DAMAGED_FILE_FIX = (
    "the file is damaged (e.g. zero bytes after a crash): restore it, or write it anew"
)


class UnreadableTaggedValue(yaml.constructor.ConstructorError):
    """A scalar whose text its tag does not fit: an explicit one (`!!int 1.5`, `!!bool maybe`)
    or the one YAML resolves it to (`2024-13-45` is read as a date)."""

    def __init__(self, node: yaml.Node) -> None:
        tag = str(node.tag).replace("tag:yaml.org,2002:", "!!")
        super().__init__(None, None, f"{node.value!r} cannot be read as {tag}", node.start_mark)


TAGGED_VALUE_FIX = (
    "write the value as its type reads it (1.5, true, 2024-05-01), or quote it to keep it as "
    "text; a `!!` tag before it, if any, goes"
)


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, except that a scalar whose text its tag does not convert raises
    UnreadableTaggedValue (a YAML error marking its line) instead of the bare ValueError,
    KeyError, AttributeError or IndexError that PyYAML's constructors let out."""

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, IndexError, OverflowError):
            raise UnreadableTaggedValue(node) from None


def yaml_syntax_message(file: str | Path, err: yaml.MarkedYAMLError) -> str:
    """One line `FILE:LINE:COL: YAML syntax error: PROBLEM` for a YAML error with a mark."""
    mark = err.problem_mark or err.context_mark
    where = f"{file}:{mark.line + 1}:{mark.column + 1}" if mark else str(file)
    problem = " ".join(p for p in (err.context, err.problem) if p)
    return f"{where}: YAML syntax error: {problem}"


def yaml_character_message(file: str | Path, text: str, err: yaml.reader.ReaderError) -> str:
    """One line `FILE:LINE: character #xNN is not allowed in YAML` for a reader error."""
    line = text.count("\n", 0, err.position) + 1
    return f"{file}:{line}: character #x{err.character:04X} is not allowed in YAML"


# Plain scalars that YAML 1.1 (PyYAML) reads as another number than the decimal written: a
# leading 0 is octal (0500 is 320), a colon base 60 (1:30 is 90).
_LEADING_ZERO = re.compile(r"[-+]?0[0-9_]+")
_BASE_60 = re.compile(r"[-+]?[0-9][0-9_]*(:[0-5]?[0-9])+(\.[0-9_]*)?")
_NUMBER_TAGS = ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")


def misread_number(node: yaml.Node) -> tuple[str, str] | None:
    """(why, fix) when the plain scalar `node` is a number YAML 1.1 reads otherwise than the
    decimal it looks like (a leading zero: octal; a colon: base 60), else None."""
    if not isinstance(node, yaml.ScalarNode) or node.style is not None:
        return None
    if node.tag not in _NUMBER_TAGS:
        return None
    text = str(node.value)
    if _LEADING_ZERO.fullmatch(text):
        read = yaml.safe_load(text)
        decimal = text.replace("_", "").lstrip("+")
        sign = "-" if decimal.startswith("-") else ""
        written = sign + (decimal.lstrip("-").lstrip("0") or "0")
        if read == int(written):  # 007: the same either way
            return None
        return (
            f"YAML reads a number with a leading 0 as octal ({read}, not {written})",
            f"write {written} (without the leading zero), or quote it if it is not a number",
        )
    if _BASE_60.fullmatch(text):
        return (
            f"YAML reads a number with a colon in base 60 ({yaml.safe_load(text)})",
            "write the number as a plain decimal (or quote it if it is not a number)",
        )
    return None


def load_yaml_document(
    path: str | Path, what: str, fix_missing: str, fix_empty: str | None = None
) -> Node:
    """Read and parse one YAML file into a `Node` at the top level.

    `what` names the kind of file in messages ("robot config"); `fix_missing` is the fix shown
    when the file does not exist, `fix_empty` when it holds nothing. Raises ConfigError for a
    missing or unreadable file, a YAML syntax error (with line and column), a duplicate key
    (with line) or an empty document.
    """
    file = Path(path)
    kind = unreadable_kind(file)
    if kind is not None:
        what_file = what.removesuffix(" file")
        raise ConfigError(f"{file}: is {kind}, not a {what_file} file", fix_missing)
    try:
        text = read_input_text(file)
    except FileNotFoundError:
        raise ConfigError(f"{file}: {what} not found", fix_missing) from None
    except IsADirectoryError:
        raise ConfigError(
            f"{file}: is a directory, not a {what.removesuffix(' file')} file", fix_missing
        ) from None
    except UnicodeDecodeError as err:
        raise not_utf8_error(file, what, err) from None
    except OSError as err:
        raise ConfigError(
            f"{file}: cannot read {what}: {err}", "check the file's permissions"
        ) from None
    try:
        loader = ConfigLoader(text)  # its reader refuses control characters here already
    except yaml.reader.ReaderError as err:
        raise ConfigError(
            f"{yaml_character_message(file, text, err)} (read as a {what})", DAMAGED_FILE_FIX
        ) from None
    try:
        root = loader.get_single_node()
        if root is None:
            raise ConfigError(
                f"{file}: {what} is empty",
                fix_empty
                or f"write the {what} as YAML (the README's section on it lists its keys)",
            )
        lines: dict[tuple[PathPart, ...], int] = {}
        _record_lines(root, (), lines, file, set())
        data = loader.construct_document(root)
    except UnreadableTaggedValue as err:
        raise ConfigError(yaml_syntax_message(file, err), TAGGED_VALUE_FIX) from None
    except yaml.MarkedYAMLError as err:
        raise ConfigError(
            yaml_syntax_message(file, err),
            "fix the YAML at that line (indentation, a missing `:` or an unclosed bracket)",
        ) from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{file}: YAML error: {err}", "fix the YAML syntax") from None
    except RecursionError:
        raise ConfigError(
            f"{file}: {what} is nested too deeply to read", "write it with ordinary nesting"
        ) from None
    finally:
        loader.dispose()
    return Node(data, (), Source(file, lines))


def _record_lines(
    node: yaml.Node,
    parts: tuple[PathPart, ...],
    lines: dict[tuple[PathPart, ...], int],
    file: Path,
    visited: set[int],
) -> None:
    """Map each key path under `node` to its 1-based line; raise on duplicate mapping keys.

    A node reached again through a YAML alias is not walked again (`visited` holds node ids),
    so nested aliases cannot make the walk exponential.
    """
    lines.setdefault(parts, node.start_mark.line + 1)
    misread = misread_number(node)
    if misread is not None:
        why, fix = misread
        raise ConfigError(
            f"{file}:{node.start_mark.line + 1}: {format_key_path(parts)} = {node.value}: {why}",
            fix,
        )
    if id(node) in visited:
        return
    visited.add(id(node))
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            key = str(key_node.value)
            line = key_node.start_mark.line + 1
            if key in seen:
                raise ConfigError(
                    f"{file}:{line}: {format_key_path((*parts, key))}: duplicate key "
                    f"(first given at line {seen[key]})",
                    "keep one of the two entries; YAML would silently use the last one",
                )
            seen[key] = line
            lines[(*parts, key)] = line
            _record_lines(value_node, (*parts, key), lines, file, visited)
    elif isinstance(node, yaml.SequenceNode):
        for index, item_node in enumerate(node.value):
            _record_lines(item_node, (*parts, index), lines, file, visited)
