"""Faults the virtual UR can play, and their one-line syntax.

``KIND[=TARGET][@DELAY][:MAGNITUDE[:DURATION]]``, given as ``--fault`` on the command line or
at run time as ``virtual fault ...`` on the dashboard port. ``DELAY`` (s) counts from the
start of the next control script (``@boot``: at once, before any script, for faults that the
backend's read-only checks must see). What each kind does is in :data:`FAULT_KINDS`; the
controller applies them (:meth:`admitsim.virtual_ur.controller.VirtualUR.inject`).

Examples: ``protective_stop@4``, ``force_spike@5:90:0.3``, ``torque_spike@2:15:0.3``,
``drop_connection@4::2``, ``hang=setPayload``, ``hang=speedL@1``, ``ft_frozen@1``, ``ft_frozen@boot``,
``zero_ignored:-14.7``, ``stall@1``, ``close_socket@1``, ``close_socket@1::0``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["FAULT_KINDS", "HANG_TARGETS", "Fault", "parse_fault"]

#: Every fault kind, with what the virtual UR does when it fires.
FAULT_KINDS: dict[str, str] = {
    "protective_stop": "a protective stop: the program pauses, the arm brakes",
    "estop": "an emergency stop: the program stops, the arm brakes",
    "drop_connection": "a dead RTDE link for DURATION s (default 2): nothing passes either way",
    "force_spike": "MAGNITUDE N (default 100) along base +z in the FT outputs for DURATION s "
                   "(default 0.3)",
    "torque_spike": "MAGNITUDE N·m (default 15) about base +x in the FT outputs for DURATION s "
                    "(default 0.3): a pure couple, the same about the TCP and the flange (a "
                    "person levering the payload)",
    "hang": "the control script never acknowledges the ur_rtde call TARGET, nor anything "
            "after it; the program keeps running and the arm keeps its last speed",
    "ft_frozen": "the FT outputs (actual_TCP_force, ft_raw_wrench) repeat their present "
                 "value, bit for bit, forever",
    "zero_ignored": "the FT sensor gains an offset of MAGNITUDE N along base z (default "
                    "-14.7) that zeroFtSensor acknowledges but does not remove",
    "stall": "the arm stops following: speedL is acknowledged, the arm stands still, the "
             "RTDE stream goes on",
    "close_socket": "the controller closes every RTDE connection and refuses new ones for "
                    "DURATION s (default 2; 0: accepts them at once)",
}

#: ``hang=TARGET``: the ur_rtde call, and the control-script command the script hangs in.
#: ``kickWatchdog`` writes 0 (no command) while a watchdog is set; ``isProgramRunning`` is
#: answered from the RTDE stream, so its hang is a script that never starts running.
HANG_TARGETS: dict[str, str] = {
    "setPayload": "set_payload",
    "zeroFtSensor": "zero_ft",
    "setWatchdog": "set_watchdog",
    "speedL": "speedl",
    "speedStop": "speed_stop",
    "stopScript": "stop_script",
    "kickWatchdog": "kick_watchdog",
    "isProgramRunning": "script_start",
}

_DEFAULTS = {"force_spike": (100.0, 0.3), "torque_spike": (15.0, 0.3),
             "drop_connection": (0.0, 2.0),
             "zero_ignored": (-14.7, 0.0), "close_socket": (0.0, 2.0)}


@dataclass
class Fault:
    """A fault to play ``delay_s`` after the next control script starts (``at_boot``: now).

    Attributes
    ----------
    kind : str
        A key of :data:`FAULT_KINDS`.
    delay_s : float
        s after the start of the next control script.
    magnitude : float
        N for ``force_spike`` and ``zero_ignored``, N·m for ``torque_spike``; unused
        otherwise.
    duration_s : float
        s for ``force_spike``, ``torque_spike``, ``drop_connection`` and ``close_socket``;
        unused otherwise.
    target : str
        ``hang`` only: the ur_rtde call never acknowledged (a key of :data:`HANG_TARGETS`).
    at_boot : bool
        Played at once, before any control script.
    """

    kind: str
    delay_s: float = 0.0
    magnitude: float = 0.0
    duration_s: float = 0.0
    target: str = ""
    at_boot: bool = False

    def describe(self) -> str:
        """One line for the event log."""
        what = f"{self.kind}={self.target}" if self.target else self.kind
        return f"{what} magnitude={self.magnitude:g} duration={self.duration_s:g}"


def parse_fault(text: str) -> Fault:
    """Parse ``KIND[=TARGET][@DELAY][:MAGNITUDE[:DURATION]]`` (see the module docstring).

    Raises
    ------
    ValueError
        With one line naming what is wrong and what is allowed.
    """
    head, _, rest = text.partition(":")
    spec, _, delay = head.partition("@")
    kind, _, target = spec.partition("=")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault {kind!r} (expected one of {', '.join(FAULT_KINDS)})")
    if kind == "hang":
        if target not in HANG_TARGETS:
            raise ValueError(f"hang needs a call: hang=NAME with NAME one of "
                             f"{', '.join(HANG_TARGETS)}, got {target!r}")
    elif target:
        raise ValueError(f"fault {kind!r} takes no '={target}'")
    at_boot = delay == "boot"
    mag, _, dur = rest.partition(":")
    d_mag, d_dur = _DEFAULTS.get(kind, (0.0, 0.0))
    try:
        return Fault(kind, 0.0 if at_boot else float(delay or 0.0), float(mag or d_mag),
                     float(dur or d_dur), target, at_boot)
    except ValueError:
        raise ValueError(f"fault {text!r}: DELAY, MAGNITUDE and DURATION must be numbers "
                         "(DELAY may be 'boot')") from None
