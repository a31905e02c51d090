"""Trial metrics: RMSE of Eq. (15), sag, mass-estimate statistics. Pure numpy on logged arrays.

The critical segment is the ``steps`` control steps that begin when the payload is lifted
(the tick at which the waypoint after the grasp becomes the reference).

The paper's Eq. (15) takes the error ``p_a,z - p_0,z`` with a static reference. Between two
waypoints the reference jumps by the whole lift (about 0.2 m), and the spring's step response
toward it would then dominate the RMSE and make it a measure of how fast K moves the arm, not of
payload sag. So two errors are computed over the same segment:

* ``rmse_z``: ``p_a,z - p_ref,z`` where ``p_ref`` is the same admittance rule run beside the
  real one with no external force (the response the task asks for). It isolates what the
  payload, the contacts and the compensation do, and equals Eq. (15) once ``p_ref`` has
  settled on ``p_0``.
* ``rmse_z_p0``: Eq. (15) taken literally, ``p_a,z - p_0,z``, for comparison.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mass_stats", "rmse", "sag", "segment"]


def segment(start: int | None, steps: int, n: int) -> slice | None:
    """Index slice of ``steps`` samples from ``start``; None when there is no start."""
    if start is None or start >= n:
        return None
    return slice(start, min(start + steps, n))


def rmse(error: np.ndarray) -> float:
    """Root mean square of an error signal (Eq. 15); NaN for an empty one."""
    error = np.asarray(error, dtype=float)
    if error.size == 0:
        return math.nan
    return float(np.sqrt(np.mean(error * error)))


def sag(p0_z: np.ndarray, tcp_z: np.ndarray) -> float:
    """Mean height of the TCP below the reference, m (positive = sagging)."""
    if len(p0_z) == 0:
        return math.nan
    return float(np.mean(np.asarray(p0_z) - np.asarray(tcp_z)))


def mass_stats(mass_kg: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of a mass-estimate segment, kg."""
    mass_kg = np.asarray(mass_kg, dtype=float)
    if mass_kg.size == 0:
        return math.nan, math.nan
    return float(np.mean(mass_kg)), float(np.std(mass_kg))
