"""URDF builders for the lecture notes' worked examples, plus random chains for property tests.

Every builder returns a URDF XML string. Numbers are written with ``repr`` (17 significant
digits) so that a parser reads back exactly the floats that were passed in.

Conventions (SI units, REP-103: metres, kilograms, radians, seconds; world frame x forward,
y left, z up; gravity ``(0, 0, -g)``):

* The root link is the fixed world/base; every builder names it ``base_link``.
* Joint angles of revolute/continuous joints in rad, prismatic displacements in m.
* Point masses are written as an ``<inertial>`` with the mass at ``<origin xyz=...>`` and an
  all-zero rotational inertia (``ixx = ... = izz = 0``). Pinocchio accepts that (checked with
  pin 4.1: ``rnea``, ``crba`` and ``aba`` are finite and the joint-space inertia stays positive
  definite for the examples below), and the lecture notes' results are exact only for point
  masses.

Next to each example builder there is a ``*_closed_form`` function that evaluates the notes'
printed (or, for Example 2, derived) equation of motion, so the tests compare against the
formula and not against another implementation.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
import math

import numpy as np

#: Standard gravity used by the package's default ``(0, 0, -9.81)`` (m/s^2).
G0 = 9.81

_ZERO_INERTIA = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# Low-level XML pieces
# --------------------------------------------------------------------------------------------


def _f(x: float) -> str:
    """Format a float so that ``float(_f(x)) == x`` exactly."""
    return repr(float(x))


def _vec(v: Iterable[float]) -> str:
    return ' '.join(_f(x) for x in v)


def inertial_xml(
    mass: float,
    com_xyz: Sequence[float] = (0.0, 0.0, 0.0),
    com_rpy: Sequence[float] = (0.0, 0.0, 0.0),
    inertia: Sequence[float] = _ZERO_INERTIA,
) -> str:
    """Return an ``<inertial>`` element.

    :param mass: link mass in kg.
    :param com_xyz: centre of mass in the link frame, m.
    :param com_rpy: orientation (URDF fixed-axis roll, pitch, yaw, rad) of the inertial frame
        in the link frame.
    :param inertia: ``(ixx, ixy, ixz, iyy, iyz, izz)`` in kg m^2, about the centre of mass,
        expressed in the inertial frame.
    :return: XML text, e.g. ``inertial_xml(2.0, (1.0, 0, 0))`` is a 2 kg point mass at x = 1 m.
    """
    ixx, ixy, ixz, iyy, iyz, izz = (float(x) for x in inertia)
    return (
        '<inertial>'
        f'<origin xyz="{_vec(com_xyz)}" rpy="{_vec(com_rpy)}"/>'
        f'<mass value="{_f(mass)}"/>'
        f'<inertia ixx="{_f(ixx)}" ixy="{_f(ixy)}" ixz="{_f(ixz)}" '
        f'iyy="{_f(iyy)}" iyz="{_f(iyz)}" izz="{_f(izz)}"/>'
        '</inertial>'
    )


def link_xml(name: str, inertial: str | None = None) -> str:
    """Return a ``<link>`` element, massless when ``inertial`` is None."""
    return f'<link name="{name}">{inertial or ""}</link>'


def joint_xml(
    name: str,
    joint_type: str,
    parent: str,
    child: str,
    xyz: Sequence[float] = (0.0, 0.0, 0.0),
    rpy: Sequence[float] = (0.0, 0.0, 0.0),
    axis: Sequence[float] | None = (1.0, 0.0, 0.0),
    mimic: tuple[str, float, float] | None = None,
) -> str:
    """Return a ``<joint>`` element.

    :param name: joint name.
    :param joint_type: ``revolute``, ``continuous``, ``prismatic`` or ``fixed``.
    :param parent: parent link name.
    :param child: child link name.
    :param xyz: joint origin (child frame at q = 0) in the parent link frame, m.
    :param rpy: joint origin orientation, URDF fixed-axis roll-pitch-yaw, rad
        (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
    :param axis: joint axis in the joint (= child link) frame; written as given, not
        normalised (URDF readers are expected to normalise). ``None`` omits ``<axis>``.
    :param mimic: ``(leader_joint, multiplier, offset)`` to add a ``<mimic>`` tag.
    :return: XML text.
    """
    parts = [
        f'<joint name="{name}" type="{joint_type}">',
        f'<parent link="{parent}"/>',
        f'<child link="{child}"/>',
        f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>',
    ]
    if joint_type != 'fixed' and axis is not None:
        parts.append(f'<axis xyz="{_vec(axis)}"/>')
    if joint_type in ('revolute', 'prismatic'):
        parts.append('<limit lower="-10.0" upper="10.0" effort="1000.0" velocity="100.0"/>')
    if mimic is not None:
        leader, multiplier, offset = mimic
        parts.append(
            f'<mimic joint="{leader}" multiplier="{_f(multiplier)}" offset="{_f(offset)}"/>')
    parts.append('</joint>')
    return ''.join(parts)


def robot_xml(name: str, elements: Iterable[str]) -> str:
    """Wrap link and joint elements into a ``<robot>`` document."""
    body = '\n  '.join(elements)
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n  {body}\n</robot>\n'


# --------------------------------------------------------------------------------------------
# Example 1: particle on a vertical line
# --------------------------------------------------------------------------------------------


def particle_on_vertical_line(m: float) -> str:
    """Lecture notes Example 1: a particle of mass ``m`` constrained to a vertical line.

    One prismatic joint ``slider`` from ``base_link`` to link ``particle`` with axis world +z;
    the particle is a point mass ``m`` (kg) at the link origin. With x the height (m) and world
    gravity ``(0, 0, -g)`` the equation of motion is (Lagrange: K = m xd^2 / 2, P = m g x)

        f = m xdd + m g        [N]

    e.g. ``m = 2``, ``xdd = 1``, ``g = 9.81``: ``f = 2 + 19.62 = 21.62`` N, independent of x
    and xd. A massless ``tool`` link is attached by a fixed joint at the particle.
    """
    return robot_xml('particle_on_vertical_line', [
        link_xml('base_link'),
        joint_xml('slider', 'prismatic', 'base_link', 'particle', axis=(0.0, 0.0, 1.0)),
        link_xml('particle', inertial_xml(m)),
        joint_xml('tool_joint', 'fixed', 'particle', 'tool'),
        link_xml('tool'),
    ])


def particle_closed_form(m: float, x: float, xd: float, xdd: float, g: float = G0) -> float:
    """Evaluate notes Example 1, ``f = m xdd + m g`` (N); ``x`` and ``xd`` do not appear."""
    del x, xd
    return m * xdd + m * g


# --------------------------------------------------------------------------------------------
# Example 2: 1-DOF bent link
# --------------------------------------------------------------------------------------------


def bent_link_1dof(
    m1: float,
    m2: float,
    l1: float,
    l2: float,
    phi: float,
    split: bool = True,
    origin_xyz: Sequence[float] = (0.0, 0.0, 0.0),
) -> str:
    r"""Lecture notes Example 2: one revolute joint carrying a rigid link bent by a constant phi.

    The notes give no figure, so this is the geometry chosen here (SI units):

    * The joint ``joint1`` (``base_link`` -> first part) has its origin at ``origin_xyz`` with
      ``rpy = (pi/2, 0, 0)`` and ``<axis xyz="0 0 1">``. So the rotation axis z0 is
      horizontal: z0 = world -y, x0 = world +x, y0 = world +z (up). theta is measured in the
      vertical x0-y0 plane from the horizontal x0 axis, positive lifting the link.
    * First part: length l1 along the rotating x1 axis, point mass m1 at its end.
    * Second part: length l2, starting at the end of the first part, bent by the constant
      angle phi (rad) in the plane of rotation (about z1), point mass m2 at its end.

    Lagrange (coordinates in the x0-y0 plane, y0 up, gravity g along -y0):

        p1 = l1 (cos th, sin th),
        p2 = l1 (cos th, sin th) + l2 (cos(th + phi), sin(th + phi)),
        K  = 1/2 [m1 l1^2 + m2 (l1^2 + l2^2 + 2 l1 l2 cos phi)] thd^2 = 1/2 I(phi) thd^2,
        P  = m1 g l1 sin th + m2 g (l1 sin th + l2 sin(th + phi)),
        tau = d/dt dL/dthd - dL/dth
            = I(phi) thdd + (m1 + m2) g l1 cos th + m2 g l2 cos(th + phi)      [N m].

    There is no velocity term (I does not depend on th). This is the 2R chain of Example 3
    with theta2 frozen at phi, which the tests also use as a cross-check.

    :param m1: mass at the end of the first part, kg.
    :param m2: mass at the end of the second part, kg.
    :param l1: length of the first part, m.
    :param l2: length of the second part, m.
    :param phi: constant bend angle, rad.
    :param split: True: the link is two URDF links, ``part1`` (m1) and ``part2`` (m2), joined
        by the fixed joint ``bend`` at ``(l1, 0, 0)`` with ``rpy = (0, 0, phi)`` (exercises
        fixed-joint merging and rpy on a joint origin). False: one link ``link1`` whose
        ``<inertial>`` is the combined body: mass m1 + m2 at the common centre of mass, the
        inertia given in its principal frame (``rpy`` about z along the segment m1 -> m2,
        principal moments ``(0, mu l2^2, mu l2^2)``, ``mu = m1 m2 / (m1 + m2)``), which
        exercises rpy on inertial origins.
    :param origin_xyz: position of the joint in ``base_link``, m; does not change tau.
    :return: URDF XML. A massless ``tool`` link sits at the m2 point mass.
    """
    joint_rpy = (math.pi / 2.0, 0.0, 0.0)
    elements = [link_xml('base_link')]
    if split:
        elements += [
            joint_xml('joint1', 'revolute', 'base_link', 'part1', xyz=origin_xyz,
                      rpy=joint_rpy, axis=(0.0, 0.0, 1.0)),
            link_xml('part1', inertial_xml(m1, (l1, 0.0, 0.0))),
            joint_xml('bend', 'fixed', 'part1', 'part2', xyz=(l1, 0.0, 0.0),
                      rpy=(0.0, 0.0, phi)),
            link_xml('part2', inertial_xml(m2, (l2, 0.0, 0.0))),
            joint_xml('tool_joint', 'fixed', 'part2', 'tool', xyz=(l2, 0.0, 0.0)),
            link_xml('tool'),
        ]
    else:
        p1 = np.array([l1, 0.0, 0.0])
        p2 = p1 + l2 * np.array([math.cos(phi), math.sin(phi), 0.0])
        mass = m1 + m2
        com = (m1 * p1 + m2 * p2) / mass
        mu = m1 * m2 / mass
        # Principal frame: x along p2 - p1 (direction angle phi in the x1-y1 plane).
        inertia = (0.0, 0.0, 0.0, mu * l2 ** 2, 0.0, mu * l2 ** 2)
        elements += [
            joint_xml('joint1', 'revolute', 'base_link', 'link1', xyz=origin_xyz,
                      rpy=joint_rpy, axis=(0.0, 0.0, 1.0)),
            link_xml('link1', inertial_xml(mass, com, (0.0, 0.0, phi), inertia)),
            joint_xml('tool_joint', 'fixed', 'link1', 'tool', xyz=p2),
            link_xml('tool'),
        ]
    return robot_xml('bent_link_1dof', elements)


def bent_link_closed_form(
    m1: float, m2: float, l1: float, l2: float, phi: float,
    theta: float, thetad: float, thetadd: float, g: float = G0,
) -> dict[str, float]:
    """Evaluate the bent-link equation of motion derived in :func:`bent_link_1dof`.

    :return: dict with ``M`` (kg m^2), ``c`` (always 0), ``g`` and ``tau`` (N m). E.g.
        ``m1 = m2 = 1``, ``l1 = l2 = 1``, ``phi = pi/2``, ``theta = 0``, ``thetadd = 1``:
        ``M = 3``, ``g = 2 * 9.81 + 9.81 * cos(pi/2) = 19.62``, ``tau = 22.62``.
    """
    del thetad
    inertia = m1 * l1 ** 2 + m2 * (l1 ** 2 + l2 ** 2 + 2.0 * l1 * l2 * math.cos(phi))
    grav = (m1 + m2) * g * l1 * math.cos(theta) + m2 * g * l2 * math.cos(theta + phi)
    return {'M': inertia, 'c': 0.0, 'g': grav, 'tau': inertia * thetadd + grav}


# --------------------------------------------------------------------------------------------
# Example 3: planar 2R with point masses
# --------------------------------------------------------------------------------------------


def planar_2r_point_masses(m1: float, m2: float, L1: float, L2: float) -> str:  # noqa: N803
    """Lecture notes Example 3: planar 2R open chain, point masses at the link ends, gravity.

    Geometry (chosen so that the package's default world gravity ``(0, 0, -9.81)`` applies):
    the chain moves in the vertical world x-z plane. Both joints (``joint1``, ``joint2``) have
    ``<axis xyz="0 -1 0">`` (world -y), links extend along their local +x axis. A positive
    rotation about -y turns +x towards +z, so theta1 is the angle of link 1 above the
    horizontal and theta2 the relative angle of link 2, exactly as in the notes:

        height of m1 = L1 sin th1,   height of m2 = L1 sin th1 + L2 sin(th1 + th2),

    which gives the notes' gravity term with ``+cos``:

        g(th) = [(m1 + m2) L1 g cos th1 + m2 g L2 cos(th1 + th2),  m2 g L2 cos(th1 + th2)].

    Links: ``base_link`` -> ``joint1`` (origin 0) -> ``link1`` (point mass m1 at
    ``(L1, 0, 0)``) -> ``joint2`` (origin ``(L1, 0, 0)``) -> ``link2`` (point mass m2 at
    ``(L2, 0, 0)``) -> fixed ``tool_joint`` at ``(L2, 0, 0)`` -> massless ``tool``.

    :param m1: kg. :param m2: kg. :param L1: m. :param L2: m.
    :return: URDF XML.
    """
    axis = (0.0, -1.0, 0.0)
    return robot_xml('planar_2r_point_masses', [
        link_xml('base_link'),
        joint_xml('joint1', 'revolute', 'base_link', 'link1', axis=axis),
        link_xml('link1', inertial_xml(m1, (L1, 0.0, 0.0))),
        joint_xml('joint2', 'revolute', 'link1', 'link2', xyz=(L1, 0.0, 0.0), axis=axis),
        link_xml('link2', inertial_xml(m2, (L2, 0.0, 0.0))),
        joint_xml('tool_joint', 'fixed', 'link2', 'tool', xyz=(L2, 0.0, 0.0)),
        link_xml('tool'),
    ])


@dataclass(frozen=True)
class Planar2R:
    """The notes' Example 3 terms at one state: ``tau = M thdd + c + g`` (SI units)."""

    M: np.ndarray  # noqa: N815  (2, 2) kg m^2
    c: np.ndarray  # (2,) N m
    g: np.ndarray  # (2,) N m
    tau: np.ndarray  # (2,) N m, computed from the notes' printed tau1, tau2 expressions


def planar_2r_closed_form(
    m1: float, m2: float, L1: float, L2: float,  # noqa: N803
    q: Sequence[float], qd: Sequence[float], qdd: Sequence[float], g: float = G0,
) -> Planar2R:
    """Evaluate the notes' printed Example 3 formulas.

    ``tau`` is typed in term by term from the notes' tau1/tau2 expressions, independently of
    ``M``, ``c`` and ``g`` (so a typo in one is caught by the other). E.g. ``m1 = m2 = 1``,
    ``L1 = L2 = 1``, all-zero state except ``th2 = 0``: ``M = [[5, 2], [2, 1]]``,
    ``g = [2 * 9.81 + 9.81, 9.81] = [29.43, 9.81]``.
    """
    t1, t2 = q
    t1d, t2d = qd
    t1dd, t2dd = qdd
    c2, s2 = math.cos(t2), math.sin(t2)
    c1, c12 = math.cos(t1), math.cos(t1 + t2)
    mass = np.array([
        [m1 * L1 ** 2 + m2 * (L1 ** 2 + 2 * L1 * L2 * c2 + L2 ** 2),
         m2 * (L1 * L2 * c2 + L2 ** 2)],
        [m2 * (L1 * L2 * c2 + L2 ** 2), m2 * L2 ** 2],
    ])
    cor = np.array([
        -m2 * L1 * L2 * s2 * (2 * t1d * t2d + t2d ** 2),
        m2 * L1 * L2 * t1d ** 2 * s2,
    ])
    grav = np.array([
        (m1 + m2) * L1 * g * c1 + m2 * g * L2 * c12,
        m2 * g * L2 * c12,
    ])
    tau1 = ((m1 * L1 ** 2 + m2 * (L1 ** 2 + 2 * L1 * L2 * c2 + L2 ** 2)) * t1dd
            + m2 * (L1 * L2 * c2 + L2 ** 2) * t2dd
            - m2 * L1 * L2 * s2 * (2 * t1d * t2d + t2d ** 2)
            + (m1 + m2) * L1 * g * c1 + m2 * g * L2 * c12)
    tau2 = (m2 * (L1 * L2 * c2 + L2 ** 2) * t1dd + m2 * L2 ** 2 * t2dd
            + m2 * L1 * L2 * t1d ** 2 * s2
            + m2 * g * L2 * c12)
    return Planar2R(M=mass, c=cor, g=grav, tau=np.array([tau1, tau2]))


# --------------------------------------------------------------------------------------------
# Random chains for property tests
# --------------------------------------------------------------------------------------------


def singular_chain() -> str:
    """Two revolute joints; l1 has no <inertial>, l2 is a point mass on j2's own axis.

    j2 moves a mass but no inertia about its axis: M(q) = diag(m·0.5², 0), FD undefined.
    (A chain without any mass is refused when it is loaded.)
    """
    return robot_xml("singular", [
        link_xml("base_link"),
        joint_xml("j1", "revolute", "base_link", "l1", axis=(0.0, 0.0, 1.0)),
        link_xml("l1"),
        joint_xml("j2", "revolute", "l1", "l2", xyz=(0.5, 0.0, 0.0), axis=(0.0, 1.0, 0.0)),
        link_xml("l2", inertial_xml(1.0)),
    ])


def random_inertia(rng: np.random.Generator, scale: float = 0.05) -> tuple[float, ...]:
    """Random physically consistent rotational inertia ``(ixx, ixy, ixz, iyy, iyz, izz)``.

    Built as ``I = tr(S) 1 - S`` from a random positive definite second moment ``S = L L^T``,
    so the principal moments satisfy the triangle inequality. Units kg m^2.
    """
    lower = np.tril(rng.normal(size=(3, 3)))
    lower[np.diag_indices(3)] = np.abs(lower[np.diag_indices(3)]) + 0.2
    second = scale * lower @ lower.T
    inertia = np.trace(second) * np.eye(3) - second
    return (inertia[0, 0], inertia[0, 1], inertia[0, 2],
            inertia[1, 1], inertia[1, 2], inertia[2, 2])


def serial_chain(
    rng: np.random.Generator,
    joint_types: Sequence[str] = ('revolute', 'continuous', 'prismatic'),
    unit_axes: bool = False,
    fixed_joints: bool = True,
    branch: bool = False,
    shuffle_names: bool = False,
    mimic: bool = False,
) -> str:
    """Random open chain with arbitrary geometry for property tests.

    Each movable joint i (type ``joint_types[i]``) gets a random origin ``xyz`` in
    [-0.4, 0.4]^3 m and ``rpy`` in [-pi, pi]^3 rad, and a random axis (normalised unless
    ``unit_axes`` is False, in which case it is scaled by a factor in [0.3, 3] to check that
    readers normalise it). Every child link gets a random mass in [0.5, 3] kg, a centre of mass
    in [-0.3, 0.3]^3 m, a random inertial ``rpy`` and a random full inertia tensor. The root
    ``base_link`` also gets a mass, which must not matter for a fixed base.

    :param rng: numpy random generator (the URDF is a pure function of its state).
    :param joint_types: one entry per movable joint along the main chain.
    :param unit_axes: write unit axes.
    :param fixed_joints: insert a fixed joint (with a massive child link) after the first
        movable joint, and end the chain with a fixed ``tool_joint`` to a massless ``tool``.
    :param branch: add a second branch (a revolute joint and a link) hanging off the first
        movable link, so the model is a tree.
    :param shuffle_names: name joints so that alphabetical order differs from file order.
    :param mimic: the second movable joint gets ``<mimic>`` of the first, with a random
        multiplier in [-2, -0.5] u [0.5, 2] and offset in [-0.5, 0.5] (rad or m).
    :return: URDF XML; the links are ``base_link``, ``link1`` ... ``linkN`` (+ ``fixed1``,
        ``branch_link``, ``tool``).
    """
    n = len(joint_types)
    labels = [f'{k:02d}' for k in range(n + 1)]
    if shuffle_names:
        labels = [str(x) for x in rng.permutation(labels)]

    def rand_axis() -> np.ndarray:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        scale = rng.uniform(0.3, 3.0)  # always drawn: same geometry whatever ``unit_axes``
        return axis if unit_axes else scale * axis

    def rand_link(name: str) -> str:
        return link_xml(name, inertial_xml(
            rng.uniform(0.5, 3.0), rng.uniform(-0.3, 0.3, 3),
            rng.uniform(-math.pi, math.pi, 3), random_inertia(rng)))

    elements = [rand_link('base_link')]
    parent = 'base_link'
    mimic_tag = None
    if mimic:
        if n < 2:
            raise ValueError('mimic needs at least two movable joints')
        multiplier = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0)
        mimic_tag = (f'joint_{labels[0]}', float(multiplier), float(rng.uniform(-0.5, 0.5)))
    for i, jtype in enumerate(joint_types):
        child = f'link{i + 1}'
        elements.append(joint_xml(
            f'joint_{labels[i]}', jtype, parent, child,
            xyz=rng.uniform(-0.4, 0.4, 3), rpy=rng.uniform(-math.pi, math.pi, 3),
            axis=rand_axis(), mimic=mimic_tag if i == 1 else None))
        elements.append(rand_link(child))
        parent = child
        if i == 0 and fixed_joints:
            # Named to sort after ``joint_*``: with ``branch`` the branch joint comes first
            # in urdfdom/pinocchio order although it is last in the file.
            elements.append(joint_xml(
                'link1_fixed_joint', 'fixed', parent, 'fixed1',
                xyz=rng.uniform(-0.4, 0.4, 3), rpy=rng.uniform(-math.pi, math.pi, 3)))
            elements.append(rand_link('fixed1'))
            parent = 'fixed1'
    if branch:
        elements.append(joint_xml(
            f'joint_{labels[n]}', 'revolute', 'link1', 'branch_link',
            xyz=rng.uniform(-0.4, 0.4, 3), rpy=rng.uniform(-math.pi, math.pi, 3),
            axis=rand_axis()))
        elements.append(rand_link('branch_link'))
    if fixed_joints:
        elements.append(joint_xml(
            'tool_joint', 'fixed', parent, 'tool',
            xyz=rng.uniform(-0.4, 0.4, 3), rpy=rng.uniform(-math.pi, math.pi, 3)))
        elements.append(link_xml('tool'))
    return robot_xml('random_chain', elements)


def attach_payload(urdf_xml: str, parent_link: str, mass: float, com: Sequence[float],
                   inertia: Sequence[float], name: str = 'payload') -> str:
    """Return ``urdf_xml`` with a rigid payload welded to ``parent_link``.

    The payload is a new link ``name`` on a fixed joint at the parent link's origin (same
    axes), so ``com`` (m) is the centre of mass in ``parent_link``'s frame and ``inertia``
    ``(ixx, ixy, ixz, iyy, iyz, izz)`` (kg m^2) is about the centre of mass in those axes:
    the package's ``Payload(mass, com, inertia, frame=parent_link)`` written into the URDF.
    """
    import xml.etree.ElementTree as ET  # noqa: N817

    root = ET.fromstring(urdf_xml)
    if parent_link not in {link.get('name') for link in root.findall('link')}:
        raise ValueError(f'no link {parent_link!r} in the URDF')
    root.append(ET.fromstring(link_xml(name, inertial_xml(mass, com, (0.0, 0.0, 0.0),
                                                          inertia))))
    root.append(ET.fromstring(joint_xml(f'{name}_joint', 'fixed', parent_link, name)))
    return ET.tostring(root, encoding='unicode')
