"""Pushes found in the readings (admitsim.core.metrics.detect_pushes): a real robot's run has
no configured push (a person pushes), and its compliance metrics come from what the wrist
felt. Unit tests on synthetic readings (a spring behind the paper's 100-sample filter), and one
short PyBullet trial whose configured pushes the detector must find again."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from fakes import FakeBackend

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.core.metrics import detect_pushes, push_metrics
from admitsim.core.sequencer import Phase
from admitsim.disturbances import compliance_metrics
from admitsim.trial import run_trial

DT = 0.002
WINDOW = 100  # the paper's moving average, samples
DELAY_S = 0.5 * (WINDOW - 1) * DT
K = 300.0


def _filtered(raw: np.ndarray) -> np.ndarray:
    """The conditioned force: a causal moving average of WINDOW samples, per axis."""
    kernel = np.ones(WINDOW) / WINDOW
    return np.column_stack([np.convolve(raw[:, i], kernel)[:len(raw)] for i in range(3)])


def _hold(rng, force_N=(0.0, 0.0, -10.0), t_on=4.0, t_off=6.5, n=5000, drift_N=0.0,
          waypoint=4):
    """Readings of an arm holding a waypoint from t = 2 s (a spring K, 1.5 kg carried), pushed
    with ``force_N`` from ``t_on`` to ``t_off`` (a step); the raw force has 1 N of noise per
    sample (the sensor model's) and may drift by ``drift_N`` over the run."""
    t = np.arange(n) * DT
    push = np.zeros((n, 3))
    push[(t >= t_on) & (t < t_off)] = force_N
    raw = push + rng.normal(0.0, 1.0, (n, 3))
    raw[:, 2] += -1.5 * 9.81 + drift_N * t / t[-1]
    # The TCP follows the spring with a 0.1 s lag (its own admittance dynamics).
    tcp = np.column_stack([np.convolve(push[:, i] / K, np.ones(50) / 50)[:n] for i in range(3)])
    tcp += [0.5, -0.15, 0.3]
    return {"t_s": t, "phase": np.where(t >= 2.0, int(Phase.DWELL), int(Phase.APPROACH)),
            "waypoint": np.where(t >= 2.0, waypoint, waypoint - 1),
            **{f"fext_{a}_N": c for a, c in zip("xyz", _filtered(raw).T)},
            **{f"tcp_{a}_m": c for a, c in zip("xyz", tcp.T)},
            "mass_est_kg": np.full(n, 1.5)}


@pytest.mark.parametrize("force", [(0.0, 0.0, -10.0), (0.0, 0.0, 20.0), (10.0, 0.0, 0.0),
                                   (0.0, -4.0, 3.0)])
def test_a_step_push_is_found_with_its_rows_and_force(rng, force):
    """A step push during a hold: found once, its rows within 10 ms of the true ones, its
    force within 3 % (5 % for the 5 N push, whose noise is relatively larger) and the spring's
    stiffness from it within 3 % of K."""
    data = _hold(rng, force)
    (found,) = detect_pushes(data, DELAY_S)
    rows, f = found
    t = data["t_s"]
    assert t[rows.start] == pytest.approx(4.0, abs=0.01)
    assert t[rows.stop - 1] == pytest.approx(6.5, abs=0.01)
    size = float(np.linalg.norm(force))
    np.testing.assert_allclose(f, force, atol=(0.05 if size < 6.0 else 0.03) * size)
    m = push_metrics(data, f, rows)
    assert m["stiffness_N_per_m"] == pytest.approx(K, rel=0.03)


def test_nothing_is_found_at_rest_or_in_a_slow_drift(rng):
    """Noise and a 1.5 N drift over 10 s (a warming sensor) are no push."""
    assert detect_pushes(_hold(rng, (0.0, 0.0, 0.0), drift_N=1.5), DELAY_S) == []


def test_a_push_below_the_threshold_is_not_seen(rng):
    """1.5 N is inside the 2 N band: the detector's stated limit."""
    assert detect_pushes(_hold(rng, (0.0, 0.0, -1.5)), DELAY_S) == []


def test_a_contact_waypoint_and_a_moving_arm_are_not_searched(rng):
    """A contact waypoint presses on purpose; a force change while the arm still moves (here
    the whole run) may be the payload's inertia: neither is a push."""
    data = _hold(rng, waypoint=4)
    assert detect_pushes(data, DELAY_S, skip_waypoints=[4]) == []
    moving = dict(data, tcp_x_m=data["tcp_x_m"] + 0.05 * data["t_s"])  # 50 mm/s throughout
    assert detect_pushes(moving, DELAY_S) == []


def test_a_settling_swing_is_no_push(tmp_path):
    """Experiment 4 at K = 1000 on the loop's test double: after the lift the arm swings to
    rest while the deceleration's force still changes. At the swing's turning point the TCP
    stands still for a moment (it moved less than 0.5 mm over 0.1 s) while the force changed
    by 2 N: no force before is taken from a force that is not steady, and no push is found
    (before that check, one of -2.1 N was)."""
    conf = validate(compose(["exp=4", "k=1000", "max_duration_s=3"]))
    m = run_trial(conf, tmp_path, backend_factory=FakeBackend, quiet=True)
    assert m["pushes"] == []


def test_two_pushes_in_one_hold_are_two(rng):
    """Two pushes 1.5 s apart in one hold: both found, each with its own force (within 5 %)
    and start."""
    data = _hold(rng, (0.0, 0.0, -10.0), t_on=3.0, t_off=4.5, n=5000)
    second = _hold(rng, (10.0, 0.0, 0.0), t_on=6.0, t_off=7.5, n=5000)
    both = dict(data)
    for a in "xyz":
        both[f"fext_{a}_N"] = data[f"fext_{a}_N"] + second[f"fext_{a}_N"] - (
            -1.5 * 9.81 if a == "z" else 0.0)
        both[f"tcp_{a}_m"] = data[f"tcp_{a}_m"] + second[f"tcp_{a}_m"] - data[f"tcp_{a}_m"][0]
    (_, f1), (r2, f2) = detect_pushes(both, DELAY_S)
    np.testing.assert_allclose(f1, [0, 0, -10.0], atol=0.5)
    np.testing.assert_allclose(f2, [10.0, 0, 0], atol=0.5)
    assert both["t_s"][r2.start] == pytest.approx(6.0, abs=0.02)  # twice the noise: 20 ms


@pytest.mark.sim
def test_the_pushes_of_a_trial_are_found_in_its_readings(tmp_path):
    """The paper's continuous estimate, pushed 10 N down and then 10 N along x while it holds
    waypoint 4 (PyBullet): read back as a run without configured pushes (a real robot's),
    the metrics find both pushes from the wrist's readings alone, and show what the
    configured ones show: rigid along z (over 20 K), the spring K along x (within 5 %), each
    force within 3 % of the configured one, each start within 30 ms."""
    pushes = ("[{force_N:[0,0,-10],after_waypoint:4,delay_s:3.5,duration_s:1.5},"
              "{force_N:[10,0,0],after_waypoint:4,delay_s:5.5,duration_s:1.5}]")
    conf = validate(compose(["exp=3", "task.dwell_s=[0,0,0,8,0,0]", "max_duration_s=9.5",
                             "estimator.mode=continuous", f"disturbance.pushes={pushes}"]))
    configured = run_trial(conf, tmp_path, quiet=True)["pushes"]
    from admitsim.recorder import read_timeseries

    df, _ = read_timeseries(tmp_path)
    data = {c: df[c].to_numpy() for c in df.columns}
    bare = dataclasses.replace(conf, disturbance=dataclasses.replace(conf.disturbance, pushes=[]))
    detected = compliance_metrics(bare, data)["pushes"]
    assert [p["source"] for p in detected] == ["detected", "detected"]
    z, x = detected
    assert z["stiffness_N_per_m"] > 20 * K
    assert x["stiffness_N_per_m"] == pytest.approx(K, rel=0.05)
    for got, want in zip(detected, configured):
        np.testing.assert_allclose(got["force_N"], want["force_N"], atol=0.3)
        assert got["t_start_s"] == pytest.approx(want["t_start_s"], abs=0.03)
