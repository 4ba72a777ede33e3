"""Output files are replaced whole: an interrupted write leaves the file of the earlier run."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from matplotlib.text import Text

from robot_ctl.analysis.plots import save_figure  # sets the Agg backend
from robot_ctl.atomic import write_all_replacing, write_replacing


def test_an_interrupted_write_keeps_the_old_file_and_leaves_no_partial(tmp_path: Path) -> None:
    path = tmp_path / "x.analysis.json"
    path.write_text('{"old": true}\n', encoding="utf-8")

    def half_then_ctrl_c(tmp: Path) -> None:
        tmp.write_text('{"new": ', encoding="utf-8")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_replacing(path, half_then_ctrl_c)
    assert path.read_text(encoding="utf-8") == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.analysis.json"]
    write_replacing(path, lambda tmp: tmp.write_text("{}\n", encoding="utf-8"))
    assert path.read_text(encoding="utf-8") == "{}\n"


class CtrlCWhileDrawn(Text):
    def draw(self, renderer):  # type: ignore[no-untyped-def]
        raise KeyboardInterrupt


def test_a_figure_interrupted_while_saved_leaves_the_earlier_png_and_svg_whole(
    tmp_path: Path,
) -> None:
    """audit18_analysis 1: Ctrl-C while `analyze` wrote its figures truncated the complete
    figures of an earlier run (5 of 10 interrupts), beside an old report that looked whole."""
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    first = save_figure(fig, tmp_path / "t_slip")
    before = {p: p.read_bytes() for p in first}
    assert before[tmp_path / "t_slip.png"].endswith(b"IEND\xaeB`\x82")
    fig, ax = plt.subplots()
    ax.add_artist(CtrlCWhileDrawn(0.5, 0.5, "boom"))
    with pytest.raises(KeyboardInterrupt):
        save_figure(fig, tmp_path / "t_slip")
    plt.close("all")
    assert {p: p.read_bytes() for p in first} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t_slip.png", "t_slip.svg"]


def test_a_link_is_written_through_and_a_file_keeps_its_mode(tmp_path: Path) -> None:
    """review18 5: the report path, a symlink into a shared directory, became a regular file
    (the shared copy kept the old report), and a 0640 report came back 0644."""
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "r.json").write_text("old\n", encoding="utf-8")
    (shared / "r.json").chmod(0o640)
    link = tmp_path / "r.json"
    link.symlink_to(shared / "r.json")
    write_replacing(link, lambda tmp: tmp.write_text("new\n", encoding="utf-8"))
    assert link.is_symlink() and (shared / "r.json").read_text(encoding="utf-8") == "new\n"
    assert (shared / "r.json").stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in shared.iterdir()) == ["r.json"]


def test_a_set_of_files_is_replaced_together_or_not_at_all(tmp_path: Path) -> None:
    """review24e: a Ctrl-C while the third of a sweep's files was written left the first two
    replaced beside the earlier run's others."""
    paths = [tmp_path / name for name in ("a.csv", "b.png", "c.json")]
    for path in paths:
        path.write_text("earlier")

    def interrupted(tmp: Path) -> None:
        tmp.write_text("half")
        raise KeyboardInterrupt

    writes = [(p, lambda tmp: tmp.write_text("new")) for p in paths[:2]]
    with pytest.raises(KeyboardInterrupt):
        write_all_replacing([*writes, (paths[2], interrupted)])
    assert [p.read_text() for p in paths] == ["earlier"] * 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.png", "c.json"]
    write_all_replacing([(p, lambda tmp: tmp.write_text("new")) for p in paths])
    assert [p.read_text() for p in paths] == ["new"] * 3


def test_a_directory_in_the_way_of_one_output_leaves_all_as_they_were(tmp_path: Path) -> None:
    """review24g: the moves went one by one, so a directory in the way of the second output
    left the first one new beside the earlier third."""
    first, second, third = (tmp_path / name for name in ("a.csv", "b.png", "c.json"))
    first.write_text("old")
    third.write_text("old")
    second.mkdir()
    with pytest.raises(IsADirectoryError):
        write_all_replacing(
            [(p, lambda tmp: tmp.write_text("new")) for p in (first, second, third)]
        )
    assert (first.read_text(), third.read_text()) == ("old", "old")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.png", "c.json"]


def _new(tmp: Path) -> None:
    tmp.write_text("new")


def test_a_pipe_or_device_is_written_as_it_is_not_replaced_by_a_file(tmp_path: Path) -> None:
    """`analyze --table --csv FIFO` (or /dev/stdout) had replaced the pipe with a plain file,
    or failed: /dev/stdout's real path is no file in a directory (ENOENT)."""
    import os
    import stat
    import threading

    fifo = tmp_path / "table.csv"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    write_replacing(fifo, lambda path: path.write_text("a,b\n", encoding="utf-8"))
    reader.join(10)
    assert got == [b"a,b\n"]
    assert stat.S_ISFIFO(fifo.stat().st_mode), "still the pipe"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"], "no partial sibling"
    write_replacing(Path("/dev/null"), lambda path: path.write_text("x", encoding="utf-8"))
    assert stat.S_ISCHR(Path("/dev/null").stat().st_mode)
