"""The Robotiq 2F-140 behind its URCap's socket (63352), as the Robotiq manual states it.

The URCap serves the gripper's registers as lines of text: ``SET VAR n [VAR n ...]`` answered
``ack``, ``GET VAR`` answered ``VAR n``, ``?`` for anything it does not understand. Registers
(Robotiq 2F-85/140 manual, "Control logic"): requests ``ACT`` (activate), ``GTO`` (go to the
requested position), ``POS`` (requested position, 0 open .. 255 closed), ``SPE``, ``FOR``
(0..255); status ``STA`` (0 reset, 1 activating, 3 active), ``PRE`` (echo of the requested
position), ``POS`` (actual position), ``OBJ``, ``FLT``.

``OBJ`` as the manual defines it, which is what a client waits on:

* 0: the fingers move towards the requested position (from the moment a new ``GTO`` or, with
  ``GTO`` 1, a new ``POS`` is accepted: a client that reads ``PRE`` equal to its request and
  then ``OBJ`` sees 0 until the motion ends);
* 1: the fingers stopped on an object while opening, before the requested position;
* 2: the fingers stopped on an object while closing, before the requested position;
* 3: the fingers are at the requested position (no object, or the object was lost).

:class:`VirtualGripper` models the fingers: any position is reached at the commanded speed
(the 2F-140's 30..250 mm/s for ``SPE`` 0..255, linear), partial positions included. Objects
come from the arm: its fingers are told ``close`` or ``open`` when a motion starts in that
direction, and where the arm reports an object held (``GripperState.object_detected``, the
PyBullet scene's grasp) the model's fingers stop on it, at its width, ``OBJ 2``. An object of the
stand-in's own (``virtual gripper object MM`` on the dashboard: a width between the fingers)
stops them from either side, ``OBJ 2`` closing onto it and ``OBJ 1`` opening against it.

The arm's fingers know only open and close: in the PyBullet scene a partial target's
fingers travel to the end of their stroke (or onto what is between them) while the URCap
reports the model's position.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from admitsim.backends.base import GripperState

if TYPE_CHECKING:
    from admitsim.virtual_ur.controller import VirtualUR, _Conn

__all__ = ["ACTIVATION_S", "SPEED_RANGE_MPS", "STROKE_M", "VirtualGripper", "serve_gripper"]

STROKE_M = 0.140  # Robotiq 2F-140
#: m/s of the finger gap at SPE 0 and 255 (2F-140 datasheet: closing speed 30-250 mm/s).
SPEED_RANGE_MPS = (0.030, 0.250)
#: s from ``ACT 1`` to ``STA 3`` (the real gripper's calibration stroke takes longer; the
#: fingers are not moved by it here).
ACTIVATION_S = 0.3
#: m: the model's fingers have reached the arm's held object when within this of it.
_CONTACT_TOL_M = 0.002
#: Registers ``SET`` accepts and ignores (the URCap's other settings).
_IGNORED = ("ATR", "ARD", "LBP", "LRD", "LBL", "LGN", "MSC", "MOD")
FLT_ACTIVATION_NEEDED = 5  # manual: action delayed, activation must be completed first


def _counts(opening_m: float) -> float:
    return 255.0 * (1.0 - opening_m / STROKE_M)


def _opening(counts: float) -> float:
    return STROKE_M * (1.0 - counts / 255.0)


class VirtualGripper:
    """The gripper's registers and fingers (see the module docstring).

    Parameters
    ----------
    opening_m : float
        Finger opening at start (the arm's), m.

    Attributes
    ----------
    obstacle_m : float or None
        Width of an object of the stand-in's own between the fingers, m.
    """

    def __init__(self, opening_m: float = STROKE_M) -> None:
        self.act = self.gto = self.pre = self.spe = self.force = self.flt = 0
        self.sta = 0
        self.pos = min(255.0, max(0.0, _counts(opening_m)))  # actual position, counts (float)
        self.obj = 3
        self.moving = False
        self.obstacle_m: float | None = None
        self._activate_at: float | None = None
        self._arm_cmd: str | None = None  # the last open/close the arm's fingers were told
        self._pending_arm: str | None = None
        self._held_by_arm = False
        self.events: list[tuple[str, str]] = []  # (what, detail), drained by the controller

    # ------------------------------------------------------------------ the text protocol

    def request(self, line: str, t: float) -> str:
        """The URCap's answer to one line, at controller time ``t`` (s)."""
        parts = line.split()
        if len(parts) < 2 or parts[0] not in ("SET", "GET"):
            return "?"
        if parts[0] == "GET":
            if len(parts) != 2:
                return "?"
            value = self.get(parts[1])
            return "?" if value is None else f"{parts[1]} {value}"
        pairs = parts[1:]
        if len(pairs) % 2:
            return "?"
        try:
            values = [(var, int(val)) for var, val in zip(pairs[::2], pairs[1::2])]
        except ValueError:
            return "?"
        if any(var not in ("ACT", "GTO", "POS", "SPE", "FOR", *_IGNORED) for var, _ in values):
            return "?"
        for var, n in values:
            self._set(var, n, t)
        return "ack"

    def get(self, var: str) -> int | None:
        """A status register's value, or None for an unknown one."""
        return {"ACT": self.act, "GTO": self.gto, "STA": self.sta, "PRE": self.pre,
                "POS": round(self.pos), "OBJ": self.obj, "FLT": self.flt,
                "SPE": self.spe, "FOR": self.force}.get(var)

    def _set(self, var: str, n: int, t: float) -> None:
        n = max(0, min(255, n))
        if var == "ACT":
            if n == 1 and self.act == 0:
                self.sta, self._activate_at = 1, t + ACTIVATION_S
            elif n == 0:  # reset: the gripper stops and forgets its activation
                self.sta, self.gto, self.moving, self._activate_at = 0, 0, False, None
            self.act = 1 if n else 0
        elif var == "POS":
            changed = n != self.pre
            self.pre = n
            if self.gto == 1 and changed:
                self._start()
        elif var == "GTO":
            rising = n == 1 and self.gto == 0
            self.gto = 1 if n else 0
            if n == 0:
                self.moving = False
            elif rising or not self.moving:
                self._start()
        elif var == "SPE":
            self.spe = n
        elif var == "FOR":
            self.force = n

    def _start(self) -> None:
        """A new motion towards PRE: OBJ 0 at once, before any finger moves."""
        if self.sta != 3:
            self.flt = FLT_ACTIVATION_NEEDED
            return
        self.flt = 0
        self.moving, self.obj, self._held_by_arm = True, 0, False
        target, now = _opening(self.pre), _opening(self.pos)
        if target == now:
            return  # already there: OBJ 3 on the next step, the arm's fingers left alone
        direction = "close" if target < now else "open"
        if direction != self._arm_cmd:
            self._pending_arm = self._arm_cmd = direction
        self.events.append(("gripper", f"{direction} to POS {self.pre} at SPE {self.spe}"))

    # ------------------------------------------------------------------ the fingers

    def speed_mps(self) -> float:
        """Finger-gap speed at the present ``SPE``, m/s."""
        lo, hi = SPEED_RANGE_MPS
        return lo + (hi - lo) * self.spe / 255.0

    def step(self, dt: float, t: float, arm: GripperState) -> str | None:
        """Advance the fingers by ``dt`` (s) at controller time ``t``.

        Returns the command for the arm's fingers (``"open"``, ``"close"`` or None).
        """
        if self._activate_at is not None and t >= self._activate_at:
            self.sta, self._activate_at = 3, None
            self.events.append(("gripper", "activated"))
        if self._held_by_arm and not arm.object_detected:
            # The manual: OBJ 3 also means "object lost": the fingers go on to the request.
            self.moving, self.obj, self._held_by_arm = True, 0, False
            self.events.append(("gripper", "object lost"))
        cmd, self._pending_arm = self._pending_arm, None
        if not self.moving:
            return cmd
        old = _opening(self.pos)
        target = _opening(self.pre)
        closing = target < old
        step = self.speed_mps() * dt
        new = max(target, old - step) if closing else min(target, old + step)
        stop, obj = None, 3
        w = self.obstacle_m
        if w is not None and closing and old >= w > new:
            stop, obj = w, 2
        elif w is not None and not closing and old <= w < new:
            stop, obj = w, 1
        elif closing and arm.object_detected and new <= arm.opening_m + _CONTACT_TOL_M:
            # The fingers are on the arm's object: they stop at its width (a little back, if
            # the model ran ahead of slower simulated fingers).
            stop, obj = max(arm.opening_m, target), 2
            self._held_by_arm = True
        elif new == target:
            stop = target
        if stop is None:
            self.pos = _counts(new)
            return cmd
        self.pos = min(255.0, max(0.0, _counts(stop)))
        self.moving, self.obj = False, obj
        self.events.append(("gripper", f"stopped at POS {round(self.pos)}, OBJ {obj}"))
        return cmd

    def state(self) -> dict:
        """For ``virtual status``."""
        return {"sta": self.sta, "pre": self.pre, "pos": round(self.pos), "obj": self.obj,
                "moving": self.moving, "opening_m": _opening(self.pos),
                "obstacle_m": self.obstacle_m}


def serve_gripper(vur: VirtualUR, conn: _Conn) -> None:
    """One URCap client: one answer per line."""
    f = conn.sock.makefile("rb")
    for raw in f:
        line = raw.decode(errors="replace").strip()
        if line:
            with vur.lock:
                reply = vur.gripper.request(line, vur.t)
                vur.drain_gripper_events()
            conn.send((reply + "\n").encode())
