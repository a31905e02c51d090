"""The UR5e's closed-form kinematics (:func:`admitsim.robots.ur5e.tcp_kinematics`, speedL's
Jacobian in the PyBullet backend) against the DH chain of the same module and against
PyBullet's and MuJoCo's kinematics of the project's URDF.

The URDF carries the DH angles to 10 significant digits (``alpha = 1.570796327``), so an
engine's kinematics of it differs from the DH parameters' by a few 1e-10: the tolerance of
the engine comparisons here is 1e-9 (m, rad, m/s).
"""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.frames import quat_to_matrix
from admitsim.robots import ur5e

TCP_Z = ur5e.GRIPPER.tcp_z


def _random_q(rng, n):
    return rng.uniform(-2 * np.pi, 2 * np.pi, size=(n, 6))


def _as_arrays(q, tcp_z):
    rot, origin, tcp, jac = ur5e.tcp_kinematics(q.tolist(), tcp_z)
    return (np.reshape(rot, (3, 3)), np.array(origin), np.array(tcp),
            np.reshape(jac, (6, 6)).T)  # the 36 floats are column by column


def test_closed_form_equals_the_dh_chain():
    """Flange pose, TCP and Jacobian equal link_frames / jacobian (the 4x4 DH products) to
    rounding, at random joint positions and for several TCP offsets."""
    rng = np.random.default_rng(0)
    for q in _random_q(rng, 100):
        f = ur5e.link_frames(q)[6]
        for tcp_z in (0.0, 0.135, TCP_Z):
            rot, origin, tcp, jac = _as_arrays(q, tcp_z)
            assert np.abs(rot - f[:3, :3]).max() < 1e-14
            assert np.abs(origin - f[:3, 3]).max() < 1e-14
            assert np.abs(tcp - (f[:3, 3] + tcp_z * f[:3, 2])).max() < 1e-14
            assert np.abs(jac - ur5e.jacobian(q, tcp_z)).max() < 1e-14


@pytest.fixture(scope="module")
def pybullet_arm():
    pb = pytest.importorskip("pybullet")
    cid = pb.connect(pb.DIRECT)
    rob = pb.loadURDF(str(ur5e.urdf_path()), [0, 0, 0], useFixedBase=True,
                      flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
    yield pb, cid, rob
    pb.disconnect(physicsClientId=cid)


def _set(pb, cid, rob, q, qd):
    for i in range(6):
        pb.resetJointState(rob, i, float(q[i]), float(qd[i]), physicsClientId=cid)


def test_pybullet_kinematics_match(pybullet_arm):
    """Against PyBullet's own kinematics of the URDF, at random joint positions and
    velocities, to 1e-9: the gripper link's centre-of-mass frame (``getLinkState``'s first
    two entries; the flange frame with its origin ``c_z`` along the tool z), the velocity of
    the TCP and the angular velocity (``J qd`` against the link's velocities), and
    ``calculateJacobian``.

    Two findings are pinned here. ``calculateJacobian`` takes its point in the *link* frame
    (here the flange frame), not about the link's centre of mass as its documentation says.
    And ``getLinkState``'s link-frame pose (its entries 4 and 5) is accurate to single
    precision only (a few 1e-7 rad and 1e-8 m against the centre-of-mass frame's 1e-10)."""
    pb, cid, rob = pybullet_arm
    c_z = pb.getDynamicsInfo(rob, 6, physicsClientId=cid)[3][2]
    assert c_z == pytest.approx(0.065)
    rng = np.random.default_rng(1)
    worst_link = 0.0
    for q in _random_q(rng, 60):
        qd = rng.uniform(-1.0, 1.0, 6)
        _set(pb, cid, rob, q, qd)
        ls = pb.getLinkState(rob, 6, computeLinkVelocity=1, computeForwardKinematics=1,
                             physicsClientId=cid)
        rot, origin, tcp, jac = _as_arrays(q, TCP_Z)
        assert np.abs(quat_to_matrix(np.array(ls[1])) - rot).max() < 1e-9
        assert np.abs(np.array(ls[0]) - (origin + c_z * rot[:, 2])).max() < 1e-9
        twist = jac @ qd
        w = np.array(ls[7])
        v_tcp = np.array(ls[6]) + np.cross(w, tcp - np.array(ls[0]))
        assert np.abs(twist[:3] - v_tcp).max() < 1e-9
        assert np.abs(twist[3:] - w).max() < 1e-9
        q_all = q.tolist() + [0.0, 0.0]  # the fingers' joints
        for z in (0.0, TCP_Z - c_z, TCP_Z):
            lin, ang = pb.calculateJacobian(rob, 6, [0.0, 0.0, z], q_all, [0.0] * 8, [0.0] * 8,
                                            physicsClientId=cid)
            theirs = np.vstack([np.array(lin), np.array(ang)])[:, :6]
            assert np.abs(theirs - _as_arrays(q, z)[3]).max() < 1e-9
        worst_link = max(worst_link,
                         np.abs(quat_to_matrix(np.array(ls[5])) - rot).max() / 1e-6,
                         np.abs(np.array(ls[4]) - origin).max() / 1e-7)
    assert worst_link < 1.0


def test_mujoco_kinematics_match():
    """Against MuJoCo's compilation of the same URDF (the backend's model, its sites ``ft``
    at the flange and ``tcp``): site poses and ``mj_jacSite`` at the TCP, to 1e-9."""
    mujoco = pytest.importorskip("mujoco")
    from admitsim.backends.mujoco_backend import MujocoConf, build_model
    from admitsim.config import PayloadConf, TaskConf

    m = build_model(MujocoConf(), PayloadConf(), TaskConf())
    d = mujoco.MjData(m)
    ft = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft")
    tcp_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    jac = np.zeros((6, m.nv))
    rng = np.random.default_rng(2)
    for q in _random_q(rng, 40):
        d.qpos[:6] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        rot, origin, tcp, ours = _as_arrays(q, TCP_Z)
        assert np.abs(d.site_xmat[ft].reshape(3, 3) - rot).max() < 1e-9
        assert np.abs(d.site_xpos[ft] - origin).max() < 1e-9
        assert np.abs(d.site_xpos[tcp_site] - tcp).max() < 1e-9
        mujoco.mj_jacSite(m, d, jac[:3], jac[3:], tcp_site)
        assert np.abs(jac[:, :6] - ours).max() < 1e-9
