"""A real UR5e (or the virtual UR) over RTDE, with ``ur_rtde`` as the client.

``ur_rtde`` is pinned (:data:`UR_RTDE_VERSION`, the ``rtde`` extra of pyproject.toml); the
virtual UR's contract test fails if another version is installed.

Reads, once per control period (after ``waitPeriod``):

* ``getActualTCPPose`` / ``getActualTCPSpeed``: base frame, UR rotation vectors.
* the wrench, force and torque: ``getActualTCPForce`` (base frame, torque about the TCP, the
  set payload's gravity removed, force and torque, zeroed by ``zeroFtSensor``) or, with
  ``backend.use_raw_wrench``, ``getFtRawWrench`` (no payload compensation, no zeroing; in the
  tool flange frame, :data:`RAW_WRENCH_FRAME`, its torque about the flange: rotated to the
  base here and its torque moved to the TCP, :func:`move_torque`, with the TCP offset read
  from the controller at the take-over, ``getTCPOffset``, which must have no rotation).
  ``wrench_tool`` is the flange-frame wrench with its torque about the flange, as the sensor
  and the simulated backends give it (in a dry run, with no control script to ask for the
  TCP offset, about the TCP). UR's sign is this project's: a mass hanging still reads
  ``f_z = -m g``; a mass held at ``r`` from the TCP, ``tau = r x m g``.
* ``getActualToolAccelerometer``: tool flange frame, rotated into the base frame with the
  pose's rotation vector (Rodrigues, :func:`admitsim.frames.rotvec_to_matrix`).

Whether the gripper's weight is still in ``wrench_base`` (:attr:`wrench_includes_gripper`):

=====================  ===================  ==================  ==============================
wrench source          gripper_is_payload   zero_ft_sensor      gripper weight in the reading
=====================  ===================  ==================  ==============================
actual_TCP_force       true                 any                 no (controller removes it)
actual_TCP_force       false                true                no (zeroed away at reset)
actual_TCP_force       false                false               yes
ft_raw_wrench          any                  any                 yes (raw)
=====================  ===================  ==================  ==============================

So the controller (:mod:`admitsim.controller`) adds it back or removes it once, never twice.

Set-up, in this order, so that a failed check sends nothing: the read-only checks in the
constructor (every port reachable, remote control with the dashboard's exact answer
``true``, the receive interface, robot mode running and a normal or reduced safety mode, no
program running (another session's or the pendant's: refused, a dry run excepted), the
gripper's socket, a live FT reading, the accelerometer at rest reading +g, the TCP at
waypoint 1); then, at the first :meth:`RtdeBackend.reset`, what takes the controller over:
the control script's upload, ``getTCPOffset`` (a query), ``setPayload``, ``zeroFtSensor``
(after which the reading at rest must be within the sensor's accuracy of zero, else
``ft_zeroing``), the gripper's activation.

Commands: ``speedL(twist, acceleration, dt)`` once per period, its linear part within
``backend.speed_cap`` and its angular part within ``backend.angular_speed_cap`` (each scaled
down keeping its direction: :meth:`admitsim.safety.SafetyEnvelope.clamp_command`), timed by
the backend's own clock inside :meth:`RtdeBackend.command` (what ur_rtde's ``initPeriod`` /
``waitPeriod`` are: a local clock and a sleep, nothing sent); the measured period and
the overruns are in :meth:`RtdeBackend.run_stats` (merged into ``metrics.json``). Every twist
first passes the safety envelope (:mod:`admitsim.safety`); every sample is checked against it,
against the robot's state, for a frozen FT reading (``ft_frozen``, bit-identical for longer
than ``backend.ft_stale_s``) and for an arm that does not follow its commands, in its
linear or its angular velocity (``not_following``: ``backend.following_error_mps`` and
``following_error_radps``, the largest errors seen in the run stats); a violation stops the
arm and raises :class:`~admitsim.backends.base.SafetyStop` with its reason. The controller's
RTDE watchdog (``setWatchdog``) stops the program if the commands stop coming (a crashed or
frozen client).

Every call to the robot has a deadline, a key per kind of call (``backend.*_timeout_s``: the
interfaces' connection, the script's upload, the set-up calls, the loop's commands, the stop
sequence, the gripper), measured here, in the trial's process. ur_rtde cannot cancel a call,
so a call past its deadline is left hanging (in the control process, or for the receive
interface's connection in a thread, :class:`_Calls`) and the trial ends as
``robot_timeout:<call>``; Ctrl-C and SIGTERM reach a set-up call at once (the caller waits
interruptibly). ``speedL`` is sent without waiting for it, once per period; the control
process acknowledges each one, and the oldest still unacknowledged after
``backend.command_timeout_s`` ends the trial as ``robot_timeout:speedL`` (a ``speedL`` the
robot refused, as before, ends it with the robot's reason). The stop
sequence (:meth:`RtdeBackend.stop`, also in ``finally`` and in ``close()``) sends ``speedStop``
where the control interface can take it and otherwise the dashboard's ``stop`` (its own
socket: it ends the program, and with it any motion); where neither gets through, the
controller's watchdog stops the arm. Nothing is sent to stop before the take-over, because
nothing was sent that moves.

Reconnection: ur_rtde 1.6.5 has no setting that turns its automatic reconnection off. Its
control interface reconnects from its receive thread after any socket error and from inside a
command; having reconnected once, it goes on reconnecting (its receive thread never clears
the flag), starting a receive thread more each time, until the process crashes; its
``disconnect()`` may then deadlock or crash. So the control interface lives in a child
process of its own (:mod:`admitsim.backends.rtde_control_process`; the receive interface,
which never reconnects, stays here), built without ``FLAG_UPLOAD_SCRIPT`` (the script is
uploaded here, once: a reconnect re-opens sockets but never starts a program again) and with
``FLAG_NO_WAIT``. A lost link (the receive interface reports it, or its stream goes stale;
the control process reports ur_rtde's first word of a socket error; the control process
ends, a crash included) ends the trial as ``connection_lost``: the control process is killed
(SIGKILL: any reconnection ends with it, nothing more reaches the control interface), the
arm is stopped by the dashboard, and the trial's data is written as for any other stop.

A dry run (``backend.dry_run``) connects only the receive interface (no control script is
uploaded, so nothing can move), reads and checks every sample, and logs each command it would
have sent to ``dry_run_commands.jsonl`` in the run folder (or to the logger).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import queue
import re
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Optional

import numpy as np

from admitsim.backends.base import (
    Backend,
    BackendConf,
    BackendError,
    GripperCommand,
    GripperState,
    Observation,
    SafetyStop,
)
from admitsim.backends.rtde_control_process import (
    ControlError,
    ControlLost,
    ControlProcess,
    RobotTimeout,
)
from admitsim.backends.sim import check_reachable
from admitsim.frames import G, rotvec_to_matrix
from admitsim.params import ParamError, check_params, flag, param
from admitsim.recorder import DRY_RUN_LOG, file_problem
from admitsim.robotiq import GripperError, ObjectStatus, RobotiqGripper, opening_m
from admitsim.signals import held
from admitsim.core.sequencer import TaskConf
from admitsim.safety import (
    FORCE_CAP_N,
    STOP_DISTANCE_M,
    TORQUE_CAP_NM,
    WORKSPACE_MARGIN_M,
    EnvelopeParams,
    FollowingMonitor,
    FrozenSignal,
    SafetyEnvelope,
    Violation,
    check_robot_state,
    check_zeroed,
    min_stop_deceleration,
    workspace_around,
    workspace_shortfall,
)

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["RAW_WRENCH_FRAME", "SCHEMA", "UR_RTDE_VERSION", "RtdeBackend", "RtdeConf",
           "from_trial_conf", "move_torque", "robot_addresses", "wrenches"]


def _host_syntax(host: str) -> str | None:
    """Why ``host`` is neither an IP address nor a host name (RFC 1123), or None. A dotted
    quad that is no IPv4 address (300.1.1.1, 127.0.0.02: glibc would read the last as octal)
    is refused, not looked up as a name."""
    try:
        ipaddress.ip_address(host)
        return None
    except ValueError:
        pass
    labels = host[:-1].split(".") if host.endswith(".") else host.split(".")
    if all(label.isdigit() for label in labels):
        return "expected an IP address: four numbers 0..255 without leading zeros"
    ok = len(host) <= 253 and all(
        0 < len(label) <= 63 and label[0] != "-" and label[-1] != "-"
        and all(ch.isalnum() or ch == "-" for ch in label) and label.isascii()
        for label in labels)
    return None if ok else "expected an IP address or a host name (letters, digits, '-', '.')"


def is_loopback(host: str) -> bool:
    """True for 127.x.x.x, ::1 and localhost (the virtual UR binds only these)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


#: s, the control periods a real robot's RTDE stream allows: 500 Hz (an e-Series such as the
#: UR5e) to 125 Hz (a CB3). The safety checks run on every sample, so once a period.
RTDE_PERIOD_S = (0.002, 0.008)
#: The default workspace: the default task's waypoints with WORKSPACE_MARGIN_M around them.
_DEFAULT_BOX = workspace_around(TaskConf().waypoints, WORKSPACE_MARGIN_M)


@dataclass
class RtdeConf(BackendConf):
    """``backend=rtde``: a real UR5e (or the virtual UR) over RTDE with ur_rtde."""

    requires: ClassVar[tuple[str, str] | None] = ("rtde_control", "rtde")
    simulated: ClassVar[bool] = False

    name: str = param("rtde", help="the backend (a config group option: backend=NAME)")
    host: Optional[str] = param(None, help="the robot's IP address (required)")
    dry_run: Any = flag(False, help="read the sensors and log the commands, send none")
    use_raw_wrench: Any = flag(False, help="getFtRawWrench instead of getActualTCPForce")
    gripper_is_payload: Any = flag(True, help="the gripper is set as the controller's payload")
    zero_ft_sensor: Any = flag(True, help="zeroFtSensor at reset (arm still, gripper open, "
                               "no payload)")
    gripper_cog: list[float] = param([0.0, 0.0, 0.1], unit="m", length=3, ge=-0.3, le=0.3,
                                     help="gripper centre of mass, flange frame (setPayload)")
    safety: Any = flag(True, help="the safety envelope (false keeps only the speed cap; "
                       "only against the virtual UR)")
    force_cap: float = param(FORCE_CAP_N, unit="N", ge=1.0, le=FORCE_CAP_N,
                             help="measured |F| that stops the arm (the FT sensor's range)")
    torque_cap: float = param(TORQUE_CAP_NM, unit="N·m", ge=1.0, le=TORQUE_CAP_NM,
                              help="measured |tau| about the TCP that stops the arm (the UR5e "
                              "FT sensor's torque range, 10 N·m, datasheet; wrist joints 28 N·m)")
    tcp_speed_limit: float = param(0.75, unit="m/s", ge=1e-3, le=1.0,
                                   help="measured TCP speed that stops the arm")
    angular_speed_cap: float = param(1.0, unit="rad/s", ge=1e-3, le=3.2,
                                     help="commanded angular speed cap")
    tcp_angular_speed_limit: float = param(1.5, unit="rad/s", ge=1e-3, le=3.2,
                                           help="measured TCP angular speed that stops the arm")
    workspace_min: list[float] = param(_DEFAULT_BOX[0], unit="m", length=3,
                                       help="workspace box, lower corner, base frame (default: "
                                       "the default task's waypoints, 0.1 m around)")
    workspace_max: list[float] = param(_DEFAULT_BOX[1], unit="m", length=3,
                                       help="workspace box, upper corner, base frame")
    watchdog_hz: float = param(10.0, unit="Hz", ge=0.0,
                               help="RTDE watchdog: the program stops if inputs come slower "
                               "(0: off, dry run only)")
    connection_timeout_s: float = param(0.1, unit="s", ge=0.01, le=5.0,
                                        help="time without a new RTDE sample -> "
                                        "connection_lost")
    connect_timeout_s: float = param(3.0, unit="s", ge=0.1, le=30.0,
                                     help="time to reach the robot before a one-line error")
    stop_deceleration: float = param(10.0, unit="m/s²", ge=0.1, le=20.0,
                                     help="speedStop's deceleration (at least what stops the "
                                     "arm within 0.1 m from speed_cap)")
    start_tolerance: float = param(0.01, unit="m", gt=0, le=0.05,
                                   help="TCP distance to waypoint 1 accepted at reset (jog "
                                   "the arm there first: the FT sensor is zeroed where it is)")
    dry_run_log: Optional[str] = param(None, help="dry run: command log path "
                                       "(default: the run folder)")
    gripper: Any = flag(True, help="a Robotiq 2F-140 on the URCap socket")
    gripper_port: int = param(63352, ge=1, le=65535, help="the URCap's TCP port")
    gripper_speed: int = param(255, ge=0, le=255, help="Robotiq speed, 0..255")
    gripper_force: int = param(100, ge=0, le=255, help="Robotiq force, 0..255 (10-125 N)")
    # Sensor health and following, checked on every sample.
    ft_stale_s: float = param(0.05, unit="s", ge=0.004, le=1.0,
                              help="an FT reading bit-identical for longer -> ft_frozen")
    following_error_mps: float = param(0.1, unit="m/s", gt=0.0, le=1.0,
                                       help="largest distance of the measured TCP velocity "
                                       "from speedL's ramp to the command")
    following_error_radps: float = param(0.2, unit="rad/s", gt=0.0, le=3.0,
                                         help="largest distance of the measured TCP angular "
                                         "velocity from speedL's ramp to the command")
    following_grace_s: float = param(0.2, unit="s", ge=0.0, le=5.0,
                                     help="time a velocity may stay farther than its bound "
                                     "(following_error_*; then not_following)")
    # Deadlines, one per kind of call to the robot: on expiry robot_timeout:<call>.
    interface_timeout_s: float = param(5.0, unit="s", ge=0.5, le=60.0,
                                       help="connecting each ur_rtde interface (receive, "
                                       "control)")
    upload_timeout_s: float = param(5.0, unit="s", ge=0.1, le=60.0,
                                    help="uploading the control script until it runs")
    setup_call_timeout_s: float = param(1.0, unit="s", ge=0.01, le=30.0,
                                        help="setPayload, zeroFtSensor, setWatchdog")
    command_timeout_s: float = param(0.1, unit="s", ge=0.004, le=1.0,
                                     help="speedL and kickWatchdog, in the loop")
    stop_timeout_s: float = param(1.0, unit="s", ge=0.1, le=10.0,
                                  help="each call of the stop sequence (speedStop, the "
                                  "dashboard's stop, stopScript, disconnect)")
    gripper_timeout_s: float = param(1.0, unit="s", ge=0.05, le=10.0,
                                     help="each request on the gripper's socket")
    gripper_activation_timeout_s: float = param(10.0, unit="s", ge=0.5, le=60.0,
                                                help="the gripper's activation (STA 3)")

    def no_push_reason(self) -> str:
        if is_loopback(self.host):
            return "the virtual UR does not apply them yet"
        at = f" at {self.host}" if self.host else ""
        return f"a real robot{at} is pushed by a person, not by the config"

    def check(self, trial: "TrialConf") -> None:
        super().check(trial)
        check_reachable(trial)
        if not self.host or not isinstance(self.host, str):
            raise ParamError("backend.host", self.host, "required: the robot's IP address")
        why = _host_syntax(self.host)
        if why is not None:
            raise ParamError("backend.host", self.host, why)
        if any(a >= c for a, c in zip(self.workspace_min, self.workspace_max)):
            raise ParamError("backend.workspace_max", self.workspace_max,
                             "expected every coordinate > workspace_min's")
        if self.tcp_speed_limit < self.speed_cap:
            raise ParamError("backend.tcp_speed_limit", self.tcp_speed_limit,
                             f"expected >= backend.speed_cap = {self.speed_cap:g}")
        if self.tcp_angular_speed_limit < self.angular_speed_cap:
            raise ParamError("backend.tcp_angular_speed_limit", self.tcp_angular_speed_limit,
                             f"expected >= backend.angular_speed_cap = "
                             f"{self.angular_speed_cap:g}")
        rot_cap = trial.rot.angular_speed_cap
        if trial.rot.mode != "hold" and self.angular_speed_cap < rot_cap:
            # As tcp_speed_limit against speed_cap: the backend's cap is the safety net under
            # the controller's own, never the one that shapes the command.
            raise ParamError("backend.angular_speed_cap", self.angular_speed_cap,
                             f"expected >= rot.angular_speed_cap = {rot_cap:g} rad/s")
        if self.use_raw_wrench and self.dry_run:
            raise ParamError("backend.use_raw_wrench", self.use_raw_wrench,
                             "not with backend.dry_run=true: the raw wrench's torque is about "
                             "the flange, and the TCP offset that moves it to the TCP is read "
                             "from the control script, which a dry run does not upload")
        period = self.control_period_s
        if not RTDE_PERIOD_S[0] <= period <= RTDE_PERIOD_S[1]:
            # Every safety check runs on each sample, and the samples come once a period.
            raise ParamError("backend.control_period_s", period,
                             f"expected {RTDE_PERIOD_S[0]:g}..{RTDE_PERIOD_S[1]:g} s on a real "
                             "robot (RTDE at 500 Hz on an e-Series, 125 Hz on a CB3): the "
                             "force, torque, speed and workspace checks run once a period")
        if 0 < self.watchdog_hz < 2:
            raise ParamError("backend.watchdog_hz", self.watchdog_hz, "expected 0 (off) or >= 2")
        if self.watchdog_hz == 0 and not self.dry_run:
            raise ParamError("backend.watchdog_hz", self.watchdog_hz, "expected >= 2 on a "
                             "moving arm (0 is allowed with backend.dry_run=true)")
        if self.watchdog_hz > 1.0 / period:
            raise ParamError("backend.watchdog_hz", self.watchdog_hz,
                             f"expected <= {1.0 / period:g} Hz, one kick a control period "
                             f"(backend.control_period_s = {period:g} s)")
        if self.watchdog_hz > 0 and self.speed_cap / self.watchdog_hz > STOP_DISTANCE_M:
            raise ParamError("backend.watchdog_hz", self.watchdog_hz,
                             f"expected >= {self.speed_cap / STOP_DISTANCE_M:g} Hz: at "
                             f"backend.speed_cap = {self.speed_cap:g} m/s a silent link may "
                             f"move the arm at most {STOP_DISTANCE_M:g} m before the watchdog "
                             "stops it")
        least = min_stop_deceleration(self.speed_cap)
        if self.stop_deceleration < least:
            raise ParamError("backend.stop_deceleration", self.stop_deceleration,
                             f"expected >= {least:g} m/s², what stops the arm within "
                             f"{STOP_DISTANCE_M:g} m from backend.speed_cap = {self.speed_cap:g} "
                             "m/s")
        if self.command_timeout_s < 2 * self.control_period_s:
            raise ParamError("backend.command_timeout_s", self.command_timeout_s,
                             f"expected >= 2 control periods ({2 * self.control_period_s:g} s)")
        short = workspace_shortfall(trial.task.waypoints, self.workspace_min, self.workspace_max)
        if short is not None:
            i, axis, face, room = short
            key = f"workspace_{face}"
            raise ParamError(f"backend.{key}", getattr(self, key),
                             f"waypoint {i + 1} {list(trial.task.waypoints[i])} has "
                             f"{room:.3f} m of room to the box's {face} {'xyz'[axis]}: keep "
                             f"{WORKSPACE_MARGIN_M:g} m (the admittance moves the TCP off its "
                             "waypoints)")
        if not self.safety and not is_loopback(self.host):
            raise ParamError("backend.safety", self.safety,
                             f"the safety envelope stays on for a real robot at {self.host} "
                             "(off only against the virtual UR, 127.x.x.x)")
        if self.dry_run_log:
            _check_new_file("backend.dry_run_log", self.dry_run_log)
        if trial.faults.active() and not is_loopback(self.host):
            raise ParamError("faults", "active", "injected faults are for simulation and the "
                             f"virtual UR (127.x.x.x), not a real robot at {self.host}")


#: The schema registered for ``backend=rtde`` (:data:`admitsim.backends.BACKENDS`).
SCHEMA = RtdeConf

log = logging.getLogger("admitsim.rtde")

#: The pinned client version (pyproject.toml, extra ``rtde``).
UR_RTDE_VERSION = "1.6.5"
#: m/s², largest distance of the accelerometer at rest (base frame) from +g accepted at reset.
#: The UR5e's accelerometer scatters by ~0.05 m/s²; a 6 degree frame error gives 1 m/s².
ACCEL_REST_TOLERANCE = 1.0
#: m/s and rad/s: the largest measured TCP speed over the window at rest at reset (the arm
#: held by a program, moved by hand in freedrive, or still coasting is not at rest; the FT
#: sensor is zeroed there). PyBullet's arm behind the virtual UR creeps at about 1 mm/s.
REST_SPEED_MPS = 0.005
REST_TURN_RADPS = 0.02
#: Frame in which the controller reports ``ft_raw_wrench`` (the tool flange's), its torque
#: about the sensor's own point, the flange: it is moved to the TCP here, with the TCP offset
#: the controller reports (``getTCPOffset``). (``actual_TCP_force`` is already about the TCP,
#: in the base frame.)
RAW_WRENCH_FRAME = "tool"
#: rad: the largest rotation accepted in the TCP offset. The backend rotates the tool-frame
#: signals (accelerometer, raw wrench) with the TCP's rotation, which is the flange's only if
#: the offset is a pure translation.
TCP_OFFSET_ROTATION_TOL = 1e-3


def wrenches(reading, rot, tcp_offset, *, raw: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(wrench_base, wrench_tool)`` of :class:`~admitsim.backends.base.Observation` from one
    FT reading ``(6,)``: ``actual_TCP_force`` (base frame, torque about the TCP) or, with
    ``raw``, ``ft_raw_wrench`` (flange frame, torque about the flange). ``rot`` is the TCP's
    rotation (tool -> base, the flange's: the offset has none) and ``tcp_offset`` (3,) the
    TCP's offset from the flange, m, flange frame. ``wrench_base`` is in the base frame with
    its torque about the TCP; ``wrench_tool`` in the flange frame with its torque about the
    flange, as the sensor reports it."""
    # Every 2 ms, so in floats: np.cross and np.concatenate cost 30-170 us each on this
    # loaded machine, the floats 10-15 us in all.
    w = np.asarray(reading, dtype=float)
    (a, b, c), (d, e, f), (g, h, i) = np.asarray(rot, dtype=float).tolist()
    ox, oy, oz = np.asarray(tcp_offset, dtype=float).tolist()
    dx, dy, dz = a * ox + b * oy + c * oz, d * ox + e * oy + f * oz, g * ox + h * oy + i * oz
    fx, fy, fz, tx, ty, tz = w.tolist()
    if raw:  # RAW_WRENCH_FRAME: tool -> base, then the torque from the flange to the TCP
        fx, fy, fz = a * fx + b * fy + c * fz, d * fx + e * fy + f * fz, g * fx + h * fy + i * fz
        tx, ty, tz = a * tx + b * ty + c * tz, d * tx + e * ty + f * tz, g * tx + h * ty + i * tz
        return move_torque((fx, fy, fz, tx, ty, tz), (dx, dy, dz)), w
    # About the flange: tau + d x f (move_torque by -d).
    tx, ty, tz = tx + dy * fz - dz * fy, ty + dz * fx - dx * fz, tz + dx * fy - dy * fx
    return w, np.array([a * fx + d * fy + g * fz, b * fx + e * fy + h * fz,
                        c * fx + f * fy + i * fz, a * tx + d * ty + g * tz,
                        b * tx + e * ty + h * tz, c * tx + f * ty + i * tz])


def move_torque(wrench, r) -> np.ndarray:
    """The wrench ``(6,)`` (N, N·m) with its torque taken about a point ``r`` (m) away from
    the one it was about, both in the wrench's frame: ``tau' = tau - r x f``; the force is
    unchanged. (From the flange to the TCP, ``r`` is the TCP offset; back, ``-r``.)"""
    fx, fy, fz, tx, ty, tz = (float(x) for x in wrench)
    rx, ry, rz = (float(x) for x in r)
    return np.array([fx, fy, fz, tx - (ry * fz - rz * fy), ty - (rz * fx - rx * fz),
                     tz - (rx * fy - ry * fx)])


#: RTDE outputs the backend reads (a short recipe keeps the 500 Hz stream small).
RECEIVE_VARIABLES = [
    "timestamp", "actual_q", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
    "ft_raw_wrench", "actual_tool_accelerometer", "robot_mode", "safety_mode",
    "safety_status_bits", "runtime_state", "robot_status_bits",
]
PORT_RTDE, PORT_DASHBOARD, PORT_SCRIPT = 30004, 29999, 30003
#: RTDE robot_mode of an arm powered on with its brakes released.
ROBOT_MODE_RUNNING = 7
#: RTDE guide, runtime_state: a program that holds the controller (0 stopping and 1 stopped
#: do not).
RUNTIME_BUSY = {2: "playing", 3: "pausing", 4: "paused", 5: "resuming"}
#: s of samples the at-rest checks average (accelerometer, the zeroed FT reading).
REST_WINDOW_S = 0.1
#: s the arm is left after setPayload before zeroFtSensor (the controller applies the payload
#: and the zeroing averages what follows).
SETTLE_S = 0.15


# ---------------------------------------------------------------------------- bounded calls


class _Job:
    __slots__ = ("name", "fn", "done", "result", "error")

    def __init__(self, name: str, fn) -> None:
        self.name, self.fn = name, fn
        self.done = threading.Event()
        self.result = self.error = None


class _Calls:
    """The receive interface's connection, bounded by a deadline, in a worker thread.

    ur_rtde's constructors block up to minutes on a socket and give no way to cancel them;
    they release the GIL while they wait. So the call runs in a worker thread while the
    caller waits on an event with the call's deadline. That wait is interruptible: Ctrl-C and
    SIGTERM reach the caller at once. A call past its deadline keeps its worker; :attr:`busy`
    then names it and no other call is started. (The control interface's calls go to its
    own process instead, :class:`~admitsim.backends.rtde_control_process.ControlProcess`,
    with the same deadlines and the same interruptible wait.)
    """

    def __init__(self) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._current: _Job | None = None
        threading.Thread(target=self._work, daemon=True, name="rtde-calls").start()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job.result = job.fn()
            except BaseException as err:  # noqa: BLE001 - handed to the caller
                job.error = err
            finally:
                job.done.set()

    @property
    def busy(self) -> str | None:
        """The call still running in the worker (past its deadline, or interrupted), or None."""
        job = self._current
        return job.name if job is not None and not job.done.is_set() else None

    def run(self, name: str, fn, timeout_s: float):
        """``fn()`` in the worker, its result or its exception; RobotTimeout after
        ``timeout_s`` (or at once if an earlier call still runs)."""
        busy = self.busy
        if busy is not None:
            raise RobotTimeout(busy, None)
        job = _Job(name, fn)
        self._current = job
        self._jobs.put(job)
        if not job.done.wait(timeout_s):
            raise RobotTimeout(name, timeout_s)
        if job.error is not None:
            raise job.error
        return job.result

    def close(self) -> None:
        """End the worker once it is free (a hung call keeps it; it dies with the process)."""
        self._jobs.put(None)


def _bounded(fn, timeout_s: float):
    """``fn()`` in a helper thread of its own, at most ``timeout_s``; None if it did not
    return or raised (for the receive interface's disconnect, outside :class:`_Calls`)."""
    out: list = []

    def run() -> None:
        try:
            out.append(fn())
        except Exception as err:  # noqa: BLE001
            out.append(err)

    th = threading.Thread(target=run, daemon=True, name="rtde-bounded")
    th.start()
    th.join(timeout_s)
    return None if not out or isinstance(out[0], Exception) else out[0]


# ---------------------------------------------------------------------------- read-only checks


def _dashboard_query(host: str, line: str, timeout_s: float) -> str:
    """One dashboard command with a hard timeout (ur_rtde's own connect can hang for minutes
    on an unreachable address)."""
    with socket.create_connection((host, PORT_DASHBOARD), timeout=timeout_s) as s:
        f = s.makefile("rb")
        f.readline()  # "Connected: Universal Robots Dashboard Server"
        s.sendall((line + "\n").encode())
        return f.readline().decode(errors="replace").strip()


def _unreachable(host: str, port: int, timeout_s: float) -> str | None:
    """Why a TCP connection to ``host:port`` failed within ``timeout_s``, or None."""
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as err:
        return err.strerror or type(err).__name__
    return None


def preflight(host: str, timeout_s: float, ports: tuple[int, ...] = (PORT_DASHBOARD, PORT_RTDE),
              gripper_port: int | None = None) -> None:
    """Read-only: every port reachable (and the gripper's URCap, ``gripper_port``), and the
    robot in remote control (the dashboard's exact answer ``true``). Fails with one line;
    sends nothing that acts."""
    for port in ports:
        why = _unreachable(host, port, timeout_s)
        if why is not None:
            raise BackendError(f"robot at {host} unreachable on port {port} within "
                               f"{timeout_s:g} s ({why}): check the cable, the IP and that the "
                               "controller is on")
    why = None if gripper_port is None else _unreachable(host, gripper_port, timeout_s)
    if why is not None:
        raise BackendError(f"the gripper's URCap at {host}:{gripper_port} (backend.gripper_port) "
                           f"did not answer within {timeout_s:g} s ({why}): is the Robotiq "
                           "URCap installed and the port right? (backend.gripper=false for no "
                           "gripper)")
    try:
        remote = _dashboard_query(host, "is in remote control", timeout_s)
    except OSError as err:
        raise BackendError(f"dashboard server at {host}:29999 did not answer: {err}") from None
    if remote != "true":
        # Only the exact answer: anything else (false, an error text, an empty line from a
        # dashboard that is still starting) is not remote control.
        raise BackendError(f"robot at {host} is not in remote control (the dashboard answered "
                           f"{remote!r} to 'is in remote control'): switch the pendant to "
                           "Remote Control (Settings > System > Remote Control)")


# ---------------------------------------------------------------------------- the backend


class RtdeBackend(Backend):
    """A UR e-Series arm over RTDE (see the module docstring).

    Set-up comes in two phases, so that a failed check sends nothing:

    1. The constructor only reads: the ports, remote control (exact answer), the receive
       interface, robot and safety mode, the gripper's socket, the accelerometer at rest
       (+g), the start pose, a live FT reading.
    2. The first :meth:`reset` takes over: uploads the control script, sets the payload,
       zeroes the FT sensor (and checks the zeroed reading at rest), activates the gripper.

    Parameters
    ----------
    conf : RtdeConf
    task_start : (3,) array
        Waypoint 1, base frame, m: at reset the TCP must be within ``backend.start_tolerance``.
    run_dir : path, optional
        The trial's run folder (the dry run's command log).
    """

    def __init__(self, conf: RtdeConf, task_start: np.ndarray | None = None,
                 run_dir: Path | str | None = None) -> None:
        # The caps and the watchdog are checked again here, not only when the config was
        # validated: a config changed after validate() (the Python API) must not reach the
        # arm with a cap above its declaration or the watchdog off on a moving arm.
        check_params(conf, "backend.")
        if conf.watchdog_hz <= 0 and not conf.dry_run:
            raise ParamError("backend.watchdog_hz", conf.watchdog_hz, "expected >= 2 on a "
                             "moving arm (0 is allowed with backend.dry_run=true)")
        self.conf = conf
        self.dt = float(conf.control_period_s)
        self.gripper_mass_kg = float(conf.gripper_mass)
        # A dry run sets no payload and zeroes nothing: its reading holds the gripper.
        self.wrench_includes_gripper = bool(
            conf.dry_run or conf.use_raw_wrench
            or (not conf.gripper_is_payload and not conf.zero_ft_sensor))
        self._start = None if task_start is None else np.asarray(task_start, dtype=float)
        #: m, flange frame: the TCP's offset from the flange (getTCPOffset, at the take-over).
        self._tcp_offset = np.zeros(3)
        self._dry = bool(conf.dry_run)
        self.envelope = SafetyEnvelope(
            EnvelopeParams(speed_cap=conf.speed_cap, angular_speed_cap=conf.angular_speed_cap,
                           tcp_speed_limit=conf.tcp_speed_limit, force_cap=conf.force_cap,
                           torque_cap=conf.torque_cap,
                           tcp_angular_speed_limit=conf.tcp_angular_speed_limit,
                           workspace_min=tuple(conf.workspace_min),
                           workspace_max=tuple(conf.workspace_max)),
            enabled=conf.safety)
        self._frozen = FrozenSignal(conf.ft_stale_s)
        self._following = _following_monitor(conf)
        self._calls = _Calls()
        self._closed = False
        self._taken_over = False  # the control script was sent: from now on stops are due
        self._link_lost = False  # no call into the control interface any more
        self._program_stopped = False  # the dashboard's stop ended the program
        self._dashboard_silent = False  # a dashboard stop timed out: the next is not tried
        self._periods: list[float] = []
        self._overruns = 0
        self._t_last_tick: float | None = None
        self._t_period_start = None
        self._last_ts = -1.0
        self._last_sample_wall = time.monotonic()
        self._obs: Observation | None = None
        self._n_commands = 0
        self._watchdog_pending = False
        self._watchdog_armed = False  # setWatchdog has been sent: pauses must kick it
        self._last_kick = 0.0
        self._dry_log = None
        self.dry_run_log_path = None
        self._gripper: _GripperPoller | None = None
        #: The control interface's process (started with the read-only checks: it only imports
        #: ur_rtde; the interface itself is built at the take-over). None in a dry run.
        self._ctl: ControlProcess | None = None
        self._ctl_connected = False  # its RTDEControlInterface was built
        self.rtde_r = None
        self._robot_lock = None if self._dry else _RobotLock.take(conf.host)
        try:
            self._read_only_checks(run_dir)
        except BaseException:  # Ctrl-C included: whatever was opened is closed
            self.close()
            raise

    # ------------------------------------------------------------------ set-up

    def _call(self, name: str, fn, timeout_s: float):
        """A bounded call in this process (:class:`_Calls`: the receive interface's
        connection); past its deadline the stop sequence runs and SafetyStop
        ``robot_timeout:<name>``; ur_rtde's own exceptions become one line."""
        try:
            return self._calls.run(name, fn, timeout_s)
        except RobotTimeout as err:
            self._safety_stop(Violation(f"robot_timeout:{err.call}", str(err)))
        except (BackendError, GripperError):
            raise
        except (RuntimeError, ValueError, OSError) as err:  # ur_rtde's (std::logic_error...)
            raise BackendError(f"ur_rtde: {name}: {_first_line(err)}") from None

    def _control(self, name: str, *args, timeout_s: float):
        """``name(*args)`` on the control interface, in its process, bounded by
        ``timeout_s``: past it the stop sequence runs and SafetyStop
        ``robot_timeout:<name>``; a lost link SafetyStop ``connection_lost``; ur_rtde's own
        exceptions become one line."""
        try:
            return self._ctl.call(name, *args, timeout_s=timeout_s)
        except RobotTimeout as err:
            self._safety_stop(Violation(f"robot_timeout:{err.call}", str(err)))
        except ControlLost as err:
            self._safety_stop(Violation("connection_lost", f"{name}: {err}"))
        except ControlError as err:
            raise BackendError(f"ur_rtde: {name}: {err}") from None

    def _read_only_checks(self, run_dir) -> None:
        import rtde_receive  # imported here: the rest of admitsim must not need ur_rtde

        c = self.conf
        ports = [PORT_DASHBOARD, PORT_RTDE] + ([] if self._dry else [PORT_SCRIPT])
        preflight(c.host, c.connect_timeout_s, tuple(ports),
                  c.gripper_port if c.gripper else None)
        if not self._dry:
            # Its start (an interpreter and ur_rtde's import) overlaps the checks below; it
            # sends nothing to the robot until the take-over.
            self._ctl = ControlProcess(c.host, c.command_timeout_s)
        self.rtde_r = self._call(
            "RTDEReceiveInterface",
            lambda: rtde_receive.RTDEReceiveInterface(c.host, 1.0 / self.dt, RECEIVE_VARIABLES),
            c.interface_timeout_s)
        self._last_sample_wall = time.monotonic()
        self._sample(wait_new=True)  # protective / emergency stop, safety mode, a live stream
        mode = int(self.rtde_r.getRobotMode())
        if mode != ROBOT_MODE_RUNNING:
            raise BackendError(f"robot mode is {mode}, not {ROBOT_MODE_RUNNING} (running): power "
                               "the arm on and release its brakes on the pendant")
        state = int(self.rtde_r.getRuntimeState())
        if state in RUNTIME_BUSY and not self._dry:
            # Uploading the control script would take the arm from it, mid-motion perhaps:
            # another session on this robot (the one-robot check sees a sweep's only), or a
            # program started on the pendant. A dry run sends nothing and may watch it.
            raise BackendError(
                f"a program is {RUNTIME_BUSY[state]} on the robot at {c.host} (runtime state "
                f"{state}): another session or a pendant program has the arm; stop it on the "
                "pendant (or end the other session) first")
        if c.gripper:
            try:
                self._gripper = _GripperPoller(c.host, c.gripper_port, dry=self._dry,
                                               speed=c.gripper_speed, force=c.gripper_force,
                                               timeout_s=c.gripper_timeout_s)
            except GripperError as err:  # its own message, not "ur_rtde: ..."
                raise BackendError(f"gripper: {err}") from None
        self._check_at_rest()
        if self._dry:
            self._open_dry_log(run_dir)

    def _rest_samples(self, seconds: float) -> list[Observation]:
        """Fresh samples over ``seconds`` (each one checked as every sample is), the watchdog
        kept fed meanwhile."""
        out = []
        for _ in range(max(2, int(round(seconds / self.dt)))):
            out.append(self._sample(wait_new=True))
            self._keep_alive()
        return out

    def _keep_alive(self) -> None:
        """Kick the watchdog if it is armed and the last input is 10 ms old: set-up steps
        between commands (a second reset) must not be taken for a frozen client."""
        if not self._watchdog_armed or not self._ctl_connected:
            return
        now = time.monotonic()
        if now - self._last_kick >= 0.01:
            self._control("kickWatchdog", timeout_s=self.conf.command_timeout_s)
            self._last_kick = now

    def _check_at_rest(self) -> None:
        """Read-only: the FT reading is alive, the arm is still, the accelerometer reads +g,
        the TCP is at waypoint 1. Each fails with one line."""
        # Long enough for the frozen-FT check to see a frozen reading.
        samples = self._rest_samples(max(REST_WINDOW_S, 2.0 * self.conf.ft_stale_s))
        speed = max(float(np.linalg.norm(o.tcp_twist[:3])) for o in samples)
        turn = max(float(np.linalg.norm(o.tcp_twist[3:])) for o in samples)
        if speed > REST_SPEED_MPS or turn > REST_TURN_RADPS:
            raise BackendError(
                f"the arm is moving ({speed * 1000:.0f} mm/s, {turn:.3f} rad/s at the TCP; at "
                f"rest is under {REST_SPEED_MPS * 1000:g} mm/s and {REST_TURN_RADPS:g} rad/s): "
                "stop the program or freedrive on the pendant first")
        accel = np.mean([o.accel_base for o in samples], axis=0)
        # The arm is still: the tool accelerometer, rotated into the base frame with the
        # TCP's rotation, must read +g up. Anything else means the frames do not hold (a TCP
        # offset with a rotation, a robot mounted other than upright) and Eq. 10-11 would be
        # wrong.
        if float(np.linalg.norm(accel - np.array([0.0, 0.0, G]))) > ACCEL_REST_TOLERANCE:
            raise BackendError(
                f"accelerometer at rest reads {np.round(accel, 2).tolist()} m/s² in the "
                f"base frame, expected [0, 0, {G:.2f}]: the TCP offset must have no rotation and "
                "the robot must stand upright")
        if self._start is not None:
            d = float(np.linalg.norm(samples[-1].tcp_pose[:3] - self._start))
            if d > self.conf.start_tolerance:
                raise BackendError(
                    f"TCP is {d * 1000:.0f} mm from waypoint 1 {self._start.tolist()} "
                    f"(> backend.start_tolerance = {self.conf.start_tolerance * 1000:.0f} mm): "
                    "jog the arm there first")

    def _take_over(self) -> None:
        """Build the control interface (in its process), upload the control script and set
        the payload (after every read-only check)."""
        c = self.conf
        try:
            # Not a call to the robot: the child's interpreter and ur_rtde's import.
            self._ctl.wait_ready(c.interface_timeout_s)
        except ControlError as err:
            raise BackendError(f"ur_rtde: {err}") from None
        # No FLAG_UPLOAD_SCRIPT: ur_rtde reconnects by itself after a socket error (in its
        # receive thread and inside any command; 1.6.5 has no setting against it), and with
        # the flag it would then upload and start its script again. Without it a reconnect
        # re-opens sockets and never restarts a program; the script is uploaded here, once.
        # FLAG_NO_WAIT: do not wait for a program to be started from the pendant.
        self._control("RTDEControlInterface", c.host, 1.0 / self.dt, ["FLAG_NO_WAIT"],
                      timeout_s=c.interface_timeout_s)
        self._ctl_connected = True
        self._taken_over = True
        t0 = time.monotonic()
        if not self._control("reuploadScript", timeout_s=c.upload_timeout_s):
            raise BackendError("the control script could not be sent to the robot (port 30003)")
        while True:
            # Read from the RTDE stream in the child: answers at once, bounded all the same.
            left = c.upload_timeout_s - (time.monotonic() - t0)
            if left > 0 and self._control("isProgramRunning", timeout_s=max(left, 0.01)):
                break
            if time.monotonic() - t0 > c.upload_timeout_s:
                self._safety_stop(Violation(
                    "robot_timeout:isProgramRunning", f"the control script was not running "
                    f"{c.upload_timeout_s:g} s after its upload"))
            time.sleep(0.005)
        self._read_tcp_offset()
        payload = c.gripper_mass if c.gripper_is_payload else 0.0
        if not self._control("setPayload", payload, list(c.gripper_cog),
                             timeout_s=c.setup_call_timeout_s):
            raise BackendError(f"setPayload({payload} kg) was refused by the robot")

    def _read_tcp_offset(self) -> None:
        """The TCP offset set on the controller (``getTCPOffset``, a query: it changes
        nothing), which moves the torque between the flange and the TCP. Until it is read
        (the read-only checks at rest) the offset is taken as zero: with the tool vertical the
        gripper's weight is along it and both torques agree; tilted, they differ by d x f
        (0.2 m x 10 N = 2 N·m at the most, a fifth of the torque cap)."""
        off = self._control("getTCPOffset", timeout_s=self.conf.setup_call_timeout_s)
        off = np.asarray(off, dtype=float).reshape(6)
        turn = float(np.linalg.norm(off[3:]))
        if not np.all(np.isfinite(off)) or turn > TCP_OFFSET_ROTATION_TOL:
            raise BackendError(
                f"the TCP offset set on the robot {np.round(off, 4).tolist()} has a rotation of "
                f"{np.degrees(turn):.2f}°: set one without rotation (PolyScope > Installation > "
                "TCP), the tool-frame signals are rotated with the TCP's orientation")
        self._tcp_offset = off[:3]

    def _zero(self) -> None:
        """zeroFtSensor, then the zeroed reading at rest must be within the sensor's accuracy."""
        self._pause(SETTLE_S)  # let the new payload setting and the arm settle first
        if not self._control("zeroFtSensor", timeout_s=self.conf.setup_call_timeout_s):
            raise BackendError("zeroFtSensor was refused by the robot")
        if self.conf.use_raw_wrench:
            return  # ft_raw_wrench is never zeroed
        samples = self._rest_samples(REST_WINDOW_S)
        v = check_zeroed(np.mean([o.wrench_base for o in samples], axis=0))
        if v is not None:
            self._safety_stop(v)

    def _open_dry_log(self, run_dir) -> None:
        path = None
        if self.conf.dry_run_log:
            path = Path(self.conf.dry_run_log)
        elif run_dir is not None:
            path = Path(run_dir) / DRY_RUN_LOG
        else:
            path = None  # no run folder (a backend made outside a trial): the logger only
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._dry_log = path.open("w")
        self.dry_run_log_path = path

    def reset(self, seed: int | None = None) -> Observation:
        """Check the arm at rest at waypoint 1, then (the first time) take over the robot,
        zero the FT sensor and activate the gripper.

        A real arm cannot be teleported: the TCP must already be within
        ``backend.start_tolerance`` of waypoint 1 (jog it there), else BackendError. ``seed``
        has no effect on a real robot.
        """
        if self._closed:
            raise BackendError("reset() on a closed RTDE backend")
        if self._n_commands and not self._dry:
            self.stop()  # a second reset: the arm comes to rest before the checks
            self._pause(SETTLE_S)
        self._last_sample_wall = time.monotonic()
        self._check_at_rest()
        if not self._dry:
            if not self._taken_over:
                self._take_over()
            if self.conf.zero_ft_sensor:
                self._zero()
        if self._gripper is not None:
            # Only now that the arm is where it should be: activation may move the fingers.
            self._gripper.activate(self.conf.gripper_activation_timeout_s, wait=self._pause)
        self._t_period_start = None
        self._following = _following_monitor(self.conf)
        self._watchdog_pending = self._ctl_connected and self.conf.watchdog_hz > 0 \
            and not self._watchdog_armed
        return self._sample(wait_new=True)

    def _pause(self, seconds: float) -> None:
        """Wait without sending commands, kicking the watchdog if it is armed (a second
        reset must not be taken for a frozen client)."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self._keep_alive()
            time.sleep(min(0.005, left))

    # ------------------------------------------------------------------ ending

    def close(self) -> None:
        """The stop sequence, then every connection closed; each step bounded in time, and
        no call into the control interface while an earlier one hangs or the link is lost:
        its process is killed instead."""
        if self._closed:
            return
        self._closed = True
        with held():  # a Ctrl-C here used to leave ur_rtde's disconnect running: abort at exit
            self._close()

    def _close(self) -> None:
        try:
            self.stop()
        except Exception:  # noqa: BLE001 - close must go on
            log.exception("stop in close failed")
        if self._gripper is not None:
            self._gripper.close()
        t = self.conf.stop_timeout_s
        ctl = self._ctl
        if ctl is not None:
            healthy = self._ctl_connected and not self._link_lost
            if healthy and self._taken_over and ctl.healthy():
                self._quiet_control("stopScript", timeout_s=t)
            if healthy and ctl.healthy():
                self._quiet_control("disconnect", timeout_s=t)
            if healthy and ctl.healthy():
                ctl.close(t)  # it exits when asked; killed if it has not within t
            else:
                # Never connected (nothing to close), a hung call, a lost link: ur_rtde's
                # disconnect() may deadlock or crash then, and nothing more is asked of it.
                ctl.kill()
        if self.rtde_r is not None:
            _bounded(self.rtde_r.disconnect, t)
        self._calls.close()
        if self._dry_log is not None:
            self._dry_log.close()
        if self._robot_lock is not None:
            self._robot_lock.release()

    def _quiet_control(self, name: str, *args, timeout_s: float):
        """A bounded call on the control interface whose failure is only logged (the stop
        sequence goes on); None then."""
        try:
            return self._ctl.call(name, *args, timeout_s=timeout_s)
        except RobotTimeout as err:
            log.warning("%s; the controller's watchdog stops the arm", err)
        except ControlLost as err:
            log.warning("%s: %s", name, err)
        except ControlError as err:
            log.warning("%s failed: %s", name, err)
        return None

    def stop(self) -> None:
        """Bring the arm to rest now, bounded in time: ``speedStop`` where the control
        interface can take it (its process healthy: no call hung, no ``speedL`` overdue, the
        link not lost), else (or if it is refused or late) the dashboard's ``stop``, which
        ends the program; where neither gets through, the controller's watchdog stops the
        arm. Before the take-over nothing was sent, and nothing is."""
        if self._dry:
            if self._dry_log is not None and not self._dry_log.closed:
                self._dry_log.write(json.dumps({"cmd": "speedStop"}) + "\n")
            return
        if self._gripper is not None:
            self._gripper.cancel()  # a request not yet sent: the fingers hold what they hold
        if not self._taken_over or self._program_stopped:
            return  # nothing sent yet, or the program already ended by the dashboard
        sent = False
        if not self._link_lost and self._ctl.healthy():
            # Sent after the speedL commands still in flight: the child takes them in order.
            sent = bool(self._quiet_control("speedStop", self.conf.stop_deceleration,
                                            timeout_s=self.conf.stop_timeout_s))
        if not sent:
            self._dashboard_stop()

    def _dashboard_stop(self) -> None:
        """``stop`` on the dashboard port: its own socket, independent of ur_rtde's. Once it
        has timed out (the whole controller silent), a later stop (the trial's shut-down, then
        close) does not wait for it again: each took ``stop_timeout_s`` more, with Ctrl-C only
        noted, while the controller's watchdog had already stopped the arm."""
        if self._dashboard_silent:
            log.error("dashboard stop not tried again (it timed out before); the controller's "
                      "watchdog stops the arm")
            return
        try:
            answer = _dashboard_query(self.conf.host, "stop", self.conf.stop_timeout_s)
            log.warning("dashboard stop: %s", answer)
            # "Stopped", or "Failed to execute: stop" for a program already stopped: either
            # way no program runs, nothing can move the arm, no further stop is needed.
            self._program_stopped = answer.startswith(("Stopped", "Failed to execute"))
        except OSError as err:
            self._dashboard_silent = isinstance(err, TimeoutError)
            log.error("dashboard stop failed (%s); the controller's watchdog stops the arm", err)

    def info(self) -> dict:
        return {"backend": type(self).__name__, "host": self.conf.host, "ur_rtde": UR_RTDE_VERSION,
                "dry_run": self._dry, "wrench": "ft_raw_wrench" if self.conf.use_raw_wrench
                else "actual_TCP_force", "wrench_includes_gripper": self.wrench_includes_gripper,
                "gripper_is_payload": self.conf.gripper_is_payload, "safety": self.conf.safety,
                "force_cap": self.conf.force_cap, "torque_cap": self.conf.torque_cap,
                "speed_cap": self.conf.speed_cap,
                "angular_speed_cap": self.conf.angular_speed_cap,
                "tcp_speed_limit": self.conf.tcp_speed_limit,
                "tcp_angular_speed_limit": self.conf.tcp_angular_speed_limit,
                "watchdog_hz": self.conf.watchdog_hz, "dt": self.dt}

    # ------------------------------------------------------------------ reading

    def read(self) -> Observation:
        if self._obs is None:
            raise BackendError("read() before reset()")
        return self._obs

    def _sample(self, wait_new: bool = False, wait_s: float | None = None) -> Observation:
        """Read the latest RTDE sample, check it, and keep it as the current observation.

        ``wait_new`` waits (at most ``wait_s``, default the connection timeout) for a sample
        newer than the last one, so that the controller does not run twice on one sample.
        """
        r = self.rtde_r
        ctl = self._ctl if self._ctl_connected and not self._link_lost else None
        deadline = time.monotonic() + (self.conf.connection_timeout_s if wait_s is None else wait_s)
        while True:
            ts = float(r.getTimestamp())
            now = time.monotonic()
            if ts != self._last_ts:
                self._last_ts = ts
                self._last_sample_wall = now
                break
            if not wait_new or now > deadline:
                break
            # While no sample comes, a lost link is reported at once, not at the deadline.
            if not r.isConnected():
                break
            if ctl is not None:
                ctl.poll()
                if ctl.lost is not None:
                    break
            time.sleep(0.0002)
        if ctl is not None:
            # The control process's view: ur_rtde's first word of a socket error, or its
            # end (a crash). Its acknowledgements are read on the way.
            ctl.poll()
            if ctl.lost is not None:
                self._safety_stop(Violation("connection_lost", ctl.lost))
        # The receive interface's view of the link: it never reconnects by itself, so a
        # closed socket stays visible here. (The control interface's isConnected is not
        # asked: it reconnects in its own thread, and a call into it meanwhile crashed the
        # process in a test.)
        v = check_robot_state(
            connected=bool(r.isConnected()),
            seconds_since_sample=time.monotonic() - self._last_sample_wall,
            timeout_s=self.conf.connection_timeout_s,
            protective_stopped=bool(r.isProtectiveStopped()),
            emergency_stopped=bool(r.isEmergencyStopped()),
            safety_mode=int(r.getSafetyMode()),
            runtime_state=int(r.getRuntimeState()) if self._taken_over else None,
        )
        if v is not None:
            self._safety_stop(v)
        pose = np.asarray(r.getActualTCPPose(), dtype=float)
        twist = np.asarray(r.getActualTCPSpeed(), dtype=float)
        rot = rotvec_to_matrix(pose[3:])
        raw = self.conf.use_raw_wrench
        ft = np.asarray(r.getFtRawWrench() if raw else r.getActualTCPForce(), dtype=float)
        wrench_base, wrench_tool = wrenches(ft, rot, self._tcp_offset, raw=raw)
        accel_tool = np.asarray(r.getActualToolAccelerometer(), dtype=float)
        accel_base = rot @ accel_tool
        grip = self._gripper.state() if self._gripper is not None else GripperState(0.0, False, False)
        self._obs = Observation(
            t=ts, tcp_pose=pose, tcp_twist=twist, wrench_base=wrench_base,
            wrench_tool=wrench_tool, accel_base=accel_base, accel_tool=accel_tool,
            gripper=grip, q=np.asarray(r.getActualQ(), dtype=float))
        v = self.envelope.check(pose, twist, wrench_base)
        if v is None:
            v = self._frozen.check(ts, ft)  # the values as the controller sent them
        if v is None and self._n_commands and not self._dry:
            v = self._following.check(ts, twist)
        if v is not None:
            self._safety_stop(v)
        return self._obs

    # ------------------------------------------------------------------ commanding

    def command(self, tcp_velocity: np.ndarray, gripper: GripperCommand = None) -> None:
        if self._closed:
            raise BackendError("command() on a closed RTDE backend")
        if self._obs is None:
            raise BackendError("command() before reset()")
        twist = self.envelope.clamp_command(tcp_velocity, self._obs.tcp_pose[:3])
        now = time.perf_counter()
        if self._t_last_tick is not None:
            period = now - self._t_last_tick
            self._periods.append(period)
            if period > 1.5 * self.dt:
                self._overruns += 1
        self._t_last_tick = now
        if self._watchdog_pending:
            # Armed with the first command, not before: the controller stops the program as
            # soon as the inputs come slower than watchdog_hz, setup pauses included.
            self._watchdog_pending = False
            if not self._control("setWatchdog", self.conf.watchdog_hz,
                                 timeout_s=self.conf.setup_call_timeout_s):
                self._refused("setWatchdog")
            self._watchdog_armed = True
        if self._dry:
            self._log_dry(twist, gripper)
        else:
            self._speedl(twist)
        if gripper is not None and self._gripper is not None:
            self._gripper.request(gripper)
        self._n_commands += 1
        # The period runs from one command to the next, the controller's own computation
        # included: wait for the end of the period begun by the previous command, then begin
        # the next one and take its sample. (ur_rtde's initPeriod and waitPeriod are the same:
        # a steady-clock read and a sleep, in its own process; this process keeps its own.)
        if self._t_period_start is not None:
            left = self._t_period_start + self.dt - time.perf_counter()
            if left > 0:
                time.sleep(left)
        self._t_period_start = time.perf_counter()
        self._sample(wait_new=True)  # never run the controller twice on one sample

    def _speedl(self, twist: np.ndarray) -> None:
        """speedL, sent to the control process without waiting (a round trip through a
        process every 2 ms costs 0.1-4 ms on a loaded machine). What the earlier ones did is
        read first: the oldest still unacknowledged after ``backend.command_timeout_s``
        stops the arm by the dashboard and ends the trial as ``robot_timeout:speedL`` (ur_rtde
        waits up to 3 s for the script's "ready" inside it); one the robot refused takes the
        refused path (its state says why); a lost link, ``connection_lost``."""
        c = self.conf
        ctl = self._ctl
        if not self.rtde_r.isConnected():
            # A socket closed since the last sample: a speedL now would have ur_rtde
            # reconnect from inside the call. No call; the link is lost.
            self._safety_stop(Violation("connection_lost", "an RTDE interface lost its "
                                                           "connection"))
        ctl.poll()
        if ctl.lost is not None:
            self._safety_stop(Violation("connection_lost", ctl.lost))
        late = ctl.overdue()
        if late is not None:
            log.error("%s not acknowledged within %g s: stopping the arm by the dashboard",
                      late, c.command_timeout_s)
            self._safety_stop(Violation(f"robot_timeout:{late}", (
                f"{late} did not return within backend.command_timeout_s = "
                f"{c.command_timeout_s:g} s")))
        if ctl.refused is not None:
            self._refused(ctl.refused)
        try:
            ctl.send("speedL", twist.tolist(), c.acceleration, self.dt)
        except ControlLost as err:
            self._safety_stop(Violation("connection_lost", f"speedL: {err}"))
        self._following.commanded(twist)

    def _log_dry(self, twist: np.ndarray, gripper: GripperCommand) -> None:
        entry = {"t": self._obs.t, "cmd": "speedL", "xd": np.round(twist, 6).tolist(),
                 "acceleration": self.conf.acceleration, "time": self.dt}
        if gripper is not None:
            entry["gripper"] = gripper
        if self._dry_log is not None:
            self._dry_log.write(json.dumps(entry) + "\n")
        elif self._n_commands % 250 == 0 or gripper is not None:
            log.info("dry run: would send %s", entry)

    def _refused(self, what: str) -> None:
        """A command the robot refused: its state says why (a protective or emergency stop
        shows in the next samples, up to ~20 ms later); else the program has stopped."""
        for _ in range(10):
            self._sample(wait_new=True, wait_s=0.01)  # raises SafetyStop with the cause
        self._safety_stop(Violation("program_stopped", f"{what} refused by the robot"))

    def _safety_stop(self, v: Violation) -> None:
        """Stop the arm and raise SafetyStop with the reason. A lost link kills the control
        process first. Any other reason, found while a speedL is still unacknowledged, waits
        for that speedL's fate first (at most until its deadline): a speedL past its
        deadline is the cause (its hung script let the controller's watchdog stop the
        program, say), as when the loop, which waited for each speedL, found it itself."""
        ctl = self._ctl
        try:
            if v.reason == "connection_lost":
                self._link_lost = True
                if ctl is not None:
                    # First, before the stop: ends ur_rtde's reconnection with its process.
                    ctl.kill()
            elif ctl is not None and self._ctl_connected and not self._link_lost \
                    and not v.reason.startswith("robot_timeout:"):
                late = ctl.settle()
                if late is not None:
                    v = Violation(f"robot_timeout:{late}", (
                        f"{late} did not return within backend.command_timeout_s = "
                        f"{self.conf.command_timeout_s:g} s (then: {v.reason}, {v.detail})"))
        finally:  # a Ctrl-C while settling neither skips the stop nor replaces the reason
            log.error("safety stop: %s (%s)", v.reason, v.detail)
            try:
                self.stop()
            finally:
                raise SafetyStop(v.reason, v.detail)

    def run_stats(self) -> dict:
        """Measured control period (ms, p50 / p99 / max), overruns (> 1.5 periods), commands,
        the largest following errors (m/s, rad/s) of a run that moved the arm."""
        p = np.asarray(self._periods) * 1000.0
        stats = {"tick_period_target_ms": self.dt * 1000.0, "overruns": int(self._overruns),
                 "commands_sent": 0 if self._dry else int(self._n_commands),
                 "commands_logged_dry": int(self._n_commands) if self._dry else 0}
        if self._n_commands and not self._dry:
            # What the following check saw: the bounds a run of this task needs.
            stats.update({"following_error_max_mps": self._following.worst_mps,
                          "following_error_max_radps": self._following.worst_radps})
        if p.size:
            stats.update({"tick_period_p50_ms": float(np.percentile(p, 50)),
                          "tick_period_p99_ms": float(np.percentile(p, 99)),
                          "tick_period_max_ms": float(p.max())})
        return stats


def _check_new_file(key: str, value: str) -> None:
    """``value`` names a file that can be made: not a folder, not a file already there (it
    would be replaced: another run's data), under a folder this user can write."""
    if Path(str(value)).exists() and not Path(str(value)).is_dir():
        # A file, or a FIFO or device that would block or swallow the log.
        raise ParamError(key, value, "expected a new file: it exists, and the log would replace "
                         f"it (leave the key out: the run folder's {DRY_RUN_LOG})")
    why = file_problem(value)
    if why is not None:
        raise ParamError(key, value, f"expected a file that can be written ({why})")


def _following_monitor(conf: RtdeConf) -> FollowingMonitor:
    return FollowingMonitor(conf.acceleration, conf.following_error_mps, conf.following_grace_s,
                            conf.following_error_radps)


def _first_line(err: BaseException) -> str:
    text = str(err)
    return text.splitlines()[0] if text else type(err).__name__


class _RobotLock:
    """One admitsim session at a time on a robot, among the sessions of this machine: an
    exclusive ``flock`` on a file named by the robot's address, held from the backend's
    construction to its close (the kernel drops it if the process dies). The controller's
    own check (a program already playing: ``RUNTIME_BUSY``) cannot see a second session
    that starts within a tenth of a second of the first, before its upload: both passed it,
    and the second's upload stopped the first's script. Sessions on other machines are the
    controller's check's. Where ``fcntl`` is missing (Windows) nothing is locked."""

    def __init__(self, fd: int) -> None:
        self._fd: int | None = fd

    @classmethod
    def take(cls, host: str) -> "_RobotLock | None":
        try:
            import fcntl
        except ImportError:
            return None
        addresses = sorted(robot_addresses(host))
        name = re.sub(r"[^0-9A-Za-z.]+", "_", addresses[0] if addresses else host)
        path = Path(tempfile.gettempdir()) / f"admitsim-robot-{name}.lock"
        try:
            fd, writable = os.open(path, os.O_RDWR | os.O_CREAT, 0o666), True
        except PermissionError:  # another user's file: it locks as well read-only
            fd, writable = os.open(path, os.O_RDONLY), False
        except OSError as err:
            log.warning("no lock on the robot at %s (%s): only the controller's own check "
                        "keeps a second session off it", host, err)
            return None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise BackendError(f"another admitsim session on this machine drives the robot at "
                               f"{host} (process {holder}; {path}): one at a time") from None
        except OSError as err:  # a file system without locks
            os.close(fd)
            log.warning("no lock on the robot at %s (%s): only the controller's own check "
                        "keeps a second session off it", host, err)
            return None
        if writable:
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        return cls(fd)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None


def robot_addresses(host) -> frozenset:
    """The addresses a ``backend.host`` names, so that one robot under two names is seen
    (jobs whose sets meet drive one robot): an IP address in its canonical form (an
    IPv4-mapped IPv6 address as the IPv4 one), a host name as every address it resolves to.
    A name that does not resolve stays as written (the trial's preflight then refuses it)."""
    text = str(host).strip().lower()
    try:
        found = [ipaddress.ip_address(text)]
    except ValueError:
        try:
            info = socket.getaddrinfo(text, None, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError):
            return frozenset([text])
        found = [ipaddress.ip_address(a[4][0].split("%", 1)[0]) for a in info]
    return frozenset(str(getattr(ip, "ipv4_mapped", None) or ip) for ip in found) \
        or frozenset([text])


class _GripperPoller:
    """Owns the Robotiq socket in a background thread: polls POS, PRE and OBJ at about 50 Hz
    and sends queued open/close requests, so that the 2 ms control tick never waits on it.
    Every request on the socket is bounded (``timeout_s``); until :meth:`activate` it only
    reads."""

    #: The longest :meth:`cancel` (on the stop path) waits for an open or close being written.
    CANCEL_WAIT_S = 0.05

    def __init__(self, host: str, port: int, *, dry: bool, speed: int, force: int,
                 timeout_s: float = 1.0) -> None:
        self._g = RobotiqGripper(host, port, timeout_s=timeout_s).connect()
        self._dry = dry
        self.speed, self.force = speed, force
        self._activated = threading.Event()
        self._lock = threading.Lock()
        # Held while an open or close is written to the socket (microseconds), so that
        # cancel() can know that none is; cancel() moves the generation on, and a request
        # taken before it is then not written.
        self._send_lock = threading.Lock()
        self._generation = 0
        self._pending: str | None = None
        self._last_cmd: str | None = None
        self._requested: int | None = None  # the POS last asked for
        self._error: str | None = None
        self._activation_timeout_s = 10.0  # activate() sets the caller's deadline
        self._state = self._poll_once()
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True, name="robotiq-poller")
        self._th.start()

    def _poll_once(self) -> GripperState:
        pos = self._g.position()
        obj = self._g.object_status()
        if self._requested is not None and self._g.get("PRE") != self._requested:
            obj = ObjectStatus.MOVING  # OBJ still describes the previous motion (manual)
        closing = self._last_cmd == "close"
        closed = closing and obj in (ObjectStatus.DETECTED_CLOSING, ObjectStatus.AT_POSITION)
        detected = obj in (ObjectStatus.DETECTED_OPENING, ObjectStatus.DETECTED_CLOSING)
        return GripperState(opening_m(pos), bool(closed), bool(detected))

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            try:
                with self._lock:
                    cmd, self._pending = self._pending, None
                    generation = self._generation

                def still(taken=generation) -> bool:  # not cancelled since it was taken
                    return self._generation == taken

                if cmd == "activate":
                    self._g.activate(self._activation_timeout_s)  # the fingers may move
                    self._activated.set()
                elif cmd is not None:
                    target = 255 if cmd == "close" else 0
                    if self._dry:
                        with self._send_lock:
                            sent = still()
                        if sent:
                            log.info("dry run: would %s the gripper", cmd)
                    else:
                        sent = self._g.move(target, self.speed, self.force,
                                            lock=self._send_lock, still=still)
                    if sent:
                        self._requested = None if self._dry else target
                        self._last_cmd = cmd
                state = self._poll_once()
                with self._lock:
                    self._state = state
            except Exception as err:  # noqa: BLE001 - the trial must hear of any of them
                if not self._stop.is_set():
                    self._error = str(err) if isinstance(err, GripperError) \
                        else f"{type(err).__name__}: {err}"
                return

    def cancel(self) -> None:
        """Forget an open or close not yet sent (a stop: a payload held stays held), also one
        the poller has taken and not yet written: once this returns, no open or close asked
        for before it reaches the gripper. An activation in progress goes on. Waits for a
        line being written (microseconds), at most ``CANCEL_WAIT_S``: past that, a write
        stuck in a full socket buffer began before the stop."""
        got = self._send_lock.acquire(timeout=self.CANCEL_WAIT_S)
        try:
            with self._lock:
                if self._pending != "activate":
                    self._pending = None
                self._generation += 1
        finally:
            if got:
                self._send_lock.release()

    def activate(self, timeout_s: float = 10.0, wait=time.sleep) -> None:
        """Activate the gripper (its socket is the poller thread's) and wait until it is."""
        if self._dry or self._activated.is_set():
            return
        with self._lock:
            self._activation_timeout_s = float(timeout_s)  # the URCap's own wait, the same
            self._pending = "activate"
        deadline = time.monotonic() + timeout_s
        while not self._activated.is_set():
            if self._error is not None:
                raise BackendError(f"gripper: {self._error}")
            if time.monotonic() > deadline:
                raise BackendError(f"gripper not activated within {timeout_s:g} s")
            wait(0.02)

    def request(self, cmd: str) -> None:
        if cmd not in ("open", "close"):
            raise ValueError(f"gripper must be 'open', 'close' or None, got {cmd!r}")
        with self._lock:
            self._pending = cmd

    def state(self) -> GripperState:
        if self._error is not None:
            raise BackendError(f"gripper: {self._error}")
        with self._lock:
            return self._state

    def close(self) -> None:
        self._stop.set()
        self._th.join(timeout=1.0)
        self._g.close()  # shuts the socket down: a poll still waiting on it ends at once
        self._th.join(timeout=1.0)


def from_trial_conf(conf: "TrialConf", run_dir: Path | str | None = None) -> RtdeBackend:
    """The factory of :data:`admitsim.backends.BACKENDS` (``backend=rtde``): the arm a
    validated config describes; ``run_dir`` is the trial's run folder (the dry-run log)."""
    if not isinstance(conf.backend, RtdeConf):
        raise BackendError(f"backend=rtde needs an RtdeConf, got {type(conf.backend).__name__}")
    check_params(conf.backend, "backend.")  # the declarations, then every cross-field rule,
    conf.backend.check(conf)  # again (see RtdeBackend.__init__)
    return RtdeBackend(conf.backend, task_start=np.asarray(conf.task.waypoints[0], dtype=float),
                       run_dir=run_dir)
