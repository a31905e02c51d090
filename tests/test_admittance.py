"""Unit tests of the admittance rule (paper Eq. 4, 6, 9): pure numpy, milliseconds."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.admittance import AdmittanceParams, AdmittanceRule, critical_damping
from admitsim.core.estimator import MassEstimator, excitation_force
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
    estimator (Eq. 12) reads noisy force (1.2 N) and specific force (0.05 m/s²), Eq. 13 turns
    its estimate into F_exc, and the rule gets the measured force with the gripper removed.
    With the loop's 100-sample filters one estimate scatters by 1.2 N / (g sqrt(100)) =
    12 g, so it is held to 3 sigma, 2.5 %. Without F_exc the spring sags m g / K = 49 mm;
    with it, what the estimate's error leaves, (m - m_u) g / K: 3 sigma gives 1.2 mm, and the
    spring averages the scatter over its 0.1 s time constant, so under 1 mm."""
    k, m_g, m_u = 300.0, 1.0, 1.5
    est = MassEstimator(m_g, DT, force_window=100, accel_window=100)
    rule = AdmittanceRule(AdmittanceParams.uniform(M, k))
    rule.reset(np.zeros(3))
    for _ in range(int(4.0 / DT)):
        f = np.array([0.0, 0.0, -(m_g + m_u) * G]) + rng.normal(0.0, 1.2, 3)
        a = np.array([0.0, 0.0, G]) + rng.normal(0.0, 0.05, 3)
        out = est.update(f, a, True)
        f_exc = excitation_force(out.mass_kg, est.specific_force_z)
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
