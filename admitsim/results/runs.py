"""Reading run folders: what the trials wrote, and the folders that could not be used.

Everything here reads only what trials wrote (``metrics.json``, ``timeseries.parquet`` or its
chunks, ``.hydra/overrides.yaml`` and ``.hydra/config.yaml``); nothing is re-run and nothing
imports a simulator. :func:`collect` walks folders (single runs ``outputs/runs/*``, sweeps
``outputs/multirun/<time>/<job>/``, or any tree of them) and returns the runs it could read
and the folders it skipped, each with its reason.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from admitsim.recorder import CHUNKS_DIR, TIMESERIES, read_timeseries
from admitsim.results.paper import match_paper

__all__ = ["NUMERIC_METRICS", "Collection", "Run", "Skipped", "collect", "find_run_dirs",
           "read_run", "runs_frame"]

#: Overrides that define a paper setting (or name a seed), or change nothing a trial does
#: (overwrite: where it may write), and so never make a variant.
_SETTING_KEYS = {"exp", "k", "compensation", "payload.mass", "seed", "backend", "overwrite"}
#: Files or folders whose presence makes a folder a run folder.
_RUN_MARKERS = ("metrics.json", ".hydra", TIMESERIES, CHUNKS_DIR)
#: Names the tables command writes; a folder with only these is not a run.
_OUR_OUTPUTS = {"figures"}
#: metrics.json keys a run cannot be placed in any table without.
_REQUIRED = ("k", "compensation", "payload_mass_kg", "completed")
#: Metrics that are numbers (averaged in the tables, NaN in :func:`runs_frame` when missing).
NUMERIC_METRICS = ["sag_mm", "sag_theory_mm", "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg",
                   "mass_estimate_std_kg", "t_lift_s", "sim_time_s", "wall_time_s",
                   "max_tracking_lag_mm", "overshoot_mm", "time_at_speed_cap_s", "task_time_s"]


@dataclass
class Run:
    """One run folder as read from disk.

    ``metrics`` is metrics.json (or, for a run killed before writing it, the metrics
    recomputed from its time-series chunks), with ``k`` the stiffness along z, N/m (and
    ``k_axes`` the three when it was given per axis); ``swept`` the command-line overrides from
    ``.hydra/overrides.yaml`` (key -> value as typed, Hydra's own keys left out); ``config``
    the resolved ``.hydra/config.yaml`` (None when there is none); ``series_error`` why its
    time series cannot be read (None: it can, or it has none).
    """

    path: Path
    metrics: dict
    swept: dict[str, str] = field(default_factory=dict)
    config: dict | None = None
    partial: bool = False
    notes: list[str] = field(default_factory=list)
    #: Why its ``timeseries.parquet`` cannot be read (a truncated or foreign file), or None.
    series_error: str | None = None
    #: It has a time series on disk (the joined file or chunks); a bare metrics.json has none.
    has_series: bool = True

    @property
    def paper_exp(self) -> int | None:
        """The paper experiment whose setting this run ran, or None."""
        return match_paper(self)

    @property
    def engine(self) -> str:
        """The backend that ran it: ``backend.name`` of its ``.hydra/config.yaml``; for a
        run without one (copied without its hidden folder), the backend class its
        metrics.json names (``MujocoBackend`` is ``mujoco``); else ``pybullet``, the default."""
        backend = (self.config or {}).get("backend")
        if isinstance(backend, dict):
            return str(backend.get("name", "pybullet"))
        info = self.metrics.get("backend")
        cls = info.get("backend") if isinstance(info, dict) else info
        cls = cls if isinstance(cls, str) else ""
        from admitsim.backends import BACKENDS

        known = next((name for name in BACKENDS if cls.lower() in (name, name + "backend")),
                     None)
        # A foreign metrics.json's name goes into file names: letters, digits and _ only.
        return known or re.sub(r"[^0-9A-Za-z]+", "_", cls).strip("_") or "pybullet"

    @property
    def series_readable(self) -> bool:
        """Its time series can be read (``series_error`` is None)."""
        return self.series_error is None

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
    """The runs read under ``roots`` and the folders skipped there."""

    runs: list[Run]
    skipped: list[Skipped]
    roots: list[Path]


def find_run_dirs(roots: Iterable[Path | str]) -> list[Path]:
    """Every run folder under ``roots`` (a root may itself be one), sorted, deduplicated.

    A run folder holds ``metrics.json``, ``.hydra/``, ``timeseries.parquet`` or
    ``timeseries.chunks/``. Run folders are not searched further, nor are hidden folders
    (``.hydra``, ``.submitit``). Symbolic links to folders are followed (a sweep's runs
    linked into a folder of chosen runs), each folder once, so a link back up ends there.
    """
    found: list[Path] = []
    visited: set[Path] = set()  # resolved: a folder reached twice (a link, two roots) once
    for root in roots:
        for dirpath, dirnames, filenames in os.walk(Path(root), followlinks=True):
            here = Path(dirpath)
            rp = here.resolve()
            if rp in visited:
                dirnames[:] = []
                continue
            visited.add(rp)
            names = set(filenames) | set(dirnames)
            if any(m in names for m in _RUN_MARKERS) and _is_run(names):
                found.append(here)
                dirnames[:] = []
                continue
            dirnames[:] = sorted(d for d in dirnames
                                 if not d.startswith(".") and d not in _OUR_OUTPUTS)
    return sorted(found, key=_natural_key)


def _is_run(names: set[str]) -> bool:
    # A sweep's root holds multirun.yaml and job folders, never a run's files.
    return not ("multirun.yaml" in names and "metrics.json" not in names)


def _natural_key(p: Path) -> list:
    """Sort key in which ``job10`` comes after ``job9``: digit runs compare as numbers."""
    import re

    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", str(p)) if s]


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


def read_run(path: Path | str) -> Run | Skipped:
    """Read one run folder; a folder that cannot be used comes back as :class:`Skipped`."""
    path = Path(path)
    swept, note_o = _read_overrides(path)
    config, note_c = _read_config(path)
    notes = [n for n in (note_o, note_c) if n]
    has_final = (path / TIMESERIES).exists()
    chunks = path / CHUNKS_DIR
    has_chunks = chunks.is_dir() and any(chunks.glob("part-*.parquet"))
    mfile = path / "metrics.json"
    if not mfile.exists():
        # Killed while it ran (chunks) or between joining its time series and writing its
        # metrics (a sweep's worker stopped by its launcher): recomputed from what it wrote.
        if (has_chunks or has_final) and config is not None:
            return _run_without_metrics(path, swept, config, notes)
        return Skipped(path, "no metrics.json" + (" (a time series but no .hydra/config.yaml)"
                                                   if has_chunks or has_final else ""))
    try:
        metrics = json.loads(mfile.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        first = str(err).splitlines()[0][:80] if str(err) else ""
        return Skipped(path, f"metrics.json unreadable: {type(err).__name__}: {first}".rstrip(": "))
    if not isinstance(metrics, dict):
        return Skipped(path, f"metrics.json is a {type(metrics).__name__}, not an object")
    missing = [k for k in _REQUIRED if metrics.get(k) is None]
    if missing:
        return Skipped(path, f"metrics.json lacks {', '.join(missing)}")
    try:
        k = metrics["k"]
        if isinstance(k, list):
            # Per axis: the tables' K is the z axis's, the one every metric measures; the
            # three are kept for the paper's rule and the sweep table.
            metrics["k_axes"] = [float(v) for v in k]
            k = metrics["k_axes"][2]
        metrics["k"] = float(k)
        metrics["payload_mass_kg"] = float(metrics["payload_mass_kg"])
    except (TypeError, ValueError, IndexError):
        return Skipped(path, "metrics.json: k or payload_mass_kg is not a number")
    if config is None and note_c is None:
        notes.append("no .hydra/config.yaml: its engine and paper experiment are taken from "
                     "its metrics.json")
    partial = bool(metrics.get("partial")) or (has_chunks and not has_final)
    if partial:
        notes.append("partial: time series incomplete")
    if not has_final and not has_chunks:
        notes.append("no time series")
    why = _unreadable(path / TIMESERIES) if has_final else None
    if why is not None:
        notes.append(f"time series unreadable ({why}): its metrics.json is used, no figure")
    return Run(path, metrics, swept, config, partial, notes, series_error=why,
               has_series=has_final or has_chunks)


def _unreadable(path: Path) -> str | None:
    """Why a Parquet file cannot be read (its footer and schema: a truncated or foreign file),
    or None."""
    import pyarrow.parquet as pq

    try:
        pq.read_metadata(path)
    except Exception as err:  # noqa: BLE001 - any reason is the file's, said in one line
        first = str(err).splitlines()[0][:100] if str(err) else ""
        return f"{type(err).__name__}: {first}".rstrip(": ")
    return None


def _run_without_metrics(path: Path, swept: dict, config: dict,
                         notes: list[str]) -> Run | Skipped:
    """A run killed before it wrote metrics.json (or still running): its metrics computed
    from the chunks it finished, or from its joined time series, by the function the trial
    uses (:func:`admitsim.summary.run_metrics`), with its validated config. Marked partial,
    not completed."""
    from omegaconf import OmegaConf

    from admitsim.config import ConfigError, validate
    from admitsim.summary import run_metrics

    try:
        conf = validate(OmegaConf.create(config))
    except ConfigError as err:
        return Skipped(path, f"no metrics.json, and its .hydra/config.yaml does not validate "
                             f"today ({err})")
    # Unreadable chunks raise here, and collect() reports the folder as unreadable.
    df, _ = read_timeseries(path)
    if df is None or df.empty:
        return Skipped(path, "no metrics.json and empty time series")
    try:
        t = df["t_s"].to_numpy()
        metrics = run_metrics(conf, path, failure="no_metrics (killed or still running)",
                              waypoints_reached=int(df["waypoint"].max()) - 1,
                              sim_time_s=float(t[-1] - t[0]), wall_time_s=None)
    except (KeyError, TypeError, ValueError) as err:  # a column missing from older data
        return Skipped(path, f"no metrics.json and chunks unusable ({type(err).__name__})")
    source = "time-series chunks" if (path / CHUNKS_DIR).is_dir() else "its time series"
    return Run(path, metrics, swept, config, True,
               notes + [f"partial: no metrics.json, metrics recomputed from {source}"])


def collect(roots: Sequence[Path | str]) -> Collection:
    """Read every run folder under ``roots``; a folder that raises is skipped, not fatal. A
    simulated trial found twice is counted once (:func:`_repeats`)."""
    runs: list[Run] = []
    skipped: list[Skipped] = []
    for d in find_run_dirs(roots):
        try:
            r = read_run(d)
        except Exception as err:  # noqa: BLE001 - a broken folder must never stop the tables
            first = str(err).splitlines()[0] if str(err) else ""
            r = Skipped(d, f"unreadable run data ({type(err).__name__}: {first[:160]})")
        (runs if isinstance(r, Run) else skipped).append(r)
    repeats = _repeats(runs)
    runs = [r for r in runs if r.path not in repeats]
    skipped += [Skipped(path, why) for path, why in repeats.items()]
    return Collection(runs, skipped, [Path(r) for r in roots])


#: Keys of a run's config that change nothing its trial does (where it may write).
_NOT_THE_TRIAL = ("overwrite",)
#: metrics.json keys that are the machine's clock, not the trial's outcome.
_CLOCK = ("wall_time_s", "real_time_factor", "loop_wall_s", "physics_wall_s")


def _repeats(runs: Sequence[Run]) -> dict[Path, str]:
    """The runs that repeat another's simulated trial, each with its reason. The same resolved
    ``.hydra/config.yaml`` (its seed included) on a simulated engine is the same trial, so a
    sweep read twice (copied, or run again into another folder) would count each seed twice,
    and the tables' N and standard deviations would say so. Such runs count once when their
    metrics (the clock's aside) are the same too; a partial run counts as a repeat of a
    complete one of its config. Runs of one config with different results (another version
    of admitsim or of the engine) are all kept, each with a note. Of the repeats, the complete
    run is kept before a partial one, then the newest metrics. A real robot's runs
    (``BackendConf.simulated`` false) repeat nothing, nor does a run without its config."""
    from admitsim.backends import BACKENDS, backend_module

    same: dict[str, list[Run]] = {}
    for r in runs:
        backend = (r.config or {}).get("backend")
        name = backend.get("name") if isinstance(backend, dict) else None
        if name not in BACKENDS or not backend_module(name).SCHEMA.simulated:
            continue
        trial = {k: v for k, v in r.config.items() if k not in _NOT_THE_TRIAL}
        same.setdefault(json.dumps(trial, sort_keys=True, default=str), []).append(r)
    repeats: dict[Path, str] = {}
    for group in same.values():
        if len(group) < 2:
            continue
        outcomes: dict[str, list[Run]] = {}
        for r in group:
            if not r.partial:
                outcome = {k: v for k, v in r.metrics.items() if k not in _CLOCK}
                key = json.dumps(outcome, sort_keys=True, default=str)
                outcomes.setdefault(key, []).append(r)
        keep = {id(r): _newest(rs) for rs in outcomes.values() for r in rs}
        kept = list({id(k): k for k in keep.values()}.values())
        fallback = kept[0] if kept else _newest(group)  # a partial run's: any complete one
        for r in group:
            k = keep.get(id(r), fallback)
            if k is not r:
                same_metrics = "" if r.partial else ", and the same metrics"
                repeats[r.path] = (f"the same simulated trial as {k.path} (identical "
                                   f".hydra/config.yaml, seed included{same_metrics}): "
                                   "counted once, that run kept")
        if len(kept) > 1:
            for r in kept:
                others = ", ".join(str(o.path) for o in kept if o is not r)
                r.notes.append(f"the same .hydra/config.yaml as {others} but other results "
                               "(another version of admitsim or of the engine?): each counted")
    return repeats


def _newest(runs: Sequence[Run]) -> Run:
    return max(runs, key=lambda r: _mtime(r.path / "metrics.json"))


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return float("-inf")


def runs_frame(runs: Sequence[Run]) -> pd.DataFrame:
    """One row per run: its metrics, its swept keys (prefixed ``swept:``) and its folder.

    The table columns come first (:data:`NUMERIC_METRICS` as floats, NaN when missing), then
    every other key of metrics.json in its order: numbers, flags and text as they are, a
    dictionary's scalars as ``key.sub`` (``backend.dt``), a list as its JSON text
    (``com_estimate_m``, ``pushes``), so that a metric a run writes is in ``runs.csv``
    without being listed here."""
    rows = []
    for r in runs:
        row = {"path": str(r.path), "paper_exp": r.paper_exp, "engine": r.engine,
               "variant": r.variant, "partial": r.partial}
        for key in ("exp", "label", "k", "compensation", "payload_mass_kg", "completed",
                    "failure_reason", "waypoints_reached", "waypoints_total", "seed", "ticks"):
            row[key] = r.metrics.get(key)
        for key in NUMERIC_METRICS:
            v = r.metrics.get(key)
            row[key] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) \
                else np.nan
        for key, v in r.metrics.items():
            if isinstance(v, dict):
                for sub, w in v.items():
                    name = f"{key}.{sub}"
                    if name not in row:
                        row[name] = _cell(w)
            elif key not in row:
                row[key] = _cell(v)
        for key, v in r.swept.items():
            row[f"swept:{key}"] = v
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(v: Any) -> Any:
    """A metrics.json value as one CSV cell: a scalar as it is, anything else as JSON."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return json.dumps(v, default=str)
