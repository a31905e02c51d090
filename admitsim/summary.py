"""What a trial ran and what it measured: its name, its ``metrics.json`` and its summary line.

One place for all three. The trial calls :func:`run_metrics` when it ends and writes the
result as ``metrics.json``; the aggregator (:mod:`admitsim.results`) reads that file, and calls
the same function for a run killed before it wrote one. :func:`run_label` names a run by what
it ran: ``exp3`` when its setting is one of the paper's experiments (the rule of
:func:`admitsim.results.paper.paper_experiment`), else a short description such as
``k300 comp-off m1.5kg``. The per-tick formulas (RMSE, sag, mass statistics) are
:func:`admitsim.core.metrics.trial_metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from admitsim.core.metrics import (
    METRIC_COLUMNS,
    spring_sag_mm,
    tracking_metrics,
    trial_metrics,
)
from admitsim.disturbances import compliance_metrics, configured_pushes
from admitsim.recorder import read_columns
from admitsim.results.paper import (
    PAPER_M_KG,
    is_default_task,
    paper_experiment,
    per_axis_text,
    same_value,
)

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["METRICS", "describe_run", "run_label", "run_metrics", "summary_line"]

#: Keys every metrics.json has.
METRICS = ["exp", "label", "setting", "k", "compensation", "payload_mass_kg", "completed",
           "failure_reason", "waypoints_reached", "waypoints_total", "sag_mm", "sag_theory_mm",
           "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg", "mass_estimate_std_kg", "t_lift_s",
           "orientation_sag_deg", "orientation_sag_expected_deg", "com_estimate_m",
           "com_estimate_std_m", "payload_shape", "payload_com_offset_m",
           "max_tracking_lag_mm", "overshoot_mm", "time_at_speed_cap_s", "task_time_s",
           "pushes", "contact_force_peak_N", "contact_force_steady_N",
           "sim_time_s", "wall_time_s", "real_time_factor", "seed", "ticks", "partial"]


def describe_run(conf: TrialConf) -> str:
    """A short description of a run's setting, e.g. ``k300 comp-off m1.5kg``.

    Stiffness (N/m), compensation and payload mass (kg), then only what differs from the
    paper's other settings: virtual mass ``M8kg``, damping ``zeta0.7`` or ``b50`` (N·s/m),
    ``own-task`` for waypoints or thresholds other than the default task's, ``ruckig`` for a
    generated reference, ``anti-windup`` and ``inertia`` for those options, ``rotk20`` (and
    ``-tcomp``) for a rotational admittance (and its torque compensation), ``est-gated`` for an
    estimator mode other than the paper's, ``contact-damped`` for the contact admittance
    (``contact.enabled``), ``pushed`` for configured pushes, ``bar-com100_0_0mm``
    for an off-centre payload (its shape and centre of mass, mm). Contains no
    ``/`` and no ``=``, so it can name a folder and pass through Hydra's override parser.
    """
    parts = [f"k{per_axis_text(conf.k)}", f"comp-{'on' if conf.compensation else 'off'}",
             f"m{conf.payload.mass:g}kg"]
    if not same_value(conf.m, PAPER_M_KG):
        parts.append(f"M{conf.m:g}kg")
    if conf.b is not None:
        parts.append(f"b{per_axis_text(conf.b)}")
    elif not same_value(conf.damping_ratio, 1.0):
        parts.append(f"zeta{conf.damping_ratio:g}")
    task = asdict(conf.task)
    if conf.task.reference != "step":  # the reference and its limits are named, not own-task
        parts.append(conf.task.reference)
        task = {key: v for key, v in task.items() if not key.startswith("reference")}
    if not is_default_task(task):
        parts.append("own-task")
    if conf.anti_windup:
        parts.append("anti-windup")
    if conf.inertia_compensation:
        parts.append("inertia")
    if conf.rot.mode != "hold":
        parts.append(f"rotk{per_axis_text(conf.rot.k)}"
                     + ("-tcomp" if conf.rot.torque_compensation else ""))
    if conf.estimator.mode != "continuous":
        parts.append(f"est-{conf.estimator.mode}")
    if conf.contact.enabled:
        parts.append("contact-damped")
    if configured_pushes(conf):
        parts.append("pushed")
    com = conf.payload.com_offset_m
    if conf.payload.shape != "cube" or any(v != 0 for v in com):
        parts.append(f"{conf.payload.shape}-com" + "_".join(f"{1000 * v:g}" for v in com) + "mm")
    return " ".join(parts)


def run_label(conf: TrialConf) -> str:
    """The name of a run: ``exp<n>`` when its setting is the paper's experiment n, else
    :func:`describe_run`.

    The paper's rule (:func:`admitsim.results.paper.paper_experiment`): stiffness and
    compensation of Table 1, the 1.5 kg payload, the default task, M = 4 kg and
    B = 2 sqrt(MK). The ``exp`` a user typed does not count: ``exp=3 compensation=false`` is
    ``exp4``, ``exp=3 k=1000`` is ``k1000 comp-on m1.5kg``.

    Parameters
    ----------
    conf : TrialConf
        A validated config (:func:`admitsim.config.validate`).
    """
    exp = paper_experiment(conf.k, conf.compensation, conf.payload.mass, task=asdict(conf.task),
                           m=conf.m, b=conf.b, damping_ratio=conf.damping_ratio,
                           anti_windup=conf.anti_windup,
                           inertia_compensation=conf.inertia_compensation,
                           payload_shape=conf.payload.shape,
                           com_offset_m=conf.payload.com_offset_m, rot_mode=conf.rot.mode,
                           estimator_mode=conf.estimator.mode,
                           pushed=bool(configured_pushes(conf)),
                           contact_admittance=bool(conf.contact.enabled))
    return f"exp{exp}" if exp is not None else describe_run(conf)


def _z(value: float | Sequence[float]) -> float:
    """The z component of a per-axis value (a single value is the same on every axis)."""
    return float(value) if isinstance(value, (int, float)) else float(value[2])


def run_metrics(conf: TrialConf, out_dir: Path | str, *, failure: str | None,
                waypoints_reached: int, sim_time_s: float, wall_time_s: float | None,
                extra: dict | None = None) -> dict:
    """The contents of a run's ``metrics.json``, from its config and its time series.

    Parameters
    ----------
    conf : TrialConf
        The run's validated config.
    out_dir : path
        The run folder; its time series (joined file or chunks) is read from there.
    failure : str or None
        Why the trial ended without completing the task (None: it completed).
    waypoints_reached : int
        Number of waypoints reached.
    sim_time_s, wall_time_s : float
        Simulated (backend) and wall-clock duration of the trial, s (wall None: unknown).
    extra : dict, optional
        Further keys (the backend's ``info()`` and ``run_stats()``, an error message).

    Returns
    -------
    dict
        Every key of :data:`METRICS` and those of ``extra``; a non-finite number is None
        (JSON has no NaN).
    """
    data, rows, partial = read_columns(out_dir, METRIC_COLUMNS)
    data = data or {}
    wall = math.nan if wall_time_s is None else float(wall_time_s)
    m = {
        "exp": conf.exp,
        "label": run_label(conf),
        "setting": describe_run(conf),
        "k": conf.k,
        "compensation": conf.compensation,
        "payload_mass_kg": conf.payload.mass,
        "payload_shape": conf.payload.shape,
        "payload_com_offset_m": list(conf.payload.com_offset_m),
        "completed": failure is None,
        "failure_reason": failure,
        "waypoints_reached": int(waypoints_reached),
        "waypoints_total": len(conf.task.waypoints),
    }
    k_rot = (np.broadcast_to(np.asarray(conf.rot.k, dtype=float), (3,))
             if conf.rot.mode == "admittance" else None)
    m.update(trial_metrics(data, settle_s=conf.settle_s, rmse_steps=conf.rmse_steps,
                           k_rot=k_rot))
    m.update(tracking_metrics(data, conf.task.waypoints, conf.backend.speed_cap))
    m.update(compliance_metrics(conf, data))
    m.update({
        "sag_theory_mm": float(spring_sag_mm(conf.payload.mass, _z(conf.k))),
        "sim_time_s": float(sim_time_s),
        "wall_time_s": wall,
        "real_time_factor": float(sim_time_s) / wall if wall > 0 else math.nan,
        "seed": conf.seed,
        "ticks": rows,
        "partial": bool(partial),
    })
    m.update(extra or {})
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in m.items()}


def summary_line(m: dict, out: Path | str) -> str:
    """One line that says what ran and how it went, from a run's metrics (:func:`run_metrics`).

    It begins with the run's label, and its setting when the label is a paper experiment:
    ``exp3 (k300 comp-on m1.5kg): SUCCESS, 6/6 waypoints, ...``.
    """

    def mm(v):
        # One decimal, or three significant digits beyond a kilometre (k=1e-300 made a
        # 300-digit m g/K).
        return "n/a" if v is None else (f"{v:.1f} mm" if abs(v) < 1e6 else f"{v:.3g} mm")

    label, setting = m["label"], m["setting"]
    head = label if label == setting else f"{label} ({setting})"
    status = "SUCCESS" if m["completed"] else f"FAIL ({m['failure_reason']})"
    if m.get("error"):
        reason, err = m["failure_reason"], m["error"]
        if err.startswith(f"{reason}:"):  # a SafetyStop's message begins with its reason
            err = err[len(reason) + 1:].lstrip()
        status = f"FAIL ({reason}: {err})"
    mass = ("n/a" if m.get("mass_estimate_kg") is None
            else f"{m['mass_estimate_kg']:.3f}±{m['mass_estimate_std_kg']:.3f} kg")
    wall = "n/a" if m.get("wall_time_s") is None else f"{m['wall_time_s']:.1f} s"
    return (f"{head}: {status}, {m['waypoints_reached']}/{m['waypoints_total']} waypoints, "
            f"sag {mm(m.get('sag_mm'))} (m g/K {mm(m['sag_theory_mm'])}), "
            f"RMSE z {mm(m.get('rmse_z_mm'))}, mass {mass}, "
            f"{m['sim_time_s']:.1f} s sim in {wall} -> {out}")
