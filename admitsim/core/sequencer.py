"""Waypoint sequencer of the pick-and-place task (paper Sec. 5).

The robot moves toward the current waypoint ``p0`` until the Euclidean error of the TCP falls
below ``epsilon``; it then moves on. At the grasp waypoint it closes the gripper, at the release
waypoint it opens it, and in both cases it holds the waypoint for ``gripper_wait_s`` before going
on. A waypoint that is not reached within ``timeout_s`` ends the task as failed with the reason
``waypoint_timeout:<n>`` (n is 1-based, as in the paper's Fig. 3). Past the paper:
``task.dwell_s`` holds a reached waypoint before moving on (phase ``DWELL``: a push can land
while the arm holds still), and ``task.contact_waypoints`` are waypoints inside an obstacle
(the contact scenario), held for their dwell and left without being reached.

How ``p0`` gets to the current waypoint is the reference generator's business
(``task.reference``, :mod:`admitsim.core.reference`): the paper's step puts it there at once;
a generated reference moves it there within the arm's limits, and the waypoint counts as
reached only once the reference has arrived and the TCP is within ``epsilon`` of it.

Past the paper (issue 17): ``task.orientations`` gives the tool an orientation per waypoint
(rotation vectors about base axes, relative to the start orientation), and the reference then
carries it as ``Reference.rot0`` (base frame), stepping or turning with ``p0``; reaching stays
on the position unless ``task.orientation_epsilon`` is given (:class:`WaypointSequencer`).
Without ``task.orientations`` nothing changes: ``rot0`` is None and the start orientation is
held, as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

import numpy as np

from admitsim.core.reference import (
    REFERENCES,
    ReferenceGenerator,
    StepReference,
    make_reference,
)
from admitsim.frames import quat_mul, quat_slerp, quat_to_rotvec, rotvec_to_quat
from admitsim.params import ParamError, param

__all__ = ["GripperCommand", "Phase", "Reference", "TaskConf", "WaypointSequencer",
           "reference_of"]

GripperCommand = Literal["open", "close"] | None
"""``"open"``, ``"close"``, or ``None`` to leave the gripper as it is."""

#: The largest reorientation ``task.orientations`` may ask of the wrist from its start, rad.
#: A carrying motion tilts by tens of degrees; the bound catches degrees typed as radians
#: (25 for 25°) before the arm tries to turn by four revolutions.
MAX_ORIENTATION_RAD = math.radians(60.0)


@dataclass
class TaskConf:
    """The waypoints of the bin-to-shelf task (paper Fig. 3) and when the gripper acts
    (``task.*``). Base frame, m."""

    waypoints: list[Any] = param(
        [
            [0.40, -0.15, 0.25],  # 1 start above the bin
            [0.40, -0.15, 0.12],  # 2 pre-grasp above the payload
            [0.40, -0.15, 0.025],  # 3 grasp: close the gripper
            [0.40, -0.15, 0.22],  # 4 lift
            [0.58, -0.15, 0.22],  # 5 in front of the shelf opening
            [0.72, -0.15, 0.22],  # 6 place on the shelf board: open the gripper
        ],
        unit="m", min_length=1, help="the reference positions [x, y, z], base frame")
    epsilon: float = param(0.0035, unit="m", gt=0,
                           help="a waypoint is reached when |p_tcp - waypoint| < epsilon")
    timeout_s: float = param(8.0, unit="s", gt=0,
                             help="time allowed per waypoint, once the reference is on it")
    grasp_waypoint: int = param(3, ge=1, help="close the gripper at this waypoint (1-based)")
    release_waypoint: int = param(6, ge=1, help="open the gripper at this waypoint (1-based)")
    gripper_wait_s: float = param(0.6, unit="s", ge=0,
                                  help="hold still at a gripper event before moving on")
    dwell_s: Any = param(0.0, unit="s", ge=0,
                         help="hold a waypoint this long once reached (after a gripper "
                         "event's wait): one value, or one per waypoint")
    contact_waypoints: list[int] = param(
        [], ge=1, help="waypoints inside an obstacle (the contact scenario): held for their "
        "dwell_s once the reference is on them, then left, reached or not")
    reference: str = param("step", choices=REFERENCES,
                           help="p0 between waypoints: step (the paper's jumps) or ruckig (a "
                           "jerk-limited profile within the arm's limits)")
    reference_speed_fraction: float = param(
        0.5, gt=0, le=1, help="ruckig reference: top speed as a fraction of backend.speed_cap "
        "(the rest is left to what forces add)")
    reference_accel_fraction: float = param(
        0.2, gt=0, le=1, help="ruckig reference: top acceleration as a fraction of "
        "backend.acceleration (speedL's)")
    reference_jerk: float = param(10.0, unit="m/s³", gt=0, le=1000,
                                  help="ruckig reference: jerk limit")
    orientations: list[Any] | None = param(
        None, unit="rad", help="the tool's orientation at each waypoint: a rotation vector "
        "[rx, ry, rz] about base axes relative to the start orientation (|angle| <= 60°), or "
        "null for the start orientation; null: the start orientation throughout (the paper)")
    orientation_epsilon: float | None = param(
        None, unit="rad", gt=0, le=math.pi, help="with orientations: a waypoint is reached "
        "only once the tool is also within this angle of its orientation; null: on the "
        "position alone (the paper)")

    def check(self) -> None:
        """Each waypoint is three finite numbers; the gripper events are waypoints, in order;
        orientations, if given, are one per waypoint and within :data:`MAX_ORIENTATION_RAD`."""
        for i, wp in enumerate(self.waypoints):
            if not isinstance(wp, (list, tuple)) or len(wp) != 3:
                raise ParamError(f"task.waypoints[{i}]", wp, "expected a list of 3 numbers")
            for j, v in enumerate(wp):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ParamError(f"task.waypoints[{i}][{j}]", v, "expected a finite number")
        n = len(self.waypoints)
        for key in ("grasp_waypoint", "release_waypoint"):
            v = getattr(self, key)
            if not 1 <= v <= n:
                raise ParamError(f"task.{key}", v, f"expected a waypoint number 1..{n}")
        if self.release_waypoint <= self.grasp_waypoint:
            raise ParamError("task.release_waypoint", self.release_waypoint,
                             "expected a waypoint after grasp_waypoint")
        dwell = self.dwell_s
        if isinstance(dwell, (list, tuple)):
            if len(dwell) != n:
                raise ParamError("task.dwell_s", list(dwell),
                                 f"expected one number or a list of {n} (one per waypoint)")
            values = [(f"task.dwell_s[{i}]", v) for i, v in enumerate(dwell)]
        else:
            values = [("task.dwell_s", dwell)]
        for key, v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ParamError(key, v, "expected a number >= 0 s")
        for i, c in enumerate(self.contact_waypoints):
            if not 1 <= c <= n:
                raise ParamError(f"task.contact_waypoints[{i}]", c,
                                 f"expected a waypoint number 1..{n}")
            if c in (self.grasp_waypoint, self.release_waypoint):
                raise ParamError(f"task.contact_waypoints[{i}]", c,
                                 "expected a waypoint without a gripper event")
        rots = self.orientations
        if rots is not None:
            if not isinstance(rots, (list, tuple)) or len(rots) != n:
                raise ParamError("task.orientations", rots,
                                 f"expected a list of {n} (one per waypoint): rotation vectors "
                                 "[rx, ry, rz] in rad, or null")
            for i, v in enumerate(rots):
                if v is None:
                    continue
                key = f"task.orientations[{i}]"
                if not isinstance(v, (list, tuple)) or len(v) != 3:
                    raise ParamError(key, v, "expected a rotation vector [rx, ry, rz] in rad, "
                                     "or null")
                for j, x in enumerate(v):
                    if isinstance(x, bool) or not isinstance(x, (int, float)) \
                            or not math.isfinite(x):
                        raise ParamError(f"{key}[{j}]", x, "expected a finite number (rad)")
                angle = math.sqrt(sum(float(x) * float(x) for x in v))
                if angle > MAX_ORIENTATION_RAD:
                    raise ParamError(key, v, f"expected a rotation of at most "
                                     f"{math.degrees(MAX_ORIENTATION_RAD):.0f}° "
                                     f"({MAX_ORIENTATION_RAD:.3f} rad), got "
                                     f"{math.degrees(angle):.1f}°")
        if self.orientation_epsilon is not None and rots is None:
            raise ParamError("task.orientation_epsilon", self.orientation_epsilon,
                             "needs task.orientations (without them the start orientation "
                             "is held, not reached)")


def reference_of(task: TaskConf, speed_cap: float | None = None,
                 acceleration: float | None = None,
                 angular_speed_cap: float | None = None) -> ReferenceGenerator:
    """The reference generator of ``task.reference``, its limits as fractions of the arm's
    ``speed_cap`` (m/s) and ``acceleration`` (m/s²), and with ``task.orientations`` of the
    controller's ``angular_speed_cap`` (rad/s) for the turns."""
    if task.reference == "step":
        return StepReference()
    if speed_cap is None or acceleration is None:
        raise ValueError(f"task.reference={task.reference} needs the arm's speed_cap and "
                         "acceleration")
    return make_reference(task.reference, speed_cap, acceleration,
                          task.reference_speed_fraction, task.reference_accel_fraction,
                          task.reference_jerk,
                          angular_speed_cap if task.orientations else None)


class Phase(IntEnum):
    """What the task is doing now (logged as an integer)."""

    APPROACH = 0  # moving toward the current waypoint
    GRASP = 1  # at the grasp waypoint, gripper closing
    RELEASE = 2  # at the release waypoint, gripper opening
    DONE = 3  # all waypoints reached
    FAILED = 4
    DWELL = 5  # holding a reached waypoint for its dwell_s (or pressing a contact waypoint)


@dataclass
class Reference:
    """The sequencer's output for one tick. One object is updated in place each tick, and its
    lists are the sequencer's own: read them, do not mutate them."""

    p0: list  # (3,) reference position p0 at this tick, base frame, m
    index: int  # 0-based index of the current waypoint
    phase: Phase
    gripper: GripperCommand  # command to send this tick (None: leave as is)
    carrying: bool  # the payload is held and has left the grasp waypoint
    # (3,) p0' (m/s) and p0'' (m/s²) of a moving reference; None for the paper's static one
    v0: list | None = None
    a0: list | None = None
    # (3,) reference orientation of the tool, a rotation vector (rad) in the base frame, as
    # ``tcp_pose[3:]``; None when the task has no orientations (hold the start orientation)
    rot0: list | None = None


class WaypointSequencer:
    """Steps through waypoints on TCP error; exposes its state for logging.

    Parameters
    ----------
    waypoints : (n, 3) array-like
        Reference positions, base frame, m.
    epsilon : float
        Reach threshold on the Euclidean TCP error, m.
    timeout_s : float
        Time allowed to reach each waypoint, s, from the moment the reference arrives on it.
    grasp_waypoint, release_waypoint : int
        1-based waypoint numbers at which the gripper closes and opens.
    gripper_wait_s : float
        Time to hold still at a gripper event, s.
    reference : ReferenceGenerator, optional
        How ``p0`` moves toward each waypoint (:mod:`admitsim.core.reference`); the paper's
        step by default. A waypoint counts as reached only once the reference has arrived on
        it and the TCP is within ``epsilon`` of it.
    dwell_s : float or (n,) sequence of float
        Time to hold each waypoint once reached, s (at a gripper waypoint, after
        ``gripper_wait_s``); 0 moves on at once, as the paper does.
    contact_waypoints : sequence of int
        1-based waypoints that lie inside an obstacle: the TCP cannot reach them, so each is
        held for its dwell from the tick the reference arrives on it, then left, and counted
        as reached; no timeout applies to it.
    orientations : (n,) sequence of (3,) sequence of float or None, optional
        The tool's orientation at each waypoint (``task.orientations``): a rotation vector
        (rad) about *base* axes, through the TCP, relative to the start orientation ``R_s``,
        so that the waypoint's orientation is ``R(Δ) R_s``; None for a waypoint at ``R_s``.
        None (the default): no orientation reference at all, ``Reference.rot0`` stays None
        and nothing of the tick changes (the paper's task).
    orientation_epsilon : float, optional
        Also gate reaching a waypoint on the angle between the tool and the waypoint's
        orientation, rad; None (the default): on the position alone.

    Orientation reference. ``Reference.rot0`` is the reference orientation as a rotation
    vector in the base frame (``tcp_pose[3:]``'s form). It moves with ``p0``: with the step
    reference it steps to a waypoint's orientation when ``p0`` steps to the waypoint; with a
    generated one it turns along the segment by a slerp on the same time law (the fraction
    of the path length covered), arriving with ``p0``. A segment without a position move is a
    step in orientation for either reference (the path-length profile has no time to spread
    it over): hold such a waypoint with a ``dwell_s``. The start orientation ``R_s`` is
    ``reset``'s ``rot_start`` or, if that is not given, the TCP's orientation at the first
    :meth:`update` (its ``tcp_position`` then has the pose's six numbers, as the controller
    passes them); until it is known ``rot0`` is None.

    Reaching. The paper reaches a waypoint on the TCP position error alone, and so does this
    sequencer by default with orientations too: the estimator wants the wrist to *dwell* at
    each orientation (``dwell_s``), not to hit it, and a wrist under a rotational admittance
    holding an uncompensated off-centre payload sags by ``τ / K_rot`` and might never come
    within a tight angle. ``orientation_epsilon`` adds the angle to the test (both errors
    under their thresholds) for tasks whose orientation matters at arrival (a placement);
    the angle is logged as :attr:`orientation_error_rad` either way.
    """

    def __init__(
        self,
        waypoints,
        epsilon: float,
        timeout_s: float,
        grasp_waypoint: int = 3,
        release_waypoint: int = 6,
        gripper_wait_s: float = 0.6,
        reference: ReferenceGenerator | None = None,
        dwell_s=0.0,
        contact_waypoints=(),
        orientations=None,
        orientation_epsilon: float | None = None,
    ) -> None:
        self.waypoints = np.array(waypoints, dtype=float)
        if self.waypoints.ndim != 2 or self.waypoints.shape[1] != 3:
            raise ValueError("waypoints must be an (n, 3) array")
        self._wp = self.waypoints.tolist()  # floats for the tick
        self.epsilon = float(epsilon)
        self.timeout_s = float(timeout_s)
        self.grasp_index = grasp_waypoint - 1
        self.release_index = release_waypoint - 1
        self.gripper_wait_s = float(gripper_wait_s)
        n = len(self._wp)
        self._dwell = ([float(d) for d in dwell_s] if isinstance(dwell_s, (list, tuple))
                       else [float(dwell_s)] * n)
        if len(self._dwell) != n:
            raise ValueError(f"dwell_s must be one value or {n}, got {dwell_s!r}")
        self._contact = [i + 1 in set(contact_waypoints) for i in range(n)]  # by 0-based index
        self.generator = StepReference() if reference is None else reference
        # The orientations as quaternions (w, x, y, z) of each waypoint's rotation from the
        # start, about base axes; None: the task has none.
        self._q_rel: list[tuple[float, float, float, float]] | None = None
        if orientations is not None:
            if len(orientations) != n:
                raise ValueError(f"orientations must be {n}, one per waypoint, got "
                                 f"{len(orientations)}")
            self._q_rel = [(1.0, 0.0, 0.0, 0.0) if o is None else rotvec_to_quat(*map(float, o))
                           for o in orientations]
        self.orientation_epsilon = (None if orientation_epsilon is None
                                    else float(orientation_epsilon))
        if self.orientation_epsilon is not None and self._q_rel is None:
            raise ValueError("orientation_epsilon needs orientations")
        self.reset(0.0)

    def reset(self, t: float, p_start=None, rot_start=None) -> None:
        """Start the task at time ``t`` (s) with waypoint 1 as the target. A moving reference
        starts at ``p_start`` (the TCP's position, 3 floats, m; default waypoint 1). The
        orientations are relative to ``rot_start`` (the TCP's rotation vector, base frame,
        rad; default: the TCP's orientation at the first :meth:`update`)."""
        self.index = 0
        self.phase = Phase.APPROACH
        self.t_enter = t  # time the current waypoint (or gripper wait) began
        self.reached = 0  # waypoints reached so far
        self.failure: str | None = None
        self.t_grasp: float | None = None  # time the gripper was told to close
        self.t_lift: float | None = None  # time the waypoint after the grasp became active
        self.error_m = math.inf
        self._carrying = False
        self.orientation_error_rad = math.inf
        gen = self.generator
        gen.reset(t, self._wp[0] if p_start is None else p_start)
        self._q_wp: list[tuple[float, float, float, float]] | None = None  # base frame
        self._rot0: list[float] | None = None
        if self._q_rel is not None:
            self._begin_segment(0)
        gen.start(t, self._wp[0])
        self.ref = Reference(p0=gen.p, index=0, phase=Phase.APPROACH, gripper=None,
                             carrying=False, v0=gen.v, a0=gen.a)
        if self._q_rel is not None and rot_start is not None:
            self._set_start(rotvec_to_quat(*map(float, rot_start)))

    def _set_start(self, q_start) -> None:
        """The start orientation is known: every waypoint's orientation, and the current
        segment turns from the start toward the current waypoint's."""
        w, x, y, z = q_start
        if w < 0.0:
            q_start = (-w, -x, -y, -z)
        self._q_wp = [quat_mul(q, q_start) for q in self._q_rel]
        self._q_from, self._q_to = q_start, self._q_wp[self.index]
        self._rot0 = [0.0, 0.0, 0.0]
        self._rot_fraction = -1.0  # forces the first _sample_rotation to write rot0
        self.ref.rot0 = self._rot0

    def _begin_segment(self, index: int) -> None:
        """Before the generator heads for waypoint ``index``: the segment's origin and
        direction, for the orientation's share of the path; and the orientations it turns
        between (from where the reference's orientation is now)."""
        o, p = list(self.generator.p), self._wp[index]
        d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
        length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self._seg = (o, [x / length for x in d] if length > 0 else [0.0, 0.0, 0.0], length)
        if self._q_wp is not None:
            self._q_from, self._q_to = self._q_to, self._q_wp[index]
            self._rot_fraction = -1.0

    def _turn_rad(self) -> float:
        """The angle the current segment turns the tool by, rad (0 while the start
        orientation, and with it the waypoints' orientations, is not known)."""
        if self._q_wp is None:
            return 0.0
        a, b = self._q_from, self._q_to
        dot = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        return 2.0 * math.acos(min(1.0, dot))

    def _sample_rotation(self) -> None:
        """``rot0`` at the reference's place on the current segment (a slerp between the
        segment's two orientations by the share of the turn the generator planned, or of the
        path covered when it plans none)."""
        gen = self.generator
        o, u, length = self._seg
        if gen.turn_fraction is not None:
            frac = gen.turn_fraction
        elif gen.arrived or length <= 0.0:
            frac = 1.0
        else:
            p = gen.p
            frac = ((p[0] - o[0]) * u[0] + (p[1] - o[1]) * u[1] + (p[2] - o[2]) * u[2]) / length
            frac = min(1.0, max(0.0, frac))
        if frac != self._rot_fraction:
            self._rot_fraction = frac
            rx, ry, rz = quat_to_rotvec(quat_slerp(self._q_from, self._q_to, frac))
            self._rot0[0], self._rot0[1], self._rot0[2] = rx, ry, rz

    @classmethod
    def from_conf(cls, task: TaskConf, *, speed_cap: float | None = None,
                  acceleration: float | None = None,
                  angular_speed_cap: float | None = None) -> "WaypointSequencer":
        """The sequencer of a task's config (its keys are this class's arguments).

        ``speed_cap`` (m/s) and ``acceleration`` (m/s²) are the arm's limits
        (``backend.speed_cap``, ``backend.acceleration``), of which a generated reference
        takes its fractions; needed only when ``task.reference`` is not ``step``.
        """
        return cls(task.waypoints, epsilon=task.epsilon, timeout_s=task.timeout_s,
                   grasp_waypoint=task.grasp_waypoint, release_waypoint=task.release_waypoint,
                   gripper_wait_s=task.gripper_wait_s,
                   reference=reference_of(task, speed_cap, acceleration, angular_speed_cap),
                   dwell_s=task.dwell_s, contact_waypoints=task.contact_waypoints,
                   orientations=task.orientations,
                   orientation_epsilon=task.orientation_epsilon)

    @property
    def n(self) -> int:
        return len(self.waypoints)

    @property
    def finished(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    def fail(self, reason: str) -> None:
        """End the task from outside (collision, drop, divergence...)."""
        if not self.finished:
            self.phase = Phase.FAILED
            self.failure = reason

    def _advance(self, t: float) -> None:
        self.index += 1
        self.t_enter = t
        if self.index >= self.n:
            self.index = self.n - 1
            self.phase = Phase.DONE
            return
        self.phase = Phase.APPROACH
        if self._q_rel is not None:
            self._begin_segment(self.index)
        self.generator.start(t, self._wp[self.index], self._turn_rad())
        if self.index == self.grasp_index + 1:
            self.t_lift = t
            self._carrying = True

    def update(self, t: float, tcp_position) -> Reference:
        """Advance the task to time ``t`` given the measured TCP position (base frame, m), or
        the TCP pose (6 numbers: position, then rotation vector, rad), which a task with
        orientations needs for its start orientation (unless ``reset`` had it) and for
        ``orientation_epsilon``."""
        gen = self.generator
        gen.sample(t)
        p0 = self._wp[self.index]  # the target waypoint (the reference may still be moving)
        cmd: GripperCommand = None
        dx, dy, dz = tcp_position[0] - p0[0], tcp_position[1] - p0[1], tcp_position[2] - p0[2]
        self.error_m = math.sqrt(dx * dx + dy * dy + dz * dz)
        oriented = True  # the orientation gate (open without orientation_epsilon)
        if self._q_rel is not None:
            oriented = self._orientation_gate(tcp_position)
        if self.phase == Phase.APPROACH:
            if self._contact[self.index]:
                if gen.arrived:  # pressed into the obstacle from here on, for its dwell
                    self.reached += 1
                    self.phase, self.t_enter = Phase.DWELL, t
            elif self.error_m < self.epsilon and oriented and gen.arrived:
                self.reached += 1
                if self.index == self.grasp_index:
                    self.phase, self.t_enter, cmd = Phase.GRASP, t, "close"
                    self.t_grasp = t
                elif self.index == self.release_index:
                    self.phase, self.t_enter, cmd = Phase.RELEASE, t, "open"
                    self._carrying = False
                elif self._dwell[self.index] > 0.0:
                    self.phase, self.t_enter = Phase.DWELL, t
                else:
                    self._advance(t)
            # The allowance counts from the reference's arrival: a slow generated reference
            # is not a waypoint the arm failed to reach (the step's duration is 0).
            elif t - self.t_enter > self.timeout_s + gen.duration:
                self.fail(f"waypoint_timeout:{self.index + 1}")
        elif self.phase in (Phase.GRASP, Phase.RELEASE):
            if t - self.t_enter >= self.gripper_wait_s + self._dwell[self.index]:
                self._advance(t)
        elif self.phase == Phase.DWELL:
            if t - self.t_enter >= self._dwell[self.index]:
                self._advance(t)
        ref = self.ref
        ref.p0, ref.index, ref.phase = gen.p, self.index, self.phase
        ref.gripper, ref.carrying = cmd, self._carrying
        if self._q_wp is not None:
            self._sample_rotation()  # after any _advance: the new segment's first sample
        return ref

    def _orientation_gate(self, pose) -> bool:
        """Learn the start orientation from the first pose, log the angle to the target
        waypoint's orientation, and say whether it is within ``orientation_epsilon``."""
        if len(pose) < 6:
            if self.orientation_epsilon is not None:
                raise ValueError("orientation_epsilon needs the TCP's orientation: pass the "
                                 "pose (6 numbers) to update")
            return True
        q = rotvec_to_quat(float(pose[3]), float(pose[4]), float(pose[5]))
        if self._q_wp is None:
            self._set_start(q)
        qw = self._q_wp[self.index]
        dot = abs(q[0] * qw[0] + q[1] * qw[1] + q[2] * qw[2] + q[3] * qw[3])
        self.orientation_error_rad = 2.0 * math.acos(min(1.0, dot))
        eps = self.orientation_epsilon
        return eps is None or self.orientation_error_rad < eps
