"""What every protocol of the virtual UR shares: the controller's ports, versions and state codes.

The numbers are UR's (RTDE guide: ``runtime_state``, ``robot_mode``, ``safety_mode`` and the
bit numbers of ``robot_status_bits`` / ``safety_status_bits``), so that ``ur_rtde`` reads them
as it reads a real e-Series controller's.
"""

from __future__ import annotations

import socket

__all__ = [
    "CONTROLLER_VERSION",
    "POLYSCOPE_VERSION",
    "PORTS",
    "SERIAL_NUMBER",
    "check_loopback",
]

#: The controller's fixed ports (ur_rtde cannot be pointed elsewhere).
PORTS = {"rtde": 30004, "dashboard": 29999, "script": 30003, "gripper": 63352}

CONTROLLER_VERSION = (5, 15, 0, 0)  # e-Series: ur_rtde then defaults to 500 Hz
POLYSCOPE_VERSION = "URSoftware 5.15.0.0 (virtual_ur)"
SERIAL_NUMBER = "20235500000"

RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE_POWER_OFF, ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING = 3, 5, 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
SAFETY_NAMES = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}
ROBOT_MODE_NAMES = {3: "POWER_OFF", 5: "IDLE", 7: "RUNNING"}
BIT_POWER_ON, BIT_PROGRAM_RUNNING = 0, 1
BIT_NORMAL, BIT_PROTECTIVE, BIT_ROBOT_ESTOP, BIT_ESTOP = 0, 2, 6, 7


def check_loopback(host: str) -> str:
    """Refuse anything but a loopback IPv4 address: the stand-in must never face a network."""
    try:
        addr = socket.inet_aton(host)
    except OSError:
        raise ValueError(f"virtual UR: host must be a loopback IPv4 address, got {host!r}") from None
    if addr[0] != 127:
        raise ValueError(f"virtual UR: host must be in 127.0.0.0/8, got {host!r}")
    return host
