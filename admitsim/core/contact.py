"""Contact admittance: the empty gripper pressed against a stiff surface.

Why. An admittance arm pressed ``d`` into a surface should push with ``K d`` (its spring's
force at the reference), and it does against a soft surface. Against a stiff one it bounces:
the force the arm reads reaches the rule through the force filter's delay ``tau`` (the
paper's 100-sample moving average: 0.1 s at 500 Hz) and the speedL execution, while the
surface's stiffness ``k_e`` turns micrometres of the arm's motion into newtons. With the
arm held on ``p_a`` by its velocity loop, the contact closes a loop of gain ``k_e`` through
the rule; a delay in it acts like a negative damping that grows with ``k_e``, so the rule's
own damping ``B`` sets the stiffest surface on which the press settles. The contact loop's
poles (:mod:`admitsim.stability.contact`) put it at about 1.35 kN/m for the paper's
``B = 2 sqrt(M K)`` (69 N·s/m at M = 4 kg, K = 300 N/m): a table, a fixture or a person's
hand are stiffer. Measured in the contact
scenario (docs/compliance.md): PyBullet's rigid table, whose velocity motors push with their
full torque whenever the command points into it, and MuJoCo's soft contact both throw the
gripper off the table (by up to 127 and 30 mm, at about 1.3 Hz) and press 28.5 and 9.7 N on
average against the 6 N of ``K d`` at K = 300 N/m, with the paper's filter (PyBullet: with a
5-sample one or none too).

What. While the empty gripper touches something, the rule runs with the *contact damping*
``B_c = 2 zeta_c sqrt(M K)`` (``contact.damping_ratio``, on every axis) instead of ``B``; its
``M`` and ``K`` stay, so the static press is still ``K d`` and the arm still yields to a
steady force by ``F / K``, only more slowly (the slow pole moves from ``sqrt(K / M)`` to about
``K / B_c``), and the stiffest surface it settles on moves with ``B``: 34 kN/m at zeta_c
= 20. This is variable admittance as it is used for physical human-robot interaction
(raise the damping where the interaction is stiff); here the switch is a contact detector,
not a model of the surface.

Detection. The gripper's own load is known: its weight and inertia, ``f = -m_g (p'' - g)`` in
free space (``f`` the conditioned force the tool side exerts on the robot, ``p'' - g`` the
conditioned specific force, both from the same moving averages). A residual
``|f + m_g (p'' - g)|`` beyond ``contact.residual_N`` is a contact; it ends after
``contact.release_s`` back inside the band: long enough (1 s) that a gripper thrown off the
surface comes down on it with the damped rule, not at its free-space speed. Only the empty
gripper is watched (not carrying:
before the grasp, and after the release): a carried payload's pushes are the compliance the
paper claims, and meet the configured admittance (Table 4's push columns), as the ``gated``
estimator's own contact test expects.

Measured (docs/compliance.md, five seeds): the press becomes 5.24-5.88 N in PyBullet (the
mean of a rippled press: a velocity-sourced arm on a rigid table pushes with zero or full
torque), 5.90-5.92 N on MuJoCo, 49.0-49.1 N at K = 2500 (50 N); on a test double of 20 and
100 kN/m the series spring's press within 4 %, and still a bounce at 1 MN/m.

Limits. A contact whose force stays inside the band is not seen (2 N by default: 20 times the
conditioned force's noise at 1 N per sample); a person pushing the empty gripper meets the
damped rule (the same static stiffness, a slower yield); a carried payload set down on a
surface is not covered (the ``gated`` mode's gripper events carry its load instead); the
damping is the translational rule's only (``rot.mode=admittance`` keeps its own); the first
impact is not damped (the contact is detected by it).

Off by default (``contact.enabled``): the paper's experiments run the rule they describe.
"""

from __future__ import annotations

from dataclasses import dataclass

from admitsim.params import flag, param

__all__ = ["ContactConf", "ContactDetector"]


@dataclass
class ContactConf:
    """The contact admittance (``contact.*``): the rule's damping while the empty gripper
    touches something (module docstring)."""

    enabled: bool = flag(False, help="raise the admittance's damping while the empty gripper "
                         "touches something (a contact-stable press; not in the paper)")
    damping_ratio: float = param(20.0, gt=0.0, le=1000.0,
                                 help="B_c = 2 zeta_c sqrt(M K) on every axis while in contact")
    residual_N: float = param(2.0, unit="N", gt=0.0, le=1000.0,
                              help="|f + m_g (p''-g)| beyond this, with the gripper empty, is a "
                              "contact")
    release_s: float = param(1.0, unit="s", gt=0.0, le=60.0,
                             help="time back inside the band before a contact ends")


class ContactDetector:
    """The empty gripper's contact test: a residual of the conditioned force against the
    gripper's own weight and inertia, with a release delay (module docstring).

    Parameters
    ----------
    residual_N : float
        Band on ``|f + m_g (p'' - g)|``, N.
    release_ticks : int
        Fresh ticks in a row back inside the band before a contact ends.
    gripper_mass_kg : float
        ``m_g``, kg.

    Examples
    --------
    >>> d = ContactDetector(2.0, 3, 1.0)
    >>> d.update([0.0, 0.0, -9.81], [0.0, 0.0, 9.81], fresh=True, watch=True)
    False
    >>> d.update([0.0, 0.0, -4.81], [0.0, 0.0, 9.81], fresh=True, watch=True)
    True
    """

    def __init__(self, residual_N: float, release_ticks: int, gripper_mass_kg: float) -> None:
        self.band2 = float(residual_N) ** 2
        self.release_ticks = max(1, int(release_ticks))
        self.m_g = float(gripper_mass_kg)
        self.reset()

    def reset(self) -> None:
        self.contact = False
        self._clean = 0

    def update(self, force, specific_force, fresh: bool, watch: bool) -> bool:
        """One tick. ``force`` and ``specific_force`` are the conditioned ``f`` (gripper in it)
        and ``p'' - g`` (3 floats each); ``fresh``: a new sample on settled filters; ``watch``:
        the gripper is empty. Returns whether a contact is on."""
        if not watch:
            self.contact = False
            self._clean = 0
            return False
        if not fresh:
            return self.contact
        m = self.m_g
        r0 = force[0] + m * specific_force[0]
        r1 = force[1] + m * specific_force[1]
        r2 = force[2] + m * specific_force[2]
        if r0 * r0 + r1 * r1 + r2 * r2 > self.band2:
            self.contact = True
            self._clean = 0
        elif self.contact:
            self._clean += 1
            if self._clean >= self.release_ticks:
                self.contact = False
        return self.contact
