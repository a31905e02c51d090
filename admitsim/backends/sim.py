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
from typing import TYPE_CHECKING, Any, ClassVar, Optional

import numpy as np

from admitsim.backends.base import BackendConf, GripperState, Observation
from admitsim.frames import cap_norm
from admitsim.params import ParamError, flag, param
from admitsim.robots import ur5e
from admitsim.sensors import SensorConf, SensorModel

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["DLS_DAMPING", "SETTLE_STEPS", "Box", "HeldComTruth", "SceneConf", "SceneLayout",
           "SensedObservation",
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

    pushable: ClassVar[bool] = True  # its backends apply_external_force in the engine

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
        if sc.crossbar_underside_z is None:
            # Computed from the path to the release: a release that does not pass over the
            # board puts it lower, and the crossbar's posts would have no height (MuJoCo
            # refuses such a box; PyBullet builds it inverted).
            zc = crossbar_underside_z(self, trial.payload, trial.task)
            if zc <= top:
                i = trial.task.release_waypoint
                raise ParamError(
                    f"task.waypoints[{i - 1}]", list(trial.task.waypoints[i - 1]),
                    f"the path to the release waypoint {i} puts the crossbar's underside at "
                    f"{zc:.3f} m (its highest point + backend.scene.slot_clearance), not above "
                    f"the payload's top on the shelf board ({top:g} m): release on the board, "
                    "or set backend.scene.crossbar_underside_z")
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
_DLS_LAMBDA2 = DLS_DAMPING**2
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
    """The payload at rest (under the grasp waypoint) lies inside the bin's walls: a bar
    longer than the bin cannot rest in it, and a bin moved away from the grasp (or a grasp
    away from the bin) would leave the scene's bin out of the task."""
    box = _payload_at_rest(trial.payload, trial.task)["payload"]
    sc = conf.scene
    for axis, name in ((0, "x"), (1, "y")):
        lo, hi = box.center[axis] - box.half[axis], box.center[axis] + box.half[axis]
        c, half = float(sc.bin_center[axis]), float(sc.bin_size[axis]) / 2
        if lo < c - half or hi > c + half:
            if trial.payload.shape == "bar":
                raise ParamError("payload.com_offset_m", list(trial.payload.com_offset_m),
                                 f"the bar spans {name} = {lo:.3f}..{hi:.3f} m at rest, outside "
                                 f"the bin ({c - half:.3f}..{c + half:.3f} m): move backend."
                                 "scene.bin_center or widen bin_size "
                                 "(conf/scenario/offcentre.yaml)")
            raise ParamError("backend.scene.bin_center", [float(v) for v in sc.bin_center],
                             f"the payload rests at {name} = {lo:.3f}..{hi:.3f} m under the "
                             f"grasp waypoint, outside the bin ({c - half:.3f}..{c + half:.3f} "
                             "m): put the bin under it")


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


def dls(jac, twist) -> list[float]:
    """Joint velocities (6 floats, rad/s) of the six arm joints for a TCP twist, by damped
    least squares: ``qd = J^T (J J^T + lambda^2 I)^-1 v`` with ``lambda =`` :data:`DLS_DAMPING`.

    Parameters
    ----------
    jac : 36 floats
        The geometric Jacobian of the arm's six joints (base frame) at the point whose twist
        is commanded, column by column: joint 1's linear x, y, z and angular x, y, z, then
        joint 2's, ... (:func:`admitsim.robots.ur5e.tcp_kinematics` gives it in this order).
    twist : 6 floats
        TCP linear (m/s) and angular (rad/s) velocity, base frame.

    ``J J^T + lambda^2 I`` is symmetric positive definite: its Cholesky factor ``L``, then
    ``L z = v``, ``L^T y = z`` and ``qd = J^T y``, written out element by element in plain
    floats (``jRC`` is row R, column C of J; ``aRC``, ``lRC`` the lower triangles of the
    matrix and of its factor). Unrolled, the 6x6 solve costs less than the five NumPy and
    LAPACK calls of the same arithmetic on arrays, each of which costs more in its checks
    than in its flops (tested against ``np.linalg.solve`` of the same equations).
    """
    lam2 = _DLS_LAMBDA2
    (
        j00, j10, j20, j30, j40, j50,
        j01, j11, j21, j31, j41, j51,
        j02, j12, j22, j32, j42, j52,
        j03, j13, j23, j33, j43, j53,
        j04, j14, j24, j34, j44, j54,
        j05, j15, j25, j35, j45, j55,
    ) = jac
    v0, v1, v2, v3, v4, v5 = twist
    a00 = j00 * j00 + j01 * j01 + j02 * j02 + j03 * j03 + j04 * j04 + j05 * j05 + lam2
    a10 = j10 * j00 + j11 * j01 + j12 * j02 + j13 * j03 + j14 * j04 + j15 * j05
    a11 = j10 * j10 + j11 * j11 + j12 * j12 + j13 * j13 + j14 * j14 + j15 * j15 + lam2
    a20 = j20 * j00 + j21 * j01 + j22 * j02 + j23 * j03 + j24 * j04 + j25 * j05
    a21 = j20 * j10 + j21 * j11 + j22 * j12 + j23 * j13 + j24 * j14 + j25 * j15
    a22 = j20 * j20 + j21 * j21 + j22 * j22 + j23 * j23 + j24 * j24 + j25 * j25 + lam2
    a30 = j30 * j00 + j31 * j01 + j32 * j02 + j33 * j03 + j34 * j04 + j35 * j05
    a31 = j30 * j10 + j31 * j11 + j32 * j12 + j33 * j13 + j34 * j14 + j35 * j15
    a32 = j30 * j20 + j31 * j21 + j32 * j22 + j33 * j23 + j34 * j24 + j35 * j25
    a33 = j30 * j30 + j31 * j31 + j32 * j32 + j33 * j33 + j34 * j34 + j35 * j35 + lam2
    a40 = j40 * j00 + j41 * j01 + j42 * j02 + j43 * j03 + j44 * j04 + j45 * j05
    a41 = j40 * j10 + j41 * j11 + j42 * j12 + j43 * j13 + j44 * j14 + j45 * j15
    a42 = j40 * j20 + j41 * j21 + j42 * j22 + j43 * j23 + j44 * j24 + j45 * j25
    a43 = j40 * j30 + j41 * j31 + j42 * j32 + j43 * j33 + j44 * j34 + j45 * j35
    a44 = j40 * j40 + j41 * j41 + j42 * j42 + j43 * j43 + j44 * j44 + j45 * j45 + lam2
    a50 = j50 * j00 + j51 * j01 + j52 * j02 + j53 * j03 + j54 * j04 + j55 * j05
    a51 = j50 * j10 + j51 * j11 + j52 * j12 + j53 * j13 + j54 * j14 + j55 * j15
    a52 = j50 * j20 + j51 * j21 + j52 * j22 + j53 * j23 + j54 * j24 + j55 * j25
    a53 = j50 * j30 + j51 * j31 + j52 * j32 + j53 * j33 + j54 * j34 + j55 * j35
    a54 = j50 * j40 + j51 * j41 + j52 * j42 + j53 * j43 + j54 * j44 + j55 * j45
    a55 = j50 * j50 + j51 * j51 + j52 * j52 + j53 * j53 + j54 * j54 + j55 * j55 + lam2
    l00 = math.sqrt(a00)
    r0 = 1.0 / l00
    l10 = a10 * r0
    l20 = a20 * r0
    l30 = a30 * r0
    l40 = a40 * r0
    l50 = a50 * r0
    l11 = math.sqrt(a11 - l10 * l10)
    r1 = 1.0 / l11
    l21 = (a21 - l20 * l10) * r1
    l31 = (a31 - l30 * l10) * r1
    l41 = (a41 - l40 * l10) * r1
    l51 = (a51 - l50 * l10) * r1
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    r2 = 1.0 / l22
    l32 = (a32 - l30 * l20 - l31 * l21) * r2
    l42 = (a42 - l40 * l20 - l41 * l21) * r2
    l52 = (a52 - l50 * l20 - l51 * l21) * r2
    l33 = math.sqrt(a33 - l30 * l30 - l31 * l31 - l32 * l32)
    r3 = 1.0 / l33
    l43 = (a43 - l40 * l30 - l41 * l31 - l42 * l32) * r3
    l53 = (a53 - l50 * l30 - l51 * l31 - l52 * l32) * r3
    l44 = math.sqrt(a44 - l40 * l40 - l41 * l41 - l42 * l42 - l43 * l43)
    r4 = 1.0 / l44
    l54 = (a54 - l50 * l40 - l51 * l41 - l52 * l42 - l53 * l43) * r4
    l55 = math.sqrt(a55 - l50 * l50 - l51 * l51 - l52 * l52 - l53 * l53 - l54 * l54)
    r5 = 1.0 / l55
    z0 = v0 * r0
    z1 = (v1 - l10 * z0) * r1
    z2 = (v2 - l20 * z0 - l21 * z1) * r2
    z3 = (v3 - l30 * z0 - l31 * z1 - l32 * z2) * r3
    z4 = (v4 - l40 * z0 - l41 * z1 - l42 * z2 - l43 * z3) * r4
    z5 = (v5 - l50 * z0 - l51 * z1 - l52 * z2 - l53 * z3 - l54 * z4) * r5
    y5 = z5 * r5
    y4 = (z4 - l54 * y5) * r4
    y3 = (z3 - l43 * y4 - l53 * y5) * r3
    y2 = (z2 - l32 * y3 - l42 * y4 - l52 * y5) * r2
    y1 = (z1 - l21 * y2 - l31 * y3 - l41 * y4 - l51 * y5) * r1
    y0 = (z0 - l10 * y1 - l20 * y2 - l30 * y3 - l40 * y4 - l50 * y5) * r0
    if not math.isfinite(y0 + y1 + y2 + y3 + y4 + y5):  # only a non-finite Jacobian or twist
        raise FloatingPointError("damped least squares: non-finite Jacobian or twist")
    return [
        j00 * y0 + j10 * y1 + j20 * y2 + j30 * y3 + j40 * y4 + j50 * y5,
        j01 * y0 + j11 * y1 + j21 * y2 + j31 * y3 + j41 * y4 + j51 * y5,
        j02 * y0 + j12 * y1 + j22 * y2 + j32 * y3 + j42 * y4 + j52 * y5,
        j03 * y0 + j13 * y1 + j23 * y2 + j33 * y3 + j43 * y4 + j53 * y5,
        j04 * y0 + j14 * y1 + j24 * y2 + j34 * y3 + j44 * y4 + j54 * y5,
        j05 * y0 + j15 * y1 + j25 * y2 + j35 * y3 + j45 * y4 + j55 * y5,
    ]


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

    def joint_velocities(self, jac) -> list[float]:
        """Joint velocities (6 floats, rad/s) that execute :attr:`twist`, within pi rad/s,
        from the arm's Jacobian (36 floats, column by column: :func:`dls`)."""
        qd = dls(jac, self.twist)
        peak = max(map(abs, qd))
        if peak > ur5e.JOINT_SPEED_LIMIT:
            qd = [x * (ur5e.JOINT_SPEED_LIMIT / peak) for x in qd]
        return qd


class HeldComTruth:
    """The payload's true centre of mass in the grasp, for the estimate to be measured against
    (``payload_com_grasp_m`` in a simulated run's metrics): the mean, tool frame, from the
    TCP, of samples taken every :attr:`PERIOD` ticks while the grasp holds the payload and it
    touches nothing else (a carry, not a grasp or a release against a surface).

    Not the configured ``payload.com_offset_m``: a simulated grasp seats the payload a fraction
    of a millimetre off its configured place (0.49 mm below it in PyBullet, 0.33 in MuJoCo, for
    the 0.1 m bar), and it holds it there within 0.01 mm over a carry. A sample takes the
    flange pose the tick's observation already has and asks the engine only for the payload's
    position (PyBullet: one call every :attr:`PERIOD` ticks; MuJoCo: a read of its data).
    """

    PERIOD = 20

    def __init__(self) -> None:
        self._sum = [0.0, 0.0, 0.0]
        self._n = 0

    def add(self, rot, tcp, com) -> None:
        """One sample: the payload's centre of mass ``com`` and the TCP ``tcp`` (base frame,
        m), with ``rot`` the tool frame's row-major rotation (tool -> base) of the same tick:
        the backend's own flange pose of its observation, so nothing is computed twice."""
        dx, dy, dz = com[0] - tcp[0], com[1] - tcp[1], com[2] - tcp[2]
        r = (rot[0] * dx + rot[3] * dy + rot[6] * dz, rot[1] * dx + rot[4] * dy + rot[7] * dz,
             rot[2] * dx + rot[5] * dy + rot[8] * dz)  # R^T (com - tcp)
        self._sum = [s + float(x) for s, x in zip(self._sum, r)]
        self._n += 1

    def mean(self) -> list[float] | None:
        """The mean (m), or None if nothing was held away from every surface."""
        return [s / self._n for s in self._sum] if self._n else None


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
    return GripperState(float(opening_m), closed, held)  # (opening_m, closed, object_detected)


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
        # Positional (t, tcp_pose, tcp_twist, wrench_base, wrench_tool, accel_base, accel_tool,
        # gripper, q, contacts): a frozen dataclass's keywords cost a microsecond more.
        return Observation(t, buf[0:6], buf[6:12], buf[12:18], buf[18:24], buf[24:27],
                           buf[27:30], gripper, buf[30:36], contacts)
