"""Waypoint sequencer of the pick-and-place task (paper Sec. 5).

The robot moves toward the current waypoint ``p0`` until the Euclidean error of the TCP falls
below ``epsilon``; it then moves on. At the grasp waypoint it closes the gripper, at the release
waypoint it opens it, and in both cases it holds the waypoint for ``gripper_wait_s`` before going
on. A waypoint that is not reached within ``timeout_s`` ends the task as failed with the reason
``waypoint_timeout:<n>`` (n is 1-based, as in the paper's Fig. 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from admitsim.backends.base import GripperCommand

__all__ = ["Phase", "Reference", "WaypointSequencer"]


class Phase(IntEnum):
    """What the task is doing now (logged as an integer)."""

    APPROACH = 0  # moving toward the current waypoint
    GRASP = 1  # at the grasp waypoint, gripper closing
    RELEASE = 2  # at the release waypoint, gripper opening
    DONE = 3  # all waypoints reached
    FAILED = 4


@dataclass
class Reference:
    """The sequencer's output for one tick. One object is updated in place each tick, and
    ``p0`` is the sequencer's own waypoint: read it, do not mutate it."""

    p0: list
    index: int  # 0-based index of the current waypoint
    phase: Phase
    gripper: GripperCommand  # command to send this tick (None: leave as is)
    carrying: bool  # the payload is held and has left the grasp waypoint


class WaypointSequencer:
    """Steps through waypoints on TCP error; exposes its state for logging.

    Parameters
    ----------
    waypoints : (n, 3) array-like
        Reference positions, base frame, m.
    epsilon : float
        Reach threshold on the Euclidean TCP error, m.
    timeout_s : float
        Time allowed to reach each waypoint, s.
    grasp_waypoint, release_waypoint : int
        1-based waypoint numbers at which the gripper closes and opens.
    gripper_wait_s : float
        Time to hold still at a gripper event, s.
    """

    def __init__(
        self,
        waypoints,
        epsilon: float,
        timeout_s: float,
        grasp_waypoint: int = 3,
        release_waypoint: int = 6,
        gripper_wait_s: float = 0.6,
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
        self.reset(0.0)

    def reset(self, t: float) -> None:
        self.index = 0
        self.phase = Phase.APPROACH
        self.t_enter = t  # time the current waypoint (or gripper wait) began
        self.reached = 0  # waypoints reached so far
        self.failure: str | None = None
        self.t_grasp: float | None = None  # time the gripper was told to close
        self.t_lift: float | None = None  # time the waypoint after the grasp became active
        self.error_m = math.inf
        self._carrying = False
        self.ref = Reference(p0=self._wp[0], index=0, phase=Phase.APPROACH, gripper=None,
                             carrying=False)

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
        if self.index == self.grasp_index + 1:
            self.t_lift = t
            self._carrying = True

    def update(self, t: float, tcp_position) -> Reference:
        """Advance the task to time ``t`` given the measured TCP position (base frame, m)."""
        p0 = self._wp[self.index]
        cmd: GripperCommand = None
        dx, dy, dz = tcp_position[0] - p0[0], tcp_position[1] - p0[1], tcp_position[2] - p0[2]
        self.error_m = math.sqrt(dx * dx + dy * dy + dz * dz)
        if self.phase == Phase.APPROACH:
            if self.error_m < self.epsilon:
                self.reached += 1
                if self.index == self.grasp_index:
                    self.phase, self.t_enter, cmd = Phase.GRASP, t, "close"
                    self.t_grasp = t
                elif self.index == self.release_index:
                    self.phase, self.t_enter, cmd = Phase.RELEASE, t, "open"
                    self._carrying = False
                else:
                    self._advance(t)
            elif t - self.t_enter > self.timeout_s:
                self.fail(f"waypoint_timeout:{self.index + 1}")
        elif self.phase in (Phase.GRASP, Phase.RELEASE):
            if t - self.t_enter >= self.gripper_wait_s:
                self._advance(t)
        ref = self.ref
        ref.p0, ref.index, ref.phase = self._wp[self.index], self.index, self.phase
        ref.gripper, ref.carrying = cmd, self._carrying
        return ref
