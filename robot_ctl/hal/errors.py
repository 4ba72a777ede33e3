"""Typed servo-bus errors. No bus failure is ever silent: each raises one of these."""

from __future__ import annotations

from enum import IntFlag

from robot_ctl.errors import ExitCode, RobotCtlError


class AlarmBits(IntFlag):
    """The error byte of a Protocol 1.0 status packet (AX-12A e-manual, status packet)."""

    INPUT_VOLTAGE = 0x01
    ANGLE_LIMIT = 0x02
    OVERHEATING = 0x04
    RANGE = 0x08
    CHECKSUM = 0x10
    OVERLOAD = 0x20
    INSTRUCTION = 0x40


def decode_alarm_bits(error_byte: int) -> list[str]:
    """Names of every error bit set in a status packet's error byte (not just the first)."""
    return [bit.name.lower() for bit in AlarmBits if error_byte & bit and bit.name]


class BusError(RobotCtlError):
    """Base of all servo-bus failures."""

    exit_code = ExitCode.BUS

    def __init__(self, message: str, fix: str = "", servo_id: int | None = None) -> None:
        super().__init__(message, fix)
        self.servo_id = servo_id


class BusTimeout(BusError):
    """A servo did not answer within the packet timeout."""


class LateReply(BusTimeout):
    """No reply yet when `read_states`' time budget ran out, before the packet timeout: a servo
    slower than usual for a moment, or one that is gone. Judged like a timeout, counted apart."""


class PingOnly(BusTimeout):
    """A servo answers PING but not READ: its Status Return Level is 0 (PING only)."""


PING_ONLY_FIX = (
    "`robotctl firmware apply` sets Status Return Level 2 (reply to all); robotctl needs every "
    "reply to confirm its writes"
)


def ping_only(servo_id: int) -> PingOnly:
    """The PingOnly error for `servo_id`, with its message and fix."""
    return PingOnly(
        f"servo {servo_id} answers PING but not READ: its Status Return Level is 0",
        fix=PING_ONLY_FIX,
        servo_id=servo_id,
    )


class CorruptPacket(BusError):
    """A reply was malformed: bad header, length, id or checksum."""


class PortGone(BusError):
    """The serial device disappeared (unplugged U2D2, closed pty) or cannot be opened."""


class ServoAlarm(BusError):
    """A servo reported error bits in its status packet; `bits` holds all of them decoded."""

    exit_code = ExitCode.ALARM

    def __init__(self, servo_id: int, error_byte: int, value: int | None = None) -> None:
        self.error_byte = error_byte
        self.bits = decode_alarm_bits(error_byte)
        self.value = value
        names = ", ".join(self.bits) or "none"
        super().__init__(
            f"servo {servo_id} reports alarm: {names} (error byte 0x{error_byte:02X})",
            fix=_alarm_fix(AlarmBits(error_byte)),
            servo_id=servo_id,
        )


# Error bits with which a servo refuses the instruction itself; any other alarm bit only reports
# a standing condition (overload, heat, voltage), and the write it answers was carried out.
NOT_EXECUTED_BITS = AlarmBits.INSTRUCTION | AlarmBits.CHECKSUM | AlarmBits.RANGE


class InstructionCorrupted(CorruptPacket):
    """A servo answered with the checksum error bit: our instruction reached it damaged, so it
    did not carry it out (e-manual, Protocol 1.0 status packet). Sending it again is safe."""


def reply_error(servo_id: int, error_byte: int, value: int | None = None) -> BusError:
    """The error for a status packet of `servo_id` with `error_byte` set: InstructionCorrupted
    when the checksum bit says the instruction arrived damaged (retried like a garbled reply;
    a bus fault, not an alarm), else ServoAlarm (`value`: what was read or written)."""
    if error_byte & AlarmBits.CHECKSUM:
        return InstructionCorrupted(
            f"servo {servo_id} received a damaged instruction (checksum error bit, error byte "
            f"0x{error_byte:02X}) and did not carry it out",
            fix="check the bus cables and connectors (a loose or noisy daisy chain); robotctl "
            "sends such an instruction again a few times before it gives up",
            servo_id=servo_id,
        )
    return ServoAlarm(servo_id, error_byte, value)


class ServoShutDown(BusError):
    """Servos whose Torque Limit is 0 (an alarm shutdown, e-manual Torque Limit (34)): they would
    stay limp with torque on, whether or not their alarm bit still shows."""

    exit_code = ExitCode.ALARM

    def __init__(self, servo_ids: list[int]) -> None:
        self.servo_ids = sorted(servo_ids)
        super().__init__(
            f"servo(s) {self.servo_ids} have Torque Limit 0: an alarm in their Shutdown mask "
            "(overload or overheating) switched them off, and they would stay limp",
            fix="find what tripped them (a jammed joint, heat), then power-cycle the servos: "
            "Torque Limit is reloaded from Max Torque at power-on (still 0 after that: their "
            "Max Torque is 0; `robotctl firmware apply` sets it)",
            servo_id=self.servo_ids[0],
        )


class TorqueFailed(BusError):
    """Torque Enable could not be written to some servos; every other servo was written.

    `failed` maps each servo id that failed to its error; `enabled` is what was being written.
    """

    def __init__(self, enabled: bool, failed: dict[int, BusError]) -> None:
        self.enabled = enabled
        self.failed = dict(failed)
        state = "on" if enabled else "off"
        each = "; ".join(
            err.message if _names_servo(err.message, i) else f"servo {i}: {err.message}"
            for i, err in sorted(failed.items())
        )
        super().__init__(
            f"torque could not be turned {state} on servo(s) {sorted(failed)} ({each})",
            fix=(
                "switch the robot's servo power off before touching it; then check those "
                "servos' cables and power (robotctl scan)"
                if not enabled
                else "check those servos' cables and power (robotctl scan)"
            ),
            servo_id=min(failed),
        )
        if all(isinstance(err, ServoAlarm) for err in failed.values()):
            self.exit_code = ExitCode.ALARM


def _names_servo(message: str, servo_id: int) -> bool:
    """Whether `message` starts by naming servo `servo_id` ("servo 5: ...", "servo 5 received
    ..."), so that it is not named twice."""
    head = f"servo {servo_id}"
    return message.startswith(head) and message[len(head) : len(head) + 1] in (":", " ", "")


SHUTDOWN_RECOVERY = (
    "a servo that shut down has Torque Limit 0 and stays limp even with torque re-enabled: "
    "power-cycle it (Torque Limit is reloaded from Max Torque at power-on)"
)
"""How an AX-12A recovers from an alarm shutdown (e-manual, Torque Limit (34))."""


def _alarm_fix(bits: AlarmBits) -> str:
    hints = []
    if bits & AlarmBits.OVERLOAD:
        hints.append("free the jammed joint")
    if bits & AlarmBits.OVERHEATING:
        hints.append("let the servo cool below its temperature limit before running again")
    if bits & (AlarmBits.OVERLOAD | AlarmBits.OVERHEATING):  # the Shutdown bits of ax12a.yaml
        hints.append(SHUTDOWN_RECOVERY)
    if bits & AlarmBits.INPUT_VOLTAGE:
        hints.append("check the supply (the paper's robots use 11.2 V) and the voltage limits")
    if bits & AlarmBits.ANGLE_LIMIT:
        hints.append("keep goals inside the CW/CCW angle limits (robotctl firmware verify)")
    if bits & (AlarmBits.CHECKSUM | AlarmBits.INSTRUCTION | AlarmBits.RANGE):
        hints.append("check cabling and that only one program drives the bus")
    return "; ".join(hints)
