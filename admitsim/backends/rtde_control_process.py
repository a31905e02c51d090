"""ur_rtde's ``RTDEControlInterface`` in a process of its own, and the parent's handle on it.

Why a process: ur_rtde 1.6.5's control interface reconnects by itself after a socket error
and has no setting against it. Once it has reconnected, its receive thread never clears its
"reconnect" flag, and every ``reconnect()`` starts another receive thread from inside the
running one: against a controller that accepts the reconnection at once, a reconnection
storm that ended in a segmentation fault within seconds in 3 of 4 runs, and a
``disconnect()`` that deadlocked or crashed in 3 of 6. In the trial's own process that crash
took ``metrics.json`` with it. In a child process the parent can end it (SIGKILL) the moment
the link is lost: the storm dies with the child, and the parent, which never had the control
interface in its address space, stops the arm by the dashboard and writes its data.

The child (``python -P rtde_control_process.py --fd N``, this file run as a script: it imports
only the standard library and ``rtde_control``, not admitsim, numpy or Hydra, so it starts in
a fraction of a second and a crash in it touches nothing of the trial's) holds the control
interface and makes its calls one at a time, in the order they were sent. It ends

* when its standard input (a pipe from the parent, never written) reaches end-of-file: the
  parent has died, however it died (SIGKILL included), or closed it;
* at the first word ur_rtde prints of a lost connection (``Could not receive data from
  robot``, ``Lost connection to robot``, ``reconnecting``): it tells the parent, then kills
  itself, before ur_rtde's reconnection gets far (the parent kills it as well);
* when the parent kills it, or asks it to exit.

Why ``subprocess`` and not :mod:`multiprocessing`: "fork" copies a process that has threads
(the gripper's poller, the receive interface's); "spawn" and "forkserver" start the child by
importing the parent's main module again (``run.py``: Hydra and admitsim's command, 1.0-1.1 s
here at a light load, against 0.25 s for ``rtde_control`` alone) and would require every
script that builds a backend to guard its code with ``if __name__ == "__main__"``.
``subprocess`` also gives what the child needs without a ``preexec_fn`` (unsafe with
threads): its own process group, so that a terminal's Ctrl-C reaches only the trial, which
then stops the arm in order through the child; and its output descriptors, where ur_rtde
prints its connection errors.

The wire: a Unix socket pair of ``SOCK_SEQPACKET`` (one pickled tuple a packet: a message is
one system call each way, never split, never merged). Parent to child:
``(seq, name, args, mode)``, ``mode`` "call" (the parent waits for the answer, with a
deadline) or "send" (``speedL``, every 2 ms: the parent does not wait; the child
acknowledges it, and a run of queued sends of one name is collapsed to its newest, a
velocity command superseding the one before). Child to parent: ``("ready", pid)``,
``("fail", text)`` (no ur_rtde), ``("ret", seq, value)``, ``("err", seq, type, first line)``,
``("ack", seq, value)``, ``("lost", text)``.
"""

from __future__ import annotations

import collections
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import weakref

__all__ = ["LOSS_MARKERS", "ControlError", "ControlLost", "ControlProcess", "RobotTimeout"]

#: bytes: the largest message either way (a call's arguments, an answer: some hundred bytes).
MAX_MESSAGE = 1 << 16

#: Text ur_rtde 1.6.5's control interface prints on a socket error, before it reconnects by
#: itself (its receive thread and ``sendCommand``). Any of them means the link was lost.
#: (``RTDE - Socket disconnected`` is not one: an orderly ``disconnect()`` prints it too.)
LOSS_MARKERS = ("RTDEControlInterface: Could not receive data from robot",
                "RTDEControlInterface: Lost connection to robot",
                "RTDEControlInterface: Robot is disconnected, reconnecting",
                "Reconnecting...")


# ---------------------------------------------------------------------------- the parent's side


class RobotTimeout(Exception):
    """A call to the robot did not return within its deadline."""

    def __init__(self, call: str, timeout_s: float | None) -> None:
        super().__init__(f"{call} did not return within {timeout_s:g} s" if timeout_s is not None
                         else f"an earlier {call} has still not returned")
        self.call, self.timeout_s = call, timeout_s


class ControlLost(Exception):
    """The control process reported a lost connection, or ended: the link is lost."""


class ControlError(Exception):
    """ur_rtde raised in the control process (its type and first line)."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind


class ControlProcess:
    """The parent's handle on the child that holds ur_rtde's ``RTDEControlInterface``.

    Everything here runs in the caller's thread (the trial's): no thread of its own, so the
    500 Hz loop hands nothing over. Deadlines are measured here, in the parent, on its
    monotonic clock. ``call`` waits for its answer, interruptibly (Ctrl-C and SIGTERM reach
    the caller at once); ``send`` does not wait, and :meth:`overdue` names the oldest send
    unacknowledged for longer than ``send_timeout_s``. The child answers in the order it was
    asked, so a call made while sends are in flight is answered after them: it is given up
    as soon as one of them is overdue (the child is stuck in it), not only at its own
    deadline. Every answer that arrives is read by whichever of :meth:`poll`, :meth:`call`
    runs first.

    Parameters
    ----------
    host : str
        The robot's address (only in the child's command line, to tell it apart in ``ps``).
    send_timeout_s : float
        s a send may stay unacknowledged (``backend.command_timeout_s``).
    """

    def __init__(self, host: str, send_timeout_s: float) -> None:
        self.send_timeout_s = float(send_timeout_s)
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-P", os.path.abspath(__file__), "--fd", str(child.fileno()),
                 "--host", host],
                stdin=subprocess.PIPE, pass_fds=(child.fileno(),), close_fds=True,
                process_group=0)
        except BaseException:
            parent.close()
            raise
        finally:
            child.close()
        self.pid = self.proc.pid
        self._sock = parent
        self._poller = select.poll()
        self._poller.register(parent, select.POLLIN)
        self._seq = 0
        self._ready = False
        self.lost: str | None = None  # why the link is lost (then nothing is sent any more)
        self.refused: str | None = None  # a send the robot refused (ur_rtde returned false)
        self._pending: collections.deque = collections.deque()  # (seq, name, wall time sent)
        self._answers: dict[int, tuple] = {}
        self._awaited: int | None = None  # the call being waited for
        self.start_error: str | None = None
        self._hung: tuple[int, str] | None = None  # a call past its deadline, still unanswered
        self._finalizer = weakref.finalize(self, _reap, self.proc, parent)

    # ------------------------------------------------------------------ reading

    def _read_one(self) -> bool:
        """One message from the child if one has arrived (False if none, or the end)."""
        try:
            data = self._sock.recv(MAX_MESSAGE, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return False
        except OSError:
            self._ended()
            return False
        if not data:  # end-of-file: the child has ended
            self._ended()
            return False
        msg = pickle.loads(data)
        kind = msg[0]
        if kind == "ack":
            seq, value, name = msg[1], msg[2], None
            while self._pending and self._pending[0][0] <= seq:
                name = self._pending.popleft()[1]
            if value is False and self.refused is None:
                self.refused = name or "send"
        elif kind in ("ret", "err"):
            seq = msg[1]
            if self._hung is not None and self._hung[0] == seq:
                self._hung = None  # the hung call came back at last: the child is free again
            elif seq == self._awaited:
                self._answers[seq] = msg
            elif kind == "err" and self._pending and self._pending[0][0] <= seq:
                # A send that raised (ur_rtde's reconnect inside the command failed).
                self._pending.clear()
                self._lose(f"ur_rtde: {msg[2]}: {msg[3]}")
        elif kind == "lost":
            self._lose(msg[1])
        elif kind == "ready":
            self._ready = True
        elif kind == "fail":
            self._lose(msg[1])
            self.start_error = msg[1]
        return True

    def _ended(self) -> None:
        code = self.proc.poll()
        how = ("still running" if code is None else f"killed by signal {-code}" if code < 0
               else f"exit code {code}")
        self._lose(f"the control process ended ({how})")

    def _lose(self, why: str) -> None:
        if self.lost is None:
            self.lost = why

    def poll(self) -> None:
        """Read every message that has arrived, without waiting."""
        while self.lost is None and self._read_one():
            pass

    def _wait_for(self, done, timeout_s: float) -> bool:
        """Read messages until ``done()`` or ``timeout_s``; False on the deadline."""
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.lost is not None:
                raise ControlLost(self.lost)
            if self._read_one():
                continue
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self._poller.poll(left * 1000.0)  # interruptible: a signal's handler raises here
        return True

    # ------------------------------------------------------------------ state

    @property
    def busy(self) -> str | None:
        """The call still running in the child past its deadline (or interrupted), or None."""
        return self._hung[1] if self._hung is not None else None

    def overdue(self, now: float | None = None) -> str | None:
        """The name of the oldest send unacknowledged for longer than ``send_timeout_s``, or
        None."""
        if not self._pending:
            return None
        _, name, t = self._pending[0]
        return name if (time.monotonic() if now is None else now) - t > self.send_timeout_s \
            else None

    def healthy(self) -> bool:
        """The child can take a call: the link not lost, no call hung, no send overdue."""
        self.poll()
        return self.lost is None and self._hung is None and self.overdue() is None

    def settle(self) -> str | None:
        """Wait until every send is acknowledged, at most until the oldest is overdue: the
        name of the overdue one, else None (the link lost meanwhile: None, see :attr:`lost`)."""
        self.poll()
        if not self._pending:
            return None
        left = self._pending[0][2] + self.send_timeout_s - time.monotonic()
        try:
            if self._wait_for(lambda: not self._pending, max(left, 0.0)):
                return None
        except ControlLost:
            return None
        return self._pending[0][1] if self._pending else None

    # ------------------------------------------------------------------ commands

    def _post(self, name: str, args: tuple, mode: str, deadline: float | None) -> bool:
        """Send one message without blocking; with a ``deadline`` (a call), wait for room
        until then. False if it could not be sent (the child reads nothing: it hangs)."""
        self._seq += 1
        data = pickle.dumps((self._seq, name, args, mode), pickle.HIGHEST_PROTOCOL)
        while True:
            try:
                self._sock.send(data, socket.MSG_DONTWAIT)
                return True
            except BlockingIOError:
                if deadline is None or time.monotonic() > deadline:
                    return False
                time.sleep(0.001)
            except OSError:
                self._ended()
                raise ControlLost(self.lost) from None

    def wait_ready(self, timeout_s: float) -> None:
        """Wait for the child's start (its import of ur_rtde), at most ``timeout_s``."""
        try:
            started = self._wait_for(lambda: self._ready, timeout_s)
        except ControlLost as err:
            raise ControlError("start", self.start_error or str(err)) from None
        if not started:
            raise ControlError("start", f"the control process did not start within "
                                        f"{timeout_s:g} s")

    def call(self, name: str, *args, timeout_s: float):
        """``name(*args)`` on the control interface (``RTDEControlInterface`` builds it,
        with ``(host, frequency, [flag names])``); its result.

        Raises RobotTimeout past ``timeout_s`` (the call goes on in the child: :attr:`busy`
        names it, and no other call is made) or at once if an earlier call still hangs;
        ControlLost if the link is lost; ControlError with ur_rtde's own exception.
        """
        if self.lost is not None:
            raise ControlLost(self.lost)
        if self._hung is not None:
            raise RobotTimeout(self._hung[1], None)
        t0 = time.monotonic()
        posted = self._post(name, args, "call", t0 + timeout_s)
        seq = self._awaited = self._seq
        answered = False
        try:
            if posted:
                # Answered after the sends before it: given up once one of them is overdue.
                self._wait_for(lambda: seq in self._answers or self.overdue() is not None,
                               timeout_s - (time.monotonic() - t0))
                answered = seq in self._answers
        finally:
            self._awaited = None
            if not answered and self.lost is None:
                self._hung = (seq, name)  # past its deadline, or the caller was interrupted
        if not answered:
            late = self.overdue()
            if late is not None:
                raise RobotTimeout(late, self.send_timeout_s)
            raise RobotTimeout(name, timeout_s)
        msg = self._answers.pop(seq)
        if msg[0] == "err":
            raise ControlError(msg[2], msg[3])
        return msg[2]

    def send(self, name: str, *args) -> None:
        """``name(*args)`` without waiting: its acknowledgement is read later (:meth:`poll`),
        a ``False`` one sets :attr:`refused`, an exception :attr:`lost`."""
        if self.lost is not None:
            raise ControlLost(self.lost)
        # Not sent when the child has read nothing for so long that its socket is full: it
        # stays pending all the same, and is overdue soon.
        self._post(name, args, "send", None)
        self._pending.append((self._seq, name, time.monotonic()))

    # ------------------------------------------------------------------ ending

    def kill(self) -> None:
        """SIGKILL, then reap it (bounded): ends ur_rtde's reconnection with the process;
        from here on nothing reaches the control interface."""
        self._lose("the control process was killed")
        self._finalizer()

    def close(self, timeout_s: float) -> None:
        """Ask the child to exit and wait for it, at most ``timeout_s``; then kill it."""
        if self.proc.poll() is None and self.lost is None:
            try:
                self._post("exit", (), "call", None)
            except ControlLost:
                pass
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        self._lose("the control process was closed")
        self._finalizer()

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()


def _reap(proc: subprocess.Popen, sock: socket.socket) -> None:
    """Kill the child if it still runs and wait for it (no zombie left behind)."""
    sock.close()
    try:
        if proc.stdin is not None:
            proc.stdin.close()
    except OSError:
        pass
    if proc.poll() is None:
        try:
            proc.kill()
        except OSError:
            pass
    try:
        proc.wait(timeout=2.0)  # a SIGKILLed process is gone in milliseconds
    except subprocess.TimeoutExpired:
        pass


# ---------------------------------------------------------------------------- the child's side


def _watch_output(read_fd: int, out_fd: int, report) -> None:
    """ur_rtde's (C++) standard output and error, read through a pipe: copied to the
    original standard error; at the first loss marker, ``report`` it and die."""
    buf = b""
    while True:
        try:
            data = os.read(read_fd, 4096)
        except OSError:
            return
        if not data:
            return
        try:
            os.write(out_fd, data)
        except OSError:
            pass
        buf = (buf + data)[-4096:]
        text = buf.decode(errors="replace")
        hit = next((m for m in LOSS_MARKERS if m in text), None)
        if hit is not None:
            line = next(ln for ln in text.splitlines() if hit in ln).strip()
            try:
                report(("lost", f"ur_rtde: {line}"))
            finally:
                # Before its reconnect() gets far: nothing more reaches the controller.
                os.kill(os.getpid(), signal.SIGKILL)


def _watch_parent() -> None:
    """The standard input is a pipe from the parent, never written: end-of-file means the
    parent is gone (or closed it). Exit at once, without ur_rtde's destructors."""
    try:
        while os.read(0, 4096):
            pass
    except OSError:
        pass
    os._exit(0)


def _serve(sock: socket.socket) -> None:
    """The control interface's calls, one at a time, in the order sent."""
    send_lock = threading.Lock()

    def reply(msg) -> None:
        data = pickle.dumps(msg, pickle.HIGHEST_PROTOCOL)
        with send_lock:
            try:
                sock.sendall(data)
            except OSError:
                os._exit(0)  # the parent is gone

    # ur_rtde's C++ output goes to descriptors 1 and 2: through a pipe that is watched.
    out_fd = os.dup(2)
    r, w = os.pipe()
    os.dup2(w, 1)
    os.dup2(w, 2)
    os.close(w)
    threading.Thread(target=_watch_output, args=(r, out_fd, reply), daemon=True,
                     name="rtde-control-output").start()
    threading.Thread(target=_watch_parent, daemon=True, name="rtde-control-parent").start()
    try:
        import rtde_control
    except ImportError as err:
        reply(("fail", f"ur_rtde's rtde_control does not import: {str(err).splitlines()[0]}"))
        return
    reply(("ready", os.getpid()))
    control = None
    queued: collections.deque = collections.deque()
    while True:
        try:
            if not queued:
                data = sock.recv(MAX_MESSAGE)
                if not data:
                    os._exit(0)  # the parent is gone
                queued.append(pickle.loads(data))
            while True:  # what else has come: a run of speedL collapses to its newest
                try:
                    data = sock.recv(MAX_MESSAGE, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
                if not data:
                    os._exit(0)
                queued.append(pickle.loads(data))
        except OSError:
            os._exit(0)
        seq, name, args, mode = queued.popleft()
        if mode == "send" and queued and queued[0][1] == name and queued[0][3] == "send":
            reply(("ack", seq, True))  # superseded by a newer command of the same kind
            continue
        if name == "exit":
            os._exit(0)  # no destructor: disconnect() was called already, or must not be
        try:
            if name == "RTDEControlInterface":  # builds the interface: (host, Hz, flags)
                host, frequency, flags = args
                cls = rtde_control.RTDEControlInterface
                value = 0
                for flag in flags:
                    value |= int(getattr(cls, flag))
                control = cls(host, frequency, value)
                result = True
            else:
                result = getattr(control, name)(*args)
        except Exception as err:  # noqa: BLE001 - every exception goes to the parent
            text = str(err).splitlines()[0] if str(err) else type(err).__name__
            reply(("err", seq, type(err).__name__, text))
            continue
        if isinstance(result, (list, tuple)):
            result = [float(x) for x in result]
        reply(("ack", seq, result) if mode == "send" else ("ret", seq, result))


def main(argv: list[str] | None = None) -> None:
    """``rtde_control_process.py --fd N [--host H]``: serve on the socket ``N``."""
    args = sys.argv[1:] if argv is None else argv
    fd = int(args[args.index("--fd") + 1])
    # Its own process group already keeps a terminal's Ctrl-C away; this keeps any other.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _serve(socket.socket(fileno=fd))
    os._exit(0)


if __name__ == "__main__":
    main()
