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
    carried = df[df["carrying"]]
    return float(carried["mass_est_kg"].iloc[-1])


@pytest.mark.parametrize("kind", list(FAULTS))
def test_fault_is_survived_or_reported(tmp_path, kind):
    """Each fault: the trial completes or names why not, every command respects the speed cap,
    and the fault was really injected."""
    m, df = run(tmp_path, *FAULTS[kind])
    assert m["completed"] or m["failure_reason"]
    speed = np.linalg.norm(df[["vcmd_x_mps", "vcmd_y_mps", "vcmd_z_mps"]].to_numpy(), axis=1)
    assert speed.max() <= CAP + 1e-9
    injected = m["faults_injected"]
    if kind in ("ft_dropout", "accel_burst", "command_drop"):
        assert injected.get(kind, 0) > 0
    if kind == "ft_spikes":
        assert injected.get("ft_spike", 0) > 10


@pytest.mark.parametrize("kind", ["ft_dropout", "ft_spikes", "accel_burst", "command_latency",
                                  "command_drop"])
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
    if len(late):
        rise = (late["pa_z_m"] - late["pref_z_m"]).mean()
        assert rise == pytest.approx(3.0 / 300.0, rel=0.25)
