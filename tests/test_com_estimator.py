"""The centre-of-mass and mass estimator against synthetic wrenches of a known payload.

Pure NumPy and milliseconds: the wrench is built from physics (a rigid payload and gripper
under gravity and the arm's acceleration, in the project's sign), not from the estimator's
own formula, and the poses are the reorient preset's (upright, ±25° about base x and y).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from admitsim.core.com_estimator import ComEstimate, ComEstimator
from admitsim.frames import GRAVITY_BASE, rotvec_to_matrix

DEG = math.pi / 180.0
#: The tool pointing down (the paper's pose): tool x = base x, tool z = -base z.
R_DOWN = rotvec_to_matrix([math.pi, 0.0, 0.0])
R_TRUE = np.array([0.10, -0.02, 0.04])  # payload centre of mass from the TCP, tool frame, m
M_TRUE = 1.5  # payload, kg
M_GRIP, R_GRIP = 1.0, np.array([0.0, 0.0, -0.08])  # gripper: its centre of mass above the TCP
SIGMA_F, SIGMA_T = 0.1, 0.005  # conditioned FT noise, N and N·m per axis


def pose(tilt_rotvec) -> np.ndarray:
    """Tool-to-base rotation: the upright pose turned about base axes (as task.orientations)."""
    return rotvec_to_matrix(tilt_rotvec) @ R_DOWN


POSES_REORIENT = [pose(v) for v in ([0, 0, 0], [25 * DEG, 0, 0], [0, 25 * DEG, 0],
                                    [-25 * DEG, 0, 0], [0, -25 * DEG, 0])]


def wrench(rot, accel_base, r=R_TRUE, m=M_TRUE):
    """What gripper and payload exert on the robot at each sample, tool frame: each body
    pulls with ``-m (p'' - g)`` at its centre of mass; the torque is about the TCP.
    ``accel_base`` is (n, 3) of p''. Returns force, torque, the gripper's part of both, and
    the accelerometer, tool frame, each (n, 3)."""
    spec_tool = (np.asarray(accel_base, float) - GRAVITY_BASE) @ rot  # Rᵀ (p'' - g), per row
    f_pay, f_grip = -m * spec_tool, -M_GRIP * spec_tool
    t_grip = np.cross(R_GRIP, f_grip)
    return f_pay + f_grip, np.cross(r, f_pay) + t_grip, f_grip, t_grip, spec_tool


def feed(est, poses, per_pose, rng, accel_std=0.0, r=R_TRUE, m=M_TRUE):
    """Feed ``per_pose`` noisy samples at each pose (accelerations normal, ``accel_std``
    m/s² per base axis; FT noise SIGMA_F, SIGMA_T; accelerometer noise 0.02 m/s²); return
    the estimate."""
    for rot in poses:
        acc = rng.normal(0.0, accel_std, (per_pose, 3)) if accel_std else np.zeros((per_pose, 3))
        f, t, fg, tg, a = wrench(rot, acc, r, m)
        f = (f + rng.normal(0.0, SIGMA_F, f.shape)).tolist()
        t = (t + rng.normal(0.0, SIGMA_T, t.shape)).tolist()
        a = (a + rng.normal(0.0, 0.02, a.shape)).tolist()
        for row in zip(f, t, fg.tolist(), tg.tolist(), a):
            est.update(*row[:4], specific_force_tool=row[4])
    return est.estimate()


def test_recovers_a_known_centre_of_mass_within_5_mm():
    """Upright and ±25° about two base axes, 200 noisy samples each: r within 5 mm per
    component (in fact well under 1 mm), observable, and the mass within 1 %."""
    e = feed(ComEstimator(), POSES_REORIENT, 200, np.random.default_rng(1))
    assert isinstance(e, ComEstimate) and e.observable and e.n == 1000
    assert np.all(np.abs(e.r - R_TRUE) < 0.005)
    assert np.linalg.norm(e.r - R_TRUE) < 0.001
    assert e.mass_kg == pytest.approx(M_TRUE, rel=0.01)
    assert e.condition < 10.0  # 6.5 for these poses (the module docstring)
    # The torque noise and the force noise through r × δf: sqrt(σ_τ² + 2/3 |r|² σ_f²), per axis
    expected = math.sqrt(SIGMA_T ** 2 + 2 / 3 * (R_TRUE @ R_TRUE) * SIGMA_F ** 2)
    assert e.residual_nm == pytest.approx(expected, rel=0.1)


def test_standard_error_matches_the_actual_error():
    """Over 40 seeds (20 samples a pose) the error normalised by r_std has a spread of about
    1 per component (neither optimistic nor pessimistic) and stays inside 4 sigma; the depth
    below the TCP, r_z, is the least certain component (observed only through the tilts).
    (The force noise's errors-in-variables bias, 6e-4 of r, stays far below r_std here.)"""
    z, stds = [], []
    for seed in range(40):
        e = feed(ComEstimator(min_samples=50), POSES_REORIENT, 20,
                 np.random.default_rng(100 + seed))
        z.append((e.r - R_TRUE) / e.r_std)
        stds.append(e.r_std)
    z = np.array(z)
    assert np.all(np.abs(z) < 4.0)
    assert np.all((0.7 < z.std(axis=0)) & (z.std(axis=0) < 1.3)), z.std(axis=0)
    s = np.mean(stds, axis=0)
    assert s[2] > 1.5 * max(s[0], s[1])
    assert np.all(s < 0.001)  # sub-millimetre with 100 samples at this noise


def test_one_orientation_leaves_the_component_along_gravity_unobservable():
    """Upright only: the weight acts along the tool axis, so r_z (depth below the TCP) is
    not observable: observable False, a huge condition number, r_std[2] infinite. r_x and
    r_y are right, and the minimum-norm r gives the right gravity torque at this pose."""
    rng = np.random.default_rng(2)
    e = feed(ComEstimator(), POSES_REORIENT[:1], 500, rng)
    assert not e.observable and e.condition > 1e3
    assert math.isinf(e.r_std[2]) and np.all(np.isfinite(e.r_std[:2]))
    assert np.all(np.abs(e.r[:2] - R_TRUE[:2]) < 0.002)
    f = R_DOWN.T @ (M_TRUE * GRAVITY_BASE)  # the weight, tool frame
    assert np.allclose(np.cross(e.r, f), np.cross(R_TRUE, f), atol=0.02)  # 1.5 N·m torque


def test_one_tilt_about_one_axis_makes_every_component_observable():
    """Upright plus one 25° tilt about base x: gravity moves in the tool's y-z plane, which
    is enough for all three components (r_z with the smallest eigenvalue, 1 - cos 25°)."""
    e = feed(ComEstimator(), POSES_REORIENT[:2], 300, np.random.default_rng(3))
    assert e.observable
    assert 1 / e.condition == pytest.approx((1 - math.cos(25 * DEG)) / 2, rel=0.1)
    assert np.all(np.abs(e.r - R_TRUE) < 0.005)


def test_signs_a_weight_off_centre_along_tool_x():
    """Frames and signs from first principles: upright (tool x = base x), a 1.5 kg weight
    0.1 m along +x pulls down at +x: the robot feels f = (0, 0, -m g) and a torque +0.1 m g
    about base y (by the right-hand rule: +y turns +x toward -z). Rotated into the tool frame,
    the estimator puts the centre of mass at +0.1 m along tool x."""
    mg = M_TRUE * 9.81
    f_base, t_base = np.array([0.0, 0.0, -mg]), np.array([0.0, 0.1 * mg, 0.0])
    est = ComEstimator(min_samples=2)
    for _ in range(3):
        est.update(R_DOWN.T @ f_base, R_DOWN.T @ t_base, np.zeros(3), np.zeros(3))
    e = est.estimate()
    assert e.r[:2] == pytest.approx([0.1, 0.0], abs=1e-9)
    assert e.mass_kg == pytest.approx(M_TRUE)  # static, without the accelerometer


def test_mass_uses_the_accelerometer_while_the_arm_accelerates():
    """With the arm accelerating (1 m/s² per axis), f = -m (p'' - g) fits m within 1 %,
    where the static |f| / g would not hold; r stays within 5 mm."""
    e = feed(ComEstimator(), POSES_REORIENT, 200, np.random.default_rng(4), accel_std=1.0)
    assert e.mass_kg == pytest.approx(M_TRUE, rel=0.01)
    assert e.mass_std_kg < 0.01
    assert np.all(np.abs(e.r - R_TRUE) < 0.005)


def test_gripper_is_subtracted():
    """A 1 kg gripper 0.08 m above the TCP adds 9.8 N and, at the tilts, a torque: subtracted,
    the fit is the payload's; left in (zeros given for its part), the mass reads 2.5 kg and
    the centre of mass moves toward the gripper's."""
    e = feed(ComEstimator(), POSES_REORIENT, 50, np.random.default_rng(5))
    assert e.mass_kg == pytest.approx(M_TRUE, rel=0.01)
    assert np.all(np.abs(e.r - R_TRUE) < 0.005)
    both = ComEstimator()
    for rot in POSES_REORIENT:
        f, t, _, _, a = wrench(rot, np.zeros((50, 3)))
        for fi, ti, ai in zip(f, t, a):
            both.update(fi, ti, [0.0] * 3, [0.0] * 3, specific_force_tool=ai)
    e2 = both.estimate()
    assert e2.mass_kg == pytest.approx(M_TRUE + M_GRIP, rel=0.01)
    combined = (M_TRUE * R_TRUE + M_GRIP * R_GRIP) / (M_TRUE + M_GRIP)
    assert np.allclose(e2.r, combined, atol=1e-6)


def test_none_until_min_samples_and_reset_forgets():
    """No estimate before min_samples samples; reset() starts from nothing; light samples
    (an empty gripper) are skipped, not fitted."""
    est = ComEstimator(min_samples=10)
    rng = np.random.default_rng(6)
    feed(est, POSES_REORIENT[:1], 9, rng)
    assert est.estimate() is None
    feed(est, POSES_REORIENT[:1], 1, rng)
    assert est.estimate() is not None
    est.reset()
    assert est.estimate() is None and est.n == 0
    for _ in range(20):
        est.update([0.0, 0.0, 0.1], [0.0, 0.0, 0.0], [0.0] * 3, [0.0] * 3)
    assert est.n == 0 and est.skipped == 20 and est.estimate() is None


def test_correlated_samples_scale_the_standard_error():
    """A moving average of W samples: the same fit, with r_std sqrt(W) times larger."""
    a, b = ComEstimator(), ComEstimator(correlated_samples=100)
    feed(a, POSES_REORIENT, 60, np.random.default_rng(7))
    feed(b, POSES_REORIENT, 60, np.random.default_rng(7))
    ea, eb = a.estimate(), b.estimate()
    assert np.allclose(ea.r, eb.r)
    assert np.allclose(eb.r_std, 10.0 * ea.r_std)


@pytest.mark.parametrize("args", [
    ([1.0, 2.0], [0, 0, 0], [0, 0, 0], [0, 0, 0]),
    ([0, 0, 15.0], [0, 0, math.nan], [0, 0, 0], [0, 0, 0]),
    ([0, 0, 15.0], [0, 0, 0], [0, 0, math.inf], [0, 0, 0]),
    ([0, 0, 15.0], [0, 0, 0], [0, 0, 0], "abc"),
    (None, [0, 0, 0], [0, 0, 0], [0, 0, 0]),
])
def test_bad_samples_are_refused_and_not_added(args):
    """A vector that is not 3 finite numbers raises ValueError (one line) and adds nothing."""
    est = ComEstimator(min_samples=2)
    with pytest.raises(ValueError, match="ComEstimator.update") as err:
        est.update(*args)
    assert "\n" not in str(err.value) and est.n == 0


@pytest.mark.parametrize("kw", [{"min_samples": 1}, {"min_samples": 2.5},
                                {"max_condition": 1.0}, {"max_condition": math.nan},
                                {"correlated_samples": 0}, {"min_force_n": -1.0}])
def test_bad_settings_are_refused(kw):
    """Settings outside their meaning (fewer than 2 samples, a condition bound <= 1, no
    correlation window, a negative force) are refused when the estimator is built."""
    with pytest.raises(ValueError, match="ComEstimator"):
        ComEstimator(**kw)
