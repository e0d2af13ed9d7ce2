"""Print the markdown tables of the nodes' parameters (from their ParamSpec tables).

``python scripts/param_table.py`` prints them; ``--write`` replaces the text between each
table's ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` markers in its page (:data:`PAGES`:
dynamics node in ``docs/parameters.md``, lifecycle extras in ``docs/ros2_control.md``,
simulator in ``docs/simulator.md``). test/test_docs.py checks that the pages hold exactly
these tables, so the documentation cannot drift from the code.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_dynamics_ros.ros.sim_node import SIM_PARAMETERS  # noqa: E402
from robot_dynamics_ros.server.lifecycle import ACTIVATION_RAMP  # noqa: E402
from robot_dynamics_ros.server.settings import PARAMETERS, USER_NAMED_PARAMETERS  # noqa: E402

#: Marker name → the parameter specs whose table goes between its markers.
TABLES = {
    "parameters": PARAMETERS + USER_NAMED_PARAMETERS,
    "lifecycle-parameters": (ACTIVATION_RAMP,),
    "sim-parameters": SIM_PARAMETERS,
}
ROOT = Path(__file__).resolve().parents[1]
#: Marker name → the page (relative to the repository) that holds the table.
PAGES = {
    "parameters": Path("docs/parameters.md"),
    "lifecycle-parameters": Path("docs/ros2_control.md"),
    "sim-parameters": Path("docs/simulator.md"),
}


def markers(name: str) -> tuple[str, str]:
    """The README's begin and end markers of table ``name``."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


BEGIN, END = markers("parameters")


def _constraint(spec) -> str:
    parts = []
    if spec.float_range is not None:
        parts.append(f"[{spec.float_range[0]:g}, {spec.float_range[1]:g}]")
    if spec.int_range is not None:
        parts.append(f"[{spec.int_range[0]}, {spec.int_range[1]}]")
    if spec.choices is not None:
        parts.append(" \\| ".join(spec.choices))
    if spec.read_only:
        parts.append("read-only")
    if spec.model_source:
        parts.append("reloads model")
    return ", ".join(parts)


def param_table(specs=PARAMETERS) -> str:
    """The markdown table, one row per declared parameter of ``specs``."""
    rows = ["| parameter | type | default | constraints | description |",
            "|---|---|---|---|---|"]
    for spec in specs:
        default = repr(spec.default).replace("'", '"')
        rows.append(f"| `{spec.name}` | {spec.type.name.lower()} | `{default}` | "
                    f"{_constraint(spec)} | {spec.description} |")
    return "\n".join(rows)


def main() -> int:
    """Print the table, or write it into a file between the markers."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true",
                        help="update the tables between their markers in the docs pages")
    args = parser.parse_args()
    if not args.write:
        for name, specs in TABLES.items():
            print(f"{name}:\n{param_table(specs)}\n")
        return 0
    for name, specs in TABLES.items():
        page = ROOT / PAGES[name]
        text = page.read_text(encoding="utf-8")
        begin, end = markers(name)
        start, stop = text.index(begin) + len(begin), text.index(end)
        text = text[:start] + "\n" + param_table(specs) + "\n" + text[stop:]
        page.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
