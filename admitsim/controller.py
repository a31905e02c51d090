"""The mass-adaptive admittance controller: one control tick from an observation to a command.

It wires the pure parts together and nothing else: the waypoint sequencer gives ``p0``, the
estimator gives ``m_u`` and ``F_exc`` (Eq. 12, 13), the admittance rule gives ``p_a, p_a'``
(Eq. 6, 7, 9), and the command is the TCP twist for ``speedL``. It knows no simulator and no
robot; the trial loop (:mod:`admitsim.trial`) feeds it observations from any backend.

Forces, in this project's sign (what the tool side exerts on the robot, base frame):

* ``force_total`` = the FT reading with the gripper's weight in it (added back if the backend
  removed it), conditioned (stale samples skipped, outliers gated, moving averages) by the
  controller's :class:`~admitsim.core.filters.ForceConditioner`: the estimator's input,
  because Eq. (10) counts the gripper mass ``m_g``.
* ``f_ext`` = the same conditioned force minus the gripper's static weight: the admittance's
  input, like UR's ``actual_TCP_force`` with the gripper set as payload. The gripper's weight
  is handled in exactly this one place.

One filter serves both, as in the paper ("smoothed force ... fed into the admittance controller
and mass estimator"). The estimator is the mode ``estimator.mode`` names
(:data:`admitsim.core.estimator.ESTIMATORS`); it returns a mass, and the excitation force of
Eq. (13) is formed here from it. A consequence worth knowing: in ``continuous`` mode, with a
valid estimate, ``F_ext,z + F_exc,z = -m_g p''_z`` exactly, whatever the force: every vertical
force, a table's reaction or a person's push, is absorbed as "mass", and the vertical axis
keeps only the gripper's inertia. That is what removes the sag, and also what makes the
``latched`` and ``gated`` modes worth having: they keep the vertical axis compliant after the
estimate is taken.

Command: the paper sends the admittance velocity ``p_a'`` to ``speedL``. A real ``speedL``
limits acceleration and speed, so the TCP lags ``p_a`` during fast moves and the integral of
the lag would stay as a position drift. The command is therefore

    v_cmd = p_a' + k_track (p_a - p_tcp),   |v_cmd| <= speed_cap

with ``k_track = tracking_gain`` (1/s; 0 gives the paper's pure velocity command). The
orientation is held at the start orientation with a proportional angular velocity. With
``anti_windup`` the rule itself is held to the arm's envelope (``speed_cap`` and speedL's
``acceleration``, :class:`~admitsim.core.admittance.MotionLimits`): ``p_a`` is then a motion
the arm can make, and the cap above only ever trims the tracking term, so ``p_a`` cannot run
ahead of the TCP while the cap acts. With ``task.reference=ruckig`` the sequencer's reference
moves within fractions of the same two limits and comes with ``p0'`` and ``p0''`` (Eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from admitsim.backends.base import GripperCommand, Observation
from admitsim.core.admittance import (
    AdmittanceParams,
    AdmittanceRule,
    MotionLimits,
    critical_damping,
)
from admitsim.core.estimator import (
    EstimatorConf,
    EstimatorOutput,
    EstimatorSample,
    excitation_force_inertia,
    excitation_force_z,
    make_estimator,
)
from admitsim.core.filters import ForceConditioner
from admitsim.core.sequencer import Reference, TaskConf, WaypointSequencer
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
    acceleration: float = 5.0  # speedL's, m/s² (backend.acceleration)
    anti_windup: bool = False  # hold the rule to (speed_cap, acceleration)
    inertia_compensation: bool = False  # F_exc on every axis (excitation_force_inertia)
    estimator: EstimatorConf = field(default_factory=EstimatorConf)  # and its filter's keys
    task: TaskConf = field(default_factory=TaskConf)


@dataclass
class TickOutput:
    """The command of one tick and the values behind it: everything the trial logs of the
    controller beside the rule's state. One object is updated in place each tick.

    Attributes
    ----------
    twist : (6,) array
        Commanded TCP twist, base frame, m/s and rad/s.
    gripper : GripperCommand
    ref : Reference
        The sequencer's reference of this tick.
    f_ext : (3,) list of float
        Conditioned external force into Eq. (9) (gripper weight removed), base frame, N.
    f_exc : (3,) list of float
        Excitation force of Eq. (13), base frame, N (only z is non-zero, unless
        ``inertia_compensation`` extends it to every axis).
    force_total : (3,) list of float
        Conditioned total force (gripper weight in it), the estimator's ``f``, base frame, N.
    specific_force : (3,) list of float
        Conditioned specific force ``p'' - g``, base frame, m/s² (Eq. 12's denominator is
        its z).
    estimate : EstimatorOutput
        The estimator's output of this tick.
    """

    twist: np.ndarray
    gripper: GripperCommand
    ref: Reference
    f_ext: list
    f_exc: list
    force_total: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    specific_force: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    estimate: EstimatorOutput = field(default_factory=EstimatorOutput)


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
        limits = (MotionLimits(params.speed_cap, params.acceleration) if params.anti_windup
                  else None)
        self.rule = AdmittanceRule(params.admittance, limits)
        # The same rule with no external force: the response the task asks for (p_ref). Used
        # by the metrics to separate payload sag from the spring's step response.
        self.ideal = AdmittanceRule(params.admittance, limits)
        self.conditioner = ForceConditioner.from_conf(params.estimator)
        self.estimator = make_estimator(params.estimator, params.gripper_mass_kg, self.dt)
        self._sample = EstimatorSample()
        self.sequencer = WaypointSequencer.from_conf(params.task, speed_cap=params.speed_cap,
                                                     acceleration=params.acceleration)
        self._gripper_weight = gripper_weight_base(params.gripper_mass_kg).tolist()
        self._q_ref = (1.0, 0.0, 0.0, 0.0)
        self.wrench_includes_gripper = True
        self.out = TickOutput(twist=np.zeros(6), gripper=None, ref=self.sequencer.ref,
                              f_ext=[0.0, 0.0, 0.0], f_exc=[0.0, 0.0, 0.0])

    @classmethod
    def from_conf(cls, conf, dt: float, wrench_includes_gripper: bool = True):
        """Build from a validated :class:`admitsim.config.TrialConf`."""
        b = conf.backend
        # A dry run does not move the arm: feedback on the TCP would only wind up to the speed
        # cap. Its log shows the feed-forward p_a' that a tracking arm would be sent.
        dry = bool(getattr(b, "dry_run", False))
        k = np.asarray(conf.k_xyz, dtype=float)
        m = np.full(3, float(conf.m))
        damping = (np.array([critical_damping(conf.m, ki, conf.damping_ratio) for ki in k])
                   if conf.b is None else np.full(3, float(conf.b)))
        params = ControllerParams(
            admittance=AdmittanceParams(m=m, b=damping, k=k),
            compensation=conf.compensation,
            gripper_mass_kg=b.gripper_mass,
            tracking_gain=0.0 if dry else conf.tracking_gain,
            orientation_gain=0.0 if dry else conf.orientation_gain,
            speed_cap=b.speed_cap,
            acceleration=b.acceleration,
            anti_windup=bool(conf.anti_windup),
            inertia_compensation=bool(conf.inertia_compensation),
            estimator=conf.estimator,
            task=conf.task,
        )
        ctrl = cls(params, dt)
        ctrl.wrench_includes_gripper = wrench_includes_gripper
        return ctrl

    def reset(self, obs: Observation) -> None:
        """Start from the robot's current pose: p_a = p_ref = TCP position, at rest."""
        p = obs.tcp_pose[:3]
        self.rule.reset(p)
        self.ideal.reset(p)
        self.conditioner.reset()
        self.estimator.reset()
        self.sequencer.reset(obs.t, p.tolist())  # a generated reference starts at the TCP
        self._q_ref = rotvec_to_quat(*obs.tcp_pose[3:].tolist())
        self.out.f_exc[0] = self.out.f_exc[1] = self.out.f_exc[2] = 0.0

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
        cond = self.conditioner
        sample = self._sample
        sample.fresh = cond.update(f, obs.accel_base.tolist())
        sample.settled, sample.carrying = cond.settled, ref.carrying
        ff = sample.force = out.force_total = cond.force
        sf = sample.specific_force = out.specific_force = cond.specific_force
        est = out.estimate = self.estimator.update(sample)
        f_ext = out.f_ext
        f_ext[0], f_ext[1], f_ext[2] = ff[0] - gw[0], ff[1] - gw[1], ff[2] - gw[2]
        f_exc = out.f_exc
        if prm.inertia_compensation:  # this project's extension of Eq. (13), on every axis
            f_exc[0], f_exc[1], f_exc[2] = excitation_force_inertia(
                est.mass_kg, prm.gripper_mass_kg, sf, prm.compensation)
        elif prm.compensation:
            f_exc[2] = excitation_force_z(est.mass_kg, sf[2])  # Eq. (13)
        # Eq. (4) with the reference's p0' and p0'' (None for the paper's static waypoints).
        v_a = self.rule.step(self.dt, f_ext, ref.p0, f_exc, ref.v0, ref.a0)
        self.ideal.step(self.dt, _ZERO3, ref.p0, None, ref.v0, ref.a0)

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
