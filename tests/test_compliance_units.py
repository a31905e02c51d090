"""Compliance without a physics engine: the push schedule, the compliance metrics, dwell and
contact waypoints, the disturbance wrapper, and the controller pressing a compliant surface."""

from __future__ import annotations

import math

import numpy as np
import pytest

from admitsim.backends.base import Backend, GripperState, Observation
from admitsim.cli import compose
from admitsim.config import validate
from admitsim.core.metrics import contact_metrics, push_metrics, steady_slice
from admitsim.core.sequencer import Phase, WaypointSequencer
from admitsim.disturbances import DisturbedBackend, PushConf, PushSchedule, configured_pushes
from admitsim.frames import GRAVITY_BASE
from admitsim.params import ParamError
from admitsim.trial import run_trial

DT = 0.002


# ---------------------------------------------------------------------------------------------
# Schedule and profiles
# ---------------------------------------------------------------------------------------------


def test_push_is_timed_from_the_waypoint_becoming_the_reference():
    """A push after waypoint 4 with 1 s delay for 2 s acts from exactly 1 s after the tick
    waypoint 4 became the reference, for 2 s (1000 ticks at 2 ms)."""
    push = PushConf(force_N=[0.0, 0.0, -7.0], after_waypoint=4, delay_s=1.0, duration_s=2.0)
    t = np.arange(0, 8000) * DT
    waypoint = np.where(t < 3.0, 3, 4)  # waypoint 4 becomes the reference at t = 3 s
    (window,) = PushSchedule([push]).windows(t, waypoint)
    assert t[window.start] == pytest.approx(4.0) and window.stop - window.start == 1000


@pytest.mark.parametrize("profile, mid, end", [("step", 1.0, 1.0), ("ramp", 1.0, 1.0),
                                               ("half_sine", 1.0, 0.0)])
def test_profiles(profile, mid, end):
    """step holds F; ramp rises linearly over rise_s then holds; half_sine peaks mid-push and
    is back to zero at its end. Nothing acts outside the push."""
    p = PushConf(force_N=[1.0, 0, 0], profile=profile, duration_s=2.0, rise_s=0.5)
    assert p.level(1.0) == pytest.approx(mid)
    assert p.level(1.999999) == pytest.approx(end, abs=1e-5)
    assert p.level(-0.001) == p.level(2.0) == 0.0
    if profile == "ramp":
        assert p.level(0.25) == pytest.approx(0.5)


def test_forces_sum_per_body():
    """Two pushes on the payload at once add; one on the gripper stays apart."""
    pushes = [PushConf(force_N=[0, 0, -5.0]), PushConf(force_N=[3.0, 0, 0]),
              PushConf(force_N=[0, 2.0, 0], body="gripper")]
    forces = PushSchedule(pushes).forces([1.0, 1.0, 0.5])
    np.testing.assert_allclose(forces["payload"], [3.0, 0.0, -5.0])
    np.testing.assert_allclose(forces["gripper"], [0.0, 1.0, 0.0])


# ---------------------------------------------------------------------------------------------
# Metrics on synthetic data
# ---------------------------------------------------------------------------------------------


def spring_data(k: float, force, n_before=500, n_push=1000, n_after=1000, tau=0.1):
    """A TCP on a spring K under a step push from row n_before, first-order approach (tau)."""
    n = n_before + n_push + n_after
    t = np.arange(n) * DT
    f = np.asarray(force, dtype=float)
    d = np.zeros((n, 3))
    on = np.arange(n_push)
    d[n_before:n_before + n_push] = np.outer(1 - np.exp(-on * DT / tau), f / k)
    last = d[n_before + n_push - 1]
    d[n_before + n_push:] = np.outer(np.exp(-np.arange(n_after) * DT / tau), last)
    tcp = np.array([0.4, -0.15, 0.22]) + d
    fext = np.tile([0.0, 0.0, -14.7], (n, 1))
    fext[n_before:n_before + n_push] += f
    data = {"t_s": t, "waypoint": np.full(n, 4), "mass_est_kg": np.full(n, 1.5)}
    for j, ax in enumerate("xyz"):
        data[f"tcp_{ax}_m"] = tcp[:, j]
        data[f"fext_{ax}_N"] = fext[:, j]
    return data, slice(n_before, n_before + n_push)


@pytest.mark.parametrize("force", [[0, 0, -10.0], [10.0, 0, 0], [0, 0, 20.0]])
def test_push_metrics_of_a_spring(force):
    """On a spring of 300 N/m the metrics read displacement F / K (33.3 mm for 10 N), the
    stiffness K within 0.1 %, a peak force of |F| over the weight already there, and a return
    error under 0.1 mm (5 time constants after release)."""
    data, window = spring_data(300.0, force)
    m = push_metrics(data, force, window)
    f = np.asarray(force)
    np.testing.assert_allclose(m["displacement_mm"], 1000 * f / 300.0, atol=1e-3)
    assert m["stiffness_N_per_m"] == pytest.approx(300.0, rel=1e-3)
    assert m["peak_force_N"] == pytest.approx(np.linalg.norm(f))
    assert m["peak_displacement_mm"] == pytest.approx(1000 * np.linalg.norm(f) / 300, rel=1e-3)
    assert m["return_error_mm"] < 0.1
    assert m["mass_estimate_kg"] == 1.5 and m["t_start_s"] == pytest.approx(1.0)


def test_push_metrics_of_a_rigid_axis_and_of_a_push_that_never_came():
    """An axis that hardly yields shows a stiffness of the order of its spring (1e12 N/m
    reads over 1e9: the displacement is 1e-11 m against the TCP's float resolution); a push
    whose window never came reports its force and None elsewhere."""
    data, window = spring_data(1e12, [0, 0, -10.0])
    assert push_metrics(data, [0, 0, -10.0], window)["stiffness_N_per_m"] > 1e9
    empty = push_metrics(data, [0, 0, -10.0], None)
    assert empty["force_N"] == [0, 0, -10.0] and empty["displacement_mm"] is None


def test_steady_part_and_contact_metrics():
    """The steady part is the last 30 % (the middle 30 % for a half-sine); the contact force's
    peak is its largest value and its steady value the mean over the last 30 %."""
    assert steady_slice(1000) == slice(700, 1000)
    assert steady_slice(1000, centred=True) == slice(350, 650)
    fz = np.concatenate([np.linspace(0, 30, 300), np.full(700, 6.0)])
    m = contact_metrics({"fext_z_N": fz}, slice(0, 1000))
    assert m == {"contact_force_peak_N": 30.0, "contact_force_steady_N": 6.0}
    assert contact_metrics({"fext_z_N": fz}, None)["contact_force_peak_N"] is None


# ---------------------------------------------------------------------------------------------
# Dwell and contact waypoints
# ---------------------------------------------------------------------------------------------


def test_dwell_holds_a_reached_waypoint():
    """With dwell_s = 2 s at waypoint 2, the sequencer holds it (phase DWELL) for 2 s after
    reaching it, then moves on; without dwell it moves on at once."""
    wps = [[0, 0, 0.2], [0, 0, 0.1], [0, 0, 0.0]]
    seq = WaypointSequencer(wps, epsilon=0.001, timeout_s=5.0, grasp_waypoint=1,
                            release_waypoint=3, gripper_wait_s=0.0, dwell_s=[0, 2.0, 0])
    seq.reset(0.0)
    t = 0.0
    seq.update(t, wps[0])
    while seq.index == 0:  # the grasp wait at waypoint 1
        t += DT
        seq.update(t, wps[0])
    t_reach = t + DT
    seq.update(t_reach, wps[1])
    assert seq.phase == Phase.DWELL and seq.index == 1
    while seq.index == 1:
        t += DT
        seq.update(t, wps[1])
    assert t - t_reach == pytest.approx(2.0, abs=1.5 * DT)


def test_contact_waypoint_is_left_after_its_dwell_without_being_reached():
    """A waypoint below the surface is never within epsilon: as a contact waypoint it is held
    for its dwell and left, and the task does not time out on it."""
    wps = [[0, 0, 0.2], [0, 0, -0.02], [0, 0, 0.2], [0, 0, 0.1]]
    seq = WaypointSequencer(wps, epsilon=0.001, timeout_s=1.0, grasp_waypoint=3,
                            release_waypoint=4, dwell_s=[0, 3.0, 0, 0],
                            contact_waypoints=[2])
    seq.reset(0.0)
    t = 0.0
    seq.update(t, wps[0])  # waypoint 1 reached: waypoint 2 is the reference from here on
    for _ in range(int(2.5 / DT)):
        t += DT
        seq.update(t, [0, 0, 0.0])  # stopped on the surface, 20 mm above waypoint 2
    assert seq.index == 1 and seq.phase == Phase.DWELL and not seq.finished
    for _ in range(int(1.0 / DT)):
        t += DT
        seq.update(t, [0, 0, 0.0])
    assert seq.index == 2 and seq.reached == 2


@pytest.mark.parametrize("override, key", [
    ("task.dwell_s=[1,2]", "task.dwell_s"),
    ("task.dwell_s=-1", "task.dwell_s"),
    ("task.contact_waypoints=[3]", "task.contact_waypoints[0]"),
    ("push.after_waypoint=9 push.force_N=[0,0,-1]", "push.after_waypoint"),
    ("push.body=arm", "push.body"),
    ("push.force_N=[0,0]", "push.force_N"),
    ("disturbance.pushes=[{force_N:[0,0,1],delay_s:-1}]", "disturbance.pushes[0].delay_s"),
])
def test_bad_compliance_keys_are_one_line_errors(override, key):
    """A mistake in a push or the dwell is a ParamError naming its key, in one line."""
    with pytest.raises(ParamError) as err:
        validate(compose(["exp=3", *override.split()]))
    assert err.value.key == key and "\n" not in str(err.value)


def test_an_unconfigured_push_does_not_constrain_a_short_task():
    """The single push is off until it has a force: a task of three waypoints is accepted
    although push.after_waypoint defaults to 4."""
    three = "task.waypoints=[[0.4,-0.15,0.25],[0.4,-0.15,0.025],[0.4,-0.15,0.2]]"
    conf = validate(compose(["exp=3", three, "task.grasp_waypoint=2",
                             "task.release_waypoint=3"]))
    assert configured_pushes(conf) == []


def test_the_default_config_pushes_nothing():
    """The paper's experiments stay as they are: no push, no dwell, no contact waypoint."""
    conf = validate(compose(["exp=3"]))
    assert configured_pushes(conf) == []
    assert conf.task.dwell_s == 0.0 and conf.task.contact_waypoints == []


# ---------------------------------------------------------------------------------------------
# The controller on a compliant surface (a test double, not a simulator of record)
# ---------------------------------------------------------------------------------------------


class SurfaceBackend(Backend):
    """An empty gripper (1 kg) whose TCP follows the commanded velocity through a 10 ms lag,
    over a surface of stiffness ``k_env`` at its fingertips (TCP z = 0.02 m: the table top
    z = 0 of the contact scenario, fingertips 20 mm below the TCP). Its wrench is a formula:
    the gripper's weight and inertia, the surface's reaction, 1 N of noise. It records what
    apply_external_force is given."""

    def __init__(self, conf, k_env: float = 1e3) -> None:
        self.conf, self.k_env = conf, k_env
        self.dt = conf.backend.control_period_s
        self.gripper_mass_kg = conf.backend.gripper_mass
        self.applied: list[tuple[float, str, list]] = []

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.p = np.array(self.conf.task.waypoints[0], dtype=float)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        return self.read()

    def read(self):
        f = self.gripper_mass_kg * (GRAVITY_BASE - self.a)
        depth = 0.02 - self.p[2]
        if depth > 0:
            f = f + np.array([0.0, 0.0, self.k_env * depth])
        w = np.concatenate([f + self.rng.normal(0.0, 1.0, 3), np.zeros(3)])
        acc = self.a - GRAVITY_BASE
        return Observation(t=self.t, tcp_pose=np.concatenate([self.p, [math.pi, 0.0, 0.0]]),
                           tcp_twist=np.concatenate([self.v, np.zeros(3)]), wrench_base=w,
                           wrench_tool=w.copy(), accel_base=acc, accel_tool=acc.copy(),
                           gripper=GripperState(0.14, False, False), q=np.zeros(6))

    def command(self, tcp_velocity, gripper=None):
        v = self.v + (np.asarray(tcp_velocity[:3]) - self.v) * self.dt / 0.01
        self.a, self.v = (v - self.v) / self.dt, v
        self.p = self.p + v * self.dt
        self.t += self.dt

    def apply_external_force(self, body, force_base):
        self.applied.append((self.t, body, list(force_base)))

    def close(self):
        pass


def contact_conf(*overrides):
    # The contact scenario up to the end of its press (waypoint 4 is the contact waypoint).
    return validate(compose(["+compliance=contact_k300_gated", "max_duration_s=7",
                             *overrides]))


@pytest.mark.parametrize("k, mode", [(300.0, "gated"), (300.0, "latched"), (2500.0, "gated"),
                                     (300.0, "off")])
def test_empty_gripper_presses_a_compliant_surface_with_the_spring(tmp_path, k, mode):
    """Sent 20 mm below a 1 kN/m surface, an empty gripper in the compliant modes (and with
    no compensation) presses with the spring K in series with the surface:
    K k_env / (K + k_env) x 0.02 m, 4.6 N at K = 300, 14.3 N at K = 2500 (within 10 %): no
    excitation force acts on an empty gripper."""
    over = ["compensation=false"] if mode == "off" else [f"estimator.mode={mode}"]
    m = run_trial(contact_conf(f"k={k}", *over), tmp_path, quiet=True,
                  backend_factory=SurfaceBackend)
    expected = k * 1e3 / (k + 1e3) * 0.02
    assert m["contact_force_steady_N"] == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("k_env", [2e4, 1e5])
def test_contact_damping_presses_a_stiff_surface_with_the_spring(tmp_path, k_env):
    """Against a stiff surface (20 and 100 kN/m) the gated arm behind the paper's 100-sample
    filter bounces: its steady force is more than twice the spring's press (measured 13.7 N
    and 27.6 N against 5.9 and 6.0 N). With the contact admittance (contact.enabled: the
    damping raised to zeta 20 while the empty gripper touches) it presses with the spring in
    series with the surface, K k_env / (K + k_env) x 0.02 m, within 10 % (measured 5.90 and
    6.14 N; at 100 kN/m, past the contact loop's limit of about 30 kN/m, as the mean of a
    0.8 mm oscillation: tests/test_stability_contact.py)."""
    expected = 300.0 * k_env / (300.0 + k_env) * 0.02

    def backend(c):
        return SurfaceBackend(c, k_env)

    m = run_trial(contact_conf(), tmp_path / "plain", quiet=True, backend_factory=backend)
    assert m["contact_force_steady_N"] > 2 * expected
    m = run_trial(contact_conf("contact.enabled=true"), tmp_path / "damped", quiet=True,
                  backend_factory=backend)
    assert m["contact_force_steady_N"] == pytest.approx(expected, rel=0.1)


def test_continuous_mode_cancels_the_contact_and_presses_harder(tmp_path):
    """The paper's continuous estimate takes the surface's reaction for a negative mass and
    F_exc cancels it, so the spring never yields: on the same surface the empty gripper
    presses more than 3 times as hard as the spring would (4.6 N)."""
    m = run_trial(contact_conf("estimator.mode=continuous"), tmp_path, quiet=True,
                  backend_factory=SurfaceBackend)
    assert m["contact_force_steady_N"] > 3 * 300.0 * 1e3 / 1.3e3 * 0.02


def test_disturbed_backend_applies_the_scheduled_force(tmp_path):
    """The wrapper hands the push's force to the backend on exactly its ticks: 7 N down on
    the payload for 0.5 s from 0.2 s after waypoint 2 became the reference (250 ticks)."""
    conf = contact_conf("push.force_N=[0,0,-7]", "push.after_waypoint=2", "push.delay_s=0.2",
                        "push.duration_s=0.5", "max_duration_s=4")
    inner = {}

    def factory(c):
        inner["b"] = SurfaceBackend(c)
        return DisturbedBackend(inner["b"], configured_pushes(c), c.task, c.backend.speed_cap,
                                c.backend.acceleration)

    m = run_trial(conf, tmp_path, quiet=True, backend_factory=factory)
    applied = inner["b"].applied
    assert len(applied) == 250 and {b for _, b, _ in applied} == {"payload"}
    assert all(f == [0.0, 0.0, -7.0] for _, _, f in applied)
    assert m["push_ticks"] == [250]
    (push,) = m["pushes"]
    assert push["t_start_s"] == pytest.approx(applied[0][0], abs=1e-9)
