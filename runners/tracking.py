"""``python -m runners.tracking DIR [--out docs]``: the tracking table and the lift figure of
docs/tracking.md, from the run folders of the sweep that page shows (nothing is re-run).

The table has one row per (K, reference, anti-windup, inertia option): the largest
``|p_a - p_tcp|``, the overshoot of ``p_a`` past a waypoint, the sag, the RMSE of Eq. (16)
against ``p_ref``, the time at the speed cap and the task time, all from each run's
``metrics.json``. The figure shows ``p0``, ``p_a`` and the TCP along z during the lift, the
paper's step reference against the generated one with anti-windup and the inertia option.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from admitsim.results import collect

__all__ = ["fig_lift", "main", "setting_of", "tracking_table"]

#: The two settings the figure compares: (reference, anti-windup, inertia option).
BEFORE = ("step", False, False)
AFTER = ("ruckig", True, True)


def setting_of(run) -> tuple[str, bool, bool]:
    """(task.reference, anti_windup, inertia_compensation) of a run, from its config (the
    defaults for a run folder written before these keys existed)."""
    cfg = run.config or {}
    return (str((cfg.get("task") or {}).get("reference", "step")),
            bool(cfg.get("anti_windup", False)), bool(cfg.get("inertia_compensation", False)))


def _num(v, digits: int) -> str:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return f"{v:.{digits}f}" if ok else "—"


def tracking_table(runs) -> pd.DataFrame:
    """One row per run, sorted by payload, K, reference, anti-windup and inertia option
    (strings, as shown)."""
    rows = []
    for r in runs:
        m = r.metrics
        ref, aw, inertia = setting_of(r)
        rows.append({
            "payload (kg)": f"{m['payload_mass_kg']:g}", "K (N/m)": f"{m['k']:g}",
            "reference": ref, "anti-windup": "on" if aw else "off",
            "inertia": "on" if inertia else "off",
            "completed": "yes" if m["completed"] else f"no ({m['failure_reason']})",
            "lag (mm)": _num(m.get("max_tracking_lag_mm"), 2),
            "overshoot (mm)": _num(m.get("overshoot_mm"), 2),
            "sag (mm)": _num(m.get("sag_mm"), 2),
            "RMSE z (mm)": _num(m.get("rmse_z_mm"), 3),
            "at cap (s)": _num(m.get("time_at_speed_cap_s"), 3),
            "task time (s)": _num(m.get("task_time_s"), 2),
            "_order": (float(m["payload_mass_kg"]), float(m["k"]), ref != "step", aw, inertia),
        })
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    return df.sort_values("_order").drop(columns="_order").reset_index(drop=True)


def fig_lift(runs, ks=(300.0, 1000.0)) -> Figure:
    """``p0``, ``p_a`` and the TCP along z from 0.1 s before the lift to 1.6 s after it, one
    column per K: the paper's step (top row) against the generated reference with anti-windup
    and the inertia option (middle row), and below them the lag ``p_a,z - TCP z`` of both."""
    by = {(float(r.metrics["k"]), setting_of(r)): r for r in runs
          if r.metrics["payload_mass_kg"] == 1.5}
    fig = Figure(figsize=(10.0, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, len(ks), sharex=True, squeeze=False,
                        gridspec_kw={"height_ratios": [3, 3, 2]})
    settings = ((BEFORE, "step reference (the paper)", "step (the paper)", "tab:red"),
                (AFTER, "ruckig reference, anti-windup, inertia option",
                 "ruckig, anti-windup, inertia", "tab:green"))
    for j, k in enumerate(ks):
        lag_ax = axes[2, j]
        lag_ax.set_title(f"K = {k:g} N/m: lag of the TCP behind $p_a$ along z", fontsize=9)
        lag_ax.grid(True, alpha=0.3)
        lag_ax.set_xlabel("time from the lift (s)")
        for i, (setting, title, short, colour) in enumerate(settings):
            ax = axes[i, j]
            ax.sharey(axes[0, 0])
            run = by.get((k, setting))
            ax.set_title(f"K = {k:g} N/m: {title}", fontsize=9)
            ax.grid(True, alpha=0.3)
            if run is None:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
                continue
            df = run.timeseries()
            t = df["t_s"].to_numpy() - run.metrics["t_lift_s"]
            w = (t >= -0.1) & (t <= 1.6)
            pa, tcp = 1000 * df["pa_z_m"].to_numpy()[w], 1000 * df["tcp_z_m"].to_numpy()[w]
            ax.plot(t[w], 1000 * df["p0_z_m"].to_numpy()[w], "--", color="0.5", lw=1.0,
                    label="$p_0$ (reference)")
            ax.plot(t[w], pa, color="tab:blue", lw=1.4, label="$p_a$ (admittance)")
            ax.plot(t[w], tcp, color="tab:orange", lw=1.4, label="TCP (measured)")
            m = run.metrics
            ax.text(0.98, 0.04, f"largest |p_a - TCP| {m['max_tracking_lag_mm']:.1f} mm, "
                    f"at the cap {m['time_at_speed_cap_s']:.2f} s", ha="right", va="bottom",
                    transform=ax.transAxes, fontsize=8)
            lag_ax.plot(t[w], pa - tcp, color=colour, lw=1.4, label=short)
            if j == 0:
                ax.set_ylabel("z (mm)")
        if j == 0:
            lag_ax.set_ylabel("$p_{a,z}$ - TCP z (mm)")
    axes[0, 0].legend(loc="lower right", fontsize=8, bbox_to_anchor=(1.0, 0.12))
    axes[2, 0].legend(loc="upper right", fontsize=8)
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m runners.tracking", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("dirs", nargs="+", metavar="DIR", help="the sweep's run folders")
    ap.add_argument("--out", default="docs", help="folder for tracking_lift.png (default docs)")
    args = ap.parse_args(argv)
    coll = collect(args.dirs)
    if not coll.runs:
        print(f"no runs under {' '.join(args.dirs)}", file=sys.stderr)
        return 2
    table = tracking_table(coll.runs)
    print(table.to_markdown(index=False, disable_numparse=True))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig = fig_lift(coll.runs)
    fig.savefig(out / "tracking_lift.png", dpi=120)
    print(f"\nwrote {out / 'tracking_lift.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
