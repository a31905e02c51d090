"""Table 4 (accuracy against compliance), the push table and the push figure, from run folders.

The runs are those of the compliance presets (``conf/compliance/``: the push and the contact
scenarios) or any run with pushes or a contact waypoint; their metrics are defined in
:mod:`admitsim.core.metrics`. A *setting* is the stiffness, the compensation and, with
compensation on, the estimator mode (``estimator.mode`` from the run's ``.hydra/config.yaml``),
whether the contact admittance was on (``contact.enabled``), and the payload mass; seeds and
scenarios of one setting share a row of Table 4.

* :func:`table4`: per setting, completion, sag, RMSE and the mass error (the accuracy the
  paper claims) beside the stiffness measured along z and x under the pushes and the contact
  force (the compliance it claims), each against what the configured K predicts.
* :func:`push_table`: one row per setting and push: F / K, the displacement along the push,
  the stiffness, the return error and the estimate during the push (the table of issue 14).
* :func:`fig_push_displacement`: the displacement along the first vertical push against time,
  one line per setting.
* :func:`fig_contact_force`: the conditioned contact force and the TCP's height while the
  empty gripper is pressed into the table, one line per setting.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd

from admitsim.core.estimator import MODES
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

__all__ = ["compliance_runs", "fig_contact_force", "fig_push_displacement", "push_table",
           "setting_of", "table4"]

#: The contact scenario's depth below the surface, m (conf/scenario/contact.yaml).
CONTACT_DEPTH_M = 0.02


def _has_pushes(run: Run) -> bool:
    return any(p.get("t_start_s") is not None for p in run.metrics.get("pushes") or [])


def _has_contact(run: Run) -> bool:
    return run.metrics.get("contact_force_steady_N") is not None


def compliance_runs(runs: Sequence[Run]) -> list[Run]:
    """The runs with a push that acted or a contact waypoint."""
    return [r for r in runs if _has_pushes(r) or _has_contact(r)]


def _k_xyz(run: Run) -> tuple[float, float, float]:
    k = run.metrics.get("k")
    if isinstance(k, (list, tuple)):
        return tuple(float(v) for v in k)  # type: ignore[return-value]
    return (float(k),) * 3  # type: ignore[return-value]


def _mode(run: Run) -> str:
    est = (run.config or {}).get("estimator") or {}
    return str(est.get("mode", "continuous"))


def _contact_damped(run: Run) -> bool:
    return bool(((run.config or {}).get("contact") or {}).get("enabled", False))


def setting_of(run: Run) -> tuple:
    """``(kx, ky, kz, compensation, mode, payload_kg, contact_damped)``; the mode is ``"-"``
    without compensation (the estimate then drives nothing)."""
    comp = bool(run.metrics.get("compensation"))
    return (*_k_xyz(run), comp, _mode(run) if comp else "-",
            float(run.metrics.get("payload_mass_kg") or 0.0), _contact_damped(run))


def _setting_text(key: tuple) -> str:
    kx, ky, kz, comp, mode, mass, damped, engine = key
    k = f"{kz:g}" if kx == ky == kz else f"[{kx:g}, {ky:g}, {kz:g}]"
    return (f"K = {k}, " + (f"comp. ({mode})" if comp else "no comp.")
            + (" + contact damping" if damped else "") + f", {mass:g} kg"
            + engine_suffix(engine))


def _groups(runs: Sequence[Run]) -> dict[tuple, list[Run]]:
    """The runs by setting and engine (two engines' runs are never pooled)."""
    # Stiff settings first, then by compensation and mode: the order of the presets.
    order = {m: i for i, m in enumerate(MODES)}
    return _group_by(runs, lambda r: (*setting_of(r), r.engine),
                     lambda key: (-key[2], key[3], order.get(key[4], -1), key[4], key[6],
                                  key[5], key[7] != "pybullet", key[7]))


def _axis_push(run: Run, axis: int) -> dict | None:
    """The first push that acted with its force along ``axis`` (0 x, 1 y, 2 z)."""
    for p in run.metrics.get("pushes") or []:
        f = np.asarray(p.get("force_N") or [0, 0, 0], dtype=float)
        if p.get("t_start_s") is not None and np.linalg.norm(f) > 0 and \
                abs(f[axis]) >= 0.999 * np.linalg.norm(f):
            return p
    return None


#: A measured stiffness beyond this many times the configured K is shown as rigid: its value
#: is set by millimetre fractions of displacement and means nothing more.
RIGID_FACTOR = 100.0


def _stiffness_text(values, k: float, n: int, ratio: bool = True) -> str:
    """Mean ± std over seeds (and / K), or ``rigid (> smallest seen)`` when every seed showed
    more than :data:`RIGID_FACTOR` K."""
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if finite and min(finite) > RIGID_FACTOR * k:
        return f"rigid (> {min(finite):.3g})"
    st = _stats(finite)
    return _fmt(*st, n, 0) + (_ratio(st[0], k) if ratio else "")


def _ratio(mean: float, ref: float) -> str:
    return "" if not (math.isfinite(mean) and ref) else f" ({mean / ref:.2f})"


def table4(runs: Sequence[Run]) -> Table:
    """Table 4: accuracy against compliance, one row per setting (see the module docstring).

    Accuracy: completion (every run), sag and RMSE (every run: their windows end before the
    first push), mass error ``|m̂ - m| / m`` (runs with no push, whose carried stretch nothing
    else touches: the contact scenario). Compliance: ``K_z``, ``K_x`` from the first push along
    z and along x (``stiffness_N_per_m``), against the configured K; the contact force
    (``contact_force_steady_N``) against ``K_z × 0.02 m``.
    """
    runs = compliance_runs(runs)
    rows, shown = [], []
    for key, group in _groups(runs).items():
        kx, ky, kz, comp, mode, mass, damped, engine = key
        _, completion = _completion(group)
        n = len(group)
        sag = _stats(r.metrics.get("sag_mm") for r in group)
        rm = _stats(r.metrics.get("rmse_z_mm") for r in group)
        clean = [r for r in group if not _has_pushes(r)]
        err = _stats(_mass_error_pct(r) for r in clean)
        pushed = [r for r in group if _has_pushes(r)]
        k_z_seen = [(_axis_push(r, 2) or {}).get("stiffness_N_per_m") for r in pushed]
        k_x_seen = [(_axis_push(r, 0) or {}).get("stiffness_N_per_m") for r in pushed]
        k_z, k_x = _stats(k_z_seen), _stats(k_x_seen)
        contact = [r for r in group if _has_contact(r)]
        fc = _stats(r.metrics.get("contact_force_steady_N") for r in contact)
        fc_peak = _stats(r.metrics.get("contact_force_peak_N") for r in contact)
        f_expected = kz * CONTACT_DEPTH_M
        rows.append({
            "engine": engine,
            "kx_n_per_m": kx, "ky_n_per_m": ky, "kz_n_per_m": kz, "compensation": comp,
            "estimator_mode": mode, "contact_damping": damped, "payload_mass_kg": mass, "n": n,
            "n_push": len(pushed), "n_contact": len(contact),
            "sag_mm_mean": sag[0], "sag_mm_std": sag[1], "rmse_z_mm_mean": rm[0],
            "rmse_z_mm_std": rm[1], "mass_error_pct_mean": err[0], "mass_error_pct_std": err[1],
            "stiffness_z_n_per_m_mean": k_z[0], "stiffness_z_n_per_m_std": k_z[1],
            "stiffness_x_n_per_m_mean": k_x[0], "stiffness_x_n_per_m_std": k_x[1],
            "contact_force_steady_n_mean": fc[0], "contact_force_steady_n_std": fc[1],
            "contact_force_peak_n_mean": fc_peak[0], "contact_force_expected_n": f_expected,
        })
        shown.append({
            "Setting": _setting_text(key), "N": str(n), "Completion": completion,
            "Sag (mm)": _fmt(*sag, n, 2), "RMSE z (mm)": _fmt(*rm, n, 2),
            "Mass error (%)": _fmt(*err, len(clean), 2),
            "K_z meas. (N/m) (/K)": _stiffness_text(k_z_seen, kz, len(pushed)),
            "K_x meas. (N/m) (/K)": _stiffness_text(k_x_seen, kx, len(pushed)),
            "Contact force (N)": _fmt(*fc, len(contact), 1),
            "K·0.02 m (N)": f"{f_expected:.1f}",
        })
    notes = [
        ("Setting: stiffness K (N/m), the estimator mode when mass compensation is on, "
         "+ contact damping with the contact admittance (contact.enabled: the damping raised "
         "while the empty gripper touches something, admitsim/core/contact.py), the payload. "
         "Runs of the compliance presets (conf/compliance/), seeds and scenarios pooled; "
         "mean ± sample std."),
        ("Sag, RMSE z: as Tables 2 and 3 (their windows end before the first push). Mass "
         "error: |m̂ − m| / m of mass_estimate_kg in the runs without pushes (the contact "
         "scenario: nothing but the payload acts on the carried gripper)."),
        ("K_z, K_x: |F| / |d| along the first push along z (10 N down) and along x (10 N), "
         "from the TCP's steady displacement (admitsim/core/metrics.py); (/K): against the "
         "configured stiffness. A spring shows 1.00; rigid: every seed showed more than "
         f"{RIGID_FACTOR:g} K (the push was absorbed)."),
        ("Contact force: the steady F_ext,z while the empty gripper is pressed 20 mm below "
         "the table top (the mean over its last 30 %); an admittance spring presses with "
         "K × 0.02 m."),
    ]
    return Table("table4", "Table 4: Accuracy against compliance (simulation)",
                 pd.DataFrame(rows), pd.DataFrame(shown), len(runs), notes)


def _push_name(p: dict) -> str:
    f = np.asarray(p["force_N"], dtype=float)
    axis = int(np.argmax(np.abs(f)))
    if abs(f[axis]) >= 0.999 * np.linalg.norm(f):
        names = {(2, -1): "down", (2, 1): "up", (0, 1): "+x", (0, -1): "−x", (1, 1): "+y",
                 (1, -1): "−y"}
        return f"{abs(f[axis]):g} N {names[(axis, int(np.sign(f[axis])))]}"
    return "[" + ", ".join(f"{v:g}" for v in f) + "] N"


def push_table(runs: Sequence[Run]) -> Table:
    """One row per setting and push (pushes matched by their force): F / K along the push,
    the TCP's steady displacement along it, the stiffness, the return error and the mean
    estimate during the push's steady part."""
    rows, shown = [], []
    used = 0
    for key, group in _groups([r for r in runs if _has_pushes(r)]).items():
        used += len(group)
        by_force: dict[tuple, list[dict]] = {}
        for r in group:
            for p in r.metrics.get("pushes") or []:
                if p.get("t_start_s") is not None:
                    by_force.setdefault(tuple(p["force_N"]), []).append(p)
        for force, ps in by_force.items():
            f = np.asarray(force, dtype=float)
            u = f / np.linalg.norm(f)
            k_along = float(1.0 / np.sum(u * u / np.asarray(key[:3])))  # springs in series
            theory = 1000.0 * float(np.linalg.norm(f)) / k_along
            moved = _stats(float(np.dot(p["displacement_mm"], u)) for p in ps)
            stiff = _stats(p.get("stiffness_N_per_m") for p in ps)
            ret = _stats(p.get("return_error_mm") for p in ps)
            mass = _stats(p.get("mass_estimate_kg") for p in ps)
            rows.append({"setting": _setting_text(key), "force_N": list(force), "n": len(ps),
                         "f_over_k_mm": theory, "moved_mm_mean": moved[0],
                         "moved_mm_std": moved[1], "stiffness_n_per_m_mean": stiff[0],
                         "return_error_mm_mean": ret[0], "mass_during_kg_mean": mass[0]})
            shown.append({"Setting": _setting_text(key), "Push": _push_name(ps[0]),
                          "N": str(len(ps)), "F/K (mm)": f"{theory:.1f}",
                          "TCP moved along F (mm)": _fmt(*moved, len(ps), 2),
                          "Stiffness (N/m)": _stiffness_text(
                              [p.get("stiffness_N_per_m") for p in ps], k_along, len(ps),
                              ratio=False),
                          "Return error (mm)": _fmt(*ret, len(ps), 2),
                          "Estimate during push (kg)": _fmt(*mass, len(ps), 3)})
    notes = [("F/K: the spring's displacement along the push, |F| / K (per axis: "
              "1 / Σ(u_i² / K_i)). TCP moved: the steady displacement along the push "
              "(mean over its last 30 %, against the pose before it). Return error: |d| 1 s "
              "after the push. Estimate: the mass estimate over the push's steady part "
              "(without compensation it drives nothing). Rigid: every seed showed more than "
              f"{RIGID_FACTOR:g} K.")]
    return Table("pushes", "Pushes during the hold after the lift (simulation)",
                 pd.DataFrame(rows), pd.DataFrame(shown), used, notes)


#: Line styles by estimator mode in the push figure ("-": no compensation), so that settings
#: whose curves coincide (the compliant modes) stay visible.
_STYLES = {"-": "-", "continuous": "-", "latched": "--", "gated": ":"}


def fig_push_displacement(runs: Sequence[Run], pad_s: float = 0.5, after_s: float = 1.5):
    """The TCP's displacement along the first vertical push against time from its start, one
    line per setting (its first seed), with |F| / K dotted grey for each K run.

    Parameters
    ----------
    runs : sequence of Run
    pad_s, after_s : float
        Time shown before the push and after its end, s.
    """
    from admitsim.plots import _figure  # matplotlib loads only for figures

    fig = _figure(7.5, 4.2)
    ax = fig.add_subplot()
    drawn, levels = 0, {}
    for i, (key, group) in enumerate(_groups([r for r in runs if _has_pushes(r)]).items()):
        run = min(group, key=lambda r: (r.metrics.get("seed") or 0))
        p = _axis_push(run, 2)
        df = run.timeseries()
        if p is None or df is None:
            continue
        f = np.asarray(p["force_N"], dtype=float)
        u = f / np.linalg.norm(f)
        t = df["t_s"].to_numpy()
        t0, t1 = p["t_start_s"], p["t_end_s"]
        sel = (t >= t0 - pad_s) & (t <= t1 + after_s)
        tcp = df[["tcp_x_m", "tcp_y_m", "tcp_z_m"]].to_numpy()
        before = (t >= t0 - 0.1) & (t < t0)
        d = 1000.0 * (tcp[sel] - tcp[before].mean(axis=0)) @ u
        ax.plot(t[sel] - t0, d, color=f"C{i}", ls=_STYLES.get(key[4], "-"), lw=1.6,
                label=_setting_text(key))
        levels[key[2]] = 1000.0 * float(np.linalg.norm(f)) / key[2]
        drawn += 1
    if not drawn:
        raise ValueError("no run with a vertical push")
    for k, level in levels.items():
        ax.axhline(level, color="0.5", lw=0.8, ls=(0, (1, 2)), zorder=1)
        ax.annotate(f"|F| / K = {level:.1f} mm (K = {k:g})", (pad_s * -1, level),
                    xytext=(2, 2), textcoords="offset points", fontsize=7, color="0.35")
    ax.axvspan(0.0, t1 - t0, color="0.92", zorder=0, label="push acts")
    ax.set_xlabel("time from the push's start (s)")
    ax.set_ylabel(f"TCP displacement along the push (mm)\n({_push_name(p)} on the payload)")
    ax.legend(fontsize=7.5, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("Displacement under a push, held at the lift waypoint (first seed of each "
                 "setting)", fontsize=9)
    return fig


def fig_contact_force(runs: Sequence[Run]):
    """The contact scenario, one line per setting (its first seed): the conditioned
    ``F_ext,z`` (top) and the TCP's height above its contact waypoint (bottom) while the first
    contact waypoint is the reference, with ``K × 0.02 m`` dotted grey for each K run.

    Raises
    ------
    ValueError
        No run has a contact waypoint.
    """
    from admitsim.plots import _figure  # matplotlib loads only for figures

    fig = _figure(7.5, 5.2)
    ax_f, ax_z = fig.subplots(2, 1, sharex=True)
    drawn, levels = 0, {}
    for i, (key, group) in enumerate(_groups([r for r in runs if _has_contact(r)]).items()):
        run = min(group, key=lambda r: (r.metrics.get("seed") or 0))
        df = run.timeseries()
        waypoints = (run.config or {}).get("task", {}).get("contact_waypoints") or []
        if df is None or not waypoints:
            continue
        sel = (df["waypoint"] == int(waypoints[0])).to_numpy()
        if not sel.any():
            continue
        t = df["t_s"].to_numpy()[sel]
        style = {"color": f"C{i}", "ls": _STYLES.get(key[4], "-"), "lw": 1.4}
        ax_f.plot(t - t[0], df["fext_z_N"].to_numpy()[sel], label=_setting_text(key), **style)
        z = 1000.0 * (df["tcp_z_m"].to_numpy()[sel] - df["p0_z_m"].to_numpy()[sel])
        ax_z.plot(t - t[0], z, **style)
        levels[key[2]] = key[2] * CONTACT_DEPTH_M
        drawn += 1
    if not drawn:
        raise ValueError("no run with a contact waypoint")
    for k, level in levels.items():
        ax_f.axhline(level, color="0.5", lw=0.8, ls=(0, (1, 2)), zorder=1)
        ax_f.annotate(f"K × 0.02 m = {level:.1f} N (K = {k:g})", (0.0, level), xytext=(2, 2),
                      textcoords="offset points", fontsize=7, color="0.35")
    ax_f.set_ylabel("contact force F_ext,z (N)")
    ax_f.set_yscale("symlog", linthresh=10.0)  # linear to 10 N (the K = 300 press), then log
    ax_z.axhline(1000.0 * CONTACT_DEPTH_M, color="0.5", lw=0.8, ls=(0, (1, 2)), zorder=1)
    ax_z.set_ylabel("TCP above its waypoint (mm)\n(the table top: 20 mm)")
    ax_z.set_xlabel("time from the contact waypoint's start (s)")
    ax_f.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.0))
    ax_f.set_title("The empty gripper sent 20 mm below the table top (first seed of each "
                   "setting)", fontsize=9)
    return fig
