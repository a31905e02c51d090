"""The package installs anywhere: every package is listed, and the configs ship with it."""

from __future__ import annotations

import tomllib
from pathlib import Path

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
