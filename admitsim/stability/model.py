"""The per-axis loop of admittance rule, filters, estimator and arm, in discrete time.

One axis, one control period ``dt``, small deviations about an operating point (the arm at
rest or moving slowly with the tool held still, the reference ``p0`` constant). Signals at
tick k, in the order the trial loop makes them (:mod:`admitsim.trial`,
:mod:`admitsim.controller`)::

    v[k]    measured TCP velocity            V = T(z) W
    p''[k]  (v[k] - v[k-1]) / dt             the accelerometer, a finite difference over one
                                             tick, and the same acceleration in the FT force
    f[k]    -m_tool p''[k]                   the tool's inertia on the sensor (free space)
    u[k]    f̄ + F_exc = sum_i h_i p''[k-i]  one FIR of the force and acceleration windows
    x[k+1]  Phi x[k] + Gamma u[k]            the rule's exact ZOH (AdmittanceRule), x = (e, e')
    w[k]    e'[k+1] + k_track e[k+1]         the command before the TCP feedback
    v_cmd   w - k_track p                    the controller's TCP feedback (tracking_gain)
    v       z^-n R(z) v_cmd,  p = dt z/(z-1) v    latency, arm, position

The force and the accelerometer see the same acceleration, so both moving averages filter the
same signal and the feedback is one FIR whose taps are the sum of theirs, weighted by the
estimator's linearised feedback (:mod:`admitsim.stability.modes`): its length is the longer
window.

Linearised, and where:

* ``F_exc`` in ``continuous`` mode, about the carried mass (the tool of mass ``m_g + m_u``
  at rest, ``ā_z = g``). Eq. (10)-(11) give ``F_exc = m_u ā = -f̄ - m_g ā`` for any valid
  sample, so the linearisation is exact there: the payload's own inertia cancels and the z
  axis keeps the gripper's, ``-m_g ā`` (see :mod:`admitsim.controller`).
* ``latched`` after the latch and ``gated`` once its fit is used: the held mass is a constant
  (taken equal to the true payload mass); before that, the continuous loop. Both are checked.
* x and y have no excitation force (the whole tool mass acts through the force filter) unless
  ``inertia_compensation`` cancels it there too.

Neglected: the speed cap and speedL's acceleration limit (the model is the small-signal loop;
an unstable loop grows until they bite), the estimator's guard and gates, the warm-up of the
moving averages, sensor noise, contact (the payload on the table or the shelf), the grasp's
compliance, coupling between axes (orientation held, no Coriolis), the reference's motion
(an input, not part of the loop) and, with ``tracking_gain = 0``, the position itself (it then
feeds nothing back: its drift is a pole at z = 1 outside the loop).

The path from the rule's input to the velocity is a ratio of polynomials formed with NumPy
(:func:`forward_poly`: the rule's ZOH is the controller's own, ``AdmittanceRule``'s, the
arm's lag a first-order ZOH, series and feedback as polynomial products), so that the check
before each trial imports no python-control (0.7 s of imports: scipy.signal, matplotlib).
python-control builds the same loop independently for everything else, and the tests hold
the two equal: :func:`forward_path` and :attr:`Loop.closed` as its transfer functions, the
poles from the loop built of state-space blocks (:func:`closed_loop_ss`,
:meth:`Loop.poles`). The closed loop's denominator is exactly the characteristic polynomial
(``control.feedback`` forms ``den1 den2 - num1 num2`` and cancels nothing), and
:func:`spectral_radius` finds its largest
root by counting roots inside circles (the argument principle) instead of computing all ~N
poles: an eigen-decomposition is O(N^3), 15 ms at N = 100 on this machine, and a 500-tick
window would take seconds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from admitsim.core.admittance import _zoh
from admitsim.stability.arm import ArmModel, arm_for_backend

if TYPE_CHECKING:
    import control

__all__ = ["Loop", "LoopSetting", "all_roots_inside", "closed_loop", "closed_loop_ss", "forward_path",
           "forward_poly", "loop_taps",
           "loop_weights", "loops", "outermost_root", "spectral_radius"]


@dataclass(frozen=True)
class LoopSetting:
    """The numbers of one trial that the loop depends on, in SI units.

    Attributes
    ----------
    k : (3,) tuple of float
        Virtual stiffness per axis x, y, z, N/m.
    m : float
        Virtual mass M, kg.
    damping_ratio : float
        B = 2 zeta sqrt(M K) unless ``b`` is given.
    b : float or None
        Virtual damping, N·s/m (overrides ``damping_ratio``).
    tracking_gain : float
        ``k_track`` of the command, 1/s.
    force_window, accel_window : int
        Moving-average windows, ticks.
    mode : str
        Estimator mode (a key of :data:`admitsim.stability.modes.MODES`).
    compensation : bool
        Excitation force on (Eq. 11).
    inertia_compensation : bool
        ``F_exc`` on every axis, the held masses' inertia cancelled
        (:func:`admitsim.core.estimator.excitation_force_inertia`).
    latency_ticks : int
        Command latency, ticks.
    dt : float
        Control period, s.
    payload_mass, gripper_mass : float
        True payload mass and the gripper's, kg.
    arm : ArmModel
        The identified R.
    arm_identified : bool
        False when R is another backend's (the configured one has not been identified).
    """

    k: tuple[float, float, float] = (300.0, 300.0, 300.0)
    m: float = 4.0
    damping_ratio: float = 1.0
    b: float | None = None
    tracking_gain: float = 10.0
    force_window: int = 100
    accel_window: int = 100
    mode: str = "continuous"
    compensation: bool = True
    inertia_compensation: bool = False
    latency_ticks: int = 0
    dt: float = 0.002
    payload_mass: float = 1.5
    gripper_mass: float = 1.0
    arm: ArmModel = field(default_factory=ArmModel)
    arm_identified: bool = True

    def __post_init__(self) -> None:
        k = self.k
        k = tuple(float(v) for v in k) if isinstance(k, (list, tuple)) else (float(k),) * 3
        if len(k) != 3:
            raise ValueError(f"k must be one number or three, got {self.k!r}")
        object.__setattr__(self, "k", k)

    @classmethod
    def from_conf(cls, conf, arm: ArmModel | None = None) -> LoopSetting:
        """The setting of a validated :class:`admitsim.config.TrialConf`."""
        identified = True
        if arm is None:
            arm, identified = arm_for_backend(conf.backend.name)
        e = conf.estimator
        return cls(
            k=conf.k, m=float(conf.m), damping_ratio=float(conf.damping_ratio),
            b=None if conf.b is None else float(conf.b),
            tracking_gain=float(conf.tracking_gain), force_window=int(e.force_window),
            accel_window=int(e.accel_window), mode=str(e.mode),
            compensation=bool(conf.compensation),
            inertia_compensation=bool(conf.inertia_compensation),
            latency_ticks=int(conf.faults.command_latency_ticks),
            dt=float(conf.backend.control_period_s), payload_mass=float(conf.payload.mass),
            gripper_mass=float(conf.backend.gripper_mass), arm=arm, arm_identified=identified,
        )

    def damping(self, axis: int) -> float:
        """B of one axis, N·s/m."""
        if self.b is not None:
            return self.b
        return 2.0 * self.damping_ratio * math.sqrt(self.m * self.k[axis])

    def replace(self, **changes) -> LoopSetting:
        """A copy with some fields changed (``k`` may be one number)."""
        return replace(self, **changes)

    def describe(self) -> str:
        k = (f"{self.k[0]:g}" if len(set(self.k)) == 1
             else "[" + ", ".join(f"{v:g}" for v in self.k) + "]")
        b = f"b={self.damping(2):.1f}" if self.b is not None else (
            f"zeta={self.damping_ratio:g} (b={self.damping(2):.1f})")
        comp = f"compensation on, {self.mode}" if self.compensation else "compensation off"
        if self.inertia_compensation:
            comp += f", inertia compensation ({self.mode})"
        return (f"K={k} N/m, M={self.m:g} kg, {b} N·s/m, k_track={self.tracking_gain:g}/s, "
                f"windows {self.force_window}/{self.accel_window}, {comp}, latency "
                f"{self.latency_ticks} ticks, dt={1e3 * self.dt:g} ms, payload "
                f"{self.payload_mass:g} kg, gripper {self.gripper_mass:g} kg")


@dataclass(frozen=True, eq=False)
class Loop:
    """One axis in one segment of the task: its feedback taps and closed loop.

    Attributes
    ----------
    labels : tuple of str
        Where this loop occurs, e.g. ``("x, carrying 1.5 kg", "y, carrying 1.5 kg")``: loops
        with the same stiffness and taps are one loop.
    setting : LoopSetting
    axis : int
        0, 1 or 2: the (first) axis whose stiffness the loop has.
    taps : (N,) array
        ``u[k] = sum_i taps[i] p''[k-i]``, kg (force per acceleration).
    weights : tuple of (int, float)
        The same feedback as (window, weight) pairs: ``u = sum weight MA_window(p'')``, kg
        (for the loop's continuous-time counterpart).
    forward_poly : (num, den) of arrays
        :func:`forward_poly` of the axis (highest power first); :attr:`forward` is the same as
        a python-control transfer function.
    """

    labels: tuple[str, ...]
    setting: LoopSetting
    axis: int
    taps: np.ndarray
    weights: tuple[tuple[int, float], ...]
    forward_poly: tuple[np.ndarray, np.ndarray]

    @property
    def label(self) -> str:
        return "; ".join(self.labels)

    @property
    def forward(self) -> control.TransferFunction:
        """:func:`forward_path` of the axis (python-control's, from :attr:`forward_poly`)."""
        import control

        return control.tf(*self.forward_poly, self.setting.dt)

    @property
    def closed(self) -> control.TransferFunction:
        """From a force added to ``u`` to the measured velocity (python-control's
        ``feedback``); its denominator is :attr:`characteristic`."""
        return closed_loop(self.forward, self.taps, self.setting.dt)

    @functools.cached_property
    def characteristic(self) -> np.ndarray:
        """Characteristic polynomial, highest power first: the denominator that
        ``control.feedback(forward, fir, sign=1)`` forms, ``den_f den_fir - num_f num_fir``,
        formed here from the coefficients directly (building a TransferFunction of ~100
        coefficients costs more than the arithmetic; a test checks the two are equal)."""
        num_f, den_f = self.forward_poly
        num_fir, den_fir = _fir_on_velocity(self.taps, self.setting.dt)
        return np.polysub(np.polymul(den_f, den_fir), np.polymul(num_f, num_fir))

    def poles(self) -> np.ndarray:
        """All closed-loop poles, sorted by decreasing magnitude: the eigenvalues of the
        state-space loop (:func:`closed_loop_ss`).

        Not ``self.closed.poles()``: python-control 0.10 rebuilds a transfer function's
        denominator from its roots (``_common_den``), and for a window's ring of ~100 roots the
        rebuilt coefficients' round-off moves the roots by tens of percent.
        """
        p = closed_loop_ss(self.setting, self.axis, self.taps).poles()
        return p[np.argsort(-np.abs(p), kind="stable")]

    def margin(self) -> float:
        """Largest pole magnitude (fast: :func:`spectral_radius`)."""
        return abs(self.dominant_pole)

    @functools.cached_property
    def dominant_pole(self) -> complex:
        """A pole of largest magnitude (fast: :func:`outermost_root`)."""
        return outermost_root(self.characteristic)

    def all_inside(self, radius: float) -> bool:
        """Every pole lies inside ``|z| < radius``: the argument principle's count on that
        circle (exact but for a pole within its resolution of it), independent of the
        search for the largest pole. The stability verdict rests on it."""
        return all_roots_inside(self.characteristic, radius)

    def frequency_hz(self, pole: complex | None = None) -> float:
        """The oscillation frequency of a pole (default: the dominant one), Hz."""
        pole = self.dominant_pole if pole is None else pole
        return abs(math.atan2(pole.imag, pole.real)) / (2.0 * math.pi * self.setting.dt)


def forward_path(s: LoopSetting, axis: int) -> control.TransferFunction:
    """:func:`forward_poly` as a python-control transfer function."""
    import control

    return control.tf(*forward_poly(s, axis), s.dt)


def forward_poly(s: LoopSetting, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """From the rule's force input ``u`` to the measured velocity ``v`` of one axis, as
    ``(num, den)``, highest power first.

    The rule's output at tick k is its state *after* the step, ``x[k+1] = Phi x[k] +
    Gamma u[k]`` (the command of tick k uses it), hence the ``C = r Phi, D = r Gamma``.
    Cached on the numbers it depends on (a map varies the others).
    """
    return _forward(s.dt, s.m, s.k[axis], s.damping(axis), s.tracking_gain, s.latency_ticks,
                    s.arm)


@functools.lru_cache(maxsize=256)
def _forward(dt: float, m: float, k: float, b: float, tracking_gain: float, latency: int,
             arm_model: ArmModel) -> tuple[np.ndarray, np.ndarray]:
    # The rule, x[k+1] = Phi x[k] + Gamma u[k], read as w = r x[k+1], r = (k_track, 1):
    # H_w(z) = r Phi (zI - Phi)^-1 Gamma + r Gamma, the 2x2 inverse by its adjugate.
    phi, gamma = _zoh(m, b, k, dt)
    (p11, p12), (p21, p22) = phi.tolist()
    g1, g2 = gamma.tolist()
    c1, c2 = tracking_gain * p11 + p21, tracking_gain * p12 + p22  # r Phi
    d = tracking_gain * g1 + g2  # r Gamma
    den_h = np.array([1.0, -(p11 + p22), p11 * p22 - p12 * p21])
    num_h = d * den_h + np.array([0.0, c1 * g1 + c2 * g2,
                                  c1 * (p12 * g2 - p22 * g1) + c2 * (p21 * g1 - p11 * g2)])
    # The arm: its lag's ZOH (the limit as lag -> 0: one tick, the read after the command),
    # its delay and the latency as powers of z in the denominator.
    a = arm_model.pole(dt)
    num_a = np.array([arm_model.gain * (1.0 - a)])
    den_a = np.concatenate([[1.0, -a], np.zeros(arm_model.delay_ticks(dt) + latency)])
    if tracking_gain > 0:
        # Negative feedback of k_track times the position, p[k] = p[k-1] + dt v[k]:
        # arm / (1 + arm k_track dt z / (z - 1)).
        num_t, den_t = np.array([tracking_gain * dt, 0.0]), np.array([1.0, -1.0])
        num_a, den_a = (np.polymul(num_a, den_t),
                        np.polyadd(np.polymul(den_a, den_t), np.polymul(num_a, num_t)))
    return np.polymul(num_h, num_a), np.polymul(den_h, den_a)


def closed_loop(forward: control.TransferFunction, taps: np.ndarray,
                dt: float) -> control.TransferFunction:
    """Close the loop ``u = FIR(taps) D(z) v`` (positive feedback: the taps carry the sign)."""
    import control

    return control.feedback(forward, control.tf(*_fir_on_velocity(taps, dt), dt), sign=1)


def _fir_on_velocity(taps: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of ``FIR(taps) (1 - z^-1) / dt``: the accelerometer's
    difference followed by the FIR is one FIR on v, whose taps are the differenced taps."""
    taps = np.asarray(taps, dtype=float)
    num = np.diff(taps, prepend=0.0, append=0.0) / dt
    den = np.zeros(len(taps) + 1)
    den[0] = 1.0
    return num, den


def _shift_register(n: int, out: np.ndarray, dt: float) -> control.StateSpace:
    """``y[k] = sum_{i=0..n} out[i] x[k-i]`` as a state space of ``n`` delay states."""
    import control

    a = np.eye(n, k=-1)
    b = np.zeros((n, 1))
    b[0, 0] = 1.0
    return control.ss(a, b, np.asarray(out[1:], dtype=float).reshape(1, n),
                      [[float(out[0])]], dt)


def closed_loop_ss(s: LoopSetting, axis: int, taps: np.ndarray) -> control.StateSpace:
    """The loop of :func:`forward_path` and :func:`closed_loop` built from state-space blocks
    (python-control's ``c2d``, ``series`` and ``feedback`` of ``StateSpace``, independently
    of :func:`forward_poly`): every state of the implementation, from a force added to ``u``
    to the measured velocity."""
    import control

    dt, m, k, b = s.dt, s.m, s.k[axis], s.damping(axis)
    rule = control.c2d(control.ss([[0.0, 1.0], [-k / m, -b / m]], [[0.0], [1.0 / m]],
                                  np.eye(2), np.zeros((2, 1))), dt, method="zoh")
    row = np.array([[s.tracking_gain, 1.0]])
    h_w = control.ss(rule.A, rule.B, row @ rule.A, row @ rule.B, dt)
    arm = control.ss(s.arm.discrete(dt))
    if s.latency_ticks:
        n = s.latency_ticks
        arm = control.series(_shift_register(n, np.eye(1, n + 1, n)[0], dt), arm)
    if s.tracking_gain > 0:
        position = control.ss([[1.0]], [[dt]], [[1.0]], [[dt]], dt)  # p[k] = p[k-1] + dt v[k]
        arm = control.feedback(arm, s.tracking_gain * position)
    taps = np.asarray(taps, dtype=float)
    fir = _shift_register(len(taps), np.diff(taps, prepend=0.0, append=0.0) / dt, dt)
    return control.feedback(control.series(h_w, arm), fir, sign=1)


def loop_weights(tool_mass: float, d_force: float, d_accel: float, force_window: int,
                 accel_window: int) -> tuple[tuple[int, float], ...]:
    """``u = (1 + d_force) f̄ + d_accel ā`` as (window, weight) pairs on ``p''``, kg."""
    return ((force_window, -(1.0 + d_force) * tool_mass), (accel_window, d_accel))


def loop_taps(tool_mass: float, d_force: float, d_accel: float, force_window: int,
              accel_window: int) -> np.ndarray:
    """The feedback FIR of one axis: ``u = (1 + d_force) f̄ + d_accel ā``.

    Parameters
    ----------
    tool_mass : float
        Mass distal of the sensor, kg (``f = -tool_mass p''``).
    d_force, d_accel : float
        Linearised ``F_exc`` (1 and kg, :class:`admitsim.stability.modes.Excitation`).
    force_window, accel_window : int
        Moving-average windows, ticks.

    Returns
    -------
    (max(windows),) array, kg
    """
    taps = np.zeros(max(force_window, accel_window))
    for window, weight in loop_weights(tool_mass, d_force, d_accel, force_window,
                                       accel_window):
        taps[:window] += weight / window
    return taps


#: The longest delay line (command latency plus the longer of the estimator's windows, in
#: ticks) whose loops are formed: about their polynomials' degree. 20,000 ticks (40 s at 2 ms)
#: take about 5 s and 0.4 GB; the fault key's own bound, 100,000, took 77 s and 7.4 GB.
MAX_DELAY_TICKS = 20_000


def loops(s: LoopSetting) -> list[Loop]:
    """Every distinct loop of the setting: x, y, z, with an empty gripper and carrying
    (:func:`admitsim.stability.modes.segments`). Loops with the same stiffness and the same
    taps are the same loop and are listed once, with all their labels.

    Raises
    ------
    ArithmeticError
        The delay line is longer than :data:`MAX_DELAY_TICKS`: nothing is formed.
    """
    from admitsim.stability.modes import segments

    delay = s.latency_ticks + max(s.force_window, s.accel_window)
    if delay > MAX_DELAY_TICKS:
        raise ArithmeticError(f"a delay line of {delay} ticks (command latency "
                              f"{s.latency_ticks}, windows {s.force_window}/{s.accel_window}) "
                              f"is beyond the check's {MAX_DELAY_TICKS}")

    found: dict[tuple, tuple[list[str], np.ndarray, tuple, int]] = {}
    for axis, name in enumerate("xyz"):
        for segment, exc in segments(s, axis):
            args = (exc.tool_mass, exc.d_force, exc.d_accel, s.force_window, s.accel_window)
            taps = loop_taps(*args)
            key = (s.k[axis], tuple(np.round(taps, 12)))
            found.setdefault(key, ([], taps, loop_weights(*args), axis))[0].append(
                f"{name}, {segment}")
    forwards: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for (k, _), (labels, taps, weights, axis) in found.items():
        if k not in forwards:
            forwards[k] = forward_poly(s, axis)
        out.append(Loop(labels=tuple(labels), setting=s, axis=axis, taps=taps,
                        weights=weights, forward_poly=forwards[k]))
    return out


def _largest(roots: np.ndarray) -> complex:
    """The root of largest magnitude (of a conjugate pair, the one with positive imaginary
    part)."""
    roots = np.asarray(roots, dtype=complex)
    top = np.max(np.abs(roots))
    near = roots[np.abs(roots) >= top * (1.0 - 1e-9)]
    return complex(near[np.argmax(near.imag)])


def _circle_values(q: np.ndarray, r: float, n_points: int) -> np.ndarray:
    """``P(r w_j) r^-deg`` at ``w_j = exp(2 pi i j / n_points)`` (one FFT), for the ascending
    coefficients ``q`` of P (scaled by ``r^-deg`` so that neither ``r^m`` nor P overflow)."""
    m = np.arange(len(q))
    return np.fft.ifft(q * np.exp((m - m[-1]) * math.log(r)), n_points) * n_points


def _roots_inside(q: np.ndarray, r: float, n_points: int) -> int:
    """Number of roots of P (ascending coefficients ``q``) inside ``|z| < r``: the winding
    number of P around the circle, summed from the phase steps between its values.

    The count is exact unless a root lies so near the circle that one step's phase change
    reaches pi: within about a twentieth of the sampling step ``2 pi r / n_points``.
    """
    vals = _circle_values(q, r, n_points)
    return round(float(np.sum(np.angle(np.roll(vals, -1) / vals))) / (2.0 * math.pi))


def _monic_ascending(c: np.ndarray) -> np.ndarray:
    """The coefficients ``c`` (highest power first, no leading zero) ascending and monic, its
    roots at 0 left out (trailing zeros: they never set the largest root, nor leave a
    circle)."""
    q = c[::-1] / c[0]
    return q[int(np.argmax(q != 0.0)):]


def all_roots_inside(den: Sequence[float], radius: float) -> bool:
    """Every root of the polynomial ``den`` (highest power first) lies inside ``|z| <
    radius``, by the argument principle on that circle, sampled at least 64 times per root
    (a root nearer the circle than about 1/(400 degree) of its radius may be miscounted);
    small polynomials by their roots."""
    c = np.trim_zeros(np.asarray(den, dtype=float), "f")
    if len(c) <= 25:
        return bool(len(c) <= 1 or np.max(np.abs(np.roots(c))) < radius)
    q = _monic_ascending(c)
    deg = len(q) - 1
    return _roots_inside(q, radius, 1 << max(12, math.ceil(math.log2(64 * deg)))) == deg


def spectral_radius(den: Sequence[float], tol: float = 1e-9) -> float:
    """Largest root magnitude of the polynomial ``den`` (highest power first): the magnitude
    of :func:`outermost_root`."""
    return abs(outermost_root(den, tol))


#: Degree above which all roots are not computed as a last resort (numpy.roots is O(n^3):
#: minutes at 10,000, a window of 20 s); the search then raises instead.
ALL_ROOTS_MAX_DEGREE = 3000


def outermost_root(den: Sequence[float], tol: float = 1e-9) -> complex:
    """A root of largest magnitude of the polynomial ``den`` (highest power first).

    Bisection on the radius of a circle, counting the roots inside it by the argument
    principle (:func:`_roots_inside`), to a bracket of 1e-3; then Newton's method from the
    deepest minima of ``|P|`` on the circle just outside, which converge to the roots nearest
    it, the outermost among them. Three last counts check that no root lies outside the
    result, the closest as close as the count resolves. If that fails (a ring of thousands of
    roots, denser than the bracket), the search is made again with a bracket 100 times finer;
    if that fails too, or the polynomial is small, all roots are computed instead, up to
    :data:`ALL_ROOTS_MAX_DEGREE`.

    Parameters
    ----------
    den : (n + 1,) sequence of float
        Coefficients, highest power first.
    tol : float
        Relative step at which Newton's method has converged (the round-off of evaluating
        P near its root sets the floor, about 1e-11).

    Raises
    ------
    ArithmeticError
        Neither search found the root and the degree is above ``ALL_ROOTS_MAX_DEGREE``.
    """
    c = np.trim_zeros(np.asarray(den, dtype=float), "f")
    if len(c) <= 25:
        return _largest(np.roots(c)) if len(c) > 1 else 0j
    q = _monic_ascending(c)
    deg = len(q) - 1
    points = 1 << max(11, math.ceil(math.log2(16 * deg)))
    for bracket in (1e-3, 1e-5):
        root = _search(q, deg, points, bracket, tol)
        if root is not None:
            return root
    if deg > ALL_ROOTS_MAX_DEGREE:
        raise ArithmeticError(f"the largest root of a polynomial of degree {deg} was not found "
                              "by the circle search, and computing all its roots would take "
                              "minutes")
    return _largest(np.roots(c))


def _search(q: np.ndarray, deg: int, points: int, bracket: float, tol: float) -> complex | None:
    """:func:`outermost_root`'s search with a bisection bracket of ``bracket`` (relative) and
    its final counts at ``0.3 bracket``, ``bracket`` and the count's finest resolution outside
    the root: the root, or None when it cannot vouch for one."""
    hi = 1.0 + 1e-3
    while _roots_inside(q, hi, points) < deg:
        hi *= 1.5
        if hi > 1e3:
            return None
    # The geometric mean of the root magnitudes is a lower bound of the largest.
    lo = min(abs(q[0]) ** (1.0 / deg), hi) * (1.0 - 1e-9)
    while hi - lo > bracket * hi:
        mid = 0.5 * (lo + hi)
        if _roots_inside(q, mid, points) < deg:
            lo = mid
        else:
            hi = mid
    mags = np.abs(_circle_values(q, hi, points))
    minima = np.flatnonzero((mags <= np.roll(mags, 1)) & (mags <= np.roll(mags, -1)))
    # The deepest minima of |P| just outside the ring: eight for the usual windows (degree
    # ~100); a ring of thousands needs more (the depth also carries the other roots' factors,
    # so the eight deepest at degree 3,000 missed the outermost root by 1e-6).
    starts = minima[np.argsort(mags[minima])[:max(8, deg // 64)]]
    z = hi * np.exp(2j * math.pi * starts / points)
    # Complex coefficients: a complex-by-real matrix product takes numpy's slow path (100x).
    qc = q.astype(complex)
    dq = (q[1:] * np.arange(1, deg + 1)).astype(complex)
    done = np.zeros(len(z), dtype=bool)
    for _ in range(20):
        zp = np.ones((len(z), deg + 1), dtype=complex)  # z^m, then P and P' in two products
        zp[:, 1:] = np.cumprod(np.repeat(z[:, None], deg, axis=1), axis=1)
        step = (zp @ qc) / (zp[:, :-1] @ dq)
        z = z - step
        done = np.abs(step) <= tol * np.abs(z)
        if done.all():
            break
    if not done.any():
        return None
    root = _largest(z[done])
    # No root outside: counted just outside the root, at the bracket's scale and at the
    # finest distance the count resolves (four times a twentieth of the circle's sampling
    # step), which a ring of thousands of roots needs: at degree 3,000 a root 1e-4 inside the
    # outermost passed the bracket's counts.
    finest = 4.0 * 2.0 * math.pi / (20.0 * points)
    if all(_roots_inside(q, abs(root) * (1.0 + f), points) == deg
           for f in (0.3 * bracket, bracket, finest)):
        return root
    return None
