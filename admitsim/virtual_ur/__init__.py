"""A loopback stand-in for a UR e-Series controller, driven by a simulated arm.

``python -m admitsim.virtual_ur`` serves RTDE (30004), the dashboard (29999), the script port
(30003) and the Robotiq gripper socket (63352) on 127.0.0.1 with the PyBullet UR5e scene as
its robot, so that the real ``ur_rtde`` client (and :mod:`admitsim.backends.rtde_backend`)
can be rehearsed end to end without an arm. See :mod:`admitsim.virtual_ur.server`.
"""

from admitsim.virtual_ur.server import PORTS, Fault, VirtualUR, check_loopback, parse_fault

__all__ = ["PORTS", "Fault", "VirtualUR", "check_loopback", "parse_fault"]
