"""Trial metrics: RMSE of Eq. (16), sag, mass-estimate statistics. Pure numpy on logged arrays.

The critical segment is the ``steps`` control steps that begin when the payload is lifted
(the tick at which the waypoint after the grasp becomes the reference).

The paper's Eq. (16) takes the error ``p_a,z - p_0,z`` with a static reference. Between two
waypoints the reference jumps by the whole lift (about 0.2 m), and the spring's step response
toward it would then dominate the RMSE and make it a measure of how fast K moves the arm, not of
payload sag. So two errors are computed over the same segment:

* ``rmse_z``: ``p_a,z - p_ref,z`` where ``p_ref`` is the same admittance rule run beside the
  real one with no external force (the response the task asks for). It isolates what the
  payload, the contacts and the compensation do, and equals Eq. (16) once ``p_ref`` has
  settled on ``p_0``.
* ``rmse_z_p0``: Eq. (16) taken literally, ``p_a,z - p_0,z``, for comparison.

A run's ``metrics.json`` (these, with its setting and how it ended) is assembled in one place,
:func:`admitsim.summary.run_metrics`, which the trial and the aggregator both call.

Compliance (past the paper: pushes of :mod:`admitsim.disturbances`, which also times them, and
the contact scenario's ``task.contact_waypoints``). ``metrics.json`` has ``pushes``, a list
with one entry per configured push (:func:`push_metrics`):

* A push's *rows* are the ticks at which it acts; its *steady part* is the last 30 % of them
  (:data:`STEADY_FRACTION`; for a ``half_sine``, which has no steady end, the middle 30 %
  around its peak). ``d`` is the TCP's displacement from the *pose before the push*: the mean
  TCP position over the 0.1 s before its first row, base frame.
* ``force_N`` (3): the push's configured peak force, base frame, N; ``F_hat`` its direction.
* ``displacement_mm`` (3): the mean of ``d`` over the steady part, mm.
* ``stiffness_N_per_m``: ``|F| / |d_steady . F_hat|``, the stiffness the arm shows along the
  push, N/m (an admittance spring shows K; an arm that does not yield, far more; None if it
  did not move along the push at all).
* ``peak_displacement_mm``: the largest ``d . F_hat`` while the push acts, mm.
* ``return_error_mm``: ``|d|`` 1 s after the push's last row, mm (None when the run ended, or
  the reference moved on, by then).
* ``peak_force_N``: the largest change of the conditioned external force along the push,
  ``(F_ext - F_ext,before) . F_hat`` (the ``fext_*`` columns: what the admittance felt;
  ``F_ext,before`` its mean over the same 0.1 s as the pose before), N.
* ``mass_estimate_kg``: the mean estimate over the steady part (a push absorbed as "mass"
  shows here).
* ``t_start_s``, ``t_end_s``: the times of the push's first and last rows, s.
* ``source``: ``configured`` (a push of the run's config: its force and rows are known) or
  ``detected`` (found in the readings by :func:`detect_pushes`, as on a real robot, where a
  person pushes: its rows and force are estimated from the conditioned external force).

and, for the contact scenario (:func:`contact_metrics`, None without a contact waypoint):

* ``contact_force_peak_N``, ``contact_force_steady_N``: while the first contact waypoint is
  the reference, the largest conditioned ``F_ext,z`` and its mean over the steady part (the
  last 30 %), N; the surface pushing the gripper up is positive. An admittance arm sent
  ``d`` below a rigid surface presses with ``K d`` once still.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from admitsim.core.sequencer import Phase
from admitsim.frames import G

__all__ = ["COMPLIANCE_COLUMNS", "METRIC_COLUMNS", "ROTATION_COLUMNS", "STEADY_FRACTION",
           "com_estimate", "contact_metrics", "detect_pushes", "mass_stats", "orientation_sag_deg", "overshoot",
           "push_metrics", "rmse", "sag", "segment", "spring_sag_mm", "steady_slice",
           "task_time", "time_at_cap", "tracking_lag", "tracking_metrics", "trial_metrics"]


def segment(start: int | None, steps: int, n: int) -> slice | None:
    """Index slice of ``steps`` samples from ``start``; None when there is no start."""
    if start is None or start >= n:
        return None
    return slice(start, min(start + steps, n))


def rmse(error: np.ndarray) -> float:
    """Root mean square of an error signal (Eq. 16); NaN for an empty one."""
    error = np.asarray(error, dtype=float)
    if error.size == 0:
        return math.nan
    return float(np.sqrt(np.mean(error * error)))


def sag(p0_z: np.ndarray, tcp_z: np.ndarray) -> float:
    """Mean height of the TCP below the reference, m (positive = sagging)."""
    if len(p0_z) == 0:
        return math.nan
    return float(np.mean(np.asarray(p0_z) - np.asarray(tcp_z)))


def orientation_sag_deg(orient_err_rad: np.ndarray) -> float:
    """Steady orientation error, degrees: the angle of the mean rotation vector of the rows
    ``(n, 3)`` of ``log(R_tcp R_ref^T)`` (rad, base frame). The mean of the vector, not of its
    norm, so the sensor's noise averages out as it does in :func:`sag`. NaN when empty."""
    e = np.asarray(orient_err_rad, dtype=float)
    if not len(e):
        return math.nan
    return float(np.degrees(np.linalg.norm(e.mean(axis=0))))


def com_estimate(data: dict, rows: slice) -> tuple[list | None, list | None]:
    """The last centre-of-mass estimate among ``rows`` (the carried stretch) of the ``com_*``
    columns: ``(r, r_std)``, tool frame, m, each a list of 3 with None for a non-finite
    component, or ``(None, None)`` when no row has one."""
    r = np.column_stack([np.asarray(data[c], dtype=float)[rows]
                         for c in ("com_x_m", "com_y_m", "com_z_m")])
    have = np.flatnonzero(np.all(np.isfinite(r), axis=1))
    if not have.size:
        return None, None
    j = int(have[-1])
    std = np.column_stack([np.asarray(data[c], dtype=float)[rows][j:j + 1]
                           for c in ("com_std_x_m", "com_std_y_m", "com_std_z_m")])[0]
    return [float(v) for v in r[j]], [float(v) if math.isfinite(v) else None for v in std]


def spring_sag_mm(mass_kg, k_n_per_m):
    """Static sag of the virtual spring under a payload with no compensation, mm: m g / K
    (Eq. 6). 49.0 mm for 1.5 kg at K = 300 N/m. Scalars or arrays."""
    return 1000.0 * np.asarray(mass_kg, dtype=float) * G / np.asarray(k_n_per_m, dtype=float)


def mass_stats(mass_kg: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of a mass-estimate segment, kg."""
    mass_kg = np.asarray(mass_kg, dtype=float)
    if mass_kg.size == 0:
        return math.nan, math.nan
    return float(np.mean(mass_kg)), float(np.std(mass_kg))


def tracking_lag(p_a: np.ndarray, p_tcp: np.ndarray) -> float:
    """Largest ``|p_a - p_tcp|`` over a run, m: how far the arm was from the admittance it
    was told to follow. ``p_a``, ``p_tcp``: ``(n, 3)``, base frame, m. NaN when empty."""
    d = np.asarray(p_a, dtype=float) - np.asarray(p_tcp, dtype=float)
    return float(np.sqrt(np.max(np.sum(d * d, axis=1)))) if len(d) else math.nan


def time_at_cap(v_cmd: np.ndarray, speed_cap: float, dt: float) -> float:
    """Time the linear command spent at the speed cap, s: ticks with ``|v_cmd| >= speed_cap``
    (to a relative 1e-9, the cap's own rounding) times the period ``dt`` (s). ``v_cmd``:
    ``(n, 3)``, m/s."""
    v = np.asarray(v_cmd, dtype=float)
    if not len(v):
        return 0.0
    speed = np.sqrt(np.sum(v * v, axis=1))
    return float(np.count_nonzero(speed >= speed_cap * (1.0 - 1e-9)) * dt)


#: Coordinate changes smaller than this between waypoints are not a move along that axis
#: (so that the start's sub-millimetre offset from waypoint 1 defines no direction), m.
MOVE_MIN_M = 1e-3


def overshoot(p_a: np.ndarray, index: np.ndarray, waypoints, p_start) -> float:
    """Largest overshoot of ``p_a`` past a waypoint along the move toward it, m (0 if none).

    Per axis: while waypoint ``w`` is the target, its coordinate was last approached from
    one side (the sign of the last change of that coordinate, of at least
    :data:`MOVE_MIN_M`, along ``p_start``, waypoint 1, ..., waypoint ``w``); the overshoot
    is how far ``p_a`` is past it on the other side. A coordinate that later waypoints keep
    (the lift's height on the way to the shelf) is watched until it changes, so the lift's
    overshoot counts while the arm already moves in x; a target further along the same
    direction ends the previous one's overshoot (passing it is progress, not overshoot).

    Parameters
    ----------
    p_a : (n, 3) array
        Admittance position, base frame, m.
    index : (n,) int array
        0-based index of the target waypoint at each tick.
    waypoints : (w, 3) array-like
        The task's waypoints, base frame, m.
    p_start : (3,) array-like
        Where the run began (the first TCP position), m.
    """
    pa = np.asarray(p_a, dtype=float)
    if not len(pa):
        return math.nan
    wp = np.asarray(waypoints, dtype=float)
    # direction[w, j]: the side from which coordinate j of waypoint w was last approached.
    direction = np.zeros_like(wp)
    prev, last = np.asarray(p_start, dtype=float), np.zeros(3)
    for w in range(len(wp)):
        step = wp[w] - prev
        moved = np.abs(step) >= MOVE_MIN_M
        last = np.where(moved, np.sign(step), last)
        direction[w] = last
        prev = np.where(moved, wp[w], prev)
    idx = np.asarray(index, dtype=int)
    past = direction[idx] * (pa - wp[idx])
    return float(max(0.0, np.max(past)))


def task_time(t_s: np.ndarray, phase: np.ndarray, done: int) -> float:
    """Time from the first tick to the first tick in phase ``done``, s (NaN: never done)."""
    hit = np.flatnonzero(np.asarray(phase) == done)
    return float(t_s[hit[0]] - t_s[0]) if hit.size else math.nan


#: The time-series columns :func:`tracking_metrics` reads.
TRACKING_COLUMNS = ("waypoint", "phase", "pa_x_m", "pa_y_m", "tcp_x_m", "tcp_y_m",
                    "vcmd_x_mps", "vcmd_y_mps", "vcmd_z_mps")


def tracking_metrics(data: dict, waypoints, speed_cap: float) -> dict:
    """How well the arm followed the admittance, from a run's time series.

    * ``max_tracking_lag_mm``: :func:`tracking_lag`, the largest ``|p_a - p_tcp|``.
    * ``overshoot_mm``: :func:`overshoot`, the largest overshoot of ``p_a`` past a waypoint.
    * ``time_at_speed_cap_s``: :func:`time_at_cap` at ``speed_cap`` (m/s, the backend's).
    * ``task_time_s``: :func:`task_time`, from the start until the task is done (NaN when it
      was not: a failed run has no task time).

    ``data`` maps column names to arrays (:data:`METRIC_COLUMNS`); ``waypoints`` are the
    task's, base frame, m. Everything is NaN for an empty run.
    """
    nan = math.nan
    out = {"max_tracking_lag_mm": nan, "overshoot_mm": nan, "time_at_speed_cap_s": nan,
           "task_time_s": nan}
    if not data or len(data.get("t_s", ())) == 0:
        return out
    t = np.asarray(data["t_s"], dtype=float)
    pa = np.column_stack([data["pa_x_m"], data["pa_y_m"], data["pa_z_m"]])
    tcp = np.column_stack([data["tcp_x_m"], data["tcp_y_m"], data["tcp_z_m"]])
    vcmd = np.column_stack([data["vcmd_x_mps"], data["vcmd_y_mps"], data["vcmd_z_mps"]])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    out["max_tracking_lag_mm"] = 1000.0 * tracking_lag(pa, tcp)
    out["overshoot_mm"] = 1000.0 * overshoot(pa, np.asarray(data["waypoint"]) - 1, waypoints,
                                             tcp[0])
    out["time_at_speed_cap_s"] = time_at_cap(vcmd, speed_cap, dt)
    out["task_time_s"] = task_time(t, data["phase"], int(Phase.DONE))
    return out


#: The time-series columns :func:`push_metrics` and :func:`contact_metrics` read.
COMPLIANCE_COLUMNS = ("t_s", "waypoint", "phase", "tcp_x_m", "tcp_y_m", "tcp_z_m", "fext_x_N",
                      "fext_y_N", "fext_z_N", "mass_est_kg")

#: The time-series columns of the orientation metrics (:func:`trial_metrics`).
ROTATION_COLUMNS = ("oerr_x_rad", "oerr_y_rad", "oerr_z_rad", "com_x_m", "com_y_m", "com_z_m",
                    "com_std_x_m", "com_std_y_m", "com_std_z_m", "tauext_x_Nm", "tauext_y_Nm",
                    "tauext_z_Nm")

#: The time-series columns :func:`trial_metrics`, :func:`tracking_metrics` and the compliance
#: metrics read (each once).
METRIC_COLUMNS = tuple(dict.fromkeys(("t_s", "carrying", "pa_z_m", "pref_z_m", "p0_z_m",
                                      "tcp_z_m", "mass_est_kg") + TRACKING_COLUMNS
                                     + COMPLIANCE_COLUMNS + ROTATION_COLUMNS))

#: Length of the window over which the sag is averaged, s.
SAG_WINDOW_S = 0.5


def trial_metrics(data: dict, settle_s: float = 1.0, rmse_steps: int = 500,
                  k_rot: Sequence[float] | None = None) -> dict:
    """The metrics of one trial from its time series (column name -> array).

    * ``rmse_z_mm``, ``rmse_z_p0_mm``: Eq. (16) over the ``rmse_steps`` ticks from the lift
      (see the module docstring for the two references).
    * ``sag_mm``: mean of ``p0_z - tcp_z`` over the 0.5 s that end ``settle_s`` after the lift,
      or end when the payload is released if that comes first (the waypoints after the lift
      share its height, so the z offset is the sag all along).
    * ``mass_estimate_kg``, ``mass_estimate_std_kg``: mean and std of the estimate from 0.5 s
      after the lift until the payload is released (or the data ends).
    * ``t_lift_s``: time the lift began (None if the trial never got there).
    * ``orientation_sag_deg``: the orientation analogue of ``sag_mm``, over the same window:
      the angle of the mean of ``log(R_tcp R_ref^T)`` (the ``oerr_*`` columns, base frame),
      degrees (a payload's gravity torque turns the wrist by ``tau / K_r`` under a rotational
      admittance; the proportional hold leaves a fraction of a degree).
    * ``orientation_sag_expected_deg`` (with ``k_rot``, the rotational stiffness per axis,
      N·m/rad): what the rotational spring alone predicts over the same window, the angle of
      the mean conditioned torque at the TCP (gripper removed, the ``tauext_*`` columns) over
      ``k_rot`` per axis: the sag without torque compensation (with it, the measured sag is
      to be compared with zero).
    * ``com_estimate_m``, ``com_estimate_std_m``: the payload's estimated centre of mass from
      the TCP and its standard errors, tool frame, m, as last estimated while carrying (lists
      of 3, a component not observed is None; NaN, None in ``metrics.json``, without an
      estimate: ``rot.mode=hold`` makes none).

    Everything is NaN when the trial ended before the segment it needs: the RMSE when fewer
    than ``rmse_steps`` ticks follow the lift, the sag and the orientation sag when the data
    ends while carrying before ``settle_s`` (an interrupted or cut-short trial); the mass
    estimate is taken over what there is.
    """
    nan = math.nan
    out = {"t_lift_s": nan, "sag_mm": nan, "rmse_z_mm": nan, "rmse_z_p0_mm": nan,
           "mass_estimate_kg": nan, "mass_estimate_std_kg": nan, "orientation_sag_deg": nan,
           "com_estimate_m": nan, "com_estimate_std_m": nan,
           "orientation_sag_expected_deg": nan}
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
    if seg.stop - seg.start == rmse_steps:  # a trial stopped sooner has no Eq. (16) value
        out["rmse_z_mm"] = 1000.0 * rmse(pa_z[seg] - np.asarray(data["pref_z_m"])[seg])
        out["rmse_z_p0_mm"] = 1000.0 * rmse(pa_z[seg] - np.asarray(data["p0_z_m"])[seg])
    # The carried stretch: from the lift to the first tick the payload is no longer carried.
    after = np.flatnonzero(~carrying[i0:])
    released = after.size > 0
    i_end = i0 + int(after[0]) if released else len(t)
    rel = t[i0:i_end] - t_lift
    end = min(settle_s, float(rel[-1])) if rel.size else 0.0
    # The sag's window ends settle_s after the lift, or at the release; a trial that stopped
    # (interrupted, max_duration_s) while carrying, before settle_s, has not settled.
    settled = released or (rel.size > 0 and float(rel[-1]) >= settle_s - 1e-9)
    if settled and end >= SAG_WINDOW_S:
        idx = np.flatnonzero((rel >= end - SAG_WINDOW_S) & (rel <= end)) + i0
        out["sag_mm"] = 1000.0 * sag(np.asarray(data["p0_z_m"])[idx],
                                     np.asarray(data["tcp_z_m"])[idx])
        if "oerr_x_rad" in data:
            out["orientation_sag_deg"] = orientation_sag_deg(np.column_stack(
                [np.asarray(data[c], dtype=float)[idx] for c in ROTATION_COLUMNS[:3]]))
        if k_rot is not None and "tauext_x_Nm" in data:
            tau = np.column_stack([np.asarray(data[c], dtype=float)[idx]
                                   for c in ("tauext_x_Nm", "tauext_y_Nm", "tauext_z_Nm")])
            out["orientation_sag_expected_deg"] = orientation_sag_deg(
                tau / np.asarray(k_rot, dtype=float))
    if "com_x_m" in data:
        r, r_std = com_estimate(data, slice(i0, i_end))
        if r is not None:
            out["com_estimate_m"], out["com_estimate_std_m"] = r, r_std
    est = np.flatnonzero(rel >= 0.5) + i0
    if est.size:
        out["mass_estimate_kg"], out["mass_estimate_std_kg"] = mass_stats(
            np.asarray(data["mass_est_kg"])[est])
    return out


# ---------------------------------------------------------------------------------------------
# Compliance: pushes and contacts (the definitions are in the module docstring)
# ---------------------------------------------------------------------------------------------

#: The fraction of a push (or a contact) at its end that is its steady part.
STEADY_FRACTION = 0.3
#: The pose before a push is the mean TCP position over this long before it, s.
BEFORE_PUSH_S = 0.1
#: The return error is taken this long after a push's last row, s.
RETURN_S = 1.0


def steady_slice(n: int, centred: bool = False) -> slice:
    """The steady part of ``n`` rows: the last :data:`STEADY_FRACTION` of them, or the middle
    one when ``centred`` (a half-sine's peak). At least one row."""
    m = min(n, max(1, round(STEADY_FRACTION * n)))
    start = (n - m) // 2 if centred else n - m
    return slice(start, start + m)


def _finite(x) -> float | None:
    """A float for JSON: None when it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None


def _xyz(data: dict, name: str) -> np.ndarray:
    """``(n, 3)`` from the columns ``name_x_*``, ``name_y_*``, ``name_z_*``."""
    cols = {"tcp": ("tcp_x_m", "tcp_y_m", "tcp_z_m"), "fext": ("fext_x_N", "fext_y_N", "fext_z_N")}
    return np.column_stack([np.asarray(data[c], dtype=float) for c in cols[name]])


def push_metrics(data: dict, force_N, window: slice | None, steady: slice | None = None) -> dict:
    """The compliance under one push (definitions in the module docstring).

    Parameters
    ----------
    data : dict
        The run's time series, column -> array: ``t_s``, ``waypoint``, ``tcp_*_m``,
        ``fext_*_N``, ``mass_est_kg``.
    force_N : (3,) sequence of float
        The push's peak force, base frame, N.
    window : slice or None
        The rows in which the push acts (None: it never began; every value is then None).
    steady : slice, optional
        Its steady part, relative to ``window`` (default :func:`steady_slice`).
    """
    f = np.asarray(force_N, dtype=float)
    out = {"force_N": f.tolist(), "displacement_mm": None, "stiffness_N_per_m": None,
           "peak_displacement_mm": None, "return_error_mm": None, "peak_force_N": None,
           "mass_estimate_kg": None, "t_start_s": None, "t_end_s": None,
           "source": "configured"}
    f_abs = float(np.linalg.norm(f))
    if window is None or f_abs == 0.0 or window.stop <= window.start:
        return out
    u = f / f_abs
    t = np.asarray(data["t_s"], dtype=float)
    tcp = _xyz(data, "tcp")
    k0, k1 = window.start, window.stop
    before = np.flatnonzero((t >= t[k0] - BEFORE_PUSH_S) & (t < t[k0]))
    if not before.size:
        before = np.array([k0])
    p_before = tcp[before].mean(axis=0)
    fext = _xyz(data, "fext")
    rows = np.arange(k0, k1)[steady if steady is not None else steady_slice(k1 - k0)]
    d = tcp[rows].mean(axis=0) - p_before
    along = float(d @ u)
    out.update(
        displacement_mm=(1000.0 * d).tolist(),
        stiffness_N_per_m=_finite(f_abs / abs(along)) if along != 0.0 else None,
        peak_displacement_mm=_finite(1000.0 * np.max((tcp[k0:k1] - p_before) @ u)),
        peak_force_N=_finite(np.max((fext[k0:k1] - fext[before].mean(axis=0)) @ u)),
        mass_estimate_kg=_finite(np.mean(np.asarray(data["mass_est_kg"], float)[rows])),
        t_start_s=float(t[k0]), t_end_s=float(t[k1 - 1]),
    )
    j = int(np.searchsorted(t, t[k1 - 1] + RETURN_S))
    waypoint = np.asarray(data["waypoint"])
    if j < len(t) and waypoint[j] == waypoint[k0]:
        out["return_error_mm"] = _finite(1000.0 * np.linalg.norm(tcp[j] - p_before))
    return out


def contact_metrics(data: dict, window: slice | None) -> dict:
    """``contact_force_peak_N`` and ``contact_force_steady_N`` over the rows ``window`` in
    which a contact waypoint is the reference (None: there were none), from the ``fext_z_N``
    column (definitions in the module docstring)."""
    out = {"contact_force_peak_N": None, "contact_force_steady_N": None}
    if window is None or window.stop <= window.start:
        return out
    fz = np.asarray(data["fext_z_N"], dtype=float)[window]
    out["contact_force_peak_N"] = _finite(np.max(fz))
    out["contact_force_steady_N"] = _finite(np.mean(fz[steady_slice(len(fz))]))
    return out


# ---------------------------------------------------------------------------------------------
# Pushes found in the readings (a real robot: nobody configures a person's push)
# ---------------------------------------------------------------------------------------------

#: A push is found where the conditioned external force leaves its value before by more than
#: this, N: 20 times the conditioned force's noise at rest (0.1 N), and above the largest
#: change a hold shows by itself once settled.
DETECT_THRESHOLD_N = 2.0
#: ... for at least this long, s (an FT spike lasts one sample and the filter spreads it).
DETECT_MIN_S = 0.1
#: The first part of a waypoint that is not searched: the arm moves to it, s.
DETECT_SETTLE_S = 0.3
#: The arm is at rest (a force before can be taken) when the TCP moved less than this over
#: :data:`BEFORE_PUSH_S`, m.
DETECT_REST_M = 0.5e-3


def detect_pushes(data: dict, delay_s: float, skip_waypoints: Sequence[int] = (), *,
                  threshold_N: float = DETECT_THRESHOLD_N, min_s: float = DETECT_MIN_S,
                  settle_s: float = DETECT_SETTLE_S) -> list[tuple[slice, np.ndarray]]:
    """The pushes in a run's readings, as ``(rows, force_N)``: where nobody configured them
    (a person pushing a real arm), their rows and force come from the conditioned external
    force, to be handed to :func:`push_metrics` like a configured push's.

    Only holds are searched: the rows of one waypoint (not one of ``skip_waypoints``: a
    contact waypoint presses on purpose; not while the gripper closes or opens), from where
    the arm is at rest, ``settle_s`` or more after the waypoint became the reference (the
    TCP moved less than :data:`DETECT_REST_M` over :data:`BEFORE_PUSH_S`; whether it reached
    the waypoint does not matter: an uncompensated arm holds below it). While the arm moves,
    the payload's inertia changes the force by as much as a push. A push begins where the
    force leaves the *force before* by more than ``threshold_N``: its mean over
    :data:`BEFORE_PUSH_S`, ending the filter's rise (``2 delay_s``) earlier, so that it
    follows slow drifts and holds nothing of the push, taken where the arm was at rest and the
    force steady (the means of its two halves within a quarter of the band: at the turning
    point of a settling swing the arm stands still for a moment while its inertia still
    changes the force); held from there, the push lasts
    while the force stays out of that band (at least ``min_s``; shorter is a spike). Its rows are where the force along its
    direction is above half its peak, moved back by ``delay_s`` (the conditioning filter's
    delay, half its window): for a step push, the rows in which it acts. Its ``force_N`` is
    the mean change over the steady part (the last 30 %) of those rows, as the filter shows
    it ``delay_s`` later (and only where the filter's window lies wholly inside the push).

    What it cannot see: a push smaller than ``threshold_N``, a push while the arm moves, a
    push that begins before the arm comes to rest, and the end of a push that lasts past the
    hold (it is cut there: the arm moved on). Anything else that presses in a hold (an
    obstacle, a person's hand) is a push to it, as it is to the arm.
    """
    t = np.asarray(data["t_s"], dtype=float)
    n = len(t)
    if n < 2:
        return []
    dt = float(np.median(np.diff(t)))
    lag = round(delay_s / dt)
    n_before = max(1, round(BEFORE_PUSH_S / dt))
    n_min = max(1, round(min_s / dt))
    # The force before row i ends this many rows before it: the filter's whole rise, so that
    # it holds none of a push that crossed the threshold at i.
    guard = 2 * lag + 1
    fext = _xyz(data, "fext")
    tcp = _xyz(data, "tcp")
    phase = np.asarray(data["phase"])
    waypoint = np.asarray(data["waypoint"])
    hold = (np.isin(phase, (int(Phase.APPROACH), int(Phase.DWELL)))
            & ~np.isin(waypoint, list(skip_waypoints)))
    # The arm at rest at row i: it moved less than DETECT_REST_M over the n_before rows to i.
    rest = np.zeros(n, dtype=bool)
    rest[n_before:] = np.linalg.norm(tcp[n_before:] - tcp[:-n_before], axis=1) < DETECT_REST_M
    csum = np.vstack([np.zeros(3), np.cumsum(fext, axis=0)])

    def before(i):  # the mean force over the n_before rows ending `guard` rows before i
        return (csum[i - guard] - csum[i - guard - n_before]) / n_before

    half = max(1, n_before // 2)

    def steady(i):  # that force was steady: its two halves' means within a quarter band
        late = (csum[i - guard] - csum[i - guard - half]) / half
        early = (csum[i - guard - half] - csum[i - guard - 2 * half]) / half
        return np.linalg.norm(late - early, axis=-1) < 0.25 * threshold_N

    found = []
    edges = np.flatnonzero(np.diff(np.r_[0, hold.astype(np.int8), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        for run_a, run_b in _runs_of(waypoint, a, b):
            start = (max(int(np.searchsorted(t, t[run_a] + settle_s)), run_a + 2 * half)
                     + guard)
            while start < run_b:
                i = np.arange(start, run_b)
                dev = np.linalg.norm(fext[i] - before(i), axis=1) > threshold_N
                onset = np.flatnonzero(dev & rest[i - guard] & steady(i))
                if not onset.size:
                    break
                k = int(onset[0]) + start
                base = before(k)
                # The stretch ends where the force is back inside the band for n_min rows.
                out = np.linalg.norm(fext[k:run_b] - base, axis=1) > threshold_N
                inside = np.r_[0, np.cumsum(~out)]
                back = np.flatnonzero(inside[n_min:] - inside[:-n_min] == n_min)
                end = k + int(back[0]) if back.size else run_b
                if end - k >= n_min:
                    change = fext[k:end] - base
                    peak = change[np.argmax(np.linalg.norm(change, axis=1))]
                    u = peak / np.linalg.norm(peak)
                    above = np.flatnonzero(change @ u >= 0.5 * float(peak @ u)) + k
                    r0 = max(run_a, int(above[0]) - lag)
                    r1 = max(r0 + 1, int(above[-1]) + 1 - lag)
                    # The filter shows row j's force lag rows later; rows whose filter window
                    # lies wholly inside the push are r0 + 2 lag .. r1 - 1.
                    s0 = r0 + steady_slice(r1 - r0).start + lag
                    rows = np.arange(min(max(s0, r0 + 2 * lag), r1 - 1), r1)
                    found.append((slice(r0, r1), (fext[rows] - base).mean(axis=0)))
                # Search on once the force before holds nothing of this stretch.
                start = max(end, k + 1) + guard + n_before
    return found


def _runs_of(values: np.ndarray, a: int, b: int):
    """The ``(start, stop)`` of each run of equal ``values`` in rows ``a:b``."""
    cut = np.flatnonzero(np.diff(values[a:b])) + a + 1
    bounds = np.r_[a, cut, b]
    return zip(bounds[:-1].tolist(), bounds[1:].tolist())
