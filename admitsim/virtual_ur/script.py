"""The script port (30003) and the register protocol of ur_rtde's control script.

``RTDEControlInterface`` uploads its control script (URScript) to port 30003 and then talks to
it through RTDE registers: the command in ``input_int_register_0`` with its arguments in
``input_double_register_0..``, the script's answer in ``output_int_register_0``. The virtual
UR keeps the uploaded text (its SHA-256 is the version contract the tests pin) and emulates
that protocol, not URScript: :class:`ControlScript` is the script's main loop
(``rtde_control()`` in the pinned rtde_control.script) run once per controller cycle, and
:data:`HANDLERS` is its ``process_cmd``, one entry per command the backend uses.

The loop, as the pinned script has it: a realtime command (speedL, servoJ, ...) is processed
and answered "ready" (1) at once; any other command is processed once and answered "done" (2)
until the client writes 0, which is answered "ready" again; 255 ends the script.
"""

from __future__ import annotations

import hashlib
import re
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from admitsim.virtual_ur.constants import RUNTIME_PLAYING, RUNTIME_STOPPED, SAFETY_NORMAL

if TYPE_CHECKING:
    from admitsim.virtual_ur.controller import VirtualUR, _Conn

__all__ = ["CMD", "HANDLERS", "STOP_COMMANDS", "ControlScript", "serve_script"]

# The script's register answers (output_int_register_0).
RDY_FOR_CMD, DONE_WITH_CMD, BUSY = 1, 2, 0
#: Command numbers of the pinned script (see ``process_cmd`` in rtde_control.script).
CMD = {"NO_CMD": 0, "MOVEJ": 1, "MOVEL": 3, "ZERO_FT": 8, "SPEEDJ": 9, "SPEEDL": 10,
       "SERVOJ": 11, "SPEED_STOP": 15, "SERVO_STOP": 16, "SET_PAYLOAD": 17,
       "PROTECTIVE_STOP": 31, "STOPL": 33, "STOPJ": 34, "SET_WATCHDOG": 35, "GET_TCP_OFFSET": 40,
       "STOP_SCRIPT": 255}
CMD_NAMES = {v: k.lower() for k, v in CMD.items()}
#: Commands after which the arm is meant to stand still.
STOP_COMMANDS = {"speed_stop", "stopl", "stopj", "servo_stop", "stop_script"}
#: Commands that move the arm or stop it (counted as motion commands received).
MOTION_COMMANDS = STOP_COMMANDS | {"speedl", "speedj", "movel", "movej", "servoj"}
#: Realtime commands of the pinned script (taken from the uploaded script when it has them).
DEFAULT_REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
_REALTIME_LINE = re.compile(r"^\s*if (cmd == \d+(?: or cmd == \d+)+):", re.MULTILINE)


class ControlScript:
    """One uploaded control script: its text and the state of its main loop.

    Parameters
    ----------
    script : str
        The URScript text received on port 30003.

    Attributes
    ----------
    sha256 : str
        Of the text: the version contract (a new ur_rtde uploads another script).
    realtime : set of int
        Commands answered "ready" at once (read from the script's own main loop).
    executing : bool
        A regular command was processed and waits for the client's 0.
    hang_on : str or None
        A fault (``hang=...``): the name of the command (:data:`CMD_NAMES`, or
        ``kick_watchdog``) at which the script stops answering.
    hung : bool
        The script hangs: it answers nothing (``output_int_register_0`` = 0) and processes
        nothing, while the program keeps running and the arm keeps its last speed.
    """

    def __init__(self, script: str) -> None:
        self.text = script
        self.sha256 = hashlib.sha256(script.encode()).hexdigest()
        m = _REALTIME_LINE.search(script)
        self.realtime = ({int(n) for n in re.findall(r"\d+", m.group(1))} if m
                         else set(DEFAULT_REALTIME))
        self.executing = False
        self.hang_on: str | None = None
        self.hung = False

    def hang(self, vur: VirtualUR, name: str) -> None:
        """Stop answering from now on (the fault ``hang`` has reached its command)."""
        self.hung = True
        vur.out_int[0] = BUSY
        vur.event("script_hung", name)

    def on_input(self, vur: VirtualUR, cmd: int) -> None:
        """A register write from the client. A 0 while no command is executing is
        ``kickWatchdog`` (a 0 after "done" is the client's clear)."""
        if (cmd == 0 and self.hang_on == "kick_watchdog" and not self.executing
                and vur.watchdog_hz > 0 and not self.hung):
            self.hang(vur, "kick_watchdog")

    def step(self, vur: VirtualUR) -> None:
        """One pass of the script's main loop (called once per controller cycle)."""
        if self.hung or vur.runtime_state != RUNTIME_PLAYING:
            return
        cmd = int(vur.in_regs.get("input_int_register_0", 0))
        name = CMD_NAMES.get(cmd, f"cmd_{cmd}")
        if cmd != 0 and name == self.hang_on:
            self.hang(vur, name)
            return
        if cmd in self.realtime:
            self._process(vur, cmd)
            vur.out_int[0] = RDY_FOR_CMD
        elif cmd == 0:
            self.executing = False
            vur.out_int[0] = RDY_FOR_CMD
        elif not self.executing:
            self.executing = True
            if self._process(vur, cmd):
                vur.out_int[0] = DONE_WITH_CMD
            else:
                vur.runtime_state = RUNTIME_STOPPED
                vur.script = None
                vur.halt("control script ended (stop_script)")

    def _process(self, vur: VirtualUR, cmd: int) -> bool:
        """The script's ``process_cmd`` for one command; False ends the script."""
        name = CMD_NAMES.get(cmd, f"cmd_{cmd}")
        handler = HANDLERS.get(cmd)
        if handler is None:
            vur.event("unsupported_command", name)
            return True
        go_on = handler(vur)
        if name in STOP_COMMANDS or name == "speedl":
            vur.last_command_executed = name
        return go_on


def _dreg(vur: VirtualUR, i: int) -> float:
    return float(vur.in_regs.get(f"input_double_register_{i}", 0.0))


def _speedl(vur: VirtualUR) -> bool:
    vur.speed_target = np.array([_dreg(vur, i) for i in range(6)])
    vur.speed_acc = max(_dreg(vur, 6), 1e-3)
    if not vur.speeding:
        vur.event("speedl_start", f"acc={vur.speed_acc:g}")
    vur.speeding = True
    vur.speedl_count += 1
    return True


def _stop(name: str) -> Callable[[VirtualUR], bool]:
    def stop(vur: VirtualUR) -> bool:
        # The script brakes at the deceleration given (its speed thread is killed).
        vur.decel = _dreg(vur, 0) if _dreg(vur, 0) > 0 else 10.0
        vur.speeding = False
        vur.speed_target = np.zeros(6)
        vur.event(name, f"dec={vur.decel:g}")
        return True
    return stop


def _set_payload(vur: VirtualUR) -> bool:
    vur.payload_mass = _dreg(vur, 0)
    vur.payload_cog = np.array([_dreg(vur, 1), _dreg(vur, 2), _dreg(vur, 3)])
    vur.recent_force.clear()  # the zeroing window starts with the new payload
    vur.event("set_payload", f"{vur.payload_mass:g} kg cog={vur.payload_cog.tolist()}")
    return True


def _zero_ft(vur: VirtualUR) -> bool:
    if vur.zero_ignored:
        vur.event("zero_ftsensor", "ignored (fault zero_ignored)")
        return True
    # Zero on the mean of the last 0.1 s: one sample would bake the sensor's noise (about
    # 1 N here) into the offset, a 3 mm bias at K = 300 N/m.
    recent = np.asarray(vur.recent_force) if vur.recent_force else np.zeros((1, 6))
    vur.ft_offset = recent.mean(axis=0)
    vur.event("zero_ftsensor", str(np.round(vur.ft_offset, 3).tolist()))
    return True


def _set_watchdog(vur: VirtualUR) -> bool:
    vur.watchdog_hz = _dreg(vur, 0)
    vur.last_register_input = time.monotonic()
    vur.event("set_watchdog", f"{vur.watchdog_hz:g} Hz")
    return True


def _get_tcp_offset(vur: VirtualUR) -> bool:
    # get_tcp_offset(), then pose_to_output_float_registers(0, ...): the pose in
    # output_double_register_0..5, which ur_rtde reads once the command is "done".
    vur.out_double[0:6] = [float(x) for x in vur.tcp_offset]
    return True


def _protective_stop(vur: VirtualUR) -> bool:
    vur.protective_stop("triggered by the client")
    return True


def _stop_script(vur: VirtualUR) -> bool:
    vur.last_command_executed = "stop_script"
    vur.event("stop_script")
    return False


#: ``process_cmd``: command number -> handler (False ends the script).
HANDLERS: dict[int, Callable[[VirtualUR], bool]] = {
    CMD["SPEEDL"]: _speedl,
    CMD["SPEED_STOP"]: _stop("speed_stop"),
    CMD["STOPL"]: _stop("stopl"),
    CMD["STOPJ"]: _stop("stopj"),
    CMD["SET_PAYLOAD"]: _set_payload,
    CMD["ZERO_FT"]: _zero_ft,
    CMD["SET_WATCHDOG"]: _set_watchdog,
    CMD["GET_TCP_OFFSET"]: _get_tcp_offset,
    CMD["PROTECTIVE_STOP"]: _protective_stop,
    CMD["STOP_SCRIPT"]: _stop_script,
}


def serve_script(vur: VirtualUR, conn: _Conn) -> None:
    """Port 30003: a whole program (``def ...`` .. ``end``) is loaded and started; a single
    line of script is logged (the controller would run it as a secondary program)."""
    buf = ""
    conn.sock.settimeout(None)
    while not vur.stopping:
        data = conn.sock.recv(65536)
        if not data:
            return
        buf += data.decode(errors="replace")
        lines = [ln for ln in buf.splitlines() if ln.strip()]
        if lines and lines[0].startswith("def ") and lines[-1].strip() == "end" \
                and buf.endswith("\n"):
            load_script(vur, buf)
            buf = ""
        elif lines and not lines[0].startswith("def ") and buf.endswith("\n"):
            with vur.lock:
                vur.event("script_command", lines[0][:80])
            buf = ""


def load_script(vur: VirtualUR, text: str) -> None:
    """Keep the script, and start it unless the robot is stopped (or a fault says not)."""
    script = ControlScript(text)
    if vur.log_dir is not None:
        vur.log_dir.mkdir(parents=True, exist_ok=True)
        (vur.log_dir / f"script_{script.sha256[:12]}.urscript").write_text(text)
    with vur.lock:
        vur.scripts.append(script.sha256)
        if vur.safety_mode != SAFETY_NORMAL:
            vur.event("script_refused", "robot not in normal safety mode")
            return
        vur.script = script
        vur.watchdog_hz = 0.0
        if vur.take_fault("hang", "isProgramRunning"):
            # The program never reaches "playing": ur_rtde's isProgramRunning stays false.
            vur.event("script_not_started", f"sha256={script.sha256[:12]} (fault hang)")
            return
        vur.runtime_state = RUNTIME_PLAYING
        vur.out_int[0] = RDY_FOR_CMD
        vur.event("script_started", f"sha256={script.sha256[:12]} lines={text.count(chr(10))}")
        vur.arm_faults()
        restart = getattr(vur.backend, "restart_task", None)
        if restart is not None:  # configured pushes: timed from this client's trial
            restart(vur.obs)
