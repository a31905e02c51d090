"""Backends: the only code that talks to a simulator or a robot.

:func:`make_backend` builds the backend a config names; each module registers itself in
:data:`BACKENDS`, so adding one is a new module and a line here, never an ``if`` chain.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from admitsim.backends.base import Backend, BackendError, GripperState, Observation, SafetyStop

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["BACKENDS", "Backend", "BackendError", "GripperState", "Observation", "SafetyStop",
           "make_backend"]

#: Backend name -> "module:factory". A factory takes the validated TrialConf.
BACKENDS: dict[str, str] = {
    "pybullet": "admitsim.backends.pybullet_backend:from_trial_conf",
    "rtde": "admitsim.backends.rtde_backend:from_trial_conf",
}


def make_backend(conf: "TrialConf") -> Backend:
    """Build the backend that ``conf.backend.name`` names (imported only when used), wrapped
    in a :class:`~admitsim.backends.faults.FaultyBackend` when the config injects faults."""
    module, factory = BACKENDS[conf.backend.name].split(":")
    backend = getattr(import_module(module), factory)(conf)
    if conf.faults.active():
        from admitsim.backends.faults import FaultyBackend

        backend = FaultyBackend(backend, conf.faults)
    return backend
