"""The docstring examples of the ROS-free modules (``core``, ``server``) are executed.

Every ``>>>`` example in those modules runs with :mod:`doctest`, so a docstring's worked numbers
cannot drift from what the code returns. The examples see their module's globals plus the names
in :data:`EXAMPLE_NAMESPACE` (``np``, ``load_model``, ``planar_2r_urdf``, ...), as the module
docstrings say. Options: ``ELLIPSIS`` (``...`` in expected output, e.g. tracebacks) and
``NORMALIZE_WHITESPACE``; examples print rounded numbers (``.round(6).tolist()``) so that the
expected text does not depend on numpy's array formatting.
"""

import doctest
import importlib
from pathlib import Path

import numpy as np
import pytest

from robot_dynamics_ros.core.example_models import planar_2r_urdf
from robot_dynamics_ros.core.model_loading import load_model

PACKAGE_DIR = Path(__file__).resolve().parents[1] / 'robot_dynamics_ros'
EXAMPLE_NAMESPACE = {'np': np, 'load_model': load_model, 'planar_2r_urdf': planar_2r_urdf}
ROS_FREE_MODULES = sorted(
    '.'.join(path.relative_to(PACKAGE_DIR.parent).with_suffix('').parts)
    for layer in ('core', 'server') for path in (PACKAGE_DIR / layer).glob('*.py')
    if path.name != '__init__.py')
#: RobotDynamics methods that must keep a worked example with numbers.
DOCUMENTED_METHODS = ('gravity_torques', 'inverse_dynamics', 'forward_dynamics', 'mass_matrix',
                      'coriolis_torques', 'potential_energy', 'kinetic_energy')


@pytest.mark.parametrize('module_name', ROS_FREE_MODULES)
def test_docstring_examples_run(module_name):
    module = importlib.import_module(module_name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(
        optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    report, failed = [], 0
    for test in finder.find(module, module_name, extraglobs=EXAMPLE_NAMESPACE):
        failed += runner.run(test, out=report.append).failed
    assert failed == 0, ''.join(report)


def test_main_dynamics_methods_have_worked_examples():
    from robot_dynamics_ros.core.dynamics import RobotDynamics

    missing = [name for name in DOCUMENTED_METHODS
               if '>>>' not in (getattr(RobotDynamics, name).__doc__ or '')]
    assert missing == []


def test_the_core_has_examples_to_run():
    """Guards the collection: the finder sees the dynamics examples (not an empty pass)."""
    from robot_dynamics_ros.core import dynamics

    tests = doctest.DocTestFinder(exclude_empty=True).find(dynamics, extraglobs=EXAMPLE_NAMESPACE)
    assert sum(len(test.examples) for test in tests) >= 20
