"""zenoh session configuration shared by every robotctl command (run, monitor, replay, router).

Default: local-only. Multicast scouting and gossip are off, and nothing listens beyond
`tcp/127.0.0.1:7447`. The flags open it up:

    --zenoh-listen EP     listen on EP (repeatable), e.g. tcp/0.0.0.0:7447 for a lab network
    --zenoh-connect EP    connect to EP (repeatable), e.g. a router tcp/192.168.1.10:7447
    --zenoh-config FILE   a zenoh JSON5/JSON/YAML config: taken as is (zenoh's own defaults fill
                          what it leaves out); --zenoh-listen/--zenoh-connect still override it

Roles pick the defaults when no endpoint flag is given: a `robot` (run, replay) listens on
tcp/127.0.0.1:7447, or only connects when --zenoh-connect is given; a `viewer` (monitor) connects to
tcp/127.0.0.1:7447 and listens nowhere; a `router` listens on tcp/127.0.0.1:7447.

Mode: a session that connects and listens nowhere is a zenoh *client*, otherwise a *peer* (a router
is a router). This matters: a zenoh router does not relay between two peers that reached it with
gossip off, so `run --zenoh-connect R` and `monitor --zenoh-connect R` must both be clients of R.
A client opens only once it reaches one of its endpoints (and reconnects by itself later).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import socket
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

import zenoh

from robot_ctl.errors import ConfigError, UsageError
from robot_ctl.input_files import read_input_text, special_file_kind, unreadable_kind

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LISTEN_FLAG = "--zenoh-listen"
CONNECT_FLAG = "--zenoh-connect"
CONFIG_FLAG = "--zenoh-config"
AUTH_FLAG = "--auth"
MODES = ("peer", "client", "router")
Role = Literal["robot", "viewer", "router"]
# How long opening a link may take (zenoh's transport/unicast/open_timeout; its 10 s default
# held a monitor 10 s at an endpoint that accepts TCP and never answers zenoh). A zenoh
# handshake takes milliseconds on a lab network.
OPEN_TIMEOUT_S = 2.0

_HOST_PORT_PROTOCOLS = {"tcp", "udp", "tls", "quic", "ws"}
_OTHER_PROTOCOLS = {"unixsock-stream", "unixpipe", "serial", "vsock"}
PORT_ZERO_WHY = "port 0 lets the system pick a port, which nobody could then connect to"
_ENDPOINT = re.compile(r"(?P<proto>[a-z][a-z0-9\-]*)/(?P<addr>[^?#]+)(?P<rest>[?#].*)?")
_CONFIG_SUFFIXES = (".json5", ".json", ".yaml", ".yml")


def _strip_location(text: str) -> str:
    return re.sub(r"\s+at /\S+:\d+\.?", "", str(text).strip()).strip()


def short_zenoh_error(err: BaseException) -> str:
    """A zenoh error message without the Rust source location zenoh appends (`... at /path:N.`)."""
    text = _strip_location(str(err))
    return text.splitlines()[0] if text else type(err).__name__


def _parse_error_text(text: str) -> str:
    """zenoh's JSON5 syntax error (` --> L:C`, the source line, a caret, `= expected ...`) as
    `line L, column C: expected ...`, followed by the offending line and the caret."""
    where = re.search(r"-->\s*(\d+):(\d+)", text)
    reason = re.search(r"^\s*=\s*(.+)$", text, re.MULTILINE)
    # A well-formed file with a key or value zenoh does not take: its serde error, as Rust's
    # debug text `Message { msg: "...", location: Some(Location { line: L, column: C }) }`.
    serde = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    if serde is not None:
        at = re.search(r"line: (\d+), column: (\d+)", text)
        prefix = f"line {at[1]}, column {at[2]}: " if at else ""
        return prefix + serde[1].replace('\\"', '"')
    if where is None or reason is None:
        lines = [line.rstrip() for line in text.splitlines() if line.strip()]
        return " / ".join(lines) if lines else "unreadable"
    source = re.search(r"^\s*\d+\s*\|\s?(.*)$", text, re.MULTILINE)
    caret = re.search(r"^\s*\|(\s*\^.*)$", text, re.MULTILINE)
    out = f"line {where[1]}, column {where[2]}: {reason[1].strip()}"
    if source is not None:
        out += f"\n    {source[1]}"
        if caret is not None:
            out += f"\n   {caret[1].rstrip('-')}"
    return out


def _rejected_config_reason(text: str) -> str:
    """Why zenoh refused a syntactically valid config (it says only `Invalid configuration:
    <the whole config as JSON>`): the one check we can name, else a short generic reason."""
    start = text.find("{")
    config: object = None
    if start >= 0:
        try:
            config, _ = json.JSONDecoder().raw_decode(text[start:])
        except ValueError:
            config = None
    usrpwd: object = None
    if isinstance(config, dict):
        auth = (config.get("transport") or {}).get("auth") or {}
        usrpwd = auth.get("usrpwd") if isinstance(auth, dict) else None
    if isinstance(usrpwd, dict):
        user, password = usrpwd.get("user"), usrpwd.get("password")
        if (user is None) != (password is None):
            given, missing = ("user", "password") if password is None else ("password", "user")
            return (
                f"transport.auth.usrpwd has a {given} but no {missing}: zenoh needs both "
                "(or neither)"
            )
    return "zenoh refused the configuration (one of its values is inconsistent)"


def validate_endpoint(endpoint: str, flag: str) -> str:
    """Return `endpoint` if it reads `<protocol>/<address>[?meta][#config]`, else UsageError.

    For tcp, udp, tls, quic and ws the address must be HOST:PORT with PORT 1..65535 (IPv6 hosts
    in brackets). The error names `flag` and shows a valid example.
    """
    example = f"e.g. {flag} {DEFAULT_ENDPOINT}"
    match = _ENDPOINT.fullmatch(endpoint.strip()) if isinstance(endpoint, str) else None
    if match is None:
        raise UsageError(
            f"{flag} {endpoint!r} is not a zenoh endpoint (<protocol>/<address>)", fix=example
        )
    proto, addr = match["proto"], match["addr"]
    if proto in _HOST_PORT_PROTOCOLS:
        host, sep, port = addr.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise UsageError(
                f"{flag} {endpoint!r}: the address must be HOST:PORT with PORT 1..65535",
                fix=example,
            )
        if "/" in host:
            raise UsageError(
                f"{flag} {endpoint!r}: the host {host!r} contains '/' (one '/' goes between the "
                f"protocol and HOST:PORT)",
                fix=f"write {proto}/HOST:PORT, {example}",
            )
        if host.startswith("[") != host.endswith("]"):
            raise UsageError(f"{flag} {endpoint!r}: unbalanced [ ] around the IPv6 host", example)
        if int(port) == 0:
            raise UsageError(
                f"{flag} {endpoint!r}: {PORT_ZERO_WHY}",
                fix=f"give the port, {example}",
            )
    elif proto not in _OTHER_PROTOCOLS:
        known = ", ".join(sorted(_HOST_PORT_PROTOCOLS | _OTHER_PROTOCOLS))
        raise UsageError(f"{flag} {endpoint!r}: unknown protocol {proto!r} ({known})", example)
    return endpoint.strip()


def _insert(config: zenoh.Config, key: str, value: object, what: str) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except (zenoh.ZError, ValueError) as err:
        raise UsageError(
            f"{what}: {short_zenoh_error(err)}", fix=f"fix the value of {what}"
        ) from err


def _load_config_file(path: str | Path) -> zenoh.Config:
    if not str(path).strip():
        raise ConfigError(
            f"{CONFIG_FLAG} '': empty file name",
            fix="give the path of a zenoh config file (.json5, .json or .yaml)",
        )
    file = Path(path)
    if file.is_dir():
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: is a directory, not a file",
            fix="give the path of a zenoh config file (.json5, .json or .yaml) inside it",
        )
    kind = special_file_kind(file)
    if kind is not None:
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: is {kind}, not a file",
            fix="give the path of a zenoh config file (.json5, .json or .yaml)",
        )
    if not file.is_file():
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: no such file",
            fix="give the path of a zenoh config file (.json5, .json or .yaml)",
        )
    if file.suffix.lower() not in _CONFIG_SUFFIXES:
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: zenoh reads only .json5, .json and .yaml config files",
            fix="rename the file with one of those extensions",
        )
    try:
        file.read_bytes()
        return zenoh.Config.from_file(str(file))
    except OSError as err:
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: cannot read it ({err.strerror})",
            fix=f"check that this user may read it (ls -l {shlex.quote(str(file))})",
        ) from err
    except zenoh.ZError as err:
        text = _strip_location(str(err))
        first = _first_json5_character(file)
        if first not in ("{", "") and file.suffix.lower() != ".yaml":
            reason = f"it must hold one object, {{ ... }}, but starts with {first!r}"
        elif text.startswith("Invalid configuration"):
            reason = _rejected_config_reason(text)
        else:
            reason = _parse_error_text(text)
        raise ConfigError(
            f"{CONFIG_FLAG} {file}: not a valid zenoh config: {reason}",
            fix="see https://zenoh.io/docs/manual/configuration/ for the keys and format",
        ) from err


def _first_json5_character(file: Path) -> str:
    """The first character of a JSON5 file past whitespace and comments ('' if none)."""
    text = file.read_text(encoding="utf-8", errors="replace")
    text = re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.DOTALL).lstrip()
    return text[:1]


def _refuse_port_zero(config: zenoh.Config, file: str | Path, listen: bool, connect: bool) -> None:
    """UsageError for a listen (or connect) endpoint of the config `file` on port 0, as for the
    flags: the system picks a port nobody could find. `listen`, `connect`: whether the file's
    endpoints of that kind are used (the flags replace them)."""
    kinds: tuple[tuple[Literal["listen", "connect"], bool], ...] = (
        ("listen", listen),
        ("connect", connect),
    )
    for which, used in kinds:
        for endpoint in endpoints(config, which) if used else []:
            match = _ENDPOINT.fullmatch(endpoint)
            if match is None or match["proto"] not in _HOST_PORT_PROTOCOLS:
                continue
            port = match["addr"].rpartition(":")[2]
            if port.isdigit() and int(port) == 0:
                raise UsageError(
                    f"{CONFIG_FLAG} {file}: {which}/endpoints {endpoint!r}: {PORT_ZERO_WHY}",
                    f"give the port in the file, e.g. {DEFAULT_ENDPOINT}",
                )


def make_config(
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    mode: str | None = None,
) -> zenoh.Config:
    """Build a zenoh.Config; without arguments a local-only peer on tcp/127.0.0.1:7447.

    listen / connect: endpoints (None = the default: listen on DEFAULT_ENDPOINT unless `connect`
    is given, in which case listen nowhere; with a config file, None keeps the file's value).
    config_file: a zenoh config file taken as the base (ConfigError when unreadable or invalid).
    mode: "peer", "client" or "router"; None = "client" when it connects and listens nowhere,
    else "peer"; with a config file, None keeps the file's mode.
    Multicast scouting and gossip are turned off unless a config file is given.
    Raises UsageError naming --zenoh-listen / --zenoh-connect for a malformed endpoint.
    """
    if mode is not None and mode not in MODES:
        raise UsageError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    # An endpoint given twice is one endpoint (listening on it twice failed as "in use").
    listen_list = (
        None
        if listen is None
        else list(dict.fromkeys(validate_endpoint(e, LISTEN_FLAG) for e in listen))
    )
    connect_list = (
        None
        if connect is None
        else list(dict.fromkeys(validate_endpoint(e, CONNECT_FLAG) for e in connect))
    )
    if config_file is not None:
        config = _load_config_file(config_file)
        _refuse_port_zero(config, config_file, listen_list is None, connect_list is None)
    else:
        config = zenoh.Config()
        _insert(config, "scouting/multicast/enabled", False, "scouting/multicast/enabled")
        _insert(config, "scouting/gossip/enabled", False, "scouting/gossip/enabled")
        _insert(
            config,
            "transport/unicast/open_timeout",
            round(OPEN_TIMEOUT_S * 1000),
            "transport/unicast/open_timeout",
        )
        if listen_list is None:
            listen_list = [] if connect_list else [DEFAULT_ENDPOINT]
        if connect_list is None:
            connect_list = []
        if mode is None:
            mode = "client" if connect_list and not listen_list else "peer"
    if mode is not None:
        _insert(config, "mode", mode, "zenoh mode")
    if listen_list is not None:
        _insert(config, "listen/endpoints", listen_list, LISTEN_FLAG)
    if connect_list is not None:
        _insert(config, "connect/endpoints", connect_list, CONNECT_FLAG)
    own = set(endpoints(config, "listen")) & set(endpoints(config, "connect"))
    if own:
        endpoint = sorted(own)[0]
        raise UsageError(
            f"{endpoint} is both where this session listens and where it connects: it would "
            "connect to itself",
            f"drop it from {CONNECT_FLAG} (others connect to it there) or from {LISTEN_FLAG}",
        )
    return config


def add_zenoh_flags(parser: argparse.ArgumentParser, listen_aliases: Sequence[str] = ()) -> None:
    """Add --zenoh-listen, --zenoh-connect and --zenoh-config to a command's parser.

    listen_aliases: extra option strings for --zenoh-listen (the router's `--listen`).
    """
    group = parser.add_argument_group("zenoh (default: local only, tcp/127.0.0.1:7447)")
    group.add_argument(
        LISTEN_FLAG,
        *listen_aliases,
        dest="zenoh_listen",
        action="append",
        metavar="EP",
        help="listen on this zenoh endpoint (repeatable), e.g. tcp/0.0.0.0:7447",
    )
    group.add_argument(
        CONNECT_FLAG,
        dest="zenoh_connect",
        action="append",
        metavar="EP",
        help="connect to this zenoh endpoint (repeatable), e.g. tcp/192.168.1.10:7447",
    )
    group.add_argument(
        CONFIG_FLAG,
        dest="zenoh_config",
        metavar="FILE",
        help="zenoh config file (.json5/.json/.yaml) used as is; the two flags above override "
        "its endpoints",
    )


def config_from_args(args: argparse.Namespace, role: Role = "robot") -> zenoh.Config:
    """The zenoh.Config for a command from its parsed zenoh flags and its role (see module doc)."""
    listen = getattr(args, "zenoh_listen", None)
    connect = getattr(args, "zenoh_connect", None)
    config_file = getattr(args, "zenoh_config", None)
    mode = None
    if role == "viewer" and config_file is None:
        if listen is None and connect is None:
            connect = [DEFAULT_ENDPOINT]
        listen = listen or []
    elif role == "router":
        mode = "router"
        if config_file is None:
            listen = listen if listen is not None else [DEFAULT_ENDPOINT]
            connect = connect or []
        elif listen is None:
            config = make_config(listen, connect, config_file, mode)
            if _listen_left_to_zenoh(config):
                # zenoh's own default for a router is every interface (tcp/[::]:7447): a
                # client's config file must not open the router to the LAN unasked.
                listen = [DEFAULT_ENDPOINT]
    config = make_config(listen, connect, config_file, mode)
    if role != "router" and mode_of(config) == "router":
        raise ConfigError(
            f'{CONFIG_FLAG} {config_file}: mode "router" is for `robotctl router`: a run, '
            "replay or monitor that routes takes its peers' links down with it when it ends",
            'set mode: "peer" (or "client"), and start `robotctl router` for a router',
        )
    return config


def _listen_left_to_zenoh(config: zenoh.Config) -> bool:
    """True when a config names no listen endpoints of its own: zenoh then reports its
    per-mode defaults ({"router": [...], "peer": [...]}) instead of a list."""
    try:
        return isinstance(json.loads(config.get_json("listen/endpoints")), dict)
    except (zenoh.ZError, ValueError, TypeError):
        return True


def endpoints(config: zenoh.Config, which: Literal["listen", "connect"]) -> list[str]:
    """The endpoints a config will listen on or connect to (for messages to the user)."""
    try:
        value = json.loads(config.get_json(f"{which}/endpoints"))
    except (zenoh.ZError, ValueError, TypeError):
        return []
    if isinstance(value, dict):  # zenoh's per-mode default: {"router": [...], "peer": [...]}
        mode = json.loads(config.get_json("mode")) or "peer"
        value = value.get(mode, [])
    return [str(e) for e in value] if isinstance(value, list) else []


def mode_of(config: zenoh.Config) -> str:
    """The zenoh mode a config opens in ("peer", "client" or "router"; zenoh's default "peer")."""
    try:
        mode = json.loads(config.get_json("mode"))
    except (zenoh.ZError, ValueError, TypeError):
        mode = None
    return mode if mode in MODES else "peer"


def tcp_listener_at(endpoint: str, timeout_s: float = 0.5) -> bool | None:
    """Whether something accepts TCP connections at a tcp/HOST:PORT endpoint (None: not tcp or
    not decidable). Tells "nothing runs there" from "it refused our zenoh session"."""
    match = _ENDPOINT.fullmatch(endpoint.strip())
    if match is None or match["proto"] != "tcp":
        return None
    host, _, port = match["addr"].rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def unreachable_reason(
    connect: Sequence[str],
    has_credentials: bool = False,
    timed_out_s: float | None = None,
    open_failed: bool = True,
) -> str:
    """Why a session could not reach `connect`, probed per tcp endpoint: nothing listens;
    something listens but did not answer as zenoh within `timed_out_s` seconds (the open waited
    that long: another program, or a stopped process); or it refused the session quickly
    (credentials of a router with --auth, or another program that closed the connection).
    `open_failed` False: no open failed to tell the two apart (a peer or router that keeps
    retrying in the background), so both are named."""
    answering = [e for e in connect if tcp_listener_at(e)]
    if not answering:
        where = ", ".join(connect) or "nothing"
        listen = connect[0] if len(connect) == 1 else "EP"
        return (
            f"nothing accepts connections on {where}: start `robotctl router --listen "
            f"{listen}` there (or the robot's run with --zenoh-listen {listen}), or fix the "
            "endpoint"
        )
    if timed_out_s is not None:
        return (
            f"{', '.join(answering)} accepts TCP connections but did not answer as zenoh within "
            f"{timed_out_s:g} s: is a robotctl run or router listening there, or another "
            "program (or a stopped one)? Fix the endpoint"
        )
    creds = (
        "check the user/password in your --zenoh-config file"
        if has_credentials
        else "a robotctl router started with --auth needs transport.auth.usrpwd user and "
        "password in a --zenoh-config file"
    )
    if not open_failed:
        return (
            f"{', '.join(answering)} accepts TCP connections but no zenoh session opened: "
            f"either it refuses this one ({creds}) or it is not zenoh (another program, or a "
            "stopped one)"
        )
    return (
        f"{', '.join(answering)} accepts connections but refused the zenoh session at once: "
        f"either it refuses this one ({creds}) or it is not zenoh (another program closed the "
        "connection: fix the endpoint)"
    )


def has_credentials(config: zenoh.Config) -> bool:
    """True when the config carries a transport.auth.usrpwd user."""
    try:
        return json.loads(config.get_json("transport/auth/usrpwd/user")) is not None
    except (zenoh.ZError, ValueError, TypeError):
        return False


def open_timeout_s(config: zenoh.Config) -> float:
    """How long the config lets zenoh open a link (transport/unicast/open_timeout, s)."""
    try:
        return float(json.loads(config.get_json("transport/unicast/open_timeout"))) / 1000
    except (zenoh.ZError, ValueError, TypeError):
        return 10.0  # zenoh's default


def _open_error(config: zenoh.Config, err: BaseException, waited_s: float) -> UsageError:
    """The error for a failed zenoh.open that took `waited_s` seconds."""
    text = short_zenoh_error(err)
    listen = ", ".join(endpoints(config, "listen")) or "nothing"
    connect_list = endpoints(config, "connect")
    connect = ", ".join(connect_list) or "nothing"
    if "in use" in text.lower():
        fix = (
            f"another process (robotctl run, router?) already listens there: pass "
            f"{LISTEN_FLAG} with a free port, or {CONNECT_FLAG} to join the running one"
        )
    elif "unable to connect" in text.lower():
        limit = open_timeout_s(config)
        # A refusal (credentials) comes at once; an endpoint that never answers takes the limit.
        timed_out = limit if waited_s >= 0.8 * limit else None
        fix = unreachable_reason(connect_list, has_credentials(config), timed_out)
    else:
        fix = f"check {LISTEN_FLAG} / {CONNECT_FLAG} / {CONFIG_FLAG}"
    return UsageError(
        f"cannot open the zenoh session (listen: {listen}; connect: {connect}): {text}", fix=fix
    )


def read_auth_file(path: str | Path) -> dict[str, str]:
    """Read a user/password file for `robotctl router --auth FILE`.

    Format: one `user:password` per line; blank lines and lines starting with `#` are ignored.
    The user is everything before the first `:` (no spaces), the password the rest of the line
    (it may contain `:`; surrounding spaces are stripped). Raises ConfigError naming the file and
    line for anything else, or when the file holds no user.
    """
    if not str(path).strip():
        raise ConfigError(
            f"{AUTH_FLAG} '': empty file name",
            fix="give a text file with one user:password per line",
        )
    file = Path(path)
    if file.is_dir():
        raise ConfigError(
            f"{AUTH_FLAG} {file}: is a directory, not a file",
            fix="give a text file with one user:password per line",
        )
    kind = unreadable_kind(file)
    if kind is not None:
        raise ConfigError(
            f"{AUTH_FLAG} {file}: is {kind}, not a file",
            fix="give a text file with one user:password per line",
        )
    try:
        text = read_input_text(file)
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) else "not UTF-8 text"
        raise ConfigError(
            f"{AUTH_FLAG} {file}: cannot read it ({reason})",
            fix="give a readable text file with one user:password per line",
        ) from err
    users: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        user, password = user.strip(), password.strip()
        where = f"{AUTH_FLAG} {file} line {number}"
        if not sep or not user or not password:
            raise ConfigError(
                f"{where}: expected user:password with both parts non-empty",
                fix="write one user:password per line (# starts a comment line)",
            )
        if any(c.isspace() for c in user):
            raise ConfigError(f"{where}: user name {user!r} contains a space", fix="remove it")
        if user in users:
            raise ConfigError(f"{where}: user {user!r} appears twice", fix="keep one line per user")
        users[user] = password
    if not users:
        raise ConfigError(
            f"{AUTH_FLAG} {file}: no user:password line", fix="add at least one user:password line"
        )
    return users


@contextmanager
def open_session(
    config: zenoh.Config, auth_file: str | Path | None = None
) -> Iterator[zenoh.Session]:
    """Open a zenoh session and always close it on exit (zenoh hangs the interpreter otherwise).

    auth_file: a user/password file (see read_auth_file) whose users the session accepts
    (zenoh `transport/auth/usrpwd`); zenoh reads it at open, from a private copy that is deleted
    right after. Raises UsageError (naming the endpoints and the flags to change) when zenoh
    cannot open the session: an address in use, an unreachable endpoint in client mode, a bad
    config; ConfigError for a bad auth file.
    """
    began = time.monotonic()
    try:
        if auth_file is None:
            session = zenoh.open(config)
        else:
            users = read_auth_file(auth_file)
            with tempfile.TemporaryDirectory(prefix="robotctl-auth-") as private:
                dictionary = Path(private) / "usrpwd.txt"
                fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                with os.fdopen(fd, "w", encoding="utf-8") as out:
                    out.writelines(f"{user}:{password}\n" for user, password in users.items())
                _insert(config, "transport/auth/usrpwd/dictionary_file", str(dictionary), AUTH_FLAG)
                session = zenoh.open(config)
    except zenoh.ZError as err:
        raise _open_error(config, err, time.monotonic() - began) from err
    try:
        yield session
    finally:
        close_session(session)


def close_session(session: zenoh.Session) -> None:
    """Close `session`. zenoh gives up closing after about 10 s when a peer or router has
    stalled (suspended, hung) and raises; by then everything of ours is done (a trial file is
    closed before telemetry), so that is a warning on stderr, not a failure."""
    try:
        session.close()
    except zenoh.ZError as err:
        print(
            f"robotctl: warning: the zenoh session did not close cleanly ({err}): a peer or "
            "router connected to it stopped answering (suspended or hung); nothing is lost",
            file=sys.stderr,
        )
