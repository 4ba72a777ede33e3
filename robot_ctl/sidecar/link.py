"""The loop's end of the sidecar: start it, hand it frames without ever blocking, close it.

`send()` appends the frame to a pending list; every `flush_interval_s` (and for every event) it
writes what the pipe takes in one `writev`, and what the pipe does not take waits for the next
flush. Batching matters: each write wakes the sidecar, and on a VM a write that wakes another
process costs ~30 µs, a fifth of the tick budget, where appending a frame costs ~1 µs. If the
sidecar falls more than `max_pending_bytes` behind, or dies, `send()` raises `SidecarGone` once
(the trial stops safely: recorded data must not be lost silently) and drops all after that.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import signal
import subprocess
import time
from collections import deque
from itertools import islice
from types import TracebackType
from typing import Any

from robot_ctl.childproc import python_command, same_code_env
from robot_ctl.errors import ExitCode, RobotCtlError
from robot_ctl.sidecar.framing import end_frame, frame, spec_frame
from robot_ctl.sidecar.spec import SidecarSpec

STARTUP_TIMEOUT_S = 30.0
CLOSE_TIMEOUT_S = 120.0
DEFAULT_MAX_PENDING_BYTES = 256 * 1024 * 1024
DEFAULT_FLUSH_INTERVAL_S = 0.01  # telemetry reaches zenoh at most this much later
FLUSH_BYTES = 64 * 1024
PIPE_SIZE_BYTES = 1024 * 1024  # Linux's default pipe-max-size; the default pipe holds 64 KiB
_WRITEV_MAX = 256
_F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


class SidecarError(RobotCtlError):
    """The sidecar could not open what the spec asks for (its own error, with its exit code)."""

    def __init__(self, message: str, fix: str, code: ExitCode) -> None:
        super().__init__(message, fix)
        self.exit_code = code


class SidecarGone(RobotCtlError):
    """The sidecar died or fell too far behind: telemetry and recording stopped."""

    exit_code = ExitCode.DATA


class SidecarLink:
    """Starts `python -m robot_ctl.sidecar` for `spec` and feeds it frames; use as a context."""

    def __init__(
        self,
        spec: SidecarSpec,
        max_pending_bytes: int = DEFAULT_MAX_PENDING_BYTES,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
    ) -> None:
        self.spec = spec
        self.max_pending_bytes = max_pending_bytes
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._next_flush_ns = 0
        self._proc: subprocess.Popen[bytes] | None = None
        self._fd = -1
        self._pending: deque[bytes | memoryview] = deque()
        self._pending_bytes = 0
        self._gone: SidecarGone | None = None
        self._behind = False  # gone only as too far behind: what is pending is still its to take
        self.sent = 0
        self.lost = 0
        self.ready: dict[str, Any] = {}
        self.summary: dict[str, Any] | None = None
        self._status_buffer = bytearray()

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self, timeout_s: float = STARTUP_TIMEOUT_S) -> SidecarLink:
        """Start the sidecar and wait until it has opened everything (or raise its error)."""
        self._proc = subprocess.Popen(
            python_command("-m", "robot_ctl.sidecar"),
            env=same_code_env(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            close_fds=True,
        )
        assert self._proc.stdin is not None
        self._fd = self._proc.stdin.fileno()
        try:
            os.write(self._fd, spec_frame(self.spec.to_json()))
            reply = self._read_status(timeout_s)
        except BaseException:
            self._kill()
            raise
        if reply is None or "ready" not in reply:
            code = self._kill()
            error = (reply or {}).get("error")
            if error:
                raise SidecarError(
                    error["message"], error.get("fix", ""), ExitCode(error.get("code", 1))
                )
            raise SidecarError(
                f"the telemetry/recording process did not start (exit status {code})",
                "see its messages above; run `robotctl run --no-telemetry` without --record "
                "to rule it out",
                ExitCode.INTERNAL,
            )
        self.ready = reply
        with contextlib.suppress(OSError):  # a smaller pipe only means a longer `_pending`
            fcntl.fcntl(self._fd, _F_SETPIPE_SZ, PIPE_SIZE_BYTES)
        os.set_blocking(self._fd, False)
        return self

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> dict[str, Any] | None:
        """Hand over what is pending and the end frame, end the stream and wait for the sidecar
        to finish. (A stream that ends without the end frame tells the sidecar that the loop's
        process vanished: it records that in the trial file.)

        Returns its summary (messages, telemetry and recorder counts), None if it gave none.
        """
        proc = self._proc
        if proc is None:
            return self.summary
        self._proc = None
        deadline = time.monotonic() + timeout_s
        if (self._gone is None or self._behind) and self._fd >= 0:
            # A failure here is kept in `gone`; the summary says what the sidecar got. One that
            # fell behind is handed what it had not taken: the robot has stopped, it may catch up.
            end = end_frame(time.monotonic_ns(), self.lost)
            self._pending.append(end)
            self._pending_bytes += len(end)
            with contextlib.suppress(OSError, SidecarGone):
                self._drain(deadline)
            if self._pending:  # not taken by the deadline: the end frame, and what was before it
                self.lost += len(self._pending) - 1
                self._pending.clear()
                self._pending_bytes = 0
        assert proc.stdin is not None
        with contextlib.suppress(OSError):
            proc.stdin.close()
        self._proc = proc
        reply = self._read_status(max(0.1, deadline - time.monotonic()), want="summary")
        self._proc = None
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        self.summary = reply.get("summary") if reply else None
        return self.summary

    def __enter__(self) -> SidecarLink:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- the hot path ------------------------------------------------------------------------

    def send(self, kind: str, payload: bytes, t_ns: int) -> None:
        """Queue one message for the sidecar; hand the queue to the pipe when a flush is due
        (every flush interval, at 64 KiB, and for every event). Never blocks.

        Raises SidecarGone once when the sidecar is dead or too far behind; later calls drop.
        """
        if self._gone is not None:
            self.lost += 1
            return
        data = frame(kind, payload, t_ns)
        self._pending.append(data)
        self._pending_bytes += len(data)
        self.sent += 1
        now = time.monotonic_ns()
        if now < self._next_flush_ns and self._pending_bytes < FLUSH_BYTES and kind != "event":
            return
        self._next_flush_ns = now + self._flush_interval_ns
        self._flush()
        if self._pending_bytes > self.max_pending_bytes:
            self._behind = True
            self._fail(
                f"the telemetry/recording process fell {self._pending_bytes >> 20} MiB behind",
                "lower --hz, or record to a faster disk; the trial file holds everything up to "
                "that moment (it is handed over after the stop), not the ramp to rest",
            )

    def flush(self) -> None:
        """Hand everything pending to the pipe now, as far as it takes it (never blocks)."""
        if self._gone is None and self._pending:
            self._next_flush_ns = time.monotonic_ns() + self._flush_interval_ns
            self._flush()

    @property
    def pending_bytes(self) -> int:
        """Bytes handed to `send` that the pipe has not taken yet."""
        return self._pending_bytes

    @property
    def gone(self) -> SidecarGone | None:
        """The failure, once the sidecar died or fell too far behind."""
        return self._gone

    def _flush(self) -> None:
        pending = self._pending
        while pending:
            try:
                written = os.writev(self._fd, list(islice(pending, _WRITEV_MAX)))
            except BlockingIOError:
                return
            except OSError as err:
                # It may have said why before it ended (the recorder failed, say).
                reply = self._read_status(0.5, want="summary") if self._proc is not None else None
                error = (reply or {}).get("error")
                if error:
                    self._fail(error["message"], error.get("fix", ""))
                status = self._proc.poll() if self._proc is not None else None
                self._fail(
                    f"the telemetry/recording process ended ({_how_it_ended(status, err)})",
                    "any messages it left are above; a trial file it left open can be rebuilt "
                    "with `robotctl recover FILE FIXED.mcap`",
                )
            self._pending_bytes -= written
            while written:
                head = pending[0]
                if len(head) <= written:
                    written -= len(head)
                    pending.popleft()
                else:
                    pending[0] = memoryview(head)[written:]
                    written = 0

    def _drain(self, deadline: float) -> None:
        """Write everything pending, waiting for the pipe (until `deadline`, monotonic s)."""
        while self._pending and time.monotonic() < deadline:
            self._flush()
            if self._pending:
                select.select([], [self._fd], [], 0.1)

    def _fail(self, message: str, fix: str) -> None:
        self._gone = SidecarGone(message, fix)
        if not self._behind:  # a dead process takes nothing more
            self.lost += len(self._pending)
            self._pending.clear()
            self._pending_bytes = 0
        raise self._gone

    # -- status lines ------------------------------------------------------------------------

    def _read_status(self, timeout_s: float, want: str = "ready") -> dict[str, Any] | None:
        """The sidecar's next status line (JSON) carrying `want` or `error`; None at EOF/timeout."""
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\n" in self._status_buffer:
                line, _, rest = bytes(self._status_buffer).partition(b"\n")
                self._status_buffer = bytearray(rest)
                try:
                    reply = json.loads(line)
                except ValueError:
                    continue
                if isinstance(reply, dict) and (want in reply or "error" in reply):
                    return reply
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            ready, _, _ = select.select([fd], [], [], remaining)
            if not ready:
                return None
            chunk = os.read(fd, 65536)
            if not chunk:
                return None
            self._status_buffer += chunk

    def _kill(self) -> int | None:
        proc = self._proc
        self._proc = None
        if proc is None:
            return None
        if proc.poll() is None:
            proc.kill()
        code = proc.wait()
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        return code


def _how_it_ended(status: int | None, err: OSError) -> str:
    """How the sidecar ended, in words: killed by a signal (a negative status), its exit
    status, or, while it is still being reaped, the broken pipe that showed it."""
    if status is not None and status < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-status).name}"
        return f"killed by signal {-status}"
    if status is not None:
        return f"exit status {status}"
    return f"its stream broke: {err.strerror or err}"
