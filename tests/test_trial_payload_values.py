"""Trial payloads whose numbers are not finite or do not fit (NaN, Infinity, 1e308,
2**70, a float where an id goes) make `robotctl analyze` die with a traceback (exit 1) in the
decoders and the cycle cutter, instead of refusing the file (exit 8, naming it) or leaving the
bad messages out with a note. README, "Trial files": "An empty, truncated or foreign file ...
is refused with exit 8 and the fix"; "Analysis of trials": a trial that cannot be analysed "is
reported on stderr with a fix, and the command exits 8 at the end". Python's json writes and
reads NaN/Infinity, so another producer (or a bit flip in a digit) makes such files.

Found by rewriting a real `run --sim --record` trial with one field of every message of a topic
set to a weird value (/tmp/h27/F/fuzz_fields.py); reproduced here on a synthetic trial.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from robot_ctl.cli import main
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


@pytest.fixture(scope="module")
def base_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("base") / "base.mcap"
    write_synthetic_trial(
        path,
        SyntheticSpec(gait="body15", n_modules=4, cycles=2.0, fps=120.0, hz=50.0, state=True),
    )
    return path


def _rewrite(
    source: Path,
    out: Path,
    topic: str,
    key: tuple[Any, ...],
    value: Any,
    log_time: int | None = None,
) -> None:
    """Copy `source` with `key` of every `topic` message set to `value` (json.dumps writes NaN
    and Infinity as Python's json reads them)."""
    with source.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        metadata = [
            (m.name, dict(m.metadata)) for m in make_reader(source.open("rb")).iter_metadata()
        ]
        attachments = list(make_reader(source.open("rb")).iter_attachments())
        with out.open("wb") as g:
            w = Writer(g)
            w.start(profile="", library="review27F")
            schemas = {
                sid: w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                for sid, s in summary.schemas.items()
            }
            channels = {
                cid: w.register_channel(
                    c.topic, c.message_encoding, schemas[c.schema_id], dict(c.metadata)
                )
                for cid, c in summary.channels.items()
            }
            for name, md in metadata:
                w.add_metadata(name, md)
            for a in attachments:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            changed = 0
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                data = message.data
                if channel.topic == topic and key:
                    body = json.loads(data)
                    node = body
                    for part in key[:-1]:
                        node = node[part]
                    node[key[-1]] = value
                    data = json.dumps(body).encode()
                if channel.topic == topic:
                    changed += 1
                when = message.log_time
                if channel.topic == topic and log_time is not None:
                    when = log_time
                w.add_message(channels[channel.id], when, data, message.publish_time)
            w.finish()
    assert changed, f"no {topic} message in the trial"


CASES = [
    ("/cmd", ("tick",), 2**70),
    ("/cmd", ("phase",), float("nan")),
    ("/cmd", ("phase",), float("inf")),
    ("/cmd", ("phase",), 1e308),
    ("/cmd", ("ids", 0), float("nan")),
    ("/cmd", ("ids", 0), float("inf")),
    ("/state", ("read_from_ns",), float("inf")),
    ("/state", ("servos", 0, "id"), -1e308),
]


@pytest.mark.parametrize(
    ("topic", "key", "value"), CASES, ids=[f"{t}{list(k)}={v!r}" for t, k, v in CASES]
)
def test_analyze_of_non_finite_or_huge_payload_numbers_is_no_traceback(
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    base_trial: Path,
    topic: str,
    key: tuple,
    value: Any,
) -> None:
    path = tmp_path / "weird.mcap"
    _rewrite(base_trial, path, topic, key, value)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    code = main(["analyze", str(path), "--no-plots", "--json", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code in (0, 8), err
    if code == 8:
        assert str(path) in err, err
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


INFO_CASES = [
    ("/mocap", ("frame_number",), 2**70),
    ("/mocap", ("labeled_markers",), 1e308),
]


@pytest.mark.parametrize(
    ("topic", "key", "value"), INFO_CASES, ids=[f"{t}{list(k)}={v!r}" for t, k, v in INFO_CASES]
)
def test_info_of_non_finite_or_huge_payload_values_is_no_traceback(
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    base_trial: Path,
    topic: str,
    key: tuple,
    value: Any,
) -> None:
    """`robotctl info`: a /mocap frame_number of 2**70 -> `OverflowError: int too big to convert`
    (trial_info), labeled_markers that is a number -> `TypeError: 'float' object is not
    iterable` (_sees_a_marker_json); a stop event's detail.readback_ticks of Infinity ->
    OverflowError (_readback_of_stop, found on a `run --sim` trial). Expected: exit 8 naming
    the file (or the message left out, with a note)."""
    path = tmp_path / "weird.mcap"
    _rewrite(base_trial, path, topic, key, value)
    code = main(["info", str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code in (0, 8), err
    if code == 8:
        assert str(path) in err, err


def test_info_of_a_mocap_log_time_past_2_63_is_no_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture, base_trial: Path
) -> None:
    """Every /mocap message logged at 2**64 - 1 ns (a valid MCAP u64): `robotctl info` ->
    `OverflowError: int too big to convert` (info.py trial_info, mocap.times.append), exit 1;
    `analyze` of the same file says "a /mocap message has a log time past 2^63 ns: the file is
    corrupt or not a robotctl trial" (exit 8), as info should."""
    path = tmp_path / "late.mcap"
    _rewrite(base_trial, path, "/mocap", (), None, log_time=2**64 - 1)
    code = main(["info", str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code == 8, err
    assert str(path) in err, err
