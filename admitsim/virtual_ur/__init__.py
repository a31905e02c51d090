"""A loopback stand-in for a UR e-Series controller, driven by a simulated arm.

``python -m admitsim.virtual_ur`` serves RTDE (30004), the dashboard (29999), the script port
(30003) and the Robotiq gripper socket (63352) on 127.0.0.1 with the PyBullet UR5e scene as
its robot, so that the real ``ur_rtde`` client (and :mod:`admitsim.backends.rtde_backend`)
can be rehearsed end to end without an arm.

Modules: :mod:`~admitsim.virtual_ur.controller` (the core: arm, state, cycle, faults),
:mod:`~admitsim.virtual_ur.rtde_server` and :mod:`~admitsim.virtual_ur.rtde_protocol` (RTDE),
:mod:`~admitsim.virtual_ur.script` (the control script's register protocol),
:mod:`~admitsim.virtual_ur.dashboard` (the dashboard's command table),
:mod:`~admitsim.virtual_ur.gripper` (the Robotiq URCap), :mod:`~admitsim.virtual_ur.faults`
(what it can play), :mod:`~admitsim.virtual_ur.process` (a child process, for tests).
"""

from admitsim.virtual_ur.constants import PORTS, check_loopback
from admitsim.virtual_ur.controller import VirtualUR
from admitsim.virtual_ur.faults import Fault, parse_fault

__all__ = ["PORTS", "Fault", "VirtualUR", "check_loopback", "parse_fault"]
