"""Worst inertia margins of every example-robot-data URDF: the evidence for the tolerance.

For each URDF, over its *moving* links (a movable joint between the link and the root; the
links the loader checks), the smallest

* PSD margin ``λ1 / λ3`` (negative: a principal moment below zero, refused beyond
  ``INERTIA_RELATIVE_TOLERANCE``), and
* triangle margin ``(λ1 + λ2 − λ3) / λ3`` (negative: no rigid body has it, warned about),

with λ1 ≤ λ2 ≤ λ3 the principal moments
(:func:`robot_dynamics_ros.core.payload.principal_moment_margins`), and what ``load_model``
says. Point masses (all moments below ``INERTIA_ABSOLUTE_TOLERANCE``) are left out. A report,
not a test: ``.venv/bin/python bench/inertia_margins.py``.
"""

from __future__ import annotations

import sys
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from robot_dynamics_ros.core.model_loading import (
    ModelLoadError,
    example_robot_data_dir,
    link_inertials,
    link_tree,
    load_model,
)
from robot_dynamics_ros.core.payload import (
    INERTIA_ABSOLUTE_TOLERANCE,
    INERTIA_RELATIVE_TOLERANCE,
    inertia_matrix,
    principal_moment_margins,
)


def worst_margins(root: ET.Element) -> tuple[tuple[float, str], tuple[float, str]]:
    """((PSD margin, link), (triangle margin, link)), the smallest over the moving links."""
    tree = link_tree(root)
    worst_psd, worst_triangle = (np.inf, ""), (np.inf, "")
    for name, inertial in link_inertials(root).items():
        if inertial is None or not tree.moving.get(name, False):
            continue
        if np.abs(inertia_matrix(inertial[1])).max() <= INERTIA_ABSOLUTE_TOLERANCE:
            continue  # a point mass
        psd, triangle = principal_moment_margins(inertial[1])
        worst_psd = min(worst_psd, (psd, name))
        worst_triangle = min(worst_triangle, (triangle, name))
    return worst_psd, worst_triangle


def main() -> int:
    """Print one markdown row per URDF."""
    robots = example_robot_data_dir()
    print(f"tolerance: {INERTIA_RELATIVE_TOLERANCE:g} x largest moment "
          f"+ {INERTIA_ABSOLUTE_TOLERANCE:g} kg m^2")
    print("| URDF | worst PSD margin (link) | worst triangle margin (link) | load_model |")
    print("|---|---|---|---|")
    for path in sorted(robots.glob("**/*.urdf")):
        (psd, psd_link), (triangle, triangle_link) = worst_margins(ET.parse(path).getroot())
        try:
            with warnings.catch_warnings():
                loaded = load_model(urdf_path=path)
            verdict = f"loads, {len(loaded.warnings)} warnings"
        except ModelLoadError as error:
            verdict = "refused: " + str(error).split(": ", 1)[-1][:70]
        print(f"| {path.relative_to(robots)} | {psd:+.3g} ({psd_link}) "
              f"| {triangle:+.3g} ({triangle_link}) | {verdict} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
