"""Unit tests of the admittance rule (paper Eq. 1, 4, 7): pure numpy, milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.admittance import AdmittanceParams, AdmittanceRule, critical_damping
from admitsim.core.estimator import EstimatorConf, EstimatorSample, excitation_force, make_estimator
from admitsim.core.filters import ForceConditioner
from admitsim.frames import G

DT = 0.002
M = 4.0


def simulate(rule: AdmittanceRule, force: np.ndarray, p0: np.ndarray, seconds: float,
             f_exc: np.ndarray | None = None) -> np.ndarray:
    n = int(round(seconds / DT))
    traj = np.empty((n, 3))
    for i in range(n):
        rule.step(DT, force, p0, f_exc)
        traj[i] = rule.state.p_a
    return traj


@pytest.mark.parametrize("k", [100.0, 300.0, 1800.0, 2500.0])
def test_constant_force_settles_at_f_over_k(k):
    """A constant force F on a spring K settles the ideal system at p0 + F/K (within 0.5 %)."""
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    force = np.array([3.0, -2.0, -14.715])  # 1.5 kg hanging in z
    # Settling time of a critically damped 2nd-order system ~ 10 / omega_n.
    seconds = 12.0 / np.sqrt(k / M)
    traj = simulate(rule, force, np.zeros(3), seconds)
    np.testing.assert_allclose(traj[-1], force / k, rtol=5e-3)


@pytest.mark.parametrize("k", [100.0, 300.0, 1800.0, 2500.0])
def test_critical_damping_overshoots_less_than_one_percent(k):
    """With b = 2 sqrt(m k) a step of the reference is approached without overshoot (< 1 %)."""
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    step = np.array([0.1, 0.0, 0.2])
    traj = simulate(rule, np.zeros(3), step, 15.0 / np.sqrt(k / M))
    overshoot = np.max(traj[:, 2]) - step[2]
    assert overshoot < 0.01 * step[2]
    assert abs(traj[-1, 2] - step[2]) < 1e-4 * step[2]


def test_exact_discretisation_matches_continuous_solution():
    """The ZOH discretisation is exact: it matches the closed-form critically damped response
    e(t) = e0 (1 + w t) exp(-w t) to machine precision."""
    k = 1800.0
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.array([0.0, 0.0, 0.05]))
    traj = simulate(rule, np.zeros(3), np.zeros(3), 0.5)
    w = np.sqrt(k / M)
    t = DT * np.arange(1, len(traj) + 1)
    np.testing.assert_allclose(traj[:, 2], 0.05 * (1 + w * t) * np.exp(-w * t), atol=1e-12)


def test_stable_for_stiff_spring_and_coarse_step():
    """Unconditional stability: even K = 2500 N/m with a 50 ms step does not blow up."""
    rule = AdmittanceRule(AdmittanceParams.uniform(M, 2500.0))
    rule.reset(np.ones(3))
    for _ in range(2000):
        rule.step(0.05, np.zeros(3), np.zeros(3))
    assert np.all(np.abs(rule.state.p_a) < 1e-6)


def test_excitation_force_cancels_weight():
    """F_exc equal and opposite to a payload's weight cancels it: the sag tends to zero."""
    k, m_u = 300.0, 1.5
    weight = np.array([0.0, 0.0, -m_u * 9.81])
    sag = {}
    for name, f_exc in (("off", None), ("on", -weight)):
        rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
        rule.reset(np.zeros(3))
        sag[name] = -simulate(rule, weight, np.zeros(3), 2.0, f_exc)[-1, 2]
    assert sag["off"] == pytest.approx(m_u * 9.81 / k, rel=5e-3)  # 49.0 mm at K = 300
    assert abs(sag["on"]) < 1e-9


def test_estimated_excitation_force_cancels_the_sag(rng):
    """The loop of the paper on a synthetic still arm holding 1.5 kg under a 1 kg gripper: the
    estimator (Eq. 10) reads noisy force (1.2 N) and specific force (0.05 m/s²), Eq. 11 turns
    its estimate into F_exc, and the rule gets the measured force with the gripper removed.
    With the loop's 100-sample filters one estimate scatters by 1.2 N / (g sqrt(100)) =
    12 g, so it is held to 3 sigma, 2.5 %. Without F_exc the spring sags m g / K = 49 mm;
    with it, what the estimate's error leaves, (m - m_u) g / K: 3 sigma gives 1.2 mm, and the
    spring averages the scatter over its 0.1 s time constant, so under 1 mm."""
    k, m_g, m_u = 300.0, 1.0, 1.5
    conf = EstimatorConf(force_window=100, accel_window=100)
    cond, est = ForceConditioner.from_conf(conf), make_estimator(conf, m_g, DT)
    sample = EstimatorSample(force=cond.force, specific_force=cond.specific_force,
                             carrying=True)
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    for _ in range(int(4.0 / DT)):
        f = np.array([0.0, 0.0, -(m_g + m_u) * G]) + rng.normal(0.0, 1.2, 3)
        a = np.array([0.0, 0.0, G]) + rng.normal(0.0, 0.05, 3)
        sample.fresh = cond.update(f, a)
        sample.settled = cond.settled
        out = est.update(sample)
        f_exc = excitation_force(out.mass_kg, cond.specific_force[2])
        rule.step(DT, f + np.array([0.0, 0.0, m_g * G]), np.zeros(3), f_exc)
    assert out.mass_kg == pytest.approx(m_u, rel=0.025)
    assert abs(rule.state.p_a[2]) < 1e-3


def test_higher_virtual_mass_moves_less_under_impulse():
    """F = m a: the same short push moves a heavier virtual mass less."""
    moved = []
    for m in (2.0, 8.0):
        rule = AdmittanceRule(AdmittanceParams.uniform(m, 300.0))
        rule.reset(np.zeros(3))
        traj = simulate(rule, np.array([10.0, 0, 0]), np.zeros(3), 0.02)
        moved.append(traj[-1, 0])
    assert moved[1] < moved[0]


def test_damping_from_ratio_and_override():
    """b = 2 zeta sqrt(m k) is derived once; an explicit b replaces it."""
    assert critical_damping(4.0, 300.0) == pytest.approx(2 * np.sqrt(1200.0))
    p = AdmittanceParams.uniform(4.0, 300.0, damping_ratio=0.5)
    assert p.b[0] == pytest.approx(np.sqrt(1200.0))
    assert AdmittanceParams.uniform(4.0, 300.0, b=50.0).b[2] == 50.0


def test_zero_stiffness_axis_integrates_force():
    """With K = 0 on an axis the rule is a pure mass-damper: v -> F / B."""
    p = AdmittanceParams(m=np.full(3, 4.0), b=np.full(3, 20.0), k=np.array([0.0, 300.0, 300.0]))
    rule = AdmittanceRule(p)
    rule.reset(np.zeros(3))
    simulate(rule, np.array([2.0, 0, 0]), np.zeros(3), 3.0)
    assert rule.state.v_a[0] == pytest.approx(0.1, rel=1e-3)


def test_orientation_error_matches_rotation_matrices(rng):
    """The float quaternion path gives the rotation vector of R_ref R^T, as matrices do."""
    from admitsim.frames import (
        matrix_to_rotvec,
        orientation_error,
        rotvec_to_matrix,
        rotvec_to_quat,
    )

    for _ in range(50):
        r_ref, r = rng.normal(size=3), rng.normal(size=3)
        expected = matrix_to_rotvec(rotvec_to_matrix(r_ref) @ rotvec_to_matrix(r).T)
        got = orientation_error(rotvec_to_quat(*r_ref), rotvec_to_quat(*r))
        np.testing.assert_allclose(got, expected, atol=1e-9)


# ---- moving reference (Eq. 1 with p0', p0'') and anti-windup --------------------------------


def _ramp_reference(n: int, v: float = 0.25, a: float = 1.0):
    """Samples (p0, v0, a0) of a smooth 1-D reference along z: accelerate at a to v, cruise."""
    t = DT * np.arange(1, n + 1)
    t_acc = v / a
    s = np.where(t < t_acc, 0.5 * a * t**2, 0.5 * a * t_acc**2 + v * (t - t_acc))
    sd = np.where(t < t_acc, a * t, v)
    sdd = np.where(t < t_acc, a, 0.0)
    z = np.zeros(n)
    return (np.column_stack([z, z, s]), np.column_stack([z, z, sd]),
            np.column_stack([z, z, sdd]))


@pytest.mark.parametrize("k", [300.0, 2500.0])
def test_moving_reference_is_followed_exactly_without_force(k):
    """Eq. (1) with p0' and p0'': with no force and a start on the reference, the error
    M e'' + B e' + K e = 0 stays zero, so p_a is the reference itself (to 1e-12 m) and p_a' its
    velocity, however fast it moves. Fed as static waypoints instead (the paper's form), the
    same samples make p_a lag: the spring drags it after the reference by about
    v B / K = 2 v / omega (5.8 mm at 0.25 m/s, K = 300)."""
    p0, v0, a0 = _ramp_reference(1000)
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    static = AdmittanceRule(AdmittanceParams.uniform(M, k))
    static.reset(np.zeros(3))
    for i in range(len(p0)):
        rule.step(DT, np.zeros(3), p0[i], None, v0[i], a0[i])
        static.step(DT, np.zeros(3), p0[i])
        assert np.max(np.abs(np.subtract(rule.state.p_a, p0[i]))) < 1e-12
    np.testing.assert_allclose(rule.state.v_a, v0[-1], atol=1e-12)
    lag = p0[-1, 2] - static.state.p_a[2]
    assert lag == pytest.approx(0.25 * 2.0 / np.sqrt(k / M), rel=0.02)


def test_moving_reference_error_is_the_step_response_to_the_force():
    """The error's dynamics do not contain the reference: a 14.7 N force applied while p0
    accelerates and cruises gives exactly the closed-form critically damped step response
    e(t) = F/K (1 - (1 + w t) exp(-w t)) around the moving reference (to 1e-12 m)."""
    k, f = 300.0, -14.715
    p0, v0, a0 = _ramp_reference(500)
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    w = np.sqrt(k / M)
    for i in range(len(p0)):
        rule.step(DT, np.array([0.0, 0.0, f]), p0[i], None, v0[i], a0[i])
        t = DT * (i + 1)
        e = f / k * (1.0 - (1.0 + w * t) * np.exp(-w * t))
        assert rule.state.p_a[2] - p0[i, 2] == pytest.approx(e, abs=1e-12)


def test_static_reference_unchanged_by_the_extension():
    """The paper's static form (v0 not given) is the same arithmetic as before the moving
    reference existed: a rule with limits that never bind gives the bit-identical state."""
    from admitsim.core.admittance import MotionLimits

    free = AdmittanceRule(AdmittanceParams.uniform(M, 300.0))
    loose = AdmittanceRule(AdmittanceParams.uniform(M, 300.0), MotionLimits(10.0, 1000.0))
    for r in (free, loose):
        r.reset(np.zeros(3))
        simulate(r, np.array([1.0, -2.0, -14.7]), np.array([0.0, 0.0, 0.01]), 1.0)
    assert free.state.p_a == loose.state.p_a and free.state.v_a == loose.state.v_a
    assert not loose.state.limited


@pytest.mark.parametrize("k", [300.0, 1000.0, 2500.0])
def test_anti_windup_keeps_the_rule_inside_the_arms_envelope(k):
    """A 0.195 m step of the reference (the lift) asks for 0.195 w / e m/s (0.62 m/s at
    K = 300, 1.79 m/s at 2500) and up to K/M 0.195 m/s² (15-122 m/s²). With the arm's limits
    (0.5 m/s, 5 m/s²) the rule's velocity never exceeds them, its position integrates what
    it did (p_a moves by the trapezoid of its velocities, to 1e-12 m), and it still arrives:
    within 0.1 mm of the waypoint after 3 s, as a system that cannot wind up must."""
    from admitsim.core.admittance import MotionLimits

    lim = MotionLimits(0.5, 5.0)
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k), lim)
    rule.reset(np.zeros(3))
    target = np.array([0.0, 0.0, 0.195])
    v_prev, p_prev = np.zeros(3), np.zeros(3)
    for _ in range(int(3.0 / DT)):
        rule.step(DT, np.zeros(3), target)
        v, p = np.array(rule.state.v_a), np.array(rule.state.p_a)
        assert np.linalg.norm(v) <= lim.speed * (1 + 1e-12)
        assert np.linalg.norm(v - v_prev) <= lim.accel * DT * (1 + 1e-9)
        if rule.state.limited:
            np.testing.assert_allclose(p - p_prev, 0.5 * DT * (v + v_prev), atol=1e-12)
        v_prev, p_prev = v, p
    assert abs(rule.state.p_a[2] - 0.195) < 1e-4


def test_anti_windup_tracks_a_speedl_arm_within_a_tick():
    """An ideal speedL arm (speed cap, then acceleration ramp, no delay) commanded p_a' stays
    on p_a when the rule is held to the same envelope: over the 0.195 m lift at K = 1000 the
    largest |p_a - p_arm| is under 0.01 mm. Without the limits the unlimited p_a runs 80 mm
    and more ahead of the same arm (86 mm, as the simulated trial showed on main)."""
    from admitsim.core.admittance import MotionLimits
    from admitsim.frames import cap_norm

    lags = {}
    for name, lim in (("limited", MotionLimits(0.5, 5.0)), ("free", None)):
        rule = AdmittanceRule(AdmittanceParams.uniform(M, 1000.0), lim)
        rule.reset(np.zeros(3))
        arm_p, arm_v, lag = np.zeros(3), np.zeros(3), 0.0
        for _ in range(int(2.0 / DT)):
            va = rule.step(DT, np.zeros(3), np.array([0.0, 0.0, 0.195]))
            cmd = np.array(cap_norm(*va, 0.5))
            dv = np.array(cap_norm(*(cmd - arm_v), 5.0 * DT))
            arm_v_new = arm_v + dv
            arm_p = arm_p + 0.5 * DT * (arm_v + arm_v_new)
            arm_v = arm_v_new
            lag = max(lag, float(np.linalg.norm(np.array(rule.state.p_a) - arm_p)))
        lags[name] = lag
    assert lags["limited"] < 1e-5
    assert lags["free"] > 0.08
