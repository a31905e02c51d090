"""A kinematic test double of a backend, for testing the trial loop without a physics engine.

It is *not* a simulator of record (its wrench is a formula, which the real backends must never
use): the TCP follows commanded velocities through a first-order lag, and once the gripper
closes next to the payload the payload's weight and inertia -m (a - g) are added to the
reading. A table under the payload's start height carries its weight while it rests there.
"""

from __future__ import annotations

import numpy as np

from admitsim.backends.base import Backend, GripperState, Observation
from admitsim.frames import GRAVITY_BASE, G


class FakeBackend(Backend):
    def __init__(self, conf, lag_s: float = 0.01, fail_at_tick: int | None = None,
                 nan_at_tick: int | None = None, poison: tuple | None = None):
        """``poison = (tick, field, index, value)`` sets ``obs.<field>[index] = value`` in
        every observation from that tick on (``nan_at_tick`` is a NaN in f_z)."""
        self.conf = conf
        self.dt = conf.backend.control_period_s
        self.gripper_mass_kg = conf.backend.gripper_mass
        self.wrench_includes_gripper = True
        self.lag_s = lag_s
        self.fail_at_tick = fail_at_tick
        self.nan_at_tick = nan_at_tick
        self.poison = poison
        self.commands: list[np.ndarray] = []
        self.closed = False

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.t = 0.0
        self.p = np.array(self.conf.task.waypoints[0], dtype=float)
        self.v = np.zeros(3)
        self.a = np.zeros(3)
        self.payload_rest = np.array(self.conf.task.waypoints[self.conf.task.grasp_waypoint - 1])
        self.attached = False
        self.gripper_closed = False
        self.ticks = 0
        return self.read()

    def read(self):
        m_u = self.conf.payload.mass if self.attached else 0.0
        force = (self.gripper_mass_kg + m_u) * (GRAVITY_BASE - self.a)
        contacts = frozenset()
        if self.attached and self.p[2] <= self.payload_rest[2] + 1e-4:
            # The table holds the payload: its weight no longer reaches the sensor, and a
            # stiff table pushes back on any press below the rest height.
            force = force + np.array([0, 0, m_u * G + 2e4 * (self.payload_rest[2] - self.p[2])])
            contacts = frozenset({"table"})
        force = force + self.rng.normal(0.0, 0.5, 3)
        wrench = np.concatenate([force, np.zeros(3)])
        if self.nan_at_tick is not None and self.ticks >= self.nan_at_tick:
            wrench[2] = np.nan
        acc = self.a - GRAVITY_BASE
        obs = Observation(
            t=self.t, tcp_pose=np.concatenate([self.p, [np.pi, 0.0, 0.0]]),
            tcp_twist=np.concatenate([self.v, np.zeros(3)]), wrench_base=wrench,
            wrench_tool=wrench.copy(), accel_base=acc, accel_tool=acc.copy(),
            gripper=GripperState(0.0 if self.gripper_closed else 0.14, self.gripper_closed,
                                 self.attached),
            q=np.zeros(6), contacts=contacts)
        if self.poison is not None and self.ticks >= self.poison[0]:
            _, field, index, value = self.poison
            getattr(obs, field)[index] = value
        return obs

    def command(self, tcp_velocity, gripper=None):
        if self.fail_at_tick is not None and self.ticks >= self.fail_at_tick:
            raise RuntimeError("fake backend failure")
        self.commands.append(np.array(tcp_velocity))
        if gripper == "close":
            self.gripper_closed = True
            self.attached = np.linalg.norm(self.p - self.payload_rest) < 0.005
        elif gripper == "open":
            self.gripper_closed = False
            self.attached = False
        v_new = self.v + (np.asarray(tcp_velocity[:3]) - self.v) * (self.dt / (self.lag_s + self.dt))
        self.a = (v_new - self.v) / self.dt
        self.v = v_new
        self.p = self.p + self.v * self.dt
        if self.attached and self.p[2] < self.payload_rest[2] - 0.002:
            self.p[2] = self.payload_rest[2] - 0.002  # the table stops the payload
        self.t += self.dt
        self.ticks += 1

    def stop(self):
        self.commands.append(np.zeros(6))

    def close(self):
        self.closed = True
