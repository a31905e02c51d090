"""The backend interface: the only place where admitsim talks to a simulator or a robot.

Every backend (PyBullet, RTDE, ...) satisfies :class:`Backend`. The trial loop, the
controller and the estimator see nothing but :class:`Observation` objects and send nothing
but TCP twists and gripper commands, so the same loop drives a simulation and a real UR5e.

Conventions (one place for them, see also :mod:`admitsim.frames`):

* Base frame: the robot's base, z up, gravity ``(0, 0, -9.81)`` m/s².
* ``tcp_pose`` is UR style: position (m) and rotation vector (rad), base frame.
* ``wrench_base`` is the wrench that the parts distal of the wrist FT sensor (gripper,
  payload, anything they touch) exert **on the robot**, expressed in the base frame, with the
  force in N and the torque in N·m about the TCP. This is the sign of UR's
  ``actual_TCP_force``: a mass hanging still from the tool reads ``f_z = -m g``. Pushing the
  tool upward reads positive ``f_z``. Whether the gripper's own weight is in the reading is
  stated by :attr:`Backend.wrench_includes_gripper`; the controller adds or removes it in one
  place (:func:`admitsim.frames.gripper_weight_base`) and never twice.
* ``accel_base`` is what an accelerometer reads: the specific force ``p'' - g`` in m/s². At
  rest it is ``(0, 0, +9.81)``. So the paper's ``(p'' - g) . z`` (Eq. 10) is ``accel_base[2]``.
"""

from __future__ import annotations

import abc
import importlib.util
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from admitsim.core.sequencer import GripperCommand
from admitsim.params import ParamError, param

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = [
    "Backend",
    "BackendConf",
    "BackendError",
    "GripperCommand",
    "GripperState",
    "Observation",
    "SafetyStop",
]


@dataclass
class BackendConf:
    """The fields every backend's schema shares (``backend.*``). A backend's own schema
    subclasses it, lives in the backend's module and is registered with it
    (:data:`admitsim.backends.BACKENDS`)."""

    #: The Python module a backend needs beyond admitsim's own dependencies, and the extra
    #: of admitsim's that installs it (``pip install -e ".[extra]"``); None: nothing extra.
    requires: ClassVar[tuple[str, str] | None] = None
    #: A simulation: one seed gives the same readings bit for bit (the conformance check
    #: compares two resets and two instances); False for a robot, whose readings cannot
    #: repeat (the check then asks only for whole control periods).
    simulated: ClassVar[bool] = True
    #: The backend applies configured pushes (``push.*``, ``disturbance.pushes``) through
    #: :meth:`Backend.apply_external_force`; a config that pushes any other backend is
    #: refused when it is validated, not mid-trial (:meth:`no_push_reason` says why).
    pushable: ClassVar[bool] = False

    name: str = param("pybullet", help="the backend (a config group option: backend=NAME)")
    control_period_s: float = param(0.002, unit="s", ge=1e-4, le=0.1,
                                    help="control period (500 Hz, as RTDE)")
    gripper_mass: float = param(1.0, unit="kg", ge=0.0, le=5.0,
                                help="gripper mass as the controller assumes it (2F-140)")
    speed_cap: float = param(0.5, unit="m/s", ge=1e-3, le=1.0,
                             help="TCP speed cap on every command (UR5e limit 1 m/s)")
    acceleration: float = param(5.0, unit="m/s²", ge=0.01, le=20.0,
                                help="speedL's acceleration argument (anti_windup and the "
                                "ruckig reference take their limits from it and speed_cap)")

    def check(self, trial: "TrialConf") -> None:
        """Rules that involve several fields, or the rest of the trial's config (raise
        :class:`~admitsim.params.ParamError`). The base checks that the backend's extra is
        installed; a subclass calls ``super().check(trial)`` first."""
        if self.requires is not None:
            module, extra = self.requires
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):
                found = False
            if not found:
                raise ParamError("backend", self.name,
                                 f'needs the {module} module: pip install -e ".[{extra}]"')
        if not self.pushable:
            from admitsim.disturbances import configured_pushes

            pushes = configured_pushes(trial)
            if pushes:
                i = next((i for i, q in enumerate(trial.disturbance.pushes) if q is pushes[0]),
                         None)
                key = "push.force_N" if i is None else f"disturbance.pushes[{i}].force_N"
                raise ParamError(key, list(pushes[0].force_N),
                                 f"configured pushes need a simulated backend: "
                                 f"{self.no_push_reason()}")

    def no_push_reason(self) -> str:
        """Why this backend applies no configured pushes (the end of a one-line error)."""
        return f"backend={self.name} does not apply them"


class BackendError(RuntimeError):
    """A backend cannot go on (lost connection, robot not ready, ...). Its message is one line."""


class SafetyStop(BackendError):
    """The backend stopped the robot on a safety condition.

    ``reason`` is the short machine-readable reason written to ``metrics.json``
    (for example ``"protective_stop"`` or ``"force_cap"``).
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class GripperState:
    """State of a parallel gripper.

    Attributes
    ----------
    opening_m : float
        Distance between the finger pads, m (0 is fully closed).
    closed : bool
        True once a close command has finished (fingers stopped on an object or at the end).
    object_detected : bool
        True when the fingers hold an object (Robotiq ``OBJ`` in 1 or 2; in simulation, both
        fingers touch the payload).
    """

    opening_m: float
    closed: bool
    object_detected: bool


@dataclass(frozen=True, slots=True)
class Observation:
    """One sample of everything the controller may use, taken at time ``t``.

    Attributes
    ----------
    t : float
        Backend time, s (simulated time, or the robot's timestamp).
    tcp_pose : (6,) array
        TCP position (m) and rotation vector (rad), base frame.
    tcp_twist : (6,) array
        TCP linear (m/s) and angular (rad/s) velocity, base frame.
    wrench_base : (6,) array
        Force (N) and torque (N·m) that the tool side exerts on the robot, base frame (see the
        module docstring for the sign).
    wrench_tool : (6,) array
        The same wrench in the sensor (tool flange) frame, as the sensor reports it.
    accel_base : (3,) array
        Accelerometer specific force ``p'' - g``, base frame, m/s² (``+9.81`` in z at rest).
    accel_tool : (3,) array
        The same in the tool frame, as UR's ``actual_tool_accelerometer``.
    gripper : GripperState
    q : (6,) array
        Joint positions, rad.
    contacts : frozenset of str
        Names of the scene objects the payload touches (``"table"``, ``"bin"``, ``"shelf"``,
        ``"crossbar"``). Empty where the backend cannot know (a real robot).
    """

    t: float
    tcp_pose: np.ndarray
    tcp_twist: np.ndarray
    wrench_base: np.ndarray
    wrench_tool: np.ndarray
    accel_base: np.ndarray
    accel_tool: np.ndarray
    gripper: GripperState
    q: np.ndarray
    contacts: frozenset[str] = field(default_factory=frozenset)


class Backend(abc.ABC):
    """A robot, real or simulated, driven by TCP velocity commands at a fixed period.

    Lifecycle: ``reset(seed)`` -> (``read()`` -> ``command(...)``)* -> ``close()``.
    ``command`` returns once the next control period has begun: a simulator steps its physics
    by ``dt``, a real robot waits for its next cycle. ``close`` always stops the robot and may be
    called more than once. A backend is a context manager whose exit calls ``close``.
    """

    #: Control period, s (0.002 for the UR5e's 500 Hz).
    dt: float = 0.002
    #: True if ``wrench_base`` still contains the gripper's weight (a raw sensor, or a robot
    #: whose payload setting excludes the gripper); False if the robot already removed it.
    wrench_includes_gripper: bool = True
    #: Mass of the gripper (kg) as the controller should assume it.
    gripper_mass_kg: float = 0.0

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> Observation:
        """Bring the robot and scene to their start and return the first observation.

        The same seed gives the same sequence of observations for the same commands.
        """

    @abc.abstractmethod
    def read(self) -> Observation:
        """Return the observation of the current control period."""

    @abc.abstractmethod
    def command(self, tcp_velocity: np.ndarray, gripper: GripperCommand = None) -> None:
        """Command a TCP twist ``(6,)`` (m/s, rad/s, base frame) for one control period.

        The twist is executed like UR's ``speedL``: limited in acceleration and speed by the
        backend's own limits.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Stop the robot and release every resource. Safe to call twice."""

    def stop(self) -> None:
        """Bring the TCP to rest now (``speedStop``). Default: command a zero twist."""
        self.command(np.zeros(6))

    def info(self) -> dict:
        """Backend facts worth recording in ``metrics.json`` (name, versions, limits)."""
        return {"backend": type(self).__name__}

    def run_stats(self) -> dict:
        """Counts and timings of the run so far, merged into ``metrics.json`` at the end
        (for example the time spent in the engine's own stepping). Default: none."""
        return {}

    def apply_external_force(self, body: str, force_base: np.ndarray) -> None:
        """Apply a force ``(3,)`` (N, base frame) at the centre of mass of ``body``
        (``"payload"`` or ``"gripper"``) during the next control period only: the next
        ``command`` steps with it, then it lapses. A disturbance
        (:mod:`admitsim.disturbances`) calls it every tick of a push. A simulated backend
        implements it; the default (a real robot) cannot."""
        raise BackendError(f"{type(self).__name__} cannot apply external forces: pushes "
                           "need a simulated backend")

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
