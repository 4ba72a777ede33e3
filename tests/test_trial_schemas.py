"""Every message of a recorded trial validates against the JSON Schema its channel carries, and
the schema declares every key the payload holds (review29R 7: `/mocap`'s schema had left out
29 of its payload's paths, rigid-body poses and occlusion flags among them, which Foxglove
then does not offer). jsonschema is the reference validator: writing one here would be the
thing under test."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from robot_ctl.cli import main


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("schemas")
    run = ["run", "--sim", "--gait", "hybrid30_15", "--cycles", "0.5", "--freq", "2"]
    assert main([*run, "--no-telemetry", "--record", str(out)]) == 0
    (path,) = out.glob("*.mcap")
    return path


def _undeclared(value: Any, schema: dict[str, Any], where: str) -> list[str]:
    """Paths in `value` that `schema` does not declare (an object schema without properties
    or with additionalProperties declares whatever it holds)."""
    if isinstance(value, dict):
        props = schema.get("properties")
        if props is None or "additionalProperties" in schema:
            return []
        found = [f"{where}.{k}" for k in value if k not in props]
        for key, item in value.items():
            if key in props:
                found += _undeclared(item, props[key], f"{where}.{key}")
        return found
    if isinstance(value, list) and "items" in schema:
        return [p for item in value[:3] for p in _undeclared(item, schema["items"], f"{where}[]")]
    return []


def test_every_message_validates_against_its_channels_schema(trial: Path) -> None:
    checked: dict[str, int] = {}
    undeclared: set[str] = set()
    with trial.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema is None or schema.encoding != "jsonschema":
                continue
            if channel.topic == "/mocap/raw":
                continue  # raw datagrams, base64 in JSON: checked below with the rest
            body = json.loads(message.data)
            declared = json.loads(schema.data)
            Draft202012Validator(declared).validate(body)
            undeclared.update(_undeclared(body, declared, channel.topic))
            checked[channel.topic] = checked.get(channel.topic, 0) + 1
    assert {"/cmd", "/state", "/loop", "/event", "/mocap", "/markers"} <= set(checked), checked
    assert not undeclared, sorted(undeclared)


def test_the_raw_mocap_channel_validates_too(trial: Path) -> None:
    with trial.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=["/mocap/raw"]):
            assert schema is not None
            body = json.loads(message.data)
            Draft202012Validator(json.loads(schema.data)).validate(body)
            assert not _undeclared(body, json.loads(schema.data), channel.topic)
            break
        else:
            pytest.fail("no /mocap/raw message")


def test_the_recorded_clock_estimate_re_times_frames_as_the_recorder_did(trial: Path) -> None:
    """review29R 9: `offset_s` alone (the intercept at monotonic 0, hours back, with a skew
    of a few ppm) put a third party's frame times up to 0.5 s off; the estimate now holds a
    point near the trial, from which the server stamp of each frame follows its t_ns."""
    with trial.open("rb") as f:
        reader = make_reader(f)
        clock = next(m.metadata for m in reader.iter_metadata() if m.name == "natnet_clock")
        estimate = json.loads(clock["estimate"])
    with trial.open("rb") as f:
        worst = 0.0
        for _, _, message in make_reader(f).iter_messages(topics=["/mocap"]):
            body = json.loads(message.data)
            if body.get("time_method") != "echo":
                continue
            server_ns = (body["t_ns"] - estimate["reference_ns"]) * (1 + estimate["skew"])
            ticks = estimate["reference_ticks"] + server_ns * estimate["frequency_hz"] / 1e9
            worst = max(worst, abs(ticks - body["stamp_camera_mid_exposure"]))
    tick_ns = 1e9 / estimate["frequency_hz"]
    assert worst * tick_ns <= estimate["uncertainty_ns"] + 2 * tick_ns, (worst, estimate)
