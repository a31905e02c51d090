"""O(1) moving-average filters on vectors (the paper's smoothing of force and acceleration)."""

from __future__ import annotations

import numpy as np

__all__ = ["MovingAverage", "OutlierGate", "RunningStats"]


class MovingAverage:
    """Moving average over the last ``window`` samples of a ``(dim,)`` signal, O(1) per sample.

    A running sum is kept and corrected by the sample that leaves the ring buffer. To keep
    floating-point round-off from accumulating over long trials, the sum is recomputed from the
    buffer once per wrap of the ring. Until the window has filled, the mean is over the samples
    seen so far. Its group delay is ``(window - 1) / 2`` samples.
    """

    def __init__(self, window: int, dim: int = 3) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window, self.dim = int(window), int(dim)
        self.reset()

    def reset(self) -> None:
        self._buf = np.zeros((self.window, self.dim))
        self._sum = np.zeros(self.dim)
        self._i = 0
        self._n = 0
        self.value = np.zeros(self.dim)

    def update(self, x: np.ndarray) -> np.ndarray:
        """Add one sample and return the current mean (the same array object each call)."""
        i = self._i
        self._sum += x - self._buf[i]
        self._buf[i] = x
        i += 1
        if i == self.window:
            i = 0
            np.sum(self._buf, axis=0, out=self._sum)
        self._i = i
        if self._n < self.window:
            self._n += 1
        np.divide(self._sum, self._n, out=self.value)
        return self.value


class RunningStats:
    """Mean and standard deviation of a scalar over the last ``window`` samples, O(1)."""

    def __init__(self, window: int) -> None:
        self.window = int(window)
        self.reset()

    def reset(self) -> None:
        self._buf = [0.0] * self.window
        self._i = 0
        self._n = 0
        self._s = 0.0
        self._s2 = 0.0

    def update(self, x: float) -> None:
        old = self._buf[self._i]
        if self._n == self.window:
            self._s -= old
            self._s2 -= old * old
        else:
            self._n += 1
        self._buf[self._i] = x
        self._s += x
        self._s2 += x * x
        self._i += 1
        if self._i == self.window:
            self._i = 0
            self._s = float(sum(self._buf[: self._n]))
            self._s2 = float(sum(v * v for v in self._buf[: self._n]))

    @property
    def mean(self) -> float:
        return self._s / self._n if self._n else 0.0

    @property
    def std(self) -> float:
        if self._n < 2:
            return 0.0
        var = self._s2 / self._n - (self._s / self._n) ** 2
        return float(np.sqrt(max(var, 0.0)))


class OutlierGate:
    """Replaces isolated outliers of a ``(dim,)`` signal by the last good sample.

    A sample farther than ``threshold`` (Euclidean) from the last accepted one is an outlier
    and is replaced by it (sample and hold), unless ``max_hold`` outliers have come in a row:
    then the signal has really changed (a contact, a grasp) and the sample is accepted. A
    one-tick FT spike therefore never reaches the moving averages, while a real step is
    followed ``max_hold`` ticks late. ``max_hold = 0`` disables the gate.
    """

    def __init__(self, threshold: float, max_hold: int = 5, dim: int = 3) -> None:
        self.threshold = float(threshold)
        self.max_hold = int(max_hold)
        self.dim = dim
        self.reset()

    def reset(self) -> None:
        self._last = np.zeros(self.dim)
        self._primed = False
        self._held = 0
        self.rejected = 0  # outliers replaced so far

    def update(self, x: np.ndarray) -> np.ndarray:
        """Return the sample to use (``x`` itself, or the last good sample)."""
        if self._primed and self._held < self.max_hold:
            d = x - self._last
            if d @ d > self.threshold * self.threshold:
                self._held += 1
                self.rejected += 1
                return self._last
        self._held = 0
        self._primed = True
        self._last[:] = x
        return self._last
