"""The reference ``p0(t)`` between waypoints: the paper's jumps, or a jerk-limited profile.

The waypoint sequencer (:mod:`admitsim.core.sequencer`) decides *which* waypoint is the
target; a reference generator decides how ``p0`` gets there. Two generators
(``task.reference``):

* ``step`` (the paper, the default): ``p0`` jumps to each new waypoint and stays there, with
  ``p0' = p0'' = 0``. The admittance rule then sees a static reference, exactly as Eq. (4) is
  written in the paper, and the spring's step response moves the arm. A 0.195 m step at
  K = 300 N/m asks for 0.60 m/s, over the arm's 0.5 m/s cap, and 1.13 m/s at K = 1000.
* ``ruckig``: ``p0`` moves along the straight line from one waypoint to the next with a
  time-optimal jerk-limited profile of the path length ``s(t)`` computed by ruckig (Berscheid
  and Kröger, RSS 2021), from rest to rest, within a speed, acceleration and jerk limit.
  The generator gives ``p0``, ``p0'`` and ``p0''`` at each tick, which Eq. (1) takes
  (``M (p_a'' - p0'') + B (p_a' - p0') + K (p_a - p0) = F``): without a force, ``p_a`` then
  *is* the profile, so the command stays within what the arm can do.

Why one degree of freedom (the path length) rather than ruckig's three axes: the limits are
then Euclidean, as the arm's speed cap is, and the path is a straight line for any waypoint
pair; three independent axes would allow sqrt(3) times the speed on a diagonal move. Why from
rest to rest: a segment starts only when the previous one has arrived (the sequencer waits
for :attr:`arrived`), so that every segment is the straight line between two waypoints, as
the task's geometry (the slot in the shelf) assumes.

The limits are fractions of the arm's own: ``task.reference_speed_fraction`` of
``backend.speed_cap`` and ``task.reference_accel_fraction`` of ``backend.acceleration``
(speedL's acceleration, on the simulated and the real arm alike), so that one pair of keys
sets what the arm may do and the reference always stays inside it, with room left for what
the forces add to ``p_a``. Samples are taken at the trial's time, so a late tick on a real
robot reads the profile further along instead of slowing it down.

A segment that also turns the tool (``task.orientations``) plans a second degree of freedom, the
angle along the turn's geodesic, within angular limits (the same fractions of the rotational
controller's ``rot.angular_speed_cap`` and of speedL's angular acceleration, the same jerk
number in rad/s³), synchronised by ruckig so that turn and path start and arrive together: the
slower of the two sets the segment's time. :attr:`ReferenceGenerator.turn_fraction` is the
share of the turn made; the sequencer slerps the orientation by it. Without a turn the plan is
the one-degree-of-freedom plan above, exactly.
"""

from __future__ import annotations

import math

__all__ = ["REFERENCES", "ReferenceGenerator", "RuckigReference", "StepReference",
           "make_reference"]

#: The reference generators (``task.reference``).
REFERENCES = ("step", "ruckig")


class ReferenceGenerator:
    """A reference ``p0(t)`` toward one target at a time (base frame, m, m/s, m/s²).

    ``p``, ``v`` and ``a`` are lists of 3 floats, updated in place by :meth:`sample` (the tick
    is written in plain floats). ``v`` and ``a`` are None for a static reference (the paper's
    step), which the admittance rule treats as the paper does: ``p0' = p0'' = 0``.
    """

    #: True when the reference has reached its target and stays there.
    arrived: bool = True
    #: Time the current segment takes from its start to its arrival, s (0 for a step).
    duration: float = 0.0
    #: Share (0..1) of the current segment's turn made (None: the generator plans no turn,
    #: and the orientation follows the share of the path).
    turn_fraction: float | None = None

    def __init__(self) -> None:
        self.p: list[float] = [0.0, 0.0, 0.0]
        self.v: list[float] | None = None
        self.a: list[float] | None = None

    def reset(self, t: float, p) -> None:
        """Stand still at ``p`` (3 floats, m) from time ``t`` (s)."""
        self.p[0], self.p[1], self.p[2] = (float(x) for x in p)
        self.arrived = True

    def start(self, t: float, target, turn_rad: float = 0.0) -> None:
        """Head for ``target`` (3 floats, m) from the current reference, beginning at ``t``,
        turning the tool by ``turn_rad`` (rad, the angle of the segment's rotation) on the
        way."""
        raise NotImplementedError

    def sample(self, t: float) -> None:
        """Set ``p``, ``v``, ``a`` to the reference at time ``t`` (s) and update ``arrived``."""


class StepReference(ReferenceGenerator):
    """The paper's reference: ``p0`` jumps to the target and stays (``v`` and ``a`` None)."""

    def start(self, t: float, target, turn_rad: float = 0.0) -> None:
        self.p[0], self.p[1], self.p[2] = (float(x) for x in target)
        self.arrived = True


class RuckigReference(ReferenceGenerator):
    """A jerk-limited straight line from rest to rest, by ruckig on the path length.

    Parameters
    ----------
    max_speed : float
        Speed limit along the path, m/s.
    max_accel : float
        Acceleration limit along the path, m/s².
    max_jerk : float
        Jerk limit along the path, m/s³.
    max_angular_speed, max_angular_accel, max_angular_jerk : float, optional
        Limits of a turn along the segment, rad/s, rad/s², rad/s³ (None: a turn is not
        planned, the orientation follows the share of the path).
    """

    def __init__(self, max_speed: float, max_accel: float, max_jerk: float,
                 max_angular_speed: float | None = None, max_angular_accel: float | None = None,
                 max_angular_jerk: float | None = None) -> None:
        import ruckig  # a core dependency; imported here so that the step reference needs none

        super().__init__()
        for name, value in (("max_speed", max_speed), ("max_accel", max_accel),
                            ("max_jerk", max_jerk)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ruckig reference: {name} must be > 0, got {value}")
        self.max_speed, self.max_accel, self.max_jerk = (float(max_speed), float(max_accel),
                                                         float(max_jerk))
        angular = (max_angular_speed, max_angular_accel, max_angular_jerk)
        if any(v is not None for v in angular):
            for name, value in zip(("max_angular_speed", "max_angular_accel",
                                    "max_angular_jerk"), angular):
                if value is None or not (math.isfinite(value) and value > 0):
                    raise ValueError(f"ruckig reference: {name} must be > 0, got {value}")
            self.angular: tuple[float, float, float] | None = tuple(float(v) for v in angular)
        else:
            self.angular = None
        self._ruckig = ruckig
        self._otg = ruckig.Ruckig(1)
        self._traj = ruckig.Trajectory(1)
        self._otg2 = self._traj2 = None  # the path and the turn, planned together
        self._turn = 0.0
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        self._origin = [0.0, 0.0, 0.0]
        self._target = [0.0, 0.0, 0.0]
        self._unit = [0.0, 0.0, 0.0]
        self._t0 = 0.0

    def reset(self, t: float, p) -> None:
        super().reset(t, p)
        for i in range(3):
            self.v[i] = self.a[i] = 0.0
        self.duration = 0.0

    def start(self, t: float, target, turn_rad: float = 0.0) -> None:
        """Plan the segment from the current reference to ``target``, and the turn of
        ``turn_rad`` along it when the generator has angular limits.

        Raises
        ------
        RuntimeError
            While the previous segment is still moving (segments go from rest to rest).
        """
        if not self.arrived:
            raise RuntimeError("ruckig reference: a segment starts only from rest")
        d = [float(target[i]) - self.p[i] for i in range(3)]
        length = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self._origin = list(self.p)
        self._target = [float(x) for x in target]
        self._unit = [x / length for x in d] if length > 0 else [0.0, 0.0, 0.0]
        self._t0 = float(t)
        turn = float(turn_rad)
        self._turn = turn if (self.angular is not None and turn > 0.0) else 0.0
        self.turn_fraction = 0.0 if self._turn > 0.0 else None
        if self._turn > 0.0:
            self._plan_with_turn(length, self._turn)
        else:
            inp = self._ruckig.InputParameter(1)
            inp.current_position, inp.current_velocity, inp.current_acceleration = \
                [0.0], [0.0], [0.0]
            inp.target_position, inp.target_velocity, inp.target_acceleration = \
                [length], [0.0], [0.0]
            inp.max_velocity = [self.max_speed]
            inp.max_acceleration = [self.max_accel]
            inp.max_jerk = [self.max_jerk]
            result = self._otg.calculate(inp, self._traj)
            if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
                raise RuntimeError(f"ruckig could not plan {length:.4f} m: {result}")
            self.duration = float(self._traj.duration)
        self.arrived = False
        self.sample(t)

    def _plan_with_turn(self, length: float, turn: float) -> None:
        """The path length and the turn's angle as two degrees of freedom, synchronised in
        time (ruckig's default): both start and arrive together, the slower sets the time."""
        rk = self._ruckig
        if self._otg2 is None:
            self._otg2, self._traj2 = rk.Ruckig(2), rk.Trajectory(2)
        inp = rk.InputParameter(2)
        inp.current_position, inp.current_velocity = [0.0, 0.0], [0.0, 0.0]
        inp.current_acceleration = [0.0, 0.0]
        inp.target_position, inp.target_velocity = [length, turn], [0.0, 0.0]
        inp.target_acceleration = [0.0, 0.0]
        w, dw, ddw = self.angular  # type: ignore[misc]
        inp.max_velocity = [self.max_speed, w]
        inp.max_acceleration = [self.max_accel, dw]
        inp.max_jerk = [self.max_jerk, ddw]
        result = self._otg2.calculate(inp, self._traj2)
        if result not in (rk.Result.Working, rk.Result.Finished):
            raise RuntimeError(f"ruckig could not plan {length:.4f} m and {turn:.4f} rad: "
                               f"{result}")
        self.duration = float(self._traj2.duration)

    def sample(self, t: float) -> None:
        if self.arrived:
            return
        tau = t - self._t0
        p, v, a = self.p, self.v, self.a
        if tau >= self.duration:
            # At rest on the target itself (not o + s u, which may differ in the last digit).
            for i in range(3):
                p[i], v[i], a[i] = self._target[i], 0.0, 0.0
            self.arrived = True
            if self.turn_fraction is not None:
                self.turn_fraction = 1.0
            return
        if self._turn > 0.0:
            (s, th), (sd, _), (sdd, _) = self._traj2.at_time(max(tau, 0.0))
            self.turn_fraction = min(1.0, max(0.0, th / self._turn))
        else:
            (s,), (sd,), (sdd,) = self._traj.at_time(max(tau, 0.0))
        o, u = self._origin, self._unit
        for i in range(3):
            p[i] = o[i] + s * u[i]
            v[i] = sd * u[i]
            a[i] = sdd * u[i]


def make_reference(kind: str, speed_cap: float, acceleration: float, speed_fraction: float,
                   accel_fraction: float, max_jerk: float,
                   angular_speed_cap: float | None = None) -> ReferenceGenerator:
    """The generator a task asks for (``task.reference``), with its limits from the arm's.

    Parameters
    ----------
    kind : {"step", "ruckig"}
    speed_cap : float
        The arm's TCP speed cap (``backend.speed_cap``), m/s.
    acceleration : float
        The arm's speedL acceleration (``backend.acceleration``), m/s².
    speed_fraction, accel_fraction : float
        The reference's limits as fractions of those two (``task.reference_*_fraction``).
    max_jerk : float
        The reference's jerk limit (``task.reference_jerk``), m/s³.
    angular_speed_cap : float, optional
        The controller's angular speed cap (``rot.angular_speed_cap``), rad/s: with it a
        segment's turn is planned within ``speed_fraction`` of it, ``accel_fraction`` of
        ``acceleration`` (speedL's angular acceleration has the same number, rad/s²) and the
        same jerk number (rad/s³).
    """
    if kind == "step":
        return StepReference()
    if kind == "ruckig":
        angular = ((None, None, None) if angular_speed_cap is None else
                   (speed_fraction * angular_speed_cap, accel_fraction * acceleration, max_jerk))
        return RuckigReference(speed_fraction * speed_cap, accel_fraction * acceleration,
                               max_jerk, *angular)
    raise ValueError(f"reference must be one of {REFERENCES}, got {kind!r}")
