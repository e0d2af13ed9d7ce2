"""Tool presets: ``tools.<name>.mass|com|inertia|frame`` parsed and checked; ``payload.tool``.

Expected numbers are the parameters themselves (parsing is a copy with checks) and, for the
attached tool, the lecture notes' Example 3 gravity term with the tool's point mass added to m2
(the tool frame sits where m2 is): ``g1 = (m1 + m2') L1 g cos th1 + m2' g L2 cos(th1 + th2)``.
"""

import math

import numpy as np
import pytest
import urdf_factory as uf

from robot_dynamics_ros.core.dynamics import RobotDynamics
from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload, PayloadError
from robot_dynamics_ros.core.tool_presets import (
    ToolPresetError,
    flatten_parameters,
    parse_tool_presets,
    resolve_tool,
)

FLAT = {
    'tools.gripper.mass': 0.73,
    'tools.gripper.com': [0.0, 0.0, 0.06],
    'tools.gripper.inertia': [1e-3, 0.0, 0.0, 1e-3, 0.0, 6e-4],
    'tools.gripper.frame': 'panda_hand',
    'tools.probe.mass': 1,  # a YAML integer is a number too
    'payload.mass': 5.0,  # other parameters are ignored
}


def test_flattened_and_nested_parameters_give_the_same_tools():
    nested = {'tools': {'gripper': {'mass': 0.73, 'com': [0.0, 0.0, 0.06],
                                    'inertia': [1e-3, 0.0, 0.0, 1e-3, 0.0, 6e-4],
                                    'frame': 'panda_hand'},
                        'probe': {'mass': 1}},
              'payload': {'mass': 5.0}}
    assert flatten_parameters(nested) == FLAT
    presets = parse_tool_presets(FLAT, default_frame='panda_link8')
    assert parse_tool_presets(nested, default_frame='panda_link8') == presets
    assert list(presets) == ['gripper', 'probe']
    assert presets['gripper'] == Payload(0.73, (0.0, 0.0, 0.06),
                                         (1e-3, 0.0, 0.0, 1e-3, 0.0, 6e-4), 'panda_hand')
    # defaults: a point mass at the frame origin, on payload.frame
    assert presets['probe'] == Payload(1.0, (0.0, 0.0, 0.0), (0.0,) * 6, 'panda_link8')
    assert isinstance(presets['probe'].mass, float)


def test_nine_value_inertia_and_massless_tool_without_frame():
    presets = parse_tool_presets({
        'tools.box.mass': 2.0, 'tools.box.frame': 'f',
        'tools.box.inertia': [0.02, 0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.04],
        'tools.nothing.mass': 0.0})
    np.testing.assert_array_equal(presets['box'].inertia_about_com(),
                                  np.diag([0.02, 0.03, 0.04]))
    assert presets['nothing'].mass == 0.0 and presets['nothing'].frame == ''


@pytest.mark.parametrize('parameters, match', [
    ({'tools.gripper.com': [0.0, 0.0, 0.1]}, r'tools\.gripper\.mass is missing'),
    ({'tools.gripper.mas': 1.0}, r"'tools\.gripper\.mas' is not tools\.<name>\.<field>.*"
                                 r'mass, com, inertia, frame'),
    ({'tools.gripper.finger.mass': 1.0}, r"'tools\.gripper\.finger\.mass' is not"),
    ({'tools.2fast.mass': 1.0, 'tools.2fast.frame': 'f'}, r"tool name '2fast'"),
    ({'tools.g.mass': -1.0, 'tools.g.frame': 'f'}, r'tools\.g: payload mass must be finite'),
    ({'tools.g.mass': math.nan, 'tools.g.frame': 'f'}, r'tools\.g: payload mass'),
    ({'tools.g.mass': True, 'tools.g.frame': 'f'}, r'tools\.g\.mass must be a number'),
    ({'tools.g.mass': '1.0', 'tools.g.frame': 'f'}, r'tools\.g\.mass must be a number'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.com': [0.0, 0.1]},
     r'tools\.g\.com must be a list of 3 numbers'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.com': 'up'},
     r'tools\.g\.com must be a list of 3 numbers'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.com': [0.0, math.inf, 0.0]},
     r'tools\.g\.com has non-finite'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.inertia': [1.0] * 5},
     r'tools\.g\.inertia must be a list of 6 or 9 numbers'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.inertia': [-1.0, 0, 0, 1, 0, 1]},
     r'tools\.g: payload inertia is not positive semi-definite'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 'f', 'tools.g.inertia': [1.0, 0, 0, 1, 0, 3]},
     r'tools\.g: payload inertia violates the triangle inequality'),
    ({'tools.g.mass': 1.0}, r'tools\.g\.frame is empty'),
    ({'tools.g.mass': 1.0, 'tools.g.frame': 7}, r'tools\.g\.frame must be a frame name'),
])
def test_bad_tools_are_refused_naming_tool_and_field(parameters, match):
    with pytest.raises(ToolPresetError, match=match) as caught:
        parse_tool_presets(parameters)
    assert isinstance(caught.value, PayloadError)  # callers catching payload errors see it


def test_tool_frame_must_be_a_model_frame():
    dynamics = RobotDynamics(load_model(robot='ur5'))
    parameters = {'tools.g.mass': 1.0, 'tools.g.frame': 'tool9'}
    with pytest.raises(ToolPresetError, match=r"tools\.g\.frame 'tool9' is not a frame"):
        parse_tool_presets(parameters, frame_names=dynamics.frame_names())
    parameters['tools.g.frame'] = 'tool0'
    assert parse_tool_presets(parameters, frame_names=dynamics.frame_names())['g'].frame == 'tool0'


def test_resolve_tool():
    presets = parse_tool_presets(FLAT, default_frame='panda_link8')
    assert resolve_tool('gripper', presets) is presets['gripper']
    assert resolve_tool('', presets) is None  # no preset: the payload.* parameters apply
    with pytest.raises(ToolPresetError, match=r"unknown tool 'grippr'; known tools: gripper, "
                                              r'probe$'):
        resolve_tool('grippr', presets)
    with pytest.raises(ToolPresetError, match=r"unknown tool 'x'; known tools: none"):
        resolve_tool('x', {})


def test_resolved_tool_adds_its_weight_like_the_notes_example():
    m1, m2, length1, length2, tool_mass = 1.5, 0.8, 0.6, 0.4, 0.35
    dynamics = RobotDynamics(load_model(urdf_xml=uf.planar_2r_point_masses(
        m1, m2, length1, length2)))
    presets = parse_tool_presets({'tools': {'weight': {'mass': tool_mass, 'frame': 'tool'}}},
                                 frame_names=dynamics.frame_names())
    dynamics.set_payload(resolve_tool('weight', presets))
    q = (0.4, -0.9)
    expected = uf.planar_2r_closed_form(m1, m2 + tool_mass, length1, length2, q, (0, 0),
                                        (0, 0)).g
    np.testing.assert_allclose(dynamics.gravity_torques(np.array(q)), expected, rtol=0.0,
                               atol=1e-12 * (1.0 + np.abs(expected).max()))
