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

__all__ = ["METRIC_COLUMNS", "mass_stats", "rmse", "sag", "segment", "trial_metrics"]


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


#: The time-series columns :func:`trial_metrics` reads.
METRIC_COLUMNS = ("t_s", "carrying", "pa_z_m", "pref_z_m", "p0_z_m", "tcp_z_m", "mass_est_kg")

#: Length of the window over which the sag is averaged, s.
SAG_WINDOW_S = 0.5


def trial_metrics(data: dict, settle_s: float = 1.0, rmse_steps: int = 500) -> dict:
    """The metrics of one trial from its time series (column name -> array).

    * ``rmse_z_mm``, ``rmse_z_p0_mm``: Eq. (15) over the ``rmse_steps`` ticks from the lift
      (see the module docstring for the two references).
    * ``sag_mm``: mean of ``p0_z - tcp_z`` over the 0.5 s that end ``settle_s`` after the lift,
      or end when the payload is released if that comes first (the waypoints after the lift
      share its height, so the z offset is the sag all along).
    * ``mass_estimate_kg``, ``mass_estimate_std_kg``: mean and std of the estimate from 0.5 s
      after the lift until the payload is released (or the data ends).
    * ``t_lift_s``: time the lift began (None if the trial never got there).

    Everything is NaN when the trial ended before the segment it needs.
    """
    nan = math.nan
    out = {"t_lift_s": nan, "sag_mm": nan, "rmse_z_mm": nan, "rmse_z_p0_mm": nan,
           "mass_estimate_kg": nan, "mass_estimate_std_kg": nan}
    if not data or len(data.get("t_s", ())) == 0:
        return out
    t = np.asarray(data["t_s"])
    carrying = np.asarray(data["carrying"], dtype=bool)
    lift = np.flatnonzero(carrying)
    if lift.size == 0:
        return out
    i0 = int(lift[0])
    t_lift = float(t[i0])
    out["t_lift_s"] = t_lift
    seg = segment(i0, rmse_steps, len(t))
    pa_z = np.asarray(data["pa_z_m"])
    out["rmse_z_mm"] = 1000.0 * rmse(pa_z[seg] - np.asarray(data["pref_z_m"])[seg])
    out["rmse_z_p0_mm"] = 1000.0 * rmse(pa_z[seg] - np.asarray(data["p0_z_m"])[seg])
    # The carried stretch: from the lift to the first tick the payload is no longer carried.
    after = np.flatnonzero(~carrying[i0:])
    i_end = i0 + int(after[0]) if after.size else len(t)
    rel = t[i0:i_end] - t_lift
    end = min(settle_s, float(rel[-1])) if rel.size else 0.0
    if end >= SAG_WINDOW_S:
        idx = np.flatnonzero((rel >= end - SAG_WINDOW_S) & (rel <= end)) + i0
        out["sag_mm"] = 1000.0 * sag(np.asarray(data["p0_z_m"])[idx], np.asarray(data["tcp_z_m"])[idx])
    est = np.flatnonzero(rel >= 0.5) + i0
    if est.size:
        out["mass_estimate_kg"], out["mass_estimate_std_kg"] = mass_stats(
            np.asarray(data["mass_est_kg"])[est])
    return out
