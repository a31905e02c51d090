"""Unit tests of the waypoint sequencer and the metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from admitsim.core.metrics import (
    mass_stats,
    rmse,
    sag,
    segment,
    spring_sag_mm,
    trial_metrics,
)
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


def _carried_trial(dt: float = 0.002) -> dict:
    """5 s of a trial whose payload is carried from 1.0 s to 4.0 s. While carried, the TCP
    hangs 20 mm under p0 for 2.4 s and then 5 mm; p_a is 2 mm above p_ref over the first
    500 ticks (1 mm after them) and 3 mm above p0; the estimate alternates 1.49/1.51 kg
    from 0.5 s after the lift until the release."""
    t = np.arange(0.0, 5.0, dt)
    carrying = (t >= 1.0) & (t < 4.0)
    p0 = np.where(t >= 1.0, 0.22, 0.025)
    rel = t - 1.0
    tcp = p0 - np.where(carrying, np.where(rel < 2.4, 0.020, 0.005), 0.0)
    pa = p0 + 0.003
    i0 = int(np.argmax(carrying))
    pref = pa - np.where((np.arange(t.size) >= i0) & (np.arange(t.size) < i0 + 500), 0.002, 0.001)
    mass = np.where(carrying & (rel >= 0.5), 1.5 + 0.01 * (-1.0) ** np.arange(t.size), 0.0)
    return {"t_s": t, "carrying": carrying, "pa_z_m": pa, "pref_z_m": pref, "p0_z_m": p0,
            "tcp_z_m": tcp, "mass_est_kg": mass}


def test_trial_metrics_take_their_documented_segments():
    """RMSE over the 500 ticks from the lift (2 mm against p_ref, 3 mm against p0); sag over
    the 0.5 s ending settle_s = 3 s after the lift (the late 5 mm, not the early 20 mm);
    the mass over the carried stretch from 0.5 s after the lift: 1.5 kg ± 0.01 kg."""
    m = trial_metrics(_carried_trial(), settle_s=3.0, rmse_steps=500)
    assert m["t_lift_s"] == pytest.approx(1.0, abs=0.002)
    assert m["rmse_z_mm"] == pytest.approx(2.0, rel=1e-9)
    assert m["rmse_z_p0_mm"] == pytest.approx(3.0, rel=1e-9)
    assert m["sag_mm"] == pytest.approx(5.0, rel=1e-9)
    assert m["mass_estimate_kg"] == pytest.approx(1.5, abs=1e-4)
    assert m["mass_estimate_std_kg"] == pytest.approx(0.01, rel=1e-3)
    # A settle time past the release: the window ends at the release instead.
    assert trial_metrics(_carried_trial(), settle_s=10.0)["sag_mm"] == pytest.approx(5.0)
    # With settle_s = 1 s the window lies in the early, deeper sag.
    assert trial_metrics(_carried_trial(), settle_s=1.0)["sag_mm"] == pytest.approx(20.0)


def test_a_trial_stopped_while_carrying_has_no_rmse_or_sag_of_a_segment_it_did_not_reach():
    """Interrupted (or cut short by max_duration_s) 0.6 s after the lift, still carrying: the
    RMSE's 500 ticks (1 s) and the sag's settle_s were not reached, so both are NaN instead of
    a value over the part there is (which read as a better tracking); the mass estimate is
    over what there is. Stopped after the RMSE's segment but before settle_s: the RMSE only."""
    full = _carried_trial()
    i_lift = int(np.argmax(full["carrying"]))
    short = {k: v[: i_lift + 300] for k, v in full.items()}
    m = trial_metrics(short, settle_s=3.0, rmse_steps=500)
    assert math.isnan(m["rmse_z_mm"]) and math.isnan(m["rmse_z_p0_mm"])
    assert math.isnan(m["sag_mm"])
    assert m["t_lift_s"] == pytest.approx(1.0, abs=0.002)
    assert m["mass_estimate_kg"] == pytest.approx(1.5, abs=1e-4)
    longer = {k: v[: i_lift + 800] for k, v in full.items()}
    m = trial_metrics(longer, settle_s=3.0, rmse_steps=500)
    assert m["rmse_z_mm"] == pytest.approx(2.0, rel=1e-9) and math.isnan(m["sag_mm"])


def test_trial_metrics_of_a_trial_that_never_lifted_are_nan():
    """A trial that ended before the lift has no segment: every metric is NaN."""
    data = {k: v[:400] for k, v in _carried_trial().items()}  # 0.8 s, lift at 1.0 s
    m = trial_metrics(data)
    assert all(math.isnan(v) for v in m.values())


def test_spring_sag_is_the_design_cards_numbers():
    """The spring's static sag m g / K for the 1.5 kg payload: 49.0 mm at K = 300 N/m,
    8.2 mm at 1800, 5.9 mm at 2500 (DESIGN.md, to its 0.1 mm), inversely proportional to K
    over an array."""
    for k, mm in ((300.0, 49.0), (1800.0, 8.2), (2500.0, 5.9)):
        assert spring_sag_mm(1.5, k) == pytest.approx(mm, abs=0.06)
    ks = np.array([300.0, 600.0, 1200.0])
    at_300 = 300.0 * spring_sag_mm(1.5, 300.0)
    assert spring_sag_mm(1.5, ks) * ks == pytest.approx(np.full(3, at_300))
