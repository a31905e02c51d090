"""The safety envelope and the robot-state checks, without a robot (milliseconds)."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.safety import REASONS, EnvelopeParams, SafetyEnvelope, check_robot_state

POSE = np.array([0.4, -0.15, 0.25, np.pi, 0.0, 0.0])
STILL = np.zeros(6)
HANGING = np.array([0.0, 0.0, -24.5, 0.0, 0.0, 0.0])  # 2.5 kg held still


@pytest.fixture
def env() -> SafetyEnvelope:
    return SafetyEnvelope(EnvelopeParams(speed_cap=0.5, tcp_speed_limit=0.75, force_cap=60.0))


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


@pytest.mark.parametrize("pose, twist, wrench, reason", [
    (POSE, STILL, np.array([0, 0, -61.0, 0, 0, 0]), "force_cap"),
    (POSE, STILL, np.array([45.0, 45.0, 0, 0, 0, 0]), "force_cap"),  # |F| = 63.6 N
    (POSE, np.array([0.8, 0, 0, 0, 0, 0]), HANGING, "speed_cap"),
    (np.array([0.4, -0.15, -0.06, np.pi, 0, 0]), STILL, HANGING, "workspace"),
    (POSE, STILL, np.array([np.nan, 0, 0, 0, 0, 0]), "force_cap"),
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
        EnvelopeParams(workspace_min=(0, 0, 0), workspace_max=(1, 1, 0))
    with pytest.raises(ValueError):
        EnvelopeParams(force_cap=0.0)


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
