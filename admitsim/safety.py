"""The safety envelope of a real arm: pure checks on commands and observations.

Nothing here talks to a robot. :class:`SafetyEnvelope` clamps every commanded TCP twist to the
speed cap and checks every observation against the force cap, the measured-speed limit and the
workspace box; a violated check returns a :class:`Violation` (a machine-readable reason for
``metrics.json`` and a one-line detail) that the backend turns into
:class:`admitsim.backends.base.SafetyStop` after stopping the arm. The robot-state checks
(protective stop, emergency stop, program not running, stale data), the sensor-health checks
(a frozen FT reading, a zeroing that did not zero) and the following check (the arm does what
it is told) are pure functions or small monitors of the values the backend reads, so they are
tested here too without a robot.

The limits' facts live here, once: the force and torque caps' defaults (:data:`FORCE_CAP_N`,
:data:`TORQUE_CAP_NM`, the FT sensor's ranges), the sensor's accuracy (:data:`FT_ACCURACY_N`,
:data:`FT_ACCURACY_NM`), the stopping distance the stop deceleration must achieve
(:func:`min_stop_deceleration`) and the workspace's margin around the task
(:func:`workspace_around`).

Reasons (one place, used by the backend, the tests and the README):
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FORCE_CAP_N",
    "FT_ACCURACY_N",
    "FT_ACCURACY_NM",
    "REASONS",
    "STOP_DISTANCE_M",
    "TORQUE_CAP_NM",
    "WORKSPACE_MARGIN_M",
    "EnvelopeParams",
    "FollowingMonitor",
    "FrozenSignal",
    "SafetyEnvelope",
    "Violation",
    "check_robot_state",
    "check_zeroed",
    "min_stop_deceleration",
    "workspace_around",
    "workspace_shortfall",
]

#: N: the force cap's default, the UR5e wrist FT sensor's force range (datasheet: 50 N).
FORCE_CAP_N = 50.0
#: N·m: the torque cap's default, the UR5e wrist FT sensor's torque range (datasheet: 10 N·m,
#: precision 0.2 N·m, accuracy 0.3 N·m); the wrist joints' own limit is 28 N·m. The PyBullet
#: trials of the paper's task peak at 4.6 N·m about the TCP (payloads up to 3 kg, gripper in
#: the reading).
TORQUE_CAP_NM = 10.0
#: N and N·m: the UR5e FT sensor's accuracy (datasheet): how far from zero a zeroed sensor
#: may read at rest.
FT_ACCURACY_N = 4.0
FT_ACCURACY_NM = 0.3
#: m: the arm must stop within this distance from the speed cap (``speedStop``).
STOP_DISTANCE_M = 0.1
#: m: the default workspace leaves this much room around the task's waypoints (the
#: admittance moves the TCP off them: a 1.5 kg payload sags 49 mm at K = 300 N/m).
WORKSPACE_MARGIN_M = 0.1

#: Every reason a safety stop can give, with what it means.
REASONS: dict[str, str] = {
    "force_cap": "measured force magnitude above backend.force_cap",
    "torque_cap": "measured torque magnitude (about the TCP) above backend.torque_cap",
    "speed_cap": "measured TCP speed above backend.tcp_speed_limit",
    "angular_speed_cap": "measured TCP angular speed above backend.tcp_angular_speed_limit",
    "workspace": "TCP outside the box backend.workspace_min..workspace_max",
    "protective_stop": "the controller reports a protective stop",
    "emergency_stop": "the controller reports an emergency stop",
    "safety_mode": "the controller's safety mode is not normal or reduced",
    "program_stopped": "the control script stopped (watchdog, dashboard stop, pendant)",
    "connection_lost": "no new RTDE sample within backend.connection_timeout_s, or an "
                       "interface reports its connection lost",
    "ft_frozen": "the FT reading repeated bit for bit for longer than backend.ft_stale_s",
    "ft_zeroing": "after zeroFtSensor the reading at rest is farther from zero than the "
                  "sensor's accuracy (4.0 N, 0.3 N·m)",
    "not_following": "the measured TCP velocity left the commanded one by more than "
                     "backend.following_error_mps for longer than backend.following_grace_s",
    "robot_timeout": "robot_timeout:<call>: a call to the robot did not return within its "
                     "deadline (backend.*_timeout_s)",
}
__doc__ += "\n".join(f"* ``{k}``: {v}" for k, v in REASONS.items()) + "\n"


def min_stop_deceleration(speed_cap: float, distance_m: float = STOP_DISTANCE_M) -> float:
    """m/s²: the least deceleration that stops the arm from ``speed_cap`` (m/s) within
    ``distance_m`` (v² = 2 a d)."""
    return speed_cap * speed_cap / (2.0 * distance_m)


def workspace_around(points: Sequence[Sequence[float]], margin_m: float = WORKSPACE_MARGIN_M
                     ) -> tuple[list[float], list[float]]:
    """The axis-aligned box of ``points`` (m, base frame) grown by ``margin_m`` on every side,
    rounded outward to the millimetre: ``(min corner, max corner)``."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    lo = np.floor((p.min(axis=0) - margin_m) * 1000.0 + 1e-6) / 1000.0
    hi = np.ceil((p.max(axis=0) + margin_m) * 1000.0 - 1e-6) / 1000.0
    return [float(x) for x in lo], [float(x) for x in hi]


# RTDE guide: safety_mode 1 NORMAL, 2 REDUCED; runtime_state 2 PLAYING.
SAFETY_MODES_OK = (1, 2)
RUNTIME_PLAYING = 2


@dataclass(frozen=True)
class Violation:
    """A failed safety check: ``reason`` (a key of :data:`REASONS`) and a one-line detail."""

    reason: str
    detail: str


@dataclass(frozen=True, kw_only=True)
class EnvelopeParams:
    """Limits of the envelope, SI units, base frame. Their defaults are the config's
    (``backend.*``); only the force and torque caps have one here, :data:`FORCE_CAP_N` and
    :data:`TORQUE_CAP_NM`, which the config takes.

    Attributes
    ----------
    speed_cap : float
        m/s; every commanded linear TCP speed is scaled down to this.
    angular_speed_cap : float
        rad/s; the same for the angular part.
    tcp_speed_limit : float
        m/s; a *measured* TCP speed above this stops the arm (something else is moving it, or
        the speed cap failed).
    tcp_angular_speed_limit : float
        rad/s; the same for the measured angular speed of the TCP.
    force_cap : float
        N; a measured force magnitude above this stops the arm.
    torque_cap : float
        N·m; a measured torque magnitude above this stops the arm. The torque is the one of
        ``wrench_base``: about the TCP, base frame (the sensor's own, about the flange, differs
        from it by ``d x f`` with ``d`` the TCP's offset from the flange).
    workspace_min, workspace_max : (3,) array
        m; the TCP must stay inside this box. A command that moves further out of it is
        zeroed along the offending axes before the stop, so that it never pushes outward.
    """

    speed_cap: float
    angular_speed_cap: float
    tcp_speed_limit: float
    workspace_min: tuple
    workspace_max: tuple
    force_cap: float = FORCE_CAP_N
    torque_cap: float = TORQUE_CAP_NM
    tcp_angular_speed_limit: float = 1.5

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"workspace box is empty: min={lo.tolist()} max={hi.tolist()}")
        for name in ("speed_cap", "angular_speed_cap", "tcp_speed_limit", "force_cap",
                     "torque_cap", "tcp_angular_speed_limit"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


class SafetyEnvelope:
    """Clamp commands and check observations against :class:`EnvelopeParams`.

    With ``enabled=False`` commands are still clamped to the speed cap (a cap is never
    optional) but observations are not checked.
    """

    def __init__(self, params: EnvelopeParams, enabled: bool = True) -> None:
        self.p = params
        self.enabled = enabled
        self._lo = np.asarray(params.workspace_min, dtype=float)
        self._hi = np.asarray(params.workspace_max, dtype=float)

    def clamp_command(self, twist: np.ndarray, tcp_position: np.ndarray | None = None) -> np.ndarray:
        """The twist ``(6,)`` to send: speed-capped, NaN-free, and not pushing out of the box.

        A non-finite twist becomes zero (the caller should stop anyway).
        """
        v = np.array(twist, dtype=float, copy=True)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            return np.zeros(6)
        n = float(np.linalg.norm(v[:3]))
        if n > self.p.speed_cap:
            v[:3] *= self.p.speed_cap / n
        n = float(np.linalg.norm(v[3:]))
        if n > self.p.angular_speed_cap:
            v[3:] *= self.p.angular_speed_cap / n
        if tcp_position is not None and self.enabled:
            pos = np.asarray(tcp_position, dtype=float)
            outward = ((pos <= self._lo) & (v[:3] < 0)) | ((pos >= self._hi) & (v[:3] > 0))
            v[:3][outward] = 0.0
        return v

    def check(self, tcp_pose: np.ndarray, tcp_twist: np.ndarray,
              wrench_base: np.ndarray) -> Violation | None:
        """The first violated limit of one observation, or None."""
        if not self.enabled:
            return None
        w = np.asarray(wrench_base, dtype=float)
        f = float(np.linalg.norm(w[:3]))
        if not np.isfinite(f) or f > self.p.force_cap:
            return Violation("force_cap", f"|F| = {f:.1f} N > {self.p.force_cap:g} N")
        tau = math.hypot(*w[3:6].tolist())  # floats: np.linalg.norm costs 10 us a sample
        if not math.isfinite(tau) or tau > self.p.torque_cap:
            return Violation("torque_cap", f"|tau| = {tau:.2f} N·m > {self.p.torque_cap:g} N·m "
                                           "(about the TCP)")
        tw = np.asarray(tcp_twist, dtype=float)
        s = float(np.linalg.norm(tw[:3]))
        if not np.isfinite(s) or s > self.p.tcp_speed_limit:
            return Violation("speed_cap", f"|v| = {s:.3f} m/s > {self.p.tcp_speed_limit:g} m/s")
        w = math.hypot(*tw[3:6].tolist())
        if not math.isfinite(w) or w > self.p.tcp_angular_speed_limit:
            return Violation("angular_speed_cap", f"|w| = {w:.3f} rad/s > "
                                                  f"{self.p.tcp_angular_speed_limit:g} rad/s")
        pos = np.asarray(tcp_pose, dtype=float)[:3]
        if not np.all(np.isfinite(pos)) or np.any(pos < self._lo) or np.any(pos > self._hi):
            return Violation("workspace", f"TCP at {np.round(pos, 4).tolist()} m outside "
                                          f"{self._lo.tolist()}..{self._hi.tolist()}")
        return None


def check_robot_state(*, connected: bool, seconds_since_sample: float, timeout_s: float,
                      protective_stopped: bool, emergency_stopped: bool, safety_mode: int,
                      runtime_state: int | None) -> Violation | None:
    """The first robot-state reason to stop, or None.

    ``runtime_state`` is None when no control script is expected to run (a dry run).
    """
    if not connected or seconds_since_sample > timeout_s:
        why = "RTDE disconnected" if not connected else (
            f"no new sample for {seconds_since_sample * 1000:.0f} ms > {timeout_s * 1000:.0f} ms")
        return Violation("connection_lost", why)
    if emergency_stopped:
        return Violation("emergency_stop", "the robot is emergency stopped")
    if protective_stopped:
        return Violation("protective_stop", "the robot is protective stopped")
    if safety_mode not in SAFETY_MODES_OK:
        return Violation("safety_mode", f"safety mode {safety_mode}")
    if runtime_state is not None and runtime_state != RUNTIME_PLAYING:
        return Violation("program_stopped", f"runtime state {runtime_state} (2 is playing)")
    return None


class FrozenSignal:
    """A reading that repeats bit for bit: a live sensor's noise changes its last digits in
    every sample (the UR5e's FT sensor has about 1 N of it at rest), a frozen one does not.

    Parameters
    ----------
    stale_s : float
        s of robot time a reading may stay bit-identical (``backend.ft_stale_s``).
    reason : str
        The :class:`Violation`'s reason.
    """

    def __init__(self, stale_s: float, reason: str = "ft_frozen") -> None:
        self.stale_s = float(stale_s)
        self.reason = reason
        self._bits: bytes | None = None
        self._since = 0.0

    def check(self, t: float, values) -> Violation | None:
        """Feed the reading of robot time ``t`` (s); a Violation once it has not changed, bit
        for bit, for longer than ``stale_s``."""
        bits = np.asarray(values, dtype=float).tobytes()
        if bits != self._bits:
            self._bits, self._since = bits, t
            return None
        frozen = t - self._since
        if frozen > self.stale_s:
            return Violation(self.reason, f"the FT reading {np.round(values, 3).tolist()} has "
                                          f"not changed, bit for bit, for {frozen * 1000:.0f} ms "
                                          f"(> {self.stale_s * 1000:.0f} ms)")
        return None


def check_zeroed(wrench_mean, force_tol: float = FT_ACCURACY_N,
                 torque_tol: float = FT_ACCURACY_NM) -> Violation | None:
    """After ``zeroFtSensor``, at rest: the mean reading ``(6,)`` (N, N·m) within the sensor's
    accuracy of zero, else a Violation ``ft_zeroing``."""
    w = np.asarray(wrench_mean, dtype=float)
    f, tau = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:]))
    if not (f <= force_tol and tau <= torque_tol):  # NaN fails too
        return Violation("ft_zeroing", f"after zeroFtSensor the FT sensor reads |F| = {f:.1f} N, "
                                       f"|tau| = {tau:.2f} N·m at rest (accuracy {force_tol:.1f} N, "
                                       f"{torque_tol:.1f} N·m): the zeroing did not take")
    return None


class FollowingMonitor:
    """Does the arm do what it is told? ``speedL`` ramps the TCP towards each commanded twist
    at its acceleration (the linear part at ``a`` m/s², the angular part at ``a`` rad/s²:
    URScript's ``speedl`` takes ``aRot = a`` when it is not given, as ur_rtde's script does);
    this follows the same ramps (the twist an obedient arm would have) and compares the
    measured twist with them, the linear and the angular part each against its own bound.

    An arm that is held (a stall, a collision the controller did not stop, speed scaling on
    the pendant, a blocked wrist) leaves that ramp; a lag of a few samples or a moment's
    disturbance does not last. So the check has a bound and a grace period: an error must
    exceed its bound for longer than ``grace_s`` of robot time.

    Parameters
    ----------
    acceleration : float
        m/s² (and rad/s²), speedL's acceleration argument.
    bound_mps : float
        m/s, the largest tolerated |v_measured - v_expected| (``backend.following_error_mps``).
    grace_s : float
        s an error may stay above its bound (``backend.following_grace_s``).
    bound_radps : float, optional
        rad/s, the largest tolerated |w_measured - w_expected|
        (``backend.following_error_radps``); None: the angular part is not checked.

    Attributes
    ----------
    worst_mps, worst_radps : float
        The largest linear and angular errors seen so far (what a bound would have to
        tolerate on this run: ``following_error_max_*`` in the RTDE backend's run stats).
    """

    def __init__(self, acceleration: float, bound_mps: float, grace_s: float,
                 bound_radps: float | None = None) -> None:
        self.acceleration = float(acceleration)
        self.grace_s = float(grace_s)
        self._linear = _Following(float(bound_mps), "moves", "m/s")
        self._angular = None if bound_radps is None else _Following(float(bound_radps),
                                                                     "turns", "rad/s")
        self._command = (0.0,) * 6
        self._t: float | None = None

    @property
    def bound(self) -> float:
        return self._linear.bound

    @property
    def worst_mps(self) -> float:
        return self._linear.worst

    @property
    def worst_radps(self) -> float:
        return 0.0 if self._angular is None else self._angular.worst

    def commanded(self, twist) -> None:
        """The twist ``(6,)`` array just sent."""
        self._command = tuple(twist[:6].tolist())

    def check(self, t: float, measured_twist) -> Violation | None:
        """Feed the measured twist ``(6,)`` array of robot time ``t`` (s)."""
        v = measured_twist[:6].tolist()
        if self._t is None:  # the ramps start where the arm is
            self._t = t
            self._linear.expected = tuple(v[:3])
            if self._angular is not None:
                self._angular.expected = tuple(v[3:])
            return None
        step, self._t = self.acceleration * max(0.0, t - self._t), t
        c = self._command
        hit = self._linear.check(t, v[:3], c[:3], step, self.grace_s)
        if hit is None and self._angular is not None:
            hit = self._angular.check(t, v[3:], c[3:], step, self.grace_s)
        return hit


class _Following:
    """One part (linear or angular) of :class:`FollowingMonitor`: the expected velocity on
    speedL's ramp, since when the error has been over the bound, the worst error seen."""

    def __init__(self, bound: float, verb: str, unit: str) -> None:
        self.bound, self.verb, self.unit = bound, verb, unit
        self.expected = (0.0, 0.0, 0.0)
        self.since: float | None = None
        self.worst = 0.0

    def check(self, t: float, v, command, step: float, grace_s: float) -> Violation | None:
        self.expected = e = _ramp(self.expected, command[0], command[1], command[2], step)
        err = math.sqrt((v[0] - e[0]) ** 2 + (v[1] - e[1]) ** 2 + (v[2] - e[2]) ** 2)
        self.worst = max(self.worst, err)
        if err <= self.bound:
            self.since = None
            return None
        if self.since is None:
            self.since = t
        if t - self.since <= grace_s:
            return None
        u = self.unit
        return Violation("not_following", (
            f"the TCP {self.verb} at {math.hypot(*v):.3f} {u} where {math.hypot(*e):.3f} {u} "
            f"is commanded: |error| {err:.3f} {u} > {self.bound:g} {u} for "
            f"{(t - self.since) * 1000:.0f} ms"))


def _ramp(v, cx: float, cy: float, cz: float, step: float) -> tuple[float, float, float]:
    """``v`` (3 floats) moved towards ``(cx, cy, cz)`` by at most ``step`` (Euclidean)."""
    dx, dy, dz = cx - v[0], cy - v[1], cz - v[2]
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n > step:
        k = step / n
        dx, dy, dz = dx * k, dy * k, dz * k
    return (v[0] + dx, v[1] + dy, v[2] + dz)


def workspace_shortfall(points: Sequence[Sequence[float]], workspace_min, workspace_max,
                        margin_m: float = WORKSPACE_MARGIN_M
                        ) -> tuple[int, int, str, float] | None:
    """The first point with less than ``margin_m`` of room to a face of the box, as
    ``(index, axis, "min" or "max", room in m)`` (room < 0: outside), or None."""
    lo, hi = np.asarray(workspace_min, float), np.asarray(workspace_max, float)
    for i, p in enumerate(np.asarray(points, dtype=float).reshape(-1, 3)):
        for face, room in (("min", p - lo), ("max", hi - p)):
            axis = int(np.argmin(room))
            if room[axis] < margin_m - 1e-9:
                return i, axis, face, float(room[axis])
    return None
