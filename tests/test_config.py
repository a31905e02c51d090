"""The config tree composes, the paper's presets are right, and bad input is one line, exit 2."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from admitsim.cli import UsageError, _installed, check_command_line, compose
from admitsim.config import ConfigError, PyBulletConf, RtdeConf, validate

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


def test_sweep_expands_to_every_job():
    """-m expands a sweep like Hydra's basic sweeper: 2 x 2 jobs, each validated."""
    jobs = check_command_line(["-m", "exp=1,4", "payload.mass=0.5,3.0"])
    assert sorted((j.k, j.payload.mass) for j in jobs) == [
        (300.0, 0.5), (300.0, 3.0), (1800.0, 0.5), (1800.0, 3.0)]


def test_rtde_backend_needs_a_host():
    """The RTDE backend has no default host: it must be given."""
    with pytest.raises(ConfigError, match="backend.host"):
        validate(compose(["backend=rtde"]))
    tc = validate(compose(["backend=rtde", "backend.host=127.0.0.1"]))
    assert isinstance(tc.backend, RtdeConf)


BAD = [
    (["k=-5"], "k=-5.0", "> 0"),
    (["k=0"], "k=0.0", "> 0"),
    (["k=nan"], "k=nan", "finite"),
    (["k=abc"], "k='abc'", "number"),
    (["m=inf"], "m=inf", "finite"),
    (["payload.mass=-1"], "payload.mass=-1.0", "> 0"),
    (["payload.mass=50"], "payload.mass=50.0", "<= 5"),
    (["task.epsilon=0"], "task.epsilon=0.0", "> 0"),
    (["task.waypoints=[[1,2],[3,4,5]]"], "task.waypoints[0]=[1, 2]", "3 numbers"),
    (["task.waypoints.0=[0.1,0.2,nan]"], "task.waypoints[0][2]=nan", "finite"),
    (["exp=7"], "exp=7", "one of 1, 2, 3, 4"),
    (["backend=foo"], "backend='foo'", "pybullet, rtde"),
    (["compensation=maybe"], "compensation='maybe'", "true or false"),
    (["estimator.mode=sometimes"], "estimator.mode='sometimes'", "latched"),
    (["backend.speed_cap=3"], "backend.speed_cap=3.0", "<= 1"),
    (["hydra/launcher=nope"], "hydra/launcher='nope'", "joblib"),
    (["task.waypoints.4=[1.2,0,0.2]"], "task.waypoints[4]=[1.2, 0, 0.2]", "outside the UR5e's reach"),
    (["seed=-1"], "seed=-1", "0..2^32-1"),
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
]


@pytest.mark.parametrize("overrides,shown,allowed", BAD)
def test_bad_values_name_key_value_and_what_is_allowed(overrides, shown, allowed):
    """Each bad value gives one line with the key, the value and what is allowed."""
    with pytest.raises((ConfigError, UsageError)) as info:
        check_command_line(overrides)
    msg = str(info.value)
    assert "\n" not in msg
    assert shown in msg and allowed in msg


def test_dry_run_may_turn_the_watchdog_off_and_the_virtual_ur_takes_faults():
    """What is refused on a moving arm is allowed where nothing can move."""
    validate(compose(["backend=rtde", "backend.host=127.0.0.1", "backend.watchdog_hz=0",
                      "backend.dry_run=true"]))
    validate(compose(["backend=rtde", "backend.host=127.0.0.1", "faults.command_drop_rate=0.1"]))


def test_missing_extras_say_what_to_install(monkeypatch):
    """backend=rtde without ur_rtde, and a launcher whose Hydra plugin is missing, are one line
    that names the pip extra to install."""
    import importlib.util

    from admitsim.cli import _translate_hydra_error

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "rtde_control" else real(name, *a))
    with pytest.raises(UsageError, match=r'pip install -e "\.\[rtde\]"'):
        check_command_line(["backend=rtde", "backend.host=127.0.0.1"])
    monkeypatch.setattr("admitsim.cli._has_launcher_plugin", lambda extra: False)
    err = _translate_hydra_error(Exception(
        "In 'hydra/launcher/ray_local': Could not load 'hydra/launcher/ray'."))
    assert isinstance(err, UsageError) and '".[ray]"' in str(err) and "\n" not in str(err)


@pytest.mark.skipif(not _installed("hydra_plugins.hydra_ray_launcher"),
                    reason="needs the ray extra (its launcher plugin)")
def test_a_launcher_typo_lists_the_launchers_not_an_install_hint():
    """With the plugins installed, a mistyped launcher is an unknown option, not a missing
    extra."""
    with pytest.raises(ConfigError) as info:
        check_command_line(["hydra/launcher=ray_typo"])
    assert "ray_local" in str(info.value) and "pip install" not in str(info.value)


def test_malformed_override_and_unknown_key():
    """Broken override syntax and keys that do not exist are one-line usage errors."""
    for argv, text in ((["k=[1"], "k=[1"), (["nokey=3"], "nokey"), (["k=1,2"], "-m")):
        with pytest.raises((ConfigError, UsageError), match=r".") as info:
            check_command_line(argv)
        assert text in str(info.value) and "\n" not in str(info.value)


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
        cs.repo["backend"].pop("rtde_schema.yaml")
        register_configs()
        assert sorted(stored) == ["rtde_schema", "trial_schema"]
        real_store(group="backend", name="pybullet_schema", node={"name": "other"})
        register_configs()
        assert stored[-1] == "pybullet_schema"
    finally:
        register_configs()
    assert isinstance(validate(compose(["backend=rtde", "backend.host=127.0.0.1"])).backend,
                      RtdeConf)
    assert isinstance(validate(compose([])).backend, PyBulletConf)


def test_a_sweep_is_expanded_as_hydras_sweeper_expands_it():
    """The jobs checked are the jobs Hydra runs: a key given twice keeps its last value, and
    sweeps Hydra's basic sweeper refuses are one line before anything runs."""
    assert [j.exp for j in check_command_line(["-m", "exp=1,2", "exp=4"])] == [4]
    assert [j.k for j in check_command_line(["-m", "k=range(100,300,100)"])] == [100.0, 200.0]
    for argv in (["-m", "k=interval(1,2)"], ["-m", "exp=1,2", "hydra.job.chdir=true,false"]):
        with pytest.raises(UsageError) as info:
            check_command_line(argv)
        assert argv[-1] in str(info.value) and "\n" not in str(info.value)
