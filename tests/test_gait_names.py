"""Gait names, presets and YAML gait files: what parses, and the errors for what does not."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from robot_ctl.errors import ConfigError, UsageError
from robot_ctl.gait import GaitGenerator, GaitParams, list_gaits, parse_gait


@pytest.mark.parametrize(
    ("text", "canonical", "body_deg", "leg_deg"),
    [
        ("body60", "body60", 60, 0),
        ("leg30", "leg30", 0, 30),
        ("hybrid45_15", "hybrid45_15", 45, 15),
        ("body37.5", "body37.5", 37.5, 0),
        ("hybrid60.25_7.5", "hybrid60.25_7.5", 60.25, 7.5),
        ("leg0", "leg0", 0, 0),
        ("body90", "body90", 90, 0),
        ("body060", "body60", 60, 0),
        ("  Body60 ", "body60", 60, 0),
        ("hybrid45.50_15.0", "hybrid45.5_15", 45.5, 15),
    ],
)
def test_names_parse_to_degrees_in_radians(
    text: str, canonical: str, body_deg: float, leg_deg: float
) -> None:
    params = parse_gait(text)
    assert params == GaitParams(canonical, math.radians(body_deg), math.radians(leg_deg))
    assert (params.xi, params.duty, params.direction, params.phase_lag) == (
        1.0,
        0.5,
        "retrograde",
        None,
    )


@pytest.mark.parametrize(
    "text",
    ["", "body", "leg", "hybrid45", "hybrid_15", "body-5", "body6O", "body.5", "body60_15",
     "hybrid45_15_3", "walk", "legs30", "body 60", "body60deg", "body1e2",
     "body\u0666\u0660", "leg\uff13\uff10"],  # Arabic-Indic and fullwidth digits
)  # fmt: skip
def test_bad_names_say_what_the_grammar_is(text: str) -> None:
    with pytest.raises(UsageError) as err:
        parse_gait(text)
    assert "body<deg>" in err.value.fix and "hybrid<body_deg>_<leg_deg>" in err.value.fix
    assert ".yaml" in err.value.fix


@pytest.mark.parametrize("text", ["body90.5", "leg91", "hybrid45_120", "hybrid100_0"])
def test_amplitudes_above_90_degrees_are_refused(text: str) -> None:
    with pytest.raises(UsageError, match="above 90°"):
        parse_gait(text)


def test_presets_come_from_the_paper_and_parse_by_name() -> None:
    presets = list_gaits()
    names = [p.name for p in presets]
    assert len(set(names)) == len(names)
    assert {"body60", "leg30", "hybrid60_15"} <= set(names)
    for preset in presets:
        assert parse_gait(preset.name) == preset.params
        assert "paper" in preset.description


# ------------------------------------------------------------------------------ YAML files ---


def write(tmp_path: Path, text: str, name: str = "my_gait.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_full_yaml_gait_is_read_in_radians(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "name: wide\nbody_deg: 50\nleg_deg: 12.5\nxi: 1.3\nduty: 0.6\n"
        "direction: direct\nphase_lag_deg: 30\n",
    )
    params = parse_gait(str(path))
    assert params == GaitParams(
        "wide",
        math.radians(50),
        math.radians(12.5),
        xi=1.3,
        duty=0.6,
        direction="direct",
        phase_lag=math.radians(30),
    )
    assert GaitGenerator(params, 6).lag == pytest.approx(math.pi / 6)


def test_a_partial_yaml_gait_takes_defaults_and_the_file_stem_as_name(tmp_path: Path) -> None:
    params = parse_gait(str(write(tmp_path, "leg_deg: 20\nduty: 0.7\n", "stepper.yml")))
    assert params == GaitParams("stepper", 0.0, math.radians(20), duty=0.7)


def test_an_existing_file_without_yaml_suffix_is_read(tmp_path: Path, monkeypatch) -> None:
    write(tmp_path, "body_deg: 10\n", "plain")
    monkeypatch.chdir(tmp_path)
    assert parse_gait("plain").body_amp == pytest.approx(math.radians(10))


def test_unknown_key_names_the_file_the_key_and_the_allowed_keys(tmp_path: Path) -> None:
    path = write(tmp_path, "body_deg: 30\nfrequency: 2\n")
    with pytest.raises(ConfigError) as err:
        parse_gait(str(path))
    assert str(path) in err.value.message and "'frequency'" in err.value.message
    for key in ("name", "body_deg", "leg_deg", "xi", "duty", "direction", "phase_lag_deg"):
        assert key in err.value.fix


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("body_deg: 95\n", "body_deg"),
        ("leg_deg: -1\n", "leg_deg"),
        ("body_deg: '60'\n", "body_deg"),
        ("body_deg: true\n", "body_deg"),
        ("leg_deg: .nan\n", "leg_deg"),
        ("xi: 0\n", "xi"),
        ("duty: 1\n", "duty"),
        ("duty: 0\n", "duty"),
        ("phase_lag_deg: .inf\n", "phase_lag_deg"),
        ("phase_lag_deg: 1.0e+20\n", "phase_lag_deg"),
        ("direction: sideways\n", "direction"),
        ("name: ''\n", "name"),
        ("name: 5\n", "name"),
    ],
)
def test_bad_values_name_the_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        parse_gait(str(path))
    assert str(path) in err.value.message and f"'{key}'" in err.value.message
    assert err.value.fix


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "empty"),
        ("- body_deg: 30\n", "mapping"),
        ("body_deg: [30\n", "YAML syntax error"),
        ("body_deg: 30\nbody_deg: 40\n", "duplicate key"),
        ("name: " + "[" * 5000 + "\n", "nested too deeply"),
        ("xi: 1" + "0" * 400 + "\n", "is not a finite number"),  # an int beyond a double
        ("body_deg: 30\n\x00\x00", "not allowed in YAML"),
        ("body_deg: 1e1\n", r"YAML reads it as text: write it as 1\.0e\+1"),
    ],
)
def test_malformed_files_are_config_errors(tmp_path: Path, text: str, words: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=words) as err:
        parse_gait(str(path))
    assert str(path) in err.value.message
    # one line, file:line:column, as a robot config's (audit18_model 7: a 4-8 line pyyaml dump
    # naming "<unicode string>")
    assert "\n" not in err.value.message and "<unicode string>" not in err.value.message
    if words in ("YAML syntax error", "duplicate key", "not allowed in YAML"):
        assert f"{path}:2:" in err.value.message or f"{path}:1:" in err.value.message


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("body_deg: 1e400\n", "as a number it would be infinite"),
        ("body_deg: 1e2\n", "as a number, 100, it would be outside 0..90"),
    ],
)
def test_no_hint_suggests_a_number_that_would_be_refused_next(
    tmp_path: Path, text: str, said: str
) -> None:
    """audit20_gaits 5: '1e400' was answered with "write it as 1.0e+400", which is infinite;
    review20 6: '1e2' is text to YAML, and 100 would be out of range too."""
    with pytest.raises(ConfigError) as err:
        parse_gait(str(write(tmp_path, text)))
    assert "write it as" not in err.value.message and said in err.value.message, err.value


def test_a_yaml_merge_key_works_in_a_gait_file_as_in_a_robot_config(tmp_path: Path) -> None:
    """audit20_gaits 4: `<<: {...}` gave "could not determine a constructor for the tag"."""
    params = parse_gait(str(write(tmp_path, "<<: {body_deg: 30, leg_deg: 5}\nleg_deg: 10\n")))
    assert params.body_amp == pytest.approx(math.radians(30))
    assert params.leg_amp == pytest.approx(math.radians(10))  # the explicit key wins


def test_a_missing_gait_file_is_a_usage_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    with pytest.raises(UsageError, match="does not exist") as err:
        parse_gait(str(missing))
    assert str(missing) in err.value.message


def test_a_lag_in_a_gait_file_is_taken_modulo_360(tmp_path: Path) -> None:
    wrapped = parse_gait(str(write(tmp_path, "body_deg: 30\nphase_lag_deg: 480\n")))
    assert wrapped.phase_lag == pytest.approx(math.radians(120))
    # A lag a hair below 0 is 0, not 2π (`-1e-17 % 360` is 360.0), from a file as in code.
    tiny = parse_gait(str(write(tmp_path, "body_deg: 30\nphase_lag_deg: -1.0e-17\n")))
    assert tiny.phase_lag == 0.0
    assert GaitParams("g", 0.5, 0.0, phase_lag=-1e-19).phase_lag == 0.0
    assert GaitParams("g", 0.5, 0.0, phase_lag=-math.pi / 2).phase_lag == pytest.approx(
        1.5 * math.pi
    )
