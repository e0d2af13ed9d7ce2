r"""Independent reference ("oracle") inverse dynamics, straight from the lecture notes.

numpy and :mod:`xml.etree` only -- no pinocchio, no package code -- so the package's
pinocchio-based dynamics core can be checked against it.

Notation (lecture notes, "Twist-Wrench Formulation" and "Dynamics of an Open Chain
Manipulator"):

* twist ``V = (omega, v)`` and wrench ``F = (m, f)``: **angular/moment first**. (The package and
  pinocchio put the linear part first; the public API of this module takes the tip wrench as
  ``[fx, fy, fz, mx, my, mz]`` like the package and reorders internally.)
* ``[ad_V] = [[[omega], 0], [[v], [omega]]]``,
  ``[Ad_T] = [[R, 0], [[p] R, R]]`` for ``T = (R, p)``.
* ``G_i``: spatial inertia of link i about the origin of link frame {i}; from the inertia at the
  centre of mass, ``G_i = [Ad_{T_ci}]^T G_c [Ad_{T_ci}]`` (notes: "Dynamics in Other Frames",
  the generalisation of Steiner's theorem).
* ``A_i``: screw axis of joint i in {i}. URDF puts the joint frame at the child link frame, so
  ``A_i = (a, 0)`` for a revolute/continuous joint and ``(0, a)`` for a prismatic one, with
  ``a`` the normalised ``<axis>``; ``M_{i-1,i}`` is the joint ``<origin>``.

Recursive Newton-Euler (notes, "Recursive Newton-Euler Inverse Dynamics Algorithm"):

* ``V_0 = 0``, ``Vd_0 = (0, -g)`` (gravity as a fictitious base acceleration).
* forward, i = 1..n::

      T_{i,i-1} = exp(-[A_i] theta_i) M_{i,i-1}
      V_i  = [Ad_{T_{i,i-1}}] V_{i-1} + A_i thetad_i
      Vd_i = [Ad_{T_{i,i-1}}] Vd_{i-1} + [ad_{V_i}] A_i thetad_i + A_i thetadd_i

* backward, i = n..1::

      F_i   = sum_children [Ad_{T_{c,i}}]^T F_c + G_i Vd_i - [ad_{V_i}]^T G_i V_i
      tau_i = F_i^T A_i

  ``F_tip`` (the wrench the end-effector applies **to** the environment, expressed in the tip
  link frame at its origin) enters as ``F_{n+1}``, so ``tau += J_tip^T F_tip``.

The URDF is a tree, not only a chain: "children" above are all links whose joint's parent is
link i. Fixed joints are kept as zero-DoF bodies (``A = 0``, ``T`` constant) rather than merged;
that is equivalent to merging their inertia with ``[Ad]^T G [Ad]`` and keeps every link frame
available for tip wrenches.

Joint order (:attr:`ReferenceRobot.joint_names`): depth-first from the root, the child joints of
a link sorted by joint name. This is what pinocchio's URDF parser produces (urdfdom keeps joints
in a ``std::map`` keyed by name; checked with pin 4.1: a file listing joint ``zz`` before ``aa``
under the same parent gives ``aa`` first). ``order="file"`` uses the file order instead.

``<mimic>``: by default ignored (the follower is an independent coordinate, like pinocchio's
``buildModel(..., mimic=False)``). With ``mimic=True`` the follower is removed from the
coordinates, ``theta_f = multiplier * theta_leader + offset``, and by virtual work its joint
torque is added to the leader's: ``tau_leader += multiplier * F_f^T A_f``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
import math
import xml.etree.ElementTree as ET  # noqa: N817

import numpy as np

_MOVABLE = ('revolute', 'continuous', 'prismatic')


# --------------------------------------------------------------------------------------------
# SE(3) helpers in the notes' notation
# --------------------------------------------------------------------------------------------


def skew(w: Sequence[float]) -> np.ndarray:
    """Return ``[w]``, the 3x3 skew-symmetric matrix with ``[w] x = w x x``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    E.g. ``rpy_matrix((pi/2, 0, 0))`` maps z to -y and y to z.
    """
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def make_transform(rot: np.ndarray, pos: Sequence[float]) -> np.ndarray:
    """Return the 4x4 homogeneous transform ``T = (R, p)``."""
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


def inverse_transform(t: np.ndarray) -> np.ndarray:
    """Return ``T^-1 = (R^T, -R^T p)``."""
    rot, pos = t[:3, :3], t[:3, 3]
    return make_transform(rot.T, -rot.T @ pos)


def adjoint(t: np.ndarray) -> np.ndarray:
    """``[Ad_T] = [[R, 0], [[p] R, R]]`` (maps twists (omega, v) from the child to the parent)."""
    rot, pos = t[:3, :3], t[:3, 3]
    ad = np.zeros((6, 6))
    ad[:3, :3] = rot
    ad[3:, 3:] = rot
    ad[3:, :3] = skew(pos) @ rot
    return ad


def ad_matrix(twist: np.ndarray) -> np.ndarray:
    """``[ad_V] = [[[omega], 0], [[v], [omega]]]`` for ``V = (omega, v)`` (Lie bracket)."""
    ad = np.zeros((6, 6))
    ad[:3, :3] = skew(twist[:3])
    ad[3:, 3:] = skew(twist[:3])
    ad[3:, :3] = skew(twist[3:])
    return ad


def screw_exp(screw: np.ndarray, theta: float) -> np.ndarray:
    """Matrix exponential ``exp([S] theta)`` of a screw ``S = (omega, v)``.

    ``omega`` is unit (revolute) or zero (prismatic):
    ``R = I + sin(th)[w] + (1 - cos(th))[w]^2``,
    ``p = (I th + (1 - cos th)[w] + (th - sin th)[w]^2) v``; for ``omega = 0``: ``p = v th``.
    """
    omega, v = screw[:3], screw[3:]
    if not np.any(omega):
        return make_transform(np.eye(3), v * theta)
    w = skew(omega)
    s, c = math.sin(theta), math.cos(theta)
    rot = np.eye(3) + s * w + (1.0 - c) * (w @ w)
    pos = (np.eye(3) * theta + (1.0 - c) * w + (theta - s) * (w @ w)) @ v
    return make_transform(rot, pos)


def spatial_inertia(
    mass: float, com_xyz: Sequence[float], com_rpy: Sequence[float], inertia: np.ndarray,
) -> np.ndarray:
    """Spatial inertia about the link frame origin, in the link frame.

    ``G_c = [[I_c, 0], [0, m 1]]`` in the inertial frame {c}; ``T_ic`` = inertial origin;
    ``G_i = [Ad_{T_ci}]^T G_c [Ad_{T_ci}]`` with ``T_ci = T_ic^-1`` (notes, "Dynamics in Other
    Frames"). For ``com_rpy = 0`` this is Steiner: the top-left block is
    ``I_c + m [p]^T [p]``.

    :param mass: kg. :param com_xyz: m, in the link frame. :param com_rpy: rad.
    :param inertia: 3x3 about the centre of mass in {c}, kg m^2.
    :return: 6x6 in the (omega, v) ordering.
    """
    g_c = np.zeros((6, 6))
    g_c[:3, :3] = inertia
    g_c[3:, 3:] = mass * np.eye(3)
    ad_ci = adjoint(inverse_transform(make_transform(rpy_matrix(com_rpy), com_xyz)))
    return ad_ci.T @ g_c @ ad_ci


# --------------------------------------------------------------------------------------------
# URDF parsing
# --------------------------------------------------------------------------------------------


def _floats(text: str | None, n: int, default: float = 0.0) -> np.ndarray:
    if text is None:
        return np.full(n, default)
    vals = [float(x) for x in text.split()]
    if len(vals) != n:
        raise ValueError(f'expected {n} numbers, got {text!r}')
    return np.array(vals)


def _origin(elem: ET.Element | None) -> tuple[np.ndarray, np.ndarray]:
    if elem is None:
        return np.zeros(3), np.zeros(3)
    return _floats(elem.get('xyz'), 3), _floats(elem.get('rpy'), 3)


@dataclass
class _Body:
    """One URDF link and the joint that connects it to its parent."""

    link: str
    parent: int  # index of the parent body, -1 for the root
    joint: str | None
    joint_type: str  # 'root', 'fixed', 'revolute', 'continuous', 'prismatic'
    m_parent_child: np.ndarray  # M_{i-1,i}: joint origin (child frame at theta = 0)
    screw: np.ndarray  # A_i in {i}; zero for fixed joints
    spatial_inertia: np.ndarray  # G_i about the origin of {i}
    mass: float
    com: np.ndarray  # centre of mass in {i}
    coord: int | None = None  # index into q for independent coordinates
    mimic: tuple[int, float, float] | None = None  # (leader coord, multiplier, offset)
    damping: float = 0.0  # URDF <dynamics damping>: viscous, N m s/rad (N s/m)
    friction: float = 0.0  # URDF <dynamics friction>: Coulomb, N m (N)


class ReferenceRobot:
    """Fixed-base open-chain/tree robot parsed from a URDF, dynamics by the notes' RNEA.

    Build with :meth:`from_urdf`. All vectors use :attr:`joint_names` order; angles in rad,
    prismatic displacements in m, torques in N m, forces in N.
    """

    def __init__(self, bodies: list[_Body], joint_names: list[str]) -> None:
        """Store parsed bodies (topologically sorted, root first); use :meth:`from_urdf`."""
        self._bodies = bodies
        self._index = {b.link: k for k, b in enumerate(bodies)}
        self.joint_names: list[str] = joint_names
        self.link_names: list[str] = [b.link for b in bodies]
        #: ``{joint name: child link}`` for every joint (fixed, locked and mimic included); the
        #: URDF joint frame is the child link frame.
        self.joint_child: dict[str, str] = {b.joint: b.link for b in bodies if b.joint}

    @property
    def dof(self) -> int:
        """Number of independent joint coordinates."""
        return len(self.joint_names)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_urdf(
        cls,
        xml_string: str,
        mimic: bool = False,
        locked_joints: Mapping[str, float] | None = None,
        order: str = 'urdfdom',
    ) -> ReferenceRobot:
        """Parse a URDF document.

        :param xml_string: URDF XML text.
        :param mimic: honour ``<mimic>`` tags (see module docstring); default ignore them.
        :param locked_joints: ``{joint_name: position}``; these joints become fixed at the
            given position (rad or m) and leave the coordinates.
        :param order: ``'urdfdom'`` (default; child joints of a link sorted by name, as
            pinocchio) or ``'file'`` (document order).
        :return: the robot. E.g. for ``urdf_factory.planar_2r_point_masses(1, 1, 1, 1)``
            ``joint_names == ['joint1', 'joint2']``.
        :raises ValueError: on a malformed tree or unsupported joint type.
        """
        locked = dict(locked_joints or {})
        root_elem = ET.fromstring(xml_string)
        if root_elem.tag != 'robot':
            raise ValueError('not a URDF: root element is not <robot>')
        links = {}
        for link in root_elem.findall('link'):
            name = link.get('name')
            if name in links:
                raise ValueError(f'duplicate link {name!r}')
            links[name] = link
        joints = {}
        children: dict[str, list[ET.Element]] = {name: [] for name in links}
        child_links = set()
        for joint in root_elem.findall('joint'):
            name = joint.get('name')
            if name in joints:
                raise ValueError(f'duplicate joint {name!r}')
            parent = joint.find('parent').get('link')
            child = joint.find('child').get('link')
            if parent not in links or child not in links:
                raise ValueError(f'joint {name!r} refers to an unknown link')
            if child in child_links:
                raise ValueError(f'link {child!r} has two parent joints')
            child_links.add(child)
            joints[name] = joint
            children[parent].append(joint)
        roots = [name for name in links if name not in child_links]
        if len(roots) != 1:
            raise ValueError(f'expected exactly one root link, got {roots}')
        unknown = set(locked) - set(joints)
        if unknown:
            raise ValueError(f'locked joints not in the URDF: {sorted(unknown)}')
        if order == 'urdfdom':
            for lst in children.values():
                lst.sort(key=lambda j: j.get('name'))
        elif order != 'file':
            raise ValueError(f'unknown order {order!r}')

        bodies: list[_Body] = []
        # Depth-first traversal; explicit stack holding (joint element, parent body index).
        bodies.append(cls._make_body(links[roots[0]], None, -1, locked))
        stack = [(j, 0) for j in reversed(children[roots[0]])]
        while stack:
            joint, parent_idx = stack.pop()
            child = joint.find('child').get('link')
            bodies.append(cls._make_body(links[child], joint, parent_idx, locked))
            stack.extend((j, len(bodies) - 1) for j in reversed(children[child]))

        # Coordinates: independent movable joints, in traversal order.
        mimic_of = {}
        if mimic:
            for b in bodies:
                if b.joint_type in _MOVABLE:
                    tag = joints[b.joint].find('mimic')
                    if tag is not None:
                        mimic_of[b.joint] = (tag.get('joint'), float(tag.get('multiplier', 1.0)),
                                             float(tag.get('offset', 0.0)))
        joint_names = [b.joint for b in bodies
                       if b.joint_type in _MOVABLE and b.joint not in mimic_of]
        for b in bodies:
            if b.joint in mimic_of:
                leader, mult, off = mimic_of[b.joint]
                if leader in locked:  # follower is locked too
                    cls._lock(b, mult * locked[leader] + off)
                elif leader not in joint_names:
                    raise ValueError(f'{b.joint!r} mimics {leader!r}, not an independent joint')
                else:
                    b.mimic = (joint_names.index(leader), mult, off)
            elif b.joint_type in _MOVABLE:
                b.coord = joint_names.index(b.joint)
        return cls(bodies, joint_names)

    @staticmethod
    def _lock(body: _Body, position: float) -> None:
        body.m_parent_child = body.m_parent_child @ screw_exp(body.screw, position)
        body.screw = np.zeros(6)
        body.joint_type = 'fixed'

    @classmethod
    def _make_body(cls, link: ET.Element, joint: ET.Element | None, parent: int,
                   locked: Mapping[str, float]) -> _Body:
        inertial = link.find('inertial')
        if inertial is None:
            mass, com, rpy, inertia = 0.0, np.zeros(3), np.zeros(3), np.zeros((3, 3))
        else:
            com, rpy = _origin(inertial.find('origin'))
            mass_elem = inertial.find('mass')
            mass = float(mass_elem.get('value', 0.0)) if mass_elem is not None else 0.0
            ie = inertial.find('inertia')
            get = (lambda k: float(ie.get(k, 0.0))) if ie is not None else (lambda k: 0.0)
            inertia = np.array([
                [get('ixx'), get('ixy'), get('ixz')],
                [get('ixy'), get('iyy'), get('iyz')],
                [get('ixz'), get('iyz'), get('izz')],
            ])
        g_i = spatial_inertia(mass, com, rpy, inertia)
        com_link = com  # the inertial origin is the centre of mass, in the link frame
        if joint is None:
            return _Body(link.get('name'), -1, None, 'root', np.eye(4), np.zeros(6), g_i, mass,
                         com_link)
        jtype = joint.get('type')
        xyz, jrpy = _origin(joint.find('origin'))
        m_pc = make_transform(rpy_matrix(jrpy), xyz)
        screw = np.zeros(6)
        if jtype in _MOVABLE:
            axis_elem = joint.find('axis')
            axis_text = axis_elem.get('xyz') if axis_elem is not None else None
            axis = _floats(axis_text, 3) if axis_text is not None else np.array([1.0, 0.0, 0.0])
            norm = np.linalg.norm(axis)
            if norm == 0.0:
                raise ValueError(f'joint {joint.get("name")!r} has a zero axis')
            axis = axis / norm
            if jtype == 'prismatic':
                screw[3:] = axis
            else:
                screw[:3] = axis
        elif jtype != 'fixed':
            raise ValueError(f'unsupported joint type {jtype!r} ({joint.get("name")!r})')
        body = _Body(link.get('name'), parent, joint.get('name'), jtype, m_pc, screw, g_i, mass,
                     com_link)
        dynamics = joint.find('dynamics')
        if dynamics is not None and jtype in _MOVABLE:
            body.damping = float(dynamics.get('damping', 0.0))
            body.friction = float(dynamics.get('friction', 0.0))
        if body.joint in locked:
            if jtype not in _MOVABLE:
                raise ValueError(f'cannot lock fixed joint {body.joint!r}')
            cls._lock(body, float(locked[body.joint]))
        return body

    # ------------------------------------------------------------------ kinematics

    def _check(self, x: Sequence[float] | None, name: str) -> np.ndarray:
        if x is None:
            return np.zeros(self.dof)
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.shape != (self.dof,):
            raise ValueError(f'{name} must have {self.dof} entries, got {arr.shape}')
        return arr

    def _joint_values(self, body: _Body, q: np.ndarray, qd: np.ndarray,
                      qdd: np.ndarray) -> tuple[float, float, float]:
        if body.coord is not None:
            k = body.coord
            return q[k], qd[k], qdd[k]
        if body.mimic is not None:
            k, mult, off = body.mimic
            return mult * q[k] + off, mult * qd[k], mult * qdd[k]
        return 0.0, 0.0, 0.0

    def _forward(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                 gravity: Sequence[float], root_twist: Sequence[float] | None = None,
                 root_acceleration: Sequence[float] | None = None) -> tuple[list, list, list]:
        """Forward iterations: ``T_{i,i-1}``, ``V_i``, ``Vd_i`` for every body.

        ``V_0 = root_twist`` (0 if None) and ``Vd_0 = root_acceleration + (0, -g)``.
        """
        n = len(self._bodies)
        t_ip: list[np.ndarray] = [np.eye(4)] * n
        twists: list[np.ndarray] = [np.zeros(6)] * n
        accels: list[np.ndarray] = [np.zeros(6)] * n
        if root_twist is not None:
            twists[0] = np.asarray(root_twist, dtype=float).reshape(6)
        accels[0] = np.concatenate([np.zeros(3), -np.asarray(gravity, dtype=float)])
        if root_acceleration is not None:
            accels[0] = accels[0] + np.asarray(root_acceleration, dtype=float).reshape(6)
        for i in range(1, n):
            b = self._bodies[i]
            th, thd, thdd = self._joint_values(b, q, qd, qdd)
            # T_{i,i-1} = exp(-[A_i] theta_i) M_{i,i-1}
            t_ip[i] = screw_exp(b.screw, -th) @ inverse_transform(b.m_parent_child)
            ad_t = adjoint(t_ip[i])
            twists[i] = ad_t @ twists[b.parent] + b.screw * thd
            accels[i] = (ad_t @ accels[b.parent] + ad_matrix(twists[i]) @ b.screw * thd
                         + b.screw * thdd)
        return t_ip, twists, accels

    def link_poses(self, q: Sequence[float]) -> dict[str, np.ndarray]:
        """Forward kinematics: ``{link: T_{0,i}}`` (4x4, root frame {0})."""
        q = self._check(q, 'q')
        t_ip, _, _ = self._forward(q, np.zeros(self.dof), np.zeros(self.dof), np.zeros(3))
        poses = [np.eye(4)] * len(self._bodies)
        for i in range(1, len(self._bodies)):
            poses[i] = poses[self._bodies[i].parent] @ inverse_transform(t_ip[i])
        return {b.link: poses[i] for i, b in enumerate(self._bodies)}

    # ------------------------------------------------------------------ dynamics

    def inverse_dynamics(
        self,
        q: Sequence[float],
        qd: Sequence[float],
        qdd: Sequence[float],
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
        tip_wrench: Sequence[float] | None = None,
        tip_frame: str | None = None,
        root_twist: Sequence[float] | None = None,
        root_acceleration: Sequence[float] | None = None,
    ) -> np.ndarray:
        """Joint torques/forces ``tau = M(q) qdd + c(q, qd) + g(q) + J_tip^T F_tip``.

        A moving root (the robot on a moving base): ``root_twist = V_0 = (omega, v)`` and
        ``root_acceleration = dV_0/dt`` (notes' order, angular first, both in the root frame
        {0}; the linear part of ``dV_0/dt`` is the derivative of the body-frame ``v``, i.e. the
        origin's classical acceleration minus ``omega x v``). Gravity is then added as
        ``Vd_0 += (0, -g)`` as for a fixed root. Default: a fixed root (both zero).

        :param q: joint coordinates (rad / m), :attr:`joint_names` order.
        :param qd: joint velocities (rad/s, m/s).
        :param qdd: joint accelerations (rad/s^2, m/s^2).
        :param gravity: gravity vector in the root frame, m/s^2.
        :param tip_wrench: ``[fx, fy, fz, mx, my, mz]`` (N, N m) that link ``tip_frame``
            applies **to** the environment, expressed in that link's frame, at its origin.
        :param tip_frame: link name for ``tip_wrench``.
        :return: ``tau`` (N m / N), shape ``(dof,)``. E.g. for the notes' Example 1 with
            ``m = 2``: ``inverse_dynamics([0.3], [0], [1.0]) == [2 * 1 + 2 * 9.81]``.
        """
        q, qd, qdd = self._check(q, 'q'), self._check(qd, 'qd'), self._check(qdd, 'qdd')
        t_ip, twists, accels = self._forward(q, qd, qdd, gravity, root_twist, root_acceleration)
        n = len(self._bodies)
        wrenches = [np.zeros(6) for _ in range(n)]
        if tip_wrench is not None:
            if tip_frame not in self._index:
                raise ValueError(f'unknown tip frame {tip_frame!r}')
            fw = np.asarray(tip_wrench, dtype=float).reshape(6)
            wrenches[self._index[tip_frame]] += np.concatenate([fw[3:], fw[:3]])  # (m, f)
        tau = np.zeros(self.dof)
        for i in range(n - 1, 0, -1):
            b = self._bodies[i]
            g_i, v_i = b.spatial_inertia, twists[i]
            # F_i = sum_c Ad_{T_{c,i}}^T F_c (added below by the children) + G Vd - ad^T G V
            wrenches[i] += g_i @ accels[i] - ad_matrix(v_i).T @ g_i @ v_i
            wrenches[b.parent] += adjoint(t_ip[i]).T @ wrenches[i]
            if b.coord is not None:
                tau[b.coord] += wrenches[i] @ b.screw
            elif b.mimic is not None:
                tau[b.mimic[0]] += b.mimic[1] * (wrenches[i] @ b.screw)
        return tau

    def mass_matrix(self, q: Sequence[float]) -> np.ndarray:
        """``M(q)``: column j is ID with ``qdd = e_j``, ``qd = 0``, gravity 0 (kg m^2, kg)."""
        zeros = np.zeros(self.dof)
        return np.column_stack([
            self.inverse_dynamics(q, zeros, e, gravity=np.zeros(3)) for e in np.eye(self.dof)])

    def gravity_torques(self, q: Sequence[float],
                        gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> np.ndarray:
        """``g(q)``: ID with ``qd = qdd = 0`` (N m / N)."""
        zeros = np.zeros(self.dof)
        return self.inverse_dynamics(q, zeros, zeros, gravity=gravity)

    def coriolis_torques(self, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
        """``c(q, qd)``: ID with ``qdd = 0`` and gravity 0 (N m / N)."""
        return self.inverse_dynamics(q, qd, np.zeros(self.dof), gravity=np.zeros(3))

    def kinetic_energy(self, q: Sequence[float], qd: Sequence[float]) -> float:
        """``K = sum_i 1/2 V_i^T G_i V_i`` (notes: total kinetic energy of a rigid body), J."""
        q, qd = self._check(q, 'q'), self._check(qd, 'qd')
        _, twists, _ = self._forward(q, qd, np.zeros(self.dof), np.zeros(3))
        return float(sum(0.5 * v @ b.spatial_inertia @ v
                         for v, b in zip(twists, self._bodies, strict=True)))

    def potential_energy(self, q: Sequence[float],
                         gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> float:
        """``P = -sum_i m_i g^T p_com,i`` with ``p_com,i`` in the root frame, J.

        The root link is included; it does not move, so it only adds a constant.
        """
        poses = self.link_poses(q)
        g = np.asarray(gravity, dtype=float)
        total = 0.0
        for b in self._bodies:
            t = poses[b.link]
            total -= b.mass * g @ (t[:3, :3] @ b.com + t[:3, 3])
        return float(total)

    def friction_torques(self, qd: np.ndarray) -> np.ndarray:
        """URDF ``<dynamics>`` friction ``b qd + f_c sign(qd)`` per joint (N m / N).

        Not part of the notes' rigid-body model (the package adds it on top). A mimic follower
        moves at ``multiplier * qd_leader`` and, by virtual work, its friction torque is added
        to the leader's times the multiplier. Works on ``(dof,)`` and ``(N, dof)`` arrays.
        """
        qd = np.asarray(qd, dtype=float)
        tau = np.zeros_like(qd)
        for b in self._bodies:
            if b.coord is not None:
                k, mult = b.coord, 1.0
            elif b.mimic is not None:
                k, mult = b.mimic[0], b.mimic[1]
            else:
                continue
            velocity = mult * qd[..., k]
            tau[..., k] += mult * (b.damping * velocity + b.friction * np.sign(velocity))
        return tau

    def forward_dynamics(self, q: Sequence[float], qd: Sequence[float], tau: Sequence[float],
                         gravity: Sequence[float] = (0.0, 0.0, -9.81),
                         friction: bool = True) -> np.ndarray:
        """``qdd = M(q)^-1 (tau - h(q, qd) - tau_f(qd))`` from the RNEA's own ``M`` and ``h``.

        :param friction: include :meth:`friction_torques` (the package model does).
        :return: accelerations (rad/s^2, m/s^2). E.g. Example 1 (``m = 2``, ``tau = 2 g``): 0.
        """
        zeros = np.zeros(self.dof)
        rhs = self._check(tau, 'tau') - self.inverse_dynamics(q, qd, zeros, gravity=gravity)
        if friction:
            rhs = rhs - self.friction_torques(self._check(qd, 'qd'))
        return np.linalg.solve(self.mass_matrix(q), rhs)

    # ------------------------------------------------------------------ batches

    def inverse_dynamics_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                               gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> np.ndarray:
        """:meth:`inverse_dynamics` (no tip wrench) of ``N`` states at once: ``(N, dof)`` arrays.

        The same recursion with a leading sample axis (every 6-vector becomes ``(N, 6)``, every
        6x6 matrix ``(N, 6, 6)``), so thousands of states cost a few numpy calls per body.
        """
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        if not q.shape == qd.shape == qdd.shape or q.shape[1] != self.dof:
            raise ValueError(f'batches must all have shape (N, {self.dof})')
        count, n = q.shape[0], len(self._bodies)
        zeros = np.zeros(count)
        t_ip = [np.broadcast_to(np.eye(4), (count, 4, 4))] * n
        twists = [np.zeros((count, 6))] * n
        accels = [np.zeros((count, 6))] * n
        accels[0] = np.tile(np.concatenate([np.zeros(3), -np.asarray(gravity, dtype=float)]),
                            (count, 1))
        for i in range(1, n):
            b = self._bodies[i]
            if b.coord is not None:
                th, thd, thdd = q[:, b.coord], qd[:, b.coord], qdd[:, b.coord]
            elif b.mimic is not None:
                k, mult, off = b.mimic
                th, thd, thdd = mult * q[:, k] + off, mult * qd[:, k], mult * qdd[:, k]
            else:
                th = thd = thdd = zeros
            t_ip[i] = _screw_exp_batch(b.screw, -th) @ inverse_transform(b.m_parent_child)
            ad_t = _adjoint_batch(t_ip[i])
            twists[i] = (np.einsum('nij,nj->ni', ad_t, twists[b.parent])
                         + np.outer(thd, b.screw))
            accels[i] = (np.einsum('nij,nj->ni', ad_t, accels[b.parent])
                         + np.einsum('nij,j->ni', _ad_matrix_batch(twists[i]), b.screw)
                         * thd[:, None] + np.outer(thdd, b.screw))
        wrenches = [np.zeros((count, 6)) for _ in range(n)]
        tau = np.zeros((count, self.dof))
        for i in range(n - 1, 0, -1):
            b = self._bodies[i]
            g_i, v_i = b.spatial_inertia, twists[i]
            wrenches[i] += (accels[i] @ g_i.T
                            - np.einsum('nji,nj->ni', _ad_matrix_batch(v_i), v_i @ g_i.T))
            wrenches[b.parent] += np.einsum('nji,nj->ni', _adjoint_batch(t_ip[i]), wrenches[i])
            if b.coord is not None:
                tau[:, b.coord] += wrenches[i] @ b.screw
            elif b.mimic is not None:
                tau[:, b.mimic[0]] += b.mimic[1] * (wrenches[i] @ b.screw)
        return tau


def _skew_batch(w: np.ndarray) -> np.ndarray:
    """``[w]`` of every row of an ``(N, 3)`` array: ``(N, 3, 3)``."""
    out = np.zeros((w.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return out


def _adjoint_batch(t: np.ndarray) -> np.ndarray:
    """:func:`adjoint` of ``(N, 4, 4)`` transforms: ``(N, 6, 6)``."""
    rot, pos = t[:, :3, :3], t[:, :3, 3]
    ad = np.zeros((t.shape[0], 6, 6))
    ad[:, :3, :3] = rot
    ad[:, 3:, 3:] = rot
    ad[:, 3:, :3] = _skew_batch(pos) @ rot
    return ad


def _ad_matrix_batch(twists: np.ndarray) -> np.ndarray:
    """:func:`ad_matrix` of ``(N, 6)`` twists: ``(N, 6, 6)``."""
    ad = np.zeros((twists.shape[0], 6, 6))
    ad[:, :3, :3] = ad[:, 3:, 3:] = _skew_batch(twists[:, :3])
    ad[:, 3:, :3] = _skew_batch(twists[:, 3:])
    return ad


def _screw_exp_batch(screw: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """:func:`screw_exp` for one screw and ``N`` angles: ``(N, 4, 4)``."""
    omega, v = screw[:3], screw[3:]
    out = np.tile(np.eye(4), (theta.shape[0], 1, 1))
    if not np.any(omega):
        out[:, :3, 3] = np.outer(theta, v)
        return out
    w = skew(omega)
    ww = w @ w
    s, c, th = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None], theta[:, None, None]
    out[:, :3, :3] = np.eye(3) + s * w + (1.0 - c) * ww
    out[:, :3, 3] = (np.eye(3) * th + (1.0 - c) * w + (th - s) * ww) @ v
    return out
