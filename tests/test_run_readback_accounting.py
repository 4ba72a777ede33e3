"""A tick whose readback reads no servo (too little of it left, or a budget no read fits) sends
no `/state`: the trial counts those ticks, so that a trial file's /state short of its /cmd is
told apart from messages lost (review25C: a 20 s `run --sim` had 15 such ticks, the real driver
on a loaded machine thousands, and nothing said so). Each `/state` names the slot of its cmd by
tick and mode, and each servo's reading carries when it was read.

The real `TrialRunner` drives the loopback servos (the driver `run --sim` uses) with a bus that
reads nothing back on some ticks."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robot_ctl.analysis.decode import decode_state
from robot_ctl.analysis.mcapscan import read_topics
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import TrialPlan, TrialResult, TrialRunner
from robot_ctl.gait import parse_gait
from robot_ctl.hal.bus import ReadResult
from robot_ctl.hal.errors import LateReply
from robot_ctl.record import open_trial
from robot_ctl.record.info import format_info, trial_info
from robot_ctl.record.writer import TrialRecorder
from sim_backend.loopback import LoopbackBus

ROBOT = load_robot(default_robot_path(4))
IDS = ROBOT.all_servo_ids()
HZ = 100.0
EVERY = 10  # every 10th readback of the bus reads nothing


def plan(**kw: Any) -> TrialPlan:
    settings: dict[str, Any] = {
        "hz": HZ, "freq_hz": 1.0, "cycles": 1.0, "ramp_speed_rad_s": 3.0,
        "max_bus_failures": 50, "overrun_limit": 1000,
    }  # fmt: skip
    settings.update(kw)
    return TrialPlan(robot=ROBOT, gait=parse_gait("body30"), **settings)


class Collector:
    """A trial sink keeping every message in order (kind, decoded body); with a recorder it
    also records them, as the sidecar does."""

    def __init__(self, recorder: TrialRecorder | None = None) -> None:
        self.messages: list[tuple[str, dict[str, Any]]] = []
        self.recorder = recorder
        self.lock = threading.Lock()

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        with self.lock:
            self.messages.append((kind, json.loads(payload)))
        if self.recorder is not None:
            assert self.recorder.log(kind, payload, t_ns)

    def of(self, kind: str) -> list[dict[str, Any]]:
        return [m for k, m in self.messages if k == kind]


class BudgetFitsNoRead(LoopbackBus):
    """Every EVERY-th budgeted readback reaches no servo, as the real driver's `read_states`
    does when the budget is shorter than one read (every id `skipped`)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.budgeted = 0

    def read_states(self, ids, budget_s=None):  # type: ignore[no-untyped-def]
        if budget_s is not None:
            self.budgeted += 1
            if self.budgeted % EVERY == 0:
                return ReadResult(skipped=list(ids))
        return super().read_states(ids, budget_s)


class LateTicks(LoopbackBus):
    """Every EVERY-th goal write takes 95 % of a period (a host stall), so the tick has too
    little left for any readback."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.writes = 0

    def write_goals(self, ids, ticks):  # type: ignore[no-untyped-def]
        super().write_goals(ids, ticks)
        self.writes += 1
        if self.writes % EVERY == 0:
            time.sleep(0.95 / HZ)


def run_trial(
    bus_class: type[LoopbackBus], recorder: TrialRecorder | None = None, **kw: Any
) -> tuple[Collector, TrialResult, LoopbackBus]:
    sink = Collector(recorder)
    bus = bus_class(ids=IDS)
    with bus:
        result = TrialRunner(bus, plan(**kw), sink).run()
    return sink, result, bus


def recorded_trial(
    tmp_path: Path, bus_class: type[LoopbackBus], **kw: Any
) -> tuple[Path, Collector, TrialResult, LoopbackBus]:
    """`run_trial` recorded to a trial file in `tmp_path`, as the sidecar records it."""
    path = tmp_path / "trial.mcap"
    recorder = TrialRecorder(path, {"gait": "body30", "robot": ROBOT.name, "hz": kw.get("hz", HZ)})
    recorder.start()
    try:
        sink, result, bus = run_trial(bus_class, recorder, **kw)
    finally:
        recorder.close()
    return path, sink, result, bus


def slots_without_state(sink: Collector) -> int:
    """cmd slots (every mode) after which no /state came before the next cmd."""
    missing = 0
    pending = False
    for kind, _ in [*sink.messages, ("cmd", {})]:
        if kind == "cmd":
            missing += pending
            pending = True
        elif kind == "state":
            pending = False
    return missing


@pytest.mark.parametrize("bus_class", [BudgetFitsNoRead, LateTicks])
def test_ticks_that_read_nothing_back_are_counted_in_the_summary_stop_event_and_loop(
    bus_class: type[LoopbackBus],
) -> None:
    sink, result, _ = run_trial(bus_class)
    missing = slots_without_state(sink)
    assert missing > 5, "the bus should have left some ticks unread"
    assert result.unread_ticks == missing
    assert result.readback_ticks == len(sink.of("cmd"))
    (stop,) = [e for e in sink.of("event") if e["kind"] == "stop"]
    assert stop["detail"]["unread_ticks"] == missing
    assert stop["detail"]["readback_ticks"] == len(sink.of("cmd"))
    assert 0 < sink.of("loop")[-1]["unread_ticks"] <= missing  # the ramp to rest comes after
    said = f"readback: {missing} of {len(sink.of('cmd'))} ticks read no servo back"
    assert any(line.startswith(said) for line in result.summary_lines()), result.summary_lines()


def test_info_says_how_many_ticks_read_nothing_back(tmp_path: Path) -> None:
    path, sink, result, _ = recorded_trial(tmp_path, BudgetFitsNoRead)
    info = trial_info(path)
    topics = info["topics"]
    assert topics["/cmd"]["count"] - topics["/state"]["count"] == result.unread_ticks > 0
    assert info["readback"] == {"ticks": len(sink.of("cmd")), "unread_ticks": result.unread_ticks}
    assert (
        f"readback: {result.unread_ticks} of {len(sink.of('cmd'))} ticks read no servo back"
        in format_info(info)
    )


class SlowReads(LoopbackBus):
    """Each servo of a budgeted readback takes 2 ms to read (at most 5 per tick); keeps when
    each reading was taken."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.read_at: list[dict[int, int]] = []

    def read_states(self, ids, budget_s=None):  # type: ignore[no-untyped-def]
        if budget_s is None:
            return super().read_states(ids)
        result = ReadResult(skipped=list(ids)[5:])
        taken: dict[int, int] = {}
        for servo_id in list(ids)[:5]:
            time.sleep(0.002)
            result.states.update(super().read_states([servo_id]).states)
            taken[servo_id] = time.monotonic_ns()
        self.read_at.append(taken)
        return result


def test_the_analysis_times_each_reading_when_it_was_read(tmp_path: Path) -> None:
    """One `t_ns` per /state, taken after its last servo, stamped the first servo's position a
    whole readback late (15 ms at `--hz 50` on the real driver with 17 servos); the analysis
    took that time for measured joints and the servos' lag. Each /state now says when its
    readback began, and the analysis spreads its servos, read one after the other, over it."""
    path, sink, _, bus = recorded_trial(tmp_path, SlowReads, hz=50.0, cycles=0.5)
    states = sink.of("state")
    assert len(states) == len(bus.read_at) > 10
    assert all(s["read_from_ns"] <= s["t_ns"] for s in states)
    with open_trial(path) as reader:
        readings = decode_state(read_topics(reader, ["/state"])["/state"])
    truth = [read_at[servo["id"]] for state, read_at in zip(states, bus.read_at, strict=True)
             for servo in state["servos"]]  # fmt: skip
    off_ms = np.abs(readings.t_ns - np.array(truth)) / 1e6
    # Evenly spread, as reads of one servo take about the same time (a host stall in one of
    # them shifts the next few: the tail); one stamp per message put most of them 2-8 ms off.
    p50, p90 = (float(x) for x in np.percentile(off_ms, [50, 90]))
    assert p50 < 0.5 and p90 < 2.0, f"readings timed {p50:.2f} ms (p50), {p90:.2f} ms (p90) off"


def test_each_state_names_the_slot_of_its_cmd_by_tick_and_mode() -> None:
    """cmd ticks start from 0 in each mode: a /state of tick 3 without its mode matched three
    cmd messages, so a tick without readback could not be placed."""
    sink, _, _ = run_trial(LoopbackBus, cycles=0.5)
    slots = [(c["mode"], c["tick"]) for c in sink.of("cmd")]
    assert len(set(slots)) == len(slots)
    states = [(s["mode"], s["tick"]) for s in sink.of("state")]
    assert states and set(states) <= set(slots)
    assert {mode for mode, _ in states} == {"ramp_in", "gait", "ramp_out"}


class CutByTheBudget(LoopbackBus):
    """Every EVERY-th budgeted readback is cut by the budget: one LateReply, no state, as the
    real driver's `read_states` returns it."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.budgeted = 0
        self.cut = 0

    def read_states(self, ids, budget_s=None):  # type: ignore[no-untyped-def]
        if budget_s is not None:
            self.budgeted += 1
            if self.budgeted % EVERY == 0:
                self.cut += 1
                first = ids[0]
                late = LateReply("no reply before the tick's read budget ran out", servo_id=first)
                return ReadResult(failed={first: late}, skipped=list(ids)[1:])
        return super().read_states(ids, budget_s)


def test_a_tick_whose_reads_only_failed_counts_as_reading_no_servo(tmp_path: Path) -> None:
    """review25H: a tick whose one read the budget cut (a LateReply) read no position, yet
    counted as read: only ticks that reached nothing at all were counted."""
    path, sink, result, bus = recorded_trial(tmp_path, CutByTheBudget)
    assert isinstance(bus, CutByTheBudget) and bus.cut > 5 and result.late_replies == bus.cut
    # A loaded host may leave a tick no time to start any read (no state at all): counted too.
    reached_nothing = result.readback_ticks - len(sink.of("state"))
    assert result.unread_ticks == bus.cut + reached_nothing
    failures_only = [s for s in sink.of("state") if not s["servos"]]
    assert len(failures_only) == bus.cut and all(s["failed"] for s in failures_only)
    assert f"readback: {result.unread_ticks} of" in format_info(trial_info(path))
