"""A marker map in the wrong order (tail first) is named, also on a straight body (review25E).

Motive numbers rigid bodies in the order they were created; `analyze` takes rigid body i as
module i (`robot_ctl.analysis.markers`, auto map). With the map reversed, a body gait is caught
("the markers sit 12.3 cm (median) from the commanded shape: check the marker map"), but a leg
gait keeps the body straight, the reversed markers fit it exactly (heading turned by π), and the
report read, with no note at all (run --sim leg30 n = 4, `--markers` reversed):

    step length -23.09 cm/cycle ... model: +24.57 cm/cycle, measured/model -0.940
    slip: fore-aft index 0.99 (model 0.84), ... path 2.79 (model 0.76) BL/cycle

(left and right feet swapped, so the "stance" feet are the swinging ones). A walk opposite to
the model's direction, with slip several times the model's, should name the likely cause.
"""

from __future__ import annotations

from pathlib import Path

from robot_ctl.analysis import analyze_trial
from robot_ctl.analysis.markers import MarkerMap, rigid_id
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def test_reversed_marker_map_on_a_leg_gait_gets_a_note(tmp_path: Path) -> None:
    path = tmp_path / "leg30.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="leg30", n_modules=4, cycles=3.0))
    reversed_map = MarkerMap(tuple(rigid_id(i) for i in (4, 3, 2, 1)), None, "--markers")
    a = analyze_trial(path, markers=reversed_map)
    d = a.to_dict()
    assert d["step_length_m"] < 0 < d["model"]["step_length_m"]  # the symptom
    # a note that points at the marker map (as the body gait's residual note does)
    assert any("marker map" in n or "--markers" in n for n in d["notes"]), d["notes"]


def test_python_api_does_not_silently_ignore_a_marker_id_string(tmp_path: Path) -> None:
    """`analyze_trial(path, markers="ID1,...,IDn")` (typed `MarkerMap | str | None`, the CLI's
    `--markers` syntax) fell through `resolve_marker_map` (only "plain"/"rigid" strings were
    looked at) to the automatic map, without a word: the notebook user's map was not used."""
    path = tmp_path / "leg30.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="leg30", n_modules=4, cycles=2.0))
    ids = tuple(rigid_id(i) for i in (4, 3, 2, 1))
    a = analyze_trial(path, markers=",".join(str(i) for i in ids))
    assert a.trial.marker_map.modules == ids, a.trial.marker_map
