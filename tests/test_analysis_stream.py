"""`load_trial` decodes the topics a batch at a time while the file is read (bounded memory): on
trial files written by `robotctl run --sim --record` and by the recorder, with a garbage message,
cut files and messages out of log-time order, it gives the arrays and the report that decoding
each topic at once from all its payloads gives (`batch_messages=None`, the loader as it was), and
those agree with `json.loads` of every message."""

from __future__ import annotations

import json
import tracemalloc
from collections.abc import Callable
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
from children import run_robotctl

from robot_ctl.analysis import analyze_trial, load_trial
from robot_ctl.analysis.decode import _decode_cmd_json, _decode_mocap_json, _decode_state_json
from robot_ctl.analysis.mcapscan import read_topics
from robot_ctl.analysis.stream import BATCH_MESSAGES, decode_topics
from robot_ctl.analysis.trial import Trial
from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from robot_ctl.record import TrialRecorder, open_trial
from robot_ctl.record.recover import recover_trial
from robot_ctl.record.writer import KIND_BY_TOPIC, TRIAL_METADATA
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

BATCHES = (1, 7, 500, None)  # None: each topic at once (every payload held), the reference


@pytest.fixture(scope="module")
def sim_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s trial recorded by `robotctl run --sim --record` (17 servos read back at 200 Hz,
    simulated OptiTrack at 360 FPS). The tests need its 800 /cmd messages (batches of 500), so
    it runs at 200 Hz, once more if a loaded host stopped it with sustained overruns (exit 7,
    as `.ci/run` reruns the main job)."""
    out = tmp_path_factory.mktemp("sim")
    proc = run_robotctl(
        [
            "run", "--sim", "--gait", "body60", "--hz", "200", "--freq", "1", "--duration", "4",
            "--record", str(out), "--no-telemetry",
        ]
    )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    (path,) = out.glob("*.mcap")
    return path


def _rerecord(
    source: Path,
    target: Path,
    change: Callable[[str, int, bytes], bytes] = lambda topic, i, data: data,
    order: Callable[[list], list] = lambda messages: messages,
) -> Path:
    """`source` written again by the project's `TrialRecorder` (same metadata, attachments and
    messages), payloads passed through `change(topic, index in topic, payload)` and the messages
    logged in the order `order` gives (file order; their log times are kept)."""
    with open_trial(source) as reader:
        metadata = reader.metadata()[TRIAL_METADATA]
        attachments = {a.name: a.data for a in reader.attachments()}
        messages = list(reader.iter_messages())
    seen: dict[str, int] = {}
    with TrialRecorder(target, metadata, attachments, queue_size=1 << 22, fsync=False) as rec:
        for message in order(messages):
            index = seen[message.topic] = seen.get(message.topic, -1) + 1
            payload = change(message.topic, index, message.payload)
            assert rec.log(KIND_BY_TOPIC[message.topic], payload, message.log_time_ns)
    assert not any(rec.dropped.values())
    return target


def _arrays(trial: Trial) -> dict[str, object]:
    out: dict[str, object] = {"events": trial.events, "notes": trial.notes}
    for name in ("cmd", "state", "mocap"):
        decoded = getattr(trial, name)
        out.update({f"{name}.{f.name}": getattr(decoded, f.name) for f in fields(decoded)})
    out["markers.modules"] = trial.markers.modules
    return out


def _assert_same(a: dict[str, object], b: dict[str, object], label: str) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        other = b[key]
        if isinstance(value, np.ndarray):
            assert isinstance(other, np.ndarray) and value.dtype == other.dtype, (label, key)
            assert np.array_equal(value, other, equal_nan=value.dtype.kind == "f"), (label, key)
        else:
            assert value == other, (label, key)


def _report(trial: Trial) -> str:
    return json.dumps(analyze_trial(trial).to_dict(), sort_keys=True)


def _same_for_every_batch(path: Path) -> Trial:
    """Load `path` with every batch size of BATCHES; all give the arrays and report of loading
    each topic at once. Returns the streamed trial of the default batch size."""
    reference = load_trial(path, batch_messages=None)
    arrays, report = _arrays(reference), _report(reference)
    for batch in BATCHES[:-1]:
        trial = load_trial(path, batch_messages=batch)
        _assert_same(_arrays(trial), arrays, f"batch {batch}")
        assert _report(trial) == report, f"batch {batch}"
    trial = load_trial(path)
    _assert_same(_arrays(trial), arrays, "default batch")
    return trial


def _assert_json_reference(path: Path, trial: Trial) -> None:
    """The trial's topics equal `json.loads` of every message of the whole topic."""
    with open_trial(path) as reader:
        topics = read_topics(reader, ["/cmd", "/state", "/mocap"])
    cmd = _decode_cmd_json(topics["/cmd"])
    state = _decode_state_json(topics["/state"])
    mocap = _decode_mocap_json(topics["/mocap"])
    assert trial.cmd.ids == cmd.ids  # the shipped robot's servo order: no reordering
    for name in ("t_ns", "mode", "phase", "tick", "goal_rad", "contact_l", "contact_r", "bad"):
        assert np.array_equal(getattr(trial.cmd, name), getattr(cmd, name)), name
    assert trial.cmd.bad_reason == cmd.bad_reason
    for name in ("t_ns", "ids", "ticks", "bad"):
        assert np.array_equal(getattr(trial.state, name), getattr(state, name)), name
    for name in ("t_ns", "frame_number", "bad"):
        assert np.array_equal(getattr(trial.mocap, name), getattr(mocap, name)), name
    # The flat markers a Trial scatters into `trial.markers` and does not keep, as decoded in
    # batches of one message and of the default size.
    for batch in (1, BATCH_MESSAGES):
        with open_trial(path) as reader:
            streamed = decode_topics(reader, batch).mocap
        for name in ("t_ns", "frame_number", "counts", "ids", "pos", "occluded", "bad"):
            assert np.array_equal(getattr(streamed, name), getattr(mocap, name)), (batch, name)


def test_a_sim_recording_loads_the_same_in_batches_as_at_once(sim_trial: Path) -> None:
    trial = _same_for_every_batch(sim_trial)
    assert trial.cmd.decoder == trial.state.decoder == trial.mocap.decoder == "fast"
    assert np.unique(trial.state.ids).size == 17  # every servo read back
    # most of them most ticks: a loaded host skips reads the tick has no time for
    assert len(trial.state) > 17 * len(trial.cmd) // 2
    assert len(trial.cmd) > 3 * 500 and len(trial.mocap) > 3 * 500  # several batches each
    assert trial.events  # start/stop events, in log-time order
    assert [e["t_ns"] for e in trial.events] == sorted(e["t_ns"] for e in trial.events)
    _assert_json_reference(sim_trial, trial)


def test_a_garbage_message_in_each_topic_is_left_out_and_named(
    sim_trial: Path, tmp_path: Path
) -> None:
    garbage = {"/cmd": 700, "/state": 333, "/mocap": 1234}

    def spoil(topic: str, index: int, data: bytes) -> bytes:
        return b"\x00\xffnot a message" if garbage.get(topic) == index else data

    path = _rerecord(sim_trial, tmp_path / "garbage.mcap", spoil)
    trial = _same_for_every_batch(path)
    _assert_json_reference(path, trial)  # nothing else is lost: the good messages are all there
    assert (trial.cmd.bad, trial.state.bad, trial.mocap.bad) == (1, 1, 1)
    assert trial.cmd.bad_reason == "message 701: not UTF-8 text"
    assert "1 undecodable /cmd messages left out (message 701: not UTF-8 text)" in trial.notes
    assert "1 undecodable /state messages left out" in trial.notes
    assert "1 undecodable /mocap messages left out" in trial.notes
    clean = load_trial(sim_trial)
    assert len(trial.cmd) == len(clean.cmd) - 1 and len(trial.mocap) == len(clean.mocap) - 1
    assert len(trial.state) == len(clean.state) - 17


def test_a_cut_file_is_refused_with_exit_8_and_its_recovered_copy_loads_the_same(
    sim_trial: Path, tmp_path: Path, capsys
) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim_trial.read_bytes()[: int(sim_trial.stat().st_size * 0.6)])
    assert main(["analyze", str(cut), "--no-plots", "--out", str(tmp_path)]) == ExitCode.DATA
    err = capsys.readouterr().err
    assert "no valid footer" in err and "robotctl recover" in err and "Traceback" not in err
    fixed = tmp_path / "fixed.mcap"
    recover_trial(cut, fixed)
    trial = _same_for_every_batch(fixed)
    assert trial.cut_by_crash
    assert 0 < len(trial.cmd) < len(load_trial(sim_trial).cmd)
    _assert_json_reference(fixed, trial)


def test_messages_out_of_log_time_order_load_as_sorted(sim_trial: Path, tmp_path: Path) -> None:
    """Frames, readings and commands written out of log-time order (far apart in the file, so
    in different chunks and batches) come out in log-time order, as sorting before decoding."""

    def shuffle(messages: list) -> list:
        out = list(messages)
        for topic in ("/cmd", "/state", "/mocap", "/markers"):
            rows = [i for i, m in enumerate(out) if m.topic == topic]
            a, b = rows[len(rows) // 5], rows[4 * len(rows) // 5]
            out[a], out[b] = out[b], out[a]
        return out

    path = _rerecord(sim_trial, tmp_path / "shuffled.mcap", order=shuffle)
    trial = _same_for_every_batch(path)
    _assert_json_reference(path, trial)
    clean = load_trial(sim_trial)
    _assert_same(_arrays(trial), _arrays(clean), "shuffled file vs the recording")


def test_batches_hold_a_fraction_of_the_payloads_in_memory(tmp_path: Path) -> None:
    """Peak memory of loading (traced allocations): decoding a batch at a time holds far less
    than all the payloads at once (the recorded JSON is ~10x the decoded arrays)."""
    path = tmp_path / "ten_cycles.mcap"
    # 10 cycles: batches hold ~0.2 of the whole (0.13 at 30 cycles, which took 21 s here).
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=10.0, state=True))
    peaks = {}
    for batch in (512, None):
        tracemalloc.start()
        load_trial(path, batch_messages=batch)
        peaks[batch] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peaks[512] < 0.4 * peaks[None], peaks
