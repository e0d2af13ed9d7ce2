"""A refusal names at most a few of what it refuses (issue 11's rule: clear, logged errors).

What a refusal lists can come from a peer: ``command_joints`` with 100 000 unknown names made
one 789 KB log line (found by a hostile review), and an FD request with as many unknown joint
names an error response as long. Each text below stays short and still says how many.
"""

from __future__ import annotations

import numpy as np
import pytest
from server_harness import make_server

from robot_dynamics_ros.core.joint_state_merger import JointStateMerger
from robot_dynamics_ros.core.listing import SHOWN, listed
from robot_dynamics_ros.core.model_loading import ModelLoadError, load_model
from robot_dynamics_ros.server.settings import (
    MAX_ARRAY_VALUES,
    SettingsError,
    settings_from_values,
)

MANY = 100_000
NAMES = [f"no_such_joint_{index}" for index in range(MANY)]
SHORT = 600  # characters: SHOWN names of ~20 characters, the count, the context


def test_listed_shows_the_first_and_counts_the_rest():
    assert listed(NAMES) == ", ".join(NAMES[:SHOWN]) + f" and {MANY - SHOWN} more"
    assert listed(NAMES[:SHOWN]) == ", ".join(NAMES[:SHOWN])
    assert listed(()) == ""


def test_unknown_command_joints_refusal_is_short():
    server, _ = make_server()
    names = NAMES[:MAX_ARRAY_VALUES]
    reason = server.apply(settings_from_values({"command_joints": names}),
                          {"command_joints"}, 1.0)
    assert reason is not None and len(reason) < SHORT, len(reason)
    assert f"and {len(names) - SHOWN} more" in reason


@pytest.mark.parametrize("name, value", [("friction.viscous", [0.1] * MANY),
                                         ("command_joints", NAMES)])
def test_an_array_parameter_longer_than_the_limit_is_refused_by_its_length(name, value):
    """10^6 values held the executor 0.4 s while they were converted (the torques went stale)."""
    with pytest.raises(SettingsError) as refused:
        settings_from_values({name: value})
    assert str(refused.value) == (f"{name} has {MANY} values, more than MAX_ARRAY_VALUES = "
                                  f"{MAX_ARRAY_VALUES}")


def test_unknown_locked_joints_refusal_is_short():
    with pytest.raises(ModelLoadError) as refused:
        load_model(robot="ur5", locked_joints=dict.fromkeys(NAMES, 0.0))
    assert len(str(refused.value)) < SHORT and f"and {MANY - SHOWN} more" in str(refused.value)


def test_duplicate_joint_names_refusal_is_short():
    merger = JointStateMerger(("a", "b"), max_names=10 * MANY)
    names = [*NAMES[:5000], *NAMES[:5000]]
    update = merger.update(names, np.zeros(len(names)), [], [], 0, 0.0)
    assert not update.accepted and len(update.detail) < SHORT, len(update.detail)


def test_unknown_names_in_a_forward_dynamics_request_are_a_short_error():
    from robot_dynamics_ros.ros.messages import RequestError, model_order_arrays

    server, _ = make_server()
    with pytest.raises(RequestError) as refused:
        model_order_arrays(NAMES[:10_000], 1, None, server.serving, require_all=False)
    assert len(str(refused.value)) < SHORT and "and 9988 more" in str(refused.value)


def test_settings_refusal_of_a_long_array_does_not_list_it():
    with pytest.raises(SettingsError) as refused:
        settings_from_values({"gravity": [0.0] * MANY})
    assert len(str(refused.value)) < SHORT
    values = [float("nan")] * 200  # under the limit, non-finite: listed, not all of them
    with pytest.raises(SettingsError) as refused:
        settings_from_values({"friction.viscous": values})
    assert len(str(refused.value)) < SHORT and "and 188 more" in str(refused.value)


def test_a_long_string_for_a_choice_is_shown_cut():
    with pytest.raises(SettingsError) as refused:
        settings_from_values({"on_stale": "x" * MANY})
    assert len(str(refused.value)) < SHORT and f"({MANY + 2} characters)" in str(refused.value)


def test_a_tool_field_with_many_values_is_refused_by_its_length():
    """``tools.<name>.*`` bypass ParamSpec: 10^6 values were copied and listed in full."""
    with pytest.raises(SettingsError) as refused:
        settings_from_values({"tools.gripper.mass": 1.0, "tools.gripper.com": [0.0] * MANY})
    assert len(str(refused.value)) < SHORT and f"got {MANY} values" in str(refused.value)
