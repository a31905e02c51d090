"""The config tree composes, the paper's presets are right, and bad input is one line, exit 2."""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from admitsim import cli
from admitsim.backends.pybullet_backend import PyBulletConf
from admitsim.backends.rtde_backend import RtdeConf
from admitsim.cli import compose, one_line
from admitsim.config import ConfigError, validate
from tests.entry import check, refusal, run_entry

ROOT = Path(__file__).resolve().parent.parent

PAPER = {1: (1800.0, False), 2: (2500.0, False), 3: (300.0, True), 4: (300.0, False)}


@pytest.mark.parametrize("exp", [1, 2, 3, 4])
def test_every_experiment_preset_composes(exp):
    """exp=N selects the paper's Table 1 stiffness and compensation; M = 4 kg, B = 2 sqrt(MK)."""
    tc = validate(compose([f"exp={exp}"]))
    assert (tc.k, tc.compensation) == PAPER[exp]
    assert tc.m == 4.0 and tc.damping_ratio == 1.0 and tc.b is None
    assert tc.payload.mass == 1.5 and tc.task.epsilon == 0.0035
    assert len(tc.task.waypoints) == 6
    assert isinstance(tc.backend, PyBulletConf)


def test_top_level_overrides_replace_the_preset():
    """k=..., compensation=..., payload.mass=... on the command line win over the preset."""
    tc = validate(compose(["exp=3", "k=1000", "compensation=false", "payload.mass=0.5"]))
    assert (tc.k, tc.compensation, tc.payload.mass) == (1000.0, False, 0.5)


def test_stiffness_per_axis_is_accepted_and_checked_per_axis():
    """The rule is diagonal: k=[kx,ky,kz] is a stiffness per axis, each within k's bounds."""
    tc = validate(compose(["k=[300,300,1000]"]))
    assert tc.k_xyz == [300.0, 300.0, 1000.0]
    assert validate(compose(["k=1800"])).k_xyz == [1800.0] * 3
    assert "k[2]=-1" in check(["k=[300,300,-1]"])
    assert "one number or a list of 3" in check(["k=[300,300]"])


def test_rtde_backend_needs_a_host():
    """The RTDE backend has no default host: it must be given."""
    with pytest.raises(ConfigError, match="backend.host"):
        validate(compose(["backend=rtde"]))
    tc = validate(compose(["backend=rtde", "backend.host=127.0.0.1"]))
    assert isinstance(tc.backend, RtdeConf)


_RAY = importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None

BAD = [
    (["k=-5"], "k=-5", "0 < k <= 100000 N/m"),
    (["k=0"], "k=0", "0 < k"),
    (["k=nan"], "k=nan", "finite"),
    (["k=abc"], "k='abc'", "number"),
    (["m=inf"], "m=inf", "finite"),
    (["payload.mass=-1"], "payload.mass=-1.0", "0.01 <= mass <= 5 kg"),
    (["payload.mass=50"], "payload.mass=50.0", "<= 5"),
    (["task.epsilon=0"], "task.epsilon=0.0", "> 0"),
    (["task.waypoints=[[1,2],[3,4,5]]"], "task.waypoints[0]=[1, 2]", "3 numbers"),
    (["task.waypoints.0=[0.1,0.2,nan]"], "task.waypoints[0][2]=nan", "finite"),
    (["exp=7"], "exp=7", "one of 1, 2, 3, 4"),
    (["backend=foo"], "backend='foo'", "pybullet"),
    (["compensation=maybe"], "compensation='maybe'", "true or false"),
    (["estimator.mode=sometimes"], "estimator.mode='sometimes'", "latched"),
    (["backend.speed_cap=3"], "backend.speed_cap=3.0", "<= 1"),
    (["compensation=2"], "compensation=2", "true or false"),
    (["backend.gui=1.5"], "backend.gui=1.5", "true or false"),
    (["+kk=1800"], "kk=1800", "did you mean k?"),
    (["nokey=3"], "nokey='3'", "unknown key"),
    (["payload.mass=abc"], "payload.mass='abc'", "expected a number"),
    (["k==300"], "'k==300'", "key=value"),
    (["k=1,2"], "'k=1,2'", "-m"),
    (["backend=pybullet_schema"], "backend='pybullet_schema'", "pybullet"),
    (["hydra/launcher=nope"], "hydra/launcher='nope'", "joblib"),
    (["task.waypoints.4=[1.2,0,0.2]"], "task.waypoints[4]=[1.2, 0, 0.2]", "outside the UR5e's reach"),
    (["seed=-1"], "seed=-1", "0 <= seed < 4294967296"),
    (["m=1e-300"], "m=1e-300", "0.01 <= m"),
    (["payload.size=abc"], "payload.size='abc'", "list"),
    (["-m", "payload.size=[0.05,0.05,0.1],abc"], "payload.size='abc'", "list"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.acceleration=1e9"],
     "backend.acceleration=1000000000.0", "<= 20"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.tcp_speed_limit=5"],
     "backend.tcp_speed_limit=5.0", "<= 1"),
    (["hydra.run.dir="], "hydra.run.dir=''", "not empty"),
    (["hydra.run.dir=/proc/admitsim"], "hydra.run.dir='/proc/admitsim'", "can be written"),
    (["-m", "exp=1,2", "hydra.sweep.dir=/proc/admitsim"], "hydra.sweep.dir='/proc/admitsim'",
     "can be written"),
    # The real-robot path refuses what would be unsafe on an arm.
    (["backend=rtde", "backend.host=127.0.0.1", "backend.force_cap=80"],
     "backend.force_cap=80.0", "<= 50"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.watchdog_hz=0"],
     "backend.watchdog_hz=0.0", "dry_run"),
    (["backend=rtde", "backend.host=192.168.1.10", "faults.command_drop_rate=0.1"],
     "faults='active'", "not a real robot at 192.168.1.10"),
    (["backend=rtde", "backend.host=192.168.1.10", "backend.safety=false"],
     "backend.safety=False", "stays on for a real robot at 192.168.1.10"),
    # Checks that run once a sample must run often: at 0.1 s a force cap of 50 N stopped
    # the virtual UR at 601 N.
    (["backend=rtde", "backend.host=127.0.0.1", "backend.control_period_s=0.1"],
     "backend.control_period_s=0.1", "0.002..0.008 s"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.watchdog_hz=1000"],
     "backend.watchdog_hz=1000.0", "<= 500 Hz"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.watchdog_hz=3"],
     "backend.watchdog_hz=3.0", ">= 5 Hz"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.start_tolerance=1.0"],
     "backend.start_tolerance=1.0", "<= 0.05 m"),
    (["backend=rtde", "backend.host=127.0.0.1", "backend.gripper_cog=[0,0,100]"],
     "backend.gripper_cog[2]=100", "<= 0.3 m"),
    # A release that does not pass over the shelf board would leave the crossbar's posts
    # no height (MuJoCo's compile failed mid-trial; PyBullet built them inverted).
    (["backend=mujoco", ("task.waypoints=[[0.4,-0.15,0.25],[0.4,-0.15,0.22],[0.4,-0.15,0.10],"
                         "[0.4,-0.15,0.05]]"), "task.grasp_waypoint=3", "task.release_waypoint=4",
      "task.dwell_s=[0,3.0,0,0]"],
     "task.waypoints[3]=[0.4, -0.15, 0.05]", "set backend.scene.crossbar_underside_z"),
    # Pushes need a backend that applies them: refused before the trial, not in it.
    (["backend=rtde", "backend.host=192.168.1.10", "push.force_N=[0,0,5]"],
     "push.force_N=[0.0, 0.0, 5.0]", "pushed by a person"),
    # The dry run's command log never replaces a file (it replaced another run's
    # metrics.json) nor fails mid-trial on a folder.
    (["backend=rtde", "backend.host=127.0.0.2", "backend.dry_run=true",
      f"backend.dry_run_log={ROOT / 'README.md'}"], "backend.dry_run_log=", "expected a new file"),
    (["backend=rtde", "backend.host=127.0.0.2", "backend.dry_run=true",
      f"backend.dry_run_log={ROOT}"], "backend.dry_run_log=", "is a folder, not a file"),
    # -m after the overrides is taken as before them (it was an argparse usage block).
    (["exp=3", "-m", "k=-1,300"], "k=-1", "0 < k"),
    # Implausible scenes and payloads, accepted before (and run with the default numbers).
    (["payload.size=[10,10,10]"], "payload.size[0]=10.0", "<= 0.3 m"),
    (["payload.size=[0.05,0.2,0.05]"], "payload.size[1]=0.2", "< 0.14 m"),
    (["backend.scene.bin_center=[5,5]"], "backend.scene.bin_center=[5.0, 5.0]",
     "outside the bin"),
    (["backend.scene.board_top_z=5"], "task.waypoints[5]", "crossbar's underside"),
    # A host that is no address and no name (it was a run folder and exit 1 later).
    (["backend=rtde", "backend.host=300.1.1.1"], "backend.host='300.1.1.1'", "IP address"),
    (["backend=rtde", "backend.host=127.0.0.02"], "backend.host='127.0.0.02'",
     "without leading zeros"),
    (["backend=rtde", "backend.host=my_robot"], "backend.host='my_robot'", "host name"),
    # Unknown keys say which key was meant; an interpolation is shown as written.
    (["kk=1"], "kk='1'", "did you mean k?"),
    (["payload.mas=2"], "payload.mas='2'", "did you mean payload.mass?"),
    (["+disturbance.pushes=[{force_N:[0,0,5],forc_N:1}]"], "disturbance.pushes[].forc_N",
     "did you mean disturbance.pushes[].force_N?"),
    (["k=${oops}"], "k='${oops}'", "interpolation that cannot be resolved"),
    (["exp=null"], "k=None", "exp=null picks no experiment"),
    # Nor may two jobs of a sweep share it (the second refused the file the first made).
    (["-m", "seed=0,1", "backend=rtde", "backend.host=127.0.0.2", "backend.dry_run=true",
      f"backend.dry_run_log={ROOT / 'no-such-folder' / 'log.jsonl'}"], "backend.dry_run_log=",
     "one file per job"),
    # admitsim's launcher: a start method it has, and joblib's options only where joblib runs.
    (["-m", "seed=0,1", "hydra.launcher.start_method=spawn"],
     "hydra.launcher.start_method='spawn'", "expected one of fork, loky"),
    (["-m", "seed=0,1", "hydra.launcher.timeout=5"], "hydra.launcher.timeout=5.0",
     "acts only with hydra.launcher.start_method=loky"),
    (["-m", "seed=0,1", "hydra.launcher.n_jobs=0"], "hydra.launcher.n_jobs=0", "1 or more"),
    (["-m", "seed=0,1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=0"],
     "hydra.launcher.n_jobs=0", "-1 for one a core"),
    # A group the defaults list does not hold needs its +.
    (["scenario=push"], "invalid override 'scenario=push'", "add it with +scenario=push"),
    # A sweep on one robot: its own bad value is named (not the host the groups alone lack),
    # and two jobs may not drive the robot at once.
    (["-m", "backend=rtde", "backend.host=127.0.0.1", "k=-1,300"], "k=-1", "0 < k"),
    (["-m", "exp=3,4", "backend=rtde", "backend.host=127.0.0.1"],
     "hydra.launcher.n_jobs=-1", "one at a time"),
    pytest.param(["-m", "exp=3,4", "backend=rtde", "backend.host=127.0.0.1",
                  "hydra/launcher=ray_local"], "hydra/launcher='RayLauncher'", "one at a time",
                 marks=pytest.mark.skipif(not _RAY, reason="the ray extra is not installed")),
]


@pytest.mark.parametrize("overrides,shown,allowed", BAD)
def test_bad_values_name_key_value_and_what_is_allowed(overrides, shown, allowed):
    """Each bad value makes the real entry point exit 2 with one line naming the key, the
    value and what is allowed."""
    line = refusal(overrides)
    assert line.startswith("admitsim: ")
    assert shown in line and allowed in line, line


def test_dry_run_may_turn_the_watchdog_off_and_the_virtual_ur_takes_faults():
    """What is refused on a moving arm is allowed where nothing can move."""
    validate(compose(["backend=rtde", "backend.host=127.0.0.1", "backend.watchdog_hz=0",
                      "backend.dry_run=true"]))
    validate(compose(["backend=rtde", "backend.host=127.0.0.1", "faults.command_drop_rate=0.1"]))


def test_missing_extras_say_what_to_install(monkeypatch):
    """backend=rtde without ur_rtde, and a launcher whose Hydra plugin is missing, are one line
    that names the pip extra to install (the latter made from Hydra's exception's fields)."""
    import importlib.util

    from hydra.errors import MissingConfigException

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "rtde_control" else real(name, *a))
    line = check(["backend=rtde", "backend.host=127.0.0.1"])
    assert 'pip install -e ".[rtde]"' in line and "\n" not in line
    err = MissingConfigException("In 'hydra/launcher/ray_local': Could not load "
                                 "'hydra/launcher/ray'.", missing_cfg_file="hydra/launcher/ray",
                                 options=["basic", "joblib"])
    monkeypatch.setattr("admitsim.cli._installed", lambda module: False)
    line = one_line(err)
    assert '".[ray]"' in line and "\n" not in line


def test_a_launcher_typo_lists_the_launchers_not_an_install_hint():
    """A mistyped launcher is an unknown option: the line lists the launchers there are."""
    line = refusal(["hydra/launcher=ray_typo"])
    assert "joblib" in line and "pip install" not in line


def test_gui_without_a_display_is_refused_before_any_folder(monkeypatch, tmp_path):
    """backend.gui=true with no display is one line and exit 2, not a crash that leaves a
    run folder holding only .hydra/."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    line = refusal(["backend.gui=true", f"hydra.run.dir={tmp_path / 'run'}"])
    assert "backend.gui" in line and "display" in line
    assert not (tmp_path / "run").exists()


def test_cfg_job_is_checked_and_prints_a_valid_config():
    """--cfg job validates before it prints: a bad value is refused, a good one printed."""
    assert "exp=7" in refusal(["--cfg", "job", "exp=7"])
    assert "k=-5" in refusal(["--cfg", "job", "k=-5"])
    assert "'k=1,2'" in refusal(["-m", "k=1,2", "--cfg", "job"])
    code, out, err = run_entry(["--cfg", "job", "k=1000"])
    assert code == 0 and "k: 1000" in out, err


def test_a_config_group_of_the_users_own_from_config_dir(tmp_path):
    """--config-dir adds the user's folder: +task=wide composes their task/wide.yaml onto
    the task schema, and it is validated like the built-in keys."""
    (tmp_path / "task").mkdir()
    (tmp_path / "task" / "wide.yaml").write_text("# @package task\nepsilon: 0.005\n")
    code, out, err = run_entry(["--config-dir", str(tmp_path), "+task=wide", "--cfg", "job"])
    assert code == 0 and "epsilon: 0.005" in out, err
    tc = validate(compose(["+task=wide"], config_dir=tmp_path))
    assert tc.task.epsilon == 0.005
    (tmp_path / "task" / "bad.yaml").write_text("# @package task\nepsilon: -1\n")
    assert "task.epsilon=-1" in refusal(["--config-dir", str(tmp_path), "+task=bad"])


def test_help_lists_every_key_with_unit_default_and_bounds():
    """--help is admitsim's page: the backends as group options (no schema entries), and every
    key with its unit, default and bounds from the one declaration."""
    code, out, _ = run_entry(["--help"])
    assert code == 0
    groups = next(ln for ln in out.splitlines() if ln.startswith("backend: "))
    assert {"pybullet", "rtde"} <= set(groups[len("backend: "):].split(", "))
    assert "_schema" not in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("payload.mass "))
    assert "default 1.5" in line and "unit kg" in line and ">= 0.01, <= 5" in line
    assert "backend.force_cap (rtde)" in out
    # Every key: the trial's and each backend's own (labelled with its backend), each on a
    # line of its own with its unit where it has one.
    from admitsim.backends import backend_schemas
    from admitsim.config import TrialConf
    from admitsim.params import describe_params

    lines = [ln.split(maxsplit=2) for ln in out.splitlines() if ln.startswith("  ")]
    listed: dict[tuple[str, str], str] = {}  # (key, its backend's label or ""): the line
    for words in lines:
        label = words[1] if len(words) > 1 and words[1].startswith("(") else ""
        listed[(words[0], label)] = " ".join(words)
    docs = [(d, "") for d in describe_params(TrialConf) if not d.key.startswith("backend.")]
    for name, schema in backend_schemas().items():
        docs += [(d, f"({name})") for d in describe_params(schema, "backend.")]
    for d, label in docs:
        # A key every backend shares is listed once, unlabelled.
        line = listed.get((d.key, label)) or listed.get((d.key, ""))
        assert line is not None, (d.key, label)
        assert not d.unit or f"unit {d.unit}" in line, (d.key, line)
    code, out, _ = run_entry(["--version"])
    assert code == 0 and out.startswith("admitsim ")


def test_run_folders_are_named_by_what_ran_and_unique():
    """A run's folder names the paper experiment it is, or what it ran when it is none, and
    two runs composed in the same second get different folders."""
    def run_dir(overrides):
        return compose(overrides, with_hydra=True).hydra.run.dir

    assert run_dir(["exp=3"]).endswith("_exp3")
    assert run_dir(["exp=3", "compensation=false"]).endswith("_exp4")
    assert "exp" not in run_dir(["k=1000"]).rsplit("/", 1)[-1].split("_", 2)[-1]
    assert run_dir(["exp=3"]) != run_dir(["exp=3"])


def _run_cli(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, str(ROOT / "run.py"), *args,
                           f"hydra.run.dir={tmp_path / 'run'}",
                           f"hydra.sweep.dir={tmp_path / 'multi'}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args,key", [(["k=-5"], "k"), (["exp=9"], "exp"),
                                      (["task.epsilon=-1"], "task.epsilon"),
                                      (["-m", "k=300,-1"], "k")])
def test_entry_point_exits_2_with_one_line_and_no_run_data(args, key, tmp_path):
    """The real entry point: one line on stderr naming the key, exit code 2, no traceback, and
    no run folder created."""
    proc = _run_cli(args, tmp_path)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f" {key}=" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not (tmp_path / "run").exists() and not (tmp_path / "multi").exists()
    assert not (tmp_path / "outputs").exists()


def test_validate_rejects_nan_anywhere():
    """NaN is caught in any numeric field, however deep."""
    cfg = compose(["backend.scene.slot_clearance=nan"])
    with pytest.raises(ConfigError, match="slot_clearance"):
        validate(cfg)
    assert math.isfinite(validate(compose([])).backend.scene.slot_clearance)


def test_register_configs_stores_once_and_again_when_the_store_lost_it(monkeypatch):
    """register_configs stores the schemas once per process (a second call stores nothing),
    and again when its entry is gone or something else was stored under the name."""
    from hydra.core.config_store import ConfigStore

    from admitsim.config import register_configs

    cs = ConfigStore.instance()
    register_configs()
    stored = []
    real_store = cs.store
    monkeypatch.setattr(cs, "store", lambda **kw: (stored.append(kw["name"]), real_store(**kw)))
    register_configs()
    assert stored == []
    try:
        del cs.repo["trial_schema.yaml"]
        cs.repo["backend"].pop("rtde.yaml")
        register_configs()
        assert sorted(stored) == ["rtde", "trial_schema"]
        real_store(group="backend", name="pybullet", node={"name": "other"})
        register_configs()
        assert stored[-1] == "pybullet"
    finally:
        register_configs()
    assert isinstance(validate(compose(["backend=rtde", "backend.host=127.0.0.1"])).backend,
                      RtdeConf)
    assert isinstance(validate(compose([])).backend, PyBulletConf)


def _sweep_check(argv: list[str], loads: list | None = None):
    """admitsim's sweep check on a sweep's command line, with Hydra's own expansion of the
    sweep and a loader that counts its compositions."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from admitsim.cli import check_sweep

    master = compose(["hydra.mode=MULTIRUN"], with_hydra=True)
    (jobs,) = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(argv), None)
    loads = [] if loads is None else loads

    def load(job):
        loads.append(job)
        return compose(job, with_hydra=True)

    return check_sweep(master, jobs, load), loads


def test_a_sweep_is_expanded_as_hydras_sweeper_expands_it():
    """The jobs checked are Hydra's: a key given twice keeps its last value, ranges expand;
    sweeps Hydra's basic sweeper refuses are one line before anything runs."""
    assert [j.exp for j in _sweep_check(["exp=1,2", "exp=4"])[0].jobs] == [4]
    assert [j.k for j in _sweep_check(["k=range(100,300,100)"])[0].jobs] == [100.0, 200.0]
    for argv in (["-m", "k=interval(1,2)"], ["-m", "exp=1,2", "hydra.job.chdir=true,false"]):
        line = refusal(argv)
        assert argv[-1] in line


def test_a_sweep_is_checked_with_one_composition_per_group_choice():
    """Values are applied to one composition; config-group choices are composed: a 3 x 2
    value sweep composes once, backend=a,b twice; a key an interpolation reads (exp, which k
    follows) is set on the composed config before it is resolved, without a composition; a
    group whose composition alone is invalid (backend=rtde without its host) has its jobs
    composed whole."""
    check, loads = _sweep_check(["k=300,1000,2500", "payload.mass=0.5,3.0"])
    assert len(check.jobs) == 6 and check.compositions == 1 == len(loads)
    check, loads = _sweep_check(["exp=1,4", "seed=0,1"])
    assert check.compositions == 1 == len(loads)
    assert [j.k for j in check.jobs] == [1800.0] * 2 + [300.0] * 2
    assert [j.compensation for j in check.jobs] == [False] * 4
    check, _ = _sweep_check(["exp=3,4", "k=500"])  # an override beats the experiment's k
    assert [(j.k, j.compensation) for j in check.jobs] == [(500.0, True), (500.0, False)]
    loads: list = []
    with pytest.raises(ConfigError, match="backend.host"):  # the rtde jobs have no host
        _sweep_check(["backend=pybullet,rtde", "k=300,1000"], loads)
    # The rtde group alone is no valid trial, so its first job is composed whole: its error.
    assert loads == [["backend=pybullet"], ["backend=rtde"], ["backend=rtde", "k=300"]]
    # A host given as a value (two robots, a job each): each rtde job composed whole.
    check, loads = _sweep_check(["backend=rtde", "backend.host=127.0.0.1,127.0.0.2", "k=300"])
    assert [j.backend.host for j in check.jobs] == ["127.0.0.1", "127.0.0.2"]
    assert check.compositions == 3 == len(loads)


@pytest.mark.parametrize("job", [
    ["k=1000"], ["k=[300,300,1000]"], ["payload.size=[0.04,0.05,0.06]"], ["seed=7"],
    ["backend.speed_cap=0.3"], ["task.waypoints=[[0.4,-0.15,0.25],[0.4,-0.15,0.03]]",
                                "task.grasp_waypoint=1", "task.release_waypoint=2"],
    ["estimator.mode=latched", "m=8", "b=120"], ["backend.sensor.force_bias=[1,2,3]"],
    ["payload.mass=2"], ["exp=1"], ["exp=2", "k=900"], ["exp=3", "compensation=false"],
    ["exp=null", "k=700", "compensation=true"],
])
def test_the_sweep_check_gives_the_config_a_composition_gives(job):
    """A value applied to a composed config (the sweep check's shortcut) gives exactly the
    config that composing the job gives, converted the same way (2 kg as 2.0 ...); so does an
    experiment set on the composed config before it is resolved."""
    from dataclasses import asdict

    key, value = job[0].split("=", 1)
    check, _ = _sweep_check([f"{key}={value},{value}", *job[1:]])
    want = asdict(validate(compose(job)))
    got = asdict(check.jobs[0])
    assert got == want
    assert all(type(a) is type(b) for a, b in zip(_leaves(got), _leaves(want)))


def test_the_sweep_check_applies_a_jobs_edits_in_hydras_order(tmp_path):
    """Hydra applies a job's config overrides in the order given: a value that a later edit
    of the same key replaces (``++exp=3``, ``++k=500``) is checked as Hydra composes it, and
    an edit that fails only in the job's order gives Hydra's own error. A key that only a
    preset's interpolation reads (``m: ${payload.mass}``) follows the job's value."""
    from hydra.errors import ConfigCompositionException

    check, _ = _sweep_check(["exp=1,2", "++exp=3"])
    assert [(j.exp, j.k, j.compensation) for j in check.jobs] == [(3, 300.0, True)] * 2
    check, _ = _sweep_check(["k=100,200", "++k=500"])
    assert [j.k for j in check.jobs] == [500.0, 500.0]
    with pytest.raises(ConfigCompositionException, match="experiments.a.k"):
        _sweep_check(["exp=a,1", "experiments.a.k=5", "experiments={a:{k:7,compensation:true}}"])
    (tmp_path / "mypreset").mkdir()
    (tmp_path / "mypreset" / "mass.yaml").write_text("# @package _global_\nm: ${payload.mass}\n")
    search = f"hydra.searchpath=[file://{tmp_path}]"
    check, loads = _sweep_check([search, "+mypreset=mass", "payload.mass=2.0,3.0"])
    assert [j.m for j in check.jobs] == [2.0, 3.0] and len(loads) == 1
    assert [j.m for j in check.jobs] == [validate(compose([search, "+mypreset=mass",
                                                           f"payload.mass={v}"])).m
                                         for v in (2.0, 3.0)]


def test_the_sweep_checks_jobs_apart_and_runs_every_cross_field_rule():
    """Each job gets its own copy of what it changes (a nested value of one job does not leak
    into the next, nor into the shared base), and a rule across fields that only one job
    breaks refuses the sweep (the shortcut checks the changed fields and every rule)."""
    check, _ = _sweep_check(["backend.speed_cap=0.3,0.4", "payload.mass=0.5,2"])
    caps = [(j.backend.speed_cap, j.payload.mass) for j in check.jobs]
    assert caps == [(0.3, 0.5), (0.3, 2.0), (0.4, 0.5), (0.4, 2.0)]
    assert check.jobs[0].task is check.jobs[1].task  # untouched parts are shared, not copied
    with pytest.raises(ConfigError, match="task.release_waypoint"):
        _sweep_check(["task.release_waypoint=6,9"])


def _leaves(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _leaves(v)
    elif isinstance(x, list):
        for v in x:
            yield from _leaves(v)
    else:
        yield x


def test_a_bad_value_anywhere_in_a_sweep_is_its_one_line(tmp_path):
    """The last job's bad value refuses the whole sweep: one line, exit 2, no sweep folder."""
    line = refusal(["-m", "k=300,1000", "payload.mass=1.5,9", f"hydra.sweep.dir={tmp_path}/s"])
    assert "payload.mass=9.0" in line
    assert "kk=1" in refusal(["-m", "kk=1,2", f"hydra.sweep.dir={tmp_path}/s"])
    assert not (tmp_path / "s").exists()


UNSTABLE = ["exp=3", "m=0.5", "estimator.force_window=1", "estimator.accel_window=1"]


def test_stability_check_warns_refuses_or_stays_quiet():
    """The loop is predicted before a trial: the paper's exp 3 passes silently; a virtual mass
    below the gripper's with unfiltered signals (poles far outside the unit circle) gets one
    warning line and runs with the default, and is refused in one line with 'refuse'."""
    from admitsim.cli import stability_verdict

    assert stability_verdict(validate(compose(["exp=3"]))) is None
    line = stability_verdict(validate(compose(UNSTABLE)))
    assert line.startswith("admitsim: warning: predicted UNSTABLE") and "\n" not in line
    assert stability_verdict(validate(compose([*UNSTABLE, "stability_check=off"]))) is None
    refused = refusal([*UNSTABLE, "stability_check=refuse"])
    assert "stability_check='refuse'" in refused and "UNSTABLE" in refused
    assert "stability_check" in refusal(["-m", "seed=0,1", *UNSTABLE, "stability_check=refuse"])


def test_a_preset_key_the_backend_lacks_is_one_line_naming_the_preset():
    """The off-centre scene preset sets backend.scene, which the RTDE schema has not: the line
    names the preset and the key (Hydra raises it as the context of its own error)."""
    line = refusal(["exp=3", "backend=rtde", "backend.host=127.0.0.5", "+scenario=offcentre"])
    assert "scenario/offcentre sets backend.scene" in line and "\n" not in line


def test_dry_runs_on_one_robot_may_run_side_by_side():
    """A dry run uploads no script and drives nothing: a sweep of dry runs on one robot is
    not refused under a parallel launcher (jobs that move the arm are)."""
    check, _ = _sweep_check(["exp=3,4", "backend=rtde", "backend.host=127.0.0.1",
                             "backend.dry_run=true"])
    assert [j.exp for j in check.jobs] == [3, 4]
    with pytest.raises(ConfigError, match="one at a time"):
        _sweep_check(["exp=3,4", "backend=rtde", "backend.host=127.0.0.1"])


def test_one_robot_under_two_names_is_one_robot():
    """The one-robot check compares the addresses a host names, not its spelling: localhost
    and 127.0.0.1, an IPv4-mapped IPv6 address and its IPv4 one, are one robot; two robots
    are two."""
    for hosts in (["127.0.0.1", "localhost"], ["192.168.1.10", "::ffff:192.168.1.10"]):
        with pytest.raises(ConfigError, match=r"2 jobs drive the robot at .* \(also named"):
            _sweep_check(["exp=3", f"backend.host={','.join(hosts)}", "backend=rtde"])
    check, _ = _sweep_check(["exp=3", "backend=rtde", "backend.host=192.168.1.10,192.168.1.11"])
    assert [j.backend.host for j in check.jobs] == ["192.168.1.10", "192.168.1.11"]
    assert cli._robot_addresses("no-such-robot.invalid") == {"no-such-robot.invalid"}


def test_a_preset_without_its_package_line_is_told_to_add_it(tmp_path):
    """A user's preset (``--config-dir``) without ``# @package _global_`` puts its keys
    under its group's name: the line says what the first line must be; a key the schema lacks
    is named as such, without the hint meant for another backend's preset."""
    (tmp_path / "preset").mkdir()
    (tmp_path / "preset" / "nopkg.yaml").write_text("k: 800.0\n")
    (tmp_path / "preset" / "typo.yaml").write_text("# @package _global_\nkk: 800.0\n")
    lines = {}
    for name in ("nopkg", "typo"):
        argv = [f"+preset={name}"]
        with pytest.raises(Exception) as err:
            compose(argv, config_dir=tmp_path)
        lines[name] = one_line(err.value, argv)
    assert "preset/nopkg sets preset" in lines["nopkg"], lines
    assert "'# @package _global_'" in lines["nopkg"] and "\n" not in lines["nopkg"]
    assert "preset/typo sets kk" in lines["typo"] and "another backend" not in lines["typo"]


def test_a_backend_that_applies_no_pushes_is_refused_a_push_when_validated():
    """A backend's schema says whether it applies configured pushes (BackendConf.pushable,
    False unless it says so; the simulations' SimConf says True): a push on one that does
    not is refused with the key and the reason, before anything runs."""
    import dataclasses

    from admitsim.backends.base import BackendConf
    from admitsim.params import ParamError

    @dataclasses.dataclass
    class Kinematic(BackendConf):
        name: str = "kinematic"

    tc = validate(compose(["push.force_N=[0,0,5]"]))
    tc.backend.check(tc)  # PyBullet applies it
    with pytest.raises(ParamError, match=r"push.force_N=\[0.0, 0.0, 5.0\].*backend=kinematic "
                                         "does not apply them"):
        Kinematic().check(tc)
    Kinematic().check(validate(compose([])))  # no push: nothing to refuse


def test_a_folder_that_holds_a_run_is_not_written_into_again(tmp_path):
    """A run folder holding a run (metrics.json, the time series, a killed run's chunks), or
    a sweep folder holding a sweep, is refused in one line before anything is written: the
    new trial would have replaced the old one's files, and joined its chunks into the new
    time series. The old run is left as it was."""
    run = tmp_path / "run"
    (run / "timeseries.chunks").mkdir(parents=True)
    (run / "timeseries.chunks" / "part-00000.parquet").write_bytes(b"old")
    line = refusal(["exp=3", f"hydra.run.dir={run}"])
    assert "holds a run already (timeseries.chunks)" in line, line
    sweep = tmp_path / "sweep"
    (sweep / "3").mkdir(parents=True)
    (sweep / "3" / "metrics.json").write_text("{}")
    line = refusal(["-m", "exp=3,4", f"hydra.sweep.dir={sweep}"])
    assert "holds a sweep already (3/metrics.json)" in line, line
    assert sorted(p.name for p in run.rglob("*")) == ["part-00000.parquet", "timeseries.chunks"]
    assert (sweep / "3" / "metrics.json").read_text() == "{}"
    # A folder without a run (made by hand, or holding other files) is taken.
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("mine")
    assert not isinstance(check(["exp=3", f"hydra.run.dir={empty}"]), str)


def test_overwrite_lets_a_run_replace_its_folder_and_a_sweep_only_its_own_jobs(tmp_path):
    """overwrite=true takes a folder that holds a run (the trial then replaces its data); a
    sweep's folder is taken only if it holds no job past this sweep's (an earlier sweep's job
    3 would stay beside a new 2-job sweep and be read with it), and, with job folders named
    otherwise than by number (a custom hydra.sweep.subdir), only if it holds no run."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.json").write_text("{}")
    assert not isinstance(check(["exp=3", f"hydra.run.dir={run}", "overwrite=true"]), str)
    sweep = tmp_path / "sweep"
    for job in ("0", "3"):
        (sweep / job).mkdir(parents=True)
        (sweep / job / "metrics.json").write_text("{}")
    line = refusal(["-m", "exp=3,4", f"hydra.sweep.dir={sweep}", "overwrite=true"])
    assert "job 3 of an earlier sweep would stay" in line, line
    check_, _ = _sweep_check(["exp=3,4,1,2", f"hydra.sweep.dir={sweep}", "overwrite=true"])
    assert len(check_.jobs) == 4
    # Job folders named by their overrides: which runs this sweep replaces cannot be told.
    custom = "hydra.sweep.subdir=${hydra.job.override_dirname}"
    line = refusal(["-m", "exp=3,4", f"hydra.sweep.dir={sweep}", "overwrite=true", custom])
    assert line.startswith("admitsim: ") and "hydra.sweep.subdir=" in line, line
    assert "expected Hydra's default ${hydra.job.num}" in line, line
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    assert len(_sweep_check(["exp=3,4", f"hydra.sweep.dir={fresh}", "overwrite=true",
                             custom])[0].jobs) == 2


@pytest.mark.parametrize("text, shown", [
    (b"k: [800\n", "bad.yaml, line 2: while parsing a flow sequence"),
    (b"k: !!python/object:os.system x\n", "bad.yaml, line 1: could not determine a constructor"),
    (b"k: \xff\xfe800\n", "not UTF-8 text"),
])
def test_a_config_file_that_is_not_yaml_is_one_line(tmp_path, text, shown):
    """A user's preset with a bracket left open, a Python tag or bytes that are not UTF-8:
    one line naming the file (where the error says it) and the problem, not a traceback."""
    (tmp_path / "preset").mkdir()
    (tmp_path / "preset" / "bad.yaml").write_bytes(text)
    argv = ["+preset=bad"]
    with pytest.raises(Exception) as err:
        compose(argv, config_dir=tmp_path)
    line = one_line(err.value, argv)
    assert line is not None and line.startswith("admitsim: invalid config file"), line
    assert shown in line and "\n" not in line
