"""UR5e with a Robotiq 2F-140-like gripper, written from Universal Robots' published data.

Kinematics are the standard Denavit-Hartenberg parameters of the UR5e (``T_i = Rz(q_i) Tz(d_i)
Tx(a_i) Rx(alpha_i)``); :func:`forward_kinematics` returns the flange (``tool0``) pose in the
base frame and agrees with ``ur_analytic_ik.ur5e.forward_kinematics`` to machine precision.

:func:`urdf` writes a URDF whose joint chain reproduces the DH chain exactly. URDF links
cannot put a fixed transform *after* the joint rotation, so URDF link ``i`` is the DH frame
``i-1`` rotated by ``q_i`` (``L_i = F_{i-1} Rz(q_i)``) and the DH transform
``A_i = Tz(d_i) Tx(a_i) Rx(alpha_i)`` becomes the origin of joint ``i+1`` in link ``i``.
The DH frame ``F_i`` is then ``L_i A_i``, and the published centres of mass (given in ``F_i``)
are placed at ``A_i com_i`` in link ``i``. Inertias are solid cylinders (boxes for the gripper)
of the published masses; collision shapes are the same cylinders and boxes.

The gripper hangs from the flange on a FIXED joint (``ft_sensor_joint``, the wrist FT sensor);
its link frame *is* the flange frame (z out of the flange). Two prismatic fingers slide along
the flange's y axis; the TCP is between the finger pads, ``GRIPPER.tcp_z`` along the flange z.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from admitsim.frames import matrix_to_rotvec

__all__ = [
    "DH_A",
    "DH_ALPHA",
    "DH_D",
    "GRIPPER",
    "GripperModel",
    "HOME_SEED",
    "JOINT_SPEED_LIMIT",
    "LINK_COMS",
    "LINK_MASSES",
    "TORQUE_LIMITS",
    "collision_cylinders",
    "forward_kinematics",
    "gripper_corners",
    "inverse_kinematics",
    "jacobian",
    "link_frames",
    "tcp_kinematics",
    "tcp_pose_matrix",
    "urdf",
    "urdf_path",
]

#: DH parameters (m, rad), Universal Robots' published values for the UR5e.
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
#: Link masses (kg) and centres of mass in the DH link frames F_1..F_6 (m).
LINK_MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
LINK_COMS = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
#: Joint torque limits (N·m) and joint speed limit (rad/s).
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
JOINT_SPEED_LIMIT = math.pi
#: Elbow-up seed for the numeric IK of the start pose (tool down, arm reaching along +x).
HOME_SEED = (-0.04, -1.37, -1.85, -1.50, 1.57, -1.61)

ARM_JOINT_NAMES = tuple(
    f"{n}_joint"
    for n in ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
)


@dataclass(frozen=True)
class GripperModel:
    """Geometry and masses of the two-finger gripper (Robotiq 2F-140-like), flange frame, m/kg.

    ``body_*`` is the housing (a box from the flange down to ``body_length``), the finger pads
    span ``pad_z`` along the flange z, and the TCP is at ``tcp_z``, midway between the pads.
    """

    # PyBullet mis-reports the axial load of a prismatic child link in its parent's fixed-joint
    # reaction (measured: 0.5 N error for 100 g fingers held sideways, 0.05 N for 10 g), so the
    # fingers are light and the housing carries the mass: 1.0 kg in all, like the 2F-140.
    body_mass: float = 0.98
    finger_mass: float = 0.01  # each
    body_size: tuple[float, float, float] = (0.08, 0.17, 0.13)  # x, y (finger travel), z
    pad_size: tuple[float, float, float] = (0.03, 0.012, 0.09)  # x, y (thickness), z
    pad_center_z: float = 0.175
    stroke: float = 0.14  # m, max opening between the pads
    tcp_z: float = 0.20  # m from the flange

    @property
    def mass(self) -> float:
        return self.body_mass + 2 * self.finger_mass

    @property
    def com_z(self) -> float:
        """The centre of mass of housing and fingers along the flange z, m (on the axis)."""
        return (self.body_mass * self.body_size[2] / 2
                + 2 * self.finger_mass * self.pad_center_z) / self.mass


GRIPPER = GripperModel()


# --------------------------------------------------------------------------------------------
# Kinematics (pure numpy)
# --------------------------------------------------------------------------------------------


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` as a 4x4 matrix."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def link_frames(q: np.ndarray) -> np.ndarray:
    """DH frames ``F_0 .. F_6`` (``(7, 4, 4)``, base frame) at joint positions ``q (6,)`` rad."""
    frames = np.empty((7, 4, 4))
    frames[0] = np.eye(4)
    for i in range(6):
        frames[i + 1] = frames[i] @ dh_transform(float(q[i]), DH_D[i], DH_A[i], DH_ALPHA[i])
    return frames


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Flange (``tool0``) pose ``(4, 4)`` in the base frame for joint positions ``q (6,)`` rad."""
    return link_frames(q)[6]


def tcp_pose_matrix(q: np.ndarray, tcp_z: float = GRIPPER.tcp_z) -> np.ndarray:
    """TCP pose ``(4, 4)``: the flange pose moved ``tcp_z`` along the flange z axis."""
    t = forward_kinematics(q).copy()
    t[:3, 3] += tcp_z * t[:3, 2]
    return t


def jacobian(q: np.ndarray, tcp_z: float = 0.0) -> np.ndarray:
    """Geometric Jacobian ``(6, 6)`` (linear rows first, base frame) of the point ``tcp_z``
    along the flange z axis (0: the flange origin)."""
    f = link_frames(q)
    p = f[6, :3, 3] + tcp_z * f[6, :3, 2]
    jac = np.empty((6, 6))
    for i in range(6):
        z, o = f[i, :3, 2], f[i, :3, 3]
        jac[:3, i] = np.cross(z, p - o)
        jac[3:, i] = z
    return jac


def tcp_kinematics(q, tcp_z: float) -> tuple[tuple, tuple, tuple, tuple]:
    """The flange pose, the TCP and the geometric Jacobian at the TCP, in closed form from the
    DH parameters, in plain floats: what a simulated backend needs of the arm's kinematics
    every tick, without asking the engine (the PyBullet backend takes speedL's Jacobian from
    it; PyBullet's ``calculateJacobian`` costs a tenth of a physics step, and a NumPy call on
    a 3-vector costs about what the arithmetic of a whole 3x3 rotation does).

    Joints 2, 3 and 4 are parallel (``alpha_2 = alpha_3 = 0``), so the chain reduces to the
    angles ``q1``, ``q2``, ``q2 + q3``, ``q2 + q3 + q4``, ``q5`` and ``q6``; the frames are
    those of :func:`link_frames` (equal to rounding, tested) and of the URDF's links, whose
    ``gripper_link`` frame is the flange frame ``F_6``.

    Parameters
    ----------
    q : 6 floats
        Arm joint positions, rad.
    tcp_z : float
        TCP offset along the flange z axis, m.

    Returns
    -------
    rot : 9 floats
        Row-major rotation of the flange (tool) frame into the base frame.
    origin : 3 floats
        The flange origin, base frame, m.
    tcp : 3 floats
        The TCP (``origin + tcp_z z_6``), base frame, m.
    jac : 36 floats
        The Jacobian of :func:`jacobian` at ``tcp_z``, column by column (joint by joint:
        linear x, y, z, then angular x, y, z), base frame.
    """
    q1, q2, q3, q4, q5, q6 = q
    d1, d4, d5, d6 = _D1, _D4, _D5, _D6
    a2, a3 = _A2, _A3
    c1, s1 = math.cos(q1), math.sin(q1)
    c2, s2 = math.cos(q2), math.sin(q2)
    q23 = q2 + q3
    c23, s23 = math.cos(q23), math.sin(q23)
    q234 = q23 + q4
    c234, s234 = math.cos(q234), math.sin(q234)
    c5, s5 = math.cos(q5), math.sin(q5)
    c6, s6 = math.cos(q6), math.sin(q6)
    # Joint origins o_1 .. o_5 and axes z_1 .. z_5 (z_0 is the base z, o_0 the base origin).
    # z_1 = z_2 = z_3 = (s1, -c1, 0); o_2, o_3 in the arm's vertical plane.
    r2, r3 = a2 * c2, a2 * c2 + a3 * c23
    h2, h3 = d1 + a2 * s2, d1 + a2 * s2 + a3 * s23
    o2x, o2y = c1 * r2, s1 * r2
    o3x, o3y = c1 * r3, s1 * r3
    o4x, o4y, o4z = o3x + d4 * s1, o3y - d4 * c1, h3
    x4x, x4y, x4z = c1 * c234, s1 * c234, s234  # y_4 = z_1
    z4x, z4y, z4z = c1 * s234, s1 * s234, -c234
    o5x, o5y, o5z = o4x + d5 * z4x, o4y + d5 * z4y, o4z + d5 * z4z
    x5x, x5y, x5z = c5 * x4x + s5 * s1, c5 * x4y - s5 * c1, c5 * x4z  # y_5 = -z_4
    z5x, z5y, z5z = c5 * s1 - s5 * x4x, -c5 * c1 - s5 * x4y, -s5 * x4z
    ox, oy, oz = o5x + d6 * z5x, o5y + d6 * z5y, o5z + d6 * z5z  # o_6, the flange; z_6 = z_5
    x6x, x6y, x6z = c6 * x5x - s6 * z4x, c6 * x5y - s6 * z4y, c6 * x5z - s6 * z4z
    y6x, y6y, y6z = -s6 * x5x - c6 * z4x, -s6 * x5y - c6 * z4y, -s6 * x5z - c6 * z4z
    px, py, pz = ox + tcp_z * z5x, oy + tcp_z * z5y, oz + tcp_z * z5z
    # Column i: z_(i-1) x (p - o_(i-1)), z_(i-1).
    ax, ay, az = px, py, pz - d1  # p - o_1
    bx, by, bz = px - o2x, py - o2y, pz - h2
    cx, cy, cz = px - o3x, py - o3y, pz - h3
    dx, dy, dz = px - o4x, py - o4y, pz - o4z
    ex, ey, ez = px - o5x, py - o5y, pz - o5z
    mc1 = -c1
    jac = (
        -py, px, 0.0, 0.0, 0.0, 1.0,
        mc1 * az, -s1 * az, s1 * ay - mc1 * ax, s1, mc1, 0.0,
        mc1 * bz, -s1 * bz, s1 * by - mc1 * bx, s1, mc1, 0.0,
        mc1 * cz, -s1 * cz, s1 * cy - mc1 * cx, s1, mc1, 0.0,
        z4y * dz - z4z * dy, z4z * dx - z4x * dz, z4x * dy - z4y * dx, z4x, z4y, z4z,
        z5y * ez - z5z * ey, z5z * ex - z5x * ez, z5x * ey - z5y * ex, z5x, z5y, z5z,
    )
    rot = (x6x, y6x, z5x, x6y, y6y, z5y, x6z, y6z, z5z)
    return rot, (ox, oy, oz), (px, py, pz), jac


def inverse_kinematics(
    target: np.ndarray,
    q_seed: np.ndarray = HOME_SEED,
    tcp_z: float = 0.0,
    max_iter: int = 200,
    tol: float = 1e-12,
    damping: float = 1e-3,
) -> np.ndarray:
    """Joint positions ``(6,)`` whose point ``tcp_z`` along the flange z has pose ``target``.

    Damped least squares on :func:`forward_kinematics`, started from ``q_seed`` (the result
    stays on the seed's branch: elbow up for :data:`HOME_SEED`).

    Raises
    ------
    ValueError
        If it does not converge to 1e-9 m / rad (target out of reach).
    """
    target = np.asarray(target, dtype=float)
    q = np.array(q_seed, dtype=float)
    err = np.inf
    for _ in range(max_iter):
        t = tcp_pose_matrix(q, tcp_z)
        e = np.concatenate([target[:3, 3] - t[:3, 3], matrix_to_rotvec(target[:3, :3] @ t[:3, :3].T)])
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        jac = jacobian(q, tcp_z)
        q += jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(6), e)
    if err > 1e-9:
        raise ValueError(f"inverse kinematics did not converge (error {err:.3g})")
    return (q + np.pi) % (2 * np.pi) - np.pi


def tool_down_pose(position) -> np.ndarray:
    """TCP pose ``(4, 4)`` at ``position`` with the tool z pointing down and the tool x along
    the base x (the fingers move along y): the orientation of the whole task."""
    t = np.diag([1.0, -1.0, -1.0, 1.0])
    t[:3, 3] = position
    return t


def unreachable_waypoint(waypoints, tcp_z: float = GRIPPER.tcp_z) -> int | None:
    """Index of the first waypoint the TCP cannot reach with the tool pointing down, or None.

    Each waypoint is solved from the previous one's joints (elbow up from :data:`HOME_SEED`),
    as the arm will move through them. Answers are cached (every job of a sweep asks).
    """
    return _unreachable(tuple(tuple(float(x) for x in wp) for wp in waypoints), float(tcp_z))


@functools.lru_cache(maxsize=256)
def _unreachable(waypoints: tuple, tcp_z: float) -> int | None:
    q = np.array(HOME_SEED, dtype=float)
    for i, wp in enumerate(waypoints):
        try:
            q = inverse_kinematics(tool_down_pose(np.asarray(wp, dtype=float)), q, tcp_z)
        except ValueError:
            return i
    return None


# --------------------------------------------------------------------------------------------
# URDF
# --------------------------------------------------------------------------------------------


def _rpy(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (``R = Rz(y) Ry(p) Rx(r)``) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(r[2, 1], r[2, 2])
        yaw = math.atan2(r[1, 0], r[0, 0])
    else:
        roll, yaw = math.atan2(-r[1, 2], r[1, 1]), 0.0
    return roll, pitch, yaw


def _v(x) -> str:
    return " ".join(f"{float(c):.10g}" for c in x)


def _origin(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> str:
    return f'<origin xyz="{_v(xyz)}" rpy="{_v(rpy)}"/>'


def _cylinder(p0, p1, radius: float, color: str) -> str:
    """Visual + collision cylinder between two points of a link frame."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    z = d / length
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    o = _origin((p0 + p1) / 2, _rpy(rot))
    g = f'<geometry><cylinder radius="{radius:g}" length="{length:.10g}"/></geometry>'
    return (
        f'<visual>{o}{g}<material name="{color}"/></visual>'
        f"<collision>{o}{g}</collision>"
    )


def _box(center, size, color: str) -> str:
    o = _origin(center)
    g = f'<geometry><box size="{_v(size)}"/></geometry>'
    return f'<visual>{o}{g}<material name="{color}"/></visual><collision>{o}{g}</collision>'


def _inertial(mass: float, com, inertia_diag) -> str:
    ixx, iyy, izz = inertia_diag
    return (
        f"<inertial>{_origin(com)}<mass value=\"{mass:.10g}\"/>"
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'
        "</inertial>"
    )


def _cyl_inertia(mass: float, radius: float, length: float, axis: int) -> tuple[float, ...]:
    """Diagonal inertia (kg m²) of a solid cylinder about its centre, axis along x/y/z (0/1/2)."""
    i_ax = mass * radius**2 / 2
    i_perp = mass * (3 * radius**2 + length**2) / 12
    return tuple(i_ax if k == axis else i_perp for k in range(3))


def _box_inertia(mass: float, size) -> tuple[float, ...]:
    x, y, z = size
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _dh_origin(i: int) -> str:
    """Origin of joint ``i+2`` in URDF link ``i+1``: the DH transform A_{i+1} (0-based i)."""
    return _origin((DH_A[i], 0.0, DH_D[i]), (DH_ALPHA[i], 0.0, 0.0))


def _dh_point(i: int, p) -> np.ndarray:
    """A point given in the DH frame F_{i+1}, expressed in URDF link ``i+1`` (0-based i)."""
    a = dh_transform(0.0, DH_D[i], DH_A[i], DH_ALPHA[i])
    return a[:3, :3] @ np.asarray(p, float) + a[:3, 3]


_D1, _A2, _A3, _D4, _D5, _D6 = DH_D[0], DH_A[1], DH_A[2], DH_D[3], DH_D[4], DH_D[5]
#: Collision/visual cylinders of each arm link in its URDF frame: (segments, radius, axis of the
#: main segment for the inertia, its length).
ARM_SHAPES = (
    ((((0, 0, 0.05), (0, 0, _D1)), ((0, 0.06, _D1), (0, -0.06, _D1))), 0.06, 2, _D1),
    ((((0, 0, 0), (_A2, 0, 0)), ((0, 0, -0.06), (0, 0, 0.06))), 0.054, 0, -_A2),
    ((((0, 0, 0), (_A3, 0, 0)),), 0.04, 0, -_A3),
    ((((0, 0, 0), (0, 0, _D4)),), 0.045, 2, _D4),
    ((((0, 0, 0), (0, 0, _D5)),), 0.045, 2, _D5),
    ((((0, 0, 0), (0, 0, _D6 - 0.005)),), 0.04, 2, _D6),
)


def collision_cylinders(q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The arm's collision cylinders ``(p0, p1, radius)`` in the base frame at ``q`` (m)."""
    frames = link_frames(q)
    out = []
    for i, (segs, radius, _, _) in enumerate(ARM_SHAPES):
        # URDF link i+1 frame: F_i rotated by q_{i+1} about its z.
        c, s_ = math.cos(float(q[i])), math.sin(float(q[i]))
        rz = np.array([[c, -s_, 0.0, 0.0], [s_, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0, 0, 0, 1.0]])
        link = frames[i] @ rz
        for p0, p1 in segs:
            a = link[:3, :3] @ np.asarray(p0, float) + link[:3, 3]
            b = link[:3, :3] @ np.asarray(p1, float) + link[:3, 3]
            out.append((a, b, radius))
    return out


def gripper_corners(q: np.ndarray, gripper: GripperModel = GRIPPER) -> np.ndarray:
    """Corners ``(8, 3)`` of the gripper housing's box in the base frame at ``q`` (m)."""
    f = forward_kinematics(q)
    bx, by, bz = gripper.body_size
    local = np.array([[sx * bx / 2, sy * by / 2, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0, bz)])
    return local @ f[:3, :3].T + f[:3, 3]


@functools.lru_cache(maxsize=8)  # 9 ms of NumPy per call, and every trial loads the arm
def urdf(gripper: GripperModel = GRIPPER) -> str:
    """The URDF text of the UR5e with the gripper (see the module docstring for the frames)."""
    shapes = ARM_SHAPES
    names = ("shoulder", "upper_arm", "forearm", "wrist_1", "wrist_2", "wrist_3")
    colors = ("blue", "grey", "grey", "blue", "blue", "grey")
    out = [
        '<?xml version="1.0"?>',
        '<robot name="ur5e_2f140">',
        '<material name="grey"><color rgba="0.75 0.77 0.8 1"/></material>',
        '<material name="blue"><color rgba="0.25 0.45 0.75 1"/></material>',
        '<material name="dark"><color rgba="0.15 0.15 0.17 1"/></material>',
        '<link name="base_link">',
        _inertial(4.0, (0, 0, 0.03), _cyl_inertia(4.0, 0.075, 0.06, 2)),
        _cylinder((0, 0, 0), (0, 0, 0.06), 0.075, "dark"),
        "</link>",
    ]
    parent = "base_link"
    for i in range(6):
        segs, radius, axis, length = shapes[i]
        link = f"{names[i]}_link"
        joint_origin = _origin() if i == 0 else _dh_origin(i - 1)
        out.append(
            f'<joint name="{ARM_JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{link}"/>{joint_origin}<axis xyz="0 0 1"/>'
            f'<limit lower="{-2 * math.pi:.10g}" upper="{2 * math.pi:.10g}" '
            f'effort="{TORQUE_LIMITS[i]:g}" velocity="{JOINT_SPEED_LIMIT:.10g}"/></joint>'
        )
        com = _dh_point(i, LINK_COMS[i])
        body = "".join(_cylinder(p0, p1, radius, colors[i]) for p0, p1 in segs)
        inertia = _cyl_inertia(LINK_MASSES[i], radius, length, axis)
        out.append(f'<link name="{link}">{_inertial(LINK_MASSES[i], com, inertia)}{body}</link>')
        parent = link

    g = gripper
    bx, by, bz = g.body_size
    out.append(
        '<joint name="ft_sensor_joint" type="fixed"><parent link="wrist_3_link"/>'
        f'<child link="gripper_link"/>{_dh_origin(5)}</joint>'
    )
    out.append(
        '<link name="gripper_link">'
        + _inertial(g.body_mass, (0, 0, bz / 2), _box_inertia(g.body_mass, g.body_size))
        + _cylinder((0, 0, 0), (0, 0, 0.015), 0.04, "dark")
        + _box((0, 0, 0.015 + (bz - 0.015) / 2), (bx, by, bz - 0.015), "dark")
        + "</link>"
    )
    px, py, pz = g.pad_size
    for side, sign in (("left", 1.0), ("right", -1.0)):
        out.append(
            f'<joint name="finger_{side}_joint" type="prismatic"><parent link="gripper_link"/>'
            f'<child link="finger_{side}_link"/>{_origin((0, 0, g.pad_center_z))}'
            f'<axis xyz="0 {sign:g} 0"/><limit lower="0" upper="{g.stroke / 2:g}" '
            'effort="125" velocity="0.25"/></joint>'
        )
        center = (0.0, sign * py / 2, 0.0)
        out.append(
            f'<link name="finger_{side}_link">'
            + _inertial(g.finger_mass, center, _box_inertia(g.finger_mass, g.pad_size))
            + _box(center, g.pad_size, "grey")
            + "</link>"
        )
    out.append("</robot>")
    return "\n".join(out) + "\n"


def urdf_path(gripper: GripperModel = GRIPPER) -> Path:
    """Write :func:`urdf` once into a cache folder and return its path.

    The folder is ``$ADMITSIM_CACHE`` or ``<tmp>/admitsim-cache`` (never the installed package,
    which may be read-only). The file name carries a hash of the text, so a changed model never
    reuses a stale file, and it is written atomically, so parallel workers (Hydra launchers)
    may race safely.
    """
    text = urdf(gripper)
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = Path(os.environ.get("ADMITSIM_CACHE") or Path(tempfile.gettempdir()) / "admitsim-cache")
    path = folder / f"ur5e_2f140_{digest}.urdf"
    if path.exists():
        return path
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path
