"""What every simulated backend shares: the scene's geometry and the simulated arm's settings.

A simulated backend's schema subclasses :class:`SimConf` (``backend.scene.*``,
``backend.sensor.*``, the gripper and the physics stepping), so that two engines build the
same bin-to-shelf scene from the same keys.

Below the schemas, the engine-free pieces both simulated backends use, so that PyBullet and
MuJoCo differ only in their physics: the scene's boxes (:func:`scene_layout`, with the
crossbar's height from the arm's geometry, :func:`crossbar_underside_z`), the start
configuration (:func:`home_q`), speedL (:class:`SpeedL`: the speed cap, the acceleration
limit and the damped least squares :func:`dls` onto the joints) and the sensed observation
(:class:`SensedObservation`: the sensor model's errors added in the sensor's frame, then the
frames and the torque reference of :mod:`admitsim.backends.base`).
"""

from __future__ import annotations

import functools
import math
import os
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from admitsim.backends.base import BackendConf, GripperState, Observation
from admitsim.frames import cap_norm
from admitsim.params import ParamError, flag, param
from admitsim.robots import ur5e
from admitsim.sensors import SensorConf, SensorModel

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["DLS_DAMPING", "SETTLE_STEPS", "Box", "SceneConf", "SceneLayout", "SensedObservation",
           "SimConf", "SpeedL", "check_payload_in_bin", "check_reachable", "crossbar_underside_z",
           "dls", "gripper_state", "home_q", "quat_to_rotvec", "scene_layout"]


@dataclass
class SceneConf:
    """Geometry of the simulated scene (table, bin, shelf with crossbar), base frame, m."""

    bin_center: list[float] = param([0.40, -0.15], unit="m", length=2,
                                    help="x, y of the bin on the table")
    bin_size: list[float] = param([0.20, 0.20, 0.04], unit="m", length=3, gt=0,
                                  help="bin inner x, y and wall height")
    shelf_front_x: float = param(0.64, unit="m", help="x of the shelf board's front edge")
    shelf_depth: float = param(0.20, unit="m", gt=0, help="shelf board depth")
    board_top_z: float = param(0.185, unit="m", gt=0, help="z of the board's top surface")
    slot_clearance: float = param(0.010, unit="m", gt=0,
                                  help="free space above and below the payload in the slot")
    crossbar_thickness: float = param(0.02, unit="m", gt=0, help="crossbar height")
    crossbar_underside_z: Optional[float] = param(
        None, unit="m", help="z of the crossbar's underside; null: computed from the arm's "
        "geometry on the path to the release (slot_clearance above the highest part)")


def check_reachable(trial: "TrialConf") -> None:
    """Every waypoint is within the UR5e's reach with the tool pointing down."""
    from admitsim.robots.ur5e import unreachable_waypoint

    waypoints = trial.task.waypoints
    bad = unreachable_waypoint(waypoints)
    if bad is not None:
        raise ParamError(f"task.waypoints[{bad}]", waypoints[bad],
                         f"waypoint {bad + 1} is outside the UR5e's reach with the tool down")


@dataclass
class SimConf(BackendConf):
    """A simulated UR5e with a Robotiq 2F-140-like gripper in the bin-to-shelf scene."""

    gui: Any = flag(False, help="open the engine's viewer (needs a display)")
    physics_substeps: int = param(1, ge=1, le=100, help="physics steps per control period")
    grip_force: float = param(60.0, unit="N", ge=10.0, le=125.0,
                              help="grip force per finger (2F-140: 10-125 N)")
    gripper_speed: float = param(0.1, unit="m/s", ge=0.01, le=0.25,
                                 help="finger speed (2F-140: up to 0.25 m/s)")
    scene: SceneConf = param(SceneConf())
    sensor: SensorConf = param(SensorConf())

    def check(self, trial: "TrialConf") -> None:
        super().check(trial)
        check_reachable(trial)
        # The payload's shape and centre of mass are the simulated scene's (a real robot's
        # payload is whatever it grasps): checked here, with the bin it must rest in.
        trial.payload.check()
        check_payload_in_bin(trial, self)
        sc = self.scene
        top = sc.board_top_z + trial.payload.size[2]
        if sc.crossbar_underside_z is not None and sc.crossbar_underside_z <= top:
            raise ParamError("backend.scene.crossbar_underside_z", sc.crossbar_underside_z,
                             f"expected above the payload's top on the board ({top:g} m)")
        if self.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY") \
                and not os.environ.get("WAYLAND_DISPLAY"):
            raise ParamError("backend.gui", True, "no display to open a window on "
                             "(DISPLAY is not set): leave backend.gui=false")


# ---------------------------------------------------------------------------------------------
# The engine-free pieces of a simulated backend
# ---------------------------------------------------------------------------------------------

#: Physics steps after a reset, before t = 0, so that the payload rests and the sensor is still.
SETTLE_STEPS = 100
#: Damping of the damped least squares (rad/s per m/s): negligible away from singularities.
DLS_DAMPING = 2e-3
_DLS_EYE = DLS_DAMPING**2 * np.eye(6)
CROSSBAR_DEPTH = 0.03  # m along x, from the board's front edge inward
WALL = 0.01  # m, bin wall thickness
BOARD_THICKNESS = 0.02  # m
SHELF_WIDTH = 0.8  # m along y
#: The table: its top is z = 0, the robot's base stands on it at the origin.
TABLE = ((0.8, 0.7, 0.025), (0.3, -0.1, -0.025))


@dataclass(frozen=True)
class Box:
    """A box of the scene: half extents and centre, base frame, m (axes along the base's)."""

    half: tuple[float, float, float]
    center: tuple[float, float, float]


@dataclass(frozen=True)
class SceneLayout:
    """Every box of the bin-to-shelf scene, as both engines build it (see
    :mod:`admitsim.backends.pybullet_backend` for the scene in words).

    Attributes
    ----------
    table, payload : Box
        The payload's box is where it rests at the start (on the table, under the grasp
        waypoint): the cube, or the bar reaching along the tool x (``payload.shape``).
    bin, shelf, crossbar : tuple of Box
        Static bodies made of several boxes: the bin's four walls; the shelf board and its
        four legs; the crossbar and its two posts.
    crossbar_z : float
        Height of the crossbar's underside, m (:func:`crossbar_underside_z`).
    payload_com : (3,) tuple
        The payload's centre of mass at rest, base frame, m.
    """

    table: Box
    bin: tuple[Box, ...]
    shelf: tuple[Box, ...]
    crossbar: tuple[Box, ...]
    payload: Box
    crossbar_z: float
    #: The grasp centre plus ``R_grasp @ payload.com_offset_m`` (the box's centre, but for
    #: a loaded cube).
    payload_com: tuple[float, float, float]


def scene_layout(conf: SimConf, payload, task) -> SceneLayout:
    """The scene's boxes from ``backend.scene.*``, the payload's size and the task's
    waypoints (the shelf and crossbar are centred on the release waypoint's y)."""
    sc = conf.scene
    wp = np.asarray(task.waypoints, float)
    y_task = float(wp[task.release_waypoint - 1][1])
    bx, by = (float(v) for v in sc.bin_center)
    ix, iy, h = (float(v) for v in sc.bin_size)
    w = WALL / 2
    walls = (
        Box((ix / 2 + WALL, w, h / 2), (bx, by + iy / 2 + w, h / 2)),
        Box((ix / 2 + WALL, w, h / 2), (bx, by - iy / 2 - w, h / 2)),
        Box((w, iy / 2, h / 2), (bx + ix / 2 + w, by, h / 2)),
        Box((w, iy / 2, h / 2), (bx - ix / 2 - w, by, h / 2)),
    )
    x0, d, top = float(sc.shelf_front_x), float(sc.shelf_depth), float(sc.board_top_z)
    half_w = SHELF_WIDTH / 2
    leg_h = (top - BOARD_THICKNESS) / 2
    board = Box((d / 2, half_w, BOARD_THICKNESS / 2),
                (x0 + d / 2, y_task, top - BOARD_THICKNESS / 2))
    shelf = (board,) + tuple(Box((0.01, 0.01, leg_h), (x, y_task + s * (half_w - 0.01), leg_h))
                             for x in (x0 + 0.01, x0 + d - 0.01) for s in (-1, 1))
    zc, tc = crossbar_underside_z(conf, payload, task), float(sc.crossbar_thickness)
    post_h = (zc + tc - top) / 2
    xc = x0 + CROSSBAR_DEPTH / 2
    crossbar = (Box((CROSSBAR_DEPTH / 2, half_w, tc / 2), (xc, y_task, zc + tc / 2)),) + tuple(
        Box((CROSSBAR_DEPTH / 2, 0.01, post_h), (xc, y_task + s * (half_w - 0.01), top + post_h))
        for s in (-1, 1))
    return SceneLayout(table=Box(*TABLE), bin=walls, shelf=shelf, crossbar=crossbar,
                       crossbar_z=zc, **_payload_at_rest(payload, task))


def _payload_at_rest(payload, task) -> dict:
    """The payload's box and centre of mass on the table under the grasp waypoint, the
    grasp centre at its grasped section's centre (``payload.shape``, ``payload.com_offset_m``:
    see :class:`admitsim.config.PayloadConf`). The tool frame there is the task's tool-down
    pose (:func:`admitsim.robots.ur5e.tool_down_pose`), so the offset in the base frame is
    ``(x, -y, -z)``: a bar along the tool x lies along the base x."""
    g = task.waypoints[task.grasp_waypoint - 1]
    sx, sy, sz = (float(v) for v in payload.size)
    grasp = (float(g[0]), float(g[1]), sz / 2)
    r = ur5e.tool_down_pose(np.zeros(3))[:3, :3] @ np.asarray(payload.com_offset_m, float)
    com = tuple(float(c + d) for c, d in zip(grasp, r))
    if payload.shape == "bar":  # uniform: its centre of mass is its centre
        return {"payload": Box((abs(float(r[0])) + sx / 2, sy / 2, sz / 2), com),
                "payload_com": com}
    return {"payload": Box((sx / 2, sy / 2, sz / 2), grasp), "payload_com": com}


def check_payload_in_bin(trial: "TrialConf", conf: SimConf) -> None:
    """A bar longer than the bin cannot rest in it: its footprint at rest lies inside the
    bin's walls (the cube under the grasp waypoint is the paper's and is left as it is)."""
    if trial.payload.shape != "bar":
        return
    box = _payload_at_rest(trial.payload, trial.task)["payload"]
    sc = conf.scene
    for axis, name in ((0, "x"), (1, "y")):
        lo, hi = box.center[axis] - box.half[axis], box.center[axis] + box.half[axis]
        c, half = float(sc.bin_center[axis]), float(sc.bin_size[axis]) / 2
        if lo < c - half or hi > c + half:
            raise ParamError("payload.com_offset_m", list(trial.payload.com_offset_m),
                             f"the bar spans {name} = {lo:.3f}..{hi:.3f} m at rest, outside the "
                             f"bin ({c - half:.3f}..{c + half:.3f} m): move backend.scene."
                             "bin_center or widen bin_size (conf/scenario/offcentre.yaml)")


def crossbar_underside_z(conf: SimConf, payload, task) -> float:
    """Height of the crossbar's underside (m): ``scene.crossbar_underside_z``, or
    ``slot_clearance`` above the highest point of the arm + gripper geometry that passes
    under the crossbar (x within its depth) while the TCP moves from the waypoint before the
    release to the release, tool down.

    The arm's path is the straight line between the two waypoints (5 and 6 in the paper's
    task). Cached: every trial of a sweep builds the same scene.
    """
    sc = conf.scene
    if sc.crossbar_underside_z is not None:
        return float(sc.crossbar_underside_z)
    i6 = task.release_waypoint - 1
    path = (tuple(task.waypoints[i6 - 1]), tuple(task.waypoints[i6]))
    return _highest_on_path(float(sc.shelf_front_x), float(payload.size[2]), path,
                            tuple(task.waypoints[0])) + float(sc.slot_clearance)


@functools.lru_cache(maxsize=64)
def _highest_on_path(shelf_front_x: float, payload_h: float, path: tuple, start: tuple) -> float:
    x0, x1 = shelf_front_x, shelf_front_x + CROSSBAR_DEPTH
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


def home_q(task) -> np.ndarray:
    """Joint positions ``(6,)`` rad with the TCP at waypoint 1, tool down, elbow up."""
    return _home_q(tuple(float(x) for x in task.waypoints[0]))


@functools.lru_cache(maxsize=64)
def _home_q(start: tuple) -> np.ndarray:
    q = ur5e.inverse_kinematics(ur5e.tool_down_pose(np.asarray(start, float)), ur5e.HOME_SEED,
                                ur5e.GRIPPER.tcp_z)
    q.flags.writeable = False  # cached: shared by every trial of the process
    return q


@functools.cache
def _dposv():
    # SciPy's LAPACK is imported on the first solve, not when a config is validated.
    from scipy.linalg import lapack

    return lapack.dposv


def dls(jacobian: np.ndarray, twist) -> np.ndarray:
    """Joint velocities ``(6,)`` rad/s of the six arm joints for a TCP twist, by damped least
    squares: ``qd = J^T (J J^T + lambda^2 I)^-1 v`` with ``lambda =`` :data:`DLS_DAMPING`.

    Parameters
    ----------
    jacobian : (6, n) array
        The engine's geometric Jacobian at the TCP (linear rows first, base frame); the arm's
        joints are its first six columns (an engine may have more: fingers, free bodies).
    twist : (6,) sequence
        TCP linear (m/s) and angular (rad/s) velocity, base frame.

    ``J J^T + lambda^2 I`` is symmetric positive definite, so one LAPACK Cholesky solve
    (``dposv``) does it: ``np.linalg.solve`` costs four times as much per tick, in its checks
    rather than its arithmetic.
    """
    jac = jacobian[:, :6]
    a = jac @ jac.T
    a += _DLS_EYE
    _, y, info = _dposv()(a, twist)
    if info != 0:  # not positive definite: only a non-finite Jacobian gets here
        raise FloatingPointError(f"damped least squares failed (LAPACK dposv info={info})")
    return jac.T @ y


class SpeedL:
    """UR's ``speedL`` in a simulator: the commanded TCP twist limited in linear speed
    (``speed_cap``, m/s) and in acceleration (``acceleration``: m/s² on the linear part,
    rad/s² on the angular part, per control period ``dt``), then mapped onto the arm's joints
    by :func:`dls` and scaled down uniformly to the joint speed limit (pi rad/s).

    The engine's velocity motors then execute the joint velocities.
    """

    def __init__(self, speed_cap: float, acceleration: float, dt: float) -> None:
        self.speed_cap = float(speed_cap)
        self._step = float(acceleration) * float(dt)
        self.twist: tuple[float, ...] = (0.0,) * 6

    def reset(self) -> None:
        """The arm at rest: the twist being executed is zero."""
        self.twist = (0.0,) * 6

    def limit(self, tcp_velocity: np.ndarray) -> tuple[float, ...]:
        """The twist executed this period (after the speed cap and the acceleration limit),
        from the commanded one ``(6,)`` m/s, rad/s, base frame.

        Raises
        ------
        ValueError
            If the command is not a finite ``(6,)`` array.
        """
        v = np.asarray(tcp_velocity, dtype=float)
        if v.shape != (6,):
            raise ValueError(f"tcp_velocity must be a (6,) array, got shape {v.shape}")
        vx, vy, vz, wx, wy, wz = v.tolist()
        if not math.isfinite(vx + vy + vz + wx + wy + wz):
            raise ValueError(f"tcp_velocity must be finite, got {v!r}")
        # Plain floats: this runs every tick.
        vx, vy, vz = cap_norm(vx, vy, vz, self.speed_cap)
        step = self._step
        cx, cy, cz, cwx, cwy, cwz = self.twist
        dx, dy, dz = cap_norm(vx - cx, vy - cy, vz - cz, step)
        ex, ey, ez = cap_norm(wx - cwx, wy - cwy, wz - cwz, step)
        self.twist = (cx + dx, cy + dy, cz + dz, cwx + ex, cwy + ey, cwz + ez)
        return self.twist

    def joint_velocities(self, jacobian: np.ndarray) -> list[float]:
        """Joint velocities (6 floats, rad/s) that execute :attr:`twist`, within pi rad/s."""
        qd = dls(jacobian, self.twist).tolist()
        peak = max(map(abs, qd))
        if peak > ur5e.JOINT_SPEED_LIMIT:
            qd = [x * (ur5e.JOINT_SPEED_LIMIT / peak) for x in qd]
        return qd


def quat_to_rotvec(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Rotation vector of a unit quaternion ``(x, y, z, w)``, angle in ``[0, pi]``, in plain
    floats (a tenth of the cost of :func:`admitsim.frames.matrix_to_rotvec` per tick).

    Exact up to rounding at every angle (tested against the quaternion's matrix): the
    tool-down pose of the task is within microradians of pi, where both signs of the axis
    are the same rotation only at pi itself. There (``w == 0``) it takes
    ``matrix_to_rotvec``'s sign, the largest axis component positive.
    """
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (0.0, 0.0, 0.0)
    if w == 0.0 and max((abs(x), x), (abs(y), y), (abs(z), z))[1] < 0.0:
        x, y, z = -x, -y, -z
    k = 2.0 * math.atan2(s, w) / s
    return (x * k, y * k, z * k)


def gripper_state(closing: bool, held: bool, opening_m: float, finger_speeds, ticks: int
                  ) -> GripperState:
    """The simulated gripper as a Robotiq reports it: ``closed`` once a close has held an
    object or the fingers have stopped (below 1 mm/s, after 10 periods), ``object_detected``
    while the grasp holds the payload."""
    if closing:
        still = abs(finger_speeds[0]) < 1e-3 and abs(finger_speeds[1]) < 1e-3
        closed = held or (still and ticks > 10)
    else:
        closed = False
    return GripperState(opening_m=float(opening_m), closed=closed, object_detected=held)


class SensedObservation:
    """The observation of a simulated UR5e, from the engine's true signals and the sensor
    model's errors, in the conventions of :mod:`admitsim.backends.base`.

    One engine-free place for what a simulated wrist sensor and tool accelerometer report:
    the errors of :class:`admitsim.sensors.SensorModel` are added in the sensor's own (tool
    flange) frame, where a real sensor's errors arise; ``wrench_base`` is the sensed wrench
    rotated into the base frame with its torque moved from the flange to the TCP (UR's
    ``actual_TCP_force``); ``accel_base`` is the sensed specific force rotated into the base.

    Parameters
    ----------
    conf : SensorConf
    dt : float
        Control period, s.
    tcp_z : float
        TCP offset along the flange z axis, m.
    """

    def __init__(self, conf: SensorConf, dt: float, tcp_z: float) -> None:
        self.sensor = SensorModel(conf, dt)
        self.tcp_z = float(tcp_z)

    def reset(self, rng: np.random.Generator) -> None:
        """Start the sensor model over with this generator."""
        self.sensor.reset(rng)

    def make(self, t: float, rot, tcp, quat, twist_tcp, wrench_flange, accel_tool, q,
             gripper: GripperState, contacts: frozenset) -> Observation:
        """The observation of one control period.

        Parameters
        ----------
        t : float
            Backend time, s.
        rot : 9 floats
            Row-major rotation tool (flange) frame -> base frame.
        tcp : 3 floats
            TCP position, base frame, m.
        quat : 4 floats
            The flange's orientation, ``(x, y, z, w)``.
        twist_tcp : 6 floats
            TCP linear (m/s) and angular (rad/s) velocity, base frame.
        wrench_flange : 6 floats
            True force (N) and torque (N·m, about the flange origin) that the tool side
            exerts on the robot, flange frame.
        accel_tool : 3 floats
            True specific force ``p'' - g`` of the flange origin, flange frame, m/s².
        q : 6 floats
            Arm joint positions, rad.
        """
        e = self.sensor.errors()
        fx, fy, fz, mx, my, mz = wrench_flange
        ax, ay, az = accel_tool
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = rot
        # What the sensors report, in their own (tool) frame: the true values plus errors.
        fx, fy, fz = fx + e[0], fy + e[1], fz + e[2]
        mx, my, mz = mx + e[3], my + e[4], mz + e[5]
        ax, ay, az = ax + e[6], ay + e[7], az + e[8]
        bx, by, bz = (r0 * fx + r1 * fy + r2 * fz, r3 * fx + r4 * fy + r5 * fz,
                      r6 * fx + r7 * fy + r8 * fz)
        tx, ty, tz = (r0 * mx + r1 * my + r2 * mz, r3 * mx + r4 * my + r5 * mz,
                      r6 * mx + r7 * my + r8 * mz)
        # Torque about the TCP: tau_tcp = tau_flange - (p_tcp - o) x f, p_tcp - o = h z_tool.
        h = self.tcp_z
        zx, zy, zz = r2, r5, r8
        tx -= h * (zy * bz - zz * by)
        ty -= h * (zz * bx - zx * bz)
        tz -= h * (zx * by - zy * bx)
        # One array for every vector of the observation, the fields are views of it: a NumPy
        # call costs about a microsecond, the arithmetic of a whole 3x3 rotation as much.
        buf = np.array((
            *tcp, *quat_to_rotvec(*quat), *twist_tcp,
            bx, by, bz, tx, ty, tz, fx, fy, fz, mx, my, mz,
            r0 * ax + r1 * ay + r2 * az, r3 * ax + r4 * ay + r5 * az, r6 * ax + r7 * ay + r8 * az,
            ax, ay, az, *q))
        return Observation(t=t, tcp_pose=buf[0:6], tcp_twist=buf[6:12], wrench_base=buf[12:18],
                           wrench_tool=buf[18:24], accel_base=buf[24:27], accel_tool=buf[27:30],
                           gripper=gripper, q=buf[30:36], contacts=contacts)
