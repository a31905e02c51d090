"""The mass-adaptive admittance controller: one control tick from an observation to a command.

It wires the pure parts together and nothing else: the waypoint sequencer gives ``p0``, the
estimator gives ``m_u`` and ``F_exc`` (Eq. 12, 13), the admittance rule gives ``p_a, p_a'``
(Eq. 6, 7, 9), and the command is the TCP twist for ``speedL``. It knows no simulator and no
robot; the trial loop (:mod:`admitsim.trial`) feeds it observations from any backend.

Forces, in this project's sign (what the tool side exerts on the robot, base frame):

* ``force_total`` = the FT reading with the gripper's weight in it (added back if the backend
  removed it): the estimator's input, because Eq. (10) counts the gripper mass ``m_g``.
* ``f_ext`` = the same moving-average-filtered force minus the gripper's static weight: the
  admittance's input, like UR's ``actual_TCP_force`` with the gripper set as payload. The
  gripper's weight is handled in exactly this one place.

One filter serves both, as in the paper ("smoothed force ... fed into the admittance controller
and mass estimator"). A consequence worth knowing: in ``continuous`` mode, with a valid
estimate, ``F_ext,z + F_exc,z = -m_g p''_z`` exactly, whatever the force: every vertical force,
a table's reaction or a person's push, is absorbed as "mass", and the vertical axis keeps only
the gripper's inertia. That is what removes the sag, and also what makes the ``latched`` mode
worth having: it keeps the vertical axis compliant after the estimate is taken.

Command: the paper sends the admittance velocity ``p_a'`` to ``speedL``. A real ``speedL``
limits acceleration and speed, so the TCP lags ``p_a`` during fast moves and the integral of
the lag would stay as a position drift. The command is therefore

    v_cmd = p_a' + k_track (p_a - p_tcp),   |v_cmd| <= speed_cap

with ``k_track = tracking_gain`` (1/s; 0 gives the paper's pure velocity command). The
orientation is held at the start orientation with a proportional angular velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from admitsim.backends.base import GripperCommand, Observation
from admitsim.core.admittance import AdmittanceParams, AdmittanceRule
from admitsim.core.estimator import MassEstimator, excitation_force_z
from admitsim.core.sequencer import Reference, WaypointSequencer
from admitsim.frames import cap_norm, gripper_weight_base, orientation_error, rotvec_to_quat

__all__ = ["ControllerParams", "MassAdaptiveController", "TickOutput"]

_ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ControllerParams:
    """Everything the controller needs, in SI units (built from a TrialConf by
    :meth:`MassAdaptiveController.from_conf`)."""

    admittance: AdmittanceParams
    compensation: bool
    gripper_mass_kg: float
    tracking_gain: float = 10.0
    orientation_gain: float = 2.0
    speed_cap: float = 0.5
    estimator: dict = field(default_factory=dict)  # MassEstimator keyword arguments
    sequencer: dict = field(default_factory=dict)  # WaypointSequencer keyword arguments


@dataclass
class TickOutput:
    """The command of one tick and the values behind it (for logging). One object is updated
    in place each tick."""

    twist: np.ndarray  # (6,) commanded TCP twist, base frame, m/s and rad/s
    gripper: GripperCommand
    ref: Reference
    f_ext: list  # (3,) filtered external force into Eq. (9), N
    f_exc: list  # (3,) excitation force, N (only z is ever non-zero)


class MassAdaptiveController:
    """Admittance control with online payload-mass compensation (paper Sec. 3).

    Parameters
    ----------
    params : ControllerParams
    dt : float
        Control period, s.
    """

    def __init__(self, params: ControllerParams, dt: float) -> None:
        self.params = params
        self.dt = float(dt)
        self.rule = AdmittanceRule(params.admittance)
        # The same rule with no external force: the response the task asks for (p_ref). Used
        # by the metrics to separate payload sag from the spring's step response.
        self.ideal = AdmittanceRule(params.admittance)
        self.estimator = MassEstimator(params.gripper_mass_kg, self.dt, **params.estimator)
        self.sequencer = WaypointSequencer(**params.sequencer)
        self._gripper_weight = gripper_weight_base(params.gripper_mass_kg).tolist()
        self._q_ref = (1.0, 0.0, 0.0, 0.0)
        self.wrench_includes_gripper = True
        self.out = TickOutput(twist=np.zeros(6), gripper=None, ref=self.sequencer.ref,
                              f_ext=[0.0, 0.0, 0.0], f_exc=[0.0, 0.0, 0.0])

    @classmethod
    def from_conf(cls, conf, dt: float, wrench_includes_gripper: bool = True):
        """Build from a validated :class:`admitsim.config.TrialConf`."""
        e, t, b = conf.estimator, conf.task, conf.backend
        # A dry run does not move the arm: feedback on the TCP would only wind up to the speed
        # cap. Its log shows the feed-forward p_a' that a tracking arm would be sent.
        dry = bool(getattr(b, "dry_run", False))
        params = ControllerParams(
            admittance=AdmittanceParams.uniform(conf.m, conf.k, conf.damping_ratio, conf.b),
            compensation=conf.compensation,
            gripper_mass_kg=b.gripper_mass,
            tracking_gain=0.0 if dry else conf.tracking_gain,
            orientation_gain=0.0 if dry else conf.orientation_gain,
            speed_cap=b.speed_cap,
            estimator=dict(
                mode=e.mode, force_window=e.force_window, accel_window=e.accel_window,
                min_specific_force=e.min_specific_force, latch_delay_s=e.latch_delay_s,
                latch_window_s=e.latch_window_s, latch_max_std_kg=e.latch_max_std_kg,
                spread_window=e.spread_window,
                max_mass_kg=e.max_mass_kg, force_gate_N=e.force_gate_N,
                accel_gate_mps2=e.accel_gate_mps2, gate_max_hold=e.gate_max_hold,
            ),
            sequencer=dict(
                waypoints=t.waypoints, epsilon=t.epsilon, timeout_s=t.timeout_s,
                grasp_waypoint=t.grasp_waypoint, release_waypoint=t.release_waypoint,
                gripper_wait_s=t.gripper_wait_s,
            ),
        )
        ctrl = cls(params, dt)
        ctrl.wrench_includes_gripper = wrench_includes_gripper
        return ctrl

    def reset(self, obs: Observation) -> None:
        """Start from the robot's current pose: p_a = p_ref = TCP position, at rest."""
        p = obs.tcp_pose[:3]
        self.rule.reset(p)
        self.ideal.reset(p)
        self.estimator.reset()
        self.sequencer.reset(obs.t)
        self._q_ref = rotvec_to_quat(*obs.tcp_pose[3:].tolist())
        self.out.f_exc[2] = 0.0

    def step(self, obs: Observation) -> TickOutput:
        """One control tick: observation in, TCP twist and gripper command out.

        Written in plain floats: three-component NumPy operations would cost several times the
        arithmetic they do (``python -m runners.bench`` measures the tick).
        """
        prm = self.params
        out = self.out
        pose = obs.tcp_pose.tolist()
        ref = self.sequencer.update(obs.t, pose)

        f = obs.wrench_base[:3].tolist()
        gw = self._gripper_weight
        if not self.wrench_includes_gripper:
            f[0], f[1], f[2] = f[0] + gw[0], f[1] + gw[1], f[2] + gw[2]
        est = self.estimator.update(f, obs.accel_base.tolist(), ref.carrying)
        ff = self.estimator.force_filtered
        f_ext = out.f_ext
        f_ext[0], f_ext[1], f_ext[2] = ff[0] - gw[0], ff[1] - gw[1], ff[2] - gw[2]
        f_exc = out.f_exc
        if prm.compensation:
            f_exc[2] = excitation_force_z(est.mass_kg, self.estimator.specific_force_z)
        v_a = self.rule.step(self.dt, f_ext, ref.p0, f_exc)
        self.ideal.step(self.dt, _ZERO3, ref.p0)

        pa = self.rule.state.p_a
        kt = prm.tracking_gain
        vx = v_a[0] + kt * (pa[0] - pose[0])
        vy = v_a[1] + kt * (pa[1] - pose[1])
        vz = v_a[2] + kt * (pa[2] - pose[2])
        vx, vy, vz = cap_norm(vx, vy, vz, prm.speed_cap)
        ex, ey, ez = orientation_error(self._q_ref, rotvec_to_quat(pose[3], pose[4], pose[5]))
        kr = prm.orientation_gain
        tw = out.twist
        tw[0], tw[1], tw[2], tw[3], tw[4], tw[5] = vx, vy, vz, kr * ex, kr * ey, kr * ez
        out.gripper = ref.gripper
        out.ref = ref
        return out
