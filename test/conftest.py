"""Shared pytest configuration and fixtures for robot_dynamics_ros.

The suite refuses to run (exit status 2, before collection) unless DDS discovery is
confined to this machine: every rclpy process started by the tests (in-process or as
a subprocess) must see ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and an explicit
``ROS_DOMAIN_ID``.  ``make test`` and ``.ci/run`` export both.
"""

import os
from pathlib import Path
import sys

import pytest

_REQUIRED_RANGE = 'LOCALHOST'


def _check_ros_network_env() -> str | None:
    """Return why the ROS network environment is unsafe, or None if it is fine."""
    discovery = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')
    domain = os.environ.get('ROS_DOMAIN_ID')
    if discovery != _REQUIRED_RANGE:
        return (
            f'ROS_AUTOMATIC_DISCOVERY_RANGE is {discovery!r}, must be {_REQUIRED_RANGE!r}'
        )
    if domain is None or not domain.strip():
        return 'ROS_DOMAIN_ID is unset'
    if not domain.strip().isdigit():
        return f'ROS_DOMAIN_ID is {domain!r}, must be an integer'
    return None


_PROBLEM = _check_ros_network_env()  # evaluated when pytest imports this conftest


def pytest_configure(config):
    """Stop the whole run (exit status 2) before collection if DDS could leave the host.

    A bare ``pytest.exit`` at import time would be reported as a conftest import error
    (exit status 4); from this hook pytest honours the return code.
    """
    if _PROBLEM is not None:
        pytest.exit(
            f'refusing to run: {_PROBLEM}. DDS traffic must stay on this machine; run '
            '`make test`, or export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and '
            'ROS_DOMAIN_ID=<n>.',
            returncode=2,
        )


@pytest.fixture
def ros_env() -> dict[str, str]:
    """Environment for subprocesses: a copy of os.environ with the ROS network pinned.

    Contains ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the ``ROS_DOMAIN_ID`` of this
    test run and ``PYTHONUNBUFFERED=1``.  Tests may modify the returned dict freely.
    """
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = _REQUIRED_RANGE
    env['ROS_DOMAIN_ID'] = os.environ['ROS_DOMAIN_ID']
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture
def venv_bin() -> Path:
    """Directory holding the console scripts of the running interpreter (``.venv/bin``)."""
    return Path(sys.executable).parent


@pytest.fixture
def ros_context():
    """Yield a fresh, initialised ``rclpy.Context``; shut it down afterwards.

    rclpy is imported here, lazily, so that tests of the pure dynamics core never
    import it.  Pass it on: ``rclpy.create_node('n', context=ros_context)`` and
    ``SingleThreadedExecutor(context=ros_context)``.
    """
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def ros_rig(ros_context):
    """Factory of :class:`ros_test_utils.RosRig` (or subclass) objects, closed after the test.

    ``ros_rig(*arguments, rig_type=RosRig, **keywords)`` builds
    ``rig_type(ros_context, *arguments, **keywords)``: the test's context comes first, e.g.
    ``ros_rig(ros_test_utils.dynamics_node(ros_context, robot="ur5"), "probe")``.
    """
    import ros_test_utils

    made = []

    def make(*arguments, rig_type=ros_test_utils.RosRig, **keywords):
        rig = rig_type(ros_context, *arguments, **keywords)
        made.append(rig)
        return rig

    yield make
    for rig in reversed(made):
        rig.close()
