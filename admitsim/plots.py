"""The paper's figures, and sweep plots, from run folders (matplotlib, no pyplot).

* :func:`fig_mass_and_z`: paper Figs. 4 and 5 for any run. Above, the mass estimate over time
  beside the true payload; below, the actual TCP z against the ideal admittance trajectory
  p_a,z, with the discrepancy between them shaded.
* :func:`fig_z_error`: paper Fig. 6, the z error p_a,z − p_ref,z (or − p_0,z) over the
  500-step critical segment from the lift, one line per experiment on one axes.
* :func:`fig_sweep`: sag and RMSE against K, with and without compensation (one marker per
  payload mass, the K values run as ticks), with the spring's m g / K as smooth curves.
* :func:`fig_completion_map`: fraction of completed runs over K × payload mass, one panel per
  compensation setting; a setting not run is hatched "not run".

Figures are :class:`matplotlib.figure.Figure` objects drawn on the Agg canvas, so nothing
here touches pyplot's global state or needs a display. Every axis label carries its unit.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import FixedFormatter, FixedLocator, NullLocator

from admitsim.core.metrics import spring_sag_mm
from admitsim.results import Collection, Run, runs_frame

__all__ = ["fig_completion_map", "fig_mass_and_z", "fig_sweep", "fig_z_error", "k_axis",
           "save", "text_colour", "write_figures"]

FORMATS = ("png", "pdf")
_COLOURS = {1: "tab:orange", 2: "tab:green", 3: "tab:blue", 4: "tab:red"}
#: Horizontal offset of the grasp and lift labels from their lines, points.
_EVENT_GAP_PT = 3.0
#: Points of the m g / K curve: smooth at any width the figure is printed.
_THEORY_POINTS = 200


def _figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _describe(run: Run) -> str:
    m = run.metrics
    comp = "with compensation" if m.get("compensation") else "no compensation"
    exp = f"exp {run.paper_exp}" if run.paper_exp else f"exp label {m.get('exp')}"
    return (f"{exp}: K = {float(m['k']):g} N/m, {comp}, payload {float(m['payload_mass_kg']):g} kg"
            + (f", seed {m.get('seed')}" if m.get("seed") is not None else "")
            + (" (partial)" if run.partial else ""))


def _first_true(a) -> int | None:
    idx = np.flatnonzero(np.asarray(a, dtype=bool))
    return int(idx[0]) if idx.size else None


def fig_mass_and_z(run: Run, df: pd.DataFrame | None = None, pad_s: float = 1.0) -> Figure:
    """Paper Figs. 4/5 for one run: mass estimate (top) and actual against ideal z (bottom).

    Time is measured from the grasp (the first tick with the gripper closed), as in the paper;
    the window runs from ``pad_s`` before the grasp to ``pad_s`` after the payload is released
    (or the end of the data).
    """
    df = run.timeseries() if df is None else df
    if df is None or df.empty:
        raise ValueError(f"{run.path}: no time series")
    t = df["t_s"].to_numpy()
    i_grasp = _first_true(df["gripper_closed"]) if "gripper_closed" in df else None
    t0 = t[i_grasp] if i_grasp is not None else t[0]
    carrying = df["carrying"].to_numpy(dtype=bool)
    i_lift = _first_true(carrying)
    i_end = len(t) - 1
    if i_lift is not None:
        after = np.flatnonzero(~carrying[i_lift:])
        if after.size:
            i_end = i_lift + int(after[0])
    win = (t >= t0 - pad_s) & (t <= t[i_end] + pad_s)
    tw = t[win] - t0

    fig = _figure(7.0, 5.5)
    ax_m, ax_z = fig.subplots(2, 1, sharex=True, height_ratios=[1, 1.4])
    ax_m.plot(tw, df["mass_est_kg"].to_numpy()[win], lw=1.0, label="estimate $\\hat m_u$")
    ax_m.axhline(float(run.metrics["payload_mass_kg"]), color="k", ls="--", lw=0.8,
                 label="true payload")
    ax_m.set_ylabel("mass estimate (kg)")
    ax_m.legend(loc="lower right", fontsize=8)
    ax_m.grid(alpha=0.3)

    tcp = 1000.0 * df["tcp_z_m"].to_numpy()[win]
    pa = 1000.0 * df["pa_z_m"].to_numpy()[win]
    ax_z.plot(tw, pa, lw=1.2, label="ideal admittance $p_{a,z}$")
    ax_z.plot(tw, tcp, lw=1.2, label="actual TCP $z$")
    ax_z.fill_between(tw, tcp, pa, color="tab:red", alpha=0.25, lw=0, label="discrepancy")
    ax_z.plot(tw, 1000.0 * df["p0_z_m"].to_numpy()[win], color="k", ls=":", lw=0.8,
              label="reference $p_{0,z}$")
    # The lift follows the grasp by 0.15-0.6 s, a few points on a window of several seconds:
    # the labels sit above the upper axes, out of the data, each on the outer side of its
    # line and pushed a little further out, so that they never meet.
    for ti, name, ha, dx in ((t0, "grasp", "right", -_EVENT_GAP_PT),
                             (t[i_lift] if i_lift is not None else None, "lift", "left",
                              _EVENT_GAP_PT)):
        if ti is not None:
            for ax in (ax_m, ax_z):
                ax.axvline(ti - t0, color="0.5", lw=0.6, ls="--")
            ax_m.annotate(name, (ti - t0, 1.0), xycoords=("data", "axes fraction"),
                          xytext=(dx, 2.0), textcoords="offset points", ha=ha, va="bottom",
                          fontsize=7, color="0.3", gid=f"event:{name}")
    ax_z.set_xlabel("time since grasp (s)")
    ax_z.set_ylabel("z (mm)")
    ax_z.legend(loc="best", fontsize=8)
    ax_z.grid(alpha=0.3)
    fig.suptitle(_describe(run), fontsize=10)
    return fig


def fig_z_error(runs: dict[int, Run] | Sequence[Run], steps: int | None = None,
                reference: str = "pref") -> Figure:
    """Paper Fig. 6: z error over the critical segment (``steps`` ticks from the lift).

    Parameters
    ----------
    runs : dict exp -> Run, or sequence of Run
        One run per line (labelled with its paper experiment when it matches one).
    steps : int, optional
        Segment length; default each run's ``rmse_steps`` (500), as the RMSE of Table 3.
    reference : {"pref", "p0"}
        ``pref``: p_a,z − p_ref,z (the payload-free response; Table 3's RMSE);
        ``p0``: p_a,z − p_0,z (Eq. 16 literally).
    """
    if reference not in ("pref", "p0"):
        raise ValueError("reference must be 'pref' or 'p0'")
    items = list(runs.items()) if isinstance(runs, dict) else [(r.paper_exp, r) for r in runs]
    fig = _figure(7.0, 4.0)
    ax = fig.subplots()
    ref_col = "pref_z_m" if reference == "pref" else "p0_z_m"
    for exp, run in items:
        df = run.timeseries()
        if df is None or df.empty:
            continue
        i0 = _first_true(df["carrying"])
        if i0 is None:
            continue
        n = steps or int((run.config or {}).get("rmse_steps", 500))
        seg = slice(i0, min(i0 + n, len(df)))
        err = 1000.0 * (df["pa_z_m"].to_numpy()[seg] - df[ref_col].to_numpy()[seg])
        m = run.metrics
        label = (f"exp {exp}: K = {float(m['k']):g} N/m, "
                 f"{'comp.' if m.get('compensation') else 'no comp.'}" if exp
                 else _describe(run))
        ax.plot(np.arange(err.size), err, lw=1.2, color=_COLOURS.get(exp), label=label)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("control step after the lift (2 ms each)")
    sym = "p_{ref,z}" if reference == "pref" else "p_{0,z}"
    ax.set_ylabel(f"z error $p_{{a,z}} - {sym}$ (mm)")
    ax.grid(alpha=0.3)
    if ax.lines[1:]:
        ax.legend(fontsize=8)
    ax.set_title("z error over the critical segment (paper Fig. 6)", fontsize=10)
    return fig


def _grouped(frame: pd.DataFrame, value: str) -> pd.DataFrame:
    g = frame.groupby(["compensation", "payload_mass_kg", "k"])[value]
    return g.agg(["mean", "std", "count"]).reset_index()


def k_axis(ax, ks: Sequence[float]) -> None:
    """A K axis whose ticks are the K values that were run, labelled as typed (``300``,
    ``1000``, ``2500``), on a log scale when they span more than a factor of 5."""
    ks = sorted(float(k) for k in ks)
    if ks and ks[-1] / max(ks[0], 1e-9) > 5:
        ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(ks))
    ax.xaxis.set_major_formatter(FixedFormatter([f"{k:g}" for k in ks]))
    ax.xaxis.set_minor_locator(NullLocator())  # a log axis would label 4×10², 6×10², ...
    if len(ks) > 6:
        ax.tick_params(axis="x", labelrotation=45)


def fig_sweep(frame: pd.DataFrame) -> Figure:
    """Sag and RMSE against K, with and without compensation, one marker per payload mass.

    ``frame`` is :func:`admitsim.results.runs_frame`; seeds are averaged (error bars: sample
    std). The measured points are not joined: a straight segment between two K values is no
    prediction of what lies between them. The grey curves are the spring's static sag
    m g / K, drawn smoothly over the K range, which the runs without compensation follow.
    The K ticks are the K values run.
    """
    fig = _figure(10.0, 4.0)
    ax_s, ax_r = fig.subplots(1, 2)
    masses = sorted(frame["payload_mass_kg"].unique())
    ks = np.array(sorted(frame["k"].unique()), dtype=float)
    markers = "osD^v<>ph"
    for ax, col, ylabel in ((ax_s, "sag_mm", "sag (mm)"), (ax_r, "rmse_z_mm", "RMSE z (mm)")):
        g = _grouped(frame.dropna(subset=[col]), col)
        for (comp, mass), sub in g.groupby(["compensation", "payload_mass_kg"]):
            sub = sub.sort_values("k")
            colour = "tab:blue" if comp else "tab:red"
            ax.errorbar(sub["k"], sub["mean"], yerr=sub["std"].fillna(0.0), capsize=2,
                        marker=markers[masses.index(mass) % len(markers)], ls="none",
                        color=colour, mfc=colour if comp else "white", mew=1.2,
                        label=f"{'comp.' if comp else 'no comp.'}, {mass:g} kg", zorder=3)
        ax.set_xlabel("K (N/m)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        k_axis(ax, ks)
    if ks.size > 1:
        kk = np.geomspace(ks.min(), ks.max(), _THEORY_POINTS)
        for i, mass in enumerate(masses):
            sag_mm = spring_sag_mm(mass, kk)
            ax_s.plot(kk, sag_mm, color="0.45", lw=1.0, zorder=2,
                      label="m g / K (spring alone)" if i == 0 else "_nolegend_",
                      gid=f"theory:{mass:g}")
            ax_s.annotate(f"{mass:g} kg", (kk[0], sag_mm[0]), xytext=(4, 0),
                          textcoords="offset points", fontsize=7, color="0.35", va="bottom")
    ax_s.set_title("sag against K", fontsize=10)
    ax_r.set_title("RMSE z against K (Table 3's error)", fontsize=10)
    for ax in (ax_s, ax_r):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(f"sweep: {len(frame)} runs", fontsize=10)
    return fig


def text_colour(rgba: Sequence[float]) -> str:
    """Black or white, whichever contrasts more with the background ``rgba`` (WCAG 2
    relative luminance of sRGB; the two contrast equally at a luminance of 0.179)."""
    lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgba[:3]]
    lum = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
    return "black" if (lum + 0.05) / 0.05 >= 1.05 / (lum + 0.05) else "white"


def fig_completion_map(frame: pd.DataFrame) -> Figure:
    """Fraction of completed runs over K × payload mass, one panel per compensation setting.

    Each cell is annotated completed/N, in black or white by the cell's luminance. A setting
    that was not run is hatched grey and says so: blank white would read as the colour map's
    pale middle (half the runs completed).
    """
    comps = sorted(frame["compensation"].astype(bool).unique())
    ks = sorted(frame["k"].unique())
    masses = sorted(frame["payload_mass_kg"].unique())
    fig = _figure(max(4.0, 1.0 + 0.9 * len(ks)) * len(comps), 1.5 + 0.6 * len(masses))
    axes = np.atleast_1d(fig.subplots(1, len(comps), squeeze=False)[0])
    cmap = matplotlib.colormaps["RdYlGn"]
    im = None
    for ax, comp in zip(axes, comps):
        sub = frame[frame["compensation"].astype(bool) == comp]
        frac = np.full((len(masses), len(ks)), np.nan)
        counts: dict[tuple[int, int], tuple[int, int]] = {}
        for (mass, k), cell in sub.groupby(["payload_mass_kg", "k"]):
            i, j = masses.index(mass), ks.index(k)
            ok = int(cell["completed"].astype(bool).sum())
            frac[i, j] = ok / len(cell)
            counts[(i, j)] = (ok, len(cell))
        im = ax.imshow(frac, origin="lower", cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto")
        for i in range(len(masses)):
            for j in range(len(ks)):
                if (i, j) in counts:
                    ok, n = counts[(i, j)]
                    ax.text(j, i, f"{ok}/{n}", ha="center", va="center", fontsize=8,
                            color=text_colour(cmap(frac[i, j])))
                else:
                    ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1.0, 1.0, facecolor="0.85",
                                           edgecolor="0.55", hatch="///", lw=0.0,
                                           gid=f"not-run:{i},{j}"))
                    ax.text(j, i, "not run", ha="center", va="center", fontsize=7,
                            color="0.2", bbox={"facecolor": "0.85", "edgecolor": "none",
                                               "pad": 1.0})
        ax.set_xticks(range(len(ks)), [f"{k:g}" for k in ks])
        ax.set_yticks(range(len(masses)), [f"{m:g}" for m in masses])
        ax.set_xlabel("K (N/m)")
        ax.set_ylabel("payload mass (kg)")
        ax.set_title("with compensation" if comp else "no compensation", fontsize=10)
    if im is not None:
        fig.colorbar(im, ax=list(axes), label="completed (fraction of runs)")
    fig.suptitle(f"task completion: {len(frame)} runs", fontsize=10)
    return fig


def save(fig: Figure, out_dir: Path | str, stem: str,
         formats: Sequence[str] = FORMATS, dpi: int = 150) -> list[Path]:
    """Write ``fig`` as ``<out_dir>/<stem>.<fmt>`` for each format (``dpi`` for PNG)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        p = out / f"{stem}.{fmt}"
        fig.savefig(p, dpi=dpi)
        paths.append(p)
    return paths


def _representative(coll: Collection) -> dict[tuple[int, str], Run]:
    """One run per paper experiment and engine, ``(exp, engine) -> run``, PyBullet's first:
    no variant preferred, then the lowest seed, among the runs with a readable time series
    (a seed whose series is missing or damaged gives way to the next)."""
    candidates: dict[tuple[int, str], list] = {}
    for r in coll.runs:
        e = r.paper_exp
        if e is None or not r.series_readable or not r.has_series:
            continue
        seed = r.metrics.get("seed")
        seed_key = (0, seed, "") if isinstance(seed, int) and not isinstance(seed, bool) \
            else (1, 0, str(seed))  # a foreign metrics.json's seed ("zero") sorts last
        key = (bool(r.variant), r.partial, seed_key, str(r.path))
        candidates.setdefault((e, r.engine), []).append((key, r))
    return {group: min(candidates[group], key=lambda kr: kr[0])[1]
            for group in sorted(candidates, key=lambda g: (g[1] != "pybullet", g[1], g[0]))}


def _engine_stem(engine: str) -> str:
    """A figure file's suffix for its engine: none for PyBullet (the files read as before)."""
    return "" if engine == "pybullet" else f"_{engine}"


def _slug(run: Run, roots: Sequence[Path]) -> str:
    for root in roots:
        try:
            rel = run.path.resolve().relative_to(Path(root).resolve())
            s = "_".join(rel.parts)
            if s:
                return s.replace(" ", "_")
        except ValueError:
            continue
    return run.path.name


def _unique_stems(runs: Sequence[Run], roots: Sequence[Path]) -> list[str]:
    """``fig45_<folder>`` per run, unique: two roots' job ``0``, or ``r 1`` and ``r_1``,
    would write one file over the other. A clash takes its root's name, then a number."""
    stems = [f"fig45_{_slug(r, roots)}" for r in runs]
    clash = {s for s in stems if stems.count(s) > 1}
    for i, r in enumerate(runs):
        if stems[i] in clash:
            root = next((Path(root) for root in roots
                         if Path(root).resolve() in r.path.resolve().parents), None)
            if root is not None:
                stems[i] = f"fig45_{root.resolve().name}_{_slug(r, roots)}".replace(" ", "_")
    seen: dict[str, int] = {}
    for i, s in enumerate(stems):
        seen[s] = seen.get(s, 0) + 1
        if seen[s] > 1:
            stems[i] = f"{s}_{seen[s]}"
    return stems


def write_figures(coll: Collection, out_dir: Path | str, each: bool = False,
                  formats: Sequence[str] = FORMATS,
                  dpi: int = 150) -> tuple[list[Path], list[str]]:
    """Write every figure the runs allow into ``out_dir``.

    Figs. 4/5 for one run per paper experiment (every run with ``each``), Fig. 6 when some
    run matches a paper experiment, the sweep plots when more than one K was run, the
    completion map when more than one K or payload was run; each engine's apart (a file name
    ends ``_mujoco`` for MuJoCo's runs; PyBullet's read as before). Returns the files and one
    message per figure that could not be drawn.
    """
    out = Path(out_dir)
    written: list[Path] = []
    messages: list[str] = []
    reps = _representative(coll)
    if each:
        per_run = list(zip(coll.runs, _unique_stems(coll.runs, coll.roots)))
    else:
        per_run = [(r, f"fig45_exp{e}{_engine_stem(engine)}") for (e, engine), r in reps.items()]
    for run, stem in per_run:
        if not run.series_readable:
            messages.append(f"{run.path}: no Fig. 4/5 (its time series cannot be read)")
            continue
        try:
            fig = fig_mass_and_z(run)
        except (ValueError, KeyError) as err:
            messages.append(f"{run.path}: no Fig. 4/5 ({err})")
            continue
        written += save(fig, out, stem, formats, dpi)
    if reps:
        for engine in dict.fromkeys(engine for _, engine in reps):  # one Fig. 6 per engine
            lines = {e: r for (e, eng), r in reps.items() if eng == engine}
            written += save(fig_z_error(lines), out, f"fig6_z_error{_engine_stem(engine)}",
                            formats, dpi)
    else:
        messages.append("no run with a readable time series matches a paper experiment: "
                        "no Fig. 6")
    whole = runs_frame(coll.runs)
    engines = sorted(whole["engine"].unique(), key=lambda e: (e != "pybullet", e)) \
        if not whole.empty else []
    for engine in engines:  # the sweep plots of each engine apart: its runs are not pooled
        frame = whole[whole["engine"] == engine]
        tail = _engine_stem(engine)
        if frame["k"].nunique() > 1:
            written += save(fig_sweep(frame), out, f"sweep_sag_rmse{tail}", formats, dpi)
        if frame["k"].nunique() > 1 or frame["payload_mass_kg"].nunique() > 1:
            written += save(fig_completion_map(frame), out, f"sweep_completion{tail}",
                            formats, dpi)
    from admitsim.results.compliance import (
        compliance_runs,
        fig_contact_force,
        fig_push_displacement,
    )

    if compliance_runs(coll.runs):
        for name, make in (("push_displacement", fig_push_displacement),
                           ("contact_force", fig_contact_force)):
            try:
                written += save(make(coll.runs), out, name, formats, dpi)
            except ValueError as err:
                messages.append(f"no {name} figure ({err})")
    from admitsim.results.six_axes import fig_orientation_sag, six_axes_runs

    if six_axes_runs(coll.runs):
        try:
            written += save(fig_orientation_sag(coll.runs), out, "orientation_sag", formats, dpi)
        except ValueError as err:
            messages.append(f"no orientation figure ({err})")
    return written, messages

