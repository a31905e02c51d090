"""How each estimator mode feeds back through ``F_exc``: one registry entry per mode.

The controller forms ``F_exc`` from the estimator's mass (:mod:`admitsim.controller`): Eq. (11)
on z, ``F_exc,z = m̂ ā_z``, or with ``inertia_compensation`` this project's extension on every
axis (:func:`admitsim.core.estimator.excitation_force_inertia`). So a mode's entry in
:data:`MODES` only says how its *estimate* moves, linearised about an operating point of the
tool (:class:`Estimate`: ``m̂ = value + d_force df̄_z + d_accel dā_z``), in each phase of the
task where that differs (``latched`` follows the samples until it latches, then holds a
constant), and what the estimate's response to the payload's mass is for Remark 1.
:func:`excitation` turns an estimate into each axis's linearised ``F_exc``. A new estimator
mode adds one :class:`ModeModel` with :func:`register_mode`; nothing else changes.

Linearisation of Eq. (10), ``m̂ = -f̄_z / ā_z - m_g``, about a tool of mass ``m = m_g + m_u``
at rest (``f̄_z = -m ā_z``, ``ā_z = g``)::

    dm̂/df̄_z = -1 / ā_z = -1 / g          dm̂/dā_z = f̄_z / ā_z² = -m / g

With Eq. (11), ``dF_exc,z = m_u dā + g dm̂ = -df̄ - m_g dā``: ``u_z = f̄ + F_exc`` keeps only
``-m_g ā`` (the payload's inertia is cancelled, the gripper's is not: its *weight* is removed
from the force, not its inertia). The linearisation is exact here, ``F_exc = -f̄ - m_g ā`` for
any valid sample, and the carried mass drops out of the z loop.

A held estimate (``latched`` after the latch, ``gated`` once its fit is used) is a constant
taken equal to the true payload mass. The gated fit still moves as blocks join it, by 1/n of a
block's deviation after n blocks: neglected.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from admitsim.frames import G

if TYPE_CHECKING:
    import control

__all__ = ["MODES", "Estimate", "Excitation", "ModeModel", "OperatingPoint", "excitation",
           "moving_average_s", "register_mode", "segments"]


@dataclass(frozen=True)
class OperatingPoint:
    """The tool about which the estimator is linearised.

    Attributes
    ----------
    gripper_mass, payload_mass : float
        kg; ``payload_mass`` is 0 with an empty gripper.
    carrying : bool
        The task's "the gripper holds the payload after the grasp".
    specific_force_z : float
        ``ā_z = (p'' - g) . z`` at the operating point, m/s² (+g at rest).
    """

    gripper_mass: float
    payload_mass: float
    carrying: bool
    specific_force_z: float = G

    @property
    def tool_mass(self) -> float:
        return self.gripper_mass + self.payload_mass


@dataclass(frozen=True)
class Estimate:
    """An estimator's output linearised: ``m̂ = value + d_force df̄_z + d_accel dā_z``.

    Attributes
    ----------
    value : float
        The estimate at the operating point, kg.
    d_force : float
        dm̂/df̄_z, kg/N.
    d_accel : float
        dm̂/dā_z, kg/(m/s²).
    """

    value: float
    d_force: float = 0.0
    d_accel: float = 0.0


@dataclass(frozen=True)
class Excitation:
    """The linearised excitation force on one axis, ``dF_exc = d_force df̄ + d_accel dā``
    (the axis's own filtered force and specific force), and the tool mass the sensor reads.

    Attributes
    ----------
    tool_mass : float
        kg, the mass whose inertia the force sensor reads.
    d_force : float
        dF_exc / df̄, 1.
    d_accel : float
        dF_exc / dā, kg.
    """

    tool_mass: float
    d_force: float = 0.0
    d_accel: float = 0.0


@dataclass(frozen=True)
class ModeModel:
    """One estimator mode, as the stability model sees it.

    Attributes
    ----------
    phases : callable
        ``OperatingPoint -> list of (label, Estimate)``: the estimate in each phase of the mode
        at that operating point (one entry if it has a single phase).
    estimate_response : callable
        ``(force_window_s, accel_window_s) -> control.TransferFunction``: the estimate's
        response to a step of the true payload mass in free space, continuous time, unit
        static gain (1 for a held estimate). Remark 1's ``M̂_u(s) / M_u``.
    """

    phases: Callable[[OperatingPoint], list[tuple[str, Estimate]]]
    estimate_response: Callable[[float, float], control.TransferFunction]


#: Estimator mode name -> its model.
MODES: dict[str, ModeModel] = {}


def register_mode(name: str, model: ModeModel) -> None:
    """Add (or replace) the model of estimator mode ``name``."""
    MODES[name] = model


def moving_average_s(window_s: float, pade_order: int = 6) -> control.TransferFunction:
    """Continuous-time moving average over ``window_s``: ``(1 - exp(-T s)) / (T s)``, its
    delay as a Padé approximant (the ``s`` in the denominator cancels exactly)."""
    import control

    if window_s <= 0:
        return control.tf([1.0], [1.0])
    num, den = control.pade(window_s, pade_order)
    # 1 - num/den = (den - num)/den; den - num has no constant term (both are 1 at s = 0).
    diff = [d - n for d, n in zip(den, [0.0] * (len(den) - len(num)) + list(num))]
    return control.tf(diff[:-1], [window_s * c for c in den])


def _eq10(op: OperatingPoint) -> Estimate:
    """Eq. (10) on every sample, linearised (module docstring)."""
    a = op.specific_force_z
    f = -op.tool_mass * a  # filtered force at the operating point, project sign
    return Estimate(value=-f / a - op.gripper_mass, d_force=-1.0 / a, d_accel=f / (a * a))


def _continuous(op: OperatingPoint) -> list[tuple[str, Estimate]]:
    return [("continuous estimate", _eq10(op))]


def _held_after(held: str, before: str) -> Callable[[OperatingPoint], list]:
    """A mode that is zero with an empty gripper, follows Eq. (10) from the lift (``before``)
    and then holds a constant (``held``)."""

    def phases(op: OperatingPoint) -> list[tuple[str, Estimate]]:
        if not op.carrying:
            return [("no estimate (gripper empty)", Estimate(0.0))]
        return [(before, _eq10(op)), (held, Estimate(op.payload_mass))]

    return phases


def _moving_average_of_force(force_window_s: float, accel_window_s: float):
    # A mass step at rest changes f̄ through the force filter only (ā stays g).
    return moving_average_s(force_window_s)


def _held(force_window_s: float, accel_window_s: float):
    import control

    return control.tf([1.0], [1.0])


register_mode("continuous", ModeModel(phases=_continuous,
                                      estimate_response=_moving_average_of_force))
register_mode("latched", ModeModel(phases=_held_after("latched", "before the latch"),
                                   estimate_response=_held))
register_mode("gated", ModeModel(phases=_held_after("fitted", "before the fit"),
                                 estimate_response=_held))


def excitation(setting, axis: int, op: OperatingPoint, est: Estimate | None) -> Excitation:
    """The controller's ``F_exc`` on ``axis`` (0, 1, 2), linearised for estimate ``est``.

    * ``inertia_compensation``: ``(m̂ + m_g) ā`` on x and y (``dm̂`` times ``ā_x = 0``
      vanishes); on z ``m̂ ā + m_g (ā - g)`` with ``compensation``, else ``(m̂ + m_g)(ā - g)``.
    * ``compensation`` alone: Eq. (11), ``m̂ ā`` on z, nothing on x and y.
    * neither: nothing (``est`` is None).
    """
    if est is None:
        return Excitation(op.tool_mass)
    a0 = op.specific_force_z
    if setting.inertia_compensation:
        if axis != 2:
            return Excitation(op.tool_mass, d_accel=est.value + op.gripper_mass)
        lever = a0 if setting.compensation else a0 - G  # what dm̂ multiplies
        return Excitation(op.tool_mass, d_force=lever * est.d_force,
                          d_accel=est.value + op.gripper_mass + lever * est.d_accel)
    if axis != 2:
        return Excitation(op.tool_mass)
    return Excitation(op.tool_mass, d_force=a0 * est.d_force,
                      d_accel=est.value + a0 * est.d_accel)


def segments(setting, axis: int) -> list[tuple[str, Excitation]]:
    """The loops of one axis of a :class:`~admitsim.stability.model.LoopSetting`: with an
    empty gripper and carrying the payload, and, where ``F_exc`` uses the estimate, each
    phase of the estimator mode.

    Raises
    ------
    KeyError
        For an estimator mode that has no entry in :data:`MODES`.
    """
    uses_estimate = setting.inertia_compensation or (setting.compensation and axis == 2)
    if uses_estimate and setting.mode not in MODES:
        raise KeyError(f"estimator mode {setting.mode!r} has no stability model "
                       f"(known: {', '.join(MODES)})")
    out = []
    for carrying in (False, True):
        op = OperatingPoint(setting.gripper_mass, setting.payload_mass if carrying else 0.0,
                            carrying)
        where = f"carrying {op.payload_mass:g} kg" if carrying else "empty gripper"
        if not uses_estimate:
            out.append((where, excitation(setting, axis, op, None)))
            continue
        for label, est in MODES[setting.mode].phases(op):
            out.append((f"{where}, {label}", excitation(setting, axis, op, est)))
    return out
