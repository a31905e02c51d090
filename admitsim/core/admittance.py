"""Cartesian admittance rule (paper Eq. 4, 6, 9).

Per axis i, with virtual mass M_i, damping B_i, stiffness K_i and the error
``e = p_a - p0`` against the reference ``p0`` (static between waypoints, so ``p0' = 0``):

    M e'' + B e' + K e = F_ext + F_exc                          # Eq. (9)

Discretisation: **exact zero-order hold**. Over one control period the force is held
constant (it is one filtered FT sample), and the linear state ``x = (e, e')`` is advanced with
the matrix exponential of the continuous system::

    x[k+1] = Phi x[k] + Gamma u[k],   [Phi Gamma; 0 1] = expm([[A, b], [0, 0]] dt)

This is exact for piecewise-constant force, so it is stable for every positive M, B, K and
every dt, has the exact static gain (a constant force settles at exactly F/K), and a critically
damped rule never overshoots. Explicit Euler, by contrast, is only conditionally stable and
adds numerical damping errors of order ``omega dt`` (0.05 at K = 2500 N/m, M = 4 kg, dt = 2 ms).
Phi and Gamma are computed once per (axis, dt) and cached, so a step is two small mat-vec
products.

The rule is pure: it knows nothing of robots or simulators. Its whole state is
:class:`AdmittanceState`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["AdmittanceParams", "AdmittanceRule", "AdmittanceState", "critical_damping"]


def critical_damping(m: float, k: float, damping_ratio: float = 1.0) -> float:
    """Damping ``b = 2 zeta sqrt(m k)`` (Eq. 16 with zeta = 1), N·s/m."""
    return 2.0 * damping_ratio * float(np.sqrt(m * k))


@dataclass(frozen=True)
class AdmittanceParams:
    """Diagonal virtual mass (kg), damping (N·s/m) and stiffness (N/m), each ``(3,)``."""

    m: np.ndarray
    b: np.ndarray
    k: np.ndarray

    @classmethod
    def uniform(
        cls, m: float, k: float, damping_ratio: float = 1.0, b: float | None = None
    ) -> "AdmittanceParams":
        """The paper's choice: the same scalar M, K on every axis, B derived once from zeta."""
        b_val = critical_damping(m, k, damping_ratio) if b is None else float(b)
        return cls(m=np.full(3, float(m)), b=np.full(3, b_val), k=np.full(3, float(k)))

    def __post_init__(self) -> None:
        for name in ("m", "b", "k"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"admittance {name} must be 3 finite numbers, got {v}")
            object.__setattr__(self, name, v)
        if np.any(self.m <= 0) or np.any(self.b < 0) or np.any(self.k < 0):
            raise ValueError("admittance needs m > 0, b >= 0, k >= 0")


@dataclass
class AdmittanceState:
    """Integrator state of the ideal admittance system, base frame (lists of 3 floats)."""

    p_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m
    v_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s
    a_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s², last Eq. (6) value


def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring with a Taylor series."""
    norm = np.linalg.norm(a, ord=np.inf)
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    a_s = a / (2.0**s)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for n in range(1, 20):
        term = term @ a_s / n
        result = result + term
    for _ in range(s):
        result = result @ result
    return result


def _zoh(m: float, b: float, k: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``m e'' + b e' + k e = u`` for one axis."""
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -k / m
    aug[1, 1] = -b / m
    aug[1, 2] = 1.0 / m
    e = _expm(aug * dt)
    return e[:2, :2].copy(), e[:2, 2].copy()


class AdmittanceRule:
    """The admittance law as a stateful, pure object.

    Parameters
    ----------
    params : AdmittanceParams
        Diagonal M, B, K.

    Examples
    --------
    >>> rule = AdmittanceRule(AdmittanceParams.uniform(m=4.0, k=300.0))
    >>> rule.reset(p_a=np.zeros(3))
    >>> v = rule.step(0.002, np.array([0.0, 0.0, -14.7]), np.zeros(3))
    """

    def __init__(self, params: AdmittanceParams) -> None:
        self.params = params
        self.state = AdmittanceState()
        self._dt = -1.0
        self._coef: tuple = ()

    def reset(self, p_a, v_a=None) -> None:
        """Start the ideal system at ``p_a`` (usually the measured TCP position), at rest."""
        self.state = AdmittanceState(
            p_a=[float(x) for x in p_a],
            v_a=[0.0, 0.0, 0.0] if v_a is None else [float(x) for x in v_a],
        )

    def _discretise(self, dt: float) -> None:
        p = self.params
        coef = []
        for i in range(3):
            phi, gamma = _zoh(p.m[i], p.b[i], p.k[i], dt)
            coef.append(tuple(float(c) for c in (phi[0, 0], phi[0, 1], gamma[0], phi[1, 0],
                                                 phi[1, 1], gamma[1], p.m[i], p.b[i], p.k[i])))
        self._coef = tuple(coef)
        self._dt = dt

    def step(self, dt: float, wrench_base, p0, f_exc=None, v0=None) -> list:
        """Advance the ideal system by ``dt`` and return its velocity ``p_a'`` (Eq. 7).

        Parameters
        ----------
        dt : float
            Control period, s.
        wrench_base : (3,) or (6,) sequence of float
            External force on the robot, base frame, N (a torque part is ignored), with the
            gripper's weight already removed.
        p0 : (3,) sequence of float
            Reference position, base frame, m.
        f_exc : (3,) sequence of float, optional
            Excitation force (Eq. 13), N. Zero when compensation is off.
        v0 : (3,) sequence of float, optional
            Reference velocity ``p0'``, m/s; zero for static waypoints.

        Returns
        -------
        list of 3 float
            Commanded TCP velocity, m/s, base frame (the state's own list: copy to keep it).
        """
        if dt != self._dt:
            self._discretise(dt)
        s = self.state
        pa, va, aa = s.p_a, s.v_a, s.a_a
        for i in range(3):
            pe, pv, gp, ve, vv, gv, m, b, k = self._coef[i]
            u = wrench_base[i] if f_exc is None else wrench_base[i] + f_exc[i]
            e = pa[i] - p0[i]
            ed = va[i] if v0 is None else va[i] - v0[i]
            e_new = pe * e + pv * ed + gp * u
            ed_new = ve * e + vv * ed + gv * u
            aa[i] = (u - b * ed_new - k * e_new) / m  # Eq. (6), at the end of the step
            pa[i] = p0[i] + e_new
            va[i] = ed_new if v0 is None else ed_new + v0[i]
        return va
