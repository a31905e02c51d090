"""The safety envelope of a real arm: pure checks on commands and observations.

Nothing here talks to a robot. :class:`SafetyEnvelope` clamps every commanded TCP twist to the
speed cap and checks every observation against the force cap, the measured-speed limit and the
workspace box; a violated check returns a :class:`Violation` (a machine-readable reason for
``metrics.json`` and a one-line detail) that the backend turns into
:class:`admitsim.backends.base.SafetyStop` after stopping the arm. The robot-state checks
(protective stop, emergency stop, program not running, stale data) are pure functions of the
values the backend reads, so they are tested here too without a robot.

Reasons (one place, used by the backend, the tests and the README):
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "REASONS",
    "EnvelopeParams",
    "SafetyEnvelope",
    "Violation",
    "check_robot_state",
]

#: Every reason a safety stop can give, with what it means.
REASONS: dict[str, str] = {
    "force_cap": "measured force magnitude above backend.force_cap",
    "speed_cap": "measured TCP speed above backend.tcp_speed_limit",
    "workspace": "TCP outside the box backend.workspace_min..workspace_max",
    "protective_stop": "the controller reports a protective stop",
    "emergency_stop": "the controller reports an emergency stop",
    "safety_mode": "the controller's safety mode is not normal or reduced",
    "program_stopped": "the control script stopped (watchdog, dashboard stop, pendant)",
    "connection_lost": "no new RTDE sample within backend.connection_timeout_s",
}
__doc__ += "\n".join(f"* ``{k}``: {v}" for k, v in REASONS.items()) + "\n"

# RTDE guide: safety_mode 1 NORMAL, 2 REDUCED; runtime_state 2 PLAYING.
SAFETY_MODES_OK = (1, 2)
RUNTIME_PLAYING = 2


@dataclass(frozen=True)
class Violation:
    """A failed safety check: ``reason`` (a key of :data:`REASONS`) and a one-line detail."""

    reason: str
    detail: str


@dataclass(frozen=True)
class EnvelopeParams:
    """Limits of the envelope, SI units, base frame.

    Attributes
    ----------
    speed_cap : float
        m/s; every commanded linear TCP speed is scaled down to this.
    angular_speed_cap : float
        rad/s; the same for the angular part.
    tcp_speed_limit : float
        m/s; a *measured* TCP speed above this stops the arm (something else is moving it, or
        the speed cap failed).
    force_cap : float
        N; a measured force magnitude above this stops the arm.
    workspace_min, workspace_max : (3,) array
        m; the TCP must stay inside this box. A command that moves further out of it is
        zeroed along the offending axes before the stop, so that it never pushes outward.
    """

    speed_cap: float = 0.5
    angular_speed_cap: float = 1.0
    tcp_speed_limit: float = 0.75
    force_cap: float = 60.0
    workspace_min: tuple = (-0.9, -0.9, -0.05)
    workspace_max: tuple = (0.9, 0.9, 0.9)

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"workspace box is empty: min={lo.tolist()} max={hi.tolist()}")
        for name in ("speed_cap", "angular_speed_cap", "tcp_speed_limit", "force_cap"):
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
        f = float(np.linalg.norm(np.asarray(wrench_base, dtype=float)[:3]))
        if not np.isfinite(f) or f > self.p.force_cap:
            return Violation("force_cap", f"|F| = {f:.1f} N > {self.p.force_cap:g} N")
        s = float(np.linalg.norm(np.asarray(tcp_twist, dtype=float)[:3]))
        if not np.isfinite(s) or s > self.p.tcp_speed_limit:
            return Violation("speed_cap", f"|v| = {s:.3f} m/s > {self.p.tcp_speed_limit:g} m/s")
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
