"""O(1) filters of the control tick: moving averages, windowed statistics, an outlier gate, and
the force conditioner that chains them.

They work on plain Python floats: at three components, a float expression costs a fraction of
a NumPy call, and the whole control tick must fit well inside the real robot's 2 ms (see
``python -m runners.bench``). Vectors go in as any sequence of floats and come out as lists.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["ForceConditioner", "MovingAverage", "OutlierGate", "RunningStats"]

#: Running sums are recomputed from their buffer once every this many wraps of the ring, so
#: floating-point round-off cannot accumulate (and the cost of recomputing stays off the p99).
_RESUM_WRAPS = 64


class MovingAverage:
    """Moving average over the last ``window`` samples of a ``dim``-vector, O(1) per sample.

    A running sum is kept and corrected by the sample that leaves the ring buffer. Until the
    window has filled, the mean is over the samples seen so far. Its group delay is
    ``(window - 1) / 2`` samples. :attr:`value` is the current mean (a list, updated in place).
    """

    def __init__(self, window: int, dim: int = 3) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window, self.dim = int(window), int(dim)
        self.reset()

    def reset(self) -> None:
        self._buf = [0.0] * (self.window * self.dim)
        self._sum = [0.0] * self.dim
        self._i = 0
        self._n = 0
        self._wraps = 0
        self.value = [0.0] * self.dim

    def update(self, x: Sequence[float]) -> list[float]:
        """Add one sample and return the current mean (the same list object each call)."""
        buf, s, v, d = self._buf, self._sum, self.value, self.dim
        j = self._i * d
        if self._n < self.window:
            self._n += 1
        inv = 1.0 / self._n
        if d == 3:
            x0, x1, x2 = x
            s0 = s[0] + x0 - buf[j]
            s1 = s[1] + x1 - buf[j + 1]
            s2 = s[2] + x2 - buf[j + 2]
            buf[j], buf[j + 1], buf[j + 2] = x0, x1, x2
            s[0], s[1], s[2] = s0, s1, s2
            v[0], v[1], v[2] = s0 * inv, s1 * inv, s2 * inv
        else:
            for k in range(d):
                s[k] += x[k] - buf[j + k]
                buf[j + k] = x[k]
                v[k] = s[k] * inv
        self._i += 1
        if self._i == self.window:
            self._i = 0
            self._wraps += 1
            if self._wraps % _RESUM_WRAPS == 0:
                for k in range(d):
                    s[k] = math.fsum(buf[k::d])
        return v


class RunningStats:
    """Mean and standard deviation of a scalar over the last ``window`` samples, O(1)."""

    def __init__(self, window: int) -> None:
        self.window = int(window)
        self.reset()

    def reset(self) -> None:
        self._buf = [0.0] * self.window
        self._i = 0
        self._n = 0
        self._wraps = 0
        self._s = 0.0
        self._s2 = 0.0

    def update(self, x: float) -> None:
        i = self._i
        old = self._buf[i]
        if self._n == self.window:
            self._s += x - old
            self._s2 += x * x - old * old
        else:
            self._n += 1
            self._s += x
            self._s2 += x * x
        self._buf[i] = x
        i += 1
        if i == self.window:
            i = 0
            self._wraps += 1
            if self._wraps % _RESUM_WRAPS == 0:
                self._s = math.fsum(self._buf)
                self._s2 = math.fsum(v * v for v in self._buf)
        self._i = i

    @property
    def mean(self) -> float:
        return self._s / self._n if self._n else 0.0

    @property
    def std(self) -> float:
        if self._n < 2:
            return 0.0
        m = self._s / self._n
        var = self._s2 / self._n - m * m
        return math.sqrt(var) if var > 0.0 else 0.0


class OutlierGate:
    """Replaces isolated outliers of a 3-vector signal by the last good sample.

    A sample farther than ``threshold`` (Euclidean) from the last accepted one is an outlier
    and is replaced by it (sample and hold), unless ``max_hold`` outliers have come in a row:
    then the signal has really changed (a contact, a grasp) and the sample is accepted. A
    one-tick FT spike therefore never reaches the moving averages, while a real step is
    followed ``max_hold`` ticks late. ``max_hold = 0`` disables the gate.
    """

    def __init__(self, threshold: float, max_hold: int = 5) -> None:
        self.threshold = float(threshold)
        self.max_hold = int(max_hold)
        self.reset()

    def reset(self) -> None:
        self._last = [0.0, 0.0, 0.0]
        self._primed = False
        self._held = 0
        self.rejected = 0  # outliers replaced so far

    def update(self, x: Sequence[float]) -> list[float]:
        """Return the sample to use: ``x`` (as a list), or the last good sample."""
        x0, x1, x2 = x
        last = self._last
        if self._primed and self._held < self.max_hold:
            d0, d1, d2 = x0 - last[0], x1 - last[1], x2 - last[2]
            if d0 * d0 + d1 * d1 + d2 * d2 > self.threshold * self.threshold:
                self._held += 1
                self.rejected += 1
                return last
        self._held = 0
        self._primed = True
        last[0], last[1], last[2] = x0, x1, x2
        return last


class ForceConditioner:
    """The paper's one shared filter: FT force and accelerometer in, smoothed signals out.

    "The smoothed force ... [is] fed into the admittance controller and mass estimator"
    (paper Sec. 3): one conditioner serves both, so the admittance's ``F_ext`` (Eq. 7) and the
    estimator's ``f`` (Eq. 10) are the same numbers. The controller owns it; the estimator only
    sees its output (:class:`admitsim.core.estimator.EstimatorSample`).

    Each sample goes through three stages:

    1. Stale samples: a real FT sensor's noise never repeats a reading exactly, so a force
       equal to the previous one is a dropout (a stale value re-sent). It is not fed to the
       filters: :attr:`force` and :attr:`specific_force` hold, and :attr:`fresh` is False.
    2. Outlier gates (:class:`OutlierGate`) on force and acceleration: one-tick FT spikes and
       accelerometer glitches are replaced by the last good sample.
    3. Moving averages (:class:`MovingAverage`) of ``force_window`` and ``accel_window``
       samples.

    Parameters
    ----------
    force_window, accel_window : int
        Moving-average windows, samples.
    force_gate_N : float
        Outlier gate on the force, N (Euclidean jump from the last good sample).
    accel_gate_mps2 : float
        Outlier gate on the specific force, m/s².
    gate_max_hold : int
        Outliers in a row after which a jump is believed (0: gates off).

    Attributes
    ----------
    force : (3,) list of float
        Filtered force the tool side exerts on the robot, base frame, N (updated in place;
        :meth:`reset` makes a new list).
    specific_force : (3,) list of float
        Filtered accelerometer specific force ``p'' - g``, base frame, m/s².
    fresh : bool
        The last sample was new (not stale).
    settled : bool
        Both moving averages hold only samples taken since the last stale one: their windows
        are full of fresh data, not half of it from before a dropout.
    stale : int
        Stale samples skipped since :meth:`reset`.
    """

    def __init__(self, force_window: int, accel_window: int, force_gate_N: float,
                 accel_gate_mps2: float, gate_max_hold: int) -> None:
        self.force_gate = OutlierGate(force_gate_N, gate_max_hold)
        self.accel_gate = OutlierGate(accel_gate_mps2, gate_max_hold)
        self.force_filter = MovingAverage(force_window, 3)
        self.accel_filter = MovingAverage(accel_window, 3)
        self._full = max(int(force_window), int(accel_window))
        self.reset()

    @classmethod
    def from_conf(cls, conf) -> ForceConditioner:
        """The conditioner of an :class:`admitsim.core.estimator.EstimatorConf` (its filter
        keys: ``force_window``, ``accel_window``, ``force_gate_N``, ``accel_gate_mps2``,
        ``gate_max_hold``)."""
        return cls(conf.force_window, conf.accel_window, conf.force_gate_N,
                   conf.accel_gate_mps2, conf.gate_max_hold)

    def reset(self) -> None:
        self.force_gate.reset()
        self.accel_gate.reset()
        self.force_filter.reset()
        self.accel_filter.reset()
        self.force = self.force_filter.value
        self.specific_force = self.accel_filter.value
        self._last = [math.nan, math.nan, math.nan]  # NaN: the first sample is never stale
        self.fresh = False
        self.settled = False
        self.stale = 0
        self._run = 0  # fresh samples since the last stale one

    def update(self, force: Sequence[float], specific_force: Sequence[float]) -> bool:
        """Take one sample; return :attr:`fresh`.

        Parameters
        ----------
        force : (3,) sequence of float
            Force on the robot, base frame, N, as read (including the gripper's weight).
        specific_force : (3,) sequence of float
            Accelerometer ``p'' - g``, base frame, m/s².
        """
        last = self._last
        f0, f1, f2 = force
        if f0 == last[0] and f1 == last[1] and f2 == last[2]:
            self.stale += 1
            self._run = 0
            self.fresh = self.settled = False
            return False
        last[0], last[1], last[2] = f0, f1, f2
        self._run += 1
        self.force_filter.update(self.force_gate.update(last))
        self.accel_filter.update(self.accel_gate.update(specific_force))
        self.fresh = True
        self.settled = self._run >= self._full
        return True
