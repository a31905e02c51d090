"""Backends: the only code that talks to a simulator or a robot.

A backend is one module and one line in :data:`BACKENDS`. The module defines

* ``SCHEMA``: its config schema, a subclass of :class:`~admitsim.backends.base.BackendConf`
  with its own fields (declared with :func:`admitsim.params.param`) and its own cross-field
  rules (``check(trial)``, which also says when the backend's extra is not installed);
* ``from_trial_conf(conf, run_dir=None)``: the backend a validated
  :class:`~admitsim.config.TrialConf` describes.

It must import without its engine or client library (import those inside the factory or the
class), so that validating a config or printing ``--help`` loads no engine. The config schema,
the ``backend=NAME`` config group, ``--help`` and the README's key table all come from the
registration: nothing else names a backend.
"""

from __future__ import annotations

from importlib import import_module
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from admitsim.backends.base import (
    Backend,
    BackendConf,
    BackendError,
    GripperState,
    Observation,
    SafetyStop,
)

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["BACKENDS", "Backend", "BackendConf", "BackendError", "GripperState", "Observation",
           "SafetyStop", "backend_module", "backend_schemas", "make_backend"]

#: Backend name (``backend=NAME``) -> its module.
BACKENDS: dict[str, str] = {
    "pybullet": "admitsim.backends.pybullet_backend",
    "mujoco": "admitsim.backends.mujoco_backend",
    "rtde": "admitsim.backends.rtde_backend",
}


def backend_module(name: str) -> ModuleType:
    """The module of a registered backend."""
    return import_module(BACKENDS[name])


def backend_schemas() -> dict[str, type[BackendConf]]:
    """Every registered backend's schema, by name."""
    return {name: backend_module(name).SCHEMA for name in BACKENDS}


def make_backend(conf: "TrialConf", run_dir: Path | str | None = None) -> Backend:
    """Build the backend that ``conf.backend.name`` names, wrapped in a
    :class:`~admitsim.disturbances.DisturbedBackend` when the config pushes, and in a
    :class:`~admitsim.backends.faults.FaultyBackend` when it injects faults.

    Parameters
    ----------
    conf : TrialConf
        A validated config.
    run_dir : path, optional
        The trial's run folder, for a backend that writes files of its own.
    """
    backend = backend_module(conf.backend.name).from_trial_conf(conf, run_dir)
    from admitsim.disturbances import DisturbedBackend, configured_pushes

    pushes = configured_pushes(conf)
    if pushes:
        backend = DisturbedBackend(backend, pushes, conf.task, conf.backend.speed_cap,
                                   conf.backend.acceleration)
    if conf.faults.active():
        from admitsim.backends.faults import FaultyBackend

        backend = FaultyBackend(backend, conf.faults)
    return backend
