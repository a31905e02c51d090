"""Start ``python -m admitsim.virtual_ur`` as a child process on a free loopback address.

ur_rtde connects only to the controller's fixed ports (30004, 29999, 30003, 63352), so
several virtual controllers keep apart by binding different 127.x.y.z addresses. Used by the
tests and by ``python -m runners.bench``.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["PORTS", "VirtualURProcess", "free_loopback"]

#: The UR controller's ports the virtual UR serves: RTDE, dashboard, script, Robotiq URCap.
PORTS = (30004, 29999, 30003, 63352)
_REPO = Path(__file__).resolve().parents[2]


def free_loopback() -> str:
    """A 127.x.y.z address whose controller ports are all free."""
    rnd = random.Random(os.getpid() * 1000 + time.time_ns() % 1000)
    for _ in range(50):
        host = f"127.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}.{rnd.randint(2, 254)}"
        try:
            for port in PORTS:
                with socket.socket() as s:
                    s.bind((host, port))
            return host
        except OSError:
            continue
    raise RuntimeError("no free loopback address")


class VirtualURProcess:
    """``python -m admitsim.virtual_ur`` as a child process on a free loopback address.

    Parameters
    ----------
    *args : str
        Extra command-line arguments (``--fault ...``, scene overrides).
    robot : str
        ``"pybullet"`` or ``module:factory`` (the tests use ``tests.fakes:FakeBackend``).
    log_dir : path, optional
        Where the controller keeps the control scripts it receives.
    """

    def __init__(self, *args: str, robot: str = "pybullet", log_dir: Path | None = None) -> None:
        self.host = free_loopback()
        cmd = [sys.executable, "-m", "admitsim.virtual_ur", "--host", self.host, "--robot", robot,
               "--exit-with-parent"]
        if log_dir is not None:
            cmd += ["--log-dir", str(log_dir)]
        # Its standard input is a pipe from this process: when this one ends, however it
        # ends (a test run killed at its time limit), the controller sees end-of-file and stops
        # instead of running its 500 Hz loop on for ever.
        self.proc = subprocess.Popen(cmd + list(args), cwd=_REPO, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        line = self.proc.stdout.readline()
        if "ready" not in line:
            self.stop()
            raise RuntimeError(f"virtual UR did not start: {line!r}")

    def dashboard(self, line: str) -> str:
        """Send one dashboard command and return the answer."""
        with socket.create_connection((self.host, 29999), timeout=5) as s:
            f = s.makefile("rb")
            f.readline()
            s.sendall((line + "\n").encode())
            return f.readline().decode().strip()

    def status(self) -> dict:
        return json.loads(self.dashboard("virtual status"))

    def events(self) -> list[tuple[float, str, str]]:
        """The controller's event log: (time s, what, detail), oldest first."""
        return [tuple(e) for e in json.loads(self.dashboard("virtual events"))]

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> VirtualURProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
