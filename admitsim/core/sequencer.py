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
from admitsim.params import ParamError, param

__all__ = ["GripperCommand", "Phase", "Reference", "TaskConf", "WaypointSequencer",
           "reference_of"]

GripperCommand = Literal["open", "close"] | None
"""``"open"``, ``"close"``, or ``None`` to leave the gripper as it is."""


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

    def check(self) -> None:
        """Each waypoint is three finite numbers; the gripper events are waypoints, in order."""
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


def reference_of(task: TaskConf, speed_cap: float | None = None,
                 acceleration: float | None = None) -> ReferenceGenerator:
    """The reference generator of ``task.reference``, its limits as fractions of the arm's
    ``speed_cap`` (m/s) and ``acceleration`` (m/s²)."""
    if task.reference == "step":
        return StepReference()
    if speed_cap is None or acceleration is None:
        raise ValueError(f"task.reference={task.reference} needs the arm's speed_cap and "
                         "acceleration")
    return make_reference(task.reference, speed_cap, acceleration,
                          task.reference_speed_fraction, task.reference_accel_fraction,
                          task.reference_jerk)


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
        self.reset(0.0)

    def reset(self, t: float, p_start=None) -> None:
        """Start the task at time ``t`` (s) with waypoint 1 as the target. A moving reference
        starts at ``p_start`` (the TCP's position, 3 floats, m; default waypoint 1)."""
        self.index = 0
        self.phase = Phase.APPROACH
        self.t_enter = t  # time the current waypoint (or gripper wait) began
        self.reached = 0  # waypoints reached so far
        self.failure: str | None = None
        self.t_grasp: float | None = None  # time the gripper was told to close
        self.t_lift: float | None = None  # time the waypoint after the grasp became active
        self.error_m = math.inf
        self._carrying = False
        gen = self.generator
        gen.reset(t, self._wp[0] if p_start is None else p_start)
        gen.start(t, self._wp[0])
        self.ref = Reference(p0=gen.p, index=0, phase=Phase.APPROACH, gripper=None,
                             carrying=False, v0=gen.v, a0=gen.a)

    @classmethod
    def from_conf(cls, task: TaskConf, *, speed_cap: float | None = None,
                  acceleration: float | None = None) -> "WaypointSequencer":
        """The sequencer of a task's config (its keys are this class's arguments).

        ``speed_cap`` (m/s) and ``acceleration`` (m/s²) are the arm's limits
        (``backend.speed_cap``, ``backend.acceleration``), of which a generated reference
        takes its fractions; needed only when ``task.reference`` is not ``step``.
        """
        return cls(task.waypoints, epsilon=task.epsilon, timeout_s=task.timeout_s,
                   grasp_waypoint=task.grasp_waypoint, release_waypoint=task.release_waypoint,
                   gripper_wait_s=task.gripper_wait_s,
                   reference=reference_of(task, speed_cap, acceleration),
                   dwell_s=task.dwell_s, contact_waypoints=task.contact_waypoints)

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
        self.generator.start(t, self._wp[self.index])
        if self.index == self.grasp_index + 1:
            self.t_lift = t
            self._carrying = True

    def update(self, t: float, tcp_position) -> Reference:
        """Advance the task to time ``t`` given the measured TCP position (base frame, m)."""
        gen = self.generator
        gen.sample(t)
        p0 = self._wp[self.index]  # the target waypoint (the reference may still be moving)
        cmd: GripperCommand = None
        dx, dy, dz = tcp_position[0] - p0[0], tcp_position[1] - p0[1], tcp_position[2] - p0[2]
        self.error_m = math.sqrt(dx * dx + dy * dy + dz * dz)
        if self.phase == Phase.APPROACH:
            if self._contact[self.index]:
                if gen.arrived:  # pressed into the obstacle from here on, for its dwell
                    self.reached += 1
                    self.phase, self.t_enter = Phase.DWELL, t
            elif self.error_m < self.epsilon and gen.arrived:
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
        return ref
