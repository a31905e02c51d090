"""The trial loop and its run folder, driven by a kinematic test double (no physics engine)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pandas as pd
import pytest
from fakes import FakeBackend

from admitsim.cli import compose
from admitsim.config import validate
from admitsim.frames import G
from admitsim.trial import _LAYOUT, COLUMNS, METRICS, _row, run_trial


def conf(*overrides):
    return validate(compose(list(overrides)))


def test_run_folder_has_metrics_and_one_row_per_tick(tmp_path):
    """A completed trial writes metrics.json with every documented key and a time series with
    one row per 2 ms tick; the compensated payload is recovered and hardly sags."""
    m = run_trial(conf("exp=3"), tmp_path, backend_factory=FakeBackend, quiet=True)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk == m
    assert set(METRICS) <= set(m)
    assert m["completed"] and m["failure_reason"] is None and m["waypoints_reached"] == 6
    df = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert list(df.columns) == COLUMNS
    assert len(df) == m["ticks"]
    assert np.allclose(np.diff(df["t_s"]), 0.002)
    assert m["mass_estimate_kg"] == pytest.approx(1.5, rel=0.01)
    assert abs(m["sag_mm"]) < 3.5
    assert not (tmp_path / "timeseries.chunks").exists()


def test_uncompensated_sag_is_mg_over_k_and_fails_the_lift(tmp_path):
    """Without compensation a 1.5 kg payload sags m g / K = 49 mm at K = 300 N/m: the lift
    waypoint (epsilon 3.5 mm) is never reached and the trial says so."""
    m = run_trial(conf("exp=4"), tmp_path, backend_factory=FakeBackend, quiet=True)
    assert m["sag_mm"] == pytest.approx(1000 * 1.5 * G / 300, rel=0.05)
    assert not m["completed"] and m["failure_reason"] == "waypoint_timeout:4"
    assert m["waypoints_reached"] == 3


def test_backend_crash_keeps_data_and_reason_and_stops_robot(tmp_path):
    """A backend that raises mid-trial: the data so far and the reason are written, the robot's
    last command is a stop, and the backend is closed."""
    made = []

    def factory(c):
        made.append(FakeBackend(c, fail_at_tick=700))
        return made[0]

    m = run_trial(conf("exp=3"), tmp_path, backend_factory=factory, quiet=True)
    assert m["failure_reason"] == "error:RuntimeError" and not m["completed"]
    assert m["ticks"] == 701
    assert (tmp_path / "error.txt").read_text().startswith("Traceback")
    assert np.all(made[0].commands[-1] == 0.0) and made[0].closed


def test_non_finite_sensor_value_is_divergence(tmp_path):
    """A NaN in the wrench stops the trial with diverged:wrench instead of commanding it."""
    m = run_trial(conf("exp=3"), tmp_path,
                  backend_factory=lambda c: FakeBackend(c, nan_at_tick=300), quiet=True)
    assert m["failure_reason"] == "diverged:wrench"


@pytest.mark.parametrize("field,index,value,reason", [
    ("wrench_base", 4, np.inf, "diverged:wrench"),
    ("accel_base", 2, np.nan, "diverged:accel"),
    ("tcp_pose", 0, -np.inf, "diverged:pose"),
    ("tcp_twist", 5, np.nan, "diverged:pose"),
    ("tcp_twist", 2, 0.56, "diverged:tcp_speed"),  # 12 % over the 0.5 m/s cap
])
def test_every_signal_is_guarded(tmp_path, field, index, value, reason):
    """inf or NaN in any signal, or the TCP moving faster than the cap allows (10 % margin),
    stops the trial at that tick with diverged:<signal>, and nothing non-finite is ever
    commanded."""
    fake = []

    def make(c):
        fake.append(FakeBackend(c, poison=(300, field, index, value)))
        return fake[0]

    m = run_trial(conf("exp=3"), tmp_path, backend_factory=make, quiet=True)
    assert m["failure_reason"] == reason
    assert m["ticks"] == 300  # the ticks before it; the poisoned one reaches no filter
    assert len(fake[0].commands) == 300 + 1  # 300 commands, then the stop
    assert np.all(np.isfinite(np.array(fake[0].commands)))


def test_same_seed_same_metrics(tmp_path):
    """Determinism: the same seed gives identical metrics (wall-clock figures aside)."""
    runs = [run_trial(conf("exp=4", "max_duration_s=3"), tmp_path / str(i),
                      backend_factory=FakeBackend, quiet=True) for i in range(2)]
    clock = {"wall_time_s", "real_time_factor", "physics_wall_s", "loop_wall_s"}
    assert {k: v for k, v in runs[0].items() if k not in clock} == \
           {k: v for k, v in runs[1].items() if k not in clock}


def test_summary_line_is_printed(tmp_path, capsys):
    """One summary line at the end of a trial."""
    run_trial(conf("exp=4", "max_duration_s=2"), tmp_path, backend_factory=FakeBackend)
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and "exp4" in lines[0] and "FAIL (max_duration)" in lines[0]


def test_every_column_of_a_row_gets_its_own_value():
    """_row lists the values in _LAYOUT's order: fed a distinct number per source value, each
    column holds the one its name says (a swapped pair of groups would fail here)."""
    def arr(*v):
        return np.array(v, dtype=float)

    obs = NS(t=1.0, tcp_pose=arr(11, 12, 13, 0, 0, 0), wrench_base=arr(21, 22, 23, 24, 25, 26),
             accel_base=arr(31, 32, 33), contacts=frozenset({"bin", "crossbar"}),
             gripper=NS(opening_m=0.07, closed=True, object_detected=False))
    ref = NS(index=2, phase=4, p0=[41, 42, 43], carrying=True)
    est = NS(mass_kg=1.5, raw_kg=1.6, std_kg=0.01, valid=True, latched=False)
    tick = NS(ref=ref, twist=arr(51, 52, 53, 54, 55, 56), f_ext=[61, 62, 63], f_exc=[0, 0, 64],
              force_total=[0, 0, -14.7], specific_force=[0, 0, 9.9], estimate=est,
              orient_err=[101, 102, 103], tau_ext=[111, 112, 113], tau_exc=[121, 122, 123],
              com=[131, 132, 133], com_std=[141, 142, 143], in_contact=151)
    ctrl = NS(rule=NS(state=NS(p_a=[71, 72, 73], v_a=[81, 82, 83])),
              ideal=NS(state=NS(p_a=[0, 0, 91])))
    row = dict(zip(COLUMNS, _row(obs, tick, ctrl, 0.002), strict=True))
    expect = {"t_s": 1.0, "waypoint": 3, "phase": 4, "p0_x_m": 41, "p0_z_m": 43, "pa_y_m": 72,
              "va_z_mps": 83, "pref_z_m": 91, "tcp_x_m": 11, "tcp_z_m": 13, "vcmd_x_mps": 51,
              "wcmd_z_radps": 56, "f_x_N": 21, "tau_z_Nm": 26, "acc_x_mps2": 31,
              "acc_z_mps2": 33, "fext_x_N": 61, "fext_z_N": 63, "ftotal_filt_z_N": -14.7,
              "acc_filt_z_mps2": 9.9, "mass_est_kg": 1.5, "mass_raw_kg": 1.6,
              "mass_std_kg": 0.01, "mass_valid": True, "mass_latched": False, "f_exc_z_N": 64,
              "contact_admittance": 151,
              "gripper_opening_m": 0.07, "gripper_closed": True, "object_detected": False,
              "carrying": True, "contact_table": False, "contact_bin": True,
              "contact_shelf": False, "contact_crossbar": True, "tick_wall_s": 0.002,
              "oerr_x_rad": 101, "oerr_z_rad": 103, "tauext_y_Nm": 112, "tauexc_x_Nm": 121,
              "tauexc_z_Nm": 123, "com_x_m": 131, "com_z_m": 133, "com_std_x_m": 141,
              "com_std_z_m": 143}
    assert {k: row[k] for k in expect} == expect
    assert len(COLUMNS) == sum(len(cols) for _, cols in _LAYOUT)


@pytest.mark.sim  # a real run through Hydra for its file, a second or two
@pytest.mark.parametrize("overrides", [
    ["exp=4", "+sixaxes=reorient_rotk20_tcomp"], ["+compliance=push_k300_gated_damped"],
    ["exp=2", "backend=mujoco"],
])
def test_a_folder_hydra_did_not_make_gets_hydras_config_file(tmp_path, overrides):
    """run_trial outside Hydra (the Python API) leaves the resolved config where Hydra would,
    ``.hydra/config.yaml``, with the values Hydra's own file has for the same command line
    (a real run of run.py; resolved, which Hydra's leaves to its reader), so the aggregator reads a preset's settings from it; a folder
    Hydra made keeps Hydra's file, and a rerun into a folder of the API's gets its own."""
    import subprocess
    import sys

    import numpy as np
    import yaml

    from admitsim.trial import _write_config

    root = Path(__file__).resolve().parent.parent

    if "backend=mujoco" in overrides:
        pytest.importorskip("mujoco")
    done = subprocess.run([sys.executable, "run.py", *overrides, "max_duration_s=0.02",
                           f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=root,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    from omegaconf import OmegaConf

    # Hydra's file leaves the exp presets' interpolations (k, compensation) unresolved.
    hydra_file = tmp_path / "hydra" / ".hydra" / "config.yaml"
    hydras = OmegaConf.to_container(OmegaConf.load(hydra_file), resolve=True)
    trial = validate(compose([*overrides, "max_duration_s=0.02"]))
    _write_config(trial, tmp_path / "api")  # (a folder run_trial made)
    ours = yaml.safe_load((tmp_path / "api" / ".hydra" / "config.yaml").read_text())
    assert ours == hydras
    _write_config(validate(compose(["exp=1"])), tmp_path / "hydra")  # Hydra's is kept
    assert OmegaConf.to_container(OmegaConf.load(hydra_file), resolve=True) == hydras
    rerun = validate(compose(["exp=1"]))
    rerun.seed = np.int64(3)  # as from np.arange: JSON takes it as the number
    _write_config(rerun, tmp_path / "api")  # a rerun into the API's folder: its own config
    again = yaml.safe_load((tmp_path / "api" / ".hydra" / "config.yaml").read_text())
    assert again["exp"] == 1 and again["k"] == 1800.0 and again["seed"] == 3


def test_run_trial_refuses_a_folder_holding_a_run_unless_told_to_replace_it(tmp_path):
    """The Python API's guard: a folder with a run's data (here a killed run's chunk) is
    refused before anything is written; overwrite=True removes the old run's data first, so
    that none of it is joined into the new time series."""
    from admitsim.trial import run_trial

    conf = validate(compose(["exp=3", "max_duration_s=0.1"]))
    chunks = tmp_path / "timeseries.chunks"
    chunks.mkdir()
    (chunks / "part-00000.parquet").write_bytes(b"not a chunk of this run")
    with pytest.raises(FileExistsError, match="holds a run already"):
        run_trial(conf, tmp_path, quiet=True)
    assert (chunks / "part-00000.parquet").read_bytes() == b"not a chunk of this run"
    m = run_trial(conf, tmp_path, quiet=True, overwrite=True)
    # 0.1 s at 2 ms: the ticks of t = 0 .. 0.1 s, each one row, none of the old file's.
    assert m["ticks"] == 51 and not chunks.exists()
    assert len(pd.read_parquet(tmp_path / "timeseries.parquet")) == m["ticks"]


def test_overwrite_leaves_nothing_of_the_old_run(tmp_path):
    """A failed run's error.txt, a dry run's log and Hydra's settings of the old run (exp 3,
    made by the command line) do not stay beside the new one (exp 1, the Python API): the
    folder's settings are the new run's, as the tables read them."""
    from admitsim.results import read_run

    (tmp_path / "error.txt").write_text("Traceback of the old run")
    (tmp_path / "dry_run_commands.jsonl").write_text("{}")
    (tmp_path / ".hydra").mkdir()
    (tmp_path / ".hydra" / "config.yaml").write_text("exp: 3\nk: 300.0\n")
    (tmp_path / ".hydra" / "overrides.yaml").write_text("- exp=3\n")
    conf = validate(compose(["exp=1", "max_duration_s=0.1"]))
    with pytest.raises(FileExistsError, match="error.txt"):
        run_trial(conf, tmp_path, quiet=True)
    conf.overwrite = True  # the config's own key, as overwrite=true on the command line
    run_trial(conf, tmp_path, quiet=True)
    assert not (tmp_path / "error.txt").exists()
    assert not (tmp_path / "dry_run_commands.jsonl").exists()
    assert not (tmp_path / ".hydra" / "overrides.yaml").exists()
    run = read_run(tmp_path)
    assert run.metrics["k"] == 1800.0 and run.config["k"] == 1800.0 and run.swept == {}


def test_a_signal_while_the_recorder_is_made_still_leaves_metrics_json(tmp_path, monkeypatch):
    """Ctrl-C in the first moments of a trial (the recorder imports pyarrow) ends the trial
    "interrupted" with its metrics.json, as a signal later does, not with a traceback and a
    folder holding nothing."""
    import admitsim.trial as trial

    def interrupted(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(trial, "Recorder", interrupted)
    m = run_trial(validate(compose(["exp=3"])), tmp_path, quiet=True)
    assert m["failure_reason"] == "interrupted" and m["ticks"] == 0
    assert json.loads((tmp_path / "metrics.json").read_text())["failure_reason"] == "interrupted"


def test_ctrl_c_before_the_trial_is_one_line_and_exit_130(capsys):
    from admitsim.cli import run_hydra_app

    def app():
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as exit_:
        run_hydra_app(app, ["exp=3"])
    assert exit_.value.code == 130
    err = capsys.readouterr().err
    assert err.startswith("admitsim: interrupted") and err.count("\n") == 1
