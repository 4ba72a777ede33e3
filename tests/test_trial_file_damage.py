"""Damaged or odd trial files that `robotctl info` / `analyze` / `recover` do not
refuse cleanly (README, "Trial files": a file it cannot read is reported, exit 8 with the fix;
the exit-code table: 1 is "a bug of ours (a traceback)").

Each test makes a small trial with the real `TrialRecorder` (`write_synthetic_trial`), damages a
copy the way a disk, a copy or a user can, and checks the documented exit code, that the message
names the file, and that the input's bytes are unchanged.
"""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import pytest
from mcap_copy import copy_mcap
from ports import free_port

from robot_ctl.cli import main
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

ROOT = Path(__file__).resolve().parents[1]


OP_CHUNK_INDEX = 0x08
FOOTER_BYTES = 1 + 8 + 20  # opcode, record length, summary_start, summary_offset_start, crc


@pytest.fixture(scope="module")
def trial_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("base") / "base.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="body15", n_modules=4, cycles=2.0, fps=120.0, hz=50.0)
    )
    return path.read_bytes()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _chunk_index_offsets(data: bytes) -> list[int]:
    """File offsets of the summary's ChunkIndex records."""
    footer = len(data) - 8 - FOOTER_BYTES
    summary_start = struct.unpack_from("<Q", data, footer + 9)[0]
    offsets, at = [], summary_start
    while at < footer:
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        if opcode == OP_CHUNK_INDEX:
            offsets.append(at)
        at += 9 + length
    assert offsets
    return offsets


def _run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


# --- a damaged chunk index in the summary ------------------------------------------------------


@pytest.mark.parametrize("length", [1 << 40, 1 << 63])
def test_analyze_of_a_chunk_index_with_a_damaged_length_is_no_memory_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, trial_bytes: bytes, length: int
) -> None:
    """`chunk_length` of one ChunkIndex hit by a bit flip in its high byte (found by flipping
    bits of a real `run --sim --record` trial's summary): analyze reads that many bytes at once
    -> MemoryError / OverflowError traceback (exit 1). The README says a damaged chunk index
    loses nothing (the chunk's own header still reads); at worst it is exit 8 with the fix."""
    data = bytearray(trial_bytes)
    at = _chunk_index_offsets(trial_bytes)[0]
    struct.pack_into("<Q", data, at + 9 + 24, length)  # start, end, chunk_start_offset, length
    path = tmp_path / "damaged_index.mcap"
    path.write_bytes(bytes(data))
    before = _sha(path)
    code, err = _run(["analyze", str(path), "--no-plots", "--out", str(tmp_path / "out")], capsys)
    assert "Traceback" not in err
    assert code in (0, 8), err
    if code == 8:
        assert str(path) in err
    assert _sha(path) == before


def _reader_argv(command: str, path: Path) -> list[str]:
    if command == "replay":
        return ["replay", str(path), "--rate", "max", "--wait-subscriber", "0",
                "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]  # fmt: skip
    return [command, str(path)]


@pytest.mark.parametrize("command", ["info", "replay"])
def test_info_of_a_chunk_index_pointing_past_the_chunks_is_no_struct_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, trial_bytes: bytes, command: str
) -> None:
    """A ChunkIndex whose chunk_start_offset is damaged to point 10 bytes before the file's end:
    `robotctl info` dies with `struct.error: unpack requires a buffer of 8 bytes` (exit 1);
    analyze of the same file is exit 8 with the recover fix, recover rebuilds it."""
    data = bytearray(trial_bytes)
    at = _chunk_index_offsets(trial_bytes)[0]
    struct.pack_into("<Q", data, at + 9 + 16, len(data) - 10)
    path = tmp_path / "index_past_end.mcap"
    path.write_bytes(bytes(data))
    code, err = _run(_reader_argv(command, path), capsys)
    assert "Traceback" not in err
    assert code == 8, err
    assert str(path) in err


# --- a chunk whose messages name a channel that does not exist -----------------------------------


def _file_with_a_message_on_an_unknown_channel(source: Path, out: Path) -> None:
    """Copy `source` record for record, with one /cmd message moved to channel id 0x4141 (what
    a single bit flip in an lz4 chunk of a real trial produced: `KeyError: 16705`)."""
    moved = []

    def edit(topic: str, channel_id: int, log_time: int, data: bytes) -> tuple[int, int, bytes]:
        if topic == "/cmd" and not moved:
            moved.append(channel_id)
            return 0x4141, log_time, data
        return channel_id, log_time, data

    copy_mcap(source, out, edit)
    assert moved


@pytest.mark.parametrize("command", ["info", "replay"])
def test_info_of_a_chunk_with_a_message_on_an_unknown_channel_is_a_data_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, trial_bytes: bytes, command: str
) -> None:
    """`robotctl info` -> `KeyError: 16705` from mcap's iter_messages (exit 1). Reproduced first
    on a real trial: byte 705603 of a 1.98 MB `run --sim --record` file changed 30 -> 62."""
    source = tmp_path / "source.mcap"
    source.write_bytes(trial_bytes)
    path = tmp_path / "unknown_channel.mcap"
    _file_with_a_message_on_an_unknown_channel(source, path)
    code, err = _run(_reader_argv(command, path), capsys)
    assert "Traceback" not in err
    assert code == 8, err
    assert str(path) in err


def test_info_and_analyze_do_not_call_a_chunk_whose_crc_fails_a_normal_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture, trial_bytes: bytes
) -> None:
    """The recorder writes chunk CRCs (`enable_crcs=True`) and `recover` skips a chunk whose CRC
    does not match ("skipped 1 damaged chunk"), but `info` prints "finished normally" for the
    same file and `analyze` analyses the chunk's messages as if they were sound: a bit flip in
    a payload digit (a marker position) goes into the step length without a word. Here the
    stored CRC of the first chunk is changed; the reader cannot tell that from damaged data."""
    data = bytearray(trial_bytes)
    index = _chunk_index_offsets(trial_bytes)[0]
    first_chunk = struct.unpack_from("<Q", data, index + 9 + 16)[0]  # its chunk_start_offset
    assert data[first_chunk] == 0x06  # the Chunk opcode
    crc_at = first_chunk + 9 + 24  # message_start_time, message_end_time, uncompressed_size
    struct.pack_into("<I", data, crc_at, struct.unpack_from("<I", data, crc_at)[0] ^ 0x1)
    path = tmp_path / "trial.mcap"
    path.write_bytes(bytes(data))
    code = main(["recover", str(path), str(tmp_path / "fixed.mcap")])
    captured = capsys.readouterr()
    assert code == 0 and "damaged chunk" in captured.out + captured.err  # recover sees it

    def damage_said(text: str) -> bool:
        text = text.replace(str(tmp_path), "").lower()
        return any(word in text for word in ("crc", "corrupt", "damaged", "recover"))

    code = main(["info", str(path)])
    captured = capsys.readouterr()
    assert code == 8 or damage_said(captured.out + captured.err), captured.out
    code = main(["analyze", str(path), "--no-plots", "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert code == 8 or damage_said(captured.out + captured.err), captured.out


# --- odd file kinds ------------------------------------------------------------------------------


def test_analyze_of_a_symlink_loop_is_a_data_error_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """`robotctl analyze a.mcap` where a.mcap -> b.mcap -> a.mcap: `RuntimeError: Symlink loop`
    from Path.resolve (exit 1); info and recover say `cannot read ...: Too many levels of
    symbolic links` (exit 8)."""
    (tmp_path / "a.mcap").symlink_to(tmp_path / "b.mcap")
    (tmp_path / "b.mcap").symlink_to(tmp_path / "a.mcap")
    for argv in (["analyze", str(tmp_path / "a.mcap"), "--no-plots"],
                 ["analyze", str(tmp_path / "a.mcap"), "--table"]):  # fmt: skip
        code, err = _run(argv, capsys)
        assert "Traceback" not in err
        assert code == 8, err
        assert "a.mcap" in err
