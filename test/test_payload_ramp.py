"""The payload transition (``payload.transition_time``) in the ROS-free serving layer.

A payload change ramps linearly in time: at ``t`` the old payloads weigh ``1 − α`` and the new
one ``α = (t − t0) / T`` (clipped to [0, 1]); at ``t0 + T`` exactly the new payload remains and
the ramp ends. The weights are checked against that closed form; the torques of the blended
model against the numpy oracle (``reference_dynamics``) of the URDF with the payload welded on
at ``α`` times its mass and inertia (torques are linear in the mass-weighted parameters).
Tolerances: weights to 1e-12 (one division), torques to 1e-9 N·m (exact algorithms, ~1e-13).
"""

import numpy as np
import pytest
import reference_dynamics as rd
import urdf_factory as uf

from robot_dynamics_ros.core.model_loading import load_model
from robot_dynamics_ros.core.payload import Payload
from robot_dynamics_ros.server.serving import PayloadRamp, build_serving_model
from robot_dynamics_ros.server.settings import settings_from_values

START, DURATION = 10.0, 2.0  # s
OLD = Payload(1.0, (0.0, 0.0, 0.02), (0.001, 0.0, 0.0, 0.001, 0.0, 0.001), "tool0")
NEW = Payload(3.0, (0.0, 0.02, 0.08), (0.01, 0.0, 0.0, 0.012, 0.0, 0.008), "tool0")
Q = np.array([0.4, -0.9, 1.0, -1.2, 1.1, 0.2])


def weights(ramp: PayloadRamp, now: float) -> tuple[dict[float, float], bool]:
    """{payload mass: weight} at ``now`` (the masses tell OLD and NEW apart) and finished."""
    payloads, finished = ramp.payloads_at(now)
    return {payload.mass: weight for payload, weight in payloads}, finished


@pytest.mark.parametrize("now, alpha", [(9.0, 0.0), (START, 0.0), (10.5, 0.25), (11.0, 0.5),
                                        (11.2, 0.6), (11.9, 0.95)])
def test_weights_follow_the_clock_linearly(now, alpha):
    ramp = PayloadRamp(((OLD, 1.0),), NEW, START, DURATION)
    blend, finished = weights(ramp, now)
    assert not finished
    assert set(blend) == {OLD.mass, NEW.mass}
    assert blend[OLD.mass] == pytest.approx(1.0 - alpha, abs=1e-12)
    assert blend[NEW.mass] == pytest.approx(alpha, abs=1e-12)


@pytest.mark.parametrize("now", [START + DURATION, START + DURATION + 5.0])
def test_at_the_end_only_the_target_remains_and_the_ramp_ends(now):
    ramp = PayloadRamp(((OLD, 1.0),), NEW, START, DURATION)
    assert weights(ramp, now) == ({NEW.mass: 1.0}, True)
    removal = PayloadRamp(((OLD, 1.0),), None, START, DURATION)
    assert removal.payloads_at(now) == ((), True)
    blend, finished = weights(removal, START + 0.5)  # removing: the old one fades out
    assert blend == {OLD.mass: pytest.approx(0.75, abs=1e-12)} and not finished


def test_zero_transition_time_switches_at_once():
    ramp = PayloadRamp(((OLD, 1.0),), NEW, START, 0.0)
    assert weights(ramp, START) == ({NEW.mass: 1.0}, True)


def test_serving_model_torques_during_and_after_the_ramp_equal_the_oracle():
    """No payload → NEW over 2 s: g(q) at α is the oracle's with α·m and α·I welded on."""
    loaded = load_model(robot="ur5")
    plain = {"payload.transition_time": DURATION}
    loaded_values = dict(plain, **{"payload.mass": NEW.mass, "payload.com": list(NEW.com),
                                   "payload.inertia": list(NEW.inertia),
                                   "payload.frame": NEW.frame})
    first = build_serving_model(loaded, settings_from_values(plain))
    serving = build_serving_model(loaded, settings_from_values(loaded_values), first, START)
    reference = rd.ReferenceRobot.from_urdf(loaded.urdf_xml)
    assert serving.ramp is not None
    for now, alpha in ((START, 0.0), (10.5, 0.25), (11.2, 0.6), (START + DURATION, 1.0)):
        serving.advance_payload_ramp(now)
        urdf = uf.attach_payload(loaded.urdf_xml, NEW.frame, alpha * NEW.mass, NEW.com,
                                 [alpha * value for value in NEW.inertia])
        expected = rd.ReferenceRobot.from_urdf(urdf).gravity_torques(Q)
        np.testing.assert_allclose(serving.dynamics.gravity_torques(Q), expected, rtol=0,
                                   atol=1e-9)
    assert serving.ramp is None  # finished: the ramp is dropped
    assert np.abs(expected - reference.gravity_torques(Q)).max() > 1.0  # 3 kg is visible
