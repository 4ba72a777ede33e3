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
from mcap_copy import copy_mcap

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
    and Infinity as Python's json reads them), and their log time set to `log_time` if given."""
    changed = []

    def edit(name: str, channel_id: int, when: int, data: bytes) -> tuple[int, int, bytes]:
        if name != topic:
            return channel_id, when, data
        changed.append(1)
        if key:
            body = json.loads(data)
            node = body
            for part in key[:-1]:
                node = node[part]
            node[key[-1]] = value
            data = json.dumps(body).encode()
        return channel_id, when if log_time is None else log_time, data

    copy_mcap(source, out, edit)
    assert changed, f"no {topic} message in the trial"


def _assert_taken_or_refused(code: int, err: str, path: Path) -> None:
    """No traceback: the file analysed (bad messages left out, with a note) or refused (exit 8
    naming it)."""
    assert "Traceback" not in err
    assert code in (0, 8), err
    if code == 8:
        assert str(path) in err, err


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
    _assert_taken_or_refused(code, err, path)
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
    _assert_taken_or_refused(code, err, path)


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
