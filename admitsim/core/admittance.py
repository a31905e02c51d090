"""Cartesian admittance rule (paper Eq. 1, 4, 7).

Per axis i, with virtual mass M_i, damping B_i, stiffness K_i and the error
``e = p_a - p0`` against the reference ``p0``, Eq. (1)
``M (p_a'' - p0'') + B (p_a' - p0') + K (p_a - p0) = F`` reads

    M e'' + B e' + K e = F_ext + F_exc                          # Eq. (7)

for a moving reference as for a static one: the reference's motion is not in the error's
dynamics at all. Two kinds of reference (:mod:`admitsim.core.reference`):

* static between waypoints (the paper; ``v0`` not given): ``p0' = p0'' = 0`` and a new
  waypoint replaces ``p0`` at once, so ``p_a`` is continuous and ``e`` jumps by the step;
* moving (``v0``, ``a0`` given, a jerk-limited profile): ``p0`` is continuous, so ``e`` is.
  The step starts from the error against the *previous* sample of the reference (kept in the
  state) and ends on this one: ``p_a = p0 + e``, ``p_a' = p0' + e'``,
  ``p_a'' = p0'' + e''``.

Discretisation: **exact zero-order hold**. Over one control period the force is held
constant (it is one filtered FT sample), and the linear state ``x = (e, e')`` is advanced with
the matrix exponential of the continuous system::

    x[k+1] = Phi x[k] + Gamma u[k],   [Phi Gamma; 0 1] = expm([[A, b], [0, 0]] dt)

This is exact for piecewise-constant force, so it is stable for every positive M, B, K and
every dt, has the exact static gain (a constant force settles at exactly F/K), and a critically
damped rule never overshoots. Explicit Euler, by contrast, is only conditionally stable and
adds numerical damping errors of order ``omega dt`` (0.05 at K = 2500 N/m, M = 4 kg, dt = 2 ms).
Phi and Gamma are computed once per (axis, dt) and cached, so a step is two small mat-vec
products. Because the error's dynamics do not contain the reference, the step stays exact for
a moving reference: it needs only the reference's samples, not a model of its motion.

Anti-windup (optional, :class:`MotionLimits`): the arm executes a velocity command like UR's
``speedL``, capped in speed and ramped at a limited acceleration. When the rule asks for more
(a 0.195 m step at K = 1000 N/m asks for 1.13 m/s against a 0.5 m/s cap), the TCP falls behind
``p_a``, and an unlimited rule would keep integrating a motion the arm never makes: ``p_a``
runs up to 86 mm ahead, and its spring and damper then act on a state that is not the arm's.
With limits given, the rule's velocity is held to the same envelope as speedL's (speed cap
first, then the acceleration ramp, both on the Euclidean norm), and while a limit acts the
position integrates the limited velocity (trapezoidal: exact for the constant-acceleration
ramp). This is clamping ("conditional integration"), chosen over back-calculation because it
has no gain of its own to choose, it never lets the state outside what the arm can do (back-
calculation corrects it only after the fact, with its time constant), and while no limit acts
it leaves the exact step above untouched. ``p_a`` is then always a motion the arm can follow,
and the error ``e = p_a - p0`` the next step starts from is the one of that motion.

The rule is pure: it knows nothing of robots or simulators. Its whole state is
:class:`AdmittanceState`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from admitsim.frames import cap_norm

__all__ = ["AdmittanceParams", "AdmittanceRule", "AdmittanceState", "MotionLimits",
           "critical_damping"]


def critical_damping(m: float, k: float, damping_ratio: float = 1.0) -> float:
    """Damping ``b = 2 zeta sqrt(m k)`` (Eq. 15 with zeta = 1), N·s/m."""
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


@dataclass(frozen=True)
class MotionLimits:
    """The arm's envelope for a velocity command (speedL's): Euclidean speed cap, m/s, and
    acceleration of the ramp toward the commanded velocity, m/s²."""

    speed: float
    accel: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.speed) and self.speed > 0 and np.isfinite(self.accel)
                and self.accel > 0):
            raise ValueError(f"motion limits must be > 0, got {self.speed}, {self.accel}")


@dataclass
class AdmittanceState:
    """Integrator state of the ideal admittance system, base frame (lists of 3 floats)."""

    p_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m
    v_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s
    a_a: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # m/s², last Eq. (4) value
    # The reference sample (m, m/s) that p_a, v_a were last stated against: where a moving
    # reference's next step starts its error from.
    p0: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    v0: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    limited: bool = False  # a motion limit acted in the last step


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
    limits : MotionLimits, optional
        Anti-windup: hold the rule's motion to the arm's speed and acceleration (see the
        module docstring). None: the rule is the unlimited Eq. (7), as in the paper.

    Examples
    --------
    >>> rule = AdmittanceRule(AdmittanceParams.uniform(m=4.0, k=300.0))
    >>> rule.reset(p_a=np.zeros(3))
    >>> v = rule.step(0.002, np.array([0.0, 0.0, -14.7]), np.zeros(3))
    """

    def __init__(self, params: AdmittanceParams, limits: MotionLimits | None = None) -> None:
        self.params = params
        self.limits = limits
        self.state = AdmittanceState()
        self._dt = -1.0
        self._coef: tuple = ()
        self._cache: dict = {}  # (id of params, dt) -> (params, coefficients)

    def prepare(self, params: AdmittanceParams, dt: float) -> None:
        """Discretise ``params`` at ``dt`` now, so that a later :meth:`set_params` to them costs
        nothing inside a control tick (:mod:`admitsim.core.contact`)."""
        self._coefficients(params, dt)

    def set_params(self, params: AdmittanceParams) -> None:
        """Run the next steps with ``params`` (the state carries over: ``p_a``, ``p_a'`` are
        continuous). Each set's discretisation is kept (:meth:`prepare` makes it ahead)."""
        if params is self.params:
            return
        self.params = params
        if self._dt > 0:
            self._coef = self._coefficients(params, self._dt)

    def _coefficients(self, params: AdmittanceParams, dt: float) -> tuple:
        key = (id(params), dt)
        hit = self._cache.get(key)
        if hit is None or hit[0] is not params:
            coef = []
            for i in range(3):
                phi, gamma = _zoh(params.m[i], params.b[i], params.k[i], dt)
                coef.append(tuple(float(c) for c in (
                    phi[0, 0], phi[0, 1], gamma[0], phi[1, 0], phi[1, 1], gamma[1],
                    params.m[i], params.b[i], params.k[i])))
            hit = self._cache[key] = (params, tuple(coef))
        return hit[1]

    def reset(self, p_a, v_a=None, p0=None) -> None:
        """Start the ideal system at ``p_a`` (usually the measured TCP position, m), with
        velocity ``v_a`` (m/s, default at rest), against a reference at rest at ``p0``
        (default ``p_a``: the system starts on its reference)."""
        p = [float(x) for x in p_a]
        self.state = AdmittanceState(
            p_a=p,
            v_a=[0.0, 0.0, 0.0] if v_a is None else [float(x) for x in v_a],
            p0=list(p) if p0 is None else [float(x) for x in p0],
        )

    def _discretise(self, dt: float) -> None:
        self._coef = self._coefficients(self.params, dt)
        self._dt = dt

    def step(self, dt: float, wrench_base, p0, f_exc=None, v0=None, a0=None) -> list:
        """Advance the ideal system by ``dt`` and return its velocity ``p_a'`` (Eq. 5).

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
            Excitation force (Eq. 11), N. Zero when compensation is off.
        v0 : (3,) sequence of float, optional
            Reference velocity ``p0'``, m/s, of a moving reference sampled at the step's end;
            None for the paper's static waypoints (``p0' = 0``, a new ``p0`` replaces the old
            one at once).
        a0 : (3,) sequence of float, optional
            Reference acceleration ``p0''``, m/s², with ``v0`` (enters only ``p_a''``).

        Returns
        -------
        list of 3 float
            Commanded TCP velocity, m/s, base frame (the state's own list: copy to keep it).
        """
        if dt != self._dt:
            self._discretise(dt)
        s = self.state
        pa, va, aa, rp, rv = s.p_a, s.v_a, s.a_a, s.p0, s.v0
        lim = self.limits
        if lim is not None:
            p_old, v_old = (pa[0], pa[1], pa[2]), (va[0], va[1], va[2])
        for i in range(3):
            pe, pv, gp, ve, vv, gv, m, b, k = self._coef[i]
            u = wrench_base[i] if f_exc is None else wrench_base[i] + f_exc[i]
            if v0 is None:  # static reference: the error against the current waypoint
                e = pa[i] - p0[i]
                ed = va[i]
            else:  # moving: from the error against the previous sample
                e = pa[i] - rp[i]
                ed = va[i] - rv[i]
            e_new = pe * e + pv * ed + gp * u
            ed_new = ve * e + vv * ed + gv * u
            aa[i] = (u - b * ed_new - k * e_new) / m  # Eq. (4), at the end of the step
            pa[i] = p0[i] + e_new
            rp[i] = p0[i]
            if v0 is None:
                va[i] = ed_new
                rv[i] = 0.0
            else:
                va[i] = ed_new + v0[i]
                rv[i] = v0[i]
                if a0 is not None:
                    aa[i] += a0[i]
        if lim is not None:
            self._limit(dt, p_old, v_old)
        return va

    def _limit(self, dt: float, p_old: tuple, v_old: tuple) -> None:
        """Anti-windup: hold the new velocity to speedL's envelope (speed cap, then the
        acceleration ramp from the last velocity); where it acts, integrate the position from
        the held velocity (see the module docstring)."""
        s, lim = self.state, self.limits
        pa, va, aa = s.p_a, s.v_a, s.a_a
        tx, ty, tz = cap_norm(va[0], va[1], va[2], lim.speed)
        dx, dy, dz = tx - v_old[0], ty - v_old[1], tz - v_old[2]
        step = lim.accel * dt
        over_accel = dx * dx + dy * dy + dz * dz > step * step
        # Compared on the limits themselves, not on the results: v_old + (v - v_old) need not
        # give v back to the last bit, and an unlimited step must stay the exact one.
        s.limited = over_accel or (tx, ty, tz) != (va[0], va[1], va[2])
        if not s.limited:
            return
        if over_accel:
            dx, dy, dz = cap_norm(dx, dy, dz, step)
        for i, v in enumerate((v_old[0] + dx, v_old[1] + dy, v_old[2] + dz)):
            pa[i] = p_old[i] + 0.5 * dt * (v_old[i] + v)
            aa[i] = (v - v_old[i]) / dt
            va[i] = v
