"""``robot-dynamics`` writes each output file whole or not at all (``cli_common.atomic_output``).

A Ctrl-C while ``excite`` wrote its CSV left a truncated file (96 of 220 kB) beside a complete
YAML: a later ``identify`` or a plot would read it as if it were the whole trajectory. Each
file is now written to a temporary of the same directory and renamed over the target.
"""

import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_dynamics_ros.tools import cli, excitation_cli
from robot_dynamics_ros.tools.cli_common import OutputSet, write_text_atomically

EXCITE = ["excite", "ur5", "--candidates", "2", "--iterations", "2", "--rate", "20",
          "--no-plot"]


def test_a_finished_set_replaces_every_file_and_leaves_nothing_else(tmp_path):
    first, second = tmp_path / "calibration.yaml", tmp_path / "robot.urdf"
    first.write_text("old: 1\n")
    with OutputSet() as files:
        temporary = files.temporary(first)
        assert temporary.parent == tmp_path and temporary.suffix == ".yaml"
        temporary.write_text("new: 2\n")
        files.write_text(second, "<robot/>\n")
        assert first.read_text() == "old: 1\n" and not second.exists()  # not before the end
    assert first.read_text() == "new: 2\n" and second.read_text() == "<robot/>\n"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["calibration.yaml", "robot.urdf"]


@pytest.mark.parametrize("existed", [True, False], ids=["replacing", "new file"])
def test_an_interrupted_set_leaves_every_target_as_it_was_and_no_temporary(tmp_path, existed):
    target, other = tmp_path / "report.md", tmp_path / "identification.json"
    if existed:
        target.write_text("the previous report\n")
    with pytest.raises(KeyboardInterrupt), OutputSet() as files:
        files.write_text(other, "{}")
        files.temporary(target).write_text("half a rep")
        raise KeyboardInterrupt
    assert (target.read_text() == "the previous report\n") if existed else not target.exists()
    assert sorted(path.name for path in tmp_path.iterdir()) == (["report.md"] if existed else [])


def test_a_symbolic_link_stays_a_link_and_the_file_it_names_is_written(tmp_path):
    real = tmp_path / "configs" / "ur5.yaml"
    real.parent.mkdir()
    real.write_text("old: 1\n")
    link = tmp_path / "calibration.yaml"
    link.symlink_to(real)
    write_text_atomically(link, "new: 2\n")
    assert link.is_symlink() and real.read_text() == "new: 2\n"


def test_the_permission_bits_of_the_file_stay(tmp_path):
    kept = tmp_path / "calibration.yaml"
    kept.write_text("old: 1\n")
    kept.chmod(0o640)
    write_text_atomically(kept, "new: 2\n")
    assert kept.stat().st_mode & 0o777 == 0o640 and kept.read_text() == "new: 2\n"
    fresh = tmp_path / "fresh.yaml"
    write_text_atomically(fresh, "x: 1\n")  # a new file: the umask's mode, not mkstemp's 0600
    umask = os.umask(0)
    os.umask(umask)
    assert fresh.stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_read_only_file_is_refused_as_a_plain_write_would(tmp_path):
    frozen = tmp_path / "frozen.yaml"
    frozen.write_text("keep me\n")
    frozen.chmod(0o444)
    if os.access(frozen, os.W_OK):
        pytest.skip("this user writes read-only files anyway (root)")
    with pytest.raises(PermissionError):
        write_text_atomically(frozen, "overwritten\n")
    assert frozen.read_text() == "keep me\n"


def test_a_target_that_is_not_a_regular_file_is_written_in_place(tmp_path):
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    with OutputSet() as files:
        assert files.temporary(fifo) == fifo  # no temporary: a FIFO has no "whole file"
    assert fifo.is_fifo() and [path.name for path in tmp_path.iterdir()] == ["pipe.yaml"]


def test_write_text_atomically_writes_utf8(tmp_path):
    write_text_atomically(tmp_path / "q.txt", "q̈ = M⁻¹(τ − h)\n")
    assert (tmp_path / "q.txt").read_bytes().decode("utf-8") == "q̈ = M⁻¹(τ − h)\n"


def interrupt_the_csv(monkeypatch) -> None:
    def interrupted_savetxt(path, table, **options):
        Path(path).write_text(options["header"][:40])  # half the header, then the Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(excitation_cli.np, "savetxt", interrupted_savetxt)


def test_ctrl_c_while_excite_writes_its_csv_writes_nothing(tmp_path, monkeypatch):
    """The CSV writer is interrupted half way: no file at all, not even the YAML before it."""
    interrupt_the_csv(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        cli.main([*EXCITE, "-o", str(tmp_path / "excitation")])
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_rerun_of_excite_leaves_the_previous_run_whole(tmp_path, monkeypatch):
    """A new YAML beside the old CSV would look like one run: the set stays the old one."""
    prefix = tmp_path / "excitation"
    assert cli.main([*EXCITE, "-o", str(prefix), "--seed", "1"]) == 0
    before = {path.name: path.read_bytes() for path in tmp_path.iterdir()}
    assert sorted(before) == ["excitation.csv", "excitation.yaml", "excitation_fourier.yaml"]
    interrupt_the_csv(monkeypatch)
    with pytest.raises(KeyboardInterrupt):
        cli.main([*EXCITE, "-o", str(prefix), "--seed", "2"])
    assert {path.name: path.read_bytes() for path in tmp_path.iterdir()} == before
    message = yaml.safe_load(before["excitation.yaml"])
    assert len(message["points"]) > 1 and np.isfinite(message["points"][-1]["positions"]).all()


@pytest.mark.parametrize("existing", [False, True], ids=["trailing slash", "existing directory"])
def test_excite_output_naming_a_directory_writes_into_it(tmp_path, monkeypatch, existing):
    """``-o out/`` (or an existing directory) is a directory: ``out/excitation.*``.

    It wrote ``out.yaml`` and ``out.csv`` beside an empty ``out/`` (``Path("out/").name`` is
    ``out``), and an existing directory ``runs`` gave ``runs.yaml`` next to it.
    """
    monkeypatch.chdir(tmp_path)
    directory = tmp_path / "out"
    if existing:
        directory.mkdir()
    output = "out" if existing else "out/"
    assert cli.main([*EXCITE, "-o", output]) == 0
    assert sorted(path.name for path in directory.iterdir()) == [
        "excitation.csv", "excitation.yaml", "excitation_fourier.yaml"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["out"]


def test_excite_output_ending_in_a_dot_component_is_a_directory(tmp_path, monkeypatch):
    """``-o new/.`` is the directory ``new`` (``Path("new/.")`` is ``new``: it gave new.yaml)."""
    monkeypatch.chdir(tmp_path)
    assert cli.main([*EXCITE, "-o", "new/."]) == 0
    assert sorted(path.name for path in (tmp_path / "new").iterdir()) == [
        "excitation.csv", "excitation.yaml", "excitation_fourier.yaml"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["new"]
    assert cli.main([*EXCITE, "-o", "new/sub/.."]) == 0  # new/sub/.. is new
    assert sorted(path.name for path in (tmp_path / "new").iterdir()) == [
        "excitation.csv", "excitation.yaml", "excitation_fourier.yaml", "sub"]


@pytest.mark.parametrize("command", [EXCITE, ["identify", "ur5", "missing.csv"]],
                         ids=["excite", "identify"])
def test_an_empty_output_path_is_refused_before_any_work(command, capsys):
    """``-o ""`` (an unset ``-o "$OUT"``): identify wrote nothing and said nothing, exit 0."""
    with pytest.raises(SystemExit) as refused:
        cli.main([*command, "-o", ""])
    assert refused.value.code == 2
    assert "an empty path" in capsys.readouterr().err


def test_a_file_in_the_way_of_the_output_directory_is_named(tmp_path, capsys):
    """A file where the output's directory should be: one line that says so, exit 2."""
    (tmp_path / "afile").write_text("not a directory\n")
    # The file is the directory itself (mkdir said "File exists"), or further up.
    for output in (tmp_path / "afile" / "x", tmp_path / "afile" / "sub" / "x"):
        assert cli.main([*EXCITE, "-o", str(output)]) == 2
        error = capsys.readouterr().err
        assert "not a directory" in error.lower() and "afile" in error, error
    assert (tmp_path / "afile").read_text() == "not a directory\n"
