"""The aggregator: tables and figures rebuilt from run folders, and bad folders survived.

The run folders are made by the real trial loop driven by the kinematic test double
(tests/fakes.py), with the ``.hydra/`` files Hydra would write beside them.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from fakes import FakeBackend
from omegaconf import OmegaConf

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.results import PAPER, collect, general_table, table2, table3, write_tables
from admitsim.trial import run_trial

#: (overrides, folder). Short trials: the lift is at about 1.2-1.7 s, the RMSE segment ends
#: 1 s later. exp=4 k=1800 is experiment 1's setting under another label.
JOBS = [
    (["exp=1"], "0"),
    (["exp=2"], "1"),
    (["exp=3", "seed=0"], "2"),
    (["exp=3", "seed=1"], "3"),
    (["exp=4"], "4"),
    (["exp=4", "k=1800"], "5"),
    (["exp=3", "payload.mass=3.0"], "6"),
    (["exp=4", "k=1000"], "7"),
]
#: The sag is taken settle_s after the lift; a trial that stops while carrying before then has
#: none (NaN), so these 3 s trials take it 1.2 s after the lift, which each of them reaches.
SETTLE_S = 1.2
SHORT = ["max_duration_s=3", f"settle_s={SETTLE_S}"]


def make_run(root: Path, overrides: list[str], name: str) -> Path:
    """One run folder as ``python run.py`` would leave it (the fake backend instead of
    PyBullet): metrics.json, timeseries.parquet and .hydra/{config,overrides}.yaml."""
    d = root / name
    (d / ".hydra").mkdir(parents=True)
    cfg = compose(overrides)
    OmegaConf.save(cfg, d / ".hydra" / "config.yaml")
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    run_trial(validate(cfg), d, backend_factory=FakeBackend, quiet=True)
    return d


@pytest.fixture(scope="session")
def sweep_dir(tmp_path_factory) -> Path:
    """A sweep folder with the paper's four settings (experiment 3 twice, experiment 1 once
    under the label exp=4) and two settings outside the paper. Read-only: copy to change."""
    root = tmp_path_factory.mktemp("multirun")
    (root / "multirun.yaml").write_text("hydra: {}\n")
    for overrides, name in JOBS:
        make_run(root, overrides + SHORT, name)
    return root


@pytest.fixture
def sweep_copy(sweep_dir, tmp_path) -> Path:
    dst = tmp_path / "sweep"
    shutil.copytree(sweep_dir, dst)
    return dst


# ---- independent recomputation, from the definitions in admitsim/core/metrics.py ----------


def recompute(df: pd.DataFrame, settle_s: float = SETTLE_S, steps: int = 500
              ) -> tuple[float, float]:
    """(sag_mm, rmse_z_mm) from the columns, by their documented definitions:
    RMSE of pa_z - pref_z over the ``steps`` ticks from the first carrying tick; sag the mean
    of p0_z - tcp_z over the 0.5 s ending settle_s after the lift (or at the release)."""
    carrying = df["carrying"].to_numpy(dtype=bool)
    i0 = int(np.argmax(carrying))
    assert carrying[i0], "the payload was never lifted"
    pa, pref = df["pa_z_m"].to_numpy(), df["pref_z_m"].to_numpy()
    e = (pa - pref)[i0:i0 + steps]
    rmse_mm = 1000.0 * math.sqrt(float(np.sum(e * e)) / len(e))
    t = df["t_s"].to_numpy()
    released = np.where(~carrying[i0:])[0]
    i1 = i0 + int(released[0]) if len(released) else len(t)
    rel = t[i0:i1] - t[i0]
    end = min(settle_s, rel[-1])
    win = [i0 + j for j in range(len(rel)) if end - 0.5 <= rel[j] <= end]
    gap = df["p0_z_m"].to_numpy()[win] - df["tcp_z_m"].to_numpy()[win]
    return 1000.0 * float(sum(gap) / len(gap)), rmse_mm


def recomputed(root: Path, name: str) -> tuple[float, float]:
    return recompute(pd.read_parquet(root / name / "timeseries.parquet"))


def test_tables_match_values_recomputed_from_the_time_series(sweep_dir):
    """Each paper row of Tables 2 and 3 holds the sag and RMSE that the runs' own time series
    give (one run: that value; two seeds: their mean and sample std)."""
    coll = collect([sweep_dir])
    t2 = table2(coll.runs).data.set_index("exp")
    t3 = table3(coll.runs).data.set_index("exp")
    members = {1: ["0", "5"], 2: ["1"], 3: ["2", "3"], 4: ["4"]}
    for exp, names in members.items():
        vals = np.array([recomputed(sweep_dir, n) for n in names])
        assert t2.loc[exp, "n"] == len(names)
        assert t2.loc[exp, "sag_mm_mean"] == pytest.approx(vals[:, 0].mean(), abs=1e-9)
        assert t3.loc[exp, "rmse_z_mm_mean"] == pytest.approx(vals[:, 1].mean(), abs=1e-9)
        if len(names) > 1:
            assert t2.loc[exp, "sag_mm_std"] == pytest.approx(vals[:, 0].std(ddof=1), abs=1e-9)
            assert t3.loc[exp, "rmse_z_mm_std"] == pytest.approx(vals[:, 1].std(ddof=1),
                                                                 abs=1e-9)
        assert t3.loc[exp, "paper_rmse_mm"] == PAPER[exp].rmse_mm
    # The physics of the double: without compensation the sag approaches the spring's m g / K
    # (within 10 %: this short trial's sag is taken 1.2 s after the lift, before it has fully
    # settled).
    assert t2.loc[4, "sag_mm_mean"] == pytest.approx(t2.loc[4, "sag_theory_mm"], rel=0.1)
    assert t2.loc[4, "sag_theory_mm"] == pytest.approx(1000 * 1.5 * 9.81 / 300)


def test_runs_match_the_paper_by_setting_not_by_label(sweep_dir):
    """exp=4 with k=1800 ran experiment 1's setting and is counted there; a 3 kg payload or a
    different K is no paper experiment and appears only in the sweep table."""
    coll = collect([sweep_dir])
    by_name = {r.path.name: r.paper_exp for r in coll.runs}
    assert by_name == {"0": 1, "1": 2, "2": 3, "3": 3, "4": 4, "5": 1, "6": None, "7": None}
    assert table2(coll.runs).n_runs == 6 and table3(coll.runs).n_runs == 6
    g = general_table(coll.runs)
    assert g.n_runs == 8
    rows = g.data.set_index(["k_n_per_m", "payload_mass_kg", "compensation"])
    assert pd.isna(rows.loc[(1000.0, 1.5, False), "paper_exp"])
    assert pd.isna(rows.loc[(300.0, 3.0, True), "paper_exp"])
    assert len(g.data.query("k_n_per_m == 1800")) == 2  # one row per exp label (1 and 4)
    assert "max_duration_s" in g.shown.columns  # a swept key has a column


def test_a_changed_task_is_no_paper_experiment(tmp_path):
    """The paper's settings include its task: a run with another waypoint threshold is not
    counted as experiment 3, whatever its K and compensation."""
    make_run(tmp_path, ["exp=3", "task.epsilon=0.005", "max_duration_s=3"], "0")
    coll = collect([tmp_path])
    assert coll.runs[0].paper_exp is None
    assert table2(coll.runs).n_runs == 0


def test_a_run_older_than_a_task_key_still_matches_the_paper(sweep_copy):
    """A run folder written before a task key existed (its config.yaml lacks the key) ran
    the default task of its time: it still counts for its experiment; a task key that differs
    from today's default does not."""
    cfg_file = sweep_copy / "2" / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(cfg_file.read_text())
    del cfg["task"]["gripper_wait_s"]
    cfg_file.write_text(yaml.safe_dump(cfg))
    cfg["task"]["timeout_s"] = 2 * cfg["task"]["timeout_s"]
    (sweep_copy / "3" / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    runs = {r.path.name: r for r in collect([sweep_copy]).runs}
    assert runs["2"].paper_exp == 3 and runs["3"].paper_exp is None


def test_a_stiffness_per_axis_is_read_and_matched_per_axis(sweep_copy):
    """metrics.json with K per axis: the same K on all three axes is still the paper's
    setting; [1000, 1000, 300] is not experiment 4 although its z stiffness is 300 N/m, and
    the sweep table shows it as 1000-1000-300 with the z axis's m g / K (49.0 mm)."""
    for name, k in (("4", [300.0, 300.0, 300.0]), ("7", [1000.0, 1000.0, 300.0])):
        f = sweep_copy / name / "metrics.json"
        m = json.loads(f.read_text())
        m["k"] = k
        f.write_text(json.dumps(m))
    coll = collect([sweep_copy])
    runs = {r.path.name: r for r in coll.runs}
    assert not coll.skipped
    assert runs["4"].paper_exp == 4 and runs["7"].paper_exp is None
    assert runs["7"].metrics["k"] == 300.0 and runs["7"].metrics["k_axes"] == [1000, 1000, 300]
    row = general_table(coll.runs).shown.query("`K (N/m)` == '1000-1000-300'")
    assert len(row) == 1 and row["m·g/K (mm)"].item() == "49.0"


def test_corrupt_and_empty_folders_are_skipped_and_reported(sweep_copy, capsys):
    """A broken metrics.json, a folder with only .hydra/, and a metrics.json that is not an
    object are listed as skipped with their reasons; the tables are still built from the rest
    and say how many runs they used."""
    from admitsim.commands.tables import main

    (sweep_copy / "2" / "metrics.json").write_text('{"exp": 3, "k": 30')
    (sweep_copy / "1" / "metrics.json").unlink()
    (sweep_copy / "1" / "timeseries.parquet").unlink()
    (sweep_copy / "7" / "metrics.json").write_text("[1, 2]")
    assert main([str(sweep_copy)]) == 0
    shown = capsys.readouterr().out
    assert "5 runs read, 3 skipped" in shown
    assert re.search(r"2`: metrics.json unreadable: JSONDecodeError", shown)
    assert re.search(r"1`: no metrics.json", shown)
    assert re.search(r"7`: metrics.json is a list", shown)
    assert "Table 2: Summary of experiments (simulation beside paper) — from 4 runs" in shown
    skipped = pd.read_csv(sweep_copy / "skipped.csv")
    assert sorted(Path(p).name for p in skipped["path"]) == ["1", "2", "7"]


def test_partial_runs_are_read_as_partial(sweep_copy):
    """A run that says partial, and a run killed before metrics.json (only time-series
    chunks), are read and marked partial; the killed run's sag comes from its chunks."""
    m = json.loads((sweep_copy / "0" / "metrics.json").read_text())
    m["partial"] = True
    (sweep_copy / "0" / "metrics.json").write_text(json.dumps(m))
    killed = sweep_copy / "4"
    written = json.loads((killed / "metrics.json").read_text())
    df = pd.read_parquet(killed / "timeseries.parquet")
    (killed / "timeseries.chunks").mkdir()
    for i, start in enumerate(range(0, len(df), 600)):
        part = killed / "timeseries.chunks" / f"part-{i:05d}.parquet"
        df.iloc[start:start + 600].to_parquet(part)
    (killed / "timeseries.parquet").unlink()
    (killed / "metrics.json").unlink()

    coll = collect([sweep_copy])
    runs = {r.path.name: r for r in coll.runs}
    assert runs["0"].partial and runs["4"].partial and not runs["1"].partial
    assert runs["4"].metrics["completed"] is False
    assert runs["4"].metrics["sag_mm"] == pytest.approx(recompute(df)[0], abs=1e-9)
    # One function finalises the metrics: what the aggregator computes from the chunks is
    # what the trial wrote from the same data (all but how the trial ended and its clock).
    measured = ["label", "setting", "k", "payload_mass_kg", "waypoints_total", "sag_mm",
                "sag_theory_mm", "rmse_z_mm", "rmse_z_p0_mm", "mass_estimate_kg",
                "mass_estimate_std_kg", "t_lift_s", "sim_time_s", "seed", "ticks"]
    assert {k: runs["4"].metrics[k] for k in measured} == {k: written[k] for k in measured}
    assert runs["4"].metrics["waypoints_reached"] == written["waypoints_reached"]
    t2 = table2(coll.runs)
    assert t2.data.set_index("exp").loc[4, "n_partial"] == 1
    assert "1 partial" in t2.markdown()
    report, _ = write_tables(coll, sweep_copy)
    assert "(2 partial)" in report and "recomputed from time-series chunks" in report


def test_a_simulated_trial_read_twice_is_counted_once(sweep_dir, tmp_path):
    """The same sweep read from two folders (a copy, or the sweep run again elsewhere): each
    simulated trial is counted once, so Table 2's N and standard deviations are those of one
    sweep, and every repeat is listed as skipped with the run kept. A complete run is kept
    before a partial repeat; runs of one config whose results differ are all kept, with a
    note; a real robot's runs with one config are each a trial of their own, all kept."""
    again = tmp_path / "again"
    shutil.copytree(sweep_dir, again)
    once, twice = collect([sweep_dir]), collect([sweep_dir, again])
    assert len(twice.runs) == len(once.runs) == len(JOBS) and len(twice.skipped) == len(JOBS)
    assert all("the same simulated trial as" in s.reason for s in twice.skipped)
    n = table2(once.runs).data.set_index("exp")["n"]
    assert table2(twice.runs).data.set_index("exp")["n"].equals(n) and n.loc[3] == 2

    # The newer copy of run 2 is partial: the complete one is kept.
    m = json.loads((again / "2" / "metrics.json").read_text())
    (again / "2" / "metrics.json").write_text(json.dumps({**m, "partial": True}))
    kept = {r.path.name: r.path for r in collect([sweep_dir, again]).runs}
    assert kept["2"] == sweep_dir / "2"

    # One config, other results (the sweep run again by another version): both counted,
    # each with a note, nothing dropped.
    m = json.loads((again / "3" / "metrics.json").read_text())
    (again / "3" / "metrics.json").write_text(json.dumps({**m, "sag_mm": m["sag_mm"] + 50}))
    coll = collect([sweep_dir, again])
    both = [r for r in coll.runs if r.path.name == "3"]
    assert len(both) == 2 and all(p.path.name != "3" for p in coll.skipped)
    assert all(any("but other results" in n for n in r.notes) for r in both)

    # On a robot (backend.name rtde, not simulated), one config run twice is two trials.
    for root in (sweep_dir, again):
        src = root / "0" / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(src.read_text())
        cfg["backend"] = {**cfg["backend"], "name": "rtde"}
        dst = tmp_path / f"robot_{root.name}" / "0"
        shutil.copytree(root / "0", dst)
        (dst / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    robot = collect([tmp_path / "robot_again", tmp_path / f"robot_{sweep_dir.name}"])
    assert len(robot.runs) == 2 and not robot.skipped


def test_linked_run_folders_are_read_once_and_a_link_loop_ends(sweep_dir, tmp_path):
    """A folder of chosen runs made of symbolic links to a sweep's job folders is read (a
    link had been skipped without a word); a folder reached twice, by a link and as itself,
    is one run; a link back up to its own parent does not loop."""
    chosen = tmp_path / "chosen"
    chosen.mkdir()
    (chosen / "exp3_seed0").symlink_to(sweep_dir / "2", target_is_directory=True)
    (chosen / "exp3_seed1").symlink_to(sweep_dir / "3", target_is_directory=True)
    (chosen / "loop").symlink_to(chosen, target_is_directory=True)
    coll = collect([chosen])
    assert sorted(r.path.name for r in coll.runs) == ["exp3_seed0", "exp3_seed1"]
    assert not coll.skipped
    both = collect([chosen, sweep_dir])
    assert len(both.runs) == len(JOBS) and not both.skipped


def test_a_second_call_removes_its_own_stale_files_and_nothing_else(sweep_copy, tmp_path,
                                                                     capsys):
    """The tables written into a folder, then again after the runs changed: the files the
    first call wrote and the second did not (its skipped.csv; Figs. 4/5 of every run after a
    call with --each) are removed and named; a user's file, a link and a name that leaves
    the folder stay, whatever the record lists."""
    from admitsim.commands.figures import main as figures
    from admitsim.commands.tables import TABLES_RECORD
    from admitsim.commands.tables import main as tables

    (sweep_copy / "7" / "metrics.json").write_text("[1, 2]")  # skipped: skipped.csv
    out = tmp_path / "out"
    assert tables([str(sweep_copy), "--out", str(out), "--quiet"]) == 0
    assert (out / "skipped.csv").exists()
    (out / "notes.md").write_text("mine")
    outside = tmp_path / "outside.md"
    outside.write_text("mine too")
    (out / "linked.md").symlink_to(outside)
    with (out / TABLES_RECORD).open("a") as f:
        f.write("notes2.md\n../outside.md\nlinked.md\n")
    (out / "notes2.md").mkdir()  # listed, but a folder
    shutil.rmtree(sweep_copy / "7")
    assert tables([str(sweep_copy), "--out", str(out)]) == 0
    assert "removed 1 file an earlier call wrote and this one did not (skipped.csv)" in \
        capsys.readouterr().out
    assert not (out / "skipped.csv").exists() and (out / "table2.md").exists()
    assert (out / "notes.md").read_text() == "mine" and outside.read_text() == "mine too"
    assert (out / "linked.md").is_symlink() and (out / "notes2.md").is_dir()

    figs = tmp_path / "figs"
    assert figures([str(sweep_copy), "--out", str(figs), "--each", "--format", "png"]) == 0
    each = {p.name for p in figs.glob("*.png")}
    assert figures([str(sweep_copy), "--out", str(figs), "--format", "png"]) == 0
    now = {p.name for p in figs.glob("*.png")}
    per_run = {n for n in each if n.startswith("fig45_")}  # fig45_<job>: one per run
    assert per_run and per_run.isdisjoint(now) and each - per_run <= now
    assert any(n.startswith("fig45_exp") for n in now)  # one per experiment instead
    assert f"removed {len(per_run)} files" in capsys.readouterr().out


def test_a_run_stopped_between_its_time_series_and_its_metrics_is_read(sweep_copy):
    """A sweep's worker stopped by its launcher after joining the time series but before
    metrics.json: the run is read as partial, its metrics recomputed from the joined file,
    equal to what the trial would have written, not skipped as 'no metrics.json'."""
    run = sweep_copy / "4"
    written = json.loads((run / "metrics.json").read_text())
    (run / "metrics.json").unlink()
    r = {r.path.name: r for r in collect([sweep_copy]).runs}["4"]
    assert r.partial and r.metrics["completed"] is False
    assert any("recomputed from its time series" in n for n in r.notes)
    for key in ("sag_mm", "rmse_z_mm", "mass_estimate_kg", "t_lift_s", "ticks"):
        assert r.metrics[key] == written[key], key


def test_files_are_written_in_markdown_latex_and_csv(sweep_copy):
    """tables.md, and .md/.tex/.csv per table, land in the folder; LaTeX is booktabs; every
    caption states its run count; the CSV holds the numbers."""
    coll = collect([sweep_copy])
    report, files = write_tables(coll, sweep_copy)
    names = {f.name for f in files}
    for t in ("table2", "table3", "sweep"):
        assert {f"{t}.md", f"{t}.tex", f"{t}.csv"} <= names
        tex = (sweep_copy / f"{t}.tex").read_text()
        assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
        assert re.search(r"from \d+ runs", tex)
        # pdflatex without Unicode input: ± · — and < are written as LaTeX, _ and & escaped
        assert tex.isascii() and "$\\pm$" in tex and "\\label{tab:sim-" in tex
        md = (sweep_copy / f"{t}.md").read_text().splitlines()
        header = next(i for i, line in enumerate(md) if line.startswith("|"))
        assert re.fullmatch(r"\|(:?-+:?\|)+", md[header + 1])  # a GitHub pipe table
    assert "runs.csv" in names and (sweep_copy / "tables.md").read_text() == report
    assert report.count("— from ") == 3
    csv = pd.read_csv(sweep_copy / "table2.csv")
    assert list(csv["exp"]) == [1, 2, 3, 4] and list(csv["n"]) == [2, 1, 2, 1]
    runs = pd.read_csv(sweep_copy / "runs.csv")
    assert len(runs) == 8 and "swept:max_duration_s" in runs.columns
    # Every metric of metrics.json, listed or not: the backend's facts as backend.<key>, a
    # list as JSON (a run killed before metrics.json has only what its chunks give).
    whole = next(r for r in coll.runs if not r.partial)
    row = runs.set_index("path").loc[str(whole.path)]
    assert row["real_time_factor"] == pytest.approx(whole.metrics["real_time_factor"])
    assert {f"backend.{k}" for k in whole.metrics["backend"]} <= set(runs.columns)
    assert json.loads(row["payload_com_offset_m"]) == whole.metrics["payload_com_offset_m"]


def test_a_bar_in_a_header_does_not_break_the_markdown_table():
    from admitsim.results.tables import Table

    md = Table("t", "T", pd.DataFrame(), pd.DataFrame({"Peak |F| (N)": ["1 | 2"]}), 1,
               []).markdown().splitlines()
    cells = [[c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]] for line in md[2:]]
    assert cells[0] == ["Peak \\|F\\| (N)"] and cells[2] == ["1 \\| 2"], md  # one column
    assert len(cells[1]) == 1 and re.fullmatch(r":?-+:?", cells[1][0]), md


@pytest.mark.parametrize("args, message", [
    (["{tmp}/nope"], "no such folder"),
    (["{tmp}"], "no run folders under"),
    ([""], "an empty path"),  # an unset shell variable: not the current folder
    (["{tmp}", "--out", " "], "an empty path"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    """A folder that does not exist, or holds no run, is one line on stderr and exit 2."""
    from admitsim.commands.tables import main

    with pytest.raises(SystemExit) as exc:
        main([a.format(tmp=tmp_path) for a in args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_only_unreadable_runs_is_exit_2(tmp_path, capsys):
    """Run folders none of which can be read: one line that names the first reason."""
    from admitsim.commands.tables import main

    (tmp_path / "0").mkdir()
    (tmp_path / "0" / "metrics.json").write_text("garbage")
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "no readable runs" in err and "1 skipped" in err and err.count("\n") == 1


UNIT = re.compile(r"\((s|kg|mm|N/m|fraction of runs|2 ms each)\)")


def _labels_have_units(fig) -> None:
    """Every y label, and every x label drawn (shared axes label only the bottom one), names
    its unit; each figure has at least one x label."""
    xlabels = [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]
    assert xlabels
    for ax in fig.axes:
        labels = [ax.get_ylabel()] + ([ax.get_xlabel()] if ax.get_xlabel() else [])
        for label in labels:
            assert UNIT.search(label), f"axis label without a unit: {label!r}"


@pytest.mark.slow
def test_figures_are_written_non_empty_with_units(sweep_dir, tmp_path):
    """Figs. 4/5 per experiment, Fig. 6, the sweep plots and the completion map are written
    as PNG and PDF, are not empty, and every axis label carries its unit."""
    from admitsim import plots
    from admitsim.results import runs_frame

    coll = collect([sweep_dir])
    files, messages = plots.write_figures(coll, tmp_path, formats=("png",), dpi=40)
    names = {f.name for f in files}
    stems = ["fig45_exp1", "fig45_exp2", "fig45_exp3", "fig45_exp4", "fig6_z_error",
             "sweep_sag_rmse", "sweep_completion"]
    assert names == {f"{s}.png" for s in stems} and not messages
    runs = {r.path.name: r for r in coll.runs}
    frame = runs_frame(coll.runs)
    files += plots.save(plots.fig_completion_map(frame), tmp_path, "map", formats=("pdf",))
    for f in files:
        head = f.read_bytes()[:8]
        assert f.stat().st_size > 2000
        assert head.startswith(b"\x89PNG") if f.suffix == ".png" else head.startswith(b"%PDF")
    for fig in (plots.fig_mass_and_z(runs["0"]), plots.fig_z_error([runs["0"], runs["4"]]),
                plots.fig_sweep(frame), plots.fig_completion_map(frame)):
        _labels_have_units(fig)
        assert all(ax.has_data() for ax in fig.axes if ax.get_label() != "<colorbar>")


def test_fig45_shades_the_discrepancy(sweep_dir):
    """Figs. 4/5: the lower axes hold p_a,z and the TCP z in mm and a shaded band between
    them; the upper axes the estimate beside the true 1.5 kg."""
    from matplotlib.collections import PolyCollection

    from admitsim import plots

    run = next(r for r in collect([sweep_dir]).runs if r.path.name == "0")
    fig = plots.fig_mass_and_z(run)
    ax_m, ax_z = fig.axes
    assert any(isinstance(c, PolyCollection) for c in ax_z.collections)
    z_lines = {ln.get_label(): ln.get_ydata() for ln in ax_z.lines}
    df = run.timeseries()
    assert np.nanmax(z_lines["ideal admittance $p_{a,z}$"]) == pytest.approx(
        1000 * df["pa_z_m"].max(), rel=1e-6)
    assert any(np.allclose(ln.get_ydata(), 1.5) for ln in ax_m.lines)


def test_a_corrupt_chunk_is_skipped_not_a_crash(tmp_path):
    """A killed run whose only chunk is not Parquet (a broken disk, a foreign file) is listed
    as skipped with the reason; it never raises out of the aggregator."""
    from omegaconf import OmegaConf

    from admitsim.cli import compose
    from admitsim.results import collect

    bad = tmp_path / "run"
    (bad / "timeseries.chunks").mkdir(parents=True)
    (bad / ".hydra").mkdir()
    OmegaConf.save(compose(["exp=3"]), bad / ".hydra" / "config.yaml")
    (bad / "timeseries.chunks" / "part-00000.parquet").write_bytes(b"not parquet")
    coll = collect([tmp_path])
    assert not coll.runs and len(coll.skipped) == 1
    assert "unreadable" in coll.skipped[0].reason


# ---- the figures' readability -------------------------------------------------------------


def _sweep_frame() -> pd.DataFrame:
    """A runs_frame-like sweep: K = 300, 1000, 2500 and 0.5/1.5 kg, with and without
    compensation; the compensated 1000 N/m, 0.5 kg setting was not run. Sags as physics has
    them (m g / K without compensation, about zero with it)."""
    rows = []
    for k in (300.0, 1000.0, 2500.0):
        for mass in (0.5, 1.5):
            for comp in (False, True):
                if comp and k == 1000.0 and mass == 0.5:
                    continue
                sag = 0.1 if comp else 1000.0 * mass * 9.81 / k
                rows.append({"k": k, "payload_mass_kg": mass, "compensation": comp,
                             "completed": comp and k > 300, "sag_mm": sag,
                             "rmse_z_mm": 0.6 * sag + 1.0})
    return pd.DataFrame(rows)


def test_sweep_k_ticks_are_the_k_values_run_and_theory_is_smooth():
    """The K axis is labelled with the K values run (300, 1000, 2500), no other tick labels
    (a log axis would add 4×10², 6×10²); the measured points are not joined by lines; m g / K
    is one smooth curve per payload over the whole K range, exact at every point."""
    from admitsim import plots

    fig = plots.fig_sweep(_sweep_frame())
    fig.canvas.draw()
    for ax in fig.axes:
        assert ax.get_xscale() == "log"  # 300..2500 spans more than a factor of 5
        assert list(ax.get_xticks()) == [300.0, 1000.0, 2500.0]
        shown = [t.get_text() for t in ax.get_xticklabels(which="both") if t.get_text()]
        assert shown == ["300", "1000", "2500"]
        for c in ax.containers:  # errorbar containers: the measured points
            assert c.lines[0].get_linestyle() == "None"
    ax_s = fig.axes[0]
    for mass in (0.5, 1.5):
        (curve,) = [ln for ln in ax_s.lines if ln.get_gid() == f"theory:{mass:g}"]
        k, sag = curve.get_xdata(), curve.get_ydata()
        assert len(k) >= 100 and k[0] == pytest.approx(300) and k[-1] == pytest.approx(2500)
        assert sag == pytest.approx(1000.0 * mass * 9.81 / k, rel=1e-3)  # frames.G = 9.81


def test_completion_map_marks_not_run_and_text_contrasts():
    """A setting that was not run is a hatched patch saying "not run", not a white cell;
    every count is written in the colour that contrasts with its cell at least 4.5:1
    (WCAG AA), which on the dark red of 0/1 is white."""
    import matplotlib

    from admitsim import plots

    fig = plots.fig_completion_map(_sweep_frame())
    ax_off, ax_on = fig.axes[:2]
    assert not [p for p in ax_off.patches if (p.get_gid() or "").startswith("not-run")]
    (hole,) = [p for p in ax_on.patches if (p.get_gid() or "").startswith("not-run")]
    assert hole.get_hatch() and hole.get_gid() == "not-run:0,1"  # 0.5 kg, K = 1000
    assert [t.get_position() for t in ax_on.texts if t.get_text() == "not run"] == [(1, 0)]

    def luminance(rgb):
        lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgb[:3]]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    cmap = matplotlib.colormaps["RdYlGn"]
    counts = 0
    for ax in (ax_off, ax_on):
        image = ax.get_images()[0].get_array()
        for t in ax.texts:
            if "/" not in t.get_text():
                continue
            j, i = t.get_position()
            ok, n = map(int, t.get_text().split("/"))
            assert image[i, j] == pytest.approx(ok / n)
            bg = luminance(cmap(ok / n))
            fg = luminance(matplotlib.colors.to_rgb(t.get_color()))
            contrast = (max(bg, fg) + 0.05) / (min(bg, fg) + 0.05)
            assert contrast >= 4.5, (t.get_text(), t.get_color())
            if ok == 0:
                assert matplotlib.colors.to_rgb(t.get_color()) == (1.0, 1.0, 1.0)
            counts += 1
    assert counts == len(_sweep_frame())  # one run per cell here


def test_grasp_and_lift_labels_do_not_collide():
    """Figs. 4/5 with the lift 0.15 s after the grasp in a 9 s window (as in PyBullet): the
    two labels do not overlap, and both sit above the upper axes, clear of the data."""
    from admitsim import plots
    from admitsim.results import Run

    t = np.arange(0.0, 10.0, 0.002)
    grasp, lift, release = 1.0, 1.15, 9.0
    df = pd.DataFrame({
        "t_s": t, "gripper_closed": t >= grasp, "carrying": (t >= lift) & (t < release),
        "mass_est_kg": np.where(t >= lift + 0.2, 1.5, 0.0),
        "p0_z_m": np.where(t >= lift, 0.22, 0.025), "pa_z_m": np.where(t >= lift, 0.17, 0.025),
        "tcp_z_m": np.where(t >= lift, 0.17, 0.025),
    })
    run = Run(Path("synthetic"), {"k": 300.0, "compensation": False, "payload_mass_kg": 1.5})
    fig = plots.fig_mass_and_z(run, df=df)
    renderer = fig.canvas.get_renderer()
    fig.canvas.draw()
    ax_m = fig.axes[0]
    boxes = {name: next(a for a in ax_m.texts if a.get_gid() == f"event:{name}")
             .get_window_extent(renderer) for name in ("grasp", "lift")}
    assert boxes["grasp"].x1 < boxes["lift"].x0  # apart, in time order
    top = ax_m.get_window_extent(renderer).y1
    assert all(b.y0 >= top for b in boxes.values())


def test_runners_shims_still_run_the_commands(sweep_dir, tmp_path):
    """``python -m runners.tables`` and ``python -m runners.figures`` run the commands of
    admitsim.commands: exit 0 on a sweep, exit 2 with one line on a missing folder."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    ok = subprocess.run([sys.executable, "-m", "runners.tables", str(sweep_dir), "--out",
                         str(tmp_path), "-q"], cwd=root, capture_output=True, text=True,
                        check=False)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "table2.md").exists()
    bad = subprocess.run([sys.executable, "-m", "runners.figures", str(tmp_path / "nope")],
                         cwd=root, capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert bad.stderr.startswith("python -m runners.figures: no such folder")


def _six_axes_run(seed: int, est_mm, grasp_mm=None):
    """A run of the off-centre bar preset as Table 5 reads it: its config (the payload, the
    rotational admittance) and the metrics it uses."""
    from admitsim.results.runs import Run

    metrics = {"completed": True, "failure_reason": None, "sag_mm": 0.1,
               "orientation_sag_deg": 0.05, "orientation_sag_expected_deg": 4.15,
               "com_estimate_m": [v / 1000.0 for v in est_mm],
               "com_estimate_std_m": [0.0005, 0.0005, 0.0008], "mass_estimate_kg": 1.5,
               "payload_mass_kg": 1.5, "seed": seed}
    if grasp_mm is not None:
        metrics["payload_com_grasp_m"] = [v / 1000.0 for v in grasp_mm]
    config = {"payload": {"mass": 1.5, "shape": "bar", "com_offset_m": [0.1, 0.0, 0.0]},
              "rot": {"mode": "admittance", "k": 20.0, "torque_compensation": True},
              "task": {"orientations": None}}
    return Run(path=Path(f"/runs/{seed}"), metrics=metrics, config=config)


def test_table5_measures_the_estimate_against_the_grasp_it_was_made_in():
    """Table 5's COM error is the estimate's distance from where the simulated grasp held the
    payload's centre of mass (``payload_com_grasp_m``), the configured offset only for a run
    without it; seeds whose grasps seated the payload differently still share one row (the
    setting is the configured offset)."""
    from admitsim.results.six_axes import table5

    runs = [_six_axes_run(0, [100.0, 0.0, -1.5], grasp_mm=[100.0, 0.0, -0.5]),  # 1.0 mm
            _six_axes_run(1, [100.0, 0.0, -2.4], grasp_mm=[100.0, 0.0, -0.4]),  # 2.0 mm
            _six_axes_run(2, [103.0, 0.0, 0.0])]  # no grasp truth: against the offset, 3.0
    t = table5(runs)
    assert len(t.data) == 1 and int(t.data["n"].iloc[0]) == 3
    assert t.data["com_error_mm_mean"].iloc[0] == pytest.approx(2.0, abs=1e-9)
    assert t.data["com_error_mm_std"].iloc[0] == pytest.approx(1.0, abs=1e-9)


def test_the_sweep_table_shows_an_exp_key_only_where_it_is_what_ran(tmp_path):
    """exp=3 k=800 ran no experiment 3: its exp cell is "—" (with compensation on at 300 N/m
    the exp=3 run keeps its 3); the K column says what ran."""
    from admitsim.results.runs import Run
    from admitsim.results.tables import general_table

    def run(name, k, comp):
        m = {"exp": 3, "k": k, "compensation": comp, "payload_mass_kg": 1.5,
             "completed": True, "sag_mm": 0.1}
        return Run(tmp_path / name, m, swept={"k": str(k)})

    t = general_table([run("a", 800.0, True), run("b", 300.0, True), run("c", 300.0, False)])
    shown = t.shown.set_index("K (N/m)")
    assert shown.loc["800", "exp"] == "—" and shown.loc["800", "paper exp"] == "—"
    at300 = dict(zip(shown.loc["300", "M comp."], shown.loc["300", "exp"]))
    assert at300 == {"Yes": "3", "No": "—"}, at300
    assert any("overridden" in n for n in t.notes)


def test_a_damaged_time_series_or_a_foreign_seed_costs_its_figure_only(sweep_copy, tmp_path):
    """A truncated timeseries.parquet: the tables use its metrics.json and say the series is
    unreadable; the figures skip it (another seed draws its Figs. 4-6) instead of stopping
    on pyarrow's error; a metrics.json whose seed is text sorts after the others."""
    from admitsim import plots

    damaged = sweep_copy / "0" / "timeseries.parquet"
    damaged.write_bytes(damaged.read_bytes()[:1000])
    m = json.loads((sweep_copy / "4" / "metrics.json").read_text())
    m["seed"] = "zero"
    (sweep_copy / "4" / "metrics.json").write_text(json.dumps(m))
    coll = collect([sweep_copy])
    run0 = {r.path.name: r for r in coll.runs}["0"]
    assert not run0.series_readable and any("unreadable" in n for n in run0.notes)
    files, _ = plots.write_figures(coll, tmp_path, formats=("png",), dpi=30)
    names = {f.name for f in files}
    assert "fig6_z_error.png" in names and run0.paper_exp is not None
    assert f"fig45_exp{run0.paper_exp}.png" in names  # drawn from another seed of it
    report, _ = write_tables(coll, sweep_copy)
    assert "time series unreadable" in report


@pytest.mark.parametrize("command, args, shown", [
    ("tables", ["--out", "{file}"], "is a file, not a folder"),
    ("figures", ["--out", "{file}/sub"], "is a file, not a folder"),
])
def test_an_out_folder_that_cannot_be_made_is_one_line_before_any_work(sweep_dir, tmp_path,
                                                                       capsys, command, args,
                                                                       shown):
    import importlib

    main = importlib.import_module(f"admitsim.commands.{command}").main
    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    with pytest.raises(SystemExit) as exit_:
        main([str(sweep_dir), *[a.format(file=a_file) for a in args]])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert shown in err and err.count("\n") == 1 and a_file.read_text() == "mine"


def test_a_run_copied_without_its_hydra_folder_keeps_its_engine_and_label(sweep_copy):
    """``cp -r run/* dest/`` leaves out ``.hydra/``: the run's engine is then the backend its
    metrics.json names, and it counts for a paper experiment only if the label its trial
    wrote says so (the label applies the whole rule to the whole config); a note says so."""
    import json

    for name in ("2", "7"):
        shutil.rmtree(sweep_copy / name / ".hydra")
    mfile = sweep_copy / "2" / "metrics.json"
    m = json.loads(mfile.read_text())
    m["backend"] = {**m["backend"], "backend": "MujocoBackend"}
    mfile.write_text(json.dumps(m))
    m7 = json.loads((sweep_copy / "7" / "metrics.json").read_text())
    m7.update(k=300.0, compensation=True, label="k300 comp-on m1.5kg own-task")
    (sweep_copy / "7" / "metrics.json").write_text(json.dumps(m7))
    runs = {r.path.name: r for r in collect([sweep_copy]).runs}
    assert runs["2"].engine == "mujoco" and runs["2"].paper_exp == 3
    assert any("no .hydra/config.yaml" in n for n in runs["2"].notes)
    assert runs["7"].paper_exp is None  # experiment 3's K and compensation, another task
    assert runs["3"].engine == "pybullet" and runs["3"].paper_exp == 3


def test_a_reader_that_goes_away_ends_the_printing_not_the_command(sweep_dir, tmp_path):
    """``python -m runners.tables DIR | head -1``: the closed pipe stops the printing, and the
    command still writes its tables and figures and exits 0 (it was a BrokenPipeError
    traceback, exit 1, with the figures never written)."""
    import subprocess
    import sys

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "runners.tables", str(sweep_dir), "--out",
                             str(out), "--figures"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=Path(__file__).resolve().parent.parent)
    proc.stdout.close()  # the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == 0, err
    assert "Traceback" not in err
    assert (out / "tables.md").exists() and any((out / "figures").glob("*.png"))


def test_tables_4_and_5_keep_the_engines_apart():
    """Runs of one setting on PyBullet and on MuJoCo are two rows of Tables 4 and 5, each
    with its engine: they were one row, their mean (a contact force of 19.2 ± 13.1 N from
    28.5 N and 9.9 N). PyBullet's row reads as before; MuJoCo's setting says mujoco."""
    from admitsim.results import Run, table4, table5

    def run(engine: str, force: float, osag: float) -> Run:
        config = {"backend": {"name": engine}, "rot": {"mode": "hold"},
                  "payload": {"com_offset_m": [0.05, 0.0, 0.0]}}
        metrics = {"k": 300.0, "compensation": False, "payload_mass_kg": 1.5,
                   "completed": True, "failure_reason": None, "sag_mm": 49.0,
                   "rmse_z_mm": 30.0, "contact_force_steady_N": force,
                   "orientation_sag_deg": osag}
        return Run(Path(f"/runs/{engine}"), metrics, {}, config)

    runs = [run("pybullet", 28.47, 0.105), run("mujoco", 9.94, 0.002)]
    t4, t5 = table4(runs), table5(runs)
    assert list(t4.data["engine"]) == ["pybullet", "mujoco"] == list(t5.data["engine"])
    assert list(t4.data["contact_force_steady_n_mean"]) == [28.47, 9.94]
    assert list(t5.data["orientation_sag_deg_mean"]) == [0.105, 0.002]
    setting = list(t4.shown["Setting"])
    assert setting[1] == setting[0] + ", mujoco" and "pybullet" not in setting[0]


def test_figures_keep_engines_apart_and_draw_from_a_seed_whose_series_loads(sweep_copy,
                                                                            tmp_path):
    """Figs. 4-6 and the sweep plots are drawn per engine (MuJoCo's files end ``_mujoco``;
    they were one run per experiment whichever engine's path sorted first); an experiment
    whose first seed lost its time series is drawn from the next seed (it was dropped from
    Fig. 6); ``--each`` gives two roots' job 0 two files (one overwrote the other)."""
    from admitsim import plots

    (sweep_copy / "2" / "timeseries.parquet").unlink()  # exp 3, seed 0
    mj = tmp_path / "mj"
    shutil.copytree(sweep_copy / "0", mj / "0")  # exp 1, as if run on MuJoCo
    cfg_file = mj / "0" / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(cfg_file.read_text())
    cfg["backend"]["name"] = "mujoco"
    cfg_file.write_text(yaml.safe_dump(cfg))
    coll = collect([sweep_copy, mj])
    files, messages = plots.write_figures(coll, tmp_path / "f", formats=("png",), dpi=30)
    names = {f.name for f in files}
    assert {"fig45_exp1.png", "fig45_exp3.png", "fig6_z_error.png", "fig45_exp1_mujoco.png",
            "fig6_z_error_mujoco.png", "sweep_sag_rmse.png"} <= names, names
    assert "sweep_sag_rmse_mujoco.png" not in names  # one K on MuJoCo: no sweep to plot
    assert not any("/2:" in m or "no Fig. 4/5" in m for m in messages), messages
    files, _ = plots.write_figures(coll, tmp_path / "each", each=True, formats=("png",), dpi=30)
    written = [f for f in files if f.name.startswith("fig45_")]
    assert len(written) == len({f.name for f in written}) == len(coll.runs) - 1  # no series: 2


@pytest.mark.parametrize("backend, engine", [
    ({"backend": "MujocoBackend"}, "mujoco"), ("mujoco", "mujoco"), ({"backend": None}, "pybullet"),
    (None, "pybullet"), ({"backend": "Sim/Two"}, "Sim_Two"),
])
def test_a_runs_engine_without_its_config_is_a_safe_name(backend, engine):
    """Without .hydra/config.yaml the engine comes from metrics.json's backend: a registered
    backend by its class or its name, a foreign name made safe for the figures' file names
    (``Sim/Two`` made a path), a missing one the default."""
    from admitsim.results import Run

    assert Run(Path("/runs/x"), {"backend": backend}).engine == engine
