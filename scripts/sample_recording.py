r"""Write a sample rosbag2 recording for ``robot-dynamics identify`` (``make sample-recording``).

The Panda (fingers locked at 0.02 m) carries a known payload on ``panda_hand``:
:data:`PAYLOAD`, 1.5 kg at (0.02, -0.01, 0.09) m. It visits :data:`POSE_COUNT` seeded random
poses (10 % inside the joint limits), each held still for 0.4 s and joined by rest-to-rest
quintic moves of 0.5 s; joint_states at 50 Hz carry position, velocity and the joint torque
the robot needs WITH the payload (inverse dynamics of the payload model), plus sensor noise
(position 1e-4 rad, velocity 1e-3 rad/s, effort 0.05 N m). The messages are
``sensor_msgs/msg/JointState`` on ``/joint_states`` in an MCAP rosbag2 written with the
``rosbags`` writer, readable by ``ros2 bag`` and by ``robot-dynamics identify``::

    python scripts/sample_recording.py out/sample_calib
    robot-dynamics identify panda out/sample_calib --lock panda_finger_joint1=0.02 \\
        --frame panda_hand -o out/payload.yaml

Deterministic (fixed seeds): the same file every run. No ROS needed.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import shutil
import sys

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_dynamics_ros.core.dynamics import RobotDynamics  # noqa: E402
from robot_dynamics_ros.core.model_loading import load_model  # noqa: E402
from robot_dynamics_ros.core.payload import Payload  # noqa: E402
from robot_dynamics_ros.core.recording import write_rosbag  # noqa: E402

FRAME = "panda_hand"
#: The payload the recording contains (what identify should find), kg, m, kg m^2.
PAYLOAD = Payload(1.5, (0.02, -0.01, 0.09), (0.004, 0.0, 0.0, 0.005, 0.0, 0.003), FRAME)
LOCKED = {"panda_finger_joint1": 0.02}
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
POSE_COUNT = 30
RATE = 50.0  # Hz
HOLD_SAMPLES, MOVE_SAMPLES = 20, 25
NOISE = {"position": 1e-4, "velocity": 1e-3, "effort": 0.05}  # rad, rad/s, N m


def samples(seed: int = 2) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray]:
    """(joint names, t [s], q [rad], qd [rad/s], effort [N m]) of the recording, model order."""
    loaded = load_model(robot="panda", locked_joints=LOCKED)
    truth = RobotDynamics(loaded)
    truth.set_payload(PAYLOAD)
    names = truth.joint_names
    rng = np.random.default_rng(seed)
    lower = np.array([loaded.limits[n].lower for n in names])
    upper = np.array([loaded.limits[n].upper for n in names])
    margin = 0.1 * (upper - lower)
    poses = rng.uniform(lower + margin, upper - margin, (POSE_COUNT, len(names)))
    q_rows, v_rows, a_rows = [], [], []
    duration = MOVE_SAMPLES / RATE
    for index, pose in enumerate(poses):
        q_rows += [pose] * HOLD_SAMPLES
        v_rows += [np.zeros(len(names))] * HOLD_SAMPLES
        a_rows += [np.zeros(len(names))] * HOLD_SAMPLES
        if index + 1 < len(poses):
            step = poses[index + 1] - pose
            for s in np.arange(1, MOVE_SAMPLES) / MOVE_SAMPLES:
                q_rows.append(pose + step * (10 * s**3 - 15 * s**4 + 6 * s**5))
                v_rows.append(step * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration)
                a_rows.append(step * (60 * s - 180 * s**2 + 120 * s**3) / duration**2)
    q, v, a = np.array(q_rows), np.array(v_rows), np.array(a_rows)
    effort = truth.inverse_dynamics_batch(q, v, a)
    times = np.arange(len(q)) / RATE
    return (names, times, q + rng.normal(0, NOISE["position"], q.shape),
            v + rng.normal(0, NOISE["velocity"], v.shape),
            effort + rng.normal(0, NOISE["effort"], effort.shape))


def write(path: Path) -> Path:
    """Write the MCAP rosbag2 directory ``path`` (replaced if it exists); return it."""
    names, times, q, v, effort = samples()
    if path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_rosbag(path, [*names, *FINGERS], np.round((100.0 + times) * 1e9),
                        *with_fingers(q, v, effort))


def with_fingers(q, v, effort):
    """The arrays with the two finger joints appended (at 0.02 m, at rest, no effort)."""
    rows = len(q)
    return (np.hstack([q, np.full((rows, 2), 0.02)]), np.hstack([v, np.zeros((rows, 2))]),
            np.hstack([effort, np.zeros((rows, 2))]))


def main(argv: list[str] | None = None) -> int:
    """Command line: write the recording to the given directory."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", type=Path, nargs="?", default=Path("out/sample_calib"),
                        help="rosbag2 directory to write (default out/sample_calib)")
    path = write(parser.parse_args(argv).output)
    print(f"wrote {path}: {POSE_COUNT} poses, payload {PAYLOAD.mass} kg at {PAYLOAD.com} m "
          f"on {FRAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
