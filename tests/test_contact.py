"""The contact admittance's pure parts (admitsim/core/contact.py): the empty gripper's contact
test, the rule's switch of damping and the run's label. Milliseconds, but for one composition."""

from __future__ import annotations

import numpy as np
import pytest

from admitsim.core.admittance import AdmittanceParams, AdmittanceRule
from admitsim.core.contact import ContactDetector
from admitsim.frames import G

DT = 0.002
M_G = 1.0


def at_rest(extra_z: float = 0.0, accel_z: float = 0.0):
    """The conditioned force and specific force of the empty gripper (1 kg) accelerating
    upward at ``accel_z``, with ``extra_z`` N more pushing it up."""
    sf = [0.0, 0.0, G + accel_z]
    return [0.0, 0.0, -M_G * (G + accel_z) + extra_z], sf


def test_gripper_weight_and_inertia_are_no_contact():
    """Free space: the gripper's own weight and a 5 m/s² acceleration (5 N of inertia) leave
    the residual at zero."""
    d = ContactDetector(2.0, 10, M_G)
    for a in (0.0, 5.0, -5.0):
        assert d.update(*at_rest(accel_z=a), fresh=True, watch=True) is False


def test_contact_starts_beyond_the_band_and_ends_after_the_release():
    """2.5 N the gripper's load does not explain is a contact at once; 1.5 N is not; the
    contact ends on the 10th fresh tick back inside the band, stale ticks do not count."""
    d = ContactDetector(2.0, 10, M_G)
    assert d.update(*at_rest(1.5), fresh=True, watch=True) is False
    assert d.update(*at_rest(2.5), fresh=True, watch=True) is True
    for _ in range(9):
        assert d.update(*at_rest(), fresh=True, watch=True) is True
        assert d.update(*at_rest(), fresh=False, watch=True) is True
    assert d.update(*at_rest(), fresh=True, watch=True) is False


def test_a_carried_payload_is_not_watched():
    """While the gripper carries (watch False) nothing is a contact, and a contact on when the
    carrying begins ends at once."""
    d = ContactDetector(2.0, 10, M_G)
    assert d.update(*at_rest(20.0), fresh=True, watch=True) is True
    assert d.update(*at_rest(20.0), fresh=True, watch=False) is False
    assert d.contact is False


def simulate(rule, force, n):
    out = []
    for _ in range(n):
        out.append(list(rule.step(DT, force, [0.0, 0.0, 0.0])))
    return np.array(out)


def test_switching_damping_keeps_the_state_and_the_exact_step():
    """After a switch the rule steps exactly as a fresh rule with the new parameters started
    from the same state, and switching back gives the first parameters' step again (the
    cached discretisation is the one a fresh rule computes)."""
    nominal = AdmittanceParams.uniform(m=4.0, k=300.0)
    damped = AdmittanceParams.uniform(m=4.0, k=300.0, damping_ratio=20.0)
    f = [0.0, 0.0, 6.0]
    rule = AdmittanceRule(nominal)
    rule.prepare(damped, DT)  # discretised ahead, as the controller does
    rule.reset(np.zeros(3))
    simulate(rule, f, 100)
    state = (list(rule.state.p_a), list(rule.state.v_a))
    rule.set_params(damped)
    v_switched = simulate(rule, f, 50)
    fresh = AdmittanceRule(damped)
    fresh.reset(state[0], state[1])
    np.testing.assert_allclose(v_switched, simulate(fresh, f, 50), rtol=0, atol=1e-15)
    rule.set_params(nominal)
    state = (list(rule.state.p_a), list(rule.state.v_a))
    back = simulate(rule, f, 50)
    fresh = AdmittanceRule(nominal)
    fresh.reset(state[0], state[1])
    np.testing.assert_allclose(back, simulate(fresh, f, 50), rtol=0, atol=1e-15)


def test_damping_leaves_the_static_press_k_d():
    """The contact damping changes how fast the rule yields, not where it settles: a 6 N force
    at K = 300 N/m settles at 20 mm (F / K) with zeta 1 and zeta 20."""
    for zeta in (1.0, 20.0):
        rule = AdmittanceRule(AdmittanceParams.uniform(m=4.0, k=300.0, damping_ratio=zeta))
        rule.reset(np.zeros(3))
        simulate(rule, [0.0, 0.0, 6.0], 100_000)
        assert rule.state.p_a[2] == pytest.approx(0.02, rel=1e-6)


def test_contact_admittance_is_past_the_paper():
    """A paper experiment with the contact admittance on is not that experiment any more: its
    label says so, and the paper's tables do not count it."""
    from admitsim.cli import compose
    from admitsim.config import validate
    from admitsim.summary import run_label

    assert run_label(validate(compose(["exp=3"]))) == "exp3"
    label = run_label(validate(compose(["exp=3", "contact.enabled=true"])))
    assert label != "exp3" and "contact-damped" in label
