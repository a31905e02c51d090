"""The conformance check (admitsim.backends.check) on every registered backend, built as a
trial builds it: a backend added to BACKENDS is checked here without a test of its own. The
robot backends, whose readings cannot repeat, are checked against their test doubles
(tests/test_rtde_virtual_ur.py: the virtual UR)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from admitsim.backends import BACKENDS, backend_module, backend_schemas
from admitsim.backends.check import check_registered, main
from admitsim.cli import _installed

SIMULATED = [name for name, schema in backend_schemas().items() if schema.simulated]


def _skip_unless_installed(name: str) -> None:
    requires = backend_module(name).SCHEMA.requires
    if requires is not None and not _installed(requires[0]):
        pytest.skip(f"backend {name} needs the {requires[1]} extra")


def test_the_simulations_are_found_and_the_robot_is_not_one():
    assert {"pybullet", "mujoco"} <= set(SIMULATED)
    assert "rtde" in BACKENDS and "rtde" not in SIMULATED


@pytest.mark.sim
@pytest.mark.parametrize("name", SIMULATED)
def test_every_registered_simulation_passes_the_check(name):
    """From the default config with the backend's sensor noise on: shapes, frames, +g at
    rest, bitwise determinism of the seed (two resets, two instances side by side), close."""
    _skip_unless_installed(name)
    check_registered(name, seed=3, steps=150)


def test_the_command_line_refuses_a_bad_backend_or_value_in_one_line(capsys):
    assert main(["backend=nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "backend='nope'" in err and "pybullet" in err
    assert main(["backend=pybullet", "k=-1"]) == 2
    assert "k=-1" in capsys.readouterr().err
    assert main(["k=300"]) == 2  # no backend named
    assert main([]) == 2 and "usage" in capsys.readouterr().out


def test_the_command_line_says_when_the_robot_cannot_be_reached():
    """A robot that is not there: exit 1 and the backend's one line, no traceback."""
    pytest.importorskip("rtde_control")
    out = subprocess.run([sys.executable, "-m", "admitsim.backends.check", "backend=rtde",
                          "backend.host=127.0.0.9", "backend.connect_timeout_s=0.5"],
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 1, out
    assert "could not run the check" in out.stderr and "127.0.0.9" in out.stderr
    assert "Traceback" not in out.stderr
