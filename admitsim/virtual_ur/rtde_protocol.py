"""The RTDE wire protocol (UR's published "Real-Time Data Exchange" guide, protocol version 2).

Every message is a header, big-endian ``uint16 size`` (header included) and ``uint8 type``,
followed by the payload. Types used here:

===  ======================================  ===============================================
V    request protocol version                client: uint16 version; server: uint8 accepted
v    get URControl version                   server: uint32 major, minor, bugfix, build
O    control package setup outputs           client: double Hz + "name,name,..." ;
                                             server: uint8 recipe id + "TYPE,TYPE,..."
I    control package setup inputs            client: "name,..."; server: uint8 id + types
S    control package start                   server: uint8 accepted
P    control package pause                   server: uint8 accepted
U    data package                            uint8 recipe id + the recipe's values, packed
M    text message                            uint8 len, message, uint8 len, source, uint8 level
===  ======================================  ===============================================

Only the variables listed in :data:`OUTPUT_TYPES` / :data:`INPUT_TYPES` are known; any other
name is answered ``NOT_FOUND`` like the real controller does.
"""

from __future__ import annotations

import re
import socket
import struct

__all__ = [
    "HEADER",
    "INPUT_TYPES",
    "OUTPUT_TYPES",
    "Recipe",
    "input_type",
    "output_type",
    "pack_message",
    "read_message",
]

HEADER = struct.Struct(">HB")

V_PROTOCOL, V_CONTROLLER = ord("V"), ord("v")
SETUP_OUTPUTS, SETUP_INPUTS = ord("O"), ord("I")
START, PAUSE, DATA, TEXT = ord("S"), ord("P"), ord("U"), ord("M")

#: struct format of each RTDE type (big-endian, packed one after another in a data package).
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}

#: Controller outputs (RTDE guide, "Robot controller outputs") that the virtual UR serves.
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    **{n: "VECTOR6D" for n in (
        "target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
        "actual_qd", "actual_current", "joint_control_output", "actual_TCP_pose",
        "actual_TCP_speed", "actual_TCP_force", "target_TCP_pose", "target_TCP_speed",
        "joint_temperatures", "actual_joint_voltage", "ft_raw_wrench", "actual_current_window",
        "actual_current_as_torque", "tcp_offset", "target_current_window")},
    **{n: "DOUBLE" for n in (
        "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
        "actual_main_voltage", "actual_robot_voltage", "actual_robot_current",
        "standard_analog_input0", "standard_analog_input1", "standard_analog_output0",
        "standard_analog_output1", "io_current", "tool_analog_input0", "tool_analog_input1",
        "tool_output_current", "tool_temperature", "payload", "speed_scaling_combined")},
    "actual_tool_accelerometer": "VECTOR3D",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "joint_mode": "VECTOR6INT32",
    "robot_mode": "INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "tool_output_voltage": "INT32",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "runtime_state": "UINT32",
    "analog_io_types": "UINT32",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "script_control_line": "UINT32",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "actual_digital_input_bits": "UINT64",
    "actual_digital_output_bits": "UINT64",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
}

#: Controller inputs (RTDE guide, "Robot controller inputs").
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def _register_type(name: str, direction: str) -> str | None:
    m = _REGISTER.match(name)
    if not m:
        return None
    kind, index = m.group(2), int(m.group(3))
    if kind in ("int", "double") and not 0 <= index <= 47:
        return None
    if kind == "bit" and not 64 <= index <= 127:
        return None
    if direction == "in" and m.group(1) != "input":
        return None
    return _REGISTER_TYPES[kind]


def output_type(name: str) -> str:
    """RTDE type of an output variable; registers of both directions can be read."""
    return OUTPUT_TYPES.get(name) or _register_type(name, "out") or "NOT_FOUND"


def input_type(name: str) -> str:
    """RTDE type of an input variable (only ``input_*`` registers may be written)."""
    return INPUT_TYPES.get(name) or _register_type(name, "in") or "NOT_FOUND"


class Recipe:
    """An output or input recipe: its id, variable names and the struct that packs them."""

    def __init__(self, recipe_id: int, names: list[str], types: list[str],
                 frequency: float = 0.0) -> None:
        self.id, self.names, self.types, self.frequency = recipe_id, names, types, frequency
        self.valid = "NOT_FOUND" not in types and "IN_USE" not in types
        fmt = ">" + "".join(TYPE_FORMATS[t] for t in types) if self.valid else ">"
        self.struct = struct.Struct(fmt)
        self._widths = [_width(t) for t in types]

    def pack(self, values: dict) -> bytes:
        flat: list = []
        for name, width in zip(self.names, self._widths):
            v = values[name]
            if width == 1:
                flat.append(v)
            else:
                flat.extend(v)
        return pack_message(DATA, bytes([self.id]) + self.struct.pack(*flat))

    def unpack(self, body: bytes) -> dict:
        # ur_rtde fills only the registers a command uses (a shorter package than its recipe):
        # the rest keep zero, as the controller's registers would keep their last value.
        if len(body) < self.struct.size:
            body = body + bytes(self.struct.size - len(body))
        flat = self.struct.unpack(body[: self.struct.size])
        out, i = {}, 0
        for name, width in zip(self.names, self._widths):
            out[name] = flat[i] if width == 1 else list(flat[i: i + width])
            i += width
        return out


def _width(rtde_type: str) -> int:
    fmt = TYPE_FORMATS.get(rtde_type, "")
    return int(fmt[:-1]) if len(fmt) > 1 else 1


def pack_message(msg_type: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), msg_type) + payload


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return bytes(buf)


def read_message(sock: socket.socket) -> tuple[int, bytes]:
    """Read one RTDE message: ``(type, payload)``. Raises ConnectionError on EOF."""
    size, msg_type = HEADER.unpack(_recv_exact(sock, HEADER.size))
    if size < HEADER.size:
        raise ConnectionError(f"bad RTDE header size {size}")
    return msg_type, _recv_exact(sock, size - HEADER.size)
