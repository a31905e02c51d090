"""A real UR5e (or the virtual UR) over RTDE, with ``ur_rtde`` as the client.

``ur_rtde`` is pinned (:data:`UR_RTDE_VERSION`, the ``rtde`` extra of pyproject.toml); the
virtual UR's contract test fails if another version is installed.

Reads, once per control period (after ``waitPeriod``):

* ``getActualTCPPose`` / ``getActualTCPSpeed``: base frame, UR rotation vectors.
* the wrench: ``getActualTCPForce`` (base frame, the set payload's weight removed, zeroed by
  ``zeroFtSensor``) or, with ``backend.use_raw_wrench``, ``getFtRawWrench`` (no payload
  compensation, no zeroing; in the tool flange frame, :data:`RAW_WRENCH_FRAME`, rotated to the
  base here). UR's sign is this project's: a mass hanging still reads ``f_z = -m g``.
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

Commands: ``speedL(twist, acceleration, dt)`` once per period, timed by ``initPeriod`` /
``waitPeriod`` inside :meth:`RtdeBackend.command`; the measured period and the overruns are in
:meth:`RtdeBackend.run_stats` (merged into ``metrics.json``). Every twist first passes the
safety envelope (:mod:`admitsim.safety`); every sample is checked against it and against the
robot's state; a violation stops the arm (``speedStop``) and raises
:class:`~admitsim.backends.base.SafetyStop` with its reason. The controller's RTDE watchdog
(``setWatchdog``) stops the program if the commands stop coming (a crashed or frozen client).
``stop()`` and ``close()`` always send ``speedStop`` (bounded in time: on a dead link the
watchdog has already stopped the arm).

A dry run (``backend.dry_run``) connects only the receive interface (no control script is
uploaded, so nothing can move), reads and checks every sample, and logs each command it would
have sent to ``dry_run_commands.jsonl`` in the run folder (or to the logger).
"""

from __future__ import annotations

import json
import logging
import socket
import threading
import time
from pathlib import Path

import numpy as np

from admitsim.backends.base import (
    Backend,
    BackendError,
    GripperCommand,
    GripperState,
    Observation,
    SafetyStop,
)
from admitsim.config import RtdeConf, TrialConf
from admitsim.frames import G, rotvec_to_matrix
from admitsim.robotiq import GripperError, ObjectStatus, RobotiqGripper, opening_m
from admitsim.safety import EnvelopeParams, SafetyEnvelope, Violation, check_robot_state

__all__ = ["RAW_WRENCH_FRAME", "UR_RTDE_VERSION", "RtdeBackend", "from_trial_conf"]

log = logging.getLogger("admitsim.rtde")

#: The pinned client version (pyproject.toml, extra ``rtde``).
UR_RTDE_VERSION = "1.6.5"
#: m/s², largest distance of the accelerometer at rest (base frame) from +g accepted at reset.
#: The UR5e's accelerometer scatters by ~0.05 m/s²; a 6 degree frame error gives 1 m/s².
ACCEL_REST_TOLERANCE = 1.0
#: Frame in which the controller reports ``ft_raw_wrench``.
RAW_WRENCH_FRAME = "tool"
#: RTDE outputs the backend reads (a short recipe keeps the 500 Hz stream small).
RECEIVE_VARIABLES = [
    "timestamp", "actual_q", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
    "ft_raw_wrench", "actual_tool_accelerometer", "robot_mode", "safety_mode",
    "safety_status_bits", "runtime_state", "robot_status_bits",
]
PORT_RTDE, PORT_DASHBOARD = 30004, 29999


def _dashboard_query(host: str, line: str, timeout_s: float) -> str:
    """One dashboard command with a hard timeout (ur_rtde's own connect can hang for minutes
    on an unreachable address)."""
    with socket.create_connection((host, PORT_DASHBOARD), timeout=timeout_s) as s:
        f = s.makefile("rb")
        f.readline()  # "Connected: Universal Robots Dashboard Server"
        s.sendall((line + "\n").encode())
        return f.readline().decode(errors="replace").strip()


def preflight(host: str, timeout_s: float) -> None:
    """Fail fast, with one line, if the robot is unreachable or not in remote control."""
    for port in (PORT_DASHBOARD, PORT_RTDE):
        try:
            socket.create_connection((host, port), timeout=timeout_s).close()
        except OSError as err:
            raise BackendError(
                f"robot at {host} unreachable on port {port} within {timeout_s:g} s "
                f"({err.strerror or type(err).__name__}): check the cable, the IP and that "
                f"the controller is on") from None
    try:
        remote = _dashboard_query(host, "is in remote control", timeout_s)
    except OSError as err:
        raise BackendError(f"dashboard server at {host}:29999 did not answer: {err}") from None
    if remote.lower() == "false":
        raise BackendError(f"robot at {host} is not in remote control: switch the pendant to "
                           "Remote Control (Settings > System > Remote Control)")


class RtdeBackend(Backend):
    """A UR e-Series arm over RTDE (see the module docstring).

    Parameters
    ----------
    conf : RtdeConf
    task_start : (3,) array
        Waypoint 1, base frame, m: at reset the TCP must be within ``backend.start_tolerance``.
    """

    def __init__(self, conf: RtdeConf, task_start: np.ndarray | None = None,
                 run_dir: Path | str | None = None) -> None:
        import rtde_receive  # imported here: the rest of admitsim must not need ur_rtde

        self.conf = conf
        self.dt = float(conf.control_period_s)
        self.gripper_mass_kg = float(conf.gripper_mass)
        # A dry run sets no payload and zeroes nothing: its reading holds the gripper.
        self.wrench_includes_gripper = bool(
            conf.dry_run or conf.use_raw_wrench
            or (not conf.gripper_is_payload and not conf.zero_ft_sensor))
        self._start = None if task_start is None else np.asarray(task_start, dtype=float)
        self._dry = bool(conf.dry_run)
        self.envelope = SafetyEnvelope(
            EnvelopeParams(speed_cap=conf.speed_cap, angular_speed_cap=conf.angular_speed_cap,
                           tcp_speed_limit=conf.tcp_speed_limit, force_cap=conf.force_cap,
                           workspace_min=tuple(conf.workspace_min),
                           workspace_max=tuple(conf.workspace_max)),
            enabled=conf.safety)
        self._closed = False
        self._stopped_link = False  # the receive stream went stale (connection_lost)
        self._hung: threading.Thread | None = None  # a control call that has not returned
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
        self._dry_log = None
        self._gripper: _GripperPoller | None = None
        self.rtde_c = None
        self.rtde_r = None

        preflight(conf.host, conf.connect_timeout_s)
        try:
            self.rtde_r = rtde_receive.RTDEReceiveInterface(
                conf.host, 1.0 / self.dt, RECEIVE_VARIABLES)
            if not self._dry:
                import rtde_control

                self.rtde_c = rtde_control.RTDEControlInterface(conf.host, 1.0 / self.dt)
                if not self.rtde_c.isProgramRunning():
                    raise BackendError("the ur_rtde control script did not start on the robot")
                payload = conf.gripper_mass if conf.gripper_is_payload else 0.0
                if not self.rtde_c.setPayload(payload, list(conf.gripper_cog)):
                    raise BackendError(f"setPayload({payload} kg) was refused by the robot")
            else:
                self._open_dry_log(run_dir)
            if conf.gripper:
                self._gripper = _GripperPoller(conf.host, conf.gripper_port, dry=self._dry,
                                               speed=conf.gripper_speed, force=conf.gripper_force)
        except BackendError:
            self.close()
            raise
        except RuntimeError as err:
            self.close()
            raise BackendError(f"ur_rtde: {str(err).splitlines()[0] if str(err) else err}") from None
        except GripperError as err:
            self.close()
            raise BackendError(str(err)) from None

    # ------------------------------------------------------------------ lifecycle

    def _open_dry_log(self, run_dir) -> None:
        path = None
        if self.conf.dry_run_log:
            path = Path(self.conf.dry_run_log)
        elif run_dir is not None:
            path = Path(run_dir) / "dry_run_commands.jsonl"
        else:
            try:
                from hydra.core.hydra_config import HydraConfig

                path = Path(HydraConfig.get().runtime.output_dir) / "dry_run_commands.jsonl"
            except Exception:  # noqa: BLE001 - outside a Hydra app: the logger only
                path = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._dry_log = path.open("w")
        self.dry_run_log_path = path

    def reset(self, seed: int | None = None) -> Observation:
        """Take the first sample, zero the FT sensor, check the TCP is at waypoint 1.

        A real arm cannot be teleported: the TCP must already be within
        ``backend.start_tolerance`` of waypoint 1 (jog it there), else BackendError. ``seed``
        has no effect on a real robot.
        """
        if self._closed:
            raise BackendError("reset() on a closed RTDE backend")
        self._last_sample_wall = time.monotonic()
        obs = self._sample(wait_new=True)
        if self.rtde_c is not None and self.conf.zero_ft_sensor:
            self._pause(0.15)  # let the new payload setting and the arm settle first
            if not self.rtde_c.zeroFtSensor():
                raise BackendError("zeroFtSensor was refused by the robot")
            obs = self._sample(wait_new=True)
        # The arm is still: the tool accelerometer, rotated into the base frame with the TCP's
        # rotation, must read +g up. Anything else means the frames do not hold (a TCP offset
        # with a rotation, a robot mounted other than upright) and Eq. 12-13 would be wrong.
        err = np.asarray(obs.accel_base) - np.array([0.0, 0.0, G])
        if float(np.linalg.norm(err)) > ACCEL_REST_TOLERANCE:
            raise BackendError(
                f"accelerometer at rest reads {np.round(obs.accel_base, 2).tolist()} m/s² in the "
                f"base frame, expected [0, 0, {G:.2f}]: the TCP offset must have no rotation and "
                "the robot must stand upright")
        if self._start is not None:
            d = float(np.linalg.norm(obs.tcp_pose[:3] - self._start))
            if d > self.conf.start_tolerance:
                raise BackendError(
                    f"TCP is {d * 1000:.0f} mm from waypoint 1 {self._start.tolist()} "
                    f"(> backend.start_tolerance = {self.conf.start_tolerance * 1000:.0f} mm): "
                    "jog the arm there first")
        if self._gripper is not None:
            # Only now that the arm is where it should be: activation may move the fingers.
            self._gripper.activate(wait=self._pause)
        self._t_period_start = None
        self._watchdog_pending = self.rtde_c is not None and self.conf.watchdog_hz > 0
        return obs

    def _pause(self, seconds: float) -> None:
        """Wait without sending commands, kicking the watchdog if it is armed (a second
        reset must not be taken for a frozen client)."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            if self._watchdog_armed and self.rtde_c is not None:
                self.rtde_c.kickWatchdog()
            time.sleep(min(0.01, left))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.stop()
        except Exception:  # noqa: BLE001 - close must go on
            pass
        if self._gripper is not None:
            self._gripper.close()
        # Even on a lost link: the receive stream may be stale while the control socket still
        # works. Each stop call is bounded in time, and none is made while an earlier one
        # hangs (the interface is not thread-safe): a dead link costs seconds, not minutes.
        if self.rtde_c is not None:
            self._control_call(self.rtde_c.stopScript, 2.0, "stopScript")
            self._control_call(self.rtde_c.disconnect, 3.0, "disconnect")
        if self.rtde_r is not None:
            _bounded(self.rtde_r.disconnect, 3.0)
        if self._dry_log is not None:
            self._dry_log.close()

    def info(self) -> dict:
        return {"backend": type(self).__name__, "host": self.conf.host, "ur_rtde": UR_RTDE_VERSION,
                "dry_run": self._dry, "wrench": "ft_raw_wrench" if self.conf.use_raw_wrench
                else "actual_TCP_force", "wrench_includes_gripper": self.wrench_includes_gripper,
                "gripper_is_payload": self.conf.gripper_is_payload, "safety": self.conf.safety,
                "force_cap": self.conf.force_cap, "speed_cap": self.conf.speed_cap,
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
            time.sleep(0.0002)
        v = check_robot_state(
            connected=bool(r.isConnected()),
            seconds_since_sample=time.monotonic() - self._last_sample_wall,
            timeout_s=self.conf.connection_timeout_s,
            protective_stopped=bool(r.isProtectiveStopped()),
            emergency_stopped=bool(r.isEmergencyStopped()),
            safety_mode=int(r.getSafetyMode()),
            runtime_state=None if self._dry else int(r.getRuntimeState()),
        )
        if v is not None:
            self._safety_stop(v)
        pose = np.asarray(r.getActualTCPPose(), dtype=float)
        twist = np.asarray(r.getActualTCPSpeed(), dtype=float)
        rot = rotvec_to_matrix(pose[3:])
        if self.conf.use_raw_wrench:
            raw = np.asarray(r.getFtRawWrench(), dtype=float)
            if RAW_WRENCH_FRAME == "tool":
                wrench_tool = raw
                wrench_base = np.concatenate([rot @ raw[:3], rot @ raw[3:]])
            else:
                wrench_base = raw
                wrench_tool = np.concatenate([rot.T @ raw[:3], rot.T @ raw[3:]])
        else:
            wrench_base = np.asarray(r.getActualTCPForce(), dtype=float)
            wrench_tool = np.concatenate([rot.T @ wrench_base[:3], rot.T @ wrench_base[3:]])
        accel_tool = np.asarray(r.getActualToolAccelerometer(), dtype=float)
        accel_base = rot @ accel_tool
        grip = self._gripper.state() if self._gripper is not None else GripperState(0.0, False, False)
        self._obs = Observation(
            t=ts, tcp_pose=pose, tcp_twist=twist, wrench_base=wrench_base,
            wrench_tool=wrench_tool, accel_base=accel_base, accel_tool=accel_tool,
            gripper=grip, q=np.asarray(r.getActualQ(), dtype=float))
        v = self.envelope.check(pose, twist, wrench_base)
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
            if not self.rtde_c.setWatchdog(self.conf.watchdog_hz):
                self._refused("setWatchdog")
            self._watchdog_armed = True
        if self._dry:
            self._log_dry(twist, gripper)
        elif not self.rtde_c.speedL(twist.tolist(), self.conf.acceleration, self.dt):
            self._refused("speedL")
        if gripper is not None and self._gripper is not None:
            self._gripper.request(gripper)
        self._n_commands += 1
        # The period runs from one command to the next, the controller's own computation
        # included: wait for the end of the period begun by the previous command, then begin
        # the next one (initPeriod) and take its sample.
        if self._dry:
            if self._t_period_start is not None:
                time.sleep(max(0.0, self._t_period_start + self.dt - time.perf_counter()))
            self._t_period_start = time.perf_counter()
        else:
            if self._t_period_start is not None:
                self.rtde_c.waitPeriod(self._t_period_start)
            self._t_period_start = self.rtde_c.initPeriod()
        self._sample(wait_new=True)  # never run the controller twice on one sample

    def _log_dry(self, twist: np.ndarray, gripper: GripperCommand) -> None:
        entry = {"t": self._obs.t, "cmd": "speedL", "xd": np.round(twist, 6).tolist(),
                 "acceleration": self.conf.acceleration, "time": self.dt}
        if gripper is not None:
            entry["gripper"] = gripper
        if self._dry_log is not None:
            self._dry_log.write(json.dumps(entry) + "\n")
        elif self._n_commands % 250 == 0 or gripper is not None:
            log.info("dry run: would send %s", entry)

    def stop(self) -> None:
        """``speedStop`` now, bounded in time. Sent on a lost link too: the receive stream can
        be stale while commands still get through; if they do not, the call times out and the
        controller's watchdog stops the arm."""
        if self._dry:
            if self._dry_log is not None and not self._dry_log.closed:
                self._dry_log.write(json.dumps({"cmd": "speedStop"}) + "\n")
            return
        if self.rtde_c is None:
            return
        self._control_call(lambda: self.rtde_c.speedStop(self.conf.stop_deceleration), 1.0,
                           "speedStop")

    def _control_call(self, fn, timeout_s: float, what: str):
        """``fn()`` on the control interface, bounded in time; skipped while an earlier call
        still hangs in it. Returns its result, or None."""
        if self._hung is not None and self._hung.is_alive():
            log.warning("%s not sent: an earlier call to the robot has not returned (the "
                        "controller's watchdog stops the arm)", what)
            return None
        out, th = _bounded(fn, timeout_s, return_thread=True)
        if th.is_alive():
            self._hung = th
            log.warning("%s did not return within %g s%s; the controller's watchdog stops the "
                        "arm", what, timeout_s, " (link lost)" if self._stopped_link else "")
        return out

    def _refused(self, what: str) -> None:
        """A command the robot refused: its state says why (a protective or emergency stop
        shows in the next samples, up to ~20 ms later); else the program has stopped."""
        for _ in range(10):
            self._sample(wait_new=True, wait_s=0.01)  # raises SafetyStop with the cause
        self._safety_stop(Violation("program_stopped", f"{what} refused by the robot"))

    def _safety_stop(self, v: Violation) -> None:
        if v.reason == "connection_lost":
            self._stopped_link = True
        log.error("safety stop: %s (%s)", v.reason, v.detail)
        try:
            self.stop()
        finally:
            raise SafetyStop(v.reason, v.detail)

    def run_stats(self) -> dict:
        """Measured control period (ms, p50 / p99 / max), overruns (> 1.5 periods), commands."""
        p = np.asarray(self._periods) * 1000.0
        stats = {"tick_period_target_ms": self.dt * 1000.0, "overruns": int(self._overruns),
                 "commands_sent": 0 if self._dry else int(self._n_commands),
                 "commands_logged_dry": int(self._n_commands) if self._dry else 0}
        if p.size:
            stats.update({"tick_period_p50_ms": float(np.percentile(p, 50)),
                          "tick_period_p99_ms": float(np.percentile(p, 99)),
                          "tick_period_max_ms": float(p.max())})
        return stats


def _bounded(fn, timeout_s: float, return_thread: bool = False):
    """Call ``fn`` in a helper thread and wait at most ``timeout_s``; None if it did not return
    or raised (ur_rtde releases the GIL in its calls, so a stuck call blocks only its thread).
    With ``return_thread``, ``(result, thread)``: a live thread is a call still hanging."""
    out: list = []

    def run() -> None:
        try:
            out.append(fn())
        except Exception as err:  # noqa: BLE001
            out.append(err)

    th = threading.Thread(target=run, daemon=True, name="rtde-bounded")
    th.start()
    th.join(timeout_s)
    result = None if not out or isinstance(out[0], Exception) else out[0]
    return (result, th) if return_thread else result


class _GripperPoller:
    """Owns the Robotiq socket in a background thread: polls POS and OBJ at about 50 Hz and
    sends queued open/close requests, so that the 2 ms control tick never waits on it."""

    def __init__(self, host: str, port: int, *, dry: bool, speed: int, force: int) -> None:
        self._g = RobotiqGripper(host, port).connect()
        self._dry = dry
        self.speed, self.force = speed, force
        self._activated = threading.Event()
        self._lock = threading.Lock()
        self._pending: str | None = None
        self._last_cmd: str | None = None
        self._state = self._poll_once()
        self._error: str | None = None
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True, name="robotiq-poller")
        self._th.start()

    def _poll_once(self) -> GripperState:
        pos = self._g.position()
        obj = self._g.object_status()
        closing = self._last_cmd == "close"
        closed = closing and obj in (ObjectStatus.DETECTED_CLOSING, ObjectStatus.AT_POSITION)
        detected = obj in (ObjectStatus.DETECTED_OPENING, ObjectStatus.DETECTED_CLOSING)
        return GripperState(opening_m(pos), bool(closed), bool(detected))

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            try:
                with self._lock:
                    cmd, self._pending = self._pending, None
                if cmd == "activate":
                    self._g.activate()  # the fingers may move to calibrate
                    self._activated.set()
                elif cmd is not None:
                    if self._dry:
                        log.info("dry run: would %s the gripper", cmd)
                    else:
                        self._g.move(255 if cmd == "close" else 0, self.speed, self.force)
                    self._last_cmd = cmd
                state = self._poll_once()
                with self._lock:
                    self._state = state
            except Exception as err:  # noqa: BLE001 - the trial must hear of any of them
                if not self._stop.is_set():
                    self._error = str(err) if isinstance(err, GripperError) \
                        else f"{type(err).__name__}: {err}"
                return

    def activate(self, timeout_s: float = 10.0, wait=time.sleep) -> None:
        """Activate the gripper (its socket is the poller thread's) and wait until it is."""
        if self._dry or self._activated.is_set():
            return
        with self._lock:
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


def from_trial_conf(conf: TrialConf) -> RtdeBackend:
    """The factory of :data:`admitsim.backends.BACKENDS` (``backend=rtde``)."""
    if not isinstance(conf.backend, RtdeConf):
        raise BackendError(f"backend=rtde needs an RtdeConf, got {type(conf.backend).__name__}")
    return RtdeBackend(conf.backend, task_start=np.asarray(conf.task.waypoints[0], dtype=float))
