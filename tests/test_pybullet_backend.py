"""The PyBullet backend: sensors checked against physics, grasp, speedL tracking, scene."""

from __future__ import annotations

import os

import numpy as np
import pybullet as pb
import pytest

from admitsim.backends.pybullet_backend import PyBulletBackend, PyBulletConf
from admitsim.config import PayloadConf, SensorConf, TaskConf
from admitsim.frames import G, quat_to_matrix, rotvec_to_matrix
from admitsim.robots import ur5e

pytestmark = pytest.mark.sim

NO_NOISE = SensorConf(force_noise_std=0.0, torque_noise_std=0.0, accel_noise_std=0.0)
GRIPPER_WEIGHT = ur5e.GRIPPER.mass * G


def make(mass: float = 1.5, noise: bool = False, **kw) -> PyBulletBackend:
    conf = PyBulletConf(sensor=SensorConf() if noise else NO_NOISE, **kw)
    return PyBulletBackend(conf, PayloadConf(mass=mass), TaskConf())


def goto(b: PyBulletBackend, target, seconds: float, gripper=None, gain: float = 5.0):
    """Drive the TCP to ``target`` with a P law on position (orientation left alone)."""
    for k in range(int(round(seconds / b.dt))):
        v = np.zeros(6)
        v[:3] = np.clip(gain * (np.asarray(target) - b.read().tcp_pose[:3]), -0.25, 0.25)
        b.command(v, gripper if k == 0 else None)
    return b.read()


def hold(b: PyBulletBackend, seconds: float, gripper=None):
    return goto(b, b.read().tcp_pose[:3], seconds, gripper)


def mean_wrench(b: PyBulletBackend, n: int = 25) -> np.ndarray:
    out = []
    for _ in range(n):
        b.command(np.zeros(6))
        out.append(b.read().wrench_base)
    return np.mean(out, axis=0)


def test_reset_seed_changes_noise_only():
    """Two seeds give different sensor noise but the same physics (same joint positions)."""
    with make(noise=True) as b:
        a = b.reset(1)
        c = b.reset(2)
        assert not np.array_equal(a.wrench_base, c.wrench_base)
        assert np.array_equal(a.q, c.q)


def test_still_arm_reads_gripper_weight():
    """With the arm still, the FT reading is the gripper's weight, pointing down in the base
    frame (f_z = -m g, the sign of UR's actual_TCP_force), within 1 %, no torque about the TCP."""
    with make() as b:
        obs = b.reset(0)
        w = mean_wrench(b)
        assert w[2] == pytest.approx(-GRIPPER_WEIGHT, rel=0.01)
        assert np.abs(w[:2]).max() < 0.01 * GRIPPER_WEIGHT
        assert np.abs(w[3:]).max() < 0.01
        assert np.allclose(obs.accel_base, [0, 0, G], atol=1e-6)


def test_hanging_offset_mass_force_and_torque():
    """A 2 kg mass fixed to the gripper 5 cm / 3 cm off the tool axis at TCP height: the force
    grows by its weight and the torque about the TCP equals r x F, both within 1 %, in the base
    frame. This pins down PyBullet's reaction sign and its torque reference (bullet3 #3204)."""
    with make() as b:
        b.reset(0)
        cid, rob = b.client_id, b.body_ids["robot"]
        ls = pb.getLinkState(rob, 6, computeForwardKinematics=1, physicsClientId=cid)
        rot, o = quat_to_matrix(ls[5]), np.array(ls[4])
        pos = o + rot @ np.array([0.05, 0.03, ur5e.GRIPPER.tcp_z])
        sphere = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.01, physicsClientId=cid)
        mass = pb.createMultiBody(2.0, sphere, basePosition=pos.tolist(), physicsClientId=cid)
        for j in range(-1, 9):
            pb.setCollisionFilterPair(rob, mass, j, -1, 0, physicsClientId=cid)
        inv = pb.invertTransform(ls[0], ls[1])
        rel, _ = pb.multiplyTransforms(inv[0], inv[1], pos.tolist(), [0, 0, 0, 1])
        pb.createConstraint(rob, 6, mass, -1, pb.JOINT_FIXED, [0, 0, 0], rel, [0, 0, 0],
                            physicsClientId=cid)
        hold(b, 0.3)
        w = mean_wrench(b)
        tcp = b.read().tcp_pose[:3]
        f_mass = np.array([0.0, 0.0, -2.0 * G])
        expect_tau = np.cross(pos - tcp, f_mass)
        assert w[2] == pytest.approx(-GRIPPER_WEIGHT - 2.0 * G, rel=0.01)
        assert np.abs(w[:2]).max() < 0.05
        assert np.abs(w[3:] - expect_tau).max() < 0.01 * np.linalg.norm(expect_tau) + 1e-3
        # and in the tool frame the torque is about the flange: r from the flange origin
        obs = b.read()
        tau_flange = rot.T @ (np.cross(pos - o, f_mass)
                              + np.cross(o + rot @ [0, 0, 0.0672] - o, [0, 0, -GRIPPER_WEIGHT]))
        assert np.abs(obs.wrench_tool[3:] - tau_flange).max() < 0.02


def test_accelerometer_reads_vertical_acceleration_plus_gravity():
    """The accelerometer reads p'' - g: +9.81 up at rest, and 9.81 + a while the TCP speeds up
    upward at the speedL acceleration a (2 m/s² here), in base and tool frames."""
    with make(acceleration=2.0) as b:
        b.reset(0)
        readings = []
        for _ in range(25):  # 50 ms of ramp at 2 m/s² up to 0.1 m/s
            b.command(np.array([0, 0, 0.2, 0, 0, 0]))
            readings.append(b.read())
        mid = np.mean([o.accel_base for o in readings[5:20]], axis=0)
        assert mid[2] == pytest.approx(G + 2.0, rel=0.02)
        assert np.abs(mid[:2]).max() < 0.05
        tool = np.mean([o.accel_tool for o in readings[5:20]], axis=0)
        assert tool[2] == pytest.approx(-(G + 2.0), rel=0.02)  # tool z points down
        # the force follows Newton: the gripper's mass times the specific force
        f = np.mean([o.wrench_base[2] for o in readings[5:20]])
        assert f == pytest.approx(-ur5e.GRIPPER.mass * (G + 2.0), rel=0.01)


def test_speedl_tracking_and_limits(capsys):
    """speedL: a 0.05 m/s step in x reaches 63 % within 10 ms and 98 % within 15 ms (2 ms of
    delay plus the 5 m/s² ramp); the speed cap holds; joint speeds never exceed pi rad/s."""
    with make() as b:
        b.reset(0)
        step = np.array([0.05, 0, 0, 0, 0, 0])
        vx = []
        for _ in range(30):
            b.command(step)
            vx.append(b.read().tcp_twist[0])
        vx = np.array(vx)
        t63 = (np.argmax(vx >= 0.63 * 0.05) + 1) * b.dt
        t98 = (np.argmax(vx >= 0.98 * 0.05) + 1) * b.dt
        with capsys.disabled():
            print(f"\nspeedL step 0.05 m/s: t63 = {t63 * 1e3:.0f} ms, t98 = {t98 * 1e3:.0f} ms")
        assert t63 <= 0.010 and t98 <= 0.015
        assert abs(vx[-1] - 0.05) < 1e-3
        # a command far above the cap is capped
        q_prev = b.read().q
        for _ in range(200):
            b.command(np.array([0, 0, 3.0, 0, 0, 0]))
            obs = b.read()
            assert np.abs(obs.q - q_prev).max() / b.dt <= ur5e.JOINT_SPEED_LIMIT + 1e-3
            q_prev = obs.q
        assert np.linalg.norm(obs.tcp_twist[:3]) <= b.conf.speed_cap + 1e-3


def test_speedl_turns_about_the_tcp():
    """speedL's twist is the TCP's: a pure turn of the wrist (0.3 rad/s about base x for
    0.2 s, 0.06 rad) leaves the TCP where it was, within 0.3 mm. (Its Jacobian was once
    taken 65 mm short of the TCP: the same turn then moved the TCP by 0.065 m x 0.06 rad =
    3.9 mm.)"""
    with make() as b:
        b.reset(0)
        p0 = b.read().tcp_pose[:3].copy()
        turn = np.array([0, 0, 0, 0.3, 0, 0])
        for _ in range(100):
            b.command(turn)
        for _ in range(20):
            b.command(np.zeros(6))
        obs = b.read()
        turned = np.linalg.norm(rotvec_to_matrix(obs.tcp_pose[3:]) @ [0, 0, 1] - [0, 0, -1])
        assert turned == pytest.approx(0.06, rel=0.1)
        assert np.linalg.norm(obs.tcp_pose[:3] - p0) < 0.3e-3


def test_grasp_lift_press_and_release():
    """Grasp through physics: lifting a 1.5 kg payload changes f_z by -m g within 2 % once
    still and the gripper reports the object; pressed down on the table it reads the contact
    (upward force: the payload seems lighter than nothing); opening at waypoint 6 drops it on
    the shelf board."""
    m = 1.5
    task = TaskConf()
    wp = np.asarray(task.waypoints)
    with make(mass=m) as b:
        b.reset(0)
        goto(b, wp[2], 2.0)
        empty = mean_wrench(b)
        obs = hold(b, 0.6, "close")
        assert obs.gripper.object_detected and obs.gripper.closed
        assert obs.gripper.opening_m == pytest.approx(0.05, abs=2e-3)
        # press down 1 mm on the table while holding the payload
        goto(b, wp[2] - [0, 0, 0.001], 0.2)
        pressed = mean_wrench(b)
        assert pressed[2] > empty[2] + 1.0 and "table" in b.read().contacts
        goto(b, wp[3], 2.5)
        lifted = mean_wrench(b, 50)
        assert lifted[2] - empty[2] == pytest.approx(-m * G, rel=0.02)
        assert not b.read().contacts
        goto(b, wp[4], 1.5)
        goto(b, wp[5], 1.5)
        obs = hold(b, 0.6, "open")
        assert not obs.gripper.object_detected
        pos, _ = pb.getBasePositionAndOrientation(b.body_ids["payload"], physicsClientId=b.client_id)
        scene = b.conf.scene
        assert pos[2] == pytest.approx(scene.board_top_z + 0.025, abs=2e-3)
        assert "shelf" in obs.contacts
        assert obs.wrench_base[2] == pytest.approx(-GRIPPER_WEIGHT, rel=0.01)


def test_sagging_payload_strikes_board_edge():
    """A payload carried 2 cm too low strikes the board's front edge (contact "shelf") and the
    FT sensor feels the impact (a force against the motion, -x)."""
    wp = np.asarray(TaskConf().waypoints)
    with make() as b:
        b.reset(0)
        goto(b, wp[2], 2.0)
        hold(b, 0.6, "close")
        low = wp[4] - [0, 0, 0.02]
        goto(b, low, 2.5)
        hit = False
        for _ in range(600):
            b.command(np.array([0.05, 0, 0, 0, 0, 0]))
            obs = b.read()
            if "shelf" in obs.contacts:
                hit = True
                break
        assert hit and obs.tcp_pose[0] < b.conf.scene.shelf_front_x
        for _ in range(5):
            b.command(np.array([0.05, 0, 0, 0, 0, 0]))
        assert b.read().wrench_base[0] < -1.0


def test_arm_too_high_strikes_crossbar():
    """The crossbar leaves slot_clearance above the arm at the waypoint-6 height: 5 mm higher
    is free, 3 cm higher the arm strikes it (contact "crossbar")."""
    wp = np.asarray(TaskConf().waypoints)
    with make() as b:
        b.reset(0)
        obs = goto(b, wp[4] + [0, 0, 0.005], 1.5)
        obs = goto(b, wp[5] + [0, 0, 0.005], 1.5)
        assert "crossbar" not in obs.contacts
        hit = False
        for _ in range(400):
            b.command(np.array([0, 0, 0.05, 0, 0, 0]))
            if "crossbar" in b.read().contacts:
                hit = True
                break
        assert hit
        assert b.read().tcp_pose[2] - wp[5][2] < b.conf.scene.slot_clearance + 0.01


def test_two_backends_coexist():
    """Two backends in one process do not disturb each other (separate physics clients): the
    one that moves rises, the other stays where reset put it. (The cost of a tick is measured
    by ``python -m runners.bench --only trial``, never asserted here.)"""
    with make() as a, make() as c:
        a.reset(0)
        z_c = c.reset(0).tcp_pose[2]
        for _ in range(10):
            a.command(np.array([0, 0, 0.05, 0, 0, 0]))
            c.command(np.zeros(6))
        assert a.read().tcp_pose[2] - z_c > 1e-4
        assert abs(c.read().tcp_pose[2] - z_c) < 1e-5


def test_dls_solves_the_damped_normal_equations():
    """dls (a Cholesky solve written out in floats) equals J^T (J J^T + lambda^2 I)^-1 v on
    random arm Jacobians given column by column; a non-finite Jacobian raises."""
    from admitsim.backends.sim import DLS_DAMPING, dls

    rng = np.random.default_rng(3)
    for _ in range(20):
        j = rng.standard_normal((6, 6))
        v = rng.standard_normal(6)
        want = j.T @ np.linalg.solve(j @ j.T + DLS_DAMPING**2 * np.eye(6), v)
        got = dls(j.T.ravel().tolist(), v.tolist())
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12)
    # At a singularity (two equal rows) the damping keeps the answer finite and bounded.
    j[1] = j[0]
    qd = dls(j.T.ravel().tolist(), v.tolist())
    assert np.all(np.isfinite(qd)) and np.abs(qd).max() < 1e4
    j[2, 3] = np.nan
    with pytest.raises(FloatingPointError):
        dls(j.T.ravel().tolist(), v.tolist())


def test_quat_to_rotvec_is_the_quaternions_rotation():
    """quat_to_rotvec gives the quaternion's own rotation (its matrix within 1e-12) at random
    orientations and within microradians of pi, where the task's tool-down pose sits; away
    from pi it equals matrix_to_rotvec."""
    from admitsim.backends.sim import quat_to_rotvec
    from admitsim.frames import matrix_to_rotvec, rotvec_to_matrix

    rng = np.random.default_rng(5)
    quats = list(rng.standard_normal((200, 4)))
    for eps in (0.0, 1e-9, 1e-7, 1e-6, 3e-6, 1e-5):  # angle pi - 2 eps about a tilted axis
        axis = np.array([-1.0, 1e-4, -4e-6]) / np.linalg.norm([-1.0, 1e-4, -4e-6])
        quats.append(np.append(axis * np.cos(eps), np.sin(eps)))
    for quat in quats:
        quat = quat / np.linalg.norm(quat)
        r = quat_to_matrix(quat)
        rv = np.array(quat_to_rotvec(*quat))
        assert np.linalg.norm(rv) <= np.pi + 1e-12
        assert np.abs(rotvec_to_matrix(rv) - r).max() < 1e-12
        if np.linalg.norm(rv) < np.pi - 1e-3:
            assert np.allclose(rv, matrix_to_rotvec(r), atol=1e-12)


def test_a_reused_physics_client_runs_the_same_trial(tmp_path):
    """A closed backend leaves its DIRECT client to the process's idle pool and the next
    backend takes it instead of connecting (17-23 ms a trial). Experiment 3 on a client that
    has just run experiment 4 is the same, bit for bit, as on a new client."""
    import pandas as pd

    from admitsim.backends import pybullet_backend as pbb
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.trial import run_trial

    for cid in pbb._IDLE.pop(os.getpid(), []):
        pb.disconnect(physicsClientId=cid)
    exp3 = validate(compose(["exp=3"]))
    run_trial(exp3, tmp_path / "new", quiet=True)
    (first,) = pbb._IDLE[os.getpid()]
    run_trial(validate(compose(["exp=4"])), tmp_path / "exp4", quiet=True)
    run_trial(exp3, tmp_path / "reused", quiet=True)
    assert pbb._IDLE[os.getpid()] == [first]  # one client served all three
    a = pd.read_parquet(tmp_path / "new" / "timeseries.parquet").drop(columns="tick_wall_s")
    b = pd.read_parquet(tmp_path / "reused" / "timeseries.parquet").drop(columns="tick_wall_s")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
