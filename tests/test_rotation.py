"""Rotational admittance and torque compensation (admitsim.core.rotation, issue 17 parts 2 and
4): the rule's physics in milliseconds, then short PyBullet trials with the off-centre bar."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest

from admitsim.cli import compose
from admitsim.config import ConfigError, validate
from admitsim.controller import MassAdaptiveController
from admitsim.core.admittance import AdmittanceParams
from admitsim.core.metrics import orientation_sag_deg, trial_metrics
from admitsim.core.rotation import (
    HeldCom,
    RotationalAdmittance,
    TorqueFilter,
    excitation_torque,
    gripper_torque_base,
)
from admitsim.frames import (
    G,
    orientation_error,
    quat_mul,
    quat_rotate,
    rotvec_to_matrix,
    rotvec_to_quat,
)
from admitsim.summary import run_label

DT = 0.002
TOOL_DOWN = rotvec_to_quat(math.pi, 0.0, 0.0)  # the task's orientation: tool z down
M_R, K_R = 0.2, 20.0
TAU_Y = 1.5 * G * 0.1  # 1.5 kg at 0.1 m along +x: the weight's torque about +y, N·m


def conf(*overrides):
    return validate(compose(list(overrides)))


def rule(k=K_R, m=M_R, zeta=1.0) -> RotationalAdmittance:
    return RotationalAdmittance(AdmittanceParams.uniform(m=m, k=k, damping_ratio=zeta))


def run(r: RotationalAdmittance, torque, seconds, q_ref=TOOL_DOWN):
    thetas = []
    for _ in range(round(seconds / DT)):
        r.step(DT, torque, q_ref)
        thetas.append(list(r.theta))
    return np.array(thetas)


# --------------------------------------------------------------------------- the rule


def test_constant_torque_settles_at_tau_over_k_without_overshoot():
    """M_r theta'' + B_r theta' + K_r theta = tau, critically damped: a constant 1.47 N·m
    settles at exactly tau / K_r = 0.0736 rad (4.2 deg) and never passes it."""
    r = rule()
    r.reset(TOOL_DOWN)
    th = run(r, (0.0, TAU_Y, 0.0), 3.0)
    assert th[-1, 1] == pytest.approx(TAU_Y / K_R, rel=1e-6)
    assert np.max(th[:, 1]) <= TAU_Y / K_R * (1 + 1e-9)
    assert np.all(np.diff(th[:, 1]) >= -1e-12)  # monotonic: no overshoot, no ringing
    assert np.abs(th[:, [0, 2]]).max() < 1e-12


def test_underdamped_rule_overshoots_as_zeta_says():
    """zeta = 0.3: the step overshoots by exp(-pi zeta / sqrt(1 - zeta²)) = 37 %."""
    r = rule(zeta=0.3)
    r.reset(TOOL_DOWN)
    th = run(r, (0.0, TAU_Y, 0.0), 3.0)
    over = th[:, 1].max() / (TAU_Y / K_R) - 1
    assert over == pytest.approx(math.exp(-math.pi * 0.3 / math.sqrt(1 - 0.09)), abs=0.01)


def test_per_axis_stiffness_and_the_settling_time():
    """Diagonal K_r: each base axis settles at its own tau_i / K_i; a critically damped axis
    is within 1 % of it by 7 / omega_n ((1 + 7) e^-7 = 0.7 %; omega_n = sqrt(K / M) = 10
    rad/s at 20 N·m/rad, 0.2 kg·m²)."""
    r = RotationalAdmittance(AdmittanceParams(m=np.full(3, M_R), b=np.array(
        [2 * math.sqrt(M_R * k) for k in (10.0, 20.0, 40.0)]), k=np.array([10.0, 20.0, 40.0])))
    r.reset(TOOL_DOWN)
    tau = (0.2, -0.3, 0.4)
    th = run(r, tau, 3.0)
    assert th[-1] == pytest.approx([0.02, -0.015, 0.01], rel=1e-4)
    i = round(7.0 / math.sqrt(20.0 / M_R) / DT)
    assert th[i, 1] == pytest.approx(-0.015, rel=0.01)


def test_convention_theta_is_log_of_ra_rref_t_and_the_weight_droops_the_payload():
    """theta = log(R_a R_ref^T) in the base frame (q_a = exp(theta) q_ref). A payload at +x of
    the TCP pulls it down (torque +y on the robot): the admittance turns +x downward, the way
    the weight pulls, by tau / K_r."""
    r = rule()
    r.reset(TOOL_DOWN)
    run(r, (0.0, TAU_Y, 0.0), 3.0)
    assert orientation_error(r.q_a, TOOL_DOWN) == pytest.approx(tuple(r.theta), abs=1e-12)
    # Where the payload's centre of mass (0.1 m along the tool x = base x) has gone:
    ra = rotvec_to_matrix(np.array(orientation_error(r.q_a, (1.0, 0.0, 0.0, 0.0))))
    rref = rotvec_to_matrix(np.array([math.pi, 0.0, 0.0]))
    r_base = ra @ rref.T @ np.array([0.1, 0.0, 0.0])
    assert r_base[2] == pytest.approx(-0.1 * math.sin(TAU_Y / K_R), rel=1e-6)


def test_static_reference_step_keeps_q_a_continuous_and_moving_reference_is_followed():
    """A jump of the reference is a step (q_a continuous, the error jumps); a reference turning
    at 0.3 rad/s about z, given with its angular velocity, is followed with no steady lag."""
    r = rule()
    r.reset(TOOL_DOWN)
    q_jump = quat_mul(rotvec_to_quat(0.0, 0.0, 0.2), TOOL_DOWN)
    q_before = r.q_a
    r.step(DT, (0.0, 0.0, 0.0), q_jump)
    # One step moves q_a only by its acceleration, K theta dt² / 2 M = 4e-5 rad.
    assert orientation_error(r.q_a, q_before) == pytest.approx((0, 0, 0), abs=1e-4)
    assert r.theta[2] == pytest.approx(-0.2, abs=1e-4)
    th = run(r, (0.0, 0.0, 0.0), 3.0, q_ref=q_jump)
    assert th[-1] == pytest.approx([0, 0, 0], abs=1e-6)

    r.reset(TOOL_DOWN)
    w = 0.3
    q_prev = TOOL_DOWN
    for i in range(1, round(3.0 / DT) + 1):
        q_ref = quat_mul(rotvec_to_quat(0.0, 0.0, w * i * DT), TOOL_DOWN)
        r.step(DT, (0.0, 0.0, 0.0), q_ref, omega_ref=(0.0, 0.0, w), q_ref_prev=q_prev)
        q_prev = q_ref
    assert abs(r.theta[2]) < 1e-5
    assert r.omega_a[2] == pytest.approx(w, abs=1e-4)


# --------------------------------------------------------------------------- torques


def test_excitation_torque_cancels_the_payloads_gravity_and_inertia_torque():
    """tau_exc = m (r x (p'' - g)) is minus the payload's torque r x f with f = -m (p'' - g):
    at rest 1.5 kg at 0.1 m along x makes +1.47 N·m about y, and tau_exc is -1.47 N·m; the
    same holds while accelerating."""
    m, r = 1.5, (0.1, 0.0, 0.0)
    for sf in ((0.0, 0.0, G), (2.0, -1.0, G + 3.0)):
        f = -m * np.asarray(sf)
        tau = np.cross(r, f)
        assert np.asarray(excitation_torque(m, r, sf)) + tau == pytest.approx(np.zeros(3),
                                                                                abs=1e-12)
    assert np.cross(r, [0, 0, -m * G])[1] == pytest.approx(TAU_Y)


def test_gripper_torque_is_zero_tool_down_and_m_g_l_when_tilted():
    """The gripper's centre of mass 0.133 m above the TCP (tool z down): no torque in the
    task's pose; tilted 90 deg about the base y it sits 0.133 m along +x of the TCP and its
    weight makes m_g g 0.133 = 1.30 N·m about +y."""
    c = (0.0, 0.0, -0.133)
    assert gripper_torque_base(1.0, c, TOOL_DOWN) == pytest.approx((0, 0, 0), abs=1e-12)
    q = quat_mul(rotvec_to_quat(0.0, math.pi / 2, 0.0), TOOL_DOWN)
    c_base = np.asarray(quat_rotate(q, *c))
    assert c_base == pytest.approx([0.133, 0.0, 0.0], abs=1e-12)
    assert gripper_torque_base(1.0, c, q) == pytest.approx((0.0, G * 0.133, 0.0), abs=1e-12)


def test_torque_filter_holds_a_spike_the_force_gate_rejects():
    """The torque is averaged over the force's window, on fresh samples only, and a sample
    whose force the outlier gate replaced is replaced on the torque too."""
    f = TorqueFilter(4)
    for _ in range(4):
        f.update((1.0, 0.0, 0.0), True, 0)
    f.update((100.0, 0.0, 0.0), True, 1)  # the force gate rejected this sample
    assert f.value[0] == pytest.approx(1.0)
    f.update((50.0, 0.0, 0.0), False, 1)  # stale: nothing changes
    assert f.value[0] == pytest.approx(1.0)
    f.update((3.0, 0.0, 0.0), True, 1)
    assert f.value[0] == pytest.approx(1.5)


def _feed(held: HeldCom, r_tool, q, ticks, extra_torque=(0.0, 0.0, 0.0), hold=False):
    """Carry a 1.5 kg payload at ``r_tool`` still at orientation ``q`` (gripper removed)."""
    f_base = (0.0, 0.0, -1.5 * G)
    r_base = quat_rotate(q, *r_tool)
    tau = tuple(np.cross(r_base, f_base) + np.asarray(extra_torque))
    for _ in range(ticks):
        held.update(True, True, True, hold, q, f_base, tau, (0.0, 0.0, G))


def test_held_com_recovers_r_and_holds_it_through_a_twist():
    """The fit finds r's component across gravity in one pose and all of it after a 25 deg
    tilt; an unexplained 0.5 N·m twist is a contact: r_hat is held, so tau_exc keeps
    cancelling the weight alone and the twist meets K_r."""
    held = HeldCom(block=10, delay=5, band=0.2, min_samples=2, gripper_mass_kg=1.0,
                   gripper_com_tool=(0.0, 0.0, -0.133))
    r_true = (0.1, 0.02, 0.03)
    _feed(held, r_true, TOOL_DOWN, 100)
    assert held.r_tool[:2] == pytest.approx(r_true[:2], abs=1e-9)  # across gravity
    tilt = quat_mul(rotvec_to_quat(0.0, math.radians(25), 0.0), TOOL_DOWN)
    _feed(held, r_true, tilt, 100)
    tilt2 = quat_mul(rotvec_to_quat(math.radians(25), 0.0, 0.0), TOOL_DOWN)
    _feed(held, r_true, tilt2, 100)
    assert held.r_tool == pytest.approx(r_true, abs=1e-6)
    before, n = held.r_tool, held.estimator.n
    _feed(held, r_true, TOOL_DOWN, 100, extra_torque=(0.0, 0.5, 0.0))
    assert held.contact and held.r_tool == before and held.estimator.n == n
    _feed(held, r_true, TOOL_DOWN, 100, hold=True)  # the mass estimator holds: so does r_hat
    assert held.estimator.n == n
    held.update(False, True, True, False, TOOL_DOWN, (0, 0, 0), (0, 0, 0), (0, 0, G))
    assert held.r_tool is None  # the gripper let go
    _feed(held, r_true, TOOL_DOWN, 100, hold=True)  # latched before r_hat's first estimate:
    assert held.r_tool[0] == pytest.approx(0.1, abs=1e-9)  # r_hat is taken, then held


# --------------------------------------------------------------------------- controller


def test_hold_mode_follows_a_moving_rot0_with_its_angular_velocity():
    """rot0 (base rotation vector) replaces the start orientation; turning it at 0.2 rad/s
    feeds that angular velocity forward (hold mode, no error needed to move)."""
    c = conf("exp=3")
    ctrl = MassAdaptiveController.from_conf(c, DT)
    pose = np.array([0.4, -0.15, 0.25, math.pi, 0.0, 0.0])
    obs = NS(t=0.0, tcp_pose=pose, wrench_base=np.array([0, 0, -G, 0, 0, 0.0]),
             accel_base=np.array([0, 0, G]))
    ctrl.reset(obs)
    ref = NS(rot0=[math.pi, 0.0, 0.0])
    assert ctrl._orientation_ref(ref)[1] is None  # the first rot0: a step
    ref.rot0 = list(orientation_error(quat_mul(rotvec_to_quat(0, 0, 0.2 * DT), TOOL_DOWN),
                                      (1.0, 0.0, 0.0, 0.0)))
    _, w, q_prev = ctrl._orientation_ref(ref)
    assert w == pytest.approx((0.0, 0.0, 0.2), abs=1e-9) and q_prev is not None
    ref.rot0 = [0.0, 0.0, 0.0]  # a jump of pi: a step, not a velocity
    assert ctrl._orientation_ref(ref)[1] is None


# --------------------------------------------------------------------------- config, metrics


@pytest.mark.parametrize("overrides,key,words", [
    (["rot.torque_compensation=true"], "rot.torque_compensation", "rot.mode=admittance"),
    (["rot.mode=admittance", "rot.torque_compensation=true", "rot.com_source=none"],
     "rot.torque_compensation", "com_source=estimate"),
    (["rot.k=[10,20]"], "rot.k", "list of 3"),
    (["rot.k=-1"], "rot.k", "0 < k"),
    (["rot.m=[1,2,0]"], "rot.m[2]", "0 < m[2]"),
    (["rot.mode=spin"], "rot.mode", "hold, admittance"),
    (["rot.angular_speed_cap=5"], "rot.angular_speed_cap", "3.2"),
])
def test_bad_rot_values_are_one_line_errors_naming_the_key(overrides, key, words):
    with pytest.raises(ConfigError) as e:
        conf(*overrides)
    msg = str(e.value)
    assert "\n" not in msg and f"{key}=" in msg and words in msg


def test_defaults_are_the_papers_hold_and_a_rotational_run_is_not_a_paper_experiment():
    c = conf("exp=3")
    assert c.rot.mode == "hold" and not c.rot.torque_compensation
    assert run_label(c) == "exp3"
    assert run_label(conf("exp=3", "rot.mode=admittance")) == "k300 comp-on m1.5kg rotk20"


def test_orientation_sag_metric_is_the_mean_error_angle_over_the_sag_window():
    """A steady 0.0736 rad about y while carrying reads 4.2 deg; the noise averages out."""
    rng = np.random.default_rng(1)
    n = 2000
    t = np.arange(n) * DT
    carrying = t >= 0.5
    oe = np.zeros((n, 3))
    oe[carrying, 1] = TAU_Y / K_R
    oe += rng.normal(0, 0.002, oe.shape)
    data = {"t_s": t, "carrying": carrying, "pa_z_m": np.zeros(n), "pref_z_m": np.zeros(n),
            "p0_z_m": np.zeros(n), "tcp_z_m": np.zeros(n), "mass_est_kg": np.zeros(n),
            "oerr_x_rad": oe[:, 0], "oerr_y_rad": oe[:, 1], "oerr_z_rad": oe[:, 2],
            "com_x_m": np.where(t > 1.0, 0.1, np.nan), "com_y_m": np.zeros(n),
            "com_z_m": np.zeros(n), "com_std_x_m": np.full(n, 1e-3),
            "com_std_y_m": np.full(n, np.inf), "com_std_z_m": np.full(n, 1e-3)}
    m = trial_metrics(data, settle_s=2.5)
    assert m["orientation_sag_deg"] == pytest.approx(math.degrees(TAU_Y / K_R), abs=0.02)
    assert m["com_estimate_m"] == pytest.approx([0.1, 0.0, 0.0])
    assert m["com_estimate_std_m"] == [1e-3, None, 1e-3]
    assert math.isnan(orientation_sag_deg(np.zeros((0, 3))))


# --------------------------------------------------------------------------- physics


def _offcentre_hold(tmp_path, *overrides):
    """The off-centre bar (1.5 kg, centre of mass 0.1 m along the tool x) picked and held
    still at the lift height for 2.5 s; the sag windows end 2.5 s after the lift."""
    from admitsim.trial import run_trial

    c = conf("exp=3", "+scenario=offcentre",
             "task.waypoints=[[0.40,-0.15,0.25],[0.40,-0.15,0.12],[0.40,-0.15,0.025],"
             "[0.40,-0.15,0.22],[0.40,-0.15,0.22]]",
             "task.release_waypoint=5", "task.dwell_s=[0,0,0,2.5,0]", "settle_s=2.5",
             "rot.mode=admittance", *overrides)
    return c, run_trial(c, tmp_path, quiet=True)


@pytest.mark.sim
def test_orientation_sag_without_torque_compensation_is_tau_over_k(tmp_path):
    """Without torque compensation the bar's gravity torque, 1.5 kg x g x 0.1 m = 1.47 N·m,
    turns the wrist by tau / K_r = 4.2 deg at K_r = 20 N·m/rad (within 10 %); the translational
    compensation still removes the position sag; the centre of mass is found within 5 mm."""
    c, m = _offcentre_hold(tmp_path)
    assert m["completed"], m["failure_reason"]
    expect = math.degrees(c.payload.mass * G * c.payload.com_offset_m[0] / c.rot.k)
    assert m["orientation_sag_deg"] == pytest.approx(expect, rel=0.10)
    assert abs(m["sag_mm"]) < 3.5
    assert m["com_estimate_m"][0] == pytest.approx(0.1, abs=0.005)


@pytest.mark.sim
def test_orientation_sag_with_torque_compensation_is_under_half_a_degree(tmp_path):
    """tau_exc = m_hat r_hat x (p'' - g) from the estimates cancels the gravity torque: the
    wrist holds its orientation within 0.5 deg (measured 0.02 deg)."""
    _, m = _offcentre_hold(tmp_path, "rot.torque_compensation=true")
    assert m["completed"], m["failure_reason"]
    assert m["orientation_sag_deg"] < 0.5
    assert m["com_estimate_m"][0] == pytest.approx(0.1, abs=0.005)


@pytest.mark.sim
@pytest.mark.parametrize("mode", ["gated", "continuous"])
def test_a_twist_of_the_payload_turns_the_wrist_by_tau_over_k_with_a_held_estimate(tmp_path,
                                                                                   mode):
    """A 5 N push down on the bar's centre of mass, 0.1 m from the TCP, twists the wrist with
    0.5 N·m. With the held estimates of ``gated`` mode tau_exc keeps cancelling the weight
    alone, and the wrist turns by tau / K_r = 0.025 rad (measured 0.023: the torque the
    sensor reads from the push is 0.476 N·m, and the turn is that over K_r within 5 %). In
    ``continuous`` mode the push is taken for mass (the paper's estimator) and tau_exc, made
    from it, cancels the twist as well: the wrist hardly turns."""
    import pandas as pd

    from admitsim.trial import run_trial

    c = conf("exp=3", "+scenario=offcentre",
             "task.waypoints=[[0.40,-0.15,0.25],[0.40,-0.15,0.12],[0.40,-0.15,0.025],"
             "[0.40,-0.15,0.22],[0.40,-0.15,0.22]]",
             "task.release_waypoint=5", "task.dwell_s=[0,0,0,4.0,0]", "settle_s=1.5",
             "rot.mode=admittance", "rot.torque_compensation=true", f"estimator.mode={mode}",
             "+disturbance.pushes=[{force_N:[0.0,0.0,-5.0],body:payload,profile:step,"
             "after_waypoint:4,delay_s:1.5,duration_s:2.0}]")
    m = run_trial(c, tmp_path, quiet=True)
    assert m["completed"], m["failure_reason"]
    push = m["pushes"][0]
    df = pd.read_parquet(tmp_path / "timeseries.parquet")
    t = df["t_s"].to_numpy()
    before = (t >= push["t_start_s"] - 0.1) & (t < push["t_start_s"])
    steady = t >= push["t_end_s"] - 0.3 * (push["t_end_s"] - push["t_start_s"])
    steady &= t <= push["t_end_s"]

    def change(col):
        return float(df.loc[steady, col].mean() - df.loc[before, col].mean())

    d_theta = change("oerr_y_rad")
    tau_push = 5.0 * c.payload.com_offset_m[0]
    if mode == "gated":
        assert change("tauext_y_Nm") == pytest.approx(tau_push, rel=0.1)
        assert d_theta == pytest.approx(change("tauext_y_Nm") / c.rot.k, rel=0.05)
        assert d_theta == pytest.approx(tau_push / c.rot.k, rel=0.12)
    else:
        assert abs(d_theta) < 0.1 * tau_push / c.rot.k


@pytest.mark.sim
@pytest.mark.slow
def test_a_reorientation_while_carrying_makes_the_whole_centre_of_mass_known(tmp_path):
    """The reorient preset (+-25 deg about base x and y while carrying) makes every component
    of r observable: the bar's centre of mass (0.1, 0, 0) m is recovered within 5 mm on each
    axis from the trial's own wrench, every standard error is finite and under 5 mm, and the
    task completes with the torque compensation (measured: 1.6-2.1 mm off in r_z)."""
    from admitsim.trial import run_trial

    c = conf("+sixaxes=reorient_rotk20_tcomp")
    m = run_trial(c, tmp_path, quiet=True)
    assert m["completed"], m["failure_reason"]
    r, std = np.asarray(m["com_estimate_m"]), m["com_estimate_std_m"]
    assert np.abs(r - [0.1, 0.0, 0.0]).max() < 0.005, r
    assert all(v is not None and 0 < v < 0.005 for v in std), std
