"""Compliance in simulation: pushes on the payload during the hold after the lift, the empty
gripper pressed into the table, and the gated estimator's mass error (short PyBullet trials).

Each push trial is experiment 3's task (K = 300 N/m, 1.5 kg) holding waypoint 4 for 5 s once
reached (8 s for two pushes), pushed 3.5 s after the lift (after the sag window) and stopped
soon after the push: 7.5-9.5 s of simulated time.

The gripper events (the paper's task, about 4 s each): PyBullet's grasp constraint takes nearly
all of the payload's weight the moment it forms, while the payload still stands on the bin
floor. An arm compliant along z meets that load with a move into the support, and the
admittance behind a 100-sample force filter presses the rigid support in a limit cycle: before
the gated mode was made rigid along z at the gripper events, its wrist read up to 124 N there
(the RTDE force cap, 50 N, stopped every run), and the arm dipped 13.5 mm toward the shelf board
at the release. The grasp bound is the payload's weight plus the sensor's noise (1 N per axis and
sample: 5 N is a 5 sigma excursion of the vertical reading over the ~75 ticks the fingers hold
the payload before the lift).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.core.sequencer import Phase
from admitsim.frames import G
from admitsim.trial import run_trial

pytestmark = pytest.mark.sim

K = 300.0
HOLD = "task.dwell_s=[0,0,0,5,0,0]"


def push_trial(tmp_path, pushes: str, *overrides, stop_s: float = 7.5, hold: str = HOLD):
    conf = validate(compose(["exp=3", hold, f"disturbance.pushes={pushes}",
                             f"max_duration_s={stop_s}", *overrides]))
    return run_trial(conf, tmp_path, quiet=True)


DOWN = "[{force_N:[0,0,-10],after_waypoint:4,delay_s:3.5,duration_s:1.5}]"


@pytest.mark.parametrize("over", [["estimator.mode=gated"], ["estimator.mode=latched"],
                                  ["compensation=false"]],
                         ids=["gated", "latched", "no_compensation"])
def test_push_moves_the_arm_by_f_over_k(tmp_path, over):
    """A 10 N push down on the payload's centre of mass moves the TCP by F / K = 33.3 mm
    (within 10 %) where the vertical axis is compliant: the gated and latched estimates hold
    through the push (within 2 % of the true 1.5 kg), and no compensation feels it as a
    plain force."""
    m = push_trial(tmp_path, DOWN, *over)
    (push,) = m["pushes"]
    assert push["displacement_mm"][2] == pytest.approx(-1000 * 10.0 / K, rel=0.1)
    assert push["stiffness_N_per_m"] == pytest.approx(K, rel=0.1)
    if over != ["compensation=false"]:
        assert push["mass_estimate_kg"] == pytest.approx(1.5, rel=0.02)  # not taken as mass


def test_continuous_is_rigid_along_z_and_compliant_in_x(tmp_path):
    """The paper's continuous estimate absorbs a vertical push as "mass" (F_ext,z + F_exc,z
    = -m_g p''_z): the arm shows more than 20 K along z, and the estimate rises by about
    F / g = 1 kg; a push along x meets the spring: 33.3 mm within 10 %."""
    both = ("[{force_N:[0,0,-10],after_waypoint:4,delay_s:3.5,duration_s:1.5},"
            "{force_N:[10,0,0],after_waypoint:4,delay_s:5.5,duration_s:1.5}]")
    m = push_trial(tmp_path, both, "estimator.mode=continuous", stop_s=9.5,
                   hold="task.dwell_s=[0,0,0,8,0,0]")
    z, x = m["pushes"]
    assert z["stiffness_N_per_m"] > 20 * K
    assert z["mass_estimate_kg"] == pytest.approx(1.5 + 10.0 / 9.81, rel=0.05)
    assert x["displacement_mm"][0] == pytest.approx(1000 * 10.0 / K, rel=0.1)


def test_contact_scenario_gated_leaves_the_empty_gripper_uncompensated(tmp_path):
    """Sent 20 mm below the table top with an empty gripper, the gated mode forms no
    excitation force at all (its estimate is zero until the payload is carried), and the
    gripper really pressed the table: its peak force is at least K x 0.02 m = 6 N.
    (PyBullet's rigid table and stiff velocity-controlled arm make the press bounce, so the
    steady force is not K x 0.02 m here: docs/compliance.md; the spring's press is tested
    against a compliant surface in test_compliance_units.py.)"""
    conf = validate(compose(["+compliance=contact_k300_gated", "max_duration_s=7"]))
    m = run_trial(conf, tmp_path, quiet=True)
    df = pd.read_parquet(tmp_path / "timeseries.parquet", columns=["waypoint", "f_exc_z_N"])
    assert np.all(df["f_exc_z_N"][df["waypoint"] <= 5] == 0.0)
    assert m["contact_force_peak_N"] >= K * 0.02


@pytest.mark.parametrize("engine, rel", [("pybullet", 0.2), ("mujoco", 0.1)])
def test_contact_damping_presses_the_table_with_k_d(tmp_path, engine, rel):
    """With the contact admittance (the damping raised while the empty gripper touches) the
    gated arm sent 20 mm below the table top settles on a press of K x 0.02 m = 6 N: within
    10 % on MuJoCo's soft contact (5.94 N measured), within the issue's 20 % on PyBullet's
    rigid table, where the velocity motors' full-torque pushes keep a small ripple
    (5.24-5.88 N over five seeds). Without it the same press bounces (28.5 and 9.9 N)."""
    if engine == "mujoco":
        pytest.importorskip("mujoco")
    conf = validate(compose(["+compliance=contact_k300_gated_damped", f"backend={engine}",
                             "max_duration_s=7"]))
    m = run_trial(conf, tmp_path, quiet=True)
    assert m["contact_force_steady_N"] == pytest.approx(K * 0.02, rel=rel)
    df = pd.read_parquet(tmp_path / "timeseries.parquet",
                         columns=["waypoint", "contact_admittance"])
    assert df["contact_admittance"][df["waypoint"] == 4].mean() > 0.9  # damped while pressing
    assert not df["contact_admittance"][df["waypoint"] <= 2].any()  # not in free space


@pytest.mark.parametrize("mass, k", [(0.3, 300.0), (4.0, 2500.0)])
def test_gated_mass_error_within_two_percent(tmp_path, mass, k):
    """Over the paper's task the gated estimate recovers 0.3 kg at K = 300 N/m and 4 kg at
    K = 2500 N/m within 2 % (seed 0), and the sag stays under 1 mm."""
    conf = validate(compose(["exp=3", f"k={k}", f"payload.mass={mass}",
                             "estimator.mode=gated"]))
    m = run_trial(conf, tmp_path, quiet=True)
    assert m["completed"], m["failure_reason"]
    assert m["mass_estimate_kg"] == pytest.approx(mass, rel=0.02)
    assert abs(m["sag_mm"]) < 1.0


NOISE_MARGIN_N = 5.0
COLUMNS = ["phase", "waypoint", "object_detected", "tcp_z_m", "f_x_N", "f_y_N", "f_z_N",
           "fext_x_N", "fext_y_N", "fext_z_N"]


@pytest.mark.parametrize("mass", [1.5, 4.0])
def test_gated_grasp_and_release_do_not_press_the_support(tmp_path, mass):
    """Over the paper's task at K = 300 N/m (seed 0), with the gated estimator:

    * from the fingers' hold on the payload to the lift, the wrist reads at most the
      payload's weight plus the noise along z (the raw reading less the gripper's weight: a
      press is vertical; the pads' impact as they close, one or two ticks along the closing
      direction y, is not a press), the filtered F_ext stays within the weight plus 1 N and
      never pushes the arm up by more than 1 N, and the TCP holds its height within 0.5 mm;
    * through the release the TCP does not dip by more than 1 mm;
    * the trial completes, the estimate recovers the mass within 2 % and the sag is under
      1 mm (the fit still takes over after the lift)."""
    conf = validate(compose(["exp=3", "estimator.mode=gated", f"payload.mass={mass}"]))
    m = run_trial(conf, tmp_path, quiet=True)
    assert m["completed"], m["failure_reason"]
    assert m["mass_estimate_kg"] == pytest.approx(mass, rel=0.02)
    assert abs(m["sag_mm"]) < 1.0

    df = pd.read_parquet(tmp_path / "timeseries.parquet", columns=COLUMNS)
    weight = mass * G
    m_g = m["backend"]["gripper_model_mass_kg"]  # the simulated reading includes the gripper
    grasp = np.flatnonzero(df["phase"] == Phase.GRASP)
    lift = np.flatnonzero(df["waypoint"] == conf.task.grasp_waypoint + 1)[0]
    held = grasp[df["object_detected"].to_numpy()[grasp]]
    assert len(held) > 20 and held[-1] == lift - 1  # the fingers held it before the lift
    h = df.iloc[held[0]:lift]
    assert np.abs(h.f_z_N + m_g * G).max() < weight + NOISE_MARGIN_N
    g = df.iloc[grasp[0]:lift]
    fext = np.linalg.norm(np.c_[g.fext_x_N, g.fext_y_N, g.fext_z_N], axis=1)
    assert fext.max() < weight + 1.0
    assert g.fext_z_N.max() < 1.0  # the support never pushes the arm up: no press
    z = h.tcp_z_m.to_numpy()
    assert np.ptp(z) < 0.5e-3

    z = df["tcp_z_m"].to_numpy()[df["phase"] == Phase.RELEASE]
    dip_mm = 1000.0 * float(z[0] - z.min())
    assert dip_mm < 1.0
