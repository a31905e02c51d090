"""The safety envelope and the robot-state checks, without a robot (milliseconds)."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.safety import (
    FORCE_CAP_N,
    FT_ACCURACY_N,
    REASONS,
    TORQUE_CAP_NM,
    EnvelopeParams,
    FollowingMonitor,
    FrozenSignal,
    SafetyEnvelope,
    check_robot_state,
    check_zeroed,
    min_stop_deceleration,
    workspace_around,
    workspace_shortfall,
)

POSE = np.array([0.4, -0.15, 0.25, np.pi, 0.0, 0.0])
STILL = np.zeros(6)
HANGING = np.array([0.0, 0.0, -24.5, 0.0, 0.0, 0.0])  # 2.5 kg held still
LIMITS = dict(speed_cap=0.5, angular_speed_cap=1.0, tcp_speed_limit=0.75,
              workspace_min=(-0.9, -0.9, -0.05), workspace_max=(0.9, 0.9, 0.9))


@pytest.fixture
def env() -> SafetyEnvelope:
    return SafetyEnvelope(EnvelopeParams(**LIMITS, force_cap=60.0))


def test_commands_are_capped_in_speed_keeping_direction(env):
    """A 2 m/s request leaves at the 0.5 m/s cap, pointing the same way."""
    v = env.clamp_command(np.array([2.0, 0.0, 0.0, 0.0, 0.0, 3.0]))
    assert np.linalg.norm(v[:3]) == pytest.approx(0.5)
    assert v[0] > 0 and v[1] == v[2] == 0
    assert np.linalg.norm(v[3:]) == pytest.approx(1.0)


def test_non_finite_command_becomes_zero(env):
    assert np.array_equal(env.clamp_command(np.array([np.nan, 0, 0, 0, 0, 0])), np.zeros(6))
    assert np.array_equal(env.clamp_command(np.zeros(3)), np.zeros(6))


def test_a_command_never_pushes_further_out_of_the_box(env):
    """At the floor of the box a downward command is zeroed, an upward one kept."""
    at_floor = np.array([0.4, 0.0, -0.05])
    assert env.clamp_command(np.array([0.1, 0, -0.1, 0, 0, 0]), at_floor)[2] == 0.0
    assert env.clamp_command(np.array([0.1, 0, 0.1, 0, 0, 0]), at_floor)[2] == pytest.approx(0.1)


def test_a_still_arm_holding_a_payload_passes(env):
    assert env.check(POSE, STILL, HANGING) is None
    # Turning at the commanded cap (1 rad/s) is within the measured limit (1.5 rad/s).
    assert env.check(POSE, np.array([0, 0, 0, 0.0, 0.0, 1.0]), HANGING) is None


@pytest.mark.parametrize("pose, twist, wrench, reason", [
    (POSE, STILL, np.array([0, 0, -61.0, 0, 0, 0]), "force_cap"),
    (POSE, STILL, np.array([45.0, 45.0, 0, 0, 0, 0]), "force_cap"),  # |F| = 63.6 N
    (POSE, np.array([0.8, 0, 0, 0, 0, 0]), HANGING, "speed_cap"),
    (POSE, np.array([0, 0, 0, 1.2, 0, 1.2]), HANGING, "angular_speed_cap"),  # 1.70 rad/s
    (POSE, np.array([0, 0, 0, 0, np.nan, 0]), HANGING, "angular_speed_cap"),
    (np.array([0.4, -0.15, -0.06, np.pi, 0, 0]), STILL, HANGING, "workspace"),
    (POSE, STILL, np.array([np.nan, 0, 0, 0, 0, 0]), "force_cap"),
    (POSE, STILL, np.array([0, 0, -24.5, 10.5, 0, 0]), "torque_cap"),
    (POSE, STILL, np.array([0, 0, -24.5, 7.5, -7.5, 0]), "torque_cap"),  # |tau| = 10.6 N·m
    (POSE, STILL, np.array([0, 0, -24.5, 0, 0, np.nan]), "torque_cap"),
    (POSE, STILL, np.array([0, 0, -61.0, 20.0, 0, 0]), "force_cap"),  # the force first
])
def test_each_limit_has_its_reason(env, pose, twist, wrench, reason):
    v = env.check(pose, twist, wrench)
    assert v is not None and v.reason == reason and v.reason in REASONS
    assert "\n" not in v.detail


def test_disabled_envelope_checks_nothing_but_still_caps(env):
    off = SafetyEnvelope(env.p, enabled=False)
    assert off.check(POSE, STILL, np.array([0, 0, -500.0, 0, 0, 0])) is None
    assert np.linalg.norm(off.clamp_command(np.array([3.0, 0, 0, 0, 0, 0]))[:3]) == pytest.approx(0.5)


def test_empty_box_or_bad_limits_are_refused():
    with pytest.raises(ValueError):
        EnvelopeParams(**{**LIMITS, "workspace_min": (0, 0, 0), "workspace_max": (1, 1, 0)})
    with pytest.raises(ValueError):
        EnvelopeParams(**LIMITS, force_cap=0.0)
    with pytest.raises(ValueError, match="torque_cap"):
        EnvelopeParams(**LIMITS, torque_cap=-1.0)


OK_STATE = dict(connected=True, seconds_since_sample=0.002, timeout_s=0.1,
                protective_stopped=False, emergency_stopped=False, safety_mode=1,
                runtime_state=2)


@pytest.mark.parametrize("change, reason", [
    ({}, None),
    ({"safety_mode": 2}, None),  # reduced mode is allowed
    ({"runtime_state": None}, None),  # a dry run expects no program
    ({"connected": False}, "connection_lost"),
    ({"seconds_since_sample": 0.2}, "connection_lost"),
    ({"protective_stopped": True, "safety_mode": 3}, "protective_stop"),
    ({"emergency_stopped": True, "protective_stopped": True}, "emergency_stop"),
    ({"safety_mode": 9}, "safety_mode"),
    ({"runtime_state": 1}, "program_stopped"),
])
def test_robot_state_reasons(change, reason):
    v = check_robot_state(**{**OK_STATE, **change})
    assert (v.reason if v else None) == reason


# ---------------------------------------------------------------------------- limits


def test_one_force_cap_default_shared_by_envelope_and_config():
    """The envelope and backend.force_cap default to the same 50 N, the FT sensor's range."""
    from admitsim.backends.rtde_backend import RtdeConf

    assert FORCE_CAP_N == 50.0
    assert EnvelopeParams(**LIMITS).force_cap == RtdeConf().force_cap == FORCE_CAP_N


def test_one_torque_cap_default_shared_by_envelope_and_config():
    """The envelope and backend.torque_cap default to the same 10 N·m, the UR5e FT sensor's
    torque range (below the wrist joints' 28 N·m)."""
    from admitsim.backends.rtde_backend import RtdeConf

    assert TORQUE_CAP_NM == 10.0
    assert EnvelopeParams(**LIMITS).torque_cap == RtdeConf().torque_cap == TORQUE_CAP_NM


def test_an_off_centre_payload_passes_and_a_hard_twist_stops(env):
    """1.5 kg held 0.1 m to the side of the TCP, the wrist still: tau = r x m g = 1.47 N·m,
    a seventh of the 10 N·m cap, passes; the same arm's payload twisted by a person with
    11 N·m on top of it stops the arm as torque_cap, naming the magnitude."""
    m, g = 1.5, np.array([0.0, 0.0, -9.81])
    f = m * g
    tau = np.cross([0.1, 0.0, 0.0], f)
    assert np.linalg.norm(tau) == pytest.approx(1.47, abs=0.01)
    assert env.check(POSE, STILL, np.concatenate([f, tau])) is None
    v = env.check(POSE, STILL, np.concatenate([f, tau + [0.0, 0.0, 11.0]]))
    assert v is not None and v.reason == "torque_cap" and v.reason in REASONS
    assert "11.10 N·m > 10 N·m" in v.detail and "\n" not in v.detail


@pytest.mark.parametrize("value", ["-1", "0", "1000"])
def test_a_bad_torque_cap_is_one_line_naming_the_key(value):
    """A negative, zero or absurd backend.torque_cap (above the sensor's 10 N·m range) is
    refused with one line naming the key, before anything connects."""
    from admitsim.cli import compose
    from admitsim.config import ConfigError, validate

    with pytest.raises(ConfigError, match=r"backend\.torque_cap") as err:
        validate(compose(["exp=3", "backend=rtde", "backend.host=127.0.0.1",
                          f"backend.torque_cap={value}"]))
    assert "\n" not in str(err.value)


def test_the_angular_speed_is_capped_alone(env):
    """3 rad/s about a tilted axis leaves at the 1 rad/s cap about the same axis; the linear
    part, under its own cap, is left as it was (the two caps are separate)."""
    axis = np.array([0.6, 0.0, 0.8])
    v = env.clamp_command(np.concatenate([[0.1, 0.0, -0.2], 3.0 * axis]))
    assert np.linalg.norm(v[3:]) == pytest.approx(1.0)
    assert v[3:] / np.linalg.norm(v[3:]) == pytest.approx(axis)
    assert v[:3] == pytest.approx([0.1, 0.0, -0.2])
    slow = np.array([0.0, 0.0, 0.0, 0.0, 0.5, 0.0])
    assert env.clamp_command(slow) == pytest.approx(slow)


def test_stop_deceleration_floor_stops_within_10_cm_from_the_cap():
    """v² = 2 a d: from 0.5 m/s within 0.1 m needs 1.25 m/s², and stopping at that
    deceleration covers exactly 0.1 m."""
    a = min_stop_deceleration(0.5)
    assert a == pytest.approx(1.25)
    assert 0.5 ** 2 / (2 * a) == pytest.approx(0.1)


def test_default_workspace_fits_the_default_task_with_the_margin():
    """The default box is the default waypoints' box, 0.1 m around it, to the millimetre;
    every waypoint then has at least 0.1 m of room and none has much more than that on its
    tightest side."""
    from admitsim.backends.rtde_backend import RtdeConf
    from admitsim.core.sequencer import TaskConf

    wps = TaskConf().waypoints
    conf = RtdeConf()
    assert (conf.workspace_min, conf.workspace_max) == workspace_around(wps)
    assert workspace_shortfall(wps, conf.workspace_min, conf.workspace_max) is None
    # x from 0.40 to 0.72, z from 0.025 to 0.25: a box of 0.52 x 0.2 x 0.425 m, not +-0.9 m.
    assert conf.workspace_min == pytest.approx([0.30, -0.25, -0.075])
    assert conf.workspace_max == pytest.approx([0.82, -0.05, 0.35])


def test_a_waypoint_too_close_to_the_box_is_named():
    short = workspace_shortfall([[0.4, 0.0, 0.2], [0.4, 0.0, 0.02]], [0, -1, -0.05], [1, 1, 1])
    assert short == (1, 2, "min", pytest.approx(0.07))


# ---------------------------------------------------------------------------- sensor health


def test_a_live_reading_is_never_frozen(rng):
    """1 N of noise at 500 Hz: 10 s of samples, no stop."""
    f = FrozenSignal(0.05)
    for i in range(5000):
        assert f.check(i * 0.002, rng.normal(0.0, 1.0, 6)) is None


def test_a_frozen_reading_stops_after_stale_s():
    """The same six values, bit for bit, at 500 Hz: a stop once the value is 50 ms old (the
    25th or 26th repeat, as the float sum of the timestamps falls), never before, and from
    then on at every sample."""
    f = FrozenSignal(0.05)
    w = np.array([0.1, -0.2, -14.7, 0.01, 0.0, 0.02])
    hits = [i for i in range(100) if f.check(1.0 + i * 0.002, w.copy()) is not None]
    assert hits and hits[0] in (25, 26) and hits == list(range(hits[0], 100))
    v = f.check(1.3, w)
    assert v.reason == "ft_frozen" and v.reason in REASONS and "\n" not in v.detail


def test_a_frozen_reading_is_bit_identical_not_merely_close():
    """A change in the last bit is a live sensor (a quantised one still jitters)."""
    f = FrozenSignal(0.05)
    w = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    for i in range(100):
        w2 = w.copy()
        w2[0] = np.nextafter(w[0], 2.0) if i % 2 else w[0]
        assert f.check(i * 0.002, w2) is None


@pytest.mark.parametrize("wrench, ok", [
    ([0.5, -0.3, 1.2, 0.01, 0.02, 0.0], True),
    ([0.0, 0.0, -14.7, 0.0, 0.0, 0.0], False),  # the zeroing that did not zero (issue 13)
    ([2.9, 2.9, 0.0, 0.0, 0.0, 0.0], False),  # |F| = 4.1 N > 4.0 N
    ([0.0, 0.0, 0.0, 0.25, 0.2, 0.0], False),  # |tau| = 0.32 N·m > 0.3 N·m
    ([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0], False),
])
def test_zeroed_reading_within_the_sensors_accuracy(wrench, ok):
    v = check_zeroed(wrench)
    assert (v is None) == ok
    if v is not None:
        assert v.reason == "ft_zeroing" and v.reason in REASONS and "\n" not in v.detail
    assert FT_ACCURACY_N == 4.0


# ---------------------------------------------------------------------------- following


def _follow(mon: FollowingMonitor, command, measured, seconds: float, t0: float = 0.0):
    """Feed ``seconds`` of 2 ms samples; the time of the first violation, or None."""
    n = int(round(seconds / 0.002))
    for i in range(n):
        mon.commanded(command)
        v = mon.check(t0 + i * 0.002, measured(i * 0.002))
        if v is not None:
            return t0 + i * 0.002, v
    return None


def test_an_arm_that_follows_the_ramp_passes():
    """speedL ramps at 5 m/s² to 0.37 m/s (74 ms); an arm doing so, two samples late,
    never leaves a 0.1 m/s bound."""
    mon = FollowingMonitor(5.0, 0.1, 0.2)
    cmd = np.array([0.0, 0.0, -0.37, 0, 0, 0])
    late = lambda t: np.array([0, 0, -min(0.37, 5.0 * max(0.0, t - 0.004)), 0, 0, 0])
    assert _follow(mon, cmd, late, 2.0) is None


def test_a_stalled_arm_stops_after_the_grace_period():
    """Commanded 0.37 m/s, the arm stands still (the issue's stall): the expected speed
    passes the 0.1 m/s bound after 0.1 / 5 = 20 ms, then the 0.2 s grace runs out: a stop at
    0.22 s (+- one sample), as not_following."""
    mon = FollowingMonitor(5.0, 0.1, 0.2)
    hit = _follow(mon, np.array([0.0, 0.0, -0.37, 0, 0, 0]), lambda t: np.zeros(6), 2.0)
    assert hit is not None
    t, v = hit
    assert t == pytest.approx(0.222, abs=0.005)
    assert v.reason == "not_following" and v.reason in REASONS and "\n" not in v.detail


def test_a_short_disturbance_is_forgiven():
    """A 0.15 s push that holds the arm (shorter than the grace) is no stop."""
    mon = FollowingMonitor(5.0, 0.1, 0.2)
    cmd = np.array([0.2, 0.0, 0.0, 0, 0, 0])

    def measured(t):
        v = min(0.2, 5.0 * t)
        return np.array([0.0 if 1.0 <= t < 1.15 else v, 0, 0, 0, 0, 0])

    assert _follow(mon, cmd, measured, 3.0) is None


def test_a_blocked_wrist_stops_after_the_grace_period_and_the_linear_part_alone_passes():
    """The angular part has its own ramp (speedL's acceleration, in rad/s²) and bound:
    commanded 0.5 rad/s about z while the wrist stands still (the TCP still moves as told),
    the expected angular speed passes 0.2 rad/s after 0.2 / 5 = 40 ms, then the 0.2 s grace
    runs out: a stop at 0.24 s (+- one sample) naming the angular velocity. Without an angular
    bound the same arm passes; one that turns two samples late never leaves the bound."""
    cmd = np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.5])
    linear = lambda t: min(0.1, 5.0 * t)
    wrist_held = lambda t: np.array([linear(t), 0, 0, 0, 0, 0.0])
    hit = _follow(FollowingMonitor(5.0, 0.1, 0.2, 0.2), cmd, wrist_held, 2.0)
    assert hit is not None
    t, v = hit
    assert t == pytest.approx(0.242, abs=0.005)
    assert v.reason == "not_following" and "rad/s" in v.detail and "\n" not in v.detail
    assert _follow(FollowingMonitor(5.0, 0.1, 0.2), cmd, wrist_held, 2.0) is None
    late = lambda t: np.array([linear(t), 0, 0, 0, 0, min(0.5, 5.0 * max(0.0, t - 0.004))])
    mon = FollowingMonitor(5.0, 0.1, 0.2, 0.2)
    assert _follow(mon, cmd, late, 2.0) is None
    # The worst errors are kept: two samples of 5 rad/s² (0.02 rad/s), no linear error.
    assert mon.worst_radps == pytest.approx(0.02, abs=1e-9) and mon.worst_mps < 1e-12


@pytest.mark.parametrize("key, value, shown", [
    ("speed_cap", 3.0, "backend.speed_cap=3.0"), ("force_cap", 500.0, "backend.force_cap=500.0"),
    ("watchdog_hz", 0.0, "backend.watchdog_hz=0.0"),
    ("control_period_s", 0.1, "backend.control_period_s=0.1"),
])
def test_a_config_changed_after_validation_does_not_reach_the_arm(key, value, shown):
    """The Python API can change a validated config; the backend checks the caps, the
    watchdog and every cross-field rule again when it is built, before it connects (the
    virtual UR took 2004 speedL at 3 m/s with no watchdog before)."""
    from admitsim.backends.rtde_backend import from_trial_conf
    from admitsim.cli import compose
    from admitsim.config import ConfigError, validate

    conf = validate(compose(["exp=3", "backend=rtde", "backend.host=127.0.0.1"]))
    setattr(conf.backend, key, value)
    with pytest.raises(ConfigError) as err:
        from_trial_conf(conf)  # nothing listens on 127.0.0.1: it would fail to connect later
    assert shown in str(err.value)
