"""Online payload mass estimator and excitation force (paper Eq. 10-13).

Sign convention (see :mod:`admitsim.backends.base`): the wrench is what the tool side exerts
*on the robot*, so a still mass reads ``f_z = -m g``. The paper's ``f`` (Eq. 10) is the force
the sensor exerts on the load, i.e. minus ours. With ``a_z = (p'' - g) . z`` the accelerometer's
vertical specific force (``+g`` at rest), Eq. (12) reads here::

    m_g + m_u = -f_z / a_z            ->   m_u = -f_z / a_z - m_g

and the excitation force of Eq. (13) is ``F_exc = m_u a_z z_hat``: upward, and equal and
opposite to the payload's weight plus inertia, so that it cancels them in Eq. (9).

Two modes:

* ``continuous`` (the paper): the estimate follows every sample. While the held payload still
  rests on the table the table's reaction makes it small or negative, as in the paper's
  Fig. 4.
* ``latched``: the estimate is zero until the payload is carried. From the lift on it follows
  the samples as in ``continuous`` mode while it samples a window in free space
  (``latch_delay_s`` after the lift begins, for ``latch_window_s``); it then latches the
  median of that window (robust to FT spikes and dropouts) and holds it until the gripper
  opens. The window slides on until its spread is at most ``latch_max_std_kg``, so that a
  burst of accelerometer noise or a bump is not latched. A later push on the tool is then felt by the admittance as a force, not absorbed as
  "mass".

Stale samples: a real FT sensor's noise never repeats a reading exactly, so a sample equal to
the previous one is a dropout (a stale value re-sent). It is not fed to the filters; the
estimate and the filtered force hold until fresh samples arrive. Spikes are held out by
:class:`~admitsim.core.filters.OutlierGate`.

Guard: ``a_z`` only approaches zero in free fall. Below ``min_specific_force`` the division is
not made and the last estimate is held. Estimates beyond ``max_mass_kg`` are rejected.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from admitsim.core.filters import MovingAverage, OutlierGate, RunningStats
from admitsim.frames import Z_HAT

__all__ = ["EstimatorOutput", "MassEstimator", "excitation_force", "excitation_force_z"]


def excitation_force(mass_kg: float, specific_force_z: float) -> np.ndarray:
    """Eq. (13): ``F_exc = m_u ((p'' - g) . z) z_hat``, N, base frame."""
    return excitation_force_z(mass_kg, specific_force_z) * Z_HAT


def excitation_force_z(mass_kg: float, specific_force_z: float) -> float:
    """The z component of Eq. (13), the only one it has, N (scalar form for the tick)."""
    return mass_kg * specific_force_z


@dataclass
class EstimatorOutput:
    """What the estimator reports each tick (kept for logging)."""

    mass_kg: float = 0.0  # estimate used for compensation (Eq. 12)
    raw_kg: float = 0.0  # this tick's Eq. (12) value from the filtered signals
    std_kg: float = 0.0  # spread of raw_kg over the spread window
    valid: bool = False  # the guard let this tick's division through
    latched: bool = False


class MassEstimator:
    """Estimates the unknown payload mass ``m_u`` from force and acceleration.

    Parameters
    ----------
    gripper_mass_kg : float
        Known gripper mass ``m_g`` (Eq. 10).
    dt : float
        Control period, s.
    mode : {"continuous", "latched"}
    force_window, accel_window : int
        Moving-average windows, samples.
    min_specific_force : float
        Guard on ``|a_z|``, m/s².
    latch_delay_s, latch_window_s : float
        Latched mode: when and how long to sample after the lift begins, s.
    latch_max_std_kg : float
        Latched mode: the largest spread of the window's estimates that may be latched, kg.
    spread_window : int
        Samples over which ``std_kg`` is computed.
    max_mass_kg : float
        Estimates with ``|m_u|`` above this are rejected.
    force_gate_N, accel_gate_mps2, gate_max_hold : float, float, int
        Outlier gates in front of the moving averages (:class:`OutlierGate`): FT spikes and
        accelerometer glitches are held out of both the estimate and the admittance's force.
    """

    def __init__(
        self,
        gripper_mass_kg: float,
        dt: float,
        mode: str = "continuous",
        force_window: int = 25,
        accel_window: int = 25,
        min_specific_force: float = 2.0,
        latch_delay_s: float = 0.3,
        latch_window_s: float = 0.2,
        latch_max_std_kg: float = 0.03,
        spread_window: int = 100,
        max_mass_kg: float = 10.0,
        force_gate_N: float = 30.0,
        accel_gate_mps2: float = 15.0,
        gate_max_hold: int = 5,
    ) -> None:
        if mode not in ("continuous", "latched"):
            raise ValueError(f"estimator mode must be 'continuous' or 'latched', got {mode!r}")
        self.m_g = float(gripper_mass_kg)
        self.dt = float(dt)
        self.mode = mode
        self.min_specific_force = float(min_specific_force)
        self.max_mass_kg = float(max_mass_kg)
        self._delay_ticks = int(round(latch_delay_s / dt))
        self._window_ticks = max(1, int(round(latch_window_s / dt)))
        self.latch_max_std_kg = float(latch_max_std_kg)
        self._latch_stats = RunningStats(self._window_ticks)
        self.force_gate = OutlierGate(force_gate_N, gate_max_hold)
        self.accel_gate = OutlierGate(accel_gate_mps2, gate_max_hold)
        self._full = max(force_window, accel_window)
        self.force_filter = MovingAverage(force_window, 3)
        self.accel_filter = MovingAverage(accel_window, 3)
        self._stats = RunningStats(spread_window)
        self.reset()

    def reset(self) -> None:
        self.force_gate.reset()
        self.accel_gate.reset()
        self.force_filter.reset()
        self.accel_filter.reset()
        self._stats.reset()
        self.out = EstimatorOutput()
        self._raw = 0.0
        self._last_force = [math.nan, math.nan, math.nan]
        self.stale = 0  # stale samples skipped so far
        self._fresh = 0  # fresh samples since the last stale one
        self._carry_ticks = 0
        self._samples: deque[float] = deque(maxlen=self._window_ticks)
        self._latch_stats.reset()

    def update(self, force_base, accel_base, carrying: bool) -> EstimatorOutput:
        """Take one sample and return the estimate.

        Parameters
        ----------
        force_base : (3,) sequence of float
            Total force the tool side exerts on the robot, base frame, N, *including* the
            gripper's weight and inertia.
        accel_base : (3,) sequence of float
            Accelerometer specific force ``p'' - g``, base frame, m/s².
        carrying : bool
            True while the gripper holds the payload after the grasp (the task knows this);
            starts and stops the latched mode's window.
        """
        out = self.out
        last = self._last_force
        f0, f1, f2 = force_base
        if f0 == last[0] and f1 == last[1] and f2 == last[2]:
            self.stale += 1
            self._fresh = 0
            out.valid = False
            return out
        last[0], last[1], last[2] = f0, f1, f2
        self._fresh += 1
        f = self.force_filter.update(self.force_gate.update(last))
        a = self.accel_filter.update(self.accel_gate.update(accel_base))
        a_z = a[2]
        out.valid = abs(a_z) >= self.min_specific_force
        if out.valid:
            m_u = -f[2] / a_z - self.m_g  # Eq. (12) in this project's sign convention
            if abs(m_u) <= self.max_mass_kg:
                self._raw = m_u
            else:
                out.valid = False
        out.raw_kg = self._raw
        self._stats.update(self._raw)
        out.std_kg = self._stats.std

        if self.mode == "continuous":
            out.mass_kg = self._raw
            return out

        if not carrying:
            # Gripper open, or the payload not yet carried: nothing to compensate.
            if self._carry_ticks:
                self._carry_ticks = 0
                self._samples.clear()
                self._latch_stats.reset()
            out.latched = False
            out.mass_kg = 0.0
            return out
        if not out.latched:
            out.mass_kg = self._raw
            self._carry_ticks += 1
            # Latch only on filters full of fresh samples (not half of them from before a dropout).
            if self._carry_ticks > self._delay_ticks and out.valid and self._fresh >= self._full:
                self._samples.append(self._raw)
                self._latch_stats.update(self._raw)
                if (len(self._samples) == self._window_ticks
                        and self._latch_stats.std <= self.latch_max_std_kg):
                    out.mass_kg = float(np.median(self._samples))
                    out.latched = True
        return out

    @property
    def specific_force_z(self) -> float:
        """Filtered ``(p'' - g) . z``, m/s² (the denominator of Eq. 12)."""
        return self.accel_filter.value[2]

    @property
    def force_filtered(self) -> list[float]:
        """Filtered total force on the robot, base frame, N (a list, updated in place)."""
        return self.force_filter.value
