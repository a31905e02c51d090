"""The paper's experiments as short simulated trials (PyBullet DIRECT, real physics).

Every number here comes from the simulation: the FT reading is PyBullet's joint reaction,
the payload hangs from the fingers through a grasp constraint. The expectations are physical
(spring sag m g / K, a recovered mass), with stated tolerances, not the paper's figures.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.frames import G
from admitsim.trial import run_trial

pytestmark = pytest.mark.sim

_cache: dict = {}


def trial(tmp_path_factory, *overrides: str) -> tuple[dict, pd.DataFrame]:
    """Run (once per session) a trial with these overrides; return metrics and time series."""
    key = tuple(overrides)
    if key not in _cache:
        out = tmp_path_factory.mktemp("run")
        m = run_trial(validate(compose(list(overrides))), out, quiet=True)
        _cache[key] = (m, pd.read_parquet(out / "timeseries.parquet"))
    return _cache[key]


@pytest.mark.parametrize("exp,k", [("4", 300.0), ("1", 1800.0)])
def test_uncompensated_sag_is_mg_over_k(tmp_path_factory, exp, k):
    """Without compensation the payload's weight stretches the virtual spring: the TCP settles
    m g / K below the lift waypoint (49.0 mm at 300 N/m, 8.2 mm at 1800 N/m), within 10 %."""
    m, _ = trial(tmp_path_factory, f"exp={exp}")
    assert m["k"] == k and m["compensation"] is False
    assert m["sag_mm"] == pytest.approx(1000 * 1.5 * G / k, rel=0.10)


@pytest.mark.parametrize("mass", [1.5, 3.0])
def test_compensation_cancels_sag_and_recovers_mass(tmp_path_factory, mass):
    """With compensation at K = 300 N/m the excitation force cancels the weight: the sag stays
    under 3.5 mm (against m g / K = 49 mm or 98 mm), and 0.5 s after the lift the estimate is
    within 3 % of the true mass."""
    m, df = trial(tmp_path_factory, "exp=3", f"payload.mass={mass}")
    assert abs(m["sag_mm"]) < 3.5
    t = df["t_s"].to_numpy()
    i = int(np.searchsorted(t, m["t_lift_s"] + 0.5))
    assert df["mass_est_kg"].iloc[i] == pytest.approx(mass, rel=0.03)
    assert m["mass_estimate_kg"] == pytest.approx(mass, rel=0.03)


def test_experiment_3_completes_and_4_fails_with_reason(tmp_path_factory):
    """Exp. 3 (K = 300, compensation) reaches all six waypoints and places the payload. Exp. 4
    (K = 300, none) sags 49 mm, more than epsilon = 3.5 mm, and never reaches the lift
    waypoint."""
    m3, df3 = trial(tmp_path_factory, "exp=3")
    assert m3["completed"] and m3["waypoints_reached"] == 6 and m3["failure_reason"] is None
    # Released on the board: the payload ends on the shelf, not in the bin.
    assert df3["contact_shelf"].iloc[-1] and not df3["object_detected"].iloc[-1]
    m4, _ = trial(tmp_path_factory, "exp=4")
    assert not m4["completed"] and m4["failure_reason"] == "waypoint_timeout:4"
    assert m4["waypoints_reached"] == 3


def test_rmse_ordering(tmp_path_factory):
    """Sag error over the critical segment: compensated (exp. 3) < stiff (exp. 1) < soft (4)."""
    r = {e: trial(tmp_path_factory, f"exp={e}")[0]["rmse_z_mm"] for e in ("1", "3", "4")}
    assert r["3"] < r["1"] < r["4"]


def test_table_contact_gives_negative_estimate(tmp_path_factory):
    """While the closed gripper holds the payload on the table, the table's reaction makes the
    continuous estimate dip below zero (the paper's Fig. 4)."""
    _, df = trial(tmp_path_factory, "exp=4")
    grasp = df[(df["waypoint"] == 3) & df["object_detected"]]
    assert grasp["mass_est_kg"].min() < 0.0


def test_same_seed_same_metrics(tmp_path_factory, tmp_path):
    """Determinism: the same seed gives identical metrics and identical time series."""
    overrides = ["exp=3", "max_duration_s=2.5"]
    a = run_trial(validate(compose(overrides)), tmp_path / "a", quiet=True)
    b = run_trial(validate(compose(overrides)), tmp_path / "b", quiet=True)
    clock = {"wall_time_s", "real_time_factor", "physics_wall_s", "loop_wall_s"}
    assert {k: v for k, v in a.items() if k not in clock} == \
           {k: v for k, v in b.items() if k not in clock}
    da = pd.read_parquet(tmp_path / "a" / "timeseries.parquet").drop(columns="tick_wall_s")
    db = pd.read_parquet(tmp_path / "b" / "timeseries.parquet").drop(columns="tick_wall_s")
    pd.testing.assert_frame_equal(da, db)
