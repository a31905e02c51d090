"""The RTDE server (30004): the handshake, the recipes, and the outputs of each cycle.

The wire format is :mod:`admitsim.virtual_ur.rtde_protocol`. :func:`serve_rtde` answers one
client's control messages and hands its input packages (the control script's registers) to
the controller; :func:`outputs` computes every output the controller serves from the arm's
observation, with the controller's conventions:

* ``actual_TCP_force``: the arm's base-frame wrench with the gripper in it, torque about the
  TCP, minus the gravity wrench of the payload set by ``set_payload`` (its weight ``m g``,
  and its torque about the TCP ``(R (cog - d)) x m g``, with ``cog`` and the TCP offset ``d``
  both in the flange frame, as the real controller takes them: it removes the set
  payload's static gravity and nothing else that is distal, so the payload's inertia and
  anything it touches stay in the reading, torque included), minus the offset taken by
  ``zero_ftsensor``.
* ``ft_raw_wrench``: the same wrench with no payload compensation and no zeroing, in the tool
  flange frame and with its torque about the flange (the sensor's own point; the backend
  moves it to the TCP, :data:`admitsim.backends.rtde_backend.RAW_WRENCH_FRAME`):
  ``tau_flange = tau_tcp + d x f``.
* ``tcp_offset``: the TCP's offset from the flange (:attr:`VirtualUR.tcp_offset`).
* ``actual_tool_accelerometer``: the arm's ``accel_base`` rotated into the flange frame
  (+9.81 m/s² along the up direction at rest).

:func:`publish` sends each started client its recipes at their own frequencies.
"""

from __future__ import annotations

import logging
import re
import struct
from typing import TYPE_CHECKING

import numpy as np

from admitsim.backends.rtde_backend import move_torque
from admitsim.frames import GRAVITY_BASE, rotvec_to_matrix
from admitsim.virtual_ur import rtde_protocol as rp
from admitsim.virtual_ur.constants import (
    BIT_ESTOP,
    BIT_NORMAL,
    BIT_POWER_ON,
    BIT_PROGRAM_RUNNING,
    BIT_PROTECTIVE,
    BIT_ROBOT_ESTOP,
    CONTROLLER_VERSION,
    ROBOT_MODE_RUNNING,
    RUNTIME_PLAYING,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
)

if TYPE_CHECKING:
    from admitsim.virtual_ur.controller import VirtualUR, _Conn

__all__ = ["outputs", "publish", "serve_rtde"]

log = logging.getLogger("admitsim.virtual_ur")
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def serve_rtde(vur: VirtualUR, conn: _Conn) -> None:
    """One RTDE client: control messages answered, input packages applied, until it leaves."""
    sock = conn.sock
    next_id = 1
    while not vur.stopping:
        msg_type, body = rp.read_message(sock)
        if vur.link_down():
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
            conn.send(rp.pack_message(rp.SETUP_OUTPUTS, bytes([recipe.id if recipe.valid else 0])
                                      + ",".join(types).encode()))
        elif msg_type == rp.SETUP_INPUTS:
            names = [n for n in body.decode().split(",") if n]
            types = [rp.input_type(n) for n in names]
            recipe = rp.Recipe(next_id, names, types)
            if recipe.valid:
                conn.inputs[recipe.id] = recipe
                next_id += 1
            conn.send(rp.pack_message(rp.SETUP_INPUTS, bytes([recipe.id if recipe.valid else 0])
                                      + ",".join(types).encode()))
        elif msg_type == rp.START:
            conn.started = bool(conn.outputs) or bool(conn.inputs)
            conn.next_send = {r.id: vur.t for r in conn.outputs}
            conn.send(rp.pack_message(rp.START, bytes([1 if conn.started else 0])))
        elif msg_type == rp.PAUSE:
            conn.started = False
            conn.send(rp.pack_message(rp.PAUSE, bytes([1])))
        elif msg_type == rp.DATA:
            recipe = conn.inputs.get(body[0])
            if recipe is not None:
                vur.on_inputs(recipe.unpack(body[1:]))
        elif msg_type == rp.TEXT:
            pass
        else:
            log.warning("virtual UR: unknown RTDE message type %r", msg_type)


def outputs(vur: VirtualUR, record: bool = False) -> dict:
    """Every RTDE output the virtual UR serves, for the current observation.

    ``record`` keeps the payload-compensated wrench for ``zero_ftsensor``'s window.
    """
    o = vur.obs
    backend = vur.backend
    wrench_raw = np.asarray(o.wrench_base, dtype=float).copy()
    if not backend.wrench_includes_gripper:
        wrench_raw[:3] += backend.gripper_mass_kg * GRAVITY_BASE
    if vur.t < vur.spike_until:
        wrench_raw = wrench_raw + vur.spike
    wrench_raw[2] += vur.ft_fault_offset_z
    rot = rotvec_to_matrix(o.tcp_pose[3:])
    d_base = rot @ vur.tcp_offset[:3]  # flange -> TCP, base frame
    weight = vur.payload_mass * GRAVITY_BASE
    comp = wrench_raw.copy()
    comp[:3] -= weight
    # The payload's gravity torque about the TCP: its lever from the TCP, not the flange,
    # crossed with m g (in floats: np.cross costs up to 0.17 ms a cycle on a loaded machine).
    lx, ly, lz = (rot @ vur.payload_cog - d_base).tolist()
    wx, wy, wz = weight.tolist()
    comp[3:] -= (ly * wz - lz * wy, lz * wx - lx * wz, lx * wy - ly * wx)
    tcp_force = [float(x) for x in comp - vur.ft_offset]
    f_tool = rot.T @ wrench_raw[:3]
    tau_flange_tool = rot.T @ move_torque(wrench_raw, -d_base)[3:]
    raw_tool = [float(x) for x in np.concatenate([f_tool, tau_flange_tool])]
    if record:
        vur.recent_force.append(comp)
    if vur.ft_freeze:
        # A frozen sensor: the values of the moment of the fault, bit for bit, from now on.
        if vur.ft_frozen is None:
            vur.ft_frozen = (tcp_force, raw_tool)
        tcp_force, raw_tool = vur.ft_frozen
    status = (1 << BIT_POWER_ON) if vur.robot_mode == ROBOT_MODE_RUNNING else 0
    if vur.runtime_state == RUNTIME_PLAYING:
        status |= 1 << BIT_PROGRAM_RUNNING
    if vur.safety_mode == SAFETY_NORMAL:
        sbits = 1 << BIT_NORMAL
    elif vur.safety_mode == SAFETY_PROTECTIVE_STOP:
        sbits = 1 << BIT_PROTECTIVE
    else:
        sbits = (1 << BIT_ROBOT_ESTOP) | (1 << BIT_ESTOP)
    q = [float(v) for v in o.q]
    zeros6 = [0.0] * 6
    return {
        "timestamp": vur.t,
        "actual_q": q, "target_q": q, "actual_qd": zeros6, "target_qd": zeros6,
        "target_qdd": zeros6, "actual_current": zeros6, "target_current": zeros6,
        "target_moment": zeros6, "joint_control_output": zeros6,
        "actual_TCP_pose": [float(x) for x in o.tcp_pose],
        "target_TCP_pose": [float(x) for x in o.tcp_pose],
        "actual_TCP_speed": [float(x) for x in o.tcp_twist],
        "target_TCP_speed": [float(x) for x in vur.v_cmd],
        "actual_TCP_force": tcp_force,
        "ft_raw_wrench": raw_tool,
        # Tool-frame values are derived from the base-frame ones and the pose, so that they
        # are consistent whatever the arm backend reports in its own tool fields.
        "actual_tool_accelerometer": [float(x) for x in rot.T @ o.accel_base],
        "joint_temperatures": [30.0] * 6, "actual_joint_voltage": [48.0] * 6,
        "actual_current_window": zeros6, "actual_current_as_torque": zeros6,
        "target_current_window": zeros6,
        "tcp_offset": [float(x) for x in vur.tcp_offset],
        "actual_execution_time": 0.1, "speed_scaling": 1.0, "speed_scaling_combined": 1.0,
        "target_speed_fraction": 1.0, "actual_momentum": 0.0, "actual_main_voltage": 48.0,
        "actual_robot_voltage": 48.0, "actual_robot_current": 1.0,
        "standard_analog_input0": 0.0, "standard_analog_input1": 0.0,
        "standard_analog_output0": 0.0, "standard_analog_output1": 0.0, "io_current": 0.0,
        "tool_analog_input0": 0.0, "tool_analog_input1": 0.0, "tool_output_current": 0.0,
        "tool_temperature": 30.0, "payload": vur.payload_mass,
        "payload_cog": [float(x) for x in vur.payload_cog], "payload_inertia": zeros6,
        "elbow_position": [0.0] * 3, "elbow_velocity": [0.0] * 3,
        "joint_mode": [253] * 6, "robot_mode": vur.robot_mode,
        "safety_mode": vur.safety_mode, "safety_status": vur.safety_mode,
        "tool_output_voltage": 24, "robot_status_bits": status, "safety_status_bits": sbits,
        "runtime_state": vur.runtime_state, "analog_io_types": 0, "tool_mode": 0,
        "tool_analog_input_types": 0, "script_control_line": 0,
        "output_bit_registers0_to_31": 0, "output_bit_registers32_to_63": 0,
        "input_bit_registers0_to_31": 0, "input_bit_registers32_to_63": 0,
        "actual_digital_input_bits": 0, "actual_digital_output_bits": 0,
        "tool_output_mode": 0, "tool_digital_output0_mode": 0, "tool_digital_output1_mode": 0,
    }


def _value(vur: VirtualUR, values: dict, name: str):
    if name in values:
        return values[name]
    m = _REGISTER.match(name)
    if m:
        idx = int(m.group(3))
        if m.group(1) == "output":
            return (vur.out_int[idx] if m.group(2) == "int"
                    else vur.out_double[idx] if m.group(2) == "double" else False)
        default = 0 if m.group(2) == "int" else 0.0 if m.group(2) == "double" else False
        return vur.in_regs.get(name, default)
    raise KeyError(name)


def publish(vur: VirtualUR, values: dict) -> None:
    """Send every started client the recipes that are due (each at its own frequency)."""
    if vur.link_down():
        return
    for conn in vur.connections("rtde"):
        if not conn.started:
            continue
        for recipe in conn.outputs:
            if vur.t + 1e-9 < conn.next_send.get(recipe.id, 0.0):
                continue
            if recipe.frequency > 0:
                conn.next_send[recipe.id] = max(conn.next_send.get(recipe.id, 0.0)
                                                + 1.0 / recipe.frequency, vur.t)
            try:
                conn.send(recipe.pack({n: _value(vur, values, n) for n in recipe.names}))
            except OSError:
                vur.drop(conn)
                break
