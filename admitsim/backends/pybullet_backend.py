"""PyBullet backend: a UR5e with a 2F-140-like gripper picking a box from a bin onto a shelf.

The scene (base frame, m): a table whose top is z = 0 with the robot base at the origin; a bin
(four walls, no floor) around the payload, which rests on the table under the grasp waypoint;
a shelf board (front edge ``shelf_front_x``, top ``board_top_z``) on four legs; and a crossbar,
a separate body, above the board's front edge. The slot between board and crossbar is where a
sagging payload strikes the board's edge (contact ``"shelf"``).

Crossbar height. With the tool pointing down, the wrist and the end of the forearm sit about
0.3 m above the TCP, and on the way from waypoint 5 to 6 they pass over the board's front edge
(wrist 1 is 0.1 m behind the flange). A crossbar just above the gripper would therefore cut
through the wrist. It is placed instead ``slot_clearance`` above the highest point of the
arm + gripper geometry that passes under it (x within the crossbar's depth) while the TCP
moves from waypoint 5 to 6 at their height: about z = 0.60 m with the default task, i.e. the
arm clears it by 10 mm and an arm that rises more than that strikes it (contact
``"crossbar"``, reported for the payload *or* the robot touching it).
``scene.crossbar_underside_z`` overrides it.

Signals, and how they are made from the physics:

* Wrench: PyBullet's reaction of the FIXED joint ``ft_sensor_joint`` (flange -> gripper).
  Found by experiment against hanging masses (see tests): its force is what the *parent
  exerts on the child* (the support of the gripper, so minus the base.py convention), in the
  joint frame = flange frame; its torque has the same sign flip and is taken about the
  *child link's centre of mass*, not the joint origin (that is the torque quirk of bullet3
  #3204). So ``f = -r_f`` and ``tau_flange = -r_tau + c x f`` with ``c`` the gripper link's
  centre of mass in the flange frame. Measured errors against the weights: < 0.05 % in force
  and < 2e-4 N·m in torque (with 10 g fingers, see :mod:`admitsim.robots.ur5e`).
  ``wrench_tool`` is that wrench (flange frame, torque about the flange origin, as the sensor
  reports it); ``wrench_base`` is it rotated into the base frame with the torque moved to the
  TCP (UR's ``actual_TCP_force``). The gripper's own weight is in it
  (``wrench_includes_gripper = True``).
* Accelerometer: finite difference over one control period of the flange origin's velocity
  (PyBullet's link velocity), minus gravity: ``p'' - g``, +9.81 in z at rest, in the flange
  frame (``accel_tool``) and rotated into the base (``accel_base``). It lags by half a period.
* Grasp: the fingers close under position control with ``grip_force`` per finger; when both
  pads touch the payload a fixed constraint joins payload and gripper, its force capped at
  the friction limit ``2 mu grip_force``; it is removed on "open". The payload's weight and
  every contact on it reach the FT joint through that constraint.
* speedL: the commanded twist is limited in linear speed (``speed_cap``) and in acceleration
  (``acceleration``, m/s² on the linear part, rad/s² on the angular part), mapped to joint
  velocities by damped least squares on PyBullet's Jacobian at the TCP, scaled down uniformly
  to the joint speed limit (pi rad/s) and executed by PyBullet's velocity motors with the
  UR5e's joint torque limits. Tracking: the motors reach the joint velocity within one
  physics step, so the TCP velocity follows the command one control period late (a pure
  delay of 2 ms) plus the acceleration ramp: a 0.05 m/s step settles in 12 ms at 5 m/s²
  (10 ms ramp + 2 ms delay; 63 % in 8 ms). Measured in ``tests/test_pybullet_backend.py``.

Several backends can live in one process: each has its own physics client.
"""

from __future__ import annotations

import functools
import itertools
import math
import time

import numpy as np
import pybullet as p
from scipy.linalg import lapack as _lapack

from admitsim.backends.base import Backend, GripperCommand, GripperState, Observation
from admitsim.config import PayloadConf, PyBulletConf, TaskConf
from admitsim.frames import G, cap_norm
from admitsim.robots import ur5e
from admitsim.sensors import SensorModel

__all__ = ["PyBulletBackend", "crossbar_underside_z", "from_trial_conf"]

_ARM = list(range(6))
_FT = 6  # ft_sensor_joint: its child link is the gripper (flange frame)
_FINGERS = [7, 8]
_ALL_JOINTS = list(range(9))
_DLS_DAMPING = 2e-3  # damped least squares: negligible away from singularities
_DLS_EYE = _DLS_DAMPING**2 * np.eye(6)
_SETTLE_STEPS = 100  # physics steps before t = 0 so the payload rests and the sensor is still
_CROSSBAR_DEPTH = 0.03  # m along x, from the board's front edge inward
_WALL = 0.01  # m, bin wall thickness
_BOARD_THICKNESS = 0.02
_SHELF_WIDTH = 0.8  # m along y


def _dls(jacobian_rows, twist) -> np.ndarray:
    """Joint velocities of the six arm joints for a TCP twist, by damped least squares:
    ``qd = J^T (J J^T + lambda^2 I)^-1 v``.

    ``jacobian_rows`` are PyBullet's six rows (linear, then angular) over all of the robot's
    joints; the arm's are the first six columns. ``J J^T + lambda^2 I`` is symmetric positive
    definite, so one LAPACK Cholesky solve (``dposv``) does it: ``np.linalg.solve`` costs
    four times as much per tick, in its checks rather than its arithmetic.
    """
    jac = np.fromiter(itertools.chain.from_iterable(jacobian_rows), float, 6 * len(jacobian_rows[0]))
    jac = jac.reshape(6, -1)[:, :6]
    a = jac @ jac.T
    a += _DLS_EYE
    _, y, info = _lapack.dposv(a, twist)
    if info != 0:  # not positive definite: only a non-finite Jacobian gets here
        raise FloatingPointError(f"damped least squares failed (LAPACK dposv info={info})")
    return jac.T @ y


def _rotate(m, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``M v`` for a row-major 3x3 ``m`` (9 floats, as ``getMatrixFromQuaternion`` gives)."""
    return (m[0] * x + m[1] * y + m[2] * z, m[3] * x + m[4] * y + m[5] * z,
            m[6] * x + m[7] * y + m[8] * z)


def _rotate_t(m, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``M^T v`` for a row-major 3x3 ``m``: base frame -> tool frame for a rotation."""
    return (m[0] * x + m[3] * y + m[6] * z, m[1] * x + m[4] * y + m[7] * z,
            m[2] * x + m[5] * y + m[8] * z)


def crossbar_underside_z(conf: PyBulletConf, payload: PayloadConf, task: TaskConf) -> float:
    """Height of the crossbar's underside (m), see the module docstring.

    The arm's path is the straight line between the two waypoints before and at the release
    (5 and 6 in the paper's task). Cached: every trial of a sweep builds the same scene.
    """
    sc = conf.scene
    if sc.crossbar_underside_z is not None:
        return float(sc.crossbar_underside_z)
    i6 = task.release_waypoint - 1
    path = (tuple(task.waypoints[i6 - 1]), tuple(task.waypoints[i6]))
    return _highest_on_path(sc.shelf_front_x, float(payload.size[2]), path,
                            tuple(task.waypoints[0])) + sc.slot_clearance


@functools.lru_cache(maxsize=64)
def _highest_on_path(shelf_front_x: float, payload_h: float, path: tuple, start: tuple) -> float:
    x0, x1 = shelf_front_x, shelf_front_x + _CROSSBAR_DEPTH
    w5, w6 = np.asarray(path[0], float), np.asarray(path[1], float)
    top = max(w5[2], w6[2]) + payload_h / 2  # the payload's own top
    q = ur5e.inverse_kinematics(ur5e.tool_down_pose(np.asarray(start, float)), ur5e.HOME_SEED,
                                ur5e.GRIPPER.tcp_z)
    for s in np.linspace(0.0, 1.0, 29):
        q = ur5e.inverse_kinematics(ur5e.tool_down_pose(w5 + s * (w6 - w5)), q, ur5e.GRIPPER.tcp_z)
        for a, b, r in ur5e.collision_cylinders(q):
            pts = a + np.linspace(0.0, 1.0, 41)[:, None] * (b - a)
            near = (pts[:, 0] > x0 - r) & (pts[:, 0] < x1 + r)
            if near.any():
                top = max(top, float(pts[near, 2].max()) + r)
        corners = ur5e.gripper_corners(q)
        if corners[:, 0].min() < x1 and corners[:, 0].max() > x0:
            top = max(top, float(corners[:, 2].max()))
    return top


def _quat_to_rotvec(quat) -> tuple[float, float, float]:
    """Rotation vector of a PyBullet quaternion ``(x, y, z, w)``, angle in ``[0, pi]``.

    The same convention as :func:`admitsim.frames.matrix_to_rotvec` (tested equal), at a tenth
    of its cost per tick.
    """
    x, y, z, w = quat
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (0.0, 0.0, 0.0)
    angle = 2.0 * math.atan2(s, w)
    if math.pi - angle < 1e-6:
        # At pi both signs are the same rotation: pick matrix_to_rotvec's (largest axis
        # component positive).
        big = max((abs(x), 0, x), (abs(y), 1, y), (abs(z), 2, z))
        if big[2] < 0:
            x, y, z = -x, -y, -z
    k = angle / s
    return (x * k, y * k, z * k)


def _home_q(task: TaskConf) -> np.ndarray:
    return ur5e.inverse_kinematics(
        ur5e.tool_down_pose(np.asarray(task.waypoints[0], float)), ur5e.HOME_SEED, ur5e.GRIPPER.tcp_z
    )


class PyBulletBackend(Backend):
    """The simulated UR5e (see the module docstring).

    Parameters
    ----------
    conf : PyBulletConf
    payload : PayloadConf
        The payload's true mass, size and friction (the controller never sees them).
    task : TaskConf
        Waypoints: the arm starts at waypoint 1, the payload lies under ``grasp_waypoint``.
    """

    wrench_includes_gripper = True

    def __init__(self, conf: PyBulletConf, payload: PayloadConf, task: TaskConf) -> None:
        self.conf, self.payload_conf, self.task = conf, payload, task
        self.dt = float(conf.control_period_s)
        self.gripper_mass_kg = float(conf.gripper_mass)
        self._substeps = int(conf.physics_substeps)
        self._cid = p.connect(p.GUI if conf.gui else p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("pybullet: cannot connect (is another GUI open?)")
        self._closed_flag = False
        self._urdf = str(ur5e.urdf_path())
        self._q_home = _home_q(task)
        self._crossbar_z = crossbar_underside_z(conf, payload, task)
        self._sensor = SensorModel(conf.sensor, self.dt)
        self._tcp_z = ur5e.GRIPPER.tcp_z
        self._torque_limits = list(ur5e.TORQUE_LIMITS)
        self._obs: Observation | None = None
        self._physics_steps, self._physics_s = 0, 0.0
        self._grip_mu = float(payload.friction)  # pads have friction 1: combined = payload's

    # ------------------------------------------------------------------ lifecycle

    def reset(self, seed: int | None = None) -> Observation:
        if self._closed_flag:
            raise RuntimeError("reset() on a closed backend")
        cid = self._cid
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.dt / self._substeps,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        p.setGravity(0.0, 0.0, -G, physicsClientId=cid)
        if self.conf.gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=cid)
            p.resetDebugVisualizerCamera(1.3, 35, -25, [0.35, -0.15, 0.2], physicsClientId=cid)
        self._build_scene()
        self._rng = np.random.default_rng(seed)
        self._sensor.reset(self._rng)
        self._t_ticks = 0
        self._v_cmd = (0.0,) * 6  # the twist being executed (after the speedL limits)
        self._grip_cmd: GripperCommand = "open"
        self._grip_ticks = 0
        self._grasp: int | None = None
        self._contacts: frozenset[str] = frozenset()
        self._touch = (False, False)
        self._physics_steps, self._physics_s = 0, 0.0
        self._step(_SETTLE_STEPS)
        self._update_state(first=True)
        return self._obs

    def close(self) -> None:
        if self._closed_flag:
            return
        self._closed_flag = True
        try:
            if p.isConnected(physicsClientId=self._cid):
                p.disconnect(physicsClientId=self._cid)
        except p.error:
            pass

    def __del__(self) -> None:  # a forgotten close() must not leak a physics server
        try:
            self.close()
        except Exception:
            pass

    def info(self) -> dict:
        return {
            "backend": type(self).__name__,
            "pybullet_api": p.getAPIVersion(physicsClientId=self._cid) if not self._closed_flag else None,
            "dt": self.dt,
            "physics_substeps": self._substeps,
            "gripper_model_mass_kg": ur5e.GRIPPER.mass,
            "crossbar_underside_z": self._crossbar_z,
            "speed_cap": self.conf.speed_cap,
            "acceleration": self.conf.acceleration,
        }

    # ------------------------------------------------------------------ scene

    def _box(self, half, pos, rgba, mass=0.0, friction=1.0) -> int:
        cid = self._cid
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
        body = p.createMultiBody(mass, col, vis, basePosition=pos, physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=friction, linearDamping=0.0, angularDamping=0.0,
                         physicsClientId=cid)
        return body

    def _compound(self, boxes, rgba) -> int:
        """A static body made of boxes ``[(half_extents, center), ...]``."""
        cid = self._cid
        halves = [list(h) for h, _ in boxes]
        centers = [list(c) for _, c in boxes]
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(boxes), halfExtents=halves, collisionFramePositions=centers,
            physicsClientId=cid,
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * len(boxes), halfExtents=halves, visualFramePositions=centers,
            rgbaColors=[list(rgba)] * len(boxes), physicsClientId=cid,
        )
        return p.createMultiBody(0.0, col, vis, basePosition=[0, 0, 0], physicsClientId=cid)

    def _build_scene(self) -> None:
        cid, sc, pc = self._cid, self.conf.scene, self.payload_conf
        wp = np.asarray(self.task.waypoints, float)
        y_task = float(wp[self.task.release_waypoint - 1][1])

        table = self._box([0.8, 0.7, 0.025], [0.3, -0.1, -0.025], [0.62, 0.5, 0.36, 1])
        bx, by = sc.bin_center
        ix, iy, h = sc.bin_size
        w = _WALL / 2
        bin_ = self._compound(
            [
                ([ix / 2 + _WALL, w, h / 2], [bx, by + iy / 2 + w, h / 2]),
                ([ix / 2 + _WALL, w, h / 2], [bx, by - iy / 2 - w, h / 2]),
                ([w, iy / 2, h / 2], [bx + ix / 2 + w, by, h / 2]),
                ([w, iy / 2, h / 2], [bx - ix / 2 - w, by, h / 2]),
            ],
            [0.2, 0.5, 0.3, 1],
        )
        x0, d, top = sc.shelf_front_x, sc.shelf_depth, sc.board_top_z
        half_w = _SHELF_WIDTH / 2
        leg_h = (top - _BOARD_THICKNESS) / 2
        legs = [
            ([0.01, 0.01, leg_h], [x, y_task + s * (half_w - 0.01), leg_h])
            for x in (x0 + 0.01, x0 + d - 0.01)
            for s in (-1, 1)
        ]
        shelf = self._compound(
            [([d / 2, half_w, _BOARD_THICKNESS / 2], [x0 + d / 2, y_task, top - _BOARD_THICKNESS / 2])]
            + legs,
            [0.55, 0.4, 0.25, 1],
        )
        zc, tc = self._crossbar_z, sc.crossbar_thickness
        post_h = (zc + tc - top) / 2
        crossbar = self._compound(
            [([_CROSSBAR_DEPTH / 2, half_w, tc / 2], [x0 + _CROSSBAR_DEPTH / 2, y_task, zc + tc / 2])]
            + [
                ([_CROSSBAR_DEPTH / 2, 0.01, post_h], [x0 + _CROSSBAR_DEPTH / 2, y_task + s * (half_w - 0.01), top + post_h])
                for s in (-1, 1)
            ],
            [0.8, 0.15, 0.15, 1],
        )
        g = wp[self.task.grasp_waypoint - 1]
        sx, sy, sz = pc.size
        self._payload = self._box(
            [sx / 2, sy / 2, sz / 2], [g[0], g[1], sz / 2], [0.95, 0.55, 0.1, 1], pc.mass, pc.friction
        )
        self._names = {table: "table", bin_: "bin", shelf: "shelf", crossbar: "crossbar"}
        self._crossbar = crossbar

        rob = p.loadURDF(
            self._urdf, [0, 0, 0], useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        self._rob = rob
        for j in range(-1, 9):
            p.changeDynamics(rob, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for j in _FINGERS:
            p.changeDynamics(rob, j, lateralFriction=1.0, physicsClientId=cid)
        for j in (-1, 0):  # the base stands on the table: no contact between them
            p.setCollisionFilterPair(rob, table, j, -1, 0, physicsClientId=cid)
        for i, qi in enumerate(self._q_home):
            p.resetJointState(rob, i, float(qi), physicsClientId=cid)
        half_stroke = ur5e.GRIPPER.stroke / 2
        for j in _FINGERS:
            p.resetJointState(rob, j, half_stroke, physicsClientId=cid)
        p.setJointMotorControlArray(
            rob, _ARM, p.VELOCITY_CONTROL, targetVelocities=[0.0] * 6,
            forces=self._torque_limits, physicsClientId=cid,
        )
        self._finger_target(half_stroke)
        p.enableJointForceTorqueSensor(rob, _FT, 1, physicsClientId=cid)
        dyn = p.getDynamicsInfo(rob, _FT, physicsClientId=cid)
        self._c_grip_t = tuple(dyn[3])  # gripper link's centre of mass, flange frame
        if np.abs(np.array(dyn[4]) - [0, 0, 0, 1]).max() > 1e-9:
            raise RuntimeError("gripper inertial frame is rotated; the FT conversion assumes not")
        # calculateJacobian wants the point relative to the link's centre of mass.
        self._jac_point = [0.0, 0.0, self._tcp_z - float(self._c_grip_t[2])]

    def _finger_target(self, each: float) -> None:
        for j in _FINGERS:
            p.setJointMotorControl2(
                self._rob, j, p.POSITION_CONTROL, targetPosition=each, force=self.conf.grip_force,
                maxVelocity=self.conf.gripper_speed, physicsClientId=self._cid,
            )

    # ------------------------------------------------------------------ control

    def read(self) -> Observation:
        if self._obs is None:
            raise RuntimeError("read() before reset()")
        return self._obs

    def command(self, tcp_velocity: np.ndarray, gripper: GripperCommand = None) -> None:
        if self._obs is None or self._closed_flag:
            raise RuntimeError("command() before reset() or after close()")
        cid, rob = self._cid, self._rob
        if gripper is not None and gripper != self._grip_cmd:
            self._set_gripper(gripper)

        v = np.asarray(tcp_velocity, dtype=float)
        if v.shape != (6,):
            raise ValueError(f"tcp_velocity must be a (6,) array, got shape {v.shape}")
        vx, vy, vz, wx, wy, wz = v.tolist()
        if not math.isfinite(vx + vy + vz + wx + wy + wz):
            raise ValueError(f"tcp_velocity must be finite, got {v!r}")
        # speedL: speed cap, then acceleration limit on the commanded twist (plain floats: this
        # runs every tick).
        vx, vy, vz = cap_norm(vx, vy, vz, self.conf.speed_cap)
        step = self.conf.acceleration * self.dt
        cx, cy, cz, cwx, cwy, cwz = self._v_cmd
        dx, dy, dz = cap_norm(vx - cx, vy - cy, vz - cz, step)
        ex, ey, ez = cap_norm(wx - cwx, wy - cwy, wz - cwz, step)
        self._v_cmd = (cx + dx, cy + dy, cz + dz, cwx + ex, cwy + ey, cwz + ez)

        lin_j, ang_j = p.calculateJacobian(
            rob, _FT, self._jac_point, self._q_all, self._zeros8, self._zeros8, physicsClientId=cid
        )
        qd = _dls(lin_j + ang_j, self._v_cmd).tolist()
        peak = max(map(abs, qd))
        if peak > ur5e.JOINT_SPEED_LIMIT:
            qd = [x * (ur5e.JOINT_SPEED_LIMIT / peak) for x in qd]
        p.setJointMotorControlArray(
            rob, _ARM, p.VELOCITY_CONTROL, targetVelocities=qd, forces=self._torque_limits,
            physicsClientId=cid,
        )
        self._step(self._substeps)
        self._t_ticks += 1
        self._grip_ticks += 1
        self._update_state()

    def _step(self, n: int) -> None:
        """``n`` physics steps, timed: the engine's own share of a run (see run_stats)."""
        cid = self._cid
        t0 = time.perf_counter()
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
        self._physics_s += time.perf_counter() - t0
        self._physics_steps += n

    def run_stats(self) -> dict:
        """Physics steps of this run and the wall time spent inside ``stepSimulation`` (the
        floor under a simulated tick: the rest of a trial's wall time is the framework's)."""
        return {"physics_steps": self._physics_steps, "physics_wall_s": self._physics_s}

    def _set_gripper(self, cmd: GripperCommand) -> None:
        if cmd not in ("open", "close"):
            raise ValueError(f"gripper must be 'open', 'close' or None, got {cmd!r}")
        self._grip_cmd = cmd
        self._grip_ticks = 0
        if cmd == "close":
            self._finger_target(0.0)
        else:
            if self._grasp is not None:
                p.removeConstraint(self._grasp, physicsClientId=self._cid)
                self._grasp = None
                for j in _FINGERS:
                    p.setCollisionFilterPair(self._rob, self._payload, j, -1, 1,
                                             physicsClientId=self._cid)
            self._finger_target(ur5e.GRIPPER.stroke / 2)

    def _make_grasp(self) -> None:
        """Fix the payload to the gripper where it is now (both pads touch it)."""
        cid, rob = self._cid, self._rob
        ls = p.getLinkState(rob, _FT, computeForwardKinematics=1, physicsClientId=cid)
        pos, orn = p.getBasePositionAndOrientation(self._payload, physicsClientId=cid)
        inv_pos, inv_orn = p.invertTransform(ls[0], ls[1])
        rel_pos, rel_orn = p.multiplyTransforms(inv_pos, inv_orn, pos, orn)
        self._grasp = p.createConstraint(
            rob, _FT, self._payload, -1, p.JOINT_FIXED, [0, 0, 0], rel_pos, [0, 0, 0],
            parentFrameOrientation=rel_orn, physicsClientId=cid,
        )
        p.changeConstraint(
            self._grasp, maxForce=2.0 * self._grip_mu * self.conf.grip_force, physicsClientId=cid
        )
        # The squeeze is internal to gripper + payload: a real wrist sensor never sees it, but
        # PyBullet mis-reports the axial load of the prismatic fingers in the FT joint's
        # reaction (0.6 N and 0.15 N·m of error at 60 N). So once the constraint holds the
        # payload, the pads stop touching it and the fingers hold their position.
        js = p.getJointStates(rob, _FINGERS, physicsClientId=cid)
        for j, s in zip(_FINGERS, js):
            p.setCollisionFilterPair(rob, self._payload, j, -1, 0, physicsClientId=cid)
            p.setJointMotorControl2(rob, j, p.POSITION_CONTROL, targetPosition=s[0],
                                    force=self.conf.grip_force, physicsClientId=cid)

    # ------------------------------------------------------------------ state

    def _update_state(self, first: bool = False) -> None:
        cid, rob = self._cid, self._rob
        js = p.getJointStates(rob, _ALL_JOINTS, physicsClientId=cid)
        ls = p.getLinkState(rob, _FT, computeLinkVelocity=1, computeForwardKinematics=1,
                            physicsClientId=cid)
        if first:
            self._zeros8 = [0.0] * 8
        q = [s[0] for s in js]
        self._q_all = q[:6] + q[7:]

        # Contacts of the payload (one query), and of the robot with the crossbar.
        touch_l = touch_r = False
        names = set()
        for c in p.getContactPoints(bodyA=self._payload, physicsClientId=cid):
            other = c[2]
            if other == rob:
                if c[4] == _FINGERS[0]:
                    touch_l = True
                elif c[4] == _FINGERS[1]:
                    touch_r = True
            else:
                name = self._names.get(other)
                if name is not None:
                    names.add(name)
        if p.getContactPoints(bodyA=self._crossbar, bodyB=rob, physicsClientId=cid):
            names.add("crossbar")
        self._contacts = frozenset(names)
        if self._grip_cmd == "close" and self._grasp is None and touch_l and touch_r:
            self._make_grasp()

        # Pose and velocity of the flange (= gripper link frame) and the TCP. Plain floats
        # throughout: a NumPy call on a 3-vector costs a microsecond or more, about what the
        # arithmetic of a whole 3x3 rotation costs in floats.
        (cx, cy, cz), _, _, _, (ox, oy, oz), quat, (vx, vy, vz), (wx, wy, wz) = ls
        rot = p.getMatrixFromQuaternion(quat)  # row-major 3x3: tool frame -> base frame
        zx, zy, zz = rot[2], rot[5], rot[8]  # tool z axis
        h = self._tcp_z
        tx, ty, tz = ox + h * zx, oy + h * zy, oz + h * zz
        # v_point = v_com + w x (point - com)
        ax, ay, az = ox - cx, oy - cy, oz - cz
        vfx, vfy, vfz = vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax
        ax, ay, az = tx - cx, ty - cy, tz - cz
        v_tcp = (vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax)

        # Accelerometer: finite difference of the flange velocity, minus gravity (base frame).
        if first:
            self._v_flange_prev = (vfx, vfy, vfz)
        px, py, pz = self._v_flange_prev
        inv_dt = 1.0 / self.dt
        acc_base = ((vfx - px) * inv_dt, (vfy - py) * inv_dt, (vfz - pz) * inv_dt + G)
        self._v_flange_prev = (vfx, vfy, vfz)

        # FT sensor: PyBullet's reaction -> wrench the gripper side exerts on the flange:
        # f = -r_f, tau_flange = -r_tau + c x f (r_tau is about the child's centre of mass).
        r = js[_FT][2]
        fx, fy, fz = -r[0], -r[1], -r[2]
        gx, gy, gz = self._c_grip_t
        # What the sensor reports, in its own (tool) frame: the true values plus its errors.
        e = self._sensor.errors()
        wrench_tool = (fx + e[0], fy + e[1], fz + e[2], gy * fz - gz * fy - r[3] + e[3],
                       gz * fx - gx * fz - r[4] + e[4], gx * fy - gy * fx - r[5] + e[5])
        atx, aty, atz = _rotate_t(rot, *acc_base)
        accel_tool = (atx + e[6], aty + e[7], atz + e[8])
        bx, by, bz = _rotate(rot, *wrench_tool[:3])
        mx, my, mz = _rotate(rot, *wrench_tool[3:])
        # Torque about the TCP: tau_tcp = tau_flange - (p_tcp - o) x f, with p_tcp - o = h z.
        wrench_base = (bx, by, bz, mx - h * (zy * bz - zz * by), my - h * (zz * bx - zx * bz),
                       mz - h * (zx * by - zy * bx))

        opening = js[_FINGERS[0]][0] + js[_FINGERS[1]][0]
        held = self._grasp is not None
        if self._grip_cmd == "close":
            still = abs(js[_FINGERS[0]][1]) < 1e-3 and abs(js[_FINGERS[1]][1]) < 1e-3
            closed = held or (still and self._grip_ticks > 10)
        else:
            closed = False
        self._obs = Observation(
            t=self._t_ticks * self.dt,
            tcp_pose=np.array((tx, ty, tz) + _quat_to_rotvec(quat)),
            tcp_twist=np.array(v_tcp + (wx, wy, wz)),
            wrench_base=np.array(wrench_base),
            wrench_tool=np.array(wrench_tool),
            accel_base=np.array(_rotate(rot, *accel_tool)),
            accel_tool=np.array(accel_tool),
            gripper=GripperState(opening_m=float(opening), closed=closed, object_detected=held),
            q=np.array(q[:6]),
            contacts=self._contacts,
        )

    # ------------------------------------------------------------------ helpers for tests

    @property
    def client_id(self) -> int:
        """PyBullet client id (tests and the snapshot runner use it)."""
        return self._cid

    @property
    def body_ids(self) -> dict[str, int]:
        """Body ids of the robot, payload and scene objects."""
        ids = {name: body for body, name in self._names.items()}
        ids.update(robot=self._rob, payload=self._payload)
        return ids


def from_trial_conf(conf) -> PyBulletBackend:
    """The backend a validated :class:`admitsim.config.TrialConf` describes."""
    return PyBulletBackend(conf.backend, conf.payload, conf.task)
