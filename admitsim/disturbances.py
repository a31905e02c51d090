"""Disturbances: configured pushes on the payload or the gripper, and the compliance they show.

A push is a force at a body's centre of mass, base frame, timed from the task: it starts
``delay_s`` after waypoint ``after_waypoint`` becomes the reference and acts for
``duration_s`` with a profile (``step``; ``ramp``, a linear rise over ``rise_s`` then held;
``half_sine``, ``F sin(pi tau / duration)``). One push from the command line::

    python run.py exp=3 push.force_N=[0,0,-7] push.after_waypoint=4 push.delay_s=1.0 push.duration_s=2.0

several as a list in the config group ``conf/disturbance/`` (``disturbance=hold_pushes``).
Timing from the moment a waypoint becomes the reference, not from the moment it is reached,
times a push the same way for an arm that never reaches the waypoint (a sagging one).

How it is applied: :class:`DisturbedBackend` wraps a simulated backend (as
:class:`~admitsim.backends.faults.FaultyBackend` does for faults) and, each tick, hands the
forces due to :meth:`~admitsim.backends.base.Backend.apply_external_force`, which applies them
during the next control period. It follows the task with a sequencer of its own, built from
the same ``task`` config and fed the same observations as the controller's, so it knows when a
waypoint becomes the reference without the trial telling it. A real robot refuses configured
pushes (a person pushes it; ``RtdeConf.check``).

The same :class:`PushSchedule` times the pushes again from the run's time series (its
``t_s`` and ``waypoint`` columns are what the controller's sequencer did) when the metrics
are made (:func:`compliance_metrics`, definitions in :mod:`admitsim.core.metrics`): one
definition of "when a push acts", online and offline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from admitsim.backends.base import Backend, GripperCommand, Observation
from admitsim.core.metrics import contact_metrics, detect_pushes, push_metrics, steady_slice
from admitsim.core.sequencer import TaskConf, WaypointSequencer
from admitsim.params import ParamError, check_params, param

if TYPE_CHECKING:
    from admitsim.config import TrialConf

__all__ = ["BODIES", "PROFILES", "DisturbanceConf", "DisturbedBackend", "PushConf",
           "PushSchedule", "compliance_metrics", "configured_pushes"]

#: The bodies a push can act on (their centre of mass is the point of application).
BODIES = ("payload", "gripper")
#: The force profiles of a push.
PROFILES = ("step", "ramp", "half_sine")


@dataclass
class PushConf:
    """One push (``push.*``, or an entry of ``disturbance.pushes``). Off while its force is
    zero."""

    force_N: list[float] = param([0.0, 0.0, 0.0], unit="N", length=3, ge=-200.0, le=200.0,
                                 help="peak force at the body's centre of mass, base frame")
    body: str = param("payload", choices=BODIES, help="the body pushed")
    profile: str = param("step", choices=PROFILES,
                         help="step, ramp (rise over rise_s, then held) or half_sine")
    after_waypoint: int = param(4, ge=1, help="timed from the tick this waypoint (1-based) "
                                "becomes the reference")
    delay_s: float = param(1.0, unit="s", ge=0, help="start: this long after that tick")
    duration_s: float = param(2.0, unit="s", gt=0, le=600.0, help="how long the push acts")
    rise_s: float = param(0.5, unit="s", gt=0, help="ramp: time to rise to force_N")

    def active(self) -> bool:
        """The push has a force."""
        return any(self.force_N)

    def check(self, key: str, n_waypoints: int) -> None:
        """Rules across fields, ``key`` the push's prefix (``push.``)."""
        if self.after_waypoint > n_waypoints:
            raise ParamError(f"{key}after_waypoint", self.after_waypoint,
                             f"expected a waypoint number 1..{n_waypoints}")
        if self.profile == "ramp" and self.rise_s > 0.7 * self.duration_s:
            # The last 30 % of the push is its steady part (core.metrics): the rise must end
            # before it.
            raise ParamError(f"{key}rise_s", self.rise_s,
                             f"expected <= 0.7 duration_s = {0.7 * self.duration_s:g} s")

    def level(self, tau: float) -> float:
        """The profile at ``tau`` s into the push, 0..1 (0 outside it)."""
        if not 0.0 <= tau < self.duration_s:
            return 0.0
        if self.profile == "ramp":
            return min(1.0, tau / self.rise_s)
        if self.profile == "half_sine":
            return math.sin(math.pi * tau / self.duration_s)
        return 1.0

    def steady(self, n: int) -> slice:
        """The rows of the push's steady part among its ``n`` rows (see core.metrics)."""
        return steady_slice(n, centred=self.profile == "half_sine")


@dataclass
class DisturbanceConf:
    """Several pushes (``disturbance.*``, the config group ``conf/disturbance/``)."""

    pushes: list[PushConf] = param([], help="the pushes, each as push.* (a config group "
                                   "file lists them)")

    def check(self, trial: TrialConf) -> None:
        """Every push's bounds and rules (a list's elements are not reached by the generic
        checker), and the single ``push``'s rules."""
        n = len(trial.task.waypoints)
        for i, push in enumerate(self.pushes):
            key = f"disturbance.pushes[{i}]."
            check_params(push, key)
            push.check(key, n)
        if any(trial.push.force_N):  # the single push is off until it has a force
            trial.push.check("push.", n)


def configured_pushes(trial: TrialConf) -> list[PushConf]:
    """The pushes a trial applies: ``disturbance.pushes``, then ``push`` when it has a force
    (pushes of zero force are left out)."""
    pushes = [p for p in trial.disturbance.pushes if p.active()]
    if trial.push.active():
        pushes.append(trial.push)
    return pushes


class PushSchedule:
    """When each push acts and with what force, from the task's progress (pure).

    Feed it each tick's time and current waypoint (1-based, the sequencer's ``index + 1``)
    in order; :meth:`update` returns the force of every push at that tick.

    Parameters
    ----------
    pushes : sequence of PushConf
    """

    def __init__(self, pushes: Sequence[PushConf]) -> None:
        self.pushes = list(pushes)
        self._dirs = [np.asarray(p.force_N, dtype=float) for p in self.pushes]
        self.reset()

    def reset(self) -> None:
        self.t_ref: list[float | None] = [None] * len(self.pushes)  # waypoint became reference

    def update(self, t: float, waypoint: int) -> list[float]:
        """The profile level (0..1) of each push at time ``t`` (s) with ``waypoint`` the
        reference."""
        levels = []
        for i, push in enumerate(self.pushes):
            if self.t_ref[i] is None and waypoint >= push.after_waypoint:
                self.t_ref[i] = t
            t_ref = self.t_ref[i]
            levels.append(0.0 if t_ref is None else push.level(t - t_ref - push.delay_s))
        return levels

    def forces(self, levels: Sequence[float]) -> dict[str, np.ndarray]:
        """The summed force on each body, (3,) N base frame, for the levels of one tick
        (bodies with no force left out)."""
        out: dict[str, np.ndarray] = {}
        for push, d, lv in zip(self.pushes, self._dirs, levels):
            if lv != 0.0:
                out[push.body] = out.get(push.body, 0.0) + lv * d
        return out

    def windows(self, t_s: np.ndarray, waypoint: np.ndarray) -> list[slice | None]:
        """The rows of a time series in which each push acts (None: it never began), from
        its ``t_s`` (s) and ``waypoint`` (1-based) columns."""
        self.reset()
        first: list[int | None] = [None] * len(self.pushes)
        last: list[int | None] = [None] * len(self.pushes)
        for k, (t, wp) in enumerate(zip(t_s.tolist(), waypoint.tolist())):
            for i, lv in enumerate(self.update(t, int(wp))):
                tau = None if self.t_ref[i] is None else t - self.t_ref[i] - self.pushes[i].delay_s
                if tau is not None and 0.0 <= tau < self.pushes[i].duration_s:
                    if first[i] is None:
                        first[i] = k
                    last[i] = k
        return [None if a is None else slice(a, b + 1) for a, b in zip(first, last)]


class DisturbedBackend(Backend):
    """``inner`` with the pushes of ``pushes`` applied. Everything else is passed through.

    Parameters
    ----------
    inner : Backend
        A backend that implements :meth:`~admitsim.backends.base.Backend.apply_external_force`.
    pushes : sequence of PushConf
    task : TaskConf
        The trial's task: the wrapper follows it with a sequencer of its own.
    speed_cap, acceleration : float
        The arm's limits (``backend.speed_cap``, m/s; ``backend.acceleration``, m/s²), of
        which a generated reference takes its fractions, as in the controller's sequencer.
    """

    def __init__(self, inner: Backend, pushes: Sequence[PushConf], task: TaskConf,
                 speed_cap: float, acceleration: float) -> None:
        self.inner = inner
        self.schedule = PushSchedule(pushes)
        self.task = task
        self._limits = {"speed_cap": float(speed_cap), "acceleration": float(acceleration)}
        self.dt = inner.dt
        self.wrench_includes_gripper = inner.wrench_includes_gripper
        self.gripper_mass_kg = inner.gripper_mass_kg
        self._forces: dict[str, np.ndarray] = {}
        self._ticks = [0] * len(self.schedule.pushes)

    def reset(self, seed: int | None = None) -> Observation:
        obs = self.inner.reset(seed)
        self._ticks = [0] * len(self.schedule.pushes)
        self.restart_task(obs)
        return obs

    def restart_task(self, obs: Observation | None = None) -> None:
        """Follow the task from its first waypoint again, from ``obs`` (default: the last
        reading). ``reset`` does it; the virtual UR does it when a client's control script
        starts, which is when that client's trial begins (its arm was reset at boot)."""
        obs = self.inner.read() if obs is None else obs
        # Built and reset as the controller's sequencer is (MassAdaptiveController), so this
        # one sees the same waypoint become the reference at the same tick.
        self._seq = WaypointSequencer.from_conf(self.task, **self._limits)
        self._seq.reset(obs.t, obs.tcp_pose[:3].tolist())
        self.schedule.reset()
        self._forces = {}
        self._t_last: float | None = None
        self._observe(obs)

    def _observe(self, obs: Observation) -> None:
        if self._t_last is not None and obs.t <= self._t_last:
            return  # the same tick read twice: the sequencer must not step twice
        self._t_last = obs.t
        ref = self._seq.update(obs.t, obs.tcp_pose[:3].tolist())
        levels = self.schedule.update(obs.t, ref.index + 1)
        for i, lv in enumerate(levels):
            self._ticks[i] += lv != 0.0
        self._forces = self.schedule.forces(levels)

    def read(self) -> Observation:
        obs = self.inner.read()
        self._observe(obs)
        return obs

    def command(self, tcp_velocity: np.ndarray, gripper: GripperCommand = None) -> None:
        for body, force in self._forces.items():
            self.inner.apply_external_force(body, force)
        self.inner.command(tcp_velocity, gripper)

    def apply_external_force(self, body: str, force_base: np.ndarray) -> None:
        self.inner.apply_external_force(body, force_base)

    def stop(self) -> None:
        self._forces = {}
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()

    def info(self) -> dict:
        return {**self.inner.info(), "disturbances": len(self.schedule.pushes)}

    def run_stats(self) -> dict:
        return {**self.inner.run_stats(), "push_ticks": list(self._ticks)}


def compliance_metrics(trial: TrialConf, data: dict) -> dict:
    """The compliance metrics of a run (:mod:`admitsim.core.metrics`): ``pushes`` (one entry
    per configured push; with none configured, one per push found in the readings,
    :func:`admitsim.core.metrics.detect_pushes`), ``contact_force_peak_N`` and ``contact_force_steady_N`` (the first
    of ``task.contact_waypoints``; None without one).

    Parameters
    ----------
    trial : TrialConf
        The run's validated config.
    data : dict
        Its time series, column name -> array (at least
        :data:`admitsim.core.metrics.COMPLIANCE_COLUMNS`).
    """
    out: dict = {"pushes": [], "contact_force_peak_N": None, "contact_force_steady_N": None}
    if not data or len(data.get("t_s", ())) == 0:
        out["pushes"] = [push_metrics(data, p.force_N, None) for p in configured_pushes(trial)]
        return out
    pushes = configured_pushes(trial)
    schedule = PushSchedule(pushes)
    waypoint = np.asarray(data["waypoint"])
    for push, window in zip(pushes, schedule.windows(np.asarray(data["t_s"]), waypoint)):
        steady = None if window is None else push.steady(window.stop - window.start)
        out["pushes"].append(push_metrics(data, push.force_N, window, steady))
    if not pushes and "phase" in data and len(data["t_s"]) > 1:
        # Nothing configured (a real robot, where a person pushes): the pushes in the readings.
        delay_s = 0.5 * (trial.estimator.force_window - 1) * float(np.median(np.diff(data["t_s"])))
        for window, force in detect_pushes(data, delay_s, trial.task.contact_waypoints):
            out["pushes"].append({**push_metrics(data, force, window), "source": "detected"})
    if trial.task.contact_waypoints:
        rows = np.flatnonzero(waypoint == trial.task.contact_waypoints[0])
        window = slice(int(rows[0]), int(rows[-1]) + 1) if rows.size else None
        out.update(contact_metrics(data, window))
    return out
