"""Alignment of the NatNet server clock to the controller's monotonic clock.

Model: server_s = (1 + skew) · controller_s + offset_s, with server_s = ticks / f (f the
HighResClockFrequency from NAT_SERVERINFO) and controller_s = time.monotonic_ns() / 1e9.

Each echo round trip gives a triple (controller send ns, server ticks, controller receive ns);
the server stamp was taken between the send and the receive, so the line must pass within half
the RTT of the round trip's midpoint (its band). Samples are grouped into time buckets and only
the lowest-RTT sample of each bucket is used; over the kept buckets (a sliding window) the skew
is the one most likely given the bands and a crystal's tolerance (SKEW_PRIOR), within
±MAX_SKEW, and the offset the middle of what the bands allow at that skew (`fit_echoes`). So
slow echoes, which a least-squares fit followed when the good ones had no lever arm, can only
narrow what the fit may be: the skew moves off 0 only as far as the echoes demand. Every triple
is also recorded, for the trial file.

A server clock that jumps (Motive's computer restarted while recording, another server on the
same address) is noticed: an echo far off the fit (`CLOCK_JUMP_S`) is held, and when the next one
agrees with it instead of the fit, the fit starts over from those two (`clock_jumps`). Meanwhile,
and for any frame whose mapped mid-exposure time cannot be (after it was received, or more than
`MAX_FRAME_AGE_S` before while its transmit stamp maps as far off), frames are timed from
Motive's latency stamps instead. A frame that only arrived late (a backlog behind a stalled
receiver or network) is told from one of another clock by its numbering: when its frame number
and exposure stamp lie on the line that the frames timed by the fit drew (stamps advancing one
camera frame period per frame number), it keeps its mapped time.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from robot_ctl.mocap.packets import FrameOfData

NS_PER_S = 1_000_000_000
CLOCK_JUMP_S = 0.5  # an echo this far off the fit means the server clock jumped
MAX_FRAME_AGE_S = 2.0  # a frame exposed longer than this before it arrived is a wrong mapping
FUTURE_SLACK_NS = 20_000_000  # a frame mapped this far after its arrival is a wrong mapping
MAX_FRAME_PERIOD_S = 0.1  # the frame line's period: at least 10 FPS ...
MIN_FRAME_PERIOD_S = 1e-4  # ... and at most 10000 FPS
# A refit moves the mapping by up to half the RTT of the echoes it had (milliseconds on a loaded
# host): stepped, it put false gaps between frames. The move is slewed in instead, at this rate
# (frame intervals stretch or shrink by at most 1 %; 5 ms take 0.5 s), unless it is larger than
# MAX_SLEW_NS (then a step: the old fit was wrong, not noisy).
SLEW_RATE = 0.01
MAX_SLEW_NS = 20_000_000
# The skew is a crystal's: within ±100 ppm (SKEW_PRIOR, the σ of what is expected before the
# echoes show otherwise). MAX_SKEW bounds it at 500 ppm, the most NTP moves the rate of the
# controller's monotonic clock (the kernel's frequency limit; ntpd slews an offset at it), so a
# clock being slewed is still tracked. Echoes asking for more (a broken model, or chrony slewing
# a large offset faster) get the line of skew ±MAX_SKEW that misses them least.
SKEW_PRIOR = 100e-6
MAX_SKEW = 500e-6
SKEW_TOLERANCE = 1e-10  # resolution of the skew search (24 ns over a 240 s window)
MidExposureMethod = Literal["echo", "latency", "receive"]


@dataclass(frozen=True, slots=True)
class EchoSample:
    """One echo round trip: controller send/receive (monotonic ns) and server clock (ticks)."""

    client_send_ns: int
    server_ticks: int
    client_receive_ns: int

    @property
    def rtt_ns(self) -> int:
        """Round-trip time (ns)."""
        return self.client_receive_ns - self.client_send_ns

    @property
    def midpoint_ns(self) -> int:
        """Controller time (monotonic ns) the server stamp is assigned to."""
        return (self.client_send_ns + self.client_receive_ns) // 2

    def to_message(self) -> dict[str, int]:
        """The triple as a JSON-ready dict."""
        return {
            "client_send_ns": self.client_send_ns,
            "server_ticks": self.server_ticks,
            "client_receive_ns": self.client_receive_ns,
            "rtt_ns": self.rtt_ns,
        }


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """A fitted mapping between server ticks and controller monotonic time.

    `skew` is dimensionless (server seconds per controller second − 1), `offset_s` the server
    time at controller time 0, `uncertainty_ns` the bound of the mapping's error (ns) over the
    span of the echoes used: how far any line those echoes allow, of any skew they allow, lies
    from this one at either end of it (half the RTT plus a tick for one echo, whose skew is
    unknown); `skew_uncertainty` how far the skews they allow reach from `skew` (MAX_SKEW when
    they cannot tell); `residual_ns` the RMS distance (ns) of the echoes' midpoints from the
    line. `slew_ns` is what is added to the fitted mapping at controller time `slew_at_ns` (the
    previous fit's mapping there, so a refit does not step); it shrinks by SLEW_RATE per ns
    after that time, and applies whole before it (frames still arriving from then were exposed
    under the previous fit).
    """

    frequency_hz: float
    reference_ticks: int
    reference_ns: int
    slope: float  # server ns per controller ns, = 1 + skew
    samples_used: int
    uncertainty_ns: float
    residual_ns: float
    skew_uncertainty: float = MAX_SKEW
    slew_ns: int = 0
    slew_at_ns: int = 0

    @property
    def skew(self) -> float:
        """Server rate relative to the controller's, minus one (e.g. 1e-4 = 100 ppm fast)."""
        return self.slope - 1.0

    @property
    def offset_s(self) -> float:
        """Server time (s) at controller monotonic time 0."""
        return self.reference_ticks / self.frequency_hz - self.slope * self.reference_ns / NS_PER_S

    def controller_ns(self, ticks: int) -> int:
        """The controller monotonic time (ns) at which the server clock read `ticks`."""
        server_ns = (ticks - self.reference_ticks) * NS_PER_S / self.frequency_hz
        fitted = self.reference_ns + round(server_ns / self.slope)
        if self.slew_ns:
            # Not shrunk backwards: a frame sent 100 ms after its exposure, mapped after the
            # refit, was exposed before the join and got most of the step (audit18_mocap 1).
            left = abs(self.slew_ns) - SLEW_RATE * max(fitted - self.slew_at_ns, 0)
            if left > 0:
                return fitted + round(math.copysign(left, self.slew_ns))
        return fitted

    def slewed_from(self, previous: ClockEstimate, ticks: int) -> ClockEstimate:
        """This fit, joined without a step to `previous` at server clock reading `ticks`: the
        difference is slewed in at SLEW_RATE, or stepped when above MAX_SLEW_NS."""
        if previous.frequency_hz != self.frequency_hz:
            return self
        fitted = self.controller_ns(ticks)
        difference = previous.controller_ns(ticks) - fitted
        if difference == 0 or abs(difference) > MAX_SLEW_NS:
            return self
        return dataclasses.replace(self, slew_ns=difference, slew_at_ns=fitted)

    def server_ticks(self, controller_ns: int) -> int:
        """The server clock reading (ticks) at controller monotonic time `controller_ns`."""
        server_ns = (controller_ns - self.reference_ns) * self.slope
        return self.reference_ticks + round(server_ns * self.frequency_hz / NS_PER_S)

    def to_message(self) -> dict[str, float | int]:
        """The estimate as a JSON-ready dict."""
        return {
            "frequency_hz": self.frequency_hz,
            "offset_s": self.offset_s,
            "skew": self.skew,
            # A point of the line near the trial: server ticks at controller monotonic ns (the
            # intercept offset_s lies hours back, where skew's uncertainty weighs seconds).
            "reference_ticks": self.reference_ticks,
            "reference_ns": self.reference_ns,
            "samples_used": self.samples_used,
            "uncertainty_ns": self.uncertainty_ns,
            "skew_uncertainty": self.skew_uncertainty,
            "residual_ns": self.residual_ns,
        }


class ClockSync:
    """Offset and skew of the server clock from echo round trips.

    One thread (the client's receive thread) adds echoes; any thread may read `estimate` and
    map stamps, since each refit replaces the estimate object as a whole.

    `bucket_s`: width of the time buckets (s) among which the lowest-RTT sample is kept;
    `window_buckets`: how many of the latest buckets the fit uses (tracks slow drift);
    `max_rtt_s`: round trips slower than this are recorded but never used;
    `max_recorded`: bound on the triples kept in `samples` (older ones are counted, then dropped).
    """

    def __init__(
        self,
        frequency_hz: float | None = None,
        *,
        bucket_s: float = 0.25,
        window_buckets: int = 240,
        max_rtt_s: float = 0.01,
        max_recorded: int = 1_000_000,
    ) -> None:
        if bucket_s <= 0 or window_buckets < 1 or max_rtt_s <= 0 or max_recorded < 1:
            raise ValueError("bucket_s, window_buckets, max_rtt_s and max_recorded must be > 0")
        self.frequency_hz = frequency_hz
        self.bucket_ns = round(bucket_s * NS_PER_S)
        self.max_rtt_ns = round(max_rtt_s * NS_PER_S)
        self.samples: deque[EchoSample] = deque(maxlen=max_recorded)
        self.samples_dropped = 0
        self.samples_rejected = 0
        self._buckets: dict[int, EchoSample] = {}
        self._bucket_order: deque[int] = deque()
        self._window_buckets = window_buckets
        self._estimate: ClockEstimate | None = None
        self._jump: EchoSample | None = None  # an echo far off the fit, not confirmed yet
        self.clock_jumps = 0  # times the fit started over on a jumped server clock
        # The frames timed by the fit: the first (frame number, mid ticks) of the current run
        # and the ticks per frame number since (None until two frames give one).
        self._line_start: tuple[int, int] | None = None
        self._ticks_per_frame: float | None = None
        # The latest exposure stamp (ticks) a frame was timed by through the fit: a refit joins
        # the old mapping there, where the frames are, not at the echo's arrival (frames come
        # ~100 ms after their exposure from Motive, and the old mapping was still slewing).
        self._newest_mapped_ticks: int | None = None
        # Whether a time was mapped through the fit (of this clock): until then a refit has no
        # frame times to keep continuous and is taken whole, not slewed in (the first echo of
        # a burst, 9 ms RTT, put the fit 4.4 ms off, and frames held for the clock frequency
        # check were then mapped mid-slew, 2.6 ms off).
        self._mapped = False

    def set_frequency(self, frequency_hz: float) -> None:
        """Set the server clock frequency (ticks/s) from NAT_SERVERINFO; refits if needed."""
        if not frequency_hz or frequency_hz <= 0 or not math.isfinite(frequency_hz):
            raise ValueError(f"clock frequency must be a positive number, got {frequency_hz}")
        self.frequency_hz = float(frequency_hz)
        self._forget_frame_line()
        self._estimate = self._fit()

    def add_echo(
        self, client_send_ns: int, server_ticks: int, client_receive_ns: int
    ) -> EchoSample:
        """Record one round trip and update the estimate; returns the recorded sample."""
        sample = EchoSample(client_send_ns, server_ticks, client_receive_ns)
        if len(self.samples) == self.samples.maxlen:
            self.samples_dropped += 1
        self.samples.append(sample)
        if not 0 <= sample.rtt_ns <= self.max_rtt_ns:
            self.samples_rejected += 1
            return sample
        if self._off_the_fit(sample):
            held, self._jump = self._jump, sample
            if held is None or not self._agree(held, sample):
                return sample  # held until the next echo confirms (or not) the jump
            self.clock_jumps += 1
            self._jump = None
            self._forget_frame_line()
            self._buckets.clear()
            self._bucket_order.clear()
            self._add_to_bucket(held)
            self._add_to_bucket(sample)
            self._estimate = self._fit()
            return sample
        self._jump = None
        if self._add_to_bucket(sample):
            fitted, previous = self._fit(), self._estimate
            if fitted is not None and previous is not None and self._mapped:
                join = self._newest_mapped_ticks
                if join is None:
                    join = fitted.server_ticks(sample.client_receive_ns)
                fitted = fitted.slewed_from(previous, join)
            self._estimate = fitted
        return sample

    def _off_the_fit(self, sample: EchoSample) -> bool:
        """True when the sample's server stamp is more than CLOCK_JUMP_S off the current fit."""
        estimate = self._estimate
        if estimate is None:
            return False
        predicted = estimate.server_ticks(sample.midpoint_ns)
        return abs(sample.server_ticks - predicted) > CLOCK_JUMP_S * estimate.frequency_hz

    def _agree(self, first: EchoSample, second: EchoSample) -> bool:
        """True when two samples fit one server clock running at the controller's rate."""
        assert self.frequency_hz
        server_ns = (second.server_ticks - first.server_ticks) * NS_PER_S / self.frequency_hz
        controller_ns = second.midpoint_ns - first.midpoint_ns
        tolerance_ns = first.rtt_ns + second.rtt_ns + 1e-3 * abs(controller_ns)
        return abs(server_ns - controller_ns) <= tolerance_ns

    def _add_to_bucket(self, sample: EchoSample) -> bool:
        """Keep the sample if it is the best of its time bucket; True when it was kept."""
        bucket = sample.midpoint_ns // self.bucket_ns
        best = self._buckets.get(bucket)
        if best is None:
            self._buckets[bucket] = sample
            self._bucket_order.append(bucket)
            while len(self._bucket_order) > self._window_buckets:
                del self._buckets[self._bucket_order.popleft()]
        elif sample.rtt_ns < best.rtt_ns:
            self._buckets[bucket] = sample
        else:
            return False
        return True

    @property
    def estimate(self) -> ClockEstimate | None:
        """The current fit, or None without a clock frequency or a usable echo."""
        return self._estimate

    def ticks_to_seconds(self, ticks: int) -> float | None:
        """Server ticks as seconds of the server clock; None without a clock frequency."""
        return ticks / self.frequency_hz if self.frequency_hz else None

    def controller_ns(self, ticks: int) -> int | None:
        """The controller monotonic time (ns) of server clock reading `ticks`, when synced
        (a time so mapped is kept continuous by later refits, as a frame's is)."""
        if self._estimate is None:
            return None
        self._mapped = True
        return self._estimate.controller_ns(ticks)

    def mid_exposure_ns(self, frame: FrameOfData, receive_ns: int) -> tuple[int, MidExposureMethod]:
        """The frame's camera mid-exposure time on the controller's monotonic clock (ns).

        With an echo fit: the mid-exposure stamp mapped through it ("echo"), unless that lands
        after `receive_ns` or more than MAX_FRAME_AGE_S before it and the transmit stamp does
        too (a frame sent late keeps its mapping: only its transmit stamp must be near its
        arrival), and the frame does not lie on the line of frame number against exposure stamp
        that the frames so timed drew (a backlog that arrived late keeps its mapping too). Else,
        with the clock
        frequency: the receive time minus Motive's own latency, transmit − mid-exposure
        ("latency"; the network transit is ignored). Otherwise the receive time ("receive").
        """
        mid = frame.stamp_camera_mid_exposure
        if mid is not None and self._estimate is not None:
            mapped = self._estimate.controller_ns(mid)
            if self._plausible(mapped, receive_ns) or self._sent_late(frame, receive_ns):
                self._extend_frame_line(frame.frame_number, mid)
                return self._timed(mapped, mid), "echo"
            if mapped <= receive_ns + FUTURE_SLACK_NS and self._on_line(frame.frame_number, mid):
                return self._timed(mapped, mid), "echo"
        if mid is not None and frame.stamp_transmit is not None and self.frequency_hz:
            latency_ns = (frame.stamp_transmit - mid) * NS_PER_S / self.frequency_hz
            if 0 <= latency_ns < NS_PER_S:
                return receive_ns - round(latency_ns), "latency"
        return receive_ns, "receive"

    def _timed(self, mapped_ns: int, ticks: int) -> int:
        self._mapped = True
        if self._newest_mapped_ticks is None or ticks > self._newest_mapped_ticks:
            self._newest_mapped_ticks = ticks
        return mapped_ns

    def _sent_late(self, frame: FrameOfData, receive_ns: int) -> bool:
        """Exposed long before it came but sent just before it came: a starved sender, whose
        transmit stamp maps to the arrival, so the fit holds (a fit of another clock would
        not map it there)."""
        assert self._estimate is not None
        sent, mid = frame.stamp_transmit, frame.stamp_camera_mid_exposure
        if sent is None or mid is None or sent < mid:
            return False
        return self._plausible(self._estimate.controller_ns(sent), receive_ns)

    def _forget_frame_line(self) -> None:
        self._line_start = None
        self._ticks_per_frame = None
        self._newest_mapped_ticks = None  # stamps of another clock (or frequency)
        self._mapped = False

    def _extend_frame_line(self, number: int, mid: int) -> None:
        """Add a frame timed by the fit to the line of frame number against exposure stamp; a
        frame off the line (a restart, another frame rate) starts a new one."""
        if self._line_start is None or not self.frequency_hz:
            self._line_start = (number, mid)
            return
        first_number, first_mid = self._line_start
        if self._on_line(number, mid):
            frames = number - first_number
            if frames > 0:  # the longest baseline: the period's rounding error shrinks
                self._ticks_per_frame = (mid - first_mid) / frames
            return
        frames = number - first_number
        period = (mid - first_mid) / frames if frames > 0 else 0.0
        if self._ticks_per_frame is None and (
            MIN_FRAME_PERIOD_S <= period / self.frequency_hz <= MAX_FRAME_PERIOD_S
        ):
            self._ticks_per_frame = period
        else:
            self._line_start, self._ticks_per_frame = (number, mid), None

    def _on_line(self, number: int, mid: int) -> bool:
        """Whether frame `number` exposed at `mid` lies on the line the frames timed by the fit
        drew (one camera frame period per frame number): a frame of the same stream that only
        came late, before or after the newest one. A restarted or other server numbers and
        stamps anew. False until the line has a period."""
        if self._line_start is None or self._ticks_per_frame is None:
            return False
        first_number, first_mid = self._line_start
        predicted = first_mid + (number - first_number) * self._ticks_per_frame
        return abs(mid - predicted) <= 0.5 * self._ticks_per_frame

    @staticmethod
    def _plausible(mapped_ns: int, receive_ns: int) -> bool:
        """Whether a server time mapped to `mapped_ns` can belong to a datagram received at
        `receive_ns`: not after it, nor more than MAX_FRAME_AGE_S before it."""
        return receive_ns - MAX_FRAME_AGE_S * NS_PER_S <= mapped_ns <= receive_ns + FUTURE_SLACK_NS

    def _fit(self) -> ClockEstimate | None:
        if not self.frequency_hz or not self._buckets:
            return None
        return fit_echoes([self._buckets[b] for b in self._bucket_order], self.frequency_hz)


def fit_echoes(points: Sequence[EchoSample], frequency_hz: float) -> ClockEstimate:
    """The line server ns = offset + (1 + skew) · controller ns that the echoes `points` allow
    (server clock at `frequency_hz` ticks/s), with the skew most likely under SKEW_PRIOR.

    Each echo's server stamp was taken between its send and its receive: it bounds the line to
    a band of half its RTT (plus a tick) around its midpoint. The skew maximises the width of
    the offsets all bands allow times the prior (a least-squares fit let one slow echo set it,
    through the lever arm the good ones lacked: −3580 ppm for a true 0, frames off by 6.8 ms,
    audit22_truth W3), within ±MAX_SKEW; the offset is the middle of that width. Bands that
    no line crosses (the clocks' rates drifted within the window) give the line that misses
    them least.
    """
    best = min(points, key=lambda s: s.rtt_ns)
    reference_ticks, reference_ns = best.server_ticks, best.midpoint_ns
    ns_per_tick = NS_PER_S / frequency_hz
    midpoints = np.array([float(s.midpoint_ns - reference_ns) for s in points])
    server = np.array([(s.server_ticks - reference_ticks) * ns_per_tick for s in points])
    band = _EchoBands(
        midpoints, server - midpoints, np.array([s.rtt_ns / 2 + ns_per_tick for s in points])
    )
    if len(points) == 1 or float(np.ptp(band.m)) == 0.0:
        skew, low, high = 0.0, -MAX_SKEW, MAX_SKEW  # no lever arm: the nominal rate
    else:
        skew, low, high = band.most_likely_skew()
    offset = band.middle(skew)
    residuals = band.c - offset - skew * band.m
    if low <= high:
        uncertainty = band.widest_miss(skew, offset, low, high)
        skew_uncertainty = max(high - skew, skew - low)
    else:  # no line crosses every band: off by at most how far the line misses one
        uncertainty = float(np.max(np.abs(residuals) + band.w))
        skew_uncertainty = MAX_SKEW + abs(skew)
    return ClockEstimate(
        frequency_hz=frequency_hz,
        reference_ticks=reference_ticks + round(offset / ns_per_tick),
        reference_ns=reference_ns,
        slope=1.0 + skew,
        samples_used=len(points),
        uncertainty_ns=uncertainty,
        residual_ns=float(np.sqrt(np.mean(residuals**2))),
        skew_uncertainty=skew_uncertainty,
    )


@dataclass(frozen=True, slots=True)
class _EchoBands:
    """Echo bands relative to a reference echo: midpoint `m` (controller ns), `c` = server −
    controller ns at the midpoint, half-width `w` (ns). A line of skew k and offset a crosses
    band i when |c_i − a − k·m_i| ≤ w_i."""

    m: npt.NDArray[np.float64]
    c: npt.NDArray[np.float64]
    w: npt.NDArray[np.float64]

    def top(self, skew: float, at: float = 0.0) -> float:
        """The highest offset (ns) a line of `skew` may have and cross every band, measured at
        controller ns `at`."""
        return float(np.min(self.c + self.w - skew * (self.m - at)))

    def bottom(self, skew: float, at: float = 0.0) -> float:
        """The lowest such offset (ns) at controller ns `at`."""
        return float(np.max(self.c - self.w - skew * (self.m - at)))

    def width(self, skew: float) -> float:
        """The range of offsets (ns) of lines of `skew` crossing every band; < 0 when none."""
        return self.top(skew) - self.bottom(skew)

    def middle(self, skew: float) -> float:
        """The offset (ns) in the middle of those of `skew`."""
        return (self.top(skew) + self.bottom(skew)) / 2

    def most_likely_skew(self) -> tuple[float, float, float]:
        """The skew of most likely line and the range [low, high] of skews of lines crossing
        every band (low > high when none does), all within ±MAX_SKEW."""
        peak = _argmax(self.width, -MAX_SKEW, MAX_SKEW)
        if self.width(peak) <= 0:
            return peak, 1.0, -1.0
        low = _edge(self.width, peak, -MAX_SKEW)
        high = _edge(self.width, peak, MAX_SKEW)
        if high - low <= SKEW_TOLERANCE:
            return peak, low, high

        def log_posterior(skew: float) -> float:
            width = self.width(skew)
            if width <= 0:
                return -math.inf
            return math.log(width) - 0.5 * (skew / SKEW_PRIOR) ** 2

        return _argmax(log_posterior, low, high), low, high

    def widest_miss(self, skew: float, offset: float, low: float, high: float) -> float:
        """How far (ns) any line crossing every band with a skew in [low, high] is from this one
        at either end of the bands' span: the bound of the mapping's error there."""
        miss = 0.0
        for at in (float(np.min(self.m)), float(np.max(self.m))):
            here = offset + skew * at

            def highest(k: float, at: float = at) -> float:
                return self.top(k, at)

            def lowest(k: float, at: float = at) -> float:
                return -self.bottom(k, at)

            above, below = _argmax(highest, low, high), _argmax(lowest, low, high)
            miss = max(miss, self.top(above, at) - here, here - self.bottom(below, at))
        return miss


def _argmax(function: Callable[[float], float], low: float, high: float) -> float:
    """Where a concave `function` of the skew peaks in [low, high] (golden-section search, to
    SKEW_TOLERANCE)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    left, right = high - ratio * (high - low), low + ratio * (high - low)
    f_left, f_right = function(left), function(right)
    while high - low > SKEW_TOLERANCE:
        if f_left >= f_right:
            high, right, f_right = right, left, f_left
            left = high - ratio * (high - low)
            f_left = function(left)
        else:
            low, left, f_left = left, right, f_right
            right = low + ratio * (high - low)
            f_right = function(right)
    return (low + high) / 2


def _edge(function: Callable[[float], float], inside: float, outside: float) -> float:
    """The skew between `inside` (function ≥ 0 there) and `outside` where a concave function
    falls to 0 (bisection, to SKEW_TOLERANCE); `outside` itself when it is not below 0."""
    if function(outside) >= 0:
        return outside
    while abs(outside - inside) > SKEW_TOLERANCE:
        middle = (inside + outside) / 2
        if function(middle) >= 0:
            inside = middle
        else:
            outside = middle
    return inside
