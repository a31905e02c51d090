"""The Robotiq 2F-140: the virtual UR's gripper model (as the Robotiq manual states its
registers), the project's client, and an independent client from the package index
(``pyrobotiqur``, which waits for ``PRE`` to match its request and then for ``OBJ`` to leave 0)
against the virtual UR's URCap socket (port 63352)."""

from __future__ import annotations

import time

import pytest
from test_rtde_virtual_ur import VirtualURProcess

from admitsim.backends.base import GripperState
from admitsim.robotiq import STROKE_M, GripperError, ObjectStatus, RobotiqGripper, opening_m
from admitsim.virtual_ur.gripper import ACTIVATION_S, SPEED_RANGE_MPS, VirtualGripper
from admitsim.virtual_ur.process import free_loopback

DT = 0.002  # the virtual UR's cycle
OPEN_ARM = GripperState(STROKE_M, False, False)  # an arm whose fingers hold nothing


def _counts(opening: float) -> int:
    return round(255 * (1 - opening / STROKE_M))


def _active(opening: float = STROKE_M) -> tuple[VirtualGripper, float]:
    """An activated model and the controller time after activation."""
    g = VirtualGripper(opening)
    assert g.request("SET ACT 1", 0.0) == "ack" and g.get("STA") == 1
    t = 0.0
    while g.get("STA") != 3:
        t += DT
        g.step(DT, t, OPEN_ARM)
    assert t == pytest.approx(ACTIVATION_S, abs=2 * DT)
    return g, t


def _run(g: VirtualGripper, t: float, arm: GripperState = OPEN_ARM, max_s: float = 10.0):
    """Step until the fingers stop; returns (time taken, controller time, arm commands)."""
    t0, cmds = t, []
    while g.moving:
        assert t - t0 < max_s, "the fingers never stopped"
        t += DT
        cmd = g.step(DT, t, arm)
        if cmd is not None:
            cmds.append(cmd)
    return t - t0, t, cmds


# ---------------------------------------------------------------------------- the model


def test_opening_of_a_position():
    """0 is fully open (140 mm), 255 fully closed."""
    assert opening_m(0) == pytest.approx(STROKE_M)
    assert opening_m(255) == pytest.approx(0.0)
    assert opening_m(300) == pytest.approx(0.0)


def test_obj_is_0_from_the_request_until_the_fingers_arrive():
    """The manual: OBJ 0 while the fingers move towards the request, from the moment GTO is
    accepted (before a single step), and OBJ 3 only on arrival, at the requested position."""
    g, t = _active()
    assert g.request("SET POS 255 SPE 255 FOR 100", t) == "ack"
    assert g.get("PRE") == 255 and g.get("POS") == 0  # GTO 0: nothing moves yet
    assert g.request("SET GTO 1", t) == "ack"
    assert g.get("OBJ") == 0 and g.get("POS") == 0
    seen = []
    while g.moving:
        t += DT
        g.step(DT, t, OPEN_ARM)
        seen.append((g.get("POS"), g.get("OBJ")))
    assert all(obj == 0 for _, obj in seen[:-1]) and seen[-1] == (255, 3)
    assert [p for p, _ in seen] == sorted(p for p, _ in seen)


@pytest.mark.parametrize("start, target, spe", [(0, 255, 255), (255, 0, 255), (0, 128, 128),
                                                 (255, 128, 0), (128, 64, 200)])
def test_any_position_at_the_commanded_speed(start, target, spe):
    """A partial position is reached as a full one: at the finger speed of SPE (2F-140:
    30 mm/s at 0 .. 250 mm/s at 255, linear), ending exactly at the request with OBJ 3."""
    g, t = _active(opening_m(start))
    g.request(f"SET POS {target} SPE {spe} FOR 50", t)
    g.request("SET GTO 1", t)
    took, _, _ = _run(g, t)
    lo, hi = SPEED_RANGE_MPS
    expected = abs(opening_m(target) - opening_m(start)) / (lo + (hi - lo) * spe / 255)
    assert took == pytest.approx(expected, abs=2 * DT)
    assert (g.get("POS"), g.get("OBJ")) == (target, 3)


def test_a_new_position_while_moving_turns_the_fingers_at_once():
    """With GTO 1, a new POS starts a new motion (OBJ 0) towards it, and the arm's fingers
    are told the new direction."""
    g, t = _active()
    g.request("SET POS 255 SPE 255 FOR 50", t)
    g.request("SET GTO 1", t)
    cmds = []
    for _ in range(100):  # 0.2 s of closing
        t += DT
        cmds.append(g.step(DT, t, OPEN_ARM))
    mid = g.get("POS")
    assert 0 < mid < 255 and g.get("OBJ") == 0
    g.request("SET POS 0", t)
    assert g.get("OBJ") == 0 and g.get("PRE") == 0
    _, _, later = _run(g, t)
    assert [c for c in cmds if c] == ["close"] and later == ["open"]
    assert (g.get("POS"), g.get("OBJ")) == (0, 3)


def test_an_object_stops_the_fingers_closing_obj_2_and_opening_obj_1():
    """An object 60 mm wide between the fingers: a close stops on it (OBJ 2, at its width);
    fingers inside a 100 mm ring opening against it stop there (OBJ 1)."""
    g, t = _active()
    g.obstacle_m = 0.060
    g.request("SET POS 255 SPE 255 FOR 50", t)
    g.request("SET GTO 1", t)
    _, t, _ = _run(g, t)
    assert (g.get("POS"), g.get("OBJ")) == (_counts(0.060), 2)
    g.obstacle_m = None
    g.request("SET GTO 0", t)
    g.request("SET GTO 1", t)  # closes the rest of the way
    _, t, _ = _run(g, t)
    assert (g.get("POS"), g.get("OBJ")) == (255, 3)
    g.obstacle_m = 0.100
    g.request("SET POS 0", t)
    _, t, _ = _run(g, t)
    assert (g.get("POS"), g.get("OBJ")) == (_counts(0.100), 1)


def test_the_arms_object_stops_the_fingers_and_its_loss_is_reported():
    """The arm's fingers hold a 50 mm object (the PyBullet scene's grasp): the model's
    fingers stop on it, OBJ 2; when the arm loses it, the fingers go on to the request and
    report OBJ 3, as the manual says of a dropped object."""
    g, t = _active()
    g.request("SET POS 255 SPE 255 FOR 50", t)
    g.request("SET GTO 1", t)
    holding = GripperState(0.050, True, True)
    _, t, cmds = _run(g, t, holding)
    assert cmds == ["close"]
    assert (g.get("POS"), g.get("OBJ")) == (_counts(0.050), 2)
    t += DT
    g.step(DT, t, GripperState(0.0, True, False))  # the object slipped out
    assert g.get("OBJ") == 0
    _run(g, t, GripperState(0.0, True, False))
    assert (g.get("POS"), g.get("OBJ")) == (255, 3)


def test_a_motion_needs_activation():
    """GTO before activation moves nothing and raises the manual's fault 5."""
    g = VirtualGripper()
    g.request("SET POS 255 GTO 1", 0.0)
    assert g.get("FLT") == 5 and not g.moving and g.get("POS") == 0


def test_unknown_lines_are_answered_with_a_question_mark():
    g = VirtualGripper()
    assert [g.request(x, 0.0) for x in ("SET XYZ 1", "GET XYZ", "HELLO", "SET POS", "SET POS a")] \
        == ["?"] * 5


# ---------------------------------------------------------------------------- clients


@pytest.fixture
def vur():
    v = VirtualURProcess()
    yield v
    v.stop()


@pytest.mark.slow
def test_pyrobotiqur_moves_end_where_asked(vur):
    """The independent client's move(0), move(255), move(128) each return at the requested
    position with OBJ 3 (at destination), after the time the commanded speed takes."""
    pyrobotiqur = pytest.importorskip("pyrobotiqur")
    from pyrobotiqur.enums import ObjectStatus as PObj

    lo, hi = SPEED_RANGE_MPS
    with pyrobotiqur.RobotiqGripper(vur.host, timeout=2.0) as g:
        g.activate(poll_interval=0.02)
        prev = 0
        for target, spe in [(0, 255), (255, 255), (128, 128), (0, 64)]:
            t0 = time.monotonic()
            pos, obj = g.move(target, speed=spe, force=50)
            took = time.monotonic() - t0
            assert (pos, obj) == (target, PObj.AT_DEST), (target, pos, obj)
            expected = abs(opening_m(target) - opening_m(prev)) / (lo + (hi - lo) * spe / 255)
            # Never sooner than the fingers can travel; later by the polling and the load.
            assert expected - 0.02 <= took <= expected + 0.5, (target, took, expected)
            prev = target


@pytest.mark.slow
def test_pyrobotiqur_sees_an_object_while_closing_and_while_opening(vur):
    """An object of the stand-in's own between the fingers: the independent client's close
    returns OBJ 2 at its width, its open against a ring returns OBJ 1."""
    pyrobotiqur = pytest.importorskip("pyrobotiqur")
    from pyrobotiqur.enums import ObjectStatus as PObj

    with pyrobotiqur.RobotiqGripper(vur.host, timeout=2.0) as g:
        g.activate(poll_interval=0.02)
        assert vur.dashboard("virtual gripper object 60") == "gripper object 60 mm"
        assert g.move(255, speed=255) == (_counts(0.060), PObj.STOPPED_INNER_OBJECT)
        vur.dashboard("virtual gripper object none")
        assert g.move(255, speed=255) == (255, PObj.AT_DEST)
        vur.dashboard("virtual gripper object 100")
        assert g.move(0, speed=255) == (_counts(0.100), PObj.STOPPED_OUTER_OBJECT)


@pytest.mark.slow
def test_admitsim_client_moves_end_where_asked(vur):
    """The project's own client: activation, then move(0), move(255), move(128), each waited
    for (PRE, then OBJ leaving 0), end at the request with OBJ 3."""
    with RobotiqGripper(vur.host, timeout_s=2.0) as g:
        g.activate()
        assert g.get("STA") == 3
        for target in (0, 255, 128):
            g.move(target, speed=255, force=128)
            assert g.object_status() == ObjectStatus.MOVING or g.position() == target
            assert g.wait(target, timeout_s=3.0) == (target, ObjectStatus.AT_POSITION)


@pytest.mark.slow
def test_bad_arguments_and_refused_lines(vur):
    with RobotiqGripper(vur.host) as g:
        with pytest.raises(ValueError):
            g.move(256)
        with pytest.raises(GripperError):
            g.set(xyz=1)  # the URCap answers "?" to an unknown variable


def test_unreachable_gripper_is_one_line():
    with pytest.raises(GripperError, match="cannot reach") as err:
        RobotiqGripper(free_loopback(), timeout_s=0.5).connect()
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_the_backends_activation_deadline_reaches_the_urcap_client(vur, monkeypatch):
    """``backend.gripper_activation_timeout_s`` is the deadline of the URCap client's own
    wait for STA 3 too (it waited its default 5 s, whatever the key said)."""
    from admitsim.backends.rtde_backend import _GripperPoller

    asked: list[float] = []
    real = RobotiqGripper.activate

    def activate(self, timeout_s: float = 5.0) -> None:
        asked.append(timeout_s)
        real(self, timeout_s)

    monkeypatch.setattr(RobotiqGripper, "activate", activate)
    poller = _GripperPoller(vur.host, 63352, dry=False, speed=255, force=100)
    try:
        poller.activate(12.5)
    finally:
        poller.close()
    assert asked == [12.5]


@pytest.mark.slow
def test_a_cancel_stops_an_open_or_close_the_poller_has_taken_but_not_written(vur, monkeypatch):
    """A stop cancels the gripper's requests (the fingers hold what they hold). A request the
    poller thread had already taken from the queue, but not yet written to the socket, used
    to go out after the stop: now the write happens under a lock that cancel() takes, and only
    if no cancel came since the request was taken. A request after the cancel is sent."""
    import threading

    from admitsim.backends.rtde_backend import _GripperPoller

    taken, resume = threading.Event(), threading.Event()
    real = RobotiqGripper.move

    def move(self, *args, **kwargs):
        taken.set()  # the poller has taken the request: it is about to write it
        assert resume.wait(5.0)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(RobotiqGripper, "move", move)
    poller = _GripperPoller(vur.host, 63352, dry=False, speed=255, force=100)
    try:
        poller.activate(5.0)
        poller.request("close")
        assert taken.wait(5.0)
        poller.cancel()  # the stop, while the poller holds the taken request
        resume.set()
        time.sleep(0.5)  # the fingers would have moved well over 10 mm by now
        assert poller.state().opening_m == pytest.approx(STROKE_M, abs=1e-3)
        poller.request("close")  # a request after the cancel goes out
        deadline = time.monotonic() + 5.0
        while poller.state().opening_m > STROKE_M - 0.01:
            assert time.monotonic() < deadline, "the close after the cancel was not sent"
            time.sleep(0.02)
    finally:
        resume.set()
        poller.close()
