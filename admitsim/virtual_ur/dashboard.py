"""The dashboard server (29999): UR's text commands, one line in, one line out.

:data:`COMMANDS` maps each command (lower case, as the controller compares them) to its
handler, which returns the answer the real controller gives; :data:`PREFIXES` holds the
commands that take an argument (``popup <text>``, ``addToLog <text>``, and this stand-in's own
``virtual ...``: faults, status, the event log, reset). Anything else is answered as the
controller answers an unknown command.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import TYPE_CHECKING

from admitsim.virtual_ur.constants import (
    POLYSCOPE_VERSION,
    ROBOT_MODE_IDLE,
    ROBOT_MODE_NAMES,
    ROBOT_MODE_POWER_OFF,
    ROBOT_MODE_RUNNING,
    RUNTIME_PAUSED,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_NAMES,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SERIAL_NUMBER,
)
from admitsim.virtual_ur.faults import parse_fault

if TYPE_CHECKING:
    from admitsim.virtual_ur.controller import VirtualUR, _Conn

__all__ = ["COMMANDS", "PREFIXES", "answer", "serve_dashboard"]

Handler = Callable[["VirtualUR"], str]


def _program_state(vur: VirtualUR) -> str:
    return {RUNTIME_PLAYING: "PLAYING rtde_control",
            RUNTIME_PAUSED: "PAUSED rtde_control"}.get(vur.runtime_state, "STOPPED <unnamed>")


def _power_on(vur: VirtualUR) -> str:
    vur.robot_mode = ROBOT_MODE_IDLE
    return "Powering on"


def _power_off(vur: VirtualUR) -> str:
    vur.robot_mode = ROBOT_MODE_POWER_OFF
    vur.halt("power off")
    return "Powering off"


def _brake_release(vur: VirtualUR) -> str:
    vur.robot_mode = ROBOT_MODE_RUNNING
    return "Brake releasing"


def _stop(vur: VirtualUR) -> str:
    if vur.runtime_state == RUNTIME_STOPPED:
        return "Failed to execute: stop"
    vur.stop_program("dashboard stop")
    return "Stopped"


def _pause(vur: VirtualUR) -> str:
    vur.runtime_state = RUNTIME_PAUSED
    vur.halt("dashboard pause")
    return "Pausing program"


def _play(vur: VirtualUR) -> str:
    if vur.script is None:
        return "Failed to execute: play"
    vur.runtime_state = RUNTIME_PLAYING
    return "Starting program"


def _unlock_protective_stop(vur: VirtualUR) -> str:
    if vur.safety_mode == SAFETY_PROTECTIVE_STOP:
        vur.safety_mode = SAFETY_NORMAL
        vur.event("protective_stop_released")
    return "Protective stop releasing"


def _restart_safety(vur: VirtualUR) -> str:
    vur.safety_mode = SAFETY_NORMAL
    return "Restarting safety"


#: Command (lower case) -> handler returning the controller's answer.
COMMANDS: dict[str, Handler] = {
    "polyscopeversion": lambda vur: POLYSCOPE_VERSION,
    "get serial number": lambda vur: SERIAL_NUMBER,
    "get robot model": lambda vur: "UR5",
    "is in remote control": lambda vur: "true" if vur.remote_control else "false",
    "robotmode": lambda vur: f"Robotmode: {ROBOT_MODE_NAMES.get(vur.robot_mode, 'RUNNING')}",
    "safetystatus": lambda vur: f"Safetystatus: {SAFETY_NAMES.get(vur.safety_mode, 'NORMAL')}",
    "safetymode": lambda vur: f"Safetymode: {SAFETY_NAMES.get(vur.safety_mode, 'NORMAL')}",
    "programstate": _program_state,
    "running": lambda vur: f"Program running: {str(vur.runtime_state == RUNTIME_PLAYING).lower()}",
    "power on": _power_on,
    "power off": _power_off,
    "brake release": _brake_release,
    "stop": _stop,
    "pause": _pause,
    "play": _play,
    "unlock protective stop": _unlock_protective_stop,
    "close safety popup": lambda vur: "closing safety popup",
    "close popup": lambda vur: "closing popup",
    "restart safety": _restart_safety,
    "quit": lambda vur: "Disconnected",
}


def _virtual(vur: VirtualUR, args: str) -> str:
    """``virtual status`` | ``virtual events`` | ``virtual fault SPEC`` (see
    :mod:`admitsim.virtual_ur.faults`; armed for the next control script when none runs and
    the fault is not ``@boot``, else scheduled from now) | ``virtual gripper object MM`` (an
    object MM wide between the fingers; ``none`` removes it) | ``virtual reset``."""
    words = args.split()
    if not words or words[0] == "status":
        return json.dumps(vur.status())
    if words[0] == "events":
        return json.dumps(list(vur.events))
    if words[0] == "fault" and len(words) == 2:
        try:
            f = parse_fault(words[1])
        except ValueError as err:
            return f"error: {err}"
        return vur.add_fault(f)
    if words[0:2] == ["gripper", "object"] and len(words) == 3:
        try:
            width = None if words[2] == "none" else float(words[2]) / 1000.0
        except ValueError:
            return f"error: gripper object needs a width in mm or 'none', got {words[2]!r}"
        vur.gripper.obstacle_m = width
        return "gripper object " + ("removed" if width is None else f"{words[2]} mm")
    if words[0] == "reset":
        vur.reset_state()
        return "reset"
    return f"error: unknown virtual command {args!r}"


#: Commands with an argument: prefix (lower case) -> handler of the rest of the line.
PREFIXES: dict[str, Callable[[VirtualUR, str], str]] = {
    "virtual": _virtual,
    "popup": lambda vur, rest: "showing popup",
    "addtolog": lambda vur, rest: "Added log message",
}


def answer(vur: VirtualUR, line: str) -> str:
    """The controller's answer to one dashboard line."""
    cmd = line.strip()
    low = cmd.lower()
    with vur.lock:
        handler = COMMANDS.get(low)
        if handler is not None:
            return handler(vur)
        head, _, rest = cmd.partition(" ")
        prefixed = PREFIXES.get(head.lower())
        if prefixed is not None:
            return prefixed(vur, rest)
        return f"could not understand: '{cmd}'"


def serve_dashboard(vur: VirtualUR, conn: _Conn) -> None:
    """One dashboard client: the greeting, then one answer per line until ``quit``."""
    f = conn.sock.makefile("rb")
    conn.send(b"Connected: Universal Robots Dashboard Server\n")
    for raw in f:
        line = raw.decode(errors="replace").strip()
        if not line:
            continue
        conn.send((answer(vur, line) + "\n").encode())
        if line == "quit":
            return
