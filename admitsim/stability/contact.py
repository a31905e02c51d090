"""The empty gripper pressed against a surface: the contact's loop, and the stiffest surface
against which it is stable.

The free-space loop of :mod:`admitsim.stability.model` (rule, moving average, arm) closed
once more through a surface of stiffness ``k_e`` at the TCP. One axis (z), small deviations
about a steady press, the gripper empty (its inertia ``m_g`` on the sensor, no ``F_exc``: the
``latched`` and ``gated`` modes, or compensation off), the surface always touched::

    f[k]  = -m_g p''[k] - k_e (p[k] - p_s)        the sensor: the gripper's inertia and the
                                                   surface's reaction
    u[k]  = MA_w(f)[k]                             the force filter (the force window)
    v     = H(z) u                                 forward_poly: the rule, the command and
                                                   its tracking term, the arm's R
    p''   = (1 - z^-1) / dt v,  p = dt z / (z - 1) v

so ``u = C(z) v`` with ``C = -MA_w(z) [m_g (z - 1) / (dt z) + k_e dt z / (z - 1)]``, and the
characteristic polynomial is ``den_H den_C - num_H num_C``. It has a root at z = 1 that is
not a mode of the loop: H has a zero there (a constant force gives a constant position, no
velocity) and C a pole (the position is the velocity's sum); the root is divided out.

What it neglects, besides what the free-space model does: the contact's unilaterality (an
unstable press lifts off and becomes a bounce, a limit cycle, not a growth), the surface's
damping and mass, the friction, and PyBullet's rigid table altogether (``k_e`` infinite, and
the velocity motors then push with zero or their full torque: no linear model). What it
shows: the delay of the 100-sample moving average (0.1 s) against a stiff surface acts like a
negative damping, and the stiffest stable surface grows about in proportion to the rule's
damping ``B``: about 1.35 kN/m at the paper's ``B = 2 sqrt(MK)`` (K = 300 N/m, M = 4 kg), 34
kN/m with the contact admittance's zeta 20 (:mod:`admitsim.core.contact`), 0.57 MN/m with a
5-sample filter and zeta 20. Checked against trials on a test double of the surface
(``tests/test_stability_contact.py``): 1 and 20 kN/m settle where predicted stable, 20 and
100 kN/m oscillate where predicted unstable.
"""

from __future__ import annotations

import math

import numpy as np

from admitsim.core.admittance import critical_damping
from admitsim.stability.model import LoopSetting, forward_poly, outermost_root

__all__ = ["contact_characteristic", "contact_margin", "contact_setting",
           "contact_stiffness_limit"]


def contact_setting(setting: LoopSetting, damping_ratio: float, axis: int = 2) -> LoopSetting:
    """The setting with the contact admittance's damping: ``B_c = 2 zeta_c sqrt(M K)``, never
    below the rule's own ``B`` (as :class:`admitsim.controller.MassAdaptiveController` builds
    it)."""
    b_c = critical_damping(setting.m, setting.k[axis], damping_ratio)
    return setting.replace(b=max(setting.damping(axis), b_c))


def contact_characteristic(setting: LoopSetting, k_env: float, axis: int = 2,
                           gripper_mass: float | None = None) -> np.ndarray:
    """The contact loop's characteristic polynomial, highest power first, the spurious root
    at z = 1 divided out (module docstring).

    Parameters
    ----------
    setting : LoopSetting
    k_env : float
        The surface's stiffness, N/m (> 0).
    axis : int
        The axis pressed (its K and B).
    gripper_mass : float, optional
        ``m_g``, kg (default: the setting's).
    """
    if not k_env > 0:
        raise ValueError(f"k_env must be > 0, got {k_env}")
    dt, w = setting.dt, int(setting.force_window)
    m_g = setting.gripper_mass if gripper_mass is None else float(gripper_mass)
    num_h, den_h = forward_poly(setting, axis)
    # MA_w(z) = (z^(w-1) + ... + 1) / (w z^(w-1)); the bracket over one denominator:
    # [m_g (z - 1)^2 + k_e dt^2 z^2] / (dt z (z - 1)).
    ma_num = np.full(w, 1.0 / w)
    ma_den = np.zeros(w)
    ma_den[0] = 1.0
    inner_num = np.polyadd(m_g * np.array([1.0, -2.0, 1.0]), k_env * dt * dt * np.array([1.0, 0.0, 0.0]))
    inner_den = dt * np.array([1.0, -1.0, 0.0])
    num_c = -np.polymul(ma_num, inner_num)
    den_c = np.polymul(ma_den, inner_den)
    char = np.polysub(np.polymul(den_h, den_c), np.polymul(num_h, num_c))
    quotient, rest = np.polydiv(char, [1.0, -1.0])
    if np.max(np.abs(rest)) > 1e-9 * np.max(np.abs(char)):
        raise ArithmeticError("the contact loop's polynomial has no root at z = 1 to divide out")
    return quotient


def contact_margin(setting: LoopSetting, k_env: float, axis: int = 2) -> float:
    """The largest pole magnitude of the contact loop (< 1: the press settles)."""
    return abs(outermost_root(contact_characteristic(setting, k_env, axis)))


def contact_stiffness_limit(setting: LoopSetting, axis: int = 2, lo: float = 1.0,
                            hi: float = 1e9, rel: float = 0.01) -> float:
    """The stiffest surface, N/m, against which the press is predicted stable: bisection on
    ``log k_e`` between ``lo`` and ``hi`` to a relative bracket ``rel`` (the lower end is
    returned; ``hi`` when even ``hi`` is stable, 0 when ``lo`` is not)."""
    if contact_margin(setting, hi, axis) < 1.0:
        return hi
    if contact_margin(setting, lo, axis) >= 1.0:
        return 0.0
    while hi / lo > 1.0 + rel:
        mid = math.sqrt(lo * hi)
        if contact_margin(setting, mid, axis) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo
