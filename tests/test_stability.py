"""The stability model of the loop (admitsim.stability): its poles against analytic ones, its
fast margin against every pole, the estimator's linearisation against the estimator, the
identification of R, and (sim) a predicted-unstable setting in a trial."""

from __future__ import annotations

import itertools
import math

import control
import numpy as np
import pytest

from admitsim.core.estimator import excitation_force_z
from admitsim.frames import G
from admitsim.stability import (
    MODES,
    ArmModel,
    LoopSetting,
    ModeModel,
    fit_lag_delay,
    loops,
    predict_setting,
    register_mode,
    remark1,
    spectral_radius,
)
from admitsim.stability.model import outermost_root
from admitsim.stability.modes import Estimate, OperatingPoint, excitation

DT = 0.002
IDEAL = ArmModel()  # gain 1, no lag, no delay: R(z) = 1/z, the read after the command


def setting(**kw) -> LoopSetting:
    kw.setdefault("arm", IDEAL)
    return LoopSetting(**kw)


def loop_of(s: LoopSetting, label: str):
    """The loop whose labels include ``label``."""
    return next(lp for lp in loops(s) if any(lab.startswith(label) for lab in lp.labels))


def nonzero(poles, tol=1e-6):
    return poles[np.abs(poles) > tol]


# ------------------------------------------------------------------------------ the model


def _forward_by_control(s: LoopSetting, axis: int) -> control.TransferFunction:
    """The forward path built by python-control alone (its c2d of the rule and of the arm,
    series and feedback of transfer functions): the independent check of the NumPy algebra
    of forward_poly that the check before a trial uses."""
    dt = s.dt
    k, b = s.k[axis], s.damping(axis)
    rule = control.c2d(control.ss([[0.0, 1.0], [-k / s.m, -b / s.m]], [[0.0], [1.0 / s.m]],
                                  np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    row = np.array([[s.tracking_gain, 1.0]])
    h_w = control.tf(control.ss(rule.A, rule.B, row @ rule.A, row @ rule.B, dt))
    arm = s.arm.discrete(dt)
    if s.latency_ticks:
        arm = arm * control.tf([1.0], [1.0] + [0.0] * s.latency_ticks, dt)
    if s.tracking_gain > 0:
        arm = control.feedback(arm, control.tf([s.tracking_gain * dt, 0.0], [1.0, -1.0], dt))
    return h_w * arm


@pytest.mark.parametrize("kw", [
    {}, {"k": (300.0, 300.0, 2500.0), "damping_ratio": 0.2},
    {"tracking_gain": 0.0}, {"latency_ticks": 3, "tracking_gain": 25.0},
    {"arm": ArmModel(gain=0.97, lag_s=0.004, delay_s=0.006)},
    {"arm": ArmModel(lag_s=0.0125), "m": 0.5, "k": (5000.0,) * 3},
])
def test_the_numpy_forward_path_is_python_controls(kw):
    """forward_poly (NumPy: the controller's own ZOH, polynomial products) is the transfer
    function python-control builds from the same blocks, to 1e-9 of its gain on the unit
    circle (the two ZOHs round differently near the zero at z = 1), on every axis; and the
    loops' characteristic polynomial is the denominator of control.feedback of it
    (Loop.closed)."""
    from admitsim.stability.model import forward_poly

    s = setting(**kw)
    z = np.exp(1j * np.linspace(0.01, math.pi - 0.01, 25))
    for axis in range(3):
        num, den = forward_poly(s, axis)
        ours = np.polyval(num, z) / np.polyval(den, z)
        ref = _forward_by_control(s, axis)(z)
        assert np.max(np.abs(ours - ref)) <= 1e-9 * np.max(np.abs(ref)), axis
    for lp in loops(s):
        closed_den = np.asarray(lp.closed.den_array[0, 0], dtype=float)
        assert np.allclose(lp.characteristic[-len(closed_den):], closed_den, rtol=1e-12,
                           atol=1e-12 * np.abs(closed_den).max())


def test_the_check_before_a_trial_imports_no_python_control():
    """stability_check runs before every trial: it imports neither python-control nor
    scipy.signal nor matplotlib (0.7 s of imports a run, before it was computed in NumPy)."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from admitsim.cli import compose, stability_verdict\n"
            "from admitsim.config import validate\n"
            "assert stability_verdict(validate(compose(['exp=3', 'stability_check=warn']))) "
            "is None\n"
            "print(sorted(m for m in ('control', 'scipy.signal', 'matplotlib.pyplot') "
            "if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "[]", out


@pytest.mark.parametrize("zeta", [0.3, 1.0])
def test_massless_tool_leaves_the_rules_exact_zoh_poles(zeta):
    """With no mass on the sensor nothing is fed back: the loop is the rule alone, whose poles
    are its exact ZOH ones exp(lambda dt), lambda the roots of M s² + B s + K, and the TCP
    feedback's pole 1 - k_track dt (forward Euler: the arm answers one tick late). All other
    poles are the window's delay line, at 0."""
    m, k, kt = 4.0, 300.0, 10.0
    s = setting(m=m, k=k, damping_ratio=zeta, tracking_gain=kt, payload_mass=0.0,
                gripper_mass=0.0)
    (lp,) = loops(s)
    poles = nonzero(lp.poles())
    b = 2 * zeta * math.sqrt(m * k)
    expected = np.concatenate([np.exp(np.roots([m, b, k]) * DT), [1.0 - kt * DT]])
    tol = 1e-9 if zeta < 1 else 1e-6  # a double pole moves by sqrt(round-off)
    assert len(poles) == 3
    for z in expected:
        assert np.min(np.abs(poles - z)) < tol
    assert lp.margin() == pytest.approx(np.max(np.abs(expected)), abs=tol)


@pytest.mark.parametrize("mode", ["continuous", "latched", "gated"])
def test_inertia_compensation_leaves_the_virtual_system_alone(mode):
    """With inertia compensation and equal windows f_ext + F_exc vanishes in free space
    (excitation_force_inertia): every loop, on every axis and in every phase, is the rule's
    alone, with the poles of the massless tool."""
    massless = loops(setting(payload_mass=0.0, gripper_mass=0.0))[0].poles()
    for lp in loops(setting(inertia_compensation=True, mode=mode)):
        assert np.allclose(lp.taps, 0.0, atol=1e-12)
        assert np.allclose(np.sort_complex(lp.poles()), np.sort_complex(massless), atol=1e-6)


@pytest.mark.parametrize("zeta,kt", [(0.3, 10.0), (1.0, 10.0), (1.0, 50.0)])
def test_tool_mass_adds_to_the_virtual_mass(zeta, kt):
    """A tool of mass m read by the force sensor (unfiltered, 1-tick windows) acts as inertia:
    the dominant pair is that of (M + m) s² + B s + K (DESIGN: "the payload's inertia along x
    adds m to M"), within 1 % once mapped back to s = ln(z) / dt."""
    m, k, tool = 4.0, 300.0, 2.5
    s = setting(m=m, k=k, damping_ratio=zeta, tracking_gain=kt, force_window=1,
                accel_window=1, payload_mass=1.5, gripper_mass=1.0)
    p = loop_of(s, "x, carrying").poles()
    b = 2 * zeta * math.sqrt(m * k)
    lam = np.roots([m + tool, b, k])
    top = np.log(p[:2].astype(complex)) / DT
    for want in lam:
        assert np.min(np.abs(top - want)) < 0.01 * abs(want)


@pytest.mark.parametrize("virtual_mass", [5.0, 3.2, 2.0, 1.25])
def test_unfiltered_inertial_feedback_has_a_pole_near_minus_m_over_M(virtual_mass):
    """With 1-tick windows the tool's inertia is fed back a tick late: M (v[k+1] - v[k]) =
    -m (v[k] - v[k-1]) at high frequency, a pole near z = -m / M (tick-to-tick alternation,
    250 Hz). The loop is unstable exactly when the tool (2.5 kg) outweighs the virtual mass."""
    tool = 2.5
    s = setting(m=virtual_mass, force_window=1, accel_window=1, payload_mass=1.5,
                gripper_mass=1.0)
    lp = loop_of(s, "x, carrying")
    poles = lp.poles()
    negative = poles[(np.abs(poles.imag) < 1e-9) & (poles.real < -0.1)]
    assert len(negative) == 1
    assert negative[0].real == pytest.approx(-tool / virtual_mass, rel=0.05)
    assert (lp.margin() < 1.0) == (tool < virtual_mass)


def test_latency_destabilises_at_the_tcp_loops_delay_margin():
    """The TCP feedback k_track (p_a - p) is an integrator loop crossing over at k_track: its
    phase margin of 90° is used up by a delay of pi / (2 k_track). With no tool mass the
    margin grows with the latency and crosses 1 there (latency plus the arm's one tick),
    within 3 %."""
    kt = 10.0
    base = setting(tracking_gain=kt, payload_mass=0.0, gripper_mass=0.0)

    def margin(n):
        return predict_setting(base.replace(latency_ticks=n)).margin

    margins = [margin(n) for n in (0, 40, 80, 120)]
    # Flat while the rule's pole is the largest (its double pole splits by ~1e-7), then rising.
    assert all(b >= a - 1e-6 for a, b in itertools.pairwise(margins))
    assert margins[0] < 1.0 < margins[-1]
    lo, hi = 0, 120  # stable at lo, unstable at hi: bisect to the first unstable latency
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if margin(mid) >= 1.0 else (mid, hi)
    first_unstable = hi
    expected = math.pi / (2 * kt * DT) - 1
    assert first_unstable == pytest.approx(expected, rel=0.03)


def test_latency_also_destabilises_the_paper_setting():
    """Experiment 3 as configured (payload, gripper, 100-tick windows, PyBullet's R) is stable
    without latency and unstable with 100 ticks of it; the margin grows on the way."""
    base = LoopSetting()
    margins = [predict_setting(base.replace(latency_ticks=n)).margin for n in (0, 25, 50, 100)]
    assert margins[0] < 0.995 and margins[-1] > 1.0
    assert all(b > a for a, b in itertools.pairwise(margins))


@pytest.mark.parametrize("kw", [
    {}, {"m": 0.5}, {"latency_ticks": 60}, {"force_window": 5, "accel_window": 5, "m": 0.5},
    {"mode": "latched", "force_window": 50}, {"mode": "gated", "accel_window": 1, "m": 1.0},
    {"inertia_compensation": True, "accel_window": 50}, {"tracking_gain": 0.0},
    {"k": [300.0, 1000.0, 2500.0]}, {"compensation": False, "accel_window": 1, "m": 0.5},
])
def test_fast_margin_is_the_largest_of_all_poles(kw):
    """The margin from counting roots in circles equals the largest magnitude of the poles of
    the state-space loop python-control builds (an independent construction), to 1e-6 (the
    critically damped rule's double pole splits by the square root of round-off); and
    the characteristic polynomial is exactly the denominator of control.feedback."""
    for lp in loops(setting(**kw)):
        ss_poles = lp.poles()
        assert lp.margin() == pytest.approx(np.max(np.abs(ss_poles)), abs=1e-6)
        # Equal up to roots at 0 (python-control drops a zero feedback's denominator).
        den = np.trim_zeros(np.asarray(lp.closed.den_array[0, 0]), "b")
        assert np.allclose(np.trim_zeros(lp.characteristic, "b"), den, rtol=1e-12, atol=1e-15)


def test_spectral_radius_of_polynomials_with_a_ring_of_roots(rng):
    """Polynomials shaped like a window's loop (a ring of 100 roots and a few outside it):
    the fast radius equals the largest root magnitude, including a root just outside the
    unit circle and a pair just inside, to 1e-9."""
    for outer in (0.999, 1.0004, 1.3):
        # z^100 - r^100 has its roots on a ring of radius r (and its coefficients are exact:
        # a ring built from its roots with np.poly is not, and its roots move by 50 %).
        radius = 0.9 + 0.08 * rng.random()
        ring = np.zeros(101)
        ring[0], ring[-1] = 1.0, -radius**100
        pair = outer * np.exp(1j * np.array([0.3, -0.3]))
        coef = np.polymul(ring, np.real(np.poly(np.concatenate([pair, [0.98, 0.5]]))))
        assert spectral_radius(coef) == pytest.approx(outer, abs=1e-9)
        z = outermost_root(coef)
        assert abs(abs(z) - outer) < 1e-9 and abs(abs(math.atan2(z.imag, z.real)) - 0.3) < 1e-6


# ------------------------------------------------------------------------- the estimator


def test_linearisation_against_the_estimator_and_the_controllers_f_exc(rng):
    """The real chain (ForceConditioner, ContinuousEstimator, the controller's F_exc) under a
    perturbed free-space motion: Eq. (11) gives f̄_z + F_exc = -m_g ā_z for any valid sample,
    which the registry's linearisation (dF/df̄ = -1, dF/dā = -m_g) predicts to round-off; the
    inertia extension's F_exc on x is predicted to second order in the perturbation."""
    from admitsim.core.estimator import (
        ContinuousEstimator,
        EstimatorConf,
        EstimatorSample,
        excitation_force_inertia,
    )
    from admitsim.core.filters import ForceConditioner

    m_g, m_u, n = 1.0, 1.5, 25
    m = m_g + m_u
    cond = ForceConditioner(n, n, 1e9, 1e9, 0)
    est = ContinuousEstimator(EstimatorConf(force_window=n, accel_window=n), m_g, DT)
    for k in range(400):  # p'' in x and z, m/s²
        px = 0.3 * math.sin(0.04 * k) + 0.05 * rng.standard_normal()
        pz = 0.3 * math.sin(0.05 * k) + 0.05 * rng.standard_normal()
        a = [px, 0.0, G + pz]
        fresh = cond.update([-m * v for v in a], a)
        out = est.update(EstimatorSample(cond.force, cond.specific_force, True, fresh,
                                         cond.settled))
    f_bar, a_bar = cond.force, cond.specific_force
    op = OperatingPoint(m_g, m_u, carrying=True)
    ((_, estimate),) = MODES["continuous"].phases(op)

    eq11 = excitation_force_z(out.mass_kg, a_bar[2])
    exc = excitation(setting(), 2, op, estimate)
    assert (exc.d_force, exc.d_accel) == pytest.approx((-1.0, -m_g))
    linear = exc.d_force * (f_bar[2] + m * G) + exc.d_accel * (a_bar[2] - G) + m_u * G
    assert eq11 == pytest.approx(linear, abs=1e-9)
    assert f_bar[2] + eq11 == pytest.approx(-m_g * a_bar[2], abs=1e-9)

    inertia = excitation_force_inertia(out.mass_kg, m_g, a_bar, True)
    exc_x = excitation(setting(inertia_compensation=True), 0, op, estimate)
    first_order = exc_x.d_force * f_bar[0] + exc_x.d_accel * a_bar[0]
    assert abs(first_order) > 0.1
    assert inertia[0] == pytest.approx(first_order, rel=0.02)
    assert f_bar[0] + inertia[0] == pytest.approx(0.0, abs=0.02 * abs(first_order))


def test_continuous_mode_cancels_the_payload_from_the_z_loop():
    """In continuous mode the payload's inertia is cancelled: the z loop is the same for any
    payload and, with equal windows, the same as the empty gripper's x loop; with
    compensation off the z loop carries the whole tool like x."""
    light = [lp.labels for lp in loops(setting(payload_mass=0.5))]
    heavy = loops(setting(payload_mass=3.0))
    for labels in light:
        assert any(lab.startswith("x, empty gripper") for lab in labels) == any(
            lab.startswith("z, carrying") for lab in labels)
    z_taps = loop_of(setting(payload_mass=3.0), "z, carrying").taps
    assert np.allclose(z_taps, loop_of(setting(payload_mass=0.5), "z, carrying").taps)
    assert np.allclose(z_taps, -1.0 / 100)  # -m_g / window, kg
    off = loop_of(setting(payload_mass=3.0, compensation=False), "z, carrying")
    assert any(lab.startswith("x, carrying") for lab in off.labels)
    assert len(heavy) == 2


def test_a_new_estimator_mode_is_one_registry_entry():
    """A mode added to the registry is modelled without touching anything else; a mode
    without an entry is a KeyError that names it."""
    def frozen(op):  # an estimate held at zero: F_exc = 0
        return [("held at zero", Estimate(0.0))]

    def no_estimate(force_window_s, accel_window_s):
        return control.tf([0.0], [1.0])

    register_mode("test-frozen", ModeModel(phases=frozen, estimate_response=no_estimate))
    try:
        with_mode = predict_setting(setting(mode="test-frozen"))
        off = predict_setting(setting(compensation=False))
        assert with_mode.margin == pytest.approx(off.margin, abs=1e-12)
        assert "held at zero" in " ".join(label for label, _ in with_mode.loops)
    finally:
        del MODES["test-frozen"]
    with pytest.raises(KeyError, match="nosuchmode"):
        predict_setting(setting(mode="nosuchmode"))


def test_remark1_as_printed():
    """Remark 1's polynomial: with compensation off it is (M s² + B s + K) M_u s + R(s), a
    cubic whose roots are checked against the formula; a latched estimate makes
    M_u - M̂_u vanish, leaving R(s) = 0 (no roots: the condition holds)."""
    s = setting(compensation=False)
    r = remark1(s)
    b = s.damping(2)
    expected = np.roots(np.polyadd(np.polymul([4.0, b, 300.0], [1.5, 0.0]), [1.0]))
    assert np.allclose(np.sort_complex(r.roots), np.sort_complex(expected))
    assert r.holds == bool(np.all(expected.real < 0))
    latched = remark1(setting(mode="latched"))
    assert latched.holds and len(latched.roots) == 0


def test_predict_from_a_config_in_one_line():
    """predict() on a validated config: experiment 3 is stable with a margin of about 0.99
    (the carrying x loop), 100 ticks of latency are not; summaries are one line."""
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.stability import predict

    ok = predict(validate(compose(["exp=3"])))
    assert ok.stable and 0.98 < ok.margin < 1.0 and "\n" not in ok.summary
    assert "stable" in ok.summary and "carrying" in ok.worst
    late = predict(validate(compose(["exp=3", "faults.command_latency_ticks=100"])))
    assert not late.stable and late.margin > 1.0 and "UNSTABLE" in late.summary


# ---------------------------------------------------------------------- identification


def _lag_delay_response(u, gain, lag_s, delay_ticks, dt):
    """The sampled response of gain exp(-delay s) / (lag s + 1) to the held input u."""
    sys = control.c2d(control.tf([gain], [lag_s, 1.0]), dt, method="zoh")
    y = control.forced_response(sys, U=u).outputs
    return np.concatenate([np.zeros(delay_ticks), y[: len(u) - delay_ticks]])


@pytest.mark.parametrize("signal", ["step", "chirp"])
def test_identification_recovers_a_lag_plus_delay(rng, signal):
    """A known first-order lag (15 ms) plus delay (3 ticks), gain 0.97, with 1 % noise: the
    fit recovers the delay exactly, the lag within 5 % and the gain within 1 %, and its
    RMS error is the noise's (within 30 %)."""
    from admitsim.stability.arm import _input

    amplitude, n, noise = 0.005, 400, 0.01
    u = _input(signal, amplitude, n, DT)
    y = _lag_delay_response(u, 0.97, 0.015, 3, DT) + noise * amplitude * rng.standard_normal(n)
    fit = fit_lag_delay(u, y, DT)
    assert fit.delay_ticks == 3
    assert fit.model.lag_s == pytest.approx(0.015, rel=0.05)
    assert fit.model.gain == pytest.approx(0.97, rel=0.01)
    assert fit.rms_error == pytest.approx(noise, rel=0.3)


def test_identification_of_an_arm_faster_than_a_tick():
    """A velocity loop that settles within a tick reads as R(z) = 1/z: lag 0, delay 0; and
    the discrete model of that fit is exactly 1/z."""
    u = np.full(100, 0.005)
    y = np.concatenate([[0.0], u[:-1]])
    fit = fit_lag_delay(u, y, DT)
    assert fit.delay_ticks == 0 and fit.model.lag_s < 1e-4 and fit.rms_error < 1e-9
    r = fit.model.discrete(DT)
    assert np.allclose(r.num_array[0, 0], [1.0]) and np.allclose(r.den_array[0, 0], [1.0, 0.0])


def test_identification_refuses_a_zero_input():
    """Nothing can be identified from a zero command: a one-line ValueError."""
    with pytest.raises(ValueError, match="zero"):
        fit_lag_delay(np.zeros(50), np.zeros(50), DT)


# --------------------------------------------------------------------------- simulation


@pytest.mark.sim
def test_predicted_unstable_setting_oscillates_with_growing_amplitude(tmp_path):
    """Unfiltered windows with M = 2 kg, between the gripper's 1 kg and the tool's 2.5 kg:
    predicted stable with the empty gripper, unstable at 250 Hz carrying (a pole near
    -2.5 / 2). In a 5 s trial with a hold in each segment, the empty hold is settled (the
    unfiltered force noise, about 1 N / M), and after the lift the accelerometer's fluctuation
    grows to speedL's acceleration limit (5 m/s²): above 3 m/s² RMS, four times the empty
    level or more, a line at 250 Hz (the check's judgement: oscillating)."""
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.recorder import read_timeseries
    from admitsim.stability.check import observe, segment_predictions
    from admitsim.trial import run_trial

    conf = validate(compose(["exp=3", "m=2", "estimator.force_window=1",
                             "estimator.accel_window=1", "task.dwell_s=[0,1.4,0,1.6,0,0]",
                             "max_duration_s=5.0"]))
    pred = segment_predictions(LoopSetting.from_conf(conf))
    assert pred["empty gripper"].stable and not pred["carrying"].stable
    assert pred["carrying"].frequency_hz == pytest.approx(250.0, abs=1.0)
    metrics = run_trial(conf, tmp_path, quiet=True)
    df, _ = read_timeseries(tmp_path)
    data = {c: df[c].to_numpy() for c in df.columns}
    empty = observe(data, "empty gripper", metrics["failure_reason"], DT)
    carrying = observe(data, "carrying", metrics["failure_reason"], DT)
    assert empty.verdict == "settled" and empty.accel_rms[1] < 1.0
    assert carrying.verdict in ("oscillating", "growing"), carrying
    assert carrying.accel_rms[1] > 3.0 and carrying.accel_rms[1] > 4 * empty.accel_rms[1]
    assert carrying.frequency_hz == pytest.approx(250.0, abs=3.0)


@pytest.mark.sim
def test_identified_pybullet_arm_is_the_stored_one():
    """A speedL step of 5 mm/s on the PyBullet arm identifies the R that the model uses
    (IDENTIFIED["pybullet"]): gain within 0.5 %, no lag (under 0.5 ms), no delay, and a fit
    error under 1 % of the step."""
    from admitsim.backends import make_backend
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.stability import IDENTIFIED, identify

    stored = IDENTIFIED["pybullet"]
    with make_backend(validate(compose(["exp=3"]))) as backend:
        for axis in ("x", "z"):
            fit = identify(backend, axis, amplitude=0.005).fit
            assert fit.model.gain == pytest.approx(stored.gain, rel=0.005)
            assert fit.model.lag_s < 5e-4 and stored.lag_s < 5e-4
            assert fit.delay_ticks == stored.delay_ticks(DT) == 0
            assert fit.rms_error < 0.01


# ------------------------------------------------------------------------------ command


@pytest.mark.parametrize("argv", [
    ["--map", "k"], ["--map", "k,bogus"], ["--map", "k,m", "--range", "0:10,1:2"],
    ["--grid", "1", "--map", "k,m"], ["--range", "1:2,3:4"], ["--check", "m=2"],
    ["--arm", "1,2"], ["m=-1"], ["nosuchkey=1"], ["--amplitude", "0"], ["--reuse"],
])
def test_command_rejects_bad_arguments_in_one_line(argv, capsys):
    """A user's mistake: exit code 2, one line on stderr, nothing on stdout."""
    from admitsim.commands.stability import main

    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1, err


def test_command_rejects_an_unknown_flag_in_one_line(capsys):
    """argparse's own errors are one line and exit code 2 too."""
    from admitsim.commands.stability import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--bogus"])
    assert exit_info.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_command_prints_poles_margin_and_remark1(capsys):
    """The command on experiment 3: the loops with their poles, the margin and its verdict,
    Remark 1 as printed and where it and the discrete model disagree."""
    from admitsim.cli import compose
    from admitsim.commands.stability import main
    from admitsim.config import validate
    from admitsim.stability.model import LoopSetting
    from admitsim.stability.predict import predict_setting

    assert main(["exp=3"]) == 0
    out = capsys.readouterr().out
    # What it prints is the model's own margin (its poles are checked against python-control
    # above), and the model says experiment 3 is stable: the largest |z| under 1.
    pred = predict_setting(LoopSetting.from_conf(validate(compose(["exp=3"]))))
    assert 0.9 < pred.margin < 1.0 and pred.stable
    assert f"stability margin (largest pole magnitude): {pred.margin:.6f} -> STABLE" in out
    assert "x, carrying 1.5 kg" in out and f"|z| {pred.margin:.5f}" in out
    assert "Remark 1 as printed" in out and "DISAGREE" in out


@pytest.mark.parametrize("windows", [("10000", "100"), ("10000", "10000")])
def test_a_window_of_ten_thousand_ticks_is_solved_without_all_its_roots(windows):
    """A 20 s window makes a ring of ~10,000 roots denser than the search's first bracket:
    the root returned for every loop is the outermost (numpy.roots took 3 min there): the
    argument principle, on a circle of 2^22 points (it resolves 1e-7), counts every root
    inside a circle 1e-6 outside it and not all inside a circle 1e-6 inside it; a loop of
    low degree (the z loop's feedback cancels the long window) is checked against
    numpy.roots itself."""
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.stability.model import _roots_inside

    force, accel = windows
    s = LoopSetting.from_conf(validate(compose(
        ["exp=3", f"estimator.force_window={force}", f"estimator.accel_window={accel}"])))
    for lp in loops(s):
        c = np.trim_zeros(lp.characteristic, "f")
        q = c[::-1] / c[0]
        q = q[int(np.argmax(q != 0.0)):]
        deg, r = len(q) - 1, lp.margin()
        if deg <= 2000:
            assert r == pytest.approx(np.max(np.abs(np.roots(c))), rel=1e-9), lp.label
            continue
        assert _roots_inside(q, r * (1 + 1e-6), 1 << 22) == deg, lp.label
        assert _roots_inside(q, r * (1 - 1e-6), 1 << 22) < deg, lp.label
        assert 0.999 < r < 1.0


@pytest.mark.slow
def test_a_ring_of_three_thousand_roots_gives_numpys_outermost_root():
    """At 3,000-tick windows (degree 3,003) the search's root is numpy.roots' largest, for
    every loop, to 1e-9 (the eight deepest minima it started from once missed it by 1e-6,
    and the bracket's counts let a root 1e-4 inside it through)."""
    from admitsim.cli import compose
    from admitsim.config import validate

    s = LoopSetting.from_conf(validate(compose(
        ["exp=3", "estimator.force_window=3000", "estimator.accel_window=3000"])))
    for lp in loops(s):
        c = np.trim_zeros(lp.characteristic, "f")
        assert lp.margin() == pytest.approx(np.max(np.abs(np.roots(c))), rel=1e-9), lp.label


def test_a_loop_the_model_cannot_solve_is_no_verdict_of_stable(monkeypatch):
    """An error inside the prediction is not taken for "stable": warn says the loop could
    not be predicted, refuse refuses, in one line each."""
    import admitsim.stability as stability
    from admitsim.cli import compose, stability_verdict
    from admitsim.config import ConfigError, validate

    def fails(tc):
        raise ArithmeticError("no root found")

    monkeypatch.setattr(stability, "predict", fails)
    line = stability_verdict(validate(compose(["exp=3", "stability_check=warn"])))
    assert "could not be predicted (ArithmeticError: no root found)" in line
    with pytest.raises(ConfigError, match="could not be predicted"):
        stability_verdict(validate(compose(["exp=3", "stability_check=refuse"])))


@pytest.mark.parametrize("args, shown", [
    (["--map", "k,m", "--out", "{dir}"], "is a folder, not a file"),
    (["--map", "k,m", "--out", "{file}/x.png"], "is a file, not a folder"),
    (["--check", "--write", "{dir}/nowhere/x.md"], "in a folder that exists"),
])
def test_the_stability_commands_paths_are_checked_before_any_work(tmp_path, capsys, args,
                                                                  shown):
    from admitsim.commands.stability import main

    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    code = main([a.format(dir=tmp_path, file=a_file) for a in args])
    err = capsys.readouterr().err
    assert code == 2 and shown in err and err.count("\n") == 1, err
    assert not (tmp_path / "nowhere").exists()


def test_the_verdict_is_the_count_not_the_search_alone(monkeypatch):
    """A search that returns a root inside the circle while one lies outside (it happened,
    by 1e-4, for rings of thousands of roots) is no verdict of stable: the argument
    principle's count on the unit circle decides."""
    from admitsim.stability import model

    s = setting(k=(300.0,) * 3, m=4.0, damping_ratio=1.0)
    assert predict_setting(s).stable
    monkeypatch.setattr(model.Loop, "all_inside", lambda self, radius: False)
    p = predict_setting(s)
    assert not p.stable and "pole outside the unit circle" in p.summary


@pytest.mark.parametrize("radius, inside", [(0.5, False), (0.97, False), (0.99, True), (1.0, True)])
def test_all_roots_inside_counts_a_known_ring(radius, inside):
    """z^200 - 0.98^200: 200 roots on |z| = 0.98."""
    from admitsim.stability.model import all_roots_inside

    den = np.zeros(201)
    den[0], den[-1] = 1.0, -(0.98 ** 200)
    assert all_roots_inside(den, radius) is inside


def test_a_delay_line_beyond_the_checks_reach_is_said_at_once():
    """The fault key's own bound, a command latency of 100,000 ticks, took the check before
    the trial 77 s and 7.4 GB: a delay line past MAX_DELAY_TICKS is not predicted, and the
    warning says why (refuse refuses, in one line)."""
    from admitsim.cli import compose, stability_verdict
    from admitsim.config import validate
    from admitsim.stability import predict
    from admitsim.stability.model import MAX_DELAY_TICKS

    conf = validate(compose(["exp=3", f"faults.command_latency_ticks={MAX_DELAY_TICKS + 1}"]))
    with pytest.raises(ArithmeticError, match="beyond the check"):
        predict(conf)  # before any polynomial is formed
    line = stability_verdict(conf)
    assert "could not be predicted" in line and "delay line" in line
