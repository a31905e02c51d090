"""Off-centre payloads (issue 17, part 1): the FT sensor's torque against the weight's moment.

Signs (admitsim/backends/base.py): ``wrench_base`` is what the tool side exerts on the robot,
base frame, torque about the TCP. A payload of mass m held still pulls on the robot with its
weight ``f = (0, 0, -m g)`` acting at its centre of mass ``p_tcp + r_base``, with
``r_base = R_tcp @ payload.com_offset_m`` (``R_tcp``: tool frame -> base frame). So the
sensor reads, beyond the gripper's own weight, ``f`` and the moment about the TCP
``tau = r_base x f``. For the preset's bar (r = 0.1 m along the tool x = base x, tool down):
``tau = (0, +0.1 m g, 0) = (0, +1.47, 0)`` N·m, the bar's far end pulling the tool about +y.

The gripper's own contribution is taken from the model at the same pose (the housing's and the
fingers' masses at their centres of mass, as PyBullet has them), not from the sensor. The
reading itself is PyBullet's joint force-torque sensing (the backend's ``ft_sensor_joint``).

Each physics test starts the arm at the grasp waypoint (a two-waypoint task: grasp, lift),
closes the gripper (0.5 s), lifts 0.1 m and turns the wrist if asked (1.4 s), lets the arm
settle (0.12 s) and averages 40 still ticks: 1050 simulated ticks, about 2 s a test with the
scene's loading (the preset's whole trial: 3.5 s).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as pb
import pytest

from admitsim.backends.pybullet_backend import PyBulletBackend, PyBulletConf
from admitsim.backends.sim import SceneConf
from admitsim.cli import compose
from admitsim.config import ConfigError, PayloadConf, SensorConf, TaskConf, validate
from admitsim.frames import G, matrix_to_rotvec, quat_to_matrix, rotvec_to_matrix
from admitsim.robots import ur5e

pytestmark = pytest.mark.sim

NO_NOISE = SensorConf(force_noise_std=0.0, torque_noise_std=0.0, accel_noise_std=0.0)
GRASP = [0.40, -0.15, 0.025]  # the default task's grasp waypoint (the cube's centre)
R_DOWN = ur5e.tool_down_pose(np.zeros(3))[:3, :3]
#: A wrist turn while holding: 40 degrees about the base z, then 20 degrees about the base x,
#: so that r_base has a vertical part and the gripper's own centre of mass leaves the TCP's
#: vertical (its own torque about the TCP is then 0.44 N·m).
TURNED = rotvec_to_matrix([np.radians(20), 0, 0]) @ rotvec_to_matrix([0, 0, np.radians(40)])
#: The crossbar where the default task puts it: the two-waypoint task of these tests would
#: put it on its own path from the grasp to the lift, under the board.
CROSSBAR_Z = 0.6
#: The default scene.
BIN = SceneConf(crossbar_underside_z=CROSSBAR_Z)
#: The preset's scene (conf/scenario/offcentre.yaml): a 0.30 m bin centred 0.1 m further out.
BIN_OUT = SceneConf(bin_center=[0.50, -0.15], bin_size=[0.30, 0.20, 0.04], shelf_depth=0.32,
                    crossbar_underside_z=CROSSBAR_Z)
#: A 0.30 m bin centred 0.05 m nearer the robot, for a bar pointing back (x < 0).
BIN_IN = SceneConf(bin_center=[0.35, -0.15], bin_size=[0.30, 0.20, 0.04],
                   crossbar_underside_z=CROSSBAR_Z)


def held_still(payload: PayloadConf, scene: SceneConf, turn: np.ndarray | None = None):
    """Grasp ``payload`` at the grasp waypoint, lift it 0.1 m, turn the tool to
    ``turn @ R_DOWN`` (base frame), hold. Returns the mean still ``wrench_base`` (6,),
    ``R_tcp`` (3, 3: tool -> base), the gripper's own torque about the TCP from its model
    (3,), the payload's centre of mass relative to the TCP in the tool frame (3,), from
    PyBullet's body, and the same as the backend reports it (``payload_com_grasp_m``: its
    mean while held away from every surface)."""
    task = TaskConf(waypoints=[GRASP, [GRASP[0], GRASP[1], GRASP[2] + 0.1]],
                    grasp_waypoint=1, release_waypoint=2)
    conf = PyBulletConf(sensor=NO_NOISE, scene=scene)
    target_r = (np.eye(3) if turn is None else turn) @ R_DOWN
    with PyBulletBackend(conf, payload, task, visuals=False) as b:
        b.reset(0)
        cid, rob = b.client_id, b.body_ids["robot"]

        def move(p, ticks, gripper=None, target_r=R_DOWN):
            for k in range(ticks):
                obs = b.read()
                r_now = quat_to_matrix(pb.getLinkState(rob, 6, physicsClientId=cid)[5])
                v = np.zeros(6)
                v[:3] = np.clip(10.0 * (np.asarray(p) - obs.tcp_pose[:3]), -0.25, 0.25)
                v[3:] = np.clip(10.0 * matrix_to_rotvec(target_r @ r_now.T), -1.0, 1.0)
                b.command(v, gripper if k == 0 else None)

        move(GRASP, 250, "close")
        assert b.read().gripper.object_detected
        lift = task.waypoints[1]
        move(lift, 700, target_r=target_r)  # lift and turn
        for _ in range(60):  # then let go of the P law: the reading is steady
            b.command(np.zeros(6))
        # At rest but for the slow creep of PyBullet's velocity motors under the load
        # (about 1 mm/s, 0.01 rad/s): a constant velocity, which adds no force.
        twist = b.read().tcp_twist
        assert np.abs(twist[:3]).max() < 5e-3 and np.abs(twist[3:]).max() < 2e-2
        samples = []
        for _ in range(40):
            b.command(np.zeros(6))
            samples.append(b.read().wrench_base)
        w = np.mean(samples, axis=0)
        tcp = b.read().tcp_pose[:3]
        ls = pb.getLinkState(rob, 6, computeForwardKinematics=1, physicsClientId=cid)
        r_tcp = quat_to_matrix(ls[5])
        tau_grip = np.zeros(3)
        for j in (6, 7, 8):  # the gripper housing and its two fingers
            c = np.array(pb.getLinkState(rob, j, computeForwardKinematics=1,
                                         physicsClientId=cid)[0])
            m_j = pb.getDynamicsInfo(rob, j, physicsClientId=cid)[0]
            tau_grip += np.cross(c - tcp, [0.0, 0.0, -m_j * G])
        com = np.array(pb.getBasePositionAndOrientation(b.body_ids["payload"],
                                                        physicsClientId=cid)[0])
        assert np.abs(r_tcp - target_r).max() < 0.01  # the turn was made
        truth = np.asarray(b.run_stats()["payload_com_grasp_m"])
        return w, r_tcp, tau_grip, r_tcp.T @ (com - tcp), truth


CASES = {
    "bar_0.1x_down": (PayloadConf(shape="bar", com_offset_m=[0.1, 0.0, 0.0]), BIN_OUT, None),
    "bar_0.1x_turned": (PayloadConf(shape="bar", com_offset_m=[0.1, 0.0, 0.0]), BIN_OUT,
                        TURNED),
    "bar_-0.08x_down": (PayloadConf(shape="bar", com_offset_m=[-0.08, 0.0, 0.0], mass=2.5),
                        BIN_IN, None),
    "loaded_cube_turned": (PayloadConf(com_offset_m=[0.02, -0.02, 0.02], mass=3.0), BIN, TURNED),
}


@pytest.mark.parametrize("name", list(CASES))
def test_torque_is_the_moment_of_the_weight_at_the_centre_of_mass(name, capsys):
    """Held still, the sensor's torque about the TCP minus the gripper's own equals
    ``r_base x (0, 0, -m g)`` with ``r_base = R_tcp @ com_offset_m``, within 1 % of its size;
    the force is the payload's weight, ``-m g`` along z within 1 % (beyond the gripper's);
    and the scene put the centre of mass where the config says, within 1 mm."""
    payload, scene, turn = CASES[name]
    w, r_tcp, tau_grip, com_tool, truth = held_still(payload, scene, turn)
    m = payload.mass
    f = np.array([0.0, 0.0, -m * G])
    expect = np.cross(r_tcp @ np.asarray(payload.com_offset_m), f)
    tau = w[3:] - tau_grip
    err = np.linalg.norm(tau - expect) / np.linalg.norm(expect)
    err_true = np.linalg.norm(tau - np.cross(r_tcp @ com_tool, f)) / np.linalg.norm(expect)
    with capsys.disabled():
        print(f"\n{name}: tau - tau_gripper = {np.round(tau, 4)} N·m, r x m g = "
              f"{np.round(expect, 4)} N·m, error {100 * err:.2f} % ({100 * err_true:.2f} % "
              f"at the body's centre of mass {np.round(1000 * com_tool, 2)} mm) "
              f"(gripper's own {np.round(tau_grip, 4)} N·m); f_z {w[2]:.3f} N")
    assert np.abs(com_tool - payload.com_offset_m).max() < 1e-3
    # What the run's metrics give as the truth for the centre-of-mass estimate: the held
    # payload's, which the grasp keeps within 0.02 mm through the lift and the turn.
    assert np.abs(truth - com_tool).max() < 2e-5, 1000 * (truth - com_tool)
    assert err < 0.01
    f_payload = w[:3] + np.array([0.0, 0.0, ur5e.GRIPPER.mass * G])
    assert f_payload[2] == pytest.approx(-m * G, rel=0.01)
    assert np.abs(f_payload[:2]).max() < 0.01 * m * G


@pytest.mark.parametrize("turn,floor", [(None, 1e-3), (TURNED, 1e-2)], ids=["down", "turned"])
def test_centred_cube_reads_no_payload_torque(turn, floor, capsys):
    """The paper's cube, centred between the fingers, adds its weight and no torque beyond
    the gripper's own: under 1 mN·m tool down; under 10 mN·m turned, where the reading has a
    floor of its own of 8 mN·m (PyBullet mis-reports the prismatic fingers' load held
    sideways, see admitsim/robots/ur5e.py; the same 8 mN·m is in every turned case above,
    under their 1 %)."""
    w, _, tau_grip, com_tool, _ = held_still(PayloadConf(), BIN, turn)
    with capsys.disabled():
        print(f"\ncentred cube: tau - tau_gripper = {np.round(w[3:] - tau_grip, 4)} N·m")
    assert np.abs(w[3:] - tau_grip).max() < floor
    assert np.abs(com_tool).max() < 1e-3
    assert w[2] + ur5e.GRIPPER.mass * G == pytest.approx(-1.5 * G, rel=0.01)


def test_scene_places_the_bar_along_the_offset():
    """At rest the bar lies on the table along the base x (tool x, tool down): 2 |r| +
    size_x long, its centre of mass r ahead of the grasp waypoint, the grasped end size_x / 2
    behind it; the loaded cube is the paper's box with its centre of mass shifted inside."""
    from admitsim.backends.sim import scene_layout

    task = TaskConf()
    bar = scene_layout(PyBulletConf(scene=BIN_OUT), PayloadConf(shape="bar",
                                                                com_offset_m=[0.1, 0, 0]), task)
    assert bar.payload.half == pytest.approx((0.125, 0.025, 0.025))
    assert bar.payload.center == pytest.approx((0.50, -0.15, 0.025))
    assert bar.payload_com == pytest.approx((0.50, -0.15, 0.025))
    cube = scene_layout(PyBulletConf(), PayloadConf(com_offset_m=[0.01, 0.02, 0.005]), task)
    assert cube.payload.center == pytest.approx((0.40, -0.15, 0.025))
    assert cube.payload_com == pytest.approx((0.41, -0.17, 0.02))  # tool y, z = base -y, -z


@pytest.mark.parametrize("overrides,key", [
    (["payload.shape=sphere"], "payload.shape"),
    (["payload.com_offset_m=[0.1,0]"], "payload.com_offset_m"),
    (["payload.com_offset_m=[0.5,0,0]", "payload.shape=bar"], "payload.com_offset_m[0]"),
    (["payload.com_offset_m=[0.1,0,0]"], "payload.com_offset_m"),  # beyond the cube
    (["payload.shape=bar", "payload.com_offset_m=[0.1,0.02,0]"], "payload.com_offset_m"),
    (["payload.shape=bar", "payload.com_offset_m=[0.1,0,0]"], "payload.com_offset_m"),  # bin
])
def test_bad_payload_is_one_line_naming_the_key(overrides, key):
    """A shape or offset the scene cannot build is refused in one line naming the key."""
    with pytest.raises(ConfigError) as err:
        validate(compose(overrides))
    assert err.value.key == key, str(err.value)
    assert "\n" not in str(err.value)


def test_preset_validates_and_the_default_is_the_paper_cube():
    """+scenario=offcentre is the 1.5 kg bar at 0.1 m in the widened bin; without it the
    payload is the centred cube."""
    conf = validate(compose(["+scenario=offcentre"]))
    assert (conf.payload.shape, conf.payload.com_offset_m, conf.payload.mass) == \
        ("bar", [0.1, 0.0, 0.0], 1.5)
    default = validate(compose([])).payload
    assert dataclasses.astuple(default)[3:] == ("cube", [0.0, 0.0, 0.0])


def test_offcentre_preset_trial_completes(tmp_path, capsys):
    """Experiment 3 with the off-centre bar: all six waypoints, no collision, the spring's
    sag compensated (under the paper's 3.5 mm threshold) and the mass estimated within 2 %
    (the torque does not disturb the force-only estimator)."""
    from admitsim.trial import run_trial

    m = run_trial(validate(compose(["exp=3", "+scenario=offcentre"])), tmp_path, quiet=True)
    with capsys.disabled():
        print(f"\noffcentre exp 3: completed {m['completed']}, sag {m['sag_mm']:.2f} mm, "
              f"mass {m['mass_estimate_kg']:.4f} kg, RMSE z {m['rmse_z_mm']:.2f} mm")
    assert m["completed"] and m["failure_reason"] is None
    assert m["waypoints_reached"] == 6
    assert m["sag_mm"] < 3.5
    assert m["mass_estimate_kg"] == pytest.approx(1.5, rel=0.02)


@pytest.mark.parametrize("payload,scene", [
    (PayloadConf(shape="bar", com_offset_m=[0.1, 0.0, 0.0]), BIN_OUT),
    (PayloadConf(com_offset_m=[0.02, -0.02, 0.02], mass=3.0), BIN),
], ids=["bar_0.1x", "loaded_cube"])
def test_mujoco_reads_the_same_moment(payload, scene, capsys):
    """The MuJoCo scene builds the same payloads: held still tool down, its torque about the
    TCP is ``r_base x (0, 0, -m g)`` within 1 % (the gripper's own is nil there: its centre
    of mass is on the tool axis, the fingers symmetric) and the force the payload's weight;
    the backend's truth for the centre-of-mass estimate is where the weld holds it."""
    pytest.importorskip("mujoco")
    from admitsim.backends.mujoco_backend import MujocoBackend, MujocoConf

    task = TaskConf(waypoints=[GRASP, [GRASP[0], GRASP[1], GRASP[2] + 0.1]],
                    grasp_waypoint=1, release_waypoint=2)
    with MujocoBackend(MujocoConf(sensor=NO_NOISE, scene=scene), payload, task) as b:
        b.reset(0)
        for k, (p, ticks) in enumerate(((GRASP, 250), (task.waypoints[1], 700))):
            for i in range(ticks):
                v = np.zeros(6)
                v[:3] = np.clip(10.0 * (np.asarray(p) - b.read().tcp_pose[:3]), -0.25, 0.25)
                b.command(v, "close" if (k, i) == (0, 0) else None)
        assert b.read().gripper.object_detected
        samples = []
        for _ in range(40):
            b.command(np.zeros(6))
            samples.append(b.read().wrench_base)
        w = np.mean(samples, axis=0)
        r_tcp = rotvec_to_matrix(b.read().tcp_pose[3:])
        # The truth the run's metrics give the estimate (payload_com_grasp_m), against the
        # payload body's centre of mass in the gripper body's frame, less the TCP's offset.
        d, g = b.data, b._grip_body
        own = (d.xmat[g].reshape(3, 3).T @ (d.xipos[b._payload_body] - d.xpos[g])
               - [0.0, 0.0, ur5e.GRIPPER.tcp_z])
        truth = np.asarray(b.run_stats()["payload_com_grasp_m"])
    assert np.abs(truth - own).max() < 2e-5, 1000 * (truth - own)
    assert np.abs(truth - payload.com_offset_m).max() < 1e-3
    f = np.array([0.0, 0.0, -payload.mass * G])
    expect = np.cross(r_tcp @ np.asarray(payload.com_offset_m), f)
    err = np.linalg.norm(w[3:] - expect) / np.linalg.norm(expect)
    with capsys.disabled():
        print(f"\nMuJoCo {payload.shape}: tau = {np.round(w[3:], 4)} N·m, r x m g = "
              f"{np.round(expect, 4)} N·m, error {100 * err:.2f} %")
    assert err < 0.01
    assert w[2] + ur5e.GRIPPER.mass * G == pytest.approx(-payload.mass * G, rel=0.01)
