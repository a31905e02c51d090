"""The paper's Remark 1, evaluated for a setting, and the loop's own continuous-time form.

Remark 1 (paper Sec. 4.3): in free space the estimator is stable iff the roots of

    (M s² + B s + K) (M_u - M̂_u(s)) s + R(s) = 0                         (as printed)

have negative real parts. Evaluated here for the z axis while carrying, with

* ``M_u`` the true payload mass and ``M̂_u(s) = M_u E(s)``, ``E`` the estimate's response to
  the payload's mass in free space (:attr:`~admitsim.stability.modes.ModeModel.estimate_response`:
  the force window's moving average for ``continuous``, 1 for a latched estimate, 0 with
  compensation off);
* R(s) the identified lag plus delay (:class:`~admitsim.stability.arm.ArmModel`) after the
  command latency (the arm as the controller sees it), the delays and the moving average as
  Padé approximants, and every denominator cleared.

Two things about the printed polynomial matter when it is compared with the discrete model.
Its two terms do not have the same unit (N·kg/(m·s) against the dimensionless R), so its
roots, and its verdict, change with the units (SI here). It comes from closing the loop
through the mass's admittance ``1 / ((M_u - M̂_u) s²)`` where the loop, whose forward path
``s R / (M s² + B s + K)`` takes a force to a velocity, needs the mass's impedance
``(M_u - M̂_u) s`` (a velocity to a force). Closed that way the same diagram gives

    M s² + B s + K + (M_u - M̂_u(s)) s² R(s) = 0,

the "inertia added through R" form. :func:`continuous_loop_poles` evaluates that form for
every loop of the discrete model (same blocks, continuous time, no sampling): the tool's whole
mass as the project's force sees it, the tracking feedback, the latency as a delay. Where it
and the discrete model disagree, the sampling (the arm's tick, the finite-difference
acceleration) is the cause.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from admitsim.stability.model import Loop, LoopSetting
from admitsim.stability.modes import MODES, moving_average_s

if TYPE_CHECKING:
    import control

__all__ = ["Remark1", "continuous_loop_poles", "remark1"]

#: Padé order for the delays (the arm's, the latency, the moving averages).
PADE_ORDER = 6


@dataclass(frozen=True)
class Remark1:
    """Remark 1's polynomial for one setting.

    Attributes
    ----------
    coefficients : (n + 1,) array
        The polynomial in s, denominators cleared, highest power first (empty when
        ``M_u - M̂_u(s)`` vanishes identically).
    roots : (n,) complex array
    holds : bool
        Every root has a negative real part (vacuously true without roots).
    note : str
        How the polynomial was formed for this setting.
    """

    coefficients: np.ndarray
    roots: np.ndarray
    holds: bool
    note: str


def _num_den(sys: control.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    return (np.asarray(sys.num_array[0, 0], dtype=float),
            np.asarray(sys.den_array[0, 0], dtype=float))


def remark1(s: LoopSetting) -> Remark1:
    """Remark 1's polynomial (as printed) for setting ``s``, on the z axis while carrying."""
    import control

    m_u, axis = s.payload_mass, 2
    z_poly = np.array([s.m, s.damping(axis), s.k[axis]])
    if not s.compensation:
        e_num, e_den, what = np.array([0.0]), np.array([1.0]), "M̂_u = 0 (compensation off)"
    else:
        e = MODES[s.mode].estimate_response(s.force_window * s.dt, s.accel_window * s.dt)
        e_num, e_den = _num_den(e)
        what = f"M̂_u(s) = M_u E(s), E the {s.mode} estimate's response"
    # R is the arm as the controller sees it: the identified loop after the command latency.
    r = s.arm.continuous(PADE_ORDER)
    if s.latency_ticks:
        r = r * control.tf(*control.pade(s.latency_ticks * s.dt, PADE_ORDER))
    r_num, r_den = _num_den(r)
    residual = m_u * np.polysub(e_den, e_num)  # (M_u - M̂_u) times E's denominator
    if not np.any(np.abs(residual) > 1e-12 * max(1.0, m_u)):
        # The polynomial is R(s) = 0: a lag plus delay has no roots (the Padé zeros of its
        # delay are an artefact of the approximation, not roots of R).
        return Remark1(np.array([]), np.array([], dtype=complex), True,
                       f"{what} = M_u: the polynomial reduces to R(s) = 0, which has no roots")
    poly = np.polyadd(np.polymul(np.polymul(np.polymul(z_poly, residual), [1.0, 0.0]), r_den),
                      np.polymul(r_num, e_den))
    roots = np.roots(poly)
    latency = f", after {s.latency_ticks} ticks of latency" if s.latency_ticks else ""
    return Remark1(poly, roots, bool(np.all(roots.real < 0)),
                   f"{what}; {s.arm.describe()}{latency}; SI units")


def continuous_loop_poles(loop: Loop) -> np.ndarray:
    """Poles of the continuous-time counterpart of a discrete ``loop``: the same blocks (rule,
    tracking feedback, latency, R, the moving averages as Padé approximants, ``p'' = s v``),
    without the sampling. Sorted by decreasing real part."""
    import control

    s = loop.setting
    axis = loop.axis
    h_w = control.tf([1.0, s.tracking_gain], [s.m, s.damping(axis), s.k[axis]])
    arm = s.arm.continuous(PADE_ORDER)
    if s.latency_ticks:
        arm = arm * control.tf(*control.pade(s.latency_ticks * s.dt, PADE_ORDER))
    if s.tracking_gain > 0:
        arm = control.feedback(arm, control.tf([s.tracking_gain], [1.0, 0.0]))
    feedback = control.tf([0.0], [1.0])
    for window, weight in loop.weights:
        if weight:
            feedback = feedback + weight * moving_average_s(window * s.dt, PADE_ORDER)
    closed = control.feedback(h_w * arm, feedback * control.tf([1.0, 0.0], [1.0]), sign=1)
    poles = np.roots(np.asarray(closed.den_array[0, 0], dtype=float))
    return poles[np.argsort(-poles.real, kind="stable")]
