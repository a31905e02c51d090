"""MuJoCo backend: the same UR5e, gripper and bin-to-shelf scene as the PyBullet backend, in a
second physics engine, so that a result can be told apart from one engine's habits.

The model. MuJoCo compiles the very URDF that :func:`admitsim.robots.ur5e.urdf` writes from
Universal Robots' published DH, mass and centre-of-mass data (nothing is downloaded), with
``fusestatic`` off so that the fixed ``ft_sensor_joint`` keeps the gripper as its own body;
the scene's boxes are :func:`admitsim.backends.sim.scene_layout`'s, as for PyBullet. Added
with ``MjSpec``: a site ``ft`` at the gripper body's origin (the flange frame) and a site
``tcp`` ``GRIPPER.tcp_z`` along its z; the static table, bin, shelf and crossbar; the payload,
a free box of its true mass (the cube, or the bar of ``payload.shape``; a loaded cube's
centre of mass at ``payload.com_offset_m``, as in PyBullet); velocity actuators on the six arm
joints (force range: the UR5e's joint torque limits) and position actuators on the two fingers
(force range: ``grip_force``). As in PyBullet, the robot does not collide with itself, and its
base and shoulder do not collide with the table they stand on.

Signals, and how they are made from the physics:

* Wrench: MuJoCo's ``force`` and ``torque`` sensors at the site ``ft``. They report the
  interaction between the gripper body's subtree (gripper, fingers and whatever the grasp
  holds) and its parent, in the site's frame, the torque about the site, from the same
  forward dynamics that moves the arm (``mj_rnePostConstraint``: contact and equality
  forces included). Found by experiment against hanging masses (see
  ``tests/test_mujoco_backend.py``): the reading is the force the *parent exerts on the
  child* (a still 1 kg gripper reads ``+9.81`` N upward), so minus the base.py convention:
  ``f = -sensor_force``, ``tau_flange = -sensor_torque``, both in the flange frame with the
  torque about the flange origin. The gripper's own weight is in it
  (``wrench_includes_gripper = True``).
* Accelerometer: MuJoCo's ``accelerometer`` sensor at the site ``ft``: the flange origin's
  linear acceleration minus gravity, ``p'' - g`` (+9.81 up at rest), in the flange frame.
* Both are acceleration-stage quantities of the last physics step: each physics step is
  ``mj_step2`` (dynamics at the state the step starts from, then integration) followed by
  ``mj_step1`` (positions, velocities and their sensors at the new state). So pose and
  twist are those at the end of the control period and the wrench and accelerometer those of
  its last step, as PyBullet's reaction forces and finite-difference accelerometer are.
* Grasp: the fingers close under position control (the target moves at ``gripper_speed``,
  the force is capped at ``grip_force``); when both pads touch the payload, an equality
  **weld** between gripper and payload, made at their pose of that instant, takes the
  payload, as PyBullet's fixed constraint does. Then, as in PyBullet, the pads stop touching
  it and the fingers hold their position; the weld is removed on "open". The payload's
  weight and every contact on it reach the FT sensor through the weld. Unlike PyBullet's
  constraint, a MuJoCo equality cannot be capped at the friction limit ``2 mu grip_force``
  (120 N at the defaults): every load of the task is far below it, and a collision that
  would exceed it ends the trial first.
* speedL: :class:`admitsim.backends.sim.SpeedL`, the damped least squares on MuJoCo's
  Jacobian at the site ``tcp`` (``mj_jacSite``), executed by velocity actuators of gain
  :data:`ARM_KV`. MuJoCo's ``discrete`` integrator solves the constraints and the implicit
  velocity update in one operation (in the metric ``M + h D``), so a gain this stiff is
  stable at 2 ms *and* the acceleration-stage sensors see the accelerations the step really
  applies (with ``implicitfast`` they see the explicit, 100-fold ones). The motors are not
  clamped at the UR5e's joint torque limits, which PyBullet's motors respect: a clamped
  motor's force is explicit and a gain this stiff then chatters. The task's torques stay far
  below the limits (``tests/test_mujoco_backend.py`` measures the peak of a trial).
* Contacts: MuJoCo ``contact`` sensors (the count of contacts found) between the payload
  and each scene object and each pad, and between the robot and the crossbar
  (``"table"``, ``"bin"``, ``"shelf"``, ``"crossbar"``).

The engine is imported when a backend is made, never when a config is validated.
"""

from __future__ import annotations

import collections
import copy
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from admitsim.backends.base import Backend, GripperCommand, Observation
from admitsim.backends.sim import (
    SETTLE_STEPS,
    HeldComTruth,
    SensedObservation,
    SimConf,
    SpeedL,
    gripper_state,
    home_q,
    scene_layout,
)
from admitsim.frames import G
from admitsim.params import param
from admitsim.robots import ur5e

if TYPE_CHECKING:
    from admitsim.config import PayloadConf, TaskConf

__all__ = ["ARM_KV", "SCHEMA", "MujocoBackend", "MujocoConf", "build_model", "cached_model",
           "from_trial_conf"]


@dataclass
class MujocoConf(SimConf):
    """``backend=mujoco``: the UR5e scene in MuJoCo (this module)."""

    requires = ("mujoco", "mujoco")

    name: str = param("mujoco", help="the backend (a config group option: backend=NAME)")


#: The schema registered for ``backend=mujoco`` (:data:`admitsim.backends.BACKENDS`).
SCHEMA = MujocoConf

#: Velocity gain of the arm's joint motors, N·m·s/rad. The ``discrete`` integrator treats it
#: implicitly, so a commanded joint velocity is reached within one physics step (``h kv`` =
#: 2000 N·m·s/rad against 2.1 kg m² at the shoulder at the start), like PyBullet's velocity
#: motors; holding the arm against gravity (16 and 25 N·m at the shoulder and the elbow at the
#: start) costs a lag of ``tau / kv``, about 3e-5 rad/s or 10-20 µm/s at the TCP, which the
#: trial's tracking gain takes out.
ARM_KV = 1e6
#: Position gain (N/m) and damping (N·s/m) of a finger's motor. The 10 g fingers bound the
#: gain: the position part is integrated explicitly, stable while ``sqrt(kp / m) h < 2``
#: (here 0.9 at 2 ms).
FINGER_KP = 2000.0
FINGER_KV = 10.0
_JOINTS = ur5e.ARM_JOINT_NAMES + ("finger_left_joint", "finger_right_joint")
_ROBOT_BITS = (2, 1)  # contype, conaffinity: the robot touches the scene and payload, not itself
_SCENE_BITS = (1, 6)
_PAYLOAD_BITS = (4, 3)
_PAYLOAD_HELD_BITS = (4, 1)  # held: the payload no longer touches the robot (the pads)
_LABELS = ("table", "bin", "shelf", "crossbar")


def _sensor_list():
    import mujoco

    S = mujoco.mjtSensor
    return (
        ("force", S.mjSENS_FORCE, "ft"),
        ("torque", S.mjSENS_TORQUE, "ft"),
        ("accel", S.mjSENS_ACCELEROMETER, "ft"),
        ("tcp_pos", S.mjSENS_FRAMEPOS, "tcp"),
        ("quat", S.mjSENS_FRAMEQUAT, "ft"),  # (w, x, y, z)
        ("xaxis", S.mjSENS_FRAMEXAXIS, "ft"),  # the columns of the flange's rotation
        ("yaxis", S.mjSENS_FRAMEYAXIS, "ft"),
        ("zaxis", S.mjSENS_FRAMEZAXIS, "ft"),
        ("tcp_linvel", S.mjSENS_FRAMELINVEL, "tcp"),
        ("angvel", S.mjSENS_FRAMEANGVEL, "ft"),
    ) + tuple((f"q_{j}", S.mjSENS_JOINTPOS, j) for j in _JOINTS) \
        + tuple((f"qd_{j}", S.mjSENS_JOINTVEL, j) for j in _JOINTS[6:])


#: Compiled models kept per process (:func:`cached_model`), the most recently used last.
_MODELS: "collections.OrderedDict[str, Any]" = collections.OrderedDict()
MODEL_CACHE_MAX = 4


def cached_model(conf: MujocoConf, payload: PayloadConf, task: TaskConf):
    """A copy of the compiled model of :func:`build_model`, compiled once per process for the
    same ``(conf, payload, task)``: every trial of a sweep's worker but the first copies it
    (``mj_copyModel``, 0.15 ms) instead of compiling it again (0.8-1.0 ms warm, 1 % of a paper
    trial). The key is the three configs' reprs, every field of them, so two configs that
    differ in anything the model could depend on never share one. Each backend gets its own
    copy: it writes into its model (the grasp weld's pose, the payload's contact bits)."""
    key = repr((conf, payload, task))
    model = _MODELS.pop(key, None)
    if model is None:
        model = build_model(conf, payload, task)
    _MODELS[key] = model
    while len(_MODELS) > MODEL_CACHE_MAX:
        _MODELS.popitem(last=False)
    return copy.copy(model)  # a deep copy (mj_copyModel)


def build_model(conf: MujocoConf, payload: PayloadConf, task: TaskConf):
    """The compiled ``mujoco.MjModel`` of the arm, gripper, scene and payload (see the module
    docstring); timestep ``control_period_s / physics_substeps``."""
    import mujoco

    spec = mujoco.MjSpec.from_string(ur5e.urdf())
    spec.compiler.fusestatic = False  # keep the gripper (the FT joint's child) its own body
    spec.option.timestep = float(conf.control_period_s) / int(conf.physics_substeps)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.gravity = [0.0, 0.0, -G]
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = _ROBOT_BITS
    grip = spec.body("gripper_link")
    grip.add_site(name="ft", pos=[0.0, 0.0, 0.0])
    grip.add_site(name="tcp", pos=[0.0, 0.0, ur5e.GRIPPER.tcp_z])

    layout = scene_layout(conf, payload, task)
    world = spec.worldbody
    for name, boxes in (("table", (layout.table,)), ("bin", layout.bin),
                        ("shelf", layout.shelf), ("crossbar", layout.crossbar)):
        body = world.add_body(name=name)
        for box in boxes:
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(box.half), pos=list(box.center),
                          contype=_SCENE_BITS[0], conaffinity=_SCENE_BITS[1],
                          friction=[1.0, 0.005, 0.0001])
    body = world.add_body(name="payload", pos=list(layout.payload.center))
    body.add_freejoint(name="payload_free")
    body.add_geom(name="payload", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(layout.payload.half),
                  mass=float(payload.mass), contype=_PAYLOAD_BITS[0],
                  conaffinity=_PAYLOAD_BITS[1], friction=[float(payload.friction), 0.005, 0.0001])
    com = [c - x for c, x in zip(layout.payload_com, layout.payload.center)]
    if any(com):  # a loaded cube: its centre of mass off the box's centre, as in PyBullet
        m, (a, b, c) = float(payload.mass), (2 * h for h in layout.payload.half)
        body.explicitinertial = True
        body.mass, body.ipos = m, com
        body.inertia = [m * (b * b + c * c) / 12, m * (a * a + c * c) / 12,
                        m * (a * a + b * b) / 12]  # the uniform box's (PayloadConf)
    for link in ("base_link", "shoulder_link"):  # they stand on the table
        spec.add_exclude(bodyname1=link, bodyname2="table")

    for joint in ur5e.ARM_JOINT_NAMES:
        # The URDF's effort limits become joint force ranges; a clamped velocity motor of this
        # gain chatters (its force is explicit once clamped), so the arm's are not clamped.
        spec.joint(joint).actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_velocity(kv=ARM_KV)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for side in ("left", "right"):
        joint = f"finger_{side}_joint"
        act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=FINGER_KP, kv=FINGER_KV)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-float(conf.grip_force), float(conf.grip_force)]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    # The weld's time constant: two physics steps, MuJoCo's stiffest stable setting. Its
    # default (0.02 s) lets a payload's own torque turn it in the grasp (off-centre payloads,
    # PayloadConf.com_offset_m: about 3 degrees and 4 % of the torque for a loaded cube, 0.14
    # degrees for the 0.1 m bar), where PyBullet's constraint holds it rigid; at 4 ms both
    # are within 0.03 % of r x m g (tests/test_payload_com.py).
    spec.add_equality(name="grasp", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                      name1="gripper_link", name2="payload", active=False,
                      solref=[2.0 * spec.option.timestep, 1.0])

    # One sensordata array holds every signal of a tick (one copy into Python per tick).
    obj = mujoco.mjtObj
    for name, kind, objname in _sensor_list():
        objtype = obj.mjOBJ_JOINT if name.startswith(("q_", "qd_")) else obj.mjOBJ_SITE
        spec.add_sensor(name=name, type=kind, objtype=objtype, objname=objname)
    # Contact counts ("found"): the payload against each scene object and each pad, and the
    # whole robot (the subtree of its base) against the crossbar.
    # intprm: the data's bit mask, no reduction, one slot
    found = [1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND), 0, 1]
    for label in _LABELS + ("finger_left_link", "finger_right_link"):
        spec.add_sensor(name=f"touch_{label}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                        objtype=obj.mjOBJ_BODY, objname="payload", reftype=obj.mjOBJ_BODY,
                        refname=label, intprm=found)
    spec.add_sensor(name="touch_robot_crossbar", type=mujoco.mjtSensor.mjSENS_CONTACT,
                    objtype=obj.mjOBJ_XBODY, objname="base_link", reftype=obj.mjOBJ_BODY,
                    refname="crossbar", intprm=found)
    return spec.compile()


class MujocoBackend(Backend):
    """The simulated UR5e in MuJoCo (see the module docstring).

    Parameters
    ----------
    conf : MujocoConf
    payload : PayloadConf
        The payload's true mass, size, friction, shape and centre of mass (the controller
        never sees them).
    task : TaskConf
        Waypoints: the arm starts at waypoint 1, the payload lies under ``grasp_waypoint``.
    """

    wrench_includes_gripper = True

    def __init__(self, conf: MujocoConf, payload: PayloadConf, task: TaskConf) -> None:
        import mujoco

        self._mj = mujoco
        self.conf, self.payload_conf, self.task = conf, payload, task
        self.dt = float(conf.control_period_s)
        self.gripper_mass_kg = float(conf.gripper_mass)
        self._substeps = int(conf.physics_substeps)
        self.model = m = cached_model(conf, payload, task)
        self.data = mujoco.MjData(m)
        self._q_home = home_q(task)
        self._crossbar_z = scene_layout(conf, payload, task).crossbar_z
        self._speedl = SpeedL(conf.speed_cap, conf.acceleration, self.dt)
        self._sensed = SensedObservation(conf.sensor, self.dt, ur5e.GRIPPER.tcp_z)
        self._obs: Observation | None = None
        self._closed_flag = False
        self._pushed = False
        self._physics_steps, self._physics_s = 0, 0.0
        self._finger_step = float(conf.gripper_speed) * self.dt
        self._finger_closed = -float(conf.grip_force) / FINGER_KP  # at 0 the motor gives the force
        obj = mujoco.mjtObj
        self._tcp_site = mujoco.mj_name2id(m, obj.mjOBJ_SITE, "tcp")
        self._grip_body = mujoco.mj_name2id(m, obj.mjOBJ_BODY, "gripper_link")
        self._payload_body = mujoco.mj_name2id(m, obj.mjOBJ_BODY, "payload")
        self._payload_geom = mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "payload")
        self._weld = mujoco.mj_name2id(m, obj.mjOBJ_EQUALITY, "grasp")
        free = mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "payload_free")
        self._payload_qadr = int(m.jnt_qposadr[free])
        adr = {m.sensor(i).name: int(m.sensor_adr[i]) for i in range(m.nsensor)}
        self._layout_check(adr)
        self._touch = [(adr[f"touch_{label}"], label) for label in _LABELS] \
            + [(adr["touch_robot_crossbar"], "crossbar")]
        self._pads = (adr["touch_finger_left_link"], adr["touch_finger_right_link"])
        self._jac = np.zeros((6, m.nv))
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]  # views, for mj_jacSite
        self._jac_arm_t = self._jac[:, :6].T  # a view: the arm's columns as rows
        self._viewer = None
        if conf.gui:
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(m, self.data)

    # ------------------------------------------------------------------ lifecycle

    def reset(self, seed: int | None = None) -> Observation:
        if self._closed_flag:
            raise RuntimeError("reset() on a closed backend")
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        d.qpos[:6] = self._q_home
        half_stroke = ur5e.GRIPPER.stroke / 2
        d.qpos[6:8] = half_stroke
        self._set_held(False)
        self._finger_goal = self._finger_target = half_stroke
        d.ctrl[:] = 0.0
        d.ctrl[6:8] = half_stroke
        self._rng = np.random.default_rng(seed)
        self._sensed.reset(self._rng)
        self._speedl.reset()
        self._t_ticks = 0
        self._grip_cmd: GripperCommand = "open"
        self._grip_ticks = 0
        self._physics_steps, self._physics_s = 0, 0.0
        self._held_com = HeldComTruth()
        self._pushed = False
        mj.mj_forward(m, d)
        self._step(SETTLE_STEPS)
        self._update_state()
        return self._obs

    def close(self) -> None:
        if self._closed_flag:
            return
        self._closed_flag = True
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def info(self) -> dict:
        return {
            "backend": type(self).__name__,
            "mujoco": self._mj.__version__,
            "dt": self.dt,
            "physics_substeps": self._substeps,
            "timestep": float(self.model.opt.timestep),
            "integrator": "discrete",
            "gripper_model_mass_kg": ur5e.GRIPPER.mass,
            "crossbar_underside_z": self._crossbar_z,
            "speed_cap": self.conf.speed_cap,
            "acceleration": self.conf.acceleration,
        }

    def run_stats(self) -> dict:
        """Physics steps of this run and the wall time spent inside ``mj_step2``/``mj_step1``
        (the floor under a simulated tick: the rest of a trial's wall time is the
        framework's); the payload's true centre of mass in the grasp
        (``payload_com_grasp_m``, tool frame, from the TCP, m, while held and touching nothing
        else: :class:`~admitsim.backends.sim.HeldComTruth`)."""
        return {"physics_steps": self._physics_steps, "physics_wall_s": self._physics_s,
                "payload_com_grasp_m": self._held_com.mean()}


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
        self._mj.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self._tcp_site)
        ctrl = self.data.ctrl
        # The arm's six columns, column by column (speedL's damped least squares in floats).
        ctrl[:6] = self._speedl.joint_velocities(self._jac_arm_t.ravel().tolist())
        # The finger motors' target moves at the finger speed (PyBullet's maxVelocity).
        goal, target = self._finger_goal, self._finger_target
        if target != goal:
            target = min(goal, target + self._finger_step) if goal > target else \
                max(goal, target - self._finger_step)
            self._finger_target = target
            ctrl[6] = ctrl[7] = target
        self._step(self._substeps)
        if self._pushed:  # an external force lasts one control period
            self.data.xfrc_applied[:] = 0.0
            self._pushed = False
        self._t_ticks += 1
        self._grip_ticks += 1
        self._update_state()
        if self._viewer is not None:
            self._viewer.sync()

    def _step(self, n: int) -> None:
        """``n`` physics steps, timed: the engine's own share of a run (see run_stats)."""
        mj, m, d = self._mj, self.model, self.data
        step1, step2 = mj.mj_step1, mj.mj_step2
        t0 = time.perf_counter()
        for _ in range(n):
            step2(m, d)  # dynamics at the current state (acceleration-stage sensors), integrate
            step1(m, d)  # kinematics and position/velocity sensors of the new state
        self._physics_s += time.perf_counter() - t0
        self._physics_steps += n

    def apply_external_force(self, body: str, force_base: np.ndarray) -> None:
        """Apply ``force_base`` (3,) N, base (= world) frame, at the centre of mass of
        ``"payload"`` or ``"gripper"`` (the FT sensor's child body) during every physics step
        of the next control period (see :meth:`Backend.apply_external_force`)."""
        ids = {"payload": self._payload_body, "gripper": self._grip_body}
        if body not in ids:
            raise ValueError(f"body must be 'payload' or 'gripper', got {body!r}")
        self.data.xfrc_applied[ids[body], :3] += [float(x) for x in force_base]
        self._pushed = True

    def _set_gripper(self, cmd: GripperCommand) -> None:
        if cmd not in ("open", "close"):
            raise ValueError(f"gripper must be 'open', 'close' or None, got {cmd!r}")
        self._grip_cmd = cmd
        self._grip_ticks = 0
        if cmd == "close":
            self._finger_goal = self._finger_closed
        else:
            self._set_held(False)
            self._finger_goal = ur5e.GRIPPER.stroke / 2

    def _set_held(self, held: bool) -> None:
        """Make (at the pose of this instant) or remove the grasp weld."""
        m, d = self.model, self.data
        if held:
            mj = self._mj
            # The weld keeps the payload's pose in the gripper's frame: relpose = body 2's
            # pose relative to body 1, as MuJoCo's eq_data (anchor, relpos, relquat, scale).
            g, p = self._grip_body, self._payload_body
            rg = d.xmat[g].reshape(3, 3)
            rel_pos = rg.T @ (d.xpos[p] - d.xpos[g])
            neg = np.empty(4)
            mj.mju_negQuat(neg, d.xquat[g])
            rel_quat = np.empty(4)
            mj.mju_mulQuat(rel_quat, neg, d.xquat[p])
            m.eq_data[self._weld, 0:3] = 0.0
            m.eq_data[self._weld, 3:6] = rel_pos
            m.eq_data[self._weld, 6:10] = rel_quat
            m.eq_data[self._weld, 10] = 1.0
            # The squeeze is internal to gripper + payload; as in PyBullet the pads stop
            # touching the payload and the fingers hold where they are.
            q = self._sensor_q_fingers()
            self._finger_goal = self._finger_target = q[0]
            d.ctrl[6], d.ctrl[7] = q
        d.eq_active[self._weld] = 1 if held else 0
        bits = _PAYLOAD_HELD_BITS if held else _PAYLOAD_BITS
        m.geom_contype[self._payload_geom], m.geom_conaffinity[self._payload_geom] = bits
        self._held = held

    def _sensor_q_fingers(self) -> tuple[float, float]:
        return float(self.data.qpos[6]), float(self.data.qpos[7])

    # ------------------------------------------------------------------ state

    @staticmethod
    def _layout_check(adr: dict[str, int]) -> None:
        """The fixed offsets that :meth:`_update_state` reads are those of the model."""
        want = {"force": 0, "torque": 3, "accel": 6, "tcp_pos": 9, "quat": 12, "xaxis": 16,
                "tcp_linvel": 25, "angvel": 28, "q_shoulder_pan_joint": 31,
                "q_finger_left_joint": 37, "qd_finger_left_joint": 39}
        bad = {k: (v, adr.get(k)) for k, v in want.items() if adr.get(k) != v}
        if bad:
            raise RuntimeError(f"MuJoCo sensor layout changed: {bad}")

    def _update_state(self) -> None:
        s = self.data.sensordata.tolist()
        if self._grip_cmd == "close" and not self._held and s[self._pads[0]] > 0 \
                and s[self._pads[1]] > 0:
            self._set_held(True)
        contacts = frozenset(label for i, label in self._touch if s[i] > 0)
        # sensordata: force 0:3, torque 3:6, accel 6:9, tcp_pos 9:12, quat (w, x, y, z) 12:16,
        # x/y/z axes 16:25 (the columns of the flange's rotation), tcp_linvel 25:28,
        # angvel 28:31, joint positions 31:39 (arm, fingers), finger velocities 39:41.
        rot = (s[16], s[19], s[22], s[17], s[20], s[23], s[18], s[21], s[24])
        if self._held and not contacts and self._t_ticks % HeldComTruth.PERIOD == 0:
            self._held_com.add(rot, s[9:12], self.data.xipos[self._payload_body].tolist())
        # The sensors read what the parent exerts on the gripper: minus base.py's convention.
        wrench_flange = (-s[0], -s[1], -s[2], -s[3], -s[4], -s[5])
        grip = gripper_state(self._grip_cmd == "close", self._held, s[37] + s[38], s[39:41],
                             self._grip_ticks)
        self._obs = self._sensed.make(
            self._t_ticks * self.dt, rot, s[9:12], (s[13], s[14], s[15], s[12]), s[25:31],
            wrench_flange, s[6:9], s[31:37], grip, contacts)

    # ------------------------------------------------------------------ helpers for tests

    def payload_position(self) -> np.ndarray:
        """The payload's position ``(3,)``, base frame, m (tests)."""
        return self.data.qpos[self._payload_qadr:self._payload_qadr + 3].copy()


def from_trial_conf(conf, run_dir=None) -> MujocoBackend:
    """The factory of :data:`admitsim.backends.BACKENDS` (``backend=mujoco``): the scene a
    validated :class:`admitsim.config.TrialConf` describes (it writes nothing to ``run_dir``)."""
    return MujocoBackend(conf.backend, conf.payload, conf.task)
