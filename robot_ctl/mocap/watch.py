"""Notice, while frames are recorded, when a running NatNet stream falls silent and resumes."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from robot_ctl.mocap.ingest import MocapIngest

SILENCE_WARNING_S = 2.0  # a running stream without a frame for this long is reported
SILENT_AT_END_S = 1.0  # no frame in a trial's first or last this-many seconds: the stream was lost


class StreamWatch:
    """Counts the silences of a running stream and says when each begins and ends.

    `say(text)` gets each report (a warning with its fix, or the notice that frames came again);
    `poll()` is called every ~0.1 s by whoever waits on the recording.
    """

    def __init__(
        self,
        ingest: MocapIngest,
        say: Callable[[str], None],
        silence_s: float = SILENCE_WARNING_S,
    ) -> None:
        self.ingest = ingest
        self.say = say
        self.silence_s = silence_s
        self.silences = 0  # times the stream stopped for longer than silence_s
        self.silent_s = 0.0  # time without frames in those silences (s)
        self.longest_s = 0.0
        self._silent_since_ns: int | None = None
        self._frequency_told: set[tuple[float, float]] = set()  # (reported, measured) Hz

    def poll(self) -> None:
        """Report once a running stream is silent for `silence_s`, and again when it resumes;
        and once per wrong clock frequency (not again for each restarted stream)."""
        self._tell_frequency()
        last_ns = self.ingest.last_frame_ns
        if last_ns is None:
            return  # no frame yet: the no-frames warning covers that
        now_ns = time.monotonic_ns()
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

    def _silence_fix(self) -> str:
        """What to check when the stream fell silent: Motive, or the simulated world."""
        if self.ingest.target.simulated:
            # Its frames wait at most 0.5 s for a world that fell behind, then go out without
            # markers: a silence means its process stopped sending, not a slow world.
            return (
                "the simulated OptiTrack runs in this run's world process, which stopped "
                "sending: it died (the trial then stops by itself) or gets no CPU (a world that "
                "only fell behind sends frames without markers, not silence)"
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
        }

    def _end_silence(self, gap_s: float) -> None:
        self.silent_s += gap_s
        self.longest_s = max(self.longest_s, gap_s)
        self._silent_since_ns = None
