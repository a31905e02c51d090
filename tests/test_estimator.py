"""Unit tests of the mass estimators (paper Eq. 8-11) and the force conditioner in front of
them, on synthetic signals."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from admitsim.core.estimator import (
    ESTIMATORS,
    EstimatorConf,
    EstimatorSample,
    excitation_force,
    make_estimator,
)
from admitsim.core.filters import ForceConditioner, MovingAverage, RunningStats
from admitsim.frames import G

DT = 0.002
M_G = 1.0  # gripper


#: The filter windows these tests were written for (25 samples, 50 ms); the trial's default is
#: 100 (EstimatorConf), which test_admittance's closed loop uses.
WINDOWS = dict(force_window=25, accel_window=25)


class MassEstimator:
    """The controller's chain in miniature: conditioner, then the mode's estimator, fed the
    raw force and specific force (keyword arguments are EstimatorConf keys)."""

    def __init__(self, m_g: float, dt: float, **keys) -> None:
        conf = replace(EstimatorConf(), **(WINDOWS | keys))
        self.conditioner = ForceConditioner.from_conf(conf)
        self.estimator = make_estimator(conf, m_g, dt)
        self.sample = EstimatorSample()

    @property
    def force_gate(self):
        return self.conditioner.force_gate

    @property
    def out(self):
        return self.estimator.out

    @property
    def specific_force_z(self) -> float:
        return self.conditioner.specific_force[2]

    def update(self, f, a, carrying: bool, gripper_event: bool = False):
        c, s = self.conditioner, self.sample
        s.fresh = c.update(f, a)
        s.force, s.specific_force = c.force, c.specific_force
        s.settled, s.carrying, s.gripper_event = c.settled, carrying, gripper_event
        return self.estimator.update(s)


def tool_force(m_total: float, accel_z: float, contact_up: float = 0.0) -> np.ndarray:
    """Force the held mass exerts on the robot while it accelerates upward at accel_z,
    minus any upward contact force the table exerts on it."""
    return np.array([0.0, 0.0, -m_total * (G + accel_z) + contact_up])


def specific_force(accel_z: float) -> np.ndarray:
    return np.array([0.0, 0.0, G + accel_z])


# The UR5e's FT precision of 3.5 N read as a +-3 sigma band: 1.2 N of white noise per axis.
F_NOISE = 1.2


def run(est: MassEstimator, n: int, rng, m_u: float, accel_z=0.0, contact_up=0.0,
        carrying=True, f_noise=F_NOISE, a_noise=0.05, history=None, gripper_event=False):
    out = None
    for i in range(n):
        az = accel_z(i) if callable(accel_z) else accel_z
        f = tool_force(M_G + m_u, az, contact_up) + rng.normal(0.0, f_noise, 3)
        a = specific_force(az) + rng.normal(0.0, a_noise, 3)
        out = est.update(f, a, carrying, gripper_event)
        if history is not None:
            history.append(out.mass_kg)
    return out


@pytest.mark.parametrize("m_u", [0.5, 1.5, 3.0])
def test_recovers_known_mass_within_one_percent(rng, m_u):
    """A still payload under the UR5e's force noise is recovered within 1 %: the mean of the
    estimate over 2 s (what metrics.json reports); the last single estimate within 30 g."""
    est = MassEstimator(M_G, DT)
    hist: list[float] = []
    out = run(est, 1500, rng, m_u, history=hist)
    assert np.mean(hist[-1000:]) == pytest.approx(m_u, rel=0.01)
    assert out.mass_kg == pytest.approx(m_u, abs=0.03)


@pytest.mark.parametrize("m_u", [0.5, 3.0])
def test_reported_spread_is_what_the_filtered_noise_predicts(m_u):
    """``std_kg`` is the spread of Eq. (10) over the last ``spread_window`` (W = 100) ticks, of
    signals through a 25-sample moving average. Linearised, Eq. (10)'s noise is
    ``-(δf_z + m δa_z) / g`` (``m`` the held mass with the gripper), of variance
    ``(σ_f² + m² σ_a²) / (N g²)`` after the N-sample average, whose autocorrelation is
    ``1 - k/N``; a window's spread then has the mean square
    ``σ² (1 - (1 + 2 Σ_k (1 - k/W) ρ_k) / W)``. Over 20,000 ticks (200 windows) the mean
    square of the reported spread is that within 15 % (measured 0.97-1.06 of it over seeds;
    a spread scaled by 1.3 or 0.7 fails)."""
    rng = np.random.default_rng(7)
    est = MassEstimator(M_G, DT)
    a_noise = 0.05
    sq = []
    for i in range(20000):
        f = tool_force(M_G + m_u, 0.0) + rng.normal(0.0, F_NOISE, 3)
        a = specific_force(0.0) + rng.normal(0.0, a_noise, 3)
        out = est.update(f, a, True)
        if i >= 500:  # the windows full
            sq.append(out.std_kg ** 2)
    n, w = WINDOWS["force_window"], 100
    assert EstimatorConf().spread_window == w
    rho = [1.0 - k / n if k < n else 0.0 for k in range(w)]
    var = (F_NOISE ** 2 + (M_G + m_u) ** 2 * a_noise ** 2) / (n * G ** 2)
    expected = var * (1.0 - (1.0 + 2.0 * sum((1.0 - k / w) * rho[k] for k in range(1, w))) / w)
    assert np.mean(sq) == pytest.approx(expected, rel=0.15)


def test_recovers_mass_while_accelerating(rng):
    """Eq. (10) divides by (p'' - g).z, so a mass is recovered while the arm accelerates."""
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
    noisy = lambda: run(est, 1, rng, 1.5, a_noise=3.0)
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
    """Eq. (11): F_exc = m_u (p'' - g).z z_hat points up and equals the payload's weight at rest."""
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


# ---------------------------------------------------------------------------------------------
# The seam: the registry, the conditioner
# ---------------------------------------------------------------------------------------------


def test_every_mode_is_registered_and_offered():
    """estimator.mode offers exactly the registered modes, and each builds from the config."""
    from dataclasses import fields

    from admitsim.core.estimator import MODES
    from admitsim.params import info_of

    choices = info_of(next(f for f in fields(EstimatorConf) if f.name == "mode")).choices
    assert tuple(choices) == MODES == tuple(ESTIMATORS) == ("continuous", "latched", "gated")
    for mode, cls in ESTIMATORS.items():
        assert type(make_estimator(EstimatorConf(mode=mode), M_G, DT)) is cls


def test_conditioner_skips_stale_samples_and_reports_settling(rng):
    """A repeated FT sample is a dropout: the filters hold, the sample is not fresh, and the
    filters count as settled again only after a full window of fresh samples."""
    cond = ForceConditioner(force_window=10, accel_window=10, force_gate_N=30.0,
                            accel_gate_mps2=15.0, gate_max_hold=5)
    a = [0.0, 0.0, G]
    for _ in range(20):
        assert cond.update(tool_force(M_G + 1.5, 0.0) + rng.normal(0.0, F_NOISE, 3), a)
    assert cond.settled
    held = list(cond.force)
    stale = tool_force(M_G + 1.5, 0.0) + 0.1
    cond.update(stale, a)
    assert not cond.update(stale, a) and not cond.fresh and not cond.settled
    assert cond.force == pytest.approx(held, abs=3 * F_NOISE / np.sqrt(10))
    for i in range(10):
        cond.update(tool_force(M_G + 1.5, 0.0) + rng.normal(0.0, F_NOISE, 3), a)
        assert cond.settled == (i == 9)
    assert cond.stale == 1


# ---------------------------------------------------------------------------------------------
# The gated mode
# ---------------------------------------------------------------------------------------------


def gated(**keys) -> MassEstimator:
    return MassEstimator(M_G, DT, mode="gated", **keys)


@pytest.mark.parametrize("m_u", [0.3, 1.5, 4.0])
def test_gated_fit_recovers_mass_with_its_standard_error(rng, m_u):
    """Carried still for 3 s under 1.2 N of force noise, the least-squares fit recovers the
    mass within 3 of its standard errors, and that standard error is what the noise
    predicts for the ticks fitted: sigma_F / (g sqrt(n)), 3.3 g for the 2.7 s after the
    0.3 s delay (30 % allowed: the fit estimates sigma from its residuals, and the last
    block waits in the fit's one-block delay)."""
    est = gated()
    out = run(est, 1500, rng, m_u)
    n_ticks = est.estimator.n_blocks * 25
    predicted = np.hypot(F_NOISE, (M_G + m_u) * 0.05) / G / np.sqrt(n_ticks)
    assert n_ticks >= 1300
    assert out.std_kg == pytest.approx(predicted, rel=0.3)
    assert abs(out.mass_kg - m_u) < 3 * out.std_kg
    assert not out.latched  # no contact was detected in free space


def test_gated_fit_recovers_mass_while_accelerating(rng):
    """The model f = -(m_g + m)(p'' - g) holds while the arm accelerates: a 2 m/s² vertical
    oscillation neither trips the contact test nor biases the fit (within 1 %)."""
    est = gated()
    out = run(est, 2500, rng, 2.7, accel_z=lambda i: 2.0 * np.sin(0.004 * i))
    assert out.mass_kg == pytest.approx(2.7, rel=0.01) and not out.latched


def test_gated_empty_gripper_gives_no_excitation_force(rng):
    """With an empty gripper pressed onto the table by 20 N (the contact scenario), the gated
    estimate is exactly zero, so F_exc is zero and the table meets the spring alone; the
    paper's continuous estimate is -2 kg there, and would cancel the contact."""
    out = run(gated(), 500, rng, 0.0, contact_up=20.0, carrying=False)
    assert out.mass_kg == 0.0
    assert out.raw_kg == pytest.approx(-20.0 / G, abs=0.1)
    cont = run(MassEstimator(M_G, DT), 500, rng, 0.0, contact_up=20.0, carrying=False)
    assert cont.mass_kg == pytest.approx(-20.0 / G, abs=0.1)


def test_gated_push_holds_the_estimate_and_release_ends_it(rng):
    """After 1 s of free carrying, a 20 N push down for 0.5 s is detected as a contact: the
    estimate does not move by a gram while the raw Eq. (10) value sees 2 kg more; once the
    push has gone the contact clears and the fit goes on; the gripper opening ends it."""
    est = gated()
    before = run(est, 500, rng, 1.5)
    assert not before.latched and before.mass_kg == pytest.approx(1.5, abs=0.03)
    held = before.mass_kg
    hist: list[float] = []
    out = run(est, 250, rng, 1.5, contact_up=-20.0, history=hist)
    assert out.latched
    assert hist[25:] == [held] * (len(hist) - 25)  # held from the detection on
    assert out.raw_kg == pytest.approx(1.5 + 20.0 / G, rel=0.05)
    out = run(est, 500, rng, 1.5)
    assert not out.latched and out.mass_kg == pytest.approx(1.5, abs=0.03)
    out = run(est, 10, rng, 1.5, carrying=False)
    assert out.mass_kg == 0.0 and not out.latched


def test_gated_follows_eq10_until_the_fit_is_used(rng):
    """Between the lift and fit_min_s of fitted blocks the gated estimate is the running
    Eq. (10) value, as the latched mode's is before it latches."""
    est = gated(fit_min_s=0.5)
    out = run(est, 200, rng, 1.5)  # 0.4 s: still within the 0.3 s delay + 0.5 s of blocks
    assert est.estimator.m_fit is None and out.mass_kg == out.raw_kg
    out = run(est, 300, rng, 1.5)
    assert est.estimator.m_fit is not None and out.mass_kg == est.estimator.m_fit


def test_gated_carries_the_fingers_load_at_the_gripper_events(rng):
    """At a gripper event the payload rests on a support while the fingers close on it or let
    go of it. The gated estimate is then the running Eq. (10) value where it is positive: F_exc
    cancels the load the fingers carry (F_ext,z + F_exc,z = -m_g p''_z: the spring does not
    sink the arm into the support). A negative value, the support pushing the held payload
    up, is left to the spring (estimate zero). It starts at zero (an empty gripper in free
    space) and is zero again once the event is over; the fit is fed only while carrying."""
    est = gated()
    assert run(est, 200, rng, 0.0, carrying=False).mass_kg == 0.0  # the approach
    hist: list[float] = []
    # The grasp: the fingers take 1.2 kg of a 1.5 kg payload whose rest is still on the
    # bin floor (the table pushes up with 0.3 kg's weight).
    out = run(est, 300, rng, 1.5, contact_up=0.3 * G, carrying=False, gripper_event=True,
              history=hist)
    assert hist[0] == pytest.approx(0.0, abs=0.05)  # no step in F_exc at the close command
    assert out.mass_kg == out.raw_kg == pytest.approx(1.2, abs=0.05)
    assert est.estimator.n_blocks == 0 and est.estimator.m_fit is None
    f_z, a_z = est.conditioner.force[2], est.specific_force_z
    net = (f_z + M_G * G) + excitation_force(out.mass_kg, a_z)[2]  # F_ext,z + F_exc,z
    assert net == pytest.approx(-M_G * (a_z - G), abs=1e-9)  # the gripper's inertia alone
    # The arm presses the payload onto the floor with 8 N: a negative Eq. (10) value, not
    # compensated (the spring meets the press and yields).
    out = run(est, 100, rng, 1.5, contact_up=1.5 * G + 8.0, carrying=False, gripper_event=True)
    assert out.raw_kg == pytest.approx(-8.0 / G, abs=0.05) and out.mass_kg == 0.0
    out = run(est, 1000, rng, 1.5)  # lifted and carried: the fit takes over
    assert est.estimator.m_fit is not None and out.mass_kg == pytest.approx(1.5, abs=0.03)
    # The release: open command, the payload's weight leaves the fingers.
    out = run(est, 50, rng, 1.5, carrying=False, gripper_event=True)
    assert out.mass_kg == out.raw_kg == pytest.approx(1.5, abs=0.1)  # not a step to zero
    out = run(est, 250, rng, 0.0, carrying=False, gripper_event=True)
    assert out.raw_kg == pytest.approx(0.0, abs=0.05)  # let go
    assert out.mass_kg == max(0.0, out.raw_kg)
    assert run(est, 10, rng, 0.0, carrying=False).mass_kg == 0.0  # the wait is over
