"""The RTDE backend, driven by the real ur_rtde client, against the virtual UR controller.

Each test starts ``python -m admitsim.virtual_ur`` on its own loopback address (127.x.y.z):
ur_rtde only connects to the controller's fixed ports, so addresses, not ports, keep
concurrent tests apart. Tests that need only the protocol use the kinematic FakeBackend as the
virtual UR's arm; the trial and the conformance check use the PyBullet scene (``sim``).
"""

from __future__ import annotations

import json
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
#: register protocol (admitsim/virtual_ur/server.py, ControlScript) before updating this.
PINNED_SCRIPT_SHA256 = "596761a93dfb175355b265245f9b94f8807528bf7ff85a654a61448f82ae8bf8"
FAKE = "tests.fakes:FakeBackend"


class VirtualURProcess(_VirtualURProcess):
    """The tests' virtual UR: the kinematic FakeBackend is its arm unless told otherwise."""

    def __init__(self, *args: str, robot: str = FAKE, log_dir: Path | None = None) -> None:
        super().__init__(*args, robot=robot, log_dir=log_dir)


@pytest.fixture
def vur_factory():
    started: list[VirtualURProcess] = []

    def make(*args: str, **kw) -> VirtualURProcess:
        v = VirtualURProcess(*args, **kw)
        started.append(v)
        return v

    yield make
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
        "check its register layout against admitsim/virtual_ur/server.py")


# ---------------------------------------------------------------------------- connecting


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


def test_accelerometer_that_does_not_read_up_is_refused_at_reset(vur_factory):
    """At rest the tool accelerometer, rotated into the base frame, reads +g up. One that reads
    -g (a flipped sign, a TCP offset rotated 180 degrees) would turn Eq. 12's estimate negative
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
    from admitsim.backends.check import check_backend
    from admitsim.backends.rtde_backend import from_trial_conf

    v = vur_factory(robot="pybullet")
    conf = _conf(v.host)
    check_backend(lambda: from_trial_conf(conf), deterministic=False, steps=100)


@pytest.mark.sim
def test_experiment_3_over_rtde_completes(vur_factory, tmp_path):
    """Experiment 3 over ur_rtde against the PyBullet arm: all six waypoints, the mass estimate
    within 5 % of the 1.5 kg payload, the tick period near 2 ms and recorded, and the arm told
    to stop at the end."""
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
    st = v.status()
    assert st["last_command_received"] in ("speed_stop", "stop_script")


@pytest.mark.parametrize("fault, reason", [
    ("protective_stop@1.0", "protective_stop"),
    ("drop_connection@1.0::1.5", "connection_lost"),
    ("force_spike@1.0:120:0.3", "force_cap"),
    ("estop@1.0", "emergency_stop"),
])
def test_injected_fault_stops_the_trial_with_its_reason(vur_factory, tmp_path, fault, reason):
    """A fault one second into the trial ends it with its reason, keeps the data, and the
    arm's last command is a stop (or, on a dead link, the controller's watchdog stopped it)."""
    v = vur_factory("--fault", fault)
    t0 = time.monotonic()
    m = _trial(v.host, tmp_path)
    assert m["failure_reason"] == reason, m
    # The fault comes 1 s after the control script starts; reset (FT zeroing, a 0.15 s pause)
    # takes part of that second, more on a loaded machine. Some hundreds of ticks precede it.
    assert m["ticks"] > 100, "the data up to the fault is kept"
    df = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert len(df) == m["ticks"] and df["t_s"].is_monotonic_increasing
    assert time.monotonic() - t0 < 15
    if reason == "connection_lost":
        time.sleep(1.0)  # the link comes back after 1.5 s
    st = v.status()
    assert not st["speeding"] and st["commanded_speed"] == 0.0, st
    # What stopped the arm last: the client's speedStop where it could get through; the
    # controller itself where it could not (a stopped program refuses commands; a dead link
    # carries none, and the watchdog stops the program).
    # The event log must hold that stop itself, after the fault: close() always ends with
    # stopScript, so the last command alone would not show that speedStop was sent.
    expected = {"force_cap": "speed_stop", "protective_stop": "protective_stop",
                "emergency_stop": "emergency_stop", "connection_lost": "watchdog_stop"}[reason]
    stop_event = {"force_cap": ("speed_stop", ""), "protective_stop": ("halt", "protective stop"),
                  "emergency_stop": ("halt", "emergency stop"),
                  "connection_lost": ("halt", "RTDE watchdog")}[reason]
    events = v.events()
    t_fault = next(t for t, what, _ in events if what == "fault")
    after = [(what, detail) for t, what, detail in events if t >= t_fault]
    hits = [i for i, (what, detail) in enumerate(after)
            if what == stop_event[0] and detail.startswith(stop_event[1])]
    assert hits, after[-20:]
    assert "speedl_start" not in [w for w, _ in after[hits[0]:]], "motion after the stop"
    assert st["last_command_executed"] in (expected, "stop_script"), st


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
    # Most of the 500 ticks of that second: on a loaded machine the loop skips some samples.
    assert len(lines) > 250 and json.loads(lines[0])["cmd"] == "speedL"
    speedl = [ln for ln in lines if json.loads(ln)["cmd"] == "speedL"]
    assert m["commands_sent"] == 0 and m["commands_logged_dry"] == len(speedl)
    assert json.loads(lines[-1])["cmd"] == "speedStop"  # the stop it would have sent last
