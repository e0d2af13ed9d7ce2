"""Compatibility name of :mod:`robot_dynamics_ros.server.settings` (the parameter table).

Kept because ``bench/run_bench.py`` imports ``PARAMETERS`` from here; new code imports
:mod:`robot_dynamics_ros.server.settings` (ROS-free) or :mod:`robot_dynamics_ros.ros.parameters`
(descriptors and declaration).
"""

from robot_dynamics_ros.server.settings import (  # noqa: F401 - re-exported names
    MODEL_SOURCE_PARAMETERS,
    PARAMETERS,
    SPEC_BY_NAME,
    ParamSpec,
    ParamType,
    Settings,
    SettingsError,
    T,
    check_against_model,
    settings_from_values,
)
