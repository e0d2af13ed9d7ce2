"""``robot-dynamics`` writes each output file whole or not at all (``cli_common.atomic_output``).

A Ctrl-C while ``excite`` wrote its CSV left a truncated file (96 of 220 kB) beside a complete
YAML: a later ``identify`` or a plot would read it as if it were the whole trajectory. Each
file is now written to a temporary of the same directory and renamed over the target.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_dynamics_ros.tools import cli, excitation_cli
from robot_dynamics_ros.tools.cli_common import atomic_output, write_text_atomically


def test_a_finished_write_replaces_the_file_and_leaves_nothing_else(tmp_path):
    target = tmp_path / "calibration.yaml"
    target.write_text("old: 1\n")
    with atomic_output(target) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".yaml"
        temporary.write_text("new: 2\n")
        assert target.read_text() == "old: 1\n"  # readers see the old file until the rename
    assert target.read_text() == "new: 2\n"
    assert [path.name for path in tmp_path.iterdir()] == ["calibration.yaml"]


@pytest.mark.parametrize("existed", [True, False], ids=["replacing", "new file"])
def test_an_interrupted_write_leaves_the_target_as_it_was_and_no_temporary(tmp_path, existed):
    target = tmp_path / "report.md"
    if existed:
        target.write_text("the previous report\n")
    with pytest.raises(KeyboardInterrupt), atomic_output(target) as temporary:
        temporary.write_text("half a rep")
        raise KeyboardInterrupt
    assert (target.read_text() == "the previous report\n") if existed else not target.exists()
    assert [path.name for path in tmp_path.iterdir()] == (["report.md"] if existed else [])


def test_write_text_atomically_writes_utf8(tmp_path):
    write_text_atomically(tmp_path / "q.txt", "q̈ = M⁻¹(τ − h)\n")
    assert (tmp_path / "q.txt").read_bytes().decode("utf-8") == "q̈ = M⁻¹(τ − h)\n"


def test_ctrl_c_while_excite_writes_its_csv_leaves_no_truncated_csv(tmp_path, monkeypatch):
    """The CSV writer is interrupted half way: no CSV at all, the YAML before it complete."""
    def interrupted_savetxt(path, table, **options):
        Path(path).write_text(options["header"][:40])  # half the header, then the Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(excitation_cli.np, "savetxt", interrupted_savetxt)
    prefix = tmp_path / "excitation"
    with pytest.raises(KeyboardInterrupt):
        cli.main(["excite", "ur5", "-o", str(prefix), "--candidates", "2", "--iterations", "2",
                  "--rate", "20", "--no-plot"])
    assert not prefix.with_suffix(".csv").exists()
    message = yaml.safe_load(prefix.with_suffix(".yaml").read_text())
    assert len(message["points"]) > 1 and np.isfinite(message["points"][-1]["positions"]).all()
    assert sorted(path.name for path in tmp_path.iterdir()) == ["excitation.yaml"]
