"""Fault injection: a backend wrapper that corrupts signals and commands on purpose.

Wraps any backend (in practice the simulated one) and applies the faults of
:class:`FaultsConf`, seeded from the trial's seed so that a faulty trial is as
reproducible as a clean one:

* FT dropout: the wrench reading goes stale (the last sample repeats) for N ticks;
* FT spikes: single-tick spikes of a given size in a random direction, at a mean rate;
* an FT bias step and a slow FT drift (base frame, added to the force part);
* an accelerometer noise burst;
* a failed FT sensor that reads NaN from a given time on;
* command latency of N ticks;
* dropped commands (the robot keeps the last twist it received, as speedL does until its
  ``time`` runs out).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from admitsim.backends.base import Backend, BackendError, GripperCommand, Observation
from admitsim.frames import rotvec_to_matrix
from admitsim.params import param

__all__ = ["FaultsConf", "FaultyBackend"]


@dataclass
class FaultsConf:
    """Faults injected into a backend's signals and commands (``faults.*``, all off by
    default). Times are seconds of backend time from the start of the trial."""

    ft_dropout_start_s: float = param(0.0, unit="s", ge=0, help="FT dropout start")
    ft_dropout_ticks: int = param(0, ge=0, le=100000,
                                  help="the FT reading goes stale (repeats) for this many ticks")
    ft_spike_rate_hz: float = param(0.0, unit="Hz", ge=0,
                                    help="mean rate of single-tick FT spikes")
    ft_spike_N: float = param(200.0, unit="N", ge=0, help="spike size, random direction")
    ft_bias_step_start_s: float = param(0.0, unit="s", ge=0, help="FT bias step time")
    ft_bias_step_N: list[float] = param([0.0, 0.0, 0.0], unit="N", length=3,
                                        help="FT bias step, base frame")
    ft_drift_N_per_s: list[float] = param([0.0, 0.0, 0.0], unit="N/s", length=3,
                                          help="FT drift, base frame")
    accel_burst_start_s: float = param(0.0, unit="s", ge=0,
                                       help="accelerometer noise burst start")
    accel_burst_duration_s: float = param(0.0, unit="s", ge=0,
                                          help="accelerometer noise burst length")
    accel_burst_std: float = param(3.0, unit="m/s²", ge=0,
                                   help="extra white noise during the burst")
    command_latency_ticks: int = param(0, ge=0, le=100000,
                                       help="commands reach the robot this many ticks late")
    command_drop_rate: float = param(0.0, ge=0.0, le=1.0,
                                     help="probability that a command is lost (the last holds)")
    ft_nan_start_s: Optional[float] = param(None, unit="s", ge=0,
                                            help="the FT sensor reads NaN from this time on")
    backend_error_s: Optional[float] = param(None, unit="s", ge=0,
                                             help="the backend raises at this time")

    def active(self) -> bool:
        """Any fault is switched on."""
        return bool(
            self.ft_dropout_ticks or self.ft_spike_rate_hz or any(self.ft_bias_step_N)
            or any(self.ft_drift_N_per_s) or self.accel_burst_duration_s
            or self.command_latency_ticks or self.command_drop_rate
            or self.ft_nan_start_s is not None or self.backend_error_s is not None
        )


class FaultyBackend(Backend):
    """``inner`` with the faults of ``faults`` applied. Everything else is passed through."""

    def __init__(self, inner: Backend, faults: FaultsConf) -> None:
        self.inner = inner
        self.faults = faults
        self.dt = inner.dt
        self.wrench_includes_gripper = inner.wrench_includes_gripper
        self.gripper_mass_kg = inner.gripper_mass_kg
        self.injected: dict[str, int] = {}

    def reset(self, seed: int | None = None) -> Observation:
        # A stream of its own, so that faults do not change the inner backend's noise.
        self.rng = np.random.default_rng(None if seed is None else [int(seed), 0xFA17])
        obs = self.inner.reset(seed)
        self.t0 = obs.t
        self._stale: np.ndarray | None = None
        self._stale_left = 0
        self._queue: deque = deque()
        self._last_cmd = (np.zeros(6), None)
        self.injected = {}
        return self._corrupt(obs)

    def _count(self, name: str) -> None:
        self.injected[name] = self.injected.get(name, 0) + 1

    def _corrupt(self, obs: Observation) -> Observation:
        f = self.faults
        t = obs.t - self.t0
        wrench = obs.wrench_base.copy()
        changed = False
        if f.ft_dropout_ticks and self._stale is None and t >= f.ft_dropout_start_s \
                and "ft_dropout" not in self.injected:
            self._stale, self._stale_left = wrench.copy(), f.ft_dropout_ticks
        if self._stale_left > 0:
            wrench = self._stale.copy()
            changed = True
            self._stale_left -= 1
            self._count("ft_dropout")
        if any(f.ft_bias_step_N) and t >= f.ft_bias_step_start_s:
            wrench[:3] += f.ft_bias_step_N
            changed = True
            self._count("ft_bias_step")
        if any(f.ft_drift_N_per_s):
            wrench[:3] += np.asarray(f.ft_drift_N_per_s) * t
            changed = True
            self._count("ft_drift")
        if f.ft_spike_rate_hz and self.rng.random() < f.ft_spike_rate_hz * self.dt:
            d = self.rng.normal(size=3)
            wrench[:3] += f.ft_spike_N * d / np.linalg.norm(d)
            changed = True
            self._count("ft_spike")
        if f.ft_nan_start_s is not None and t >= f.ft_nan_start_s:
            wrench[:] = np.nan
            changed = True
            self._count("ft_nan")
        accel = obs.accel_base
        if f.accel_burst_duration_s and \
                f.accel_burst_start_s <= t < f.accel_burst_start_s + f.accel_burst_duration_s:
            accel = accel + self.rng.normal(0.0, f.accel_burst_std, 3)
            changed = True
            self._count("accel_burst")
        if not changed:
            return obs
        r = rotvec_to_matrix(obs.tcp_pose[3:])
        # Keep the tool-frame values consistent with the corrupted base-frame ones.
        wrench_tool = np.concatenate([r.T @ wrench[:3], r.T @ wrench[3:]])
        return replace(obs, wrench_base=wrench, wrench_tool=wrench_tool, accel_base=accel,
                       accel_tool=r.T @ accel)

    def read(self) -> Observation:
        obs = self.inner.read()
        at = self.faults.backend_error_s
        if at is not None and obs.t - self.t0 >= at:
            self._count("backend_error")
            raise BackendError(f"injected backend failure at t = {obs.t - self.t0:.3f} s "
                               "(faults.backend_error_s)")
        return self._corrupt(obs)

    def command(self, tcp_velocity: np.ndarray, gripper: GripperCommand = None) -> None:
        f = self.faults
        cmd = (np.array(tcp_velocity, dtype=float), gripper)
        if f.command_latency_ticks:
            self._queue.append(cmd)
            if len(self._queue) <= f.command_latency_ticks:
                cmd = (self._last_cmd[0], None)  # nothing has arrived yet: the old twist holds
            else:
                cmd = self._queue.popleft()
            self._count("command_latency")
        if f.command_drop_rate and self.rng.random() < f.command_drop_rate:
            self._count("command_drop")
            cmd = (self._last_cmd[0], cmd[1])  # the twist is lost; gripper events are kept
        self._last_cmd = cmd
        self.inner.command(*cmd)

    def stop(self) -> None:
        self._queue.clear()
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()

    def info(self) -> dict:
        return {**self.inner.info(), "faults": True}

    def run_stats(self) -> dict:
        stats = self.inner.run_stats()
        return {**stats, "faults_injected": dict(self.injected)}
