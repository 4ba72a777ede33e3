"""The simulated OptiTrack against a world that falls behind: frames wait for the world (bounded)
or are counted stale, and a backlog of servo samples is integrated in one larger batch."""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from typing import Any

import numpy as np
import pytest
from ports import free_udp_port

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.gait import parse_gait
from robot_ctl.mocap.client import NatNetClient
from sim_backend.sim_mocap import (
    MocapOptions,
    SimProcess,
    WorldWatch,
    _integrate_next,
    _start_server,
)
from sim_backend.world import SimWorld, WorldConfig, make_servos, simulate_trial

ROBOT = load_robot(default_robot_path(4))
JOINTS = JointMap(ROBOT).size


def still_world(until_s: float) -> SimWorld:
    """A world fed the rest pose every ms from 0 to `until_s` (s), everything integrated."""
    world = SimWorld(ROBOT, WorldConfig())
    q = np.zeros(JOINTS)
    for t in np.arange(0.0, until_s + 1e-9, 0.001):
        world.feed(float(t), q)
    world.flush()
    return world


def test_a_frame_the_world_has_reached_is_served_at_once() -> None:
    watch = WorldWatch(still_world(0.1), max_wait_s=1.0)
    start = time.monotonic()
    assert watch.wait_for(0.05, due_s=start) is True
    assert time.monotonic() - start < 0.1  # waiting would take 0.2 s or more
    assert (watch.frames, watch.waited, watch.stale) == (1, 0, 0)


def test_a_frame_ahead_of_the_world_waits_until_the_world_gets_there() -> None:
    world = still_world(0.1)
    watch = WorldWatch(world, max_wait_s=2.0)
    q = np.zeros(JOINTS)

    def integrate_later() -> None:
        time.sleep(0.2)
        world.feed_many(np.arange(0.101, 0.2005, 0.001), np.tile(q, (100, 1)))
        world.flush()
        watch.advanced()

    feeder = threading.Thread(target=integrate_later)
    start = time.monotonic()
    feeder.start()
    assert watch.wait_for(0.15, due_s=start) is True
    waited = time.monotonic() - start
    feeder.join()
    assert 0.15 < waited < 1.5
    assert (watch.frames, watch.waited, watch.stale) == (1, 1, 0)


def test_a_frame_the_world_does_not_reach_in_time_is_counted_stale() -> None:
    watch = WorldWatch(still_world(0.1), max_wait_s=0.2)
    start = time.monotonic()
    assert watch.wait_for(0.4, due_s=start) is False
    assert 0.15 < time.monotonic() - start < 1.0
    assert (watch.frames, watch.waited, watch.stale) == (1, 1, 1)
    assert watch.max_behind_s == pytest.approx(0.3, abs=1e-9)
    # A frame already later than the longest wait does not wait at all.
    start = time.monotonic()
    assert watch.wait_for(0.5, due_s=start - 1.0) is False
    assert time.monotonic() - start < 0.1  # waiting would take 0.2 s or more
    assert watch.stale == 2 and watch.max_behind_s == pytest.approx(0.4, abs=1e-9)


def test_after_the_world_finished_frames_neither_wait_nor_count() -> None:
    watch = WorldWatch(still_world(0.1), max_wait_s=5.0)
    watch.finish()
    start = time.monotonic()
    assert watch.wait_for(3.0, due_s=start) is True
    assert time.monotonic() - start < 0.1  # waiting would take 0.2 s or more
    assert (watch.frames, watch.stale) == (0, 0)


def test_a_finishing_world_releases_a_waiting_frame() -> None:
    watch = WorldWatch(still_world(0.1), max_wait_s=5.0)
    threading.Timer(0.1, watch.finish).start()
    start = time.monotonic()
    assert watch.wait_for(3.0, due_s=start) is True
    assert time.monotonic() - start < 2.0
    assert watch.stale == 0


def send_all(sender: Any, t: np.ndarray, q: np.ndarray) -> None:
    """Send samples in messages of 5, as the parent's sender does, then "stop"."""
    for i in range(0, t.size, 5):
        sender.send(("samples", (t[i : i + 5], q[i : i + 5])))
    sender.send(("stop", None))


def test_a_backlog_of_samples_is_integrated_at_once_with_the_same_poses() -> None:
    """The child reads every sample message waiting in its pipe (up to `most` samples) and
    integrates them as one batch; the poses are those of feeding them one by one."""
    trial = simulate_trial(ROBOT, parse_gait("body60"), 1.0, 0.5)
    history = trial.world.history()
    t, q = history.t, history.joints
    one_by_one = SimWorld(ROBOT, WorldConfig())
    for tk, qk in zip(t, q, strict=True):
        one_by_one.feed(float(tk), qk)
    one_by_one.flush()

    world = SimWorld(ROBOT, WorldConfig())
    receiver, sender = multiprocessing.Pipe(duplex=False)
    for i in range(0, 500, 50):  # the backlog, 10 messages (40 KiB: the pipe holds it)
        sender.send(("samples", (t[i : i + 50], q[i : i + 50])))
    rest = threading.Thread(target=send_all, args=(sender, t[500:], q[500:]))
    assert _integrate_next(receiver, world, 400) is True
    rest.start()
    latest = world.latest_time
    assert latest is not None and latest >= t[399 - 40], "one call integrates the backlog"
    while _integrate_next(receiver, world, 400):
        pass
    rest.join()
    world.flush()
    np.testing.assert_array_equal(world.history().t, one_by_one.history().t)
    np.testing.assert_allclose(world.history().pose, one_by_one.history().pose, atol=1e-12)


def test_the_stop_message_ends_the_catch_up_after_the_samples_before_it() -> None:
    world = SimWorld(ROBOT, WorldConfig())
    receiver, sender = multiprocessing.Pipe(duplex=False)
    q = np.zeros((5, JOINTS))
    for k in range(3):
        sender.send(("samples", (0.005 * k + 0.001 * np.arange(5), q)))
    sender.send(("stop", None))
    assert _integrate_next(receiver, world, 400) is False
    world.flush()
    assert world.latest_time == pytest.approx(0.014)
    assert not receiver.poll(0)


def test_the_simulated_optitrack_counts_the_frames_it_served_for_the_summary() -> None:
    servos = make_servos(ROBOT.all_servo_ids())
    data_port = free_udp_port()
    mocap = MocapOptions(command_port=0, data_port=data_port)
    frames: list[int] = []
    with SimProcess(ROBOT, servos, None, WorldConfig(), mocap) as sim:
        assert sim.command_port is not None
        client = NatNetClient(
            "127.0.0.1", sim.command_port, data_port, on_frame=lambda f, *_: frames.append(1)
        )
        client.start()
        try:
            time.sleep(1.0)
        finally:
            client.stop()
    result = sim.result
    assert result is not None and len(frames) > 200
    assert result.server_stats["frames_sent"] >= len(frames)
    assert 0.9 * result.server_stats["frames_sent"] <= result.frames_served
    # The last frame may be built for the client and then find it gone (its disconnect came
    # in between): served, not sent.
    assert result.frames_served <= result.server_stats["frames_sent"] + 1
    assert 0 <= result.frames_stale <= result.frames_waited <= result.frames_served


def test_a_frame_the_world_never_reaches_goes_out_without_markers() -> None:
    """audit20_newcomer 1: a world that fell seconds behind (a Lego field on a loaded machine)
    served 97 % of its frames with its last pose held or moved on: analyze measured that as a
    step of 0.3 cm/cycle with exit 0. A stale frame now carries no marker, as Motive sends a
    frame whose markers it lost, so a recording shows the gap instead of made-up motion."""
    world = still_world(0.05)  # integrated to 0.05 s (monotonic): every frame is far ahead
    watch = WorldWatch(world, max_wait_s=0.005)
    data_port = free_udp_port()
    frames: list[Any] = []
    server, _synth = _start_server(
        world, watch, ROBOT, MocapOptions(command_port=0, data_port=data_port)
    )
    try:
        client = NatNetClient(
            "127.0.0.1", server.command_port, data_port, on_frame=lambda f, *_: frames.append(f)
        )
        client.start()
        try:
            deadline = time.monotonic() + 10
            while len(frames) < 20 and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            client.stop()
    finally:
        server.stop()
    assert len(frames) >= 20 and watch.stale >= 20
    assert all(not f.labeled_markers for f in frames[5:]), [len(f.labeled_markers) for f in frames]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_world_process_keeps_off_the_loop_cpu_at_normal_priority() -> None:
    """Off the loop's CPU a lower priority would only starve the world on a loaded machine (the
    frames go stale); nice 10 is for a machine where it must share the loop's CPU."""
    from robot_ctl.control.realtime import default_loop_cpus

    servos = make_servos(ROBOT.all_servo_ids())
    with SimProcess(ROBOT, servos, None, WorldConfig()) as sim:
        pid = sim.world_pid
        assert pid is not None
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0)
        cpus = os.sched_getaffinity(pid)
        assert cpus and not cpus & default_loop_cpus(), cpus


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_behind_a_virtual_u2d2_the_world_yields_to_the_servos() -> None:
    """`sim mocap --serve-bus`: the emulated servos stand in for hardware that answers at once,
    so the world runs at nice 10 and the emulator serves off the loop's CPU."""
    from robot_ctl.control.realtime import default_loop_cpus
    from sim_backend.virtual_u2d2 import VirtualU2D2

    servos = make_servos(ROBOT.all_servo_ids())
    with (
        VirtualU2D2(servos=servos, off_loop_cpu=True) as u2d2,
        SimProcess(ROBOT, servos, u2d2.lock, WorldConfig(), yield_to_servos=True) as sim,
    ):
        pid = sim.world_pid
        assert pid is not None
        assert os.getpriority(os.PRIO_PROCESS, pid) == os.getpriority(os.PRIO_PROCESS, 0) + 10
        thread = u2d2._thread
        assert thread is not None and thread.native_id is not None
        deadline = time.monotonic() + 2.0
        while (cpus := os.sched_getaffinity(thread.native_id)) & default_loop_cpus():
            assert time.monotonic() < deadline, f"the emulator may run on the loop CPU: {cpus}"
            time.sleep(0.01)
