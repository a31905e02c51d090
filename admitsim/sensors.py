"""Sensor models of a simulated backend: noise, bias and drift on the wrist FT sensor and the
tool accelerometer. Pure numpy; one ``np.random.Generator`` per backend, created at reset.

Each tick a reading is ``true + bias + drift + white noise``, in the sensor (tool flange)
frame, where the real sensor's errors arise. The drift is a random walk whose standard
deviation grows as ``drift_per_s * sqrt(t)`` (the ``*_drift_per_s`` fields are in N/sqrt(s),
N·m/sqrt(s), (m/s²)/sqrt(s)).

Defaults (:class:`SensorConf`) against the UR5e datasheet: the FT sensor's
*precision* (repeatability) is 3.5 N and 0.2 N·m, its *accuracy* 4 N and 0.3 N·m. Reading the
precision as a ±3 sigma band gives sigma ≈ 1.2 N and 0.07 N·m; the defaults of 1.0 N and
0.05 N·m are of that order (a UR5e at rest shows about that much sample-to-sample noise at
500 Hz). The accuracy is mostly an offset that ``zeroFtSensor`` removes before a task (the
paper subtracts the sensor offsets), so the default bias and drift are zero; set
``force_bias`` up to ±4 N to study an un-zeroed sensor. The accelerometer has no datasheet
figure; 0.05 m/s² is a typical MEMS noise at 500 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from admitsim.params import param

__all__ = ["BLOCK", "SensorConf", "SensorModel"]


@dataclass
class SensorConf:
    """Sensor model of a simulated backend (``backend.sensor.*``). Defaults from the UR5e
    datasheet (the reasoning is in this module's docstring)."""

    force_noise_std: float = param(1.0, unit="N", ge=0, help="white force noise per axis")
    torque_noise_std: float = param(0.05, unit="N·m", ge=0, help="white torque noise per axis")
    force_bias: list[float] = param([0.0, 0.0, 0.0], unit="N", length=3,
                                    help="force offset, tool frame")
    force_drift_per_s: float = param(0.0, unit="N/√s", ge=0,
                                     help="force random-walk intensity")
    accel_noise_std: float = param(0.05, unit="m/s²", ge=0,
                                   help="white accelerometer noise per axis")
    accel_bias: list[float] = param([0.0, 0.0, 0.0], unit="m/s²", length=3,
                                    help="accelerometer offset, tool frame")
    torque_bias: list[float] = param([0.0, 0.0, 0.0], unit="N·m", length=3,
                                     help="torque offset, tool frame")
    torque_drift_per_s: float = param(0.0, unit="N·m/√s", ge=0,
                                      help="torque random-walk intensity")
    accel_drift_per_s: float = param(0.0, unit="(m/s²)/√s", ge=0,
                                     help="accelerometer random-walk intensity")

#: Ticks of errors drawn at once.
BLOCK = 500


class SensorModel:
    """Noise, bias and random-walk drift of the wrench ``(6,)`` and accelerometer ``(3,)``.

    Parameters
    ----------
    conf : SensorConf
    dt : float
        Sample period, s (the drift's step is ``drift_per_s * sqrt(dt)``).
    """

    def __init__(self, conf: SensorConf, dt: float) -> None:
        self.conf = conf
        self.dt = dt
        c = conf
        self._white = np.array(
            [c.force_noise_std] * 3 + [c.torque_noise_std] * 3 + [c.accel_noise_std] * 3
        )
        self._bias = np.concatenate(
            [c.force_bias, c.torque_bias, c.accel_bias]
        ).astype(float)
        sq = math.sqrt(dt)
        self._walk = sq * np.array(
            [c.force_drift_per_s] * 3
            + [c.torque_drift_per_s] * 3
            + [c.accel_drift_per_s] * 3
        )
        self._has_walk = bool(np.any(self._walk > 0))
        self._rng = np.random.default_rng(0)
        self.reset(self._rng)

    def reset(self, rng: np.random.Generator) -> None:
        """Start over with this generator (drift back to zero)."""
        self._rng = rng
        self._drift = np.zeros(9)
        self._block: list[list[float]] = []  # errors drawn ahead, next one last

    def errors(self) -> list[float]:
        """This tick's errors ``[force (3), torque (3), accelerometer (3)]``, sensor frame, as
        plain floats (the backend adds them to the true values one by one).

        The errors are drawn :data:`BLOCK` ticks at a time (a NumPy call per tick costs more
        than the arithmetic it does), in the generator's order: the sequence is the same as
        one draw of 9 (18 with drift) numbers per tick, so a seed fixes it.
        """
        if not self._block:
            self._draw_block()
        return self._block.pop()

    def _draw_block(self) -> None:
        n = self._rng.standard_normal((BLOCK, 18 if self._has_walk else 9))
        if self._has_walk:
            # drift_t = drift_(t-1) + walk n_t, summed in the same order as tick by tick
            steps = np.vstack([self._drift, self._walk * n[:, 9:]])
            drift = np.cumsum(steps, axis=0)[1:]
            self._drift = drift[-1].copy()
        else:
            drift = self._drift
        err = self._bias + drift + self._white * n[:, :9]
        self._block = err.tolist()[::-1]
