"""A terminal hang-up ramps the robot to rest, as the README says (review23c 1).

When an ssh session drops or a terminal window is closed, the foreground `robotctl run` gets
SIGHUP twice: bash resends its SIGHUP to the job, then the kernel sends the foreground process
group SIGHUP (and SIGCONT) as bash, the session leader, exits (Linux `disassociate_ctty`; about
0.3 ms apart here, often two separate Python handler calls: /tmp/review23c/hup_count3.py).
`_TrialSignals` hands each to `TrialRunner.request_stop`, and a second request skips the ramp
to rest: the robot goes limp mid-stride, while the summary says only "stopped: SIGHUP (exit 0)".
The README promises that SIGHUP ramps to rest and turns torque off, and that only Ctrl-C twice
skips the ramp. (Reproduced with `robotctl run --sim` on a pty whose bash is hung up:
/tmp/review23c/hangup_run.py, 4 runs of 4 without the ramp to rest.)
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
from test_run_lifecycle import Collector

from robot_ctl.cli.run import _TrialSignals
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from sim_backend.loopback import LoopbackBus

ROBOT = load_robot(default_robot_path(4))


def test_a_terminal_hangup_that_sends_sighup_twice_still_ramps_to_rest() -> None:
    plan = TrialPlan(
        robot=ROBOT,
        gait=parse_gait("body60"),
        hz=100.0,
        freq_hz=1.0,
        ramp_speed_rad_s=3.0,
        max_bus_failures=50,
        overrun_limit=1000,
    )
    sink = Collector()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    runner = TrialRunner(bus, plan, sink)  # no end: runs until stopped
    main = threading.main_thread().ident
    assert main == threading.get_ident(), "signal handlers run in the main thread"
    done = threading.Event()

    def hang_up() -> None:
        deadline = time.monotonic() + 10
        while sum(c["mode"] == "gait" for c in sink.of("cmd")) < 30 and time.monotonic() < deadline:
            time.sleep(0.005)
        signal.pthread_kill(main, signal.SIGHUP)  # bash resends its SIGHUP to the job
        time.sleep(0.02)
        if not done.is_set():
            signal.pthread_kill(main, signal.SIGHUP)  # the kernel's, as bash exits
        if not done.wait(10):
            runner.request_stop("watchdog")  # never hang the test run

    # A harmless handler outside the trial (the test may run under nohup, or a signal land late).
    outside = signal.signal(signal.SIGHUP, lambda signum, frame: None)
    sender = threading.Thread(target=hang_up, daemon=True)
    try:
        with bus, _TrialSignals(runner) as signals:
            signals.trial()
            sender.start()
            try:
                result = runner.run()
            finally:
                done.set()
                signals.closing()
        sender.join(15)
    finally:
        signal.signal(signal.SIGHUP, outside)
    assert result.exit_code is ExitCode.OK and result.reason.startswith("SIGHUP"), result.reason
    last = sink.of("cmd")[-1]
    worst = float(np.abs(last["goal_rad"]).max())
    assert last["mode"] == "ramp_out" and worst < 1e-9, (
        f"the hang-up skipped the ramp to rest: torque went off with the last {last['mode']} "
        f"command {np.degrees(worst):.0f} deg from rest; the summary said only "
        f"{result.summary_lines()[0]!r}"
    )


def test_a_hangup_while_the_trial_file_closes_is_waited_out_and_ctrl_c_twice_is_not() -> None:
    """Once the robot is stopped, a second signal stopped the waiting for the trial file's close
    (the file then may lack its end): the hang-up's second SIGHUP did so too."""
    runner = TrialRunner(
        LoopbackBus(ids=ROBOT.all_servo_ids()),
        TrialPlan(robot=ROBOT, gait=parse_gait("body60"), hz=100.0, freq_hz=1.0),
        Collector(),
    )
    outside = signal.signal(signal.SIGHUP, lambda signum, frame: None)
    try:
        with _TrialSignals(runner) as signals:
            signals.closing()
            try:
                for signum in (signal.SIGHUP, signal.SIGHUP, signal.SIGTERM):
                    signal.raise_signal(signum)  # each noted and waited out
            except KeyboardInterrupt:
                raise AssertionError("a repeated SIGHUP/SIGTERM stopped the waiting") from None
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:
                pass
            else:
                raise AssertionError("Ctrl-C after the first signal should stop the waiting")
    finally:
        signal.signal(signal.SIGHUP, outside)
