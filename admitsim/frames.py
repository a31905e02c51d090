"""Frames, rotations and the few physical constants, defined once.

Rotation vectors follow UR's convention (axis times angle, rad). Rodrigues' formula is what
the paper uses to bring tool-frame FT and accelerometer data into the base frame.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "G",
    "GRAVITY_BASE",
    "Z_HAT",
    "cap_norm",
    "gripper_weight_base",
    "matrix_to_rotvec",
    "quat_mul",
    "quat_rotate",
    "quat_rotate_inv",
    "quat_slerp",
    "quat_to_rotvec",
    "quat_unit",
    "orientation_error",
    "quat_to_matrix",
    "rotvec_to_matrix",
    "rotvec_to_quat",
]

#: Standard gravity, m/s².
G = 9.81
#: Gravity in the base frame (z up), m/s².
GRAVITY_BASE = np.array([0.0, 0.0, -G])
#: Vertical unit vector of the base frame.
Z_HAT = np.array([0.0, 0.0, 1.0])


def cap_norm(x: float, y: float, z: float, cap: float) -> tuple[float, float, float]:
    """The 3-vector scaled down to length ``cap`` if it is longer (direction kept). Plain
    floats: the controller and the simulated speedL call it every tick."""
    n = math.sqrt(x * x + y * y + z * z)
    if n > cap:
        k = cap / n
        return x * k, y * k, z * k
    return x, y, z


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a rotation vector ``(3,)`` (Rodrigues' formula)."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    kx, ky, kz = rotvec / theta
    k = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` of a rotation matrix ``(3, 3)``; angle in ``[0, pi]``."""
    r = np.asarray(r, dtype=float)
    cos_t = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-9:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # Near pi the antisymmetric part vanishes: take the axis from r + I.
        m = (r + np.eye(3)) / 2.0
        axis = m[:, int(np.argmax(np.diag(m)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / (2.0 * np.sin(theta)) * theta


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion in PyBullet's order ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(quat_xyzw, dtype=float)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotvec_to_quat(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)`` of a rotation vector, in plain floats (for the tick)."""
    theta = math.sqrt(rx * rx + ry * ry + rz * rz)
    if theta < 1e-12:
        return 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    s = math.sin(0.5 * theta) / theta
    return math.cos(0.5 * theta), rx * s, ry * s, rz * s


def orientation_error(q_ref, q) -> tuple[float, float, float]:
    """Rotation vector of ``R_ref R^T`` (the rotation that takes ``q`` onto ``q_ref``), base
    frame, from two ``(w, x, y, z)`` quaternions; the shorter way round, angle in [0, pi]."""
    w1, x1, y1, z1 = q_ref
    w2, x2, y2, z2 = q
    # q_ref * conj(q)
    w = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    x = -w1 * x2 + x1 * w2 - y1 * z2 + z1 * y2
    y = -w1 * y2 + x1 * z2 + y1 * w2 - z1 * x2
    z = -w1 * z2 - x1 * y2 + y1 * x2 + z1 * w2
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    k = 2.0 * math.atan2(n, w) / n
    return x * k, y * k, z * k


_IDENTITY = (1.0, 0.0, 0.0, 0.0)


def quat_to_rotvec(q) -> tuple[float, float, float]:
    """Rotation vector (rad, angle in [0, pi]) of a unit quaternion ``(w, x, y, z)``."""
    return orientation_error(q, _IDENTITY)


def quat_mul(a, b) -> tuple[float, float, float, float]:
    """Hamilton product ``a b`` (the rotation ``b`` first, then ``a``)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def quat_rotate(q, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R(q) v`` for a unit quaternion ``q`` (tool -> base for the TCP's orientation)."""
    w, qx, qy, qz = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (qx, qy, qz)
    tx = 2.0 * (qy * z - qz * y)
    ty = 2.0 * (qz * x - qx * z)
    tz = 2.0 * (qx * y - qy * x)
    return (x + w * tx + qy * tz - qz * ty, y + w * ty + qz * tx - qx * tz,
            z + w * tz + qx * ty - qy * tx)


def quat_rotate_inv(q, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``R(q)^T v`` (base -> tool)."""
    return quat_rotate((q[0], -q[1], -q[2], -q[3]), x, y, z)


def quat_unit(q) -> tuple[float, float, float, float]:
    """``q`` scaled to unit norm."""
    w, x, y, z = q
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * n, x * n, y * n, z * n


def quat_slerp(a, b, s: float) -> tuple[float, float, float, float]:
    """The unit quaternion a share ``s`` (0..1) of the way from ``a`` to ``b``, the shorter
    way round."""
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0.0:
        b, dot = tuple(-c for c in b), -dot
    if s >= 1.0:
        return b
    if dot > 0.9995:  # nearly equal: a normalised lerp (the slerp's limit)
        q = [a[i] + s * (b[i] - a[i]) for i in range(4)]
    else:
        th = math.acos(dot)
        ka, kb = math.sin((1.0 - s) * th) / math.sin(th), math.sin(s * th) / math.sin(th)
        q = [ka * a[i] + kb * b[i] for i in range(4)]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] / n, q[1] / n, q[2] / n, q[3] / n


def gripper_weight_base(gripper_mass_kg: float) -> np.ndarray:
    """Force ``(3,)`` N that a gripper of this mass, held still, exerts on the robot (base frame).

    This is the one place where the gripper's weight enters: a backend whose
    ``wrench_includes_gripper`` is True has it in its reading, and the controller removes it
    with exactly this vector.
    """
    return gripper_mass_kg * GRAVITY_BASE
