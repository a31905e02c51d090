"""Injected faults in simulation: the trial completes or fails with a stated reason, the
latched estimate holds within 5 %, and no command exceeds the speed cap."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.trial import run_trial

pytestmark = pytest.mark.sim

MASS = 1.5
CAP = 0.5  # m/s, backend.speed_cap default

# The lift begins about 1.74 s into experiment 3; the latch window is 0.3-0.5 s after it.
FAULTS = {
    "ft_dropout": ["faults.ft_dropout_ticks=100", "faults.ft_dropout_start_s=1.9"],
    "ft_spikes": ["faults.ft_spike_rate_hz=25", "faults.ft_spike_N=200"],
    "ft_bias_step": ["faults.ft_bias_step_N=[0,0,3]", "faults.ft_bias_step_start_s=2.6"],
    "ft_drift": ["faults.ft_drift_N_per_s=[0.2,0,0.2]"],
    "accel_burst": ["faults.accel_burst_start_s=1.9", "faults.accel_burst_duration_s=0.5"],
    "command_latency": ["faults.command_latency_ticks=5"],
    "command_drop": ["faults.command_drop_rate=0.2"],
}


def run(tmp_path, *overrides):
    m = run_trial(validate(compose(["exp=3", "estimator.mode=latched", *overrides])), tmp_path,
                  quiet=True)
    return m, pd.read_parquet(tmp_path / "timeseries.parquet")


def latched_value(df: pd.DataFrame) -> float:
    """The estimate in force at the last carried tick; it must be a latched one."""
    carried = df[df["carrying"]]
    assert bool(carried["mass_latched"].iloc[-1]), "the estimate never latched"
    return float(carried["mass_est_kg"].iloc[-1])


# What each fault does to a latched-mode experiment 3 (the README's fault table): every one is
# survived but the bias step, which the arm yields to as to a push (3 N / K = 10 mm up), so that
# waypoint 5 is never reached within epsilon.
EXPECTED_FAILURE = {kind: None for kind in FAULTS} | {"ft_bias_step": "waypoint_timeout:5"}
# The tick counts that show the fault was really applied (counted by the fault wrapper).
INJECTED = {"ft_dropout": 100, "ft_spikes": 10, "ft_bias_step": 100, "ft_drift": 1000,
            "accel_burst": 250, "command_latency": 1000, "command_drop": 100}
INJECTED_KEY = {"ft_spikes": "ft_spike"}
DT = 0.002


@pytest.mark.parametrize("kind", list(FAULTS))
def test_fault_is_survived_or_reported(tmp_path, kind):
    """Each fault was really injected, the trial ends as the fault table says, and the arm's
    measured TCP speed never exceeds the speed cap (5 % allowed for the joint velocity loop's
    overshoot: speedL limits the command, physics moves the arm)."""
    m, df = run(tmp_path, *FAULTS[kind])
    assert m["failure_reason"] == EXPECTED_FAILURE[kind], m["failure_reason"]
    assert m["completed"] == (EXPECTED_FAILURE[kind] is None)
    assert m["faults_injected"].get(INJECTED_KEY.get(kind, kind), 0) >= INJECTED[kind]
    cmd = np.linalg.norm(df[["vcmd_x_mps", "vcmd_y_mps", "vcmd_z_mps"]].to_numpy(), axis=1)
    assert cmd.max() <= CAP + 1e-9
    tcp = df[["tcp_x_m", "tcp_y_m", "tcp_z_m"]].to_numpy()
    moved = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / DT
    assert moved.max() <= 1.05 * CAP, f"TCP moved at {moved.max():.3f} m/s"


@pytest.mark.parametrize("kind", ["ft_dropout", "ft_spikes", "ft_drift", "accel_burst",
                                  "command_latency", "command_drop"])
def test_latched_estimate_holds_within_5_percent(tmp_path, kind):
    """Spikes are gated out, stale samples skipped, noise bursts averaged: the latched estimate
    stays within 5 % of the true 1.5 kg and the task still completes."""
    m, df = run(tmp_path, *FAULTS[kind])
    assert latched_value(df) == pytest.approx(MASS, rel=0.05)
    assert m["completed"], m["failure_reason"]


def test_bias_step_after_latch_is_felt_as_force(tmp_path):
    """A +3 N bias step after the latch cannot be told from a push: the latched estimate keeps
    the true mass, and the admittance yields 3 N / 300 N/m = 10 mm upward."""
    m, df = run(tmp_path, *FAULTS["ft_bias_step"])
    assert latched_value(df) == pytest.approx(MASS, rel=0.05)
    late = df[(df["t_s"] > 3.4) & df["carrying"]]
    assert len(late) > 500, "the arm carries the payload after the step"
    rise = (late["pa_z_m"] - late["pref_z_m"]).mean()
    assert rise == pytest.approx(3.0 / 300.0, rel=0.25)
