"""The ROS-free server tests' shared pieces: the notes' planar 2R arm, a log sink, a server.

The arm is the lecture notes' Example 3 (``urdf_factory.planar_2r_point_masses``): point
masses ``M1``, ``M2`` (kg) at the ends of links ``L1``, ``L2`` (m), joints ``NAMES``; its
``g(q)`` has a closed form (``gravity_of``), which the server must reproduce to
``CLOSED_FORM`` (1e-9 N·m: a few roundings of the closed form); two evaluations by the same
core agree to ``SAME_CORE`` (1e-12 N·m).
"""

from __future__ import annotations

import numpy as np
from urdf_factory import planar_2r_closed_form, planar_2r_point_masses

from robot_dynamics_ros.server.dynamics_server import DynamicsServer
from robot_dynamics_ros.server.settings import settings_from_values

M1, M2, L1, L2 = 1.0, 2.0, 0.5, 0.4  # kg, kg, m, m
NAMES = ("joint1", "joint2")
URDF = planar_2r_point_masses(M1, M2, L1, L2)
CLOSED_FORM = 1e-9
SAME_CORE = 1e-12
Q = np.array([0.3, -0.7])  # rad


def gravity_of(q) -> np.ndarray:
    """Closed-form g(q) of the notes' Example 3 (N·m)."""
    return planar_2r_closed_form(M1, M2, L1, L2, q, (0.0, 0.0), (0.0, 0.0)).g


class Log(list):
    """The server's log sink: (level, text) pairs."""

    def __call__(self, level: str, text: str) -> None:
        self.append((level, text))

    def containing(self, text: str, level: str | None = None) -> list[str]:
        return [line for lvl, line in self if text in line and (level is None or lvl == level)]


def make_server(urdf: str = URDF, active: bool = True, load: bool = True, **values):
    """A server with the parameter ``values`` (``__`` stands for ``.``) and its log.

    The model is ``urdf`` (the 2R arm) unless the values name a ``robot`` or a
    ``urdf_path``; ``load`` loads it at time 0.
    """
    values = {name.replace("__", "."): value for name, value in values.items()}
    if "robot" not in values and "urdf_path" not in values:
        values.setdefault("robot_description", urdf)
    log = Log()
    server = DynamicsServer(settings_from_values(values), log, active, now=0.0)
    if load:
        assert server.load_initial(0.0), log
    return server, log
