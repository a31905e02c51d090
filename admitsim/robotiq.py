"""A client of the Robotiq URCap's gripper socket (TCP port 63352), for the 2F-140.

The URCap speaks lines of text: ``SET VAR n [VAR n ...]`` answered ``ack``, ``GET VAR``
answered ``VAR value``. Variables used here: ``ACT`` (activate), ``GTO`` (go to the requested
position), ``POS`` (requested position, 0 = open .. 255 = closed), ``SPE`` (speed 0..255),
``FOR`` (force 0..255), and for reading ``POS`` (actual position), ``PRE`` (echo of the
requested position), ``OBJ`` (object detection: 0 moving, 1 stopped on an object while
opening, 2 stopped on an object while closing, 3 at the requested position with no object),
``STA`` (3 = activated).

A motion has ended when ``PRE`` equals the request (the gripper has taken it) and ``OBJ`` has
left 0 (:meth:`RobotiqGripper.wait`): before ``PRE`` matches, ``OBJ`` may still describe the
previous motion.

Every call has a timeout; a lost or silent socket raises :class:`GripperError` with one line.
"""

from __future__ import annotations

import socket
import time

__all__ = ["STROKE_M", "GripperError", "ObjectStatus", "RobotiqGripper", "opening_m"]

PORT = 63352
#: Robotiq 2F-140 stroke, m.
STROKE_M = 0.140


class GripperError(RuntimeError):
    """The gripper socket failed or answered something unexpected (one line)."""


class ObjectStatus:
    """Values of ``OBJ`` (Robotiq manual, gOBJ)."""

    MOVING, DETECTED_OPENING, DETECTED_CLOSING, AT_POSITION = 0, 1, 2, 3


def opening_m(position: int) -> float:
    """Finger opening (m) of a 2F-140 at a Robotiq position 0 (open) .. 255 (closed)."""
    return STROKE_M * (1.0 - max(0, min(255, position)) / 255.0)


class RobotiqGripper:
    """A Robotiq gripper behind the URCap socket.

    Parameters
    ----------
    host : str
        The robot's address (the URCap serves the socket on the controller).
    port : int
        63352 on a real robot.
    timeout_s : float
        Connect and reply timeout of each call.
    """

    def __init__(self, host: str, port: int = PORT, timeout_s: float = 2.0) -> None:
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""

    # ------------------------------------------------------------------ plumbing

    def connect(self) -> RobotiqGripper:
        try:
            self._sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as err:
            raise GripperError(f"cannot reach the Robotiq URCap at {self.host}:{self.port}: "
                               f"{err.strerror or err}") from None
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return self

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)  # wakes a recv() blocked in another thread
            except OSError:
                pass
            sock.close()

    def __enter__(self) -> RobotiqGripper:
        return self.connect() if self._sock is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    def _request(self, line: str, lock=None, still=None) -> str | None:
        """Send one line and return the reply. With ``lock`` (a ``threading.Lock``), the line
        is written while holding it, and only if ``still()`` then holds (else None, nothing
        sent): a thread that takes the same lock knows that no such line is being written."""
        sock = self._sock  # one reference: close() from another thread may clear the attribute
        if sock is None:
            raise GripperError("gripper not connected")
        data = (line + "\n").encode()
        try:
            if lock is None:
                sock.sendall(data)
            else:
                with lock:
                    if still is not None and not still():
                        return None
                    sock.sendall(data)
            while b"\n" not in self._buf:
                chunk = sock.recv(1024)
                if not chunk:
                    raise GripperError(f"gripper socket closed after {line!r}")
                self._buf += chunk
        except TimeoutError:
            raise GripperError(f"no reply from the gripper to {line!r} within "
                               f"{self.timeout_s:g} s") from None
        except OSError as err:
            raise GripperError(f"gripper socket error on {line!r}: {err}") from None
        reply, _, self._buf = self._buf.partition(b"\n")
        return reply.decode(errors="replace").strip()

    def set(self, **variables: int) -> None:
        """``SET VAR n ...`` (one line, answered ``ack``)."""
        self._set(variables)

    def _set(self, variables: dict[str, int], lock=None, still=None) -> bool:
        """``set``, written under ``lock`` if ``still()`` holds (:meth:`_request`); whether
        it was sent."""
        line = "SET " + " ".join(f"{k.upper()} {int(v)}" for k, v in variables.items())
        reply = self._request(line, lock, still)
        if reply is None:
            return False
        if reply != "ack":
            raise GripperError(f"gripper refused {line!r}: {reply!r}")
        return True

    def get(self, var: str) -> int:
        """``GET VAR`` -> its integer value."""
        var = var.upper()
        reply = self._request(f"GET {var}")
        name, _, value = reply.partition(" ")
        if name != var:
            raise GripperError(f"unexpected reply to GET {var}: {reply!r}")
        try:
            return int(value)
        except ValueError:
            raise GripperError(f"unexpected reply to GET {var}: {reply!r}") from None

    # ------------------------------------------------------------------ gripper

    def activate(self, timeout_s: float = 5.0) -> None:
        """Activate (``ACT 1``) and wait until the gripper reports ``STA 3``."""
        if self.get("STA") == 3:
            return
        self.set(act=1)
        deadline = time.monotonic() + timeout_s
        while self.get("STA") != 3:
            if time.monotonic() > deadline:
                raise GripperError(f"gripper not activated within {timeout_s:g} s")
            time.sleep(0.02)

    def move(self, position: int, speed: int = 255, force: int = 100, *, lock=None,
             still=None) -> bool:
        """Start a move to ``position`` (0 open .. 255 closed) with speed and force 0..255.

        One line, ``SET SPE s FOR f POS p GTO 1``: with ``GTO`` already 1 a new ``POS``
        starts the motion (the manual), so the speed and force come first and no second line
        is needed to start it. With ``lock`` and ``still`` the line is written only if
        ``still()`` holds while ``lock`` is held (:meth:`_request`). Returns whether it was
        sent, at once; :meth:`wait` waits for the end of the motion.
        """
        for name, v in (("position", position), ("speed", speed), ("force", force)):
            if not 0 <= int(v) <= 255:
                raise ValueError(f"{name} must be 0..255, got {v}")
        # "for" is a keyword: the variables as a dict, in the order they are written.
        return self._set({"spe": speed, "for": force, "pos": position, "gto": 1}, lock, still)

    def wait(self, position: int, timeout_s: float = 10.0, poll_s: float = 0.01) -> tuple[int, int]:
        """Wait for the end of a motion to ``position``: ``PRE`` equal to it, then ``OBJ``
        other than 0. Returns ``(POS, OBJ)``; GripperError if it has not ended in time."""
        deadline = time.monotonic() + timeout_s
        while self.get("PRE") != position:
            if time.monotonic() > deadline:
                raise GripperError(f"gripper did not take the request POS {position} within "
                                   f"{timeout_s:g} s")
            time.sleep(poll_s)
        while (obj := self.object_status()) == ObjectStatus.MOVING:
            if time.monotonic() > deadline:
                raise GripperError(f"gripper still moving to POS {position} after {timeout_s:g} s")
            time.sleep(poll_s)
        return self.position(), obj

    def open(self, speed: int = 255, force: int = 100) -> None:
        self.move(0, speed, force)

    def close_fingers(self, speed: int = 255, force: int = 100) -> None:
        self.move(255, speed, force)

    def position(self) -> int:
        """Actual position, 0 (open) .. 255 (closed)."""
        return self.get("POS")

    def object_status(self) -> int:
        """``OBJ``: see :class:`ObjectStatus`."""
        return self.get("OBJ")

    def object_detected(self) -> bool:
        return self.object_status() in (ObjectStatus.DETECTED_OPENING,
                                        ObjectStatus.DETECTED_CLOSING)
