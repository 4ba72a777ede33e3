"""Notice, while frames are recorded, when a running NatNet stream falls silent or loses every
marker, and when it recovers."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from robot_ctl.mocap.ingest import MocapIngest

SILENCE_WARNING_S = 2.0  # a running stream without a frame for this long is reported
NO_FRAMES_WARNING_S = 2.0  # no frame at all this long after the first poll is reported
SILENT_AT_END_S = 1.0  # no frame in a trial's first or last this-many seconds: the stream was lost
MARKERLESS_WINDOW_S = 2.0
"""Frames over this long (s) are weighed for the markerless notice."""
MARKERLESS_SHARE = 0.5
"""Once markers were seen, the stream is reported markerless while at least this share of the
frames of the last MARKERLESS_WINDOW_S hold no measured marker."""
MARKERLESS_MIN_FRAMES = 10  # fewer frames in the window are too few to judge


class StreamWatch:
    """Counts the silences of a running stream and says when each begins and ends.

    `say(text)` gets each report (a warning with its fix, or the notice that frames came again);
    `poll()` is called every ~0.1 s by whoever waits on the recording. A stream that sent no
    frame at all `no_frames_s` after the first poll is reported once, with the ingest's
    `no_frames_problem` (None: not, e.g. when the recording is shorter and its summary says it).
    """

    def __init__(
        self,
        ingest: MocapIngest,
        say: Callable[[str], None],
        silence_s: float = SILENCE_WARNING_S,
        no_frames_s: float | None = NO_FRAMES_WARNING_S,
    ) -> None:
        self.ingest = ingest
        self.say = say
        self.silence_s = silence_s
        self.no_frames_s = no_frames_s
        self._first_poll_ns: int | None = None
        self.silences = 0  # times the stream stopped for longer than silence_s
        self.silent_s = 0.0  # time without frames in those silences (s)
        self.longest_s = 0.0
        self._silent_since_ns: int | None = None
        self._frequency_told: set[tuple[float, float]] = set()  # (reported, measured) Hz
        self.markerless_spells = 0  # times most frames came without a measured marker
        self._counts: deque[tuple[int, int, int]] = deque()  # (ns, frames, with markers)
        self._markerless_since_ns: int | None = None

    def poll(self) -> None:
        """Report once a running stream is silent for `silence_s`, and again when it resumes;
        and once per wrong clock frequency (not again for each restarted stream)."""
        self._tell_frequency()
        self._watch_markers()
        now_ns = time.monotonic_ns()
        if self._first_poll_ns is None:
            self._first_poll_ns = now_ns
        last_ns = self.ingest.last_frame_ns
        if last_ns is None:
            self._tell_no_frames(now_ns)
            return
        if self._silent_since_ns is not None and last_ns > self._silent_since_ns:
            gap_s = (last_ns - self._silent_since_ns) / 1e9
            self._end_silence(gap_s)
            self.say(
                f"mocap frames again after {gap_s:.1f} s without any (now at frame "
                f"{self.ingest.last_frame_number})"
            )
        elif self._silent_since_ns is None and now_ns - last_ns > self.silence_s * 1e9:
            self._silent_since_ns = last_ns
            self.silences += 1
            self.say(
                f"warning: no mocap frames from {self.ingest.target.server} for "
                f"{self.silence_s:g} s (last frame {self.ingest.last_frame_number})\n"
                f"  fix: {self._silence_fix()}; frames are taken again as soon as they come"
            )

    def _tell_no_frames(self, now_ns: int) -> None:
        """Once, `no_frames_s` after the first poll without any frame: why, and the fix."""
        assert self._first_poll_ns is not None
        waited_s = (now_ns - self._first_poll_ns) / 1e9
        if self.no_frames_s is None or waited_s < self.no_frames_s:
            return
        self.no_frames_s = None  # told once
        problem = self.ingest.no_frames_problem(waited_s)
        if problem is not None:
            self.say(f"warning: {problem[0]}\n  fix: {problem[1]}")

    def _watch_markers(self) -> None:
        """Report once when, after markers were seen, most frames of the last
        MARKERLESS_WINDOW_S hold none (every marker lost or occluded; a simulated world behind
        real time sends such frames), and again when they hold markers again."""
        now_ns = time.monotonic_ns()
        frames, seen = self.ingest.frames, self.ingest.frames_with_markers
        self._counts.append((now_ns, frames, seen))
        while now_ns - self._counts[0][0] > MARKERLESS_WINDOW_S * 1e9:
            self._counts.popleft()
        _, frames_then, seen_then = self._counts[0]
        window, seen_in = frames - frames_then, seen - seen_then
        if window < MARKERLESS_MIN_FRAMES or seen == 0:
            return  # too few frames to judge, or no marker seen yet (nothing was lost)
        share = 1.0 - seen_in / window
        if self._markerless_since_ns is None and share >= MARKERLESS_SHARE:
            self._markerless_since_ns = now_ns
            self.markerless_spells += 1
            self.say(
                f"warning: {window - seen_in} of the last {window} mocap frames from "
                f"{self.ingest.target.server} ({share:.0%}) hold no measured marker: those "
                f"times have no robot position\n  fix: {self._markerless_fix()}"
            )
        elif self._markerless_since_ns is not None and share < MARKERLESS_SHARE:
            gone_s = (now_ns - self._markerless_since_ns) / 1e9
            self._markerless_since_ns = None
            self.say(f"mocap frames hold markers again, after {gone_s:.1f} s mostly without")

    def _markerless_fix(self) -> str:
        """What to check when most frames came without markers: Motive, this run's world, or
        the world of a simulated OptiTrack elsewhere (`robotctl sim mocap`)."""
        dropout = self.ingest.target.marker_dropout
        if self.ingest.target.simulated and dropout > 0:
            return (
                f"this run's world occludes markers (markers: dropout_rate {dropout:g} in the "
                "--world file), or it is behind real time and sends frames without markers "
                "until it catches up: lower dropout_rate or dropout_frames, or stop other load "
                "here"
            )
        if self.ingest.target.simulated:
            return (
                "the simulated world is behind real time (a busy machine, or a world that costs "
                "more than real time here: a Lego field, a fine step_ms), so its frames go out "
                "without markers; it catches up when it can: stop other load here, or lower --hz"
            )
        if self.ingest.simulated_server:
            return (
                "the server is the simulated OptiTrack, not Motive: its world is behind real time "
                "(a busy machine, or a world that costs more than real time: a Lego field, a "
                "fine step_ms), so its frames go out without markers; it catches up when it "
                "can: stop other load on the computer `robotctl sim mocap` runs on"
            )
        return (
            "check that the cameras see the robot's markers (occlusion, lighting, a marker come "
            "off) and that its rigid bodies are enabled in Motive; `analyze` leaves those times "
            "out"
        )

    def _silence_fix(self) -> str:
        """What to check when the stream fell silent: Motive, this run's world, or a simulated
        OptiTrack elsewhere (`robotctl sim mocap`)."""
        if self.ingest.target.simulated:
            # Its frames wait at most 0.5 s for a world that fell behind, then go out without
            # markers: a silence means its process stopped sending, not a slow world.
            return (
                "the simulated OptiTrack runs in this run's world process, which stopped "
                "sending: it died (the trial then stops by itself) or gets no CPU (a world that "
                "only fell behind sends frames without markers, not silence)"
            )
        if self.ingest.simulated_server:
            return (
                "the server is the simulated OptiTrack, not Motive: check that its `robotctl sim "
                "mocap` (or `python -m sim_backend.natnet_server`) still runs (--duration and "
                "Ctrl-C end it) and gets CPU"
            )
        return (
            "check that Motive is still running and streaming (Live mode, Broadcast Frame "
            "Data) and the network to it"
        )

    def _tell_frequency(self) -> None:
        verdict = self.ingest.client.frequency_verdict
        if verdict is None or not verdict.refuted:
            return
        told = (verdict.reported_hz, round(verdict.measured_hz, -3))  # within a kHz: the same
        if told in self._frequency_told:
            return
        self._frequency_told.add(told)
        self.say(
            f"warning: the NatNet server {self.ingest.target.server} reports a clock frequency "
            f"of {verdict.reported_hz:.0f} Hz, but its frames' stamps advance "
            f"{verdict.measured_hz:.0f} ticks per second: frames are timed with the measured "
            "frequency\n  fix: check that only Motive answers on that address and command port; "
            "if it does, its server info is wrong (report it to OptiTrack); this trial's times "
            "are right"
        )

    def finish(self) -> None:
        """Count a silence still going on at the end of the recording."""
        if self._silent_since_ns is not None:
            self._end_silence((time.monotonic_ns() - self._silent_since_ns) / 1e9)

    def summary(self) -> dict[str, float]:
        """The silences so far: how many, their total and the longest (s)."""
        return {
            "silences": self.silences,
            "silent_s": round(self.silent_s, 2),
            "longest_silence_s": round(self.longest_s, 2),
            "markerless_spells": self.markerless_spells,
        }

    def _end_silence(self, gap_s: float) -> None:
        self.silent_s += gap_s
        self.longest_s = max(self.longest_s, gap_s)
        self._silent_since_ns = None
