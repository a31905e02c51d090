"""The reference between waypoints (admitsim.core.reference) and the sequencer that uses it:
pure Python, milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.reference import RuckigReference, StepReference, make_reference
from admitsim.core.sequencer import Phase, TaskConf, WaypointSequencer, reference_of
from admitsim.params import ParamError

DT = 0.002
LIFT = ([0.40, -0.15, 0.025], [0.40, -0.15, 0.22])  # the task's grasp and lift waypoints


def _profile(gen, t0: float, seconds: float):
    """Sample a generator every tick from t0: (t, p, v, a) arrays, (n,) and (n, 3)."""
    t = t0 + DT * np.arange(round(seconds / DT) + 1)
    p, v, a = [], [], []
    for ti in t:
        gen.sample(ti)
        p.append(list(gen.p))
        v.append(list(gen.v))
        a.append(list(gen.a))
    return t, np.array(p), np.array(v), np.array(a)


@pytest.mark.parametrize("start,target", [LIFT, ([0.40, -0.15, 0.22], [0.58, -0.15, 0.22]),
                                          ([0.3, -0.2, 0.1], [0.5, 0.0, 0.3])])
def test_generated_reference_respects_its_own_limits(start, target):
    """The ruckig reference at 0.25 m/s, 1 m/s², 10 m/s³ (the defaults on a 0.5 m/s, 5 m/s²
    arm): the Euclidean speed, acceleration and jerk stay within the limits (speed and
    acceleration to 1e-9, jerk by finite differences to 1 %), the path is the straight line
    between the waypoints (off it by under 1 nm, a diagonal move included), and it ends on the
    target at rest."""
    gen = make_reference("ruckig", 0.5, 5.0, 0.5, 0.2, 10.0)
    gen.reset(1.0, start)
    gen.start(1.0, target)
    _, p, v, a = _profile(gen, 1.0, gen.duration + 0.1)
    speed = np.linalg.norm(v, axis=1)
    acc = np.linalg.norm(a, axis=1)
    assert speed.max() <= 0.25 * (1 + 1e-9) and acc.max() <= 1.0 * (1 + 1e-9)
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / DT
    assert jerk.max() <= 10.0 * 1.01
    u = np.subtract(target, start) / np.linalg.norm(np.subtract(target, start))
    rel = p - np.asarray(start)
    off_line = rel - np.outer(rel @ u, u)
    assert np.abs(off_line).max() < 1e-9
    assert gen.arrived and p[-1].tolist() == list(target) and speed[-1] == 0.0


def test_generated_lift_takes_the_time_optimal_duration():
    """A rest-to-rest move long enough to cruise, with the acceleration limit reached, takes
    T = L/v + v/a + a/j (the jerk-limited trapezoid): 0.195 m at 0.25 m/s, 1 m/s², 10 m/s³ is
    0.78 + 0.25 + 0.1 = 1.13 s, to 1 ms, and it cruises at the top speed for
    L/v - v/a - a/j = 0.43 s of it (to two ticks)."""
    gen = RuckigReference(0.25, 1.0, 10.0)
    gen.reset(0.0, LIFT[0])
    gen.start(0.0, LIFT[1])
    assert gen.duration == pytest.approx(0.195 / 0.25 + 0.25 / 1.0 + 1.0 / 10.0, abs=1e-3)
    t, _, v, _ = _profile(gen, 0.0, gen.duration)
    cruising = t[np.abs(v[:, 2] - 0.25) < 1e-9]
    assert cruising[-1] - cruising[0] == pytest.approx(0.195 / 0.25 - 0.25 - 0.1, abs=2 * DT)


def test_generated_reference_fractions_of_the_arms_limits():
    """The generator's limits come from the arm's keys: fractions of backend.speed_cap and of
    backend.acceleration (speedL's), so that changing the arm's acceleration changes both."""
    gen = reference_of(TaskConf(reference="ruckig", reference_speed_fraction=0.6,
                                reference_accel_fraction=0.25, reference_jerk=20.0),
                       speed_cap=0.5, acceleration=4.0)
    assert (gen.max_speed, gen.max_accel, gen.max_jerk) == pytest.approx((0.3, 1.0, 20.0))
    assert isinstance(reference_of(TaskConf()), StepReference)
    with pytest.raises(ValueError, match="speed_cap"):
        reference_of(TaskConf(reference="ruckig"))


def test_reference_keys_are_checked():
    """A reference that does not exist, or a fraction over the arm's limit, is one ParamError
    naming the key."""
    from admitsim.cli import compose
    from admitsim.config import validate

    with pytest.raises(ParamError, match=r"task\.reference='spline' \(expected one of step"):
        validate(compose(["task.reference=spline"]))
    with pytest.raises(ParamError, match=r"task\.reference_speed_fraction=1\.5"):
        validate(compose(["task.reference_speed_fraction=1.5"]))


def test_step_reference_is_the_papers():
    """The paper's step: p0 is the waypoint at once, with no velocity or acceleration (None:
    the rule's static form), and it is always "arrived"."""
    gen = StepReference()
    gen.reset(0.0, LIFT[0])
    gen.start(0.0, LIFT[1])
    assert gen.p == LIFT[1] and gen.v is None and gen.a is None and gen.arrived


WPS = [[0, 0, 0.3], [0, 0, 0.1], [0, 0, 0.02], [0, 0, 0.2], [0.2, 0, 0.2], [0.3, 0, 0.2]]


def test_sequencer_waits_for_the_generated_reference():
    """With a generated reference a TCP that rides on p0 reaches each waypoint only when p0
    arrives there: the task takes the sum of the segments' durations plus the two gripper
    waits (to a tick per waypoint), and p0 never jumps (at most v_max dt a tick)."""
    gen = RuckigReference(0.25, 1.0, 10.0)
    seq = WaypointSequencer(WPS, epsilon=0.0035, timeout_s=5.0, gripper_wait_s=0.5,
                            reference=gen)
    seq.reset(0.0, WPS[0])
    t, durations, p_prev, jump = 0.0, [], np.array(WPS[0], float), 0.0
    index = -1
    while not seq.finished and t < 30.0:
        ref = seq.update(t, list(seq.ref.p0))
        if ref.index != index:
            index = ref.index
            durations.append(gen.duration)
        jump = max(jump, float(np.linalg.norm(np.array(ref.p0) - p_prev)))
        p_prev = np.array(ref.p0)
        t += DT
    assert seq.phase == Phase.DONE and seq.reached == 6
    assert t == pytest.approx(sum(durations) + 2 * 0.5, abs=len(WPS) * 2 * DT)
    assert jump <= 0.25 * DT * (1 + 1e-9)


def test_sequencer_with_step_reference_is_unchanged():
    """The default reference is the paper's step: p0 is the current waypoint at every tick
    and has no velocity (v0, a0 None)."""
    seq = WaypointSequencer(WPS, epsilon=0.0035, timeout_s=2.0)
    ref = seq.update(0.0, WPS[0])
    assert ref.p0 == WPS[1] and ref.v0 is None and ref.a0 is None


def test_generated_reference_starts_at_the_tcp():
    """A generated reference begins where the arm is (the TCP at reset), not at waypoint 1,
    so a robot started 50 mm away is not asked to jump there."""
    gen = RuckigReference(0.25, 1.0, 10.0)
    seq = WaypointSequencer(WPS, epsilon=0.0035, timeout_s=5.0, reference=gen)
    start = [0.05, 0.0, 0.3]
    seq.reset(0.0, start)
    assert seq.update(0.0, start).p0 == pytest.approx(start)
    assert gen.duration > 0.2  # 50 mm at 0.25 m/s


def test_timeout_counts_from_the_references_arrival():
    """A generated segment slower than the timeout is not a failure of the arm: 0.2 m at
    0.05 m/s takes 4.2 s against a 2 s timeout, and a TCP riding p0 still reaches the
    waypoint. A TCP stuck 10 mm short fails with waypoint_timeout:2 at timeout + duration."""
    for stuck in (False, True):
        gen = RuckigReference(0.05, 1.0, 10.0)
        seq = WaypointSequencer([[0, 0, 0.3], [0, 0, 0.1]], epsilon=0.0035, timeout_s=2.0,
                                grasp_waypoint=1, release_waypoint=2, gripper_wait_s=0.0,
                                reference=gen)
        seq.reset(0.0, [0, 0, 0.3])
        t = 0.0
        while not seq.finished and t < 30.0:
            tcp = list(seq.ref.p0)
            if stuck and seq.index == 1:
                tcp[2] = max(tcp[2], 0.11)
            seq.update(t, tcp)
            t += DT
        if stuck:
            assert seq.failure == "waypoint_timeout:2"
            assert t == pytest.approx(gen.duration + 2.0, abs=3 * DT)
        else:
            assert gen.duration > 4.0 and seq.phase == Phase.DONE
