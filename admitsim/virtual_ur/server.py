"""The virtual UR controller: UR's network interfaces on a loopback address, a backend as its arm.

What it serves (all on one loopback address, the real controller's fixed ports, because
``ur_rtde`` connects to fixed ports; run several at once on 127.0.0.2, 127.0.0.3, ...):

* **RTDE** (30004): protocol v2 (:mod:`admitsim.virtual_ur.rtde_protocol`): version, output and
  input recipes, start/pause, data packages at the control rate to every started client.
* **Dashboard** (29999): the text commands ``ur_rtde`` sends (``PolyscopeVersion``,
  ``get serial number``, ``is in remote control``, ``robotmode``, ``safetystatus``,
  ``programState``, ``power on``, ``brake release``, ``stop``, ``play`` ...), plus the
  ``virtual ...`` commands of this stand-in (faults, status, reset; see :meth:`_virtual`).
* **Script** (30003): receives the control script ``RTDEControlInterface`` uploads, keeps it
  (its SHA-256 is the version contract) and "runs" it: :class:`ControlScript` emulates the
  script's register protocol, not URScript.
* **Gripper** (63352): the Robotiq URCap's ``SET``/``GET`` text protocol.

Its arm is any :class:`admitsim.backends.base.Backend` (the PyBullet UR5e scene in practice),
stepped once per control period in real time. ``speedL`` becomes ``backend.command``; the
observation becomes RTDE outputs with the controller's conventions:

* ``actual_TCP_force``: the backend's base-frame wrench with the gripper in it, minus the weight
  of the payload set by ``set_payload`` (gravity only: the real controller also removes the
  set payload's weight and nothing else that is distal), minus the offset taken by
  ``zero_ftsensor``.
* ``ft_raw_wrench``: the same wrench with no payload compensation and no zeroing, in the tool
  flange frame (:data:`admitsim.backends.rtde_backend.RAW_WRENCH_FRAME`).
* ``actual_tool_accelerometer``: the backend's ``accel_base`` rotated into the flange frame
  (+9.81 m/s² along the up direction at rest).
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import socket
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from admitsim.backends.base import Backend, Observation
from admitsim.frames import GRAVITY_BASE, rotvec_to_matrix
from admitsim.virtual_ur import rtde_protocol as rp

__all__ = ["PORTS", "ControlScript", "VirtualUR", "check_loopback"]

log = logging.getLogger("admitsim.virtual_ur")

#: The controller's fixed ports (ur_rtde cannot be pointed elsewhere).
PORTS = {"rtde": 30004, "dashboard": 29999, "script": 30003, "gripper": 63352}

CONTROLLER_VERSION = (5, 15, 0, 0)  # e-Series: ur_rtde then defaults to 500 Hz
POLYSCOPE_VERSION = "URSoftware 5.15.0.0 (virtual_ur)"
SERIAL_NUMBER = "20235500000"

# RTDE guide: runtime_state, robot_mode, safety_mode, bit numbers of the status words.
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
_SAFETY_NAMES = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}
_ROBOT_MODE_NAMES = {3: "POWER_OFF", 5: "IDLE", 7: "RUNNING"}
BIT_POWER_ON, BIT_PROGRAM_RUNNING = 0, 1
BIT_NORMAL, BIT_PROTECTIVE, BIT_ROBOT_ESTOP, BIT_ESTOP = 0, 2, 6, 7

# ur_rtde's control script: its register answers (output_int_register_0).
RDY_FOR_CMD, DONE_WITH_CMD = 1, 2
#: Command numbers of the pinned script (see ``process_cmd`` in rtde_control.script).
CMD = {"NO_CMD": 0, "MOVEJ": 1, "MOVEL": 3, "ZERO_FT": 8, "SPEEDJ": 9, "SPEEDL": 10,
       "SERVOJ": 11, "SPEED_STOP": 15, "SERVO_STOP": 16, "SET_PAYLOAD": 17,
       "PROTECTIVE_STOP": 31, "STOPL": 33, "STOPJ": 34, "SET_WATCHDOG": 35, "STOP_SCRIPT": 255}
_CMD_NAMES = {v: k.lower() for k, v in CMD.items()}
#: Commands after which the arm is meant to stand still.
STOP_COMMANDS = {"speed_stop", "stopl", "stopj", "servo_stop", "stop_script"}
#: Realtime commands of the pinned script (taken from the uploaded script when it has them).
DEFAULT_REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
_REALTIME_LINE = re.compile(r"^\s*if (cmd == \d+(?: or cmd == \d+)+):", re.M)

ROBOTIQ_STROKE_M = 0.140  # Robotiq 2F-140


def check_loopback(host: str) -> str:
    """Refuse anything but a loopback IPv4 address: the stand-in must never face a network."""
    try:
        addr = socket.inet_aton(host)
    except OSError:
        raise ValueError(f"virtual UR: host must be a loopback IPv4 address, got {host!r}") from None
    if addr[0] != 127:
        raise ValueError(f"virtual UR: host must be in 127.0.0.0/8, got {host!r}")
    return host


@dataclass
class Fault:
    """A fault to inject ``delay_s`` after the next control script starts (or now)."""

    kind: str  # protective_stop | estop | drop_connection | force_spike
    delay_s: float = 0.0
    magnitude: float = 0.0  # force_spike: N along base +z
    duration_s: float = 0.0  # force_spike / drop_connection


FAULT_KINDS = ("protective_stop", "estop", "drop_connection", "force_spike")


def parse_fault(text: str) -> Fault:
    """``KIND[@DELAY][:MAGNITUDE[:DURATION]]``, e.g. ``protective_stop@4``, ``force_spike@5:90:0.3``,
    ``drop_connection@4::2``."""
    head, _, rest = text.partition(":")
    kind, _, delay = head.partition("@")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault {kind!r} (expected one of {', '.join(FAULT_KINDS)})")
    mag, _, dur = rest.partition(":")
    defaults = {"force_spike": (100.0, 0.3), "drop_connection": (0.0, 2.0)}.get(kind, (0.0, 0.0))
    return Fault(kind, float(delay or 0.0), float(mag or defaults[0]), float(dur or defaults[1]))


class ControlScript:
    """The register protocol of ur_rtde's control script, one controller cycle per :meth:`step`.

    The script's main loop (``rtde_control()`` in the pinned rtde_control.script): read the
    command from ``input_int_register_0``; a realtime command (speedL, servoJ, ...) is processed
    and answered "ready" (1) at once; any other command is processed once and answered "done"
    (2) until the client writes 0, which is answered "ready" again; 255 ends the script.
    """

    def __init__(self, script: str) -> None:
        self.text = script
        self.sha256 = hashlib.sha256(script.encode()).hexdigest()
        m = _REALTIME_LINE.search(script)
        self.realtime = ({int(n) for n in re.findall(r"\d+", m.group(1))} if m
                         else set(DEFAULT_REALTIME))
        self.executing = False
        self.running = True


@dataclass
class _Conn:
    sock: socket.socket
    kind: str
    lock: threading.Lock = field(default_factory=threading.Lock)
    outputs: list = field(default_factory=list)  # output recipes (rp.Recipe)
    inputs: dict = field(default_factory=dict)  # id -> input recipe
    started: bool = False
    next_send: dict = field(default_factory=dict)  # recipe id -> controller time of next send

    def send(self, data: bytes) -> None:
        with self.lock:
            self.sock.sendall(data)


class VirtualUR:
    """A loopback stand-in for a UR e-Series controller whose arm is ``backend``.

    Parameters
    ----------
    backend : Backend
        The arm (reset here with ``seed``). Owned: closed by :meth:`close`.
    host : str
        Loopback address to bind (``127.0.0.1`` by default; any ``127.x.y.z`` works).
    remote_control : bool
        Answer ``is in remote control`` with true (False rehearses a pendant in local mode).
    faults : list of Fault
        Faults armed for the next control script.
    log_dir : path, optional
        Where to write the uploaded scripts (``script_<sha>.urscript``).
    realtime : bool
        Step the arm at the wall-clock control rate (False: as fast as possible; tests only).
    """

    def __init__(self, backend: Backend, host: str = "127.0.0.1", *, seed: int | None = 0,
                 remote_control: bool = True, faults: list[Fault] | None = None,
                 log_dir: Path | str | None = None, realtime: bool = True,
                 ) -> None:
        self.host = check_loopback(host)
        self.backend = backend
        self.dt = float(backend.dt)
        self.seed = seed
        self.remote_control = remote_control
        self.realtime = realtime
        self.log_dir = Path(log_dir) if log_dir else None
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._listeners: dict[str, socket.socket] = {}
        self._conns: list[_Conn] = []
        self._armed: list[Fault] = list(faults or [])
        self._scheduled: list[tuple[float, Fault]] = []
        self.tick_overruns = 0
        self._reset_state()

    # ------------------------------------------------------------------ state

    def _reset_state(self) -> None:
        self.obs: Observation = self.backend.reset(self.seed)
        self.t = 0.0  # controller time, s
        self.ticks = 0
        self.in_regs: dict[str, float | int] = {"input_int_register_0": 0}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.runtime_state = RUNTIME_STOPPED
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.script: ControlScript | None = None
        self.scripts: list[str] = []  # SHA-256 of every script received
        self.speed_target = np.zeros(6)
        self.speed_acc = 1.0
        self.speeding = False
        self.v_cmd = np.zeros(6)  # twist sent to the arm (after the acceleration ramp)
        self.decel = 10.0
        self.payload_mass = 0.0
        self.payload_cog = np.zeros(3)
        self.ft_offset = np.zeros(6)
        self._recent_force: deque = deque(maxlen=50)
        self.watchdog_hz = 0.0
        self.last_register_input = time.monotonic()
        self.spike_until = -1.0
        self.spike = np.zeros(6)
        self.link_down_until = -1.0
        self.gripper_cmd: str | None = None
        self.gripper_target = 0  # Robotiq 0..255
        self.gripper_active = False
        self._last_opening = self.obs.gripper.opening_m
        self._gripper_moving = False
        self.last_command_received: str | None = None
        self.last_command_executed: str | None = None
        self.speedl_count = 0
        self.motion_commands_received = 0
        self.events: deque = deque(maxlen=2000)  # (t, what, detail)

    def _event(self, what: str, detail: str = "") -> None:
        self.events.append((round(self.t, 4), what, detail))
        log.info("t=%.3f %s %s", self.t, what, detail)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Bind every port (raises OSError if one is taken) and start the controller."""
        try:
            for name, port in PORTS.items():
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((self.host, port))
                s.listen(8)
                self._listeners[name] = s
        except OSError:
            self._close_listeners()
            raise
        for name, s in self._listeners.items():
            self._spawn(self._accept_loop, name, s)
        self._spawn(self._control_loop)

    def _spawn(self, fn, *args) -> None:
        th = threading.Thread(target=fn, args=args, daemon=True,
                              name=f"vur-{fn.__name__}-{args[0] if args else ''}")
        th.start()
        self._threads.append(th)

    def _close_listeners(self) -> None:
        for s in self._listeners.values():
            try:
                s.close()
            except OSError:
                pass
        self._listeners.clear()

    def close(self) -> None:
        self._stop.set()
        self._close_listeners()
        for c in list(self._conns):
            self._drop(c)
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(timeout=2.0)
        self.backend.close()

    def serve_forever(self) -> None:
        try:
            while not self._stop.wait(0.5):
                pass
        finally:
            self.close()

    # ------------------------------------------------------------------ network plumbing

    def _accept_loop(self, name: str, listener: socket.socket) -> None:
        handler = {"rtde": self._rtde_conn, "dashboard": self._dashboard_conn,
                   "script": self._script_conn, "gripper": self._gripper_conn}[name]
        listener.settimeout(0.2)  # so that close() is not held up by a blocking accept()
        while not self._stop.is_set():
            try:
                sock, _ = listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = _Conn(sock, name)
            with self.lock:
                self._conns.append(conn)
            threading.Thread(target=self._guard, args=(handler, conn), daemon=True,
                             name=f"vur-{name}-conn").start()

    def _guard(self, handler, conn: _Conn) -> None:
        try:
            handler(conn)
        except (ConnectionError, OSError):
            pass
        except struct.error as err:
            log.warning("virtual UR: malformed %s message (%s); closing", conn.kind, err)
        except Exception:  # noqa: BLE001 - one bad client must not take the controller down
            log.exception("virtual UR: %s connection failed", conn.kind)
        finally:
            self._drop(conn)

    def _drop(self, conn: _Conn) -> None:
        with self.lock:
            if conn in self._conns:
                self._conns.remove(conn)
        try:
            conn.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        conn.sock.close()

    def _link_down(self) -> bool:
        return self.t < self.link_down_until

    # ------------------------------------------------------------------ RTDE (30004)

    def _rtde_conn(self, conn: _Conn) -> None:
        sock = conn.sock
        next_id = 1
        while not self._stop.is_set():
            msg_type, body = rp.read_message(sock)
            if self._link_down():
                continue  # a dead link: nothing gets through
            if msg_type == rp.V_PROTOCOL:
                version = struct.unpack(">H", body[:2])[0]
                conn.send(rp.pack_message(rp.V_PROTOCOL, bytes([1 if version in (1, 2) else 0])))
            elif msg_type == rp.V_CONTROLLER:
                conn.send(rp.pack_message(rp.V_CONTROLLER, struct.pack(">IIII", *CONTROLLER_VERSION)))
            elif msg_type == rp.SETUP_OUTPUTS:
                freq = struct.unpack(">d", body[:8])[0]
                names = [n for n in body[8:].decode().split(",") if n]
                types = [rp.output_type(n) for n in names]
                unknown = [n for n, t in zip(names, types) if t == "NOT_FOUND"]
                if unknown:
                    log.warning("virtual UR: unknown RTDE outputs %s", unknown)
                recipe = rp.Recipe(next_id, names, types, freq)
                if recipe.valid:
                    conn.outputs.append(recipe)
                    next_id += 1
                conn.send(rp.pack_message(rp.SETUP_OUTPUTS,
                                          bytes([recipe.id if recipe.valid else 0])
                                          + ",".join(types).encode()))
            elif msg_type == rp.SETUP_INPUTS:
                names = [n for n in body.decode().split(",") if n]
                types = [rp.input_type(n) for n in names]
                recipe = rp.Recipe(next_id, names, types)
                if recipe.valid:
                    conn.inputs[recipe.id] = recipe
                    next_id += 1
                conn.send(rp.pack_message(rp.SETUP_INPUTS,
                                          bytes([recipe.id if recipe.valid else 0])
                                          + ",".join(types).encode()))
            elif msg_type == rp.START:
                conn.started = bool(conn.outputs) or bool(conn.inputs)
                conn.next_send = {r.id: self.t for r in conn.outputs}
                conn.send(rp.pack_message(rp.START, bytes([1 if conn.started else 0])))
            elif msg_type == rp.PAUSE:
                conn.started = False
                conn.send(rp.pack_message(rp.PAUSE, bytes([1])))
            elif msg_type == rp.DATA:
                recipe = conn.inputs.get(body[0])
                if recipe is None:
                    continue
                self._on_inputs(recipe.unpack(body[1:]))
            elif msg_type == rp.TEXT:
                pass
            else:
                log.warning("virtual UR: unknown RTDE message type %r", msg_type)

    def _on_inputs(self, values: dict) -> None:
        with self.lock:
            if "input_int_register_0" in values:
                self.last_register_input = time.monotonic()
                cmd = int(values["input_int_register_0"])
                if cmd != 0:
                    name = _CMD_NAMES.get(cmd, f"cmd_{cmd}")
                    if name not in ("set_watchdog",):
                        if name in STOP_COMMANDS or name in ("speedl", "speedj", "movel", "movej",
                                                              "servoj"):
                            self.last_command_received = name
                            self.motion_commands_received += 1
            self.in_regs.update(values)

    def _outputs(self, record: bool = False) -> dict:
        """Every RTDE output the virtual UR serves, for the current observation."""
        o = self.obs
        wrench_raw = np.asarray(o.wrench_base, dtype=float).copy()
        if not self.backend.wrench_includes_gripper:
            wrench_raw[:3] += self.backend.gripper_mass_kg * GRAVITY_BASE
        if self.t < self.spike_until:
            wrench_raw = wrench_raw + self.spike
        rot = rotvec_to_matrix(o.tcp_pose[3:])
        weight = self.payload_mass * GRAVITY_BASE
        comp = wrench_raw.copy()
        comp[:3] -= weight
        comp[3:] -= np.cross(rot @ self.payload_cog, weight)
        tcp_force = comp - self.ft_offset
        if record:
            self._recent_force.append(comp)
        status = (1 << BIT_POWER_ON) if self.robot_mode == ROBOT_MODE_RUNNING else 0
        if self.runtime_state == RUNTIME_PLAYING:
            status |= 1 << BIT_PROGRAM_RUNNING
        if self.safety_mode == SAFETY_NORMAL:
            sbits = 1 << BIT_NORMAL
        elif self.safety_mode == SAFETY_PROTECTIVE_STOP:
            sbits = 1 << BIT_PROTECTIVE
        else:
            sbits = (1 << BIT_ROBOT_ESTOP) | (1 << BIT_ESTOP)
        q = [float(v) for v in o.q]
        zeros6 = [0.0] * 6
        v = {
            "timestamp": self.t,
            "actual_q": q, "target_q": q, "actual_qd": zeros6, "target_qd": zeros6,
            "target_qdd": zeros6, "actual_current": zeros6, "target_current": zeros6,
            "target_moment": zeros6, "joint_control_output": zeros6,
            "actual_TCP_pose": [float(x) for x in o.tcp_pose],
            "target_TCP_pose": [float(x) for x in o.tcp_pose],
            "actual_TCP_speed": [float(x) for x in o.tcp_twist],
            "target_TCP_speed": [float(x) for x in self.v_cmd],
            "actual_TCP_force": [float(x) for x in tcp_force],
            "ft_raw_wrench": [float(x) for x in np.concatenate(
                [rot.T @ wrench_raw[:3], rot.T @ wrench_raw[3:]])],
            # Tool-frame values are derived from the base-frame ones and the pose, so that they
            # are consistent whatever the arm backend reports in its own tool fields.
            "actual_tool_accelerometer": [float(x) for x in rot.T @ o.accel_base],
            "joint_temperatures": [30.0] * 6, "actual_joint_voltage": [48.0] * 6,
            "actual_current_window": zeros6, "actual_current_as_torque": zeros6,
            "target_current_window": zeros6, "tcp_offset": zeros6,
            "actual_execution_time": 0.1, "speed_scaling": 1.0, "speed_scaling_combined": 1.0,
            "target_speed_fraction": 1.0, "actual_momentum": 0.0, "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0, "actual_robot_current": 1.0,
            "standard_analog_input0": 0.0, "standard_analog_input1": 0.0,
            "standard_analog_output0": 0.0, "standard_analog_output1": 0.0, "io_current": 0.0,
            "tool_analog_input0": 0.0, "tool_analog_input1": 0.0, "tool_output_current": 0.0,
            "tool_temperature": 30.0, "payload": self.payload_mass,
            "payload_cog": [float(x) for x in self.payload_cog], "payload_inertia": zeros6,
            "elbow_position": [0.0] * 3, "elbow_velocity": [0.0] * 3,
            "joint_mode": [253] * 6, "robot_mode": self.robot_mode,
            "safety_mode": self.safety_mode, "safety_status": self.safety_mode,
            "tool_output_voltage": 24, "robot_status_bits": status, "safety_status_bits": sbits,
            "runtime_state": self.runtime_state, "analog_io_types": 0, "tool_mode": 0,
            "tool_analog_input_types": 0, "script_control_line": 0,
            "output_bit_registers0_to_31": 0, "output_bit_registers32_to_63": 0,
            "input_bit_registers0_to_31": 0, "input_bit_registers32_to_63": 0,
            "actual_digital_input_bits": 0, "actual_digital_output_bits": 0,
            "tool_output_mode": 0, "tool_digital_output0_mode": 0, "tool_digital_output1_mode": 0,
        }
        return v

    def _value(self, values: dict, name: str):
        if name in values:
            return values[name]
        m = re.match(r"^(input|output)_(int|double|bit)_register_(\d+)$", name)
        if m:
            idx = int(m.group(3))
            if m.group(1) == "output":
                return (self.out_int[idx] if m.group(2) == "int"
                        else self.out_double[idx] if m.group(2) == "double" else False)
            default = 0 if m.group(2) == "int" else 0.0 if m.group(2) == "double" else False
            return self.in_regs.get(name, default)
        raise KeyError(name)

    def _publish(self, values: dict) -> None:
        if self._link_down():
            return
        for conn in list(self._conns):
            if conn.kind != "rtde" or not conn.started:
                continue
            for recipe in conn.outputs:
                if self.t + 1e-9 < conn.next_send.get(recipe.id, 0.0):
                    continue
                if recipe.frequency > 0:
                    conn.next_send[recipe.id] = max(conn.next_send.get(recipe.id, 0.0)
                                                    + 1.0 / recipe.frequency, self.t)
                try:
                    conn.send(recipe.pack({n: self._value(values, n) for n in recipe.names}))
                except OSError:
                    self._drop(conn)
                    break

    # ------------------------------------------------------------------ the controller cycle

    def _control_loop(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                with self.lock:
                    self._cycle()
            except Exception:  # noqa: BLE001
                log.exception("virtual UR: controller cycle failed; halting the arm")
                self.speeding = False
            if self.realtime:
                next_t += self.dt
                delay = next_t - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.05:  # fell far behind: count it and resynchronise
                    self.tick_overruns += 1
                    next_t = time.perf_counter()

    def _cycle(self) -> None:
        self._fire_faults()
        self._script_step()
        self._check_watchdog()
        twist = self._speedl_twist()
        grip, self.gripper_cmd = self.gripper_cmd, None
        self.backend.command(twist, grip)
        self.obs = self.backend.read()
        opening = self.obs.gripper.opening_m
        self._gripper_moving = abs(opening - self._last_opening) > 1e-5
        self._last_opening = opening
        self.ticks += 1
        self.t = self.ticks * self.dt
        self._publish(self._outputs(record=True))

    def _speedl_twist(self) -> np.ndarray:
        """speedL as the controller runs it: ramp to the target at the command's acceleration."""
        halted = self.safety_mode != SAFETY_NORMAL or self.runtime_state != RUNTIME_PLAYING
        if halted:
            self.speeding = False
            self.v_cmd = np.zeros(6)  # a protective stop brakes the arm at once
            return self.v_cmd
        target = self.speed_target if self.speeding else np.zeros(6)
        acc = self.speed_acc if self.speeding else self.decel
        step = acc * self.dt
        dv = target - self.v_cmd
        n = float(np.linalg.norm(dv[:3]))
        if n > step:
            dv[:3] *= step / n
        n = float(np.linalg.norm(dv[3:]))
        if n > step:
            dv[3:] *= step / n
        self.v_cmd = self.v_cmd + dv
        return self.v_cmd.copy()

    def _halt(self, why: str) -> None:
        self.speeding = False
        self.speed_target = np.zeros(6)
        self._event("halt", why)

    def _script_step(self) -> None:
        s = self.script
        if s is None or self.runtime_state != RUNTIME_PLAYING:
            return
        cmd = int(self.in_regs.get("input_int_register_0", 0))
        if cmd in s.realtime:
            self._process(cmd)
            self.out_int[0] = RDY_FOR_CMD
        elif cmd == 0:
            s.executing = False
            self.out_int[0] = RDY_FOR_CMD
        elif not s.executing:
            s.executing = True
            if self._process(cmd):
                self.out_int[0] = DONE_WITH_CMD
            else:
                self.runtime_state = RUNTIME_STOPPED
                self.script = None
                self._halt("control script ended (stop_script)")

    def _dreg(self, i: int) -> float:
        return float(self.in_regs.get(f"input_double_register_{i}", 0.0))

    def _process(self, cmd: int) -> bool:
        """One command of the script's ``process_cmd``; False ends the script."""
        name = _CMD_NAMES.get(cmd, f"cmd_{cmd}")
        if cmd == CMD["SPEEDL"]:
            self.speed_target = np.array([self._dreg(i) for i in range(6)])
            self.speed_acc = max(self._dreg(6), 1e-3)
            if not self.speeding:
                self._event("speedl_start", f"acc={self.speed_acc:g}")
            self.speeding = True
            self.speedl_count += 1
        elif cmd == CMD["SPEED_STOP"] or cmd in (CMD["STOPL"], CMD["STOPJ"]):
            self.decel = max(self._dreg(0), 1e-3) if self._dreg(0) > 0 else 10.0
            self.speeding = False
            self.speed_target = np.zeros(6)
            self._event(name, f"dec={self.decel:g}")
        elif cmd == CMD["SET_PAYLOAD"]:
            self.payload_mass = self._dreg(0)
            self.payload_cog = np.array([self._dreg(1), self._dreg(2), self._dreg(3)])
            self._recent_force.clear()  # the zeroing window starts with the new payload
            self._event("set_payload", f"{self.payload_mass:g} kg cog={self.payload_cog.tolist()}")
        elif cmd == CMD["ZERO_FT"]:
            # Zero on the mean of the last 0.1 s: one sample would bake the sensor's noise
            # (about 1 N here) into the offset, a 3 mm bias at K = 300 N/m.
            recent = np.asarray(self._recent_force) if self._recent_force else np.zeros((1, 6))
            self.ft_offset = recent.mean(axis=0)
            self._event("zero_ftsensor", str(np.round(self.ft_offset, 3).tolist()))
        elif cmd == CMD["SET_WATCHDOG"]:
            self.watchdog_hz = self._dreg(0)
            self.last_register_input = time.monotonic()
            self._event("set_watchdog", f"{self.watchdog_hz:g} Hz")
        elif cmd == CMD["PROTECTIVE_STOP"]:
            self._protective_stop("triggered by the client")
        elif cmd == CMD["STOP_SCRIPT"]:
            self.last_command_executed = "stop_script"
            self._event("stop_script")
            return False
        else:
            self._event("unsupported_command", name)
        if name in STOP_COMMANDS or name in ("speedl",):
            self.last_command_executed = name
        return True

    def _check_watchdog(self) -> None:
        if self.watchdog_hz <= 0 or self.runtime_state != RUNTIME_PLAYING:
            return
        silent = time.monotonic() - self.last_register_input
        if silent > 1.0 / self.watchdog_hz:
            if self._inputs_waiting():
                # The client did send: this process (Python, on a shared machine) has not
                # read it yet. A real controller would have; no stop for our own lag.
                return
            # rtde_set_watchdog(..., "stop"): the program stops, and with it the arm.
            self.runtime_state = RUNTIME_STOPPED
            self.script = None
            self.watchdog_hz = 0.0
            self.last_command_executed = "watchdog_stop"
            self._halt(f"RTDE watchdog: no input for {silent * 1000:.0f} ms")

    def _inputs_waiting(self) -> bool:
        """Bytes from an RTDE client that the receiving thread has not read yet."""
        import select

        socks = [c.sock for c in list(self._conns) if c.kind == "rtde"]
        try:
            readable, _, _ = select.select(socks, [], [], 0) if socks else ([], [], [])
        except (OSError, ValueError):  # a socket closed meanwhile
            return False
        return bool(readable)

    def _protective_stop(self, why: str) -> None:
        self.safety_mode = SAFETY_PROTECTIVE_STOP
        self.runtime_state = RUNTIME_PAUSED
        self.last_command_executed = "protective_stop"
        self._halt(f"protective stop: {why}")

    # ------------------------------------------------------------------ faults

    def _fire_faults(self) -> None:
        due = [f for at, f in self._scheduled if at <= self.t]
        if not due:
            return
        self._scheduled = [(at, f) for at, f in self._scheduled if at > self.t]
        for f in due:
            self.inject(f)

    def inject(self, f: Fault) -> None:
        """Apply a fault now (``f.delay_s`` is ignored)."""
        self._event("fault", f"{f.kind} magnitude={f.magnitude:g} duration={f.duration_s:g}")
        if f.kind == "protective_stop":
            self._protective_stop("injected fault")
        elif f.kind == "estop":
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.runtime_state = RUNTIME_STOPPED
            self.script = None
            self.last_command_executed = "emergency_stop"
            self._halt("emergency stop: injected fault")
        elif f.kind == "force_spike":
            self.spike = np.array([0.0, 0.0, f.magnitude, 0.0, 0.0, 0.0])
            self.spike_until = self.t + f.duration_s
        elif f.kind == "drop_connection":
            # A dead link: RTDE traffic stops both ways (the watchdog sees no inputs) for the
            # duration, then the link comes back, as a cable plugged in again. (Closing the
            # sockets instead made ur_rtde's own reader threads abort the client process
            # now and then, with "read: End of file", while a call was still pending.)
            self.link_down_until = self.t + f.duration_s

    def _arm_faults(self) -> None:
        for f in self._armed:
            self._scheduled.append((self.t + f.delay_s, f))
            self._event("fault_armed", f"{f.kind} in {f.delay_s:g} s")
        self._armed = []

    # ------------------------------------------------------------------ script port (30003)

    def _script_conn(self, conn: _Conn) -> None:
        buf = ""
        conn.sock.settimeout(None)
        while not self._stop.is_set():
            data = conn.sock.recv(65536)
            if not data:
                return
            buf += data.decode(errors="replace")
            lines = [ln for ln in buf.splitlines() if ln.strip()]
            if lines and lines[0].startswith("def ") and lines[-1].strip() == "end" \
                    and buf.endswith("\n"):
                self._load_script(buf)
                buf = ""
            elif lines and not lines[0].startswith("def ") and buf.endswith("\n"):
                with self.lock:
                    self._event("script_command", lines[0][:80])
                buf = ""

    def _load_script(self, text: str) -> None:
        script = ControlScript(text)
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            (self.log_dir / f"script_{script.sha256[:12]}.urscript").write_text(text)
        with self.lock:
            self.scripts.append(script.sha256)
            if self.safety_mode != SAFETY_NORMAL:
                self._event("script_refused", "robot not in normal safety mode")
                return
            self.script = script
            self.runtime_state = RUNTIME_PLAYING
            self.out_int[0] = RDY_FOR_CMD
            self.watchdog_hz = 0.0
            self._event("script_started", f"sha256={script.sha256[:12]} lines={text.count(chr(10))}")
            self._arm_faults()

    # ------------------------------------------------------------------ dashboard (29999)

    def _dashboard_conn(self, conn: _Conn) -> None:
        f = conn.sock.makefile("rb")
        conn.send(b"Connected: Universal Robots Dashboard Server\n")
        for raw in f:
            line = raw.decode(errors="replace").strip()
            if not line:
                continue
            reply = self._dashboard(line)
            conn.send((reply + "\n").encode())
            if line == "quit":
                return

    def _dashboard(self, line: str) -> str:
        cmd = line.strip()
        low = cmd.lower()
        with self.lock:
            if low.startswith("virtual"):
                return self._virtual(cmd.split()[1:])
            if low == "polyscopeversion":
                return POLYSCOPE_VERSION
            if low == "get serial number":
                return SERIAL_NUMBER
            if low == "get robot model":
                return "UR5"
            if low == "is in remote control":
                return "true" if self.remote_control else "false"
            if low == "robotmode":
                return f"Robotmode: {_ROBOT_MODE_NAMES.get(self.robot_mode, 'RUNNING')}"
            if low == "safetystatus":
                return f"Safetystatus: {_SAFETY_NAMES.get(self.safety_mode, 'NORMAL')}"
            if low == "safetymode":
                return f"Safetymode: {_SAFETY_NAMES.get(self.safety_mode, 'NORMAL')}"
            if low == "programstate":
                return ("PLAYING rtde_control" if self.runtime_state == RUNTIME_PLAYING
                        else "PAUSED rtde_control" if self.runtime_state == RUNTIME_PAUSED
                        else "STOPPED <unnamed>")
            if low == "running":
                return f"Program running: {str(self.runtime_state == RUNTIME_PLAYING).lower()}"
            if low == "power on":
                self.robot_mode = ROBOT_MODE_IDLE
                return "Powering on"
            if low == "power off":
                self.robot_mode = ROBOT_MODE_POWER_OFF
                self._halt("power off")
                return "Powering off"
            if low == "brake release":
                self.robot_mode = ROBOT_MODE_RUNNING
                return "Brake releasing"
            if low == "stop":
                if self.runtime_state != RUNTIME_STOPPED:
                    self.runtime_state = RUNTIME_STOPPED
                    self.script = None
                    self._halt("dashboard stop")
                    return "Stopped"
                return "Failed to execute: stop"
            if low == "pause":
                self.runtime_state = RUNTIME_PAUSED
                self._halt("dashboard pause")
                return "Pausing program"
            if low == "play":
                if self.script is not None:
                    self.runtime_state = RUNTIME_PLAYING
                    return "Starting program"
                return "Failed to execute: play"
            if low == "unlock protective stop":
                if self.safety_mode == SAFETY_PROTECTIVE_STOP:
                    self.safety_mode = SAFETY_NORMAL
                    self._event("protective_stop_released")
                return "Protective stop releasing"
            if low in ("close safety popup", "close popup"):
                return "closing safety popup" if "safety" in low else "closing popup"
            if low == "restart safety":
                self.safety_mode = SAFETY_NORMAL
                return "Restarting safety"
            if low == "quit":
                return "Disconnected"
            if low.startswith("popup") or low.startswith("addtolog"):
                return "showing popup" if low.startswith("popup") else "Added log message"
            return f"could not understand: '{cmd}'"

    def _virtual(self, args: list[str]) -> str:
        """``virtual status`` | ``virtual events`` | ``virtual fault KIND[@DELAY][:MAG[:DUR]]``
        (armed for the next script if it has a delay and no script runs, else now/after delay)
        | ``virtual reset``."""
        if not args or args[0] == "status":
            return json.dumps(self.status())
        if args[0] == "events":
            return json.dumps(list(self.events))
        if args[0] == "fault" and len(args) == 2:
            try:
                f = parse_fault(args[1])
            except ValueError as err:
                return f"error: {err}"
            if self.script is None:
                self._armed.append(f)
                return f"armed {f.kind} for the next control script (+{f.delay_s:g} s)"
            self._scheduled.append((self.t + f.delay_s, f))
            return f"scheduled {f.kind} at t={self.t + f.delay_s:.3f}"
        if args[0] == "reset":
            self._reset_state()
            return "reset"
        return f"error: unknown virtual command {' '.join(args)!r}"

    def status(self) -> dict:
        v = self.v_cmd
        return {
            "t": round(self.t, 4),
            "runtime_state": self.runtime_state,
            "safety_mode": self.safety_mode,
            "program": self.script.sha256 if self.script else None,
            "scripts": list(self.scripts),
            "speeding": self.speeding,
            "commanded_speed": float(np.linalg.norm(v[:3])),
            "tcp_speed": float(np.linalg.norm(self.obs.tcp_twist[:3])),
            "tcp_pose": [float(x) for x in self.obs.tcp_pose],
            "payload_mass": self.payload_mass,
            "last_command_received": self.last_command_received,
            "last_command_executed": self.last_command_executed,
            "motion_commands_received": self.motion_commands_received,
            "speedl_count": self.speedl_count,
            "gripper_target": self.gripper_target,
            "tick_overruns": self.tick_overruns,
            "watchdog_hz": self.watchdog_hz,
        }

    # ------------------------------------------------------------------ gripper (63352)

    def _gripper_conn(self, conn: _Conn) -> None:
        f = conn.sock.makefile("rb")
        for raw in f:
            line = raw.decode(errors="replace").strip()
            if line:
                conn.send((self._gripper(line) + "\n").encode())

    def _gripper(self, line: str) -> str:
        parts = line.split()
        if len(parts) < 2 or parts[0] not in ("SET", "GET"):
            return "?"
        with self.lock:
            if parts[0] == "GET":
                var = parts[1]
                g = self.obs.gripper
                pos = round((1.0 - g.opening_m / ROBOTIQ_STROKE_M) * 255)
                if var == "POS":
                    return f"POS {pos}"
                if var == "OBJ":
                    if g.object_detected:
                        return "OBJ 2" if self.gripper_target >= 128 else "OBJ 1"
                    # As the URCap: at the requested position (within a few counts) is OBJ 3,
                    # even while the fingers still creep the last fraction of a millimetre.
                    arrived = abs(pos - self.gripper_target) <= 5
                    return "OBJ 0" if self._gripper_moving and not arrived else "OBJ 3"
                if var == "STA":
                    return "STA 3" if self.gripper_active else "STA 0"
                if var == "ACT":
                    return f"ACT {int(self.gripper_active)}"
                if var == "PRE":
                    return f"PRE {self.gripper_target}"
                if var == "FLT":
                    return "FLT 0"
                if var in ("GTO", "SPE", "FOR"):
                    return f"{var} {getattr(self, '_grip_' + var.lower(), 0)}"
                return "?"
            pairs = parts[1:]
            if len(pairs) % 2:
                return "?"
            for var, val in zip(pairs[::2], pairs[1::2]):
                try:
                    n = int(val)
                except ValueError:
                    return "?"
                if var == "ACT":
                    self.gripper_active = n == 1
                elif var == "POS":
                    self.gripper_target = max(0, min(255, n))
                elif var == "GTO":
                    self._grip_gto = n
                elif var in ("SPE", "FOR"):
                    setattr(self, "_grip_" + var.lower(), max(0, min(255, n)))
                elif var in ("ATR", "ARD", "LBP", "LRD", "LBL", "LGN", "MSC", "MOD"):
                    pass
                else:
                    return "?"
            if self.gripper_active and getattr(self, "_grip_gto", 0) == 1:
                # The simulated gripper only opens or closes; a target past mid-stroke closes.
                self.gripper_cmd = "close" if self.gripper_target >= 128 else "open"
                self._event("gripper", f"{self.gripper_cmd} (POS {self.gripper_target})")
            return "ack"


def make_from_conf(overrides: list[str], robot: str = "pybullet"):
    """Build the virtual UR's arm: the PyBullet scene (``robot='pybullet'``) or any
    ``module:factory`` taking a TrialConf, from ``conf/`` with Hydra overrides.

    Returns ``(backend, trial_conf)``.
    """
    from importlib import import_module

    from admitsim.cli import compose
    from admitsim.config import validate

    conf = validate(compose(["backend=pybullet", *overrides]))
    spec = "admitsim.backends.pybullet_backend:from_trial_conf" if robot == "pybullet" else robot
    module, _, factory = spec.partition(":")
    fn = getattr(import_module(module), factory)
    return fn(conf), conf


def _main_guard() -> None:  # pragma: no cover - for `python -m admitsim.virtual_ur.server`
    from admitsim.virtual_ur.__main__ import main

    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    _main_guard()
