"""Tiny URDF models for the worked examples in the docstrings (pure Python, no Pinocchio).

:func:`planar_2r_urdf` is the lecture notes' Example 3: a planar 2R open chain with point masses
at the link ends, moving in the vertical world x-z plane under gravity ``(0, 0, −9.81)`` m/s².
Both joints turn about world −y, so ``θ1`` is the angle of link 1 above the horizontal and
``θ2`` the angle of link 2 relative to link 1; the notes' closed form then holds as printed::

    M(θ) = [[m1 L1² + m2 (L1² + 2 L1 L2 cos θ2 + L2²),  m2 (L1 L2 cos θ2 + L2²)],
            [m2 (L1 L2 cos θ2 + L2²),                     m2 L2²                ]]
    c(θ, θ̇) = [−m2 L1 L2 sin θ2 (2 θ̇1 θ̇2 + θ̇2²),  m2 L1 L2 θ̇1² sin θ2]
    g(θ) = [(m1 + m2) L1 g cos θ1 + m2 g L2 cos(θ1 + θ2),  m2 g L2 cos(θ1 + θ2)]

With the defaults (1 kg, 1 m) at ``θ = 0`` (arm horizontal): ``M = [[5, 2], [2, 1]]`` kg·m² and
``g = [29.43, 9.81]`` N·m.

>>> urdf = planar_2r_urdf()
>>> urdf.count("<joint "), 'name="tool"' in urdf
(3, True)
"""

from __future__ import annotations


def planar_2r_urdf(m1: float = 1.0, m2: float = 1.0, l1: float = 1.0, l2: float = 1.0) -> str:
    """URDF of the planar 2R arm with point masses ``m1``, ``m2`` (kg) at the link ends.

    Links: ``base_link`` → ``joint1`` (at the origin) → ``link1`` (``m1`` at ``(l1, 0, 0)``) →
    ``joint2`` (at ``(l1, 0, 0)``) → ``link2`` (``m2`` at ``(l2, 0, 0)``) → fixed ``tool_joint``
    → massless ``tool`` frame at the tip. Joint limits: ±3 rad, 5 rad/s, 100 N·m.

    :param m1: mass of link 1, kg. :param m2: mass of link 2, kg.
    :param l1: length of link 1, m. :param l2: length of link 2, m.
    :return: URDF XML text.
    """
    limit = '<limit lower="-3.0" upper="3.0" effort="100.0" velocity="5.0"/>'

    def point_mass(mass: float, x: float) -> str:
        return (f'<inertial><origin xyz="{x!r} 0 0"/><mass value="{mass!r}"/>'
                '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>')

    return f"""<?xml version="1.0"?>
<robot name="planar_2r">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0"/><axis xyz="0 -1 0"/>{limit}
  </joint>
  <link name="link1">{point_mass(float(m1), float(l1))}</link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="{float(l1)!r} 0 0"/><axis xyz="0 -1 0"/>{limit}
  </joint>
  <link name="link2">{point_mass(float(m2), float(l2))}</link>
  <joint name="tool_joint" type="fixed">
    <parent link="link2"/><child link="tool"/><origin xyz="{float(l2)!r} 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
"""
