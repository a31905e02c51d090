"""The MuJoCo backend: sensors checked against physics, grasp, speedL tracking, scene, and
agreement with the PyBullet scene. Skipped without the extra (pip install -e ".[mujoco]")."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from admitsim.backends.mujoco_backend import MujocoBackend, MujocoConf
from admitsim.config import PayloadConf, SensorConf, TaskConf
from admitsim.frames import G
from admitsim.robots import ur5e

pytestmark = pytest.mark.sim

NO_NOISE = SensorConf(force_noise_std=0.0, torque_noise_std=0.0, accel_noise_std=0.0)
GRIPPER_WEIGHT = ur5e.GRIPPER.mass * G


def make(mass: float = 1.5, noise: bool = False, **kw) -> MujocoBackend:
    conf = MujocoConf(sensor=SensorConf() if noise else NO_NOISE, **kw)
    return MujocoBackend(conf, PayloadConf(mass=mass), TaskConf())


def goto(b, target, seconds: float, gripper=None, gain: float = 5.0):
    """Drive the TCP to ``target`` with a P law on position (orientation left alone)."""
    for k in range(int(round(seconds / b.dt))):
        v = np.zeros(6)
        v[:3] = np.clip(gain * (np.asarray(target) - b.read().tcp_pose[:3]), -0.25, 0.25)
        b.command(v, gripper if k == 0 else None)
    return b.read()


def hold(b, seconds: float, gripper=None):
    return goto(b, b.read().tcp_pose[:3], seconds, gripper)


def mean_wrench(b, n: int = 25) -> np.ndarray:
    out = []
    for _ in range(n):
        b.command(np.zeros(6))
        out.append(b.read().wrench_base)
    return np.mean(out, axis=0)


def test_import_loads_no_engine():
    """Importing the module (as validating a config does, for its schema) imports neither
    MuJoCo nor PyBullet."""
    code = ("import sys, admitsim.backends.mujoco_backend, admitsim.backends.pybullet_backend;"
            "print('mujoco' in sys.modules, 'pybullet' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_still_arm_reads_gripper_weight():
    """With the arm still, the FT reading is the gripper's weight, pointing down in the base
    frame (f_z = -m g, the sign of UR's actual_TCP_force), within 0.1 %, no torque about the
    TCP, and the accelerometer reads +g up."""
    with make() as b:
        obs = b.reset(0)
        w = mean_wrench(b)
        assert w[2] == pytest.approx(-GRIPPER_WEIGHT, rel=1e-3)
        assert np.abs(w[:2]).max() < 1e-3 * GRIPPER_WEIGHT
        assert np.abs(w[3:]).max() < 1e-3
        assert np.allclose(obs.accel_base, [0, 0, G], atol=1e-3)


def test_hanging_offset_mass_force_and_torque():
    """A 2 kg mass welded to the gripper 5 cm / 3 cm off the tool axis at TCP height: the force
    grows by its weight and the torque about the TCP equals r x F, both within 1 %, in the base
    frame; in the tool frame the torque is about the flange. This pins down the sign and the
    frame of MuJoCo's force and torque sensors."""
    with make(mass=2.0) as b:
        b.reset(0)
        m, d = b.model, b.data
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ft")
        rot, o = d.site_xmat[site].reshape(3, 3).copy(), d.site_xpos[site].copy()
        pos = o + rot @ np.array([0.05, 0.03, ur5e.GRIPPER.tcp_z])
        adr = b._payload_qadr
        d.qpos[adr:adr + 3] = pos
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        b._set_held(True)  # the grasp weld, made where the mass is now
        hold(b, 0.3)
        w = mean_wrench(b)
        obs = b.read()
        tcp = obs.tcp_pose[:3]
        f_mass = np.array([0.0, 0.0, -2.0 * G])
        expect_tau = np.cross(pos - tcp, f_mass)
        assert w[2] == pytest.approx(-GRIPPER_WEIGHT - 2.0 * G, rel=0.01)
        assert np.abs(w[:2]).max() < 0.05
        assert np.abs(w[3:] - expect_tau).max() < 0.01 * np.linalg.norm(expect_tau) + 1e-3
        c_grip = o + rot @ np.array([0.0, 0.0, ur5e.GRIPPER.body_size[2] / 2])
        tau_flange = rot.T @ (np.cross(pos - o, f_mass)
                              + np.cross(c_grip - o, [0.0, 0.0, -ur5e.GRIPPER.body_mass * G]))
        assert np.abs(obs.wrench_tool[3:] - tau_flange).max() < 0.02


def test_accelerometer_reads_vertical_acceleration_plus_gravity():
    """The accelerometer reads p'' - g: 9.81 + a while the TCP speeds up upward at the speedL
    acceleration a (2 m/s² here), within 1 %, in base and tool frames; the force follows
    Newton (the gripper's mass times the specific force)."""
    with make(acceleration=2.0) as b:
        b.reset(0)
        readings = []
        for _ in range(25):  # 50 ms of ramp at 2 m/s² up to 0.1 m/s
            b.command(np.array([0, 0, 0.2, 0, 0, 0]))
            readings.append(b.read())
        mid = np.mean([o.accel_base for o in readings[5:20]], axis=0)
        assert mid[2] == pytest.approx(G + 2.0, rel=0.01)
        assert np.abs(mid[:2]).max() < 0.05
        tool = np.mean([o.accel_tool for o in readings[5:20]], axis=0)
        assert tool[2] == pytest.approx(-(G + 2.0), rel=0.01)  # tool z points down
        f = np.mean([o.wrench_base[2] for o in readings[5:20]])
        assert f == pytest.approx(-ur5e.GRIPPER.mass * (G + 2.0), rel=0.01)


def test_speedl_tracking_and_limits(capsys):
    """speedL: a 0.05 m/s step in x reaches 63 % within 10 ms and 98 % within 15 ms (the 5 m/s²
    ramp, the motors reach a joint velocity within one step); the speed cap holds; joint
    speeds never exceed pi rad/s."""
    with make() as b:
        b.reset(0)
        vx = []
        for _ in range(30):
            b.command(np.array([0.05, 0, 0, 0, 0, 0]))
            vx.append(b.read().tcp_twist[0])
        vx = np.array(vx)
        t63 = (np.argmax(vx >= 0.63 * 0.05) + 1) * b.dt
        t98 = (np.argmax(vx >= 0.98 * 0.05) + 1) * b.dt
        with capsys.disabled():
            print(f"\nMuJoCo speedL step 0.05 m/s: t63 = {t63 * 1e3:.0f} ms, "
                  f"t98 = {t98 * 1e3:.0f} ms")
        assert t63 <= 0.010 and t98 <= 0.015
        assert abs(vx[-1] - 0.05) < 1e-3
        q_prev = b.read().q
        for _ in range(200):
            b.command(np.array([0, 0, 3.0, 0, 0, 0]))
            obs = b.read()
            assert np.abs(obs.q - q_prev).max() / b.dt <= ur5e.JOINT_SPEED_LIMIT + 1e-3
            q_prev = obs.q
        assert np.linalg.norm(obs.tcp_twist[:3]) <= b.conf.speed_cap + 1e-3


def test_grasp_lift_press_and_release():
    """Grasp through physics (the weld is made when both pads touch): lifting a 1.5 kg payload
    changes f_z by -m g within 1 % once still and the gripper reports the object; pressed down
    on the table it reads the contact (an upward force); opening at waypoint 6 drops it on the
    shelf board. Meanwhile the arm's joint torques stay below the UR5e's limits (the MuJoCo
    motors are not clamped at them)."""
    m_payload = 1.5
    wp = np.asarray(TaskConf().waypoints)
    with make(mass=m_payload) as b:
        b.reset(0)
        peak = np.zeros(6)

        def track(obs):
            np.maximum(peak, np.abs(b.data.actuator_force[:6]), out=peak)
            return obs

        track(goto(b, wp[2], 2.0))
        empty = mean_wrench(b)
        obs = track(hold(b, 0.6, "close"))
        assert obs.gripper.object_detected and obs.gripper.closed
        assert obs.gripper.opening_m == pytest.approx(0.05, abs=2e-3)
        goto(b, wp[2] - [0, 0, 0.001], 0.2)
        pressed = mean_wrench(b)
        assert pressed[2] > empty[2] + 1.0 and "table" in b.read().contacts
        track(goto(b, wp[3], 2.5))
        lifted = mean_wrench(b, 50)
        assert lifted[2] - empty[2] == pytest.approx(-m_payload * G, rel=0.01)
        assert not b.read().contacts
        track(goto(b, wp[4], 1.5))
        track(goto(b, wp[5], 1.5))
        obs = hold(b, 0.6, "open")
        assert not obs.gripper.object_detected
        scene = b.conf.scene
        assert b.payload_position()[2] == pytest.approx(scene.board_top_z + 0.025, abs=2e-3)
        assert "shelf" in obs.contacts
        assert obs.wrench_base[2] == pytest.approx(-GRIPPER_WEIGHT, rel=0.01)
        assert np.all(peak < np.array(ur5e.TORQUE_LIMITS)), peak


def test_arm_too_high_strikes_crossbar():
    """The crossbar leaves slot_clearance above the arm at the waypoint-6 height: 5 mm higher
    is free, 3 cm higher the arm strikes it (contact "crossbar")."""
    wp = np.asarray(TaskConf().waypoints)
    with make() as b:
        b.reset(0)
        goto(b, wp[4] + [0, 0, 0.005], 1.5)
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


def test_push_on_the_gripper_reads_force_and_torque():
    """A 10 N push along +x on the gripper's centre of mass (apply_external_force, one control
    period at a time) reads +10 N in x on the sensor (what the tool side exerts on the robot)
    and a torque about the TCP of r x F, r from the TCP up to the gripper's centre of mass."""
    with make() as b:
        b.reset(0)
        hold(b, 0.1)
        out = []
        for _ in range(50):
            b.apply_external_force("gripper", np.array([10.0, 0.0, 0.0]))
            b.command(np.zeros(6))
            out.append(b.read().wrench_base)
        w = np.mean(out[25:], axis=0)
        r = np.array([0.0, 0.0, ur5e.GRIPPER.tcp_z - ur5e.GRIPPER.body_size[2] / 2])  # tool down
        assert w[0] == pytest.approx(10.0, rel=0.01)
        assert np.abs(w[3:] - np.cross(r, [10.0, 0.0, 0.0])).max() < 0.02


def test_same_scene_as_pybullet():
    """Both engines build the same scene from the same keys: the same crossbar height, the TCP
    at waypoint 1 within 0.2 mm, the same gripper weight within 0.1 %."""
    pytest.importorskip("pybullet")
    from admitsim.backends.pybullet_backend import PyBulletBackend, PyBulletConf

    with make() as mj, PyBulletBackend(PyBulletConf(sensor=NO_NOISE), PayloadConf(),
                                       TaskConf()) as pb:
        a, c = mj.reset(0), pb.reset(0)
        assert mj.info()["crossbar_underside_z"] == pb.info()["crossbar_underside_z"]
        assert np.abs(a.tcp_pose[:3] - c.tcp_pose[:3]).max() < 2e-4
        assert np.abs(a.tcp_pose[:3] - TaskConf().waypoints[0]).max() < 2e-4
        assert a.wrench_base[2] == pytest.approx(c.wrench_base[2], rel=1e-3)


def test_a_cached_model_runs_the_same_trial(tmp_path):
    """A trial's compiled model is kept per process (``cached_model``) and the next backend
    of the same configs gets a copy of it instead of compiling: a backend writes into its
    model (the grasp weld's pose, the payload's contact bits), so the copy must be its own.
    Experiment 3 on a cached model, after a trial that grasped on the same model, is the same
    bit for bit as on a newly compiled one."""
    import pandas as pd

    from admitsim.backends import mujoco_backend as mjb
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.trial import run_trial

    mjb._MODELS.clear()
    exp3 = validate(compose(["exp=3", "backend=mujoco"]))
    run_trial(exp3, tmp_path / "new", quiet=True)
    (master,) = mjb._MODELS.values()
    fresh = mjb.build_model(exp3.backend, exp3.payload, exp3.task)
    # The grasp was made in a copy only: the kept model is the compiled one.
    assert np.array_equal(master.eq_data, fresh.eq_data)
    assert np.array_equal(master.geom_contype, fresh.geom_contype)
    run_trial(exp3, tmp_path / "cached", quiet=True)
    assert list(mjb._MODELS.values()) == [master]  # no second compile
    a = pd.read_parquet(tmp_path / "new" / "timeseries.parquet").drop(columns="tick_wall_s")
    b = pd.read_parquet(tmp_path / "cached" / "timeseries.parquet").drop(columns="tick_wall_s")
    assert a["object_detected"].any()  # the trial grasped: its model's weld was written
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    other = validate(compose(["exp=3", "backend=mujoco", "payload.mass=4.0"]))
    mjb.MujocoBackend(other.backend, other.payload, other.task).close()
    assert len(mjb._MODELS) == 2  # another payload: its own model
