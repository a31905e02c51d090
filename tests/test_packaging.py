"""The package installs anywhere: every package is listed, and the configs ship with it."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_every_package_of_the_tree_is_in_pyproject():
    """pyproject lists its packages (the config tree installs as admitsim.conf, which no
    search of the source finds): a package missing from that list would be missing from a
    wheel, so every folder with an __init__.py must be listed, and every folder of conf/
    (as admitsim.conf.<group>), and nothing else."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "admitsim").rglob("__init__.py")}
    found |= {".".join(p.parent.relative_to(ROOT).parts)
              for p in (ROOT / "hydra_plugins").rglob("__init__.py")}
    assert {p for p in listed if not p.startswith("admitsim.conf")} == found
    conf = {".".join(("admitsim", "conf") + d.relative_to(ROOT / "conf").parts)
            for d in [ROOT / "conf", *(ROOT / "conf").rglob("*")] if d.is_dir()}
    assert {p for p in listed if p.startswith("admitsim.conf")} == conf
    assert "runners" not in listed  # a generic top-level name: the repo's shims, not installed


def test_the_config_tree_ships_as_package_data():
    """Every YAML file of conf/ is package data of admitsim.conf, so a wheel has the tree."""
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert meta["package-dir"]["admitsim.conf"] == "conf"
    patterns = meta["package-data"]["admitsim.conf"]
    files = list((ROOT / "conf").rglob("*.yaml"))
    assert files and all(any(f.relative_to(ROOT / "conf").match(p) for p in patterns)
                         for f in files)


def test_console_scripts_name_real_functions():
    """Each console script points at a callable that exists."""
    import importlib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert "admitsim-run" in scripts
    for target in scripts.values():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), target



def _script(name: str) -> str:
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if found is None:
        pytest.skip(f"{name} is not installed (pip install -e .)")
    return found


@pytest.mark.sim  # two short trials in a child process, a few seconds
def test_console_scripts_sweep_from_another_folder(tmp_path):
    """The installed commands work away from a checkout, as the README's install gives them
    (CI's is editable: ``pip install -e``, whose sweeper plugin Hydra's scan does not find, so
    admitsim registers it): a two-job sweep runs both jobs, a bad sweep is refused with exit
    code 2 before anything runs, and the Python API composes and validates a trial."""
    run = _script("admitsim-run")
    sweep = tmp_path / "sweep"
    done = subprocess.run([run, "-m", "exp=3,4", "max_duration_s=0.2",
                           f"hydra.sweep.dir={sweep}"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    for job in ("0", "1"):
        m = json.loads((sweep / job / "metrics.json").read_text())
        assert m["failure_reason"] == "max_duration" and m["ticks"] > 0
    bad = subprocess.run([run, "-m", "exp=3", "k=-1,300", f"hydra.sweep.dir={tmp_path / 'bad'}"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "k=-1" in bad.stderr and not (tmp_path / "bad").exists()
    code = ("from admitsim.cli import compose; from admitsim.config import validate; "
            "print(validate(compose(['exp=4'], with_hydra=True)).k)")
    api = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert api.returncode == 0 and api.stdout.split()[-1] == "300.0", api.stderr[-2000:]
