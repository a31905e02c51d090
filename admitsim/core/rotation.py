"""Rotational admittance and torque compensation (issue 17, parts 2 and 4).

Orientation convention (base frame, quaternions ``(w, x, y, z)``, rotation vectors UR style).
The admittance orientation ``q_a`` is stated by its error against the reference ``q_ref``::

    theta = log(R_a R_ref^T)        (rotation vector, base frame: q_a = exp(theta) q_ref)

i.e. ``theta`` is the rotation that takes the reference onto ``q_a``, as
``admitsim.frames.orientation_error(q_a, q_ref)`` computes it, and ``omega_a`` is ``q_a``'s
angular velocity in the base frame. The rule is the translational one on this error, per axis,

    M_r theta'' + B_r theta' + K_r theta = tau_ext + tau_exc

with ``theta' = omega_a - omega_ref``. That kinematic relation is exact for a rotation about a
fixed axis and holds to first order in ``|theta|`` otherwise (the error's log map has a
``theta x / 2`` cross term, perpendicular to ``theta``); at rest it is exact, so a constant
torque settles at exactly ``theta = tau / K_r``. The torques are those the tool side exerts on
the robot (:mod:`admitsim.backends.base`), about the TCP: a payload at ``+x`` of the TCP whose
weight pulls down exerts ``tau_y = + m g r_x`` and turns ``q_a`` about ``+y``, which carries
``+x`` downward, so the admittance droops the way the weight pulls, as ``p_a`` sags under
``f_z = -m g``.

Discretisation: the translational :class:`~admitsim.core.admittance.AdmittanceRule` itself
(exact zero-order hold per axis, optional anti-windup) with ``theta`` as its position and
``omega_a`` as its velocity. Each step restates ``theta`` from ``q_a`` against the reference
(the rule's position is overwritten, its velocity kept), advances the rule, and makes
``q_a = exp(theta_new) q_ref``. A reference that jumps (the start orientation, or a new
``rot0`` step) is a static reference as the paper's waypoints are (``omega_ref`` None: the
error jumps, ``q_a`` is continuous); a reference that moves within the arm's angular limits
comes with ``omega_ref`` and is the rule's moving reference (its motion is not in the error's
dynamics).

Command: ``omega_cmd = omega_a + k_rt log(R_a R_tcp^T)``, its norm capped at
``rot.angular_speed_cap``; the analogue of the translational ``v_cmd``.

Torque compensation. The payload, its centre of mass at ``r`` (tool frame) from the TCP,
exerts ``f = -m (p'' - g)`` and ``tau = r x f`` on the robot (``r`` and ``f`` in the base
frame). The excitation torque cancels it as ``F_exc`` cancels the weight (Eq. 11)::

    tau_exc = m_hat (r_hat_base x (p'' - g)) = r_hat_base x (m_hat (p'' - g))

the moment about the TCP of the payload's excitation force on every axis (the sign of
DESIGN.md's ``tau_exc = -r x m (p'' - g)`` is the other convention's: in this project's,
``-r x m (p'' - g)`` *is* the payload's torque, and adding it would double the droop).
``m_hat`` is the mass estimator's ``m_u`` (held in ``latched`` and ``gated`` modes), ``r_hat``
the :class:`~admitsim.core.com_estimator.ComEstimator`'s fit, held as :class:`HeldCom`
describes; with no estimate yet ``tau_exc = 0``.

The gripper's own torque. With its centre of mass at ``c_g`` (tool frame, from the TCP) a
still gripper of mass ``m_g`` exerts ``c_g,base x m_g g`` about the TCP
(:func:`gripper_torque_base`): the torque counterpart of
:func:`admitsim.frames.gripper_weight_base`, removed from every raw sample in the controller
(it turns with the wrist, so it is removed before the moving average, at each sample's own
orientation).

Plain floats throughout: the controller calls these every tick.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from admitsim.core.admittance import (
    AdmittanceParams,
    AdmittanceRule,
    MotionLimits,
    critical_damping,
)
from admitsim.core.com_estimator import ComEstimate, ComEstimator
from admitsim.core.filters import MovingAverage
from admitsim.frames import (
    G,
    orientation_error,
    quat_mul,
    quat_rotate,
    quat_rotate_inv,
    quat_unit,
    rotvec_to_quat,
)
from admitsim.params import ParamError, check_value, flag, info_of, param

__all__ = ["COM_SOURCES", "ROT_MODES", "HeldCom", "RotConf", "RotationalAdmittance",
           "TorqueFilter", "excitation_torque", "gripper_torque_base", "rot_admittance_params"]

#: ``rot.mode``: the paper's proportional hold, or the rotational admittance.
ROT_MODES = ("hold", "admittance")
#: ``rot.com_source``: where ``r_hat`` of the torque compensation comes from.
COM_SOURCES = ("estimate", "none")


@dataclass
class RotConf:
    """The orientation's control (``rot.*``): the paper's hold, or a rotational admittance
    with torque compensation (module docstring)."""

    mode: str = param("hold", choices=ROT_MODES,
                      help="hold (the paper's proportional hold with orientation_gain) or "
                      "admittance (M_r, B_r, K_r on the orientation error)")
    m: Any = param(0.2, unit="kg·m²", gt=0.0, le=100.0,
                   help="rotational virtual inertia M_r: one number, or [mx, my, mz]")
    k: Any = param(20.0, unit="N·m/rad", gt=0.0, le=1e4,
                   help="rotational stiffness K_r: one number, or [kx, ky, kz] (1.5 kg at "
                   "0.1 m droops 4.2 deg at 20)")
    b: Any = param(None, unit="N·m·s/rad", gt=0.0, le=1e4,
                   help="rotational damping B_r (one number or three); null: "
                   "2 damping_ratio sqrt(M_r K_r)")
    damping_ratio: float = param(1.0, gt=0.0, le=10.0, help="B_r = 2 zeta sqrt(M_r K_r)")
    tracking_gain: float = param(10.0, unit="1/s", ge=0.0, le=100.0,
                                 help="admittance: pulls the TCP's orientation onto q_a")
    angular_speed_cap: float = param(1.0, unit="rad/s", ge=1e-3, le=3.2,
                                     help="admittance: cap on the commanded angular speed; "
                                     "both modes: a faster rot0 change is a step")
    torque_compensation: Any = flag(False, help="admittance: tau_exc cancels the payload's "
                                    "gravity torque (estimated m and centre of mass)")
    com_source: str = param("estimate", choices=COM_SOURCES,
                            help="admittance: estimate the payload's centre of mass while "
                            "carrying (ComEstimator), or none")
    com_contact_residual_Nm: float = param(
        0.2, unit="N·m", gt=0.0, le=100.0,
        help="a torque the centre-of-mass fit does not explain beyond this is a contact: the "
        "estimate is held (a twist meets K_r alone)")

    def per_axis(self, name: str) -> list[float] | None:
        """``m``, ``k`` or ``b`` as three floats (one number applies to every axis; None for a
        ``b`` not given)."""
        v = getattr(self, name)
        if v is None:
            return None
        return [float(x) for x in v] if isinstance(v, (list, tuple)) else [float(v)] * 3

    def check(self) -> None:
        """Per-axis values and the rules that involve several keys (after the bounds)."""
        for name in ("m", "k", "b"):
            v = getattr(self, name)
            info = info_of(next(f for f in fields(RotConf) if f.name == name))
            if v is None:
                if name != "b":
                    raise ParamError(f"rot.{name}", None, "a value is required")
            elif isinstance(v, (list, tuple)):
                if len(v) != 3:
                    raise ParamError(f"rot.{name}", list(v), "expected one number or a list of 3")
                for i, x in enumerate(v):
                    check_value(f"rot.{name}[{i}]", x, float, info)
            else:
                check_value(f"rot.{name}", v, float, info)
        if self.torque_compensation and self.mode != "admittance":
            raise ParamError("rot.torque_compensation", True,
                             "needs rot.mode=admittance: the proportional hold has no torque "
                             "input to compensate")
        if self.torque_compensation and self.com_source == "none":
            raise ParamError("rot.torque_compensation", True,
                             "needs rot.com_source=estimate: with none there is no centre of "
                             "mass to compensate with")


def rot_admittance_params(conf: RotConf) -> AdmittanceParams:
    """The rule's diagonal M_r (kg·m²), B_r (N·m·s/rad), K_r (N·m/rad) of a :class:`RotConf`,
    ``B_r`` critically damped (``damping_ratio``) where not given."""
    m, k, b = conf.per_axis("m"), conf.per_axis("k"), conf.per_axis("b")
    if b is None:
        b = [critical_damping(mi, ki, conf.damping_ratio) for mi, ki in zip(m, k)]
    return AdmittanceParams(m=np.array(m), b=np.array(b), k=np.array(k))


# ---------------------------------------------------------------------------------------------
# Torques
# ---------------------------------------------------------------------------------------------


def gripper_torque_base(gripper_mass_kg: float, com_tcp_tool, q_tcp) -> tuple[float, float, float]:
    """Torque ``(3,)`` N·m about the TCP that a still gripper exerts on the robot, base frame:
    ``(R c_g) x m_g g`` with ``c_g`` its centre of mass from the TCP in the tool frame (m) and
    ``q_tcp`` the TCP's orientation (the torque counterpart of
    :func:`admitsim.frames.gripper_weight_base`). Zero with the centre of mass on the vertical
    through the TCP (the task's tool-down pose)."""
    cx, cy, _ = quat_rotate(q_tcp, *com_tcp_tool)
    w = -gripper_mass_kg * G  # the weight, base z
    return cy * w, -cx * w, 0.0


def excitation_torque(mass_kg: float, r_base, specific_force) -> tuple[float, float, float]:
    """``tau_exc = m_hat (r_hat x (p'' - g))``, N·m, base frame: cancels the payload's torque
    ``r x (-m (p'' - g))`` about the TCP (module docstring for the sign).

    Parameters
    ----------
    mass_kg : float
        Payload estimate ``m_u``, kg.
    r_base : (3,) sequence of float
        Its centre of mass from the TCP, base frame, m.
    specific_force : (3,) sequence of float
        Conditioned ``p'' - g``, base frame, m/s².
    """
    rx, ry, rz = r_base
    ax, ay, az = specific_force
    return (mass_kg * (ry * az - rz * ay), mass_kg * (rz * ax - rx * az),
            mass_kg * (rx * ay - ry * ax))


class TorqueFilter:
    """The torque's conditioning, matched to the force's
    (:class:`~admitsim.core.filters.ForceConditioner`): the same moving-average window, fed on
    the ticks the conditioner takes a fresh sample, and held at the last good sample on the
    ticks its force gate rejects one (an FT spike is one event on all six axes). Its output is
    :attr:`value` (a list of 3, base frame, N·m)."""

    def __init__(self, window: int) -> None:
        self._avg = MovingAverage(window, 3)
        self.reset()

    def reset(self) -> None:
        self._avg.reset()
        self.value = self._avg.value
        self._last = (0.0, 0.0, 0.0)
        self._rejected = 0

    def update(self, torque, fresh: bool, gate_rejected: int) -> list:
        """One tick: ``torque`` (3 floats, N·m), whether the conditioner took a fresh sample,
        and its force gate's count of rejected samples so far."""
        if fresh:
            if gate_rejected != self._rejected:
                self._rejected = gate_rejected
                torque = self._last
            else:
                self._last = torque
            self._avg.update(torque)
        return self.value


# ---------------------------------------------------------------------------------------------
# The rule
# ---------------------------------------------------------------------------------------------


class RotationalAdmittance:
    """The rotational admittance (module docstring): the translational rule on ``theta``.

    Parameters
    ----------
    params : AdmittanceParams
        Diagonal M_r (kg·m²), B_r (N·m·s/rad), K_r (N·m/rad) per base axis.
    limits : MotionLimits, optional
        Anti-windup on ``omega_a``: angular speed (rad/s) and acceleration (rad/s²).

    Attributes
    ----------
    q_a : tuple of 4 float
        Admittance orientation, base frame, ``(w, x, y, z)``.
    theta : list of 3 float
        Its error ``log(R_a R_ref^T)`` after the last step, rad (the rule's own list).
    omega_a : list of 3 float
        Its angular velocity, base frame, rad/s (the rule's own list).
    """

    def __init__(self, params: AdmittanceParams, limits: MotionLimits | None = None) -> None:
        self.rule = AdmittanceRule(params, limits)
        self.q_a = (1.0, 0.0, 0.0, 0.0)

    def reset(self, q_a, q_ref=None) -> None:
        """Start at rest at ``q_a`` against the reference ``q_ref`` (default ``q_a``)."""
        self.q_a = quat_unit(q_a)
        theta = orientation_error(self.q_a, self.q_a if q_ref is None else quat_unit(q_ref))
        self.rule.reset(theta, p0=(0.0, 0.0, 0.0))

    @property
    def theta(self) -> list:
        return self.rule.state.p_a

    @property
    def omega_a(self) -> list:
        return self.rule.state.v_a

    def step(self, dt: float, torque, q_ref, tau_exc=None, omega_ref=None,
             q_ref_prev=None) -> list:
        """Advance by ``dt`` and return ``omega_a`` (rad/s, base frame; the rule's own list).

        Parameters
        ----------
        dt : float
            Control period, s.
        torque : (3,) sequence of float
            External torque on the robot about the TCP, base frame, N·m (gripper removed).
        q_ref : (4,) sequence of float
            Reference orientation at the step's end, ``(w, x, y, z)``.
        tau_exc : (3,) sequence of float, optional
            Excitation torque, N·m.
        omega_ref, q_ref_prev : optional
            A moving reference: its angular velocity (rad/s, base frame) at the step's end and
            its previous sample (the error is then restated against that one, as the
            translational rule's moving reference starts from its previous sample). None: a
            static reference (a new one replaces the old at once).
        """
        s = self.rule.state
        moving = omega_ref is not None and q_ref_prev is not None
        th = orientation_error(self.q_a, q_ref_prev if moving else q_ref)
        pa = s.p_a
        pa[0], pa[1], pa[2] = th
        w = self.rule.step(dt, torque, (0.0, 0.0, 0.0), tau_exc,
                           omega_ref if moving else None)
        self.q_a = quat_unit(quat_mul(rotvec_to_quat(pa[0], pa[1], pa[2]), q_ref))
        return w


# ---------------------------------------------------------------------------------------------
# The centre of mass for the compensation, held while something else touches
# ---------------------------------------------------------------------------------------------


class HeldCom:
    """Feeds a :class:`~admitsim.core.com_estimator.ComEstimator` from the controller's
    conditioned signals and holds the centre of mass ``r_hat`` that ``tau_exc`` uses.

    Samples. Every ``block`` fresh ticks (the force filter's window, so that successive samples
    are means of disjoint raw samples and independent) the conditioned force, torque and
    specific force are rotated into the tool frame at the current orientation and fed, with
    the gripper's dynamic part (``-m_g p''`` and its moment ``c_g x (-m_g p'')``: its static
    weight and torque are already out of the conditioned signals). They are taken while the
    gripper carries, from ``delay`` ticks after the lift (``estimator.latch_delay_s``: the
    payload has left the table), on settled filters.

    Holding (compliance). ``r_hat`` follows the fit, except while

    * the mass estimator holds its estimate (``latched`` mode after its latch; ``gated`` mode
      during a contact) and ``r_hat`` has its first estimate: ``r_hat`` is held with it, and
      no sample is fed (``latched`` mode thus takes ``r_hat`` from the first ``min_samples``
      samples and keeps it);
    * a sample's torque residual ``|tau - r_hat x f|`` exceeds ``band`` (N·m): something other
      than the payload's weight twists the wrist; the sample is not fed and ``r_hat`` is held.

    So ``tau_exc`` keeps cancelling the payload's weight, and a person's twist of it meets the
    spring alone: the wrist turns by ``tau / K_r``. With ``latched`` mode ``r_hat`` is taken in
    the pose of the latch (its component along gravity there stays the minimum-norm one): for
    reorientations while carrying use ``gated`` (or ``continuous``). Forgotten when the
    gripper stops carrying.

    Parameters
    ----------
    block : int
        Ticks per sample (the force filter's window).
    delay : int
        Ticks after the lift before the first sample.
    band : float
        Torque residual of a contact, N·m.
    min_samples : int
        Samples before the first estimate.
    gripper_mass_kg : float
    gripper_com_tool : (3,) sequence of float
        Gripper's centre of mass from the TCP, tool frame, m.
    """

    def __init__(self, block: int, delay: int, band: float, min_samples: int,
                 gripper_mass_kg: float, gripper_com_tool) -> None:
        self.block, self.delay, self.band = int(block), int(delay), float(band)
        self.estimator = ComEstimator(min_samples=max(2, int(min_samples)))
        self.m_g = float(gripper_mass_kg)
        self.c_g = tuple(float(c) for c in gripper_com_tool)
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        self.estimate: ComEstimate | None = None
        self.r_tool: tuple[float, float, float] | None = None  # held r_hat, tool frame, m
        self.contact = False
        self._carry = 0
        self._in_block = 0

    def update(self, carrying: bool, fresh: bool, settled: bool, hold: bool, q_tcp,
               force, torque, specific_force) -> None:
        """One tick. ``force`` (N), ``torque`` (N·m, about the TCP) and ``specific_force``
        (m/s²): conditioned, base frame, the gripper's static weight and torque removed."""
        if not carrying:
            if self._carry:
                self.reset()
            return
        self._carry += 1
        if not (fresh and settled) or self._carry <= self.delay:
            self._in_block = 0
            return
        self._in_block += 1
        if self._in_block < self.block:
            return
        self._in_block = 0
        r = self.r_tool
        if hold and r is not None:
            return
        f = quat_rotate_inv(q_tcp, *force)
        tau = quat_rotate_inv(q_tcp, *torque)
        a = quat_rotate_inv(q_tcp, *specific_force)
        if r is not None:  # the residual of the held fit (gripper inertia neglected: slow)
            ex = tau[0] - (r[1] * f[2] - r[2] * f[1])
            ey = tau[1] - (r[2] * f[0] - r[0] * f[2])
            ez = tau[2] - (r[0] * f[1] - r[1] * f[0])
            self.contact = ex * ex + ey * ey + ez * ez > self.band * self.band
            if self.contact:
                return
        # The gripper's dynamic part: -m_g p'' (p'' = (p'' - g) + g), tool frame.
        gx, gy, gz = quat_rotate_inv(q_tcp, 0.0, 0.0, -G)
        m = -self.m_g
        fg = (m * (a[0] + gx), m * (a[1] + gy), m * (a[2] + gz))
        c = self.c_g
        tg = (c[1] * fg[2] - c[2] * fg[1], c[2] * fg[0] - c[0] * fg[2],
              c[0] * fg[1] - c[1] * fg[0])
        self.estimator.update(f, tau, fg, tg, a)
        est = self.estimator.estimate()
        if est is not None:
            self.estimate = est
            self.r_tool = (float(est.r[0]), float(est.r[1]), float(est.r[2]))
