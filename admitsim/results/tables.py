"""Building and writing the tables: the paper's Tables 2 and 3, a sweep table, the report.

:func:`table2`, :func:`table3` and :func:`general_table` group the runs (repeated seeds of one
setting give mean ± std and N) and return a :class:`Table`: numeric data for CSV and the
strings shown in Markdown and LaTeX (both written by pandas), with the number of runs it used.
:func:`write_tables` writes them all beside a Markdown report.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from admitsim.core.metrics import spring_sag_mm
from admitsim.results.paper import PAPER, PAPER_PAYLOAD_KG, PaperExperiment, per_axis_text
from admitsim.results.runs import Collection, Run, runs_frame

__all__ = ["Table", "general_table", "report_markdown", "table2", "table3", "tables_for",
           "write_tables"]


@dataclass
class Table:
    """A rebuilt table: ``data`` (numbers, for CSV), ``shown`` (strings, for Markdown and
    LaTeX), a title and the number of runs it used."""

    name: str
    title: str
    data: pd.DataFrame
    shown: pd.DataFrame
    n_runs: int
    notes: list[str] = field(default_factory=list)

    @property
    def caption(self) -> str:
        return f"{self.title} — from {self.n_runs} run{'s' if self.n_runs != 1 else ''}"

    def markdown(self) -> str:
        """The caption in bold, the table (GitHub pipe table, by pandas), then the notes."""
        lines = [f"**{self.caption}**", ""]
        if self.shown.empty:
            lines.append("_(no runs)_")
        else:
            cells = self.shown.astype(str).map(lambda s: s.replace("|", "\\|"))
            cells.columns = [str(c).replace("|", "\\|") for c in cells.columns]  # "Peak |F|"
            # disable_numparse: the cells are formatted already ("2.50" must stay "2.50").
            lines.append(cells.to_markdown(index=False, disable_numparse=True))
        lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"

    def latex(self) -> str:
        """A booktabs ``table`` environment (by pandas' Styler), labelled ``tab:sim-<name>``."""
        shown = self.shown.astype(str)
        styler = (shown.style.hide(axis="index").format(escape="latex")
                  .format_index(escape="latex", axis=1))
        tex = styler.to_latex(caption=self.caption, label=f"tab:sim-{self.name}",
                              position="ht", position_float="centering", hrules=True,
                              column_format="l" + "c" * (len(shown.columns) - 1))
        return "".join(_TEX_SYMBOLS.get(ch, ch) for ch in tex)


#: The non-ASCII symbols of the shown tables, for a LaTeX without Unicode input (pandas
#: escapes LaTeX's own special characters; ``<`` and ``>`` are inverted marks in OT1 text).
_TEX_SYMBOLS = {"±": r"$\pm$", "·": r"$\cdot$", "<": r"$<$", ">": r"$>$", "—": "---",
                "−": "$-$", "√": r"$\surd$", "≈": r"$\approx$", "×": r"$\times$"}


def _stats(values: Iterable[Any]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (NaN for one value) and count of the finite values."""
    v = np.array([float(x) for x in values
                  if isinstance(x, (int, float)) and not isinstance(x, bool)
                  and math.isfinite(float(x))])
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


def _mass_error_pct(run) -> float | None:
    """``|m̂ - m| / m`` of a run's mass estimate against its payload, %; None without one."""
    m_hat, m = run.metrics.get("mass_estimate_kg"), run.metrics.get("payload_mass_kg")
    return None if m_hat is None or not m else 100.0 * abs(m_hat - m) / m


def engine_suffix(engine: str) -> str:
    """What a setting's text adds for its engine: nothing for PyBullet, the default (so the
    rows of PyBullet's runs read as before), else ``, mujoco``."""
    return "" if engine == "pybullet" else f", {engine}"


def _group_by(runs: Iterable[Any], setting_of, order) -> dict[tuple, list]:
    """The runs grouped by ``setting_of(run)``, the groups sorted by ``order(setting)``."""
    groups: dict[tuple, list] = {}
    for r in runs:
        groups.setdefault(setting_of(r), []).append(r)
    return dict(sorted(groups.items(), key=lambda kv: order(kv[0])))


def _fmt(mean: float, std: float, n_valid: int, n: int, digits: int) -> str:
    if n_valid == 0:
        return "n/a" if n else "—"
    s = f"{mean:.{digits}f}"
    if n_valid > 1:
        s += f" ± {std:.{digits}f}"
    if n_valid < n:
        s += f" ({n_valid} of {n})"
    return s


def _completion(group: Sequence[Run]) -> tuple[int, str]:
    n = len(group)
    ok = sum(bool(r.metrics.get("completed")) for r in group)
    if n == 0:
        return 0, "—"
    if n == 1:
        r = group[0].metrics
        return ok, "Success" if ok else f"Fail ({r.get('failure_reason') or '?'})"
    reasons = sorted({str(r.metrics.get("failure_reason")) for r in group
                      if not r.metrics.get("completed")})
    s = f"{ok}/{n} success"
    return ok, s + (f" (fail: {', '.join(reasons)})" if reasons else "")


def _notes_for(group: Sequence[Run]) -> str:
    n_partial = sum(r.partial for r in group)
    return f"{n_partial} partial" if n_partial else ""


def _paper_groups(runs: Sequence[Run]) -> dict[tuple[int, str, str], list[Run]]:
    groups: dict[tuple[int, str, str], list[Run]] = {}
    for r in runs:
        e = r.paper_exp
        if e is not None:
            groups.setdefault((e, r.engine, r.variant), []).append(r)
    return groups


def _paper_rows(runs: Sequence[Run]) -> list[tuple[PaperExperiment, str, list[Run]]]:
    """(paper row, variant, runs) for every paper experiment (one row with no runs when none
    matched) and every engine and variant of it that was run (the runs of one row share
    their engine: ``Run.engine``)."""
    groups = _paper_groups(runs)
    out = []
    for e, p in PAPER.items():
        keys = sorted((eng, v) for (ge, eng, v) in groups if ge == e)
        if not keys:
            out.append((p, "", []))
        for eng, v in keys:
            out.append((p, v, groups[(e, eng, v)]))
    return out


def _engine(group: Sequence[Run]) -> str:
    return group[0].engine if group else ""


def _comp(b: bool) -> str:
    return "Yes" if b else "No"


def table2(runs: Sequence[Run]) -> Table:
    """Table 2 (Summary of Experiments): completion and sag, simulation beside the paper,
    with the spring's static sag m g / K."""
    rows, shown = [], []
    has_variant = False
    used = 0
    for p, variant, group in _paper_rows(runs):
        n = len(group)
        used += n
        ok, completion = _completion(group)
        sag = _stats(r.metrics.get("sag_mm") for r in group)
        mass = _stats(r.metrics.get("mass_estimate_kg") for r in group)
        theory = float(spring_sag_mm(PAPER_PAYLOAD_KG, p.k))
        has_variant |= bool(variant)
        rows.append({
            "exp": p.exp, "k_n_per_m": p.k, "compensation": p.compensation,
            "engine": _engine(group), "variant": variant,
            "n": n, "n_completed": ok, "paper_completed": p.completed,
            "sag_mm_mean": sag[0], "sag_mm_std": sag[1], "sag_mm_n": sag[2],
            "paper_sag": p.sag, "sag_theory_mm": theory,
            "mass_estimate_kg_mean": mass[0], "mass_estimate_kg_std": mass[1],
            "n_partial": sum(r.partial for r in group),
        })
        shown.append({
            "Exp.": str(p.exp), "K (N/m)": f"{p.k:g}", "M comp.": _comp(p.compensation),
            "Engine": _engine(group) or "—", "variant": variant or "—", "N": str(n),
            "Completion (sim)": completion,
            "Completion (paper)": "Success" if p.completed else "Fail",
            "Sag sim (mm)": _fmt(*sag, n, 2),
            "Sag paper (mm)": p.sag,
            "m·g/K (mm)": f"{theory:.1f}",
            "Mass est. sim (kg)": _fmt(*mass, n, 3),
            "notes": _notes_for(group),
        })
    shown_df = _drop_empty(pd.DataFrame(shown), has_variant)
    notes = [
        ("A run counts for an experiment by what it ran (K, compensation, 1.5 kg payload, "
        "default task, M = 4 kg, B = 2 sqrt(MK)), not by its exp label."),
        ("Sag (sim): mean of p0_z − tcp_z over the 0.5 s ending settle_s after the lift "
        "(admitsim/core/metrics.py). m·g/K: static sag of the spring with no compensation."),
        "Mean ± sample std over seeds when N > 1.",
    ]
    return Table("table2", "Table 2: Summary of experiments (simulation beside paper)",
                 pd.DataFrame(rows), shown_df, used, notes)


def _drop_empty(shown: pd.DataFrame, has_variant: bool) -> pd.DataFrame:
    """Drop the variant and notes columns of a shown table when they would be empty."""
    if not has_variant:
        shown = shown.drop(columns="variant")
    if not shown["notes"].astype(bool).any():
        shown = shown.drop(columns="notes")
    return shown


def table3(runs: Sequence[Run]) -> Table:
    """Table 3 (RMSE of position tracking), simulation beside the paper."""
    rows, shown = [], []
    used = 0
    has_variant = False
    for p, variant, group in _paper_rows(runs):
        n = len(group)
        used += n
        has_variant |= bool(variant)
        rm = _stats(r.metrics.get("rmse_z_mm") for r in group)
        rm0 = _stats(r.metrics.get("rmse_z_p0_mm") for r in group)
        rows.append({"exp": p.exp, "k_n_per_m": p.k, "compensation": p.compensation,
                     "engine": _engine(group),
                     "variant": variant, "n": n, "rmse_z_mm_mean": rm[0], "rmse_z_mm_std": rm[1],
                     "rmse_z_mm_n": rm[2], "rmse_z_p0_mm_mean": rm0[0],
                     "rmse_z_p0_mm_std": rm0[1], "paper_rmse_mm": p.rmse_mm,
                     "n_partial": sum(r.partial for r in group)})
        setting = f"{p.exp}: k={p.k:g}, " + ("+ Mass Comp." if p.compensation else "No Comp.")
        shown.append({"Experiment": setting, "Engine": _engine(group) or "—",
                      "variant": variant or "—", "N": str(n),
                      "RMSE sim (mm)": _fmt(*rm, n, 3),
                      "RMSE sim vs p0 (mm)": _fmt(*rm0, n, 3),
                      "RMSE paper (mm)": f"{p.rmse_mm:.3f}", "notes": _notes_for(group)})
    shown_df = _drop_empty(pd.DataFrame(shown), has_variant)
    notes = [
        ("RMSE sim: Eq. (16) over the 500 control steps from the lift, of p_a,z − p_ref,z "
        "(p_ref: the same admittance rule with no payload); vs p0: of p_a,z − p_0,z, "
        "Eq. (16) taken literally (admitsim/core/metrics.py)."),
    ]
    return Table("table3", "Table 3: RMSE of position tracking (simulation beside paper)",
                 pd.DataFrame(rows), shown_df, used, notes)


_GENERAL_FIRST = ["exp", "k", "compensation", "payload.mass"]


def general_table(runs: Sequence[Run]) -> Table:
    """Every swept key (from ``.hydra/overrides.yaml``) against the metrics, one row per
    setting (seeds pooled). Holds every run, each marked with the paper experiment it
    matches, so that a sweep's grid has no holes."""
    keys: set[str] = set()
    for r in runs:
        keys |= {k for k in r.swept if k not in ("seed", "backend")}
    other = sorted(keys - set(_GENERAL_FIRST))
    groups: dict[tuple, list[Run]] = {}
    for r in runs:
        m = r.metrics
        gk = (_exp_key(m), float(m["k"]), per_axis_text(m.get("k_axes", m["k"])),
              bool(m["compensation"]), float(m["payload_mass_kg"]), r.engine) \
            + tuple(r.swept.get(k, "") for k in other)
        groups.setdefault(gk, []).append(r)
    rows, shown = [], []
    for gk in sorted(groups, key=lambda g: tuple(_sortable(x) for x in g)):
        group = groups[gk]
        exp, k, k_text, comp, mass, engine = gk[:6]
        n = len(group)
        ok, completion = _completion(group)
        st = {key: _stats(r.metrics.get(key) for r in group)
              for key in ("sag_mm", "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg",
                          "max_tracking_lag_mm", "overshoot_mm", "time_at_speed_cap_s",
                          "task_time_s")}
        paper = group[0].paper_exp
        row = {"exp": exp, "k_n_per_m": k, "compensation": comp, "payload_mass_kg": mass,
               "engine": engine}
        row["k_axes_n_per_m"] = k_text
        row.update({key: v for key, v in zip(other, gk[6:])})
        row.update({"paper_exp": paper, "n": n, "n_completed": ok,
                    "sag_theory_mm": float(spring_sag_mm(mass, k))})
        for key, (mean, std, nv) in st.items():
            row.update({f"{key}_mean": mean, f"{key}_std": std, f"{key}_n": nv})
        row["n_partial"] = sum(r.partial for r in group)
        rows.append(row)
        s = {"exp": exp, "K (N/m)": k_text, "M comp.": _comp(comp), "payload (kg)": f"{mass:g}",
             "Engine": engine}
        s.update({key: v or "—" for key, v in zip(other, gk[6:])})
        s.update({"paper exp": str(paper) if paper else "—", "N": str(n),
                  "Completion": completion,
                  "Sag (mm)": _fmt(*st["sag_mm"], n, 2),
                  "m·g/K (mm)": f"{spring_sag_mm(mass, k):.1f}",
                  "RMSE (mm)": _fmt(*st["rmse_z_mm"], n, 3),
                  "RMSE vs p0 (mm)": _fmt(*st["rmse_z_p0_mm"], n, 3),
                  "Mass est. (kg)": _fmt(*st["mass_estimate_kg"], n, 3),
                  "Lag (mm)": _fmt(*st["max_tracking_lag_mm"], n, 2),
                  "Overshoot (mm)": _fmt(*st["overshoot_mm"], n, 2),
                  "At cap (s)": _fmt(*st["time_at_speed_cap_s"], n, 3),
                  "Task time (s)": _fmt(*st["task_time_s"], n, 2),
                  "notes": _notes_for(group)})
        shown.append(s)
    shown_df = pd.DataFrame(shown)
    if not shown_df.empty and not shown_df["notes"].astype(bool).any():
        shown_df = shown_df.drop(columns="notes")
    notes = [("Swept keys from each run's .hydra/overrides.yaml; exp, K, compensation and "
             "payload from its metrics.json. Seeds are pooled (mean ± sample std)."),
             ("exp: the run's exp key where its K and compensation are that experiment's "
              "(— where they were overridden: the K and M comp. columns say what ran); paper "
              "exp: the paper's experiment the run is, payload, task, M and B included.")]
    if any("k_axes" in r.metrics for r in runs):
        notes.append("K per axis is written x-y-z; its m·g/K is along z, the axis of every "
                     "metric.")
    return Table("sweep", "Sweep: every swept key against the metrics",
                 pd.DataFrame(rows), shown_df, len(runs), notes)


def _exp_key(m: dict) -> str:
    """The run's ``exp`` key as the sweep table shows it: the number where the run's K and
    compensation are that experiment's (Table 1), "—" where either was overridden (``exp=3
    k=800`` ran no experiment 3)."""
    from admitsim.results.paper import PAPER, same_value

    exp = m.get("exp")
    try:
        paper = PAPER[int(exp)]
    except (KeyError, TypeError, ValueError):
        return "—"
    k = m.get("k_axes", m.get("k"))
    ks = k if isinstance(k, (list, tuple)) else [k]
    ok = all(same_value(float(v), paper.k) for v in ks) \
        and bool(m.get("compensation")) == paper.compensation
    return str(paper.exp) if ok else "—"


def _sortable(x: Any):
    try:
        return (0, float(x), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(x))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def tables_for(coll: Collection) -> list[Table]:
    """Tables 2 and 3, the sweep table when some run does not fit the paper's settings, and
    Table 4 and the push table when some run was pushed or pressed
    (:mod:`admitsim.results.compliance`), Table 5 when some run carried an off-centre payload
    (:mod:`admitsim.results.six_axes`)."""
    from admitsim.results.compliance import compliance_runs, push_table, table4
    from admitsim.results.six_axes import six_axes_runs, table5

    tables = [table2(coll.runs), table3(coll.runs)]
    if any(r.paper_exp is None for r in coll.runs):
        tables.append(general_table(coll.runs))
    if compliance_runs(coll.runs):
        tables.append(table4(coll.runs))
        if not push_table(coll.runs).shown.empty:
            tables.append(push_table(coll.runs))
    if six_axes_runs(coll.runs):
        tables.append(table5(coll.runs))
    return tables


def report_markdown(coll: Collection, tables: Sequence[Table]) -> str:
    """The whole report: a header with the counts, every table, the skipped and partial runs."""
    n_partial = sum(r.partial for r in coll.runs)
    head = [(f"# admitsim results: {len(coll.runs)} run{'s' if len(coll.runs) != 1 else ''} read"
            f"{f' ({n_partial} partial)' if n_partial else ''}, {len(coll.skipped)} skipped"),
            "", "From: " + ", ".join(f"`{r}`" for r in coll.roots), ""]
    body = [t.markdown() for t in tables]
    tail = []
    if coll.skipped:
        tail += [f"**Skipped ({len(coll.skipped)})**", ""]
        tail += [f"- `{s.path}`: {s.reason}" for s in coll.skipped]
        tail.append("")
    partial = [r for r in coll.runs if r.partial or r.notes]
    if partial:
        tail += ["**Runs with notes**", ""]
        tail += [f"- `{r.path}`: {'; '.join(r.notes)}" for r in partial]
        tail.append("")
    return "\n".join(head) + "\n" + "\n".join(body) + "\n" + "\n".join(tail)


def write_tables(coll: Collection, out_dir: Path | str) -> tuple[str, list[Path]]:
    """Write ``tables.md``, and ``<table>.md|.tex|.csv`` for each table plus ``runs.csv``
    (one row per run) into ``out_dir``. Returns the report's Markdown and the files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tables = tables_for(coll)
    report = report_markdown(coll, tables)
    written = [out / "tables.md"]
    written[0].write_text(report)
    for t in tables:
        for suffix, text in ((".md", t.markdown()), (".tex", t.latex())):
            (out / f"{t.name}{suffix}").write_text(text)
            written.append(out / f"{t.name}{suffix}")
        t.data.to_csv(out / f"{t.name}.csv", index=False)
        written.append(out / f"{t.name}.csv")
    runs_frame(coll.runs).to_csv(out / "runs.csv", index=False)
    written.append(out / "runs.csv")
    if coll.skipped:
        pd.DataFrame({"path": [str(s.path) for s in coll.skipped],
                      "reason": [s.reason for s in coll.skipped]}).to_csv(
            out / "skipped.csv", index=False)
        written.append(out / "skipped.csv")
    return report, written
