"""The RTDE backend, driven by the real ur_rtde client, against the virtual UR controller.

Each test starts ``python -m admitsim.virtual_ur`` on its own loopback address (127.x.y.z):
ur_rtde only connects to the controller's fixed ports, so addresses, not ports, keep
concurrent tests apart. Tests that need only the protocol use the kinematic FakeBackend as the
virtual UR's arm; the trial and the conformance check use the PyBullet scene (``sim``).
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("rtde_control", reason="ur_rtde is not installed (pip install .[rtde])")

from admitsim.backends.base import BackendError
from admitsim.cli import compose
from admitsim.config import validate
from admitsim.virtual_ur.process import VirtualURProcess as _VirtualURProcess
from admitsim.virtual_ur.process import free_loopback

pytestmark = pytest.mark.slow  # starts controller processes: seconds per test

REPO = Path(__file__).resolve().parent.parent
#: SHA-256 of the control script ur_rtde 1.6.5 uploads to a 5.15 e-Series controller, as the
#: virtual UR received it on port 30003. A new ur_rtde changes it: then re-read the script's
#: register protocol (admitsim/virtual_ur/script.py, ControlScript) before updating this.
PINNED_SCRIPT_SHA256 = "596761a93dfb175355b265245f9b94f8807528bf7ff85a654a61448f82ae8bf8"
FAKE = "tests.fakes:FakeBackend"
#: Deadlines loosened for the tests that are not about them (see where they are used).
TOLERANT = ("backend.connection_timeout_s=0.5", "backend.command_timeout_s=0.5")


class VirtualURProcess(_VirtualURProcess):
    """The tests' virtual UR: the kinematic FakeBackend is its arm unless told otherwise."""

    def __init__(self, *args: str, robot: str = FAKE, log_dir: Path | None = None) -> None:
        super().__init__(*args, robot=robot, log_dir=log_dir)


def control_processes(host: str) -> list[tuple[int, str, int]]:
    """(pid, state, parent pid) of every ur_rtde control process
    (admitsim.backends.rtde_control_process) for the robot at ``host`` still in the process
    table, zombies included."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if any(a.endswith(b"rtde_control_process.py") for a in cmd) and host.encode() in cmd:
            found.append((int(d.name), fields[0], int(fields[1])))
    return found


def assert_no_control_process(host: str, within_s: float = 5.0) -> None:
    """No control process for ``host`` left ``within_s`` after the backend's end (a child
    whose parent died sees its pipe close and exits): none running, and none of this
    process's children unreaped (a zombie). (A zombie whose parent died is the init
    process's to reap.)"""
    def left():
        return [(pid, st, ppid) for pid, st, ppid in control_processes(host)
                if st != "Z" or ppid == os.getpid()]

    deadline = time.monotonic() + within_s
    while (found := left()) and time.monotonic() < deadline:
        time.sleep(0.05)
    for pid, state, _ in found:
        if state != "Z":
            os.kill(pid, signal.SIGKILL)
    assert not found, f"control processes left for {host}: {found} (pid, state, parent)"


@pytest.fixture
def vur_factory():
    """Virtual URs, each stopped at the end of the test; and no control process of a backend
    left behind, running or unreaped, after any test that used one."""
    started: list[VirtualURProcess] = []

    def make(*args: str, **kw) -> VirtualURProcess:
        v = VirtualURProcess(*args, **kw)
        started.append(v)
        return v

    yield make
    try:
        for v in started:
            assert_no_control_process(v.host)
    finally:
        for v in started:
            v.stop()


def _conf(host: str, *overrides: str):
    return validate(compose(["exp=3", "backend=rtde", f"backend.host={host}", *overrides]))


def _trial(host: str, out: Path, *overrides: str) -> dict:
    from admitsim.trial import run_trial

    return run_trial(_conf(host, *overrides), out, quiet=True)


# ---------------------------------------------------------------------------- contract


def test_pinned_ur_rtde_and_its_control_script(vur_factory, tmp_path):
    """The client is ur_rtde 1.6.5 and the script it uploads is the one the virtual UR's
    register protocol was written from: fails loudly on any other version."""
    from importlib.metadata import version

    from admitsim.backends.rtde_backend import UR_RTDE_VERSION

    assert version("ur_rtde") == UR_RTDE_VERSION == "1.6.5", (
        f"ur_rtde {version('ur_rtde')} installed, admitsim is pinned to {UR_RTDE_VERSION}")
    import rtde_control

    v = vur_factory(log_dir=tmp_path)
    c = rtde_control.RTDEControlInterface(v.host, 500.0)
    try:
        assert c.isProgramRunning()
    finally:
        c.stopScript()
        c.disconnect()
    scripts = v.status()["scripts"]
    assert scripts, "no control script reached port 30003"
    text = next(tmp_path.glob("script_*.urscript")).read_text()
    for key in ("def rtde_control():", "elif cmd == 10:", "# speedL", "elif cmd == 15:",
                "elif cmd == 17:", "elif cmd == 35:", "if cmd == 24 or cmd == 11 or cmd == 9 "
                "or cmd == 10"):
        assert key in text, f"the uploaded control script lacks {key!r}"
    assert scripts[0] == PINNED_SCRIPT_SHA256, (
        f"the control script changed (sha256 {scripts[0]}): ur_rtde is not the pinned version; "
        "check its register layout against admitsim/virtual_ur/script.py")


# ---------------------------------------------------------------------------- connecting


def test_the_controller_ends_with_the_process_that_started_it(tmp_path):
    """A test run killed at its time limit (SIGKILL: no fixture teardown) leaves no virtual UR
    running its 500 Hz loop on the shared machine: the child sees its standard input close."""
    import os
    import signal
    import subprocess
    import sys

    parent = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from admitsim.virtual_ur.process import VirtualURProcess; "
         f"v = VirtualURProcess(robot={FAKE!r}); print(v.proc.pid, flush=True); time.sleep(60)"],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        child = int(parent.stdout.readline())
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return
        if state == "Z":  # exited, not yet reaped by init (the killed parent's heir)
            return
        time.sleep(0.1)
    os.kill(child, signal.SIGKILL)
    pytest.fail(f"the virtual UR (pid {child}) still ran 10 s after its parent was killed")


def test_the_control_process_ends_with_the_process_that_started_it(vur_factory):
    """ur_rtde's control interface runs in a child process of the backend's; a trial killed
    outright (SIGKILL: no close, no finally) while that child is inside a call that never
    returns (setPayload never acknowledged) leaves no such child behind: it sees its pipe from
    the parent close and exits, whatever its interface is doing."""
    import subprocess
    import sys

    v = vur_factory("--fault", "hang=setPayload")
    code = ("from admitsim.cli import compose; from admitsim.config import validate; "
            "from admitsim.backends.rtde_backend import from_trial_conf; "
            f"b = from_trial_conf(validate(compose(['exp=3', 'backend=rtde', "
            f"'backend.host={v.host}', 'backend.setup_call_timeout_s=30']))); "
            "print(b._ctl.pid, flush=True); b.reset(0)")
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE,
                              text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        child = int(parent.stdout.readline())
        assert [pid for pid, st, _ in control_processes(v.host) if st != "Z"] == [child]
        deadline = time.monotonic() + 60.0
        while not any(what == "script_hung" for _, what, _ in v.events()):
            assert parent.poll() is None and time.monotonic() < deadline, "setPayload never sent"
            time.sleep(0.05)
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    assert_no_control_process(v.host, within_s=10.0)


def test_unreachable_robot_is_one_line_within_seconds():
    """Nothing listens at the address: BackendError in one line, well before ur_rtde's own
    connect timeout."""
    from admitsim.backends.rtde_backend import from_trial_conf

    host = free_loopback()
    t0 = time.monotonic()
    with pytest.raises(BackendError) as err:
        from_trial_conf(_conf(host, "backend.connect_timeout_s=1.0"))
    assert time.monotonic() - t0 < 5.0
    assert "\n" not in str(err.value) and "unreachable" in str(err.value)


def test_robot_not_in_remote_control(vur_factory):
    """A pendant in local mode: one-line BackendError naming remote control."""
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory("--local-control")
    with pytest.raises(BackendError, match="remote control") as err:
        from_trial_conf(_conf(v.host))
    assert "\n" not in str(err.value)
    assert v.status()["scripts"] == [], "no script may be uploaded to a robot in local mode"


def test_a_robot_another_session_drives_is_refused_before_anything_is_sent(vur_factory,
                                                                            monkeypatch):
    """Two sessions on one robot (two terminals, or a sweep and a single run: the sweep's
    one-robot check cannot see it): the second refuses in one line while the first's control
    script runs: on this machine at once (the robot's lock), from another machine in its
    read-only checks (a program is playing); it uploads no script of its own (the first keeps
    the arm), and once the first has closed a new session is accepted. A dry run, which
    sends nothing, may watch the busy robot."""
    from admitsim.backends import rtde_backend
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory()
    first = from_trial_conf(_conf(v.host))
    try:
        first.reset(0)
        scripts = len(v.status()["scripts"])
        with pytest.raises(BackendError, match="another admitsim session on this machine"):
            from_trial_conf(_conf(v.host))
        # Another machine's session holds no lock here: the controller's state refuses it.
        with monkeypatch.context() as m:
            m.setattr(rtde_backend._RobotLock, "take", classmethod(lambda cls, host: None))
            with pytest.raises(BackendError, match="a program is playing on the robot") as err:
                from_trial_conf(_conf(v.host))
        assert "\n" not in str(err.value) and "runtime state 2" in str(err.value)
        assert len(v.status()["scripts"]) == scripts, "the second session uploaded a script"
        from_trial_conf(_conf(v.host, "backend.dry_run=true")).close()
    finally:
        first.close()
    from_trial_conf(_conf(v.host)).close()


def test_accelerometer_that_does_not_read_up_is_refused_at_reset(vur_factory):
    """At rest the tool accelerometer, rotated into the base frame, reads +g up. One that reads
    -g (a flipped sign, a TCP offset rotated 180 degrees) would turn Eq. 10's estimate negative
    and F_exc into a push down: reset refuses it in one line, before any motion."""
    from admitsim.backends.rtde_backend import from_trial_conf

    class Flipped:  # the receive interface, with the accelerometer upside down
        def __init__(self, inner):
            self._inner = inner

        def getActualToolAccelerometer(self):
            return [-a for a in self._inner.getActualToolAccelerometer()]

        def __getattr__(self, name):
            return getattr(self._inner, name)

    v = vur_factory()
    b = from_trial_conf(_conf(v.host))
    try:
        assert b.reset(0).accel_base[2] == pytest.approx(9.81, abs=0.5)
        b.rtde_r = Flipped(b.rtde_r)
        with pytest.raises(BackendError, match="accelerometer at rest") as err:
            b.reset(0)
        assert "\n" not in str(err.value)
        b.rtde_r = b.rtde_r._inner
    finally:
        b.close()
    assert v.status()["speedl_count"] == 0  # close() sent only its stops


# ---------------------------------------------------------------------------- trials


@pytest.mark.sim
def test_check_backend_passes_against_the_virtual_ur(vur_factory):
    """The conformance check of every backend, over RTDE (readings cannot repeat exactly)."""
    from admitsim.backends.check import check_registered

    v = vur_factory(robot="pybullet")
    # The PyBullet arm's controller process on two shared cores stalls now and then for more
    # than the 0.1 s a real controller never needs (the connection and command deadlines):
    # this test is about the interface, not about those deadlines (tests/test_rtde_faults.py).
    # Not a simulation: the check asks for whole periods, not repeated readings.
    check_registered("rtde", ["exp=3", f"backend.host={v.host}", *TOLERANT], steps=100)


@pytest.mark.sim
def test_experiment_3_over_rtde_completes(vur_factory, tmp_path):
    """Experiment 3 over ur_rtde against the PyBullet arm: all six waypoints, the mass estimate
    within 5 % of the 1.5 kg payload, the tick period recorded and never below the 2 ms that
    paces it, and the arm told to stop at the end."""
    v = vur_factory(robot="pybullet")
    m = _trial(v.host, tmp_path)
    assert m["completed"], m.get("failure_reason")
    assert m["waypoints_reached"] == 6
    assert abs(m["mass_estimate_kg"] - 1.5) < 0.05 * 1.5, m["mass_estimate_kg"]
    # waitPeriod paces the loop: never faster than the 2 ms period. How much slower is the
    # machine's load, measured by the bench, never asserted here.
    assert m["tick_period_p50_ms"] > 1.9
    assert m["tick_period_p99_ms"] >= m["tick_period_p50_ms"]
    assert json.loads((tmp_path / "metrics.json").read_text())["tick_period_p50_ms"] > 0
    # The arm followed speedL's ramps: the largest errors the following check saw, inside
    # its bounds (0.1 m/s, 0.2 rad/s) with room (measured: 0.012-0.020 m/s, 0.009 rad/s).
    assert 0.0 < m["following_error_max_mps"] < 0.5 * 0.1, m["following_error_max_mps"]
    assert 0.0 < m["following_error_max_radps"] < 0.5 * 0.2, m["following_error_max_radps"]
    st = v.status()
    assert st["last_command_received"] in ("speed_stop", "stop_script")
    # The close at the grasp waypoint stopped on the payload, which the scene's fingers
    # hold: the URCap reported OBJ 2 (object detected while closing), at the payload's
    # 50 mm width (POS 164 of 255 on the 140 mm stroke), not at the end of the stroke.
    stops = [d for _, what, d in v.events() if what == "gripper" and d.startswith("stopped")]
    assert stops and stops[0].endswith("OBJ 2"), stops
    pos = int(stops[0].split("POS ")[1].split(",")[0])
    assert abs(pos - round(255 * (1 - 0.05 / 0.14))) <= 8, stops[0]


@pytest.mark.sim
def test_generated_reference_over_rtde_completes(vur_factory, tmp_path):
    """The rehearsal with the generated reference and anti-windup (issue 15): the task
    completes over ur_rtde; speedL is sent with backend.acceleration (4 m/s² here), the key
    of which the reference's acceleration limit is a fraction; and the command never reaches
    the 0.5 m/s cap (the reference cruises at half of it). The tracking lag is not asserted:
    over the link it grows with the ticks the loaded machine misses (the TCP keeps a stale
    command for each), which the bench measures, as for the paper's trial above."""
    v = vur_factory(robot="pybullet")
    m = _trial(v.host, tmp_path, "task.reference=ruckig", "anti_windup=true",
               "backend.acceleration=4.0")
    assert m["completed"], m.get("failure_reason")
    assert m["waypoints_reached"] == 6
    assert m["time_at_speed_cap_s"] == 0.0
    accs = {detail for _, what, detail in v.events() if what == "speedl_start"}
    assert accs == {"acc=4"}, accs


@pytest.mark.parametrize("fault, reason", [
    ("protective_stop@2.0", "protective_stop"),
    ("drop_connection@2.0::1.5", "connection_lost"),
    ("force_spike@2.0:120:0.3", "force_cap"),
    ("torque_spike@2.0:15:0.3", "torque_cap"),
    ("estop@2.0", "emergency_stop"),
])
def test_injected_fault_stops_the_trial_with_its_reason(vur_factory, tmp_path, fault, reason):
    """A fault two seconds after the control script starts ends the trial with its reason,
    keeps the data, and the arm's last command is a stop (or, on a dead link, the dashboard's
    stop or the controller's watchdog stopped it)."""
    v = vur_factory("--fault", fault)
    t0 = time.monotonic()
    m = _trial(v.host, tmp_path)
    assert m["failure_reason"] == reason, m
    # The fault comes 2 s after the control script starts; the rest of set-up (payload, FT
    # zeroing and its check, the gripper's activation: about 0.7 s) takes part of that, more
    # on a loaded machine. Some hundreds of ticks precede it.
    assert m["ticks"] > 100, "the data up to the fault is kept"
    df = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert len(df) == m["ticks"] and df["t_s"].is_monotonic_increasing
    assert time.monotonic() - t0 < 20
    if reason == "connection_lost":
        time.sleep(1.0)  # the link comes back after 1.5 s
    st = v.status()
    assert not st["speeding"] and st["commanded_speed"] == 0.0, st
    # What stopped the arm: the client's speedStop where it could get through; the
    # controller itself where it could not (a protective or emergency stop brakes the arm);
    # on a dead link, the dashboard's stop (its own socket) or the controller's watchdog.
    stop_events = {"force_cap": [("speed_stop", "")], "torque_cap": [("speed_stop", "")],
                   "protective_stop": [("halt", "protective stop")],
                   "emergency_stop": [("halt", "emergency stop")],
                   "connection_lost": [("halt", "dashboard stop"), ("halt", "RTDE watchdog")]}
    events = v.events()
    t_fault = next(t for t, what, _ in events if what == "fault")
    after = [(what, detail) for t, what, detail in events if t >= t_fault]
    hits = [i for i, (what, detail) in enumerate(after)
            if any(what == w and detail.startswith(d) for w, d in stop_events[reason])]
    assert hits, after[-20:]
    assert "speedl_start" not in [w for w, _ in after[hits[0]:]], "motion after the stop"


def test_dry_run_sends_no_motion_command(vur_factory, tmp_path):
    """A dry run reads the arm and logs what it would send, but uploads no script and sends no
    motion command, so the arm never moves."""
    v = vur_factory()
    pose0 = v.status()["tcp_pose"]
    log = tmp_path / "dry.jsonl"
    m = _trial(v.host, tmp_path, "backend.dry_run=true", f"backend.dry_run_log={log}",
               "max_duration_s=1.0")
    assert m["failure_reason"] == "max_duration"
    st = v.status()
    assert st["scripts"] == [] and st["motion_commands_received"] == 0
    assert np.allclose(st["tcp_pose"], pose0)
    lines = log.read_text().splitlines()
    assert json.loads(lines[0])["cmd"] == "speedL"
    speedl = [ln for ln in lines if json.loads(ln)["cmd"] == "speedL"]
    # One logged speedL a tick that commanded (all but the last, which stopped on the
    # duration): how many ticks that second holds is the machine's load (203 of 500 at a
    # load of 6 on this 2-core machine), not the dry run's.
    assert len(speedl) == m["ticks"] - 1 > 0, (len(speedl), m["ticks"])
    assert m["commands_sent"] == 0 and m["commands_logged_dry"] == len(speedl)
    assert json.loads(lines[-1])["cmd"] == "speedStop"  # the stop it would have sent last


def test_the_angular_speed_sent_is_within_its_cap(vur_factory):
    """3 rad/s asked about a tilted axis reaches the controller as speedL at
    backend.angular_speed_cap (1 rad/s) about the same axis; the linear part, under its own
    cap, arrives as it was asked."""
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory()
    b = from_trial_conf(_conf(v.host, *TOLERANT))
    try:
        b.reset(0)
        axis = np.array([0.6, 0.0, 0.8])
        for _ in range(5):
            b.command(np.concatenate([[0.0, 0.0, 0.01], 3.0 * axis]))
        sent = np.array(v.status()["speed_target"])
    finally:
        b.close()
    assert np.linalg.norm(sent[3:]) == pytest.approx(1.0, abs=1e-9)
    assert sent[3:] == pytest.approx(axis, abs=1e-9)
    assert sent[:3] == pytest.approx([0.0, 0.0, 0.01], abs=1e-12)


class _HangingMass:
    """The virtual UR's arm, frozen in one pose: the tool tilted 25° from pointing down, a
    mass ``m`` held still at ``r_tool`` (gripper frame) from the TCP, the TCP ``d`` along the
    flange z. Its wrench is the physics of that mass: ``f = m g``, ``tau = (R r) x f`` about
    the TCP (as UR's actual_TCP_force); the gripper itself weighs nothing here."""

    dt = 0.002
    wrench_includes_gripper = True
    gripper_mass_kg = 0.0

    def __init__(self, m: float, r_tool, d: float) -> None:
        from scipy.spatial.transform import Rotation

        from admitsim.backends.base import GripperState, Observation
        from admitsim.frames import GRAVITY_BASE

        down = Rotation.from_rotvec([np.pi, 0.0, 0.0])
        rot = Rotation.from_rotvec([0.0, np.radians(25.0), 0.0]) * down
        self.rot = rot.as_matrix()
        self.f = m * GRAVITY_BASE
        self.tau = np.cross(self.rot @ np.asarray(r_tool, float), self.f)
        wrench = np.concatenate([self.f, self.tau])
        self.obs = Observation(
            t=0.0, tcp_pose=np.concatenate([[0.4, -0.15, 0.25], rot.as_rotvec()]),
            tcp_twist=np.zeros(6), wrench_base=wrench, wrench_tool=wrench.copy(),
            accel_base=-GRAVITY_BASE, accel_tool=self.rot.T @ -GRAVITY_BASE,
            gripper=GripperState(0.05, True, True), q=np.zeros(6))

    def reset(self, seed=None):
        return self.obs

    def read(self):
        return self.obs

    def close(self) -> None:
        pass


def test_the_virtual_ur_publishes_the_torque_as_a_ur_does():
    """A 1.5 kg payload held 0.1 m off the TCP (gripper x), the wrist tilted 25°, the TCP 0.2 m
    from the flange: actual_TCP_force carries tau = r x m g about the TCP (1.33 N·m: the
    tilt leaves a lever of 0.1 m cos 25°), ft_raw_wrench the same force with the torque
    about the flange, (r + d) x m g in the flange frame; the backend's reading of either
    gives back the torque about the TCP. With that payload set on the controller
    (setPayload: its mass, its centre of gravity r + d from the flange) actual_TCP_force
    reads zero, torque included: the controller removes the set payload's gravity about the
    TCP, not about the flange (1.24 N·m left over if it did)."""
    from admitsim.backends.rtde_backend import wrenches
    from admitsim.virtual_ur import rtde_server
    from admitsim.virtual_ur.controller import VirtualUR

    m, r, d = 1.5, np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.0, 0.2])
    arm = _HangingMass(m, r, d[2])
    vur = VirtualUR(arm, tcp_offset=[*d, 0.0, 0.0, 0.0])
    out = rtde_server.outputs(vur)
    tcp_force, raw = np.array(out["actual_TCP_force"]), np.array(out["ft_raw_wrench"])
    # The lever is r's horizontal part: 0.1 m cos 25° (the tilt turns the gripper's x).
    assert np.linalg.norm(tcp_force[3:]) == pytest.approx(m * 9.81 * 0.1 * np.cos(np.radians(25)),
                                                          rel=1e-9)
    assert tcp_force == pytest.approx(np.concatenate([arm.f, arm.tau]), abs=1e-12)
    f_tool = arm.rot.T @ arm.f
    assert raw == pytest.approx(np.concatenate([f_tool, np.cross(r + d, f_tool)]), abs=1e-12)
    assert out["tcp_offset"] == [0.0, 0.0, 0.2, 0.0, 0.0, 0.0]
    for reading, is_raw in ((tcp_force, False), (raw, True)):
        base, tool = wrenches(reading, arm.rot, d, raw=is_raw)
        assert base == pytest.approx(tcp_force, abs=1e-12)
        assert tool == pytest.approx(raw, abs=1e-12)
    vur.payload_mass, vur.payload_cog = m, r + d  # setPayload(m, cog), flange frame
    comp = np.array(rtde_server.outputs(vur)["actual_TCP_force"])
    assert np.abs(comp).max() < 1e-12, comp
    lever_at_flange = np.cross(arm.rot @ (r + d), arm.f) - arm.tau
    assert np.linalg.norm(lever_at_flange) == pytest.approx(1.24, abs=0.01)


@pytest.mark.sim
def test_the_virtual_urs_arm_is_pushed_as_a_simulated_trials_is():
    """The virtual UR's arm takes the same configured pushes as a simulated trial (issue 14:
    the real-robot path rehearsed with them): a 20 N push down on the empty gripper from the
    start, with the arm held still, reads on the wrist sensor as 20 N more down (within 2 %),
    and stops when the push ends."""
    from admitsim.disturbances import DisturbedBackend
    from admitsim.virtual_ur.__main__ import make_from_conf

    backend, _ = make_from_conf(["push.force_N=[0,0,-20]", "push.body=gripper",
                                 "push.after_waypoint=1", "push.delay_s=0.2",
                                 "push.duration_s=0.4"])
    try:
        assert isinstance(backend, DisturbedBackend)
        obs = backend.reset(0)
        fz = []
        for _ in range(400):  # 0.8 s at 2 ms: before, during and after the push
            backend.command(np.zeros(6))
            obs = backend.read()
            fz.append(float(obs.wrench_base[2]))
        fz = np.asarray(fz)
        before, during, after = fz[50:90].mean(), fz[200:280].mean(), fz[360:].mean()
        assert during - before == pytest.approx(-20.0, rel=0.02), (before, during)
        assert abs(after - before) < 0.4, (before, after)
        # A client's set-up may take longer than a waypoint's timeout: the pushes' sequencer
        # has none, and a control script's start (load_script) makes it follow the task from
        # its first waypoint again.
        assert backend.task.timeout_s == float("inf")
        backend._seq.fail("test")
        backend.restart_task()
        assert not backend._seq.finished and backend._seq.index == 1
    finally:
        backend.close()
