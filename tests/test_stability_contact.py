"""The contact loop's stability (admitsim/stability/contact.py): its polynomial against
python-control's feedback, and its verdict against trials on a test double of the surface."""

from __future__ import annotations

import control
import numpy as np
import pandas as pd
import pytest
from test_compliance_units import SurfaceBackend, contact_conf

from admitsim.stability.arm import ArmModel
from admitsim.stability.contact import (
    contact_characteristic,
    contact_margin,
    contact_setting,
    contact_stiffness_limit,
)
from admitsim.stability.model import LoopSetting, forward_path
from admitsim.trial import run_trial

#: The test double's arm: the commanded velocity through a 10 ms first-order lag.
DOUBLE_ARM = ArmModel(lag_s=0.01, source="SurfaceBackend")


def test_polynomial_is_the_feedback_of_the_blocks():
    """With a short window (poles computable directly) the polynomial's roots are the closed
    loop's poles that python-control's feedback of H and C gives, less the root at z = 1 that
    H's zero cancels."""
    s = LoopSetting(k=300.0, mode="gated", force_window=5, accel_window=5, arm=DOUBLE_ARM)
    k_env, dt, m_g = 2e4, s.dt, s.gripper_mass
    z = control.tf([1.0, 0.0], [1.0], dt)
    ma = sum(z ** -i for i in range(5)) / 5
    c = -ma * (m_g * (z - 1) / (dt * z) + k_env * dt * z / (z - 1))
    closed = control.feedback(forward_path(s, 2), c, sign=1)
    poles = np.sort_complex(closed.poles())
    ours = np.sort_complex(np.roots(contact_characteristic(s, k_env)))
    unit = np.argmin(np.abs(poles - 1.0))
    assert abs(poles[unit] - 1.0) < 1e-6
    rest = np.delete(poles, unit)
    nonzero = np.abs(ours) > 1e-6  # python-control drops the roots at the origin
    np.testing.assert_allclose(np.sort_complex(rest[np.abs(rest) > 1e-6]),
                               np.sort_complex(ours[nonzero]), atol=1e-6)


def test_stiffest_surface_grows_with_the_damping():
    """The paper's damping settles on a surface of about 1.35 kN/m at K = 300 N/m (PyBullet's
    arm: no lag); zeta 20 on 34 kN/m, 25 times more (the limit grows a little faster than
    B, 20 times more: checked within 20-30);
    a 5-sample filter with zeta 20 on more than ten times that."""
    s = LoopSetting(k=300.0, mode="gated", arm=ArmModel(gain=0.9998))
    paper = contact_stiffness_limit(s)
    damped = contact_stiffness_limit(contact_setting(s, 20.0))
    short = contact_stiffness_limit(contact_setting(s.replace(force_window=5, accel_window=5),
                                                    20.0))
    assert 1.0e3 < paper < 2.0e3
    assert 20 < damped / paper < 30
    assert short > 10 * damped


@pytest.mark.parametrize("k_env, zeta", [(1e3, 1.0), (2e4, 1.0), (2e4, 20.0), (1e5, 20.0)])
def test_prediction_matches_the_trial(tmp_path, k_env, zeta):
    """Predicted stable: the press settles (over its last 30 %, the conditioned force's spread
    under 1 N; measured 0.68 N at 1 kN/m, whose slowest mode decays in 1.6 s, and 0.37 N).
    Predicted unstable: it oscillates (a spread over 2 N: the press lifts off and lands, a
    limit cycle; measured 15.8 and 5.1 N), and its mean need not be the spring's."""
    setting = LoopSetting(k=300.0, mode="gated", arm=DOUBLE_ARM)
    if zeta > 1.0:
        setting = contact_setting(setting, zeta)
    stable = contact_margin(setting, k_env) < 1.0
    over = [] if zeta == 1.0 else ["contact.enabled=true", f"contact.damping_ratio={zeta:g}"]
    run_trial(contact_conf(*over), tmp_path, quiet=True,
              backend_factory=lambda c: SurfaceBackend(c, k_env))
    df = pd.read_parquet(tmp_path / "timeseries.parquet", columns=["waypoint", "fext_z_N"])
    press = df[df["waypoint"] == 4]
    last = press.iloc[int(0.7 * len(press)):]
    spread = float(last["fext_z_N"].std())
    if stable:
        assert spread < 1.0
    else:
        assert spread > 2.0
