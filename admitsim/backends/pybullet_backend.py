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
* Pose and twist: ``getLinkState`` of the gripper link (the flange frame), the TCP
  ``GRIPPER.tcp_z`` along its z. (Its link-frame pose is single precision, a few 1e-7 rad,
  and the closed form would be exact; but exp 4's RMSE in Table 3 moves by 0.0003 mm with
  the difference, across its last printed digit, so the engine's pose stays.)
* Contacts: one ``getContactPoints`` of the whole scene per query, every tick while a close
  has not made the grasp yet (the grasp needs both pads on the payload the step they touch
  it), every :data:`CONTACT_PERIOD` ticks otherwise (the trial's collision check sees a
  collision within 3 ticks, 6 ms; ``obs.contacts`` holds the last answer in between).
* Accelerometer: finite difference over one control period of the flange origin's velocity
  (PyBullet's link velocity), minus gravity: ``p'' - g``, +9.81 in z at rest, in the flange
  frame (``accel_tool``) and rotated into the base (``accel_base``). It lags by half a period.
* Payload: a box body of ``payload.mass`` (:class:`admitsim.config.PayloadConf`): the cube,
  or the bar of ``payload.shape=bar`` reaching along the tool x so that its centre of mass is
  ``payload.com_offset_m`` from the grasp centre; a loaded cube's inertial frame is shifted
  to ``com_offset_m`` inside the box (``baseInertialFramePosition``; PyBullet's base pose and
  the constraint below are about that centre of mass).
* Grasp: the fingers close under position control with ``grip_force`` per finger; when both
  pads touch the payload a fixed constraint joins payload and gripper, its force capped at
  the friction limit ``2 mu grip_force``; it is removed on "open". The payload's weight and
  every contact on it reach the FT joint through that constraint, and so does the moment of
  an off-centre payload's weight: measured against ``r x m g`` in
  ``tests/test_payload_com.py`` (0.02 % tool down for the 0.1 m bar; 0.6 % with the wrist
  turned, where the reading's own floor is 8 mN·m, from the fingers' load held sideways).
* speedL: :class:`admitsim.backends.sim.SpeedL` (the speed cap ``speed_cap``, the
  acceleration limit ``acceleration``, m/s² on the linear part, rad/s² on the angular part,
  the damped least squares on the arm's Jacobian, scaled down uniformly to the joint speed
  limit, pi rad/s), executed by PyBullet's velocity motors with the UR5e's joint torque
  limits. The Jacobian is the UR5e's closed form of the joint positions
  (:func:`admitsim.robots.ur5e.tcp_kinematics`), equal to PyBullet's ``calculateJacobian``
  to 1e-10 (``tests/test_kinematics.py``), at the TCP. (``calculateJacobian`` reads its
  point in the link frame, not about the centre of mass as the call this replaced assumed:
  until 2026-12-16 the twist was executed about a point 65 mm short of the TCP, and a turn
  of the wrist moved the TCP by ``w x 0.065 m``; docs/engines.md.) Tracking: the motors reach the
  joint velocity within one physics step, so the TCP velocity follows the command one
  control period late (a pure delay of 2 ms) plus the acceleration ramp: a 0.05 m/s step
  settles in 12 ms at 5 m/s² (10 ms ramp + 2 ms delay; 63 % in 8 ms). Measured in ``tests/test_pybullet_backend.py``.

The scene's boxes, the sensor model, the frames of the observation and speedL are those of
:mod:`admitsim.backends.sim`, shared with the MuJoCo backend. PyBullet itself is imported when
the first backend is made (:func:`_engine`), not when a config is validated.

Several backends can live in one process: each has its own physics client.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from admitsim.backends.base import Backend, GripperCommand, Observation
from admitsim.backends.sim import (
    SETTLE_STEPS,
    HeldComTruth,
    SensedObservation,
    SimConf,
    SpeedL,
    crossbar_underside_z,
    gripper_state,
    home_q,
    scene_layout,
)
from admitsim.frames import G
from admitsim.params import param
from admitsim.robots import ur5e

if TYPE_CHECKING:
    from admitsim.config import PayloadConf, TaskConf

__all__ = ["SCHEMA", "PyBulletBackend", "PyBulletConf", "crossbar_underside_z",
           "from_trial_conf"]


@dataclass
class PyBulletConf(SimConf):
    """``backend=pybullet``: the PyBullet UR5e scene (this module)."""

    name: str = param("pybullet", help="the backend (a config group option: backend=NAME)")


#: The schema registered for ``backend=pybullet`` (:data:`admitsim.backends.BACKENDS`).
SCHEMA = PyBulletConf

#: The ``pybullet`` module once the first backend is made (:func:`_engine`). Validating a
#: config imports this module for its schema and must not load the engine (nor print its
#: build time); the methods look ``p`` up as a module global, as a top-level import would.
p = None

_ARM = list(range(6))
_FT = 6  # ft_sensor_joint: its child link is the gripper (flange frame)
_FINGERS = [7, 8]
_ALL_JOINTS = list(range(9))
#: Control ticks between two contact queries while no grasp is being made (see
#: :meth:`PyBulletBackend._update_state`): a collision is seen within 3 ticks (6 ms).
CONTACT_PERIOD = 4


def _engine():
    """Import PyBullet (once) into the module global ``p``."""
    global p
    if p is None:
        import pybullet

        p = pybullet
    return p


#: Idle DIRECT physics clients of this process, for the next backend to take instead of
#: connecting a new one (a warm trial's connect costs 17-23 ms, 4-5 % of a paper trial). A
#: client goes back here when its backend closes, emptied by ``resetSimulation``; every
#: ``reset`` empties it again and sets the engine's parameters and gravity before building the
#: scene, as on a new client, so a trial's physics does not depend on what ran before it (a
#: test runs the paper's experiments one after another on one client, bit for bit against new
#: ones). Keyed by the process id: a forked child starts with none.
_IDLE: dict[int, list[int]] = {}
#: At most this many idle clients are kept.
IDLE_MAX = 2


def _take_client() -> int:
    """An idle DIRECT client of this process, or a new one."""
    idle = _IDLE.setdefault(os.getpid(), [])
    while idle:
        cid = idle.pop()
        try:
            if p.isConnected(physicsClientId=cid):
                return cid
        except p.error:
            pass
    return p.connect(p.DIRECT)


def _give_back(cid: int) -> bool:
    """Return a DIRECT client to the idle pool (True), or say it should be disconnected."""
    idle = _IDLE.setdefault(os.getpid(), [])
    if len(idle) >= IDLE_MAX:
        return False
    try:
        p.resetSimulation(physicsClientId=cid)
    except p.error:
        return False
    idle.append(cid)
    return True


def _rotate_t(m, x: float, y: float, z: float) -> tuple[float, float, float]:
    """``M^T v`` for a row-major 3x3 ``m``: base frame -> tool frame for a rotation."""
    return (m[0] * x + m[3] * y + m[6] * z, m[1] * x + m[4] * y + m[7] * z,
            m[2] * x + m[5] * y + m[8] * z)


class PyBulletBackend(Backend):
    """The simulated UR5e (see the module docstring).

    Parameters
    ----------
    conf : PyBulletConf
    payload : PayloadConf
        The payload's true mass, size, friction, shape and centre of mass (the controller
        never sees them).
    task : TaskConf
        Waypoints: the arm starts at waypoint 1, the payload lies under ``grasp_waypoint``.
    visuals : bool
        Build the visual shapes (for the viewer and for rendered images). A trial without a
        viewer leaves them out: they take a quarter of loading the arm and change no physics.
    """

    wrench_includes_gripper = True

    def __init__(self, conf: PyBulletConf, payload: PayloadConf, task: TaskConf,
                 visuals: bool = True) -> None:
        self.conf, self.payload_conf, self.task = conf, payload, task
        self._visuals = bool(visuals or conf.gui)
        self.dt = float(conf.control_period_s)
        self.gripper_mass_kg = float(conf.gripper_mass)
        self._substeps = int(conf.physics_substeps)
        _engine()
        self._cid = p.connect(p.GUI) if conf.gui else _take_client()
        if self._cid < 0:
            raise RuntimeError("pybullet: cannot connect (is another GUI open?)")
        self._closed_flag = False
        self._urdf = str(ur5e.urdf_path())
        self._q_home = home_q(task)
        self._layout = scene_layout(conf, payload, task)
        self._crossbar_z = self._layout.crossbar_z
        self._speedl = SpeedL(conf.speed_cap, conf.acceleration, self.dt)
        self._sensed = SensedObservation(conf.sensor, self.dt, ur5e.GRIPPER.tcp_z)
        self._tcp_z = ur5e.GRIPPER.tcp_z
        self._torque_limits = list(ur5e.TORQUE_LIMITS)
        self._obs: Observation | None = None
        self._physics_steps, self._physics_s = 0, 0.0
        self._grip_mu = float(payload.friction)  # pads have friction 1: combined = payload's
        self._external: list[tuple[str, list[float]]] = []  # apply_external_force, next period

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
        self._sensed.reset(self._rng)
        self._speedl.reset()
        self._t_ticks = 0
        self._grip_cmd: GripperCommand = "open"
        self._grip_ticks = 0
        self._grasp: int | None = None
        self._held_com = HeldComTruth()
        self._contacts: frozenset = frozenset()
        self._physics_steps, self._physics_s = 0, 0.0
        self._step(SETTLE_STEPS)
        self._v_flange_prev = None  # the accelerometer's first difference is over zero time
        self._update_state()
        return self._obs

    def close(self) -> None:
        if self._closed_flag:
            return
        self._closed_flag = True
        try:
            if p.isConnected(physicsClientId=self._cid):
                if self.conf.gui or not _give_back(self._cid):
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

    def _box(self, half, pos, rgba, mass=0.0, friction=1.0, com=None) -> int:
        """A box body (half extents, centre ``pos``, base frame). ``com``: its centre of
        mass (base frame) where it is not the centre (a loaded cube): PyBullet's inertial
        frame is then shifted, the inertia staying the uniform box's (see PayloadConf)."""
        cid, half, pos = self._cid, list(half), list(pos)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba,
                                  physicsClientId=cid) if self._visuals else -1
        if com is None or tuple(com) == tuple(pos):
            body = p.createMultiBody(mass, col, vis, basePosition=pos, physicsClientId=cid)
        else:
            body = p.createMultiBody(mass, col, vis, basePosition=pos,
                                     baseInertialFramePosition=[c - x for c, x in zip(com, pos)],
                                     physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=friction, linearDamping=0.0, angularDamping=0.0,
                         physicsClientId=cid)
        return body

    def _compound(self, boxes, rgba) -> int:
        """A static body made of :class:`~admitsim.backends.sim.Box` es."""
        cid = self._cid
        halves = [list(b.half) for b in boxes]
        centers = [list(b.center) for b in boxes]
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * len(boxes), halfExtents=halves, collisionFramePositions=centers,
            physicsClientId=cid,
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * len(boxes), halfExtents=halves, visualFramePositions=centers,
            rgbaColors=[list(rgba)] * len(boxes), physicsClientId=cid,
        ) if self._visuals else -1
        return p.createMultiBody(0.0, col, vis, basePosition=[0, 0, 0], physicsClientId=cid)

    def _build_scene(self) -> None:
        cid, lay = self._cid, self._layout
        table = self._box(lay.table.half, lay.table.center, [0.62, 0.5, 0.36, 1])
        bin_ = self._compound(lay.bin, [0.2, 0.5, 0.3, 1])
        shelf = self._compound(lay.shelf, [0.55, 0.4, 0.25, 1])
        crossbar = self._compound(lay.crossbar, [0.8, 0.15, 0.15, 1])
        pc = self.payload_conf
        self._payload = self._box(lay.payload.half, lay.payload.center, [0.95, 0.55, 0.1, 1],
                                  pc.mass, pc.friction, com=lay.payload_com)
        self._names = {table: "table", bin_: "bin", shelf: "shelf", crossbar: "crossbar"}
        self._crossbar = crossbar

        flags = p.URDF_USE_INERTIA_FROM_FILE
        if not self._visuals:
            flags |= p.URDF_IGNORE_VISUAL_SHAPES
        rob = p.loadURDF(
            self._urdf, [0, 0, 0], useFixedBase=True, flags=flags,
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
        # speedL's Jacobian is taken at the TCP, as speedL's twist is defined. (Until
        # 2026-12-16 it was taken at [0, 0, tcp_z - c_z], meant about the gripper's centre of
        # mass but read by PyBullet's calculateJacobian in the link (flange) frame: 65 mm
        # short of the TCP along the tool z; docs/engines.md.)
        self._jac_z = self._tcp_z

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
        if gripper is not None and gripper != self._grip_cmd:
            self._set_gripper(gripper)

        self._speedl.limit(tcp_velocity)
        # The Jacobian (closed form, at _jac_z) of the state read last (_update_state).
        qd = self._speedl.joint_velocities(self._jac)
        p.setJointMotorControlArray(
            self._rob, _ARM, p.VELOCITY_CONTROL, targetVelocities=qd,
            forces=self._torque_limits, physicsClientId=self._cid,
        )
        self._step(self._substeps)
        self._t_ticks += 1
        self._grip_ticks += 1
        self._update_state()

    def _step(self, n: int) -> None:
        """``n`` physics steps, timed: the engine's own share of a run (see run_stats)."""
        cid = self._cid
        external, self._external = self._external, []
        t0 = time.perf_counter()
        for _ in range(n):
            for body, force in external:  # PyBullet clears external forces after each step
                self._push(body, force)
            p.stepSimulation(physicsClientId=cid)
        self._physics_s += time.perf_counter() - t0
        self._physics_steps += n

    def run_stats(self) -> dict:
        """Physics steps of this run and the wall time spent inside ``stepSimulation`` (the
        floor under a simulated tick: the rest of a trial's wall time is the framework's);
        the payload's true centre of mass in the grasp (``payload_com_grasp_m``, tool frame,
        from the TCP, m, while held and touching nothing else: :class:`HeldComTruth`)."""
        return {"physics_steps": self._physics_steps, "physics_wall_s": self._physics_s,
                "payload_com_grasp_m": self._held_com.mean()}


    def apply_external_force(self, body: str, force_base: np.ndarray) -> None:
        """Apply ``force_base`` (3,) N, base (= world) frame, at the centre of mass of
        ``"payload"`` or ``"gripper"`` (the FT joint's child link) during every physics step
        of the next control period (see :meth:`Backend.apply_external_force`)."""
        if body not in ("payload", "gripper"):
            raise ValueError(f"body must be 'payload' or 'gripper', got {body!r}")
        self._external.append((body, [float(x) for x in force_base]))

    def _push(self, body: str, force: list[float]) -> None:
        cid = self._cid
        if body == "payload":
            com = p.getBasePositionAndOrientation(self._payload, physicsClientId=cid)[0]
            p.applyExternalForce(self._payload, -1, force, com, p.WORLD_FRAME,
                                 physicsClientId=cid)
        else:  # the gripper link: getLinkState's first entry is its centre of mass
            com = p.getLinkState(self._rob, _FT, physicsClientId=cid)[0]
            p.applyExternalForce(self._rob, _FT, force, com, p.WORLD_FRAME, physicsClientId=cid)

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

    def _update_state(self) -> None:
        """The observation of the state the last physics step left (after a reset or a
        command): joints, contacts (and the grasp they may make), the flange's motion, the
        sensors; and the Jacobian for the next command.

        Contacts serve the grasp (both pads on the payload while a close has not made one
        yet: queried every tick then, so that the grasp is made at the step it always was),
        the trial's collision check and the recorded contact columns: otherwise they are
        queried every :data:`CONTACT_PERIOD` ticks, and the last answer stands in between.
        """
        js = p.getJointStates(self._rob, _ALL_JOINTS, physicsClientId=self._cid)
        if self._grip_cmd == "close" and self._grasp is None:
            self._contacts, both_pads = self._read_contacts()
            if both_pads:
                self._make_grasp()
        elif self._t_ticks % CONTACT_PERIOD == 0:
            self._contacts = self._read_contacts()[0]
        s0, s1, s2, s3, s4, s5 = js[:6]
        q = [s0[0], s1[0], s2[0], s3[0], s4[0], s5[0]]
        # speedL's Jacobian, closed form (PyBullet's calculateJacobian, to 1e-10, tested).
        self._jac = ur5e.tcp_kinematics(q, self._jac_z)[3]
        rot, tcp, quat, twist, accel_tool = self._flange_motion()
        if self._grasp is not None and not self._contacts \
                and self._t_ticks % HeldComTruth.PERIOD == 0:
            # PyBullet's base position is the payload's inertial frame: its centre of mass.
            com = p.getBasePositionAndOrientation(self._payload, physicsClientId=self._cid)[0]
            self._held_com.add(rot, tcp, com)
        left, right = js[_FINGERS[0]], js[_FINGERS[1]]
        grip = gripper_state(self._grip_cmd == "close", self._grasp is not None,
                             left[0] + right[0], (left[1], right[1]), self._grip_ticks)
        self._obs = self._sensed.make(self._t_ticks * self.dt, rot, tcp, quat, twist,
                                      self._flange_wrench(js[_FT][2]), accel_tool, q, grip,
                                      self._contacts)

    def _read_contacts(self) -> tuple[frozenset, bool]:
        """The scene objects the payload touches, "crossbar" if the robot touches it, and
        whether both finger pads touch the payload: one query of every contact of the last
        step (the two queries filtered by body that it replaces cost three times as much)."""
        payload, rob, crossbar = self._payload, self._rob, self._crossbar
        touch_l = touch_r = False
        names = set()
        for c in p.getContactPoints(physicsClientId=self._cid):
            a, b = c[1], c[2]
            if a == payload or b == payload:
                other, link = (b, c[4]) if a == payload else (a, c[3])
                if other == rob:
                    if link == _FINGERS[0]:
                        touch_l = True
                    elif link == _FINGERS[1]:
                        touch_r = True
                else:
                    name = self._names.get(other)
                    if name is not None:
                        names.add(name)
            elif (a == rob and b == crossbar) or (a == crossbar and b == rob):
                names.add("crossbar")
        return frozenset(names), touch_l and touch_r

    def _flange_motion(self):
        """The flange's rotation (row-major, tool -> base) and orientation ``(x, y, z, w)``,
        the TCP's position and twist (base frame), and the accelerometer's true specific
        force (tool frame): plain floats, since a NumPy call on a 3-vector costs about what
        the arithmetic of a whole 3x3 rotation does."""
        ls = p.getLinkState(self._rob, _FT, computeLinkVelocity=1, computeForwardKinematics=1,
                            physicsClientId=self._cid)
        (cx, cy, cz), _, _, _, (ox, oy, oz), quat, (vx, vy, vz), (wx, wy, wz) = ls
        rot = p.getMatrixFromQuaternion(quat)  # row-major 3x3: tool frame -> base frame
        h = self._tcp_z
        tcp = (ox + h * rot[2], oy + h * rot[5], oz + h * rot[8])  # along the tool z axis
        # PyBullet gives the velocity of the link's centre of mass c:
        # v_point = v_c + w x (point - c), for the flange origin and the TCP.
        ax, ay, az = ox - cx, oy - cy, oz - cz
        vf = (vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax)
        ax, ay, az = tcp[0] - cx, tcp[1] - cy, tcp[2] - cz
        twist = (vx + wy * az - wz * ay, vy + wz * ax - wx * az, vz + wx * ay - wy * ax,
                 wx, wy, wz)
        # Accelerometer: finite difference of the flange origin's velocity over one control
        # period, minus gravity (base frame), then in the sensor's (tool) frame.
        prev = self._v_flange_prev or vf
        self._v_flange_prev = vf
        inv_dt = 1.0 / self.dt
        acc = ((vf[0] - prev[0]) * inv_dt, (vf[1] - prev[1]) * inv_dt,
               (vf[2] - prev[2]) * inv_dt + G)
        return rot, tcp, quat, twist, _rotate_t(rot, *acc)

    def _flange_wrench(self, r) -> tuple[float, ...]:
        """PyBullet's reaction ``r`` of the FT joint -> the wrench the gripper side exerts on
        the flange, flange frame: ``f = -r_f``, ``tau_flange = -r_tau + c x f`` (``r_tau`` is
        about the child's centre of mass ``c``, see the module docstring)."""
        fx, fy, fz = -r[0], -r[1], -r[2]
        gx, gy, gz = self._c_grip_t
        return (fx, fy, fz, gy * fz - gz * fy - r[3], gz * fx - gx * fz - r[4],
                gx * fy - gy * fx - r[5])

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


def from_trial_conf(conf, run_dir=None) -> PyBulletBackend:
    """The factory of :data:`admitsim.backends.BACKENDS` (``backend=pybullet``): the scene a
    validated :class:`admitsim.config.TrialConf` describes (it writes nothing to ``run_dir``)."""
    return PyBulletBackend(conf.backend, conf.payload, conf.task, visuals=False)
