"""Table 5 (the off-centre payload: orientation sag, torque compensation, centre of mass) and
its figure, from run folders.

The runs are those with an off-centre payload (``payload.com_offset_m`` not zero: the presets
``conf/scenario/offcentre.yaml`` and ``conf/scenario/reorient.yaml``, issue 17). A *setting* is
the orientation control (``rot.mode``: the paper's proportional ``hold`` or the rotational
``admittance`` with its ``rot.k``), the torque compensation, the reorientation while carrying
(the task's ``task.orientations``), the payload's mass and its centre of mass; seeds share a row.

* :func:`table5`: per setting, completion, the position sag, the orientation sag against what
  the spring predicts (the payload's torque over ``K_rot``), the centre-of-mass error and its
  standard error, and the mass error.
* :func:`fig_orientation_sag`: the TCP's orientation error while carrying, against time, one
  line per setting (its first seed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from admitsim.results.runs import Run
from admitsim.results.tables import (
    Table,
    _completion,
    _fmt,
    _group_by,
    _mass_error_pct,
    _stats,
    engine_suffix,
)

__all__ = ["fig_orientation_sag", "setting_of", "six_axes_runs", "table5"]


def _cfg(run: Run, *path: str, default=None):
    node = run.config or {}
    for p in path:
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node


def _com_true(run: Run) -> np.ndarray:
    """The payload's true centre of mass (tool frame, from the TCP): where the simulated
    grasp holds it (``payload_com_grasp_m``: a simulated grasp seats the payload a fraction
    of a millimetre off its configured place), else the configured ``payload.com_offset_m``
    (a real robot's run, or one from before the key)."""
    grasp = run.metrics.get("payload_com_grasp_m")
    if grasp and all(v is not None for v in grasp):
        return np.asarray(grasp, dtype=float)
    return _com_offset(run)


def _com_offset(run: Run) -> np.ndarray:
    return np.asarray(_cfg(run, "payload", "com_offset_m", default=[0.0, 0.0, 0.0]),
                      dtype=float)


def six_axes_runs(runs: Sequence[Run]) -> list[Run]:
    """The runs whose payload's centre of mass is off the grasp centre."""
    return [r for r in runs if np.linalg.norm(_com_offset(r)) > 0]


def _k_rot(run: Run):
    k = _cfg(run, "rot", "k")
    if isinstance(k, (list, tuple)):
        return tuple(float(v) for v in k)
    return None if k is None else float(k)


def setting_of(run: Run) -> tuple:
    """``(mode, k_rot, torque_compensation, reorients, payload_kg, com (3,))``; ``k_rot`` is
    None in ``hold`` mode (its gain is a velocity gain, not a stiffness)."""
    mode = str(_cfg(run, "rot", "mode", default="hold"))
    comp = bool(_cfg(run, "rot", "torque_compensation", default=False))
    orients = _cfg(run, "task", "orientations")
    reorients = bool(orients) and any(o is not None and np.linalg.norm(o) > 0 for o in orients)
    return (mode, _k_rot(run) if mode != "hold" else None, comp, reorients,
            float(run.metrics.get("payload_mass_kg") or 0.0), tuple(_com_offset(run).tolist()))


def _setting_text(key: tuple) -> str:
    mode, k, comp, reorients, mass, com, engine = key
    if mode == "hold":
        rot = "hold (paper)"
    else:
        ks = f"{k:g}" if not isinstance(k, tuple) else "[" + ", ".join(f"{v:g}" for v in k) + "]"
        rot = f"K_rot = {ks}"
    text = rot + (", τ comp." if comp else ", no τ comp.")
    text += ", reorient" if reorients else ""
    r = ", ".join(f"{1000 * v:g}" for v in com)
    return text + f", {mass:g} kg at [{r}] mm" + engine_suffix(engine)


def _groups(runs: Sequence[Run]) -> dict[tuple, list[Run]]:
    """The runs by setting and engine (two engines' runs are never pooled)."""
    return _group_by(runs, lambda r: (*setting_of(r), r.engine),
                     lambda key: (key[0] != "hold", key[2], key[3], key[4], key[5],
                                  key[6] != "pybullet", key[6]))


def _com_error_mm(run: Run) -> float | None:
    est = run.metrics.get("com_estimate_m")
    if not est or any(v is None for v in est):
        return None
    return 1000.0 * float(np.linalg.norm(np.asarray(est, dtype=float) - _com_true(run)))


def _com_std_mm(run: Run) -> float | None:
    std = run.metrics.get("com_estimate_std_m")
    if not std or any(v is None for v in std):
        return None
    return 1000.0 * float(np.linalg.norm(np.asarray(std, dtype=float)))


def table5(runs: Sequence[Run]) -> Table:
    """Table 5: the off-centre payload, one row per setting (see the module docstring).

    Orientation sag: ``orientation_sag_deg`` (the steady angle between the TCP's orientation
    and the reference while carrying at rest, over the window of ``sag_mm``). Predicted:
    ``orientation_sag_expected_deg``, the same window's mean torque at the TCP (gripper
    removed) over ``K_rot``, the spring's answer. Centre of mass: ``|r̂ - r|`` of
    ``com_estimate_m`` against where the simulated grasp holds the payload's centre of mass
    (``payload_com_grasp_m``; else ``payload.com_offset_m``), tool frame, and the norm of its
    standard error ``com_estimate_std_m``.
    """
    runs = six_axes_runs(runs)
    rows, shown = [], []
    for key, group in _groups(runs).items():
        mode, k, comp, reorients, mass, com, engine = key
        _, completion = _completion(group)
        n = len(group)
        sag = _stats(r.metrics.get("sag_mm") for r in group)
        osag = _stats(r.metrics.get("orientation_sag_deg") for r in group)
        pred = _stats(r.metrics.get("orientation_sag_expected_deg") for r in group)
        cerr = _stats(_com_error_mm(r) for r in group)
        cstd = _stats(_com_std_mm(r) for r in group)
        merr = _stats(_mass_error_pct(r) for r in group)
        rows.append({
            "engine": engine,
            "rot_mode": mode, "k_rot_nm_per_rad": k if not isinstance(k, tuple) else list(k),
            "torque_compensation": comp, "reorients": reorients, "payload_mass_kg": mass,
            "com_offset_m": list(com), "n": n, "sag_mm_mean": sag[0], "sag_mm_std": sag[1],
            "orientation_sag_deg_mean": osag[0], "orientation_sag_deg_std": osag[1],
            "orientation_sag_expected_deg_mean": pred[0], "com_error_mm_mean": cerr[0],
            "com_error_mm_std": cerr[1], "com_std_mm_mean": cstd[0],
            "mass_error_pct_mean": merr[0],
        })
        shown.append({
            "Setting": _setting_text(key), "N": str(n), "Completion": completion,
            "Sag (mm)": _fmt(*sag, n, 2),
            "Orientation sag (°)": _fmt(*osag, n, 2),
            "τ / K_rot (°)": "—" if mode == "hold" else _fmt(*pred, n, 2),
            "COM error (mm)": _fmt(*cerr, n, 1),
            "COM std. error (mm)": _fmt(*cstd, n, 1),
            "Mass error (%)": _fmt(*merr, n, 2),
        })
    notes = [
        ("Setting: the orientation control (hold: the paper's proportional hold of the start "
         "orientation; K_rot: the rotational admittance, N·m/rad, critically damped), the "
         "torque compensation τ_exc, a wrist reorientation while carrying (reorient), the "
         "payload and its centre of mass in the gripper frame. Seeds pooled; mean ± sample "
         "std."),
        ("Orientation sag: the steady angle between the TCP's orientation and the reference "
         "while carrying at rest (the window of the position sag). τ / K_rot: what the "
         "rotational spring predicts, from the torque the sensor reads in that window."),
        ("With a reorientation (reorient) that window falls among the tilts: the reference "
         "steps by 25° there and the column is the wrist's lag behind it, not a sag; the rows "
         "without it hold still at the lift (the presets' 3 s dwell)."),
        ("COM error: |r̂ − r| of the centre-of-mass estimate (least squares of τ = r × f over "
         "the carried stretch) against where the simulated grasp holds the payload's centre "
         "of mass (payload_com_grasp_m, 0.3-0.5 mm below the configured offset; the offset "
         "for a run without it); std. error: the norm of its standard error. Without a "
         "reorientation r's component along the weight is not observable (n/a when the "
         "estimate never became observable)."),
    ]
    return Table("table5", "Table 5: Off-centre payload, six axes (simulation)",
                 pd.DataFrame(rows), pd.DataFrame(shown), len(runs), notes)


def fig_orientation_sag(runs: Sequence[Run]):
    """The angle of the TCP's orientation error (``oerr_*`` columns, deg) against time while
    carrying, one line per setting (its first seed)."""
    from admitsim.plots import _figure  # matplotlib loads only for figures

    fig = _figure(7.5, 4.2)
    ax = fig.add_subplot()
    drawn = 0
    for i, (key, group) in enumerate(_groups(six_axes_runs(runs)).items()):
        run = min(group, key=lambda r: (r.metrics.get("seed") or 0))
        df = run.timeseries()
        if df is None or "oerr_x_rad" not in df:
            continue
        t = df["t_s"].to_numpy()
        e = df[["oerr_x_rad", "oerr_y_rad", "oerr_z_rad"]].to_numpy()
        carrying = df["carrying"].to_numpy().astype(bool)
        if not carrying.any():
            continue
        sel = carrying
        ax.plot(t[sel], np.degrees(np.linalg.norm(e[sel], axis=1)), color=f"C{i}", lw=1.4,
                label=_setting_text(key))
        drawn += 1
    if not drawn:
        raise ValueError("no off-centre run with orientation columns")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("orientation error |log(R_tcp R_ref^T)| (°)")
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=1)
    ax.set_title("Orientation error while carrying the off-centre payload (first seed of each "
                 "setting)", fontsize=9)
    return fig
