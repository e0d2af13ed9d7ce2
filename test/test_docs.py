"""The README documents the code as it is: parameter table, config files, make targets."""

from pathlib import Path
import sys

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from param_table import TABLES, markers, param_table  # noqa: E402

from robot_dynamics_ros.server.settings import SPEC_BY_NAME, is_user_named  # noqa: E402

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _flatten(tree, prefix=""):
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _flatten(value, name + ".")
        else:
            yield name, value


def test_readme_parameter_tables_match_the_code():
    for name, specs in TABLES.items():
        begin, end = markers(name)
        documented = README[README.index(begin) + len(begin):README.index(end)].strip()
        assert documented == param_table(specs), (
            f"README table {name} is stale: run python scripts/param_table.py --write README.md")


def test_dynamics_node_config_files_use_only_declared_parameters():
    checked = 0
    for path in sorted((ROOT / "config").glob("*.yaml")):
        document = yaml.safe_load(path.read_text(encoding="utf-8"))
        if "robot_dynamics" not in document:
            continue  # e.g. the ros2_control controllers file
        parameters = dict(_flatten(document["robot_dynamics"]["ros__parameters"]))
        unknown = sorted(set(parameters) - set(SPEC_BY_NAME) - {"activation_ramp"}
                         - {name for name in parameters if is_user_named(name)})
        assert not unknown, f"{path.name}: undeclared parameters {unknown}"
        checked += 1
    assert checked >= 2  # panda.yaml and ur5.yaml at least


def test_readme_quick_start_is_two_make_commands():
    quick = README[README.index("## Quick start"):README.index("## Install")]
    block = quick[quick.index("```bash") + 7:quick.index("```", quick.index("```bash") + 7)]
    commands = [line.split("#")[0].strip() for line in block.strip().splitlines()]
    assert commands == ["make demo", "make test"]
