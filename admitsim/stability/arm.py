"""The arm's velocity loop R: a first-order lag plus delay, identified from a speedL step.

R maps the TCP velocity *commanded* at a tick (``backend.command``) to the TCP velocity
*measured* at the following reads (``backend.read().tcp_twist``). Its model, per axis::

    R(s) = gain exp(-delay s) / (lag s + 1)                       continuous (Remark 1)
    R(z) = z^-d  gain (1 - a) / (z - a),  a = exp(-dt / lag),  d = delay / dt      discrete

R(z) is the zero-order-hold discretisation of R(s) (``control.c2d``): a command is held for a
tick, and the velocity read at tick k answers the commands up to tick k - 1, so a velocity loop
faster than one tick (``lag -> 0``) is seen exactly one tick late, ``R(z) = gain / z``. The
delay is a whole number of ticks (a fractional delay is rounded: a bias of at most half a tick).

Identification (:func:`identify`) works on any :class:`~admitsim.backends.base.Backend`: it
holds the arm still, sends a small speedL step along one axis (or a chirp) and fits the lag,
delay and gain to the measured velocity by output-error least squares (:func:`fit_lag_delay`).
The step is kept below what the backend's acceleration limit passes in one tick, so that the
fit sees the linear loop and not the rate limiter, which the stability model neglects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import control

__all__ = [
    "IDENTIFIED",
    "ArmModel",
    "Fit",
    "Identification",
    "arm_for_backend",
    "fit_lag_delay",
    "identify",
    "record_response",
]

#: Axis names of the linear part of a twist.
AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class ArmModel:
    """R, the arm's velocity loop, as a first-order lag plus delay (module docstring).

    Attributes
    ----------
    gain : float
        Static gain (measured / commanded velocity), 1.
    lag_s : float
        Time constant of the lag, s (0: faster than one control period).
    delay_s : float
        Pure delay, s (a whole number of control periods in the discrete model).
    source : str
        Where the numbers come from (the command and date of the identification).
    """

    gain: float = 1.0
    lag_s: float = 0.0
    delay_s: float = 0.0
    source: str = "ideal"

    def __post_init__(self) -> None:
        if not (self.gain > 0 and self.lag_s >= 0 and self.delay_s >= 0
                and all(map(math.isfinite, (self.gain, self.lag_s, self.delay_s)))):
            raise ValueError(f"arm model needs gain > 0, lag >= 0, delay >= 0, got {self}")

    def delay_ticks(self, dt: float) -> int:
        """The delay in whole control periods."""
        return round(self.delay_s / dt)

    def pole(self, dt: float) -> float:
        """The discrete lag's pole ``a = exp(-dt / lag)`` (0 for lag 0)."""
        return math.exp(-dt / self.lag_s) if self.lag_s > 0 else 0.0

    def discrete(self, dt: float) -> control.TransferFunction:
        """R(z) at the control period ``dt`` (s): ZOH of the lag, times ``z^-d``."""
        import control  # here: the check before a trial needs none (model.forward_poly)

        if self.lag_s > 0:
            lag = control.c2d(control.tf([self.gain], [self.lag_s, 1.0]), dt, method="zoh")
        else:  # the limit of the ZOH as lag -> 0: one tick, the read after the command
            lag = control.tf([self.gain], [1.0, 0.0], dt)
        d = self.delay_ticks(dt)
        return lag if d == 0 else lag * control.tf([1.0], [1.0] + [0.0] * d, dt)

    def continuous(self, pade_order: int = 4) -> control.TransferFunction:
        """R(s), its delay as a Padé approximant of ``pade_order`` (for Remark 1's roots)."""
        import control

        lag = control.tf([self.gain], [self.lag_s, 1.0]) if self.lag_s > 0 else control.tf(
            [self.gain], [1.0])
        if self.delay_s <= 0:
            return lag
        num, den = control.pade(self.delay_s, pade_order)
        return lag * control.tf(num, den)

    def describe(self) -> str:
        return (f"R(s) = {self.gain:.4f} exp(-{1e3 * self.delay_s:.1f} ms s) / "
                f"({1e3 * self.lag_s:.2f} ms s + 1)  [{self.source}]")


#: R identified on each backend by ``python -m runners.stability --identify``: steps of 5 mm/s
#: from rest at waypoint 1, 2 ms period. PyBullet, 2026-12-16: gains 0.9997 (x) and 0.9999 (z),
#: no lag, no delay, fit errors 0.013 % and 0.039 % RMS of the step (docs/stability.md); the
#: mean gain is kept. The model uses the configured backend's entry; a backend not listed gets
#: PyBullet's, and the prediction says so.
IDENTIFIED: dict[str, ArmModel] = {
    "pybullet": ArmModel(gain=0.9998, lag_s=0.0, delay_s=0.0,
                         source="pybullet, identified 2026-12-16 (speedL steps on x and z)"),
}


def arm_for_backend(name: str) -> tuple[ArmModel, bool]:
    """The identified R of backend ``name`` and whether it really is that backend's."""
    if name in IDENTIFIED:
        return IDENTIFIED[name], True
    return IDENTIFIED["pybullet"], False


@dataclass(frozen=True)
class Fit:
    """A lag-plus-delay fit and how well it explains the data.

    Attributes
    ----------
    model : ArmModel
    pole : float
        The discrete lag's pole ``a``.
    delay_ticks : int
    rms_error : float
        RMS of measured minus modelled velocity, in units of the input's amplitude (1 is an
        error as large as the step itself).
    max_error : float
        Largest absolute error, same units.
    """

    model: ArmModel
    pole: float
    delay_ticks: int
    rms_error: float
    max_error: float


def _simulate(u: np.ndarray, a: float, d: int) -> np.ndarray:
    """Unit-gain response ``x[k] = a x[k-1] + (1 - a) u[k-1-d]``."""
    from scipy.signal import lfilter

    shifted = np.concatenate([np.zeros(d + 1), u[: len(u) - d - 1]])
    return lfilter([1.0 - a], [1.0, -a], shifted)


def fit_lag_delay(u, y, dt: float, max_delay_ticks: int = 25, source: str = "fit") -> Fit:
    """Fit ``y = R(z) u`` with R a first-order lag plus delay (output-error least squares).

    Parameters
    ----------
    u : (n,) array
        Commanded velocity at each tick (what ``command`` was sent at tick k), m/s.
    y : (n,) array
        Measured velocity at each tick (``read()`` at tick k, before the command of tick k),
        m/s, with its value before the input started subtracted.
    dt : float
        Control period, s.
    max_delay_ticks : int
        Largest delay tried.

    Returns
    -------
    Fit
        For every delay the gain is linear (closed form) and the pole is found by a bounded
        scalar search after a coarse grid; the delay with the smallest error wins.
    """
    from scipy.optimize import minimize_scalar

    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1 or len(u) < 10:
        raise ValueError("u and y must be 1-D arrays of the same length (at least 10)")
    scale = float(np.max(np.abs(u)))
    if scale == 0:
        raise ValueError("the input is zero: nothing to identify")

    def error(a: float, d: int) -> tuple[float, float]:
        x = _simulate(u, a, d)
        xx = float(x @ x)
        g = float(x @ y) / xx if xx > 0 else 0.0
        r = y - g * x
        return float(r @ r), g

    best = None
    # Poles from a lag of 0 to a lag of 200 ticks, on a grid in the lag; refined locally.
    grid = np.concatenate([[0.0], np.exp(-1.0 / np.geomspace(0.05, 200.0, 40))])
    for d in range(min(max_delay_ticks, len(u) - 2) + 1):
        errs = [error(a, d)[0] for a in grid]
        i = int(np.argmin(errs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        if hi > lo:
            res = minimize_scalar(lambda a, d=d: error(a, d)[0], bounds=(lo, hi),
                                  method="bounded", options={"xatol": 1e-10})
            a = float(res.x) if res.fun < errs[i] else float(grid[i])
        else:
            a = float(grid[i])
        sse, g = error(a, d)
        if best is None or sse < best[0]:
            best = (sse, a, d, g)
    sse, a, d, g = best
    r = y - g * _simulate(u, a, d)
    lag = -dt / math.log(a) if a > 1e-12 else 0.0
    model = ArmModel(gain=g, lag_s=lag, delay_s=d * dt, source=source)
    return Fit(model=model, pole=a, delay_ticks=d,
               rms_error=float(np.sqrt(np.mean(r * r))) / scale,
               max_error=float(np.max(np.abs(r))) / scale)


@dataclass
class Identification:
    """A recorded response and its fit (:func:`identify`)."""

    axis: str
    signal: str
    amplitude: float  # m/s
    dt: float  # s
    u: np.ndarray  # (n,) commanded velocity along the axis, m/s
    y: np.ndarray  # (n,) measured velocity along the axis, m/s (start value removed)
    fit: Fit
    notes: list[str] = field(default_factory=list)


def _input(signal: str, amplitude: float, n: int, dt: float) -> np.ndarray:
    t = np.arange(n) * dt
    if signal == "step":
        return np.full(n, amplitude)
    if signal == "chirp":  # 1 Hz to 60 Hz, linear sweep
        f0, f1, duration = 1.0, 60.0, n * dt
        return amplitude * np.sin(2 * np.pi * (f0 * t + (f1 - f0) * t * t / (2 * duration)))
    raise ValueError(f"signal must be 'step' or 'chirp', got {signal!r}")


def record_response(backend, axis: str = "x", signal: str = "step", amplitude: float = 0.005,
                    settle_ticks: int = 100, ticks: int = 150, seed: int | None = 0):
    """Send a speedL step (or chirp) along ``axis`` and record the measured TCP velocity.

    Parameters
    ----------
    backend : Backend
        Any backend; it is reset (the arm at its start pose) and left at rest, not closed.
    axis : {"x", "y", "z"}
        Base-frame axis of the linear velocity.
    signal : {"step", "chirp"}
    amplitude : float
        Step height or chirp amplitude, m/s.
    settle_ticks : int
        Ticks of zero command before the input, so that the arm is still.
    ticks : int
        Ticks of input recorded.

    Returns
    -------
    u, y : (ticks,) arrays
        Commanded and measured velocity along the axis, m/s (y relative to its value just
        before the input began).
    """
    if axis not in AXES:
        raise ValueError(f"axis must be one of {sorted(AXES)}, got {axis!r}")
    i = AXES[axis]
    zero = np.zeros(6)
    backend.reset(seed)
    for _ in range(settle_ticks):
        backend.command(zero)
    y0 = float(backend.read().tcp_twist[i])
    u = _input(signal, amplitude, ticks, backend.dt)
    y = np.empty(ticks)
    twist = np.zeros(6)
    try:
        for k in range(ticks):
            y[k] = backend.read().tcp_twist[i] - y0  # the read before the command of tick k
            twist[i] = u[k]
            backend.command(twist)
    finally:
        backend.stop()
    return u, y


def identify(backend, axis: str = "x", signal: str = "step", amplitude: float = 0.005,
             ticks: int = 150, seed: int | None = 0, source: str | None = None) -> Identification:
    """Identify R on ``backend`` along ``axis`` (see :func:`record_response`, :func:`fit_lag_delay`).

    The notes say when the step is large enough for the backend's acceleration limit (if it
    reports one in ``info()``) to shape the response: the fit then includes the rate limit.
    """
    u, y = record_response(backend, axis, signal, amplitude, ticks=ticks, seed=seed)
    name = backend.info().get("backend", type(backend).__name__)
    fit = fit_lag_delay(u, y, backend.dt,
                        source=source or f"{name}, {signal} of {1e3 * amplitude:g} mm/s on {axis}")
    notes = []
    acc = backend.info().get("acceleration")
    if acc is not None and amplitude > float(acc) * backend.dt:
        notes.append(f"the step ({amplitude:g} m/s) exceeds what the acceleration limit "
                     f"({acc:g} m/s²) passes in one tick ({float(acc) * backend.dt:g} m/s): "
                     "the fit includes the rate limit")
    return Identification(axis=axis, signal=signal, amplitude=amplitude, dt=backend.dt, u=u,
                          y=y, fit=fit, notes=notes)
