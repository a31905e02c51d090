"""The virtual UR controller's core: the arm, its state, the controller cycle and the faults.

:class:`VirtualUR` owns an arm (any :class:`admitsim.backends.base.Backend`; the PyBullet UR5e
scene in practice), steps it once per control period in real time, and serves UR's network
interfaces on one loopback address, at the real controller's fixed ports (``ur_rtde``
connects only to those; several stand-ins run at once on 127.0.0.2, 127.0.0.3, ...). Each
protocol is its own module, a function of the controller:

* RTDE (30004): :mod:`admitsim.virtual_ur.rtde_server` (wire format in
  :mod:`admitsim.virtual_ur.rtde_protocol`);
* the control script (30003 and its registers): :mod:`admitsim.virtual_ur.script`;
* the dashboard (29999): :mod:`admitsim.virtual_ur.dashboard`;
* the Robotiq URCap (63352): :mod:`admitsim.virtual_ur.gripper`.

One controller cycle (:meth:`VirtualUR._cycle`): play the faults that are due, run one pass
of the control script, check the RTDE watchdog, ramp ``speedL``'s twist at its acceleration,
step the gripper model and the arm, publish the outputs. Every state change, by a protocol
thread or by the cycle, happens under :attr:`VirtualUR.lock`.

The faults it can play are in :mod:`admitsim.virtual_ur.faults`; the event log
(``virtual events``) records each one, each command that stops or halts the arm, and the
gripper's motions, with the controller time.
"""

from __future__ import annotations

import logging
import select
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from admitsim.backends.base import Backend, Observation
from admitsim.virtual_ur import dashboard, gripper, rtde_server, script
from admitsim.virtual_ur.constants import (
    PORTS,
    ROBOT_MODE_RUNNING,
    RUNTIME_PAUSED,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
    check_loopback,
)
from admitsim.virtual_ur.faults import HANG_TARGETS, Fault

__all__ = ["VirtualUR"]

log = logging.getLogger("admitsim.virtual_ur")


#: s the controller cycle sleeps at the least between two cycles, even when late.
YIELD_S = 2e-4


@dataclass
class _Conn:
    """One client connection: its socket and, for RTDE, its recipes."""

    sock: socket.socket
    kind: str
    lock: threading.Lock = field(default_factory=threading.Lock)
    outputs: list = field(default_factory=list)  # output recipes (rtde_protocol.Recipe)
    inputs: dict = field(default_factory=dict)  # id -> input recipe
    started: bool = False
    next_send: dict = field(default_factory=dict)  # recipe id -> controller time of next send

    def send(self, data: bytes) -> None:
        with self.lock:
            self.sock.sendall(data)


#: Port name -> the protocol module's function serving one client.
_SERVERS = {"rtde": rtde_server.serve_rtde, "dashboard": dashboard.serve_dashboard,
            "script": script.serve_script, "gripper": gripper.serve_gripper}


class VirtualUR:
    """A loopback stand-in for a UR e-Series controller whose arm is ``backend``.

    Parameters
    ----------
    backend : Backend
        The arm (reset here with ``seed``). Owned: closed by :meth:`close`.
    host : str
        Loopback address to bind (``127.0.0.1`` by default; any ``127.x.y.z`` works).
    seed : int or None
        Seed of the arm's reset.
    remote_control : bool
        Answer ``is in remote control`` with true (False rehearses a pendant in local mode).
    faults : list of Fault
        Faults armed for the next control script (``at_boot`` ones are played at once).
    log_dir : path, optional
        Where to write the uploaded scripts (``script_<sha>.urscript``).
    realtime : bool
        Step the arm at the wall-clock control rate (False: as fast as possible; tests only).
    tcp_offset : (6,) sequence
        The TCP's pose in the flange frame (m, rotation vector), as set on the pendant: where
        the arm's ``tcp_pose`` is, seen from the flange (the PyBullet gripper: 0.2 m along z).
        RTDE's ``tcp_offset`` and ``getTCPOffset`` report it; the FT outputs use it to move the
        torque between the TCP and the flange (:mod:`admitsim.virtual_ur.rtde_server`). Its
        rotation must be zero (the arm's ``tcp_pose`` is the flange's orientation).
    """

    def __init__(self, backend: Backend, host: str = "127.0.0.1", *, seed: int | None = 0,
                 remote_control: bool = True, faults: list[Fault] | None = None,
                 log_dir: Path | str | None = None, realtime: bool = True,
                 tcp_offset=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)) -> None:
        self.host = check_loopback(host)
        self.tcp_offset = np.asarray(tcp_offset, dtype=float).reshape(6)
        if np.any(self.tcp_offset[3:] != 0.0):
            raise ValueError(f"virtual UR: tcp_offset {self.tcp_offset.tolist()} has a "
                             "rotation; only a translation is modelled")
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
        self.tick_overruns = 0
        self.reset_state()
        for f in faults or []:
            self.add_fault(f)

    # ------------------------------------------------------------------ state

    def reset_state(self) -> None:
        """The controller as after a restart: program stopped, no payload, no faults."""
        self.obs: Observation = self.backend.reset(self.seed)
        self.t = 0.0  # controller time, s
        self.ticks = 0
        self.in_regs: dict[str, float | int] = {"input_int_register_0": 0}
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.runtime_state = RUNTIME_STOPPED
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_NORMAL
        self.script: script.ControlScript | None = None
        self.scripts: list[str] = []  # SHA-256 of every script received
        self.speed_target = np.zeros(6)
        self.speed_acc = 1.0
        self.speeding = False
        self.v_cmd = np.zeros(6)  # twist sent to the arm (after the acceleration ramp)
        self.decel = 10.0
        self.payload_mass = 0.0
        self.payload_cog = np.zeros(3)
        self.ft_offset = np.zeros(6)
        self.recent_force: deque = deque(maxlen=50)
        self.watchdog_hz = 0.0
        self.last_register_input = time.monotonic()
        self.gripper = gripper.VirtualGripper(self.obs.gripper.opening_m)
        self.last_command_received: str | None = None
        self.last_command_executed: str | None = None
        self.speedl_count = 0
        self.motion_commands_received = 0
        self.rtde_connections = 0  # RTDE clients accepted since the start
        self.events: deque = deque(maxlen=4000)  # (t, what, detail)
        # Faults: armed for the next script, scheduled (controller time), and their effects.
        self._armed: list[Fault] = []
        self._scheduled: list[tuple[float, Fault]] = []
        self.spike_until = -1.0
        self.spike = np.zeros(6)
        self.link_down_until = -1.0
        self.ft_freeze = False
        self.ft_frozen: tuple | None = None
        self.zero_ignored = False
        self.ft_fault_offset_z = 0.0
        self.stalled = False
        self.rtde_refused_until = -1.0

    def event(self, what: str, detail: str = "") -> None:
        """Add to the event log (``virtual events``)."""
        self.events.append((round(self.t, 4), what, detail))
        log.info("t=%.3f %s %s", self.t, what, detail)

    def drain_gripper_events(self) -> None:
        for what, detail in self.gripper.events:
            self.event(what, detail)
        self.gripper.events.clear()

    def status(self) -> dict:
        """What ``virtual status`` answers (JSON)."""
        v = self.v_cmd
        return {
            "t": round(self.t, 4),
            "runtime_state": self.runtime_state,
            "safety_mode": self.safety_mode,
            "program": self.script.sha256 if self.script else None,
            "scripts": list(self.scripts),
            "speeding": self.speeding,
            "commanded_speed": float(np.linalg.norm(v[:3])),
            "commanded_angular_speed": float(np.linalg.norm(v[3:])),
            "speed_target": [float(x) for x in self.speed_target],
            "tcp_speed": float(np.linalg.norm(self.obs.tcp_twist[:3])),
            "tcp_pose": [float(x) for x in self.obs.tcp_pose],
            "payload_mass": self.payload_mass,
            "last_command_received": self.last_command_received,
            "last_command_executed": self.last_command_executed,
            "motion_commands_received": self.motion_commands_received,
            "speedl_count": self.speedl_count,
            "gripper": self.gripper.state(),
            "tick_overruns": self.tick_overruns,
            "watchdog_hz": self.watchdog_hz,
            "rtde_connections": self.rtde_connections,
            "open_rtde_connections": len(self.connections("rtde")),
        }

    # ------------------------------------------------------------------ lifecycle

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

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

    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler)."""
        self._stop.set()

    def close(self) -> None:
        self._stop.set()
        self._close_listeners()
        for c in list(self._conns):
            self.drop(c)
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

    # ------------------------------------------------------------------ network plumbing

    def _accept_loop(self, name: str, listener: socket.socket) -> None:
        serve = _SERVERS[name]
        listener.settimeout(0.2)  # so that close() is not held up by a blocking accept()
        while not self._stop.is_set():
            try:
                sock, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = _Conn(sock, name)
            with self.lock:
                if name == "rtde" and self.t < self.rtde_refused_until:
                    # The RTDE server is down (close_socket): the client's handshake ends at
                    # once with end-of-file.
                    self.event("rtde_refused")
                    self.drop(conn)
                    continue
                self._conns.append(conn)
                if name == "rtde":
                    self.rtde_connections += 1
                    self.event("rtde_connect", f"client {self.rtde_connections}")
            threading.Thread(target=self._guard, args=(serve, conn), daemon=True,
                             name=f"vur-{name}-conn").start()

    def _guard(self, serve, conn: _Conn) -> None:
        try:
            serve(self, conn)
        except (ConnectionError, OSError):
            pass
        except struct.error as err:
            log.warning("virtual UR: malformed %s message (%s); closing", conn.kind, err)
        except Exception:
            log.exception("virtual UR: %s connection failed", conn.kind)
        finally:
            self.drop(conn)

    def connections(self, kind: str) -> list[_Conn]:
        with self.lock:
            return [c for c in self._conns if c.kind == kind]

    def drop(self, conn: _Conn) -> None:
        """Close one client connection (idempotent)."""
        with self.lock:
            if conn in self._conns:
                self._conns.remove(conn)
        try:
            conn.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        conn.sock.close()

    def link_down(self) -> bool:
        return self.t < self.link_down_until

    def on_inputs(self, values: dict) -> None:
        """An RTDE input package (the control script's registers)."""
        with self.lock:
            if "input_int_register_0" in values:
                self.last_register_input = time.monotonic()
                cmd = int(values["input_int_register_0"])
                name = script.CMD_NAMES.get(cmd, f"cmd_{cmd}")
                if name in script.MOTION_COMMANDS:
                    self.last_command_received = name
                    self.motion_commands_received += 1
                if self.script is not None:
                    self.script.on_input(self, cmd)
            self.in_regs.update(values)

    # ------------------------------------------------------------------ the controller cycle

    def _control_loop(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            try:
                with self.lock:
                    self._cycle()
            except Exception:
                log.exception("virtual UR: controller cycle failed; halting the arm")
                self.speeding = False
            if not self.realtime:
                time.sleep(0)  # let the protocol threads at the lock
                continue
            next_t += self.dt
            delay = next_t - time.perf_counter()
            if delay < -0.05:  # fell far behind: count it and resynchronise
                self.tick_overruns += 1
                next_t = time.perf_counter()
            # Sleep after every cycle, late or not: a thread waiting for the lock (an RTDE
            # input, the script's reply, the dashboard) gets it only while this one sleeps;
            # a late loop that went straight back to the lock starved them for seconds on a
            # loaded machine (speedL and the script upload timed out).
            time.sleep(max(delay, YIELD_S))

    def _cycle(self) -> None:
        self._fire_faults()
        if self.script is not None:
            self.script.step(self)
        self._check_watchdog()
        twist = self._speedl_twist()
        grip = self.gripper.step(self.dt, self.t, self.obs.gripper)
        self.drain_gripper_events()
        # A stalled arm: commands are taken and acknowledged, the arm does not move.
        self.backend.command(np.zeros(6) if self.stalled else twist, grip)
        self.obs = self.backend.read()
        self.ticks += 1
        self.t = self.ticks * self.dt
        rtde_server.publish(self, rtde_server.outputs(self, record=True))

    def _speedl_twist(self) -> np.ndarray:
        """speedL as the controller runs it: ramp to the target at the command's acceleration."""
        halted = self.safety_mode != SAFETY_NORMAL or self.runtime_state != RUNTIME_PLAYING
        if halted:
            self.speeding = False
            self.v_cmd = np.zeros(6)  # a stop brakes the arm at once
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

    def halt(self, why: str) -> None:
        """The arm's speed target to zero (it brakes), with the reason in the event log."""
        self.speeding = False
        self.speed_target = np.zeros(6)
        self.event("halt", why)

    def stop_program(self, why: str) -> None:
        """The program stops (dashboard ``stop``, the watchdog): the arm halts."""
        self.runtime_state = RUNTIME_STOPPED
        self.script = None
        self.halt(why)

    def protective_stop(self, why: str) -> None:
        self.safety_mode = SAFETY_PROTECTIVE_STOP
        self.runtime_state = RUNTIME_PAUSED
        self.last_command_executed = "protective_stop"
        self.halt(f"protective stop: {why}")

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
            self.watchdog_hz = 0.0
            self.last_command_executed = "watchdog_stop"
            self.stop_program(f"RTDE watchdog: no input for {silent * 1000:.0f} ms")

    def _inputs_waiting(self) -> bool:
        """Bytes from an RTDE client that the receiving thread has not read yet."""
        socks = [c.sock for c in self.connections("rtde")]
        try:
            readable, _, _ = select.select(socks, [], [], 0) if socks else ([], [], [])
        except (OSError, ValueError):  # a socket closed meanwhile
            return False
        return bool(readable)

    # ------------------------------------------------------------------ faults

    def add_fault(self, f: Fault) -> str:
        """Arm ``f`` for the next control script, or schedule it if one runs (``at_boot``:
        play it now). Returns the dashboard's answer."""
        with self.lock:
            if f.at_boot:
                self.inject(f)
                return f"played {f.kind} now"
            if self.script is None or (f.kind == "hang" and f.target == "isProgramRunning"):
                self._armed.append(f)
                return f"armed {f.kind} for the next control script (+{f.delay_s:g} s)"
            self._scheduled.append((self.t + f.delay_s, f))
            return f"scheduled {f.kind} at t={self.t + f.delay_s:.3f}"

    def arm_faults(self) -> None:
        """A control script has started: schedule the armed faults from now."""
        for f in self._armed:
            self._scheduled.append((self.t + f.delay_s, f))
            self.event("fault_armed", f"{f.kind} in {f.delay_s:g} s")
        self._armed = []

    def take_fault(self, kind: str, target: str = "") -> bool:
        """Remove an armed fault of this kind (and target) if there is one; True if so."""
        for f in self._armed:
            if f.kind == kind and f.target == target:
                self._armed.remove(f)
                self.event("fault", f.describe())
                return True
        return False

    def _fire_faults(self) -> None:
        due = [f for at, f in self._scheduled if at <= self.t]
        if not due:
            return
        self._scheduled = [(at, f) for at, f in self._scheduled if at > self.t]
        for f in due:
            self.inject(f)

    def inject(self, f: Fault) -> None:
        """Play a fault now (``f.delay_s`` is ignored)."""
        self.event("fault", f.describe())
        if f.kind == "protective_stop":
            self.protective_stop("injected fault")
        elif f.kind == "estop":
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.runtime_state = RUNTIME_STOPPED
            self.script = None
            self.last_command_executed = "emergency_stop"
            self.halt("emergency stop: injected fault")
        elif f.kind == "force_spike":
            self.spike = np.array([0.0, 0.0, f.magnitude, 0.0, 0.0, 0.0])
            self.spike_until = self.t + f.duration_s
        elif f.kind == "torque_spike":
            self.spike = np.array([0.0, 0.0, 0.0, f.magnitude, 0.0, 0.0])
            self.spike_until = self.t + f.duration_s
        elif f.kind == "drop_connection":
            # A dead link: RTDE traffic stops both ways (the watchdog sees no inputs) for the
            # duration, then the link comes back, as a cable plugged in again.
            self.link_down_until = self.t + f.duration_s
        elif f.kind == "hang":
            if f.target == "isProgramRunning" or self.script is None:
                self._armed.append(f)  # takes effect on the next script
            else:
                self.script.hang_on = HANG_TARGETS[f.target]
        elif f.kind == "ft_frozen":
            self.ft_freeze, self.ft_frozen = True, None
        elif f.kind == "zero_ignored":
            self.zero_ignored, self.ft_fault_offset_z = True, f.magnitude
        elif f.kind == "stall":
            self.stalled = True
        elif f.kind == "close_socket":
            # The controller ends every RTDE session (its RTDE server restarting, a switch
            # resetting the connections) and refuses new ones for the duration.
            self.rtde_refused_until = self.t + f.duration_s
            for conn in self.connections("rtde"):
                self.drop(conn)
