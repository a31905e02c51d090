"""An admittance the arm can follow (issue 15): the tracking metrics on known signals, and
simulated trials (PyBullet DIRECT) that check the lag bound, the overshoot bound with the
inertia option, and that the paper's step reference is untouched.

The expectations are physical: with anti-windup the rule never asks for more than the arm's
speedL envelope, so the TCP stays within a few ticks of travel of ``p_a`` (2 mm is four ticks
at 0.5 m/s); with the payload's and the gripper's inertia cancelled on every axis the loop is
the critically damped M-B-K alone, whose response to a reference that stops smoothly has no
overshoot (0.5 mm bounds what the estimate's error and the contacts leave).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from admitsim.core.metrics import overshoot, task_time, time_at_cap, tracking_lag
from admitsim.core.sequencer import Phase

_cache: dict = {}


def trial(tmp_path_factory, *overrides: str) -> tuple[dict, pd.DataFrame]:
    """Run (once per session) a trial with these overrides; return metrics and time series."""
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.trial import run_trial

    key = tuple(overrides)
    if key not in _cache:
        out = tmp_path_factory.mktemp("run")
        m = run_trial(validate(compose(list(overrides))), out, quiet=True)
        _cache[key] = (m, pd.read_parquet(out / "timeseries.parquet"))
    return _cache[key]


def test_tracking_metrics_on_known_signals():
    """The tracking metrics on signals with known answers: a TCP 3 mm and 4 mm off p_a lags
    5 mm; a p_a that passes the lift height by 2 mm while the next waypoint keeps that height
    overshoots 2 mm (passing a waypoint toward a farther one on the same line is not
    overshoot); 50 ticks of 2 ms at the 0.5 m/s cap are 0.1 s; the task ends at the first DONE
    tick."""
    assert tracking_lag(np.array([[0.0, 0.0, 0.0], [0.003, 0.004, 0.0]]),
                        np.zeros((2, 3))) == pytest.approx(0.005)
    wps = [[0, 0, 0.02], [0, 0, 0.2], [0.2, 0, 0.2], [0.3, 0, 0.2]]
    pa = np.array([[0, 0, 0.02], [0, 0, 0.15], [0.05, 0, 0.202], [0.25, 0, 0.2],
                   [0.3005, 0, 0.2]])
    index = np.array([0, 1, 2, 3, 3])  # at x = 0.25 the target is already waypoint 4
    assert overshoot(pa, index, wps, [0, 0, 0.02]) == pytest.approx(0.002)
    assert overshoot(pa[3:], index[3:], wps, [0, 0, 0.02]) == pytest.approx(0.0005)
    v = np.zeros((100, 3))
    v[:50, 0] = 0.5
    assert time_at_cap(v, 0.5, 0.002) == pytest.approx(0.1)
    t = np.arange(10) * 0.002
    phase = np.array([0] * 7 + [int(Phase.DONE)] * 3)
    assert task_time(t, phase, int(Phase.DONE)) == pytest.approx(0.014)
    assert math.isnan(task_time(t, np.zeros(10), int(Phase.DONE)))


# ---- simulated trials ------------------------------------------------------------------------


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("k", [300, 1000, 2500])
@pytest.mark.parametrize("reference", ["step", "ruckig"])
def test_tracking_lag_bound_with_anti_windup(tmp_path_factory, reference, k):
    """With anti-windup, with either reference, the TCP never is more than 2 mm from p_a over
    the whole task at K = 300 to 2500 (on main: 23 mm at K = 300 and 86 mm at K = 1000 with
    the step), and the task completes."""
    m, _ = trial(tmp_path_factory, "exp=3", f"k={k}", f"task.reference={reference}",
                 "anti_windup=true")
    assert m["completed"], m["failure_reason"]
    assert m["max_tracking_lag_mm"] < 2.0


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("k", [300, 1000])
@pytest.mark.parametrize("mass", [1.5, 3.5])
def test_inertia_option_removes_the_overshoot(tmp_path_factory, mass, k):
    """With the payload's and gripper's inertia cancelled on every axis and the generated
    reference, p_a overshoots no waypoint by more than 0.5 mm, at 1.5 and 3.5 kg and K = 300
    and 1000. Without the option along x the loop has mass M + m_g + m, damping ratio
    sqrt(4 / 6.5) = 0.78 for 1.5 kg: on main the step reference overshot the shelf waypoint by
    2.8 mm (exp 3) and 5.3 mm (3.5 kg, K = 1000)."""
    m, _ = trial(tmp_path_factory, "exp=3", f"k={k}", f"payload.mass={mass}",
                 "task.reference=ruckig", "anti_windup=true", "inertia_compensation=true")
    assert m["completed"], m["failure_reason"]
    assert m["overshoot_mm"] < 0.5


@pytest.mark.sim
def _capped_step(step_m: float, m: float, b: float, k: float, cap: float, accel: float):
    """The rule's step response ``m x'' + b x' + k x = k step`` (underdamped), and a TCP that
    follows its velocity within speedL's cap and acceleration limit: the peak of the rule's
    velocity (m/s) and the largest lag of the TCP behind it (m), integrated at 0.1 ms."""
    wn, zeta = math.sqrt(k / m), b / (2.0 * math.sqrt(k * m))
    wd, h = wn * math.sqrt(1.0 - zeta * zeta), 1e-4
    t = np.arange(0.0, 2.0, h)
    v = step_m * wn / math.sqrt(1.0 - zeta * zeta) * np.exp(-zeta * wn * t) * np.sin(wd * t)
    v_tcp, lag, worst = 0.0, 0.0, 0.0
    for vi in v:
        v_tcp += min(max(min(vi, cap) - v_tcp, -accel * h), accel * h)
        lag += (vi - v_tcp) * h
        worst = max(worst, lag)
    return float(v.max()), worst


def test_paper_step_reference_overshoots_as_its_damping_ratio_says(tmp_path_factory):
    """The paper's setting is kept as it was: experiment 3 with the step reference runs into
    the 0.5 m/s cap, and p_a overshoots the 0.14 m move to the shelf by about what damping
    ratio 0.78 gives for a step, 0.14 m exp(-pi zeta / sqrt(1 - zeta^2)) = 2.6 mm (within
    20 %: the move starts while the arm still moves).

    The cap is met on the lift, the longest move (0.195 m). Along z the compensation leaves
    the rule the gripper's inertia alone (F_ext,z + F_exc,z = -m_g p''_z: see the
    controller's docstring), so the lift is the step response of M + m_g = 5 kg on K = 300
    with B = 2 sqrt(M K): its velocity peaks at 0.598 m/s (p_a' within 0.02 m/s of it), and a
    TCP held to speedL's 0.5 m/s and 5 m/s² falls 20.7 mm behind it (the lag within 15 %:
    measured 23 mm, the tracking term and the forces of the lag aside)."""
    m, df = trial(tmp_path_factory, "exp=3")
    assert m["label"] == "exp3" and m["completed"]
    zeta = math.sqrt(4.0 / (4.0 + 1.0 + 1.5))
    assert m["overshoot_mm"] == pytest.approx(
        140.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=0.2)
    v_peak, lag = _capped_step(0.22 - 0.025, 4.0 + 1.0, 2.0 * math.sqrt(4.0 * 300.0), 300.0,
                               0.5, 5.0)
    va = np.linalg.norm(df[["va_x_mps", "va_y_mps", "va_z_mps"]].to_numpy(), axis=1)
    assert va.max() == pytest.approx(v_peak, abs=0.02)
    assert m["max_tracking_lag_mm"] == pytest.approx(1e3 * lag, rel=0.15)
    assert m["time_at_speed_cap_s"] > 0.1
