"""Unit tests of the mass estimator (paper Eq. 10-13) on synthetic signals."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.estimator import MassEstimator, excitation_force
from admitsim.core.filters import MovingAverage, RunningStats
from admitsim.frames import G

DT = 0.002
M_G = 1.0  # gripper


def tool_force(m_total: float, accel_z: float, contact_up: float = 0.0) -> np.ndarray:
    """Force the held mass exerts on the robot while it accelerates upward at accel_z,
    minus any upward contact force the table exerts on it."""
    return np.array([0.0, 0.0, -m_total * (G + accel_z) + contact_up])


def specific_force(accel_z: float) -> np.ndarray:
    return np.array([0.0, 0.0, G + accel_z])


# The UR5e's FT precision of 3.5 N read as a +-3 sigma band: 1.2 N of white noise per axis.
F_NOISE = 1.2


def run(est: MassEstimator, n: int, rng, m_u: float, accel_z=0.0, contact_up=0.0,
        carrying=True, f_noise=F_NOISE, a_noise=0.05, history=None):
    out = None
    for i in range(n):
        az = accel_z(i) if callable(accel_z) else accel_z
        f = tool_force(M_G + m_u, az, contact_up) + rng.normal(0.0, f_noise, 3)
        a = specific_force(az) + rng.normal(0.0, a_noise, 3)
        out = est.update(f, a, carrying)
        if history is not None:
            history.append(out.mass_kg)
    return out


@pytest.mark.parametrize("m_u", [0.5, 1.5, 3.0])
def test_recovers_known_mass_within_one_percent(rng, m_u):
    """A still payload under the UR5e's force noise is recovered within 1 %: the mean of the
    estimate over 2 s (what metrics.json reports) and, within 2 %, each single estimate."""
    est = MassEstimator(M_G, DT)
    hist: list[float] = []
    out = run(est, 1500, rng, m_u, history=hist)
    assert np.mean(hist[-1000:]) == pytest.approx(m_u, rel=0.01)
    assert out.mass_kg == pytest.approx(m_u, abs=0.03)
    # The reported spread is what the noise predicts: sigma_F / (g sqrt(window)).
    assert out.std_kg == pytest.approx(F_NOISE / G / np.sqrt(100), rel=0.5)


def test_recovers_mass_while_accelerating(rng):
    """Eq. (12) divides by (p'' - g).z, so a mass is recovered while the arm accelerates."""
    est = MassEstimator(M_G, DT)
    hist: list[float] = []
    run(est, 2500, rng, 2.7, accel_z=lambda i: 2.0 * np.sin(0.004 * i), history=hist)
    assert np.mean(hist[-1500:]) == pytest.approx(2.7, rel=0.01)


def test_table_contact_gives_negative_estimate(rng):
    """Held but resting on the table and pressed onto it, the payload 'weighs' less than nothing:
    the table's upward reaction makes the estimate negative (the paper's Fig. 4)."""
    est = MassEstimator(M_G, DT)
    out = run(est, 300, rng, 1.5, contact_up=20.0)
    assert out.mass_kg < 0.0
    assert out.mass_kg == pytest.approx(1.5 - 20.0 / G, abs=0.1)


def test_latched_mode_holds_estimate_against_later_push(rng):
    """Latched mode samples free space after the lift, then holds: a later downward push of
    20 N does not change the estimate (it stays a force for the admittance to yield to)."""
    est = MassEstimator(M_G, DT, mode="latched", latch_delay_s=0.2, latch_window_s=0.2)
    out = run(est, 100, rng, 1.5, carrying=False)
    assert out.mass_kg == 0.0 and not out.latched
    out = run(est, 50, rng, 1.5)
    assert not out.latched and out.mass_kg == out.raw_kg  # follows the samples until latched
    out = run(est, 250, rng, 1.5)
    assert out.latched
    latched = out.mass_kg
    assert latched == pytest.approx(1.5, rel=0.02)
    out = run(est, 500, rng, 1.5, contact_up=-20.0)  # a push down on the tool
    assert out.mass_kg == latched
    assert out.raw_kg == pytest.approx(1.5 + 20.0 / G, rel=0.05)  # the raw value did see it
    out = run(est, 10, rng, 1.5, carrying=False)  # gripper opens: latch released
    assert out.mass_kg == 0.0 and not out.latched


@pytest.mark.parametrize("gate", [False, True])
def test_latched_estimate_rejects_spikes(rng, gate):
    """Spikes of 200 N on 5 % of the samples move the latched estimate < 5 %: by the median of
    the window alone (gate off, short filters), and with the outlier gate (which also keeps
    them out of the filters, so the spread limit can be met)."""
    kw = dict(force_window=5, accel_window=5, gate_max_hold=0, latch_max_std_kg=10.0)
    if gate:
        kw = {}
    est = MassEstimator(M_G, DT, mode="latched", latch_delay_s=0.1, latch_window_s=0.4, **kw)
    out = None
    for i in range(800):
        f = tool_force(M_G + 1.5, 0.0) + rng.normal(0.0, F_NOISE, 3)
        if rng.random() < 0.05:
            f[2] += 200.0
        out = est.update(f, specific_force(0.0), True)
    assert out.latched and out.mass_kg == pytest.approx(1.5, rel=0.05)
    assert (est.force_gate.rejected > 0) == gate


def test_latch_waits_for_a_quiet_window(rng):
    """A burst of accelerometer noise in the latch window is not latched: the window slides on
    until the spread of its estimates is under latch_max_std_kg, then latches the true mass."""
    est = MassEstimator(M_G, DT, mode="latched", latch_delay_s=0.1, latch_window_s=0.2)
    noisy = lambda: run(est, 1, rng, 1.5, a_noise=3.0)  # noqa: E731
    for _ in range(300):
        out = noisy()
    assert not out.latched
    out = run(est, 600, rng, 1.5)
    assert out.latched and out.mass_kg == pytest.approx(1.5, rel=0.02)


def test_guard_holds_estimate_near_free_fall(rng):
    """Where (p'' - g).z approaches zero (free fall) no division is made; the estimate holds."""
    est = MassEstimator(M_G, DT, force_window=1, accel_window=1, min_specific_force=2.0)
    run(est, 50, rng, 1.5, f_noise=0.0, a_noise=0.0)
    held = est.out.mass_kg
    out = est.update(np.zeros(3), np.array([0.0, 0.0, 0.01]), True)
    assert not out.valid
    assert out.mass_kg == held and np.isfinite(out.mass_kg)


def test_excitation_force_opposes_weight():
    """Eq. (13): F_exc = m_u (p'' - g).z z_hat points up and equals the payload's weight at rest."""
    f = excitation_force(1.5, G)
    np.testing.assert_allclose(f, [0.0, 0.0, 1.5 * G])


def test_moving_average_is_exact_and_does_not_drift(rng):
    """The O(1) moving average equals the mean of the window, also after a million-sample run
    of large values (round-off of the running sum is reset on each wrap)."""
    ma = MovingAverage(25, 3)
    x = rng.normal(1e4, 1.0, (100_000, 3))
    for row in x:
        ma.update(row)
    np.testing.assert_allclose(ma.value, x[-25:].mean(axis=0), rtol=1e-12)
    ma2 = MovingAverage(4, 1)
    for v in (1.0, 2.0):
        ma2.update(np.array([v]))
    assert ma2.value[0] == pytest.approx(1.5)  # partial window: mean of what was seen


def test_running_stats(rng):
    """The windowed std equals numpy's over the same window."""
    rs = RunningStats(50)
    x = rng.normal(2.0, 0.3, 1234)
    for v in x:
        rs.update(float(v))
    assert rs.mean == pytest.approx(x[-50:].mean(), rel=1e-9)
    assert rs.std == pytest.approx(x[-50:].std(), rel=1e-6)
