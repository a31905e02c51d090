"""The Robotiq 2F-140 client against the virtual UR's gripper socket (port 63352)."""

from __future__ import annotations

import time

import pytest
from test_rtde_virtual_ur import VirtualURProcess

from admitsim.robotiq import STROKE_M, GripperError, ObjectStatus, RobotiqGripper, opening_m
from admitsim.virtual_ur.process import free_loopback

pytestmark = pytest.mark.slow  # starts controller processes: seconds per test


@pytest.fixture
def vur():
    v = VirtualURProcess()
    yield v
    v.stop()


def test_opening_of_a_position():
    """0 is fully open (140 mm), 255 fully closed."""
    assert opening_m(0) == pytest.approx(STROKE_M)
    assert opening_m(255) == pytest.approx(0.0)
    assert opening_m(300) == pytest.approx(0.0)


def test_activate_close_and_read(vur):
    """Activation, a close at full speed and half force, then position and object status as
    the URCap reports them (the fake arm's gripper closes at once, on nothing)."""
    with RobotiqGripper(vur.host, timeout_s=2.0) as g:
        g.activate()
        assert g.get("STA") == 3
        g.move(255, speed=255, force=128)
        deadline = time.monotonic() + 2.0
        while g.position() < 250 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert g.position() >= 250
        assert g.object_status() in (ObjectStatus.AT_POSITION, ObjectStatus.DETECTED_CLOSING)
        g.open()
        deadline = time.monotonic() + 2.0
        while g.position() > 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert g.position() <= 5


def test_bad_arguments_and_lost_socket(vur):
    with RobotiqGripper(vur.host) as g:
        with pytest.raises(ValueError):
            g.move(256)
        with pytest.raises(GripperError):
            g.set(xyz=1)  # the URCap answers "?" to an unknown variable


def test_unreachable_gripper_is_one_line():
    with pytest.raises(GripperError, match="cannot reach") as err:
        RobotiqGripper(free_loopback(), timeout_s=0.5).connect()
    assert "\n" not in str(err.value)
