"""Unit tests of the waypoint sequencer and the metrics."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.metrics import mass_stats, rmse, sag, segment
from admitsim.core.sequencer import Phase, WaypointSequencer

WPS = [[0, 0, 0.3], [0, 0, 0.1], [0, 0, 0.02], [0, 0, 0.2], [0.2, 0, 0.2], [0.3, 0, 0.2]]


def make(**kw) -> WaypointSequencer:
    args = dict(epsilon=0.0035, timeout_s=2.0, grasp_waypoint=3, release_waypoint=6,
                gripper_wait_s=0.5)
    args.update(kw)
    return WaypointSequencer(WPS, **args)


def test_walks_through_all_waypoints_with_gripper_events():
    """A TCP that sits on each reference in turn reaches all six waypoints, closing the gripper
    at waypoint 3 and opening it at 6, each after holding still for the gripper wait."""
    seq = make()
    t, events, dt = 0.0, [], 0.002
    while not seq.finished and t < 20:
        ref = seq.update(t, seq.waypoints[seq.index] + [0.002, 0, 0])  # 2 mm off: inside eps
        if ref.gripper:
            events.append((ref.index + 1, ref.gripper, round(t, 3)))
        t += dt
    assert seq.phase == Phase.DONE and seq.reached == 6
    assert [e[:2] for e in events] == [(3, "close"), (6, "open")]
    assert seq.t_lift - seq.t_grasp == pytest.approx(0.5, abs=dt)


def test_epsilon_is_euclidean():
    """Reached means |p_tcp - p0| < epsilon: 3 mm in each of x and y (4.2 mm) is not reached."""
    seq = make()
    seq.update(0.0, np.array(WPS[0]) + [0.003, 0.003, 0.0])
    assert seq.index == 0
    seq.update(0.002, np.array(WPS[0]) + [0.002, 0.002, 0.0])  # 2.8 mm
    assert seq.index == 1


def test_timeout_names_the_waypoint():
    """A TCP that sags 10 mm below the lift waypoint never reaches it: waypoint_timeout:4."""
    seq = make(gripper_wait_s=0.0)
    t = 0.0
    while not seq.finished:
        target = seq.waypoints[seq.index]
        seq.update(t, target - [0, 0, 0.010] if seq.index >= 3 else target)
        t += 0.002
    assert seq.phase == Phase.FAILED and seq.failure == "waypoint_timeout:4"
    assert seq.reached == 3
    assert seq.update(t, np.zeros(3)).carrying  # still holding the payload when it failed


def test_metrics_on_known_signals():
    """RMSE of a constant error is that error; sag of a TCP 5 mm under p0 is 5 mm."""
    assert rmse(np.full(500, 0.002)) == pytest.approx(0.002)
    assert np.isnan(rmse(np.array([])))
    assert sag(np.full(10, 0.2), np.full(10, 0.195)) == pytest.approx(0.005)
    assert segment(10, 500, 200) == slice(10, 200)
    assert segment(None, 500, 200) is None
    mean, std = mass_stats(np.array([1.4, 1.6]))
    assert (mean, std) == (pytest.approx(1.5), pytest.approx(0.1))
