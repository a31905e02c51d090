"""The real-robot path's faults (issue 13), played by the virtual UR against the real ur_rtde
client and the RTDE backend: a call that never returns, a frozen FT sensor, a zeroing that
does not zero, a stalled arm with a live RTDE stream, a closed socket (refused for a while, or
accepted again at once: ur_rtde's reconnection storm), Ctrl-C and SIGTERM during set-up, and
the read-only checks that must send nothing.

Each trial test checks four things: the reason in ``metrics.json``; the time from the fault
to the arm's stop (controller time, from the virtual UR's event log) and to the end of the
trial (wall time); that the arm's last command is a stop (the event log: a stop after the
fault, no motion after it, the arm at rest); and the data kept (``metrics.json`` on disk,
the time series up to the fault).

Wall-clock bounds map the fault's controller time to the wall clock at the trial's start:
the virtual UR's clock falls behind the wall clock on a loaded machine, never ahead of it, so
the delay measured this way is an upper bound of the true one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("rtde_control", reason="ur_rtde is not installed (pip install .[rtde])")

# vur_factory: the fixture that stops every virtual UR a test started (one definition).
from test_rtde_virtual_ur import REPO, VirtualURProcess, _conf, vur_factory  # noqa: F401

from admitsim.backends.base import BackendError, SafetyStop

pytestmark = pytest.mark.slow  # starts controller processes: seconds per test

#: A trial here shares two cores with other work: a gap of 100 ms in the RTDE stream (the
#: default backend.connection_timeout_s) happens now and then and would end a trial that is
#: about another fault. The tests of the link itself (a closed socket) detect it otherwise.
#: (The command deadline stays at its 0.1 s default: the hung speedL is tested with it.)
TOLERANT = ("backend.connection_timeout_s=0.5",)


@dataclass
class Outcome:
    metrics: dict
    events: list  # (controller time s, what, detail)
    status: dict
    t_fault: float | None  # controller time of the fault
    end_after_fault_s: float | None  # wall time from the fault to run_trial's return (bound)

    def after_fault(self) -> list[tuple[float, str, str]]:
        return [e for e in self.events if self.t_fault is not None and e[0] >= self.t_fault]

    def first_stop(self, kinds) -> float:
        """Controller time of the first stop of one of ``kinds`` ((what, detail prefix))
        after the fault."""
        for t, what, detail in self.after_fault():
            if any(what == w and detail.startswith(d) for w, d in kinds):
                return t
        raise AssertionError(f"no stop {kinds} after the fault: {self.after_fault()[-15:]}")


def _trial(v: VirtualURProcess, out: Path, *overrides: str, in_motion: str | None = None
           ) -> Outcome:
    """A trial against ``v``. ``in_motion``: a fault (``KIND@DELAY``) played DELAY s after
    the arm's first motion began, whatever set-up took (so that it finds the arm moving)."""
    from admitsim.trial import run_trial

    conf = _conf(v.host, *overrides)
    sent: list[float] = []
    if in_motion is not None:
        threading.Thread(target=_fault_in_motion, args=(v, in_motion, sent), daemon=True).start()
    ct0, w0 = v.status()["t"], time.monotonic()
    m = run_trial(conf, out, quiet=True)
    w1 = time.monotonic()
    events = v.events()
    t_fault = next((t for t, what, _ in events if what == "fault"), None)
    return Outcome(m, events, v.status(), t_fault, _end_after_fault(t_fault, ct0, w0, w1, sent))


def _fault_in_motion(v: VirtualURProcess, spec: str, sent: list, timeout_s: float = 60.0) -> None:
    """Schedule ``spec`` (KIND@DELAY) on the dashboard once the arm has begun to move; the
    wall time at which DELAY began goes into ``sent``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if any(what == "speedl_start" for _, what, _ in v.events()):
            w = time.monotonic()
            assert v.dashboard(f"virtual fault {spec}").startswith("scheduled")
            sent.append(w)
            return
        time.sleep(0.02)


def _end_after_fault(t_fault, ct0, w0, w1, sent) -> float | None:
    """Wall time from the fault to ``w1``, an upper bound: the fault's wall time is taken as
    when its delay began (a scheduled fault) plus the delay, or mapped from the controller's
    clock at ``w0`` (a fault armed at the start), which never runs ahead of the wall clock."""
    if t_fault is None:
        return None
    if sent:
        return w1 - sent[0]  # the delay's start: earlier than the fault itself
    return w1 - (w0 + (t_fault - ct0))


def _assert_arm_stopped(o: Outcome, stop_at: float) -> None:
    """The last command is a stop: no motion starts after it, the arm is at rest."""
    later = [what for t, what, _ in o.events if t >= stop_at]
    assert "speedl_start" not in later, f"motion after the stop: {o.events[-15:]}"
    assert not o.status["speeding"] and o.status["commanded_speed"] == 0.0, o.status


def _assert_data_kept(out: Path, o: Outcome, reason: str, loop: bool) -> None:
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["failure_reason"] == o.metrics["failure_reason"] == reason, on_disk
    assert "\n" not in (on_disk.get("error") or "")
    if loop:
        df = pd.read_parquet(out / "timeseries.parquet")
        # Every row the loop made is on disk, from before the fault: the faults come 0.1 s
        # or more into the first motion. (How many rows that is depends on the machine's
        # load: a sample the loop missed is no row.)
        assert len(df) == on_disk["ticks"] > 0, "the data up to the fault is kept"
        assert df["t_s"].iloc[0] < o.t_fault - 0.05, (df["t_s"].iloc[0], o.t_fault)
        assert df["t_s"].is_monotonic_increasing
        # The rows run up to the fault (the stop comes within its bound after it).
        assert o.t_fault - 0.01 <= df["t_s"].iloc[-1] <= o.t_fault + 0.5
    else:
        assert on_disk["ticks"] <= 1  # it ended in set-up: no loop ran


# ---------------------------------------------------------------------------- in the loop


# fault, reason, (stop kinds), bound on fault -> stop (controller time, s), least time
LOOP_FAULTS = [
    pytest.param("ft_frozen@0.5", "ft_frozen", [("speed_stop", "")], 0.10, 0.05,
                 id="ft_frozen"),
    # 0.1 s into the first move, where 0.3-0.45 m/s is commanded (the issue saw 0.37 m/s).
    pytest.param("stall@0.1", "not_following", [("speed_stop", "")], 0.35, 0.2, id="stall"),
    pytest.param("hang=speedL@0.5", "robot_timeout:speedL",
                 [("halt", "dashboard stop"), ("halt", "RTDE watchdog")], 0.20, 0.0,
                 id="hang_speedL"),
]


@pytest.mark.parametrize("fault, reason, stops, bound_s, least_s", LOOP_FAULTS)
def test_a_fault_in_the_loop_stops_the_arm_in_time(vur_factory, tmp_path, fault, reason, stops,
                                                   bound_s, least_s):
    """The fault half a second into the arm's first motion: the arm is told to stop
    within its bound (ft_frozen: 50 ms of a bit-identical reading and a sample; stall: the
    0.2 s grace after the expected speed passes 0.1 m/s, never sooner; a hung speedL: at
    once, by the dashboard's stop or the controller's watchdog), the trial
    ends with the reason, the data up to the fault is kept."""
    v = vur_factory()
    o = _trial(v, tmp_path, *TOLERANT, in_motion=fault)
    assert o.metrics["failure_reason"] == reason, o.metrics
    t_stop = o.first_stop(stops)
    assert least_s <= t_stop - o.t_fault <= bound_s, (t_stop - o.t_fault, o.after_fault())
    _assert_arm_stopped(o, t_stop)
    _assert_data_kept(tmp_path, o, reason, loop=True)
    # ur_rtde's own speedL waits up to 4 s (its 3 s "ready" timeout, counted in whole
    # seconds) before it returns; every other fault ends the trial within a second.
    assert o.end_after_fault_s < (6.0 if reason == "robot_timeout:speedL" else 2.5)


@pytest.mark.sim  # the whole command in a child process: a minute here
@pytest.mark.parametrize("fault", [
    pytest.param("close_socket@0.5", id="refused_for_2s"),
    pytest.param("close_socket@0.5::0", id="accepted_at_once"),
])
def test_a_closed_socket_ends_the_trial_and_brings_no_program_back(vur_factory, tmp_path,
                                                                   fault):
    """The controller ends every RTDE session half a second into the arm's first motion and
    refuses new ones for 2 s (its RTDE server restarting), or accepts them at once. The trial
    ends as connection_lost with the arm stopped (the dashboard's stop or the watchdog) within
    0.2 s, its data kept, and the command exits cleanly, its control process gone with it.
    ur_rtde's control interface would reconnect by itself (1.6.5 has no setting against it;
    against a controller that accepts at once, a reconnection storm that crashed the whole
    command, metrics.json unwritten, in 10 of 10 runs before its process of its own): its
    process is killed at the loss, so no program and no motion come back (one script in all,
    no speedL after the fault) and no RTDE session is accepted once the command has
    ended."""
    v = vur_factory()
    sent: list[float] = []
    threading.Thread(target=_fault_in_motion, args=(v, fault, sent), daemon=True).start()
    ct0, w0 = v.status()["t"], time.monotonic()
    cmd = _Command(v.host, tmp_path, *TOLERANT)
    w1 = cmd.wait(timeout=120)
    assert cmd.proc.returncode == 0, cmd.stderr()
    sessions = v.status()["rtde_connections"]
    events = v.events()
    t_fault = next(t for t, what, _ in events if what == "fault")
    o = Outcome(json.loads((tmp_path / "metrics.json").read_text()), events, v.status(),
                t_fault, _end_after_fault(t_fault, ct0, w0, w1, sent))
    assert o.metrics["failure_reason"] == "connection_lost", o.metrics
    t_stop = o.first_stop([("halt", "dashboard stop"), ("halt", "RTDE watchdog")])
    assert t_stop - t_fault <= 0.2, (t_stop - t_fault, o.after_fault())
    _assert_arm_stopped(o, t_stop)
    _assert_data_kept(tmp_path, o, "connection_lost", loop=True)
    assert len(o.status["scripts"]) == 1, "the control script was uploaded again"
    assert "script_started" not in [what for _, what, _ in o.after_fault()]
    # The trial's end (its summary) within 3.5 s of the fault: the stop at once, then the
    # receive interface's disconnect (ur_rtde sleeps 0.5 s in it) and the trial's own
    # ending (the time series written as parquet: about a second here under load). The
    # exit adds the interpreter's.
    assert cmd.t_summary is not None and cmd.t_summary - sent[0] < 4.0, cmd.stdout[-3:]
    assert o.end_after_fault_s < 4.0 + INTERPRETER_EXIT_S, o.end_after_fault_s
    time.sleep(1.0)  # a client still reconnecting would be accepted meanwhile (accepted_at_once)
    assert v.status()["rtde_connections"] == sessions, "an RTDE session after the command ended"


def test_a_controller_that_accepts_the_reconnection_at_once_ends_the_trial(vur_factory,
                                                                           tmp_path,
                                                                           monkeypatch):
    """close_socket with no refusal (``close_socket@0.5::0``): the controller ends every RTDE
    session and accepts new ones at once, which sets off ur_rtde 1.6.5's reconnection storm
    in its control interface (its receive thread never clears its "reconnect" flag; in the
    trial's process that crashed it, metrics.json unwritten). Its process is killed at the
    loss: the trial ends as connection_lost, the arm stopped by the dashboard or the
    watchdog within 0.2 s, metrics.json and the time series written, within 2.5 s; and no
    RTDE session is accepted after the kill (the controller's count, read just after it,
    does not change)."""
    from admitsim.backends import rtde_control_process

    v = vur_factory()
    at_kill: list[int] = []
    kill = rtde_control_process.ControlProcess.kill

    def kill_and_count(self) -> None:
        kill(self)
        if not at_kill:
            at_kill.append(v.status()["rtde_connections"])  # the child is dead and reaped

    monkeypatch.setattr(rtde_control_process.ControlProcess, "kill", kill_and_count)
    o = _trial(v, tmp_path, *TOLERANT, in_motion="close_socket@0.5::0")
    assert o.metrics["failure_reason"] == "connection_lost", o.metrics
    t_stop = o.first_stop([("halt", "dashboard stop"), ("halt", "RTDE watchdog")])
    assert t_stop - o.t_fault <= 0.2, (t_stop - o.t_fault, o.after_fault())
    _assert_arm_stopped(o, t_stop)
    _assert_data_kept(tmp_path, o, "connection_lost", loop=True)
    assert o.end_after_fault_s < 2.5, o.end_after_fault_s
    assert len(o.status["scripts"]) == 1, "the control script was uploaded again"
    assert at_kill, "the control process was never killed"
    time.sleep(1.0)  # a reconnecting client would be accepted meanwhile
    assert v.status()["rtde_connections"] == at_kill[0], "an RTDE session after the kill"


# ---------------------------------------------------------------------------- in set-up


# fault, overrides, reason, stop kinds after the fault (None: nothing ran to stop), bound on
# the end of the trial after the fault (wall, s)
SETUP_FAULTS = [
    pytest.param("hang=setPayload", (), "robot_timeout:setPayload",
                 [("halt", "dashboard stop")], 3.0, id="hang_setPayload"),
    pytest.param("hang=zeroFtSensor", (), "robot_timeout:zeroFtSensor",
                 [("halt", "dashboard stop")], 3.5, id="hang_zeroFtSensor"),
    pytest.param("hang=setWatchdog", (), "robot_timeout:setWatchdog",
                 [("halt", "dashboard stop")], 4.5, id="hang_setWatchdog"),
    pytest.param("hang=isProgramRunning", ("backend.upload_timeout_s=2",),
                 "robot_timeout:isProgramRunning", None, 4.5, id="hang_isProgramRunning"),
    pytest.param("zero_ignored", (), "ft_zeroing", [("speed_stop", "")], 3.0,
                 id="zero_ignored"),
]


@pytest.mark.parametrize("fault, overrides, reason, stops, bound_s", SETUP_FAULTS)
def test_a_fault_in_set_up_ends_the_trial_in_time(vur_factory, tmp_path, fault, overrides,
                                                  reason, stops, bound_s):
    """A call the control script never acknowledges ends set-up at its deadline
    (backend.setup_call_timeout_s = 1 s; the upload's 2 s here) as robot_timeout:<call>, and
    the stop sequence ends the program by the dashboard; a zeroing that left 14.7 N is
    refused (ft_zeroing) after speedStop. No motion command is ever sent."""
    v = vur_factory("--fault", fault)
    o = _trial(v, tmp_path, *TOLERANT, *overrides)
    assert o.metrics["failure_reason"] == reason, o.metrics
    assert o.end_after_fault_s < bound_s, o.end_after_fault_s
    if stops is not None:
        _assert_arm_stopped(o, o.first_stop(stops))
    else:  # the program never ran: there is nothing to stop, and nothing ran
        assert o.status["runtime_state"] != 2, o.status
    assert o.status["speedl_count"] == 0
    _assert_data_kept(tmp_path, o, reason, loop=False)


def test_a_hung_kick_of_the_watchdog_is_bounded(vur_factory):
    """A second reset kicks the armed watchdog while it checks the arm at rest; a script that
    never acknowledges the kick ends it as robot_timeout:kickWatchdog within
    backend.command_timeout_s (0.1 s) of the hang, and the dashboard stops the program."""
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory("--fault", "hang=kickWatchdog")
    b = from_trial_conf(_conf(v.host))
    try:
        b.reset(0)
        for _ in range(20):
            b.command(np.zeros(6))
        t0 = time.monotonic()
        with pytest.raises(SafetyStop) as err:
            b.reset(0)
        assert err.value.reason == "robot_timeout:kickWatchdog"
        assert time.monotonic() - t0 < 2.0
    finally:
        b.close()
    events = v.events()
    t_hung = next(t for t, what, d in events if what == "script_hung" and d == "kick_watchdog")
    t_stop = next(t for t, what, d in events if t >= t_hung and what == "halt")
    assert t_stop - t_hung <= 0.3


# ---------------------------------------------------------------------------- read-only checks


@pytest.mark.parametrize("args, overrides, match", [
    (("--fault", "ft_frozen@boot"), (), "ft_frozen"),
    ((), ("backend.gripper_port=63353",), r"URCap at 127(\.\d+){3}:63353 \(backend\.gripper_port\)"),
    ((), ("task.waypoints=[[0.40,-0.15,0.20],[0.40,-0.15,0.12],[0.40,-0.15,0.025],"
          "[0.40,-0.15,0.22],[0.58,-0.15,0.22],[0.72,-0.15,0.22]]",), "from waypoint 1"),
    (("--local-control",), (), "not in remote control"),
])
def test_a_failed_check_sends_nothing(vur_factory, args, overrides, match):
    """A frozen FT sensor, an unreachable gripper socket, a TCP 50 mm from waypoint 1, a
    pendant in local mode: refused in one line before the control script is uploaded, so
    nothing was sent that acts (no script, no payload, no command)."""
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory(*args)
    with pytest.raises(BackendError, match=match) as err:
        from_trial_conf(_conf(v.host, *overrides))
    assert "\n" not in str(err.value)
    st = v.status()
    assert st["scripts"] == [] and st["payload_mass"] == 0.0
    assert st["motion_commands_received"] == 0


def test_a_gripper_error_keeps_its_own_message(vur_factory, monkeypatch):
    """GripperError is a RuntimeError, as ur_rtde's exceptions are: it is told apart first,
    so that the user reads the gripper's own words, not 'ur_rtde: ...'."""
    from admitsim.backends import rtde_backend
    from admitsim.robotiq import GripperError

    def refuse(*a, **kw):
        raise GripperError("no reply from the gripper to 'GET POS' within 1 s")

    monkeypatch.setattr(rtde_backend, "_GripperPoller", refuse)
    v = vur_factory()
    with pytest.raises(BackendError) as err:
        rtde_backend.from_trial_conf(_conf(v.host))
    assert str(err.value) == "gripper: no reply from the gripper to 'GET POS' within 1 s"
    assert v.status()["scripts"] == []


def test_a_powered_off_arm_is_refused_before_anything_is_sent(vur_factory):
    """Robot mode POWER_OFF (3): one line naming the robot mode; no script."""
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory()
    assert v.dashboard("power off") == "Powering off"
    with pytest.raises(BackendError, match="robot mode is 3") as err:
        from_trial_conf(_conf(v.host))
    assert "\n" not in str(err.value) and v.status()["scripts"] == []


def test_remote_control_accepts_only_the_exact_true(monkeypatch):
    """The dashboard's answer must be exactly "true": "True", an error text or an empty line
    (a dashboard still starting) are refused with the answer named."""
    from admitsim.backends import rtde_backend

    for answer in ("True", "could not understand: 'is in remote control'", "", "true false"):
        monkeypatch.setattr(rtde_backend, "_dashboard_query", lambda *a, _ans=answer: _ans)
        monkeypatch.setattr(rtde_backend.socket, "create_connection", _FakeSocket)
        with pytest.raises(BackendError, match="not in remote control") as err:
            rtde_backend.preflight("127.0.0.1", 0.1)
        assert repr(answer) in str(err.value)
    monkeypatch.setattr(rtde_backend, "_dashboard_query", lambda *a: "true")
    rtde_backend.preflight("127.0.0.1", 0.1)


class _FakeSocket:
    def __init__(self, *a, **kw) -> None:
        pass

    def close(self) -> None:
        pass


def test_validation_refuses_a_stop_deceleration_that_stops_too_late():
    """At the 0.5 m/s speed cap, 1.0 m/s² would stop the arm in 0.125 m: refused, naming the
    key and the 1.25 m/s² it needs; 1.25 m/s² is accepted."""
    from admitsim.config import ConfigError

    with pytest.raises(ConfigError, match=r"backend.stop_deceleration=1.0 .*>= 1.25") as err:
        _conf("127.0.0.1", "backend.stop_deceleration=1.0")
    assert "\n" not in str(err.value)
    assert _conf("127.0.0.1", "backend.stop_deceleration=1.25").backend.stop_deceleration == 1.25


def test_validation_refuses_the_raw_wrench_in_a_dry_run():
    """ft_raw_wrench's torque is about the flange; the TCP offset that moves it to the TCP
    comes from the control script (getTCPOffset), which a dry run never uploads: refused in
    one line naming the key, rather than a torque about the wrong point."""
    from admitsim.config import ConfigError

    with pytest.raises(ConfigError, match=r"backend.use_raw_wrench=.*dry_run") as err:
        _conf("127.0.0.1", "backend.use_raw_wrench=true", "backend.dry_run=true")
    assert "\n" not in str(err.value)
    assert _conf("127.0.0.1", "backend.use_raw_wrench=true").backend.use_raw_wrench


def test_validation_checks_the_workspace_against_the_waypoints():
    """A waypoint with less than 0.1 m of room to the box is refused, naming the key, the
    waypoint and the room left."""
    from admitsim.config import ConfigError

    with pytest.raises(ConfigError, match=r"backend.workspace_min=.*waypoint 3 .*0.025 m") as err:
        _conf("127.0.0.1", "backend.workspace_min=[0.3,-0.25,0.0]")
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------------------- the process


#: s a Python process that has loaded pandas, pyarrow, Hydra and ur_rtde may take to exit on
#: this 2-core machine shared with other work: 2.0-2.2 s measured for a bare import of the
#: test module and exit at a load of 6 (0.6 s for numpy alone), up to 4 s at 12. Added to
#: the bounds below, which are about the trial's own ending.
INTERPRETER_EXIT_S = 6.0


class _Command:
    """``python run.py exp=3 backend=rtde ...`` as a child process; the wall time at which
    it printed its summary line (metrics.json is written just before) is kept."""

    def __init__(self, host: str, out: Path, *overrides: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "run.py"), "exp=3", "backend=rtde",
             f"backend.host={host}", f"hydra.run.dir={out}", *overrides],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.t_summary: float | None = None
        self.stdout: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.stdout.append(line)
            if line.startswith("exp3") and self.t_summary is None:
                self.t_summary = time.monotonic()

    def wait(self, timeout: float) -> float:
        """Wait for the exit; returns its wall time."""
        try:
            self.proc.wait(timeout=timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        t = time.monotonic()
        self._reader.join(timeout=5)
        return t

    def poll(self):
        return self.proc.poll()

    def stderr(self) -> str:
        return self.proc.stderr.read()[-2000:]


def _wait_event(v: VirtualURProcess, what: str, cmd: _Command, timeout: float = 90.0):
    """Wall time at which the virtual UR's log first shows ``what``."""
    t0 = time.monotonic()
    while True:
        if any(e[1] == what for e in v.events()):
            return time.monotonic()
        assert cmd.poll() is None, cmd.stderr()
        assert time.monotonic() - t0 < timeout, f"no {what!r} event"
        time.sleep(0.05)


@pytest.mark.sim  # the whole command in a child process: a minute here
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_set_up_ends_it_at_once(vur_factory, tmp_path, sig):
    """setPayload never acknowledged, with a 30 s deadline: Ctrl-C (or SIGTERM) while the
    call hangs ends the trial within 1.5 s as interrupted (metrics.json written, the summary
    printed), the program stopped by the dashboard, and the process exits. (Before: two
    Ctrl-C and a SIGTERM did nothing for 303 s.)"""
    v = vur_factory("--fault", "hang=setPayload")
    cmd = _Command(v.host, tmp_path, "backend.setup_call_timeout_s=30")
    t_hung = _wait_event(v, "script_hung", cmd)
    time.sleep(0.3)
    t_sig = time.monotonic()
    cmd.proc.send_signal(sig)
    t_exit = cmd.wait(timeout=30)
    assert t_sig - t_hung < 10.0  # the 30 s deadline had not run out
    assert cmd.t_summary is not None and cmd.t_summary - t_sig < 1.5, cmd.stdout[-3:]
    assert t_exit - t_sig < 1.5 + INTERPRETER_EXIT_S, t_exit - t_sig
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["failure_reason"] == "interrupted", m
    events = v.events()
    t_h = next(t for t, what, _ in events if what == "script_hung")
    assert any(what == "halt" and d == "dashboard stop" for t, what, d in events if t > t_h)
    assert v.status()["runtime_state"] != 2 and v.status()["speedl_count"] == 0


@pytest.mark.sim  # the whole command in a child process: a minute here
def test_a_robot_timeout_exits_the_process_within_seconds(vur_factory, tmp_path):
    """setPayload never acknowledged (1 s deadline): the trial ends within 2.5 s of the hang
    (the deadline, the dashboard's stop, closing the interfaces) with
    robot_timeout:setPayload in metrics.json, and the process exits, its hung ur_rtde call
    left behind."""
    v = vur_factory("--fault", "hang=setPayload")
    cmd = _Command(v.host, tmp_path)
    t_hung = _wait_event(v, "script_hung", cmd)
    t_exit = cmd.wait(timeout=60)
    # _wait_event polls every 50 ms (plus a dashboard round trip): the hang came earlier.
    assert cmd.t_summary is not None and cmd.t_summary - t_hung < 2.5, cmd.t_summary - t_hung
    assert t_exit - t_hung < 2.5 + INTERPRETER_EXIT_S, t_exit - t_hung
    assert cmd.proc.returncode == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["failure_reason"] == "robot_timeout:setPayload", m


@pytest.mark.parametrize("twist, moving", [
    ([0.001, 0.0, 0.0, 0.0, 0.0, 0.005], False),  # PyBullet's creep under load: at rest
    ([0.0, 0.02, 0.0, 0.0, 0.0, 0.0], True),  # 20 mm/s: freedrive, a program, coasting
    ([0.0, 0.0, 0.0, 0.05, 0.0, 0.0], True),  # turning
])
def test_a_moving_arm_is_not_at_rest(twist, moving):
    """The read-only check at reset (before the FT sensor is zeroed there) refuses an arm
    whose measured TCP twist is above 5 mm/s or 0.02 rad/s, in one line."""
    from types import SimpleNamespace as NS

    from admitsim.backends.rtde_backend import RtdeBackend, RtdeConf
    from admitsim.frames import G

    b = object.__new__(RtdeBackend)  # only what the check reads: no robot
    b.conf, b._start = RtdeConf(host="127.0.0.1"), np.array([0.4, -0.15, 0.25])
    obs = NS(tcp_twist=np.asarray(twist), accel_base=np.array([0.0, 0.0, G]),
             tcp_pose=np.array([0.4, -0.15, 0.25, 0.0, 3.14159, 0.0]))
    b._rest_samples = lambda seconds: [obs] * 10
    if moving:
        with pytest.raises(BackendError, match="the arm is moving") as err:
            b._check_at_rest()
        assert "\n" not in str(err.value)
    else:
        b._check_at_rest()


def test_a_dashboard_stop_that_timed_out_is_not_waited_for_again(monkeypatch):
    """The whole controller silent: a stop's dashboard ``stop`` times out, and the trial's
    later stops (its shut-down, then close) used to wait for it again, stop_timeout_s each
    (4.3 s to end a trial; 31 s with stop_timeout_s=10). One timeout is waited for; a refused
    connection (at once) is tried again."""
    import socket as socket_module
    from types import SimpleNamespace

    from admitsim.backends import rtde_backend

    calls: list[float] = []

    def silent(host, line, timeout_s):
        calls.append(timeout_s)
        raise socket_module.timeout("timed out")

    monkeypatch.setattr(rtde_backend, "_dashboard_query", silent)
    b = rtde_backend.RtdeBackend.__new__(rtde_backend.RtdeBackend)
    b.conf = SimpleNamespace(host="192.0.2.1", stop_timeout_s=1.0)
    b._program_stopped = False
    b._dashboard_silent = False
    for _ in range(3):
        b._dashboard_stop()
    assert calls == [1.0] and not b._program_stopped

    def refused(host, line, timeout_s):
        calls.append(timeout_s)
        raise ConnectionRefusedError("refused")

    monkeypatch.setattr(rtde_backend, "_dashboard_query", refused)
    b._dashboard_silent = False
    calls.clear()
    b._dashboard_stop()
    b._dashboard_stop()
    assert calls == [1.0, 1.0]


def test_two_sessions_of_this_machine_on_one_robot_are_one_at_a_time():
    """The controller's own check (a program already playing) missed a second session that
    started within 0.1 s of the first: both uploaded their script and the second stopped the
    first's. A lock per robot address on this machine refuses the second at construction,
    before it connects, in one line; a name and its address are one robot; a dry run, which
    sends nothing, takes no lock; closing the first lets the next one in."""
    from admitsim.backends import rtde_backend
    from admitsim.cli import compose
    from admitsim.config import validate

    held_lock = rtde_backend._RobotLock.take("127.0.0.9")
    try:
        conf = validate(compose(["backend=rtde", "backend.host=127.0.0.9"])).backend
        with pytest.raises(BackendError, match="another admitsim session") as err:
            rtde_backend.RtdeBackend(conf)
        assert str(os.getpid()) in str(err.value) and "\n" not in str(err.value)
        with pytest.raises(BackendError, match="another admitsim session"):
            rtde_backend._RobotLock.take("::ffff:127.0.0.9")
        dry = validate(compose(["backend=rtde", "backend.host=127.0.0.9",
                                "backend.dry_run=true"])).backend
        with pytest.raises(BackendError, match="unreachable"):  # past the lock: no robot here
            rtde_backend.RtdeBackend(dry)
    finally:
        held_lock.release()
    rtde_backend._RobotLock.take("127.0.0.9").release()
