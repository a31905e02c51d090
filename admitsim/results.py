"""Reading run folders and rebuilding the paper's Tables 2 and 3 from them.

Everything here reads only what trials wrote (``metrics.json``, ``timeseries.parquet`` or its
chunks, ``.hydra/overrides.yaml`` and ``.hydra/config.yaml``); nothing is re-run and nothing
imports a simulator. Pure pandas.

* :func:`collect` walks folders (single runs ``outputs/runs/*``, sweeps
  ``outputs/multirun/<time>/<job>/``, or any tree of them) and returns the runs it could read
  and the folders it skipped, each with its reason.
* A run *matches* one of the paper's experiments (Table 1) by what it ran, not by its ``exp``
  label: its stiffness, its compensation, the 1.5 kg payload, the default task and the paper's
  virtual mass and damping (M = 4 kg, B = 2 sqrt(MK)). ``exp=4 k=1800`` is experiment 1.
* :func:`table2`, :func:`table3` and :func:`general_table` group the runs (repeated seeds of
  one setting give mean ± std and N) and return a :class:`Table`: numeric data for CSV and the
  strings shown in Markdown and LaTeX, with the number of runs it used.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from admitsim.frames import G
from admitsim.recorder import CHUNKS_DIR, TIMESERIES, read_timeseries

__all__ = [
    "PAPER",
    "PAPER_PAYLOAD_KG",
    "Collection",
    "PaperExperiment",
    "Run",
    "Skipped",
    "Table",
    "collect",
    "find_run_dirs",
    "general_table",
    "read_run",
    "runs_frame",
    "table2",
    "table3",
    "write_tables",
]

@dataclass(frozen=True)
class PaperExperiment:
    """One row of the paper's Tables 1-3."""

    exp: int
    k: float  # N/m
    compensation: bool
    completed: bool
    sag: str  # as printed in Table 2 ("< 3.5" for experiment 3)
    sag_mm: float  # its number (the bound for "< 3.5")
    rmse_mm: float  # Table 3


#: The paper's values (Tables 1-3), all with a 1.5 kg payload, M = 4 kg, B = 2 sqrt(MK).
PAPER: dict[int, PaperExperiment] = {
    1: PaperExperiment(1, 1800.0, False, False, "8.1", 8.1, 9.530),
    2: PaperExperiment(2, 2500.0, False, True, "3.5", 3.5, 4.705),
    3: PaperExperiment(3, 300.0, True, True, "< 3.5", 3.5, 1.988),
    4: PaperExperiment(4, 300.0, False, False, "46.8", 46.8, 20.584),
}
PAPER_PAYLOAD_KG = 1.5
PAPER_M_KG = 4.0

#: Overrides that define a paper setting (or name a seed) and so never make a variant.
_SETTING_KEYS = {"exp", "k", "compensation", "payload.mass", "seed"}
#: Files or folders whose presence makes a folder a run folder.
_RUN_MARKERS = ("metrics.json", ".hydra", TIMESERIES, CHUNKS_DIR)
#: Names the tables command writes; a folder with only these is not a run.
_OUR_OUTPUTS = {"figures"}
#: Metrics averaged in the tables (metrics.json key -> CSV/column stem).
_NUMERIC = ["sag_mm", "sag_theory_mm", "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg",
            "mass_estimate_std_kg", "t_lift_s", "sim_time_s", "wall_time_s"]


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------


@dataclass
class Run:
    """One run folder as read from disk.

    ``metrics`` is metrics.json (or, for a run killed before writing it, the metrics
    recomputed from its time-series chunks); ``swept`` the command-line overrides from
    ``.hydra/overrides.yaml`` (key -> value as typed, Hydra's own keys left out); ``config``
    the resolved ``.hydra/config.yaml`` (None when there is none).
    """

    path: Path
    metrics: dict
    swept: dict[str, str] = field(default_factory=dict)
    config: dict | None = None
    partial: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def paper_exp(self) -> int | None:
        """The paper experiment whose setting this run ran, or None."""
        return match_paper(self)

    @property
    def variant(self) -> str:
        """Overrides other than the setting and the seed (e.g. ``max_duration_s=4``)."""
        return " ".join(f"{k}={v}" for k, v in sorted(self.swept.items())
                        if k not in _SETTING_KEYS)

    def timeseries(self) -> pd.DataFrame | None:
        """The run's time series (joined file or, for a partial run, its chunks)."""
        df, _ = read_timeseries(self.path)
        return df


@dataclass
class Skipped:
    """A folder that looked like a run but could not be used, and why."""

    path: Path
    reason: str


@dataclass
class Collection:
    runs: list[Run]
    skipped: list[Skipped]
    roots: list[Path]


def find_run_dirs(roots: Iterable[Path | str]) -> list[Path]:
    """Every run folder under ``roots`` (a root may itself be one), sorted, deduplicated.

    A run folder holds ``metrics.json``, ``.hydra/``, ``timeseries.parquet`` or
    ``timeseries.chunks/``. Run folders are not searched further, nor are hidden folders
    (``.hydra``, ``.submitit``).
    """
    found: list[Path] = []
    seen: set[Path] = set()
    for root in roots:
        root = Path(root)
        for dirpath, dirnames, filenames in os.walk(root):
            here = Path(dirpath)
            names = set(filenames) | set(dirnames)
            if any(m in names for m in _RUN_MARKERS) and _is_run(here, names):
                rp = here.resolve()
                if rp not in seen:
                    seen.add(rp)
                    found.append(here)
                dirnames[:] = []
                continue
            dirnames[:] = sorted(d for d in dirnames
                                 if not d.startswith(".") and d not in _OUR_OUTPUTS)
    return sorted(found, key=_natural_key)


def _is_run(path: Path, names: set[str]) -> bool:
    # A sweep's root holds multirun.yaml and job folders, never a run's files.
    return not ("multirun.yaml" in names and "metrics.json" not in names)


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in _split_digits(str(p))]


def _split_digits(s: str) -> list[str]:
    out, cur = [], ""
    for ch in s:
        if cur and ch.isdigit() != cur[-1].isdigit():
            out.append(cur)
            cur = ""
        cur += ch
    if cur:
        out.append(cur)
    return out


def _read_overrides(path: Path) -> tuple[dict[str, str], str | None]:
    f = path / ".hydra" / "overrides.yaml"
    if not f.exists():
        return {}, None
    import yaml

    try:
        items = yaml.safe_load(f.read_text()) or []
        if not isinstance(items, list):
            raise TypeError("not a list")
    except Exception as err:  # noqa: BLE001 - any broken file is a note, not a stop
        return {}, f"overrides.yaml unreadable ({type(err).__name__})"
    swept: dict[str, str] = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.lstrip("+~")
        if not sep or key.startswith("hydra"):  # hydra.sweep.dir, hydra/launcher=...
            continue
        swept[key] = value
    return swept, None


def _read_config(path: Path) -> tuple[dict | None, str | None]:
    f = path / ".hydra" / "config.yaml"
    if not f.exists():
        return None, None
    from omegaconf import OmegaConf

    try:
        cfg = OmegaConf.load(f)
        return OmegaConf.to_container(cfg, resolve=True), None  # resolves k: ${oc.select:...}
    except Exception as err:  # noqa: BLE001
        return None, f"config.yaml unreadable ({type(err).__name__})"


_REQUIRED = ("k", "compensation", "payload_mass_kg", "completed")


def read_run(path: Path | str) -> Run | Skipped:
    """Read one run folder; a folder that cannot be used comes back as :class:`Skipped`."""
    path = Path(path)
    swept, note_o = _read_overrides(path)
    config, note_c = _read_config(path)
    notes = [n for n in (note_o, note_c) if n]
    has_final = (path / TIMESERIES).exists()
    has_chunks = any((path / CHUNKS_DIR).glob("part-*.parquet")) if (path / CHUNKS_DIR).is_dir() \
        else False
    mfile = path / "metrics.json"
    if not mfile.exists():
        if has_chunks and config is not None:
            return _run_from_chunks(path, swept, config, notes)
        return Skipped(path, "no metrics.json" + (" (time-series chunks but no .hydra/config.yaml)"
                                                   if has_chunks else ""))
    try:
        metrics = json.loads(mfile.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return Skipped(path, f"metrics.json unreadable: {type(err).__name__}: "
                             f"{str(err).splitlines()[0][:80] if str(err) else ''}".rstrip(": "))
    if not isinstance(metrics, dict):
        return Skipped(path, f"metrics.json is a {type(metrics).__name__}, not an object")
    missing = [k for k in _REQUIRED if metrics.get(k) is None]
    if missing:
        return Skipped(path, f"metrics.json lacks {', '.join(missing)}")
    try:
        metrics["k"] = float(metrics["k"])
        metrics["payload_mass_kg"] = float(metrics["payload_mass_kg"])
    except (TypeError, ValueError):
        return Skipped(path, "metrics.json: k or payload_mass_kg is not a number")
    partial = bool(metrics.get("partial")) or (has_chunks and not has_final)
    if partial:
        notes.append("partial: time series incomplete")
    if not has_final and not has_chunks:
        notes.append("no time series")
    return Run(path, metrics, swept, config, partial, notes)


def _run_from_chunks(path: Path, swept: dict, config: dict, notes: list[str]) -> Run | Skipped:
    """A run killed before it wrote metrics.json (or still running): its metrics recomputed
    from the chunks it finished, with the settings in its config. Marked partial, not
    completed."""
    from admitsim.core.metrics import trial_metrics

    df, _ = read_timeseries(path)
    if df is None or df.empty:
        return Skipped(path, "no metrics.json and empty time series")
    try:
        data = {c: df[c].to_numpy() for c in df.columns}
        m = trial_metrics(data, settle_s=float(config.get("settle_s", 3.0)),
                          rmse_steps=int(config.get("rmse_steps", 500)))
        k = float(config["k"])
        mass = float(config["payload"]["mass"])
        metrics = {
            "exp": config.get("exp"), "k": k, "compensation": bool(config["compensation"]),
            "payload_mass_kg": mass, "completed": False,
            "failure_reason": "no_metrics (killed or still running)",
            "waypoints_reached": int(df["waypoint"].max()) - 1 if "waypoint" in df else None,
            "waypoints_total": len(config.get("task", {}).get("waypoints", [])) or None,
            **m, "sag_theory_mm": 1000.0 * mass * G / k,
            "sim_time_s": float(df["t_s"].iloc[-1] - df["t_s"].iloc[0]),
            "seed": config.get("seed"), "ticks": len(df), "partial": True,
        }
    except (KeyError, TypeError, ValueError) as err:
        return Skipped(path, f"no metrics.json and chunks unusable ({type(err).__name__})")
    metrics = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
               for k, v in metrics.items()}
    return Run(path, metrics, swept, config, True,
               notes + ["partial: no metrics.json, metrics recomputed from time-series chunks"])


def collect(roots: Sequence[Path | str]) -> Collection:
    """Read every run folder under ``roots``."""
    runs: list[Run] = []
    skipped: list[Skipped] = []
    for d in find_run_dirs(roots):
        try:
            r = read_run(d)
        except Exception as err:  # noqa: BLE001 - a broken folder must never stop the tables
            first = str(err).splitlines()[0] if str(err) else ""
            r = Skipped(d, f"unreadable run data ({type(err).__name__}: {first[:160]})")
        (runs if isinstance(r, Run) else skipped).append(r)
    return Collection(runs, skipped, [Path(r) for r in roots])


# --------------------------------------------------------------------------------------------
# Matching runs to the paper
# --------------------------------------------------------------------------------------------


def _default_task() -> dict:
    from admitsim.config import TaskConf

    return asdict(TaskConf())


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def match_paper(run: Run) -> int | None:
    """The paper experiment (1-4) whose setting the run ran, else None.

    Stiffness and compensation as in Table 1, a 1.5 kg payload, and, when the run's config is
    on disk, the default task, M = 4 kg and B = 2 sqrt(MK).
    """
    m = run.metrics
    if not math.isclose(float(m["payload_mass_kg"]), PAPER_PAYLOAD_KG, rel_tol=1e-9):
        return None
    cfg = run.config
    if cfg is not None:
        task = cfg.get("task")
        if task is not None and not _same(task, _default_task()):
            return None
        if not _same(cfg.get("m", PAPER_M_KG), PAPER_M_KG):
            return None
        if cfg.get("b") is not None or not _same(cfg.get("damping_ratio", 1.0), 1.0):
            return None
    for p in PAPER.values():
        if math.isclose(float(m["k"]), p.k, rel_tol=1e-9) and bool(m["compensation"]) == p.compensation:
            return p.exp
    return None


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def runs_frame(runs: Sequence[Run]) -> pd.DataFrame:
    """One row per run: its metrics, its swept keys (prefixed ``swept:``) and its folder."""
    rows = []
    for r in runs:
        row = {"path": str(r.path), "paper_exp": r.paper_exp, "variant": r.variant,
               "partial": r.partial}
        for key in ("exp", "k", "compensation", "payload_mass_kg", "completed", "failure_reason",
                    "waypoints_reached", "waypoints_total", "seed", "ticks"):
            row[key] = r.metrics.get(key)
        for key in _NUMERIC:
            v = r.metrics.get(key)
            row[key] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) \
                else np.nan
        for key, v in r.swept.items():
            row[f"swept:{key}"] = v
        rows.append(row)
    return pd.DataFrame(rows)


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
        lines = [f"**{self.caption}**", ""]
        if self.shown.empty:
            lines.append("_(no runs)_")
        else:
            cols = list(self.shown.columns)
            lines.append("| " + " | ".join(cols) + " |")
            lines.append("|" + "|".join("---" for _ in cols) + "|")
            for _, row in self.shown.iterrows():
                lines.append("| " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |")
        lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines).rstrip() + "\n"

    def latex(self) -> str:
        cols = list(self.shown.columns)
        align = "l" + "c" * (len(cols) - 1)
        out = ["\\begin{table}[ht]", "  \\centering",
               f"  \\caption{{{_tex(self.caption)}}}", f"  \\label{{tab:sim-{self.name}}}",
               f"  \\begin{{tabular}}{{{align}}}", "    \\toprule",
               "    " + " & ".join(_tex(c) for c in cols) + " \\\\", "    \\midrule"]
        for _, row in self.shown.iterrows():
            out.append("    " + " & ".join(_tex(str(v)) for v in row) + " \\\\")
        out += ["    \\bottomrule", "  \\end{tabular}", "\\end{table}"]
        return "\n".join(out) + "\n"


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
        "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
        "±": r"$\pm$", "·": r"$\cdot$", "<": r"$<$", ">": r"$>$", "—": "---", "−": "$-$",
        "√": r"$\surd$", "≈": r"$\approx$", "×": r"$\times$"}


def _tex(s: str) -> str:
    return "".join(_TEX.get(ch, ch) for ch in s)


def _stats(values: Iterable[Any]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (NaN for one value) and count of the finite values."""
    v = np.array([float(x) for x in values if isinstance(x, (int, float)) and not isinstance(x, bool)
                  and math.isfinite(float(x))])
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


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


def _paper_groups(runs: Sequence[Run]) -> dict[tuple[int, str], list[Run]]:
    groups: dict[tuple[int, str], list[Run]] = {}
    for r in runs:
        e = r.paper_exp
        if e is not None:
            groups.setdefault((e, r.variant), []).append(r)
    return groups


def _paper_rows(runs: Sequence[Run]) -> list[tuple[PaperExperiment, str, list[Run]]]:
    """(paper row, variant, runs) for every paper experiment (one row with no runs when none
    matched) and every variant of it that was run."""
    groups = _paper_groups(runs)
    out = []
    for e, p in PAPER.items():
        variants = sorted(v for (ge, v) in groups if ge == e)
        if not variants:
            out.append((p, "", []))
        for v in variants:
            out.append((p, v, groups[(e, v)]))
    return out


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
        theory = 1000.0 * PAPER_PAYLOAD_KG * G / p.k
        has_variant |= bool(variant)
        rows.append({
            "exp": p.exp, "k_n_per_m": p.k, "compensation": p.compensation, "variant": variant,
            "n": n, "n_completed": ok, "paper_completed": p.completed,
            "sag_mm_mean": sag[0], "sag_mm_std": sag[1], "sag_mm_n": sag[2],
            "paper_sag": p.sag, "sag_theory_mm": theory,
            "mass_estimate_kg_mean": mass[0], "mass_estimate_kg_std": mass[1],
            "n_partial": sum(r.partial for r in group),
        })
        shown.append({
            "Exp.": str(p.exp), "K (N/m)": f"{p.k:g}", "M comp.": _comp(p.compensation),
            "variant": variant or "—", "N": str(n),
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
                     "variant": variant, "n": n, "rmse_z_mm_mean": rm[0], "rmse_z_mm_std": rm[1],
                     "rmse_z_mm_n": rm[2], "rmse_z_p0_mm_mean": rm0[0],
                     "rmse_z_p0_mm_std": rm0[1], "paper_rmse_mm": p.rmse_mm,
                     "n_partial": sum(r.partial for r in group)})
        setting = f"{p.exp}: k={p.k:g}, " + ("+ Mass Comp." if p.compensation else "No Comp.")
        shown.append({"Experiment": setting, "variant": variant or "—", "N": str(n),
                      "RMSE sim (mm)": _fmt(*rm, n, 3),
                      "RMSE sim vs p0 (mm)": _fmt(*rm0, n, 3),
                      "RMSE paper (mm)": f"{p.rmse_mm:.3f}", "notes": _notes_for(group)})
    shown_df = _drop_empty(pd.DataFrame(shown), has_variant)
    notes = [
        ("RMSE sim: Eq. (15) over the 500 control steps from the lift, of p_a,z − p_ref,z "
        "(p_ref: the same admittance rule with no payload); vs p0: of p_a,z − p_0,z, "
        "Eq. (15) taken literally (admitsim/core/metrics.py)."),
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
        keys |= {k for k in r.swept if k != "seed"}
    other = sorted(keys - set(_GENERAL_FIRST))
    groups: dict[tuple, list[Run]] = {}
    for r in runs:
        m = r.metrics
        gk = (str(m.get("exp")), float(m["k"]), bool(m["compensation"]),
              float(m["payload_mass_kg"])) + tuple(r.swept.get(k, "") for k in other)
        groups.setdefault(gk, []).append(r)
    rows, shown = [], []
    for gk in sorted(groups, key=lambda g: tuple(_sortable(x) for x in g)):
        group = groups[gk]
        exp, k, comp, mass = gk[:4]
        n = len(group)
        ok, completion = _completion(group)
        st = {key: _stats(r.metrics.get(key) for r in group)
              for key in ("sag_mm", "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg")}
        paper = group[0].paper_exp
        row = {"exp": exp, "k_n_per_m": k, "compensation": comp, "payload_mass_kg": mass}
        row.update({key: v for key, v in zip(other, gk[4:])})
        row.update({"paper_exp": paper, "n": n, "n_completed": ok,
                    "sag_theory_mm": 1000.0 * mass * G / k})
        for key, (mean, std, nv) in st.items():
            row.update({f"{key}_mean": mean, f"{key}_std": std, f"{key}_n": nv})
        row["n_partial"] = sum(r.partial for r in group)
        rows.append(row)
        s = {"exp": exp, "K (N/m)": f"{k:g}", "M comp.": _comp(comp), "payload (kg)": f"{mass:g}"}
        s.update({key: v or "—" for key, v in zip(other, gk[4:])})
        s.update({"paper exp": str(paper) if paper else "—", "N": str(n),
                  "Completion": completion,
                  "Sag (mm)": _fmt(*st["sag_mm"], n, 2),
                  "m·g/K (mm)": f"{1000.0 * mass * G / k:.1f}",
                  "RMSE (mm)": _fmt(*st["rmse_z_mm"], n, 3),
                  "RMSE vs p0 (mm)": _fmt(*st["rmse_z_p0_mm"], n, 3),
                  "Mass est. (kg)": _fmt(*st["mass_estimate_kg"], n, 3),
                  "notes": _notes_for(group)})
        shown.append(s)
    shown_df = pd.DataFrame(shown)
    if not shown_df.empty and not shown_df["notes"].astype(bool).any():
        shown_df = shown_df.drop(columns="notes")
    notes = [("Swept keys from each run's .hydra/overrides.yaml; exp, K, compensation and "
             "payload from its metrics.json. Seeds are pooled (mean ± sample std).")]
    return Table("sweep", "Sweep: every swept key against the metrics",
                 pd.DataFrame(rows), shown_df, len(runs), notes)


def _sortable(x: Any):
    try:
        return (0, float(x), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(x))


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def tables_for(coll: Collection) -> list[Table]:
    """Tables 2 and 3, and the sweep table when some run does not fit the paper's settings."""
    tables = [table2(coll.runs), table3(coll.runs)]
    if any(r.paper_exp is None for r in coll.runs):
        tables.append(general_table(coll.runs))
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
