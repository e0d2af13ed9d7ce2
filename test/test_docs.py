"""README and docs/ document the code as it is: parameter tables, config files, make targets."""

from pathlib import Path
import sys

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from param_table import PAGES, TABLES, markers, param_table  # noqa: E402

from robot_dynamics_ros.server.settings import SPEC_BY_NAME, is_user_named  # noqa: E402

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _flatten(tree, prefix=""):
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _flatten(value, name + ".")
        else:
            yield name, value


def test_docs_parameter_tables_match_the_code():
    for name, specs in TABLES.items():
        page = (ROOT / PAGES[name]).read_text(encoding="utf-8")
        begin, end = markers(name)
        documented = page[page.index(begin) + len(begin):page.index(end)].strip()
        assert documented == param_table(specs), (
            f"{PAGES[name]} table {name} is stale: run python scripts/param_table.py --write")


def test_dynamics_node_config_files_use_only_declared_parameters():
    checked = 0
    for path in sorted((ROOT / "config").glob("*.yaml")):
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
        if "robot_dynamics" not in document:
            continue  # e.g. the ros2_control controllers file
        parameters = dict(_flatten(document["robot_dynamics"]["ros__parameters"]))
        # use_sim_time: every rclpy node declares it itself.
        unknown = sorted(set(parameters) - set(SPEC_BY_NAME) - {"activation_ramp", "use_sim_time"}
                         - {name for name in parameters if is_user_named(name)})
        assert not unknown, f"{path.name}: undeclared parameters {unknown}"
        checked += 1
    assert checked >= 2  # panda.yaml and ur5.yaml at least


def test_readme_quick_start_is_two_make_commands():
    quick = README[README.index("## Quick start"):README.index("## Install")]
    block = quick[quick.index("```bash") + 7:quick.index("```", quick.index("```bash") + 7)]
    commands = [line.split("#")[0].strip() for line in block.strip().splitlines()]
    assert commands == ["make demo", "make test"]


def test_readme_is_short():
    assert len(README.splitlines()) <= 300


def test_readme_venv_size_is_the_measured_one():
    """The README's "N GB measured with `du -sh .venv`" is the running venv's size (+-15 %)."""
    import re
    import subprocess

    stated = float(re.search(r"([0-9.]+) GB measured with `du -sh .venv`", README).group(1))
    prefix = Path(sys.prefix)
    if not (prefix / "pyvenv.cfg").is_file():
        import pytest

        pytest.skip("not running in a venv")
    kib = int(subprocess.run(["du", "-sk", str(prefix)], capture_output=True, text=True,
                             check=True, timeout=60).stdout.split()[0])
    measured = kib / 1024**2
    assert abs(measured - stated) <= 0.15 * stated, f"venv is {measured:.2f} GiB"
