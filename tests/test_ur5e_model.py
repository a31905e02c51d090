"""The UR5e model: DH forward kinematics against an independent oracle, the URDF against it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ur_analytic_ik as ur_ik  # the test extra: pip install -e ".[test]"

from admitsim.frames import matrix_to_rotvec, quat_to_matrix
from admitsim.robots import ur5e


def _angle(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.linalg.norm(matrix_to_rotvec(r1.T @ r2)))


def test_fk_matches_ur_analytic_ik():
    """At 30 random joint configurations, the flange pose equals ur_analytic_ik's FK of the
    published UR5e DH parameters within 1e-6 m and 1e-6 rad."""
    rng = np.random.default_rng(0)
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, size=(30, 6)):
        ours = ur5e.forward_kinematics(q)
        ref = np.asarray(ur_ik.ur5e.forward_kinematics(*q))
        assert np.abs(ours[:3, 3] - ref[:3, 3]).max() < 1e-6
        assert _angle(ours[:3, :3], ref[:3, :3]) < 1e-6


def test_jacobian_matches_finite_differences():
    """The geometric Jacobian maps joint velocities to the TCP's linear and angular velocity:
    it equals central finite differences of the FK."""
    rng = np.random.default_rng(1)
    q = rng.uniform(-np.pi, np.pi, 6)
    h = 1e-6
    jac = ur5e.jacobian(q, ur5e.GRIPPER.tcp_z)
    t0 = ur5e.tcp_pose_matrix(q)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        tp, tm = ur5e.tcp_pose_matrix(q + dq), ur5e.tcp_pose_matrix(q - dq)
        assert np.allclose((tp[:3, 3] - tm[:3, 3]) / (2 * h), jac[:3, i], atol=1e-6)
        w = (matrix_to_rotvec(tp[:3, :3] @ t0[:3, :3].T) - matrix_to_rotvec(tm[:3, :3] @ t0[:3, :3].T)) / (2 * h)
        assert np.allclose(w, jac[3:, i], atol=1e-6)


def test_inverse_kinematics_start_pose_is_elbow_up_and_tool_down():
    """The numeric IK puts the TCP at waypoint 1 with the tool z pointing straight down, elbow
    above the shoulder-wrist line, and agrees with one of ur_analytic_ik's solutions."""
    target = np.diag([1.0, -1.0, -1.0, 1.0])
    target[:3, 3] = [0.40, -0.15, 0.25]
    q = ur5e.inverse_kinematics(target, ur5e.HOME_SEED, ur5e.GRIPPER.tcp_z)
    t = ur5e.tcp_pose_matrix(q)
    assert np.abs(t[:3, 3] - target[:3, 3]).max() < 1e-9
    assert np.allclose(t[:3, 2], [0, 0, -1], atol=1e-9)
    frames = ur5e.link_frames(q)
    assert frames[2, 2, 3] > frames[1, 2, 3] + 0.3  # elbow high above the shoulder
    flange = target.copy()
    flange[:3, 3] -= ur5e.GRIPPER.tcp_z * flange[:3, 2]
    sols = ur_ik.ur5e.inverse_kinematics(flange)
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    assert min(np.abs(wrap(np.asarray(s) - q)).max() for s in sols) < 1e-6


def test_urdf_masses_and_limits():
    """The generated URDF, parsed, carries Universal Robots' published UR5e data (written here
    from UR's DH-parameter page and the UR5e's technical specification, not read from the
    module that writes the URDF): the six moving links' masses, the joints' torque limits
    (150 N·m for the base, shoulder and elbow, 28 N·m for the wrists) and speed limit
    (180 °/s), and a gripper of 1 kg in all (housing and two fingers)."""
    import xml.etree.ElementTree as ET

    published_kg = {"shoulder_link": 3.761, "upper_arm_link": 8.058, "forearm_link": 2.846,
                    "wrist_1_link": 1.37, "wrist_2_link": 1.3, "wrist_3_link": 0.365}
    published_nm = {"shoulder_pan_joint": 150.0, "shoulder_lift_joint": 150.0,
                    "elbow_joint": 150.0, "wrist_1_joint": 28.0, "wrist_2_joint": 28.0,
                    "wrist_3_joint": 28.0}
    root = ET.fromstring(ur5e.urdf())
    mass = {link.get("name"): float(link.find("inertial/mass").get("value"))
            for link in root.findall("link") if link.find("inertial/mass") is not None}
    for link, m in published_kg.items():
        assert mass[link] == pytest.approx(m, abs=1e-9), link
    gripper = mass["gripper_link"] + mass["finger_left_link"] + mass["finger_right_link"]
    assert gripper == pytest.approx(1.0, abs=1e-9)
    limits = {j.get("name"): j.find("limit") for j in root.findall("joint")}
    for joint, tau in published_nm.items():
        assert float(limits[joint].get("effort")) == tau, joint
        assert float(limits[joint].get("velocity")) == pytest.approx(math.pi, abs=1e-8), joint


@pytest.mark.sim
def test_pybullet_flange_matches_fk():
    """Loaded in PyBullet, the URDF's gripper link frame (the flange) sits where the DH FK
    puts the flange, within 1e-6 m and 1e-6 rad, at 20 random configurations."""
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        rob = p.loadURDF(str(ur5e.urdf_path()), useFixedBase=True,
                         flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        names = [p.getJointInfo(rob, j, physicsClientId=cid)[1].decode() for j in range(9)]
        assert names[:6] == list(ur5e.ARM_JOINT_NAMES) and names[6] == "ft_sensor_joint"
        rng = np.random.default_rng(2)
        for q in rng.uniform(-np.pi, np.pi, size=(20, 6)):
            for i, qi in enumerate(q):
                p.resetJointState(rob, i, qi, physicsClientId=cid)
            ls = p.getLinkState(rob, 6, computeForwardKinematics=1, physicsClientId=cid)
            t = ur5e.forward_kinematics(q)
            assert np.abs(np.array(ls[4]) - t[:3, 3]).max() < 1e-6
            assert _angle(quat_to_matrix(ls[5]), t[:3, :3]) < 1e-6
            # and the published centre of mass of wrist 3 lands where the DH frame puts it
            c6 = t[:3, :3] @ np.array(ur5e.LINK_COMS[5]) + t[:3, 3]
            assert np.abs(np.array(p.getLinkState(rob, 5, physicsClientId=cid)[0]) - c6).max() < 1e-6
    finally:
        p.disconnect(physicsClientId=cid)
