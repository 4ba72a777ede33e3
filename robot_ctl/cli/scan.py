"""`robotctl scan`: list every servo on a bus with id, model, firmware, voltage, temperature,
torque and position (ticks).

Exit codes: 0 when at least one servo answered and none reported trouble; 6 (ALARM) when a servo
answered with alarm bits (it is still listed, with its alarms); 5 (BUS) when no servo answered,
or a reply was corrupt (two servos sharing an id, bad cabling). The listing is printed first in
every case, `[]` with `--json` when nothing answered, so scripts can read it either way; also
after Ctrl-C part way (exit 130), which then names the ids it did not probe.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from robot_ctl.cli.servo_ids import parse_id_ranges
from robot_ctl.config.robot import id_ranges
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.hal.bus import PingInfo, ServoBus
from robot_ctl.hal.control_table import MAX_ID
from robot_ctl.hal.errors import (
    AlarmBits,
    BusError,
    BusTimeout,
    CorruptPacket,
    PingOnly,
    PortGone,
    ServoAlarm,
)
from robot_ctl.hal.units import voltage_raw_to_v
from robot_ctl.interrupts import interrupt_cause


@dataclass
class FoundServo:
    """One servo that answered a scan; voltage in V, temperature in °C; torque_on: its Torque
    Enable (a run killed mid-trial leaves it on), None where the read was lost."""

    id: int
    model: int
    firmware: int | None
    voltage_v: float | None
    temperature_c: float | None
    alarms: list[str] = field(default_factory=list)
    torque_on: bool | None = None
    position_ticks: int | None = None  # Present Position: a joint's zero offset, read limp


@dataclass
class ScanReport:
    """What a scan found: the servos, and the ids whose replies were unusable (with why)."""

    servos: list[FoundServo] = field(default_factory=list)
    bad_ids: dict[int, str] = field(default_factory=dict)
    port_gone: PortGone | None = None  # the port vanished part way: the ids after it unscanned
    interrupted: str = ""  # what stopped the scan part way ("Ctrl-C", "SIGTERM"), if anything
    not_probed: list[int] = field(default_factory=list)  # the ids an interruption left out


CORRUPT_ATTEMPTS = 3  # an id is reported bad only after this many unusable replies in a row


PING_ATTEMPTS = 2  # an id whose PING goes unanswered this often has no servo (absent ids
# cost each attempt's reply timeout, so a full 0..253 scan takes twice as long as one try)


def scan_bus(bus: ServoBus, ids: list[int]) -> ScanReport:
    """Ping each id; for each servo found read firmware, voltage and temperature.

    Servos reporting alarm bits are listed with the alarm names; ids whose replies were corrupt
    are listed in `bad_ids`. A port that vanishes ends the scan with what was found so far and
    the error in `port_gone`; so does Ctrl-C (or SIGTERM, SIGHUP), with its cause in
    `interrupted` and the ids from the one being probed on in `not_probed`.
    """
    report = ScanReport()
    for index, servo_id in enumerate(ids):
        try:
            _scan_id(bus, servo_id, report)
        except KeyboardInterrupt:
            report.interrupted = interrupt_cause()
            report.not_probed = list(ids[index:])
            break
        if report.port_gone is not None:
            break
    return report


def _scan_id(bus: ServoBus, servo_id: int, report: ScanReport) -> None:
    """Probe one id into `report`: its servo, why its replies are unusable, or the port gone."""
    # One garbled reply is line noise, not a clash; one lost PING or READ is noise too,
    # not an absent servo or one at Status Return Level 0.
    for attempt in range(CORRUPT_ATTEMPTS):
        last = attempt + 1 == CORRUPT_ATTEMPTS
        try:
            report.servos.append(probe_servo(bus, servo_id))
        except PingOnly as err:
            if not last:
                continue
            report.bad_ids[servo_id] = f"{err.message}; fix: {err.fix}"
        except BusTimeout:
            if attempt + 1 < PING_ATTEMPTS:
                continue
        except PortGone as err:
            report.port_gone = err
            return
        except BusError as err:
            if not last:
                continue
            report.bad_ids[servo_id] = (
                f"{err.message} ({CORRUPT_ATTEMPTS} tries); fix: two servos probably share "
                "this id (a new AX-12A is id 1), or its cable is bad: connect the servos one "
                "at a time and give each its own id with `robotctl firmware set-id`"
            )
        break


def probe_servo(bus: ServoBus, servo_id: int) -> FoundServo:
    """Ping one servo and read its firmware, voltage and temperature; alarms are collected.

    Raises BusTimeout when nothing answers the ping, other BusErrors when its reply is unusable.
    A servo that answered the ping is listed even when a later read is lost (that value None).
    """
    alarms: set[str] = set()

    def value(read: Callable[[], int], found: bool = True) -> int | None:
        try:
            return int(read())
        except ServoAlarm as alarm:
            alarms.update(alarm.bits)
            return alarm.value
        except (BusTimeout, CorruptPacket):
            if not found:
                raise
            return None

    pinged: list[PingInfo] = []

    def ping() -> int:
        pinged.append(bus.ping(servo_id))
        return pinged[0].model

    model = value(ping, found=False)
    firmware = (  # the ping read it already, unless its replies carried alarm bits
        pinged[0].firmware if pinged else value(lambda: bus.read(servo_id, "firmware_version"))
    )
    voltage = value(lambda: bus.read(servo_id, "present_voltage"))
    temperature = value(lambda: bus.read(servo_id, "present_temperature"))
    torque = value(lambda: bus.read(servo_id, "torque_enable"))
    position = value(lambda: bus.read(servo_id, "present_position"))
    return FoundServo(
        id=servo_id,
        model=model if model is not None else -1,
        firmware=firmware,
        voltage_v=None if voltage is None else round(voltage_raw_to_v(voltage), 1),
        temperature_c=None if temperature is None else float(temperature),
        alarms=sorted(alarms),
        torque_on=None if torque is None else bool(torque),
        position_ticks=position,
    )


def format_table(report: ScanReport) -> str:
    """A human-readable table of the servos found."""
    lines = [
        f"{'id':>3}  {'model':>6}  {'firmware':>8}  {'voltage':>8}  {'temp':>6}  {'torque':>6}  "
        f"{'position':>8}  alarms"
    ]
    for s in report.servos:
        model = "AX-12A" if s.model == 12 else str(s.model)
        voltage = "?" if s.voltage_v is None else f"{s.voltage_v:.1f} V"
        temperature = "?" if s.temperature_c is None else f"{s.temperature_c:.0f} °C"
        firmware = "?" if s.firmware is None else str(s.firmware)
        alarms = ", ".join(s.alarms) or "-"
        torque = {True: "on", False: "off", None: "?"}[s.torque_on]
        position = "?" if s.position_ticks is None else str(s.position_ticks)
        lines.append(
            f"{s.id:>3}  {model:>6}  {firmware:>8}  {voltage:>8}  {temperature:>6}  {torque:>6}  "
            f"{position:>8}  {alarms}"
        )
    return "\n".join(lines)


def run_scan(args: argparse.Namespace) -> int:
    """Handler of `robotctl scan`: open the port, scan, print, return the exit code."""
    from robot_ctl.hal.dynamixel_bus import SUPPORTED_BAUD_RATES, DynamixelBus
    from robot_ctl.hal.port_discovery import bus_latency_ms, not_usb_fix, resolve_port

    ids = parse_id_ranges(args.ids)
    if args.baud not in SUPPORTED_BAUD_RATES:
        rates = ", ".join(str(b) for b in SUPPORTED_BAUD_RATES)
        raise UsageError(
            f"--baud {args.baud} is not an AX-12A baud rate", fix=f"use one of {rates}"
        )
    if not 0 < args.latency_ms <= 255:
        raise UsageError(
            f"--latency-ms {args.latency_ms} must be above 0 and at most 255",
            fix="give the FTDI latency timer in ms (1 after the fix; 16 is the Linux default)",
        )
    port = resolve_port(args.port)
    latency = bus_latency_ms(port, args.latency_ms, loop_hz=None)
    with DynamixelBus(port, baud=args.baud, latency_timer_ms=latency) as bus:
        report = scan_bus(bus, ids)
    if args.json:
        keys = ("id", "model", "firmware", "voltage_v", "temperature_c", "torque_on",
                "position_ticks", "alarms")  # fmt: skip
        rows = [{k: asdict(s)[k] for k in keys} for s in report.servos]
        print(json.dumps(rows))
    elif report.servos:
        print(format_table(report))
    for servo_id, why in sorted(report.bad_ids.items()):
        print(f"robotctl scan: id {servo_id}: {why}", file=sys.stderr)
    if report.port_gone is not None:  # after the listing of what was found before it went
        raise report.port_gone
    if report.interrupted:  # the findings so far, then why the scan ended there
        _tell_alarms(report)
        return _interrupted(report)
    if not report.servos and report.bad_ids:
        print(
            f"robotctl scan: error: no servo answered cleanly on {port} at {args.baud} baud: "
            "only unusable replies (above)\n  fix: see the fix of each id above",
            file=sys.stderr,
        )
        return ExitCode.BUS
    if not report.servos:
        print(
            f"robotctl scan: error: no servo answered on {port} at {args.baud} baud "
            f"(ids {args.ids})\n  fix: {not_usb_fix(port)}check the servo power supply and "
            "cable, and try the other baud rates with --baud (a new AX-12A is at 1000000); "
            "replies held back by a USB latency timer above --latency-ms (Linux's default is "
            "16 ms) are missed too: pass --latency-ms 16 or set the timer to 1 ms",
            file=sys.stderr,
        )
        return ExitCode.BUS
    if report.bad_ids:
        print(
            f"robotctl scan: error: {len(report.bad_ids)} id(s) gave only unusable replies "
            f"(above), so they are not in the list\n  fix: see each id's fix above; replies "
            "lost or garbled on several ids point at the cable or the power supply",
            file=sys.stderr,
        )
        return ExitCode.BUS
    return ExitCode.ALARM if _tell_alarms(report) else ExitCode.OK


def _tell_alarms(report: ScanReport) -> bool:
    """Print each servo's alarm with its readings and fix on stderr; True if there was any."""
    alarmed = [s for s in report.servos if s.alarms]
    for servo in alarmed:
        alarm = ServoAlarm(servo.id, sum(AlarmBits[name.upper()] for name in servo.alarms))
        reads = ", ".join(
            text
            for value, text in (
                (servo.voltage_v, f"{servo.voltage_v} V"),
                (servo.temperature_c, f"{servo.temperature_c} °C"),
            )
            if value is not None
        )
        print(
            f"robotctl scan: error: {alarm.message}"
            + (f", reading {reads}" if reads else "")
            + f"\n  fix: {alarm.fix}",
            file=sys.stderr,
        )
    return bool(alarmed)


def _interrupted(report: ScanReport) -> int:
    """Say that the scan was stopped part way (after its listing) and which ids it left out."""
    left = id_ranges(report.not_probed)
    found = len(report.servos)
    before = f"{found} servo{'' if found == 1 else 's'} found before" + (
        " (listed above)" if found else ""
    )
    print(
        f"robotctl scan: interrupted ({report.interrupted}): ids {left} were not probed; "
        f"{before}\n  fix: to scan the rest, run `robotctl scan` again with --ids "
        f"{left.replace(' ', '')}",
        file=sys.stderr,
    )
    return ExitCode.INTERRUPTED


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl scan` to `subparsers`."""
    parser = subparsers.add_parser(
        "scan",
        help="list the servos on a bus (id, model, firmware, voltage, temperature, torque)",
        description="Ping every id and list the servos that answer. Exit 0: servos found; "
        "5: none found or a corrupt reply; 6: a servo reports an alarm.",
    )
    parser.add_argument(
        "--port", required=True, help="serial device path, or 'auto' to find a U2D2 (0403:6014)"
    )
    parser.add_argument(
        "--ids",
        default=f"0-{MAX_ID}",
        help=f"ids to ping, e.g. 1-18 or 1,2,5-9 (default 0-{MAX_ID}, the whole bus)",
    )
    parser.add_argument("--baud", type=int, default=1_000_000, help="bits/s (default 1000000)")
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=1.0,
        help="USB latency the reply timeout allows for (default 1; use 16 if the FTDI latency "
        "timer cannot be lowered)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print a JSON list of {id, model, firmware, voltage_v, temperature_c, torque_on, "
        "position_ticks, alarms}",
    )
    parser.set_defaults(func=run_scan)
